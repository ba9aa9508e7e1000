//! One case run: its config written, its five stage processes started through the
//! supervisor's [`StageProcs`], frames driven through them until the loop's step limit, the
//! CPU of the stages sampled over the measured frames and an idle interval, the stages
//! stopped and the case's shared memory and sockets removed.

use super::measure::{CpuSamples, Measured, cpu_time_ns};
use super::observers::{self, ObserverSpec};
use super::{BenchOptions, Case, Rate};
use crate::config::{PipelineConfig, RestartPolicy, RtConfig, TransportKind};
use crate::context::Handover;
use crate::ipc::{self, Ipc};
use crate::listen::{Listener, Subscriptions, Take};
use crate::msg::StageId;
use crate::port::{PortError, Transport, Wake};
use crate::supervisor::{Domain, Launcher, StagePids, StageProcs};
use crate::uds::{self, Uds};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};
use tracing::warn;

/// Runs case `index` (its config and domain under `dir`) and cleans up after it.
/// `free`: the CPUs the stages leave to the observers (empty: anywhere).
pub(super) fn case(
    o: &BenchOptions,
    case: &Case,
    index: usize,
    dir: &Path,
    free: &[usize],
) -> Measured {
    let config = match case_config(o, case, index, dir) {
        Ok(c) => c,
        Err(e) => return Measured::failed(e),
    };
    let ipc_cfg = &config.file.ipc;
    let observer = o
        .observer_list()
        .get(case.observer)
        .cloned()
        .unwrap_or_else(ObserverSpec::none);
    let extra = Extra {
        observer: &observer,
        dir,
        index,
        free,
    };
    let m = match case.transport {
        TransportKind::Uds => match Uds::new(ipc_cfg) {
            Ok(mut t) => drive(&mut t, o, &config, &extra),
            Err(e) => Measured::failed(e.to_string()),
        },
        TransportKind::Iceoryx2 | TransportKind::Iceoryx2Memcpy => {
            match Ipc::new(ipc_cfg, "aod-bench") {
                Ok(mut t) => drive(&mut t, o, &config, &extra),
                Err(e) => Measured::failed(e.to_string()),
            }
        }
    };
    if let Err(e) = uds::remove_leftovers(ipc_cfg) {
        warn!("removing the sockets of {}: {e}", case.describe());
    }
    match ipc::remove_domain_leftovers(ipc_cfg) {
        Ok(true) => {}
        Ok(false) => warn!("{}: iceoryx2 nodes still alive", case.describe()),
        Err(e) => warn!("{}: cleaning up shared memory: {e}", case.describe()),
    }
    m
}

/// The config of a case, written for its stage processes.
fn case_config(
    o: &BenchOptions,
    case: &Case,
    index: usize,
    dir: &Path,
) -> Result<PipelineConfig, String> {
    let mut f = o.base.file.clone();
    let base = o.base.path.parent().unwrap_or(Path::new("."));
    f.scenario = base.join(&f.scenario);
    f.max_steps = o.warmup + o.frames;
    f.stop_at_target = false;
    f.ipc.transport = case.transport;
    f.ipc.prefix = format!("{}b{index}_", f.ipc.prefix);
    f.capture.width = case.width;
    f.capture.height = case.height;
    f.supervisor.restart = RestartPolicy::Never;
    // The stages apply `[rt]` themselves; the bench holds the PM QoS request for them.
    f.rt = if case.rt {
        RtConfig {
            cpu_dma_latency_us: None,
            ..o.rt.clone()
        }
    } else {
        RtConfig::default()
    };
    f.arm.move_time_ms = match case.rate {
        Rate::FlatOut => 0.0,
        // The loop adds the arm's polling and the pipeline's own latency to the move.
        Rate::Hz(h) => (1000.0 / h - f.arm.poll_ms).max(0.0),
    };
    let path = dir.join(format!("case{index}.toml"));
    let text = toml::to_string(&f).map_err(|e| format!("encoding the case config: {e}"))?;
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut config = PipelineConfig::load(&path).map_err(|e| e.to_string())?;
    // As written: not the environment's overrides (the stages do not see them either).
    config.file.ipc = f.ipc;
    Ok(config)
}

/// The bench's own subscriptions: every message that tells it about the loop, each one
/// waking it. Its detection receiver only stands where `aod run`'s supervisor has one, so the
/// detect stage delivers to as many subscribers as in a run.
const LISTEN: Subscriptions = Subscriptions {
    frame: Take::Not,
    belief: Take::Not,
    ..Subscriptions::all(Take::Wakes)
};

/// Waits at most `timeout`, then hands everything that arrived to the measurements.
/// `false` on a stop request.
fn pump<T: Transport>(
    l: &mut Listener<T>,
    m: &mut Measured,
    timeout: Duration,
) -> Result<bool, PortError> {
    Ok(l.pump(timeout, m)? != Wake::Stop)
}

/// The CPU time of every stage process now.
fn cpu_now(pids: &StagePids) -> BTreeMap<StageId, u64> {
    pids.iter()
        .map(|(s, p)| (*s, cpu_time_ns(*p).unwrap_or(0)))
        .collect()
}

/// `Some(why)` when a stage process has exited: a case runs its stages to the end.
fn stage_exited(procs: &mut StageProcs, m: &Measured, total: u64) -> Option<String> {
    procs.exited().map(|exit| {
        format!(
            "stage {} exited ({}) after {} of {total} frames",
            exit.stage,
            exit.describe(),
            m.commands
        )
    })
}

/// The observer processes of a case and where they are started.
struct Extra<'a> {
    observer: &'a ObserverSpec,
    dir: &'a Path,
    index: usize,
    /// The CPUs the stages leave free (`{cpus}`).
    free: &'a [usize],
}

/// Starts the case's observers, then its stages (config already written) and drives frames through them over
/// transport `t` (the bench's own ports) until the loop ends, a stage exits or the watchdog
/// trips; then the idle interval, and the stages are stopped.
fn drive<T: Transport>(
    t: &mut T,
    o: &BenchOptions,
    config: &PipelineConfig,
    extra: &Extra<'_>,
) -> Measured {
    let mut m = Measured::with_warmup(o.warmup);
    let mut ports = match Listener::open(t, LISTEN) {
        Ok(p) => p,
        Err(e) => return Measured::failed(format!("bench ports: {e}")),
    };
    // Subscribed before the first stage starts, as `aod run` starts its recorder.
    let observing = match observers::start(
        extra.observer,
        &o.exe,
        &observers::Place {
            config: &config.path,
            dir: extra.dir,
            case: extra.index,
            cpus: extra.free,
        },
    ) {
        Ok(r) => r,
        Err(e) => return Measured::failed(e),
    };
    let mut procs = StageProcs::new(Launcher {
        exe: o.exe.clone(),
        config: config.path.clone(),
        // The stages stop when the bench goes away; no faults, no run directory.
        handover: Handover {
            supervisor_pid: i32::try_from(std::process::id()).ok(),
            ..Handover::default()
        },
        verbose: 0,
        // The case config names its own domain: no override from our environment.
        domain: Domain::ConfigOnly,
        quiet: false,
    });
    for stage in [
        StageId::Plan,
        StageId::Estimate,
        StageId::Detect,
        StageId::Capture,
        StageId::Arm,
    ] {
        if let Err(e) = procs.start(stage) {
            m.error = Some(e.to_string());
            break;
        }
    }
    let pids = procs.pids();
    let total = o.warmup + o.frames;
    let mut cpu_start = None;
    let mut cpu_end = BTreeMap::new();
    let mut last = (0u64, Instant::now());
    let pump_wait = Duration::from_millis(50);
    if m.error.is_none() {
        loop {
            match pump(&mut ports, &mut m, pump_wait) {
                Ok(true) => {}
                Ok(false) => {
                    m.error = Some("interrupted".into());
                    break;
                }
                Err(e) => {
                    m.error = Some(format!("bench ports: {e}"));
                    break;
                }
            }
            if cpu_start.is_none() && m.commands >= o.warmup {
                cpu_start = Some(cpu_now(&pids));
            }
            if m.done {
                cpu_end = cpu_now(&pids);
                break;
            }
            if let Some(e) = stage_exited(&mut procs, &m, total) {
                m.error = Some(e);
                break;
            }
            if m.commands != last.0 {
                last = (m.commands, Instant::now());
            } else if last.1.elapsed() > o.watchdog {
                m.error = Some(format!(
                    "frames stopped arriving: none completed for {:?} after {} of {total} frames",
                    o.watchdog, m.commands
                ));
                break;
            }
        }
    }
    // Idle: the loop has ended, every stage waits for input.
    if m.error.is_none() && m.done {
        let settle = Instant::now() + Duration::from_millis(100);
        while Instant::now() < settle {
            let _ = pump(&mut ports, &mut m, Duration::from_millis(20));
        }
        let idle_start = (cpu_now(&pids), Instant::now());
        let until = Instant::now() + o.idle;
        while Instant::now() < until {
            let _ = pump(&mut ports, &mut m, Duration::from_millis(50));
            if let Some(e) = stage_exited(&mut procs, &m, total) {
                m.error = Some(e);
                break;
            }
        }
        let idle_end = cpu_now(&pids);
        m.idle_s = idle_start.1.elapsed().as_secs_f64();
        for (s, _) in &pids {
            let get =
                |x: Option<&BTreeMap<StageId, u64>>| x.and_then(|x| x.get(s)).copied().unwrap_or(0);
            m.cpu.insert(
                *s,
                CpuSamples {
                    busy_start: get(cpu_start.as_ref()),
                    busy_end: get(Some(&cpu_end)),
                    idle_start: get(Some(&idle_start.0)),
                    idle_end: get(Some(&idle_end)),
                },
            );
        }
    }
    procs.stop_all(Duration::from_secs(3), || {
        let _ = pump(&mut ports, &mut m, Duration::from_millis(20));
    });
    let _ = pump(&mut ports, &mut m, Duration::ZERO);
    for said in observing.stop() {
        match said {
            Ok(figures) => m.observer_said.push(figures),
            // An observer that broke its contract fails the case: its cost is unknown.
            Err(e) => {
                m.error.get_or_insert(e);
                m.observer_said.push(String::new());
            }
        }
    }
    if m.error.is_none() && m.measured < o.frames {
        m.error = Some(format!(
            "the loop ended after {} of {} measured frames",
            m.measured, o.frames
        ));
    }
    m
}
