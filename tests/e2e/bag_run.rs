//! End to end: `aod run` with `[capture] backend = "bag"` on a recording librealsense wrote
//! (tests/fixtures/realsense/make_bag.py) and the oracle detector: the recorded frames go
//! through shared memory, one per step, and the run completes its steps; a run longer than the
//! recording stops at its end, and the error names the file (which also shows that the frames
//! of the first run came from the bag: the stages' own logs do not reach `aod run`'s stderr
//! below `warn`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::realsense_fixture as fixture;
use crate::support;

use support::{CellConfig, Domain};

/// The oracle cell of `d` for `steps` steps ([`Domain::oracle`]: 160x120 frames, make_bag.py's
/// default size), capturing from `name`, a recording of `frames` frames made in the domain.
fn bag_cell<'a>(d: &'a Domain, steps: u64, name: &str, frames: &str) -> CellConfig<'a> {
    let bag = fixture::make_bag(d.dir.path(), name, &["--frames", frames]);
    d.oracle(steps)
        .set("capture.backend", "bag")
        .set("capture.bag", bag.display().to_string())
}

#[test]
fn a_run_on_a_realsense_bag_captures_one_recorded_frame_per_step() {
    let d = Domain::new("bagrun");
    let r = bag_cell(&d, 3, "rec.bag", "4").run(&[]);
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
    // No frame comes after the recording's last: the supervisor gives up soon.
    let r = bag_cell(&d, 4, "short.bag", "2")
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
