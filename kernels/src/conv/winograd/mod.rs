//! Winograd's minimal filtering F(m×m, 3×3) (Lavin and Gray, "Fast algorithms for
//! convolutional neural networks", CVPR 2016) for the stride-1, padding-1, 3×3
//! convolutions without groups or dilation (most of ResNet50's 3×3 convolutions), with
//! output tiles of m = 2 (f2.rs) or m = 4 (f4.rs).
//!
//! The output is cut into m×m tiles; tile (ty, tx) of channel k reads the α×α input
//! patch d_c (α = m + 2) at rows m·ty − 1 … m·ty + m and the same columns of every input
//! channel c (zero outside the input). With the tile's matrices Bᵀ [α, α], G [α, 3] and
//! Aᵀ [m, α] (F(2×2, 3×3):
//!   Bᵀ = [1 0 −1 0; 0 1 1 0; 0 −1 1 0; 0 1 0 −1],  G = [1 0 0; ½ ½ ½; ½ −½ ½; 0 0 1],
//!   Aᵀ = [1 1 1 0; 0 1 −1 −1];  F(4×4, 3×3)'s in f4.rs),
//! the tile is  Y = Aᵀ [ Σ_c (G g_kc Gᵀ) ⊙ (Bᵀ d_c B) ] A.  For each of the α² positions
//! ξ of the transformed domain the sum over c is one matrix product
//!   M_ξ [K, P] = U_ξ [K, C] · V_ξ [C, P],   U_ξ = (G g Gᵀ)_ξ,  V_ξ = (Bᵀ d B)_ξ,
//! P the number of tiles: α² GEMMs with α²·K·C·P multiplications in all, against
//! 9·K·C·m²·P for the direct convolution: 2.25× fewer for m = 2, 4× for m = 4. The
//! transforms are adds and small multiples, done a tile row at a time as vectors across
//! its tiles, in parallel over channels. F(4×4, 3×3) is less accurate (its G has sixths
//! and its Bᵀ and Aᵀ entries up to 8): on ResNet50's shapes in f32 its error against the
//! f64 convolution is 7–12 × 10⁻⁶ of the output's largest value, against 4–8 × 10⁻⁷ for
//! F(2×2, 3×3) and 4–9 × 10⁻⁷ for im2col (the `accuracy` test below; docs/performance.md).
//! `tile_for` picks F(4×4) where it measured faster.
//!
//! The input gradient of such a convolution is one too: dx = conv(dy, w′) with
//! w′[c, k, i, j] = w[k, c, 2 − i, 2 − j] (the filter flipped, its channels swapped) and
//! the same padding, so [`data_gradient`] runs the forward on dy.
//!
//! Every step is a fixed sequence of operations per element or a faer product, and the
//! tile depends on the shape only, so the result does not depend on the number of
//! threads.

mod f2;
mod f4;
mod weights;

use super::{Conv2dParams, Epilogue};
use crate::matmul::{gemm_column_blocks, MatView};
use crate::{Float, GradStore, Par};
use rayon::prelude::*;
use std::ops::Range;

/// The output tile: F(2×2, 3×3) (f2.rs) or F(4×4, 3×3) (f4.rs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Tile {
    F2,
    F4,
}

impl Tile {
    /// Output tile side.
    pub fn side(self) -> usize {
        match self {
            Tile::F2 => f2::M,
            Tile::F4 => f4::M,
        }
    }
    /// Columns past the tiles in each position block of V, and values past the end of
    /// M, that the transforms may write and read (f4.rs's blocks).
    fn slack(self) -> usize {
        match self {
            Tile::F2 => 0,
            Tile::F4 => f4::SLACK,
        }
    }
    /// The tiles a group of samples holds at least (one sample when it has more), and
    /// the most one product takes (a larger sample goes through in bands of tile rows).
    fn tiles_per_product(self) -> (usize, usize) {
        match self {
            Tile::F2 => (GROUP_TILES, MAX_TILES),
            Tile::F4 => (F4_GROUP_TILES, F4_MAX_TILES),
        }
    }
    /// Positions of the transformed domain: one product each.
    pub fn positions(self) -> usize {
        match self {
            Tile::F2 => f2::POSITIONS,
            Tile::F4 => f4::POSITIONS,
        }
    }
    fn filter_transform<T: Float>(self, w: &[T], k_out: usize, c_in: usize) -> Vec<T> {
        match self {
            Tile::F2 => f2::filter_transform(w, k_out, c_in),
            Tile::F4 => f4::filter_transform(w, k_out, c_in),
        }
    }
    fn input_transform<T: Float>(
        self,
        v: &mut [T],
        x: &[T],
        batch: usize,
        c_in: usize,
        (h, w): (usize, usize),
        rows: Range<usize>,
        tw: usize,
    ) {
        // V's layout: row c holds `positions` blocks of `all` columns (the batch's tiles
        // and the tile's slack), sample n's tiles from n · tiles.
        let (tiles, all) = (rows.len() * tw, batch * rows.len() * tw + self.slack());
        let sizes = ((batch, c_in, h * w), (self.positions(), all, tiles));
        match self {
            Tile::F2 => over_channels(v, x, sizes.0, sizes.1, f2::input_scratch(tw), |out, scratch, x_c, first| {
                f2::input_transform_plane(out, scratch, x_c, first, all, h, w, rows.clone(), tw)
            }),
            Tile::F4 => {
                let scratch = f4::input_scratch(tw, rows.len());
                over_channels(v, x, sizes.0, sizes.1, scratch, |out, scratch, x_c, first| {
                    f4::input_transform_plane(out, scratch, x_c, first, all, h, w, rows.clone(), tw)
                })
            }
        }
    }
    /// With an epilogue, each plane's rows of this band get it once written; y's first
    /// plane is plane `plane0` of the epilogue's residual.
    #[allow(clippy::too_many_arguments)]
    fn output_transform<T: Float>(
        self,
        y: &mut [T],
        m: &[T],
        (bias, epilogue): Post<'_, T>,
        plane0: usize,
        k_out: usize,
        (h, w): (usize, usize),
        rows: Range<usize>,
        tw: usize,
        accumulate: bool,
    ) {
        // M's layout: [K, positions · N·tiles], M_ξ in columns ξ·N·tiles….
        let tiles = rows.len() * tw;
        let all = y.len() / (k_out * h * w) * tiles;
        let sizes = (k_out, h * w, tiles, self.positions());
        // The output rows this band writes.
        let written = rows.start * self.side() * w..(rows.end * self.side()).min(h) * w;
        let epilogue = epilogue.map(|e| (e, plane0, written));
        match self {
            Tile::F2 => {
                over_output_planes(y, bias, epilogue, sizes, f2::output_scratch(tw), |y_k, scratch, b, first| {
                    f2::output_transform_plane(y_k, scratch, m, first, all, b, h, w, rows.clone(), tw, accumulate)
                })
            }
            Tile::F4 => {
                over_output_planes(y, bias, epilogue, sizes, f4::output_scratch(tw), |y_k, scratch, b, first| {
                    f4::output_transform_plane(y_k, scratch, m, first, all, b, h, w, rows.clone(), tw, accumulate)
                })
            }
        }
    }
}

/// Whether Winograd computes this convolution: 3×3, stride 1, padding 1, no
/// dilation, one group, and channels enough that the products dominate the transforms
/// (measured: docs/performance.md).
pub fn applies(p: &Conv2dParams) -> bool {
    let tiles = p.batch * p.in_h.div_ceil(2) * p.in_w.div_ceil(2);
    fits(p) && p.in_channels >= MIN_CHANNELS && p.out_channels >= MIN_CHANNELS && tiles >= MIN_TILES
}

/// The tile for a convolution `applies` accepts: F(4×4, 3×3) from F4_MIN_TILES of its
/// tiles in the batch, F(2×2, 3×3) below (measured, 2 threads, forward and input
/// gradient: docs/performance.md).
pub fn tile_for(p: &Conv2dParams) -> Tile {
    let tiles = p.batch * p.in_h.div_ceil(f4::M) * p.in_w.div_ceil(f4::M);
    if tiles >= F4_MIN_TILES {
        Tile::F4
    } else {
        Tile::F2
    }
}

/// F(4×4, 3×3)'s tiles from which it is faster than F(2×2, 3×3), forward and input
/// gradient; below, its 36 filter transforms per weight and short tile rows cost more
/// than its products save (measured: docs/performance.md).
pub const F4_MIN_TILES: usize = 200;

/// The geometry Winograd computes here, whatever the channels.
pub fn fits(p: &Conv2dParams) -> bool {
    p.kernel_h == 3
        && p.kernel_w == 3
        && p.stride_h == 1
        && p.stride_w == 1
        && p.pad_h == 1
        && p.pad_w == 1
        && p.dilation_h == 1
        && p.dilation_w == 1
        && p.groups == 1
}

/// Below this many input or output channels the im2col path is faster (measured:
/// docs/performance.md).
pub const MIN_CHANNELS: usize = 64;
/// Below this many output tiles in the batch the filter transform and the thin products
/// cost more than they save (measured one sample at a time: docs/performance.md).
pub const MIN_TILES: usize = 128;

/// The parallel loop of the transforms that write V (or dM): for every channel c of
/// `planes` [N, C, H·W], f(its row of `out` [C, positions·all], scratch, its plane of
/// sample n, the first column of sample n's tiles), the samples in order; `scratch`
/// values per thread.
fn over_channels<T: Float>(
    out: &mut [T],
    planes: &[T],
    (batch, channels, hw): (usize, usize, usize),
    (positions, all, tiles): (usize, usize, usize),
    scratch: usize,
    f: impl Fn(&mut [T], &mut [T], &[T], usize) + Sync + Send,
) {
    out.par_chunks_mut(positions * all).enumerate().take(channels).for_each_init(
        || vec![T::ZERO; scratch],
        |scratch, (c, row)| {
            for n in 0..batch {
                f(row, scratch, &planes[(n * channels + c) * hw..(n * channels + c + 1) * hw], n * tiles);
            }
        },
    );
}

/// The parallel loop of the output transforms: for every plane (n, k) of y [N, K, H·W],
/// f(the plane, scratch, bias k, where its tiles start in M_0, the first of the
/// `positions` blocks of row k of M [K, positions·N·tiles]).
/// The bias and the epilogue after a Winograd product: `Tile::output_transform`'s.
type Post<'a, T> = (Option<&'a [T]>, Option<&'a Epilogue<'a, T>>);

/// `f` on each output plane; then, with an epilogue (its first plane's index and the
/// values of each plane just written), the epilogue on those values.
fn over_output_planes<T: Float>(
    y: &mut [T],
    bias: Option<&[T]>,
    epilogue: Option<(&Epilogue<'_, T>, usize, Range<usize>)>,
    (k_out, hw, tiles, positions): (usize, usize, usize, usize),
    scratch: usize,
    f: impl Fn(&mut [T], &mut [T], T, usize) + Sync + Send,
) {
    let all = y.len() / (k_out * hw) * tiles;
    y.par_chunks_mut(hw).enumerate().for_each_init(
        || vec![T::ZERO; scratch],
        |scratch, (nk, y_k)| {
            let (n, k) = (nk / k_out, nk % k_out);
            f(y_k, scratch, bias.map_or(T::ZERO, |b| b[k]), k * positions * all + n * tiles);
            if let Some((e, plane0, written)) = &epilogue {
                e.apply(&mut y_k[written.clone()], plane0 + nk, written.start, hw, k_out);
            }
        },
    );
}

/// y (+)= conv(x, w) + bias for a convolution `applies` accepts, u the filter transform.
fn run<T: Float>(
    tile: Tile,
    y: &mut [T],
    x: &[T],
    u: &[T],
    post: Post<'_, T>,
    batch: usize,
    c_in: usize,
    k_out: usize,
    (h, w): (usize, usize),
    accumulate: bool,
    par: Par,
) {
    let (_, _, v_len, m_len) = grouping(tile, batch, c_in, k_out, (h, w));
    let (mut v, mut m) = (vec![T::ZERO; v_len], vec![T::ZERO; m_len]);
    run_in(tile, y, x, u, post, batch, c_in, k_out, (h, w), accumulate, par, (&mut v, &mut m));
}

/// Samples per group and tile rows per band of `run_in`, and the lengths of V and M.
fn grouping(
    tile: Tile,
    batch: usize,
    c_in: usize,
    k_out: usize,
    (h, w): (usize, usize),
) -> (usize, usize, usize, usize) {
    let (th, tw) = (h.div_ceil(tile.side()), w.div_ceil(tile.side()));
    let positions = tile.positions();
    // Samples go through together in groups of about GROUP_TILES tiles: enough columns
    // for faer on small maps. A sample of more than MAX_TILES tiles goes through in bands
    // of tile rows instead, so that V and M stay in cache (a whole 180×320 map of 64
    // channels at once made them 59 MB each). Groups and bands depend on the shape only.
    let (group_tiles, max_tiles) = tile.tiles_per_product();
    let group = group_tiles.div_ceil(th * tw).clamp(1, batch.max(1));
    let band = if th * tw > max_tiles { max_tiles.div_ceil(tw).min(th) } else { th };
    let (all, slack) = (group * band * tw, tile.slack());
    (group, band, positions * c_in * (all + slack), positions * k_out * all + slack)
}

/// The lengths of the two buffers [`forward_transformed_in`] takes for this
/// convolution with these filters: V (the input's transform) and M (the products').
pub fn forward_scratch_lens<T: Float>(filters: &Filters<T>, p: &Conv2dParams) -> (usize, usize) {
    let (_, _, v_len, m_len) = grouping(filters.tile, p.batch, p.in_channels, p.out_channels, (p.in_h, p.in_w));
    (v_len, m_len)
}

/// `run` with V and M of `grouping`'s lengths supplied; their values on entry do not matter
/// (each call writes every value of V and M that it reads for a result: the transforms'
/// blocks that run past a tile row read values they then discard).
fn run_in<T: Float>(
    tile: Tile,
    y: &mut [T],
    x: &[T],
    u: &[T],
    post: Post<'_, T>,
    batch: usize,
    c_in: usize,
    k_out: usize,
    (h, w): (usize, usize),
    accumulate: bool,
    par: Par,
    (v, m): (&mut [T], &mut [T]),
) {
    let (th, tw) = (h.div_ceil(tile.side()), w.div_ceil(tile.side()));
    let positions = tile.positions();
    let (group, band, v_len, m_len) = grouping(tile, batch, c_in, k_out, (h, w));
    assert!(v.len() == v_len && m.len() == m_len, "winograd: scratch is not [{v_len}] and [{m_len}]");
    let slack = tile.slack();
    for first in (0..batch).step_by(group) {
        let n = group.min(batch - first);
        for ty0 in (0..th).step_by(band) {
            let rows = ty0..(ty0 + band).min(th);
            let cols = n * rows.len() * tw;
            let stride = cols + slack; // V's columns per position
            let (v, m) = (&mut v[..positions * c_in * stride], &mut m[..positions * k_out * cols + slack]);
            let x_group = &x[first * c_in * h * w..(first + n) * c_in * h * w];
            tile.input_transform(v, x_group, n, c_in, (h, w), rows.clone(), tw);
            // The products side by side, each sequential inside (the bits do not depend
            // on the threads), M_ξ into columns ξ·cols… of M [K, α²·cols].
            let v = &*v;
            let operands = |xi: usize| {
                (
                    MatView::columns(u, k_out, positions * c_in, xi * c_in, c_in),
                    MatView::columns(v, c_in, positions * stride, xi * stride, cols),
                )
            };
            let products = &mut m[..positions * k_out * cols];
            gemm_column_blocks(products, (k_out, cols, positions), false, operands, T::ONE, par);
            let y_group = &mut y[first * k_out * h * w..(first + n) * k_out * h * w];
            tile.output_transform(y_group, m, post, first * k_out, k_out, (h, w), rows, tw, accumulate);
        }
    }
}

/// Tiles a group of samples holds at least (one sample when it has more).
const GROUP_TILES: usize = 512;
/// Tiles one product takes at most (a larger sample goes through in bands of tile rows).
const MAX_TILES: usize = 1024;
/// The same for F(4×4, 3×3), whose V and M hold 36 values a tile.
const F4_GROUP_TILES: usize = 128;
const F4_MAX_TILES: usize = 256;

/// y = conv(x, w) + bias, with the tile `tile_for` picks.
/// With an epilogue (conv/epilogue.rs), each band of output rows gets it once written.
pub fn forward<T: Float>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    par: Par,
    epilogue: Option<&Epilogue<'_, T>>,
) {
    forward_with(tile_for(p), y, x, w, (bias, epilogue), p, par)
}

/// y = conv(x, w) + bias with the given tile.
pub fn forward_tiled<T: Float>(
    tile: Tile,
    y: &mut [T],
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    par: Par,
) {
    forward_with(tile, y, x, w, (bias, None), p, par)
}

/// `forward_tiled` with the epilogue too.
fn forward_with<T: Float>(tile: Tile, y: &mut [T], x: &[T], w: &[T], post: Post<'_, T>, p: &Conv2dParams, par: Par) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    let u = tile.filter_transform(w, p.out_channels, p.in_channels);
    run(tile, y, x, &u, post, p.batch, p.in_channels, p.out_channels, (p.in_h, p.in_w), false, par);
}

/// A filter bank's transform for one tile, U [α², K·C] as the products read it, made
/// once for many forwards where the weights do not change (inference), instead of in
/// every call: there it was as costly as the products on small maps (measured:
/// docs/performance.md).
#[derive(Clone, Debug)]
pub struct Filters<T> {
    tile: Tile,
    k_out: usize,
    c_in: usize,
    u: Vec<T>,
}

impl<T: Float> Filters<T> {
    /// The transform of w [K, C, 3, 3] for `tile`.
    pub fn new(tile: Tile, w: &[T], k_out: usize, c_in: usize) -> Self {
        assert_eq!(w.len(), k_out * c_in * 9, "winograd: weights are not [{k_out}, {c_in}, 3, 3]");
        Filters { tile, k_out, c_in, u: tile.filter_transform(w, k_out, c_in) }
    }
    pub fn tile(&self) -> Tile {
        self.tile
    }
    /// Values held: α² per weight's 3×3 filter (16 or 36 against 9).
    pub fn len(&self) -> usize {
        self.u.len()
    }
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }
}

/// The tile for a convolution whose filter transform is made once ([`Filters`]), or
/// None where im2col is faster even so. Without the transform in every call, Winograd
/// wins from 64 channels at any map, and F(4×4) from 48 of its tiles and 3 tile rows
/// and columns (measured: docs/performance.md).
pub fn tile_for_reused_filters(p: &Conv2dParams) -> Option<Tile> {
    if !fits(p) || p.in_channels < MIN_CHANNELS || p.out_channels < MIN_CHANNELS {
        return None;
    }
    let (th, tw) = (p.in_h.div_ceil(f4::M), p.in_w.div_ceil(f4::M));
    Some(if p.batch * th * tw >= 48 && th.min(tw) >= 3 { Tile::F4 } else { Tile::F2 })
}

/// y = conv(x, w) + bias with w's transform made beforehand.
pub fn forward_transformed<T: Float>(
    y: &mut [T],
    x: &[T],
    filters: &Filters<T>,
    bias: Option<&[T]>,
    p: &Conv2dParams,
    par: Par,
) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    assert!(
        (filters.k_out, filters.c_in) == (p.out_channels, p.in_channels),
        "winograd: filters for {}×{} channels, convolution of {}×{}",
        filters.k_out,
        filters.c_in,
        p.out_channels,
        p.in_channels
    );
    let (v_len, m_len) = forward_scratch_lens(filters, p);
    let (mut v, mut m) = (vec![T::ZERO; v_len], vec![T::ZERO; m_len]);
    forward_transformed_in(y, x, filters, bias, p, par, (&mut v, &mut m), None);
}

/// [`forward_transformed`] with its V and M buffers supplied, of the lengths
/// [`forward_scratch_lens`] gives, whatever values they hold (an inference loop's
/// buffers from an earlier call, not zero-filled again: 2 % of ResNet50's forward).
pub fn forward_transformed_in<T: Float>(
    y: &mut [T],
    x: &[T],
    filters: &Filters<T>,
    bias: Option<&[T]>,
    p: &Conv2dParams,
    par: Par,
    scratch: (&mut [T], &mut [T]),
    epilogue: Option<&Epilogue<'_, T>>,
) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    assert!(
        (filters.k_out, filters.c_in) == (p.out_channels, p.in_channels),
        "winograd: filters for {}×{} channels, convolution of {}×{}",
        filters.k_out,
        filters.c_in,
        p.out_channels,
        p.in_channels
    );
    p.check_lengths(y.len(), x.len(), p.w_len());
    let (tile, u) = (filters.tile, &filters.u[..]);
    if let Some(e) = epilogue {
        e.check(p.out_channels, y.len());
    }
    let post = (bias, epilogue);
    run_in(tile, y, x, u, post, p.batch, p.in_channels, p.out_channels, (p.in_h, p.in_w), false, par, scratch);
}

/// Whether [`weight_gradient`] computes this convolution's weight gradient: where
/// `tile_for` picks F(4×4, 3×3) (the weight gradient has no F(2×2) form here; im2col
/// computes it elsewhere).
pub fn weight_gradient_applies(p: &Conv2dParams) -> bool {
    applies(p) && tile_for(p) == Tile::F4
}

/// dw += the weight gradient through F(4×4, 3×3) (weights.rs), for a convolution that
/// `fits` (any size; the dispatch uses it where `weight_gradient_applies`).
pub fn weight_gradient<T: Float>(dw: &mut [T], dy: &[T], x: &[T], p: &Conv2dParams, par: Par) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    let (th, tw) = (p.in_h.div_ceil(f4::M), p.in_w.div_ceil(f4::M));
    let group = F4_GROUP_TILES.div_ceil(th * tw).clamp(1, p.batch.max(1));
    let band = if th * tw > F4_MAX_TILES { F4_MAX_TILES.div_ceil(tw).min(th) } else { th };
    let dims = (p.in_h, p.in_w);
    weights::weight_gradient(dw, dy, x, p.batch, p.in_channels, p.out_channels, dims, (group, band), par);
}

/// dx += convᵀ(dy, w) = conv(dy, w′) (or dx = …, store Write), w′ the flipped filter
/// with its channels swapped; the tile `tile_for` picks.
pub fn data_gradient<T: Float>(dx: &mut [T], store: GradStore, dy: &[T], w: &[T], p: &Conv2dParams, par: Par) {
    data_gradient_tiled(tile_for(p), dx, store, dy, w, p, par)
}

/// [`data_gradient`] with the given tile.
pub fn data_gradient_tiled<T: Float>(
    tile: Tile,
    dx: &mut [T],
    store: GradStore,
    dy: &[T],
    w: &[T],
    p: &Conv2dParams,
    par: Par,
) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    let (k_out, c_in) = (p.out_channels, p.in_channels);
    let mut flipped = vec![T::ZERO; w.len()];
    for k in 0..k_out {
        for c in 0..c_in {
            for i in 0..3 {
                for j in 0..3 {
                    flipped[((c * k_out + k) * 3 + i) * 3 + j] = w[((k * c_in + c) * 3 + 2 - i) * 3 + 2 - j];
                }
            }
        }
    }
    let u = tile.filter_transform(&flipped, c_in, k_out);
    run(tile, dx, dy, &u, (None, None), p.batch, k_out, c_in, (p.in_h, p.in_w), store == GradStore::Add, par);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::{conv2d_naive_backward, conv2d_naive_forward};
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    /// Forward and data gradient with both tiles, against the naive convolution.
    fn check(batch: usize, c: usize, k: usize, h: usize, w: usize, seed: u64) {
        for tile in [Tile::F2, Tile::F4] {
            check_tile(tile, batch, c, k, h, w, seed);
        }
    }

    fn check_tile(tile: Tile, batch: usize, c: usize, k: usize, h: usize, w: usize, seed: u64) {
        let p = Conv2dParams::square(batch, c, h, w, k, 3, 1, 1);
        let x = random_vec(seed, p.x_len());
        let wt = random_vec(seed ^ 1, p.w_len());
        let b = random_vec(seed ^ 2, k);
        let (mut fast, mut naive) = (vec![0.0; p.y_len()], vec![0.0; p.y_len()]);
        forward_tiled(tile, &mut fast, &x, &wt, Some(&b), &p, Par::rayon(0));
        conv2d_naive_forward(&mut naive, &x, &wt, Some(&b), &p);
        assert_close(&fast, &naive, 1e-5, &format!("winograd {tile:?} forward"));
        let dy = random_vec(seed ^ 3, p.y_len());
        let start = random_vec(seed ^ 4, p.x_len());
        let (mut dx_f, mut dx_n) = (start.clone(), start);
        data_gradient_tiled(tile, &mut dx_f, GradStore::Add, &dy, &wt, &p, Par::rayon(0));
        conv2d_naive_backward(Some(&mut dx_n), None, None, &dy, &x, &wt, &p);
        assert_close(&dx_f, &dx_n, 1e-5, &format!("winograd {tile:?} data gradient"));
        if tile == Tile::F4 {
            let start = random_vec(seed ^ 5, p.w_len());
            let (mut dw_f, mut dw_n) = (start.clone(), start);
            weight_gradient(&mut dw_f, &dy, &x, &p, Par::rayon(0));
            conv2d_naive_backward(None, Some(&mut dw_n), None, &dy, &x, &wt, &p);
            assert_close(&dw_f, &dw_n, 1e-5, "winograd F4 weight gradient");
        }
    }

    proptest! {
        /// Any sizes (odd ones leave partial tiles), against the seven loops.
        #[test]
        fn winograd_matches_naive(batch in 1usize..3, c in 1usize..6, k in 1usize..6, h in 1usize..14, w in 1usize..14, seed: u64) {
            check(batch, c, k, h, w, seed);
        }
    }

    #[test]
    fn resnet_like_shape_matches_naive() {
        check(2, 16, 24, 9, 14, 5);
    }

    /// A map of more than MAX_TILES tiles goes through in bands of tile rows (here 32
    /// and 4 of its 36; odd sizes, so the last tiles are partial), forward and back.
    #[test]
    fn a_large_map_goes_through_in_bands() {
        assert!(36 * 33 > MAX_TILES && MAX_TILES.div_ceil(33) == 32);
        check(2, 3, 4, 71, 66, 6);
    }

    /// A transform made once ([`Filters`]) gives the bits of the one made in the call,
    /// on shapes the reused-filter rule sends to each tile; the rule declines what
    /// Winograd does not compute or below 64 channels.
    #[test]
    fn reused_filters_give_the_bits_of_the_call() {
        let sq = |b, c, h, w, s| Conv2dParams::square(b, c, h, w, c, 3, s, 1);
        for (p, tile) in
            [(sq(1, 64, 7, 7, 1), Tile::F2), (sq(1, 64, 23, 40, 1), Tile::F4), (sq(2, 64, 6, 10, 1), Tile::F2)]
        {
            assert_eq!(tile_for_reused_filters(&p), Some(tile), "{p:?}");
            let (x, w, b) = (random_vec(3, p.x_len()), random_vec(4, p.w_len()), random_vec(5, p.out_channels));
            let (mut once, mut call) = (vec![0.0f32; p.y_len()], vec![0.0f32; p.y_len()]);
            let filters = Filters::new(tile, &w, p.out_channels, p.in_channels);
            assert_eq!(filters.len(), tile.positions() * p.w_len() / 9);
            forward_transformed(&mut once, &x, &filters, Some(&b), &p, Par::rayon(0));
            forward_tiled(tile, &mut call, &x, &w, Some(&b), &p, Par::rayon(0));
            assert!(once == call, "{p:?}");
        }
        assert_eq!(tile_for_reused_filters(&sq(1, 32, 20, 20, 1)), None);
        assert_eq!(tile_for_reused_filters(&sq(1, 64, 20, 20, 2)), None);
    }

    /// Bitwise the same on one thread and on the pool.
    #[test]
    fn threads_do_not_change_the_bits() {
        let p = Conv2dParams::square(3, 32, 13, 17, 32, 3, 1, 1);
        let (x, w, dy) = (random_vec(9, p.x_len()), random_vec(10, p.w_len()), random_vec(11, p.y_len()));
        let run = |par: Par| {
            let mut out = Vec::new();
            for tile in [Tile::F2, Tile::F4] {
                let mut y = vec![0.0f32; p.y_len()];
                forward_tiled(tile, &mut y, &x, &w, None, &p, par);
                out.extend(y);
            }
            let mut dw = vec![0.0f32; p.w_len()];
            weight_gradient(&mut dw, &dy, &x, &p, par);
            out.extend(dw);
            out
        };
        let one = run(Par::Seq);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        assert!(one == pool.install(|| run(Par::rayon(0))));
    }
}

#[cfg(test)]
mod accuracy {
    use super::*;
    use crate::testing::random_vec;

    /// max |f32 − f64| / max |f64| of the output, for the given f32 kernel.
    fn error(p: &Conv2dParams, f: impl Fn(&mut [f32], &[f32], &[f32])) -> f64 {
        let (x, w) = (random_vec(11, p.x_len()), random_vec(12, p.w_len()));
        // ResNet-like scales: unit inputs, He-initialized filters.
        let scale = (2.0 / (9 * p.in_channels) as f64).sqrt() as f32;
        let w: Vec<f32> = w.iter().map(|v| v * scale).collect();
        let mut y32 = vec![0.0f32; p.y_len()];
        f(&mut y32, &x, &w);
        let (x64, w64): (Vec<f64>, Vec<f64>) =
            (x.iter().map(|&v| v as f64).collect(), w.iter().map(|&v| v as f64).collect());
        let mut y64 = vec![0.0f64; p.y_len()];
        crate::conv::conv2d_naive_forward(&mut y64, &x64, &w64, None, p);
        let max = y64.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        y32.iter().zip(&y64).fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs())) / max
    }

    /// On ResNet50's 3×3 shapes at 180×320 (layer1 to layer4), each tile in f32 against
    /// the f64 convolution, beside the im2col path's error (measured: docs/performance.md):
    /// F(2×2, 3×3) within 4× im2col's and below 1e-5 of the output's largest value,
    /// F(4×4, 3×3) within 32× and below 3e-5 (its transforms' larger constants).
    #[test]
    fn winograd_error_on_resnet_shapes() {
        for (c, h, w) in [(64, 45, 80), (128, 23, 40), (256, 12, 20), (512, 6, 10)] {
            let p = Conv2dParams::square(1, c, h, w, c, 3, 1, 1);
            let im2col = error(&p, |y, x, w| super::super::im2col::forward(y, x, w, None, &p, Par::rayon(0), None));
            let f2 = error(&p, |y, x, w| forward_tiled(Tile::F2, y, x, w, None, &p, Par::rayon(0)));
            let f4 = error(&p, |y, x, w| forward_tiled(Tile::F4, y, x, w, None, &p, Par::rayon(0)));
            println!("{c}×{h}×{w}: im2col {im2col:.2e}, F(2×2) {f2:.2e}, F(4×4) {f4:.2e}");
            assert!(f2 <= 4.0 * im2col && f2 < 1e-5, "{c}×{h}×{w}: F(2×2) {f2:.2e} against im2col {im2col:.2e}");
            assert!(f4 <= 32.0 * im2col && f4 < 3e-5, "{c}×{h}×{w}: F(4×4) {f4:.2e} against im2col {im2col:.2e}");
        }
    }

    /// The weight gradient through F(4×4, 3×3) against the f64 one, beside im2col's, on
    /// the shapes it computes in ResNet50 (layer1 at 180×320, batch 1 and 4; layer2 at
    /// batch 10): within 32× im2col's error and 3e-5 of the largest value.
    #[test]
    fn winograd_weight_gradient_error_on_resnet_shapes() {
        for (n, c, h, w) in [(1, 64, 45, 80), (4, 64, 45, 80), (10, 128, 23, 40)] {
            let p = Conv2dParams::square(n, c, h, w, c, 3, 1, 1);
            assert!(weight_gradient_applies(&p));
            let (x, dy) = (random_vec(13, p.x_len()), random_vec(14, p.y_len()));
            let (x64, dy64): (Vec<f64>, Vec<f64>) =
                (x.iter().map(|&v| v as f64).collect(), dy.iter().map(|&v| v as f64).collect());
            let mut exact = vec![0.0f64; p.w_len()];
            let w64 = vec![0.0f64; p.w_len()];
            crate::conv::conv2d_naive_backward(None, Some(&mut exact), None, &dy64, &x64, &w64, &p);
            let max = exact.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let err = |dw: &[f32]| dw.iter().zip(&exact).fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs())) / max;
            let w32 = vec![0.0f32; p.w_len()];
            let (mut f4, mut im2col) = (vec![0.0f32; p.w_len()], vec![0.0f32; p.w_len()]);
            weight_gradient(&mut f4, &dy, &x, &p, Par::rayon(0));
            super::super::im2col::backward(None, GradStore::Add, Some(&mut im2col), &dy, &x, &w32, &p, Par::rayon(0));
            let (f4, im2col) = (err(&f4), err(&im2col));
            println!("b{n} {c}×{h}×{w} weight gradient: im2col {im2col:.2e}, F(4×4) {f4:.2e}");
            assert!(f4 <= 32.0 * im2col && f4 < 3e-5, "b{n} {c}×{h}×{w}: F(4×4) {f4:.2e} against im2col {im2col:.2e}");
        }
    }
}
