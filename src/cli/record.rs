//! `aod record --config FILE --out FILE.mcap`: records a running loop's services into MCAP
//! (what `aod run --record` starts beside the stages; also usable alone, in another
//! terminal, while `aod run` or `aod stage` processes run).

use anyhow::Context;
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

/// An observer process beside a run (`aod record`, `aod bridge`): started (and subscribed)
/// before the stages, stopped after them. Its contract: it prints `ready` on its first line
/// once subscribed, and on SIGTERM it finishes its output and prints its figures as one JSON
/// line.
pub struct Observer {
    child: std::process::Child,
    stdout: std::io::BufReader<std::process::ChildStdout>,
    what: String,
}

impl Observer {
    /// Starts `exe ARGS...` (`what` names it in errors) and waits for its `ready` line.
    pub fn start(
        exe: &std::path::Path,
        args: &[std::ffi::OsString],
        what: &str,
        ready: &str,
    ) -> anyhow::Result<Self> {
        use std::io::BufRead;
        let mut child = std::process::Command::new(exe)
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the {what}"))?;
        let stdout = child
            .stdout
            .take()
            .with_context(|| format!("the {what}'s standard output"))?;
        let mut stdout = std::io::BufReader::new(stdout);
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .with_context(|| format!("waiting for the {what}"))?;
        if line.trim() != ready {
            let _ = child.kill();
            let _ = child.wait();
            anyhow::bail!("the {what} did not start (it said {:?})", line.trim());
        }
        Ok(Observer {
            child,
            stdout,
            what: what.to_string(),
        })
    }

    /// Stops the observer (SIGTERM: it puts out what it has received) and returns its
    /// figures.
    pub fn finish<T: serde::de::DeserializeOwned>(mut self) -> anyhow::Result<T> {
        use std::io::Read;
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        let mut text = String::new();
        self.stdout
            .read_to_string(&mut text)
            .with_context(|| format!("reading the {}'s figures", self.what))?;
        let status = self
            .child
            .wait()
            .with_context(|| format!("waiting for the {}", self.what))?;
        anyhow::ensure!(status.success(), "the {} failed ({status})", self.what);
        serde_json::from_str(text.trim())
            .with_context(|| format!("the {}'s figures {:?}", self.what, text.trim()))
    }
}

impl Drop for Observer {
    /// A run that ends early (an error before [`Observer::finish`]) leaves no observer behind.
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A recorder process beside a run.
pub struct Recorder(Observer);

impl Recorder {
    /// The arguments of `aod record` on `config`'s domain writing `out`.
    pub fn args(
        config: &std::path::Path,
        out: &std::path::Path,
        every: u64,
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
            "--from-start".into(),
            "--cpus".into(),
            aod_pipeline::rt::cpu_list(cpus).into(),
        ]
    }

    /// Starts `exe record` on `config`'s domain writing `out`, and waits until it is
    /// subscribed.
    pub fn start(
        exe: &std::path::Path,
        config: &std::path::Path,
        out: &std::path::Path,
        every: u64,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        let what = format!("recorder of {}", out.display());
        Observer::start(exe, &Self::args(config, out, every, cpus), &what, READY).map(Recorder)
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
    let stats = crate::record::record(
        &mut ipc,
        &args.out,
        &metadata,
        options,
        &mut ready,
        &mut |s| want > 0 && s.get("/aod/command").copied().unwrap_or(0) >= want,
    )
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
