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
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tensor::Tensor;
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
/// Rendered in parallel, one frame a job; the first frame refused in batch order is named.
pub(crate) fn scenes_of<'a>(chunk: &[Sample], scenes: &'a HashMap<String, Scene>) -> Result<Vec<&'a Scene>> {
    use rayon::prelude::*;
    let checked: Vec<Result<&Scene>> = chunk
        .par_iter()
        .map(|sample| {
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
            Ok(scene)
        })
        .collect();
    checked.into_iter().collect()
}

/// A batch of scenes' frames as the model reads them: [n, 3, H, W], each rendered,
/// stored as JPEG, decoded and resized to the model's input as the loader does (in
/// parallel, one frame a job, laid out in the scenes' order).
pub(crate) fn scene_frames<'a>(scenes: impl Iterator<Item = &'a Scene>, h: usize, w: usize) -> Result<Tensor<f32>> {
    use rayon::prelude::*;
    let scenes: Vec<&Scene> = scenes.collect();
    let frames: Vec<Result<Vec<f32>>> = scenes.par_iter().map(|s| Ok(to_tensor(&frame_rgb(s)?, h, w).data)).collect();
    let mut data = Vec::with_capacity(scenes.len() * 3 * h * w);
    for frame in frames {
        data.extend(frame?);
    }
    Ok(Tensor::from_vec([scenes.len(), 3, h, w], data))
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

pub mod figures;

#[cfg(test)]
mod tests;
