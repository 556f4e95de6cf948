//! The all-reduce of data-parallel training (src/dist/), timed on the buffers a step
//! reduces: MobileNetV2's and ResNet50's gradients as ria's model has them. Under
//! `mpirun -n N` (built with `--features mpi`) the MPI backend; otherwise N = 2
//! simulated ranks (threads). Prints `backend<TAB>MB<TAB>median ms` from rank 0.
//!
//! cargo bench --bench collective
//! mpirun -n 2 target/mpi/release/deps/collective-HASH      (after cargo bench --no-run --features mpi)

use ria::dist::Collective;
use std::sync::Arc;
use std::time::Instant;

/// Trainable values of the full models at the paper's sizes (d = d_e = 128, six reasons),
/// as `ria inspect` counts them.
const CASES: [(&str, usize); 2] = [("mobilenet_v2", 2_905_421), ("resnet50", 24_528_493)];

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
    for (name, len) in CASES {
        let ms = time(&*dist, len);
        if dist.rank() == 0 {
            println!("{}\t{name} {:.1} MB\t{ms:.2}", dist.describe(), len as f64 * 4.0 / 1e6);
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
