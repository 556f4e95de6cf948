//! Which tests decide the audit's verdict. With a data set's scenes the counterfactuals
//! decide it: they remove the cause itself, the ground truth. Without them (any real
//! data set), only tests whose validity was shown against that truth may decide, each
//! named in `verdict.decided_by` with its measured agreement; the confounded cell
//! masking never decides on its own, on any data.
//!
//! The tests that run without scenes, each a word from its figures:
//! - `road`: ROAD's gap (road.rs);
//! - `blurring`: the attended cells blurred against as many random ones (pixels.rs), by
//!   the masking test's bars;
//! - `masking`: the attended cells greyed against random ones: faithful when they remove
//!   at least half the reasons and 30 points more than random cells, partly at over 10;
//! - `deletion`: the deletion curve in attention order against random order: faithful
//!   when the attention's area is lower by 0.1 or more with the intervals apart, partly
//!   when it is lower with the intervals apart.
//!
//! On data where more than [`WARNED_CAP`] of the frames are warned, no such test may say
//! "faithful"; where more than [`WARNED_OPEN`] are, none may judge.
//!
//! [`VALIDITY`] holds what tests/it/validity.rs measured of each on generated scenes,
//! where the truth is known (docs/explain.md, "Which tests hold without scenes").

use super::bars::*;
use super::pixels::{DeletionFigures, PixelFigures};
use super::road::RoadFigures;
use crate::eval::evidence::{shortfall, CANNOT_JUDGE, MIN_ITEMS};
use serde::Serialize;

/// A removal test's word: the attended cells (`m`) against as many random ones (`r`).
pub fn removal_word(m: &PixelFigures, r: &PixelFigures) -> &'static str {
    if shortfall(m.count, MIN_ITEMS, "").is_some() {
        CANNOT_JUDGE
    } else if m.removed >= REMOVED_BAR && m.removed >= r.removed + OVER_RANDOM_BAR {
        "faithful"
    } else if m.removed > r.removed + PARTLY_OVER_RANDOM_BAR {
        "partly faithful"
    } else {
        "not faithful"
    }
}

/// The deletion test's word.
pub fn deletion_word(d: &DeletionFigures) -> &'static str {
    if shortfall(d.count, MIN_ITEMS, "").is_some() {
        return CANNOT_JUDGE;
    }
    let apart = matches!((d.attention_auc_ci95, d.random_auc_ci95), (Some([_, a]), Some([r, _])) if a < r);
    if apart && d.random_auc - d.attention_auc >= DELETION_BAR {
        "faithful"
    } else if apart {
        "partly faithful"
    } else {
        "not faithful"
    }
}

/// What one test without scenes was measured to be worth, where the truth is known.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Validity {
    pub test: &'static str,
    /// The removal operator the test uses (operators.rs) and its Spearman agreement with
    /// the counterfactual Δ log p over (reason, cause) pairs, on the shipped model.
    pub operator: &'static str,
    pub operator_agreement: f64,
    /// Of the models whose faithfulness the counterfactuals know, how many the test's
    /// word matched (faithful against anything less).
    pub verdicts_agreed: usize,
    pub models: usize,
}

impl Validity {
    /// Whether the test may decide a verdict without scenes: it matched the truth on
    /// every model, and it is not the confounded masking test.
    pub fn decides(&self) -> bool {
        self.test != "masking" && self.models > 0 && self.verdicts_agreed == self.models
    }
}

/// One test's word and, for a test without scenes, its validity.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Decider {
    pub test: &'static str,
    pub word: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validity: Option<Validity>,
}

/// The words of the tests without scenes that ran, in [`VALIDITY`]'s order.
pub fn words(
    road: Option<&RoadFigures>,
    blurred: (&PixelFigures, &PixelFigures),
    masked: (&PixelFigures, &PixelFigures),
    deletion: &DeletionFigures,
) -> Vec<(&'static str, &'static str)> {
    let mut out = Vec::new();
    if let Some(r) = road {
        out.push(("road", r.verdict().0));
    }
    out.push(("blurring", removal_word(blurred.0, blurred.1)));
    out.push(("masking", removal_word(masked.0, masked.1)));
    out.push(("deletion", deletion_word(deletion)));
    out
}

/// A test's word on data where `warned_share` of the frames are warned: "faithful"
/// becomes "partly faithful" above [`WARNED_CAP`], and every word "cannot judge" above
/// [`WARNED_OPEN`].
pub fn capped(word: &'static str, warned_share: f64) -> &'static str {
    if warned_share > WARNED_OPEN {
        CANNOT_JUDGE
    } else if word == "faithful" && warned_share > WARNED_CAP {
        "partly faithful"
    } else {
        word
    }
}

/// The order of the words, weakest first: a verdict from several tests is the weakest.
fn rank(word: &str) -> usize {
    ["cannot judge", "not faithful", "partly faithful", "faithful"].iter().position(|w| *w == word).unwrap_or(0)
}

/// Without scenes: the verdict of the tests shown valid, each word capped by the share
/// of warned frames, the weakest of them; and the line that names them. "cannot judge"
/// when none that decides ran.
pub fn without_scenes(
    words: &[(&'static str, &'static str)],
    warned_share: f64,
) -> (&'static str, Vec<Decider>, String) {
    let deciders: Vec<Decider> = words
        .iter()
        .filter_map(|&(test, word)| {
            let v = VALIDITY.iter().find(|v| v.test == test).filter(|v| v.decides())?;
            Some(Decider { test, word: capped(word, warned_share), validity: Some(*v) })
        })
        .collect();
    if deciders.is_empty() {
        let line = "No test shown valid without scenes ran (ROAD decides there: give --road-count above 0), and the cell masking does not decide on its own. Cannot judge.".to_string();
        return (CANNOT_JUDGE, deciders, line);
    }
    let word = deciders.iter().map(|d| d.word).min_by_key(|w| rank(w)).expect("a decider");
    let named: Vec<String> = deciders
        .iter()
        .map(|d| {
            let v = d.validity.expect("validity");
            format!(
                "{} ({}; its removal ranks the causes as removing them from the scene does with Spearman {:.2}, and its word matched the counterfactuals' on {} of {} models)",
                d.test, d.word, v.operator_agreement, v.verdicts_agreed, v.models
            )
        })
        .collect();
    let cap = if warned_share > WARNED_OPEN {
        format!(
            " {:.0} % of the frames are warned, over the {:.0} % above which these tests cannot judge: most of the explanations say little.",
            100.0 * warned_share,
            100.0 * WARNED_OPEN
        )
    } else if warned_share > WARNED_CAP {
        format!(
            " {:.0} % of the frames are warned, over the {:.0} % above which no test that sees only the model's own decisions can call them faithful.",
            100.0 * warned_share,
            100.0 * WARNED_CAP
        )
    } else {
        String::new()
    };
    let ending = match word {
        CANNOT_JUDGE => "Cannot judge.".to_string(),
        w => format!("The explanations are {w}."),
    };
    let line = format!(
        "Without the scenes, the verdict comes from the tests shown to agree with the counterfactuals where the truth is known: {}.{cap} {ending}",
        named.join("; ")
    );
    (word, deciders, line)
}

/// What tests/it/validity.rs measured (docs/explain.md has the table and the command):
/// each operator's agreement on the shipped model's 128 × 224 test scenes of seed 4711
/// (673 pairs), and each word against the counterfactuals' on the five models there.
pub const VALIDITY: [Validity; 4] = [
    Validity { test: "road", operator: "road", operator_agreement: 0.498, verdicts_agreed: 5, models: 5 },
    Validity { test: "blurring", operator: "blur", operator_agreement: 0.386, verdicts_agreed: 4, models: 5 },
    Validity { test: "masking", operator: "grey", operator_agreement: 0.820, verdicts_agreed: 5, models: 5 },
    Validity { test: "deletion", operator: "grey", operator_agreement: 0.820, verdicts_agreed: 5, models: 5 },
];

#[cfg(test)]
mod tests {
    use super::*;

    /// Without scenes the verdict is the weakest word of the tests shown valid (ROAD and
    /// deletion, each matched on every model), capped where over a tenth of the frames
    /// are warned; the masking and the blurring (4 of 5 models) never decide.
    #[test]
    fn without_scenes_only_the_tests_shown_valid_decide() {
        let all =
            [("road", "faithful"), ("blurring", "not faithful"), ("masking", "not faithful"), ("deletion", "faithful")];
        let (word, deciders, line) = without_scenes(&all, 0.05);
        assert_eq!(word, "faithful");
        assert_eq!(deciders.iter().map(|d| d.test).collect::<Vec<_>>(), ["road", "deletion"]);
        assert!(line.contains("road (faithful; its removal ranks the causes as removing them from the scene does with Spearman 0.50, and its word matched the counterfactuals' on 5 of 5 models)"), "{line}");
        let (word, deciders, line) = without_scenes(&all, 0.291);
        assert_eq!(word, "partly faithful");
        assert!(deciders.iter().all(|d| d.word == "partly faithful"));
        assert!(line.contains("29 % of the frames are warned, over the 10 %"), "{line}");
        let (word, _, line) = without_scenes(&all, 0.96);
        assert_eq!(word, CANNOT_JUDGE, "most frames warned: nothing to judge by");
        assert!(
            line.contains("96 % of the frames are warned, over the 50 % above which these tests cannot judge"),
            "{line}"
        );
        let (word, _, _) = without_scenes(&[("road", "partly faithful"), ("deletion", "not faithful")], 0.0);
        assert_eq!(word, "not faithful", "the weakest word");
        let (word, deciders, line) = without_scenes(&[("blurring", "faithful"), ("masking", "faithful")], 0.0);
        assert_eq!((word, deciders.len()), (CANNOT_JUDGE, 0));
        assert!(line.starts_with("No test shown valid without scenes ran"), "{line}");
        let (word, _, line) = without_scenes(&[("road", CANNOT_JUDGE), ("deletion", "faithful")], 0.0);
        assert_eq!(word, CANNOT_JUDGE, "a test that cannot judge leaves the verdict open");
        assert!(line.ends_with("models). Cannot judge."), "{line}");
        assert!(VALIDITY.iter().all(|v| v.operator_agreement.is_finite() && v.models == 5));
    }
}
