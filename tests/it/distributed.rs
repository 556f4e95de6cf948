//! Data-parallel training (src/dist/) on N simulated ranks against one process: the same
//! global batches in the same order, so N ranks must give the single-process model up to
//! the order of the sums, and the same N twice the same bits.

use super::common;

use common::{fresh_dir, generate, s};
use ria::dist::{share, threads, Collective};
use ria::error::Result;
use ria::nn::layers::BatchNorm2d;
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::tape::Tape;
use ria::tensor::Tensor;
use ria::train::config::{OptimizerKind, TrainConfig};
use ria::train::run::Run;
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// One data set for every test here: 50 frames of 64×96 (35 for training).
fn data() -> &'static Path {
    static DATA: OnceLock<std::path::PathBuf> = OnceLock::new();
    DATA.get_or_init(|| generate("distributed-data", 50, "64x96", 11))
}

/// A small model of `arch`, SGD with a rate large enough that five steps move every
/// layer: batches of 6, 30 training frames (five batches).
fn config(out: &Path, arch: &str, freeze: bool, sync: bool) -> TrainConfig {
    TrainConfig {
        data: data().to_path_buf(),
        out: out.to_path_buf(),
        arch: arch.into(),
        width: Some(if arch == "resnet50" { 8.0 } else { 0.25 }),
        depth: Some(1),
        gate: true,
        image_h: 64,
        image_w: 96,
        hidden: 16,
        embed: 8,
        epochs: 1,
        batch_size: 6,
        max_train: Some(30),
        max_val: Some(6),
        optimizer: OptimizerKind::Sgd,
        lr: 0.05,
        momentum: 0.9,
        attention_reg: 0.1,
        attention_supervision: 1.0,
        freeze_encoder: freeze,
        sync_batchnorm: sync,
        seed: 5,
        force: true,
        ..TrainConfig::default()
    }
}

type Values = Vec<(String, Vec<f32>)>;

/// The smallest scale differences are measured against (see `worst`).
const FLOOR: f64 = 0.01;

fn values(store: &ParamStore<f32>) -> Values {
    store.entries().iter().map(|e| (e.name.clone(), e.value.data.clone())).collect()
}

/// The first `steps` global batches of epoch 1 as `run`'s rank; every value of its store.
fn steps(mut run: Run, steps: usize) -> Result<Values> {
    let (order, size) = (run.epoch_order(), run.cfg.batch_size);
    for k in 0..steps {
        run.step(&order[k * size..(k + 1) * size], false)?;
    }
    Ok(values(&run.store))
}

fn one_process_steps(cfg: &TrainConfig, n: usize) -> Values {
    steps(Run::set_up(cfg.clone(), false, &mut std::io::sink()).unwrap(), n).unwrap()
}

fn one_process(cfg: &TrainConfig) -> Values {
    one_process_steps(cfg, 5)
}

/// Every rank's values after `n` steps on `ranks` simulated ranks.
fn simulated_steps(cfg: &TrainConfig, ranks: usize, n: usize) -> Vec<Values> {
    let out = threads::run(ranks, |dist| steps(Run::set_up_on(cfg.clone(), false, &mut std::io::sink(), dist)?, n));
    out.into_iter().map(|r| r.unwrap()).collect()
}

fn simulated(cfg: &TrainConfig, ranks: usize) -> Vec<Values> {
    simulated_steps(cfg, ranks, 5)
}

/// The largest difference over a tensor relative to its largest magnitude, over all
/// tensors; and the same of the change from `start` (how far training moved them).
fn max_relative(a: &Values, b: &Values) -> f64 {
    worst(a, b).1
}

/// The tensor with the largest relative difference, and that difference: the largest
/// elementwise difference over the tensor's largest magnitude, or over 0.01 where that is
/// smaller. Some tensors are zero in exact arithmetic and hold only rounding noise: the
/// bias of a batch norm whose output feeds a 1×1 convolution and another batch norm
/// (the second one's mean removes it, so its gradient is 0), and that batch norm's
/// running mean; their noise differs between any two orders of summation.
fn worst(a: &Values, b: &Values) -> (String, f64) {
    a.iter()
        .zip(b)
        .map(|((na, va), (nb, vb))| {
            assert_eq!(na, nb);
            let scale = vb.iter().chain(va).fold(0.0f64, |m, v| m.max(v.abs() as f64)).max(FLOOR);
            (na.clone(), va.iter().zip(vb).fold(0.0f64, |m, (x, y)| m.max((x - y).abs() as f64)) / scale)
        })
        .fold((String::new(), 0.0), |w, x| if x.1 > w.1 { x } else { w })
}

fn bits(v: &Values) -> Vec<Vec<u32>> {
    v.iter().map(|(_, d)| d.iter().map(|x| x.to_bits()).collect()).collect()
}

/// `Run::step` on N ranks against one process (f32), for one encoder. Frozen (the
/// decoder alone): the same model up to the order of the sums after five steps.
/// Fine-tuned with synchronized batch norm: the ranks hold the same bits, the same N
/// twice gives the same bits, and after one step the model is one process's to within
/// f32's own error of that step (one process's f32 gradient is itself 1e-4 to 5e-4 from
/// the exact one on these models: `ranks_are_as_accurate_as_one_process`, whose f64
/// twin `f64_ranks_train_the_one_process_model` holds five steps to 1e-9). Per-rank
/// statistics, for contrast, are not the batch's.
fn ranks_equal_one_process(arch: &str) {
    let tag = |what: &str| fresh_dir(&format!("dist-{arch}-{what}"));
    let start =
        values(&Run::set_up(config(&tag("start"), arch, false, true), false, &mut std::io::sink()).unwrap().store);
    let one = one_process(&config(&tag("one-frozen"), arch, true, false));
    let moved = max_relative(&one, &start);
    assert!(moved > 1e-2, "{arch}: five steps moved the decoder by only {moved:.1e}");
    for n in [2, 3] {
        let ranks = simulated(&config(&tag(&format!("n{n}-frozen")), arch, true, false), n);
        let (name, d) = worst(&ranks[0], &one);
        println!("{arch} frozen, five steps: {n} ranks vs one process {d:.2e} at {name} (moved {moved:.2e})");
        assert!(d <= 1e-6, "{arch} frozen: {n} ranks differ from one process by {d:.2e} at {name}");
    }
    let one = one_process_steps(&config(&tag("one"), arch, false, true), 1);
    for n in [2, 3] {
        let cfg = config(&tag(&format!("n{n}")), arch, false, true);
        let ranks = simulated_steps(&cfg, n, 1);
        let (name, d) = worst(&ranks[0], &one);
        println!("{arch} fine-tuned, synchronized batch norm, one step: {n} ranks vs one process {d:.2e} at {name}");
        assert!(d <= 1e-3, "{arch} fine-tuned: {n} ranks differ from one process by {d:.2e} at {name}");
        let (five, again) = (simulated(&cfg, n), simulated(&cfg, n));
        for r in five[1..].iter().chain(&again) {
            assert_eq!(bits(r), bits(&five[0]), "{arch}: {n} ranks: the ranks, or two runs, hold different bits");
        }
    }
    let one = one_process_steps(&config(&tag("one-local"), arch, false, false), 1);
    let ranks = simulated_steps(&config(&tag("n2-local"), arch, false, false), 2, 1);
    let d = max_relative(&ranks[0], &one);
    println!("{arch}: per-rank batch norm, one step, 2 ranks vs one process {d:.2e}");
    assert!(d > 1e-2, "{arch}: per-rank statistics should differ from the batch's ({d:.2e})");
}

#[test]
fn mobilenet_v2_ranks_equal_one_process() {
    ranks_equal_one_process("mobilenet_v2");
}

#[test]
fn resnet_ranks_equal_one_process() {
    ranks_equal_one_process("resnet50");
}

/// Training-mode batch norm and its backward on one tape per rank, each with its share
/// of the batch, against one tape with the whole batch (f64).
#[test]
fn synchronized_batchnorm_is_batchnorm_over_all_ranks_frames() {
    let (n, c, hw) = (5, 3, [4, 3]);
    let mut rng = Rng::new(3);
    let x = ria::nn::init::uniform::<f64>([n, c, hw[0], hw[1]], -2.0, 3.0, &mut rng);
    let dy = ria::nn::init::uniform::<f64>([n, c, hw[0], hw[1]], -1.0, 1.0, &mut rng);
    let plane = c * hw[0] * hw[1];
    let part = |t: &Tensor<f64>, r: std::ops::Range<usize>| {
        Tensor::from_vec([r.len(), c, hw[0], hw[1]], t.data[r.start * plane..r.end * plane].to_vec())
    };
    let all = bn_step(&x, &dy, None);
    for ranks in [2, 3] {
        let out = threads::run(ranks, |dist| {
            let r = share(n, dist.rank(), ranks);
            Ok(bn_step(&part(&x, r.clone()), &part(&dy, r), Some(dist)))
        });
        let out: Vec<BnStep> = out.into_iter().map(|r| r.unwrap()).collect();
        let cat = |f: fn(&BnStep) -> &Vec<f64>| out.iter().flat_map(|o| f(o).clone()).collect::<Vec<f64>>();
        let sum = |f: fn(&BnStep) -> &Vec<f64>| {
            (0..c).map(|k| out.iter().map(|o| f(o)[k]).sum::<f64>()).collect::<Vec<f64>>()
        };
        close(&cat(|o| &o.y), &all.y, "y");
        close(&cat(|o| &o.dx), &all.dx, "dx");
        close(&sum(|o| &o.dgamma), &all.dgamma, "dgamma");
        close(&sum(|o| &o.dbeta), &all.dbeta, "dbeta");
        for o in &out {
            close(&o.running, &all.running, "running statistics");
        }
    }
}

struct BnStep {
    y: Vec<f64>,
    dx: Vec<f64>,
    dgamma: Vec<f64>,
    dbeta: Vec<f64>,
    running: Vec<f64>,
}

fn bn_step(x: &Tensor<f64>, dy: &Tensor<f64>, sync: Option<Arc<dyn Collective>>) -> BnStep {
    let c = x.shape.dim(1);
    let mut store = ParamStore::<f64>::new();
    let bn = BatchNorm2d::new(&mut store, "bn", c);
    store.value_mut(bn.weight).data = (0..c).map(|k| 0.5 + k as f64).collect();
    store.value_mut(bn.bias).data = (0..c).map(|k| 0.1 * k as f64 - 0.2).collect();
    let (y, dx) = {
        let mut tape = Tape::new(&mut store);
        if let Some(d) = sync {
            tape.sync_batchnorm(ria::dist::batchnorm::SyncBatchNorm::new(d));
        }
        let xv = tape.input_with_grad(x.clone());
        let (g, b) = (tape.param(bn.weight), tape.param(bn.bias));
        let y = tape.batchnorm2d(xv, g, b, &bn.state, true);
        let yv = tape.data(y).to_vec();
        let grads = tape.backward_from(y, dy.clone());
        (yv, grads.get(xv).expect("dx").data.clone())
    };
    let grad = |id| store.grad(id).expect("a gradient").data.clone();
    let mut running = store.value(bn.state.running_mean).data.clone();
    running.extend(&store.value(bn.state.running_var).data);
    BnStep { y, dx, dgamma: grad(bn.weight), dbeta: grad(bn.bias), running }
}

fn close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-11 * (1.0 + y.abs()), "{what}[{i}]: {x} against {y}");
    }
}

/// Settings that cannot be shared out, and ranks that disagree, are refused on every
/// rank with a message that says why.
#[test]
fn bad_setups_are_refused_with_reasons() {
    let out = fresh_dir("dist-bad");
    let mut cfg = config(&out, "mobilenet_v2", false, true);
    cfg.batch_size = 2;
    let err = threads::first_failure(threads::run(3, |d| {
        Run::set_up_on(cfg.clone(), false, &mut std::io::sink(), d).map(|_| ())
    }))
    .unwrap_err();
    assert!(err.message().contains("3 ranks for a global batch of 2"), "{err}");
    // The last batch (35 frames in batches of 6: 5 frames) cannot give 6 synchronized ranks a frame each.
    let mut cfg = config(&out, "mobilenet_v2", false, true);
    (cfg.max_train, cfg.batch_size) = (None, 6);
    let err = threads::first_failure(threads::run(6, |d| {
        Run::set_up_on(cfg.clone(), false, &mut std::io::sink(), d).map(|_| ())
    }))
    .unwrap_err();
    assert!(err.message().contains("--sync-batchnorm with 6 ranks") && err.message().contains("holds 5"), "{err}");
    // A rank started with other settings.
    let cfg = config(&out, "mobilenet_v2", false, true);
    let err = threads::first_failure(threads::run(2, |d| {
        let mut mine = cfg.clone();
        if d.rank() == 1 {
            mine.lr = 0.1;
        }
        Run::set_up_on(mine, false, &mut std::io::sink(), d).map(|_| ())
    }))
    .unwrap_err();
    assert!(err.message().contains("disagree on the settings") && err.message().contains("rank 1"), "{err}");
    // A rank that sees other frames.
    let samples = ria::data::bddoia::load_splits(
        data(),
        ria::data::bddoia::SplitMode::Official,
        5,
        &ria::data::bddoia::LoadOptions {
            set: ria::data::reasons::ReasonSet::Six,
            missing_images: ria::data::bddoia::MissingImages::Skip,
            require_reason: false,
        },
    )
    .unwrap();
    let err = threads::first_failure(threads::run(2, |d| {
        let train = &samples.train.samples[..if d.rank() == 1 { 20 } else { 21 }];
        ria::train::parallel::check_ranks(&*d, &cfg, train, &samples.val.samples)
    }))
    .unwrap_err();
    assert!(err.message().contains("disagree on the data") && err.message().contains("20 training"), "{err}");
    assert!(!out.exists(), "{}: a refused set-up wrote the run folder", s(&out));
}

/// The data-parallel step in f64 (`Run::step`'s scheme with the same library pieces:
/// each rank's share, the loss over the global batch, synchronized batch norm, the
/// gradients summed over the ranks, SGD): five steps of N ranks train the one-process
/// model to 1e-9, both encoders fine-tuned. In f64 the order of the sums no longer
/// hides what the scheme computes.
#[test]
fn f64_ranks_train_the_one_process_model() {
    for arch in ["mobilenet_v2", "resnet50"] {
        let cfg = config(&fresh_dir("dist-f64"), arch, false, true);
        let opts = ria::data::bddoia::LoadOptions {
            set: cfg.reasons,
            missing_images: ria::data::bddoia::MissingImages::Skip,
            require_reason: false,
        };
        let samples = ria::data::bddoia::load_splits(data(), cfg.split, cfg.seed, &opts).unwrap().train.samples;
        let one = f64_steps(&cfg, &samples, None);
        for n in [2, 3] {
            let ranks: Vec<_> =
                threads::run(n, |d| Ok(f64_steps(&cfg, &samples, Some(d)))).into_iter().map(|r| r.unwrap()).collect();
            let none = String::new();
            let d = ranks[0]
                .iter()
                .zip(&one)
                .map(|((name, a), (_, b))| {
                    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(FLOOR);
                    (name, a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale)
                })
                .fold((&none, 0.0), |w, x| if x.1 > w.1 { x } else { w });
            println!("{arch} f64, five steps: {n} ranks vs one process {:.2e} at {}", d.1, d.0);
            assert!(d.1 <= 1e-9, "{arch} f64: {n} ranks differ from one process by {:.2e} at {}", d.1, d.0);
        }
    }
}

fn f64_steps(
    cfg: &TrainConfig,
    samples: &[ria::data::bddoia::Sample],
    dist: Option<Arc<dyn Collective>>,
) -> Vec<(String, Vec<f64>)> {
    use ria::optim::Optimizer;
    let mut store = ParamStore::<f64>::new();
    let model = ria::models::RiaModel::new(&mut store, ria::train::model_config(cfg).unwrap(), &mut Rng::new(cfg.seed));
    let vocab = ria::data::reasons::Vocabulary::new(cfg.reasons);
    let mut sgd = ria::optim::Sgd::<f64>::with_momentum(cfg.lr, cfg.momentum, cfg.weight_decay);
    let (rank, n) = dist.as_ref().map_or((0, 1), |d| (d.rank(), d.size()));
    let b = cfg.batch_size;
    for k in 0..5 {
        let mine: Vec<&ria::data::bddoia::Sample> = samples[k * b..(k + 1) * b][share(b, rank, n)].iter().collect();
        store.zero_grads();
        let images = ria::data::loader::load_images(&mine, cfg.image_h, cfg.image_w).unwrap().cast::<f64>();
        let targets = ria::train::batch_reason_targets(&mine, &model, &vocab).unwrap();
        {
            let mut tape = Tape::new(&mut store);
            if let Some(d) = &dist {
                tape.sync_batchnorm(ria::dist::batchnorm::SyncBatchNorm::new(d.clone()));
            }
            let x = tape.input(images);
            let f = model.encoder.features(&mut tape, x, true);
            let mut loss = ria::train::batch_loss(&mut tape, &model, f, &mine, &vocab, cfg, Some(&targets));
            if mine.len() != b {
                loss = tape.scale(loss, mine.len() as f64 / b as f64);
            }
            tape.backward(loss);
        }
        if let Some(d) = &dist {
            ria::dist::reduce_gradients(&**d, &mut store, &[]).unwrap();
        }
        ria::optim::clip_grad_norm(&mut store, cfg.clip);
        sgd.step(&mut store);
    }
    store.entries().iter().map(|e| (e.name.clone(), e.value.data.clone())).collect()
}

/// One backward through an encoder in f32 with synchronized batch norm on 3 ranks, and
/// in one process, each against the exact (f64) gradient: the ranks' gradient is as
/// close to the exact one as one process's (within 2×, per tensor). Tensors whose exact
/// gradient is zero (the batch-normalized biases `worst` describes) are left out.
#[test]
fn ranks_are_as_accurate_as_one_process() {
    for arch in ["mobilenet_v2", "resnet50"] {
        let width = if arch == "resnet50" { 8.0 } else { 0.25 };
        let enc = ria::models::EncoderConfig::from_arch_with_stride(arch, Some(width), Some(1), 32).unwrap();
        let cfg = common::six_reason_config(enc, 16, 8, true, (64, 96));
        let x = ria::nn::init::uniform::<f64>([6, 3, 64, 96], -2.0, 2.0, &mut Rng::new(9));
        let exact = encoder_grads::<f64>(&cfg, x.clone(), None, 0);
        let one = encoder_grads::<f32>(&cfg, x.cast::<f32>(), None, 0);
        let plane = 3 * 64 * 96;
        let three: Vec<Grads> = threads::run(3, |d| {
            let r = share(6, d.rank(), 3);
            let part = Tensor::from_vec([r.len(), 3, 64, 96], x.data[r.start * plane..r.end * plane].to_vec());
            Ok(encoder_grads::<f32>(&cfg, part.cast::<f32>(), Some(d), r.start))
        })
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
        let largest = exact.iter().flat_map(|(_, g)| g).fold(0.0f64, |m, v| m.max(v.abs()));
        let (mut worst_one, mut worst_ranks) = (0.0f64, 0.0f64);
        for (k, (name, e)) in exact.iter().enumerate() {
            let scale = e.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if scale < 1e-9 * largest {
                continue;
            }
            let err = |g: &[f64]| g.iter().zip(e).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / scale;
            let summed: Vec<f64> = (0..e.len()).map(|i| three.iter().map(|t| t[k].1[i]).sum()).collect();
            let (e1, e3) = (err(&one[k].1), err(&summed));
            (worst_one, worst_ranks) = (worst_one.max(e1), worst_ranks.max(e3));
            assert!(
                e3 <= 2.0 * e1 + 1e-6,
                "{arch} {name}: 3 ranks {e3:.1e} from the exact gradient, one process {e1:.1e}"
            );
        }
        println!("{arch}: f32 gradient vs exact, worst tensor: one process {worst_one:.1e}, 3 ranks {worst_ranks:.1e}");
    }
}

type Grads = Vec<(String, Vec<f64>)>;

/// The encoder's parameter gradients of Σ features ⊙ seed, the seed a fixed pattern of
/// each frame's global index (`first`: this share's first frame).
fn encoder_grads<T: ria_kernels::Float>(
    cfg: &ria::models::ModelConfig,
    x: Tensor<T>,
    dist: Option<Arc<dyn Collective>>,
    first: usize,
) -> Grads {
    let mut store = ParamStore::<T>::new();
    let model = ria::models::RiaModel::new(&mut store, cfg.clone(), &mut Rng::new(1));
    {
        let mut tape = Tape::new(&mut store);
        if let Some(d) = dist {
            tape.sync_batchnorm(ria::dist::batchnorm::SyncBatchNorm::new(d));
        }
        let xv = tape.input(x);
        let f = model.encoder.features(&mut tape, xv, true);
        let shape = tape.shape(f).clone();
        let per = shape.numel() / shape.dim(0);
        let seed = (0..shape.numel()).map(|i| T::from_f64((((i + first * per) * 7919) % 101) as f64 / 101.0 - 0.5));
        tape.backward_from(f, Tensor::from_vec(shape, seed.collect()));
    }
    let grads = store.entries().iter().filter_map(|e| e.grad.as_ref().map(|g| (e.name.clone(), g)));
    grads.map(|(n, g)| (n, g.data.iter().map(|v| v.to_f64()).collect())).collect()
}

/// A frozen-encoder run of 2 simulated ranks for one epoch, resumed for a second one on 3
/// ranks, ends with the model of 3 ranks for both epochs (up to the order of the sums):
/// the position is global, the feature cache was computed by two ranks and read by three.
#[test]
fn resume_with_another_rank_count() {
    use std::sync::atomic::AtomicBool;
    let stop = AtomicBool::new(false);
    let train = |cfg: &TrainConfig, resume: bool, n: usize| {
        let out = threads::run(n, |d| ria::train::train_on(cfg.clone(), resume, &stop, &mut std::io::sink(), d));
        threads::first_failure(out).unwrap();
    };
    let (a, b) = (fresh_dir("dist-resume-a"), fresh_dir("dist-resume-b"));
    let mut cfg = config(&a, "mobilenet_v2", true, false);
    train(&cfg, false, 2);
    cfg.epochs = 2;
    let mut saved = TrainConfig::of_run(&a).unwrap();
    saved.epochs = 2;
    train(&saved, true, 3);
    cfg.out = b.clone();
    train(&cfg, false, 3);
    let read = |dir: &Path| -> Values {
        let mut t = ria::weights::read_tensors(&dir.join("model.safetensors")).unwrap();
        t.sort_by(|x, y| x.0.cmp(&y.0));
        t.into_iter().map(|(n, v): (String, Tensor<f32>)| (n, v.data)).collect()
    };
    let (name, d) = worst(&read(&a), &read(&b));
    println!("resumed on another rank count vs uninterrupted: {d:.2e} at {name}");
    assert!(d <= 1e-6, "resumed with 3 ranks after 2: {d:.2e} from 3 ranks throughout, at {name}");
    let metrics = std::fs::read_to_string(a.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 2);
    assert!(metrics.contains("\"communication_seconds\""), "{metrics}");
}

/// `ria train --simulate-ranks 2` end to end through the binary.
#[test]
fn the_command_line_trains_on_simulated_ranks() {
    let out = fresh_dir("dist-cli");
    let mut args = vec!["train", "--data", s(data()), "--out", s(&out)];
    args.extend(common::TINY_MODEL);
    args.extend(["--epochs", "1", "--batch-size", "6", "--max-train", "12", "--max-val", "6"]);
    args.extend(["--sync-batchnorm", "--simulate-ranks", "2"]);
    let (ok, stdout, stderr) = common::ria(&args);
    assert!(ok, "{stdout}{stderr}");
    assert!(stderr.contains("data-parallel: 2 simulated ranks"), "{stderr}");
    assert!(stderr.contains("rank 1: compute"), "{stderr}");
    assert!(out.join("model.safetensors").exists());
}

/// A rank that fails while another is inside a synchronized batch norm's all-reduce (the
/// first collective of its step) ends that step with an error naming the rank and why,
/// where an op could once only panic.
#[test]
fn a_failed_rank_ends_a_synchronized_batch_norm_step_with_its_error() {
    let out = fresh_dir("sync-batchnorm-failure");
    let cfg = config(&out, "mobilenet_v2", false, true);
    let results = threads::run(2, |dist| {
        let run = Run::set_up_on(cfg.clone(), false, &mut std::io::sink(), dist.clone())?;
        dist.barrier()?;
        if dist.rank() == 1 {
            return Err(ria::error::Error::new("its disk is gone"));
        }
        // A panic would end an MPI rank without a word: it must not be one.
        let step = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| steps(run, 1)));
        step.unwrap_or_else(|_| Err(ria::error::Error::new("the step panicked")))
    });
    let message = results[0].as_ref().expect_err("rank 0's step fails").message().to_string();
    assert_eq!(message, "synchronized batch norm: rank 1 failed: its disk is gone");
    let reported = threads::first_failure(results).expect_err("the ranks fail");
    assert!(reported.message().contains("rank 1 failed: its disk is gone"), "{}", reported.message());
}
