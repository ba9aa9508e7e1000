//! `aod run --config FILE`: the whole loop, five stage processes over shared memory, with
//! live progress on stderr and a summary on stdout (`--json FILE` for machines).
//!
//! Exit status: 0 when the target was reached, 2 when the step limit came first, 3 when the
//! robot made a safety stop (the loop halted, the arm holds), 1 on any other error.

use anyhow::Context;
use aod_pipeline::stop::{self, Stop};
use aod_pipeline::supervisor::{Outcome, run_in_process};
use std::path::PathBuf;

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
    /// Serve the run live in a browser at this address (`aod monitor --web` beside the
    /// stages; see docs/web.md).
    #[arg(long, value_name = "ADDR")]
    pub web: Option<std::net::SocketAddr>,
    /// Let `--web` bind an address other than loopback.
    #[arg(long, requires = "web")]
    pub web_public: bool,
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
    let quiet = args.quiet;
    let mut progress = |p: &aod_pipeline::monitor::Progress| {
        if !quiet {
            eprintln!("{p}");
        }
    };
    let record_file = args.record.clone().or(config.file.record.file.clone());
    let every = args.record_every.or(config.file.record.every).unwrap_or(1);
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
            ..Default::default()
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
    print!("{}", summary.render());
    if let Some(w) = &served {
        println!(
            "web view {}: {} requests, {} events, {} pictures",
            w.addr, w.server.requests, w.server.events, w.server.pictures
        );
    }
    if let (Some(b), Some(c)) = (&bridged, &config.file.bridge) {
        println!("bridge aod/{}/*: {}", c.cell, b.render());
    }
    if let (Some(r), Some(out)) = (&recorded, &record_file) {
        println!("recording {}: {}", out.display(), r.render());
    }
    if let Some(path) = &args.json {
        let mut value = serde_json::to_value(&summary).context("encoding the summary")?;
        if let (Some(r), Some(map)) = (&recorded, value.as_object_mut()) {
            map.insert(
                "record".into(),
                serde_json::to_value(r).context("encoding the recorder's figures")?,
            );
        }
        if let (Some(w), Some(map)) = (&served, value.as_object_mut()) {
            map.insert(
                "web".into(),
                serde_json::to_value(w).context("encoding the web view's figures")?,
            );
        }
        if let (Some(b), Some(map)) = (&bridged, value.as_object_mut()) {
            map.insert(
                "bridge".into(),
                serde_json::to_value(b).context("encoding the bridge's figures")?,
            );
        }
        let text = serde_json::to_string_pretty(&value).context("encoding the summary")?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("writing the summary to {}", path.display()))?;
    }
    if let Some(e @ aod_pipeline::supervisor::RunError::SafetyStop(_)) = error {
        eprintln!("aod: {e}");
        return Ok(3);
    }
    if let Some(e) = error {
        return Err(anyhow::Error::new(e).context("the run did not finish"));
    }
    Ok(if summary.reached { 0 } else { 2 })
}
