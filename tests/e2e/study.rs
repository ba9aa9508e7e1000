//! End-to-end tests of `aod study`: the real binary, small N and few runs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

/// A valid scenario, shared with `aod_stages::scenario`'s unit tests.
const GOOD: &str = include_str!("../fixtures/scenarios/good.toml");

/// `aod study ARGS` in `cwd`, not started.
fn study_command(args: &[&str], cwd: &Path) -> Command {
    let mut cmd = Command::new(support::AOD);
    cmd.env("ORT_DYLIB_PATH", support::onnx_runtime())
        .arg("study")
        .args(args)
        .current_dir(cwd);
    cmd
}

/// Runs `aod study ARGS` under the shared watchdog (the child is killed after 120 s).
fn study(args: &[&str], cwd: &Path) -> Output {
    support::run_with_watchdog(&mut study_command(args, cwd), WATCHDOG, "aod study")
}

/// [`study`], which must succeed.
fn study_ok(args: &[&str], cwd: &Path) -> Output {
    support::run_ok(&mut study_command(args, cwd), WATCHDOG, "aod study")
}

/// How long one `aod study` may run.
const WATCHDOG: Duration = Duration::from_secs(120);

/// Runs `aod study ARGS --json PATH` in the repository, which must succeed: the JSON it wrote
/// and its stdout.
fn study_json(args: &[&str], path: &Path) -> (serde_json::Value, String) {
    let mut all = args.to_vec();
    all.extend(["--json", path.to_str().unwrap()]);
    let out = study_ok(&all, repo());
    let text = std::fs::read_to_string(path).unwrap();
    let v = serde_json::from_str(&text).unwrap();
    (v, String::from_utf8_lossy(&out.stdout).into_owned())
}

fn repo() -> &'static Path {
    support::root()
}

#[test]
fn study_writes_the_json_and_is_deterministic_across_thread_counts() {
    let dir = tempfile::tempdir().unwrap();
    let json = |name: &str, threads: &str| {
        let path = dir.path().join(name);
        let (v, stdout) = study_json(
            &[
                "--scenario",
                "s1",
                "--methods",
                "dcee,mpc,entropy",
                "--runs",
                "3",
                "--steps",
                "25",
                "--particles",
                "400",
                "--seed",
                "5",
                "--threads",
                threads,
            ],
            &path,
        );
        assert!(
            stdout.contains("dcee") && stdout.contains("median"),
            "{stdout}"
        );
        v
    };
    let a = json("a.json", "1");
    let b = json("b.json", "2");
    assert_eq!(a["scenario"], "s1");
    assert_eq!(a["particles"], 400);
    assert_eq!(a["seed"], 5);
    assert_eq!(a["halt"], "true");
    assert_eq!(a["revisit"], "forbid", "the authors' rule is the default");
    assert!(a["wall_seconds"].as_f64().unwrap() >= 0.0);
    let methods = a["methods"].as_array().unwrap();
    assert_eq!(methods.len(), 3);
    for (m, name) in methods.iter().zip(["dcee", "mpc", "entropy"]) {
        assert_eq!(m["method"], name);
        assert_eq!(m["runs"], 3);
        let reached = m["reached"].as_u64().unwrap();
        assert!(reached <= 3);
        for f in [
            "convergence_median",
            "convergence_mean",
            "convergence_p90",
            "final_distance",
            "final_variance",
        ] {
            let x = m[f].as_f64().unwrap_or_else(|| panic!("{f}"));
            assert!(x.is_finite() && x >= 0.0, "{f} = {x}");
        }
        assert!(m["convergence_p90"].as_f64().unwrap() <= 25.0);
        for f in ["distance_curve", "variance_curve"] {
            assert_eq!(m[f].as_array().unwrap().len(), 26, "{f}");
        }
    }
    // Same seed, different thread count: identical results (wall time aside).
    let strip = |mut v: serde_json::Value| {
        v["wall_seconds"] = serde_json::Value::Null;
        v
    };
    assert_eq!(strip(a), strip(b));
}

#[test]
fn study_writes_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("plots");
    let out = study_ok(
        &[
            "--runs",
            "2",
            "--steps",
            "10",
            "--particles",
            "200",
            "--methods",
            "dcee,ucb",
            "--out",
            out_dir.to_str().unwrap(),
        ],
        repo(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Without a font the study skips its plots (and still succeeds); this test needs them.
    assert!(
        !stderr.contains("no font found"),
        "no font for the plots: run scripts/setup.sh (fonts-dejavu-core) or set AOD_FONT\n{stderr}"
    );
    for name in ["distance", "variance", "trajectory", "confidence_map"] {
        for ext in ["png", "svg"] {
            let p = out_dir.join(format!("{name}.{ext}"));
            let len = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
            assert!(len > 1000, "{} missing or empty", p.display());
        }
    }
}

/// Writes `text` to `dir/name` and runs the study on it; returns (exit ok, stderr).
fn bad(dir: &Path, name: &str, text: &str, extra: &[&str]) -> (bool, String) {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let mut args = vec![
        "--scenario",
        path.to_str().unwrap(),
        "--runs",
        "1",
        "--steps",
        "2",
    ];
    if !extra.contains(&"--particles") {
        args.extend_from_slice(&["--particles", "50"]);
    }
    args.extend_from_slice(extra);
    let out = study(&args, dir);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out.status.success(), stderr)
}

#[test]
fn bad_input_is_refused_naming_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (ok, _) = bad(d, "good.toml", GOOD, &[]);
    assert!(ok, "the good file must pass");
    let cases: [(&str, String, &str); 6] = [
        ("unknown.toml", format!("{GOOD}\nbogus = 1\n"), "bogus"),
        (
            "type.toml",
            GOOD.replace("radius = 3.0", "radius = \"three\""),
            "radius",
        ),
        (
            "radius.toml",
            GOOD.replace("radius = 3.0", "radius = -1.0"),
            "radius",
        ),
        ("nan.toml", GOOD.replace("0.0914", "nan"), "theta[3]"),
        (
            "particles.toml",
            format!("{GOOD}\nparticles = 0\n"),
            "particles",
        ),
        (
            "threshold.toml",
            GOOD.replace("threshold = 0.95", "threshold = 1.2"),
            "threshold",
        ),
    ];
    for (name, text, field) in &cases {
        // The scenario's own `particles` is checked even when --particles overrides it.
        let (ok, stderr) = bad(d, name, text, &[]);
        assert!(!ok, "{name} accepted");
        assert!(
            stderr.contains(name) && stderr.contains(field),
            "{name}: error must name the file and `{field}`: {stderr}"
        );
    }
    let (ok, stderr) = bad(d, "zero.toml", GOOD, &["--particles", "0"]);
    assert!(!ok && stderr.contains("--particles"), "{stderr}");
    let (ok, stderr) = bad(d, "m.toml", GOOD, &["--methods", "dcee,nope"]);
    assert!(!ok && stderr.contains("nope"), "{stderr}");
    let out = study(&["--scenario", "no-such-scenario"], d);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-scenario"));
}

/// A short rendered study (the S1 scene through the shipped YOLO model on the stage logic of
/// `aod run`) gives the same runs for a seed, whatever the number of worker threads.
#[test]
fn a_rendered_study_is_deterministic_for_a_seed() {
    let ort = support::onnx_runtime();
    assert!(
        ort.is_file(),
        "{} missing: run scripts/setup.sh",
        ort.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let json = |name: &str, threads: &str| {
        let path = dir.path().join(name);
        study_json(
            &[
                "--sensor",
                "render",
                "--scenario",
                "s1-render",
                "--methods",
                "dcee,entropy",
                "--runs",
                "2",
                "--steps",
                "3",
                "--particles",
                "500",
                "--seed",
                "4",
                "--threads",
                threads,
            ],
            &path,
        )
        .0
    };
    let a = json("a.json", "1");
    let b = json("b.json", "2");
    assert_eq!(
        a["halt"], "measured",
        "a rendered study halts on the detector"
    );
    let runs = a["staged"]["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    for r in runs {
        let measured = r["measured"].as_array().unwrap();
        assert!(!measured.is_empty() && measured.len() <= 4, "{r}");
        assert_eq!(r["path"][0], serde_json::json!([45.0, 198.0]), "{r}");
    }
    // Wall-clock figures aside, identical.
    let strip = |mut v: serde_json::Value| {
        v["wall_seconds"] = serde_json::Value::Null;
        v["staged"]["timing"] = serde_json::Value::Null;
        v
    };
    assert_eq!(strip(a), strip(b));
}

/// `--sensor render` needs a scenario with a `[render]` world, and says so.
#[test]
fn a_rendered_study_of_a_numerical_scenario_is_refused() {
    let out = study(
        &["--sensor", "render", "--scenario", "s1", "--runs", "1"],
        repo(),
    );
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("[render]") && e.contains("s1.toml"), "{e}");
}
