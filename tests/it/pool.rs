//! The buffer pool's promise (src/pool.rs): an op that takes its output or its input's
//! first gradient from the pool writes every element of it. Training steps whose pooled
//! buffers are all filled with NaN before use must give the bits of steps with a clean
//! pool, for both encoders, fine-tuned (every convolution, batch norm and activation
//! path) and frozen. The same for inference: forwards that carry a poisoned pool from
//! one batch to the next (as train::cache, eval and explain do) describe their images
//! with the bits of fresh tapes, and Winograd's scratch taken from such a pool (the
//! small models above have too few channels for Winograd) changes no bit of a forward.

use super::common;

use common::{fresh_dir, generate};
use ria::data::loader::load_images;
use ria::describe::DescribeOptions;
use ria::nn::Conv2d;
use ria::ops::Conv2dConfig;
use ria::params::ParamStore;
use ria::pool::BufferPool;
use ria::rng::Rng;
use ria::tape::Tape;
use ria::train::config::{OptimizerKind, TrainConfig};
use ria::train::run::Run;

/// `out` names the run's folder and its data's (each test writes its own).
fn config(arch: &str, freeze: bool, out: &str) -> TrainConfig {
    TrainConfig {
        data: generate(&format!("{out}-data"), 30, "64x96", 3),
        out: fresh_dir(out),
        arch: arch.into(),
        width: Some(if arch == "resnet50" { 8.0 } else { 0.25 }),
        depth: Some(1),
        image_h: 64,
        image_w: 96,
        hidden: 16,
        embed: 8,
        epochs: 1,
        batch_size: 5,
        max_train: Some(20),
        max_val: Some(5),
        optimizer: OptimizerKind::Adam,
        lr: 0.01,
        attention_supervision: 1.0,
        freeze_encoder: freeze,
        seed: 9,
        force: true,
        ..TrainConfig::default()
    }
}

/// Every parameter's bits after five steps (the fourth and fifth smaller batches: the
/// pool is emptied when the batch size changes), with a clean or a poisoned pool.
fn five_steps(arch: &str, freeze: bool, poison: bool) -> Vec<Vec<u32>> {
    let tag = format!("pool-{arch}-{freeze}-{poison}");
    let mut run = Run::set_up(config(arch, freeze, &tag), false, &mut std::io::sink()).unwrap();
    if poison {
        run.poison_pool();
    }
    let order = run.epoch_order();
    for batch in [&order[0..5], &order[5..10], &order[10..15], &order[15..18], &order[0..3]] {
        run.step(batch, false).unwrap();
    }
    run.store.entries().iter().map(|e| e.value.data.iter().map(|v| v.to_bits()).collect()).collect()
}

#[test]
fn poisoned_buffers_change_nothing() {
    for (arch, freeze) in [("mobilenet_v2", false), ("resnet50", false), ("mobilenet_v2", true)] {
        let clean = five_steps(arch, freeze, false);
        assert!(clean.iter().flatten().all(|b| f32::from_bits(*b).is_finite()), "{arch}: a clean run went non-finite");
        assert_eq!(
            clean,
            five_steps(arch, freeze, true),
            "{arch} (frozen {freeze}): a pooled buffer was read before it was written"
        );
    }
}

/// Every token, log-probability and attention value of beam-2 descriptions of batches
/// of 3, 3, 2 and 3 frames, each on a fresh tape or on one carrying `pool` over.
fn described(arch: &str, mut pool: Option<BufferPool<f32>>) -> Vec<u64> {
    let mut run =
        Run::set_up(config(arch, false, &format!("pool-describe-{arch}")), false, &mut std::io::sink()).unwrap();
    let (h, w) = (run.model.cfg.image_h, run.model.cfg.image_w);
    let opts = DescribeOptions { beam: 2, max_words: Some(6), ..Default::default() };
    let mut bits = Vec::new();
    for range in [0..3, 3..6, 6..8, 0..3] {
        let refs: Vec<_> = run.train_set[range].iter().collect();
        let images = load_images(&refs, h, w).unwrap();
        let mut tape = Tape::inference(&mut run.store);
        if let Some(p) = pool.as_mut() {
            tape.set_pool(p.hand_over());
        }
        let x = tape.input(images);
        for e in run.model.describe(&mut tape, x, &run.vocab, &opts) {
            let s = e.sentence;
            bits.extend(s.tokens.iter().map(|&t| t as u64));
            bits.extend(s.log_probs.iter().map(|v| v.to_bits()));
            bits.extend(s.attention.iter().flatten().map(|v| v.to_bits() as u64));
        }
        if let Some(p) = pool.as_mut() {
            *p = tape.into_pool();
        }
    }
    bits
}

#[test]
fn a_poisoned_inference_pool_changes_nothing() {
    for arch in ["mobilenet_v2", "resnet50"] {
        let fresh = described(arch, None);
        let carried = described(arch, Some(BufferPool::for_inference().with_poison()));
        assert!(fresh == carried, "{arch}: a pooled buffer was read before it was written");
    }
}

/// An inference loop's Winograd convolutions (64 channels: F(2×2) at batch 1, F(4×4) at
/// batch 2 on a larger map) take their V and M from the tape's pool: forwards carrying a
/// poisoned pool give the bits of forwards on fresh tapes (each shape twice in a row: a
/// round drops the lengths it did not take).
#[test]
fn winograd_scratch_from_a_poisoned_pool_changes_nothing() {
    let mut rng = Rng::new(3);
    let mut store = ParamStore::<f32>::new();
    let conv = Conv2d::new(&mut store, "conv", 64, 64, 3, Conv2dConfig::new(1, 1), true, &mut rng);
    let images: Vec<_> = [[1, 64, 12, 20], [1, 64, 12, 20], [2, 64, 24, 40], [2, 64, 24, 40]]
        .into_iter()
        .map(|shape| ria::nn::init::uniform(shape, -1.0, 1.0, &mut rng))
        .collect();
    let mut forwards = |mut pool: Option<BufferPool<f32>>| -> Vec<u32> {
        let mut bits = Vec::new();
        for image in &images {
            let mut tape = Tape::inference(&mut store);
            if let Some(p) = pool.as_mut() {
                tape.set_pool(p.hand_over());
            }
            let x = tape.input(image.clone());
            let y = conv.forward(&mut tape, x);
            bits.extend(tape.data(y).iter().map(|v| v.to_bits()));
            if let Some(p) = pool.as_mut() {
                *p = tape.into_pool();
            }
        }
        bits
    };
    let fresh = forwards(None);
    let carried = forwards(Some(BufferPool::for_inference().with_poison()));
    assert!(fresh == carried, "Winograd read a scratch value it had not written");
}

/// A training step's backward that frees each value once no op still to run reads it
/// (`Tape::backward_into_pool`, as train::Run and the benches step) gives the parameter
/// gradients of `backward` bit for bit, over three steps carrying a poisoned pool (so a
/// freed value's buffer that a later gradient takes is written before it is read), for
/// both encoders in training mode; and the pool it leaves holds no more than the one
/// `backward` then `into_pool` leave.
#[test]
fn a_releasing_backward_gives_backwards_gradients() {
    use ria::models::Encoder;
    use ria::nn::init::uniform;
    for cfg in common::small_encoder_configs() {
        let mut store = ParamStore::<f32>::new();
        let encoder = Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
        let images = uniform::<f32>([2, 3, 64, 96], -2.0, 2.0, &mut Rng::new(7));
        let steps = |store: &mut ParamStore<f32>, releasing: bool| {
            let (mut pool, mut bits, mut held) = (BufferPool::poisoned(), Vec::new(), Vec::new());
            for _ in 0..3 {
                store.zero_grads();
                let mut tape = Tape::new(store);
                tape.set_pool(std::mem::take(&mut pool));
                let x = tape.input(images.clone());
                let y = encoder.features(&mut tape, x, true);
                let loss = common::weighted_mean(&mut tape, y);
                pool = if releasing {
                    tape.backward_into_pool(loss)
                } else {
                    tape.backward(loss);
                    tape.into_pool()
                };
                held.push(pool.held_bytes());
                let grads = store.entries().iter().filter_map(|e| e.grad.as_ref());
                bits.push(grads.flat_map(|g| g.data.iter().map(|v| v.to_bits())).collect::<Vec<_>>());
            }
            (bits, held)
        };
        let (plain, plain_held) = steps(&mut store, false);
        let (released, released_held) = steps(&mut store, true);
        assert!(plain[0].iter().any(|&b| f32::from_bits(b) != 0.0), "{cfg:?}: no gradient reached the parameters");
        assert!(plain == released, "{cfg:?}: the releasing backward's gradients differ");
        for (a, b) in released_held.iter().zip(&plain_held) {
            assert!(a <= b, "{cfg:?}: the releasing backward left {a} bytes in the pool, the plain one {b}");
        }
    }
}
