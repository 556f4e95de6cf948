//! Max pooling and global average pooling on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::pool::*;
use ria_kernels::Float;

struct MaxPoolOp {
    p: MaxPool2dParams,
    argmax: Vec<u32>, // [N, C, H_out, W_out]
}

impl<T: Float> Op<T> for MaxPoolOp {
    fn name(&self) -> &'static str {
        "maxpool2d"
    }
    fn attributes(&self) -> String {
        format!("kernel {} stride {} pad {}", self.p.kernel, self.p.stride, self.p.pad)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            maxpool2d_backward(dx, dy, &self.argmax, &self.p);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

struct GlobalAvgPoolOp {
    planes: usize,
    spatial: usize,
}

impl<T: Float> Op<T> for GlobalAvgPoolOp {
    fn name(&self) -> &'static str {
        "global_avg_pool"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            global_avg_pool_backward(dx, dy, self.planes, self.spatial);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// x: [N, C, H, W] → [N, C, H_out, W_out], square window.
    pub fn maxpool2d(&mut self, x: Var, kernel: usize, stride: usize, pad: usize) -> Var {
        let s = self.shape(x).clone();
        assert_eq!(s.rank(), 4, "maxpool2d: input {s} is not [N, C, H, W]");
        let p = MaxPool2dParams {
            batch: s.dim(0),
            channels: s.dim(1),
            in_h: s.dim(2),
            in_w: s.dim(3),
            kernel,
            stride,
            pad,
        };
        if let Err(e) = p.validate() {
            panic!("{e} (input {s})");
        }
        let mut y = Tensor::zeros([p.batch, p.channels, p.out_h(), p.out_w()]);
        let mut argmax = vec![0u32; y.numel()];
        maxpool2d_forward(&mut y.data, &mut argmax, self.data(x), &p);
        self.hold_maxpool(&mut y, &mut argmax, x, &p);
        self.record1(MaxPoolOp { p, argmax }, &[x], y)
    }

    /// x: [N, C, H, W] → [N, C], the mean of each plane.
    pub fn global_avg_pool(&mut self, x: Var) -> Var {
        let s = self.shape(x).clone();
        assert_eq!(s.rank(), 4, "global_avg_pool: input {s} is not [N, C, H, W]");
        let (planes, spatial) = (s.dim(0) * s.dim(1), s.dim(2) * s.dim(3));
        let mut y = Tensor::zeros([s.dim(0), s.dim(1)]);
        global_avg_pool_forward(&mut y.data, self.data(x), planes, spatial);
        self.record1(GlobalAvgPoolOp { planes, spatial }, &[x], y)
    }
}
