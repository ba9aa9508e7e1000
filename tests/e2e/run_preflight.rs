//! `aod run` checks everything its config names before it starts a process, and reports every
//! problem at once; a stage that its configuration stops exits with the status that tells the
//! supervisor not to restart it; logs carry no colour codes when nobody reads them on a
//! terminal.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;

use support::Domain;

/// config/mock-oracle.toml with three independent problems: a field out of range, a scene
/// file that is not there, and a YOLO model file that is not there.
fn three_problems(d: &Domain) -> support::CellConfig<'_> {
    missing_model(d.oracle(3))
        .set("estimate.ess_threshold_fraction", 7.0)
        .set("capture.backend", "render")
        .set("capture.scene", "/nonexistent/scene.toml")
}

/// `cell` with the YOLO detector on a model file that is not there.
fn missing_model(cell: support::CellConfig<'_>) -> support::CellConfig<'_> {
    cell.set("detect.backend", "yolo")
        .set("detect.detector.model", "/nonexistent/model.onnx")
        .set("detect.detector.target_class", "lego_brick")
        .set(
            "detect.detector.runtime",
            support::onnx_runtime().display().to_string(),
        )
}

#[test]
fn aod_run_reports_every_problem_of_its_config_at_once() {
    let d = Domain::new("preflight_all");
    let r = three_problems(&d).run(&[]);
    r.assert_refused(&[
        "3 problem(s)",
        "estimate.ess_threshold_fraction",
        "/nonexistent/scene.toml",
        "/nonexistent/model.onnx",
    ]);
}

#[test]
fn aod_run_starts_no_process_when_its_config_has_a_problem() {
    let d = Domain::new("preflight_none");
    let r = three_problems(&d).run(&["-v"]);
    r.assert_refused(&["nothing was started"]);
    // The supervisor would have made the domain's iceoryx2 root for its stages.
    assert!(
        !std::path::Path::new(&d.ipc_root()).exists(),
        "{}",
        r.stderr
    );
}

#[test]
fn a_stage_whose_model_does_not_load_exits_with_the_configuration_status() {
    let d = Domain::new("preflight_stage");
    let config = missing_model(d.oracle(3)).write();
    let e = d.stage("detect", &config).wait();
    // sysexits' EX_CONFIG (aod_pipeline::context::EXIT_CONFIG): the supervisor does not
    // restart it.
    e.assert_exit(78);
    assert!(e.stderr.contains("/nonexistent/model.onnx"), "{}", e.stderr);
}

#[test]
fn logs_written_to_a_pipe_carry_no_colour_codes() {
    let d = Domain::new("preflight_ansi");
    let r = d.oracle(2).run(&["-v"]);
    r.assert_exit(2);
    assert!(r.stderr.contains("INFO"), "{}", r.stderr);
    assert!(!r.stderr.contains('\u{1b}'), "{:?}", r.stderr);
}
