//! `aod bench`: the latency benchmark of the multi-process pipeline.
//!
//! For every case (transport × frame size × rate) it writes a derived pipeline config (its
//! own iceoryx2 prefix, the transport, the frame size, the arm's move time that paces the
//! loop, a step limit of `warmup + frames`), starts the five stage processes
//! (`aod stage NAME`, through the supervisor's [`StageProcs`](crate::supervisor::StageProcs)),
//! listens to the commands, arm states and heartbeats over the same transport, and records
//! HDR histograms (the monitor's [`Histograms`](crate::monitor::Histograms), the same
//! recording as `aod run`'s) of every hop (`recv(stage) − sent(upstream)`, from the stamps
//! every header carries), of end to end (frame capture started → command sent) and of the
//! pipeline overhead: end to end less the two pieces of hardware time in it, the camera's
//! readout (the frame source's fill of the sample, which the mock camera writes in place as
//! a camera's DMA would) and the detector's processing. It samples the CPU time of every
//! stage process (`/proc/<pid>/task/*/schedstat`) over the measured frames and over an idle
//! interval after the loop has ended (every stage then waits for input), then stops the
//! stages and removes what the case left in `/dev/shm` and on disk.
//!
//! A watchdog ends a case whose frames stop arriving; a stage that exits ends it too. Either
//! way the report says `complete: false` and the caller exits non-zero: figures of an
//! incomplete run are never passed off as complete.
//!
//! With observers (`aod bench --observers none,record,bridge`), every case is run once per
//! observer, back to back: the same stages without extra processes and with a recorder or a
//! bridge subscribed beside them ([`ObserverSpec`]: the bench starts them from the `aod`
//! executable and knows nothing else of them), and the report divides each observer's
//! percentiles by the baseline's ([`BenchReport::observer_ratios`]).
//!
//! Hops are named by [`Hop::name`](crate::monitor::Hop::name) in the JSON and the tables.
//! `run` starts a case's stages and drives its frames, `measure` makes the histograms from
//! the stamps, `report` the [`BenchReport`], its tables, ratios and CDFs.
//!
//! ```
//! use aod_pipeline::bench::Rate;
//! assert_eq!(Rate::parse("max"), Ok(Rate::FlatOut));
//! assert_eq!(Rate::parse("30").map(Rate::hz), Ok(Some(30.0)));
//! ```

mod load;
mod measure;
mod observers;
mod report;
mod run;

pub use load::{
    CpuLoad, Load, MemoryLoad, Running, Stopped, Worker, last_level_cache_bytes, parse_builtin,
};
pub use observers::ObserverSpec;

pub use measure::cpu_time_ns;
pub use report::{
    BenchReport, CDF_HOPS, CaseRow, Cdf, ExternalCase, HopRow, LoadRatio, Machine, Ratio, StageCpu,
    load_ratios, loadavg, ratios,
};

use crate::config::{PipelineConfig, RtConfig, TransportKind};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tracing::{info, warn};

/// How fast frames are taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// As fast as the loop goes (the arm's moves take no time).
    FlatOut,
    /// About this many frames a second, paced by the arm's move time.
    Hz(f64),
}

impl Rate {
    /// `Some(hz)` for a paced rate.
    pub fn hz(self) -> Option<f64> {
        match self {
            Rate::FlatOut => None,
            Rate::Hz(h) => Some(h),
        }
    }

    /// Parses `max` or a rate in Hz.
    pub fn parse(s: &str) -> Result<Rate, String> {
        if matches!(s, "max" | "flat-out" | "flat") {
            return Ok(Rate::FlatOut);
        }
        match s.parse::<f64>() {
            Ok(h) if h.is_finite() && h > 0.0 && h <= 1000.0 => Ok(Rate::Hz(h)),
            _ => Err(format!(
                "rate {s:?}: expected `max` or a rate in Hz in (0, 1000]"
            )),
        }
    }

    /// `max` or `30/s`, as the report writes it.
    pub fn label(self) -> String {
        match self {
            Rate::FlatOut => "max".into(),
            Rate::Hz(h) => format!("{h}/s"),
        }
    }
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The base pipeline config (`config/bench.toml`).
    pub base: PipelineConfig,
    /// The `aod` executable the stages are started from.
    pub exe: PathBuf,
    /// Measured frames per case.
    pub frames: u64,
    /// Frames run before measuring, per case.
    pub warmup: u64,
    /// Rates to run.
    pub rates: Vec<Rate>,
    /// Frame sizes (width, height) to run.
    pub sizes: Vec<(u32, u32)>,
    /// Transports to compare.
    pub transports: Vec<TransportKind>,
    /// Idle interval after each case's loop has ended, for the stages' idle CPU.
    pub idle: Duration,
    /// A case fails when no frame completes for this long.
    pub watchdog: Duration,
    /// The real-time settings of a case run with them (`[rt]` of the base config, as the
    /// command line amended it): the stages' CPUs and SCHED_FIFO priorities (arm lowest, the
    /// bench's listener at the arm's), memory locked, the PM QoS hold while such a case runs.
    pub rt: RtConfig,
    /// Run every case without the real-time settings (`false`), with them (`true`), or both,
    /// in this order.
    pub rt_modes: Vec<bool>,
    /// Loads: every case is run unloaded, then under each of these in turn.
    pub loads: Vec<Arc<dyn Load>>,
    /// Each case is run once per observer, in this order (empty: once, with none).
    pub observers: Vec<ObserverSpec>,
    /// The whole list of cases is run this many times, one round after the other, and each
    /// case's latencies are pooled over its rounds (0 counts as 1): a drift of a shared
    /// machine then weighs on every case alike, and the percentiles rest on more frames.
    pub rounds: usize,
}

impl BenchOptions {
    /// The observers every case runs with (`[none]` when none were asked for).
    pub fn observer_list(&self) -> Vec<ObserverSpec> {
        if self.observers.is_empty() {
            vec![ObserverSpec::none()]
        } else {
            self.observers.clone()
        }
    }
}

/// One case of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Case {
    transport: TransportKind,
    width: u32,
    height: u32,
    rate: Rate,
    /// Run with the real-time settings.
    rt: bool,
    /// The load beside it (an index into [`BenchOptions::loads`]; `None`: unloaded).
    load: Option<usize>,
    /// Index into [`BenchOptions::observer_list`].
    observer: usize,
}

impl Case {
    fn describe(&self) -> String {
        format!(
            "{} {}x{} at {}{}{}",
            self.transport.label(),
            self.width,
            self.height,
            self.rate.label(),
            if self.rt { ", RT" } else { "" },
            match self.load {
                Some(i) => format!(", load #{}", i + 1),
                None => String::new(),
            }
        )
    }
}

/// The label of a case's load in the report (`none` when unloaded).
fn load_label(o: &BenchOptions, case: &Case) -> String {
    case.load
        .and_then(|i| o.loads.get(i))
        .map_or_else(|| "none".to_string(), |l| l.label())
}

/// Runs the benchmark. `progress` is told about each case as it starts and ends.
pub fn run(o: &BenchOptions, progress: &mut dyn FnMut(&str)) -> BenchReport {
    let mut report = BenchReport::new(o);
    // Decided once; each fallback is warned about once (the stages only log it).
    let probe = crate::rt::Probe::this_process();
    let (in_force, fallbacks) = crate::rt::decide(&o.rt, &probe);
    if o.rt_modes.contains(&true) {
        for w in &fallbacks {
            warn!("{w}");
        }
        report.cpu_dma_latency_us = in_force.cpu_dma_latency_us;
        report.rt_in_force = Some(in_force.clone());
    }
    let dir = o
        .base
        .file
        .ipc
        .root
        .join(format!("bench-{}", std::process::id()));
    if let Err(e) = std::fs::create_dir_all(&dir) {
        report.failed_to_start(format!("{}: {e}", dir.display()));
        return report;
    }
    let mut cases = Vec::new();
    for &rate in &o.rates {
        for &(width, height) in &o.sizes {
            for &transport in &o.transports {
                for &rt in &o.rt_modes {
                    for load in std::iter::once(None).chain((0..o.loads.len()).map(Some)) {
                        // Innermost, so a case with and without its observers runs back to
                        // back.
                        for observer in 0..o.observer_list().len() {
                            cases.push(Case {
                                transport,
                                width,
                                height,
                                rate,
                                rt,
                                load,
                                observer,
                            });
                        }
                    }
                }
            }
        }
    }
    let observers = o.observer_list();
    let rounds = o.rounds.max(1);
    // Each case's runs so far, pooled, with its load's work.
    let mut pooled: Vec<Option<(measure::Measured, Option<u64>)>> =
        (0..cases.len()).map(|_| None).collect();
    'rounds: for round in 0..rounds {
        for (i, case) in cases.iter().enumerate() {
            let n = cases.len();
            let with = match observers.get(case.observer) {
                Some(s) if !s.processes.is_empty() => format!(" with {}", s.name),
                _ => String::new(),
            };
            let of = if rounds > 1 {
                format!("round {}/{rounds}, ", round + 1)
            } else {
                String::new()
            };
            progress(&format!(
                "{of}case {}/{n}: {}{with} ...",
                i + 1,
                case.describe()
            ));
            let setting = Setting::enter(case, &in_force);
            // On the stages' CPUs: the load competes with the loop for them.
            let started = case
                .load
                .and_then(|l| o.loads.get(l))
                .map(|l| l.start(&setting.cpus));
            let mut m = match &started {
                Some(Err(e)) => measure::Measured::failed(format!("starting the load: {e}")),
                _ => {
                    // Observers off the stages' CPUs, as `aod run` starts them.
                    let free = if case.rt {
                        crate::rt::housekeeping_cpus(&in_force, &probe.cpus)
                    } else {
                        Vec::new()
                    };
                    run::case(o, case, i, &dir, &free)
                }
            };
            let load_work = match started {
                Some(Ok(running)) => {
                    let stopped = running.stop();
                    if let Some(e) = stopped.errors.first()
                        && m.error.is_none()
                    {
                        m.error = Some(e.clone());
                    }
                    Some(stopped.work)
                }
                _ => None,
            };
            drop(setting);
            let describe = format!("{}{with}", case.describe());
            progress(&match &m.error {
                None => format!(
                    "{of}case {}/{n}: {}: {} frames at {:.1}/s, {} dropped",
                    i + 1,
                    describe,
                    m.measured,
                    m.fps(),
                    m.dropped()
                ),
                Some(e) => format!("{of}case {}/{n}: {describe}: INCOMPLETE: {e}", i + 1),
            });
            let complete = m.error.is_none();
            pooled[i] = Some(match pooled[i].take() {
                None => (m, load_work),
                Some((mut p, work)) => {
                    p.absorb(m);
                    let work = match (work, load_work) {
                        (Some(a), Some(b)) => Some(a + b),
                        (a, b) => a.or(b),
                    };
                    (p, work)
                }
            });
            if !complete {
                info!("stopping the benchmark after an incomplete case");
                break 'rounds;
            }
        }
    }
    for (case, p) in cases.iter().zip(pooled) {
        if let Some((m, work)) = p {
            report.add_case(case, &load_label(o, case), work, &m);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    report.ratios = ratios(&report.hops);
    report.load_ratios = load_ratios(&report.hops);
    report.observer_ratios = report::observer_ratios(&report.hops);
    report
}

/// The bench process's side of a case's real-time setting, for as long as the case runs:
/// its listener's priority (it must keep up with the stages, or it loses their messages)
/// and the PM QoS hold.
struct Setting {
    /// The CPUs of the stages (a load runs there; empty: anywhere).
    cpus: Vec<usize>,
    _hold: Option<crate::rt::CpuLatencyHold>,
}

impl Setting {
    fn enter(case: &Case, f: &crate::rt::InForce) -> Setting {
        let on = case.rt;
        let priority = f.priorities.get("arm").copied().filter(|_| on);
        let set = match priority {
            Some(p) => crate::rt::set_priority(p),
            None => crate::rt::leave_realtime(),
        };
        if let Err(e) = set {
            warn!("bench listener: {e}");
        }
        let hold = match f.cpu_dma_latency_us {
            Some(us) if on => crate::rt::hold_cpu_dma_latency(us)
                .map_err(|e| warn!("{e}"))
                .ok(),
            _ => None,
        };
        let mut cpus: Vec<usize> = if on {
            f.cpus.values().flatten().copied().collect()
        } else {
            Vec::new()
        };
        cpus.sort_unstable();
        cpus.dedup();
        Setting { cpus, _hold: hold }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn max_is_flat_out() {
        assert_eq!(Rate::parse("max").unwrap(), Rate::FlatOut);
    }

    #[test]
    fn a_number_is_a_rate_in_hz() {
        assert_eq!(Rate::parse("30").unwrap(), Rate::Hz(30.0));
    }

    #[test]
    fn zero_is_not_a_rate() {
        assert!(Rate::parse("0").unwrap_err().contains("(0, 1000]"));
    }

    #[test]
    fn a_word_other_than_max_is_not_a_rate() {
        assert!(Rate::parse("fast").unwrap_err().contains("fast"));
    }

    #[test]
    fn a_case_describes_itself_by_transport_size_and_rate() {
        let c = Case {
            transport: TransportKind::Uds,
            width: 64,
            height: 48,
            rate: Rate::Hz(50.0),
            rt: false,
            load: None,
            observer: 0,
        };
        assert_eq!(c.describe(), "uds-copy 64x48 at 50/s");
    }

    #[test]
    fn a_case_with_rt_and_a_load_says_so() {
        let c = Case {
            transport: TransportKind::Iceoryx2,
            width: 64,
            height: 48,
            rate: Rate::FlatOut,
            rt: true,
            load: Some(0),
            observer: 0,
        };
        assert_eq!(c.describe(), "zero-copy 64x48 at max, RT, load #1");
    }
}
