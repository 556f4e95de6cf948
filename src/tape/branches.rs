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
        next(&self.sides, &mut self.next_sides, len, "activation")
    }
    pub(crate) fn next_winners(&mut self, len: usize) -> &[u32] {
        next(&self.winners, &mut self.next_winners, len, "max-pool")
    }
}

/// The next op's record in `list` (`cursor` moved on); a replay that asks for more ops,
/// or another length, than the record holds is a different forward (a caller bug).
fn next<'a, V>(list: &'a [Vec<V>], cursor: &mut usize, len: usize, op: &str) -> &'a [V] {
    let i = *cursor;
    *cursor += 1;
    let record = list.get(i).unwrap_or_else(|| panic!("a frozen forward ran more of op {op} than the recorded one"));
    assert_eq!(record.len(), len, "a frozen forward's {op} {i} differs in size from the recorded one");
    record
}
