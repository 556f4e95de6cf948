//! Removal by noisy linear imputation, ROAD's (Rong, Leemann, Borisov, Kasneci and
//! Kasneci, *A Consistent and Efficient Evaluation Strategy for Attribution Methods*,
//! ICML 2022; the test itself is road.rs). A removed pixel is not painted one colour (which leaves the removed
//! region's shape for the model to read, the leak ROAD was made to close) but filled
//! with the weighted mean of its eight neighbours, every removed pixel at once:
//!
//!   s_i x_i − Σ_{j removed} w_ij x_j = Σ_{k kept} w_ik v_k,
//!
//! w = 1/6 for the four direct neighbours and 1/12 for the four diagonal ones (their sum
//! is 1), s_i the sum of the weights of i's neighbours inside the frame, v the kept
//! pixels' values; then Gaussian noise of standard deviation 0.01 (in the normalized
//! frame's units, as the reference implementation adds it to the model's input) on the
//! imputed pixels only. The matrix is symmetric and positive definite wherever every
//! removed region touches a kept pixel, and the system is solved by conjugate gradients
//! with the diagonal as preconditioner, in f64, the channels together, to a relative
//! residual of 2e-4, starting from the same problem solved on the frame halved
//! ([`impute`]); [`impute_reference`] solves it by Gauss–Seidel sweeps to 1e-9, the plain
//! method, which the tests hold it to within 2e-3 (a fifth of the noise).

use super::runs::CellEdit;
use crate::rng::Rng;
use crate::tensor::Tensor;

/// The noise on imputed values (Rong et al.'s 0.01).
pub const NOISE: f64 = 0.01;

/// The eight neighbours' offsets (dy, dx) and weights.
const NEIGHBOURS: [(isize, isize, f64); 8] = [
    (-1, 0, 1.0 / 6.0),
    (1, 0, 1.0 / 6.0),
    (0, -1, 1.0 / 6.0),
    (0, 1, 1.0 / 6.0),
    (-1, -1, 1.0 / 12.0),
    (-1, 1, 1.0 / 12.0),
    (1, -1, 1.0 / 12.0),
    (1, 1, 1.0 / 12.0),
];

/// The in-frame neighbours of pixel (y, x) of an h × w plane: (index, weight).
fn neighbours(y: usize, x: usize, h: usize, w: usize) -> impl Iterator<Item = (usize, f64)> {
    NEIGHBOURS.iter().filter_map(move |&(dy, dx, wt)| {
        let (ny, nx) = (y as isize + dy, x as isize + dx);
        (ny >= 0 && nx >= 0 && (ny as usize) < h && (nx as usize) < w).then(|| (ny as usize * w + nx as usize, wt))
    })
}

/// Fills the `removed` pixels of the planes (each h × w, the channels of one frame) with
/// the solution of the system above (no noise), by preconditioned conjugate gradients,
/// the channels solved together (one matrix). With every pixel removed there is nothing
/// to impute from, and the planes are left as they are.
pub fn impute(planes: &mut [f32], removed: &[bool], h: usize, w: usize) {
    let hw = h * w;
    assert_eq!(removed.len(), hw, "impute: the mask is not {h}×{w}");
    assert_eq!(planes.len() % hw, 0, "impute: the planes are not {h}×{w}");
    let c = planes.len() / hw;
    let unknown: Vec<usize> = (0..hw).filter(|&i| removed[i]).collect();
    if unknown.is_empty() || unknown.len() == hw {
        return;
    }
    assert!(c <= 4, "impute: at most 4 channels");
    let (m, b) = system(planes, removed, &unknown, (h, w, c));
    let mut x = initial_guess(planes, removed, &unknown, (h, w, c));
    conjugate_gradients(&m, &b, &mut x);
    for (k, &i) in unknown.iter().enumerate() {
        for ch in 0..c {
            planes[ch * hw + i] = x[k * c + ch] as f32;
        }
    }
}

/// M = diag(s) − W over the n unknown pixels, as sparse rows of (unknown, weight), applied
/// to c channels at once (vectors n × c, channel-minor).
struct Laplacian {
    diag: Vec<f64>,
    starts: Vec<usize>,
    cols: Vec<u32>,
    weights: Vec<f64>,
    c: usize,
}

impl Laplacian {
    /// y = M x, and each channel's x · y (summed over the unknowns in order).
    #[inline(always)]
    fn apply<const C: usize>(&self, x: &[f64], y: &mut [f64]) -> [f64; C] {
        let mut dot = [-0.0f64; C];
        for (k, (yk, xk)) in y.chunks_exact_mut(C).zip(x.chunks_exact(C)).enumerate() {
            let mut v = [0.0f64; C];
            for ch in 0..C {
                v[ch] = self.diag[k] * xk[ch];
            }
            for e in self.starts[k]..self.starts[k + 1] {
                let (j, wt) = (self.cols[e] as usize, self.weights[e]);
                for ch in 0..C {
                    v[ch] -= wt * x[j * C + ch];
                }
            }
            yk.copy_from_slice(&v);
            for ch in 0..C {
                dot[ch] += xk[ch] * v[ch];
            }
        }
        dot
    }
}

/// The system M x = b of the unknown pixels: M over the unknowns, b (n × c) the kept
/// neighbours' weighted values.
fn system(
    planes: &[f32],
    removed: &[bool],
    unknown: &[usize],
    (h, w, c): (usize, usize, usize),
) -> (Laplacian, Vec<f64>) {
    let (hw, n) = (h * w, unknown.len());
    let mut slot = vec![usize::MAX; hw];
    for (k, &i) in unknown.iter().enumerate() {
        slot[i] = k;
    }
    let (mut diag, mut b) = (vec![0.0f64; n], vec![0.0f64; n * c]);
    let (mut starts, mut cols, mut weights) = (Vec::with_capacity(n + 1), Vec::new(), Vec::new());
    for (k, &i) in unknown.iter().enumerate() {
        starts.push(cols.len());
        for (j, wt) in neighbours(i / w, i % w, h, w) {
            diag[k] += wt;
            if removed[j] {
                cols.push(slot[j] as u32);
                weights.push(wt);
            } else {
                for ch in 0..c {
                    b[k * c + ch] += wt * planes[ch * hw + j] as f64;
                }
            }
        }
    }
    starts.push(cols.len());
    (Laplacian { diag, starts, cols, weights, c }, b)
}

/// Conjugate gradients on M x = b from x, per channel (the channels' scalars kept
/// apart), preconditioned by the diagonal, until every channel's residual is under
/// 2·10⁻⁴ of its ‖b‖ (at most 4·max(n, 16) iterations).
fn conjugate_gradients(m: &Laplacian, b: &[f64], x: &mut [f64]) {
    match m.c {
        1 => cg::<1>(m, b, x),
        2 => cg::<2>(m, b, x),
        3 => cg::<3>(m, b, x),
        _ => cg::<4>(m, b, x),
    }
}

/// [`conjugate_gradients`] for C channels, in three passes an iteration: q = M p with
/// p · q; x, r and z = r / diag with r · z and r · r; p. Every sum runs over the
/// unknowns in order.
fn cg<const C: usize>(m: &Laplacian, b: &[f64], x: &mut [f64]) {
    let n = m.diag.len();
    let mut r = vec![0.0; n * C];
    m.apply::<C>(x, &mut r);
    r.iter_mut().zip(b).for_each(|(r, b)| *r = b - *r);
    let mut z = vec![0.0; n * C];
    let (mut rz, mut rr, mut bb) = ([-0.0f64; C], [-0.0f64; C], [-0.0f64; C]);
    for k in 0..n {
        for ch in 0..C {
            let e = k * C + ch;
            z[e] = r[e] / m.diag[k];
            rz[ch] += r[e] * z[e];
            rr[ch] += r[e] * r[e];
            bb[ch] += b[e] * b[e];
        }
    }
    let norm_b = bb.map(|s| s.sqrt().max(1e-30));
    let mut p = z.clone();
    let mut q = vec![0.0; n * C];
    for _ in 0..4 * n.max(16) {
        if (0..C).all(|ch| rr[ch].sqrt() <= 2e-4 * norm_b[ch]) {
            break;
        }
        let pq = m.apply::<C>(&p, &mut q);
        let alpha: [f64; C] = std::array::from_fn(|ch| rz[ch] / pq[ch]);
        let (mut next, mut next_rr) = ([-0.0f64; C], [-0.0f64; C]);
        for k in 0..n {
            for ch in 0..C {
                let e = k * C + ch;
                x[e] += alpha[ch] * p[e];
                r[e] -= alpha[ch] * q[e];
                z[e] = r[e] / m.diag[k];
                next[ch] += r[e] * z[e];
                next_rr[ch] += r[e] * r[e];
            }
        }
        let beta: [f64; C] = std::array::from_fn(|ch| next[ch] / rz[ch]);
        (rz, rr) = (next, next_rr);
        for (pk, zk) in p.chunks_exact_mut(C).zip(z.chunks_exact(C)) {
            for ch in 0..C {
                pk[ch] = zk[ch] + beta[ch] * pk[ch];
            }
        }
    }
}

/// Where conjugate gradients start (n × c, channel-minor): the same problem solved on
/// the frame halved (each 2 × 2 block removed where all its pixels are, else holding
/// its kept pixels' mean), interpolated bilinearly between the blocks' centres. The
/// smooth part of the solution, which conjugate gradients are slowest to find, comes
/// from the smaller problem; small problems start from each channel's kept mean.
fn initial_guess(planes: &[f32], removed: &[bool], unknown: &[usize], (h, w, c): (usize, usize, usize)) -> Vec<f64> {
    let hw = h * w;
    let n = unknown.len();
    if n < 256 || h < 8 || w < 8 {
        let mut x = vec![0.0f64; n * c];
        for ch in 0..c {
            let kept: f64 = (0..hw).filter(|&i| !removed[i]).map(|i| planes[ch * hw + i] as f64).sum();
            let mean = kept / (hw - n) as f64;
            (0..n).for_each(|k| x[k * c + ch] = mean);
        }
        return x;
    }
    let (ch_, cw) = (h.div_ceil(2), w.div_ceil(2));
    let (mut coarse, mut coarse_removed) = (vec![0.0f32; c * ch_ * cw], vec![true; ch_ * cw]);
    for by in 0..ch_ {
        for bx in 0..cw {
            let block: Vec<usize> = (2 * by..(2 * by + 2).min(h))
                .flat_map(|y| (2 * bx..(2 * bx + 2).min(w)).map(move |x| y * w + x))
                .filter(|&i| !removed[i])
                .collect();
            if block.is_empty() {
                continue;
            }
            coarse_removed[by * cw + bx] = false;
            for ch in 0..c {
                let sum: f64 = block.iter().map(|&i| planes[ch * hw + i] as f64).sum();
                coarse[(ch * ch_ + by) * cw + bx] = (sum / block.len() as f64) as f32;
            }
        }
    }
    impute(&mut coarse, &coarse_removed, ch_, cw);
    // Bilinear from the block centres (fine pixel y sits at block coordinate y/2 − 1/4).
    let mut x = vec![0.0f64; n * c];
    let axis = |v: usize, len: usize| {
        let t = (v as f64 / 2.0 - 0.25).clamp(0.0, (len - 1) as f64);
        let lo = (t.floor() as usize).min(len - 1);
        (lo, (lo + 1).min(len - 1), t - lo as f64)
    };
    for (k, &i) in unknown.iter().enumerate() {
        let ((y0, y1, fy), (x0, x1, fx)) = (axis(i / w, ch_), axis(i % w, cw));
        for ch in 0..c {
            let at = |y: usize, xx: usize| coarse[(ch * ch_ + y) * cw + xx] as f64;
            let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
            let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
            x[k * c + ch] = top * (1.0 - fy) + bottom * fy;
        }
    }
    x
}

/// The same system solved by Gauss–Seidel sweeps until no value moves by more than
/// 1e-9: slow, plain, the reference `impute` is tested against.
#[cfg(test)]
pub fn impute_reference(plane: &mut [f32], removed: &[bool], h: usize, w: usize) {
    if removed.iter().all(|&r| r) {
        return;
    }
    let mut v: Vec<f64> = plane.iter().map(|&p| p as f64).collect();
    for _ in 0..1_000_000 {
        let mut moved: f64 = 0.0;
        for i in (0..h * w).filter(|&i| removed[i]) {
            let (mut sum, mut weight) = (0.0, 0.0);
            for (j, wt) in neighbours(i / w, i % w, h, w) {
                sum += wt * v[j];
                weight += wt;
            }
            let next = sum / weight;
            moved = moved.max((next - v[i]).abs());
            v[i] = next;
        }
        if moved < 1e-9 {
            break;
        }
    }
    for i in (0..h * w).filter(|&i| removed[i]) {
        plane[i] = v[i] as f32;
    }
}

/// The pixels of the cells `cells` of an h × w frame laid as an (gh, gw) grid (as
/// data/masks.rs lays cells).
pub fn cell_pixels(cells: &[usize], (h, w): (usize, usize), (gh, gw): (usize, usize)) -> Vec<bool> {
    let mut removed = vec![false; h * w];
    for &cell in cells {
        let (gy, gx) = (cell / gw, cell % gw);
        for y in gy * h / gh..(gy + 1) * h / gh {
            removed[y * w + gx * w / gw..y * w + (gx + 1) * w / gw].fill(true);
        }
    }
    removed
}

/// Each edit's frame (from `frames`, [B, 3, H, W], normalized) with its cells removed by
/// noisy linear imputation, each with the noise its seed draws (the seed names the edit,
/// so the frames are the same however they are batched); [n, 3, H, W], imputed in
/// parallel.
pub fn imputed_frames(frames: &Tensor<f32>, grid: (usize, usize), edits: &[(CellEdit, u64)]) -> Tensor<f32> {
    use rayon::prelude::*;
    let dims = frames.shape.dims();
    let (h, w) = (dims[2], dims[3]);
    let len = 3 * h * w;
    let pieces: Vec<Vec<f32>> = edits
        .par_iter()
        .map(|(e, seed)| {
            assert!(!e.insert, "ROAD removes cells; it has no insertion");
            let removed = cell_pixels(&e.cells, (h, w), grid);
            imputed(&frames.data[e.image * len..(e.image + 1) * len], &removed, (h, w), *seed)
        })
        .collect();
    Tensor::from_vec([edits.len(), 3, h, w], pieces.concat())
}

/// One normalized frame [3, H, W] with the `removed` pixels imputed and noised.
pub fn imputed(frame: &[f32], removed: &[bool], (h, w): (usize, usize), seed: u64) -> Vec<f32> {
    let mut out = frame.to_vec();
    impute(&mut out, removed, h, w);
    let mut rng = Rng::new(ria_kernels::dropout::splitmix64(seed));
    for plane in out.chunks_exact_mut(h * w) {
        for (v, _) in plane.iter_mut().zip(removed).filter(|(_, r)| **r) {
            *v += (NOISE * rng.normal()) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(h: usize, w: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::new(seed);
        (0..h * w).map(|i| ((i % w) as f64 * 0.1 + rng.uniform(-0.5, 0.5)) as f32).collect()
    }

    /// Conjugate gradients reach the plain Gauss–Seidel solution, on regions that touch
    /// the border, the corners and each other.
    #[test]
    fn the_fast_imputation_is_the_reference_solution() {
        let (h, w) = (12, 17);
        for (seed, cells) in [(1, vec![0]), (2, vec![5, 6, 7]), (3, vec![1, 2, 3, 4, 8, 9, 10, 11]), (4, vec![11])] {
            let removed = cell_pixels(&cells, (h, w), (3, 4));
            let original = plane(h, w, seed);
            let (mut fast, mut slow) = (original.clone(), original.clone());
            impute(&mut fast, &removed, h, w);
            impute_reference(&mut slow, &removed, h, w);
            for i in 0..h * w {
                if removed[i] {
                    assert!(
                        (fast[i] - slow[i]).abs() < 2e-3,
                        "cells {cells:?}, pixel {i}: {} against {}",
                        fast[i],
                        slow[i]
                    );
                } else {
                    assert_eq!(fast[i], original[i], "a kept pixel stays");
                }
            }
        }
    }

    /// A removed pixel is the weighted mean of its neighbours: a linear ramp is filled
    /// back exactly (its values are their neighbours' weighted mean), and a removed pixel
    /// inside a constant frame takes the constant.
    #[test]
    fn imputation_fills_a_ramp_back_and_each_pixel_is_its_neighbours_mean() {
        let (h, w) = (9, 11);
        let ramp: Vec<f32> = (0..h * w).map(|i| (i / w) as f32 * 0.3 - (i % w) as f32 * 0.2).collect();
        let removed = cell_pixels(&[4], (h, w), (3, 3));
        let mut filled = ramp.clone();
        impute(&mut filled, &removed, h, w);
        for i in (0..h * w).filter(|&i| removed[i]) {
            assert!((filled[i] - ramp[i]).abs() < 2e-3, "pixel {i}: {} against {}", filled[i], ramp[i]);
        }
        let mut noisy = plane(h, w, 9);
        impute(&mut noisy, &removed, h, w);
        for i in (0..h * w).filter(|&i| removed[i]) {
            let (y, x) = (i / w, i % w);
            let (s, t) = neighbours(y, x, h, w).fold((0.0, 0.0), |(s, t), (j, wt)| (s + wt * noisy[j] as f64, t + wt));
            assert!((noisy[i] as f64 - s / t).abs() < 2e-3, "pixel {i}");
        }
    }

    #[test]
    fn cells_lay_over_the_frame_as_the_masks_lay_them_and_noise_falls_on_removed_pixels_only() {
        let removed = cell_pixels(&[4], (4, 6), (2, 3));
        let want: Vec<bool> = (0..24).map(|i| (2..4).contains(&(i / 6)) && (2..4).contains(&(i % 6))).collect();
        assert_eq!(removed, want);
        let frame: Vec<f32> = (0..3 * 24).map(|i| (i % 7) as f32 * 0.1).collect();
        let out = imputed(&frame, &removed, (4, 6), 3);
        for (i, (a, b)) in frame.iter().zip(&out).enumerate() {
            assert_eq!(removed[i % 24], a != b, "pixel {i}: only removed pixels change");
        }
        assert_eq!(out, imputed(&frame, &removed, (4, 6), 3), "the same seed, the same noise");
        assert_ne!(out, imputed(&frame, &removed, (4, 6), 4));
    }
}
