//! `aod record --config FILE --out FILE.mcap`: records a running loop's services into MCAP
//! (what `aod run --record` starts beside the stages; also usable alone, in another
//! terminal, while `aod run` or `aod stage` processes run).

use anyhow::Context;
use aod_pipeline::config::RecordProfile;
use aod_pipeline::ipc::Ipc;
use std::path::PathBuf;

/// Arguments of `aod record`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration of the loop to record (its `[ipc]` domain).
    #[arg(long, default_value = "config/mock.toml")]
    pub config: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Record the frame of every N-th step (0: no frames).
    #[arg(long, default_value_t = 1)]
    pub every: u64,
    /// The file's layout: `foxglove` (Foxglove's schemas and AOD's JSON records) or `ros2`
    /// (the MCAP ROS 2 profile, for `ros2 bag play`); absent: `[record] profile`, else
    /// `foxglove`.
    #[arg(long, visible_alias = "record-profile", value_name = "PROFILE")]
    pub profile: Option<RecordProfile>,
    /// Stop after this many commands (0: until SIGTERM/SIGINT).
    #[arg(long, default_value_t = 0)]
    pub commands: u64,
    /// The loop starts after the recorder is ready (`aod run` and `aod bench` say so): frames
    /// missing before the first one received count as missed too.
    #[arg(long)]
    pub from_start: bool,
    /// Run on these CPUs only, comma-separated (`aod run` and `aod bench` pass the CPUs
    /// their pinned stages leave free; empty: anywhere).
    #[arg(long, default_value = "", value_name = "LIST")]
    pub cpus: String,
}

/// Pins this process to `--cpus` (empty: nothing to do), before it starts any thread: an
/// observer beside pinned stages runs off their CPUs.
pub fn pin_to(cpus: &str) -> anyhow::Result<()> {
    let list = aod_pipeline::rt::parse_cpus(cpus)
        .map_err(anyhow::Error::msg)
        .context("--cpus")?;
    aod_pipeline::rt::pin(&list)
        .map_err(anyhow::Error::msg)
        .context("--cpus")
}

/// The CPUs `aod run`'s stages leave to its observers under `config`'s `[rt]` (empty:
/// anywhere).
pub fn housekeeping(config: &aod_pipeline::config::PipelineConfig) -> Vec<usize> {
    let probe = aod_pipeline::rt::Probe::this_process();
    let (in_force, _) = aod_pipeline::rt::decide(&config.file.rt, &probe);
    aod_pipeline::rt::housekeeping_cpus(&in_force, &probe.cpus)
}

/// The line `aod record` prints once it is subscribed.
pub const READY: &str = "recorder ready";

/// An observer process beside a run (`aod record`, `aod bridge`), kept to the observer
/// contract of [`aod_pipeline::child::Observer`] (ready line, SIGTERM, figures), its figures
/// read as one JSON line.
pub struct Observer(aod_pipeline::child::Observer);

impl Observer {
    /// Starts `exe ARGS...` (`what` names it in errors) and waits for its `ready` line.
    pub fn start(
        exe: &std::path::Path,
        args: &[std::ffi::OsString],
        what: &str,
        ready: &str,
    ) -> anyhow::Result<Self> {
        let mut cmd = std::process::Command::new(exe);
        cmd.args(args);
        let observer = aod_pipeline::child::Observer::start(what, cmd, Some(ready))
            .with_context(|| format!("starting the {what}"))?;
        Ok(Observer(observer))
    }

    /// Starts `exe SUBCOMMAND --config CONFIG --from-start --cpus LIST` (the observers `aod
    /// run` starts beside its stages: the bridge, the ROS 2 publisher) and waits for `ready`.
    pub fn beside_run(
        exe: &std::path::Path,
        subcommand: &str,
        config: &std::path::Path,
        cpus: &[usize],
        ready: &str,
    ) -> anyhow::Result<Self> {
        let args: [std::ffi::OsString; 6] = [
            subcommand.into(),
            "--config".into(),
            config.into(),
            "--from-start".into(),
            "--cpus".into(),
            aod_pipeline::rt::cpu_list(cpus).into(),
        ];
        Self::start(exe, &args, subcommand, ready)
    }

    /// Stops the observer (SIGTERM: it puts out what it has received) and returns its
    /// figures. A run that ends early (an error before this) leaves no observer behind: it
    /// is killed when dropped.
    pub fn finish<T: serde::de::DeserializeOwned>(self) -> anyhow::Result<T> {
        let what = self.0.name().to_string();
        let text = self.0.stop()?;
        serde_json::from_str(&text).with_context(|| format!("the {what}'s figures {text:?}"))
    }
}

/// Observes the loop of `config`'s domain as the iceoryx2 node `node` (stopped by `stop`
/// too, when given): subscribes, prints `ready` on stdout (what `aod run` waits for before it
/// starts a stage), hands every message to `output` until a stop request, then, as the last
/// node of the domain to leave, removes its management segment. The bridge's and the web
/// view's one loop.
pub fn observe_domain<O: crate::record::Output>(
    config: &aod_pipeline::config::PipelineConfig,
    node: &str,
    stop: Option<aod_pipeline::stop::Stop>,
    output: O,
    options: crate::record::ObserveOptions,
    ready: &str,
) -> anyhow::Result<crate::record::Observed<O>> {
    let mut ipc = Ipc::new(&config.file.ipc, node)
        .with_context(|| format!("{node}: connecting to shared memory"))?;
    if let Some(stop) = stop {
        ipc = ipc.stopped_by(stop);
    }
    let mut say_ready = || {
        println!("{ready}");
        let _ = std::io::Write::flush(&mut std::io::stdout());
    };
    let observed =
        crate::record::observe(&mut ipc, output, options, &mut say_ready, &mut |_| false)
            .with_context(|| node.to_string())?;
    drop(ipc);
    if let Err(e) = aod_pipeline::ipc::remove_domain_leftovers(&config.file.ipc) {
        tracing::debug!("cleaning up shared memory: {e}");
    }
    Ok(observed)
}

/// A recorder process beside a run.
pub struct Recorder(Observer);

impl Recorder {
    /// The arguments of `aod record` on `config`'s domain writing `out` in `profile`.
    pub fn args(
        config: &std::path::Path,
        out: &std::path::Path,
        every: u64,
        profile: RecordProfile,
        cpus: &[usize],
    ) -> Vec<std::ffi::OsString> {
        vec![
            "record".into(),
            "--config".into(),
            config.into(),
            "--out".into(),
            out.into(),
            "--every".into(),
            every.to_string().into(),
            "--profile".into(),
            profile.name().into(),
            "--from-start".into(),
            "--cpus".into(),
            aod_pipeline::rt::cpu_list(cpus).into(),
        ]
    }

    /// Starts `exe record` on `config`'s domain writing `out` in `profile`, and waits until
    /// it is subscribed.
    pub fn start(
        exe: &std::path::Path,
        config: &std::path::Path,
        out: &std::path::Path,
        every: u64,
        profile: RecordProfile,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        let what = format!("recorder of {}", out.display());
        let args = Self::args(config, out, every, profile, cpus);
        Observer::start(exe, &args, &what, READY).map(Recorder)
    }

    /// Stops the recorder (SIGTERM: it writes what it has received and closes the file) and
    /// returns what it wrote.
    pub fn finish(self) -> anyhow::Result<crate::record::RecordStats> {
        self.0.finish()
    }
}

/// Records until SIGTERM/SIGINT (or `--commands`), then prints what it wrote.
pub fn run(args: Args) -> anyhow::Result<u8> {
    pin_to(&args.cpus)?;
    let (config, _) = super::resolve::load(&args.config)?;
    let text = std::fs::read_to_string(&config.path)
        .with_context(|| format!("reading {}", config.path.display()))?;
    let mut ipc = Ipc::new(&config.file.ipc, "aod-recorder")
        .context("recorder: connecting to shared memory")?;
    let options = crate::record::RecordOptions {
        every: args.every,
        from_start: args.from_start,
        ..Default::default()
    };
    let path = config.path.display().to_string();
    let metadata = [("config", text.as_str()), ("config_path", path.as_str())];
    let want = args.commands;
    let mut ready = || {
        // `aod run` waits for this line before it starts a stage.
        println!("{READY}");
        let _ = std::io::Write::flush(&mut std::io::stdout());
    };
    let mut until = |s: &std::collections::BTreeMap<String, u64>| {
        want > 0 && s.get("/aod/command").copied().unwrap_or(0) >= want
    };
    let creating = || format!("creating {}", args.out.display());
    let stats = match args.profile.unwrap_or(config.file.record.profile) {
        RecordProfile::Foxglove => {
            let writer = crate::record::Writer::new(&args.out, &metadata).with_context(creating)?;
            crate::record::record(&mut ipc, writer, options, &mut ready, &mut until)
        }
        RecordProfile::Ros2 => {
            // The publisher's names and frames: `[ros2]`'s, or its defaults.
            let section = config.file.ros2.clone().unwrap_or_default();
            let mapping = crate::ros2::topics::Mapping::new(
                &section.base_frame,
                config.hand_eye,
                config.scenario.hemisphere,
                crate::ros2::topics::epoch_offset_now(),
            );
            let writer = crate::ros2::bag::Ros2Writer::new(
                &args.out,
                &metadata,
                &section.namespace,
                mapping,
            )
            .with_context(creating)?;
            crate::record::record(&mut ipc, writer, options, &mut ready, &mut until)
        }
    }
    .with_context(|| format!("recording into {}", args.out.display()))?;
    drop(ipc);
    // The last node of the domain to leave removes its management segment (the recorder
    // outlives the stages of `aod run`), so nothing stays in /dev/shm.
    if let Err(e) = aod_pipeline::ipc::remove_domain_leftovers(&config.file.ipc) {
        tracing::debug!("cleaning up shared memory: {e}");
    }
    eprintln!("{}: {}", args.out.display(), stats.render());
    println!(
        "{}",
        serde_json::to_string(&stats).context("encoding the recorder's figures")?
    );
    Ok(0)
}
