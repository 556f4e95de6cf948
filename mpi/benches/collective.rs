//! The all-reduce of data-parallel training (src/dist/), timed on the buffers a step
//! reduces: MobileNetV2's and ResNet50's gradients as ria's model has them. Under
//! `mpirun -n N` the MPI backend (the `ria-mpi` binary's, mpi/src/backend.rs);
//! otherwise N = 2 simulated ranks (threads). Prints `backend<TAB>MB<TAB>median ms`
//! from rank 0.
//!
//! cargo bench -p ria-mpi --bench collective
//! mpirun -n 2 target/release/deps/collective-HASH      (after cargo bench -p ria-mpi --no-run)

use ria::dist::Collective;
use ria::models::RiaModel;
use ria::params::ParamStore;
use std::sync::Arc;
use std::time::Instant;

/// The trainable values of a full model with the paper's settings (`TrainConfig`'s
/// defaults: d = d_e = 128, six reasons, 180×320; gated): what a fine-tuning step
/// reduces; and its batch-norm layers (three small all-reduces each per step with
/// --sync-batchnorm).
fn gradient_len(arch: &str) -> (usize, usize) {
    let cfg = ria::train::config::TrainConfig { arch: arch.into(), gate: true, ..Default::default() };
    let mut store = ParamStore::<f32>::new();
    RiaModel::new(&mut store, ria::train::model_config(&cfg).expect("the paper's model"), &mut ria::rng::Rng::new(0));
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
    let cases = ["mobilenet_v2", "resnet50"].map(|arch| (arch, gradient_len(arch)));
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
    if ria::cli::mpi_processes(Some(ria_mpi::start)).ok().flatten().is_some() {
        cases(ria_mpi::start().expect("MPI")).expect("the cases");
        return;
    }
    for r in ria::dist::threads::run(2, cases) {
        r.expect("the cases");
    }
}
