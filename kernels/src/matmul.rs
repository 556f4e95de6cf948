//! Matrix products: C = op(A) · op(B), optionally batched, where op is the identity
//! or the transpose (read through strides: nothing is copied).
//!
//! Every matrix product in ria goes through [`gemm`], a thin wrapper over faer.
//! [`matmul_naive`] is the triple loop the tests hold it to.

use crate::{par_for_work, Float, Par};
use faer::{Accum, MatMut, MatRef};

/// A row-major matrix in a slice, read as itself or as its transpose.
#[derive(Clone, Copy)]
pub struct MatView<'a, T> {
    /// The stored matrix: `[stored_rows, stored_cols]`, row-major.
    pub data: &'a [T],
    pub stored_rows: usize,
    pub stored_cols: usize,
    /// Read it transposed: the view is `[stored_cols, stored_rows]`.
    pub transposed: bool,
    /// Elements from one stored row to the next: `stored_cols` for a whole matrix, more
    /// for a block of columns inside a wider one (see [`MatView::columns`]).
    pub row_stride: usize,
}

impl<'a, T: Float> MatView<'a, T> {
    pub fn new(data: &'a [T], stored_rows: usize, stored_cols: usize) -> Self {
        debug_assert_eq!(data.len(), stored_rows * stored_cols);
        MatView { data, stored_rows, stored_cols, transposed: false, row_stride: stored_cols }
    }
    /// Columns `first..first + count` of the row-major `[rows, width]` matrix in `data`:
    /// a `[rows, count]` view that reads them in place.
    pub fn columns(data: &'a [T], rows: usize, width: usize, first: usize, count: usize) -> Self {
        assert!(first + count <= width && data.len() == rows * width, "MatView::columns: block outside the matrix");
        let end = if rows == 0 { first } else { (rows - 1) * width + first + count };
        MatView { data: &data[first..end], stored_rows: rows, stored_cols: count, transposed: false, row_stride: width }
    }
    pub fn t(self) -> Self {
        MatView { transposed: !self.transposed, ..self }
    }
    pub fn rows(&self) -> usize {
        if self.transposed {
            self.stored_cols
        } else {
            self.stored_rows
        }
    }
    pub fn cols(&self) -> usize {
        if self.transposed {
            self.stored_rows
        } else {
            self.stored_cols
        }
    }
    fn faer(&self) -> MatRef<'a, T> {
        let m =
            MatRef::from_row_major_slice_with_stride(self.data, self.stored_rows, self.stored_cols, self.row_stride);
        if self.transposed {
            m.transpose()
        } else {
            m
        }
    }
}

/// dst[m, n] (= or +=) alpha · lhs[m, k] · rhs[k, n]. With `accumulate` false the
/// old contents of dst are ignored (they may be anything, even NaN).
pub fn gemm<T: Float>(
    dst: &mut [T], // [m, n]
    accumulate: bool,
    lhs: MatView<'_, T>,
    rhs: MatView<'_, T>,
    alpha: T,
    par: Par,
) {
    let (m, k, n) = (lhs.rows(), lhs.cols(), rhs.cols());
    assert_eq!(rhs.rows(), k, "gemm: inner dimensions differ");
    assert_eq!(dst.len(), m * n, "gemm: dst is not [m, n]");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst.fill(T::ZERO);
        }
        return;
    }
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    let par = par_for_work(par, m * n * k);
    let dst = MatMut::from_row_major_slice_mut(dst, m, n);
    // Whatever the pool's size (the bits must not depend on it).
    if matches!(par, Par::Rayon(_)) && in_bands(m, n, k) {
        return gemm_in_bands(dst, accum, lhs.faer(), rhs.faer(), alpha, None);
    }
    faer::linalg::matmul::matmul(dst, accum, lhs.faer(), rhs.faer(), alpha, par);
    clear_upper_vector_state(par);
}

/// What [`gemm_then`] runs on each row of each computed part of dst: (row, its first
/// column, the part's values of that row).
pub type RowFinish<'f, T> = &'f (dyn Fn(usize, usize, &mut [T]) + Sync);

/// dst[m, n] = alpha · lhs · rhs as [`gemm`] computes it (the same bands, so the same
/// bits), then `finish` on every row of each band as soon as that band is written, on
/// the thread that wrote it, while it is in cache: a fused convolution's bias and
/// epilogue (conv/epilogue.rs). An unbanded product is one band.
pub fn gemm_then<T: Float>(
    dst: &mut [T],
    lhs: MatView<'_, T>,
    rhs: MatView<'_, T>,
    alpha: T,
    par: Par,
    finish: RowFinish<'_, T>,
) {
    let (m, k, n) = (lhs.rows(), lhs.cols(), rhs.cols());
    assert_eq!(rhs.rows(), k, "gemm: inner dimensions differ");
    assert_eq!(dst.len(), m * n, "gemm: dst is not [m, n]");
    let par = par_for_work(par, m * n * k);
    if k > 0 && matches!(par, Par::Rayon(_)) && in_bands(m, n, k) {
        let dst = MatMut::from_row_major_slice_mut(dst, m, n);
        return gemm_in_bands(dst, Accum::Replace, lhs.faer(), rhs.faer(), alpha, Some(finish));
    }
    gemm(dst, false, lhs, rhs, alpha, par);
    for (row, values) in dst.chunks_exact_mut(n.max(1)).enumerate().take(m) {
        finish(row, 0, values);
    }
}

/// Independent products into the column blocks of one row-major matrix: block i of
/// dst [m, blocks·n] (columns i·n … i·n + n − 1) (= or +=) alpha · lhs_i [m, k] · rhs_i
/// [k, n] with (lhs_i, rhs_i) = operands(i), each product sequential, the blocks side by
/// side under `par` (each block is the same sequence of operations on any number of
/// threads). Winograd's α² products write M this way, so that one output channel's
/// values of every position lie together.
pub fn gemm_column_blocks<'a, T: Float>(
    dst: &mut [T], // [m, blocks · n]
    (m, n, blocks): (usize, usize, usize),
    accumulate: bool,
    operands: impl Fn(usize) -> (MatView<'a, T>, MatView<'a, T>) + Sync,
    alpha: T,
    par: Par,
) {
    assert_eq!(dst.len(), m * n * blocks, "gemm_column_blocks: dst is not [m, blocks · n]");
    if m == 0 || n == 0 {
        return;
    }
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    let mut rest = MatMut::from_row_major_slice_mut(dst, m, blocks * n);
    let mut parts = Vec::with_capacity(blocks);
    for i in 0..blocks {
        let (block, tail) = rest.split_at_col_mut(n);
        parts.push((i, block));
        rest = tail;
    }
    let product = |(i, block): (usize, MatMut<'_, T>)| {
        let (lhs, rhs) = operands(i);
        assert!(
            lhs.rows() == m && rhs.cols() == n && lhs.cols() == rhs.rows(),
            "gemm_column_blocks: operands of block {i} are not [{m}, k] and [k, {n}]"
        );
        faer::linalg::matmul::matmul(block, accum, lhs.faer(), rhs.faer(), alpha, Par::Seq);
    };
    match par {
        Par::Rayon(_) => {
            use rayon::prelude::*;
            parts.into_par_iter().for_each(product);
        }
        Par::Seq => parts.into_iter().for_each(product),
    }
    clear_upper_vector_state(par);
}

/// Columns (or rows, where the columns are too few) a band of a parallel product has at
/// least, and the most bands it is cut into. A product with fewer columns and rows
/// than two such bands, at least 2·MIN_HALF_ROWS rows and a right-hand side of at most
/// HALF_ROWS_MAX_RHS values (each band packs all of it) is cut into two bands of rows.
const MIN_BAND_COLUMNS: usize = 384;
const MIN_BAND_ROWS: usize = 192;
const MIN_HALF_ROWS: usize = 32;
const HALF_ROWS_MAX_RHS: usize = 1 << 18;
const MAX_BANDS: usize = 8;

/// Whether a parallel product dst [m, n] = lhs [m, k] · rhs [k, n] runs in bands (else
/// through faer's own parallel product, which scaled worse on two threads wherever
/// bands apply: docs/performance.md).
fn in_bands(m: usize, n: usize, k: usize) -> bool {
    n >= 2 * MIN_BAND_COLUMNS || m >= 2 * MIN_BAND_ROWS || (m >= 2 * MIN_HALF_ROWS && k * n <= HALF_ROWS_MAX_RHS)
}

/// A parallel product as bands of dst's columns (or, with fewer than 2·MIN_BAND_COLUMNS
/// of them, of its rows), each band one sequential faer product, the bands side by side
/// on the pool: faer's own parallel product scaled worse on two threads (measured:
/// docs/performance.md). The bands depend on the shape only, and every element is
/// the same sequence of operations in a band as in the whole product, so the bits do
/// not depend on the threads.
/// With `finish`, each band's rows are passed to it after the band's product.
fn gemm_in_bands<T: Float>(
    dst: MatMut<'_, T>,
    accum: Accum,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    alpha: T,
    finish: Option<RowFinish<'_, T>>,
) {
    use rayon::prelude::*;
    let (m, n) = (dst.nrows(), dst.ncols());
    let by_columns = n >= 2 * MIN_BAND_COLUMNS;
    let (len, min) = if by_columns { (n, MIN_BAND_COLUMNS) } else { (m, MIN_BAND_ROWS) };
    // An even number of bands, so that two threads share them evenly.
    let width = len.div_ceil((len / min).clamp(2, MAX_BANDS) & !1);
    let mut bands = Vec::with_capacity(MAX_BANDS);
    let (mut rest, mut first) = (dst, 0);
    while first < len {
        let w = width.min(len - first);
        let (band, tail) = if by_columns { rest.split_at_col_mut(w) } else { rest.split_at_row_mut(w) };
        bands.push((first, band));
        (rest, first) = (tail, first + w);
    }
    bands.into_par_iter().for_each(|(first, band)| {
        let (lhs, rhs) =
            if by_columns { (lhs, rhs.subcols(first, band.ncols())) } else { (lhs.subrows(first, band.nrows()), rhs) };
        let mut band = band;
        faer::linalg::matmul::matmul(faer::reborrow::ReborrowMut::rb_mut(&mut band), accum, lhs, rhs, alpha, Par::Seq);
        clear_upper_vector_state(Par::Seq);
        if let Some(finish) = finish {
            let (row0, col0) = if by_columns { (0, first) } else { (first, 0) };
            let rows = band.try_as_row_major_mut().expect("gemm: dst is row-major");
            for (i, row) in rows.row_iter_mut().enumerate() {
                finish(row0 + i, col0, row.as_slice_mut());
            }
        }
    });
}

/// faer's AVX-512 kernels return with the upper halves of the vector registers dirty
/// (no `vzeroupper`). Until they are cleared, every legacy-SSE instruction after them,
/// which is what scalar Rust code for baseline x86-64 compiles to, pays a transition
/// penalty, which makes libm's expf many times slower after a GEMM (docs/performance.md).
/// So every GEMM is followed by `vzeroupper`
/// on each thread that may have run its kernels: this one, and with a parallel GEMM
/// every thread of the pool.
fn clear_upper_vector_state(par: Par) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx")]
        unsafe fn vzeroupper() {
            std::arch::x86_64::_mm256_zeroupper();
        }
        if std::arch::is_x86_feature_detected!("avx") {
            let clear = || unsafe { vzeroupper() };
            if matches!(par, Par::Rayon(n) if n.get() > 1) {
                rayon::broadcast(|_| clear());
            }
            clear();
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = par;
}

/// Sizes of C = op(A) · op(B), repeated over `batch` independent products.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatmulParams {
    pub batch: usize,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    /// A is stored `[k, m]` and read transposed.
    pub transpose_a: bool,
    /// B is stored `[n, k]` and read transposed.
    pub transpose_b: bool,
}

impl MatmulParams {
    fn a_view<'a, T: Float>(&self, a: &'a [T], bi: usize) -> MatView<'a, T> {
        let a = &a[bi * self.m * self.k..(bi + 1) * self.m * self.k];
        if self.transpose_a {
            MatView::new(a, self.k, self.m).t()
        } else {
            MatView::new(a, self.m, self.k)
        }
    }
    fn b_view<'a, T: Float>(&self, b: &'a [T], bi: usize) -> MatView<'a, T> {
        let b = &b[bi * self.k * self.n..(bi + 1) * self.k * self.n];
        if self.transpose_b {
            MatView::new(b, self.n, self.k).t()
        } else {
            MatView::new(b, self.k, self.n)
        }
    }
    fn check(&self, c: usize, a: usize, b: usize) {
        assert_eq!(c, self.batch * self.m * self.n, "matmul: c is not [batch, m, n]");
        assert_eq!(a, self.batch * self.m * self.k, "matmul: a does not hold batch·m·k values");
        assert_eq!(b, self.batch * self.k * self.n, "matmul: b does not hold batch·k·n values");
    }
}

/// c = op(a) · op(b), for each of the `batch` products.
pub fn matmul_forward<T: Float>(
    c: &mut [T], // [batch, m, n]
    a: &[T],     // [batch, m, k], or [batch, k, m] if transpose_a
    b: &[T],     // [batch, k, n], or [batch, n, k] if transpose_b
    p: &MatmulParams,
    par: Par,
) {
    p.check(c.len(), a.len(), b.len());
    for bi in 0..p.batch {
        let c_b = &mut c[bi * p.m * p.n..(bi + 1) * p.m * p.n];
        gemm(c_b, false, p.a_view(a, bi), p.b_view(b, bi), T::ONE, par);
    }
}

/// With C = op(A)·op(B):  dop(A) = dC · op(B)ᵀ  and  dop(B) = op(A)ᵀ · dC.
/// When A is stored transposed, dA = (dop(A))ᵀ = op(B) · dCᵀ; likewise for B.
pub fn matmul_backward<T: Float>(
    da: Option<&mut [T]>, // like a
    db: Option<&mut [T]>, // like b
    dc: &[T],             // [batch, m, n]
    a: &[T],
    b: &[T],
    p: &MatmulParams,
    par: Par,
) {
    p.check(dc.len(), a.len(), b.len());
    let (m, n, k) = (p.m, p.n, p.k);
    if let Some(da) = da {
        for bi in 0..p.batch {
            let dc_b = MatView::new(&dc[bi * m * n..(bi + 1) * m * n], m, n);
            let da_b = &mut da[bi * m * k..(bi + 1) * m * k];
            let op_b = p.b_view(b, bi); // [k, n]
            if p.transpose_a {
                gemm(da_b, true, op_b, dc_b.t(), T::ONE, par); // [k, m]
            } else {
                gemm(da_b, true, dc_b, op_b.t(), T::ONE, par); // [m, k]
            }
        }
    }
    if let Some(db) = db {
        for bi in 0..p.batch {
            let dc_b = MatView::new(&dc[bi * m * n..(bi + 1) * m * n], m, n);
            let db_b = &mut db[bi * k * n..(bi + 1) * k * n];
            let op_a = p.a_view(a, bi); // [m, k]
            if p.transpose_b {
                gemm(db_b, true, dc_b.t(), op_a, T::ONE, par); // [n, k]
            } else {
                gemm(db_b, true, op_a.t(), dc_b, T::ONE, par); // [k, n]
            }
        }
    }
}

/// The reference: c[b, i, j] = Σ_l op(a)[b, i, l] · op(b)[b, l, j], three plain loops.
pub fn matmul_naive<T: Float>(c: &mut [T], a: &[T], b: &[T], p: &MatmulParams) {
    p.check(c.len(), a.len(), b.len());
    let (m, n, k) = (p.m, p.n, p.k);
    for bi in 0..p.batch {
        let a_b = &a[bi * m * k..];
        let b_b = &b[bi * k * n..];
        for i in 0..m {
            for j in 0..n {
                let mut acc = T::ZERO;
                for l in 0..k {
                    let a_il = if p.transpose_a { a_b[l * m + i] } else { a_b[i * k + l] };
                    let b_lj = if p.transpose_b { b_b[j * k + l] } else { b_b[l * n + j] };
                    acc += a_il * b_lj;
                }
                c[bi * m * n + i * n + j] = acc;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    /// Each column block is its own product (here with the left operand read
    /// transposed, added into a nonzero dst with α = ½, and written over it), whatever
    /// the pool: block i against the triple loop, bits the same on 1 and 3 threads and
    /// sequentially.
    #[test]
    fn column_blocks_are_independent_products() {
        let (m, n, k, blocks) = (24, 19, 7, 5);
        let a = random_vec(1, blocks * k * m); // block i: [k, m] at i·k·m, read transposed
        let b = random_vec(2, k * blocks * n); // [k, blocks·n]: block i in columns i·n…
        let start = random_vec(3, m * blocks * n);
        for accumulate in [false, true] {
            let run = |threads: usize, par: Par| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let mut c = start.clone();
                let operands = |i: usize| {
                    (
                        MatView::new(&a[i * k * m..(i + 1) * k * m], k, m).t(),
                        MatView::columns(&b, k, blocks * n, i * n, n),
                    )
                };
                pool.install(|| gemm_column_blocks(&mut c, (m, n, blocks), accumulate, operands, 0.5, par));
                c
            };
            let got = run(3, Par::rayon(0));
            for i in 0..blocks {
                let p = MatmulParams { batch: 1, m, n, k, transpose_a: true, transpose_b: false };
                let b_i: Vec<f32> =
                    (0..k).flat_map(|r| b[r * blocks * n + i * n..r * blocks * n + (i + 1) * n].to_vec()).collect();
                let mut want = vec![0.0f32; m * n];
                matmul_naive(&mut want, &a[i * k * m..(i + 1) * k * m], &b_i, &p);
                for r in 0..m {
                    for j in 0..n {
                        let (at, old) = (
                            r * blocks * n + i * n + j,
                            if accumulate { start[r * blocks * n + i * n + j] } else { 0.0 },
                        );
                        let expect = old + 0.5 * want[r * n + j];
                        assert!(
                            (got[at] - expect).abs() <= 1e-5 * (1.0 + expect.abs()),
                            "block {i} ({r}, {j}): {} against {expect}",
                            got[at]
                        );
                    }
                }
            }
            assert!(got == run(1, Par::rayon(0)) && got == run(1, Par::Seq), "the blocks' bits depend on the threads");
        }
    }

    /// Parallel products in bands of columns and of rows (transposed operands, added
    /// into a nonzero dst with α = ½; two halves of the rows of a small product; a
    /// length cut into an even number of bands) equal the triple loop, and give the bits
    /// of the whole sequential product on a pool of one thread and of three.
    #[test]
    fn banded_products_match_naive_and_the_whole_product() {
        let shapes = [
            (64, 800, 40, false, true),
            (512, 16, 160, true, false),
            (200, 1000, 9, true, true),
            (96, 240, 576, false, false),
            (161, 60, 960, false, true),
            (576, 240, 96, true, false),
        ];
        for (m, n, k, ta, tb) in shapes {
            let p = MatmulParams { batch: 1, m, n, k, transpose_a: ta, transpose_b: tb };
            assert!(m * n * k >= crate::PARALLEL_GEMM_MIN_WORK && in_bands(m, n, k));
            let (a, b, start) = (random_vec(1, m * k), random_vec(2, k * n), random_vec(3, m * n));
            let mut naive = start.clone();
            let mut fresh = vec![0.0f32; m * n];
            matmul_naive(&mut fresh, &a, &b, &p);
            naive.iter_mut().zip(&fresh).for_each(|(c, f)| *c += 0.5 * f);
            let run = |threads: usize, par: Par| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let mut c = start.clone();
                pool.install(|| gemm(&mut c, true, p.a_view(&a, 0), p.b_view(&b, 0), 0.5, par));
                c
            };
            let banded = run(3, Par::rayon(0));
            assert_close(&banded, &naive, 1e-5, "banded gemm");
            assert!(banded == run(1, Par::rayon(0)), "{m}×{n}×{k}: the bands' bits depend on the threads");
            assert!(banded == run(1, Par::Seq), "{m}×{n}×{k}: the bands' bits are not the whole product's");
        }
    }

    proptest! {
        /// faer's product equals the triple loop for any sizes and transposes,
        /// including sizes past faer's small-matrix paths.
        #[test]
        fn fast_matmul_matches_naive(batch in 1usize..3, m in 1usize..70, n in 1usize..70, k in 1usize..70,
                                     ta: bool, tb: bool, seed: u64) {
            let p = MatmulParams { batch, m, n, k, transpose_a: ta, transpose_b: tb };
            let a = random_vec(seed, batch * m * k);
            let b = random_vec(seed ^ 1, batch * k * n);
            let (mut fast, mut naive) = (vec![0.0; batch * m * n], vec![0.0; batch * m * n]);
            matmul_forward(&mut fast, &a, &b, &p, Par::rayon(0));
            matmul_naive(&mut naive, &a, &b, &p);
            assert_close(&fast, &naive, 1e-5 * (k as f32).sqrt(), "matmul");
        }

        /// Backward = the naive product with the transposes spelled out.
        #[test]
        fn matmul_backward_matches_naive_products(m in 1usize..20, n in 1usize..20, k in 1usize..20, ta: bool, tb: bool, seed: u64) {
            let p = MatmulParams { batch: 1, m, n, k, transpose_a: ta, transpose_b: tb };
            let (a, b, dc) = (random_vec(seed, m * k), random_vec(seed ^ 1, k * n), random_vec(seed ^ 2, m * n));
            let (mut da, mut db) = (vec![0.0; m * k], vec![0.0; k * n]);
            matmul_backward(Some(&mut da), Some(&mut db), &dc, &a, &b, &p, Par::Seq);
            // dA as a naive product: dop(A) = dC · op(B)ᵀ is [m, k]; stored transposed if ta.
            let mut dop_a = vec![0.0; m * k];
            let op_b_t = MatmulParams { batch: 1, m, n: k, k: n, transpose_a: false, transpose_b: !tb };
            matmul_naive(&mut dop_a, &dc, &b, &op_b_t);
            let expect_a: Vec<f32> = if ta { (0..m * k).map(|i| dop_a[(i % m) * k + i / m]).collect() } else { dop_a };
            assert_close(&da, &expect_a, 1e-5, "dA");
            let mut dop_b = vec![0.0; k * n];
            let op_a_t = MatmulParams { batch: 1, m: k, n, k: m, transpose_a: !ta, transpose_b: false };
            matmul_naive(&mut dop_b, &a, &dc, &op_a_t);
            let expect_b: Vec<f32> = if tb { (0..k * n).map(|i| dop_b[(i % k) * n + i / k]).collect() } else { dop_b };
            assert_close(&db, &expect_b, 1e-5, "dB");
        }
    }

    /// dA and dB against central differences in f64, for every transposition, batched.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        for (transpose_a, transpose_b) in [(false, false), (true, false), (false, true), (true, true)] {
            let p = MatmulParams { batch: 2, m: 3, n: 4, k: 5, transpose_a, transpose_b };
            let inputs = [random_f64(70, 2 * 3 * 5, -1.0, 1.0), random_f64(71, 2 * 5 * 4, -1.0, 1.0)];
            check_gradients(
                &format!("matmul (Aᵀ {transpose_a}, Bᵀ {transpose_b})"),
                &inputs,
                &[0, 1],
                |v| {
                    let mut c = vec![0.0; 2 * 3 * 4];
                    matmul_forward(&mut c, &v[0], &v[1], &p, Par::Seq);
                    c
                },
                |v, dc, g| {
                    let [da, db] = g else { unreachable!() };
                    matmul_backward(Some(da), Some(db), dc, &v[0], &v[1], &p, Par::Seq)
                },
            );
        }
    }
}
