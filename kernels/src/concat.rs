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

#[cfg(test)]
mod tests {
    use super::*;

    /// concat's and split's gradients against central differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let (sizes, outer, inner) = ([2usize, 1, 3], 2, 3);
        let parts: Vec<Vec<f64>> =
            sizes.iter().enumerate().map(|(k, &a)| random_f64(83 + k as u64, outer * a * inner, -1.0, 1.0)).collect();
        let total = outer * 6 * inner;
        check_gradients(
            "concat",
            &parts,
            &[0, 1, 2],
            |v| {
                let mut y = vec![0.0; total];
                concat_forward(&mut y, &v.iter().map(|x| &x[..]).collect::<Vec<_>>(), &sizes, outer, inner);
                y
            },
            |_, dy, g| {
                let mut d: Vec<Option<&mut [f64]>> = g.iter_mut().map(|g| Some(&mut g[..])).collect();
                concat_backward(&mut d, dy, &sizes, outer, inner)
            },
        );
        let x = random_f64(86, total, -1.0, 1.0);
        let lens: Vec<usize> = sizes.iter().map(|a| outer * a * inner).collect();
        check_gradients(
            "split",
            &[x],
            &[0],
            |v| {
                let mut ys: Vec<Vec<f64>> = lens.iter().map(|&n| vec![0.0; n]).collect();
                split_forward(&mut ys.iter_mut().map(|y| &mut y[..]).collect::<Vec<_>>(), &v[0], &sizes, outer, inner);
                ys.concat()
            },
            |_, dy, g| {
                let (a, rest) = dy.split_at(lens[0]);
                let (b, c) = rest.split_at(lens[1]);
                split_backward(&mut g[0], &[Some(a), Some(b), Some(c)], &sizes, outer, inner)
            },
        );
    }
}
