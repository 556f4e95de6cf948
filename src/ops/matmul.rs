//! Matrix products of rank-2 values, or batched over the leading axis of rank-3 values.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::matmul::{matmul_backward, matmul_forward, MatmulParams};
use ria_kernels::Float;

struct MatmulOp(MatmulParams);

impl<T: Float> Op<T> for MatmulOp {
    fn name(&self) -> &'static str {
        "matmul"
    }
    fn attributes(&self) -> String {
        let p = &self.0;
        let mut s = format!("batch {} m {} n {} k {}", p.batch, p.m, p.n, p.k);
        if p.transpose_a {
            s += ", A transposed";
        }
        if p.transpose_b {
            s += ", B transposed";
        }
        s
    }
    fn macs(&self) -> u64 {
        (self.0.batch * self.0.m * self.0.n * self.0.k) as u64
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (a, b, par) = (ctx.input(0), ctx.input(1), ctx.par());
        let Some(dc) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads().into_iter();
        matmul_backward(g.next().flatten(), g.next().flatten(), dc, a, b, &self.0, par);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// op(a) · op(b) where op transposes the last two axes when asked. Both rank 2
    /// ([m, k]·[k, n]) or both rank 3 with the same leading batch size.
    pub fn matmul(&mut self, a: Var, b: Var, transpose_a: bool, transpose_b: bool) -> Var {
        let (sa, sb) = (self.shape(a).clone(), self.shape(b).clone());
        assert!(
            sa.rank() == sb.rank() && (sa.rank() == 2 || sa.rank() == 3),
            "matmul: {sa} · {sb} are not both rank 2 or both rank 3"
        );
        let batch = if sa.rank() == 3 { sa.dim(0) } else { 1 };
        assert_eq!(batch, if sb.rank() == 3 { sb.dim(0) } else { 1 }, "matmul: batch sizes of {sa} and {sb} differ");
        let (m, ka) = if transpose_a { (sa.dim(-1), sa.dim(-2)) } else { (sa.dim(-2), sa.dim(-1)) };
        let (kb, n) = if transpose_b { (sb.dim(-1), sb.dim(-2)) } else { (sb.dim(-2), sb.dim(-1)) };
        assert_eq!(ka, kb, "matmul: inner sizes of {sa} and {sb} differ");
        let p = MatmulParams { batch, m, n, k: ka, transpose_a, transpose_b };
        let shape = if sa.rank() == 3 { vec![batch, m, n] } else { vec![m, n] };
        let mut c = Tensor::zeros(shape.as_slice());
        matmul_forward(&mut c.data, self.data(a), self.data(b), &p, self.par());
        self.record1(MatmulOp(p), &[a, b], c)
    }
}
