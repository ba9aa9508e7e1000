//! `aod check --config FILE`: whether everything a pipeline config names is valid, reachable
//! and usable, item by item ([`crate::preflight`], the same check `aod run` makes before it
//! starts a process): the config's fields, the robot (dashboard connect and an RTDE handshake,
//! no motion), the camera's source, the detector model (ONNX Runtime found, the model loads)
//! and the recording's directory. Exits non-zero if any item fails.

use crate::preflight::Outcome;
use std::path::PathBuf;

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

/// Runs the check; exit status 1 if any item failed.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let p = crate::preflight::check(&args.config);
    if args.json {
        println!(
            "{}",
            serde_json::json!({"config": args.config.display().to_string(), "ok": p.ok(), "items": p.items})
        );
    } else {
        for i in &p.items {
            let tag = match i.outcome {
                Outcome::Ok => "ok  ",
                Outcome::Fail => "FAIL",
                Outcome::Skipped => "skip",
            };
            println!("{tag}  {:<6}  {}", i.item, i.detail);
        }
    }
    Ok(u8::from(!p.ok()))
}
