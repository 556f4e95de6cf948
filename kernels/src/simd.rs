//! Runtime choice of the vector unit. `ria` is built for baseline x86-64 (SSE2, four
//! f32 lanes) so that one binary runs anywhere; the hot loops that are not GEMMs
//! (faer picks its own kernels) are compiled a second and third time with AVX2 and
//! AVX-512 enabled and the widest one the CPU has is called.
//!
//! The three versions compute bit-for-bit the same thing: Rust never fuses a multiply
//! and an add unless asked to, and every reduction in these loops spells out its
//! order (see `conv::dot`), so wider registers change the speed and nothing else.

/// `simd_dispatch!(vis fn name<T>(args) => body);` defines `name`, which calls
/// `body(args)` compiled for AVX-512, AVX2 or baseline x86-64, whichever is the widest
/// this CPU runs. `body` should be `#[inline(always)]` so that it is compiled inside
/// each version.
macro_rules! simd_dispatch {
    ($vis:vis fn $name:ident<$t:ident $(, $g:ident : $bound:path)*>($($arg:ident : $ty:ty),* $(,)?) => $body:ident) => {
        $crate::simd::simd_dispatch!($vis fn $name<$t $(, $g: $bound)*>($($arg: $ty),*) -> () => $body);
    };
    ($vis:vis fn $name:ident<$t:ident $(, $g:ident : $bound:path)*>($($arg:ident : $ty:ty),* $(,)?) -> $ret:ty => $body:ident) => {
        $vis fn $name<$t: $crate::Float $(, $g: $bound)*>($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                unsafe fn avx512<$t: $crate::Float $(, $g: $bound)*>($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2<$t: $crate::Float $(, $g: $bound)*>($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                match $crate::simd::level() {
                    // SAFETY: `level` reported that this CPU has these features.
                    $crate::simd::Level::Avx512 => return unsafe { avx512($($arg),*) },
                    $crate::simd::Level::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::simd::Level::Baseline => {}
                }
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use simd_dispatch;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Baseline,
    Avx2,
    Avx512,
}

thread_local! {
    static CAP: std::cell::Cell<Option<Level>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with the level capped at `cap` on this thread (tests use it, in a
/// one-thread pool, to check that every level gives the same bits).
pub fn with_level_cap<R>(cap: Level, f: impl FnOnce() -> R) -> R {
    let old = CAP.with(|c| c.replace(Some(cap)));
    let r = f();
    CAP.with(|c| c.set(old));
    r
}

/// The widest vector unit this CPU has, capped by `RIA_SIMD=baseline|avx2` and by
/// `with_level_cap`.
pub fn level() -> Level {
    let cap = CAP.with(|c| c.get());
    let machine = machine_level();
    cap.map_or(machine, |cap| machine.min_by_rank(cap))
}

fn machine_level() -> Level {
    use std::sync::OnceLock;
    static LEVEL: OnceLock<Level> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let cap = match std::env::var("RIA_SIMD").as_deref() {
            Ok("baseline") => Level::Baseline,
            Ok("avx2") => Level::Avx2,
            _ => Level::Avx512,
        };
        detected().min_by_rank(cap)
    })
}

impl Level {
    fn rank(self) -> u8 {
        match self {
            Level::Baseline => 0,
            Level::Avx2 => 1,
            Level::Avx512 => 2,
        }
    }
    fn min_by_rank(self, other: Level) -> Level {
        if self.rank() <= other.rank() {
            self
        } else {
            other
        }
    }
}

fn detected() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f") && has!("avx512vl") && has!("avx2") && has!("fma") {
            return Level::Avx512;
        }
        if has!("avx2") && has!("fma") {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::Activation;
    use crate::batchnorm::{batchnorm2d_eval_act_inplace, BatchNormParams};
    use crate::conv::{conv2d_backward, conv2d_forward, Conv2dParams};
    use crate::testing::random_vec;
    use crate::Par;

    /// Every kernel with SIMD versions, at every level this CPU has: the same bits.
    /// (One long list on purpose: each kernel runs once per level inside the same
    /// capped pool, and its output joins one vector of bits compared across levels.)
    #[test]
    fn every_level_gives_the_same_bits() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let run = |cap: Level| {
            pool.install(|| {
                with_level_cap(cap, || {
                    let mut out = Vec::new();
                    convolutions(&mut out);
                    batch_norms_and_pointwise(&mut out);
                    attention_and_lstm(&mut out);
                    (level(), out)
                })
            })
        };
        let (top, reference) = run(Level::Avx512);
        for cap in [Level::Avx2, Level::Baseline] {
            let (got_level, got) = run(cap);
            assert!(got_level.rank() <= cap.rank());
            assert!(got == reference, "{got_level:?} and {top:?} differ");
        }
    }

    /// Grouped 3×3 convolutions at strides 1 and 2 and a channel multiplier, forward and
    /// back: their bits appended to `out`.
    fn convolutions(out: &mut Vec<u32>) {
        for (stride, mult) in [(1, 1), (2, 1), (1, 2)] {
            let p = Conv2dParams {
                groups: 6,
                stride_h: stride,
                stride_w: stride,
                ..Conv2dParams::square(2, 6, 13, 37, 6 * mult, 3, 1, 1)
            };
            let x = random_vec(1, p.x_len());
            let w = random_vec(2, p.w_len());
            let dy = random_vec(3, p.y_len());
            let mut y = vec![0.0f32; p.y_len()];
            conv2d_forward(&mut y, &x, &w, None, &p, Par::Seq);
            let (mut dx, mut dw) = (vec![0.0f32; p.x_len()], vec![0.0f32; p.w_len()]);
            conv2d_backward(Some(&mut dx), crate::GradStore::Add, Some(&mut dw), None, &dy, &x, &w, &p, Par::Seq);
            out.extend(y.iter().chain(&dx).chain(&dw).map(|v| v.to_bits()));
        }
    }

    /// Batch norm in eval (with each fused activation) and training, forward and back,
    /// and the pointwise ops through map_into / accumulate_mapped / zip_into / accumulate.
    fn batch_norms_and_pointwise(out: &mut Vec<u32>) {
        let p = BatchNormParams::new(2, 3, 45);
        for act in [Activation::Identity, Activation::Relu, Activation::Relu6] {
            let mut y: Vec<f32> = random_vec(4, 2 * 3 * 45).iter().map(|v| 9.0 * v).collect();
            let (m, g, b) = (random_vec(5, 3), random_vec(6, 3), random_vec(7, 3));
            batchnorm2d_eval_act_inplace(&mut y, &m, &[0.5, 2.0, 1.0], &g, &b, act, &p);
            out.extend(y.iter().map(|v| v.to_bits()));
        }
        // Batchnorm training (the sums of simd::sum*, the pointwise passes).
        let x: Vec<f32> = random_vec(8, p.len()).iter().map(|v| 3.0 * v + 1.0).collect();
        let dy = random_vec(9, x.len());
        let (g, b) = (random_vec(10, 3), random_vec(11, 3));
        let (mut y, mut mean, mut invstd, mut rm, mut rv) =
            (vec![0.0f32; x.len()], vec![0.0; 3], vec![0.0; 3], vec![0.0; 3], vec![1.0; 3]);
        crate::batchnorm::batchnorm2d_train_forward(
            &mut y,
            &mut mean,
            &mut invstd,
            &mut rm,
            &mut rv,
            &x,
            &g,
            &b,
            Activation::Identity,
            &p,
        );
        let (mut dx, mut dg, mut db) = (vec![0.0f32; x.len()], vec![0.0; 3], vec![0.0; 3]);
        crate::batchnorm::batchnorm2d_train_backward(
            Some(&mut dx),
            crate::GradStore::Add,
            Some(&mut dg),
            Some(&mut db),
            &dy,
            &x,
            &mean,
            &invstd,
            &g,
            &b,
            Activation::Identity,
            &p,
        );
        // Pointwise ops through map_into / accumulate_mapped / zip_into / accumulate.
        let mut r = vec![0.0f32; x.len()];
        crate::activation::relu6_forward(&mut r, &x);
        crate::activation::relu6_backward(&mut dx, crate::GradStore::Add, &dy, &r);
        crate::activation::sigmoid_forward(&mut r, &y);
        crate::elementwise::mul_forward(&mut y, &r, &x);
        crate::elementwise::accumulate(&mut dx, &y);
        crate::activation::tanh_forward(&mut r, &x);
        for v in [&y, &r, &rm, &rv, &dx, &dg, &db] {
            out.extend(v.iter().map(|v| v.to_bits()));
        }
    }

    /// The attention (dot products, row updates, softmax) and the LSTM's gates (sigmoid
    /// and tanh through exp_nonpositive_f32), forward and back.
    fn attention_and_lstm(out: &mut Vec<u32>) {
        // The attention (dot products, row updates, softmax) and the LSTM's
        // gates (sigmoid and tanh through exp_nonpositive_f32), forward and back.
        // (dim 85: one block of 64 context columns held in registers, and a tail.)
        let ap = crate::attention::AttentionParams { batch: 3, regions: 37, dim: 85 };
        let xa: Vec<f32> = random_vec(12, 3 * 37 * 85).iter().map(|v| 4.0 * v).collect();
        let ha: Vec<f32> = random_vec(13, 3 * 85).iter().map(|v| 4.0 * v).collect();
        let (mut ctx, mut alpha) = (vec![0.0f32; 3 * 85], vec![0.0f32; 3 * 37]);
        crate::attention::attention_forward(&mut ctx, &mut alpha, &xa, &ha, &ap);
        let (mut dxa, mut dha) = (vec![0.0f32; xa.len()], vec![0.0f32; ha.len()]);
        let (dctx, dalpha) = (random_vec(14, 3 * 85), random_vec(15, 3 * 37));
        crate::attention::attention_backward(
            Some(&mut dxa),
            Some(&mut dha),
            Some(&dctx),
            Some(&dalpha),
            &xa,
            &ha,
            &alpha,
            &ap,
        );
        use crate::lstm::*;
        let lp = LstmCellParams { batch: 2, input_size: 19, hidden_size: 23, weights_transposed: false };
        let (wih, whh) = (random_vec(16, 4 * 23 * 19), random_vec(17, 4 * 23 * 23));
        let (bih, bhh) = (random_vec(18, 4 * 23), random_vec(19, 4 * 23));
        let lw = LstmWeights { weight_ih: &wih, weight_hh: &whh, bias_ih: &bih, bias_hh: &bhh };
        let xl: Vec<f32> = random_vec(20, 2 * 19).iter().map(|v| 6.0 * v).collect();
        let (hl, cl) = (random_vec(21, 2 * 23), random_vec(22, 2 * 23));
        let (mut ho, mut co) = (vec![0.0f32; 2 * 23], vec![0.0f32; 2 * 23]);
        let (mut gates, mut tanh_c) = (vec![0.0f32; 2 * 4 * 23], vec![0.0f32; 2 * 23]);
        lstm_cell_forward(&mut ho, &mut co, &mut gates, &mut tanh_c, &xl, &hl, &cl, &lw, &lp, Par::Seq);
        for v in [&ctx, &alpha, &dxa, &dha, &ho, &co, &gates, &tanh_c] {
            out.extend(v.iter().map(|v| v.to_bits()));
        }
    }
}

/// Sums with a fixed order that vectorizes: lane j of 16 takes the elements i ≡ j
/// (mod 16) of the whole chunks, in order; then the lanes are added in order 0..16, then
/// the remaining elements in order. The order depends on the length only, so the result
/// is the same on every thread count and every SIMD level. (Written as elementwise adds
/// of a chunk into the lanes, which the compiler turns into one vector add: an indexed
/// loop over the lanes stays scalar.)
#[inline(always)]
fn fold_lanes<T: crate::Float>(lanes: [T; 16], rest: T) -> T {
    lanes.iter().fold(T::ZERO, |a, &l| a + l) + rest
}

simd_dispatch!(pub fn sum<T>(x: &[T]) -> T => sum_body);
simd_dispatch!(pub fn sum_sq_dev<T>(x: &[T], mean: T) -> T => sum_sq_dev_body);
simd_dispatch!(pub fn sum_and_dot_dev<T>(d: &[T], x: &[T], mean: T) -> (T, T) => sum_and_dot_dev_body);
simd_dispatch!(pub fn sum_and_dot_dev_gated<T, F: Fn(T, T) -> T>(d: &[T], x: &[T], mean: T, f: &F) -> (T, T) => sum_and_dot_dev_gated_body);

/// Σ x
#[inline(always)]
fn sum_body<T: crate::Float>(x: &[T]) -> T {
    let mut lanes = [T::ZERO; 16];
    let chunks = x.chunks_exact(16);
    let rest = chunks.remainder().iter().fold(T::ZERO, |a, &v| a + v);
    for c in chunks {
        for (l, &v) in lanes.iter_mut().zip(c) {
            *l += v;
        }
    }
    fold_lanes(lanes, rest)
}

/// Σ a·b over equal lengths, in the lane order of `sum`; inlined into the dispatched
/// bodies that call it (the attention kernel's), so it runs at their vector width.
#[inline(always)]
pub(crate) fn dot_body<T: crate::Float>(a: &[T], b: &[T]) -> T {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut lanes = [T::ZERO; 16];
    let (ac, bc) = (a.chunks_exact(16), b.chunks_exact(16));
    let rest = ac.remainder().iter().zip(bc.remainder()).fold(T::ZERO, |acc, (&x, &y)| acc + x * y);
    for (ca, cb) in ac.zip(bc) {
        for ((l, &x), &y) in lanes.iter_mut().zip(ca).zip(cb) {
            *l += x * y;
        }
    }
    fold_lanes(lanes, rest)
}

/// Σ (x − mean)²
#[inline(always)]
fn sum_sq_dev_body<T: crate::Float>(x: &[T], mean: T) -> T {
    let mut lanes = [T::ZERO; 16];
    let chunks = x.chunks_exact(16);
    let rest = chunks.remainder().iter().fold(T::ZERO, |a, &v| a + (v - mean) * (v - mean));
    for c in chunks {
        for (l, &v) in lanes.iter_mut().zip(c) {
            *l += (v - mean) * (v - mean);
        }
    }
    fold_lanes(lanes, rest)
}

/// (Σ d, Σ d·(x − mean)) over equal lengths: `sum_and_dot_dev_gated_body` of d itself.
#[inline(always)]
fn sum_and_dot_dev_body<T: crate::Float>(d: &[T], x: &[T], mean: T) -> (T, T) {
    sum_and_dot_dev_gated_body(d, x, mean, &|d, _| d)
}

/// (Σ e, Σ e·(x − mean)) of e = f(d, x) (a gradient through a gate computed from x),
/// without e stored: Σ e in the lane order of `sum`, as two passes (one loop with two
/// lane arrays did not vectorize: 5× slower).
#[inline(always)]
fn sum_and_dot_dev_gated_body<T: crate::Float, F: Fn(T, T) -> T>(d: &[T], x: &[T], mean: T, f: &F) -> (T, T) {
    let n = d.len().min(x.len());
    let (d, x) = (&d[..n], &x[..n]);
    let (mut sums, mut dots) = ([T::ZERO; 16], [T::ZERO; 16]);
    let (dc, xc) = (d.chunks_exact(16), x.chunks_exact(16));
    let (dr, xr) = (dc.remainder(), xc.remainder());
    let sum_rest = dr.iter().zip(xr).fold(T::ZERO, |a, (&dv, &xv)| a + f(dv, xv));
    let dot_rest = dr.iter().zip(xr).fold(T::ZERO, |a, (&dv, &xv)| a + f(dv, xv) * (xv - mean));
    for (cd, cx) in dc.clone().zip(xc.clone()) {
        for ((l, &dv), &xv) in sums.iter_mut().zip(cd).zip(cx) {
            *l += f(dv, xv);
        }
    }
    for (cd, cx) in dc.zip(xc) {
        for ((l, &dv), &xv) in dots.iter_mut().zip(cd).zip(cx) {
            *l += f(dv, xv) * (xv - mean);
        }
    }
    (fold_lanes(sums, sum_rest), fold_lanes(dots, dot_rest))
}
