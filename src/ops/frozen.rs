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

use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::activation::Activation;
use ria_kernels::frozen as k;
use ria_kernels::pool::MaxPool2dParams;
use ria_kernels::Float;

/// The decisions of one forward, in the order its ops ran.
#[derive(Clone, Debug, Default)]
pub struct Branches {
    /// Each ReLU's or ReLU6's sides (k::LOW, LINEAR, HIGH), one Vec per op.
    sides: Vec<Vec<u8>>,
    /// Each max-pool's winners, one Vec per op.
    winners: Vec<Vec<u32>>,
    /// Replaying (after `replay`): the next op's index in each list.
    replaying: bool,
    next_sides: usize,
    next_winners: usize,
}

impl Branches {
    /// Empty: the tape it is given to records.
    pub fn record() -> Self {
        Branches::default()
    }
    /// The recorded decisions, to be taken again from the first op on.
    pub fn replay(mut self) -> Self {
        self.replaying = true;
        (self.next_sides, self.next_winners) = (0, 0);
        self
    }
    /// Elements whose piece is held (activations' and max-pool windows').
    pub fn held(&self) -> usize {
        self.sides.iter().map(Vec::len).sum::<usize>() + self.winners.iter().map(Vec::len).sum::<usize>()
    }
    /// The elements recorded on a kink's lower or upper side and in between: (low,
    /// linear, high), for the report.
    pub fn sides_count(&self) -> (usize, usize, usize) {
        let count = |s: u8| self.sides.iter().flatten().filter(|&&v| v == s).count();
        (count(k::LOW), count(k::LINEAR), count(k::HIGH))
    }

    /// The next op's recorded sides; a replay that asks for more ops, or another
    /// length, than the record holds is a different forward (a caller bug).
    fn next_sides(&mut self, len: usize) -> &[u8] {
        let i = self.next_sides;
        self.next_sides += 1;
        let sides = self.sides.get(i).expect("a frozen forward ran more activations than the recorded one");
        assert_eq!(sides.len(), len, "a frozen forward's activation {i} differs in size from the recorded one");
        sides
    }
    fn next_winners(&mut self, len: usize) -> &[u32] {
        let i = self.next_winners;
        self.next_winners += 1;
        let winners = self.winners.get(i).expect("a frozen forward ran more max-pools than the recorded one");
        assert_eq!(winners.len(), len, "a frozen forward's max-pool {i} differs in size from the recorded one");
        winners
    }
}

impl<T: Float> Tape<'_, T> {
    /// On a frozen tape, `y` (the plain ReLU or ReLU6 of x) is recorded or replaced by
    /// the activation on the recorded pieces; elsewhere nothing happens.
    pub(crate) fn hold_activation(&mut self, y: &mut Tensor<T>, x: Var, kind: Activation) {
        if !matches!(kind, Activation::Relu | Activation::Relu6) {
            return;
        }
        let Some(mut b) = self.branches.take() else { return };
        if b.replaying {
            let n = y.numel();
            k::activation_forward_frozen(&mut y.data, self.data(x), b.next_sides(n));
        } else {
            let mut sides = Vec::with_capacity(y.numel());
            k::record_sides(&mut sides, &y.data, kind);
            b.sides.push(sides);
        }
        self.branches = Some(b);
    }
    /// The same for a max-pool's output and its argmax (which then holds the winners
    /// the output was read from).
    pub(crate) fn hold_maxpool(&mut self, y: &mut Tensor<T>, argmax: &mut [u32], x: Var, p: &MaxPool2dParams) {
        let Some(mut b) = self.branches.take() else { return };
        if b.replaying {
            argmax.copy_from_slice(b.next_winners(argmax.len()));
            k::maxpool2d_forward_frozen(&mut y.data, self.data(x), argmax, p);
        } else {
            b.winners.push(argmax.to_vec());
        }
        self.branches = Some(b);
    }
}
