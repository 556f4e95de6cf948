//! An audit figure: a rate or mean, its bootstrap interval and how many items it is
//! over; written to JSON as three sibling keys and to text and HTML in one format.

use crate::eval::stats::{weighted_ratio, Bootstrap};
use serde::ser::SerializeMap;

/// A rate or mean with its bootstrap interval and how many items it is over. In JSON a
/// figure `name` is three sibling keys: `name`, `name_ci95` ([low, high] or null) and
/// `name_count`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub ci95: Option<[f64; 2]>,
    pub count: usize,
}

impl Estimate {
    /// Σ num / Σ den over frames, with its interval.
    pub(crate) fn ratio(b: &Bootstrap, num: &[f64], den: &[f64]) -> Estimate {
        let ones = vec![1; num.len()];
        let value = weighted_ratio(&ones, num, den);
        Estimate { value, ci95: b.ratio_ci95(num, den), count: den.iter().sum::<f64>() as usize }
    }
}

impl Estimate {
    /// "0.988 [0.972, 0.995]", "0.500" without an interval, "–" without a value: the one
    /// format of an estimate, `dress` dressing the bracket.
    fn formatted(&self, dress: impl Fn(String) -> String) -> String {
        if !self.value.is_finite() {
            return "–".into();
        }
        match self.ci95 {
            Some(ci) => format!("{:.3} {}", self.value, dress(interval(Some(ci)))),
            None => format!("{:.3}", self.value),
        }
    }
    /// For the text tables.
    pub fn text(&self) -> String {
        self.formatted(|i| i)
    }
    /// For report.html: the interval in small type.
    pub fn html(&self) -> String {
        self.formatted(|i| format!("<small>{i}</small>"))
    }
}

/// An interval as text, "[0.120, 0.180]", or "–" when none was computed: the one format
/// of every interval in the audit's text and HTML.
pub fn interval(ci: Option<[f64; 2]>) -> String {
    ci.map_or("–".into(), |[lo, hi]| format!("[{lo:.3}, {hi:.3}]"))
}

/// Writes an estimate as its three sibling keys.
pub(crate) fn put_estimate<M: SerializeMap>(
    map: &mut M,
    name: &str,
    e: &Estimate,
) -> std::result::Result<(), M::Error> {
    map.serialize_entry(name, &e.value)?;
    map.serialize_entry(&format!("{name}_ci95"), &e.ci95)?;
    map.serialize_entry(&format!("{name}_count"), &e.count)
}
