//! `aod check --config FILE`: whether the hardware and files a pipeline config names are
//! reachable and usable — the robot (dashboard connect and an RTDE handshake, no motion), the
//! camera, and the detector model (exists and loads). Exits non-zero if any item fails.

use anyhow::Context;
use aod_drivers::ur::UrDriver;
use aod_stages::ur::UrConfig;
use aod_stages::yolo::DetectorConfig;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Arguments of `aod check`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline config (e.g. config/cell.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// One JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The outcome of one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Reachable and usable.
    Ok,
    /// Not reachable or not usable.
    Fail,
    /// Nothing to check (a mock backend, or not configured).
    Skipped,
}

/// One checked item.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Item {
    /// `robot`, `camera` or `model`.
    pub item: &'static str,
    /// The outcome.
    pub outcome: Outcome,
    /// What was found.
    pub detail: String,
}

fn item(item: &'static str, outcome: Outcome, detail: impl Into<String>) -> Item {
    Item {
        item,
        outcome,
        detail: detail.into(),
    }
}

fn table<'a>(root: &'a toml::Table, key: &str) -> Option<&'a toml::Table> {
    root.get(key).and_then(toml::Value::as_table)
}

fn backend(t: Option<&toml::Table>) -> Option<&str> {
    t.and_then(|t| t.get("backend"))
        .and_then(toml::Value::as_str)
}

/// The robot: `[arm] backend = "ur"` with the `[arm.ur]` table (a [`UrConfig`]).
fn check_robot(root: &toml::Table) -> Item {
    let arm = table(root, "arm");
    match backend(arm) {
        Some("ur") => {}
        Some(other) => {
            return item(
                "robot",
                Outcome::Skipped,
                format!("arm backend {other:?} (no robot)"),
            );
        }
        None => return item("robot", Outcome::Skipped, "no [arm] backend configured"),
    }
    if arm.is_some_and(|a| a.contains_key("mock_ur")) {
        return item(
            "robot",
            Outcome::Skipped,
            "[arm.mock_ur]: an in-process mock UR controller (no robot)",
        );
    }
    let Some(ur) = arm.and_then(|a| a.get("ur")) else {
        return item(
            "robot",
            Outcome::Fail,
            "[arm] backend = \"ur\" needs an [arm.ur] table",
        );
    };
    let cfg: UrConfig = match ur.clone().try_into() {
        Ok(c) => c,
        Err(e) => return item("robot", Outcome::Fail, format!("[arm.ur]: {e}")),
    };
    if let Err(e) = cfg.validate() {
        return item("robot", Outcome::Fail, format!("[arm.ur]: {e}"));
    }
    match UrDriver::probe(&cfg) {
        Ok(r) => {
            let [a, b, c, d] = r.controller_version;
            let remote = match r.remote_control {
                Some(true) => "remote control",
                Some(false) => "LOCAL control (switch to remote on the pendant)",
                None => "no remote mode",
            };
            let usable = r.remote_control != Some(false) && r.safety.allows_motion();
            item(
                "robot",
                if usable { Outcome::Ok } else { Outcome::Fail },
                format!(
                    "{}: controller {a}.{b}.{c}.{d}, robot mode {}, safety {:?}, {remote}, RTDE recipe {}",
                    cfg.host,
                    r.robot_mode.name(),
                    r.safety,
                    r.recipe_types.join(",")
                ),
            )
        }
        Err(e) => item("robot", Outcome::Fail, format!("{}: {e}", cfg.host)),
    }
}

/// The camera: `[capture] backend`.
fn check_camera(root: &toml::Table) -> Item {
    match backend(table(root, "capture")) {
        Some("realsense") => {
            if cfg!(feature = "realsense") {
                item(
                    "camera",
                    Outcome::Ok,
                    "realsense backend compiled; the capture stage opens the device at start",
                )
            } else {
                item(
                    "camera",
                    Outcome::Fail,
                    "realsense backend not compiled (build with --features realsense)",
                )
            }
        }
        Some(other) => item(
            "camera",
            Outcome::Skipped,
            format!("capture backend {other:?} (no camera)"),
        ),
        None => item(
            "camera",
            Outcome::Skipped,
            "no [capture] backend configured",
        ),
    }
}

/// The detector configuration named by `[detect]` (its `model` and the detector's optional
/// fields), `[detect.detector]` or a top-level `[detector]` table.
fn detector_config(root: &toml::Table, base: &Path) -> Option<Result<DetectorConfig, String>> {
    let detect = table(root, "detect");
    let candidates = [
        detect.and_then(|d| table(d, "detector")).cloned(),
        table(root, "detector").cloned(),
        detect.filter(|d| d.contains_key("model")).map(|d| {
            let mut d = d.clone();
            d.remove("backend");
            d.remove("host");
            d
        }),
    ];
    let t = candidates.into_iter().flatten().next()?;
    Some(
        toml::Value::Table(t)
            .try_into::<DetectorConfig>()
            .map_err(|e| e.to_string())
            .map(|mut c| {
                c.resolve_paths(base);
                c
            }),
    )
}

fn check_model(root: &toml::Table, base: &Path) -> Item {
    let cfg = match detector_config(root, base) {
        None => {
            let b = backend(table(root, "detect")).unwrap_or("none");
            return item(
                "model",
                Outcome::Skipped,
                format!("detect backend {b:?} names no model"),
            );
        }
        Some(Err(e)) => return item("model", Outcome::Fail, format!("[detect]: {e}")),
        Some(Ok(c)) => c,
    };
    let path = cfg.model.display().to_string();
    match std::fs::metadata(&cfg.model) {
        Ok(m) if m.is_file() && m.len() > 0 => {}
        Ok(_) => {
            return item(
                "model",
                Outcome::Fail,
                format!("{path}: not a non-empty file"),
            );
        }
        Err(e) => return item("model", Outcome::Fail, format!("{path}: {e}")),
    }
    load_model(&cfg, &path)
}

fn load_model(cfg: &DetectorConfig, path: &str) -> Item {
    match aod_drivers::onnx::YoloDetector::load(cfg) {
        Ok(d) => item(
            "model",
            Outcome::Ok,
            format!(
                "{path}: loads; input {:?}, {} classes, target {}",
                d.input_size(),
                d.names().len(),
                cfg.target_class
            ),
        ),
        Err(e) => item("model", Outcome::Fail, format!("{path}: {e}")),
    }
}

/// Checks every item a config file names.
pub fn check_file(path: &Path) -> anyhow::Result<Vec<Item>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let root: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not valid TOML", path.display()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    Ok(vec![
        check_robot(&root),
        check_camera(&root),
        check_model(&root, base),
    ])
}

/// Runs the check; exit status 1 if any item failed.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let items = check_file(&args.config)?;
    let failed = items.iter().any(|i| i.outcome == Outcome::Fail);
    if args.json {
        println!(
            "{}",
            serde_json::json!({"config": args.config.display().to_string(), "ok": !failed, "items": items})
        );
    } else {
        for i in &items {
            let tag = match i.outcome {
                Outcome::Ok => "ok  ",
                Outcome::Fail => "FAIL",
                Outcome::Skipped => "skip",
            };
            println!("{tag}  {:<6}  {}", i.item, i.detail);
        }
    }
    Ok(u8::from(failed))
}
