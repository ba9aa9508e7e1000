//! `aod monitor`: watching cells.
//!
//! - `--zenoh [--connect ENDPOINT] [--listen ENDPOINT] [--record FILE.mcap]`: on a desk, the
//!   live progress lines and latency tables of every cell it hears on `aod/**` (published by
//!   `aod bridge`), optionally written into an MCAP file of its own. See docs/remote.md.
//! - `--web [ADDR]`: the same cells in a browser page served at ADDR (`crate::web`); without
//!   `--zenoh`, the loop on this machine, read from its shared memory (`--config` names its
//!   domain) as an observer that never stalls it. See docs/web.md.

use crate::bridge::{Endpoints, RemoteMonitor, service_of};
use anyhow::Context;
use aod_drivers::mcap::{ChannelId, McapSink};
use aod_pipeline::config::BridgeMode;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use zenoh::Wait;

/// Arguments of `aod monitor`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Listen to the cells over Zenoh.
    #[arg(long)]
    pub zenoh: bool,
    /// Serve the live page at this address (default 127.0.0.1:8080): the cells heard over
    /// Zenoh, or without `--zenoh` the local loop of `--config`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_WEB)]
    pub web: Option<std::net::SocketAddr>,
    /// Let `--web` bind an address other than loopback (anyone who reaches it sees the
    /// cell; nothing on the page changes anything).
    #[arg(long)]
    pub public: bool,
    /// The pipeline configuration of the local loop (`--web` without `--zenoh`: its `[ipc]`
    /// domain).
    #[arg(long, default_value = "config/mock.toml")]
    pub config: PathBuf,
    /// The local loop's name on the page.
    #[arg(long, default_value = "local")]
    pub cell: String,
    /// Follow the web view at this address as a browser would (its events, and each new
    /// picture) until SIGTERM, then print what it got: the client `aod bench --observers web`
    /// runs beside the web view.
    #[arg(long, value_name = "ADDR", conflicts_with_all = ["zenoh", "web"])]
    pub follow: Option<std::net::SocketAddr>,
    /// The loop starts after the web view is ready (`aod run --web` says so): frames missing
    /// before the first one received count as missed too.
    #[arg(long)]
    pub from_start: bool,
    /// Where to hear the cells: a router or bridges listening there, or bridges that
    /// connect to this desk.
    #[command(flatten)]
    pub endpoints: super::bridge::EndpointArgs,
    /// Connect as a client of a router instead of as a peer.
    #[arg(long)]
    pub client: bool,
    /// Also write everything heard into this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Exit after this many runs have ended (a command with a stop code; 0: until SIGINT).
    #[arg(long, default_value_t = 0)]
    pub runs: u64,
    /// Run on these CPUs only, comma-separated (`aod run` and `aod bench` pass the CPUs
    /// their pinned stages leave free; empty: anywhere).
    #[arg(long, default_value = "", value_name = "LIST")]
    pub cpus: String,
}

/// The line printed once the subscriber is declared.
pub const READY: &str = "monitor listening on aod/**";

/// The line `aod monitor --web` prints on stdout once it serves the page and (for the local
/// loop) is subscribed; the address served is on stderr before it.
pub const WEB_READY: &str = "web view ready";

/// Where `--web` serves by default.
pub const DEFAULT_WEB: &str = "127.0.0.1:8080";

/// What `aod monitor --web` did, printed as one JSON line on stdout when it ends (the
/// figures `aod run --web` reads).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct WebStats {
    /// The address served.
    pub addr: String,
    /// The server's figures.
    pub server: crate::web::http::ServerStats,
    /// What the page's hub took.
    pub heard: crate::web::Heard,
    /// What became of the local loop's frames (zeros over Zenoh).
    pub pictures: crate::web::source::PictureStats,
    /// Frames never read: overwritten in shared memory first.
    pub frames_missed: u64,
    /// Frames dropped because the picture thread fell behind.
    pub frames_dropped: u64,
    /// Records dropped because the hub fell behind.
    pub records_dropped: u64,
}

/// An `aod monitor --web` process beside a run (`aod run --web ADDR`).
pub struct Web(super::record::Observer);

impl Web {
    /// Starts `exe monitor --web ADDR` on `config`'s loop (on `cpus`; empty: anywhere) and
    /// waits until it serves and is subscribed.
    pub fn start(
        exe: &std::path::Path,
        config: &std::path::Path,
        addr: std::net::SocketAddr,
        public: bool,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        let mut args: Vec<std::ffi::OsString> = vec![
            "monitor".into(),
            "--web".into(),
            addr.to_string().into(),
            "--config".into(),
            config.into(),
            "--from-start".into(),
            "--cpus".into(),
            aod_pipeline::rt::cpu_list(cpus).into(),
        ];
        if public {
            args.push("--public".into());
        }
        super::record::Observer::start(exe, &args, "web view", WEB_READY).map(Web)
    }

    /// Stops the web view (SIGTERM) and returns its figures.
    pub fn finish(self) -> anyhow::Result<WebStats> {
        self.0.finish()
    }
}

/// The web view's server on `addr` (refused off loopback without `--public`).
fn serve(
    addr: std::net::SocketAddr,
    public: bool,
) -> anyhow::Result<(std::sync::Arc<crate::web::Hub>, crate::web::http::Server)> {
    use crate::web::http;
    anyhow::ensure!(
        http::is_loopback(&addr) || public,
        "--web {addr}: not a loopback address; pass --public to serve the cell to anyone who \
         reaches {addr}"
    );
    if !http::is_loopback(&addr) {
        eprintln!(
            "aod monitor: warning: serving the cell's page on {addr}, reachable from other \
             machines (read-only: nothing on the page changes anything)"
        );
    }
    let hub = std::sync::Arc::new(crate::web::Hub::new());
    let server = http::Server::bind(addr, hub.clone(), http::Limits::default())
        .with_context(|| format!("--web {addr}: binding"))?;
    eprintln!("aod monitor: web view on http://{}/", server.local_addr());
    Ok((hub, server))
}

/// `aod monitor --web` on the local loop: an observer of `--config`'s domain feeding the
/// page until SIGTERM/SIGINT.
fn web_local(args: &Args, addr: std::net::SocketAddr) -> anyhow::Result<u8> {
    let (config, _) = super::resolve::load(&args.config)?;
    // SIGTERM/SIGINT become one stop request, taken by a thread of their own; every thread
    // started after this (the server's, the observer's) has them blocked.
    let stop = aod_pipeline::stop::Stop::new();
    aod_pipeline::stop::on_termination_signals(&stop).context("aod monitor: signals")?;
    let (hub, server) = serve(addr, args.public)?;
    let output = crate::web::source::WebOutput::new(hub.clone(), &args.cell);
    let options = crate::record::ObserveOptions {
        every: 1,
        // One frame in compression: the page shows only the newest.
        frame_queue: 1,
        // The colour image alone, shrunk as it is read: no copy of the whole frame.
        frame_width: Some(crate::web::source::PICTURE_WIDTH),
        frame_interval: crate::web::source::PICTURE_INTERVAL,
        small_queue: Some(4096),
        from_start: args.from_start,
        poll: crate::record::POLL,
    };
    let observed =
        super::record::observe_domain(&config, "aod-web", Some(stop), output, options, WEB_READY)?;
    let stats = WebStats {
        addr: server.local_addr().to_string(),
        server: server.shutdown(),
        heard: hub.heard(),
        pictures: observed.output.stats,
        frames_missed: observed.frames_missed,
        frames_dropped: observed.frames_dropped,
        records_dropped: observed.small_dropped,
    };
    println!(
        "{}",
        serde_json::to_string(&stats).context("encoding the web view's figures")?
    );
    Ok(0)
}

/// The monitor's own recording: one JSON channel per key heard, the frames as
/// `foxglove.CompressedImage`.
struct Recording {
    sink: McapSink,
    channels: BTreeMap<String, ChannelId>,
}

impl Recording {
    fn write(&mut self, key: &str, payload: &[u8]) -> anyhow::Result<()> {
        let Some((cell, service)) = service_of(key) else {
            return Ok(());
        };
        let ns = aod_pipeline::msg::now_ns();
        let topic = format!("/{key}");
        if service == "frame" {
            let ch = match self.channels.get(&topic) {
                Some(c) => *c,
                None => {
                    let c = self
                        .sink
                        .foxglove_channel::<foxglove::messages::CompressedImage>(&topic)?;
                    self.channels.insert(topic.clone(), c);
                    c
                }
            };
            let format = if payload.starts_with(b"\x89PNG") {
                "png"
            } else {
                "jpeg"
            };
            let img = foxglove::messages::CompressedImage {
                timestamp: Some(aod_drivers::mcap::timestamp(ns)),
                frame_id: format!("{cell}/camera"),
                data: foxglove::bytes::Bytes::copy_from_slice(payload),
                format: format.into(),
            };
            self.sink.write_foxglove(ch, ns, &img)?;
            return Ok(());
        }
        let ch = match self.channels.get(&topic) {
            Some(c) => *c,
            None => {
                let (name, schema) = crate::record::json_schema_of(service)
                    .unwrap_or_else(|| (service.to_string(), r#"{"type":"object"}"#.into()));
                let c = self.sink.json_channel(&topic, &name, &schema)?;
                self.channels.insert(topic.clone(), c);
                c
            }
        };
        self.sink.write(ch, ns, payload)?;
        Ok(())
    }
}

/// Listens until SIGINT/SIGTERM (or `--runs`), printing what it hears (and serving it with
/// `--web`).
pub fn run(args: Args) -> anyhow::Result<u8> {
    super::record::pin_to(&args.cpus)?;
    if let Some(addr) = args.follow {
        return follow(addr);
    }
    match (args.zenoh, args.web) {
        (true, _) => remote(args),
        (false, Some(addr)) => web_local(&args, addr),
        (false, None) => anyhow::bail!(
            "aod monitor: name a source: --zenoh (cells far away) or --web [ADDR] (the local \
             loop, in a browser)"
        ),
    }
}

/// `aod monitor --follow ADDR`: a client of a web view until SIGTERM/SIGINT.
fn follow(addr: std::net::SocketAddr) -> anyhow::Result<u8> {
    let stop = aod_pipeline::stop::Stop::new();
    aod_pipeline::stop::on_termination_signals(&stop).context("aod monitor: signals")?;
    println!("following http://{addr}/");
    let _ = std::io::Write::flush(&mut std::io::stdout());
    let got = crate::web::http::follow(addr, &|| stop.requested())
        .with_context(|| format!("following http://{addr}/"))?;
    println!(
        "{}",
        serde_json::to_string(&got).context("encoding the follower's figures")?
    );
    Ok(0)
}

/// `aod monitor --zenoh`: the cells heard over Zenoh, as lines (and with `--web`, a page).
fn remote(args: Args) -> anyhow::Result<u8> {
    anyhow::ensure!(
        args.endpoints.any(),
        "aod monitor: name an endpoint (--connect tcp/HOST:PORT or --listen tcp/HOST:PORT): it \
         never scouts the network by itself"
    );
    let endpoints = Endpoints {
        mode: if args.client {
            BridgeMode::Client
        } else {
            BridgeMode::Peer
        },
        connect: args.endpoints.connect.clone(),
        listen: args.endpoints.listen.clone(),
    };
    let signals = termination_signals()?;
    // Started after the signals are blocked, so its threads leave them to the signalfd.
    let web = args.web.map(|addr| serve(addr, args.public)).transpose()?;
    let session = endpoints.open().context("monitor")?;
    let subscriber = session
        .declare_subscriber(format!("{}/**", crate::bridge::PREFIX))
        .wait()
        .map_err(|e| anyhow::anyhow!("monitor: subscribing to aod/**: {e}"))?;
    let mut recording = match &args.record {
        Some(path) => Some(Recording {
            sink: McapSink::create(path, &[("tool", "aod monitor --zenoh")])?,
            channels: BTreeMap::new(),
        }),
        None => None,
    };
    println!("{}", if web.is_some() { WEB_READY } else { READY });
    let _ = std::io::Write::flush(&mut std::io::stdout());
    let mut monitor = RemoteMonitor::new();
    let mut heard = 0u64;
    while !matches!(signals.read_signal(), Ok(Some(_))) {
        let sample = match subscriber.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!("monitor: the subscriber closed: {e}");
                break;
            }
        };
        heard += 1;
        let key = sample.key_expr().as_str().to_string();
        let payload = sample.payload().to_bytes();
        if let Some(r) = recording.as_mut() {
            r.write(&key, &payload)
                .with_context(|| format!("recording {key}"))?;
        }
        if let Some((hub, _)) = &web {
            let attachment = sample.attachment().map(|a| a.to_bytes());
            crate::web::source::zenoh_sample(hub, &key, &payload, attachment.as_deref());
        }
        for line in monitor.on_sample(&key, &payload) {
            println!("{line}");
        }
        if args.runs > 0 && monitor.runs_ended() >= args.runs {
            break;
        }
    }
    eprintln!(
        "monitor: heard {heard} messages from cells {:?}",
        monitor.cells()
    );
    if let Some(r) = recording {
        let written = r.sink.finish()?;
        if let Some(path) = &args.record {
            eprintln!(
                "monitor: wrote {} messages into {}",
                written.messages,
                path.display()
            );
        }
    }
    if let Err(e) = session.close().wait() {
        tracing::debug!("monitor: closing the session: {e}");
    }
    if let Some((hub, server)) = web {
        let stats = WebStats {
            addr: server.local_addr().to_string(),
            server: server.shutdown(),
            heard: hub.heard(),
            ..Default::default()
        };
        println!(
            "{}",
            serde_json::to_string(&stats).context("encoding the web view's figures")?
        );
    }
    Ok(0)
}

/// SIGINT and SIGTERM as a file to poll: blocked for this thread and every thread started
/// after it (Zenoh's), so they end the loop instead of the process, and the MCAP file is
/// finished.
fn termination_signals() -> anyhow::Result<nix::sys::signalfd::SignalFd> {
    use nix::sys::signal::{SigSet, Signal};
    use nix::sys::signalfd::{SfdFlags, SignalFd};
    let mut mask = SigSet::empty();
    mask.add(Signal::SIGINT);
    mask.add(Signal::SIGTERM);
    mask.thread_block().context("blocking SIGINT/SIGTERM")?;
    SignalFd::with_flags(&mask, SfdFlags::SFD_NONBLOCK).context("signalfd")
}
