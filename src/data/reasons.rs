//! Reasons as language, the paper's tokenization: a set of reasons becomes the sentence
//! `<SOS> r1 <;> r2 … <EOS> <NULL> …`, reasons in canonical order, padded with `<NULL>`
//! to a fixed length (every reason, the delimiters, `<SOS>` and `<EOS>`). Actions follow
//! from the reasons by a fixed rule.

use serde::{Deserialize, Serialize};

pub const NULL: &str = "<NULL>";
pub const SOS: &str = "<SOS>";
pub const EOS: &str = "<EOS>";
pub const DELIMITER: &str = "<;>";

/// The 21 BDD-OIA reasons in the dataset readme's index order, as phrases. Indices 15–20
/// are the six "can't turn" reasons of the paper (no_l_car, no_l_lane, no_l_solid_line,
/// no_r_car, no_r_lane, no_r_solid_line); 0–2 explain "forward", 3–8 "stop", 9–11 "turn
/// left" and 12–14 "turn right".
pub const BDD_OIA_REASONS: [&str; 21] = [
    "follow traffic",
    "road is clear",
    "traffic light is green",
    "obstacle car",
    "obstacle person",
    "obstacle rider",
    "traffic light is red",
    "traffic sign",
    "obstacle others",
    "front car turning left",
    "on the left turn lane",
    "traffic light allows left",
    "front car turning right",
    "on the right turn lane",
    "traffic light allows right",
    "obstacles on the left lane",
    "no lane on the left",
    "solid line on the left",
    "obstacles on the right lane",
    "no lane on the right",
    "solid line on the right",
];

/// Where the paper's six reasons sit in BDD-OIA's 21.
pub const SIX_IN_BDD_OIA: [usize; 6] = [15, 16, 17, 18, 19, 20];

/// Which reasons the model writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReasonSet {
    /// The paper's six "can't turn" reasons and its two actions.
    Six,
    /// All 21 BDD-OIA reasons and the four actions.
    TwentyOne,
}

impl ReasonSet {
    /// The reasons' phrases in canonical order.
    pub fn phrases(&self) -> Vec<&'static str> {
        match self {
            ReasonSet::Six => SIX_IN_BDD_OIA.iter().map(|&i| BDD_OIA_REASONS[i]).collect(),
            ReasonSet::TwentyOne => BDD_OIA_REASONS.to_vec(),
        }
    }
    /// The positions of this set's reasons in a 21-long BDD-OIA reason vector.
    pub fn bdd_oia_indices(&self) -> Vec<usize> {
        match self {
            ReasonSet::Six => SIX_IN_BDD_OIA.to_vec(),
            ReasonSet::TwentyOne => (0..21).collect(),
        }
    }
    pub fn action_names(&self) -> Vec<&'static str> {
        match self {
            ReasonSet::Six => vec!["cannot turn left", "cannot turn right"],
            ReasonSet::TwentyOne => vec!["forward", "stop", "turn left", "turn right"],
        }
    }
    /// The paper's rule for the six: "cannot turn left" if any of the three left reasons,
    /// "cannot turn right" if any of the three right ones. For the 21 (ria's rule):
    /// forward if any of 0–2, stop if any of 3–8, turn left if any of 9–11 and none of
    /// 15–17, turn right if any of 12–14 and none of 18–20.
    pub fn actions(&self, reasons: &[bool]) -> Vec<bool> {
        let any = |r: std::ops::Range<usize>| r.into_iter().any(|i| reasons[i]);
        match self {
            ReasonSet::Six => vec![any(0..3), any(3..6)],
            ReasonSet::TwentyOne => vec![any(0..3), any(3..9), any(9..12) && !any(15..18), any(12..15) && !any(18..21)],
        }
    }
}

/// Token ids and the encoding of reason sets as sentences.
#[derive(Clone, Debug, PartialEq)]
pub struct Vocabulary {
    pub set: ReasonSet,
    pub tokens: Vec<String>,
    phrases: Vec<Vec<usize>>,
}

/// A generated sentence read back as reasons.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Parsed {
    pub reasons: Vec<bool>,
    /// Pieces between delimiters that are no reason's exact phrase.
    pub malformed: Vec<String>,
    /// Reasons written again after their first time (each counts once).
    pub repeated: Vec<String>,
}

impl Vocabulary {
    /// `<NULL>` = 0, `<SOS>` = 1, `<EOS>` = 2, `<;>` = 3, then the phrases' words in order of
    /// first appearance.
    pub fn new(set: ReasonSet) -> Self {
        let mut tokens: Vec<String> = [NULL, SOS, EOS, DELIMITER].map(String::from).to_vec();
        let mut phrases = Vec::new();
        for phrase in set.phrases() {
            let ids = phrase
                .split(' ')
                .map(|w| match tokens.iter().position(|t| t == w) {
                    Some(i) => i,
                    None => {
                        tokens.push(w.to_string());
                        tokens.len() - 1
                    }
                })
                .collect();
            phrases.push(ids);
        }
        Vocabulary { set, tokens, phrases }
    }
    pub fn null(&self) -> usize {
        0
    }
    pub fn sos(&self) -> usize {
        1
    }
    pub fn eos(&self) -> usize {
        2
    }
    pub fn delimiter(&self) -> usize {
        3
    }
    pub fn reason_count(&self) -> usize {
        self.phrases.len()
    }
    /// Tokens in a label: every reason, a delimiter between each two, `<SOS>` and `<EOS>`.
    pub fn sentence_len(&self) -> usize {
        self.phrases.iter().map(Vec::len).sum::<usize>() + self.phrases.len() - 1 + 2
    }

    /// `<SOS> r1 <;> r2 … <EOS> <NULL> …`, `sentence_len` tokens.
    pub fn encode(&self, reasons: &[bool]) -> Vec<usize> {
        assert_eq!(
            reasons.len(),
            self.phrases.len(),
            "encode: {} reason flags for {} reasons",
            reasons.len(),
            self.phrases.len()
        );
        let mut out = vec![self.sos()];
        for (phrase, _) in self.phrases.iter().zip(reasons).filter(|(_, &on)| on) {
            if out.len() > 1 {
                out.push(self.delimiter());
            }
            out.extend(phrase);
        }
        out.push(self.eos());
        out.resize(self.sentence_len(), self.null());
        out
    }

    /// Reads generated tokens (with or without `<SOS>`; up to the first `<EOS>`) back as
    /// reasons: each piece between delimiters must be a reason's exact phrase; a piece that
    /// is not counts as no reason and is reported.
    pub fn decode(&self, tokens: &[usize]) -> Parsed {
        let mut reasons = vec![false; self.phrases.len()];
        let (mut malformed, mut repeated) = (Vec::new(), Vec::new());
        let body: Vec<usize> =
            tokens.iter().copied().skip_while(|&t| t == self.sos()).take_while(|&t| t != self.eos()).collect();
        for piece in body.split(|&t| t == self.delimiter()) {
            if piece.is_empty() {
                if !body.is_empty() {
                    malformed.push(String::new());
                }
                continue;
            }
            match self.phrases.iter().position(|p| p.as_slice() == piece) {
                Some(i) if reasons[i] => repeated.push(self.words(piece)),
                Some(i) => reasons[i] = true,
                None => malformed.push(self.words(piece)),
            }
        }
        Parsed { reasons, malformed, repeated }
    }

    /// Where each reason phrase sits in a token sequence (generated, or a label with its
    /// `<SOS>`): (reason index, token range) for every piece between `<SOS>`, delimiters
    /// and the first `<EOS>` that is a reason's exact phrase, in order. Malformed pieces
    /// are left out.
    pub fn reason_spans(&self, tokens: &[usize]) -> Vec<(usize, std::ops::Range<usize>)> {
        let mut spans = Vec::new();
        let mut start = 0;
        for (i, &t) in tokens.iter().enumerate().chain(std::iter::once((tokens.len(), &self.eos()))) {
            let boundary = t == self.sos() || t == self.delimiter() || t == self.eos();
            if !boundary {
                continue;
            }
            if let Some(r) = self.phrases.iter().position(|p| p.as_slice() == &tokens[start..i]) {
                spans.push((r, start..i));
            }
            start = i + 1;
            if t == self.eos() {
                break;
            }
        }
        spans
    }

    /// Token ids as text, separated by spaces.
    pub fn words(&self, tokens: &[usize]) -> String {
        tokens.iter().map(|&t| self.tokens.get(t).map_or("<?>", String::as_str)).collect::<Vec<_>>().join(" ")
    }

    /// The sentence a person reads: special tokens dropped, `<;>` shown as ";".
    pub fn sentence(&self, tokens: &[usize]) -> String {
        tokens
            .iter()
            .take_while(|&&t| t != self.eos())
            .filter(|&&t| t != self.sos() && t != self.null())
            .map(|&t| if t == self.delimiter() { ";" } else { self.tokens[t].as_str() })
            .collect::<Vec<_>>()
            .join(" ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_follow_the_papers_format() {
        let v = Vocabulary::new(ReasonSet::Six);
        assert_eq!(&v.tokens[..4], &[NULL, SOS, EOS, DELIMITER]);
        // 6 phrases of 5 words, 5 delimiters, <SOS>, <EOS>.
        assert_eq!(v.sentence_len(), 37);
        let label = v.encode(&[true, false, false, false, false, true]);
        assert_eq!(
            v.words(&label[..15]),
            "<SOS> obstacles on the left lane <;> solid line on the right <EOS> <NULL> <NULL>"
        );
        assert_eq!(label.len(), 37);
        assert_eq!(
            v.decode(&label),
            Parsed { reasons: vec![true, false, false, false, false, true], malformed: vec![], repeated: vec![] }
        );
        assert_eq!(v.sentence(&label), "obstacles on the left lane ; solid line on the right");
        assert_eq!(v.decode(&v.encode(&[false; 6])).reasons, vec![false; 6]);
    }

    #[test]
    fn reason_spans_find_each_phrase_in_labels_and_generated_sentences() {
        let v = Vocabulary::new(ReasonSet::Six);
        let label = v.encode(&[true, false, false, false, false, true]);
        // <SOS> obstacles on the left lane <;> solid line on the right <EOS> …
        assert_eq!(v.reason_spans(&label), vec![(0, 1..6), (5, 7..12)]);
        assert_eq!(v.reason_spans(&label[1..]), vec![(0, 0..5), (5, 6..11)], "without <SOS>");
        let unfinished = &label[1..10]; // no <EOS>: the last piece is cut short
        assert_eq!(v.reason_spans(unfinished), vec![(0, 0..5)]);
        assert!(v.reason_spans(&v.encode(&[false; 6])).is_empty());
    }

    #[test]
    fn every_reason_set_round_trips() {
        for set in [ReasonSet::Six, ReasonSet::TwentyOne] {
            let v = Vocabulary::new(set);
            let n = v.reason_count();
            for mask in 0..(1u32 << n.min(12)) {
                let reasons: Vec<bool> = (0..n)
                    .map(|i| i < 12 && mask >> i & 1 == 1 || i >= 12 && (mask as usize + i).is_multiple_of(3))
                    .collect();
                assert_eq!(v.decode(&v.encode(&reasons)).reasons, reasons);
            }
        }
    }

    #[test]
    fn malformed_phrases_count_as_no_reason_and_are_reported() {
        let v = Vocabulary::new(ReasonSet::Six);
        let id = |w: &str| v.tokens.iter().position(|t| t == w).unwrap();
        let tokens = [
            v.sos(),
            id("no"),
            id("lane"),
            id("on"),
            id("the"),
            id("left"),
            v.delimiter(),
            id("solid"),
            id("lane"),
            v.eos(),
        ];
        let parsed = v.decode(&tokens);
        assert_eq!(parsed.reasons, vec![false, true, false, false, false, false]);
        assert_eq!(parsed.malformed, vec!["solid lane".to_string()]);
        // Two delimiters in a row leave an empty piece: reported, as "".
        let mut doubled = v.encode(&[true, false, false, false, false, true]);
        doubled.insert(6, v.delimiter()); // after "obstacles on the left lane <;>"
        let parsed = v.decode(&doubled);
        assert_eq!(parsed.reasons, vec![true, false, false, false, false, true]);
        assert_eq!(parsed.malformed, vec![String::new()]);
        // A sentence of no reason is empty, not malformed.
        assert!(v.decode(&v.encode(&[false; 6])).malformed.is_empty());
        assert!(v.decode(&[v.eos()]).malformed.is_empty());
        assert!(parsed.repeated.is_empty());
    }

    /// A reason written twice counts once and is reported as repeated.
    #[test]
    fn a_repeated_reason_counts_once_and_is_reported() {
        let v = Vocabulary::new(ReasonSet::Six);
        let once = v.encode(&[false, false, true, false, false, false]);
        let body: Vec<usize> = once[1..].iter().copied().take_while(|&t| t != v.eos()).collect();
        let mut twice = vec![v.sos()];
        twice.extend(&body);
        twice.push(v.delimiter());
        twice.extend(&body);
        twice.push(v.eos());
        let parsed = v.decode(&twice);
        assert_eq!(parsed.reasons, vec![false, false, true, false, false, false]);
        assert_eq!(parsed.repeated, vec!["solid line on the left".to_string()]);
        assert!(parsed.malformed.is_empty());
    }

    #[test]
    fn actions_follow_the_papers_rule() {
        let s = ReasonSet::Six;
        assert_eq!(s.actions(&[false, false, true, false, false, false]), vec![true, false]);
        assert_eq!(s.actions(&[false, false, false, true, false, false]), vec![false, true]);
        assert_eq!(s.actions(&[false; 6]), vec![false, false]);
        let t = ReasonSet::TwentyOne;
        let mut r = vec![false; 21];
        r[9] = true;
        assert_eq!(t.actions(&r), vec![false, false, true, false]);
        r[16] = true;
        assert_eq!(t.actions(&r), vec![false, false, false, false], "no lane on the left forbids turning left");
        // Every can't-turn reason of its side forbids the turn, and none of the other side's.
        for (allow, side, action) in
            [(9, 15..18, 2), (10, 15..18, 2), (11, 15..18, 2), (12, 18..21, 3), (13, 18..21, 3), (14, 18..21, 3)]
        {
            let mut r = vec![false; 21];
            r[allow] = true;
            assert!(t.actions(&r)[action], "{} allows action {action}", BDD_OIA_REASONS[allow]);
            for forbid in side {
                let mut r = r.clone();
                r[forbid] = true;
                assert!(!t.actions(&r)[action], "{} forbids action {action}", BDD_OIA_REASONS[forbid]);
                let other = if action == 2 { forbid + 3 } else { forbid - 3 };
                let mut r = vec![false; 21];
                r[allow] = true;
                r[other] = true;
                assert!(t.actions(&r)[action], "{} does not forbid action {action}", BDD_OIA_REASONS[other]);
            }
        }
        // By hand: "traffic light allows right" and "solid line on the right" → no right turn;
        // with "green" also forward, and the left turn not allowed (nothing allows it).
        let mut r = vec![false; 21];
        (r[0], r[14], r[20]) = (true, true, true);
        assert_eq!(t.actions(&r), vec![true, false, false, false]);
        r[20] = false;
        assert_eq!(t.actions(&r), vec![true, false, false, true]);
    }

    #[test]
    fn each_set_names_its_reasons_positions_and_actions() {
        let six = ReasonSet::Six;
        // The paper's six are BDD-OIA's reasons 15–20, in that order.
        assert_eq!(six.bdd_oia_indices(), vec![15, 16, 17, 18, 19, 20]);
        assert_eq!(six.phrases()[0], "obstacles on the left lane");
        assert_eq!(six.phrases()[5], "solid line on the right");
        assert_eq!(six.action_names(), vec!["cannot turn left", "cannot turn right"]);
        let all = ReasonSet::TwentyOne;
        assert_eq!(all.bdd_oia_indices(), (0..21).collect::<Vec<_>>());
        assert_eq!(all.action_names(), vec!["forward", "stop", "turn left", "turn right"]);
        for set in [six, all] {
            let phrases = set.phrases();
            let picked: Vec<&str> = set.bdd_oia_indices().iter().map(|&i| BDD_OIA_REASONS[i]).collect();
            assert_eq!(picked, phrases, "{set:?}: the indices pick the set's phrases");
            let n = phrases.len();
            assert_eq!(set.action_names().len(), set.actions(&vec![false; n]).len(), "{set:?}: one name per action");
        }
    }
}
