//! Pixel interventions: does a reason disappear when the part of the frame its attention
//! points at is removed?
//!
//! A cell of the h × w feature grid covers the block of the model's input frame laid
//! over it proportionally (rows ⌊i·H/h⌋ … ⌊(i+1)·H/h⌋, as data/masks.rs lays masks);
//! removing a cell sets its pixels to the frame's mean colour (per channel, over the
//! whole normalized frame). For each generated reason, with A its pooled attention map:
//! - masked: the fewest cells, most attended first, that hold half of Σ A (or the share
//!   `AuditConfig::mask_share` says); random: as many cells drawn uniformly. The frame is encoded and decoded again: is the reason
//!   still generated? And its log-probability, the original sentence teacher-forced.
//! - blurred: the same cells, and as many random ones, blurred instead (Gaussian,
//!   σ = `operators::BLUR_SIGMA`): a removal that leaves no flat patch for the model to
//!   notice.
//! - deletion (Petsiuk et al. 2018's deletion metric, on cells): the reason's
//!   probability Π p(word) after removing the first n_i = round(i·S/K) cells of the
//!   attention order or of a random order, i = 0 … K; the area under p against n_i / S.

use super::estimate::interval;
use super::methods::auc;
use super::runs::{cell_edited_frames, run_variants, CellEdit, Run};
use super::{AuditConfig, GeneratedReason};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::eval::grounding::ordered_map;
use crate::eval::stats::Bootstrap;
use crate::models::decode::Sentence;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tensor::Tensor;
use serde::Serialize;

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PixelReasonFigures {
    pub count: usize,
    /// Share of these reasons no longer generated.
    pub removed: f64,
    pub log_prob_drop: f64,
}

/// Masking cells: over `count` generated reasons, the share that disappear, the mean
/// drop of their log-probability, and the mean number of cells masked.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PixelFigures {
    /// The masked cells are the fewest, most attended first, holding this share of the
    /// reason's attention (the random ones as many).
    pub attention_share: f64,
    pub count: usize,
    pub removed: f64,
    pub removed_ci95: Option<[f64; 2]>,
    pub log_prob_drop: f64,
    pub mean_cells: f64,
    #[serde(serialize_with = "ordered_map")]
    pub per_reason: Vec<(String, PixelReasonFigures)>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct DeletionReasonFigures {
    pub count: usize,
    pub attention_auc: f64,
    pub random_auc: f64,
}

/// Deletion curves: a reason's probability (its words' Π p) as the share `fractions[i]`
/// of the cells is replaced by the mean colour, most attended first or in random order;
/// the mean curves and the mean areas under them (lower: the reason falls sooner).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DeletionFigures {
    pub count: usize,
    pub fractions: Vec<f64>,
    pub attention_curve: Vec<f64>,
    pub random_curve: Vec<f64>,
    pub attention_auc: f64,
    pub attention_auc_ci95: Option<[f64; 2]>,
    pub random_auc: f64,
    pub random_auc_ci95: Option<[f64; 2]>,
    #[serde(serialize_with = "ordered_map")]
    pub per_reason: Vec<(String, DeletionReasonFigures)>,
}

impl PixelFigures {
    /// The masking table: these (the attended cells') figures beside `random`'s, overall
    /// with their intervals and per reason. A figure over no reason is "–", never 0.
    pub fn table(&self, random: &PixelFigures) -> String {
        let over = |v: f64, n: usize| if n > 0 && v.is_finite() { format!("{v:.3}") } else { "–".into() };
        let row = |name: &str, m: &PixelReasonFigures, r: &PixelReasonFigures| {
            format!(
                "{:<30} {:>7} {:>10} {:>10} {:>11} {:>11}\n",
                name,
                m.count,
                over(m.removed, m.count),
                over(r.removed, r.count),
                over(m.log_prob_drop, m.count),
                over(r.log_prob_drop, r.count)
            )
        };
        let all = |f: &PixelFigures| PixelReasonFigures {
            count: f.count,
            removed: f.removed,
            log_prob_drop: f.log_prob_drop,
        };
        let mut s = format!(
            "\n{:<30} {:>7} {:>10} {:>10} {:>11} {:>11}\n",
            "masking cells", "reasons", "attended", "random", "lp drop att", "lp drop rnd"
        );
        s += &row("all (share removed)", &all(self), &all(random));
        s += &format!(
            "{:<30} {:>7} {:>10} {:>10}\n",
            "  95 % intervals over frames",
            "",
            interval(self.removed_ci95),
            interval(random.removed_ci95)
        );
        for ((name, m), (_, r)) in self.per_reason.iter().zip(&random.per_reason) {
            s += &row(&format!("  {name}"), m, r);
        }
        s
    }
}

impl DeletionFigures {
    /// The deletion curves' areas, attention order against random order.
    pub fn table(&self) -> String {
        match self.count {
            0 => "deletion curves: no reason was generated, none drawn\n".to_string(),
            n => format!(
                "deletion curves over {n} reasons: AUC attention order {:.3} {}, random order {:.3} {}\n",
                self.attention_auc,
                interval(self.attention_auc_ci95),
                self.random_auc,
                interval(self.random_auc_ci95)
            ),
        }
    }
}

/// What the pixel interventions found for one generated reason.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct PixelOutcome {
    /// The masked cells, most attended first.
    pub attended: Vec<usize>,
    pub removed_masked: bool,
    pub removed_random: bool,
    pub log_prob_masked: f64,
}

#[derive(Clone, Copy, Debug, Default)]
struct Removal {
    count: usize,
    removed: usize,
    drop: f64,
    cells: usize,
}

#[derive(Clone, Debug, Default)]
struct Deletion {
    count: usize,
    attention_auc: f64,
    random_auc: f64,
    attention_curve: Vec<f64>,
    random_curve: Vec<f64>,
}

/// One frame's generated reasons under the pixel interventions, summed (the intervals
/// resample frames): reasons, removed by the masked cells, by the random ones, and the
/// deletion curves' areas.
#[derive(Clone, Copy, Debug, Default)]
struct FrameSums {
    count: f64,
    masked_removed: f64,
    random_removed: f64,
    blurred_removed: f64,
    blurred_random_removed: f64,
    attention_auc: f64,
    random_auc: f64,
}

/// The pixel interventions' tallies, per reason class.
pub(crate) struct PixelTally {
    /// Indexed by the frame's place in the audited set.
    frames: Vec<FrameSums>,
    cells: usize,
    /// The share of a reason's attention its masked cells hold.
    share: f64,
    /// K: points of a deletion curve after the first.
    steps: usize,
    masked: Vec<Removal>,
    random: Vec<Removal>,
    /// The same cells blurred instead (operators.rs, `Operator::Blur`).
    blurred: Vec<Removal>,
    blurred_random: Vec<Removal>,
    deletion: Vec<Deletion>,
}

/// The cells of one reason's interventions.
struct Plan {
    attention_order: Vec<usize>,
    /// How many of the attention order's first cells hold half the attention.
    top: usize,
    random_cells: Vec<usize>,
    random_order: Vec<usize>,
}

fn plan(reason: &GeneratedReason, share: f64, seed: u64, image_index: usize, j: usize) -> Plan {
    let a = &reason.pooled;
    let mut attention_order: Vec<usize> = (0..a.len()).collect();
    attention_order.sort_by(|&x, &y| a[y].total_cmp(&a[x]).then(x.cmp(&y)));
    let total: f64 = a.iter().map(|&v| v as f64).sum();
    let (mut held, mut top) = (0.0, 0);
    while top < a.len() && (top == 0 || held < share * total) {
        held += a[attention_order[top]] as f64;
        top += 1;
    }
    let stream = seed
        ^ (image_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93);
    let mut rng = Rng::new(ria_kernels::dropout::splitmix64(stream));
    let mut random_cells: Vec<usize> = (0..a.len()).collect();
    rng.shuffle(&mut random_cells);
    random_cells.truncate(top);
    let mut random_order: Vec<usize> = (0..a.len()).collect();
    rng.shuffle(&mut random_order);
    Plan { attention_order, top, random_cells, random_order }
}

/// Where one reason's variants sit in the queues.
struct Places {
    /// In `Queue::removal` (and so in `PixelRuns::removed` and `blurred`).
    masked: usize,
    random: usize,
    /// In `Queue::deletion`: the K points of each deletion curve after the first.
    attention_deletion: std::ops::Range<usize>,
    random_deletion: std::ops::Range<usize>,
}

/// Every reason's variants of a batch, queued to run in batches, and each reason's places.
struct Queue {
    /// Each reason's masked, then its random cells.
    removal: Vec<CellEdit>,
    /// Each reason's deletion curve in attention order, then in random order.
    deletion: Vec<CellEdit>,
    /// [frame][reason].
    places: Vec<Vec<Places>>,
}

impl Queue {
    fn of(plans: &[Vec<Plan>], counts: &[usize]) -> Queue {
        let mut q = Queue { removal: Vec::new(), deletion: Vec::new(), places: Vec::new() };
        for (b, ps) in plans.iter().enumerate() {
            let mut frame = Vec::with_capacity(ps.len());
            for p in ps {
                let (masked, random) = (q.removal.len(), q.removal.len() + 1);
                q.removal.push(CellEdit::removed(b, p.attention_order[..p.top].to_vec()));
                q.removal.push(CellEdit::removed(b, p.random_cells.clone()));
                let mut curve = |order: &[usize]| {
                    let start = q.deletion.len();
                    q.deletion.extend(counts.iter().map(|&n| CellEdit::removed(b, order[..n].to_vec())));
                    start..q.deletion.len()
                };
                let attention_deletion = curve(&p.attention_order);
                let random_deletion = curve(&p.random_order);
                frame.push(Places { masked, random, attention_deletion, random_deletion });
            }
            q.places.push(frame);
        }
        q
    }
}

/// The queues' runs, in queue order.
struct PixelRuns {
    removed: Vec<Run>,
    blurred: Vec<Run>,
    deleted: Vec<Run>,
}

/// The frames of a chunk of variants: their cells set to the frame's mean colour, or
/// (with `blurs`, each frame's blurred copy) blurred.
fn edited_frames(
    frames: &Tensor<f32>,
    grid: (usize, usize),
    chunk: &[CellEdit],
    blurs: Option<&[Vec<f32>]>,
) -> Tensor<f32> {
    let Some(blurs) = blurs else { return cell_edited_frames(frames, grid, chunk) };
    let dims = frames.shape.dims().to_vec();
    let len = frames.data.len() / dims[0];
    let mut data = Vec::with_capacity(chunk.len() * len);
    for e in chunk {
        let region = super::imputation::cell_pixels(&e.cells, (dims[2], dims[3]), grid);
        let frame = &frames.data[e.image * len..(e.image + 1) * len];
        let op = super::operators::Operator::Blur;
        data.extend(op.fill_with(frame, &blurs[e.image], &region, (dims[2], dims[3]), 0));
    }
    Tensor::from_vec([chunk.len(), dims[1], dims[2], dims[3]], data)
}

impl PixelTally {
    pub fn new(reasons: usize, cells: usize, deletion_steps: usize, share: f64) -> Self {
        let steps = deletion_steps.clamp(1, cells.max(1));
        let deletion = Deletion {
            attention_curve: vec![0.0; steps + 1],
            random_curve: vec![0.0; steps + 1],
            ..Default::default()
        };
        PixelTally {
            frames: Vec::new(),
            cells,
            share,
            steps,
            masked: vec![Removal::default(); reasons],
            random: vec![Removal::default(); reasons],
            blurred: vec![Removal::default(); reasons],
            blurred_random: vec![Removal::default(); reasons],
            deletion: vec![deletion; reasons],
        }
    }

    /// The cells removed at each point of a deletion curve after the first.
    fn deletion_counts(&self) -> Vec<usize> {
        (1..=self.steps).map(|i| ((i * self.cells) as f64 / self.steps as f64).round() as usize).collect()
    }

    /// Runs every pixel intervention for the generated reasons of one batch of frames
    /// ([B, 3, H, W], normalized; the first is frame `first` of the audited set): each
    /// reason's plan, its variants queued (each reason keeps its own places in the
    /// queues), the queues run in batches, then each reason tallied from its places.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        frames: &Tensor<f32>,
        sentences: &[Sentence],
        reasons: &[Vec<GeneratedReason>],
        first: usize,
        cfg: &AuditConfig,
    ) -> Result<Vec<Vec<PixelOutcome>>> {
        let plans: Vec<Vec<Plan>> = reasons
            .iter()
            .enumerate()
            .map(|(b, rs)| {
                rs.iter().enumerate().map(|(j, r)| plan(r, cfg.mask_share, cfg.seed, first + b, j)).collect()
            })
            .collect();
        let counts = self.deletion_counts();
        let queue = Queue::of(&plans, &counts);
        let grid = model.cfg.feature_size();
        let run = |store: &mut ParamStore<f32>, variants: &[CellEdit], redecode: bool, blurred: bool| {
            let blurs = blurred.then(|| super::operators::blurred_frames(frames));
            run_variants(
                model,
                store,
                vocab,
                variants,
                cfg.batch,
                redecode,
                |chunk| Ok(edited_frames(frames, grid, chunk, blurs.as_deref())),
                |v| sentences[v.image].tokens.clone(),
            )
        };
        // Masked and random cells, grey and blurred: decoded again and scored. The
        // deletion curves: scored only.
        let runs = PixelRuns {
            removed: run(store, &queue.removal, true, false)?,
            blurred: run(store, &queue.removal, true, true)?,
            deleted: run(store, &queue.deletion, false, false)?,
        };
        let mut outcomes = Vec::with_capacity(reasons.len());
        for (b, rs) in reasons.iter().enumerate() {
            let places = rs.iter().zip(&plans[b]).zip(&queue.places[b]);
            outcomes.push(places.map(|((r, p), at)| self.tally(r, p, at, &runs, &counts, first + b)).collect());
        }
        Ok(outcomes)
    }

    /// Adds one reason's outcomes (its variants at `at` in `runs`) to the tallies of its
    /// class and of its frame.
    fn tally(
        &mut self,
        r: &GeneratedReason,
        p: &Plan,
        at: &Places,
        runs: &PixelRuns,
        counts: &[usize],
        frame: usize,
    ) -> PixelOutcome {
        let gone = |run: &Run| run.decoded.as_ref().is_some_and(|e| !e.reasons[r.reason]);
        let lp = |run: &Run| run.log_prob(&r.span);
        let (m, x) = (&runs.removed[at.masked], &runs.removed[at.random]);
        let (bm, bx) = (&runs.blurred[at.masked], &runs.blurred[at.random]);
        for (tally, run) in [
            (&mut self.masked[r.reason], m),
            (&mut self.random[r.reason], x),
            (&mut self.blurred[r.reason], bm),
            (&mut self.blurred_random[r.reason], bx),
        ] {
            tally.count += 1;
            tally.removed += gone(run) as usize;
            tally.drop += r.log_prob - lp(run);
            tally.cells += p.top;
        }
        let curve = |runs: &[Run]| -> Vec<f64> {
            std::iter::once(r.log_prob.exp()).chain(runs.iter().map(|run| lp(run).exp())).collect()
        };
        let attention_curve = curve(&runs.deleted[at.attention_deletion.clone()]);
        let random_curve = curve(&runs.deleted[at.random_deletion.clone()]);
        let (a_auc, r_auc) = self.add_deletion(r.reason, counts, &attention_curve, &random_curve);
        if self.frames.len() <= frame {
            self.frames.resize(frame + 1, FrameSums::default());
        }
        let f = &mut self.frames[frame];
        f.count += 1.0;
        f.masked_removed += gone(m) as u8 as f64;
        f.random_removed += gone(x) as u8 as f64;
        f.blurred_removed += gone(bm) as u8 as f64;
        f.blurred_random_removed += gone(bx) as u8 as f64;
        f.attention_auc += a_auc;
        f.random_auc += r_auc;
        PixelOutcome {
            attended: p.attention_order[..p.top].to_vec(),
            removed_masked: gone(m),
            removed_random: gone(x),
            log_prob_masked: lp(m),
        }
    }

    /// Adds one reason's deletion curves; returns their areas.
    fn add_deletion(&mut self, reason: usize, counts: &[usize], attention: &[f64], random: &[f64]) -> (f64, f64) {
        let x: Vec<f64> = std::iter::once(0.0).chain(counts.iter().map(|&n| n as f64 / self.cells as f64)).collect();
        let auc = |p: &[f64]| auc(&x, p);
        let t = &mut self.deletion[reason];
        t.count += 1;
        t.attention_auc += auc(attention);
        t.random_auc += auc(random);
        t.attention_curve.iter_mut().zip(attention).for_each(|(s, v)| *s += v);
        t.random_curve.iter_mut().zip(random).for_each(|(s, v)| *s += v);
        (auc(attention), auc(random))
    }

    /// A rate over the generated reasons, its 95 % interval with frames resampled.
    fn ci(&self, b: &Bootstrap, num: fn(&FrameSums) -> f64) -> Option<[f64; 2]> {
        let n: Vec<f64> = self.frames.iter().map(num).collect();
        let d: Vec<f64> = self.frames.iter().map(|f| f.count).collect();
        b.ratio_ci95(&n, &d)
    }

    /// The masked and the random cells' figures, grey (`blurred` false) or blurred.
    pub fn figures(&self, names: &[String], b: &Bootstrap, blurred: bool) -> (PixelFigures, PixelFigures) {
        let figures = |tallies: &[Removal], removed_ci95| {
            let all = tallies.iter().fold(Removal::default(), |a, t| Removal {
                count: a.count + t.count,
                removed: a.removed + t.removed,
                drop: a.drop + t.drop,
                cells: a.cells + t.cells,
            });
            let per = |t: &Removal| PixelReasonFigures {
                count: t.count,
                removed: t.removed as f64 / t.count.max(1) as f64,
                log_prob_drop: t.drop / t.count.max(1) as f64,
            };
            PixelFigures {
                attention_share: self.share,
                count: all.count,
                removed: per(&all).removed,
                removed_ci95,
                log_prob_drop: per(&all).log_prob_drop,
                mean_cells: all.cells as f64 / all.count.max(1) as f64,
                per_reason: names.iter().cloned().zip(tallies.iter().map(per)).collect(),
            }
        };
        match blurred {
            false => (
                figures(&self.masked, self.ci(b, |f| f.masked_removed)),
                figures(&self.random, self.ci(b, |f| f.random_removed)),
            ),
            true => (
                figures(&self.blurred, self.ci(b, |f| f.blurred_removed)),
                figures(&self.blurred_random, self.ci(b, |f| f.blurred_random_removed)),
            ),
        }
    }

    pub fn deletion(&self, names: &[String], b: &Bootstrap) -> DeletionFigures {
        let count: usize = self.deletion.iter().map(|t| t.count).sum();
        let mean = |f: &dyn Fn(&Deletion) -> f64| self.deletion.iter().map(f).sum::<f64>() / count.max(1) as f64;
        let curve = |f: &dyn Fn(&Deletion) -> &Vec<f64>| -> Vec<f64> {
            (0..=self.steps).map(|i| self.deletion.iter().map(|t| f(t)[i]).sum::<f64>() / count.max(1) as f64).collect()
        };
        DeletionFigures {
            count,
            fractions: std::iter::once(0.0)
                .chain(self.deletion_counts().iter().map(|&n| n as f64 / self.cells as f64))
                .collect(),
            attention_curve: curve(&|t| &t.attention_curve),
            random_curve: curve(&|t| &t.random_curve),
            attention_auc: mean(&|t| t.attention_auc),
            attention_auc_ci95: self.ci(b, |f| f.attention_auc),
            random_auc: mean(&|t| t.random_auc),
            random_auc_ci95: self.ci(b, |f| f.random_auc),
            per_reason: names
                .iter()
                .zip(&self.deletion)
                .map(|(n, t)| {
                    let c = t.count.max(1) as f64;
                    let f = DeletionReasonFigures {
                        count: t.count,
                        attention_auc: t.attention_auc / c,
                        random_auc: t.random_auc / c,
                    };
                    (n.clone(), f)
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests;
