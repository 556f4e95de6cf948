//! The machine's own yardstick: the f32 FMA throughput of its widest vector unit, on 1
//! and on all threads (docs/performance.md quotes each GEMM-bound case as a share of it).
//!
//! Each thread runs `CHAINS` independent fused multiply-add chains, acc ← acc·a + b, in
//! registers: enough chains to cover the FMA latency (4 cycles) times the FMA ports (2)
//! on every CPU this project runs on, and nothing but FMAs in the loop. A chain of one
//! vector does 2·lanes flops per FMA. The median of several runs is printed as GFLOP/s,
//! one line per case in `benches/engine.rs`'s format (name, tab, figure).
//!
//!   cargo bench --bench peak

use std::time::Instant;

const CHAINS: usize = 12;
const ITERATIONS: u64 = 50_000_000;

#[cfg(target_arch = "x86_64")]
mod fma {
    use super::{CHAINS, ITERATIONS};
    use std::arch::x86_64::*;

    /// FMAs done: ITERATIONS · CHAINS vectors of 16 lanes.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn avx512(seed: f32) -> f32 {
        let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(seed * 1e-7));
        let mut acc = [_mm512_set1_ps(seed); CHAINS];
        for _ in 0..ITERATIONS {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        acc.iter().map(|&v| _mm512_reduce_add_ps(v)).sum()
    }

    /// FMAs done: ITERATIONS · CHAINS vectors of 8 lanes.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn avx2(seed: f32) -> f32 {
        let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(seed * 1e-7));
        let mut acc = [_mm256_set1_ps(seed); CHAINS];
        for _ in 0..ITERATIONS {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        let mut out = [0.0f32; 8];
        let mut total = 0.0;
        for v in acc {
            _mm256_storeu_ps(out.as_mut_ptr(), v);
            total += out.iter().sum::<f32>();
        }
        total
    }
}

/// A vector unit: its name, its f32 lanes, and one thread's run.
type Unit = (&'static str, usize, fn(f32) -> f32);

/// The widest unit this CPU has.
#[cfg(target_arch = "x86_64")]
fn unit() -> Option<Unit> {
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F.
        Some(("avx512", 16, |s| unsafe { fma::avx512(s) }))
    } else if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA.
        Some(("avx2", 8, |s| unsafe { fma::avx2(s) }))
    } else {
        None
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn unit() -> Option<Unit> {
    None
}

fn main() {
    let Some((name, lanes, run)) = unit() else {
        println!("peak: no AVX2 or AVX-512 unit on this CPU");
        return;
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads: usize = std::env::var("RIA_THREADS").ok().and_then(|t| t.parse().ok()).unwrap_or(cores);
    for t in [1, threads].into_iter().collect::<std::collections::BTreeSet<_>>() {
        let mut rates = Vec::new();
        for round in 0..5 {
            let start = Instant::now();
            let sums: Vec<f32> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..t).map(|i| s.spawn(move || run(1.0 + (round * t + i) as f32))).collect();
                handles.into_iter().map(|h| h.join().expect("a peak thread")).collect()
            });
            let seconds = start.elapsed().as_secs_f64();
            std::hint::black_box(sums);
            let flops = 2.0 * (ITERATIONS as f64) * (CHAINS * lanes * t) as f64;
            rates.push(flops / seconds / 1e9);
        }
        rates.sort_by(f64::total_cmp);
        println!("peak f32 FMA {name} {t} thread{}\t{:.1}", if t == 1 { "" } else { "s" }, rates[rates.len() / 2]);
    }
}
