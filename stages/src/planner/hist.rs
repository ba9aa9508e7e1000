//! Weighted histograms of predicted confidences, shared by the planners that need the whole
//! predictive distribution (entropy, DCEE with hypothetical measurements). Binning first
//! makes every later per-bin operation (a likelihood, a detection probability, a logarithm)
//! cost O(bins) instead of O(particles).

/// Range `[lo, hi]` of `c` over the particles with positive weight.
pub(crate) fn range(c: &[f64], w: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for (ci, wi) in c.iter().zip(w) {
        if *wi > 0.0 {
            lo = lo.min(*ci);
            hi = hi.max(*ci);
        }
    }
    if lo > hi { (0.0, 0.0) } else { (lo, hi) }
}

/// Bin width and count for a range: `target` wide unless that needs more than `max_bins`.
pub(crate) fn layout(lo: f64, hi: f64, target: f64, max_bins: usize) -> (f64, usize) {
    let span = hi - lo;
    let mut width = target;
    let mut bins = (span / width).floor() as usize + 2;
    if bins > max_bins {
        width = span / (max_bins - 2) as f64;
        bins = max_bins;
    }
    (width, bins)
}

/// A histogram keeping, per bin, the weight and the first two weighted moments of `c`, so
/// that reweighted means and second moments are exact up to evaluating the reweighting
/// factor at the bin's mean.
#[derive(Debug, Clone, Default)]
pub(crate) struct MomentHistogram {
    /// Σw per bin.
    pub w: Vec<f64>,
    /// Σw·c per bin.
    pub s1: Vec<f64>,
    /// Σw·c² per bin.
    pub s2: Vec<f64>,
    /// Weighted mean of c per bin (0 where empty).
    pub mean: Vec<f64>,
    /// Indices of the non-empty bins, ascending.
    pub occupied: Vec<usize>,
    /// Left edge of bin 0.
    pub lo: f64,
    /// Bin width.
    pub width: f64,
}

impl MomentHistogram {
    /// Fills the histogram from predictions `c` with weights `w`, nearest-bin deposit.
    pub fn fill(&mut self, c: &[f64], w: &[f64], target_width: f64, max_bins: usize) {
        let (lo, hi) = range(c, w);
        let (width, bins) = layout(lo, hi, target_width, max_bins);
        self.lo = lo;
        self.width = width;
        for v in [&mut self.w, &mut self.s1, &mut self.s2, &mut self.mean] {
            v.clear();
            v.resize(bins, 0.0);
        }
        let inv = 1.0 / width;
        for (ci, wi) in c.iter().zip(w) {
            if *wi > 0.0 {
                let b = (((ci - lo) * inv) as usize).min(bins - 1);
                self.w[b] += wi;
                self.s1[b] += wi * ci;
                self.s2[b] += wi * ci * ci;
            }
        }
        self.occupied.clear();
        for b in 0..bins {
            if self.w[b] > 0.0 {
                self.mean[b] = self.s1[b] / self.w[b];
                self.occupied.push(b);
            }
        }
    }

    /// Bins (among the occupied) whose mean lies within `[y − r, y + r]`.
    pub fn near(&self, y: f64, r: f64) -> &[usize] {
        let a = self.occupied.partition_point(|&b| self.mean[b] < y - r);
        let e = self.occupied.partition_point(|&b| self.mean[b] <= y + r);
        &self.occupied[a..e.max(a)]
    }
}

/// A linear-interpolation (cloud-in-cell) histogram on a regular grid: mass at `c` is split
/// between the two neighbouring grid points, which keeps the first moment exact.
pub(crate) fn deposit_linear(c: &[f64], w: &[f64], lo: f64, width: f64, out: &mut [f64]) {
    out.fill(0.0);
    let inv = 1.0 / width;
    let last = out.len() - 1;
    for (ci, wi) in c.iter().zip(w) {
        if *wi > 0.0 {
            let t = (ci - lo) * inv;
            let k = (t as usize).min(last - 1);
            let f = (t - k as f64).clamp(0.0, 1.0);
            out[k] += wi * (1.0 - f);
            out[k + 1] += wi * f;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn moment_histogram_keeps_the_moments() {
        let c: Vec<f64> = (0..1000).map(|i| (i as f64 * 0.37).sin() * 3.0).collect();
        let w = vec![1e-3; 1000];
        let mut h = MomentHistogram::default();
        h.fill(&c, &w, 0.1, 512);
        let m: f64 = h.s1.iter().sum();
        let direct: f64 = c.iter().map(|x| x * 1e-3).sum();
        assert!((m - direct).abs() < 1e-12);
        let total: f64 = h.w.iter().sum();
        assert!((total - 1.0).abs() < 1e-12);
        let near = h.near(0.0, 0.2);
        assert!(near.iter().all(|&b| h.mean[b].abs() <= 0.2));
        assert!(!near.is_empty());
    }

    #[test]
    fn linear_deposit_keeps_mass_and_mean() {
        let c = [0.05, 0.33, 0.99, 0.5];
        let w = [0.25; 4];
        let mut out = vec![0.0; 12];
        deposit_linear(&c, &w, 0.0, 0.1, &mut out);
        let mass: f64 = out.iter().sum();
        let mean: f64 = out
            .iter()
            .enumerate()
            .map(|(k, v)| k as f64 * 0.1 * v)
            .sum();
        assert!((mass - 1.0).abs() < 1e-12);
        assert!((mean - c.iter().sum::<f64>() / 4.0).abs() < 1e-12);
    }
}
