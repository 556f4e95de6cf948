//! Concatenation along one axis and its inverse, splitting. Every tensor is viewed as
//! [outer, axis, inner]; the pieces differ only in their axis length.

use crate::Float;

/// y[o, offset_i + a, :] = x_i[o, a, :]
pub fn concat_forward<T: Float>(
    y: &mut [T], // [outer, Σ axis_i, inner]
    xs: &[&[T]], // each [outer, axis_i, inner]
    axis_sizes: &[usize],
    outer: usize,
    inner: usize,
) {
    let total: usize = axis_sizes.iter().sum();
    assert_eq!(y.len(), outer * total * inner, "concat: y is not [outer, Σ axis, inner]");
    for o in 0..outer {
        let mut offset = 0;
        for (x, &a) in xs.iter().zip(axis_sizes) {
            let src = &x[o * a * inner..(o + 1) * a * inner];
            y[(o * total + offset) * inner..][..a * inner].copy_from_slice(src);
            offset += a;
        }
    }
}

/// dx_i[o, a, :] += dy[o, offset_i + a, :]
pub fn concat_backward<T: Float>(
    dxs: &mut [Option<&mut [T]>], // each [outer, axis_i, inner]
    dy: &[T],                     // [outer, Σ axis_i, inner]
    axis_sizes: &[usize],
    outer: usize,
    inner: usize,
) {
    let total: usize = axis_sizes.iter().sum();
    for o in 0..outer {
        let mut offset = 0;
        for (dx, &a) in dxs.iter_mut().zip(axis_sizes) {
            if let Some(dx) = dx {
                let src = &dy[(o * total + offset) * inner..][..a * inner];
                for (g, &d) in dx[o * a * inner..(o + 1) * a * inner].iter_mut().zip(src) {
                    *g += d;
                }
            }
            offset += a;
        }
    }
}

/// y_i[o, a, :] = x[o, offset_i + a, :]
pub fn split_forward<T: Float>(
    ys: &mut [&mut [T]], // each [outer, axis_i, inner]
    x: &[T],             // [outer, Σ axis_i, inner]
    axis_sizes: &[usize],
    outer: usize,
    inner: usize,
) {
    let total: usize = axis_sizes.iter().sum();
    assert_eq!(x.len(), outer * total * inner, "split: x is not [outer, Σ axis, inner]");
    for o in 0..outer {
        let mut offset = 0;
        for (y, &a) in ys.iter_mut().zip(axis_sizes) {
            y[o * a * inner..(o + 1) * a * inner].copy_from_slice(&x[(o * total + offset) * inner..][..a * inner]);
            offset += a;
        }
    }
}

/// dx[o, offset_i + a, :] += dy_i[o, a, :]   (a missing dy_i is zero)
pub fn split_backward<T: Float>(
    dx: &mut [T],         // [outer, Σ axis_i, inner]
    dys: &[Option<&[T]>], // each [outer, axis_i, inner]
    axis_sizes: &[usize],
    outer: usize,
    inner: usize,
) {
    let total: usize = axis_sizes.iter().sum();
    for o in 0..outer {
        let mut offset = 0;
        for (dy, &a) in dys.iter().zip(axis_sizes) {
            if let Some(dy) = dy {
                let dst = &mut dx[(o * total + offset) * inner..][..a * inner];
                for (g, &d) in dst.iter_mut().zip(&dy[o * a * inner..(o + 1) * a * inner]) {
                    *g += d;
                }
            }
            offset += a;
        }
    }
}
