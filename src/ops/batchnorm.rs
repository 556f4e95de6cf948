//! Batch normalization on the tape, in training mode (batch statistics; the running
//! ones are updated in the store) or eval mode (running statistics).

pub use crate::tape::seam::BatchNormState;
pub use crate::tape::SharedBatchNorm;
use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::activation::Activation;
use ria_kernels::batchnorm::*;
use ria_kernels::Float;

/// Training batch norm, and with `act` other than Identity the ReLU or ReLU6 after it
/// as the same op (`Tape::batchnorm2d_act`): its backward recomputes the activation's
/// gate from x, γ and β (kernels' batchnorm2d_train_backward).
struct BatchNormTrainOp<T> {
    p: BatchNormParams,
    saved_mean: Vec<T>,   // [C]
    saved_invstd: Vec<T>, // [C]
    act: Activation,
}

impl<T: Float> Op<T> for BatchNormTrainOp<T> {
    fn name(&self) -> &'static str {
        match self.act {
            Activation::Identity => "batchnorm2d(train)",
            Activation::Relu => "batchnorm2d(train)+relu",
            Activation::Relu6 => "batchnorm2d(train)+relu6",
            Activation::Sigmoid | Activation::Tanh => unreachable!("batch norm fuses ReLU and ReLU6 only"),
        }
    }
    fn attributes(&self) -> String {
        format!("eps {} momentum {}", self.p.eps, self.p.momentum)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, gamma, beta) = (ctx.input(0), ctx.input(1), ctx.input(2));
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads_stored(&[true]).into_iter();
        let (dx, dgamma, dbeta) = (g.next().flatten(), g.next().flatten(), g.next().flatten());
        let (dx, store) = crate::tape::split_store(dx);
        let (dgamma, dbeta) = (dgamma.map(|g| g.0), dbeta.map(|g| g.0));
        let (mean, invstd, p) = (&self.saved_mean, &self.saved_invstd, &self.p);
        batchnorm2d_train_backward(dx, store, dgamma, dbeta, dy, x, mean, invstd, gamma, beta, self.act, p);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

struct BatchNormEvalOp(BatchNormParams);

impl<T: Float> Op<T> for BatchNormEvalOp {
    fn name(&self) -> &'static str {
        "batchnorm2d(eval)"
    }
    fn attributes(&self) -> String {
        format!("eps {}", self.0.eps)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, gamma, rm, rv) = (ctx.input(0), ctx.input(1), ctx.input(3), ctx.input(4));
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads().into_iter();
        let (dx, dgamma, dbeta) = (g.next().flatten(), g.next().flatten(), g.next().flatten());
        batchnorm2d_eval_backward(dx, dgamma, dbeta, dy, x, rm, rv, gamma, &self.0);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// x: [N, C, H, W], gamma/beta: [C]. In training mode the store's running
    /// statistics move (momentum, unbiased variance) and the batch counter counts.
    pub fn batchnorm2d(&mut self, x: Var, gamma: Var, beta: Var, state: &BatchNormState, training: bool) -> Var {
        self.batchnorm2d_and_act(x, gamma, beta, state, training, Activation::Identity)
    }

    /// Training-mode `batchnorm2d` and then `act` as one op: y = act(bn(x)) written in
    /// one pass, and in backward no pass of act's own and no buffer for the gradient
    /// between them; the bits of `batchnorm2d` then `activation` (tests/it/models.rs).
    /// Not with batch norm synchronized across ranks (layers use the separate ops there).
    pub fn batchnorm2d_act(&mut self, x: Var, gamma: Var, beta: Var, state: &BatchNormState, act: Activation) -> Var {
        assert!(self.shared_batchnorm().is_none(), "batchnorm2d_act: not with synchronized batch norm");
        self.batchnorm2d_and_act(x, gamma, beta, state, true, act)
    }

    fn batchnorm2d_and_act(
        &mut self,
        x: Var,
        gamma: Var,
        beta: Var,
        state: &BatchNormState,
        training: bool,
        act: Activation,
    ) -> Var {
        let s = self.shape(x).clone();
        assert_eq!(s.rank(), 4, "batchnorm2d: input {s} is not [N, C, H, W]");
        let (n, c) = (s.dim(0), s.dim(1));
        for v in [gamma, beta] {
            assert_eq!(self.shape(v).dims(), &[c], "batchnorm2d: affine parameter is not [{c}]");
        }
        let p = BatchNormParams {
            batch: n,
            channels: c,
            spatial: s.dim(2) * s.dim(3),
            eps: state.eps,
            momentum: state.momentum,
        };
        if let Some(shared) = self.shared_batchnorm().filter(|_| training) {
            assert_eq!(act, Activation::Identity, "batchnorm2d: no activation with synchronized batch norm");
            return shared.forward(self, x, gamma, beta, state);
        }
        // Training and eval forward both write every element of y.
        let mut y = self.output_buffer(s.clone());
        if training {
            self.batchnorm2d_training(x, gamma, beta, state, p, y, act)
        } else {
            let (rm, rv) = (self.param(state.running_mean), self.param(state.running_var));
            batchnorm2d_eval_forward(
                &mut y.data,
                self.data(x),
                self.data(rm),
                self.data(rv),
                self.data(gamma),
                self.data(beta),
                &p,
            );
            self.record1(BatchNormEvalOp(p), &[x, gamma, beta, rm, rv], y)
        }
    }

    /// `batchnorm2d_and_act`'s training mode, writing y: the batch statistics, the running
    /// ones moved in the store, the op.
    #[allow(clippy::too_many_arguments)]
    fn batchnorm2d_training(
        &mut self,
        x: Var,
        gamma: Var,
        beta: Var,
        state: &BatchNormState,
        p: BatchNormParams,
        mut y: Tensor<T>,
        act: Activation,
    ) -> Var {
        let (n, c) = (p.batch, p.channels);
        assert!(
            n * p.spatial > 1,
            "batchnorm2d: training needs more than one value per channel, got input {}",
            self.shape(x)
        );
        // The running statistics leave the store for the kernel call and come back updated.
        let mut rm = std::mem::take(&mut self.store_mut().value_mut(state.running_mean).data);
        let mut rv = std::mem::take(&mut self.store_mut().value_mut(state.running_var).data);
        let (mut mean, mut invstd) = (vec![T::ZERO; c], vec![T::ZERO; c]);
        let (x_data, g, b) = (self.data(x), self.data(gamma), self.data(beta));
        batchnorm2d_train_forward(&mut y.data, &mut mean, &mut invstd, &mut rm, &mut rv, x_data, g, b, act, &p);
        let store = self.store_mut();
        store.value_mut(state.running_mean).data = rm;
        store.value_mut(state.running_var).data = rv;
        if let Some(id) = state.num_batches_tracked {
            store.value_mut(id).data[0] += T::ONE;
        }
        self.record1(BatchNormTrainOp { p, saved_mean: mean, saved_invstd: invstd, act }, &[x, gamma, beta], y)
    }
}
