//! `aod monitor --zenoh [--connect ENDPOINT] [--listen ENDPOINT] [--record FILE.mcap]`: on a
//! desk, the live progress lines and latency tables of every cell it hears on `aod/**`
//! (published by `aod bridge`), optionally written into an MCAP file of its own. See
//! docs/remote.md.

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
    /// Listen to the cells over Zenoh (the one source `aod monitor` has today).
    #[arg(long, required = true)]
    pub zenoh: bool,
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

/// Listens until SIGINT/SIGTERM (or `--runs`), printing what it hears.
pub fn run(args: Args) -> anyhow::Result<u8> {
    super::record::pin_to(&args.cpus)?;
    anyhow::ensure!(args.zenoh, "aod monitor: only --zenoh is supported");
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
    println!("{READY}");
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
