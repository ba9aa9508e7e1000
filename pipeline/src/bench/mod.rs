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

mod measure;
mod observers;
mod report;
mod run;

pub use observers::ObserverSpec;

pub use measure::cpu_time_ns;
pub use report::{
    BenchReport, CDF_HOPS, CaseRow, Cdf, HopRow, Machine, Ratio, StageCpu, loadavg, ratios,
};

use crate::config::{PipelineConfig, TransportKind};
use std::path::PathBuf;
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

    fn label(self) -> String {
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
    /// SCHED_FIFO priority of the arm stage, and of the bench's listener; each stage
    /// downstream gets one more (capture +1 ... plan +4), so that on a shared core a stage
    /// preempts its producer as soon as its input arrives (0: each stage's own setting).
    pub rt_priority: u8,
    /// CPUs every stage is pinned to (empty: each stage's own setting).
    pub cpus: Vec<usize>,
    /// Hold the CPUs' wake-up latency at most this many microseconds during the run
    /// ([`crate::rt::hold_cpu_dma_latency`]); `None`: leave the idle states alone.
    pub cpu_dma_latency_us: Option<u32>,
    /// Each case is run once per observer, in this order (empty: once, with none).
    pub observers: Vec<ObserverSpec>,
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
    /// Index into [`BenchOptions::observer_list`].
    observer: usize,
}

impl Case {
    fn describe(&self) -> String {
        format!(
            "{} {}x{} at {}",
            self.transport.label(),
            self.width,
            self.height,
            self.rate.label()
        )
    }
}

/// Runs the benchmark. `progress` is told about each case as it starts and ends.
pub fn run(o: &BenchOptions, progress: &mut dyn FnMut(&str)) -> BenchReport {
    let mut report = BenchReport::new(o);
    // Held until the function returns, so over every case.
    let latency_hold =
        o.cpu_dma_latency_us
            .and_then(|us| match crate::rt::hold_cpu_dma_latency(us) {
                Ok(hold) => Some(hold),
                Err(e) => {
                    warn!("{e}");
                    None
                }
            });
    report.cpu_dma_latency_us = latency_hold.as_ref().map(|h| h.us);
    if o.rt_priority > 0 {
        // The listener must keep up with the stages, or it loses their messages.
        let host = crate::config::HostConfig {
            rt_priority: o.rt_priority,
            ..crate::config::HostConfig::default()
        };
        for w in crate::rt::apply("bench", &host) {
            warn!("{w}");
        }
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
                // Innermost, so a case with and without its observers runs back to back.
                for observer in 0..o.observer_list().len() {
                    cases.push(Case {
                        transport,
                        width,
                        height,
                        rate,
                        observer,
                    });
                }
            }
        }
    }
    let observers = o.observer_list();
    for (i, case) in cases.iter().enumerate() {
        let n = cases.len();
        let with = match observers.get(case.observer) {
            Some(s) if !s.processes.is_empty() => format!(" with {}", s.name),
            _ => String::new(),
        };
        progress(&format!(
            "case {}/{n}: {}{with} ...",
            i + 1,
            case.describe()
        ));
        let m = run::case(o, case, i, &dir);
        let row = report.add_case(case, &m);
        let describe = format!("{}{with}", case.describe());
        progress(&match &row.error {
            None => format!(
                "case {}/{n}: {}: {} frames at {:.1}/s, {} dropped",
                i + 1,
                describe,
                row.measured,
                row.achieved_fps,
                row.frames_dropped
            ),
            Some(e) => format!("case {}/{n}: {describe}: INCOMPLETE: {e}", i + 1),
        });
        if !row.complete {
            info!("stopping the benchmark after an incomplete case");
            break;
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    report.ratios = ratios(&report.hops);
    report.observer_ratios = report::observer_ratios(&report.hops);
    report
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
            observer: 0,
        };
        assert_eq!(c.describe(), "uds-copy 64x48 at 50/s");
    }
}
