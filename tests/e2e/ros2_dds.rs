//! The loop as ROS 2 topics (`[ros2]`, `aod ros2`), heard by Eclipse Cyclone DDS (PyPI
//! `cyclonedds`, the DDS behind rmw_cyclonedds; tests/third_party/ros2_listen.py) by the ROS 2
//! DDS names and types. DDS discovers by multicast: every participant of these tests runs in a
//! private network namespace the test makes (`unshare --net`, loopback up with multicast on),
//! so no packet leaves the machine; shared memory (iceoryx2) is not affected by it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use std::time::Duration;
use support::Domain;

/// The steps of the run.
const STEPS: u64 = 5;

/// `aod run` on config/mock-ros2.toml (rendered S1, the shipped detector, 1280x720) for
/// `STEPS` steps, with the Cyclone listener, both in one private network namespace: what the
/// listener heard, and the run's summary.
fn heard() -> (serde_json::Value, serde_json::Value) {
    let d = Domain::new("ros2dds");
    let config = d
        .shipped("mock-ros2.toml")
        .steps(STEPS)
        .set("ros2.wait_for_subscriber_s", 10.0)
        .write();
    let python = support::venv("cyclonedds", &["cyclonedds==11.0.1"]);
    let dir = d.dir.path();
    let (out, ready, stop, summary) = (
        dir.join("heard.json"),
        dir.join("ready"),
        dir.join("stop"),
        dir.join("summary.json"),
    );
    let script = format!(
        "set -e; {py} {listen} {out} {ready} {stop} --seconds 200 & L=$!; \
         while [ ! -f {ready} ]; do sleep 0.05; done; \
         {aod} run --config {config} --quiet --json {summary} || [ $? = 2 ]; \
         touch {stop}; wait $L",
        py = python.display(),
        listen = support::root()
            .join("tests/third_party/ros2_listen.py")
            .display(),
        out = out.display(),
        ready = ready.display(),
        stop = stop.display(),
        aod = support::AOD,
        config = config.display(),
        summary = summary.display(),
    );
    let o = support::in_private_network(
        &script,
        &[("ORT_DYLIB_PATH", support::onnx_runtime().as_os_str())],
        Duration::from_secs(240),
        "aod run with a Cyclone listener in a private network namespace",
    );
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let read = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| {
            panic!(
                "{}: {e}\n{}",
                p.display(),
                String::from_utf8_lossy(&o.stderr)
            )
        }))
        .unwrap()
    };
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    (read(&out), read(&summary))
}

/// A run and what was heard of it (each test makes its own: nextest runs every test in a
/// process of its own; a few seconds of 1280x720 rendering and detection each).
fn run_once() -> (serde_json::Value, serde_json::Value) {
    heard()
}

#[test]
fn cyclone_hears_a_1280_wide_colour_image_and_its_depth_every_step() {
    let (h, _) = &run_once();
    let colour = h["color"].as_array().unwrap();
    assert!(colour.len() as u64 >= STEPS, "{h}");
    for c in colour {
        assert_eq!(
            (&c["width"], &c["height"], &c["encoding"], &c["bytes"]),
            (
                &serde_json::json!(1280),
                &serde_json::json!(720),
                &serde_json::json!("rgb8"),
                &serde_json::json!(1280 * 720 * 3)
            ),
            "{c}"
        );
        assert_eq!(c["frame_id"], "camera_color_optical_frame");
    }
    let depth = h["depth"].as_array().unwrap();
    assert!(depth.len() as u64 >= STEPS, "{h}");
    assert!(
        depth
            .iter()
            .all(|d| d["encoding"] == "16UC1" && d["step"] == 2560)
    );
}

#[test]
fn cyclone_hears_the_camera_info_with_the_frames_intrinsics() {
    let (h, _) = &run_once();
    let info = h["camera_info"].as_array().unwrap();
    assert!(info.len() as u64 >= STEPS, "{h}");
    let k = info[0]["k"].as_array().unwrap();
    // The rendered camera's principal point is ((w − 1)/2, (h − 1)/2).
    assert_eq!((k[2].as_f64(), k[5].as_f64()), (Some(639.5), Some(359.5)));
}

#[test]
fn cyclone_hears_a_commanded_pose_per_motion_command() {
    let (h, summary) = &run_once();
    let poses = h["commanded_pose"].as_array().unwrap();
    assert_eq!(
        poses.len() as u64,
        summary["commands_sent"].as_u64().unwrap(),
        "{h}"
    );
    assert!(poses.iter().all(|p| p["frame_id"] == "base"));
}

#[test]
fn cyclone_hears_tf_from_base_through_tool0_to_the_camera() {
    let (h, _) = &run_once();
    let tf = h["tf"].as_array().unwrap();
    assert!(!tf.is_empty(), "{h}");
    let last = tf.last().unwrap().as_array().unwrap();
    assert_eq!(
        (&last[0]["parent"], &last[0]["child"]),
        (&"base".into(), &"tool0".into())
    );
    assert_eq!(last[1]["child"], "camera_color_optical_frame");
    // The hand-eye of config/mock-ros2.toml: 7 cm along y, 5 cm along z.
    assert_eq!(last[1]["translation"], serde_json::json!([0.0, 0.07, 0.05]));
}

#[test]
fn cyclone_hears_a_detection_array_per_step() {
    let (h, summary) = &run_once();
    let d = h["detections"].as_array().unwrap();
    assert_eq!(d.len() as u64, STEPS, "{h}");
    // The shipped detector finds the brick at some of the viewpoints: a box, scored.
    let seen: Vec<&serde_json::Value> = d
        .iter()
        .flat_map(|a| a["detections"].as_array().unwrap())
        .collect();
    assert!(!seen.is_empty(), "{h}\n{summary}");
    assert!(seen.iter().all(|x| {
        x["class_id"] == "target"
            && x["score"]
                .as_f64()
                .is_some_and(|s| (0.0..=1.0).contains(&s))
            && x["size"][0].as_f64().is_some_and(|w| w > 0.0)
    }));
}

#[test]
fn cyclone_hears_the_belief_as_markers_over_the_grid_the_trajectory_and_the_best_viewpoint() {
    let (h, summary) = &run_once();
    let beliefs = h["belief"].as_array().unwrap();
    // One marker array per belief: the estimator's one per detection applied.
    assert_eq!(
        beliefs.len() as u64,
        summary["detections_applied"].as_u64().unwrap(),
        "{h}"
    );
    // The hemisphere of config/scenarios/s1-render.toml: radius 3 about the origin, in the
    // base frame.
    let radius = |p: &serde_json::Value| {
        let v: Vec<f64> = p
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    };
    for (i, markers) in beliefs.iter().enumerate() {
        let m = markers.as_array().unwrap();
        let kinds: Vec<(&str, u64)> = m
            .iter()
            .map(|x| (x["ns"].as_str().unwrap(), x["type"].as_u64().unwrap()))
            .collect();
        // SPHERE_LIST 7, LINE_STRIP 4, ARROW 0.
        assert_eq!(
            kinds,
            vec![
                ("aod/confidence", 7),
                ("aod/trajectory", 4),
                ("aod/best", 0)
            ],
            "{markers}"
        );
        assert!(
            m.iter()
                .all(|x| x["frame_id"] == "base" && x["action"] == 0)
        );
        let (grid, line, best) = (&m[0], &m[1], &m[2]);
        // The 201 distinct viewpoints, each with its colour, on the hemisphere.
        let points = grid["points"].as_array().unwrap();
        assert_eq!(points.len(), 201);
        assert_eq!(grid["colors"].as_array().unwrap().len(), 201);
        assert!(
            points.iter().all(|p| (radius(p) - 3.0).abs() < 1e-9),
            "{grid}"
        );
        // The camera where each detection so far was taken: a viewpoint each.
        let line = line["points"].as_array().unwrap();
        assert_eq!(line.len(), i + 1, "{markers}");
        assert!(
            line.iter().all(|p| (radius(p) - 3.0).abs() < 1e-6),
            "{line:?}"
        );
        // The arrow from the best viewpoint towards the object.
        let arrow = best["points"].as_array().unwrap();
        assert_eq!(arrow.len(), 2);
        assert!((radius(&arrow[0]) - 3.0).abs() < 1e-9 && radius(&arrow[1]) < 3.0);
        assert!(best["text"].as_str().unwrap().starts_with("best viewpoint"));
        assert!(
            m.iter()
                .all(|x| x["texture_format"] == "" && x["mesh_file"] == "")
        );
    }
}

#[test]
fn cyclone_hears_every_stages_diagnostics_and_the_hop_latencies() {
    let (h, _) = &run_once();
    let names: std::collections::BTreeSet<String> = h["diagnostics"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|a| a.as_array().unwrap())
        .map(|s| s["name"].as_str().unwrap().to_string())
        .collect();
    for s in support::STAGES {
        assert!(names.contains(&format!("aod: {s}")), "{names:?}");
    }
    assert!(names.contains("aod: hop latency"), "{names:?}");
}

#[test]
fn the_summary_counts_what_was_published_and_dropped() {
    let (_, summary) = &run_once();
    let r = &summary["ros2"];
    assert_eq!(r["write_errors"], 0, "{summary}");
    assert!(
        r["published"]["/aod/camera/color/image_raw"]
            .as_u64()
            .unwrap()
            >= STEPS
    );
    assert!(r["dropped"].is_u64() && r["frames_dropped"].is_u64(), "{r}");
}

#[test]
fn the_bench_refuses_a_dds_observer_outside_a_private_network_namespace() {
    let d = Domain::new("ros2bench");
    let out = support::finish(&mut d.bench(&["--observers", "none,ros2", "--frames", "5"]));
    out.assert_refused(&["ros2", "private network namespace", "scripts/bench-ros2.sh"]);
}
