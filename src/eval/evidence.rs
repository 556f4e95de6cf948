//! How much evidence a verdict needs. Below these counts every verdict and comparison
//! says "cannot judge", with the count and the minimum, instead of reading a figure
//! against a bar it cannot be told from. Each minimum is where a 95 % interval becomes
//! narrow enough that it cannot reach from one of a figure's bars past the other, so the
//! verdict's word is not decided by chance alone (docs/explain.md, "Too little evidence"):
//!
//! - [`MIN_ITEMS`], items behind a rate (generated reasons, cause removals, invariance
//!   edits, masked reasons) or frames behind a mean: a rate's interval is at its widest at
//!   p = ½, ±1.96 · √(¼ / n); the flip rate's bars are 0.5 and 0.95, and from n = 19
//!   the interval (±0.2248) is within half the gap between them (0.225); at 18 it is
//!   ±0.231;
//! - [`MIN_PAIRS`], (reason, cause) pairs behind a Spearman correlation: its bars are 0.3
//!   and 0.6; at the midpoint ρ = 0.45 Fisher's z with Bonett and Wright's variance for
//!   Spearman's ρ, (1 + ρ²/2) / (n − 3) (Psychometrika 2000), gives a half-width of
//!   (1 − ρ²) · 1.96 · √((1 + ρ²/2) / (n − 3)) in ρ, within half the gap (0.15) from
//!   n = 123;
//! - [`MIN_FRAMES`], frames behind a comparison of two evaluations (`ria compare`) or a
//!   Table 2 figure's interval: each frame's figure lies in [0, 1], so their mean's
//!   interval is at most as wide as a rate's, and the same 19 apply.

/// Items behind a rate or a mean that a verdict may read.
pub const MIN_ITEMS: usize = 19;
/// (Reason, cause) pairs behind a Spearman correlation that a verdict may read.
pub const MIN_PAIRS: usize = 123;
/// Frames behind a comparison or an interval that may be told apart from another.
pub const MIN_FRAMES: usize = MIN_ITEMS;

/// The word a verdict says when its evidence is below the minimum.
pub const CANNOT_JUDGE: &str = "cannot judge";

/// Whether `count` items are enough for a verdict needing `min`; if not, why, as a
/// clause: "3 generated reasons, and a verdict needs at least 19".
pub fn shortfall(count: usize, min: usize, what: &str) -> Option<String> {
    (count < min).then(|| format!("{count} {what}, and a verdict needs at least {min}"))
}

/// The half-width of a rate's 95 % interval at its widest (p = ½) over `n` items.
pub fn widest_rate_half_width(n: usize) -> f64 {
    1.96 * (0.25 / n as f64).sqrt()
}

/// The half-width, in ρ, of a Spearman correlation's 95 % interval at `rho` over `n`
/// pairs (Fisher's z with Bonett and Wright's variance).
pub fn spearman_half_width(rho: f64, n: usize) -> f64 {
    (1.0 - rho * rho) * 1.96 * ((1.0 + rho * rho / 2.0) / (n as f64 - 3.0)).sqrt()
}

/// A figure for a sentence: "0.734", or "not measured" where it is over nothing (NaN).
pub fn figure(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "not measured".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The minimums are the smallest counts whose intervals fit within half the gap
    /// between the bars they serve (the module's derivation).
    #[test]
    fn each_minimum_is_the_first_count_whose_interval_fits_between_the_bars() {
        let flip_half_gap = (0.95 - 0.5) / 2.0;
        assert!(widest_rate_half_width(MIN_ITEMS) <= flip_half_gap);
        assert!(widest_rate_half_width(MIN_ITEMS - 1) > flip_half_gap);
        let spearman_half_gap = (0.6 - 0.3) / 2.0;
        assert!(spearman_half_width(0.45, MIN_PAIRS) <= spearman_half_gap);
        assert!(spearman_half_width(0.45, MIN_PAIRS - 1) > spearman_half_gap);
    }

    #[test]
    fn a_shortfall_names_the_count_and_the_minimum() {
        assert_eq!(shortfall(19, MIN_ITEMS, "generated reasons"), None);
        assert_eq!(
            shortfall(3, MIN_ITEMS, "generated reasons").unwrap(),
            "3 generated reasons, and a verdict needs at least 19"
        );
        assert_eq!(figure(f64::NAN), "not measured");
        assert_eq!(figure(0.5), "0.500");
    }
}
