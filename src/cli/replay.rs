//! `aod replay FILE.mcap`: re-runs the estimate and plan stages of a recorded run on its
//! recorded detections and checks every decision against the recording, bit for bit.

use anyhow::Context;
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `aod replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording (`aod run --record FILE.mcap`).
    pub file: PathBuf,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Exit 0 when every decision is identical, 2 when one differs (the first is printed).
pub fn run(args: Args) -> anyhow::Result<u8> {
    let report = crate::replay::replay(&args.file, Duration::from_secs(30))
        .with_context(|| format!("replaying {}", args.file.display()))?;
    println!("{}", report.render());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("writing the report to {}", path.display()))?;
    }
    Ok(if report.first_difference.is_none() {
        0
    } else {
        2
    })
}
