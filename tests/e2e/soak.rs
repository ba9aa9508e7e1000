//! The soak: `aod soak` kills random stages and supervisors at random times over many
//! missions (a killed supervisor's mission is resumed from its run directory); every mission
//! completes on the uninterrupted mission's path, every detection is applied exactly once, no
//! command is executed twice and none leaves the workspace. A 3-kill soak and a short one with
//! supervisor kills and protective stops run in the default suite; the long one is
//! ignored by default (`cargo nextest run -p aod --test e2e --run-ignored only -E 'test(/^soak::/)'`), with
//! `AOD_SOAK_KILLS` kills (default 40).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use std::process::{Command, Stdio};
use std::time::Duration;
use support::{AOD, Domain, processes_mentioning, wait_with_watchdog};

/// `aod soak` on config/faults/soak.toml, in the domain `d`; returns (exit status, report).
fn soak(d: &Domain, kills: u64, limit: Duration) -> (Option<i32>, serde_json::Value, String) {
    soak_of(d, "soak.toml", kills, &[], limit)
}

/// `aod soak --config config/faults/CONFIG --kills KILLS ARGS...` in the domain `d`.
fn soak_of(
    d: &Domain,
    config: &str,
    kills: u64,
    args: &[&str],
    limit: Duration,
) -> (Option<i32>, serde_json::Value, String) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/faults").join(config)).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    let scenario = root.join("config/scenarios/s1.toml");
    t.insert("scenario".into(), scenario.display().to_string().into());
    let ipc = t["ipc"].as_table_mut().unwrap();
    ipc.insert(
        "root".into(),
        format!("{}/iox/", d.dir.path().display()).into(),
    );
    ipc.insert("prefix".into(), d.prefix.clone().into());
    let config = d.dir.path().join("soak.toml");
    std::fs::write(&config, toml::to_string(&t).unwrap()).unwrap();
    let json = d.dir.path().join("soak.json");
    let child = Command::new(AOD)
        .args(["soak", "--config", config.to_str().unwrap(), "--kills"])
        .arg(kills.to_string())
        .args(["--json", json.to_str().unwrap()])
        .args(args)
        // The missions' run directories go into the domain.
        .env("TMPDIR", d.dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_watchdog(child, limit);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(processes_mentioning(config.to_str().unwrap()).is_empty());
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    (out.status.code(), j, stderr)
}

/// The soak's figures: at least `kills` kills, every mission completed, exactly once, no
/// command twice, none outside the workspace, and the supervisor restarted stages.
fn assert_figures(j: &serde_json::Value, kills: u64) {
    assert!(
        j["kills"].as_u64().unwrap() >= kills,
        "fewer kills than asked: {j}"
    );
    assert_eq!(
        j["missions"], j["missions_completed"],
        "a mission did not complete: {j}"
    );
    assert_eq!(
        j["detections_applied"], j["detections_produced"],
        "a detection was lost or applied twice: {j}"
    );
    assert_eq!(j["exactly_once_violations"], 0, "{j}");
    assert_eq!(
        j["trajectory_mismatches"], 0,
        "a mission left the uninterrupted path: {j}"
    );
    assert_eq!(
        j["commands_executed_twice"], 0,
        "a command was executed twice: {j}"
    );
    assert_eq!(
        j["out_of_workspace_commands"], 0,
        "a command left the workspace: {j}"
    );
    assert!(
        j["restarts"].as_u64().unwrap() > 0,
        "the kills restarted nothing: {j}"
    );
}

#[test]
fn the_shipped_soak_config_runs_every_mission_to_its_step_limit() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let c =
        aod_pipeline::config::PipelineConfig::load(&root.join("config/faults/soak.toml")).unwrap();
    assert!(!c.file.stop_at_target);
}

#[test]
fn a_short_soak_loses_and_repeats_nothing() {
    let d = Domain::new("soak3");
    let (code, j, stderr) = soak(&d, 3, Duration::from_secs(300));
    assert_eq!(code, Some(0), "{j}\n{stderr}");
    assert_figures(&j, 3);
    // Restarted stages clean up dead nodes; iceoryx2 does that on the pipeline's configuration
    // (before, often on a default one it warned about finding no file for).
    assert!(!stderr.contains("No config file was loaded"), "{stderr}");
}

#[test]
fn supervisor_kills_and_protective_stops_lose_and_repeat_nothing() {
    let d = Domain::new("soakur");
    let (code, j, stderr) = soak_of(
        &d,
        "soak-ur.toml",
        8,
        &[
            "--supervisor-kills",
            "0.5",
            "--protective-stops",
            "1",
            "--seed",
            "3",
        ],
        Duration::from_secs(300),
    );
    assert_eq!(code, Some(0), "{j}\n{stderr}");
    assert_figures(&j, 8);
    assert!(j["supervisor_kills"].as_u64().unwrap() > 0, "{j}");
    assert!(j["missions_resumed"].as_u64().unwrap() > 0, "{j}");
    assert!(j["protective_stops_injected"].as_u64().unwrap() > 0, "{j}");
}

#[test]
fn protective_stops_need_a_recovering_ur_arm() {
    let d = Domain::new("soakpsk");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = support::finish(
        d.command(&[
            "soak",
            "--kills",
            "1",
            "--protective-stops",
            "2",
            "--config",
        ])
        .arg(root.join("config/faults/soak.toml")),
    );
    out.assert_refused(&["soak.toml", "--protective-stops", "on_protective_stop"]);
}

#[test]
#[ignore = "long (minutes): run with --run-ignored only, AOD_SOAK_KILLS kills (default 40)"]
fn random_kills_never_lose_or_repeat_a_measurement_or_a_command() {
    let kills: u64 = std::env::var("AOD_SOAK_KILLS")
        .ok()
        .and_then(|k| k.parse().ok())
        .unwrap_or(40);
    let d = Domain::new("soak");
    let (code, j, stderr) = soak(&d, kills, Duration::from_secs(60 * 30));
    assert_eq!(code, Some(0), "{j}\n{stderr}");
    assert_figures(&j, kills);
}
