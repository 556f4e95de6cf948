//! `ria gradcheck --weights` as a reader sees it: the loss in words, a row per tensor,
//! the totals and the resolution, and what a planted-fault sweep found.

use super::check::{FaultSweep, LossSettings, ModelCheck, RESOLUTION_SIGMAS};
use std::fmt::Write;

impl LossSettings {
    /// "eq. 4 + attention penalty λ 0.1 + attention supervision λ 1; encoder batchnorms
    /// with batch statistics".
    pub fn described(&self) -> String {
        let t = &self.train;
        let mut s = "eq. 4".to_string();
        if t.include_padding {
            s += " with padding";
        }
        if t.attention_reg > 0.0 {
            let _ = write!(s, " + attention penalty λ {}", t.attention_reg);
        }
        if t.attention_supervision > 0.0 {
            let _ = write!(s, " + attention supervision λ {}", t.attention_supervision);
        }
        let statistics = if self.batch_statistics { "batch" } else { "running" };
        s + &format!("; encoder batchnorms with {statistics} statistics")
    }
}

impl ModelCheck {
    /// A row per tensor whose name contains `only` (every one without it): its
    /// coordinates by status, its largest gradient, the smallest relative error it
    /// resolves, its error and verdict; then the totals, the resolution, the tensors it
    /// cannot judge and the verdict.
    pub fn table(&self, only: Option<&str>) -> String {
        let mut s = format!(
            "{:<50} {:>9} {:>6} {:>5} {:>8} {:>10} {:>9} {:>9}  verdict\n",
            "tensor", "values", "judged", "kink", "rounding", "|grad| max", "resolves", "error"
        );
        let or_dash = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1e}"));
        for t in self.tensors.iter().filter(|t| only.is_none_or(|o| t.name.contains(o))) {
            let _ = writeln!(
                s,
                "{:<50} {:>9} {:>6} {:>5} {:>8} {:>10.2e} {:>9} {:>9}  {}",
                t.name,
                t.values,
                t.count("judged"),
                t.count("kink"),
                t.count("rounding"),
                t.largest_gradient,
                or_dash(t.resolves),
                or_dash(t.max_rel_error),
                t.verdict()
            );
        }
        s + &self.totals()
    }

    fn totals(&self) -> String {
        let count = |status: &str| self.tensors.iter().map(|t| t.count(status)).sum::<usize>();
        let verdicts = |v: &str| self.tensors.iter().filter(|t| t.verdict() == v).count();
        let mut s = format!(
            "\nloss {:.6}; {} tensors: {} pass, {} fail, {} cannot judge; coordinates: {} judged, {} at a kink not held, {} within rounding; {} forward passes in {:.1} s\n",
            self.loss,
            self.tensors.len(),
            verdicts("pass"),
            verdicts("FAIL"),
            verdicts("cannot judge"),
            count("judged"),
            count("kink"),
            count("rounding"),
            self.forward_passes,
            self.seconds
        );
        let _ = writeln!(
            s,
            "rounding σ {:.1e} (measured: L's rounding noise divided by h); resolution ρ = {RESOLUTION_SIGMAS}σ = {:.1e}: values within ρ are not compared; {} activations and max-pool windows held on their pieces",
            self.rounding, self.resolution, self.held_kinks
        );
        let unjudged = self.unjudged();
        if !unjudged.is_empty() {
            let _ = writeln!(s, "cannot judge (every coordinate's gradient within ρ): {}", unjudged.join(", "));
        }
        let worst = if self.worst.is_empty() { "-" } else { &self.worst };
        let verdict = if self.passed() { "passed" } else { "FAILED" };
        let _ = writeln!(s, "largest error {:.2e} in {worst}: {verdict}", self.max_rel_error);
        s
    }
}

impl FaultSweep {
    /// "planted faults of 1 %: caught in 114 of 114 judged tensors; …".
    pub fn line(&self) -> String {
        let mut s = format!(
            "planted faults of {} %: caught in {} of {} judged tensors",
            100.0 * self.share,
            self.caught,
            self.caught + self.missed.len()
        );
        if !self.missed.is_empty() {
            let _ = write!(s, "; missed in {}", self.missed.join(", "));
        }
        if !self.unjudged.is_empty() {
            let _ = write!(s, "; {} tensors it cannot judge say so with or without one", self.unjudged.len());
        }
        s
    }
}
