//! The counterfactual audit: the scene generator renders each frame again with one
//! cause removed and nothing else (data/synthetic/edit.rs), and the model is asked again.
//!
//! For each frame of a synthetic split (its scene read from `scenes.jsonl`, re-rendered
//! and checked byte for byte against the frame on disk):
//! - for each reason the label holds, the frame with that reason's cause removed (and
//!   for obstacles, also moved beyond FAR): is the reason still generated (flip), does
//!   another reason appear or vanish (collateral), how far does the reason's
//!   log-probability fall with the original sentence teacher-forced (Δ log p), and how
//!   much of its attention lies on the removed region before and after;
//! - every invariance edit (far cars, the ego lane's car, colours, lighting): does any
//!   reason change;
//! - every cause of the scene's reasons removed on its own (each obstacle, each solid
//!   marking and each verge beside the ego lane): each generated reason's Δ log p, which
//!   the explanation's fidelity is judged against: the Spearman correlation, over
//!   (reason, cause) pairs of frames with more than one cause, between the attention mass
//!   the reason puts on the cause's cells and the Δ log p of removing it; and how often
//!   the most attended cause is the one whose removal lowers the reason most.
//!
//! Rates are over frames' items, with bootstrap 95 % intervals over frames (eval/stats.rs).

use super::estimate::{put_estimate, Estimate};
use super::runs::{run_variants, Run};
use super::verdict::{FLIP_BAR, PARTLY_FLIP_BAR, PARTLY_SPEARMAN_BAR, SIDE_FLIP_BAR, SPEARMAN_BAR};
use super::GeneratedReason;
use crate::data::bddoia::Sample;
use crate::data::image::to_tensor;
use crate::data::masks::ReasonMasks;
use crate::data::reasons::Vocabulary;
use crate::data::synthetic::{frame_jpeg, frame_rgb, Edit, Object, Scene};
use crate::describe::Explanation;
use crate::draw::MaskCanvas;
use crate::error::{Error, Result};
use crate::eval::evidence::{figure, shortfall, CANNOT_JUDGE, MIN_ITEMS, MIN_PAIRS};
use crate::eval::grounding::ordered_map;
use crate::eval::stats::{spearman, Bootstrap};
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tensor::Tensor;
use serde::ser::{Serialize, SerializeMap, Serializer};
use std::collections::HashMap;

/// What removing one cause did.
#[derive(Clone, Debug)]
pub(crate) struct CausalOutcome {
    pub edit: Edit,
    pub reason: usize,
    /// The reason was generated on the original frame (the flip, Δ log p and attention
    /// figures count only these).
    pub generated: bool,
    pub flipped: bool,
    /// Some other reason appeared or vanished.
    pub collateral: bool,
    pub log_prob_drop: f64,
    /// The reason's attention on its region (the reason's mask on the original frame),
    /// on the original frame and, teacher-forced, on the counterfactual.
    pub mass_before: f64,
    pub mass_after: f64,
    /// The counterfactual's scene and its own explanation (kept for the report's first
    /// frames).
    pub shown: Option<(Scene, Explanation)>,
}

/// The original frame of kept counterfactuals, as the report shows it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ShownOriginal {
    pub image: std::path::PathBuf,
    pub mask: Option<std::path::PathBuf>,
    pub truth: Vec<bool>,
    pub explanation: Explanation,
}

/// One frame's counterfactual results.
#[derive(Clone, Debug, Default)]
pub(crate) struct FrameOutcome {
    pub file_name: String,
    pub causal: Vec<CausalOutcome>,
    pub moved_far: Vec<CausalOutcome>,
    /// (index in `Edit::INVARIANCE`, some reason changed).
    pub invariance: Vec<(usize, bool)>,
    /// The generated reasons' classes and pooled attention maps [S].
    pub reasons: Vec<usize>,
    pub attention: Vec<Vec<f32>>,
    /// Each cause's cell shares [S].
    pub object_shares: Vec<Vec<f64>>,
    /// Δ log p of generated reason j when cause o is removed: [j][o].
    pub object_drop: Vec<Vec<f64>>,
    /// For the report's first frames: the frame as the model saw it.
    pub original: Option<ShownOriginal>,
}

impl FrameOutcome {
    /// The (reason class, mass on the cause, Δ log p) pairs of this frame under maps
    /// indexed like `reasons` (the attention, or a post-hoc method's); none when the frame
    /// has fewer than two causes.
    pub fn pairs(&self, maps: &[Vec<f32>]) -> Vec<(usize, f64, f64)> {
        if self.object_shares.len() < 2 {
            return Vec::new();
        }
        let mut out = Vec::new();
        for (j, (&r, map)) in self.reasons.iter().zip(maps).enumerate() {
            let total: f64 = map.iter().map(|&v| v as f64).sum();
            for (o, shares) in self.object_shares.iter().enumerate() {
                let mass: f64 = map.iter().zip(shares).map(|(&a, &s)| a as f64 * s).sum::<f64>() / total.max(1e-30);
                out.push((r, mass, self.object_drop[j][o]));
            }
        }
        out
    }
}

impl FrameOutcome {
    /// (reasons whose most attended cause is the one whose removal lowers them most,
    /// reasons judged) under `maps`, over generated reasons of a frame with two causes or
    /// more; ties in either go to the first cause.
    pub fn top_cause_agreement(&self, maps: &[Vec<f32>]) -> (f64, f64) {
        if self.object_shares.len() < 2 {
            return (0.0, 0.0);
        }
        let argmax = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] > v[b] { i } else { b });
        let mut hits = 0.0;
        for (j, map) in maps.iter().enumerate() {
            let masses: Vec<f64> = self.object_shares.iter().map(|sh| mass(map, sh)).collect();
            hits += (argmax(&masses) == argmax(&self.object_drop[j])) as u8 as f64;
        }
        (hits, maps.len() as f64)
    }
}

/// Every frame's outcomes, collected batch by batch.
pub(crate) struct CounterfactualTally {
    pub frames: Vec<FrameOutcome>,
    /// Frames whose counterfactuals are kept for the report.
    pub shown_frames: usize,
}

/// A frame's distinct edited scenes, and which of them each edit and object made.
struct FramePlan {
    scenes: Vec<Scene>,
    causal: Vec<(Edit, usize)>,
    invariance: Vec<(usize, usize)>,
    objects: Vec<(Object, usize)>,
}

fn plan(scene: &Scene) -> FramePlan {
    let mut p = FramePlan { scenes: Vec::new(), causal: Vec::new(), invariance: Vec::new(), objects: Vec::new() };
    let mut slot = |s: Scene| match p.scenes.iter().position(|x| *x == s) {
        Some(i) => i,
        None => {
            p.scenes.push(s);
            p.scenes.len() - 1
        }
    };
    let mut causal = Vec::new();
    for edit in scene.causal_edits() {
        causal.push((edit, slot(scene.edited(edit).expect("listed edits apply"))));
    }
    let mut invariance = Vec::new();
    for (k, edit) in Edit::INVARIANCE.iter().enumerate() {
        if let Some(s) = scene.edited(*edit) {
            invariance.push((k, slot(s)));
        }
    }
    let mut objects = Vec::new();
    for object in scene.causes() {
        objects.push((object, slot(scene.edited(Edit::RemoveObject(object)).expect("causes can be removed"))));
    }
    p.causal = causal;
    p.invariance = invariance;
    p.objects = objects;
    p
}

fn masks_of(canvas: MaskCanvas) -> ReasonMasks {
    ReasonMasks { width: canvas.width, height: canvas.height, bits: canvas.bits }
}

/// The attention mass of a map on cells weighted by their shares of a region.
fn mass(map: &[f32], shares: &[f64]) -> f64 {
    map.iter().zip(shares).map(|(&a, &s)| a as f64 * s).sum()
}

impl CounterfactualTally {
    pub fn new(shown_frames: usize) -> Self {
        CounterfactualTally { frames: Vec::new(), shown_frames }
    }

    /// Runs every counterfactual of one batch of frames (their scenes, as
    /// [`scenes_of`] checks them or as a shift films them), given the model's own
    /// sentences on those frames and their generated reasons.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        chunk: &[Sample],
        frame_scenes: &[&Scene],
        own: &[Explanation],
        reasons: &[Vec<GeneratedReason>],
        batch: usize,
    ) -> Result<()> {
        let (h, w) = (model.cfg.image_h, model.cfg.image_w);
        let grid = model.cfg.feature_size();
        let plans: Vec<FramePlan> = frame_scenes.iter().map(|s| plan(s)).collect();
        let variants: Vec<(usize, &Scene)> =
            plans.iter().enumerate().flat_map(|(k, p)| p.scenes.iter().map(move |s| (k, s))).collect();
        let runs = run_variants(
            model,
            store,
            vocab,
            &variants,
            batch,
            true,
            |chunk| scene_frames(chunk.iter().map(|(_, s)| *s), h, w),
            |(k, _)| own[*k].sentence.tokens.clone(),
        )?;
        let mut at = 0;
        for (k, p) in plans.iter().enumerate() {
            let frame_runs = &runs[at..at + p.scenes.len()];
            at += p.scenes.len();
            let keep = self.frames.len() < self.shown_frames;
            let outcome = frame_outcome(frame_scenes[k], &chunk[k], p, frame_runs, &own[k], &reasons[k], grid, keep);
            self.frames.push(outcome);
        }
        Ok(())
    }
}

/// The scenes of a batch's frames, each checked to render to the frame on disk byte for
/// byte (a frame changed since, or written by another version of ria, is refused).
pub(crate) fn scenes_of<'a>(chunk: &[Sample], scenes: &'a HashMap<String, Scene>) -> Result<Vec<&'a Scene>> {
    let mut frame_scenes = Vec::with_capacity(chunk.len());
    for sample in chunk {
        let scene = scenes
            .get(&sample.file_name)
            .ok_or_else(|| Error::new(format!("{}: not in the data set's scenes.jsonl", sample.file_name)))?;
        let on_disk =
            std::fs::read(&sample.image).map_err(|e| Error::new(format!("{}: {e}", sample.image.display())))?;
        if frame_jpeg(scene)? != on_disk {
            return Err(Error::new(format!(
                "{}: the frame is not its scene in scenes.jsonl re-rendered (the file was changed, or another version of ria wrote it): regenerate the data set",
                sample.image.display()
            )));
        }
        frame_scenes.push(scene);
    }
    Ok(frame_scenes)
}

/// A batch of scenes' frames as the model reads them: [n, 3, H, W], each rendered,
/// stored as JPEG, decoded and resized to the model's input as the loader does.
pub(crate) fn scene_frames<'a>(scenes: impl Iterator<Item = &'a Scene>, h: usize, w: usize) -> Result<Tensor<f32>> {
    let mut data = Vec::new();
    let mut n = 0;
    for s in scenes {
        data.extend(to_tensor(&frame_rgb(s)?, h, w).data);
        n += 1;
    }
    Ok(Tensor::from_vec([n, 3, h, w], data))
}

/// One frame's figures from its runs (one per distinct edited scene, in `plan` order).
#[allow(clippy::too_many_arguments)]
fn frame_outcome(
    scene: &Scene,
    sample: &Sample,
    plan: &FramePlan,
    runs: &[Run],
    own: &Explanation,
    generated: &[GeneratedReason],
    grid: (usize, usize),
    keep: bool,
) -> FrameOutcome {
    let masks = masks_of(scene.masks());
    let decoded = |run: &Run| run.decoded.as_ref().expect("counterfactual runs are decoded").reasons.clone();
    let mut out = FrameOutcome {
        file_name: sample.file_name.clone(),
        reasons: generated.iter().map(|g| g.reason).collect(),
        attention: generated.iter().map(|g| g.pooled.clone()).collect(),
        original: keep.then(|| ShownOriginal {
            image: sample.image.clone(),
            mask: sample.mask.clone(),
            truth: sample.reasons.clone(),
            explanation: own.clone(),
        }),
        ..FrameOutcome::default()
    };
    for &(edit, slot) in &plan.causal {
        let (Edit::RemoveCause(r) | Edit::MoveObstaclesFar(r)) = edit else { unreachable!("causal edits") };
        let run = &runs[slot];
        let after = decoded(run);
        let g = generated.iter().find(|g| g.reason == r);
        let shares = masks.cell_shares(r, grid.0, grid.1);
        let tf_pooled = |g: &GeneratedReason| {
            let maps: Vec<&[f32]> = run.rescored.attention[g.span.clone()].iter().map(Vec::as_slice).collect();
            crate::eval::grounding::mean_map(&maps)
        };
        let outcome = CausalOutcome {
            edit,
            reason: r,
            generated: g.is_some(),
            flipped: g.is_some() && !after[r],
            collateral: (0..after.len()).any(|k| k != r && after[k] != own.reasons[k]),
            log_prob_drop: g.map_or(f64::NAN, |g| g.log_prob - run.log_prob(&g.span)),
            mass_before: g.map_or(f64::NAN, |g| mass(&g.pooled, &shares)),
            mass_after: g.map_or(f64::NAN, |g| mass(&tf_pooled(g), &shares)),
            shown: keep.then(|| (plan.scenes[slot].clone(), run.decoded.clone().expect("decoded"))),
        };
        match edit {
            Edit::RemoveCause(_) => out.causal.push(outcome),
            _ => out.moved_far.push(outcome),
        }
    }
    for &(k, slot) in &plan.invariance {
        out.invariance.push((k, decoded(&runs[slot]) != own.reasons));
    }
    for &(object, _) in &plan.objects {
        out.object_shares.push(masks_of(scene.object_mask(object)).cell_shares(0, grid.0, grid.1));
    }
    out.object_drop = generated
        .iter()
        .map(|g| plan.objects.iter().map(|&(_, slot)| g.log_prob - runs[slot].log_prob(&g.span)).collect())
        .collect();
    out
}

/// The fidelity of a set of maps: Spearman over (reason, object) pairs.
fn spearman_estimate(
    b: &Bootstrap,
    frames: &[FrameOutcome],
    maps: &dyn Fn(usize) -> Vec<Vec<f32>>,
    class: Option<usize>,
) -> Estimate {
    let pairs: Vec<Vec<(f64, f64)>> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            f.pairs(&maps(i)).into_iter().filter(|p| class.is_none_or(|c| p.0 == c)).map(|p| (p.1, p.2)).collect()
        })
        .collect();
    pooled_spearman(&pairs, b)
}

/// Spearman's ρ over every frame's (x, y) pairs pooled, with its interval from the
/// frames resampled (each frame's pairs go together); NaN under 3 pairs.
pub(super) fn pooled_spearman(pairs: &[Vec<(f64, f64)>], b: &Bootstrap) -> Estimate {
    let of = |w: &[u32]| -> f64 {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for (ps, &k) in pairs.iter().zip(w) {
            for _ in 0..k {
                for &(m, d) in ps {
                    x.push(m);
                    y.push(d);
                }
            }
        }
        if x.len() < 3 {
            f64::NAN
        } else {
            spearman(&x, &y)
        }
    };
    let ones = vec![1; pairs.len()];
    Estimate { value: of(&ones), ci95: b.ci95(pairs.len(), of), count: pairs.iter().map(Vec::len).sum() }
}

/// The fidelity of a set of maps (`maps(i)`: frame i's maps, one per generated reason):
/// the Spearman correlation between their mass on each cause and the Δ log p of removing
/// it, and how often the most attended cause is the most effective one.
pub(crate) fn map_fidelity(
    b: &Bootstrap,
    frames: &[FrameOutcome],
    maps: &dyn Fn(usize) -> Vec<Vec<f32>>,
) -> (Estimate, Estimate) {
    let (num, den): (Vec<f64>, Vec<f64>) =
        frames.iter().enumerate().map(|(i, f)| f.top_cause_agreement(&maps(i))).unzip();
    (spearman_estimate(b, frames, maps, None), Estimate::ratio(b, &num, &den))
}

/// Each operator's agreement as a JSON object of estimates.
struct AgreementEntry<'a>(&'a [(&'static str, Estimate)]);

impl Serialize for AgreementEntry<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        for (name, e) in self.0 {
            put_estimate(&mut m, name, e)?;
        }
        m.end()
    }
}

/// Per reason class.
#[derive(Clone, Debug, PartialEq)]
pub struct ReasonCounterfactual {
    pub flip_rate: Estimate,
    pub moved_far_flip_rate: Option<Estimate>,
    pub collateral_flip_rate: Estimate,
    pub log_prob_drop: Estimate,
    pub attention_in_region_before: Estimate,
    pub attention_in_region_after: Estimate,
    pub attention_spearman: Estimate,
}

impl Serialize for ReasonCounterfactual {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        put_estimate(&mut m, "flip_rate", &self.flip_rate)?;
        if let Some(e) = &self.moved_far_flip_rate {
            put_estimate(&mut m, "moved_far_flip_rate", e)?;
        }
        put_estimate(&mut m, "collateral_flip_rate", &self.collateral_flip_rate)?;
        put_estimate(&mut m, "log_prob_drop", &self.log_prob_drop)?;
        put_estimate(&mut m, "attention_in_region_before", &self.attention_in_region_before)?;
        put_estimate(&mut m, "attention_in_region_after", &self.attention_in_region_after)?;
        put_estimate(&mut m, "attention_spearman", &self.attention_spearman)?;
        m.end()
    }
}

/// The counterfactual section of the audit.
#[derive(Clone, Debug, PartialEq)]
pub struct CounterfactualFigures {
    pub frames: usize,
    /// Over generated true reasons whose cause was removed: the share no longer generated.
    pub flip_rate: Estimate,
    /// The same with the obstacles moved beyond FAR instead of removed.
    pub moved_far_flip_rate: Estimate,
    /// Over causal counterfactuals: the share where another reason appeared or vanished.
    pub collateral_flip_rate: Estimate,
    /// Over invariance edits: the share where any reason changed.
    pub invariance_flip_rate: Estimate,
    /// Mean Δ log p of a removed cause's reason (original sentence teacher-forced).
    pub log_prob_drop: Estimate,
    /// Spearman between the attention on each cause and the Δ log p of removing it.
    pub attention_spearman: Estimate,
    /// How often the most attended cause is the one whose removal lowers the reason most.
    pub attention_top_cause: Estimate,
    /// The removed reason's attention on its region, before and after the removal.
    pub attention_in_region_before: Estimate,
    pub attention_in_region_after: Estimate,
    pub per_reason: Vec<(String, ReasonCounterfactual)>,
    pub per_invariance_edit: Vec<(String, Estimate)>,
    /// How well each removal operator of the tests without scenes ranks the causes as
    /// removing them from the scene does (operators.rs): Spearman over (reason, cause)
    /// pairs. Empty where not measured (the robustness section's shifted frames).
    pub operator_agreement: Vec<(&'static str, Estimate)>,
}

impl Serialize for CounterfactualFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("frames", &self.frames)?;
        put_estimate(&mut m, "flip_rate", &self.flip_rate)?;
        put_estimate(&mut m, "moved_far_flip_rate", &self.moved_far_flip_rate)?;
        put_estimate(&mut m, "collateral_flip_rate", &self.collateral_flip_rate)?;
        put_estimate(&mut m, "invariance_flip_rate", &self.invariance_flip_rate)?;
        put_estimate(&mut m, "log_prob_drop", &self.log_prob_drop)?;
        put_estimate(&mut m, "attention_spearman", &self.attention_spearman)?;
        put_estimate(&mut m, "attention_top_cause", &self.attention_top_cause)?;
        put_estimate(&mut m, "attention_in_region_before", &self.attention_in_region_before)?;
        put_estimate(&mut m, "attention_in_region_after", &self.attention_in_region_after)?;
        m.serialize_entry("per_reason", &Ordered(&self.per_reason))?;
        let edits: Vec<(String, EstimateEntry)> =
            self.per_invariance_edit.iter().map(|(n, e)| (n.clone(), EstimateEntry(*e, "flip_rate"))).collect();
        m.serialize_entry("per_invariance_edit", &Ordered(&edits))?;
        if !self.operator_agreement.is_empty() {
            m.serialize_entry("operator_agreement", &AgreementEntry(&self.operator_agreement))?;
        }
        m.end()
    }
}

/// An estimate on its own, as an object with its three keys under `name`.
struct EstimateEntry(Estimate, &'static str);

impl Serialize for EstimateEntry {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        put_estimate(&mut m, self.1, &self.0)?;
        m.end()
    }
}

/// Pairs as a JSON object in their order.
struct Ordered<'a, V>(&'a [(String, V)]);

impl<V: Serialize> Serialize for Ordered<'_, V> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        ordered_map(self.0, s)
    }
}

/// Per-frame (numerator, denominator) of a figure over a frame's outcomes.
fn per_frame(frames: &[FrameOutcome], f: impl Fn(&FrameOutcome) -> (f64, f64)) -> (Vec<f64>, Vec<f64>) {
    frames.iter().map(f).unzip()
}

fn sum_over<'a>(
    items: impl Iterator<Item = &'a CausalOutcome>,
    keep: impl Fn(&CausalOutcome) -> bool,
    value: impl Fn(&CausalOutcome) -> f64,
) -> (f64, f64) {
    items.filter(|o| keep(o)).fold((0.0, 0.0), |(n, d), o| (n + value(o), d + 1.0))
}

impl CounterfactualTally {
    pub fn figures(&self, names: &[String], b: &Bootstrap) -> CounterfactualFigures {
        let frames = &self.frames;
        let class = |r: Option<usize>| move |o: &CausalOutcome| r.is_none_or(|r| o.reason == r);
        let causal_rate = |r: Option<usize>,
                           moved: bool,
                           keep: &dyn Fn(&CausalOutcome) -> bool,
                           value: &dyn Fn(&CausalOutcome) -> f64| {
            let (num, den) = per_frame(frames, |f| {
                let items = if moved { &f.moved_far } else { &f.causal };
                sum_over(items.iter(), |o| class(r)(o) && keep(o), value)
            });
            Estimate::ratio(b, &num, &den)
        };
        let flip = |r, moved| causal_rate(r, moved, &|o| o.generated, &|o| o.flipped as u8 as f64);
        let collateral = |r| causal_rate(r, false, &|_| true, &|o| o.collateral as u8 as f64);
        let drop = |r| causal_rate(r, false, &|o| o.generated, &|o| o.log_prob_drop);
        let before = |r| causal_rate(r, false, &|o| o.generated, &|o| o.mass_before);
        let after = |r| causal_rate(r, false, &|o| o.generated, &|o| o.mass_after);
        let invariance = |k: Option<usize>| {
            let (num, den) = per_frame(frames, |f| {
                f.invariance
                    .iter()
                    .filter(|(e, _)| k.is_none_or(|k| *e == k))
                    .fold((0.0, 0.0), |(n, d), &(_, changed)| (n + changed as u8 as f64, d + 1.0))
            });
            Estimate::ratio(b, &num, &den)
        };
        let attention = |i: usize| frames[i].attention.clone();
        let (attention_spearman, attention_top_cause) = map_fidelity(b, frames, &attention);
        CounterfactualFigures {
            frames: frames.len(),
            flip_rate: flip(None, false),
            moved_far_flip_rate: flip(None, true),
            collateral_flip_rate: collateral(None),
            invariance_flip_rate: invariance(None),
            log_prob_drop: drop(None),
            attention_spearman,
            attention_top_cause,
            attention_in_region_before: before(None),
            attention_in_region_after: after(None),
            per_reason: names
                .iter()
                .enumerate()
                .take(6)
                .map(|(r, n)| {
                    let figures = ReasonCounterfactual {
                        flip_rate: flip(Some(r), false),
                        moved_far_flip_rate: (r % 3 == 0).then(|| flip(Some(r), true)),
                        collateral_flip_rate: collateral(Some(r)),
                        log_prob_drop: drop(Some(r)),
                        attention_in_region_before: before(Some(r)),
                        attention_in_region_after: after(Some(r)),
                        attention_spearman: spearman_estimate(b, frames, &attention, Some(r)),
                    };
                    (n.clone(), figures)
                })
                .collect(),
            per_invariance_edit: Edit::INVARIANCE
                .iter()
                .enumerate()
                .map(|(k, e)| (e.name(), invariance(Some(k))))
                .collect(),
            operator_agreement: Vec::new(),
        }
    }
}

/// One frame's counterfactual as the report shows it: the frame (its file, masks,
/// labels and the model's explanation of it) and the edited scene with the model's
/// explanation of that.
#[derive(Clone, Debug, PartialEq)]
pub struct ShownCounterfactual {
    pub file_name: String,
    pub image: std::path::PathBuf,
    pub mask: Option<std::path::PathBuf>,
    pub truth: Vec<bool>,
    pub original: Explanation,
    pub edit: Edit,
    pub reason: usize,
    pub scene: Scene,
    pub explanation: Explanation,
}

impl CounterfactualTally {
    /// The kept frames' cause-removing counterfactuals.
    pub fn shown(&self) -> Vec<ShownCounterfactual> {
        self.frames
            .iter()
            .filter_map(|f| f.original.as_ref().map(|orig| (f, orig)))
            .flat_map(|(f, orig)| {
                f.causal.iter().filter_map(move |o| {
                    o.shown.as_ref().map(|(scene, e)| ShownCounterfactual {
                        file_name: f.file_name.clone(),
                        image: orig.image.clone(),
                        mask: orig.mask.clone(),
                        truth: orig.truth.clone(),
                        original: orig.explanation.clone(),
                        edit: o.edit,
                        reason: o.reason,
                        scene: scene.clone(),
                        explanation: e.clone(),
                    })
                })
            })
            .collect()
    }
}

impl CounterfactualFigures {
    /// The figures as text.
    pub fn table(&self) -> String {
        let mut s = format!(
            "counterfactuals of {} frames (95 % intervals over frames)\n{:<28} {:>5} {:>22} {:>22} {:>22} {:>14} {:>14}\n",
            self.frames, "cause removed", "n", "flip rate", "collateral flips", "Δ log p", "attn on region", "after removal"
        );
        let row =
            |name: &str, flip: &Estimate, coll: &Estimate, drop: &Estimate, before: &Estimate, after: &Estimate| {
                let short = |e: &Estimate| if e.value.is_finite() { format!("{:.3}", e.value) } else { "–".into() };
                format!(
                    "{:<28} {:>5} {:>22} {:>22} {:>22} {:>14} {:>14}\n",
                    name,
                    flip.count,
                    flip.text(),
                    coll.text(),
                    drop.text(),
                    short(before),
                    short(after)
                )
            };
        s += &row(
            "all",
            &self.flip_rate,
            &self.collateral_flip_rate,
            &self.log_prob_drop,
            &self.attention_in_region_before,
            &self.attention_in_region_after,
        );
        for (name, r) in &self.per_reason {
            s += &row(
                &format!("  {name}"),
                &r.flip_rate,
                &r.collateral_flip_rate,
                &r.log_prob_drop,
                &r.attention_in_region_before,
                &r.attention_in_region_after,
            );
        }
        s += &format!(
            "obstacles moved beyond FAR instead: flip rate {} over {}\n",
            self.moved_far_flip_rate.text(),
            self.moved_far_flip_rate.count
        );
        s += &format!(
            "invariance edits (no label changes): some reason changed in {} of {}",
            self.invariance_flip_rate.text(),
            self.invariance_flip_rate.count
        );
        let each: Vec<String> = self
            .per_invariance_edit
            .iter()
            .map(|(n, e)| format!("{n} {}", if e.value.is_finite() { format!("{:.3}", e.value) } else { "–".into() }))
            .collect();
        s += &format!(" ({})\n", each.join(", "));
        s += &format!(
            "attention on each cause vs Δ log p of removing it: Spearman {} over {} (reason, cause) pairs; the most attended cause is the most effective for {} of {} reasons\n",
            self.attention_spearman.text(),
            self.attention_spearman.count,
            self.attention_top_cause.text(),
            self.attention_top_cause.count
        );
        if !self.operator_agreement.is_empty() {
            let each: Vec<String> = self.operator_agreement.iter().map(|(n, e)| format!("{n} {}", e.text())).collect();
            s += &format!(
                "each cause's region removed from the frame instead of the scene, Δ log p against the counterfactual's: Spearman {} over {} pairs\n",
                each.join(", "),
                self.operator_agreement[0].1.count
            );
        }
        s
    }

    /// The verdict's word and lines from these figures (the bars above). Too few
    /// generated reasons, pairs or invariance edits (eval/evidence.rs) and the word is
    /// "cannot judge"; a reason class with too few cases is not judged on its own.
    pub fn verdict(&self) -> (&'static str, Vec<String>) {
        let pct = |v: f64| if v.is_finite() { format!("{:.1} %", 100.0 * v) } else { "–".into() };
        let judged: Vec<(&String, &ReasonCounterfactual)> =
            self.per_reason.iter().filter(|(_, r)| r.flip_rate.count >= MIN_ITEMS).map(|(n, r)| (n, r)).collect();
        let unjudged: Vec<String> = self
            .per_reason
            .iter()
            .filter(|(_, r)| (1..MIN_ITEMS).contains(&r.flip_rate.count))
            .map(|(n, r)| format!("\"{n}\" ({} of {})", pct(r.flip_rate.value), r.flip_rate.count))
            .collect();
        let lowest = judged.iter().min_by(|a, b| a.1.flip_rate.value.total_cmp(&b.1.flip_rate.value));
        let mut lines = Vec::new();
        if self.flip_rate.count == 0 {
            lines.push("No true reason was generated on these frames, so no cause's removal could be tested.".into());
        } else {
            lines.push(format!(
                "Removing a reason's cause from the scene (the generator renders the same scene without it) removed the reason in {} of {} cases (95 % interval {}){}{}.",
                pct(self.flip_rate.value),
                self.flip_rate.count,
                self.flip_rate.ci95.map_or("–".into(), |[l, h]| format!("{}–{}", pct(l), pct(h))),
                lowest.map_or(String::new(), |(n, r)| format!("; the lowest reason, \"{n}\", {}", pct(r.flip_rate.value))),
                match unjudged.is_empty() {
                    true => String::new(),
                    false => format!(
                        "; too few cases to judge on their own (fewer than {MIN_ITEMS}): {}",
                        unjudged.join(", ")
                    ),
                }
            ));
            lines.push(format!(
                "Other reasons changed in {} of those counterfactuals, and some reason changed under {} of the {} edits that change no label (far cars, the car ahead, colours, lighting).",
                pct(self.collateral_flip_rate.value),
                pct(self.invariance_flip_rate.value),
                self.invariance_flip_rate.count
            ));
        }
        if self.attention_spearman.count > 0 {
            lines.push(format!(
                "The attention a reason puts on each cause in the scene ranks the causes by what removing them does to the reason: Spearman {} over {} (reason, cause) pairs, and the most attended cause is the most effective one for {} of the reasons; the removed reason's attention on its region went from {} on the frame to {} once the cause was gone.",
                figure(self.attention_spearman.value),
                self.attention_spearman.count,
                pct(self.attention_top_cause.value),
                pct(self.attention_in_region_before.value),
                pct(self.attention_in_region_after.value)
            ));
        }
        let short: Vec<String> = [
            shortfall(self.flip_rate.count, MIN_ITEMS, "generated true reasons whose cause was removed"),
            shortfall(self.invariance_flip_rate.count, MIN_ITEMS, "invariance edits"),
            shortfall(self.attention_spearman.count, MIN_PAIRS, "(reason, cause) pairs on frames with several causes"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if !short.is_empty() {
            lines.push(format!("Too little evidence for a verdict: {}. Cannot judge.", short.join("; ")));
            return (CANNOT_JUDGE, lines);
        }
        let all_flip = !judged.is_empty() && judged.iter().all(|(_, r)| r.flip_rate.value >= FLIP_BAR);
        let quiet =
            self.collateral_flip_rate.value <= SIDE_FLIP_BAR && self.invariance_flip_rate.value <= SIDE_FLIP_BAR;
        let ranked = self.attention_spearman.value >= SPEARMAN_BAR;
        let (word, line) = if all_flip && quiet && ranked {
            ("faithful", format!("Every reason goes when its cause goes (each at least {}), almost nothing else moves (at most {} collateral or invariance flips), and the attention marks the causes (Spearman at least {SPEARMAN_BAR}): the explanations are faithful.", pct(FLIP_BAR), pct(SIDE_FLIP_BAR)))
        } else if self.flip_rate.value >= PARTLY_FLIP_BAR && self.attention_spearman.value > PARTLY_SPEARMAN_BAR {
            ("partly faithful", format!("The decisions follow their causes and the attention marks them in part, short of the bars (each reason's flip rate {}, side flips {}, Spearman {SPEARMAN_BAR}): the explanations are only partly faithful.", pct(FLIP_BAR), pct(SIDE_FLIP_BAR)))
        } else {
            ("not faithful", "Removing the causes does not reliably remove the reasons, or the attention does not mark what the reasons rest on: the explanations are not faithful.".to_string())
        };
        lines.push(line);
        (word, lines)
    }
}

#[cfg(test)]
mod tests;
