//! Moving data between layouts: the transpose of the last two axes.

use crate::Float;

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
        for i in 0..rows {
            for j in 0..cols {
                yb[j * rows + i] = xb[i * cols + j];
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
        for i in 0..rows {
            for j in 0..cols {
                dxb[i * cols + j] += dyb[j * rows + i];
            }
        }
    }
}
