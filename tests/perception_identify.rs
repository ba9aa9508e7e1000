//! `aod identify` as a user runs it: a noise-free data set from the paper's S1 θ gives θ back
//! to 1e-6, and the scenario it writes is one `aod study` runs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_stages::domain::Hemisphere;
use aod_stages::identify::{CSV_HEADER, Row};
use aod_stages::reward::{Basis, RewardModel};
use aod_stages::scenario::Scenario;
use nalgebra::Vector3;
use std::process::Command;
use std::time::Duration;

const S1: [f64; 6] = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];

fn aod(args: &[&str]) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aod"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Watchdog: no command here should take more than a minute.
    let start = std::time::Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > Duration::from_secs(120) {
            child.kill().unwrap();
            panic!("aod {args:?} hung");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn s1_csv() -> String {
    let truth = RewardModel::new(Basis::Reduced, S1.to_vec()).unwrap();
    let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
    let mut text = format!("{CSV_HEADER}\n");
    for c in h.distinct_cells() {
        let p = h.relative_position(c);
        let conf = truth.confidence(&p);
        let row = Row {
            scene: "s1".into(),
            row: c.row,
            col: c.col,
            elevation_deg: c.elevation_deg(),
            azimuth_deg: c.azimuth_deg(),
            position: p,
            centre: Vector3::zeros(),
            detected: true,
            confidence: conf,
            max_score: conf,
        };
        text.push_str(&row.to_csv());
        text.push('\n');
    }
    text
}

#[test]
fn identify_recovers_s1_and_writes_a_scenario_study_accepts() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("s1.csv");
    std::fs::write(&data, s1_csv()).unwrap();
    let out = dir.path().join("s1-identified.toml");
    let o = aod(&[
        "identify",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threshold",
        "0.95",
        "--start",
        "45,198",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("20-term basis: mean error 0.0000"),
        "{stdout}"
    );
    assert!(
        stdout.contains("6-term basis: mean error 0.0000"),
        "{stdout}"
    );
    assert!(stdout.contains("z^2y"), "{stdout}");
    let s = Scenario::load(&out).unwrap();
    for (a, b) in s.file.theta.iter().zip(S1) {
        assert!((a - b).abs() < 1e-6, "{:?}", s.file.theta);
    }
    assert_eq!(
        (
            s.best_cell().0.elevation_deg(),
            s.best_cell().0.azimuth_deg()
        ),
        (36.0, 36.0)
    );
    assert_eq!(s.file.threshold, 0.95);

    // The JSON form carries both fits.
    let o = aod(&["identify", data.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["rank"], 16);
    assert_eq!(v[1]["theta"].as_array().unwrap().len(), 6);

    // `aod study` runs the identified scenario.
    let o = aod(&[
        "study",
        "--scenario",
        out.to_str().unwrap(),
        "--runs",
        "2",
        "--steps",
        "5",
        "--particles",
        "200",
        "--methods",
        "dcee",
        "--threads",
        "1",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn identify_refuses_a_bad_data_set() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("bad.csv");
    std::fs::write(
        &data,
        format!("{CSV_HEADER}\ns1,0,0,0,0,x,0,0,0,0,0,1,0.5,0.5\n"),
    )
    .unwrap();
    let o = aod(&["identify", data.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad.csv:2") && e.contains("`x`"), "{e}");
    let o = aod(&["identify", dir.path().join("none.csv").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("none.csv"));
}
