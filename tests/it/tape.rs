//! The tape's contract: backward accumulates, results do not depend on the thread
//! count, the printout names every op with its shapes, inference records nothing.

use ria::gradcheck::{all_checks, Case};
use ria::models::{Decoder, DecoderConfig};
use ria::nn::{Bottleneck, Conv2d};
use ria::ops::Conv2dConfig;
use ria::params::{EntryKind, ParamStore};
use ria::rng::Rng;
use ria::tape::{Tape, Var};
use ria::tensor::Tensor;

/// Every check case with its data inputs moved into the store as parameters, so the
/// store's gradient buffers receive the gradient of every argument of every op.
fn as_parameters(case: Case) -> (ParamStore<f64>, Vec<ria::params::ParamId>, Case) {
    let mut store = case.store.clone();
    let ids =
        case.inputs.iter().enumerate().map(|(k, t)| store.add_parameter(&format!("input.{k}"), t.clone())).collect();
    (store, ids, case)
}

fn run_backward(store: &mut ParamStore<f64>, ids: &[ria::params::ParamId], case: &Case, times: usize) {
    let mut tape = Tape::new(store);
    let vars: Vec<Var> = ids.iter().map(|&id| tape.param(id)).collect();
    let out = (case.build)(&mut tape, &vars);
    let seed = Tensor::from_vec(
        tape.shape(out).clone(),
        (0..tape.shape(out).numel()).map(|i| 1.0 + (i % 7) as f64 * 0.25).collect(),
    );
    for _ in 0..times {
        tape.backward_from(out, seed.clone());
    }
}

#[test]
fn backward_twice_doubles_every_gradient() {
    for kind in all_checks() {
        let mut rng = Rng::new(7);
        let (mut once, ids, case) = as_parameters((kind.generate)(&mut rng));
        let mut twice = once.clone();
        once.zero_grads();
        twice.zero_grads();
        run_backward(&mut once, &ids, &case, 1);
        run_backward(&mut twice, &ids, &case, 2);
        let mut nonzero = 0;
        for (a, b) in once.entries().iter().zip(twice.entries()) {
            let (Some(g1), Some(g2)) = (&a.grad, &b.grad) else {
                continue;
            };
            for (x, y) in g1.data.iter().zip(&g2.data) {
                // x + x is exact in floating point, and the second pass repeats the first bit for bit.
                assert_eq!(2.0 * x, *y, "{}: {} after two backward passes", kind.name, a.name);
                nonzero += (*x != 0.0) as usize;
            }
        }
        assert!(nonzero > 0, "{}: no gradient reached any parameter", kind.name);
    }
}

#[test]
fn frozen_parameters_get_no_gradient() {
    let mut rng = Rng::new(1);
    let mut store = ParamStore::<f64>::new();
    let conv = Conv2d::new(&mut store, "conv", 2, 3, 3, Conv2dConfig::new(1, 1), true, &mut rng);
    store.set_requires_grad("conv.weight", false);
    let mut tape = Tape::new(&mut store);
    let x = tape.input(Tensor::full([1, 2, 4, 4], 0.5));
    let y = conv.forward(&mut tape, x);
    let m = tape.mean(y, 1);
    let m = tape.mean(m, 1);
    let m = tape.mean(m, 1);
    let loss = tape.mean(m, 0);
    tape.backward(loss);
    drop(tape);
    assert!(store.grad(conv.weight).unwrap().data.iter().all(|&g| g == 0.0), "frozen weight moved");
    assert!(store.grad(conv.bias.unwrap()).unwrap().data.iter().any(|&g| g != 0.0), "bias got no gradient");
}

/// Runs `f` on a pool of `threads` threads.
fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool").install(f)
}

/// A strided conv then a depthwise conv, forward and backward, at batch 1 (faer shares
/// out each product) and batch 3 (samples in parallel, sequential products).
fn conv_forward_backward() -> (Vec<f32>, Vec<Vec<f32>>) {
    let (mut out, mut grads) = (Vec::new(), Vec::new());
    for batch in [1, 3] {
        let (o, g) = conv_at_batch(batch);
        out.extend(o);
        grads.extend(g);
    }
    (out, grads)
}

fn conv_at_batch(batch: usize) -> (Vec<f32>, Vec<Vec<f32>>) {
    let mut rng = Rng::new(3);
    let mut store = ParamStore::<f32>::new();
    let conv = Conv2d::new(&mut store, "conv", 16, 32, 3, Conv2dConfig::new(2, 1), true, &mut rng);
    let dw = Conv2d::new(&mut store, "dw", 32, 32, 3, Conv2dConfig::new(1, 1).groups(32), false, &mut rng);
    let image = ria::nn::init::uniform([batch, 16, 40, 48], -1.0, 1.0, &mut rng);
    let mut tape = Tape::new(&mut store);
    let x = tape.input_with_grad(image);
    let y = conv.forward(&mut tape, x);
    let y = dw.forward(&mut tape, y);
    let out = tape.data(y).to_vec();
    let seed = ria::nn::init::uniform(tape.shape(y).clone(), -1.0, 1.0, &mut rng);
    let grads = tape.backward_from(y, seed);
    let dx = grads.get(x).unwrap().data.clone();
    drop(tape);
    let mut all = vec![dx];
    all.extend(store.entries().iter().filter_map(|e| e.grad.as_ref().map(|g| g.data.clone())));
    (out, all)
}

fn decoder_forward_backward(one_op: bool, gate: bool) -> (Vec<f32>, Vec<Vec<f32>>) {
    let mut rng = Rng::new(4);
    let mut store = ParamStore::<f32>::new();
    let cfg = DecoderConfig { feature_dim: 64, hidden: 32, embed: 16, vocab: 20, gate, init_state: Default::default() };
    let dec = Decoder::new(&mut store, "decoder", cfg, &mut rng);
    let (b, s, steps) = (10, 60, 8);
    let words: Vec<Vec<usize>> = (0..=steps).map(|_| (0..b).map(|_| rng.range(0, 19)).collect()).collect();
    let targets: Vec<Vec<i64>> = words[1..].iter().map(|w| w.iter().map(|&x| x as i64).collect()).collect();
    let features = ria::nn::init::uniform([b, s, 64], -1.0, 1.0, &mut rng);
    let mut tape = Tape::new(&mut store);
    let x = tape.input(features);
    let out = if one_op {
        dec.teacher_forcing(&mut tape, x, &words[..steps])
    } else {
        dec.teacher_forcing_reference(&mut tape, x, &words[..steps])
    };
    let loss = dec.loss(&mut tape, &out, &targets, -100);
    let alphas: Vec<Var> = out.iter().map(|s| s.alpha).collect();
    let penalty = tape.attention_penalty(&alphas, 0.5);
    let penalty = tape.reshape(penalty, tape.shape(loss).clone());
    let loss = tape.add(loss, penalty);
    let mut values = tape.data(loss).to_vec();
    for step in &out {
        for v in [step.logits, step.alpha, step.h, step.c, step.context].into_iter().chain(step.gate) {
            values.extend_from_slice(tape.data(v));
        }
    }
    tape.backward(loss);
    drop(tape);
    (values, store.entries().iter().filter_map(|e| e.grad.as_ref().map(|g| g.data.clone())).collect())
}

#[test]
fn conv_is_bitwise_identical_on_one_and_two_threads() {
    let one = with_threads(1, conv_forward_backward);
    let two = with_threads(2, conv_forward_backward);
    assert!(one.0 == two.0, "forward differs between 1 and 2 threads");
    assert!(one.1 == two.1, "gradients differ between 1 and 2 threads");
}

#[test]
fn unrolled_decoder_is_bitwise_identical_on_one_and_two_threads() {
    for one_op in [true, false] {
        let one = with_threads(1, || decoder_forward_backward(one_op, true));
        let two = with_threads(2, || decoder_forward_backward(one_op, true));
        assert!(one.0 == two.0, "forward differs between 1 and 2 threads (one op: {one_op})");
        assert!(one.1 == two.1, "gradients differ between 1 and 2 threads (one op: {one_op})");
    }
}

/// The one-op decoder against T calls of `Decoder::step` in f32 at B 10, S 60, T 8:
/// every output of every step and every parameter's gradient, gate on and off (the
/// f64 finite-difference checks are in tests/it/gradcheck_blocks.rs).
#[test]
fn one_op_decoder_matches_the_step_by_step_decoder() {
    for gate in [true, false] {
        let (v_op, g_op) = decoder_forward_backward(true, gate);
        let (v_step, g_step) = decoder_forward_backward(false, gate);
        let close = |a: &[f32], b: &[f32], what: &str| {
            assert_eq!(a.len(), b.len(), "{what}: lengths differ");
            let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
            let err = a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs())) / scale;
            assert!(err < 2e-5, "{what} (gate {gate}): relative difference {err:e}");
        };
        close(&v_op, &v_step, "outputs");
        assert_eq!(g_op.len(), g_step.len());
        for (k, (a, b)) in g_op.iter().zip(&g_step).enumerate() {
            close(a, b, &format!("gradient {k}"));
        }
    }
}

#[test]
fn the_printout_names_every_op_with_its_shapes() {
    let mut rng = Rng::new(5);
    let mut store = ParamStore::<f32>::new();
    let conv = Conv2d::new(&mut store, "encoder.conv1", 3, 4, 3, Conv2dConfig::new(2, 1), false, &mut rng);
    let mut tape = Tape::new(&mut store);
    let x = tape.input(Tensor::zeros([1, 3, 8, 8]));
    let y = conv.forward(&mut tape, x);
    let r = tape.relu(y);
    let _ = tape.global_avg_pool(r);
    let text = tape.to_string();
    for line in [
        "tape (recording): 5 values, 3 ops",
        "%0 [1, 3, 8, 8] = input",
        "%1 [4, 3, 3, 3] = param encoder.conv1.weight",
        "%2 [1, 4, 4, 4] = conv2d(%0 [1, 3, 8, 8], %1 [4, 3, 3, 3])  kernel 3×3 stride 2×2 pad 1×1",
        "%3 [1, 4, 4, 4] = relu(%2 [1, 4, 4, 4])",
        "%4 [1, 4] = global_avg_pool(%3 [1, 4, 4, 4])",
    ] {
        assert!(text.contains(line), "missing line {line:?} in\n{text}");
    }
}

#[test]
fn inference_records_nothing_and_releases_activations() {
    let mut rng = Rng::new(6);
    let mut store = ParamStore::<f32>::new();
    let block = Bottleneck::new(&mut store, "layer1.0", 8, 4, 1, &mut rng);
    let image = Tensor::full([2, 8, 10, 10], 0.25f32);
    let numel = image.numel();

    let mut infer = Tape::inference(&mut store);
    let x = infer.input(image.clone());
    let y = block.forward(&mut infer, x, false);
    assert!(infer.nodes().is_empty(), "an inference tape recorded ops");
    // Only the input and the block's output remain: every intermediate was released.
    assert_eq!(infer.held_values(), numel + infer.shape(y).numel());
    let inferred = infer.data(y).to_vec();
    drop(infer);

    let mut record = Tape::new(&mut store);
    let x = record.input(image);
    let y = block.forward(&mut record, x, false);
    assert!(record.held_values() > 5 * numel, "a recording tape keeps what backward needs");
    assert_eq!(record.data(y), &inferred[..], "inference and recording compute the same values");
    let buffers_before: Vec<_> =
        record.store().entries().iter().filter(|e| e.kind == EntryKind::Buffer).map(|e| e.value.data.clone()).collect();
    drop(record);
    let buffers_after: Vec<_> =
        store.entries().iter().filter(|e| e.kind == EntryKind::Buffer).map(|e| e.value.data.clone()).collect();
    assert_eq!(buffers_before, buffers_after, "eval-mode batchnorm moved its running statistics");
}

#[test]
fn training_batchnorm_moves_running_statistics() {
    let mut store = ParamStore::<f64>::new();
    let bn = ria::nn::BatchNorm2d::new(&mut store, "bn", 1);
    let mut tape = Tape::new(&mut store);
    let x = tape.input(Tensor::from_vec([1, 1, 2, 2], vec![1.0, 2.0, 3.0, 4.0]));
    bn.forward(&mut tape, x, true);
    drop(tape);
    assert_eq!(store.value(bn.state.running_mean).data, vec![0.25]);
    assert!((store.value(bn.state.running_var).data[0] - (0.9 + 0.1 * 5.0 / 3.0)).abs() < 1e-15);
    assert_eq!(store.value(bn.state.num_batches_tracked.unwrap()).data, vec![1.0]);
}

/// A recording tape frees what no backward reads: a batchnorm's output consumed only by
/// a ReLU6 (its backward reads its own output), so a conv–bn–act block holds its conv
/// output and its result, not the batchnorm output between them; and backward still
/// gives the parameters' gradients.
#[test]
fn a_recording_tape_frees_values_no_backward_reads() {
    use ria::nn::blocks::ConvBnAct;
    use ria::ops::Conv2dConfig;
    let mut store = ria::params::ParamStore::<f64>::new();
    let cfg = Conv2dConfig { stride: (1, 1), padding: (1, 1), dilation: (1, 1), groups: 1 };
    let block = ConvBnAct::new(&mut store, "f.0.0", "f.0.1", 3, 4, 3, cfg, true, &mut ria::rng::Rng::new(0));
    let x = ria::nn::init::uniform::<f64>([2, 3, 5, 5], -1.0, 1.0, &mut ria::rng::Rng::new(1));
    let mut tape = ria::tape::Tape::new(&mut store);
    let xv = tape.input(x);
    let y = block.forward(&mut tape, xv, true);
    let one = 2 * 4 * 5 * 5;
    assert_eq!(tape.held_values(), 2 * 3 * 5 * 5 + 2 * one, "input, conv output and result only");
    let loss = tape.mean(y, 1);
    let loss = tape.mean(loss, 0);
    let s = tape.shape(loss).clone();
    tape.backward_from(loss, ria::tensor::Tensor::full(s, 1.0));
    drop(tape);
    let g = store.grad(store.id("f.0.0.weight").unwrap()).unwrap();
    assert!(g.data.iter().any(|&v| v != 0.0));
}

/// An inference tape's stride-1 3×3 convolution takes Winograd's filter transform from
/// the store: the first forward makes it, the next ones reuse it with the same bits, a
/// recording tape neither makes nor reads one, and any access that may change a weight
/// drops it, so the forward after a change computes with the new weights.
#[test]
fn inference_reuses_filter_transforms_until_a_weight_may_change() {
    let mut rng = Rng::new(5);
    let mut store = ParamStore::<f32>::new();
    let conv = Conv2d::new(&mut store, "conv", 64, 64, 3, Conv2dConfig::new(1, 1), true, &mut rng);
    let image = ria::nn::init::uniform([1, 64, 12, 20], -1.0, 1.0, &mut rng);
    let naive = |store: &ParamStore<f32>| {
        let (w, b) =
            (&store.value(store.id("conv.weight").unwrap()).data, &store.value(store.id("conv.bias").unwrap()).data);
        let p = ria_kernels::conv::Conv2dParams::square(1, 64, 12, 20, 64, 3, 1, 1);
        let mut y = vec![0.0f32; p.y_len()];
        ria_kernels::conv::conv2d_naive_forward(&mut y, &image.data, w, Some(b), &p);
        y
    };
    let forward = |store: &mut ParamStore<f32>, recording: bool| {
        let mut tape = if recording { Tape::new(store) } else { Tape::inference(store) };
        let x = tape.input(image.clone());
        let y = conv.forward(&mut tape, x);
        tape.data(y).to_vec()
    };
    let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(a, b)| (a - b).abs() <= 1e-4 * (1.0 + b.abs()));

    let recorded = forward(&mut store, true);
    assert_eq!(store.derived_len(), 0, "a recording tape made a filter transform");
    let first = forward(&mut store, false);
    assert_eq!(store.derived_len(), 16 * 64 * 64, "no F(2×2) transform kept for 64×64 filters");
    assert!(forward(&mut store, false) == first, "the kept transform changed the bits");
    assert!(close(&first, &naive(&store)) && close(&recorded, &naive(&store)));

    let id = store.id("conv.weight").unwrap();
    store.value_mut(id).data.iter_mut().for_each(|v| *v *= -2.0);
    assert_eq!(store.derived_len(), 0, "changing a weight kept its old transform");
    let changed = forward(&mut store, false);
    assert!(close(&changed, &naive(&store)), "the forward after a change used the old weights");
    store.zero_grads();
    assert_eq!(store.derived_len(), 0);
}
