//! MobileNetV2's expansion and depthwise layers at inference as one parallel pass:
//!
//!   d[n, c] = after_dw(depthwise3x3(after_e(Σ_i w_e[c, i] · x[n, i]), w_dw[c]))
//!
//! where `after_e` and `after_dw` are each layer's folded batch norm and ReLU6
//! ([`Epilogue`]). The separate ops write the whole expanded map e (six times the
//! block's input) and read it back in a second parallel region; here each job takes a
//! chunk of one sample's hidden channels, computes their rows of e into a buffer of its
//! own (a sequential product of those rows of w_e with x_n) and runs the depthwise
//! layer on them at once, while they are in its core's cache: one parallel region for
//! the two layers instead of two, and e is never written to memory.
//!
//! Every value is the same sequence of operations as in the separate ops: a row of a
//! product does not depend on which other rows are computed with it (as matmul.rs's
//! bands rely on), the epilogues are elementwise, and the depthwise kernels compute
//! each plane alone (depthwise_lanes.rs's 16 at once, each in a lane of its own).
//! [`applies`] keeps every chunk's product on faer's general path (no matrix-vector or
//! nano-gemm special case), where that holds; the tests check
//! the bits against the separate ops.

use super::depthwise::depthwise3x3_forward_plane;
use super::depthwise_lanes::{self, forward_lanes, LANES};
use super::{depthwise3x3, Conv2dParams, Epilogue};
use crate::matmul::{gemm_then, MatView};
use crate::{Float, Par};
use rayon::prelude::*;

/// Values of a job's chunk of the expanded map at most, so that it stays in a core's
/// L2 cache between the product writing it and the depthwise layer reading it (512 KiB
/// of f32, a quarter of the AVX-512 EPYC's 2 MiB a core; measured there against other
/// sizes: docs/performance.md).
const CHUNK_VALUES: usize = 1 << 17;
/// Chunks a sample's hidden channels are cut into at least (where they are enough),
/// so that two threads share the work evenly.
const MIN_CHUNKS: usize = 8;
/// Multiply-adds of a product from which faer takes its general kernels (below, nano-gemm).
const NANO_GEMM_MAX: usize = 16 * 16 * 16;

/// A sample's chunks of hidden channels (first, count) for an expansion from
/// `c_in` channels to the depthwise layer `dw`: as even as whole channels allow, each
/// within the cache and large enough for faer's general kernels where the shape allows.
/// They depend on the shape only.
fn chunks(c_in: usize, dw: &Conv2dParams) -> Vec<(usize, usize)> {
    let (hidden, hw) = (dw.in_channels, dw.in_h * dw.in_w);
    let by_cache = CHUNK_VALUES / hw.max(1);
    let by_balance = hidden.div_ceil(MIN_CHUNKS);
    let general = (NANO_GEMM_MAX / (hw * c_in).max(1) + 1).max(2);
    let count = (hidden / by_cache.min(by_balance).max(general)).max(1);
    (0..count)
        .map(|i| (i * (hidden / count) + i.min(hidden % count), hidden / count + usize::from(i < hidden % count)))
        .collect()
}

/// Whether [`expand_depthwise_forward`] computes the expansion from `c_in` channels to
/// `dw.in_channels` followed by the depthwise layer `dw`: a 3×3 depthwise layer of the
/// kind depthwise3x3.rs computes, one output per input channel, and every product (the
/// whole one and each chunk's) on faer's general path (no rank-one update,
/// matrix-vector product or nano-gemm).
pub fn applies(c_in: usize, dw: &Conv2dParams) -> bool {
    let (hidden, hw) = (dw.in_channels, dw.in_h * dw.in_w);
    if !(dw.is_depthwise() && dw.out_channels == hidden && depthwise3x3::applies(dw)) {
        return false;
    }
    let general = |m: usize| m >= 2 && hw >= 2 && c_in >= 2 && m * hw * c_in > NANO_GEMM_MAX;
    general(hidden) && chunks(c_in, dw).iter().all(|&(_, count)| general(count))
}

/// d = after_dw(depthwise(after_e(w_e · x))) (see the module's text): the bits of the
/// 1×1 convolution with `expand` as its epilogue, then the depthwise convolution with
/// `depthwise` as its, neither with a bias.
#[allow(clippy::too_many_arguments)]
pub fn expand_depthwise_forward<T: Float>(
    d: &mut [T],    // [N, hidden, H_out, W_out]
    x: &[T],        // [N, C_in, H, W]
    w_expand: &[T], // [hidden, C_in, 1, 1]
    expand: &Epilogue<'_, T>,
    w_depthwise: &[T], // [hidden, 1, 3, 3]
    dw: &Conv2dParams, // the depthwise layer: in_channels = groups = out_channels = hidden
    depthwise: &Epilogue<'_, T>,
    par: Par,
) {
    let (hidden, hw, hw_out) = (dw.in_channels, dw.in_h * dw.in_w, dw.out_h() * dw.out_w());
    let c_in = w_expand.len() / hidden.max(1);
    assert!(applies(c_in, dw), "expand_depthwise_forward: not a shape it computes ({c_in} → {dw:?})");
    assert_eq!(w_expand.len(), hidden * c_in, "expand_depthwise_forward: w_expand is not [hidden, C_in, 1, 1]");
    assert_eq!(x.len(), dw.batch * c_in * hw, "expand_depthwise_forward: x is not [N, C_in, H, W]");
    assert_eq!(w_depthwise.len(), dw.w_len(), "expand_depthwise_forward: w_depthwise is not [hidden, 1, 3, 3]");
    assert_eq!(d.len(), dw.y_len(), "expand_depthwise_forward: d is not [N, hidden, H_out, W_out]");
    assert!(expand.residual.is_none() && depthwise.residual.is_none(), "expand_depthwise_forward: no residual");
    expand.check(hidden, dw.batch * hidden * hw);
    depthwise.check(hidden, d.len());
    let chunks = chunks(c_in, dw);
    // A job: one sample's chunk of channels, whose output planes lie together in d.
    let mut jobs = Vec::with_capacity(dw.batch * chunks.len());
    let mut rest = &mut d[..];
    for n in 0..dw.batch {
        for &(first, count) in &chunks {
            let (planes, tail) = rest.split_at_mut(count * hw_out);
            jobs.push((n, first, planes));
            rest = tail;
        }
    }
    let job = |(e, phases): &mut (Vec<T>, Vec<T>), (n, first, planes): (usize, usize, &mut [T])| {
        let count = planes.len() / hw_out;
        let x_n = MatView::new(&x[n * c_in * hw..][..c_in * hw], c_in, hw);
        let w_rows = MatView::new(&w_expand[first * c_in..][..count * c_in], count, c_in);
        e.resize(count * hw, T::ZERO);
        let finish = |row: usize, col: usize, values: &mut [T]| {
            expand.apply(values, n * hidden + first + row, col, hw, hidden);
        };
        gemm_then(e, w_rows, x_n, T::ONE, Par::Seq, &finish);
        if depthwise_lanes::applies(dw) {
            let groups = planes.chunks_mut(LANES * hw_out).zip(e.chunks(LANES * hw));
            for (i, (d_group, e_group)) in groups.enumerate() {
                let (c, g) = (first + i * LANES, d_group.len() / hw_out);
                forward_lanes(d_group, e_group, &w_depthwise[9 * c..9 * (c + g)], None, dw, phases);
            }
        } else {
            for (i, (d_plane, e_plane)) in planes.chunks_exact_mut(hw_out).zip(e.chunks_exact(hw)).enumerate() {
                let c = first + i;
                depthwise3x3_forward_plane(d_plane, e_plane, &w_depthwise[9 * c..9 * c + 9], T::ZERO, dw, phases);
            }
        }
        for (i, d_plane) in planes.chunks_exact_mut(hw_out).enumerate() {
            depthwise.apply(d_plane, n * hidden + first + i, 0, hw_out, hidden);
        }
    };
    match par {
        Par::Rayon(_) => jobs.into_par_iter().for_each_init(|| (Vec::new(), Vec::new()), job),
        Par::Seq => {
            let mut scratch = (Vec::new(), Vec::new());
            jobs.into_iter().for_each(|j| job(&mut scratch, j));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::Activation;
    use crate::batchnorm::eval_scale_shift;
    use crate::conv::conv2d_forward_fused;
    use crate::testing::random_vec;

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// (batch, C_in, hidden, H, W, stride): MobileNetV2's shapes at 180×320 (the large
    /// early maps in many chunks, the late ones in chunks of channels), odd sizes, a
    /// hidden count that does not divide into even chunks.
    const SHAPES: [(usize, usize, usize, usize, usize, usize); 9] = [
        (1, 16, 96, 90, 160, 2),
        (1, 24, 144, 45, 80, 1),
        (1, 32, 192, 23, 40, 2),
        (1, 96, 576, 12, 20, 1),
        (1, 160, 960, 6, 10, 1),
        (2, 24, 144, 13, 17, 1),
        (2, 8, 48, 9, 7, 2),
        (1, 12, 70, 15, 11, 1),
        (3, 5, 30, 8, 9, 2),
    ];

    /// The fused pass is bit for bit the expansion with its epilogue, then the
    /// depthwise convolution with its, as the separate ops compute them; on one thread
    /// and on the pool.
    #[test]
    fn the_fused_pass_gives_the_bits_of_the_two_convolutions() {
        for (seed, &(batch, c_in, hidden, h, w, stride)) in SHAPES.iter().enumerate() {
            let seed = seed as u64 * 20;
            let pw = Conv2dParams::square(batch, c_in, h, w, hidden, 1, 1, 0);
            let dw = Conv2dParams { groups: hidden, ..Conv2dParams::square(batch, hidden, h, w, hidden, 3, stride, 1) };
            assert!(applies(c_in, &dw), "{dw:?}");
            let (x, we, wd) =
                (random_vec(seed, pw.x_len()), random_vec(seed + 1, pw.w_len()), random_vec(seed + 2, dw.w_len()));
            let folded = |s: u64| {
                let (mean, gamma, beta) = (random_vec(s, hidden), random_vec(s + 1, hidden), random_vec(s + 2, hidden));
                let var: Vec<f32> = random_vec(s + 3, hidden).iter().map(|v| v.abs() + 0.1).collect();
                eval_scale_shift(&mean, &var, &gamma, &beta, 1e-5)
            };
            let ((se, he), (sd, hd)) = (folded(seed + 3), folded(seed + 7));
            let after_e = Epilogue { scale: &se, shift: &he, act: Activation::Relu6, residual: None };
            let after_d = Epilogue { scale: &sd, shift: &hd, act: Activation::Relu6, residual: None };
            let mut e = vec![f32::NAN; pw.y_len()];
            conv2d_forward_fused(&mut e, &x, &we, None, &pw, Par::rayon(0), Some(&after_e));
            let mut want = vec![f32::NAN; dw.y_len()];
            conv2d_forward_fused(&mut want, &e, &wd, None, &dw, Par::rayon(0), Some(&after_d));
            for par in [Par::Seq, Par::rayon(0)] {
                let mut got = vec![f32::NAN; dw.y_len()];
                expand_depthwise_forward(&mut got, &x, &we, &after_e, &wd, &dw, &after_d, par);
                assert_eq!(bits(&got), bits(&want), "{dw:?} from {c_in}, {par:?}");
            }
        }
    }

    /// Shapes the pass leaves to the separate ops: a products' special case, a
    /// multiplier, a dilation, a 5×5.
    #[test]
    fn applies_only_where_the_bits_are_the_separate_ops() {
        let dw = |c, h, w, k, dil| Conv2dParams {
            groups: c,
            dilation_h: dil,
            dilation_w: dil,
            pad_h: dil * (k / 2),
            pad_w: dil * (k / 2),
            ..Conv2dParams::square(1, c, h, w, c, k, 1, k / 2)
        };
        assert!(applies(16, &dw(96, 10, 10, 3, 1)));
        assert!(!applies(1, &dw(96, 10, 10, 3, 1)), "K = 1: a rank-one update");
        assert!(!applies(4, &dw(8, 4, 4, 3, 1)), "every chunk at most 16³: nano-gemm");
        assert!(!applies(16, &dw(96, 10, 10, 3, 2)), "dilated");
        assert!(!applies(16, &dw(96, 10, 10, 5, 1)), "5×5");
        let doubled = Conv2dParams { out_channels: 192, ..dw(96, 10, 10, 3, 1) };
        assert!(!applies(16, &doubled), "two outputs per channel");
    }
}
