//! `aod bridge --config FILE`: publishes a running loop's services on Zenoh as its
//! `[bridge]` section says (what `aod run` starts beside the stages when the section is
//! there; also usable alone, in another terminal). See docs/remote.md.

use anyhow::Context;
use std::path::PathBuf;

/// Arguments of `aod bridge`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration of the loop to publish (its `[ipc]` domain and `[bridge]`).
    #[arg(long, default_value = "config/mock.toml")]
    pub config: PathBuf,
    /// The cell's name (instead of `[bridge] cell`; with it, a config without `[bridge]`
    /// serves, a peer with the endpoints given here).
    #[arg(long)]
    pub cell: Option<String>,
    /// Where to reach the desks (instead of `[bridge] connect` and `listen`).
    #[command(flatten)]
    pub endpoints: EndpointArgs,
    /// The loop starts after the bridge is ready (`aod run` and `aod bench` say so): frames
    /// missing before the first one received count as missed too.
    #[arg(long)]
    pub from_start: bool,
    /// Run on these CPUs only, comma-separated (`aod run` and `aod bench` pass the CPUs
    /// their pinned stages leave free; empty: anywhere).
    #[arg(long, default_value = "", value_name = "LIST")]
    pub cpus: String,
}

/// The Zenoh endpoints of `aod bridge` and `aod monitor`.
#[derive(Debug, clap::Args)]
pub struct EndpointArgs {
    /// A Zenoh endpoint to connect to (repeatable): a router, or a peer listening there.
    #[arg(long, value_name = "tcp/HOST:PORT")]
    pub connect: Vec<String>,
    /// A Zenoh endpoint to listen on (repeatable), for peers that connect to this one.
    #[arg(long, value_name = "tcp/HOST:PORT")]
    pub listen: Vec<String>,
}

impl EndpointArgs {
    /// Whether any endpoint was named.
    pub fn any(&self) -> bool {
        !self.connect.is_empty() || !self.listen.is_empty()
    }
}

/// The `[bridge]` section with the command line's overrides, checked as the config is.
fn section(
    args: &Args,
    config: &aod_pipeline::config::PipelineConfig,
) -> anyhow::Result<aod_pipeline::config::BridgeConfig> {
    use aod_stages::config_file::Validate;
    let mut b = match (&config.file.bridge, &args.cell) {
        (Some(b), _) => b.clone(),
        (None, Some(cell)) => aod_pipeline::config::BridgeConfig {
            cell: cell.clone(),
            mode: Default::default(),
            connect: Vec::new(),
            listen: Vec::new(),
            queue: 256,
            frames: Default::default(),
        },
        (None, None) => anyhow::bail!(
            "{}: no [bridge] section (cell, listen or connect) and no --cell",
            config.path.display()
        ),
    };
    if let Some(cell) = &args.cell {
        b.cell = cell.clone();
    }
    if args.endpoints.any() {
        b.connect = args.endpoints.connect.clone();
        b.listen = args.endpoints.listen.clone();
    }
    b.validate()
        .map_err(|e| anyhow::anyhow!("bridge: {}", e.within("bridge")))?;
    Ok(b)
}

/// The line `aod bridge` prints once it is subscribed and its Zenoh session is open.
pub const READY: &str = "bridge ready";

/// How long the bridge waits for a subscriber at the endpoints it connects to before the
/// stages start.
const CONNECT_WAIT: std::time::Duration = std::time::Duration::from_secs(3);

/// A bridge process beside a run.
pub struct Bridge(super::record::Observer);

impl Bridge {
    /// Starts `exe bridge` on `config` (on `cpus`; empty: anywhere) and waits until it is
    /// subscribed.
    pub fn start(
        exe: &std::path::Path,
        config: &std::path::Path,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        super::record::Observer::beside_run(exe, "bridge", config, cpus, READY).map(Bridge)
    }

    /// Stops the bridge (SIGTERM: it publishes what it has queued) and returns its figures.
    pub fn finish(self) -> anyhow::Result<crate::bridge::BridgeStats> {
        self.0.finish()
    }
}

/// Publishes until SIGTERM/SIGINT, then prints what it published.
pub fn run(args: Args) -> anyhow::Result<u8> {
    super::record::pin_to(&args.cpus)?;
    let (config, _) = super::resolve::load(&args.config)?;
    let bridge = section(&args, &config)?;
    let session = crate::bridge::Endpoints::of(&bridge)
        .open()
        .context("bridge: opening the Zenoh session")?;
    let output = crate::bridge::ZenohOutput::new(session, &bridge.cell, bridge.frames.compression);
    // Connecting is done in the background; give a desk or router named in `connect` a
    // moment to be reached before the stages start (never more than this).
    if !bridge.connect.is_empty() && !output.wait_for_subscriber(CONNECT_WAIT) {
        tracing::warn!(
            "bridge: no subscriber reached at {:?} yet; publishing anyway (nobody hears it until \
             one connects)",
            bridge.connect
        );
    }
    let frames_on = bridge.frames.compression != aod_pipeline::config::FrameCompression::Off;
    let options = crate::record::ObserveOptions {
        every: if frames_on { bridge.frames.every } else { 0 },
        // One frame in compression, one waiting: more would only be older.
        frame_queue: 2,
        frame_width: None,
        frame_interval: std::time::Duration::ZERO,
        small_queue: Some(bridge.queue),
        from_start: args.from_start,
        poll: crate::record::POLL,
    };
    let observed =
        super::record::observe_domain(&config, "aod-bridge", None, output, options, READY)?;
    let mut stats = observed.output.finish();
    stats.dropped = observed.small_dropped;
    stats.frames_dropped = observed.frames_dropped;
    stats.frames_missed = observed.frames_missed;
    stats.frames_skipped = observed.frames_skipped;
    eprintln!("bridge {}: {}", bridge.cell, stats.render());
    println!(
        "{}",
        serde_json::to_string(&stats).context("encoding the bridge's figures")?
    );
    Ok(0)
}
