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
