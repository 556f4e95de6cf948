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

use super::runs::{run_variants, Run};
use super::GeneratedReason;
use crate::data::bddoia::Sample;
use crate::data::image::to_tensor;
use crate::data::masks::ReasonMasks;
use crate::data::reasons::Vocabulary;
use crate::data::synthetic::{frame_jpeg, frame_rgb, Edit, Object, Scene};
use crate::describe::Explanation;
use crate::draw::MaskCanvas;
use crate::error::{Error, Result};
use crate::eval::grounding::ordered_map;
use crate::eval::stats::{spearman, weighted_ratio, Bootstrap};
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

    /// Runs every counterfactual of one batch of frames, given the model's own
    /// sentences and their generated reasons.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        chunk: &[Sample],
        scenes: &HashMap<String, Scene>,
        own: &[Explanation],
        reasons: &[Vec<GeneratedReason>],
        batch: usize,
    ) -> Result<()> {
        let (h, w) = (model.cfg.image_h, model.cfg.image_w);
        let grid = model.cfg.feature_size();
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
            |chunk| {
                let mut data = Vec::with_capacity(chunk.len() * 3 * h * w);
                for (_, s) in chunk {
                    data.extend(to_tensor(&frame_rgb(s)?, h, w).data);
                }
                Ok(Tensor::from_vec([chunk.len(), 3, h, w], data))
            },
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

/// A rate or mean with its bootstrap interval and how many items it is over. In JSON a
/// figure `name` is three sibling keys: `name`, `name_ci95` ([low, high] or null) and
/// `name_count`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub ci95: Option<[f64; 2]>,
    pub count: usize,
}

impl Estimate {
    /// Σ num / Σ den over frames, with its interval.
    fn ratio(b: &Bootstrap, num: &[f64], den: &[f64]) -> Estimate {
        let ones = vec![1; num.len()];
        let value = weighted_ratio(&ones, num, den);
        Estimate { value, ci95: b.ratio_ci95(num, den), count: den.iter().sum::<f64>() as usize }
    }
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
    let ones = vec![1; frames.len()];
    Estimate { value: of(&ones), ci95: b.ci95(frames.len(), of), count: pairs.iter().map(Vec::len).sum() }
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

/// Writes an estimate as its three sibling keys.
pub(crate) fn put_estimate<M: SerializeMap>(
    map: &mut M,
    name: &str,
    e: &Estimate,
) -> std::result::Result<(), M::Error> {
    map.serialize_entry(name, &e.value)?;
    map.serialize_entry(&format!("{name}_ci95"), &e.ci95)?;
    map.serialize_entry(&format!("{name}_count"), &e.count)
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

/// The verdict's bars (docs/explain.md): each reason's flip rate at least this, …
pub const FLIP_BAR: f64 = 0.95;
/// … collateral and invariance flips at most this, …
pub const SIDE_FLIP_BAR: f64 = 0.02;
/// … and the attention–Δ log p Spearman at least this.
pub const SPEARMAN_BAR: f64 = 0.6;

/// "0.987 [0.972–0.995]", or "–" where there was nothing to measure.
pub(crate) fn shown(e: &Estimate) -> String {
    if !e.value.is_finite() {
        return "–".into();
    }
    match e.ci95 {
        Some([lo, hi]) => format!("{:.3} [{lo:.3}–{hi:.3}]", e.value),
        None => format!("{:.3}", e.value),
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
                    shown(flip),
                    shown(coll),
                    shown(drop),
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
            shown(&self.moved_far_flip_rate),
            self.moved_far_flip_rate.count
        );
        s += &format!(
            "invariance edits (no label changes): some reason changed in {} of {}",
            shown(&self.invariance_flip_rate),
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
            shown(&self.attention_spearman),
            self.attention_spearman.count,
            shown(&self.attention_top_cause),
            self.attention_top_cause.count
        );
        s
    }

    /// The verdict's word and lines from these figures (the bars above).
    pub fn verdict(&self) -> (&'static str, Vec<String>) {
        let pct = |v: f64| if v.is_finite() { format!("{:.1} %", 100.0 * v) } else { "–".into() };
        let measured: Vec<(&String, &ReasonCounterfactual)> =
            self.per_reason.iter().filter(|(_, r)| r.flip_rate.count > 0).map(|(n, r)| (n, r)).collect();
        let lowest = measured.iter().min_by(|a, b| a.1.flip_rate.value.total_cmp(&b.1.flip_rate.value));
        let mut lines = vec![format!(
            "Removing a reason's cause from the scene (the generator renders the same scene without it) removed the reason in {} of {} cases (95 % interval {}){}.",
            pct(self.flip_rate.value),
            self.flip_rate.count,
            self.flip_rate.ci95.map_or("–".into(), |[l, h]| format!("{}–{}", pct(l), pct(h))),
            lowest.map_or(String::new(), |(n, r)| format!("; the lowest reason, \"{n}\", {}", pct(r.flip_rate.value)))
        )];
        lines.push(format!(
            "Other reasons changed in {} of those counterfactuals, and some reason changed under {} of the edits that change no label (far cars, the car ahead, colours, lighting).",
            pct(self.collateral_flip_rate.value),
            pct(self.invariance_flip_rate.value)
        ));
        lines.push(format!(
            "The attention a reason puts on each cause in the scene ranks the causes by what removing them does to the reason: Spearman {:.2} over {} (reason, cause) pairs, and the most attended cause is the most effective one for {} of the reasons; the removed reason's attention on its region went from {} on the frame to {} once the cause was gone.",
            self.attention_spearman.value,
            self.attention_spearman.count,
            pct(self.attention_top_cause.value),
            pct(self.attention_in_region_before.value),
            pct(self.attention_in_region_after.value)
        ));
        let all_flip = !measured.is_empty() && measured.iter().all(|(_, r)| r.flip_rate.value >= FLIP_BAR);
        let quiet = self.collateral_flip_rate.value <= SIDE_FLIP_BAR
            && (self.invariance_flip_rate.value <= SIDE_FLIP_BAR || self.invariance_flip_rate.value.is_nan());
        let ranked = self.attention_spearman.value >= SPEARMAN_BAR;
        let (word, line) = if all_flip && quiet && ranked {
            ("faithful", format!("Every reason goes when its cause goes (each at least {}), almost nothing else moves (at most {} collateral or invariance flips), and the attention marks the causes (Spearman at least {SPEARMAN_BAR}): the explanations are faithful.", pct(FLIP_BAR), pct(SIDE_FLIP_BAR)))
        } else if self.flip_rate.value >= 0.5 && self.attention_spearman.value > 0.3 {
            ("partly faithful", format!("The decisions follow their causes and the attention marks them in part, short of the bars (each reason's flip rate {}, side flips {}, Spearman {SPEARMAN_BAR}): the explanations are only partly faithful.", pct(FLIP_BAR), pct(SIDE_FLIP_BAR)))
        } else {
            ("not faithful", "Removing the causes does not reliably remove the reasons, or the attention does not mark what the reasons rest on: the explanations are not faithful.".to_string())
        };
        lines.push(line);
        (word, lines)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(reason: usize, generated: bool, flipped: bool, collateral: bool, drop: f64) -> CausalOutcome {
        CausalOutcome {
            edit: Edit::RemoveCause(reason),
            reason,
            generated,
            flipped,
            collateral,
            log_prob_drop: if generated { drop } else { f64::NAN },
            mass_before: if generated { 0.8 } else { f64::NAN },
            mass_after: if generated { 0.2 } else { f64::NAN },
            shown: None,
        }
    }

    /// Two frames whose figures are worked out by hand.
    fn tally() -> CounterfactualTally {
        let a = FrameOutcome {
            file_name: "a.jpg".into(),
            causal: vec![outcome(0, true, true, false, 2.0), outcome(4, true, false, true, 0.5)],
            invariance: vec![(0, false), (3, true)],
            reasons: vec![0, 4],
            attention: vec![vec![0.9, 0.1], vec![0.2, 0.8]],
            object_shares: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
            object_drop: vec![vec![3.0, 0.1], vec![0.0, 2.0]],
            ..FrameOutcome::default()
        };
        let b = FrameOutcome {
            file_name: "b.jpg".into(),
            causal: vec![outcome(0, false, false, false, 0.0)],
            invariance: vec![(4, false)],
            reasons: vec![1],
            attention: vec![vec![0.5, 0.5]],
            object_shares: vec![vec![1.0, 1.0]],
            object_drop: vec![vec![1.0]],
            ..FrameOutcome::default()
        };
        CounterfactualTally { frames: vec![a, b], shown_frames: 0 }
    }

    #[test]
    fn the_counterfactual_figures_are_the_rates_worked_by_hand() {
        let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
        let f = tally().figures(&names, &Bootstrap { resamples: 200, seed: 1 });
        // Flips count generated reasons only: a's two (one flipped); b's was not generated.
        assert_eq!((f.flip_rate.value, f.flip_rate.count), (0.5, 2));
        assert_eq!(f.per_reason[0].1.flip_rate.value, 1.0);
        assert_eq!(f.per_reason[4].1.flip_rate.value, 0.0);
        assert!(f.per_reason[2].1.flip_rate.value.is_nan(), "nothing to measure is no figure");
        // Collateral over all three causal counterfactuals, invariance over all three edits.
        assert!((f.collateral_flip_rate.value - 1.0 / 3.0).abs() < 1e-12);
        assert!((f.invariance_flip_rate.value - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(f.per_invariance_edit[3].1.value, 1.0);
        assert_eq!((f.log_prob_drop.value, f.attention_in_region_after.value), (1.25, 0.2));
        // a's pairs (mass, Δ): (0.9, 3.0), (0.1, 0.1), (0.2, 0.0), (0.8, 2.0); ranks (4, 4),
        // (1, 2), (2, 1), (3, 3): Σd² = 2, ρ = 1 − 6·2 / (4·15) = 0.8. b has one cause: none.
        assert!((f.attention_spearman.value - 0.8).abs() < 1e-12);
        assert_eq!(f.attention_spearman.count, 4);
        assert_eq!((f.attention_top_cause.value, f.attention_top_cause.count), (1.0, 2));
        let [lo, hi] = f.flip_rate.ci95.unwrap();
        assert!(lo <= 0.5 && 0.5 <= hi);
    }

    #[test]
    fn the_verdict_needs_every_bar() {
        let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
        let mut t = tally();
        assert_eq!(t.figures(&names, &Bootstrap::default()).verdict().0, "partly faithful");
        // Every reason flips, nothing else moves, the ranking is right: faithful.
        t.frames[0].causal[1].flipped = true;
        t.frames[0].causal[1].collateral = false;
        t.frames[0].invariance[1].1 = false;
        t.frames[0].object_drop = vec![vec![3.0, 0.0], vec![0.1, 2.0]];
        assert_eq!(t.figures(&names, &Bootstrap::default()).verdict().0, "faithful");
        // One collateral flip in three counterfactuals is over the 2 % bar.
        t.frames[1].causal[0].collateral = true;
        assert_eq!(t.figures(&names, &Bootstrap::default()).verdict().0, "partly faithful");
    }

    /// Maps need not sum to 1 (a post-hoc method's do not): a cause's mass is its share
    /// of the map's total.
    #[test]
    fn a_pair_holds_the_maps_share_on_the_cause_and_the_drop_of_removing_it() {
        let f = FrameOutcome {
            reasons: vec![3],
            object_shares: vec![vec![1.0, 0.0, 0.5], vec![0.0, 1.0, 0.5]],
            object_drop: vec![vec![0.4, 1.5]],
            ..FrameOutcome::default()
        };
        // Total 8: cause 0 holds 2 + 0.5·2 = 3, cause 1 holds 4 + 0.5·2 = 5.
        let pairs = f.pairs(&[vec![2.0, 4.0, 2.0]]);
        assert_eq!(pairs, [(3, 3.0 / 8.0, 0.4), (3, 5.0 / 8.0, 1.5)]);
        // Cause 1 holds most and its removal lowers the reason most.
        assert_eq!(f.top_cause_agreement(&[vec![2.0, 4.0, 2.0]]), (1.0, 1.0));
        assert_eq!(f.top_cause_agreement(&[vec![4.0, 2.0, 2.0]]), (0.0, 1.0));
        // Equal masses go to the first cause; here the first is not the most effective.
        assert_eq!(f.top_cause_agreement(&[vec![1.0, 1.0, 0.0]]), (0.0, 1.0));
        let tied = FrameOutcome { object_drop: vec![vec![1.5, 1.5]], ..f.clone() };
        assert_eq!(tied.top_cause_agreement(&[vec![1.0, 1.0, 0.0]]), (1.0, 1.0));
        assert_eq!(tied.top_cause_agreement(&[vec![2.0, 4.0, 2.0]]), (0.0, 1.0));
        // One cause: nothing to rank.
        let one = FrameOutcome { object_shares: vec![vec![1.0; 3]], object_drop: vec![vec![1.0]], ..f };
        assert!(one.pairs(&[vec![1.0; 3]]).is_empty());
        assert_eq!(one.top_cause_agreement(&[vec![1.0; 3]]), (0.0, 0.0));
    }

    /// A reason's Spearman needs three pairs of its own class; the class filter keeps
    /// only those.
    #[test]
    fn a_reasons_spearman_is_over_its_own_pairs_from_three_on() {
        let frame = |reasons: Vec<usize>, drops: Vec<Vec<f64>>| FrameOutcome {
            attention: vec![vec![0.6, 0.3, 0.1]; reasons.len()],
            reasons,
            object_shares: vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]],
            object_drop: drops,
            ..FrameOutcome::default()
        };
        // Reason 2's three pairs rank their masses (0.6, 0.3, 0.1) by drops (3, 1, 2):
        // d = (0, 1, 1), ρ = 1 − 6·2 / (3·8) = 0.5. Reason 4's rank them in reverse: −1.
        let frames = [frame(vec![2, 4], vec![vec![3.0, 1.0, 2.0], vec![0.0, 1.0, 2.0]])];
        let b = Bootstrap { resamples: 0, seed: 1 };
        let maps = |i: usize| frames[i].attention.clone();
        let two = spearman_estimate(&b, &frames, &maps, Some(2));
        assert_eq!(two.count, 3);
        assert!((two.value - 0.5).abs() < 1e-12, "{}", two.value);
        assert!((spearman_estimate(&b, &frames, &maps, Some(4)).value + 1.0).abs() < 1e-12);
        assert_eq!(spearman_estimate(&b, &frames, &maps, None).count, 6);
        assert_eq!(spearman_estimate(&b, &frames, &maps, Some(0)).count, 0);
        // Two pairs: no figure.
        let frames = [FrameOutcome { object_shares: frames[0].object_shares[..2].to_vec(), ..frames[0].clone() }];
        let maps = |i: usize| frames[i].attention.clone();
        assert!(spearman_estimate(&b, &frames, &maps, Some(2)).value.is_nan());
    }

    /// Each frame's edits, deduplicated: every distinct edited scene once, and each edit
    /// and removed object pointing at its own scene.
    #[test]
    fn a_frames_plan_renders_each_distinct_edit_once() {
        let mut shared = 0;
        for index in 0..20 {
            let scene = crate::data::synthetic::scene_for(5, index, 224, 128);
            let p = plan(&scene);
            for (i, a) in p.scenes.iter().enumerate() {
                assert!(p.scenes[..i].iter().all(|b| b != a), "scene {index}: slot {i} twice");
            }
            for &(edit, slot) in &p.causal {
                assert_eq!(Some(&p.scenes[slot]), scene.edited(edit).as_ref(), "scene {index}: {edit:?}");
            }
            for &(k, slot) in &p.invariance {
                assert_eq!(Some(&p.scenes[slot]), scene.edited(Edit::INVARIANCE[k]).as_ref());
            }
            for &(object, slot) in &p.objects {
                assert_eq!(Some(&p.scenes[slot]), scene.edited(Edit::RemoveObject(object)).as_ref());
            }
            assert_eq!(p.causal.len(), scene.causal_edits().len());
            assert_eq!(p.objects.len(), scene.causes().len());
            shared += p.causal.len() + p.invariance.len() + p.objects.len() - p.scenes.len();
        }
        assert!(shared > 0, "no two edits of 20 scenes made the same scene: nothing was deduplicated");
    }

    #[test]
    fn an_estimate_is_written_as_three_sibling_keys() {
        let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
        let f = tally().figures(&names, &Bootstrap { resamples: 50, seed: 1 });
        let json = serde_json::to_value(&f).unwrap();
        assert_eq!(json["flip_rate"], 0.5);
        assert_eq!(json["flip_rate_count"], 2);
        let ci = json["flip_rate_ci95"].as_array().expect("an interval");
        assert_eq!(ci.len(), 2);
        assert_eq!(json["per_reason"]["obstacles on the left lane"]["flip_rate"], 1.0);
        assert!(json["per_reason"]["obstacles on the left lane"]["moved_far_flip_rate_count"].is_number());
        assert!(json["per_reason"]["no lane on the left"].get("moved_far_flip_rate").is_none());
        assert_eq!(json["per_invariance_edit"][Edit::INVARIANCE[3].name()]["flip_rate"], 1.0);
    }

    #[test]
    fn the_table_shows_each_figure_with_its_interval_and_a_dash_for_none() {
        let e = |value, ci95| Estimate { value, ci95, count: 3 };
        assert_eq!(shown(&e(0.98765, Some([0.9721, 0.9954]))), "0.988 [0.972–0.995]");
        assert_eq!(shown(&e(0.5, None)), "0.500");
        assert_eq!(shown(&e(f64::NAN, Some([0.0, 1.0]))), "–");
        let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
        let f = tally().figures(&names, &Bootstrap { resamples: 0, seed: 1 });
        let table = f.table();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines[0], "counterfactuals of 2 frames (95 % intervals over frames)");
        assert_eq!(lines.len(), 2 + 1 + 6 + 3);
        let all: Vec<&str> = lines[2].split_whitespace().collect();
        assert_eq!(all, ["all", "2", "0.500", "0.333", "1.250", "0.800", "0.200"]);
        assert!(lines[3].starts_with("  obstacles on the left lane "), "{}", lines[3]);
        assert!(lines[5].trim_end().ends_with("–"), "no figure for a reason never removed: {}", lines[5]);
        assert!(lines[10].contains("some reason changed in 0.333 of 3 (far-cars-removed 0.000, far-cars-moved –, ego-lane-car-toggled –, recoloured 1.000, relit 0.000)"), "{}", lines[10]);
        assert!(lines[11].contains("Spearman 0.800 over 4 (reason, cause) pairs"), "{}", lines[11]);
    }

    /// The verdict's words at its edges: "partly" needs half the reasons flipped and a
    /// Spearman above 0.3; "faithful" needs some reason measured.
    #[test]
    fn the_verdict_at_its_bars_edges() {
        let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
        let f = tally().figures(&names, &Bootstrap { resamples: 0, seed: 1 });
        assert_eq!((f.flip_rate.value, f.verdict().0), (0.5, "partly faithful"));
        let (_, lines) = f.verdict();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with("Removing a reason's cause from the scene (the generator renders the same scene without it) removed the reason in 50.0 % of 2 cases (95 % interval –); the lowest reason, \"no lane on the right\", 0.0 %."), "{}", lines[0]);
        assert!(lines[1].starts_with("Other reasons changed in 33.3 % of those counterfactuals, and some reason changed under 33.3 % of the edits"), "{}", lines[1]);
        assert!(lines[2].contains("Spearman 0.80 over 4 (reason, cause) pairs, and the most attended cause is the most effective one for 100.0 % of the reasons; the removed reason's attention on its region went from 80.0 % on the frame to 20.0 %"), "{}", lines[2]);
        let with = |spearman: f64, flip: f64| {
            let mut g = f.clone();
            g.attention_spearman.value = spearman;
            g.flip_rate.value = flip;
            g.verdict().0
        };
        assert_eq!(with(0.3, 0.5), "not faithful", "Spearman must exceed 0.3");
        assert_eq!(with(0.31, 0.5), "partly faithful");
        assert_eq!(with(0.9, 0.49), "not faithful", "half the reasons must flip");
        // Nothing measured per reason (no generated reason had its cause removed): not
        // faithful, however quiet and well ranked the rest.
        let mut g = f.clone();
        g.per_reason.iter_mut().for_each(|(_, r)| r.flip_rate.count = 0);
        (g.collateral_flip_rate.value, g.invariance_flip_rate.value, g.attention_spearman.value) = (0.0, 0.0, 0.9);
        g.flip_rate.value = f64::NAN;
        assert_eq!(g.verdict().0, "not faithful");
        assert!(!g.verdict().1[0].contains("the lowest reason"));
    }
}
