//! What a frozen forward holds (`Mode::Frozen`): the decisions one forward's kinks
//! made, in the order its ops ran, for the forwards after it to take again. The ops
//! that record and replay them are in src/ops/frozen.rs.

/// The decisions of one forward, in the order its ops ran.
#[derive(Clone, Debug, Default)]
pub struct Branches {
    /// Each ReLU's or ReLU6's sides (ria_kernels::frozen::LOW, LINEAR, HIGH), one Vec per op.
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
    pub(crate) fn replaying(&self) -> bool {
        self.replaying
    }
    pub(crate) fn push_sides(&mut self, sides: Vec<u8>) {
        self.sides.push(sides);
    }
    pub(crate) fn push_winners(&mut self, winners: Vec<u32>) {
        self.winners.push(winners);
    }
    pub(crate) fn next_sides(&mut self, len: usize) -> &[u8] {
        let i = self.next_sides;
        self.next_sides += 1;
        let sides = self.sides.get(i).expect("a frozen forward ran more activations than the recorded one");
        assert_eq!(sides.len(), len, "a frozen forward's activation {i} differs in size from the recorded one");
        sides
    }
    pub(crate) fn next_winners(&mut self, len: usize) -> &[u32] {
        let i = self.next_winners;
        self.next_winners += 1;
        let winners = self.winners.get(i).expect("a frozen forward ran more max-pools than the recorded one");
        assert_eq!(winners.len(), len, "a frozen forward's max-pool {i} differs in size from the recorded one");
        winners
    }
}
