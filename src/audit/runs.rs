//! Frames the audit changes, encoded and decoded again: a batch at a time, each frame
//! decoded greedily (when asked) and a given sentence scored on it, teacher-forced.

use crate::data::reasons::Vocabulary;
use crate::describe::{decode_config, DescribeOptions, Explanation};
use crate::error::Result;
use crate::models::decode::{score, Sentence};
use crate::models::{Attend, RiaModel};
use crate::params::ParamStore;
use crate::tape::Tape;
use crate::tensor::Tensor;

/// One changed frame's decoding: the sentence it now gets (when asked) and the given
/// sentence's scores and attention on it.
pub(crate) struct Run {
    pub decoded: Option<Explanation>,
    pub rescored: Sentence,
}

impl Run {
    /// Σ log p of the scored sentence's words in `span`.
    pub fn log_prob(&self, span: &std::ops::Range<usize>) -> f64 {
        self.rescored.log_probs[span.clone()].iter().sum()
    }
}

/// Runs `variants` through the model `batch` at a time: `frames` makes a chunk's
/// normalized frames [n, 3, H, W], `sentence` the tokens to score on each (without
/// `<SOS>`). Returns one run per variant, in order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_variants<V>(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    variants: &[V],
    batch: usize,
    redecode: bool,
    frames: impl Fn(&[V]) -> Result<Tensor<f32>>,
    sentence: impl Fn(&V) -> Vec<usize>,
) -> Result<Vec<Run>> {
    let mut runs = Vec::with_capacity(variants.len());
    for chunk in variants.chunks(batch.max(1)) {
        let images = frames(chunk)?;
        let mut tape = Tape::inference(store);
        let x = tape.input(images);
        let features = model.encoder.features(&mut tape, x, false);
        let decoded =
            redecode.then(|| model.describe_features(&mut tape, features, vocab, &DescribeOptions::default()));
        let tokens: Vec<Vec<usize>> = chunk.iter().map(&sentence).collect();
        let rescored = score(&model.decoder, &mut tape, features, &tokens, &decode_config(vocab, Attend::Model));
        let mut decoded = decoded.map(Vec::into_iter);
        for r in rescored {
            runs.push(Run { decoded: decoded.as_mut().and_then(Iterator::next), rescored: r });
        }
    }
    Ok(runs)
}

/// A frame with some of its grid's cells changed: removed (set to the frame's mean
/// colour, per channel) or, for insertion curves, kept while every other cell is.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CellEdit {
    pub image: usize,
    pub cells: Vec<usize>,
    /// Start from the mean-colour frame and put these cells back.
    pub insert: bool,
}

impl CellEdit {
    pub fn removed(image: usize, cells: Vec<usize>) -> Self {
        CellEdit { image, cells, insert: false }
    }
    pub fn inserted(image: usize, cells: Vec<usize>) -> Self {
        CellEdit { image, cells, insert: true }
    }
}

/// The edits' frames [n, 3, H, W] (from `frames`, [B, 3, H, W], normalized). A cell of
/// the h × w grid covers rows ⌊i·H/h⌋ … ⌊(i+1)·H/h⌋ and columns likewise (as
/// data/masks.rs lays cells); the mean colour is over the whole frame.
pub(crate) fn cell_edited_frames(frames: &Tensor<f32>, grid: (usize, usize), edits: &[CellEdit]) -> Tensor<f32> {
    let dims = frames.shape.dims();
    let (h, w) = (dims[2], dims[3]);
    let (gh, gw) = grid;
    let frame_len = 3 * h * w;
    let mut data = Vec::with_capacity(edits.len() * frame_len);
    for e in edits {
        let frame = &frames.data[e.image * frame_len..(e.image + 1) * frame_len];
        let mean: Vec<f32> = frame
            .chunks_exact(h * w)
            .map(|plane| (plane.iter().map(|&p| p as f64).sum::<f64>() / (h * w) as f64) as f32)
            .collect();
        let start = data.len();
        if e.insert {
            data.extend(mean.iter().flat_map(|&m| std::iter::repeat_n(m, h * w)));
        } else {
            data.extend_from_slice(frame);
        }
        let out = &mut data[start..];
        for &cell in &e.cells {
            let (gy, gx) = (cell / gw, cell % gw);
            let (y0, y1, x0, x1) = (gy * h / gh, (gy + 1) * h / gh, gx * w / gw, (gx + 1) * w / gw);
            for (c, &m) in mean.iter().enumerate() {
                for y in y0..y1 {
                    let row = (c * h + y) * w;
                    if e.insert {
                        out[row + x0..row + x1].copy_from_slice(&frame[row + x0..row + x1]);
                    } else {
                        out[row + x0..row + x1].fill(m);
                    }
                }
            }
        }
    }
    Tensor::from_vec([edits.len(), 3, h, w], data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_removed_cell_takes_its_frames_mean_colour_and_an_inserted_one_keeps_its_own() {
        // One 4×6 frame, three channels; a 2×3 grid of 2×2 cells.
        let data: Vec<f32> = (0..72).map(|i| (i % 24) as f32 + 100.0 * (i / 24) as f32).collect();
        let frames = Tensor::from_vec([1, 3, 4, 6], data.clone());
        let (h, w) = (4, 6);
        // Cell 4 is row 1, column 1: pixels y 2..4, x 2..4.
        let out = cell_edited_frames(&frames, (2, 3), &[CellEdit::removed(0, vec![4]), CellEdit::inserted(0, vec![4])]);
        for c in 0..3 {
            let mean = 11.5 + 100.0 * c as f32;
            for y in 0..h {
                for x in 0..w {
                    let i = (c * h + y) * w + x;
                    let inside = (2..4).contains(&y) && (2..4).contains(&x);
                    assert_eq!(out.data[i], if inside { mean } else { data[i] }, "removed: c {c} y {y} x {x}");
                    assert_eq!(out.data[72 + i], if inside { data[i] } else { mean }, "inserted: c {c} y {y} x {x}");
                }
            }
        }
    }

    #[test]
    fn an_edit_changes_its_own_frame_at_its_cells_row_and_column() {
        // Two 4×6 frames; frame 1's cell 3 of a 2×3 grid is row 1, column 0: y 2..4, x 0..2.
        let data: Vec<f32> = (0..144).map(|i| i as f32).collect();
        let frames = Tensor::from_vec([2, 3, 4, 6], data.clone());
        let out = cell_edited_frames(&frames, (2, 3), &[CellEdit::removed(1, vec![3])]);
        assert_eq!(out.shape.dims(), &[1, 3, 4, 6]);
        let frame1 = &data[72..];
        for c in 0..3 {
            let plane = &frame1[c * 24..(c + 1) * 24];
            let mean = plane.iter().sum::<f32>() / 24.0;
            for y in 0..4 {
                for x in 0..6 {
                    let i = (c * 4 + y) * 6 + x;
                    let inside = (2..4).contains(&y) && x < 2;
                    assert_eq!(out.data[i], if inside { mean } else { frame1[i] }, "c {c} y {y} x {x}");
                }
            }
        }
    }

    #[test]
    fn a_cell_in_the_last_row_of_a_three_row_grid_covers_that_row_alone() {
        // One 6×4 frame; a 3×2 grid of 2×2 cells. Cell 5 is row 2, column 1: y 4..6, x 2..4.
        let data: Vec<f32> = (0..72).map(|i| i as f32).collect();
        let frames = Tensor::from_vec([1, 3, 6, 4], data.clone());
        let out = cell_edited_frames(&frames, (3, 2), &[CellEdit::removed(0, vec![5])]);
        for c in 0..3 {
            let mean = 11.5 + 24.0 * c as f32;
            for y in 0..6 {
                for x in 0..4 {
                    let i = (c * 6 + y) * 4 + x;
                    let inside = y >= 4 && x >= 2;
                    assert_eq!(out.data[i], if inside { mean } else { data[i] }, "c {c} y {y} x {x}");
                }
            }
        }
    }

    /// Three variants in chunks of two: one run each, in order, each the sentence's scores
    /// on its own frame as one frame alone gets them, and (re-decoded) the greedy sentence.
    #[test]
    fn each_variant_is_run_on_its_own_frame_in_order_and_its_log_prob_sums_the_span() {
        let (model, mut store) = super::super::small_model("mobilenet_v2");
        let vocab = Vocabulary::new(crate::data::reasons::ReasonSet::Six);
        let mut rng = crate::rng::Rng::new(4);
        let len = 3 * 64 * 96;
        let frames: Vec<Vec<f32>> = (0..3).map(|_| (0..len).map(|_| rng.normal() as f32).collect()).collect();
        let sentence = |v: &usize| {
            let reasons: Vec<bool> = (0..6).map(|r| r == *v || r == 5).collect();
            let t = vocab.encode(&reasons);
            t[1..=t.iter().position(|&x| x == vocab.eos()).unwrap()].to_vec()
        };
        let variants = [0usize, 1, 2];
        let batch_of = |chunk: &[usize]| {
            let data = chunk.iter().flat_map(|&v| frames[v].iter().copied()).collect();
            Ok(Tensor::from_vec([chunk.len(), 3, 64, 96], data))
        };
        let runs = run_variants(&model, &mut store, &vocab, &variants, 2, true, batch_of, sentence).unwrap();
        assert_eq!(runs.len(), 3);
        for (v, run) in runs.iter().enumerate() {
            let alone = run_variants(&model, &mut store, &vocab, &[v], 1, true, batch_of, sentence).unwrap();
            let alone = &alone[0];
            assert_eq!(run.rescored.tokens, sentence(&v));
            for (a, b) in run.rescored.log_probs.iter().zip(&alone.rescored.log_probs) {
                assert!((a - b).abs() < 1e-4, "variant {v}: {a} alone {b}");
            }
            assert_eq!(run.decoded.as_ref().unwrap().sentence.tokens, alone.decoded.as_ref().unwrap().sentence.tokens);
            let lp = &run.rescored.log_probs;
            assert!(lp.iter().all(|&p| p < 0.0));
            assert_eq!(run.log_prob(&(1..3)), lp[1] + lp[2]);
            assert_eq!(run.log_prob(&(0..lp.len())), lp.iter().sum::<f64>());
        }
        // A sentence differs across the variants: their scores are their own.
        assert_ne!(runs[0].rescored.log_probs, runs[1].rescored.log_probs);
        let plain = run_variants(&model, &mut store, &vocab, &variants, 2, false, batch_of, sentence).unwrap();
        assert!(plain.iter().all(|r| r.decoded.is_none()));
    }
}
