//! The benchmark cases of docs/performance.md, timed as tools/bench_pytorch.py times
//! PyTorch's: one warm-up run, then the median of several. Prints `case<TAB>ms` lines
//! (and the peak resident memory of the training steps) for tools/bench.sh to join.
//!
//! cargo bench --bench engine [-- FILTER]
//! RIA_BENCH_LIST=1 cargo bench --bench engine [-- FILTER]   (the cases' names only)

use ria::data::reasons::{ReasonSet, Vocabulary};
use ria::describe::DescribeOptions;
use ria::models::seeded::apply_seeded_weights;
use ria::models::{EncoderConfig, MobileNetV2Config, ModelConfig, ResNetConfig, RiaModel};
use ria::nn::init::uniform;
use ria::params::ParamStore;
use ria::pool::BufferPool;
use ria::rng::Rng;
use ria::tape::Tape;
use ria::train::run::Run;
use ria_kernels::conv::{conv2d_backward, conv2d_forward, Conv2dParams};
use ria_kernels::matmul::{matmul_forward, MatmulParams};
use ria_kernels::{GradStore, Par};
use std::time::Instant;

fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut times: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Whether the cases are only to be named (`RIA_BENCH_LIST`: tools/bench.sh runs them
/// one at a time, each beside PyTorch's).
fn listing() -> bool {
    std::env::var_os("RIA_BENCH_LIST").is_some()
}

/// Times a case if its name contains the filter (or, listing, prints its name).
/// `RIA_BENCH_REPEAT=K` runs every case K times as often (for profiling the timed part
/// under perf).
fn report(filter: &Option<String>, name: &str, reps: usize, f: impl FnMut()) {
    if filter.as_ref().is_some_and(|flt| !name.contains(flt.as_str())) {
        return;
    }
    if listing() {
        return println!("{name}");
    }
    let repeat: usize = std::env::var("RIA_BENCH_REPEAT").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    println!("{name}\t{:.3}", median_ms(reps * repeat.max(1), f));
}

fn model(arch: &str) -> (RiaModel, ParamStore<f32>) {
    let encoder = match arch {
        "resnet50" => EncoderConfig::ResNet(ResNetConfig::RESNET50),
        _ => EncoderConfig::MobileNetV2(MobileNetV2Config::STANDARD),
    };
    let cfg = ModelConfig {
        encoder,
        hidden: 128,
        embed: 128,
        gate: true,
        init_state: Default::default(),
        tokens: Vocabulary::new(ReasonSet::Six).tokens,
        image_h: 180,
        image_w: 320,
    };
    let mut store = ParamStore::new();
    let m = RiaModel::new(&mut store, cfg, &mut Rng::new(0));
    apply_seeded_weights(&mut store);
    (m, store)
}

/// Teacher-forcing words for B images over T steps.
fn words(b: usize, steps: usize) -> (Vec<Vec<usize>>, Vec<Vec<i64>>) {
    let v = Vocabulary::new(ReasonSet::Six);
    let labels: Vec<Vec<usize>> =
        (0..b).map(|i| v.encode(&[(i % 2 == 0), false, (i % 3 == 0), true, false, (i % 5 == 0)])).collect();
    let inputs = (0..steps).map(|t| labels.iter().map(|l| l[t]).collect()).collect();
    let targets = (0..steps).map(|t| labels.iter().map(|l| l[t + 1] as i64).collect()).collect();
    (inputs, targets)
}

fn main() {
    ria::tune_allocator();
    // The pool of RIA_THREADS threads (else every core), as `ria` sets it up: rayon alone
    // would read RAYON_NUM_THREADS only and run RIA_THREADS=1 on every core.
    if let Err(e) = ria::cli::set_up_threads(None) {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
    // As `ria` runs its commands: on a thread of the pool (see ria::run_in_pool).
    ria::run_in_pool(cases);
}

fn cases() {
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let mut rng = Rng::new(1);
    kernel_cases(&filter, &mut rng);
    for arch in ["mobilenet_v2", "resnet50"] {
        model_cases(&filter, arch, &mut rng);
    }
    demo_epoch(&filter);
}

/// One training epoch of `ria demo`'s model on its data, as `ria train` runs it: each
/// batch's frames read and decoded, its masks pooled, forward, backward, clipping, Adam.
/// The data is the folder `RIA_BENCH_DEMO_DATA` names (tools/bench.sh writes it with
/// `ria generate --size 128x224 --count 3000`, the demo's frames); without it the case
/// is skipped. Timed once, after one warm-up step: an epoch is long enough.
fn demo_epoch(filter: &Option<String>) {
    let name = "demo train epoch b16 128x224 T36";
    if filter.as_ref().is_some_and(|f| !name.contains(f.as_str())) {
        return;
    }
    let Ok(data) = std::env::var("RIA_BENCH_DEMO_DATA") else { return };
    if listing() {
        return println!("{name}");
    }
    let out = std::env::temp_dir().join(format!("ria-bench-demo-{}", std::process::id()));
    let cfg = ria::train::demo::demo_config(std::path::Path::new(&data), &out, 1, 2022);
    let mut run = Run::set_up(cfg, false, &mut std::io::sink()).expect("the demo data set");
    let (order, size) = (run.epoch_order(), run.cfg.batch_size);
    run.train_step(&order[..size]).expect("a training step");
    let t = Instant::now();
    for idx in order.chunks(size) {
        run.train_step(idx).expect("a training step");
    }
    println!("{name}\t{:.3}", t.elapsed().as_secs_f64() * 1e3);
    let _ = std::fs::remove_dir_all(&out);
}

/// Single kernels: matmul, convolutions, batchnorm.
fn kernel_cases(filter: &Option<String>, rng: &mut Rng) {
    for (m, n, k) in [(1024, 1024, 1024), (256, 3136, 576), (2048, 49, 4608), (64, 12544, 147)] {
        let a = uniform::<f32>([m * k], -1.0, 1.0, rng).data;
        let b = uniform::<f32>([k * n], -1.0, 1.0, rng).data;
        let mut c = vec![0.0f32; m * n];
        let p = MatmulParams { batch: 1, m, n, k, transpose_a: false, transpose_b: false };
        report(filter, &format!("matmul {m}x{n}x{k}"), 7, || matmul_forward(&mut c, &a, &b, &p, Par::rayon(0)));
    }
    let convs = [
        ("conv 3x3 64->64 56x56 b10", Conv2dParams::square(10, 64, 56, 56, 64, 3, 1, 1)),
        ("conv 1x1 256->64 56x56 b10", Conv2dParams::square(10, 256, 56, 56, 64, 1, 1, 0)),
        (
            "conv depthwise 3x3 144 56x56 b10",
            Conv2dParams { groups: 144, ..Conv2dParams::square(10, 144, 56, 56, 144, 3, 1, 1) },
        ),
    ];
    for (name, p) in convs {
        let x = uniform::<f32>([p.x_len()], -1.0, 1.0, rng).data;
        let w = uniform::<f32>([p.w_len()], -1.0, 1.0, rng).data;
        let dy = uniform::<f32>([p.y_len()], -1.0, 1.0, rng).data;
        let mut y = vec![0.0f32; p.y_len()];
        report(filter, &format!("{name} forward"), 5, || conv2d_forward(&mut y, &x, &w, None, &p, Par::rayon(0)));
        let (mut dx, mut dw) = (vec![0.0f32; p.x_len()], vec![0.0f32; p.w_len()]);
        report(filter, &format!("{name} backward"), 5, || {
            conv2d_backward(Some(&mut dx), GradStore::Write, Some(&mut dw), None, &dy, &x, &w, &p, Par::rayon(0))
        });
    }
    {
        use ria_kernels::activation::Activation::Identity;
        use ria_kernels::batchnorm::*;
        let p = BatchNormParams::new(10, 64, 56 * 56);
        let x = uniform::<f32>([10 * 64 * 3136], -1.0, 1.0, rng).data;
        let (g, b) = (vec![1.0f32; 64], vec![0.0f32; 64]);
        let (mut y, mut m, mut s, mut rm, mut rv) =
            (vec![0.0f32; x.len()], vec![0.0; 64], vec![0.0; 64], vec![0.0; 64], vec![1.0; 64]);
        report(filter, "batchnorm 64 56x56 b10 forward", 5, || {
            batchnorm2d_train_forward(&mut y, &mut m, &mut s, &mut rm, &mut rv, &x, &g, &b, Identity, &p)
        });
        let mut dx = vec![0.0f32; x.len()];
        let (mut dg, mut db) = (vec![0.0f32; 64], vec![0.0f32; 64]);
        report(filter, "batchnorm 64 56x56 b10 backward", 5, || {
            batchnorm2d_train_backward(
                Some(&mut dx),
                GradStore::Write,
                Some(&mut dg),
                Some(&mut db),
                &y,
                &x,
                &m,
                &s,
                &g,
                &b,
                Identity,
                &p,
            )
        });
    }
}

/// One encoder's forwards and training step, and (MobileNetV2) the decoder's cases.
fn model_cases(filter: &Option<String>, arch: &str, rng: &mut Rng) {
    // Building a model takes longer than most cases: skip it when none of the
    // cases below that need it is wanted.
    let mut cases: Vec<String> = [
        "forward b1 224x224",
        "forward b1 180x320",
        "forward b10 180x320",
        "train step b10 180x320 T34",
        "forward b1 360x640",
        "forward b1 720x1280",
        "train step b1 180x320 T34",
        "train step b32 180x320 T34",
        "explain 1 frame 180x320 end to end",
    ]
    .iter()
    .map(|c| format!("{arch} {c}"))
    .collect();
    if arch == "mobilenet_v2" {
        cases.extend(
            [
                "frozen-encoder step b10 180x320 T34",
                "greedy decoding 1 image 180x320 34 words",
                "beam-5 decoding 1 image 180x320 34 words",
            ]
            .iter()
            .map(|c| format!("{arch} {c}")),
        );
        cases.push("decoder-only step b10 60 regions f1280 T34".to_string());
        cases.extend(["greedy", "beam-5"].map(|n| format!("{n} decoding 60 cached regions f1280 34 words")));
    }
    if filter.as_ref().is_some_and(|f| !cases.iter().any(|c| c.contains(f.as_str()))) {
        return;
    }
    if listing() {
        let frame = std::env::var_os("RIA_BENCH_EXPLAIN_FRAME").is_some();
        let wanted =
            |c: &&String| filter.as_ref().is_none_or(|f| c.contains(f.as_str())) && (frame || !c.contains("explain"));
        return cases.iter().filter(wanted).for_each(|c| println!("{c}"));
    }
    let (model, mut store) = model(arch);
    explain_case(filter, arch, &model, &mut store);
    // The first three are the standing cases; the last two the scaling table's larger
    // frames (BDD-OIA's native 720×1280 among them).
    // As an inference loop runs (train::cache, eval, explain): the pool kept from one
    // forward to the next.
    for (b, h, w) in [(1, 224, 224), (1, 180, 320), (10, 180, 320), (1, 360, 640), (1, 720, 1280)] {
        let img = uniform::<f32>([b, 3, h, w], -2.0, 2.0, rng);
        let mut pool = BufferPool::for_inference();
        report(filter, &format!("{arch} forward b{b} {h}x{w}"), if b == 1 { 7 } else { 3 }, || {
            let mut tape = Tape::inference(&mut store);
            tape.set_pool(pool.hand_over());
            let x = tape.input(img.clone());
            model.encoder.feature_map(&mut tape, x, false);
            pool = tape.into_pool();
        });
    }
    let steps = 34;
    for b in [10, 1, 32] {
        let (inputs, targets) = words(b, steps);
        let img = uniform::<f32>([b, 3, 180, 320], -2.0, 2.0, rng);
        // As train::Run steps: the tape's buffer pool kept from one step to the next.
        let mut pool = BufferPool::new();
        report(filter, &format!("{arch} train step b{b} 180x320 T{steps}"), 3, || {
            store.zero_grads();
            let mut tape = Tape::new(&mut store);
            tape.set_pool(std::mem::take(&mut pool));
            let x = tape.input(img.clone());
            let r = model.encoder.features(&mut tape, x, true);
            let out = model.decoder.teacher_forcing(&mut tape, r, &inputs[..steps]);
            let loss = model.decoder.loss(&mut tape, &out, &targets[..steps], 0);
            pool = tape.backward_into_pool(loss);
        });
    }
    let (inputs, targets) = words(10, steps);
    let img = uniform::<f32>([10, 3, 180, 320], -2.0, 2.0, rng);
    if arch == "mobilenet_v2" {
        decoder_cases(filter, arch, &model, &mut store, &img, (&inputs, &targets), rng);
    }
}

/// `ria explain` on one frame, end to end, as the command runs it: the JPEG read and
/// decoded, the encoder and greedy decoding, the four perturbations' explanations of the
/// stability check, and both figures drawn and written as PNG. The frame is the file
/// `RIA_BENCH_EXPLAIN_FRAME` names (tools/bench.sh writes a 180×320 one with `ria
/// generate`, and PyTorch's side reads the same); without it the case is skipped. The
/// seeded weights (the same on PyTorch's side) write the same words on both. The model
/// holds no statistics of training frames, so there is no familiarity check (as `ria
/// explain` with such a checkpoint).
fn explain_case(filter: &Option<String>, arch: &str, model: &RiaModel, store: &mut ParamStore<f32>) {
    let name = format!("{arch} explain 1 frame 180x320 end to end");
    let Ok(frame) = std::env::var("RIA_BENCH_EXPLAIN_FRAME") else { return };
    let out = std::env::temp_dir().join(format!("ria-bench-explain-{}", std::process::id()));
    let vocab = Vocabulary::new(ReasonSet::Six);
    let items = [ria::explain::Item { image: frame.into(), ..Default::default() }];
    let method = ria::attribution::Method::Attention;
    report(filter, &name, 5, || {
        ria::explain::explain(model, store, &vocab, &items, &out, 1, method, None, None).expect("the explanation");
    });
    let _ = std::fs::remove_dir_all(&out);
}

/// The frozen-encoder and decoder-only steps, and decoding (MobileNetV2's decoder).
fn decoder_cases(
    filter: &Option<String>,
    arch: &str,
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    img: &ria::tensor::Tensor<f32>,
    (inputs, targets): (&[Vec<usize>], &[Vec<i64>]),
    rng: &mut Rng,
) {
    let steps = 34;
    let mut pool = BufferPool::for_inference();
    report(filter, &format!("{arch} frozen-encoder step b10 180x320 T{steps}"), 3, || {
        store.zero_grads();
        let regions = {
            let mut tape = Tape::inference(store);
            tape.set_pool(pool.hand_over());
            let x = tape.input(img.clone());
            let r = model.encoder.features(&mut tape, x, false);
            let r = tape.value(r).clone();
            pool = tape.into_pool();
            r
        };
        let mut tape = Tape::new(store);
        let r = tape.input(regions);
        let out = model.decoder.teacher_forcing(&mut tape, r, &inputs[..steps]);
        let loss = model.decoder.loss(&mut tape, &out, &targets[..steps], 0);
        tape.backward(loss);
    });
    let feats = uniform::<f32>([10, 60, 1280], -1.0, 1.0, rng);
    report(filter, &format!("decoder-only step b10 60 regions f1280 T{steps}"), 7, || {
        store.zero_grads();
        let mut tape = Tape::new(store);
        let r = tape.input(feats.clone());
        let out = model.decoder.teacher_forcing(&mut tape, r, &inputs[..steps]);
        let loss = model.decoder.loss(&mut tape, &out, &targets[..steps], 0);
        tape.backward(loss);
    });
    let v = Vocabulary::new(ReasonSet::Six);
    // Exactly `steps` words, as PyTorch's side decodes them (bench_pytorch.py).
    let opts = |beam| DescribeOptions { beam, max_words: Some(steps), ignore_eos: true, ..Default::default() };
    let one = uniform::<f32>([1, 3, 180, 320], -2.0, 2.0, rng);
    // Decoding one image, from the image (the encoder's forward included) and from
    // its regions computed beforehand (the decoder alone).
    let cached = {
        let mut tape = Tape::inference(store);
        let x = tape.input(one.clone());
        let r = model.encoder.features(&mut tape, x, false);
        tape.value(r).clone()
    };
    for from_image in [true, false] {
        for (name, width) in [("greedy", 1), ("beam-5", 5)] {
            let case = if from_image {
                format!("{arch} {name} decoding 1 image 180x320 {steps} words")
            } else {
                format!("{name} decoding 60 cached regions f1280 {steps} words")
            };
            report(filter, &case, 5, || {
                let mut tape = Tape::inference(store);
                tape.set_pool(pool.hand_over());
                if from_image {
                    let x = tape.input(one.clone());
                    model.describe(&mut tape, x, &v, &opts(width));
                } else {
                    let features = tape.input(cached.clone());
                    model.describe_features(&mut tape, features, &v, &opts(width));
                }
                pool = tape.into_pool();
            });
        }
    }
}
