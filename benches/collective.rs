//! The all-reduce of data-parallel training (src/dist/), timed on the buffers a step
//! reduces: MobileNetV2's and ResNet50's gradients as ria's model has them. Under
//! `mpirun -n N` (built with `--features mpi`) the MPI backend; otherwise N = 2
//! simulated ranks (threads). Prints `backend<TAB>MB<TAB>median ms` from rank 0.
//!
//! cargo bench --bench collective
//! mpirun -n 2 target/mpi/release/deps/collective-HASH      (after cargo bench --no-run --features mpi)

use ria::data::reasons::{ReasonSet, Vocabulary};
use ria::dist::Collective;
use ria::models::{EncoderConfig, MobileNetV2Config, ModelConfig, ResNetConfig, RiaModel};
use ria::params::ParamStore;
use std::sync::Arc;
use std::time::Instant;

/// The trainable values of a full model at the paper's sizes (d = d_e = 128, six
/// reasons, gated): what a fine-tuning step reduces; and its batch-norm layers (three
/// small all-reduces each per step with --sync-batchnorm).
fn gradient_len(encoder: EncoderConfig) -> (usize, usize) {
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
    let mut store = ParamStore::<f32>::new();
    RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(0));
    let bn = store.entries().iter().filter(|e| e.name.ends_with(".running_mean")).count();
    (store.parameter_count(), bn)
}

fn time(dist: &dyn Collective, len: usize) -> f64 {
    let mut buf: Vec<f32> = (0..len).map(|i| (i % 97) as f32 * 1e-3 + dist.rank() as f32).collect();
    dist.all_reduce_f32(&mut buf).expect("all-reduce");
    let mut times: Vec<f64> = (0..7)
        .map(|_| {
            dist.barrier().expect("barrier");
            let t = Instant::now();
            dist.all_reduce_f32(&mut buf).expect("all-reduce");
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn cases(dist: Arc<dyn Collective>) -> ria::error::Result<()> {
    let cases = [
        ("mobilenet_v2", gradient_len(EncoderConfig::MobileNetV2(MobileNetV2Config::STANDARD))),
        ("resnet50", gradient_len(EncoderConfig::ResNet(ResNetConfig::RESNET50))),
    ];
    for (name, (len, bn)) in cases {
        let ms = time(&*dist, len);
        // One synchronized batch norm's forward sums: 2048 channels and a count.
        let small = time(&*dist, 2049);
        if dist.rank() == 0 {
            let mb = len as f64 * 4.0 / 1e6;
            println!(
                "{}\t{name} gradients {mb:.1} MB\t{ms:.2} ms\t{bn} batch norms, 2049 values\t{small:.3} ms",
                dist.describe()
            );
        }
    }
    Ok(())
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    #[cfg(feature = "mpi")]
    if ria::cli::mpi_processes().ok().flatten().is_some() {
        cases(ria::cli::mpi_collective().expect("MPI")).expect("the cases");
        return;
    }
    for r in ria::dist::threads::run(2, cases) {
        r.expect("the cases");
    }
}
