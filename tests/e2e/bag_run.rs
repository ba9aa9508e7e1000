//! End to end: `aod run` with `[capture] backend = "bag"` on a recording librealsense wrote
//! (tests/fixtures/realsense/make_bag.py) and the oracle detector: the recorded frames go
//! through shared memory, one per step, and the run completes its steps; a run longer than the
//! recording stops at its end, and the error names the file (which also shows that the frames
//! of the first run came from the bag: the stages' own logs do not reach `aod run`'s stderr
//! below `warn`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::realsense_fixture as fixture;
use crate::support;

use support::Domain;

#[test]
fn a_run_on_a_realsense_bag_captures_one_recorded_frame_per_step() {
    let d = Domain::new("bagrun");
    // Domain::oracle makes the frames 160x120, make_bag.py's default size.
    let bag = fixture::make_bag(d.dir.path(), "rec.bag", &["--frames", "4"]);
    let r = d
        .oracle(3)
        .set("capture.backend", "bag")
        .set("capture.bag", bag.display().to_string())
        .run(&[]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    assert!(!r.stderr.contains("capture failed"), "{}", r.stderr);
    let m = r.measured();
    assert_eq!(m.keys().copied().collect::<Vec<_>>(), [0, 1, 2], "{m:?}");
    assert_eq!(r.json["detections_produced"], 3, "{}", r.json);
}

#[test]
fn a_run_longer_than_the_recording_says_where_it_ended() {
    let d = Domain::new("bagend");
    let bag = fixture::make_bag(d.dir.path(), "short.bag", &["--frames", "2"]);
    // No frame comes after the recording's last: the supervisor gives up soon.
    let r = d
        .oracle(4)
        .set("capture.backend", "bag")
        .set("capture.bag", bag.display().to_string())
        .set("supervisor.stall_timeout_ms", 2000)
        .run(&[]);
    assert_ne!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.stderr.contains("short.bag") && r.stderr.contains("ends after 2 frames"),
        "{}",
        r.stderr
    );
    let m = r.measured();
    assert_eq!(m.keys().copied().collect::<Vec<_>>(), [0, 1], "{m:?}");
}
