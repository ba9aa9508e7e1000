//! Decoding YOLO output tensors and class-wise non-maximum suppression, as ultralytics'
//! `non_max_suppression` does it.
//!
//! - YOLOv5 layout `[1, N, 5+nc]`: rows `(cx, cy, w, h, obj, cls…)`; candidates need
//!   `obj > conf`, the score is `obj × cls` of the best class, kept when `> conf`.
//! - YOLOv8 / YOLO11 layout `[1, 4+nc, N]`: columns `(cx, cy, w, h, cls…)`; the score is the
//!   best class score, kept when `> conf`.
//! - End-to-end (NMS-free) layout `[1, K, 6]` (YOLOv10, YOLO26, any export with `nms=True`):
//!   rows `(x0, y0, x1, y1, score, class)`, already suppressed; kept when `score > conf`.
//!
//! Boxes are in network-input pixels; NMS is greedy by descending score, per class.

/// Which export layout an output tensor has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Layout {
    /// `[1, N, 5+nc]`, objectness then class scores.
    V5,
    /// `[1, 4+nc, N]`, class scores only (YOLOv8, YOLO11, YOLO26's one-to-many head).
    V8,
    /// `[1, K, 6]`, corner boxes with score and class, already suppressed (no NMS here).
    EndToEnd,
}

impl Layout {
    /// The NMS IoU threshold ultralytics uses for this family when the config gives none:
    /// YOLOv5's `detect.py` 0.45, ultralytics' predictor 0.7 (end-to-end outputs skip NMS).
    pub fn default_iou(self) -> f32 {
        match self {
            Layout::V5 => 0.45,
            Layout::V8 | Layout::EndToEnd => 0.7,
        }
    }

    /// How many values one box takes for `nc` classes (the length of the output is this
    /// times the number of boxes).
    pub fn values_per_box(self, nc: usize) -> usize {
        match self {
            Layout::V5 => 5 + nc,
            Layout::V8 => 4 + nc,
            Layout::EndToEnd => 6,
        }
    }
}

/// A box with its class and score, `[x0, y0, x1, y1]` in network-input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Corners `[x0, y0, x1, y1]`.
    pub bbox: [f32; 4],
    /// Confidence (`obj × cls`, `cls`, or the end-to-end score).
    pub score: f32,
    /// Class index.
    pub class: usize,
}

/// Recognises the layout from a concrete output shape, the number of classes (when known
/// from the metadata) and whether the metadata says the export is end-to-end. Returns the
/// layout, the number of boxes and the number of classes.
///
/// `[1, K, 6]` is ambiguous: a one-class YOLOv5 export has that shape too. It is read as
/// end-to-end when the metadata says `end2end`, or when the metadata's class count is not 1;
/// a one-class model without `end2end` is read as YOLOv5 (the project's own model).
/// A symbolic axis (`-1`) matches nothing: the session resolves it from a first inference.
pub fn recognise(
    shape: &[i64],
    classes: Option<usize>,
    end2end: bool,
) -> Option<(Layout, usize, usize)> {
    let (a, b) = match shape {
        [1, a, b] | [a, b] => (*a, *b),
        _ => return None,
    };
    if a <= 0 || b <= 0 {
        return None;
    }
    let (a, b) = (a as usize, b as usize);
    if b == 6 && (end2end || classes.is_some_and(|nc| nc != 1)) {
        return classes.map(|nc| (Layout::EndToEnd, a, nc));
    }
    if end2end {
        return None;
    }
    match classes {
        Some(nc) => match (b == 5 + nc, a == 4 + nc) {
            // Both readings fit (`[1, 4+nc, 5+nc]`): boxes are the longer axis.
            (true, true) if a < b => Some((Layout::V8, b, nc)),
            (true, _) => Some((Layout::V5, a, nc)),
            (false, true) => Some((Layout::V8, b, nc)),
            (false, false) => None,
        },
        None => {
            if a > b && b > 5 {
                Some((Layout::V5, a, b - 5))
            } else if b > a && a > 4 {
                Some((Layout::V8, b, a - 4))
            } else {
                None
            }
        }
    }
}

/// The number of anchor points of an anchor-free (YOLOv8-style) head on an `h × w` input:
/// `Σ ⌈h/s⌉·⌈w/s⌉` over the head's strides (8, 16, 32 for every ultralytics detect model).
pub fn anchor_points(h: u32, w: u32, strides: &[u32]) -> usize {
    strides
        .iter()
        .filter(|s| **s > 0)
        .map(|s| h.div_ceil(*s) as usize * w.div_ceil(*s) as usize)
        .sum()
}

fn xyxy(cx: f32, cy: f32, w: f32, h: f32) -> [f32; 4] {
    [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]
}

/// Decodes an output tensor of `n` boxes and `nc` classes into candidates above `conf`
/// (best class per box, as ultralytics with `multi_label = False`). A tensor shorter than
/// `n` boxes yields the boxes it holds.
pub fn decode(layout: Layout, data: &[f32], n: usize, nc: usize, conf: f32) -> Vec<Candidate> {
    let mut out = Vec::new();
    match layout {
        Layout::V5 => {
            let row = 5 + nc;
            for r in data.chunks_exact(row).take(n) {
                let obj = r[4];
                if obj.partial_cmp(&conf) != Some(std::cmp::Ordering::Greater) {
                    continue;
                }
                let (class, cls) = best(r[5..].iter().copied());
                let score = obj * cls;
                if score > conf {
                    out.push(Candidate {
                        bbox: xyxy(r[0], r[1], r[2], r[3]),
                        score,
                        class,
                    });
                }
            }
        }
        Layout::V8 => {
            if data.len() < (4 + nc) * n {
                return out;
            }
            let at = |k: usize, i: usize| data[k * n + i];
            for i in 0..n {
                let (class, score) = best((0..nc).map(|c| at(4 + c, i)));
                if score > conf {
                    out.push(Candidate {
                        bbox: xyxy(at(0, i), at(1, i), at(2, i), at(3, i)),
                        score,
                        class,
                    });
                }
            }
        }
        Layout::EndToEnd => {
            for r in data.chunks_exact(6).take(n) {
                let (score, class) = (r[4], r[5]);
                // The class comes as a float; anything that is not a class index is dropped.
                if score > conf && class >= 0.0 && class.fract() == 0.0 && (class as usize) < nc {
                    out.push(Candidate {
                        bbox: [r[0], r[1], r[2], r[3]],
                        score,
                        class: class as usize,
                    });
                }
            }
        }
    }
    out
}

fn best(scores: impl Iterator<Item = f32>) -> (usize, f32) {
    let mut b = (0, f32::NEG_INFINITY);
    for (i, s) in scores.enumerate() {
        if s > b.1 {
            b = (i, s);
        }
    }
    b
}

/// Intersection over union of two `[x0, y0, x1, y1]` boxes (0 when either is empty).
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f32; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Class-wise greedy NMS: keeps the highest-scoring box, drops every box of the same class
/// overlapping it by more than `iou_threshold`, repeats; at most `max_det` boxes, best first.
pub fn nms(mut candidates: Vec<Candidate>, iou_threshold: f32, max_det: usize) -> Vec<Candidate> {
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut keep: Vec<Candidate> = Vec::new();
    for c in candidates {
        if keep.len() >= max_det {
            break;
        }
        if keep
            .iter()
            .all(|k| k.class != c.class || iou(&k.bbox, &c.bbox) <= iou_threshold)
        {
            keep.push(c);
        }
    }
    keep
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn layouts_are_recognised() {
        let r = |shape: &[i64], nc| recognise(shape, nc, false);
        assert_eq!(r(&[1, 25200, 85], Some(80)), Some((Layout::V5, 25200, 80)));
        assert_eq!(r(&[1, 84, 8400], Some(80)), Some((Layout::V8, 8400, 80)));
        assert_eq!(r(&[1, 1024, 6], Some(1)), Some((Layout::V5, 1024, 1)));
        assert_eq!(r(&[1, 5, 1344], Some(1)), Some((Layout::V8, 1344, 1)));
        assert_eq!(r(&[1, 25200, 85], None), Some((Layout::V5, 25200, 80)));
        assert_eq!(r(&[1, 84, 8400], None), Some((Layout::V8, 8400, 80)));
        // Matches neither with the metadata's class count, or has the wrong rank.
        assert_eq!(r(&[1, 25200, 85], Some(3)), None);
        assert_eq!(r(&[1, 3, 224, 224], None), None);
        assert_eq!(r(&[1, 1000], Some(1)), None);
        // A symbolic axis is resolved by the session, never guessed here.
        assert_eq!(r(&[1, -1, 6], Some(1)), None);
        assert_eq!(r(&[-1, -1, -1], Some(1)), None);
    }

    #[test]
    fn end_to_end_outputs_are_recognised_by_metadata_or_class_count() {
        // `[1, 300, 6]` with this class count and `end2end` metadata or not.
        let k6 = |classes, end2end| recognise(&[1, 300, 6], classes, end2end);
        // `end2end` in the metadata decides, whatever the class count.
        assert_eq!(k6(Some(1), true), Some((Layout::EndToEnd, 300, 1)));
        assert_eq!(k6(Some(80), true), Some((Layout::EndToEnd, 300, 80)));
        // Without it, `[1, K, 6]` is end-to-end only when it cannot be a YOLOv5 export.
        assert_eq!(k6(Some(80), false), Some((Layout::EndToEnd, 300, 80)));
        assert_eq!(k6(Some(1), false), Some((Layout::V5, 300, 1)));
        // End-to-end needs the class names (the output has no class axis) and six columns.
        assert_eq!(recognise(&[1, 300, 6], None, true), None);
        assert_eq!(recognise(&[1, 300, 7], Some(2), true), None);
    }

    #[test]
    fn anchor_points_follow_the_input_size() {
        assert_eq!(anchor_points(640, 640, &[8, 16, 32]), 8400);
        assert_eq!(anchor_points(320, 320, &[8, 16, 32]), 2100);
        assert_eq!(
            anchor_points(256, 320, &[8, 16, 32]),
            32 * 40 + 16 * 20 + 8 * 10
        );
        // Sides that are not a multiple of the stride round up, as the convolutions do.
        assert_eq!(anchor_points(100, 100, &[32]), 16);
    }

    #[test]
    fn end_to_end_rows_decode_without_nms() {
        let data = [
            10.0, 20.0, 30.0, 40.0, 0.9, 1.0, // class 1
            12.0, 22.0, 32.0, 42.0, 0.8, 1.0, // overlapping, kept (already suppressed)
            0.0, 0.0, 5.0, 5.0, 0.1, 0.0, // below conf
            0.0, 0.0, 5.0, 5.0, 0.9, 7.0, // not a class of the model
            0.0, 0.0, 5.0, 5.0, 0.9, 0.5, // not an index
        ];
        let c = decode(Layout::EndToEnd, &data, 5, 2, 0.25);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].bbox, [10.0, 20.0, 30.0, 40.0]);
        assert_eq!(c[1].class, 1);
        assert!((c[1].score - 0.8).abs() < 1e-6);
    }

    #[test]
    fn family_iou_defaults() {
        assert_eq!(Layout::V5.default_iou(), 0.45);
        assert_eq!(Layout::V8.default_iou(), 0.7);
        assert_eq!(Layout::V5.values_per_box(80), 85);
        assert_eq!(Layout::V8.values_per_box(80), 84);
        assert_eq!(Layout::EndToEnd.values_per_box(80), 6);
    }

    #[test]
    fn v5_rows_score_obj_times_cls_and_turn_centres_into_corners() {
        // One box, two classes: class 1 at 0.9 x 0.8.
        let data = [100.0, 50.0, 20.0, 10.0, 0.9, 0.2, 0.8];
        let c = decode(Layout::V5, &data, 1, 2, 0.25);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].class, 1);
        assert!((c[0].score - 0.72).abs() < 1e-6);
        assert_eq!(c[0].bbox, [90.0, 45.0, 110.0, 55.0]);
    }

    #[test]
    fn a_v5_row_whose_objectness_is_below_the_threshold_is_dropped() {
        let data = [10.0, 10.0, 4.0, 4.0, 0.2, 0.9, 0.1];
        assert!(decode(Layout::V5, &data, 1, 2, 0.25).is_empty());
    }

    #[test]
    fn a_v5_row_whose_obj_times_cls_is_below_the_threshold_is_dropped() {
        // obj (0.5) passes, obj x cls (0.2) does not.
        let data = [1.0, 1.0, 2.0, 2.0, 0.5, 0.4];
        assert!(decode(Layout::V5, &data, 1, 1, 0.25).is_empty());
    }

    #[test]
    fn v8_columns_decode_with_cls_only() {
        // Three boxes, one class: rows are cx, cy, w, h, cls over boxes.
        let data = [
            10.0, 20.0, 30.0, // cx
            10.0, 20.0, 30.0, // cy
            2.0, 4.0, 6.0, // w
            2.0, 4.0, 6.0, // h
            0.1, 0.6, 0.3, // cls
        ];
        let c = decode(Layout::V8, &data, 3, 1, 0.25);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].bbox, [18.0, 18.0, 22.0, 22.0]);
        assert!((c[1].score - 0.3).abs() < 1e-6);
    }

    /// Two overlapping boxes of class 0 (0.9, 0.8), one of class 1 over them (0.7), and a
    /// distant one of class 0 (0.6).
    fn boxes() -> [Candidate; 4] {
        let c = |bbox, score, class| Candidate { bbox, score, class };
        [
            c([0.0, 0.0, 10.0, 10.0], 0.9, 0),
            c([1.0, 1.0, 11.0, 11.0], 0.8, 0),
            c([1.0, 1.0, 11.0, 11.0], 0.7, 1),
            c([50.0, 50.0, 60.0, 60.0], 0.6, 0),
        ]
    }

    #[test]
    fn nms_suppresses_overlaps_within_a_class_only_best_first() {
        let [a, b, c, d] = boxes();
        assert_eq!(nms(vec![d, c, b, a], 0.45, 300), vec![a, c, d]);
    }

    #[test]
    fn nms_keeps_at_most_its_limit() {
        let [a, b, c, d] = boxes();
        assert_eq!(nms(vec![a, b, c, d], 0.45, 2), vec![a, c]);
    }

    #[test]
    fn a_loose_nms_threshold_keeps_overlapping_boxes() {
        let [a, b, _, _] = boxes();
        assert_eq!(nms(vec![a, b], 0.9, 300).len(), 2);
    }

    fn cand() -> impl Strategy<Value = Candidate> {
        (
            0.0f32..100.0,
            0.0f32..100.0,
            1.0f32..40.0,
            1.0f32..40.0,
            0.0f32..1.0,
            0usize..3,
        )
            .prop_map(|(x, y, w, h, score, class)| Candidate {
                bbox: [x, y, x + w, y + h],
                score,
                class,
            })
    }

    proptest! {
        #[test]
        fn nms_invariants(cs in proptest::collection::vec(cand(), 0..40), t in 0.1f32..0.9) {
            let kept = nms(cs.clone(), t, 1000);
            // Sorted, no two same-class survivors overlap beyond the threshold.
            for w in kept.windows(2) {
                prop_assert!(w[0].score >= w[1].score);
            }
            for (i, a) in kept.iter().enumerate() {
                for b in &kept[i + 1..] {
                    prop_assert!(a.class != b.class || iou(&a.bbox, &b.bbox) <= t);
                }
            }
            // Every dropped box overlaps a kept box of its class with a higher score.
            for c in &cs {
                if !kept.contains(c) {
                    prop_assert!(kept.iter().any(|k| k.class == c.class && k.score >= c.score && iou(&k.bbox, &c.bbox) > t));
                }
            }
            // The best box always survives.
            if let Some(top) = cs.iter().max_by(|a, b| a.score.total_cmp(&b.score)) {
                prop_assert!(kept.first().is_some_and(|k| k.score == top.score));
            }
        }

        #[test]
        fn v5_and_v8_agree_on_the_same_boxes(rows in proptest::collection::vec((0.0f32..600.0, 0.0f32..600.0, 1.0f32..100.0, 1.0f32..100.0, 0.0f32..1.0, 0.0f32..1.0), 1..50)) {
            // A v5 tensor with obj = 1 decodes like the v8 tensor with the same class scores.
            let n = rows.len();
            let mut v5 = Vec::new();
            let mut v8 = vec![0.0; 6 * n];
            for (i, r) in rows.iter().enumerate() {
                v5.extend_from_slice(&[r.0, r.1, r.2, r.3, 1.0, r.4, r.5]);
                for (k, v) in [r.0, r.1, r.2, r.3, r.4, r.5].iter().enumerate() {
                    v8[k * n + i] = *v;
                }
            }
            let a = decode(Layout::V5, &v5, n, 2, 0.25);
            let b = decode(Layout::V8, &v8, n, 2, 0.25);
            prop_assert_eq!(a, b);
        }
    }
}
