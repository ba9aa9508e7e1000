//! The report of a benchmark: one [`BenchReport`] with a row per case, per (case, hop) and
//! per (case, stage), the copying transports' ratios to zero-copy, the CDFs for the plot,
//! and its Markdown tables.

use super::Case;
use super::measure::{Measured, PROCESSING};
use crate::config::TransportKind;
use crate::monitor::Hop;
use hdrhistogram::Histogram;
use serde::Serialize;

/// Where the figures came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Machine {
    /// CPUs online (`nproc`).
    pub nproc: usize,
    /// `lscpu`'s model name (from `/proc/cpuinfo`).
    pub cpu_model: String,
    /// The kernel release.
    pub kernel: String,
}

impl Machine {
    /// This machine.
    pub fn this() -> Machine {
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".into());
        Machine {
            nproc: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model,
            kernel,
        }
    }
}

/// The case a row of the report belongs to, in every table the first columns (in the JSON
/// the first fields of the row, flattened into it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseKey {
    /// `zero-copy`, `uds-copy`, `iceoryx2-memcpy`.
    pub transport: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames a second asked (`null`: flat out).
    pub rate_hz: Option<f64>,
    /// Whether the case ran with the real-time settings.
    pub rt: bool,
    /// The load beside the loop (`none`, `cpu:2`, ...).
    pub load: String,
}

impl CaseKey {
    /// The Markdown cells `transport | frame | rate | RT | load`, the transport with the
    /// observer beside the stages when there was one.
    fn columns(&self, observer: &str) -> String {
        format!(
            "{} | {}x{} | {} | {} | {}",
            with_observer(&self.transport, observer),
            self.width,
            self.height,
            rate_label(self.rate_hz),
            rt_label(self.rt),
            self.load
        )
    }

    /// The key of `case` run under `load`.
    fn of(case: &Case, load: &str) -> Self {
        CaseKey {
            transport: case.transport.label().into(),
            width: case.width,
            height: case.height,
            rate_hz: case.rate.hz(),
            rt: case.rt,
            load: load.into(),
        }
    }
}

/// Latency of one hop in one case, microseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HopRow {
    /// The case.
    #[serde(flatten)]
    pub case: CaseKey,
    /// The hop's [`Hop::name`] (`arm_to_capture`, ..., `plan_to_arm`, `end_to_end`,
    /// `overhead`); or a stage's name for its processing time.
    pub hop: String,
    /// The observer processes beside the stages ([`super::ObserverSpec`]; `none`).
    pub observer: String,
    /// Samples.
    pub samples: u64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// CPU time of one stage process in one case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageCpu {
    /// The case.
    #[serde(flatten)]
    pub case: CaseKey,
    /// The stage.
    pub stage: String,
    /// CPU time over the measured frames, milliseconds.
    pub busy_cpu_ms: f64,
    /// The same per frame, microseconds.
    pub cpu_us_per_frame: f64,
    /// CPU use while idle (loop ended, waiting for input), percent of one core.
    pub idle_cpu_percent: f64,
    /// Length of the idle interval, seconds.
    pub idle_s: f64,
}

/// One case's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseRow {
    /// The case.
    #[serde(flatten)]
    pub case: CaseKey,
    /// Units of work the load did while the case ran (`null`: unloaded): shows it ran.
    pub load_work: Option<u64>,
    /// Frames asked (measured).
    pub frames: u64,
    /// Frames measured end to end.
    pub measured: u64,
    /// Frames a second achieved over the measured frames.
    pub achieved_fps: f64,
    /// Frames the capture stage sent (its heartbeat).
    pub frames_captured: u64,
    /// Frames that did not make it to a command.
    pub frames_dropped: u64,
    /// Whether the case ran as asked.
    pub complete: bool,
    /// Why it did not.
    pub error: Option<String>,
    /// The observer processes beside the stages (`none`).
    pub observer: String,
    /// What each observer process reported (its figures: what it wrote, what it dropped).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub observer_said: Vec<String>,
}

/// The ratio of a copying transport's percentiles to zero-copy's, same case otherwise.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ratio {
    /// `uds-copy / zero-copy` (or `iceoryx2-memcpy / zero-copy`).
    pub versus: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames a second asked (`null`: flat out).
    pub rate_hz: Option<f64>,
    /// The hop.
    pub hop: String,
    /// p50 ratio.
    pub p50: f64,
    /// p90 ratio.
    pub p90: f64,
    /// p99 ratio.
    pub p99: f64,
    /// p99.9 ratio.
    pub p999: f64,
    /// max ratio.
    pub max: f64,
}

/// A loaded case's percentiles over the same case unloaded (same transport, size, rate and
/// real-time setting), for one hop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoadRatio {
    /// The loaded case (both ran with its real-time setting).
    #[serde(flatten)]
    pub case: CaseKey,
    /// The hop.
    pub hop: String,
    /// Loaded and unloaded p50, µs.
    pub p50_us: [f64; 2],
    /// Loaded and unloaded p99, µs.
    pub p99_us: [f64; 2],
    /// Loaded and unloaded p99.9, µs.
    pub p999_us: [f64; 2],
    /// Loaded and unloaded max, µs.
    pub max_us: [f64; 2],
    /// p50 ratio (loaded / unloaded).
    pub p50: f64,
    /// p99 ratio.
    pub p99: f64,
    /// p99.9 ratio.
    pub p999: f64,
    /// max ratio.
    pub max: f64,
}

/// A latency distribution for the CDF plot: (microseconds, cumulative fraction) points.
#[derive(Debug, Clone, PartialEq)]
pub struct Cdf {
    /// Transport, size and rate.
    pub label: String,
    /// The hop.
    pub hop: Hop,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

/// The whole benchmark's report (`aod bench --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    /// Where it ran.
    pub machine: Machine,
    /// Measured frames asked per case.
    pub frames: u64,
    /// Rounds each case ran, its figures pooled over them (`--rounds`; peer cases: 1).
    pub rounds: usize,
    /// Warm-up frames per case.
    pub warmup: u64,
    /// Particles of the estimator.
    pub particles: usize,
    /// The detector backend.
    pub detector: String,
    /// The planner.
    pub planner: String,
    /// SCHED_FIFO priority of the arm stage (downstream stages +1 each; 0: normal).
    pub rt_priority: u8,
    /// CPUs the stages were pinned to (empty: not pinned).
    pub cpus: Vec<usize>,
    /// The CPU wake-up latency held during the run, microseconds (`null`: none was held,
    /// because none was asked or the request was refused).
    pub cpu_dma_latency_us: Option<u32>,
    /// Load average (1 min) of the machine before the first case: other work competes.
    pub loadavg_before: f64,
    /// One per case.
    pub cases: Vec<CaseRow>,
    /// One per (transport, size, rate, hop).
    pub hops: Vec<HopRow>,
    /// Per stage processing time (its receive → send), same layout.
    pub processing: Vec<HopRow>,
    /// CPU time per stage and case.
    pub cpu: Vec<StageCpu>,
    /// Copying transports against zero-copy, per percentile.
    pub ratios: Vec<Ratio>,
    /// The real-time settings of the cases run with them, after the fallbacks (`null`: no
    /// case ran with them).
    pub rt_in_force: Option<crate::rt::InForce>,
    /// The loads, as labelled in the rows.
    pub loads: Vec<String>,
    /// Every loaded case against the same case unloaded, per hop.
    pub load_ratios: Vec<LoadRatio>,
    /// Each observer against none, same case otherwise, per percentile.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub observer_ratios: Vec<Ratio>,
    /// The observers' names, by a case's observer index.
    #[serde(skip)]
    pub observer_names: Vec<String>,
    /// Frames dropped, all cases.
    pub frames_dropped: u64,
    /// Whether every case ran as asked.
    pub complete: bool,
    /// The distributions, for the plot.
    #[serde(skip)]
    pub cdfs: Vec<Cdf>,
}

/// A case measured outside the pipeline's own loop: a peer transport's frame hop
/// (`aod bench --transports dora,zenoh-shm`, the `aod-bench-peers` crate), added to the
/// report beside AOD's cases by [`BenchReport::add_external_case`].
#[derive(Clone, Copy)]
pub struct ExternalCase<'a> {
    /// The transport's name in the report (`dora`, `zenoh-shm`).
    pub transport: &'a str,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// The rate asked.
    pub rate: super::Rate,
    /// The hops it measured, named as AOD's.
    pub hops: &'a crate::monitor::Histograms<Hop>,
    /// Frames received, warm-up included.
    pub received: u64,
    /// Frames measured.
    pub measured: u64,
    /// Frames a second achieved over the measured frames.
    pub achieved_fps: f64,
    /// Why it did not run as asked.
    pub error: Option<&'a str>,
}

/// The 1-minute load average (0 when unknown).
pub fn loadavg() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0.0)
}

/// The hops whose distributions go into the CDF plot.
pub const CDF_HOPS: [Hop; 2] = [Hop::CaptureToDetect, Hop::EndToEnd];

impl BenchReport {
    /// An empty report of a benchmark with these options, nothing measured yet.
    pub fn new(o: &super::BenchOptions) -> Self {
        let base = &o.base.file;
        BenchReport {
            machine: Machine::this(),
            frames: o.frames,
            rounds: o.rounds.max(1),
            warmup: o.warmup,
            particles: o.base.filter_config().particles,
            detector: format!("{:?}", base.detect.backend).to_lowercase(),
            planner: base.plan.planner.clone(),
            rt_priority: if o.rt_modes.contains(&true) {
                o.rt.priority
            } else {
                0
            },
            cpus: if o.rt_modes.contains(&true) {
                let mut c: Vec<usize> = crate::msg::StageId::ALL
                    .iter()
                    .flat_map(|s| o.rt.cpus.of(*s).to_vec())
                    .collect();
                c.sort_unstable();
                c.dedup();
                c
            } else {
                Vec::new()
            },
            cpu_dma_latency_us: None,
            loadavg_before: loadavg(),
            cases: Vec::new(),
            hops: Vec::new(),
            processing: Vec::new(),
            cpu: Vec::new(),
            ratios: Vec::new(),
            rt_in_force: None,
            loads: o.loads.iter().map(|l| l.label()).collect(),
            load_ratios: Vec::new(),
            observer_ratios: Vec::new(),
            observer_names: o.observer_list().into_iter().map(|s| s.name).collect(),
            frames_dropped: 0,
            complete: true,
            cdfs: Vec::new(),
        }
    }

    /// A benchmark that could not start, for this reason.
    pub(super) fn failed_to_start(&mut self, error: String) {
        self.complete = false;
        self.cases.push(CaseRow {
            case: CaseKey {
                transport: String::new(),
                width: 0,
                height: 0,
                rate_hz: None,
                rt: false,
                load: "none".into(),
            },
            load_work: None,
            frames: self.frames,
            measured: 0,
            achieved_fps: 0.0,
            frames_captured: 0,
            frames_dropped: 0,
            complete: false,
            error: Some(error),
            observer: "none".into(),
            observer_said: Vec::new(),
        });
    }

    /// Adds what one case measured: its case row, hop and processing rows, CDFs and CPU.
    pub(super) fn add_case(
        &mut self,
        case: &Case,
        load: &str,
        load_work: Option<u64>,
        m: &Measured,
    ) -> &CaseRow {
        let captured = m.captured();
        let dropped = m.dropped();
        let fps = m.fps();
        let complete = m.error.is_none();
        let observer = self
            .observer_names
            .get(case.observer)
            .cloned()
            .unwrap_or_else(|| "none".into());
        let row = |case: &Case, load: &str, hop: &str, h: &Histogram<u64>| HopRow {
            observer: observer.clone(),
            ..row(case, load, hop, h)
        };
        self.complete &= complete;
        self.frames_dropped += dropped;
        for hop in Hop::ALL {
            if let Some(h) = m.hops.get(hop) {
                self.hops.push(row(case, load, hop.name(), h));
                if CDF_HOPS.contains(&hop) {
                    let mut c = cdf(case, load, hop, h);
                    c.label = with_observer(&c.label, &observer);
                    self.cdfs.push(c);
                }
            }
        }
        for s in PROCESSING {
            if let Some(h) = m.processing.get(s) {
                self.processing.push(row(case, load, s.name(), h));
            }
        }
        for (s, c) in &m.cpu {
            let busy = c.busy_end.saturating_sub(c.busy_start) as f64;
            self.cpu.push(StageCpu {
                case: CaseKey::of(case, load),
                stage: s.name().into(),
                busy_cpu_ms: busy / 1e6,
                cpu_us_per_frame: if m.measured > 0 {
                    busy / 1e3 / m.measured as f64
                } else {
                    0.0
                },
                idle_cpu_percent: if m.idle_s > 0.0 {
                    c.idle_end.saturating_sub(c.idle_start) as f64 / 1e9 / m.idle_s * 100.0
                } else {
                    0.0
                },
                idle_s: m.idle_s,
            });
        }
        self.cases.push(CaseRow {
            case: CaseKey::of(case, load),
            load_work,
            frames: self.frames,
            measured: m.measured,
            achieved_fps: fps,
            frames_captured: captured,
            frames_dropped: dropped,
            complete,
            error: m.error.clone(),
            observer: observer.clone(),
            observer_said: m.observer_said.clone(),
        });
        &self.cases[self.cases.len() - 1]
    }
}

impl BenchReport {
    /// Adds a case measured outside the pipeline's loop: its case row, its hop rows and
    /// CDFs (no processing or CPU rows: its processes are not AOD's stages). Call
    /// [`ratios`] again afterwards.
    pub fn add_external_case(&mut self, e: &ExternalCase<'_>) -> &CaseRow {
        let case = Case {
            transport: crate::config::TransportKind::Iceoryx2,
            width: e.width,
            height: e.height,
            rate: e.rate,
            // A peer runs under the bench's real-time settings, with no load or observer
            // beside it.
            rt: true,
            load: None,
            observer: 0,
        };
        for hop in Hop::ALL {
            if let Some(h) = e.hops.get(hop) {
                let mut r = row(&case, "none", hop.name(), h);
                r.case.transport = e.transport.into();
                self.hops.push(r);
                if CDF_HOPS.contains(&hop) {
                    let mut c = cdf(&case, "none", hop, h);
                    c.label = format!(
                        "{} {}x{} {}",
                        e.transport,
                        e.width,
                        e.height,
                        e.rate.label()
                    );
                    self.cdfs.push(c);
                }
            }
        }
        let complete = e.error.is_none();
        self.complete &= complete;
        self.cases.push(CaseRow {
            case: CaseKey {
                transport: e.transport.into(),
                ..CaseKey::of(&case, "none")
            },
            load_work: None,
            observer: "none".into(),
            observer_said: Vec::new(),
            frames: self.frames,
            measured: e.measured,
            achieved_fps: e.achieved_fps,
            frames_captured: e.received,
            frames_dropped: 0,
            complete,
            error: e.error.map(str::to_string),
        });
        &self.cases[self.cases.len() - 1]
    }
}

/// Every copying transport's percentiles over zero-copy's, for the same size, rate and hop.
pub fn ratios(hops: &[HopRow]) -> Vec<Ratio> {
    let zero = TransportKind::Iceoryx2.label();
    hops.iter()
        .filter(|r| r.case.transport != zero)
        .filter_map(|r| {
            baseline_of(hops, r, Along::Transport, zero)
                .map(|z| Ratio::of(format!("{} / {zero}", r.case.transport), r, z))
        })
        .collect()
}

/// Every loaded row's percentiles over the unloaded row of the same transport, size, rate,
/// real-time setting and hop.
pub fn load_ratios(hops: &[HopRow]) -> Vec<LoadRatio> {
    hops.iter()
        .filter(|r| r.case.load != "none")
        .filter_map(|r| {
            let u = baseline_of(hops, r, Along::Load, "none")?;
            Some(LoadRatio {
                case: r.case.clone(),
                hop: r.hop.clone(),
                p50_us: [r.p50_us, u.p50_us],
                p99_us: [r.p99_us, u.p99_us],
                p999_us: [r.p999_us, u.p999_us],
                max_us: [r.max_us, u.max_us],
                p50: quotient(r.p50_us, u.p50_us),
                p99: quotient(r.p99_us, u.p99_us),
                p999: quotient(r.p999_us, u.p999_us),
                max: quotient(r.max_us, u.max_us),
            })
        })
        .collect()
}

/// Every observer's percentiles over the same case's without one (`none`), per hop.
pub fn observer_ratios(hops: &[HopRow]) -> Vec<Ratio> {
    hops.iter()
        .filter(|r| r.observer != "none")
        .filter_map(|r| {
            baseline_of(hops, r, Along::Observer, "none").map(|z| {
                Ratio::of(
                    format!("{} / none ({})", r.observer, r.case.transport),
                    r,
                    z,
                )
            })
        })
        .collect()
}

/// The case dimension a ratio divides along.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Along {
    /// Another transport over zero-copy.
    Transport,
    /// A load over none.
    Load,
    /// An observer over none.
    Observer,
}

impl Along {
    /// `r`'s value in this dimension.
    fn of(self, r: &HopRow) -> &str {
        match self {
            Along::Transport => &r.case.transport,
            Along::Load => &r.case.load,
            Along::Observer => &r.observer,
        }
    }
}

/// The row `r` is divided by: the same size, rate, real-time setting and hop, the same value
/// in every other dimension, and `baseline` along `along`.
fn baseline_of<'a>(
    hops: &'a [HopRow],
    r: &HopRow,
    along: Along,
    baseline: &str,
) -> Option<&'a HopRow> {
    let same = |d: Along, z: &HopRow| d == along || d.of(z) == d.of(r);
    hops.iter().find(|z| {
        along.of(z) == baseline
            && same(Along::Transport, z)
            && same(Along::Load, z)
            && same(Along::Observer, z)
            && z.case.width == r.case.width
            && z.case.height == r.case.height
            && z.case.rate_hz == r.case.rate_hz
            && z.case.rt == r.case.rt
            && z.hop == r.hop
    })
}

/// `a / b`, 0 where `b` is not positive (an empty baseline).
fn quotient(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { 0.0 }
}

impl Ratio {
    /// `r`'s percentiles over `z`'s, named `versus`.
    fn of(versus: String, r: &HopRow, z: &HopRow) -> Self {
        Ratio {
            versus,
            width: r.case.width,
            height: r.case.height,
            rate_hz: r.case.rate_hz,
            hop: r.hop.clone(),
            p50: quotient(r.p50_us, z.p50_us),
            p90: quotient(r.p90_us, z.p90_us),
            p99: quotient(r.p99_us, z.p99_us),
            p999: quotient(r.p999_us, z.p999_us),
            max: quotient(r.max_us, z.max_us),
        }
    }
}

fn rt_label(rt: bool) -> &'static str {
    if rt { "on" } else { "off" }
}

/// A transport's label, with the observer beside the stages when there was one.
fn with_observer(transport: &str, observer: &str) -> String {
    if observer == "none" {
        transport.to_string()
    } else {
        format!("{transport} + {observer}")
    }
}

/// A table of ratios per percentile under `title` (nothing when there are none), with
/// `digits` decimals.
fn ratio_table(s: &mut String, title: &str, ratios: &[Ratio], digits: usize) {
    use std::fmt::Write;
    if ratios.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n{title}\n\n| ratio | frame | rate | hop | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|---|"
    );
    for r in ratios {
        let x = |v: f64| format!("{v:.digits$}×");
        let _ = writeln!(
            s,
            "| {} | {}x{} | {} | {} | {} | {} | {} | {} | {} |",
            r.versus,
            r.width,
            r.height,
            rate_label(r.rate_hz),
            r.hop,
            x(r.p50),
            x(r.p90),
            x(r.p99),
            x(r.p999),
            x(r.max)
        );
    }
}

fn rate_label(r: Option<f64>) -> String {
    r.map_or("max".into(), |h| format!("{h}/s"))
}

impl BenchReport {
    /// The report as Markdown tables.
    pub fn markdown(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let m = &self.machine;
        let _ = writeln!(
            s,
            "Machine: {} CPUs, {}, Linux {} (load average {:.2} before the run). {} measured \
             frames per case after {} warm-up; detector `{}`, {} particles, planner `{}`, \
             stages at {}{}.\n",
            m.nproc,
            m.cpu_model,
            m.kernel,
            self.loadavg_before,
            self.frames,
            self.warmup,
            self.detector,
            self.particles,
            self.planner,
            match (self.rt_priority, self.cpus.is_empty()) {
                (0, true) => "normal priority, unpinned".to_string(),
                (0, false) => format!("normal priority on CPUs {:?}", self.cpus),
                (p, true) => format!("SCHED_FIFO {p}..{} along the loop, unpinned", p + 4),
                (p, false) => format!(
                    "SCHED_FIFO {p}..{} along the loop on CPUs {:?}",
                    p + 4,
                    self.cpus
                ),
            },
            match self.cpu_dma_latency_us {
                Some(us) => format!("; CPU wake-up latency held at ≤ {us} µs (PM QoS)"),
                None => String::new(),
            }
        );
        if !self.complete {
            let _ = writeln!(
                s,
                "**INCOMPLETE: at least one case did not run as asked; its figures are partial.**\n"
            );
        }
        let _ = writeln!(
            s,
            "| transport | frame | rate | RT | load | frames | fps | dropped | complete |\n|---|---|---|---|---|---|---|---|---|"
        );
        for c in &self.cases {
            let _ = writeln!(
                s,
                "| {} | {}/{} | {:.1} | {} | {} |",
                c.case.columns(&c.observer),
                c.measured,
                c.frames,
                c.achieved_fps,
                c.frames_dropped,
                match &c.error {
                    None => "yes".to_string(),
                    Some(e) => format!("**no**: {e}"),
                }
            );
        }
        let table = |s: &mut String, title: &str, rows: &[HopRow]| {
            let _ = writeln!(
                s,
                "\n{title} (µs)\n\n| transport | frame | rate | RT | load | hop | n | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
            );
            for r in rows {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                    r.case.columns(&r.observer),
                    r.hop,
                    r.samples,
                    r.p50_us,
                    r.p90_us,
                    r.p99_us,
                    r.p999_us,
                    r.max_us
                );
            }
        };
        table(&mut s, "Latency per hop", &self.hops);
        ratio_table(
            &mut s,
            "Copying over zero-copy, per percentile",
            &self.ratios,
            1,
        );
        if !self.load_ratios.is_empty() {
            let _ = writeln!(
                s,
                "\nUnder load: loaded / unloaded, same case otherwise (µs loaded / unloaded, ratio)\n\n| load | RT | transport | frame | rate | hop | p50 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|---|---|"
            );
            let cell = |v: [f64; 2], r: f64| format!("{:.1} / {:.1} ({r:.2}×)", v[0], v[1]);
            for r in &self.load_ratios {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {}x{} | {} | {} | {} | {} | {} | {} |",
                    r.case.load,
                    rt_label(r.case.rt),
                    r.case.transport,
                    r.case.width,
                    r.case.height,
                    rate_label(r.case.rate_hz),
                    r.hop,
                    cell(r.p50_us, r.p50),
                    cell(r.p99_us, r.p99),
                    cell(r.p999_us, r.p999),
                    cell(r.max_us, r.max)
                );
            }
        }
        ratio_table(
            &mut s,
            "Observers over none, per percentile",
            &self.observer_ratios,
            2,
        );
        table(
            &mut s,
            "Stage processing, receive to send",
            &self.processing,
        );
        let _ = writeln!(
            s,
            "\nCPU per stage process\n\n| transport | frame | rate | RT | load | stage | CPU ms | µs/frame | idle % of a core |\n|---|---|---|---|---|---|---|---|---|"
        );
        for c in &self.cpu {
            let _ = writeln!(
                s,
                "| {} | {} | {:.1} | {:.1} | {:.3} ({:.1} s) |",
                c.case.columns("none"),
                c.stage,
                c.busy_cpu_ms,
                c.cpu_us_per_frame,
                c.idle_cpu_percent,
                c.idle_s
            );
        }
        s
    }
}

fn quantiles(h: &Histogram<u64>) -> [f64; 5] {
    let us = |ns: u64| ns as f64 / 1000.0;
    [
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.9)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max()),
    ]
}

fn row(case: &Case, load: &str, hop: &str, h: &Histogram<u64>) -> HopRow {
    let [p50, p90, p99, p999, max] = quantiles(h);
    HopRow {
        case: CaseKey::of(case, load),
        hop: hop.into(),
        observer: "none".into(),
        samples: h.len(),
        p50_us: p50,
        p90_us: p90,
        p99_us: p99,
        p999_us: p999,
        max_us: max,
    }
}

fn cdf(case: &Case, load: &str, hop: Hop, h: &Histogram<u64>) -> Cdf {
    let mut points = Vec::new();
    for i in 0..=1000 {
        let q = f64::from(i) / 1000.0;
        points.push((h.value_at_quantile(q) as f64 / 1000.0, q));
    }
    Cdf {
        label: format!(
            "{} {}x{} {}{}{}",
            case.transport.label(),
            case.width,
            case.height,
            case.rate.label(),
            if case.rt { " RT" } else { "" },
            if load == "none" {
                String::new()
            } else {
                format!(" {load}")
            }
        ),
        hop,
        points,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::bench::Rate;
    use crate::monitor::Histograms;
    use crate::msg::StageId;

    fn case(transport: TransportKind) -> Case {
        Case {
            transport,
            width: 4,
            height: 2,
            rate: Rate::FlatOut,
            rt: false,
            load: None,
            observer: 0,
        }
    }

    /// A histogram with one sample of `ns`.
    fn one(ns: u64) -> Histograms<Hop> {
        let mut h = Histograms::new();
        h.record(Hop::CaptureToDetect, ns);
        h
    }

    fn hop_row(transport: TransportKind, ns: u64) -> HopRow {
        let h = one(ns);
        row(
            &case(transport),
            "none",
            Hop::CaptureToDetect.name(),
            h.get(Hop::CaptureToDetect).unwrap(),
        )
    }

    #[test]
    fn a_row_is_named_by_its_hop_and_given_in_microseconds() {
        let r = hop_row(TransportKind::Iceoryx2, 2_000);
        assert_eq!((r.hop.as_str(), r.samples), ("capture_to_detect", 1));
        assert!(
            (r.p50_us - 2.0).abs() < 0.01 && (r.max_us - 2.0).abs() < 0.01,
            "{r:?}"
        );
    }

    #[test]
    fn a_rows_case_is_flattened_into_it_when_written() {
        let t = toml::Value::try_from(hop_row(TransportKind::Uds, 1_000)).unwrap();
        let t = t.as_table().unwrap();
        assert_eq!(t["transport"].as_str(), Some("uds-copy"));
        assert_eq!(
            (t["width"].as_integer(), t["load"].as_str()),
            (Some(4), Some("none"))
        );
        assert!(!t.contains_key("case"), "{t:?}");
    }

    #[test]
    fn a_copying_transports_row_is_divided_by_zero_copys() {
        let r = ratios(&[
            hop_row(TransportKind::Iceoryx2, 1_000),
            hop_row(TransportKind::Uds, 20_000),
        ]);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].versus, "uds-copy / zero-copy");
        assert!((r[0].p99 - 20.0).abs() < 0.05, "{r:?}");
    }

    #[test]
    fn a_row_without_a_zero_copy_partner_has_no_ratio() {
        let mut other = hop_row(TransportKind::Iceoryx2, 1_000);
        other.case.width = 8;
        assert!(ratios(&[other, hop_row(TransportKind::Uds, 20_000)]).is_empty());
    }

    #[test]
    fn an_observers_row_is_divided_by_the_same_case_without_one() {
        let base = hop_row(TransportKind::Iceoryx2, 1_000);
        let with = HopRow {
            observer: "record".into(),
            ..hop_row(TransportKind::Iceoryx2, 1_050)
        };
        let r = observer_ratios(&[base, with]);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].versus, "record / none (zero-copy)");
        assert!((r[0].p99 - 1.05).abs() < 0.01, "{r:?}");
    }

    #[test]
    fn an_observers_row_is_no_transport_ratio_partner_of_a_baseline() {
        let with = HopRow {
            observer: "record".into(),
            ..hop_row(TransportKind::Iceoryx2, 1_000)
        };
        assert!(ratios(&[with, hop_row(TransportKind::Uds, 20_000)]).is_empty());
    }

    #[test]
    fn a_cdf_climbs_from_zero_to_one() {
        let h = one(5_000);
        let c = cdf(
            &case(TransportKind::Iceoryx2),
            "none",
            Hop::CaptureToDetect,
            h.get(Hop::CaptureToDetect).unwrap(),
        );
        assert_eq!((c.points[0].1, c.points[c.points.len() - 1].1), (0.0, 1.0));
        assert!(c.points.windows(2).all(|w| w[0].0 <= w[1].0), "{c:?}");
        assert_eq!(c.label, "zero-copy 4x2 max");
    }

    #[test]
    fn this_machine_has_at_least_one_cpu() {
        assert!(Machine::this().nproc >= 1);
    }

    /// The report of a benchmark on `config/bench.toml` with one case, measured by `m`.
    fn report_of(m: &Measured) -> BenchReport {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/bench.toml");
        let o = crate::bench::BenchOptions {
            base: crate::config::PipelineConfig::load(&path).unwrap(),
            exe: "aod".into(),
            frames: 1,
            warmup: 0,
            rates: vec![Rate::FlatOut],
            sizes: vec![(4, 2)],
            transports: vec![TransportKind::Iceoryx2],
            idle: std::time::Duration::ZERO,
            watchdog: std::time::Duration::from_secs(1),
            rt: crate::config::RtConfig::default(),
            rt_modes: vec![false],
            loads: Vec::new(),
            observers: Vec::new(),
            rounds: 1,
        };
        let mut r = BenchReport::new(&o);
        r.add_case(&case(TransportKind::Iceoryx2), "none", None, m);
        r
    }

    #[test]
    fn a_loaded_row_is_divided_by_the_same_case_unloaded() {
        let unloaded = hop_row(TransportKind::Iceoryx2, 10_000);
        let mut loaded = hop_row(TransportKind::Iceoryx2, 15_000);
        loaded.case.load = "cpu:2".into();
        let r = load_ratios(&[unloaded, loaded]);
        assert_eq!(r.len(), 1);
        assert_eq!((r[0].case.load.as_str(), r[0].case.rt), ("cpu:2", false));
        assert!((r[0].p99 - 1.5).abs() < 0.01, "{r:?}");
    }

    #[test]
    fn a_loaded_row_is_not_divided_by_an_unloaded_row_of_the_other_rt_setting() {
        let mut unloaded = hop_row(TransportKind::Iceoryx2, 10_000);
        unloaded.case.rt = true;
        let mut loaded = hop_row(TransportKind::Iceoryx2, 15_000);
        loaded.case.load = "cpu:2".into();
        assert!(load_ratios(&[unloaded, loaded]).is_empty());
    }

    #[test]
    fn the_markdown_has_an_under_load_table_when_loads_ran() {
        let mut m = Measured::new();
        m.hops.record(Hop::CaptureToDetect, 10_000);
        let mut r = report_of(&m);
        let mut loaded = r.hops[0].clone();
        loaded.case.load = "memory:1".into();
        loaded.p99_us *= 3.0;
        r.hops.push(loaded);
        r.load_ratios = load_ratios(&r.hops);
        let md = r.markdown();
        assert!(
            md.contains("Under load") && md.contains("| memory:1 | off |"),
            "{md}"
        );
    }

    #[test]
    fn a_case_adds_a_row_for_every_hop_it_measured_in_loop_order() {
        let mut m = Measured::new();
        m.hops.record(Hop::EndToEnd, 10);
        m.hops.record(Hop::ArmToCapture, 10);
        let r = report_of(&m);
        let hops: Vec<&str> = r.hops.iter().map(|h| h.hop.as_str()).collect();
        assert_eq!(hops, ["arm_to_capture", "end_to_end"]);
    }

    #[test]
    fn a_case_adds_the_cdfs_of_the_plotted_hops_only() {
        let mut m = Measured::new();
        for hop in Hop::ALL {
            m.hops.record(hop, 10);
        }
        let r = report_of(&m);
        let hops: Vec<Hop> = r.cdfs.iter().map(|c| c.hop).collect();
        assert_eq!(hops, CDF_HOPS);
    }

    #[test]
    fn frames_captured_but_not_commanded_are_dropped() {
        let mut m = Measured::new();
        let mut beat = crate::msg::HeartbeatMsg::default();
        beat.header.stage = StageId::Capture.index() as u32;
        beat.sent = 3;
        m.beats.insert(StageId::Capture.index(), beat);
        m.commands = 2;
        let r = report_of(&m);
        assert_eq!((r.cases[0].frames_captured, r.frames_dropped), (3, 1));
    }

    #[test]
    fn an_external_case_adds_its_hop_under_its_own_transport() {
        let mut r = report_of(&Measured::new());
        let hops = one(3_000);
        r.add_external_case(&ExternalCase {
            transport: "zenoh-shm",
            width: 4,
            height: 2,
            rate: Rate::FlatOut,
            hops: &hops,
            received: 1,
            measured: 1,
            achieved_fps: 0.0,
            error: None,
        });
        let row = r
            .hops
            .iter()
            .find(|h| h.case.transport == "zenoh-shm")
            .unwrap();
        assert_eq!(
            (row.hop.as_str(), r.cases[1].complete),
            ("capture_to_detect", true)
        );
    }

    #[test]
    fn an_external_case_gets_its_ratio_to_zero_copy() {
        let mut peer = hop_row(TransportKind::Iceoryx2, 30_000);
        peer.case.transport = "dora".into();
        let r = ratios(&[hop_row(TransportKind::Iceoryx2, 1_000), peer]);
        assert_eq!(r[0].versus, "dora / zero-copy");
    }

    #[test]
    fn a_case_with_an_error_makes_the_report_incomplete_and_says_so() {
        let r = report_of(&Measured::failed("stage detect exited".into()));
        assert!(!r.complete);
        assert!(r.markdown().contains("**INCOMPLETE"), "{}", r.markdown());
        assert!(r.markdown().contains("**no**: stage detect exited"));
    }
}
