//! Moving data between layouts: the transpose of the last two axes.

use crate::Float;

/// Square tiles the transposes walk: reads and writes both stay within cache lines
/// already loaded (a plain row-by-row walk writes one element per line).
const TILE: usize = 16;

/// y[b, j, i] = x[b, i, j]
pub fn transpose_forward<T: Float>(
    y: &mut [T], // [batch, cols, rows]
    x: &[T],     // [batch, rows, cols]
    batch: usize,
    rows: usize,
    cols: usize,
) {
    assert_eq!(x.len(), batch * rows * cols, "transpose: x is not [batch, rows, cols]");
    assert_eq!(y.len(), x.len(), "transpose: y is not [batch, cols, rows]");
    for b in 0..batch {
        let (xb, yb) = (&x[b * rows * cols..][..rows * cols], &mut y[b * rows * cols..][..rows * cols]);
        for i0 in (0..rows).step_by(TILE) {
            for j0 in (0..cols).step_by(TILE) {
                for i in i0..(i0 + TILE).min(rows) {
                    for j in j0..(j0 + TILE).min(cols) {
                        yb[j * rows + i] = xb[i * cols + j];
                    }
                }
            }
        }
    }
}

/// dx[b, i, j] += dy[b, j, i]
pub fn transpose_backward<T: Float>(
    dx: &mut [T], // [batch, rows, cols]
    dy: &[T],     // [batch, cols, rows]
    batch: usize,
    rows: usize,
    cols: usize,
) {
    for b in 0..batch {
        let (dxb, dyb) = (&mut dx[b * rows * cols..][..rows * cols], &dy[b * rows * cols..][..rows * cols]);
        for i0 in (0..rows).step_by(TILE) {
            for j0 in (0..cols).step_by(TILE) {
                for i in i0..(i0 + TILE).min(rows) {
                    for j in j0..(j0 + TILE).min(cols) {
                        dxb[i * cols + j] += dyb[j * rows + i];
                    }
                }
            }
        }
    }
}
