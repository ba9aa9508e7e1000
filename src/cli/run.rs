//! `aod run --config FILE`: the whole loop, five stage processes over shared memory, with
//! live progress on stderr and a summary on stdout (`--json FILE` for machines).
//!
//! Exit status: 0 when the target was reached, 2 when the step limit came first, 3 when the
//! robot made a safety stop (the loop halted, the arm holds), 1 on any other error.

use anyhow::Context;
use aod_pipeline::config::PipelineConfig;
use aod_pipeline::stop::{self, Stop};
use aod_pipeline::supervisor::{Outcome, run_in_process};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Arguments of `aod run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration.
    #[arg(long, default_value = "config/mock.toml")]
    pub config: PathBuf,
    /// Also write the summary as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Run the stages as threads of this process (in-process transport) instead of processes.
    #[arg(long)]
    pub in_process: bool,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
    /// Inject a fault (repeatable), e.g. `crash:estimate@step=5`, `hang:detect@step=3`,
    /// `delay:plan=40ms`, `drop:capture=0.2`, `corrupt:detect=nan`,
    /// `black-frames:capture@step=4..6`, `stale-shm` (see docs/faults.md).
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// Record every message of the run into this MCAP file (overrides `[record] file`).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Record the frame of every N-th step (0: no frames; overrides `[record] every`).
    #[arg(long, value_name = "N")]
    pub record_every: Option<u64>,
    /// The recording's layout: `foxglove` or `ros2` (the MCAP ROS 2 profile, for `ros2 bag
    /// play`; docs/recording.md); overrides `[record] profile`.
    #[arg(long, value_name = "PROFILE")]
    pub record_profile: Option<aod_pipeline::config::RecordProfile>,
    /// Serve the run live in a browser at this address (`aod monitor --web` beside the
    /// stages; see docs/web.md).
    #[arg(long, value_name = "ADDR")]
    pub web: Option<std::net::SocketAddr>,
    /// Let `--web` bind an address other than loopback.
    #[arg(long, requires = "web")]
    pub web_public: bool,
    /// Keep the mission in this directory: started again on it after the supervisor died,
    /// `aod run` finishes that mission; a finished one is not redone (docs/faults.md).
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Start a new mission in `--run-dir`, removing the last one's files.
    #[arg(long, requires = "run_dir")]
    pub new: bool,
}

/// The mission of `--run-dir`: taken, resumed, or finished already (its exit status).
type Taken = (
    Option<Arc<Mutex<aod_pipeline::mission::Mission>>>,
    Option<aod_pipeline::mission::Restored>,
);

fn take_mission(args: &Args, config: &PipelineConfig) -> anyhow::Result<Result<Taken, u8>> {
    use aod_pipeline::mission::{self, Opened};
    let Some(dir) = &args.run_dir else {
        return Ok(Ok((None, None)));
    };
    anyhow::ensure!(
        !args.in_process,
        "--run-dir needs the stages as processes (not --in-process)"
    );
    // The stages of a supervisor that died stop by themselves within their stop timeout.
    let wait =
        Duration::from_millis(config.file.supervisor.stop_timeout_ms) + Duration::from_secs(5);
    let opened = mission::open(dir, config, args.new, wait)
        .with_context(|| format!("the run directory {}", dir.display()))?;
    Ok(match opened {
        Opened::Finished {
            rendered,
            json,
            code,
        } => {
            eprintln!(
                "aod: the mission in {} has finished: it is not redone (`--new` starts another)",
                dir.display()
            );
            print!("{rendered}");
            if let Some(path) = &args.json {
                std::fs::write(path, json)
                    .with_context(|| format!("writing the summary to {}", path.display()))?;
            }
            Err(code)
        }
        Opened::Start(m) => Ok((Some(Arc::new(Mutex::new(m))), None)),
        Opened::Resume(m, r) => {
            eprintln!(
                "aod: resuming the mission in {} after {} step(s)",
                dir.display(),
                r.history.len()
            );
            Ok((Some(Arc::new(Mutex::new(m))), Some(r)))
        }
    })
}

/// Runs the loop.
pub fn run(args: Args) -> anyhow::Result<u8> {
    // SIGTERM/SIGINT become one stop request that wakes the supervisor's listener, or every
    // stage thread and the listener of `--in-process`, at once. Taken first, before the
    // preflight or the run starts a thread, so that every thread blocks them.
    let stop = Stop::new();
    stop::on_termination_signals(&stop).context("taking SIGTERM/SIGINT")?;
    // Everything the config names is checked before a process starts, and every problem is
    // reported at once (what `aod check` prints).
    let preflight = crate::preflight::check(&args.config);
    let (config, hardware) = match preflight.loaded {
        Some(loaded) if preflight.failures().next().is_none() => loaded,
        _ => {
            let failures: Vec<String> = preflight
                .failures()
                .map(|i| format!("  {}: {}", i.item, i.detail))
                .collect();
            anyhow::bail!(
                "{}: {} problem(s), nothing was started:\n{}",
                args.config.display(),
                failures.len(),
                failures.join("\n")
            );
        }
    };
    // The supervisor listens over iceoryx2; the other transports are for `aod bench`.
    let transport = config.file.ipc.transport;
    if transport != aod_pipeline::config::TransportKind::Iceoryx2 && !args.in_process {
        anyhow::bail!(
            "{}: field `ipc.transport`: `aod run` connects its stages over iceoryx2 only (the \
             {} transport is for `aod bench`)",
            args.config.display(),
            transport.label()
        );
    }
    let (mission, restored) = match take_mission(&args, &config)? {
        Ok(taken) => taken,
        Err(code) => return Ok(code),
    };
    let quiet = args.quiet;
    let mut progress = |p: &aod_pipeline::monitor::Progress| {
        if !quiet {
            eprintln!("{p}");
        }
    };
    let record_file = args.record.clone().or(config.file.record.file.clone());
    let every = args.record_every.or(config.file.record.every).unwrap_or(1);
    let profile = args.record_profile.unwrap_or(config.file.record.profile);
    anyhow::ensure!(
        record_file.is_none() || !args.in_process,
        "--record needs the stages as processes (not --in-process)"
    );
    // The observers run off the pinned stages' CPUs.
    let free = super::record::housekeeping(&config);
    let recorder = match &record_file {
        Some(out) => {
            let exe = std::env::current_exe().context("locating the aod executable")?;
            Some(super::record::Recorder::start(
                &exe,
                &config.path,
                out,
                every,
                profile,
                &free,
            )?)
        }
        None => None,
    };
    anyhow::ensure!(
        config.file.bridge.is_none() || !args.in_process,
        "[bridge] needs the stages as processes (not --in-process)"
    );
    let bridge = match &config.file.bridge {
        Some(_) => {
            let exe = std::env::current_exe().context("locating the aod executable")?;
            Some(super::bridge::Bridge::start(&exe, &config.path, &free)?)
        }
        None => None,
    };
    anyhow::ensure!(
        config.file.ros2.is_none() || !args.in_process,
        "[ros2] needs the stages as processes (not --in-process)"
    );
    let ros2 = match &config.file.ros2 {
        Some(_) => {
            let exe = std::env::current_exe().context("locating the aod executable")?;
            Some(super::ros2::Ros2::start(&exe, &config.path, &free)?)
        }
        None => None,
    };
    anyhow::ensure!(
        args.web.is_none() || !args.in_process,
        "--web needs the stages as processes (not --in-process)"
    );
    let web = match args.web {
        Some(addr) => {
            let exe = std::env::current_exe().context("locating the aod executable")?;
            Some(super::monitor::Web::start(
                &exe,
                &config.path,
                addr,
                args.web_public,
                &free,
            )?)
        }
        None => None,
    };
    let Outcome { summary, error } = if args.in_process {
        run_in_process(&config, &hardware, &stop, &mut progress)
    } else {
        let exe = std::env::current_exe().context("locating the aod executable")?;
        let mut on_start = |pids: &aod_pipeline::supervisor::StagePids| {
            let list: Vec<String> = pids.iter().map(|(s, p)| format!("{s}={p}")).collect();
            tracing::info!("stages started: {}", list.join(" "));
        };
        let faults = aod_pipeline::fault::parse_all(args.faults.iter().map(String::as_str))
            .context("parsing --fault")?;
        // Under systemd (`Type=notify`): the one place its variables are read.
        let notify = aod_pipeline::notify::Notifier::from_values(
            std::env::var_os("NOTIFY_SOCKET").as_deref(),
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            std::process::id(),
        )
        .context("the systemd notification variables")?;
        let extra = aod_pipeline::supervisor::Supervision {
            faults,
            stop: stop.clone(),
            notify: std::sync::Arc::new(notify),
            mission: mission.clone(),
            restored,
        };
        aod_pipeline::supervisor::supervise_with(
            &config,
            &exe,
            0,
            &mut progress,
            &mut on_start,
            &extra,
        )
    };
    let recorded = recorder.map(super::record::Recorder::finish).transpose()?;
    let bridged = bridge.map(super::bridge::Bridge::finish).transpose()?;
    let served = web.map(super::monitor::Web::finish).transpose()?;
    let published = ros2.map(super::ros2::Ros2::finish).transpose()?;
    use std::fmt::Write;
    let mut printed = summary.render();
    if let Some(w) = &served {
        let _ = writeln!(
            printed,
            "web view {}: {} requests, {} events, {} pictures",
            w.addr, w.server.requests, w.server.events, w.server.pictures
        );
    }
    if let (Some(b), Some(c)) = (&bridged, &config.file.bridge) {
        let _ = writeln!(printed, "bridge aod/{}/*: {}", c.cell, b.render());
    }
    if let (Some(r), Some(out)) = (&recorded, &record_file) {
        let _ = writeln!(printed, "recording {}: {}", out.display(), r.render());
    }
    if let (Some(p), Some(c)) = (&published, &config.file.ros2) {
        let _ = writeln!(printed, "ros2 {}: {}", c.namespace, p.render());
    }
    print!("{printed}");
    let mut value = serde_json::to_value(&summary).context("encoding the summary")?;
    if let Some(map) = value.as_object_mut() {
        if let Some(r) = &recorded {
            map.insert(
                "record".into(),
                serde_json::to_value(r).context("encoding the recorder's figures")?,
            );
        }
        if let Some(w) = &served {
            map.insert(
                "web".into(),
                serde_json::to_value(w).context("encoding the web view's figures")?,
            );
        }
        if let Some(b) = &bridged {
            map.insert(
                "bridge".into(),
                serde_json::to_value(b).context("encoding the bridge's figures")?,
            );
        }
        if let Some(p) = &published {
            map.insert(
                "ros2".into(),
                serde_json::to_value(p).context("encoding the publisher's figures")?,
            );
        }
    }
    let text = serde_json::to_string_pretty(&value).context("encoding the summary")? + "\n";
    if let Some(path) = &args.json {
        std::fs::write(path, &text)
            .with_context(|| format!("writing the summary to {}", path.display()))?;
    }
    let code = if summary.reached { 0 } else { 2 };
    if let Some(m) = &mission
        && error.is_none()
        && summary.stop != "incomplete"
    {
        let mut m = m
            .lock()
            .map_err(|_| anyhow::anyhow!("the mission's lock was poisoned"))?;
        m.finish(&text, &printed, code)
            .context("marking the mission finished")?;
    }
    if let Some(e @ aod_pipeline::supervisor::RunError::SafetyStop(_)) = error {
        eprintln!("aod: {e}");
        return Ok(3);
    }
    if let Some(e) = error {
        return Err(anyhow::Error::new(e).context("the run did not finish"));
    }
    Ok(code)
}
