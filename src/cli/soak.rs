//! `aod soak --kills N`: random stages, and the supervisor itself, SIGKILLed at random
//! (seeded) times over a long mock run, until `N` kills. Every mission is an `aod run --run-dir
//! DIR` process: a killed stage is restarted by its supervisor, a killed supervisor's mission is
//! resumed by the next `aod run` on DIR (its stages stop by themselves), and a finished mission
//! is followed by the next. With `--protective-stops M` every M-th mission also gets a
//! protective stop that the UR client clears by itself (`on_protective_stop = "recover"`).
//! Prints the supervision and exactly-once figures summed over the missions, and how many
//! missions took another path than an uninterrupted mission of the same config (`--json FILE`
//! for machines).
//!
//! Exit status: 0 when every mission completed with every detection applied exactly once, no
//! command executed twice, none outside the workspace and the uninterrupted mission's
//! trajectory; 1 otherwise.

use anyhow::Context;
use aod_pipeline::msg::StageId;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Arguments of `aod soak`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration (a fast one: config/faults/soak.toml, or
    /// config/faults/soak-ur.toml for protective stops).
    #[arg(long, default_value = "config/faults/soak.toml")]
    pub config: PathBuf,
    /// Stop after this many kills (the mission in progress is finished).
    #[arg(long, default_value_t = 200)]
    pub kills: u64,
    /// Seed of the kill schedule (which process, when) and of the protective stops' steps.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Shortest pause between two kills, milliseconds.
    #[arg(long, default_value_t = 100)]
    pub min_gap_ms: u64,
    /// Longest pause between two kills, milliseconds.
    #[arg(long, default_value_t = 600)]
    pub max_gap_ms: u64,
    /// The share of the kills aimed at the supervisor (`aod run`) instead of a stage.
    #[arg(long, default_value_t = 0.06)]
    pub supervisor_kills: f64,
    /// Inject a protective stop into every M-th mission, at a step drawn from the seed (0:
    /// none). Needs `[arm] backend = "ur"` with `on_protective_stop = "recover"`.
    #[arg(long, default_value_t = 0, value_name = "M")]
    pub protective_stops: u64,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The soak's figures.
#[derive(Debug, Default, Serialize)]
pub struct SoakReport {
    /// Processes SIGKILLed by the soak (stages and supervisors).
    pub kills: u64,
    /// Kills per stage, and of the supervisor (`supervisor`).
    pub kills_by_stage: BTreeMap<String, u64>,
    /// Supervisors SIGKILLed (their missions resumed by the next `aod run`).
    pub supervisor_kills: u64,
    /// Missions started.
    pub missions: u64,
    /// Missions that ended normally (target reached or step limit).
    pub missions_completed: u64,
    /// Missions resumed by a later supervisor, and how often in all.
    pub missions_resumed: u64,
    /// Resumptions, all missions.
    pub resumptions: u64,
    /// Missions that ended with an error, with the errors.
    pub mission_errors: Vec<String>,
    /// Restarts by the supervisors, per stage, over all missions.
    pub restarts_by_stage: BTreeMap<String, u64>,
    /// Restarts, all stages.
    pub restarts: u64,
    /// Hung stages killed by the heartbeat deadline.
    pub hangs_detected: u64,
    /// Protective stops injected (one in every `--protective-stops`-th mission).
    pub protective_stops_injected: u64,
    /// Protective stops the UR client cleared by itself.
    pub protective_stops_recovered: u64,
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
    /// The uninterrupted mission's trajectory length (the reference, run first, unkilled).
    pub reference_steps: u64,
    /// Missions whose trajectory is not the uninterrupted mission's.
    pub trajectory_mismatches: u64,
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

/// The soak's directory (the missions' run directories and summaries), removed at its end.
struct Work(PathBuf);

impl Work {
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Work {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Every `aod stage` child of `pid` (from /proc): (stage, pid).
fn stages_of(pid: u32) -> Vec<(StageId, u32)> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for e in dir.filter_map(Result::ok) {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: comm may hold spaces, so split after the last ')'.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|v| v.parse::<u32>().ok());
        if ppid != Some(pid) {
            continue;
        }
        let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
        let args: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
        if let Some(i) = args.iter().position(|a| *a == b"stage")
            && let Some(stage) = args
                .get(i + 1)
                .and_then(|n| std::str::from_utf8(n).ok())
                .and_then(StageId::from_name)
        {
            out.push((stage, p));
        }
    }
    out
}

/// One `aod run` of a mission: its exit status (`None`: killed by a signal) and stderr's
/// tail.
fn run_once(
    exe: &Path,
    config: &Path,
    dir: &Path,
    json: &Path,
    faults: &[String],
    current: &AtomicU32,
) -> anyhow::Result<(Option<i32>, String)> {
    let mut cmd = Command::new(exe);
    cmd.args(["run", "--quiet", "--config"])
        .arg(config)
        .arg("--run-dir")
        .arg(dir)
        .arg("--json")
        .arg(json)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for f in faults {
        cmd.arg("--fault").arg(f);
    }
    let mut child = cmd.spawn().context("starting `aod run`")?;
    current.store(child.id(), Ordering::SeqCst);
    // stderr is drained on a thread, its tail kept for the report.
    let tail = child.stderr.take().map(|mut e| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = std::io::Read::read_to_string(&mut e, &mut text);
            let lines: Vec<&str> = text.lines().collect();
            lines[lines.len().saturating_sub(5)..].join("\n")
        })
    });
    // Polled, not waited on: the killer must not pick the pid once it is reaped.
    let status = loop {
        if let Some(s) = child.try_wait().context("waiting for `aod run`")? {
            break s;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    current.store(0, Ordering::SeqCst);
    let tail = tail.and_then(|t| t.join().ok()).unwrap_or_default();
    Ok((status.code(), tail))
}

/// Adds one finished mission's summary to the report; whether its trajectory is `reference`.
fn absorb(r: &mut SoakReport, s: &serde_json::Value, reference: &serde_json::Value) {
    let n = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    if let Some(m) = s["restarts_by_stage"].as_object() {
        for (k, v) in m {
            *r.restarts_by_stage.entry(k.clone()).or_insert(0) += n(v);
        }
    }
    r.restarts += n(&s["restarts"]);
    r.hangs_detected += s["events"]
        .as_array()
        .map_or(0, |e| e.iter().filter(|e| e["event"] == "hung").count())
        as u64;
    r.protective_stops_recovered += s["protective_stops_recovered"]
        .as_array()
        .map_or(0, Vec::len) as u64;
    r.detections_produced += n(&s["detections_produced"]);
    r.detections_applied += n(&s["detections_applied"]);
    r.detections_rejected += n(&s["detections_rejected"]);
    if s["detections_applied"] != s["detections_produced"] {
        r.exactly_once_violations += 1;
    }
    r.commands_sent += n(&s["commands_sent"]);
    r.commands_executed += n(&s["commands_executed"]);
    r.commands_to_robot += n(&s["commands_to_robot"]);
    r.commands_executed_twice += n(&s["commands_executed_twice"]);
    if n(&s["commands_executed_twice"]) > 0 {
        r.double_executions += 1;
    }
    r.out_of_workspace_commands += n(&s["out_of_workspace_commands"]);
    r.steps += n(&s["steps"]);
    if s["trajectory"] != *reference {
        r.trajectory_mismatches += 1;
    }
}

/// Runs the soak.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let (config, hardware) = super::resolve::load(&args.config)?;
    anyhow::ensure!(
        args.min_gap_ms <= args.max_gap_ms,
        "--min-gap-ms must not exceed --max-gap-ms"
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.supervisor_kills),
        "--supervisor-kills must be a share within 0..=1, got {}",
        args.supervisor_kills
    );
    if args.protective_stops > 0 {
        let recovers =
            config.file.arm.backend == aod_pipeline::config::ArmBackend::Ur
                && hardware.tables().ur.as_ref().is_some_and(|u| {
                    u.on_protective_stop == aod_stages::ur::OnProtectiveStop::Recover
                });
        anyhow::ensure!(
            recovers,
            "{}: --protective-stops needs `[arm] backend = \"ur\"` with `[arm.ur] \
             on_protective_stop = \"recover\"` (config/faults/soak-ur.toml)",
            args.config.display()
        );
    }
    let exe = std::env::current_exe().context("locating the aod executable")?;
    let work = Work(std::env::temp_dir().join(format!("aod-soak-{}", std::process::id())));
    std::fs::create_dir_all(work.path())
        .with_context(|| format!("making the soak's directory {}", work.path().display()))?;
    let mut r = SoakReport::default();
    let start = Instant::now();
    // The uninterrupted mission, before any kill: every mission must take its path.
    let current = Arc::new(AtomicU32::new(0));
    let ref_json = work.path().join("reference.json");
    let (code, tail) = run_once(
        &exe,
        &args.config,
        &work.path().join("reference"),
        &ref_json,
        &[],
        &current,
    )?;
    anyhow::ensure!(
        matches!(code, Some(0 | 2)),
        "the uninterrupted mission failed ({code:?}): {tail}"
    );
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&ref_json).context("reading the uninterrupted mission")?,
    )
    .context("the uninterrupted mission's summary")?;
    r.reference_steps = reference["steps"].as_u64().unwrap_or(0);
    let reference = reference["trajectory"].clone();
    let kills = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let by_stage: Arc<std::sync::Mutex<BTreeMap<String, u64>>> = Arc::default();
    let killer = {
        let (kills, done, by_stage) = (kills.clone(), done.clone(), by_stage.clone());
        let current = current.clone();
        let (target, seed, share) = (args.kills, args.seed, args.supervisor_kills);
        let (lo, hi) = (args.min_gap_ms, args.max_gap_ms);
        std::thread::spawn(move || {
            let mut rng = SplitMix(seed);
            while !done.load(Ordering::Relaxed) && kills.load(Ordering::Relaxed) < target {
                let gap = lo + rng.next() % (hi - lo + 1);
                std::thread::sleep(Duration::from_millis(gap));
                let u = (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
                let stage = StageId::ALL[(rng.next() % 5) as usize];
                let sup = current.load(Ordering::SeqCst);
                if sup == 0 {
                    continue;
                }
                let (what, pid) = if u < share {
                    ("supervisor".to_string(), Some(sup))
                } else {
                    let pid = stages_of(sup)
                        .into_iter()
                        .find(|(s, _)| *s == stage)
                        .map(|(_, p)| p);
                    (stage.name().to_string(), pid)
                };
                let Some(pid) = pid.and_then(|p| i32::try_from(p).ok()) else {
                    continue;
                };
                let killed = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(pid),
                    nix::sys::signal::Signal::SIGKILL,
                );
                if killed.is_ok() {
                    let n = kills.fetch_add(1, Ordering::Relaxed) + 1;
                    if let Ok(mut m) = by_stage.lock() {
                        *m.entry(what.clone()).or_insert(0) += 1;
                    }
                    tracing::info!("soak: kill {n}: {what} (pid {pid})");
                }
            }
        })
    };
    let mut seeds = SplitMix(args.seed ^ 0x5EED);
    let max_steps = config.file.max_steps.max(2);
    while kills.load(Ordering::Relaxed) < args.kills {
        r.missions += 1;
        let dir = work.path().join(format!("mission-{}", r.missions));
        let json = work.path().join(format!("mission-{}.json", r.missions));
        let mut faults = Vec::new();
        if args.protective_stops > 0 && r.missions % args.protective_stops == 0 {
            let step = 1 + seeds.next() % (max_steps - 1);
            faults.push(format!("protective-stop:arm@step={step}"));
            r.protective_stops_injected += 1;
        }
        let mut resumed = 0;
        let outcome = loop {
            let (code, tail) = run_once(&exe, &args.config, &dir, &json, &faults, &current)?;
            match code {
                // SIGKILLed: the next supervisor resumes the mission.
                None if resumed < 10_000 => {
                    resumed += 1;
                    r.supervisor_kills += 1;
                }
                Some(0 | 2) => break Ok(()),
                _ => break Err(format!("exit status {code:?}: {tail}")),
            }
        };
        r.resumptions += resumed;
        r.missions_resumed += u64::from(resumed > 0);
        let summary = std::fs::read_to_string(&json)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
        match (&outcome, &summary) {
            (Ok(()), Some(s)) => {
                r.missions_completed += 1;
                absorb(&mut r, s, &reference);
            }
            (Ok(()), None) => r
                .mission_errors
                .push(format!("mission {}: no summary", r.missions)),
            (Err(e), _) => r
                .mission_errors
                .push(format!("mission {}: {e}", r.missions)),
        }
        eprintln!(
            "mission {}: {} after {} steps, {} restarts, resumed {resumed} time(s); kills so far {}",
            r.missions,
            if outcome.is_err() { "error" } else { "done" },
            summary
                .as_ref()
                .map_or(0, |s| s["steps"].as_u64().unwrap_or(0)),
            summary
                .as_ref()
                .map_or(0, |s| s["restarts"].as_u64().unwrap_or(0)),
            kills.load(Ordering::Relaxed)
        );
        // A finished mission's directory is not needed again.
        let _ = std::fs::remove_dir_all(&dir);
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
        && r.out_of_workspace_commands == 0
        && r.trajectory_mismatches == 0;
    Ok(if ok { 0 } else { 1 })
}
