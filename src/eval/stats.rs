//! The statistics every figure's uncertainty and every correlation rests on: percentile
//! bootstrap intervals over frames, rank correlation, and SSIM.
//!
//! Bootstrap (Efron and Tibshirani, *An Introduction to the Bootstrap*, 1993, the
//! percentile interval): a figure computed over n frames is recomputed over `resamples`
//! resamples of n frames drawn with replacement; its 95 % interval is the 2.5th and
//! 97.5th percentile of those values (linear interpolation between order statistics,
//! numpy's default). Resample k draws its frames from its own generator, seeded by the
//! seed and k, so intervals are the same for any thread count.

use crate::rng::Rng;
use rayon::prelude::*;

/// How intervals are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bootstrap {
    pub resamples: usize,
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap { resamples: 1000, seed: 2022 }
    }
}

impl Bootstrap {
    /// The frames' multiplicities in resample k: n draws with replacement.
    pub fn weights(&self, n: usize, k: usize) -> Vec<u32> {
        let mut rng =
            Rng::new(ria_kernels::dropout::splitmix64(self.seed ^ (k as u64 + 1).wrapping_mul(0xA076_1D64_78BD_642F)));
        let mut w = vec![0u32; n];
        for _ in 0..n {
            w[rng.range(0, n - 1)] += 1;
        }
        w
    }

    /// The 95 % percentile interval of `statistic` over resamples of n frames; the
    /// statistic receives each frame's multiplicity. Resamples where it is not finite
    /// (nothing to measure in them) are left out; `None` if every one is, or n is 0.
    pub fn ci95(&self, n: usize, statistic: impl Fn(&[u32]) -> f64 + Sync) -> Option<[f64; 2]> {
        if n == 0 || self.resamples == 0 {
            return None;
        }
        let mut values: Vec<f64> = (0..self.resamples)
            .into_par_iter()
            .map(|k| statistic(&self.weights(n, k)))
            .collect::<Vec<f64>>()
            .into_iter()
            .filter(|v| v.is_finite())
            .collect();
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        Some([percentile(&values, 0.025), percentile(&values, 0.975)])
    }

    /// The interval of a ratio of per-frame sums, Σ wᵢ numᵢ / Σ wᵢ denᵢ (a rate over
    /// items that frames hold different numbers of).
    pub fn ratio_ci95(&self, num: &[f64], den: &[f64]) -> Option<[f64; 2]> {
        assert_eq!(num.len(), den.len(), "ratio_ci95: one numerator and one denominator per frame");
        self.ci95(num.len(), |w| weighted_ratio(w, num, den))
    }
}

/// Σ wᵢ numᵢ / Σ wᵢ denᵢ (NaN when the denominator is 0).
pub fn weighted_ratio(w: &[u32], num: &[f64], den: &[f64]) -> f64 {
    let (mut n, mut d) = (0.0, 0.0);
    for ((&w, &a), &b) in w.iter().zip(num).zip(den) {
        n += w as f64 * a;
        d += w as f64 * b;
    }
    if d > 0.0 {
        n / d
    } else {
        f64::NAN
    }
}

/// The value at quantile q of sorted values, interpolating linearly between order
/// statistics (position q·(m − 1)).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Ranks 1…n, ties given the mean of the ranks they span.
pub fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut r = vec![0.0; values.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && values[order[j + 1]] == values[order[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            r[k] = mean;
        }
        i = j + 1;
    }
    r
}

/// Pearson's correlation (NaN when either side is constant). Constancy is tested on the
/// values themselves: the mean of equal values need not equal them in floating point
/// (three 0.1s average to 0.1 + 2⁻⁵⁶), which would leave Σ dx² a rounding residue and
/// give r = 0.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "pearson: as many x as y");
    let constant = |v: &[f64]| v.iter().all(|&a| a == v[0]);
    if x.is_empty() || constant(x) || constant(y) {
        return f64::NAN;
    }
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / (sxx * syy).sqrt()
}

/// Spearman's rank correlation: Pearson's on the ranks, ties averaged (NaN when either
/// side is constant).
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    pearson(&ranks(x), &ranks(y))
}

/// SSIM of two maps on an h × w grid (Wang et al., *Image quality assessment: from error
/// visibility to structural similarity*, IEEE TIP 2004), each first scaled to [0, 1] by
/// its own maximum: the mean over every 3 × 3 window (uniform weights, sample
/// variances, as scikit-image's `structural_similarity(win_size=3, data_range=1)`) of
/// (2μₓμᵧ + C₁)(2σₓᵧ + C₂) / ((μₓ² + μᵧ² + C₁)(σₓ² + σᵧ² + C₂)), C₁ = 0.01², C₂ = 0.03².
/// Grids smaller than 3 in a direction use one window over that direction's whole size.
pub fn ssim(a: &[f32], b: &[f32], (h, w): (usize, usize)) -> f64 {
    assert_eq!(a.len(), h * w, "ssim: the first map is not {h}×{w}");
    assert_eq!(b.len(), h * w, "ssim: the second map is not {h}×{w}");
    let scaled = |m: &[f32]| -> Vec<f64> {
        let max = m.iter().map(|v| v.abs() as f64).fold(0.0, f64::max);
        m.iter().map(|&v| if max > 0.0 { v.abs() as f64 / max } else { 0.0 }).collect()
    };
    let (x, y) = (scaled(a), scaled(b));
    let (wh, ww) = (h.min(3), w.min(3));
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let mut total = 0.0;
    let mut windows = 0;
    for i0 in 0..=h - wh {
        for j0 in 0..=w - ww {
            let cells: Vec<usize> = (i0..i0 + wh).flat_map(|i| (j0..j0 + ww).map(move |j| i * w + j)).collect();
            let n = cells.len() as f64;
            let mx = cells.iter().map(|&c| x[c]).sum::<f64>() / n;
            let my = cells.iter().map(|&c| y[c]).sum::<f64>() / n;
            let dof = (n - 1.0).max(1.0);
            let vx = cells.iter().map(|&c| (x[c] - mx).powi(2)).sum::<f64>() / dof;
            let vy = cells.iter().map(|&c| (y[c] - my).powi(2)).sum::<f64>() / dof;
            let cxy = cells.iter().map(|&c| (x[c] - mx) * (y[c] - my)).sum::<f64>() / dof;
            total += (2.0 * mx * my + c1) * (2.0 * cxy + c2) / ((mx * mx + my * my + c1) * (vx + vy + c2));
            windows += 1;
        }
    }
    total / windows as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_average_ties_and_spearman_is_pearson_on_ranks() {
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
        // Monotone but not linear: Spearman 1, Pearson below 1.
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [1.0, 4.0, 9.0, 16.0, 100.0];
        assert!((spearman(&x, &y) - 1.0).abs() < 1e-12);
        assert!(pearson(&x, &y) < 0.95);
        // Reversed: −1. Constant: no correlation to speak of.
        assert!((spearman(&x, &[5.0, 4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(spearman(&x, &[2.0; 5]).is_nan());
        // Worked by hand: x ranks 1 2 3 4, y ranks 2 1 4 3: d² = 1+1+1+1 = 4,
        // ρ = 1 − 6·4 / (4·15) = 0.6.
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[20.0, 10.0, 40.0, 30.0]) - 0.6).abs() < 1e-12);
    }

    #[test]
    fn an_interval_holds_its_estimate_and_shrinks_as_the_data_grows() {
        let b = Bootstrap::default();
        let rate = |n: usize| -> (f64, [f64; 2]) {
            // Every third frame is a success: the rate is 1/3 at any n divisible by 3.
            let num: Vec<f64> = (0..n).map(|i| (i % 3 == 0) as u8 as f64).collect();
            let den = vec![1.0; n];
            (weighted_ratio(&vec![1; n], &num, &den), b.ratio_ci95(&num, &den).unwrap())
        };
        let (small, small_ci) = rate(30);
        let (large, large_ci) = rate(3000);
        for (v, ci) in [(small, small_ci), (large, large_ci)] {
            assert!(ci[0] <= v && v <= ci[1], "{v} in {ci:?}");
        }
        assert!(large_ci[1] - large_ci[0] < (small_ci[1] - small_ci[0]) / 5.0, "{small_ci:?} vs {large_ci:?}");
        // Binomial: the 95 % half-width at n = 3000 is about 1.96·√(p(1−p)/n) = 0.017.
        assert!(((large_ci[1] - large_ci[0]) / 2.0 - 0.0169).abs() < 0.003, "{large_ci:?}");
    }

    #[test]
    fn intervals_are_the_same_on_any_thread_count() {
        let num: Vec<f64> = (0..200).map(|i| ((i * 7919) % 13) as f64).collect();
        let den: Vec<f64> = (0..200).map(|i| 1.0 + (i % 5) as f64).collect();
        let b = Bootstrap { resamples: 500, seed: 9 };
        let on = |threads| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| b.ratio_ci95(&num, &den))
        };
        let one = on(1).unwrap();
        assert_eq!(one.map(f64::to_bits), on(3).unwrap().map(f64::to_bits));
        assert_ne!(one, Bootstrap { seed: 10, ..b }.ratio_ci95(&num, &den).unwrap(), "the seed matters");
    }

    #[test]
    fn ssim_is_one_for_equal_maps_and_lower_for_others() {
        let a: Vec<f32> = (0..28).map(|i| ((i * 37) % 11) as f32).collect();
        assert!((ssim(&a, &a, (4, 7)) - 1.0).abs() < 1e-12);
        // Scaling a map changes nothing: both are scaled to [0, 1] first.
        let doubled: Vec<f32> = a.iter().map(|v| 2.0 * v).collect();
        assert!((ssim(&a, &doubled, (4, 7)) - 1.0).abs() < 1e-12);
        let reversed: Vec<f32> = a.iter().rev().copied().collect();
        assert!(ssim(&a, &reversed, (4, 7)) < 0.5);
    }

    #[test]
    fn ssim_of_small_maps_is_the_figure_worked_by_hand() {
        let (c1, c2) = (1e-4, 9e-4);
        let close = |got: f64, want: f64| assert!((got - want).abs() <= 1e-12 * want.abs().max(1.0), "{got} ≠ {want}");
        // 3×3, one window of 9 cells: a peak at the centre against one in a corner (its sign
        // dropped: maps are compared by magnitude). Both means are 1/9, so the luminance term
        // is 1; each variance is (8·(1/9)² + (8/9)²)/8 = 1/9, the covariance
        // (2·(8/9)(−1/9) + 7·(1/9)²)/8 = −1/72: SSIM = (2·(−1/72) + c2) / (2/9 + c2).
        let centre = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        let corner = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -3.0];
        close(ssim(&centre, &corner, (3, 3)), (c2 - 1.0 / 36.0) / (c2 + 2.0 / 9.0));
        // 3×4: two windows, columns 0–2 and 1–3. A lights column 0, B columns 0 and 3.
        // The first window sees the same map in both (SSIM 1); the second sees nothing of A
        // and B's column 3: means 0 and 1/3, variances 0 and (3·(2/3)² + 6·(1/3)²)/8 = 1/4,
        // no covariance: c1·c2 / ((1/9 + c1)(1/4 + c2)). The figure is the windows' mean.
        let a = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        let b = [1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0];
        close(ssim(&a, &b, (3, 4)), (1.0 + c1 * c2 / ((1.0 / 9.0 + c1) * (0.25 + c2))) / 2.0);
        // 2×2: the window is the whole map, 4 cells (n − 1 = 3). Means 1/4, variances
        // ((3/4)² + 3·(1/4)²)/3 = 1/4, covariance (2·(3/4)(−1/4) + 2·(1/4)²)/3 = −1/12.
        close(ssim(&[1.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 1.0], (2, 2)), (c2 - 1.0 / 6.0) / (c2 + 0.5));
        // A map of zeros against itself: no structure either side, SSIM 1.
        close(ssim(&[0.0; 9], &[0.0; 9], (3, 3)), 1.0);
    }

    #[test]
    fn ratios_percentiles_and_pearson_are_the_figures_worked_by_hand() {
        // Σ wᵢ numᵢ / Σ wᵢ denᵢ = (2·1 + 0·5 + 1·3) / (2·2 + 0·1 + 1·4) = 5/8.
        assert_eq!(weighted_ratio(&[2, 0, 1], &[1.0, 5.0, 3.0], &[2.0, 1.0, 4.0]), 0.625);
        assert!(weighted_ratio(&[0, 0], &[1.0, 1.0], &[1.0, 1.0]).is_nan(), "nothing drawn: no rate");
        // A zero denominator is no rate whatever the numerator: NaN, never ±∞.
        assert!(weighted_ratio(&[1, 0], &[1.0, 0.0], &[0.0, 1.0]).is_nan(), "1/0 is no rate");
        // Position q·(m − 1) between order statistics: 0.4 → 1 + 0.4·(2 − 1).
        let sorted = [1.0, 2.0, 4.0, 8.0, 16.0];
        assert_eq!(percentile(&sorted, 0.0), 1.0);
        assert_eq!(percentile(&sorted, 0.1), 1.4);
        assert_eq!(percentile(&sorted, 0.5), 4.0);
        assert_eq!(percentile(&sorted, 0.875), 12.0); // position 3.5: 8 + 0.5·(16 − 8)
        assert_eq!(percentile(&sorted, 1.0), 16.0);
        // x = 1 2 3, y = 1 3 2: means 2 and 2, Σ dx·dy = 1, Σ dx² = Σ dy² = 2: r = 1/2.
        assert_eq!(pearson(&[1.0, 2.0, 3.0], &[1.0, 3.0, 2.0]), 0.5);
        assert_eq!(pearson(&[1.0, 2.0, 3.0], &[-2.0, -4.0, -6.0]), -1.0);
        assert!(pearson(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_nan());
        // Constant sides whose mean is not exact (0.1 · 3 / 3 ≠ 0.1) are still constant.
        assert!(pearson(&[0.1, 0.1, 0.1], &[1.0, 2.0, 3.0]).is_nan());
        assert!(pearson(&[1.0, 2.0, 3.0], &[0.1, 0.1, 0.1]).is_nan());
        assert!(pearson(&[], &[]).is_nan());
        // Ties take the mean of the ranks they span; the ties may come first or last.
        assert_eq!(ranks(&[5.0, 5.0, 5.0, 1.0]), vec![3.0, 3.0, 3.0, 1.0]);
        assert_eq!(ranks(&[2.0, 2.0, 9.0]), vec![1.5, 1.5, 3.0]);
    }

    #[test]
    fn a_resample_draws_n_frames_from_all_n_and_each_resample_its_own() {
        let b = Bootstrap { resamples: 100, seed: 4 };
        let mut seen = [0u32; 7];
        for k in 0..100 {
            let w = b.weights(7, k);
            assert_eq!(w.iter().sum::<u32>(), 7, "resample {k} draws n frames");
            seen.iter_mut().zip(&w).for_each(|(s, &x)| *s += x);
        }
        // 700 draws of 7 frames: each about 100 times, none left out.
        assert!(seen.iter().all(|&s| (60..140).contains(&s)), "{seen:?}");
        assert_ne!(b.weights(7, 0), b.weights(7, 1));
        assert_ne!(b.weights(7, 0), Bootstrap { seed: 5, ..b }.weights(7, 0));
        assert_eq!(b.weights(1, 3), vec![1]);
        // The interval is the 2.5th and 97.5th percentile of the resampled figures: for a
        // statistic that is its resample's index, 2.5 % and 97.5 % of the way up 0…99.
        let count = std::sync::atomic::AtomicUsize::new(0);
        let ci = b.ci95(3, |_| count.fetch_add(1, std::sync::atomic::Ordering::Relaxed) as f64).unwrap();
        assert!((ci[0] - 2.475).abs() < 1e-12 && (ci[1] - 96.525).abs() < 1e-12, "{ci:?}");
        assert_eq!(b.ci95(0, |_| 1.0), None);
        assert_eq!(b.ci95(3, |_| f64::NAN), None, "no finite resample: no interval");
        assert_eq!(Bootstrap { resamples: 0, ..b }.ci95(3, |_| 1.0), None);
    }
}
