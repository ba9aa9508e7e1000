//! `aod soak --kills N`: random stages SIGKILLed at random (seeded) times over a long mock
//! run, the mission restarted whenever it completes, until `N` kills; prints the supervision
//! and exactly-once figures summed over the missions (`--json FILE` for machines).
//!
//! Exit status: 0 when every mission completed with every detection applied exactly once, no
//! command executed twice and none outside the workspace; 1 otherwise.

use anyhow::Context;
use aod_pipeline::msg::StageId;
use aod_pipeline::supervisor::{LivePids, Supervision, supervise_with};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Arguments of `aod soak`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration (a fast one: config/faults/soak.toml).
    #[arg(long, default_value = "config/faults/soak.toml")]
    pub config: PathBuf,
    /// Stop after this many kills (the mission in progress is finished).
    #[arg(long, default_value_t = 200)]
    pub kills: u64,
    /// Seed of the kill schedule (which stage, when).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Shortest pause between two kills, milliseconds.
    #[arg(long, default_value_t = 100)]
    pub min_gap_ms: u64,
    /// Longest pause between two kills, milliseconds.
    #[arg(long, default_value_t = 600)]
    pub max_gap_ms: u64,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The soak's figures.
#[derive(Debug, Default, Serialize)]
pub struct SoakReport {
    /// Stage processes SIGKILLed by the soak.
    pub kills: u64,
    /// Kills per stage.
    pub kills_by_stage: BTreeMap<String, u64>,
    /// Missions started.
    pub missions: u64,
    /// Missions that ended normally (target reached or step limit).
    pub missions_completed: u64,
    /// Missions that ended with an error, with the errors.
    pub mission_errors: Vec<String>,
    /// Restarts by the supervisor, per stage, over all missions.
    pub restarts_by_stage: BTreeMap<String, u64>,
    /// Restarts, all stages.
    pub restarts: u64,
    /// Hung stages killed by the heartbeat deadline.
    pub hangs_detected: u64,
    /// Detections produced (valid), all missions.
    pub detections_produced: u64,
    /// Detections applied, all missions.
    pub detections_applied: u64,
    /// Detections rejected.
    pub detections_rejected: u64,
    /// Missions whose `detections_applied != detections_produced`.
    pub exactly_once_violations: u64,
    /// Motion commands sent.
    pub commands_sent: u64,
    /// Commands executed.
    pub commands_executed: u64,
    /// Moves sent to the robot (counted by the arm processes), all missions.
    pub commands_to_robot: u64,
    /// Commands sent to the robot twice (by a restarted arm stage), all missions.
    pub commands_executed_twice: u64,
    /// Missions with a command sent to the robot twice.
    pub double_executions: u64,
    /// Commands outside the workspace.
    pub out_of_workspace_commands: u64,
    /// Steps measured, all missions.
    pub steps: u64,
    /// Wall time, seconds.
    pub wall_s: f64,
}

struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

/// Runs the soak.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let (config, _) = super::resolve::load(&args.config)?;
    anyhow::ensure!(
        args.min_gap_ms <= args.max_gap_ms,
        "--min-gap-ms must not exceed --max-gap-ms"
    );
    let exe = std::env::current_exe().context("locating the aod executable")?;
    let kills = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let by_stage: Arc<std::sync::Mutex<BTreeMap<String, u64>>> = Arc::default();
    let start = Instant::now();
    // The supervisor publishes its running stages' pids here; the killer picks from them.
    let live = LivePids::default();
    let killer = {
        let (kills, done, by_stage) = (kills.clone(), done.clone(), by_stage.clone());
        let live = live.clone();
        let (target, seed) = (args.kills, args.seed);
        let (lo, hi) = (args.min_gap_ms, args.max_gap_ms);
        std::thread::spawn(move || {
            let mut rng = SplitMix(seed);
            while !done.load(Ordering::Relaxed) && kills.load(Ordering::Relaxed) < target {
                let gap = lo + rng.next() % (hi - lo + 1);
                std::thread::sleep(Duration::from_millis(gap));
                let stage = StageId::ALL[(rng.next() % 5) as usize];
                if let Some(pid) = live.signal(stage, nix::sys::signal::Signal::SIGKILL) {
                    let n = kills.fetch_add(1, Ordering::Relaxed) + 1;
                    if let Ok(mut m) = by_stage.lock() {
                        *m.entry(stage.name().to_string()).or_insert(0) += 1;
                    }
                    tracing::info!("soak: kill {n}: {stage} (pid {pid})");
                }
            }
        })
    };
    let mut r = SoakReport::default();
    while kills.load(Ordering::Relaxed) < args.kills {
        r.missions += 1;
        let mut on_start = |_: &aod_pipeline::supervisor::StagePids| {};
        let out = supervise_with(
            &config,
            &exe,
            0,
            &mut |_| {},
            &mut on_start,
            &Supervision {
                faults: Vec::new(),
                live: live.clone(),
                ..Default::default()
            },
        );
        let s = &out.summary;
        match &out.error {
            None => r.missions_completed += 1,
            Some(e) => r
                .mission_errors
                .push(format!("mission {}: {e}", r.missions)),
        }
        for (k, v) in &s.faults.restarts_by_stage {
            *r.restarts_by_stage.entry(k.clone()).or_insert(0) += v;
        }
        r.restarts += s.restarts;
        r.hangs_detected += s.faults.events.iter().filter(|e| e.event == "hung").count() as u64;
        r.detections_produced += s.detections_produced;
        r.detections_applied += s.detections_applied;
        r.detections_rejected += s.faults.detections_rejected;
        if s.detections_applied != s.detections_produced {
            r.exactly_once_violations += 1;
        }
        r.commands_sent += s.faults.commands_sent;
        r.commands_executed += s.faults.commands_executed;
        r.commands_executed_twice += s.faults.commands_executed_twice;
        r.commands_to_robot += s.faults.commands_to_robot;
        if s.faults.commands_executed_twice > 0 {
            r.double_executions += 1;
        }
        r.out_of_workspace_commands += s.faults.out_of_workspace_commands;
        r.steps += s.steps;
        eprintln!(
            "mission {}: {} after {} steps, {} restarts; kills so far {}",
            r.missions,
            if out.error.is_some() {
                "error"
            } else {
                s.stop.as_str()
            },
            s.steps,
            s.restarts,
            kills.load(Ordering::Relaxed)
        );
    }
    done.store(true, Ordering::Relaxed);
    let _ = killer.join();
    r.kills = kills.load(Ordering::Relaxed);
    r.kills_by_stage = by_stage.lock().map(|m| m.clone()).unwrap_or_default();
    r.wall_s = start.elapsed().as_secs_f64();
    let text = serde_json::to_string_pretty(&r).context("encoding the report")?;
    println!("{text}");
    if let Some(path) = &args.json {
        std::fs::write(path, text + "\n")
            .with_context(|| format!("writing the report to {}", path.display()))?;
    }
    let ok = r.mission_errors.is_empty()
        && r.exactly_once_violations == 0
        && r.double_executions == 0
        && r.out_of_workspace_commands == 0;
    Ok(if ok { 0 } else { 1 })
}
