//! The statistics of a study: medians, means, and their 95 % bootstrap intervals (the
//! percentile bootstrap: resample the runs with replacement, recompute the statistic, take the
//! 2.5th and 97.5th percentiles of the resampled values), seeded so that a study's figures are
//! the same on every machine.
//!
//! A paired comparison resamples the *pairs*: the runs of two methods that met the same trial
//! (the same prior draw and sensor noise, [`crate::sim::RunSeeds`]) are drawn together, so the
//! interval of a difference is that of the paired difference, not of two independent samples.
//!
//! ```
//! use aod_stages::stats::{bootstrap_ci, mean, median};
//! let times = [7.0, 9.0, 8.0, 30.0, 7.0, 8.0, 9.0, 10.0];
//! assert_eq!(median(&times), 8.5);
//! let [lo, hi] = bootstrap_ci(&times, mean, 2000, 1);
//! assert!(lo <= mean(&times) && mean(&times) <= hi);
//! ```

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Resamples drawn for every interval of `aod study`.
pub const RESAMPLES: usize = 2000;

/// The median (the mean of the two middle values of an even count; NaN when empty).
pub fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The mean (NaN when empty).
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        f64::NAN
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

/// The 95 % percentile-bootstrap interval `[low, high]` of `stat` over `values`, from
/// `resamples` resamples drawn with `seed` (`[NaN, NaN]` when `values` is empty).
pub fn bootstrap_ci(
    values: &[f64],
    stat: fn(&[f64]) -> f64,
    resamples: usize,
    seed: u64,
) -> [f64; 2] {
    let n = values.len();
    if n == 0 || resamples == 0 {
        return [f64::NAN, f64::NAN];
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut sample = vec![0.0; n];
    let mut stats: Vec<f64> = (0..resamples)
        .map(|_| {
            for s in sample.iter_mut() {
                *s = values[rng.random_range(0..n)];
            }
            stat(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    [percentile(&stats, 0.025), percentile(&stats, 0.975)]
}

/// The `q`-quantile of sorted values, by linear interpolation between the closest ranks.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let x = q * (n - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    let (a, b) = (sorted[i], sorted[(i + 1).min(n - 1)]);
    // Clamped: `a + f·(b − a)` may round past `b` by an ulp.
    (a + f * (b - a)).clamp(a, b)
}

/// Two methods compared run by run over the same trials: `a − b`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairedDifference {
    /// The first method.
    pub a: String,
    /// The method subtracted.
    pub b: String,
    /// Pairs compared.
    pub pairs: usize,
    /// The mean of the paired differences.
    pub mean: f64,
    /// Its 95 % bootstrap interval.
    pub mean_ci95: [f64; 2],
    /// The median of the paired differences.
    pub median: f64,
    /// Its 95 % bootstrap interval.
    pub median_ci95: [f64; 2],
    /// Trials in which `a` took fewer steps than `b`.
    pub a_fewer: usize,
    /// Trials in which `b` took fewer steps.
    pub b_fewer: usize,
}

impl PairedDifference {
    /// `a − b` over paired values (`a[i]` and `b[i]` met the same trial; extra values of
    /// the longer side are ignored).
    pub fn of(a: (&str, &[f64]), b: (&str, &[f64]), resamples: usize, seed: u64) -> Self {
        let d: Vec<f64> = a.1.iter().zip(b.1).map(|(x, y)| x - y).collect();
        PairedDifference {
            a: a.0.to_string(),
            b: b.0.to_string(),
            pairs: d.len(),
            mean: mean(&d),
            mean_ci95: bootstrap_ci(&d, mean, resamples, seed),
            median: median(&d),
            median_ci95: bootstrap_ci(&d, median, resamples, seed ^ 1),
            a_fewer: d.iter().filter(|&&x| x < 0.0).count(),
            b_fewer: d.iter().filter(|&&x| x > 0.0).count(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_interval_of_a_constant_sample_is_that_constant() {
        assert_eq!(bootstrap_ci(&[4.0; 10], median, 200, 3), [4.0, 4.0]);
    }

    #[test]
    fn an_empty_sample_has_no_interval() {
        assert!(bootstrap_ci(&[], mean, 200, 3).iter().all(|v| v.is_nan()));
    }

    #[test]
    fn the_same_seed_gives_the_same_interval() {
        let v: Vec<f64> = (0..50).map(|i| f64::from(i % 7)).collect();
        assert_eq!(
            bootstrap_ci(&v, mean, 500, 9),
            bootstrap_ci(&v, mean, 500, 9)
        );
    }

    #[test]
    fn a_paired_difference_counts_the_trials_each_side_won() {
        let d = PairedDifference::of(("x", &[1.0, 5.0, 3.0]), ("y", &[2.0, 5.0, 1.0]), 100, 1);
        assert_eq!((d.pairs, d.a_fewer, d.b_fewer), (3, 1, 1));
        assert!((d.mean - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(d.median, 0.0);
    }

    #[test]
    fn the_mean_interval_of_a_large_sample_is_about_four_standard_errors_wide() {
        // 400 values uniform on 0..=9: sd 2.87, standard error 0.144: 95 % ≈ ±0.28.
        let v: Vec<f64> = (0..400).map(|i| f64::from(i % 10)).collect();
        let [lo, hi] = bootstrap_ci(&v, mean, RESAMPLES, 5);
        assert!((0.4..0.75).contains(&(hi - lo)), "{lo} {hi}");
        assert!(lo < 4.5 && 4.5 < hi);
    }

    proptest! {
        #[test]
        fn the_interval_lies_within_the_samples_range(
            v in proptest::collection::vec(0.0f64..100.0, 1..40),
            seed in 0u64..1000,
        ) {
            let (lo, hi) = v.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
            // A mean of equal values may round past them by an ulp or two.
            let eps = 1e-12 * hi.max(1.0);
            for stat in [mean as fn(&[f64]) -> f64, median] {
                let [l, h] = bootstrap_ci(&v, stat, 200, seed);
                prop_assert!(lo - eps <= l && l <= h && h <= hi + eps, "{l} {h} in {lo}..{hi}");
            }
        }
    }
}
