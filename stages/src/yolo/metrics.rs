//! Detection metrics over a labelled set, as Ultralytics' `yolo val` computes them for one
//! class: detections matched greedily by score to the labelled boxes at IoU ≥ 0.5 (each
//! label at most once), precision and recall at a confidence threshold, and AP@0.5 as the
//! area under the precision envelope sampled at 101 recall points (`compute_ap`, whose
//! sentinel at recall 1 caps a perfect detector at 0.995; precision is 0 past the last
//! recall reached).
//!
//! ```
//! use aod_stages::yolo::metrics::Evaluation;
//! let mut e = Evaluation::new(0.5);
//! e.add_image(&[(0.9, [0.0, 0.0, 10.0, 10.0])], &[[1.0, 1.0, 10.0, 10.0]]);
//! let m = e.summary(0.25);
//! assert_eq!((m.tp, m.fp, m.fn_), (1, 0, 0));
//! ```

use super::decode::iou;
use serde::Serialize;

/// Detections and labels accumulated over images.
#[derive(Debug, Clone)]
pub struct Evaluation {
    iou_threshold: f32,
    /// (score, true positive) of every detection.
    scored: Vec<(f32, bool)>,
    labels: usize,
}

/// The figures of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Labelled boxes.
    pub labels: usize,
    /// Detections above the threshold that match a label.
    pub tp: usize,
    /// Detections above the threshold that match none.
    pub fp: usize,
    /// Labels no detection above the threshold matches.
    pub fn_: usize,
    /// `tp / (tp + fp)` (0 without detections).
    pub precision: f64,
    /// `tp / labels` (0 without labels).
    pub recall: f64,
    /// AP at IoU 0.5 over every detection, thresholds ignored.
    pub ap50: f64,
}

impl Evaluation {
    /// An empty evaluation matching at `iou_threshold` (0.5 for AP@0.5).
    pub fn new(iou_threshold: f32) -> Self {
        Evaluation {
            iou_threshold,
            scored: Vec::new(),
            labels: 0,
        }
    }

    /// Adds one image: its detections `(score, [x0, y0, x1, y1])` and labelled boxes, in the
    /// same pixels. Each detection, best first, takes the unmatched label it overlaps most
    /// when that overlap is at least the threshold.
    pub fn add_image(&mut self, detections: &[(f32, [f32; 4])], labels: &[[f32; 4]]) {
        let mut order: Vec<&(f32, [f32; 4])> = detections.iter().collect();
        order.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut taken = vec![false; labels.len()];
        for (score, bbox) in order {
            let best = labels
                .iter()
                .enumerate()
                .filter(|(i, _)| !taken[*i])
                .map(|(i, l)| (i, iou(bbox, l)))
                .filter(|(_, o)| *o >= self.iou_threshold)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((i, _)) = best {
                taken[i] = true;
            }
            self.scored.push((*score, best.is_some()));
        }
        self.labels += labels.len();
    }

    /// Precision and recall of the detections scoring above `conf`, and AP@0.5 over all.
    pub fn summary(&self, conf: f32) -> Metrics {
        let above = self.scored.iter().filter(|(s, _)| *s > conf);
        let (tp, fp) = above.fold(
            (0, 0),
            |(t, f), (_, hit)| {
                if *hit { (t + 1, f) } else { (t, f + 1) }
            },
        );
        Metrics {
            labels: self.labels,
            tp,
            fp,
            fn_: self.labels - tp,
            precision: ratio(tp, tp + fp),
            recall: ratio(tp, self.labels),
            ap50: average_precision(&self.scored, self.labels),
        }
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// AP from scored detections and the number of labels: Ultralytics' `compute_ap` (recall
/// and precision curves by descending score, sentinels `(0, 1)` before and `(r_last, 0)`,
/// `(1, 0)` after, the precision envelope, the trapezoid over 101 recall points of
/// `np.interp`).
pub fn average_precision(scored: &[(f32, bool)], labels: usize) -> f64 {
    if labels == 0 || scored.is_empty() {
        return 0.0;
    }
    let mut s: Vec<(f32, bool)> = scored.to_vec();
    s.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut rec = vec![0.0];
    let mut pre = vec![1.0];
    let (mut tp, mut n) = (0usize, 0usize);
    for (_, hit) in &s {
        n += 1;
        tp += usize::from(*hit);
        rec.push(tp as f64 / labels as f64);
        pre.push(tp as f64 / n as f64);
    }
    // Past the last recall reached, precision is 0 (Ultralytics 8.4's sentinels).
    let last = rec[rec.len() - 1];
    rec.extend([last, 1.0]);
    pre.extend([0.0, 0.0]);
    for i in (0..pre.len() - 1).rev() {
        pre[i] = pre[i].max(pre[i + 1]);
    }
    let xs: Vec<f64> = (0..=100).map(|i| f64::from(i) / 100.0).collect();
    let ys: Vec<f64> = xs.iter().map(|x| interp(*x, &rec, &pre)).collect();
    xs.windows(2)
        .zip(ys.windows(2))
        .map(|(x, y)| (x[1] - x[0]) * (y[0] + y[1]) / 2.0)
        .sum()
}

/// `np.interp(x, xp, fp)` for a non-decreasing `xp`: the end values outside, else linear
/// between the last `xp[j] <= x` and the next point.
fn interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let last = xp.len() - 1;
    if x < xp[0] {
        return fp[0];
    }
    if x >= xp[last] {
        return fp[last];
    }
    let j = xp.partition_point(|v| *v <= x) - 1;
    let (x0, x1) = (xp[j], xp[j + 1]);
    if x1 == x0 {
        fp[j]
    } else {
        fp[j] + (fp[j + 1] - fp[j]) * (x - x0) / (x1 - x0)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sq(x: f32, s: f32) -> [f32; 4] {
        [x, x, x + s, x + s]
    }

    #[test]
    fn ap_matches_ultralytics_compute_ap() {
        // Reference values from ultralytics.utils.metrics.compute_ap (8.4.190).
        let ap = average_precision(&[(0.9, true), (0.8, false), (0.7, true)], 2);
        assert!((ap - 0.828_333_333).abs() < 1e-9, "{ap}");
        let ap = average_precision(&[(0.9, false), (0.8, true), (0.7, true), (0.6, false)], 3);
        assert!((ap - 0.443_333_333).abs() < 1e-9, "{ap}");
        // A perfect detector: 0.995, the sentinel's cap.
        assert!((average_precision(&[(0.5, true)], 1) - 0.995).abs() < 1e-12);
        assert_eq!(average_precision(&[], 3), 0.0);
        assert_eq!(average_precision(&[(0.5, false)], 0), 0.0);
    }

    #[test]
    fn each_label_is_matched_once_best_score_first() {
        let mut e = Evaluation::new(0.5);
        // Two detections on one label: the better one is the true positive.
        e.add_image(
            &[(0.6, sq(0.0, 10.0)), (0.9, sq(1.0, 10.0))],
            &[sq(0.0, 10.0)],
        );
        // A miss and an empty image with a false positive.
        e.add_image(&[], &[sq(50.0, 10.0)]);
        e.add_image(&[(0.3, sq(5.0, 5.0))], &[]);
        let m = e.summary(0.25);
        assert_eq!((m.labels, m.tp, m.fp, m.fn_), (2, 1, 2, 1));
        assert!((m.precision - 1.0 / 3.0).abs() < 1e-12);
        assert!((m.recall - 0.5).abs() < 1e-12);
        // A higher threshold drops the weaker false positives, not the labels.
        let m = e.summary(0.7);
        assert_eq!((m.tp, m.fp, m.fn_), (1, 0, 1));
        assert_eq!(m.precision, 1.0);
    }

    #[test]
    fn an_overlap_below_the_threshold_is_a_false_positive() {
        let mut e = Evaluation::new(0.5);
        // IoU of [0,10]^2 and [5,15]^2 is 25/175.
        e.add_image(&[(0.9, sq(5.0, 10.0))], &[sq(0.0, 10.0)]);
        let m = e.summary(0.25);
        assert_eq!((m.tp, m.fp, m.fn_), (0, 1, 1));
        assert_eq!(m.ap50, 0.0);
    }

    proptest! {
        #[test]
        fn figures_stay_in_range(
            images in proptest::collection::vec(
                (proptest::collection::vec((0.0f32..1.0, 0.0f32..50.0, 1.0f32..20.0), 0..6),
                 proptest::collection::vec((0.0f32..50.0, 1.0f32..20.0), 0..4)),
                0..12),
            conf in 0.0f32..1.0,
        ) {
            let mut e = Evaluation::new(0.5);
            for (dets, labels) in &images {
                let d: Vec<(f32, [f32; 4])> = dets.iter().map(|(s, x, w)| (*s, sq(*x, *w))).collect();
                let l: Vec<[f32; 4]> = labels.iter().map(|(x, w)| sq(*x, *w)).collect();
                e.add_image(&d, &l);
            }
            let m = e.summary(conf);
            prop_assert!((0.0..=1.0).contains(&m.precision));
            prop_assert!((0.0..=1.0).contains(&m.recall));
            prop_assert!((0.0..=0.995 + 1e-12).contains(&m.ap50));
            prop_assert_eq!(m.tp + m.fn_, m.labels);
            // Lowering the threshold never loses a true positive.
            prop_assert!(e.summary(0.0).tp >= m.tp);
        }

        #[test]
        fn detecting_every_label_exactly_gives_full_marks(
            labels in proptest::collection::vec((0.0f32..500.0, 1.0f32..40.0, 0.3f32..1.0), 1..20),
        ) {
            let mut e = Evaluation::new(0.5);
            for (x, w, s) in &labels {
                e.add_image(&[(*s, sq(*x, *w))], &[sq(*x, *w)]);
            }
            let m = e.summary(0.25);
            prop_assert_eq!((m.precision, m.recall), (1.0, 1.0));
            prop_assert!((m.ap50 - 0.995).abs() < 1e-9);
        }
    }
}
