//! `aod bench`: latency of the multi-process pipeline on the mock cell, per hop and end to
//! end, over zero-copy shared memory and over copying transports, at fixed rates and flat
//! out, at several frame sizes; CPU per stage, busy and idle. Markdown on stdout, `--json`,
//! `--markdown` and a latency CDF plot (`--plot FILE.png`).
//!
//! Exit status: 0 when every case ran as asked, 1 otherwise (a stage died, frames stopped
//! arriving, the loop ended early); the JSON then says `"complete": false`.

use anyhow::{Context, bail};
use aod_pipeline::bench::{self, BenchOptions, BenchReport, Rate};
use aod_pipeline::config::TransportKind;
use plotters::prelude::*;

mod detector;
mod load;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Arguments of `aod bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The base pipeline configuration.
    #[arg(long, default_value = "config/bench.toml")]
    pub config: PathBuf,
    /// Measured frames per case.
    #[arg(long, default_value_t = 1000)]
    pub frames: u64,
    /// Frames run before measuring, per case.
    #[arg(long, default_value_t = 30)]
    pub warmup: u64,
    /// Rates, comma-separated: frames a second, or `max` (flat out).
    #[arg(long, default_value = "30,max", value_delimiter = ',')]
    pub rates: Vec<String>,
    /// Frame sizes, comma-separated `WxH` (RGB8 + Z16).
    #[arg(long, default_value = "640x480,1280x720", value_delimiter = ',')]
    pub sizes: Vec<String>,
    /// Transports, comma-separated: `zero-copy`, `uds-copy`, `iceoryx2-memcpy`; with the
    /// `peers` feature also `dora` and `zenoh-shm` (the frame hop on those systems).
    #[arg(long, default_value = "zero-copy,uds-copy", value_delimiter = ',')]
    pub transports: Vec<String>,
    /// Idle interval after each case, seconds (idle CPU of the stages).
    #[arg(long, default_value_t = 3.0)]
    pub idle_s: f64,
    /// A case fails when no frame completes for this long, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub watchdog_s: f64,
    /// Run each case with the real-time settings (`on`: the config's `[rt]` as amended by
    /// the options below), without them (`off`), or both ways in the same run.
    #[arg(long, default_value = "on", value_parser = ["on", "off", "both"])]
    pub rt: String,
    /// SCHED_FIFO priority 1..=95 of the arm stage and the bench's listener; each stage
    /// downstream gets one more (default: the config's `[rt] priority`).
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// Pin every stage to these CPUs, comma-separated (default: the config's `[rt.cpus]`).
    #[arg(long, value_delimiter = ',')]
    pub cpus: Vec<usize>,
    /// Hold every CPU's wake-up latency at most this many µs while a case with the
    /// real-time settings runs (writes /dev/cpu_dma_latency, as cyclictest does; needs
    /// write access to it; 0 keeps idle CPUs polling). Default: the config's.
    #[arg(long, value_name = "US")]
    pub cpu_dma_latency: Option<u32>,
    /// Loads, comma-separated: every case is also run under each, in the same run.
    /// `cpu:N` (N busy threads), `memory:N` (N threads streaming through a buffer twice
    /// the last-level cache), `detector:MODEL` (the YOLO detector on ONNX Runtime running
    /// flat out on 1280x720 frames, one intra-op thread per CPU of the stages).
    #[arg(long, value_delimiter = ',', value_name = "SPEC")]
    pub load: Vec<String>,
    /// Instead of the pipeline: the detector alone on MODEL (1280x720 -> its input size,
    /// one intra-op thread), pre-processing / inference / post-processing per frame against
    /// a bare `Session::run` on the same input (`--frames` frames).
    #[arg(long, value_name = "MODEL")]
    pub detector: Option<PathBuf>,
    /// With `--detector`: the input size `WxH` for a model whose input size is symbolic
    /// (`dynamic=True` exports; default: its `imgsz` metadata).
    #[arg(long, value_name = "WxH", requires = "detector")]
    pub detector_input: Option<String>,
    /// Write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the Markdown tables to this file too.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Write the latency CDF plot (PNG) to this file.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Observer processes to run every case with, comma-separated, back to back: `none`,
    /// `record` (`aod record`, every frame, into the bench's scratch directory), `bridge`
    /// (`aod bridge` publishing to an `aod monitor --zenoh` on loopback), `web` (`aod monitor
    /// --web` with a client following it as a browser does).
    #[arg(long, default_value = "none", value_delimiter = ',')]
    pub observers: Vec<String>,
    /// Run the whole list of AOD's cases N times, round after round, and pool each case's
    /// latencies over its N runs (`--frames` each): a drift of a shared machine weighs on
    /// every case alike. Peer cases run once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    pub rounds: u16,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The peer transports (`dora`, `zenoh-shm`) among `--transports`, when built with them.
#[cfg(feature = "peers")]
mod peers {
    use aod_bench_peers::{Peer, PeerCase};
    use aod_pipeline::bench::{BenchOptions, BenchReport, ExternalCase, ratios};
    use std::time::Duration;

    /// A peer named by a `--transports` entry.
    pub fn parse(s: &str) -> Option<Peer> {
        Peer::parse(s)
    }

    /// Runs every peer case (rate × size × peer, AOD's order) under the bench's pinning,
    /// priorities and PM QoS hold, and adds them to `report`; the node processes are the
    /// `aod-bench-peers` binary (`node_bin`).
    pub fn run(
        o: &BenchOptions,
        list: &[Peer],
        node_bin: &std::path::Path,
        report: &mut BenchReport,
        progress: &mut dyn FnMut(&str),
    ) {
        let _hold = o.rt.cpu_dma_latency_us.and_then(|us| {
            aod_pipeline::rt::hold_cpu_dma_latency(us)
                .map_err(|e| tracing::warn!("{e}"))
                .ok()
        });
        let dir = o
            .base
            .file
            .ipc
            .root
            .join(format!("bench-peers-{}", std::process::id()));
        let mut cases = Vec::new();
        for &rate in &o.rates {
            for &(width, height) in &o.sizes {
                for &peer in list {
                    cases.push((peer, width, height, rate));
                }
            }
        }
        let n = cases.len();
        for (i, (peer, width, height, rate)) in cases.into_iter().enumerate() {
            let what = format!("{} {width}x{height} at {}", peer.label(), rate.label());
            progress(&format!("peer case {}/{n}: {what} ...", i + 1));
            let c = PeerCase {
                peer,
                width,
                height,
                rate_hz: rate.hz(),
                frames: o.frames,
                warmup: o.warmup,
                rt_priority: o.rt.priority,
                cpus: o.rt.cpus.of(aod_pipeline::msg::StageId::Capture).to_vec(),
                watchdog: o.watchdog.max(Duration::from_secs(1)),
                exe: node_bin.to_path_buf(),
                dir: dir.join(format!("case{i}")),
            };
            let m = aod_bench_peers::run_case(&c);
            let row = report.add_external_case(&ExternalCase {
                transport: peer.label(),
                width,
                height,
                rate,
                hops: &m.hops,
                received: m.received,
                measured: m.measured,
                achieved_fps: m.fps,
                error: m.error.as_deref(),
            });
            progress(&match &row.error {
                None => format!(
                    "peer case {}/{n}: {what}: {} frames at {:.1}/s",
                    i + 1,
                    row.measured,
                    row.achieved_fps
                ),
                Some(e) => format!("peer case {}/{n}: {what}: INCOMPLETE: {e}", i + 1),
            });
            // As for AOD's cases: no figures are taken past an incomplete case.
            if !row.complete {
                break;
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
        report.ratios = ratios(&report.hops);
    }
}

/// Without the `peers` feature no peer transport is known.
#[cfg(not(feature = "peers"))]
mod peers {
    /// No peer: this build has none.
    pub fn parse(_: &str) -> Option<std::convert::Infallible> {
        None
    }
}

/// The observer processes of `--observers NAME`, as `aod bench` starts them from this
/// executable (placeholders: see `aod_pipeline::bench::ObserverSpec`).
fn observer(name: &str) -> anyhow::Result<bench::ObserverSpec> {
    let args = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let processes = match name.trim() {
        "none" => Vec::new(),
        "record" => vec![args(&[
            "record",
            "--config",
            "{config}",
            "--out",
            "{dir}/case{case}.mcap",
            "--every",
            "1",
            "--from-start",
            "--cpus",
            "{cpus}",
        ])],
        "bridge" => vec![
            args(&[
                "monitor",
                "--zenoh",
                "--listen",
                "tcp/127.0.0.1:{port}",
                "--cpus",
                "{cpus}",
            ]),
            args(&[
                "bridge",
                "--config",
                "{config}",
                "--cell",
                "bench",
                "--connect",
                "tcp/127.0.0.1:{port}",
                "--from-start",
                "--cpus",
                "{cpus}",
            ]),
        ],
        // The web view with a client that follows it as a browser does.
        "web" => vec![
            args(&[
                "monitor",
                "--web",
                "127.0.0.1:{port}",
                "--config",
                "{config}",
                "--from-start",
                "--cpus",
                "{cpus}",
            ]),
            args(&[
                "monitor",
                "--follow",
                "127.0.0.1:{port}",
                "--cpus",
                "{cpus}",
            ]),
        ],
        // The loop on ROS 2 topics over DDS, which discovers by multicast: only inside a
        // private network namespace (scripts/bench-ros2.sh makes one, with a subscriber).
        "ros2" if !in_private_network() => bail!(
            "observer \"ros2\" starts a DDS participant, which discovers by multicast: run the \
             bench inside a private network namespace (bash scripts/bench-ros2.sh makes one)"
        ),
        "ros2" => vec![args(&[
            "ros2",
            "--config",
            "{config}",
            "--namespace",
            "/aod",
            "--from-start",
            "--cpus",
            "{cpus}",
        ])],
        other => bail!("observer {other:?}: expected none, record, bridge, web or ros2"),
    };
    Ok(bench::ObserverSpec {
        name: name.trim().to_string(),
        processes,
    })
}

/// Whether this process's network namespace has no interface but loopback (a private one, as
/// `unshare --net` makes): where a DDS participant's multicast cannot leave the machine.
/// `/proc/self/net/dev` lists the interfaces of the caller's namespace.
fn in_private_network() -> bool {
    std::fs::read_to_string("/proc/self/net/dev").is_ok_and(|t| {
        t.lines()
            .skip(2)
            .filter_map(|l| l.split(':').next())
            .all(|name| name.trim() == "lo")
    })
}

pub(crate) fn parse_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let (w, h) = s
        .split_once('x')
        .with_context(|| format!("frame size {s:?}: expected WxH, e.g. 1280x720"))?;
    let w: u32 = w
        .trim()
        .parse()
        .with_context(|| format!("frame size {s:?}"))?;
    let h: u32 = h
        .trim()
        .parse()
        .with_context(|| format!("frame size {s:?}"))?;
    if !(1..=8192).contains(&w) || !(1..=8192).contains(&h) {
        bail!("frame size {s:?}: width and height must be 1..=8192");
    }
    Ok((w, h))
}

fn parse_transport(s: &str) -> anyhow::Result<TransportKind> {
    Ok(match s.trim() {
        "zero-copy" | "iceoryx2" => TransportKind::Iceoryx2,
        "uds-copy" | "uds" => TransportKind::Uds,
        "iceoryx2-memcpy" | "memcpy" => TransportKind::Iceoryx2Memcpy,
        other @ ("dora" | "zenoh-shm") => {
            bail!("transport {other:?}: this aod was built without the `peers` cargo feature")
        }
        other => bail!("transport {other:?}: expected zero-copy, uds-copy or iceoryx2-memcpy"),
    })
}

/// Runs the benchmark.
pub fn run(args: Args) -> anyhow::Result<u8> {
    if let Some(model) = &args.detector {
        return detector::run(model, &args);
    }
    let (base, _) = super::resolve::load(&args.config)?;
    if args.rt_priority.is_some_and(|p| p > 95) {
        bail!("--rt-priority must be 0..=95 (the plan stage gets 4 more)");
    }
    let online = std::thread::available_parallelism().map_or(1, |n| n.get());
    if let Some(c) = args.cpus.iter().find(|c| **c >= online) {
        bail!("--cpus: CPU {c} is not online (this machine has {online})");
    }
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if !(args.idle_s.is_finite() && args.idle_s >= 0.0 && args.idle_s <= 600.0) {
        bail!("--idle-s must be in [0, 600]");
    }
    if !(args.watchdog_s.is_finite() && args.watchdog_s > 0.0 && args.watchdog_s <= 3600.0) {
        bail!("--watchdog-s must be in (0, 3600]");
    }
    let rates = args
        .rates
        .iter()
        .map(|r| Rate::parse(r.trim()).map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let sizes = args
        .sizes
        .iter()
        .map(|s| parse_size(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let peer_list: Vec<_> = args
        .transports
        .iter()
        .filter_map(|t| peers::parse(t.trim()))
        .collect();
    let transports = args
        .transports
        .iter()
        .filter(|t| peers::parse(t.trim()).is_none())
        .map(|t| parse_transport(t))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut rt = base.file.rt.clone();
    if let Some(p) = args.rt_priority {
        rt.priority = p;
    }
    if !args.cpus.is_empty() {
        rt.cpus = aod_pipeline::config::StageCpus::all(args.cpus.clone());
    }
    if let Some(us) = args.cpu_dma_latency {
        rt.cpu_dma_latency_us = Some(us);
    }
    let rt_modes = match args.rt.as_str() {
        "off" => vec![false],
        "both" => vec![false, true],
        _ => vec![true],
    };
    let loads = args
        .load
        .iter()
        .map(|spec| load::parse(spec.trim(), &args.config))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let exe = std::env::current_exe().context("locating the aod executable")?;
    // Before any case runs: a missing node binary or dora CLI is a refusal, not a case.
    #[cfg(feature = "peers")]
    let node_bin = match peer_list.is_empty() {
        true => None,
        false => {
            let bin = aod_bench_peers::node_binary(&exe)?;
            if peer_list.contains(&aod_bench_peers::Peer::Dora) {
                aod_bench_peers::dora_cli(&bin)?;
            }
            Some(bin)
        }
    };
    let observers = args
        .observers
        .iter()
        .map(|o| observer(o))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let options = BenchOptions {
        base,
        exe,
        frames: args.frames,
        warmup: args.warmup,
        rates,
        sizes,
        transports,
        idle: Duration::from_secs_f64(args.idle_s),
        watchdog: Duration::from_secs_f64(args.watchdog_s),
        rt,
        rt_modes,
        loads,
        observers,
        rounds: usize::from(args.rounds),
    };
    let quiet = args.quiet;
    let mut progress = |line: &str| {
        if !quiet {
            eprintln!("{line}");
        }
    };
    #[allow(unused_mut)]
    let mut report = bench::run(&options, &mut progress);
    #[cfg(feature = "peers")]
    if let Some(bin) = node_bin.filter(|_| report.complete) {
        peers::run(&options, &peer_list, &bin, &mut report, &mut progress);
    }
    #[cfg(not(feature = "peers"))]
    let _ = peer_list;
    publish(&report, &report.markdown(), &args)?;
    if let Some(path) = &args.plot {
        plot_cdf(path, &report).with_context(|| format!("plotting {}", path.display()))?;
    }
    if !report.complete {
        let why: Vec<String> = report
            .cases
            .iter()
            .filter_map(|c| {
                c.error.as_ref().map(|e| {
                    let k = &c.case;
                    format!(
                        "{}x{} {} (RT {}, load {}): {e}",
                        k.width,
                        k.height,
                        k.transport,
                        if k.rt { "on" } else { "off" },
                        k.load
                    )
                })
            })
            .collect();
        bail!("the benchmark did not run as asked: {}", why.join("; "));
    }
    Ok(0)
}

/// The CDF of each of [`bench::CDF_HOPS`] (capture → detect, end to end), one line per
/// case, log latency axis.
/// Prints a report's Markdown, and writes it and the report's JSON to the files `--markdown`
/// and `--json` name: the last step of both `aod bench` and `aod bench --detector`.
fn publish(report: &impl serde::Serialize, md: &str, args: &Args) -> anyhow::Result<()> {
    print!("{md}");
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(report).context("encoding the report")?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("writing the report to {}", path.display()))?;
    }
    if let Some(path) = &args.markdown {
        std::fs::write(path, md).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn plot_cdf(path: &Path, report: &BenchReport) -> anyhow::Result<()> {
    if !super::study::plot::font_ready() {
        eprintln!("aod: warning: no font found (AOD_FONT, fonts-dejavu-core): plot skipped");
        return Ok(());
    }
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot: {e}");
    let root = BitMapBackend::new(path, (1400, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((1, 2));
    for (panel, hop) in panels.iter().zip(bench::CDF_HOPS) {
        let cdfs: Vec<_> = report.cdfs.iter().filter(|c| c.hop == hop).collect();
        let (lo, hi) = cdfs
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .fold((f64::INFINITY, 0f64), |(a, b), v| (a.min(v), b.max(v)));
        let (lo, hi) = if lo.is_finite() && hi > 0.0 {
            (lo.max(0.1) * 0.8, hi * 1.25)
        } else {
            (1.0, 10.0)
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{hop}: latency CDF"), ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d((lo..hi).log_scale(), 0f64..1f64)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("latency (µs, log scale)")
            .y_desc("fraction of frames")
            .draw()
            .map_err(|e| err(&e))?;
        for (i, c) in cdfs.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    c.points.iter().map(|&(x, y)| (x.max(lo), y)),
                    color.stroke_width(2),
                ))
                .map_err(|e| err(&e))?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_size_is_width_x_height() {
        assert_eq!(parse_size("1280x720").unwrap(), (1280, 720));
    }

    #[test]
    fn a_size_without_x_asks_for_wxh() {
        assert!(parse_size("1280").unwrap_err().to_string().contains("WxH"));
    }

    #[test]
    fn a_size_of_zero_is_refused() {
        assert!(parse_size("0x5").is_err());
    }

    #[test]
    fn uds_copy_is_the_socket_transport() {
        assert_eq!(parse_transport("uds-copy").unwrap(), TransportKind::Uds);
    }

    #[test]
    fn an_unknown_transport_is_named_in_the_error() {
        assert!(
            parse_transport("dds")
                .unwrap_err()
                .to_string()
                .contains("dds")
        );
    }
}
