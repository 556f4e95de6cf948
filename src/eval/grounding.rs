//! Attention grounding on data with reason masks: does a reason's attention fall on the
//! part of the image that makes the reason true?
//!
//! A reason's words each have an attention map over the h × w cells; the reason's
//! *pooled* map is the mean of its words' maps. Each cell covers a block of the mask
//! image, and its share of the mask is the fraction of its pixels inside it
//! (data/masks.rs). For one map:
//! - mass (Liu et al. 2017's attention correctness): Σ_cells attention(cell) · share(cell),
//!   the share of the attention inside the mask;
//! - pointing (Zhang et al. 2016's pointing game): the cell with the most attention
//!   overlaps the mask (at this grid's resolution a cell is the smallest place attention
//!   can point to; of equal cells, the first in row-major order).
//!
//! Both are reported for the pooled maps (one judgement per reason) and for every word
//! on its own, per reason class and over all reasons (each reason instance counts once).

use super::stats::Bootstrap;
use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;

/// (mass inside the mask, whether the peak cell overlaps it) for one attention map and
/// the mask's cell shares.
pub fn ground(attention: &[f32], shares: &[f64]) -> (f64, bool) {
    assert_eq!(attention.len(), shares.len(), "ground: the map and the mask's grid differ");
    let total: f64 = attention.iter().map(|&a| a as f64).sum::<f64>().max(f64::MIN_POSITIVE);
    let mass = attention.iter().zip(shares).map(|(&a, s)| a as f64 * s).sum::<f64>() / total;
    let peak = attention.iter().enumerate().fold(0, |best, (i, &a)| if a > attention[best] { i } else { best });
    (mass, shares[peak] > 0.0)
}

/// The mean of several words' maps.
pub fn mean_map(maps: &[&[f32]]) -> Vec<f32> {
    let n = maps.len().max(1) as f32;
    let mut out = vec![0.0; maps.first().map_or(0, |m| m.len())];
    for m in maps {
        for (o, &v) in out.iter_mut().zip(*m) {
            *o += v / n;
        }
    }
    out
}

/// What mass the grid allows for one mask: (the largest cell share, the mass of
/// attention equal to the pooled mask β = share / Σ share). Attention can put at most
/// the first inside the mask (all of it on the best cell); supervision that matched its
/// target would reach the second.
pub fn mass_limits(shares: &[f64]) -> (f64, f64) {
    let total: f64 = shares.iter().sum();
    let best = shares.iter().copied().fold(0.0, f64::max);
    let target = if total > 0.0 { shares.iter().map(|s| s * s).sum::<f64>() / total } else { 0.0 };
    (best, target)
}

#[derive(Clone, Copy, Debug, Default)]
struct Tally {
    count: usize,
    mass: f64,
    hits: usize,
    best_mass: f64,
    target_mass: f64,
}

impl Tally {
    fn add(&mut self, (mass, hit): (f64, bool), (best, target): (f64, f64)) {
        self.count += 1;
        self.mass += mass;
        self.hits += hit as usize;
        self.best_mass += best;
        self.target_mass += target;
    }
    fn merge(&mut self, other: &Tally) {
        self.count += other.count;
        self.mass += other.mass;
        self.hits += other.hits;
        self.best_mass += other.best_mass;
        self.target_mass += other.target_mass;
    }
    fn mean_mass(&self) -> f64 {
        self.mass / self.count.max(1) as f64
    }
    fn pointing(&self) -> f64 {
        self.hits as f64 / self.count.max(1) as f64
    }
}

/// One pooled judgement, kept for the intervals: the frame it belongs to, its reason
/// class, whether its peak hit the mask and its mass inside.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Instance {
    pub frame: usize,
    pub reason: usize,
    pub hit: bool,
    pub mass: f64,
}

/// Grounding judgements collected reason by reason, per reason class.
#[derive(Clone, Debug)]
pub struct GroundingTally {
    pooled: Vec<Tally>,
    words: Vec<Tally>,
    instances: Vec<Instance>,
}

impl GroundingTally {
    pub fn new(reasons: usize) -> Self {
        GroundingTally {
            pooled: vec![Tally::default(); reasons],
            words: vec![Tally::default(); reasons],
            instances: Vec::new(),
        }
    }

    /// One reason instance of class `reason` in frame `frame`: its words' maps and its
    /// mask's cell shares.
    pub fn add(&mut self, frame: usize, reason: usize, word_maps: &[&[f32]], shares: &[f64]) {
        let limits = mass_limits(shares);
        let (mass, hit) = ground(&mean_map(word_maps), shares);
        self.instances.push(Instance { frame, reason, hit, mass });
        self.pooled[reason].add((mass, hit), limits);
        for map in word_maps {
            self.words[reason].add(ground(map, shares), limits);
        }
    }

    pub fn count(&self) -> usize {
        self.pooled.iter().map(|t| t.count).sum()
    }

    /// The figures, per reason class (`names`, in class order) and over all.
    pub fn summary(&self, names: &[String]) -> Grounding {
        let figures = |pooled: &Tally, words: &Tally| GroundingFigures {
            count: pooled.count,
            pointing: pooled.pointing(),
            mass: pooled.mean_mass(),
            word_count: words.count,
            word_pointing: words.pointing(),
            word_mass: words.mean_mass(),
            best_possible_mass: pooled.best_mass / pooled.count.max(1) as f64,
            mask_as_attention_mass: pooled.target_mass / pooled.count.max(1) as f64,
            pointing_ci95: None,
            mass_ci95: None,
        };
        let (mut pooled, mut words) = (Tally::default(), Tally::default());
        for (p, w) in self.pooled.iter().zip(&self.words) {
            pooled.merge(p);
            words.merge(w);
        }
        Grounding {
            overall: figures(&pooled, &words),
            per_reason: names
                .iter()
                .cloned()
                .zip(self.pooled.iter().zip(&self.words).map(|(p, w)| figures(p, w)))
                .collect(),
            instances: self.instances.clone(),
        }
    }
}

/// Pointing and mass of the pooled maps (`count` reasons) and of every word on its own.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GroundingFigures {
    pub count: usize,
    pub pointing: f64,
    pub mass: f64,
    pub word_count: usize,
    pub word_pointing: f64,
    pub word_mass: f64,
    /// The grid's limits on mass for these masks (`mass_limits`): all attention on the
    /// best cell, and attention equal to the pooled mask.
    pub best_possible_mass: f64,
    pub mask_as_attention_mass: f64,
    /// Bootstrap 95 % intervals of pointing and mass over the frames that hold reasons
    /// (`Grounding::attach_intervals`); absent until computed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pointing_ci95: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_ci95: Option<[f64; 2]>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Grounding {
    #[serde(flatten)]
    pub overall: GroundingFigures,
    /// By reason phrase, in the reasons' canonical order.
    #[serde(serialize_with = "ordered_map")]
    pub per_reason: Vec<(String, GroundingFigures)>,
    /// Every pooled judgement, for the intervals.
    #[serde(skip)]
    pub instances: Vec<Instance>,
}

/// A list of (key, value) pairs as a JSON object, in the list's order.
pub fn ordered_map<S: Serializer, V: Serialize>(pairs: &[(String, V)], s: S) -> Result<S::Ok, S::Error> {
    let mut map = s.serialize_map(Some(pairs.len()))?;
    for (k, v) in pairs {
        map.serialize_entry(k, v)?;
    }
    map.end()
}

impl Grounding {
    /// Sets pointing's and mass's intervals, overall and per reason class: the frames that
    /// hold judged reasons are resampled, each bringing all of its reasons (a rate over
    /// reasons, which frames hold different numbers of).
    pub fn attach_intervals(&mut self, b: &Bootstrap) {
        let ci = |class: Option<usize>| {
            let mut frames: Vec<usize> = self.instances.iter().map(|i| i.frame).collect();
            frames.sort_unstable();
            frames.dedup();
            let (mut count, mut hits, mut mass) =
                (vec![0.0; frames.len()], vec![0.0; frames.len()], vec![0.0; frames.len()]);
            for i in self.instances.iter().filter(|i| class.is_none_or(|c| c == i.reason)) {
                let f = frames.binary_search(&i.frame).expect("a judged frame");
                count[f] += 1.0;
                hits[f] += i.hit as u8 as f64;
                mass[f] += i.mass;
            }
            (b.ratio_ci95(&hits, &count), b.ratio_ci95(&mass, &count))
        };
        (self.overall.pointing_ci95, self.overall.mass_ci95) = ci(None);
        for (r, (_, figures)) in self.per_reason.iter_mut().enumerate() {
            if figures.count > 0 {
                (figures.pointing_ci95, figures.mass_ci95) = ci(Some(r));
            }
        }
    }

    /// The figures as text, one line overall and one per reason class.
    pub fn table(&self, title: &str) -> String {
        let g = &self.overall;
        let mut s = String::new();
        if let (Some(p), Some(m)) = (g.pointing_ci95, g.mass_ci95) {
            s += &format!(
                "{title}, 95 % intervals over frames: pointing [{:.3}, {:.3}], mass [{:.3}, {:.3}]\n",
                p[0], p[1], m[0], m[1]
            );
        }
        if g.count == 0 {
            // Nothing to measure: "–", as the report shows, not a figure of 0.
            s += &format!("{title}: – (no reason was generated correctly, so there is no attention to ground)\n");
            return s;
        }
        s += &format!(
            "{title} over {} reasons: pointing {:.3}, mass in mask {:.3} (each word alone: pointing {:.3}, mass {:.3}; \
             the grid allows mass {:.3} at best, {:.3} for attention equal to the mask)\n",
            g.count, g.pointing, g.mass, g.word_pointing, g.word_mass, g.best_possible_mass, g.mask_as_attention_mass
        );
        for (name, r) in &self.per_reason {
            if r.count == 0 {
                s += &format!("  {name:<28} {:>5} –\n", 0);
                continue;
            }
            s += &format!(
                "  {:<28} {:>5} pointing {:.3} mass {:.3}  words: pointing {:.3} mass {:.3}  (mass at best {:.3}, as the mask {:.3})\n",
                name, r.count, r.pointing, r.mass, r.word_pointing, r.word_mass, r.best_possible_mass, r.mask_as_attention_mass
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nothing to measure is shown as "–", not as a figure of 0.
    #[test]
    fn a_grounding_over_no_reasons_prints_a_dash() {
        let one = GroundingFigures { count: 3, pointing: 1.0, mass: 0.5, ..GroundingFigures::default() };
        let g = |overall, second| Grounding {
            overall,
            per_reason: vec![("a".into(), overall), ("b".into(), second)],
            instances: Vec::new(),
        };
        let none = g(GroundingFigures::default(), GroundingFigures::default()).table("t");
        assert_eq!(none, "t: – (no reason was generated correctly, so there is no attention to ground)\n");
        let some = g(one, GroundingFigures::default()).table("t");
        assert!(some.contains("t over 3 reasons: pointing 1.000, mass in mask 0.500"), "{some}");
        assert!(some.contains("  b                                0 –\n"), "{some}");
    }

    #[test]
    fn attention_on_the_mask_is_grounded() {
        // A 2×3 grid whose cells 0 and 3 lie inside the mask.
        let shares = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0];
        let on = [0.5, 0.1, 0.0, 0.3, 0.1, 0.0];
        let (mass, hit) = ground(&on, &shares);
        assert!((mass - 0.8).abs() < 1e-6 && hit);
        let off = [0.0, 0.6, 0.0, 0.1, 0.3, 0.0];
        let (mass, hit) = ground(&off, &shares);
        assert!((mass - 0.1).abs() < 1e-6 && !hit);
        // Mass is a share of the map's total: a map summing to 2 with 1.2 on the mask, 0.6.
        let (mass, _) = ground(&[1.0, 0.5, 0.0, 0.2, 0.3, 0.0], &shares);
        assert!((mass - 0.6).abs() < 1e-6, "{mass}");
        // Cells partly inside count by their share: 0.5 · 0.5 + 0.5 · 0.25.
        let (mass, hit) = ground(&[0.5, 0.5], &[0.5, 0.25]);
        assert!((mass - 0.375).abs() < 1e-12 && hit);
        // Two equal peaks: the first (row-major) decides.
        assert!(ground(&[0.4, 0.0, 0.4], &[1.0, 0.0, 0.0]).1);
        assert!(!ground(&[0.4, 0.0, 0.4], &[0.0, 0.0, 1.0]).1);
        // A map of zeros puts no mass anywhere (0, not NaN).
        assert_eq!(ground(&[0.0; 3], &[1.0, 1.0, 0.0]).0, 0.0);
    }

    #[test]
    fn pooled_and_word_figures_are_counted_apart() {
        let shares = [1.0, 0.0];
        let mut tally = GroundingTally::new(2);
        // Reason 0, two words: one on the mask, one off; pooled they point at the mask.
        tally.add(0, 0, &[&[0.9, 0.1], &[0.4, 0.6]], &shares);
        let g = tally.summary(&["a".into(), "b".into()]);
        assert_eq!((g.overall.count, g.overall.word_count), (1, 2));
        assert_eq!(g.overall.pointing, 1.0);
        assert_eq!(g.overall.word_pointing, 0.5);
        assert!((g.overall.mass - 0.65).abs() < 1e-6 && (g.overall.word_mass - 0.65).abs() < 1e-6);
        assert_eq!((g.overall.best_possible_mass, g.overall.mask_as_attention_mass), (1.0, 1.0));
        assert_eq!(mass_limits(&[0.5, 0.25, 0.0, 0.25]), (0.5, (0.25 + 0.0625 + 0.0625) / 1.0));
        assert_eq!(g.per_reason[1].1.count, 0);
        // Three words averaged: each cell's mean over the maps.
        assert_eq!(mean_map(&[&[0.3, 0.0], &[0.0, 0.6], &[0.6, 0.3]]), vec![0.3, 0.3]);
        assert!(mean_map(&[]).is_empty());
        // A second reason class and a second instance: the overall figures pool every
        // instance (3 pooled, 4 words), each class keeps its own.
        tally.add(1, 1, &[&[0.2, 0.8]], &[0.0, 0.5]);
        tally.add(2, 0, &[&[0.0, 1.0]], &shares);
        let g2 = tally.summary(&["a".into(), "b".into()]);
        assert_eq!((g2.overall.count, g2.overall.word_count, tally.count()), (3, 4, 3));
        assert!((g2.overall.pointing - 2.0 / 3.0).abs() < 1e-12);
        assert!((g2.overall.mass - (0.65 + 0.4 + 0.0) / 3.0).abs() < 1e-6);
        assert!((g2.overall.word_pointing - 2.0 / 4.0).abs() < 1e-12);
        assert!((g2.overall.word_mass - (0.9 + 0.4 + 0.4 + 0.0) / 4.0).abs() < 1e-6);
        // The limits: 1 for the one-cell mask, and for [0, 0.5], best 0.5, as the mask 0.5.
        assert!((g2.overall.best_possible_mass - 2.5 / 3.0).abs() < 1e-12);
        assert!((g2.overall.mask_as_attention_mass - 2.5 / 3.0).abs() < 1e-12);
        let b = g2.per_reason[1].1;
        assert_eq!((b.count, b.pointing, b.best_possible_mass, b.mask_as_attention_mass), (1, 1.0, 0.5, 0.5));
        assert!((b.mass - 0.4).abs() < 1e-6);
        assert_eq!(g2.per_reason[0].1.count, 2);
        assert_eq!(mass_limits(&[0.0, 0.0]), (0.0, 0.0), "an empty mask allows nothing");
        let json = serde_json::to_value(&g).unwrap();
        assert_eq!(json["per_reason"]["a"]["pointing"], 1.0);
        assert_eq!(json["pointing"], 1.0, "the overall figures sit at the top level");
    }

    #[test]
    fn intervals_resample_frames_with_all_their_reasons() {
        let shares = [1.0, 0.0];
        let mut tally = GroundingTally::new(2);
        // 40 frames: reason 0 always on the mask; reason 1 on it in every other frame.
        for frame in 0..40 {
            tally.add(frame, 0, &[&[0.8, 0.2]], &shares);
            let map: &[f32] = if frame % 2 == 0 { &[0.7, 0.3] } else { &[0.1, 0.9] };
            tally.add(frame, 1, &[map], &shares);
        }
        let mut g = tally.summary(&["a".into(), "b".into()]);
        assert_eq!(g.overall.pointing_ci95, None, "no interval until asked for");
        g.attach_intervals(&Bootstrap::default());
        assert_eq!(g.per_reason[0].1.pointing_ci95, Some([1.0, 1.0]), "a reason that always hits");
        let [lo, hi] = g.overall.pointing_ci95.unwrap();
        assert!(lo < 0.75 && 0.75 < hi && hi - lo < 0.3, "{lo}–{hi} around 0.75");
        let [lo, hi] = g.per_reason[1].1.mass_ci95.unwrap();
        assert!(lo < 0.4 && 0.4 < hi, "{lo}–{hi} around 0.4");
        assert!(serde_json::to_value(&g).unwrap()["pointing_ci95"].is_array());
    }
}
