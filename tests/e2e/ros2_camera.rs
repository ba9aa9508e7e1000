//! `[capture] backend = "ros2"`: a camera that a ROS 2 driver owns, played by Eclipse Cyclone
//! DDS (tests/third_party/ros2_camera_play.py on realsense2_camera's default topics), heard by
//! `aod run` over DDS; both in a private network namespace the test makes (`unshare --net`,
//! loopback up with multicast on), so no packet leaves the machine.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use std::time::Duration;
use support::{Domain, Run};

const STEPS: u64 = 5;

/// `aod run` on the fast oracle cell capturing from the Cyclone camera (`play` its extra
/// arguments), to the end.
fn run_on_a_cyclone_camera(name: &str, play: &str) -> Run {
    let d = Domain::new(name);
    let config = d
        .oracle(STEPS)
        .set("capture.backend", "ros2")
        .set("capture.ros2.timeout_s", 20.0)
        .write();
    let python = support::venv("cyclonedds-play", &["cyclonedds==11.0.1", "numpy==2.4.6"]);
    let dir = d.dir.path();
    let (ready, stop, summary) = (
        dir.join("ready"),
        dir.join("stop"),
        dir.join("summary.json"),
    );
    let script = format!(
        "{py} {play_py} {ready} {stop} {play} & P=$!; \
         while [ ! -f {ready} ]; do sleep 0.05; done; \
         {aod} run --config {config} --quiet --json {summary}; code=$?; \
         touch {stop}; wait $P; exit $code",
        py = python.display(),
        play_py = support::root()
            .join("tests/third_party/ros2_camera_play.py")
            .display(),
        ready = ready.display(),
        stop = stop.display(),
        aod = support::AOD,
        config = config.display(),
        summary = summary.display(),
    );
    let o = support::in_private_network(
        &script,
        &[],
        Duration::from_secs(240),
        "aod run on a Cyclone camera in a private network namespace",
    );
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    Run {
        code: o.status.code(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        json: std::fs::read_to_string(&summary)
            .map(|t| serde_json::from_str(&t).unwrap())
            .unwrap_or(serde_json::Value::Null),
    }
}

#[test]
fn aod_run_completes_its_steps_on_a_ros2_camera() {
    let r = run_on_a_cyclone_camera("ros2cam", "");
    r.assert_completed();
    assert_eq!(r.json["steps"], STEPS, "{}", r.json);
}

#[test]
fn garbage_on_the_camera_topic_is_refused_naming_it_and_the_loop_goes_on() {
    let r = run_on_a_cyclone_camera("ros2camjunk", "--garbage");
    r.assert_completed();
    assert!(
        r.stderr
            .contains("/camera/camera/color/image_raw: sample refused"),
        "{}",
        r.stderr
    );
    for why in ["disagrees with its step", "`yuv422`"] {
        assert!(r.stderr.contains(why), "no {why:?} in\n{}", r.stderr);
    }
}
