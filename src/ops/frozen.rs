//! A forward with its kinks held (`Mode::Frozen`, kernels/src/frozen.rs): every ReLU,
//! ReLU6 and max-pool of one forward records its decisions into [`Branches`]; the next
//! forwards, on tapes given those branches back, take the same pieces whatever their
//! inputs. `ria gradcheck --weights` differentiates that function: at the recorded
//! point its gradient is the one a correct backward gives, and it is smooth, so no
//! coordinate near a kink has to be skipped.
//!
//! The ops run one by one on such a tape (no fused batch norm + activation, no
//! overwriting: `Fused::modes`), so that every kink passes here; the plain ops give the
//! fused ones' bits (tests/it/models.rs), so the recorded decisions are those of the
//! training forward whose backward is checked.

pub use crate::tape::branches::Branches;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::activation::Activation;
use ria_kernels::frozen as k;
use ria_kernels::pool::MaxPool2dParams;
use ria_kernels::Float;

impl<T: Float> Tape<'_, T> {
    /// On a frozen tape, `y` (the plain ReLU or ReLU6 of x) is recorded or replaced by
    /// the activation on the recorded pieces; elsewhere nothing happens.
    pub(crate) fn hold_activation(&mut self, y: &mut Tensor<T>, x: Var, kind: Activation) {
        if !matches!(kind, Activation::Relu | Activation::Relu6) {
            return;
        }
        let Some(mut b) = self.branches.take() else { return };
        if b.replaying() {
            let n = y.numel();
            k::activation_forward_frozen(&mut y.data, self.data(x), b.next_sides(n));
        } else {
            let mut sides = Vec::with_capacity(y.numel());
            k::record_sides(&mut sides, &y.data, kind);
            b.push_sides(sides);
        }
        self.branches = Some(b);
    }
    /// The same for a max-pool's output and its argmax (which then holds the winners
    /// the output was read from).
    pub(crate) fn hold_maxpool(&mut self, y: &mut Tensor<T>, argmax: &mut [u32], x: Var, p: &MaxPool2dParams) {
        let Some(mut b) = self.branches.take() else { return };
        if b.replaying() {
            argmax.copy_from_slice(b.next_winners(argmax.len()));
            k::maxpool2d_forward_frozen(&mut y.data, self.data(x), argmax, p);
        } else {
            b.push_winners(argmax.to_vec());
        }
        self.branches = Some(b);
    }
}
