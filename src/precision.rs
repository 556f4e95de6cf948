//! Single precision against double on one checkpoint and one image (`ria trace --f64`).
//!
//! The kernels are generic over f32 and f64; a model runs in f32. This runs the same
//! checkpoint (its f32 values are exact in f64) on the same pixels twice, once per
//! precision, with every named value kept (`Tape::start_trace`), and reports for each
//! name both runs share the relative difference
//!
//!   e = ‖x₃₂ − x₆₄‖∞ / ‖x₆₄‖∞,
//!
//! the f64 run standing for the exact value (its own rounding is ~10⁹ times smaller).
//! The growth of a value is e divided by the e of the value before it in the order the
//! model computed them: where it is large, that step loses accuracy.
//!
//! Both runs decode greedily; if single precision picks another word at some step, the
//! values after it describe different sentences, so only the steps before the first
//! differing word are compared (and the report says where it diverged).

use crate::describe::DescribeOptions;
use crate::error::Result;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tape::Tape;
use crate::tensor::Tensor;
use crate::Float;
use serde::Serialize;

/// Relative differences below this (a thousandth of f32's rounding unit) are exact for
/// the purpose of growth.
const MEANINGFUL: f64 = 1e-10;

#[derive(Clone, Debug, Serialize)]
pub struct PrecisionRow {
    pub name: String,
    pub shape: Vec<usize>,
    /// ‖x₃₂ − x₆₄‖∞ / ‖x₆₄‖∞.
    pub relative: f64,
    /// ‖x₃₂ − x₆₄‖∞.
    pub absolute: f64,
    /// ‖x₆₄‖∞.
    pub scale: f64,
    /// `relative` over the previous row's (None for the first, or after a row whose
    /// relative difference is under 1e-10).
    pub growth: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PrecisionReport {
    pub sentence_f32: Vec<usize>,
    pub sentence_f64: Vec<usize>,
    /// The first decoding step whose word differs (None: the same sentence).
    pub diverged_at: Option<usize>,
    pub rows: Vec<PrecisionRow>,
}

impl PrecisionReport {
    /// The row with the largest growth.
    pub fn largest_growth(&self) -> Option<&PrecisionRow> {
        self.rows.iter().filter(|r| r.growth.is_some()).max_by(|a, b| a.growth.unwrap().total_cmp(&b.growth.unwrap()))
    }
    pub fn row(&self, name: &str) -> Option<&PrecisionRow> {
        self.rows.iter().find(|r| r.name == name)
    }
}

/// Named values in the order they were computed, as f64.
type Trace = Vec<(String, Tensor<f64>)>;

/// One run's sentence and named values.
fn traced<T: Float>(
    model: &RiaModel,
    store: &mut ParamStore<T>,
    pixels: &Tensor<f32>,
    opts: &DescribeOptions,
) -> Result<(Vec<usize>, Trace)> {
    let vocab = model.vocabulary()?;
    let mut tape = Tape::inference(store);
    tape.start_trace();
    let x = tape.input(pixels.cast());
    tape.tag(x, || "input".into());
    let sentence = model.describe(&mut tape, x, &vocab, opts).remove(0).sentence.tokens;
    let values = tape.take_trace().into_iter().map(|(n, t)| (n, t.cast())).collect();
    Ok((sentence, values))
}

/// The decoder's run on given region features [1, S, f]: its sentence and named values.
fn traced_decoder<T: Float>(
    model: &RiaModel,
    store: &mut ParamStore<T>,
    features: Tensor<T>,
    opts: &DescribeOptions,
) -> Result<(Vec<usize>, Trace)> {
    let vocab = model.vocabulary()?;
    let mut tape = Tape::inference(store);
    tape.start_trace();
    let x = tape.input(features);
    tape.tag(x, || "encoder.features".into());
    let sentence = model.describe_features(&mut tape, x, &vocab, opts).remove(0).sentence.tokens;
    let values = tape.take_trace().into_iter().map(|(n, t)| (n, t.cast())).collect();
    Ok((sentence, values))
}

/// The encoder's features of `pixels` in f64.
pub fn features_f64(model: &RiaModel, store64: &mut ParamStore<f64>, pixels: &Tensor<f32>) -> Tensor<f64> {
    let mut tape = Tape::inference(store64);
    let x = tape.input(pixels.cast());
    let f = model.encoder.features(&mut tape, x, false);
    tape.value(f).clone()
}

/// The step a traced name belongs to (`decoder.step7.attention` → 7).
fn step_of(name: &str) -> Option<usize> {
    let rest = name.strip_prefix("decoder.step")?;
    rest.split('.').next()?.parse().ok()
}

/// Runs `pixels` [1, 3, H, W] through the checkpoint in f32 (`store32`) and in f64
/// (`store64`, the same values) and compares every named value.
pub fn compare(
    model: &RiaModel,
    store32: &mut ParamStore<f32>,
    store64: &mut ParamStore<f64>,
    pixels: &Tensor<f32>,
    opts: &DescribeOptions,
) -> Result<PrecisionReport> {
    let (sentence_f32, single) = traced(model, store32, pixels, opts)?;
    let (sentence_f64, double) = traced(model, store64, pixels, opts)?;
    Ok(report(sentence_f32, sentence_f64, &single, &double))
}

/// The decoder alone: both precisions read the same region features, `features` [1, S, f]
/// in f64 and those values rounded to f32, so the differences are the decoder's own.
pub fn compare_decoder(
    model: &RiaModel,
    store32: &mut ParamStore<f32>,
    store64: &mut ParamStore<f64>,
    features: &Tensor<f64>,
    opts: &DescribeOptions,
) -> Result<PrecisionReport> {
    let (sentence_f32, single) = traced_decoder(model, store32, features.cast(), opts)?;
    let (sentence_f64, double) = traced_decoder(model, store64, features.clone(), opts)?;
    Ok(report(sentence_f32, sentence_f64, &single, &double))
}

fn report(sentence_f32: Vec<usize>, sentence_f64: Vec<usize>, single: &Trace, double: &Trace) -> PrecisionReport {
    let diverged_at =
        (0..sentence_f32.len().max(sentence_f64.len())).find(|&t| sentence_f32.get(t) != sentence_f64.get(t));
    let mut rows: Vec<PrecisionRow> = Vec::new();
    for (name, x32) in single {
        // A step's values are compared while both runs fed it the same words: the word
        // written at step t is the input of step t + 1.
        if let (Some(t), Some(d)) = (step_of(name), diverged_at) {
            if t > d {
                continue;
            }
        }
        let Some((_, x64)) = double.iter().find(|(n, _)| n == name) else { continue };
        if x64.shape != x32.shape {
            continue;
        }
        let absolute = x32.data.iter().zip(&x64.data).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let scale = x64.data.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let relative = if scale > 0.0 { absolute / scale } else { absolute };
        // Growth from a value that single precision got (nearly) exact says nothing.
        let growth = rows.last().filter(|p| p.relative > MEANINGFUL).map(|p| relative / p.relative);
        rows.push(PrecisionRow {
            name: name.clone(),
            shape: x32.shape.dims().to_vec(),
            relative,
            absolute,
            scale,
            growth,
        });
    }
    PrecisionReport { sentence_f32, sentence_f64, diverged_at, rows }
}
