//! `aod identify` as a user runs it: a noise-free data set from the paper's S1 θ gives θ back
//! to 1e-6, and the scenario it writes is one `aod study` runs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Exit, aod};

use aod_stages::domain::Hemisphere;
use aod_stages::identify::{CSV_HEADER, Row};
use aod_stages::reward::{Basis, RewardModel};
use aod_stages::scenario::Scenario;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

const S1: [f64; 6] = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];

/// The noise-free S1 data set, as `aod collect` writes it.
fn s1_csv() -> String {
    let truth = RewardModel::new(Basis::Reduced, S1.to_vec()).unwrap();
    let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
    let mut text = format!("{CSV_HEADER}\n");
    for c in h.distinct_cells() {
        let conf = truth.confidence(&h.relative_position(c));
        text.push_str(&Row::at("s1", &h, c, true, conf, conf).to_csv());
        text.push('\n');
    }
    text
}

/// The S1 data set written into `dir`.
fn s1_data(dir: &Path) -> PathBuf {
    let data = dir.join("s1.csv");
    std::fs::write(&data, s1_csv()).unwrap();
    data
}

/// `aod identify` on the S1 data set in `dir`, writing `dir/s1-identified.toml`.
fn identify_s1(dir: &Path) -> (Exit, PathBuf) {
    let data = s1_data(dir);
    let out = dir.join("s1-identified.toml");
    let e = aod(&[
        "identify",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threshold",
        "0.95",
        "--start",
        "45,198",
    ]);
    e.assert_exit(0);
    (e, out)
}

#[test]
fn identify_fits_noise_free_s1_exactly_in_both_bases() {
    let dir = tempfile::tempdir().unwrap();
    let (e, _) = identify_s1(dir.path());
    assert!(
        e.stdout.contains("20-term basis: mean error 0.0000"),
        "{}",
        e.stdout
    );
    assert!(
        e.stdout.contains("6-term basis: mean error 0.0000"),
        "{}",
        e.stdout
    );
    assert!(e.stdout.contains("z^2y"), "{}", e.stdout);
}

#[test]
fn identify_writes_a_scenario_with_s1s_theta_best_viewpoint_and_threshold() {
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = identify_s1(dir.path());
    let s = Scenario::load(&out).unwrap();
    for (a, b) in s.file.theta.iter().zip(S1) {
        assert!((a - b).abs() < 1e-6, "{:?}", s.file.theta);
    }
    let best = s.best_cell().0;
    assert_eq!((best.elevation_deg(), best.azimuth_deg()), (36.0, 36.0));
    assert_eq!(s.file.threshold, 0.95);
}

#[test]
fn identify_json_carries_both_fits() {
    let dir = tempfile::tempdir().unwrap();
    let data = s1_data(dir.path());
    let e = aod(&["identify", data.to_str().unwrap(), "--json"]);
    e.assert_exit(0);
    let v: serde_json::Value = serde_json::from_str(&e.stdout).unwrap();
    assert_eq!(v[0]["rank"], 16, "{v}");
    assert_eq!(v[1]["theta"].as_array().unwrap().len(), 6, "{v}");
}

#[test]
fn study_runs_an_identified_scenario() {
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = identify_s1(dir.path());
    aod(&[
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
    ])
    .assert_exit(0);
}

#[test]
fn identify_refuses_a_bad_row_naming_its_line_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("bad.csv");
    std::fs::write(
        &data,
        format!("{CSV_HEADER}\ns1,0,0,0,0,x,0,0,0,0,0,1,0.5,0.5\n"),
    )
    .unwrap();
    aod(&["identify", data.to_str().unwrap()]).assert_refused(&["bad.csv:2", "`x`"]);
}

#[test]
fn identify_refuses_a_missing_data_set_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    aod(&["identify", dir.path().join("none.csv").to_str().unwrap()]).assert_refused(&["none.csv"]);
}
