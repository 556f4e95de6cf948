//! Embedding lookup, PyTorch's `nn.Embedding`: rows of a table gathered by index.

use crate::Float;

/// y[b, :] = w[index[b], :]
pub fn embedding_forward<T: Float>(
    y: &mut [T],     // [B, D]
    w: &[T],         // [V, D]
    index: &[usize], // [B], each < V
    dim: usize,
) {
    assert_eq!(y.len(), index.len() * dim, "embedding: y is not [B, D]");
    let vocab = w.len() / dim.max(1);
    for (row, &i) in y.chunks_exact_mut(dim).zip(index) {
        assert!(i < vocab, "embedding: index {i} outside the table of {vocab} rows");
        row.copy_from_slice(&w[i * dim..(i + 1) * dim]);
    }
}

/// dw[index[b], :] += dy[b, :]   (a scatter-add; b in order, so repeated indices sum deterministically)
pub fn embedding_backward<T: Float>(
    dw: &mut [T],    // [V, D]
    dy: &[T],        // [B, D]
    index: &[usize], // [B]
    dim: usize,
) {
    for (row, &i) in dy.chunks_exact(dim).zip(index) {
        for (g, &d) in dw[i * dim..(i + 1) * dim].iter_mut().zip(row) {
            *g += d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dW against central differences in f64, an index repeated (its rows add up).
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let (index, dim) = ([2usize, 0, 2, 3], 3);
        let forward = |v: &[Vec<f64>]| {
            let mut y = vec![0.0; index.len() * dim];
            embedding_forward(&mut y, &v[0], &index, dim);
            y
        };
        check_gradients("embedding", &[random_f64(82, 5 * dim, -1.0, 1.0)], &[0], forward, |_, dy, g| {
            embedding_backward(&mut g[0], dy, &index, dim)
        });
    }
}
