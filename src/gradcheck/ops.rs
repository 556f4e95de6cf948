//! One case generator per op: each draws a random configuration (shapes, strides,
//! paddings, dilations, groups, batch sizes) and random inputs, off every kink.

use super::{distinct, off_kinks, uniform, Case, CheckKind};
use crate::ops::loss::Reduction;
use crate::ops::{BatchNormState, Conv2dConfig, LstmCellVars};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::activation::Activation;

pub fn checks() -> Vec<CheckKind> {
    vec![
        CheckKind { name: "matmul", generate: matmul },
        CheckKind { name: "matmul (batched)", generate: matmul_batched },
        CheckKind { name: "linear", generate: linear },
        CheckKind { name: "linear (weight stored [in, out])", generate: linear_transposed },
        CheckKind { name: "conv2d (im2col)", generate: conv2d },
        CheckKind { name: "conv2d (depthwise)", generate: conv2d_depthwise },
        CheckKind { name: "conv2d (depthwise 3×3, MobileNetV2's)", generate: conv2d_depthwise_3x3 },
        CheckKind { name: "batchnorm2d (train)", generate: batchnorm_train },
        CheckKind { name: "batchnorm2d (eval)", generate: batchnorm_eval },
        CheckKind { name: "batchnorm2d (train) + relu, one op", generate: batchnorm_relu },
        CheckKind { name: "batchnorm2d (train) + relu6, one op", generate: batchnorm_relu6 },
        CheckKind { name: "relu", generate: relu },
        CheckKind { name: "relu6", generate: relu6 },
        CheckKind { name: "sigmoid", generate: sigmoid },
        CheckKind { name: "tanh", generate: tanh },
        CheckKind { name: "add", generate: add },
        CheckKind { name: "mul", generate: mul },
        CheckKind { name: "add_relu", generate: add_relu },
        CheckKind { name: "attention penalty", generate: attention_penalty },
        CheckKind { name: "attention supervision", generate: attention_supervision },
        CheckKind { name: "scale", generate: scale },
        CheckKind { name: "maxpool2d", generate: maxpool2d },
        CheckKind { name: "global_avg_pool", generate: global_avg_pool },
        CheckKind { name: "mean (axis)", generate: mean_axis },
        CheckKind { name: "embedding", generate: embedding },
        CheckKind { name: "concat", generate: concat },
        CheckKind { name: "split", generate: split },
        CheckKind { name: "reshape + transpose", generate: reshape_transpose },
        CheckKind { name: "lstm_cell", generate: lstm_cell },
        CheckKind { name: "lstm_cell (weights stored transposed)", generate: lstm_cell_transposed },
        CheckKind { name: "softmax", generate: softmax },
        CheckKind { name: "attention", generate: attention },
        CheckKind { name: "cross_entropy", generate: cross_entropy },
        CheckKind { name: "dropout", generate: dropout },
    ]
}

/// A case whose values are all data inputs (the op's weights included), so the check
/// covers every argument's gradient.
fn inputs_only(
    config: String,
    inputs: Vec<Tensor<f64>>,
    build: impl Fn(&mut Tape<'_, f64>, &[Var]) -> Var + 'static,
) -> Case {
    Case { config, store: ParamStore::new(), inputs, build: Box::new(build) }
}

fn pick<T: Copy>(rng: &mut Rng, options: &[T]) -> T {
    options[rng.range(0, options.len() - 1)]
}

fn matmul(rng: &mut Rng) -> Case {
    let (m, n, k) = (rng.range(1, 6), rng.range(1, 6), rng.range(1, 6));
    let (ta, tb) = (rng.range(0, 1) == 1, rng.range(0, 1) == 1);
    let a = uniform(&if ta { [k, m] } else { [m, k] }, 1.0, rng);
    let b = uniform(&if tb { [n, k] } else { [k, n] }, 1.0, rng);
    inputs_only(format!("m {m} n {n} k {k} Aᵀ {ta} Bᵀ {tb}"), vec![a, b], move |t, v| t.matmul(v[0], v[1], ta, tb))
}

fn matmul_batched(rng: &mut Rng) -> Case {
    let (bs, m, n, k) = (rng.range(1, 3), rng.range(1, 5), rng.range(1, 5), rng.range(1, 5));
    let (ta, tb) = (rng.range(0, 1) == 1, rng.range(0, 1) == 1);
    let a = uniform(&if ta { [bs, k, m] } else { [bs, m, k] }, 1.0, rng);
    let b = uniform(&if tb { [bs, n, k] } else { [bs, k, n] }, 1.0, rng);
    inputs_only(format!("batch {bs} m {m} n {n} k {k} Aᵀ {ta} Bᵀ {tb}"), vec![a, b], move |t, v| {
        t.matmul(v[0], v[1], ta, tb)
    })
}

fn linear(rng: &mut Rng) -> Case {
    linear_case(rng, false)
}

fn linear_transposed(rng: &mut Rng) -> Case {
    linear_case(rng, true)
}

fn linear_case(rng: &mut Rng, transposed: bool) -> Case {
    let (i, o) = (rng.range(1, 6), rng.range(1, 6));
    let lead: Vec<usize> = (0..rng.range(1, 2)).map(|_| rng.range(1, 3)).collect();
    let bias = rng.range(0, 1) == 1;
    let mut xs = lead.clone();
    xs.push(i);
    let w = if transposed { [i, o] } else { [o, i] };
    let mut inputs = vec![uniform(&xs, 1.0, rng), uniform(&w, 1.0, rng)];
    if bias {
        inputs.push(uniform(&[o], 1.0, rng));
    }
    inputs_only(format!("x {xs:?} → {o}, bias {bias}"), inputs, move |t, v| {
        if transposed {
            t.linear_transposed(v[0], v[1], v.get(2).copied())
        } else {
            t.linear(v[0], v[1], v.get(2).copied())
        }
    })
}

/// A random convolution that fits its input: groups, dilation, stride and padding drawn
/// first, the input made large enough for the dilated kernel.
fn conv_config(rng: &mut Rng, depthwise: bool) -> (usize, usize, usize, usize, usize, usize, usize, Conv2dConfig) {
    let groups = if depthwise { rng.range(2, 4) } else { pick(rng, &[1, 1, 2, 3]) };
    let cin = if depthwise { groups } else { groups * rng.range(1, 2) };
    let cout = groups * rng.range(1, 2);
    let (kh, kw) = (rng.range(1, 3), rng.range(1, 3));
    let cfg = Conv2dConfig {
        stride: (rng.range(1, 3), rng.range(1, 3)),
        padding: (rng.range(0, 2), rng.range(0, 2)),
        dilation: (rng.range(1, 2), rng.range(1, 2)),
        groups,
    };
    let min_h = (cfg.dilation.0 * (kh - 1) + 1).saturating_sub(2 * cfg.padding.0).max(1);
    let min_w = (cfg.dilation.1 * (kw - 1) + 1).saturating_sub(2 * cfg.padding.1).max(1);
    let (h, w) = (min_h + rng.range(0, 4), min_w + rng.range(0, 4));
    (rng.range(1, 3), cin, cout, h, w, kh, kw, cfg)
}

fn conv_case(rng: &mut Rng, depthwise: bool) -> Case {
    let (n, cin, cout, h, w, kh, kw, cfg) = conv_config(rng, depthwise);
    let bias = rng.range(0, 1) == 1;
    let mut inputs = vec![uniform(&[n, cin, h, w], 1.0, rng), uniform(&[cout, cin / cfg.groups, kh, kw], 1.0, rng)];
    if bias {
        inputs.push(uniform(&[cout], 1.0, rng));
    }
    let config = format!(
        "N {n} C {cin}→{cout} {h}×{w} k {kh}×{kw} stride {:?} pad {:?} dil {:?} groups {} bias {bias}",
        cfg.stride, cfg.padding, cfg.dilation, cfg.groups
    );
    inputs_only(config, inputs, move |t, v| t.conv2d(v[0], v[1], v.get(2).copied(), cfg))
}

fn conv2d(rng: &mut Rng) -> Case {
    conv_case(rng, false)
}

fn conv2d_depthwise(rng: &mut Rng) -> Case {
    conv_case(rng, true)
}

/// The depthwise shape with its own kernels (MobileNetV2's: 3×3, padding 1, stride 1 or
/// 2), planes from 1×1 up, one or two output channels per input channel.
fn conv2d_depthwise_3x3(rng: &mut Rng) -> Case {
    let (n, cin, mult, h, w, s) =
        (rng.range(1, 2), rng.range(2, 3), rng.range(1, 2), rng.range(1, 7), rng.range(1, 9), rng.range(1, 2));
    let cfg = Conv2dConfig { stride: (s, s), padding: (1, 1), dilation: (1, 1), groups: cin };
    let bias = rng.range(0, 1) == 1;
    let mut inputs = vec![uniform(&[n, cin, h, w], 1.0, rng), uniform(&[cin * mult, 1, 3, 3], 1.0, rng)];
    if bias {
        inputs.push(uniform(&[cin * mult], 1.0, rng));
    }
    let config = format!("N {n} C {cin}→{} {h}×{w} k 3×3 stride {s} pad 1 bias {bias}", cin * mult);
    inputs_only(config, inputs, move |t, v| t.conv2d(v[0], v[1], v.get(2).copied(), cfg))
}

/// A batchnorm layer's store with random γ, β and running statistics.
fn bn_store(c: usize, rng: &mut Rng) -> (ParamStore<f64>, BatchNormState) {
    let mut store = ParamStore::new();
    store.add_parameter("bn.weight", uniform(&[c], 1.0, rng));
    store.add_parameter("bn.bias", uniform(&[c], 1.0, rng));
    let running_mean = store.add_buffer("bn.running_mean", uniform(&[c], 0.5, rng));
    let var = Tensor::from_vec([c], (0..c).map(|_| rng.uniform(0.5, 2.0)).collect());
    let running_var = store.add_buffer("bn.running_var", var);
    (store, BatchNormState { running_mean, running_var, num_batches_tracked: None, eps: 1e-5, momentum: 0.1 })
}

fn batchnorm(rng: &mut Rng, training: bool) -> Case {
    // At least four values per channel: with two close ones the batch variance is tiny and
    // the function so curved that finite differences lose their accuracy.
    let (n, c, h, w) = (rng.range(1, 3), rng.range(1, 4), rng.range(2, 4), rng.range(2, 4));
    let (store, state) = bn_store(c, rng);
    let x = uniform(&[n, c, h, w], 2.0, rng);
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let (g, b) = (t.param_named("bn.weight"), t.param_named("bn.bias"));
        t.batchnorm2d(v[0], g, b, &state, training)
    };
    Case { config: format!("x [{n}, {c}, {h}, {w}]"), store, inputs: vec![x], build: Box::new(build) }
}

fn batchnorm_train(rng: &mut Rng) -> Case {
    batchnorm(rng, true)
}

fn batchnorm_eval(rng: &mut Rng) -> Case {
    batchnorm(rng, false)
}

/// Training batchnorm and its activation as one op (`Tape::batchnorm2d_act`). β inside
/// the activation's open range (0.5–1.5 for ReLU, 0.5–5.5 for ReLU6), so values near
/// the mean pass in every channel, and for ReLU6 γ up to ±5, so that others clip at 6 as
/// well as at 0.
fn batchnorm_act(rng: &mut Rng, act: Activation) -> Case {
    let (n, c, h, w) = (rng.range(1, 3), rng.range(1, 4), rng.range(2, 4), rng.range(2, 4));
    let (mut store, state) = bn_store(c, rng);
    // γ ← γ · g, β ← β · b + shift (bn_store's are uniform in ±1).
    let (g, b, shift) = if act == Activation::Relu6 { (5.0, 2.5, 3.0) } else { (1.0, 0.5, 1.0) };
    let (weight, bias) = (store.id("bn.weight").expect("bn_store's"), store.id("bn.bias").expect("bn_store's"));
    store.value_mut(weight).data.iter_mut().for_each(|v| *v *= g);
    store.value_mut(bias).data.iter_mut().for_each(|v| *v = *v * b + shift);
    let x = uniform(&[n, c, h, w], 2.0, rng);
    let build = move |t: &mut Tape<'_, f64>, v: &[Var]| {
        let (g, b) = (t.param_named("bn.weight"), t.param_named("bn.bias"));
        t.batchnorm2d_act(v[0], g, b, &state, act)
    };
    Case { config: format!("x [{n}, {c}, {h}, {w}] {act:?}"), store, inputs: vec![x], build: Box::new(build) }
}

fn batchnorm_relu(rng: &mut Rng) -> Case {
    batchnorm_act(rng, Activation::Relu)
}

fn batchnorm_relu6(rng: &mut Rng) -> Case {
    batchnorm_act(rng, Activation::Relu6)
}

fn random_shape(rng: &mut Rng) -> Vec<usize> {
    (0..rng.range(1, 3)).map(|_| rng.range(1, 5)).collect()
}

fn relu(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    let x = off_kinks(&s, 2.0, &[0.0], 0.05, rng);
    inputs_only(format!("x {s:?}, |x| > 0.05"), vec![x], |t, v| t.relu(v[0]))
}

fn relu6(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    let x = off_kinks(&s, 8.0, &[0.0, 6.0], 0.05, rng);
    inputs_only(format!("x {s:?}, 0.05 from 0 and 6"), vec![x], |t, v| t.relu6(v[0]))
}

fn sigmoid(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    inputs_only(format!("x {s:?}"), vec![uniform(&s, 4.0, rng)], |t, v| t.sigmoid(v[0]))
}

fn tanh(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    inputs_only(format!("x {s:?}"), vec![uniform(&s, 3.0, rng)], |t, v| t.tanh(v[0]))
}

fn add(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    let (a, b) = (uniform(&s, 1.0, rng), uniform(&s, 1.0, rng));
    inputs_only(format!("{s:?}"), vec![a, b], |t, v| t.add(v[0], v[1]))
}

fn add_relu(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    // a off 0 and a + b off 0: the kinks of a + a and of a + b.
    let a = off_kinks(&s, 1.0, &[0.0], 0.05, rng);
    let sum = off_kinks(&s, 2.0, &[0.0], 0.05, rng);
    let b = Tensor::from_vec(a.shape.clone(), sum.data.iter().zip(&a.data).map(|(s, a)| s - a).collect());
    // Also a + a: one value in both arguments. The inputs are the caller's, so neither is
    // overwritten.
    inputs_only(format!("{s:?}, |a|, |a + b| > 0.05, then relu(a + a)"), vec![a, b], |t, v| {
        let ab = t.add_relu_consuming(v[0], v[1]);
        let aa = t.add_relu_consuming(v[0], v[0]);
        t.add(ab, aa)
    })
}

fn mul(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    let (a, b) = (uniform(&s, 1.0, rng), uniform(&s, 1.0, rng));
    // Also x ⊙ x: one value in both arguments.
    inputs_only(format!("{s:?}, then a ⊙ a"), vec![a, b], |t, v| {
        let ab = t.mul(v[0], v[1]);
        let aa = t.mul(v[0], v[0]);
        t.add(ab, aa)
    })
}

fn maxpool2d(rng: &mut Rng) -> Case {
    let kernel = rng.range(1, 3);
    let (stride, pad) = (rng.range(1, 3), rng.range(0, kernel / 2));
    let (n, c) = (rng.range(1, 2), rng.range(1, 3));
    let (h, w) = (kernel + rng.range(0, 4), kernel + rng.range(0, 4));
    let x = distinct(&[n, c, h, w], rng);
    inputs_only(
        format!("x [{n}, {c}, {h}, {w}] k {kernel} stride {stride} pad {pad}, distinct values"),
        vec![x],
        move |t, v| t.maxpool2d(v[0], kernel, stride, pad),
    )
}

fn global_avg_pool(rng: &mut Rng) -> Case {
    let s = [rng.range(1, 3), rng.range(1, 3), rng.range(1, 4), rng.range(1, 4)];
    inputs_only(format!("x {s:?}"), vec![uniform(&s, 1.0, rng)], |t, v| t.global_avg_pool(v[0]))
}

fn mean_axis(rng: &mut Rng) -> Case {
    let s: Vec<usize> = (0..rng.range(1, 4)).map(|_| rng.range(1, 4)).collect();
    let axis = rng.range(0, s.len() - 1);
    inputs_only(format!("x {s:?} axis {axis}"), vec![uniform(&s, 1.0, rng)], move |t, v| t.mean(v[0], axis))
}

fn embedding(rng: &mut Rng) -> Case {
    let (vocab, dim, count) = (rng.range(2, 6), rng.range(1, 4), rng.range(1, 8));
    let index: Vec<usize> = (0..count).map(|_| rng.range(0, vocab - 1)).collect();
    let config = format!("table [{vocab}, {dim}], indices {index:?}");
    inputs_only(config, vec![uniform(&[vocab, dim], 1.0, rng)], move |t, v| t.embedding(v[0], &index))
}

fn concat(rng: &mut Rng) -> Case {
    let rank = rng.range(1, 3);
    let axis = rng.range(0, rank - 1);
    let base: Vec<usize> = (0..rank).map(|_| rng.range(1, 3)).collect();
    let pieces: Vec<Tensor<f64>> = (0..rng.range(1, 3))
        .map(|_| {
            let mut s = base.clone();
            s[axis] = rng.range(1, 3);
            uniform(&s, 1.0, rng)
        })
        .collect();
    let shapes: Vec<_> = pieces.iter().map(|p| p.shape.clone()).collect();
    inputs_only(format!("{shapes:?} along axis {axis}"), pieces, move |t, v| t.concat(v, axis))
}

fn split(rng: &mut Rng) -> Case {
    let rank = rng.range(1, 3);
    let axis = rng.range(0, rank - 1);
    let sizes: Vec<usize> = (0..rng.range(1, 3)).map(|_| rng.range(1, 3)).collect();
    let mut s: Vec<usize> = (0..rank).map(|_| rng.range(1, 3)).collect();
    s[axis] = sizes.iter().sum();
    let config = format!("x {s:?} axis {axis} into {sizes:?} (pieces scaled differently)");
    inputs_only(config, vec![uniform(&s, 1.0, rng)], move |t, v| {
        // Every piece but the first goes through another op, so the pieces' gradients differ.
        let parts = t.split(v[0], axis, &sizes);
        let mut outs = vec![parts[0]];
        for &p in &parts[1..] {
            outs.push(t.tanh(p));
        }
        t.concat(&outs, axis)
    })
}

fn reshape_transpose(rng: &mut Rng) -> Case {
    let (b, r, c) = (rng.range(1, 3), rng.range(1, 4), rng.range(1, 4));
    inputs_only(
        format!("[{b}·{r}·{c}] → [{b}, {r}, {c}] → [{b}, {c}, {r}]"),
        vec![uniform(&[b * r * c], 1.0, rng)],
        move |t, v| {
            let x = t.reshape(v[0], [b, r, c]);
            t.transpose(x)
        },
    )
}

fn lstm_cell(rng: &mut Rng) -> Case {
    lstm_cell_case(rng, false)
}

fn lstm_cell_transposed(rng: &mut Rng) -> Case {
    lstm_cell_case(rng, true)
}

fn lstm_cell_case(rng: &mut Rng, transposed: bool) -> Case {
    let (b, i, h) = (rng.range(1, 3), rng.range(1, 4), rng.range(1, 4));
    let (w_ih, w_hh) = if transposed { ([i, 4 * h], [h, 4 * h]) } else { ([4 * h, i], [4 * h, h]) };
    let inputs = vec![
        uniform(&[b, i], 1.0, rng),
        uniform(&[b, h], 1.0, rng),
        uniform(&[b, h], 1.0, rng),
        uniform(&w_ih, 1.0, rng),
        uniform(&w_hh, 1.0, rng),
        uniform(&[4 * h], 1.0, rng),
        uniform(&[4 * h], 1.0, rng),
    ];
    inputs_only(format!("B {b} I {i} H {h}, gradient on h' and c'"), inputs, move |t, v| {
        let w = LstmCellVars { weight_ih: v[3], weight_hh: v[4], bias_ih: v[5], bias_hh: v[6], transposed };
        let (h1, c1) = t.lstm_cell(v[0], v[1], v[2], &w);
        t.concat(&[h1, c1], 1)
    })
}

fn softmax(rng: &mut Rng) -> Case {
    let s: Vec<usize> = (0..rng.range(1, 3)).map(|_| rng.range(1, 5)).collect();
    inputs_only(format!("x {s:?}"), vec![uniform(&s, 3.0, rng)], |t, v| t.softmax(v[0]))
}

fn attention(rng: &mut Rng) -> Case {
    let (b, s, d) = (rng.range(1, 3), rng.range(1, 6), rng.range(1, 5));
    let inputs = vec![uniform(&[b, s, d], 1.5, rng), uniform(&[b, d], 1.5, rng)];
    inputs_only(format!("B {b} S {s} D {d}, gradient on context and alpha"), inputs, |t, v| {
        let (ctx, alpha) = t.attention(v[0], v[1]);
        t.concat(&[ctx, alpha], 1)
    })
}

fn cross_entropy(rng: &mut Rng) -> Case {
    let (n, c) = (rng.range(1, 5), rng.range(2, 5));
    let ignore = -100;
    let mut target: Vec<i64> = (0..n).map(|_| rng.range(0, c - 1) as i64).collect();
    // Ignore one row when there are several, so the mask and the mean over kept rows are tested.
    if n > 1 {
        target[rng.range(0, n - 1)] = ignore;
    }
    let reduction = if rng.range(0, 1) == 0 { Reduction::Mean } else { Reduction::Sum };
    let config = format!("logits [{n}, {c}] targets {target:?} {reduction:?}");
    inputs_only(config, vec![uniform(&[n, c], 2.0, rng)], move |t, v| {
        t.cross_entropy_ignoring(v[0], &target, ignore, reduction)
    })
}

fn scale(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    let c = rng.uniform(-2.0, 2.0);
    inputs_only(format!("x {s:?} by {c:.3}"), vec![uniform(&s, 1.0, rng)], move |t, v| t.scale(v[0], c))
}

fn dropout(rng: &mut Rng) -> Case {
    let s = random_shape(rng);
    let p = pick(rng, &[0.0, 0.25, 0.5]);
    let seed = rng.next_u64();
    inputs_only(format!("x {s:?} p {p}"), vec![uniform(&s, 1.0, rng)], move |t, v| t.dropout(v[0], p, seed))
}

fn attention_penalty(rng: &mut Rng) -> Case {
    let (steps, b, s) = (rng.range(1, 4), rng.range(1, 3), rng.range(1, 5));
    let lambda = rng.uniform(0.1, 2.0);
    let maps: Vec<Tensor<f64>> = (0..steps).map(|_| uniform(&[b, s], 1.0, rng)).collect();
    inputs_only(format!("{steps} maps of [{b}, {s}] λ {lambda:.2}"), maps, move |t, v| t.attention_penalty(v, lambda))
}

/// Maps of positive weights (as a softmax makes them) against targets that are zero on
/// some rows (unsupervised words) and sum to 1 on the others.
fn attention_supervision(rng: &mut Rng) -> Case {
    let (steps, b, s) = (rng.range(1, 4), rng.range(1, 3), rng.range(1, 5));
    let lambda = rng.uniform(0.1, 2.0);
    let maps: Vec<Tensor<f64>> =
        (0..steps).map(|_| Tensor::from_vec([b, s], (0..b * s).map(|_| rng.uniform(0.05, 1.0)).collect())).collect();
    let mut beta = Vec::with_capacity(steps * b * s);
    for _ in 0..steps * b {
        let row: Vec<f64> = (0..s).map(|_| if rng.range(0, 2) > 0 { rng.uniform(0.0, 1.0) } else { 0.0 }).collect();
        let total: f64 = row.iter().sum();
        let supervised = rng.range(0, 3) > 0 && total > 0.0;
        beta.extend(row.iter().map(|v| if supervised { v / total } else { 0.0 }));
    }
    let rows = beta.chunks(s).filter(|r| r.iter().any(|&v| v > 0.0)).count();
    let targets = Tensor::from_vec([steps, b, s], beta);
    inputs_only(format!("{steps} maps of [{b}, {s}], {rows} supervised rows, λ {lambda:.2}"), maps, move |t, v| {
        t.attention_supervision(v, targets.clone(), lambda)
    })
}
