//! Composite checks through the tape: the blocks and models the encoder and decoder are
//! made of, with every parameter's gradient checked.

use super::{uniform, Case, CheckKind};
use crate::models::{Decoder, DecoderConfig, InitState};
use crate::nn::blocks::ConvBnAct;
use crate::nn::{Bottleneck, InvertedResidual, LstmCell};
use crate::ops::Conv2dConfig;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;

pub fn checks() -> Vec<CheckKind> {
    vec![
        CheckKind { name: "bottleneck (identity, stride 1)", generate: bottleneck_identity },
        CheckKind { name: "bottleneck (downsample, stride 1)", generate: bottleneck_downsample },
        CheckKind { name: "bottleneck (downsample, stride 2)", generate: bottleneck_stride2 },
        CheckKind { name: "inverted residual (expand 1)", generate: inverted_expand1 },
        CheckKind { name: "inverted residual (expand 6, residual)", generate: inverted_residual },
        CheckKind { name: "inverted residual (expand 6, stride 2)", generate: inverted_stride2 },
        CheckKind { name: "LSTM step", generate: lstm_step },
        CheckKind { name: "attention step (gated)", generate: attention_step },
        CheckKind { name: "decoder unrolled step by step", generate: decoder_unrolled },
        CheckKind { name: "decoder teacher-forced op, all outputs", generate: decoder_teacher_forced },
        CheckKind { name: "encoder + decoder + cross-entropy", generate: full_model },
        CheckKind { name: "attribution objective w.r.t. features (Grad-CAM)", generate: attribution_features },
        CheckKind {
            name: "attribution objective w.r.t. the frame, eval encoder (input × gradient, IG)",
            generate: attribution_frame,
        },
    ]
}

/// Batchnorm layers start at γ = 1, β = 0; a check wants general values.
fn randomize_batchnorm(store: &mut ParamStore<f64>, rng: &mut Rng) {
    let prefixes: Vec<String> =
        store.entries().iter().filter_map(|e| e.name.strip_suffix(".running_mean").map(str::to_string)).collect();
    for p in prefixes {
        for (suffix, lo, hi) in [("weight", 0.5, 1.5), ("bias", -0.5, 0.5)] {
            let id = store.id(&format!("{p}.{suffix}")).expect("batchnorm has weight and bias");
            for v in &mut store.value_mut(id).data {
                *v = rng.uniform(lo, hi);
            }
        }
    }
}

fn bottleneck_case(rng: &mut Rng, in_c: usize, planes: usize, stride: usize) -> Case {
    let mut store = ParamStore::new();
    let block = Bottleneck::new(&mut store, "layer1.0", in_c, planes, stride, rng);
    randomize_batchnorm(&mut store, rng);
    let (n, h, w) = (2, rng.range(3, 5), rng.range(3, 5));
    let x = uniform(&[n, in_c, h, w], 1.0, rng);
    let config = format!("x [{n}, {in_c}, {h}, {w}] planes {planes} stride {stride}, BN training");
    Case { config, store, inputs: vec![x], build: Box::new(move |t, v| block.forward(t, v[0], true)) }
}

// At least two channels into every convolution that feeds a batchnorm: with one, BN(w·x)
// does not depend on w at all (it normalizes the scale away), the true gradient is ~eps,
// and a relative error of it measures only rounding.

fn bottleneck_identity(rng: &mut Rng) -> Case {
    let planes = rng.range(2, 3);
    bottleneck_case(rng, planes * Bottleneck::EXPANSION, planes, 1)
}

/// Input channels that differ from planes · 4, so the block needs its downsample.
fn other_channels(rng: &mut Rng, planes: usize) -> usize {
    let c = rng.range(2, 9);
    if c == planes * Bottleneck::EXPANSION {
        c + 1
    } else {
        c
    }
}

fn bottleneck_downsample(rng: &mut Rng) -> Case {
    let planes = rng.range(2, 3);
    let in_c = other_channels(rng, planes);
    bottleneck_case(rng, in_c, planes, 1)
}

fn bottleneck_stride2(rng: &mut Rng) -> Case {
    let planes = rng.range(2, 3);
    let in_c = other_channels(rng, planes);
    bottleneck_case(rng, in_c, planes, 2)
}

fn inverted_case(rng: &mut Rng, in_c: usize, out_c: usize, stride: usize, expand: usize) -> Case {
    let mut store = ParamStore::new();
    let block = InvertedResidual::new(&mut store, "features.2", in_c, out_c, stride, expand, rng);
    randomize_batchnorm(&mut store, rng);
    let (n, h, w) = (2, rng.range(3, 5), rng.range(3, 5));
    // Inputs of a few units, so ReLU6's upper kink at 6 is reached too.
    let x = uniform(&[n, in_c, h, w], 3.0, rng);
    let residual = block.use_residual;
    let config =
        format!("x [{n}, {in_c}, {h}, {w}] → {out_c} stride {stride} expand {expand} residual {residual}, BN training");
    Case { config, store, inputs: vec![x], build: Box::new(move |t, v| block.forward(t, v[0], true)) }
}

fn inverted_expand1(rng: &mut Rng) -> Case {
    let (c, out) = (rng.range(2, 3), rng.range(1, 3));
    inverted_case(rng, c, out, 1, 1)
}

fn inverted_residual(rng: &mut Rng) -> Case {
    let c = rng.range(2, 3);
    inverted_case(rng, c, c, 1, 6)
}

fn inverted_stride2(rng: &mut Rng) -> Case {
    let (c, out) = (rng.range(2, 3), rng.range(1, 3));
    inverted_case(rng, c, out, 2, 6)
}

fn lstm_step(rng: &mut Rng) -> Case {
    let (b, i, h) = (rng.range(1, 3), rng.range(2, 5), rng.range(2, 4));
    let mut store = ParamStore::new();
    let cell = LstmCell::new(&mut store, "lstm", i, h, rng);
    let inputs = vec![uniform(&[b, i], 1.0, rng), uniform(&[b, h], 1.0, rng), uniform(&[b, h], 1.0, rng)];
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let (h1, c1) = cell.forward(t, v[0], v[1], v[2]);
        t.concat(&[h1, c1], 1)
    };
    Case { config: format!("B {b} I {i} H {h}"), store, inputs, build: Box::new(build) }
}

fn small_decoder(store: &mut ParamStore<f64>, rng: &mut Rng, gate: bool) -> Decoder {
    small_decoder_of(store, rng, gate, InitState::Mean)
}

fn small_decoder_of(store: &mut ParamStore<f64>, rng: &mut Rng, gate: bool, init_state: InitState) -> Decoder {
    let cfg = DecoderConfig {
        feature_dim: rng.range(2, 5),
        hidden: rng.range(2, 4),
        embed: rng.range(2, 3),
        vocab: rng.range(3, 6),
        gate,
        init_state,
    };
    Decoder::new(store, "decoder", cfg, rng)
}

fn attention_step(rng: &mut Rng) -> Case {
    let mut store = ParamStore::new();
    let dec = small_decoder(&mut store, rng, true);
    let (b, s) = (rng.range(1, 3), rng.range(2, 6));
    let x = uniform(&[b, s, dec.cfg.feature_dim], 1.0, rng);
    let config = format!("B {b} S {s} f {} d {}: proj, init_h, attention, gate", dec.cfg.feature_dim, dec.cfg.hidden);
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let state = dec.start(t, v[0]);
        let (ctx, alpha) = t.attention(state.regions, state.h);
        let gate = dec.gate.as_ref().expect("built with a gate");
        let z = gate.forward(t, state.h);
        let g = t.sigmoid(z);
        let gated = t.mul(g, ctx);
        t.concat(&[gated, alpha], 1)
    };
    Case { config, store, inputs: vec![x], build: Box::new(build) }
}

/// Random word sequences for teacher forcing: inputs[t] and targets[t] for B images,
/// the last target of the first image set to the ignore index (padding).
fn word_sequences(rng: &mut Rng, b: usize, steps: usize, vocab: usize) -> (Vec<Vec<usize>>, Vec<Vec<i64>>) {
    let words: Vec<Vec<usize>> = (0..=steps).map(|_| (0..b).map(|_| rng.range(0, vocab - 1)).collect()).collect();
    let inputs = words[..steps].to_vec();
    let mut targets: Vec<Vec<i64>> = words[1..].iter().map(|w| w.iter().map(|&x| x as i64).collect()).collect();
    targets[steps - 1][0] = -100;
    (inputs, targets)
}

/// A small decoder (gate on or off at random) with regions [B, S, f] and word sequences.
struct DecoderSetup {
    store: ParamStore<f64>,
    dec: Decoder,
    gate: bool,
    b: usize,
    s: usize,
    steps: usize,
    inputs: Vec<Vec<usize>>,
    targets: Vec<Vec<i64>>,
    x: Tensor<f64>,
}

fn decoder_setup(rng: &mut Rng) -> DecoderSetup {
    let gate = rng.range(0, 1) == 1;
    // Every third case starts from h_0 = c_0 = 0 (`--init-state zeros`).
    let init_state = if rng.range(0, 2) == 0 { InitState::Zeros } else { InitState::Mean };
    let mut store = ParamStore::new();
    let dec = small_decoder_of(&mut store, rng, gate, init_state);
    let (b, s, steps) = (rng.range(1, 3), rng.range(2, 5), rng.range(2, 4));
    let (inputs, targets) = word_sequences(rng, b, steps, dec.cfg.vocab);
    let x = uniform(&[b, s, dec.cfg.feature_dim], 1.0, rng);
    DecoderSetup { store, dec, gate, b, s, steps, inputs, targets, x }
}

fn decoder_unrolled(rng: &mut Rng) -> Case {
    let DecoderSetup { store, dec, gate, b, s, steps, inputs, targets, x } = decoder_setup(rng);
    let config = format!(
        "B {b} S {s} T {steps} vocab {} gate {gate} init {:?}, loss = mean cross-entropy",
        dec.cfg.vocab, dec.cfg.init_state
    );
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let out = dec.teacher_forcing_reference(t, v[0], &inputs);
        dec.loss(t, &out, &targets, -100)
    };
    Case { config, store, inputs: vec![x], build: Box::new(build) }
}

/// Attention targets [T, B, S] for the decoder checks: every other word supervised, each
/// supervised row a random distribution over the regions.
fn supervision_targets(rng: &mut Rng, steps: usize, b: usize, s: usize) -> Tensor<f64> {
    let mut beta = vec![0.0; steps * b * s];
    for (k, row) in beta.chunks_exact_mut(s).enumerate() {
        if k % 2 == 0 {
            row.iter_mut().for_each(|v| *v = rng.uniform(0.1, 1.0));
            let total: f64 = row.iter().sum();
            row.iter_mut().for_each(|v| *v /= total);
        }
    }
    Tensor::from_vec([steps, b, s], beta)
}

/// The one-op decoder with a gradient arriving at every one of its outputs: the loss
/// (logits), the attention penalty and supervision (alpha), and Σ R ⊙ value with fixed random R for
/// every step's h, c, context and gate.
fn decoder_teacher_forced(rng: &mut Rng) -> Case {
    let DecoderSetup { store, dec, gate, b, s, steps, inputs, targets, x } = decoder_setup(rng);
    let d = dec.cfg.hidden;
    let weights: Vec<_> = (0..4 * steps).map(|_| uniform(&[b, d], 1.0, rng)).collect();
    let beta = supervision_targets(rng, steps, b, s);
    let config = format!(
        "B {b} S {s} T {steps} vocab {} gate {gate} init {:?}, loss = cross-entropy + penalty + supervision + Σ R ⊙ (h, c, context, gate)",
        dec.cfg.vocab, dec.cfg.init_state
    );
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let out = dec.teacher_forcing(t, v[0], &inputs);
        let mut loss = dec.loss(t, &out, &targets, -100);
        let alphas: Vec<Var> = out.iter().map(|s| s.alpha).collect();
        let penalty = t.attention_penalty(&alphas, 0.7);
        let shape = t.shape(loss).clone();
        let penalty = t.reshape(penalty, shape.clone());
        loss = t.add(loss, penalty);
        let supervision = t.attention_supervision(&alphas, beta.clone(), 0.4);
        let supervision = t.reshape(supervision, shape.clone());
        loss = t.add(loss, supervision);
        for (k, step) in out.iter().enumerate() {
            for (j, value) in [Some(step.h), Some(step.c), Some(step.context), step.gate].into_iter().enumerate() {
                let Some(value) = value else { continue };
                let r = t.input(weights[4 * k + j].clone());
                let weighted = t.mul(value, r);
                let rows = t.mean(weighted, 1);
                let term = t.mean(rows, 0);
                let term = t.reshape(term, shape.clone());
                loss = t.add(loss, term);
            }
        }
        loss
    };
    Case { config, store, inputs: vec![x], build: Box::new(build) }
}

fn full_model(rng: &mut Rng) -> Case {
    let mut store = ParamStore::new();
    let stem = ConvBnAct::new(
        &mut store,
        "encoder.features.0.0",
        "encoder.features.0.1",
        3,
        4,
        3,
        Conv2dConfig::new(2, 1),
        true,
        rng,
    );
    let block = InvertedResidual::new(&mut store, "encoder.features.1", 4, 4, 1, 6, rng);
    randomize_batchnorm(&mut store, rng);
    let gate = rng.range(0, 1) == 1;
    let cfg = DecoderConfig { feature_dim: 4, hidden: 3, embed: 2, vocab: 5, gate, init_state: Default::default() };
    let dec = Decoder::new(&mut store, "decoder", cfg, rng);
    let (b, steps) = (2, 3);
    let (inputs, targets) = word_sequences(rng, b, steps, cfg.vocab);
    let image = uniform(&[b, 3, 8, 10], 2.0, rng);
    let config = format!("image [{b}, 3, 8, 10] → conv-bn-relu6 s2 → inverted residual → maxpool → [{b}, 6, 4] → decoder T {steps} gate {gate}");
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let x = stem.forward(t, v[0], true);
        let x = block.forward(t, x, true);
        let x = t.maxpool2d(x, 2, 2, 0); // [B, 4, 2, 3]
        let s = t.shape(x).clone();
        let (c, hw) = (s.dim(1), s.dim(2) * s.dim(3));
        let x = t.reshape(x, [s.dim(0), c, hw]);
        let regions = t.transpose(x); // [B, S, f]
        let out = dec.teacher_forcing(t, regions, &inputs);
        dec.loss(t, &out, &targets, -100)
    };
    Case { config, store, inputs: vec![image], build: Box::new(build) }
}

/// Targets for the attribution checks: each row a random sentence of T words and a
/// random nonempty subset of its positions (the words whose Σ log p is explained).
fn attribution_targets(rng: &mut Rng, rows: usize, steps: usize, vocab: usize) -> Vec<crate::attribution::Target> {
    (0..rows)
        .map(|frame| {
            let tokens: Vec<usize> = (0..steps).map(|_| rng.range(0, vocab - 1)).collect();
            let mut words: Vec<usize> = (0..steps).filter(|_| rng.range(0, 1) == 1).collect();
            if words.is_empty() {
                words.push(rng.range(0, steps - 1));
            }
            crate::attribution::Target { frame, tokens, words }
        })
        .collect()
}

/// y = Σ log p of chosen words, teacher-forced, as `attribution` computes it: its gradient
/// with respect to the features is the one Grad-CAM weighs the feature map with.
fn attribution_features(rng: &mut Rng) -> Case {
    let DecoderSetup { store, dec, gate, b, s, steps, x, .. } = decoder_setup(rng);
    let targets = attribution_targets(rng, b, steps, dec.cfg.vocab);
    let config = format!(
        "B {b} S {s} T {steps} vocab {} gate {gate} init {:?}, y = Σ log p of chosen words",
        dec.cfg.vocab, dec.cfg.init_state
    );
    let build =
        move |t: &mut Tape<'_, f64>, v: &[Var]| crate::attribution::words_log_prob(&dec, t, v[0], &targets, 1, 0);
    Case { config, store, inputs: vec![x], build: Box::new(build) }
}

/// The same y from the frame, through an encoder block in eval mode (running statistics),
/// as input × gradient and integrated gradients differentiate it.
fn attribution_frame(rng: &mut Rng) -> Case {
    let mut store = ParamStore::new();
    let stem = ConvBnAct::new(
        &mut store,
        "encoder.features.0.0",
        "encoder.features.0.1",
        3,
        4,
        3,
        Conv2dConfig::new(2, 1),
        true,
        rng,
    );
    let block = InvertedResidual::new(&mut store, "encoder.features.1", 4, 4, 1, 6, rng);
    randomize_batchnorm(&mut store, rng);
    randomize_running_statistics(&mut store, rng);
    let gate = rng.range(0, 1) == 1;
    let cfg = DecoderConfig { feature_dim: 4, hidden: 3, embed: 2, vocab: 5, gate, init_state: Default::default() };
    let dec = Decoder::new(&mut store, "decoder", cfg, rng);
    let (b, steps) = (2, 3);
    let targets = attribution_targets(rng, b, steps, cfg.vocab);
    let image = uniform(&[b, 3, 6, 8], 2.0, rng);
    let config = format!("image [{b}, 3, 6, 8] → conv-bn-relu6 s2 → inverted residual (eval) → [{b}, 12, 4] → decoder T {steps} gate {gate}, y = Σ log p of chosen words");
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let x = stem.forward(t, v[0], false);
        let x = block.forward(t, x, false); // [B, 4, 3, 4]
        let s = t.shape(x).clone();
        let x = t.reshape(x, [s.dim(0), s.dim(1), s.dim(2) * s.dim(3)]);
        let regions = t.transpose(x); // [B, S, f]
        crate::attribution::words_log_prob(&dec, t, regions, &targets, 1, 0)
    };
    Case { config, store, inputs: vec![image], build: Box::new(build) }
}

/// Running statistics away from their initial 0 and 1, as a trained model's are.
fn randomize_running_statistics(store: &mut ParamStore<f64>, rng: &mut Rng) {
    for e in store.entries_mut() {
        let (lo, hi) = match e.name.rsplit('.').next() {
            Some("running_mean") => (-0.5, 0.5),
            Some("running_var") => (0.5, 2.0),
            _ => continue,
        };
        e.value.data.iter_mut().for_each(|v| *v = rng.uniform(lo, hi));
    }
}
