//! The real-time settings of a run (`[rt]`, [`RtConfig`]): per-stage CPU sets, SCHED_FIFO
//! priorities along the loop, memory locked (`mlockall`), and the PM QoS hold on CPU idle
//! states while the run lasts. `aod run` (the supervisor), `aod stage` and `aod bench` share
//! this module.
//!
//! What a process may do is probed once ([`Probe::this_process`]); [`decide`] turns the
//! config and the probe into the settings in force ([`InForce`]) and one warning per setting
//! that falls back, naming the missing capability (`CAP_SYS_NICE`, `CAP_IPC_LOCK`, write
//! access to `/dev/cpu_dma_latency`). The decision is pure, so it is tested without root.
//! Falling back is never fatal: the stage runs on at normal priority, unpinned or unlocked.
//!
//! ```
//! use aod_pipeline::config::RtConfig;
//! use aod_pipeline::rt::{Probe, decide};
//! let rt = RtConfig { priority: 50, mlockall: true, ..RtConfig::default() };
//! let no_rt = Probe { sys_nice: false, rtprio_limit: 0, ..Probe::everything() };
//! let (in_force, warnings) = decide(&rt, &no_rt);
//! assert!(!in_force.sched_fifo && in_force.mlockall);
//! assert!(warnings[0].contains("CAP_SYS_NICE"));
//! ```

use crate::config::RtConfig;
use crate::msg::StageId;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// The kernel's PM QoS interface for the CPUs' wake-up latency.
pub const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// Capability bit numbers (linux/capability.h).
const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// While held, no CPU enters an idle state whose exit latency exceeds the value asked
/// (the PM QoS request `cyclictest` makes by default); dropping it releases the request.
#[derive(Debug)]
pub struct CpuLatencyHold {
    _file: std::fs::File,
    /// The latency held, microseconds.
    pub us: u32,
}

/// Asks the kernel to keep every CPU's wake-up latency at most `us` microseconds while the
/// returned hold lives (needs write access to the device). The error names the device.
pub fn hold_cpu_dma_latency(us: u32) -> Result<CpuLatencyHold, String> {
    hold_at(Path::new(CPU_DMA_LATENCY), us)
}

fn hold_at(path: &Path, us: u32) -> Result<CpuLatencyHold, String> {
    let value =
        i32::try_from(us).map_err(|_| format!("{}: {us} µs is too large", path.display()))?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| {
            format!(
                "{}: cannot open ({e}); idle states stay as they are",
                path.display()
            )
        })?;
    // The interface takes the value as a binary native-endian s32.
    file.write_all(&value.to_ne_bytes()).map_err(|e| {
        format!(
            "{}: cannot write ({e}); idle states stay as they are",
            path.display()
        )
    })?;
    Ok(CpuLatencyHold { _file: file, us })
}

/// What this process is permitted, as far as the real-time settings go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Probe {
    /// `CAP_SYS_NICE` is effective (SCHED_FIFO at any priority).
    pub sys_nice: bool,
    /// The highest SCHED_FIFO priority `RLIMIT_RTPRIO` grants without `CAP_SYS_NICE`.
    pub rtprio_limit: u64,
    /// `mlockall` is allowed: `CAP_IPC_LOCK`, or an unlimited `RLIMIT_MEMLOCK`.
    pub ipc_lock: bool,
    /// `/dev/cpu_dma_latency` can be opened for writing.
    pub dma_latency: bool,
    /// The CPUs this process may run on (its affinity mask); empty: unknown.
    pub cpus: Vec<usize>,
}

impl Probe {
    /// A process that may do everything, on any CPU (root, as far as these settings go).
    pub fn everything() -> Probe {
        Probe {
            sys_nice: true,
            rtprio_limit: 99,
            ipc_lock: true,
            dma_latency: true,
            cpus: Vec::new(),
        }
    }

    /// What this process may do: its effective capabilities (`/proc/self/status`), its
    /// resource limits, whether the PM QoS device opens for writing (opened and closed at
    /// once: a request only lasts while the file is open) and its affinity mask.
    pub fn this_process() -> Probe {
        let caps = std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("CapEff:"))
                    .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
            })
            .unwrap_or(0);
        let has = |bit: u32| caps & (1 << bit) != 0;
        use nix::sys::resource::{Resource, getrlimit};
        let rtprio = getrlimit(Resource::RLIMIT_RTPRIO).map_or(0, |(soft, _)| soft);
        let memlock_unlimited = getrlimit(Resource::RLIMIT_MEMLOCK)
            .is_ok_and(|(soft, _)| soft == nix::sys::resource::RLIM_INFINITY);
        let dma_latency = std::fs::OpenOptions::new()
            .write(true)
            .open(CPU_DMA_LATENCY)
            .is_ok();
        let cpus = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
            .map(|set| {
                (0..nix::sched::CpuSet::count())
                    .filter(|c| set.is_set(*c).unwrap_or(false))
                    .collect()
            })
            .unwrap_or_default();
        Probe {
            sys_nice: has(CAP_SYS_NICE),
            rtprio_limit: rtprio,
            ipc_lock: has(CAP_IPC_LOCK) || memlock_unlimited,
            dma_latency,
            cpus,
        }
    }
}

/// The real-time settings in force for a run (what `aod run`'s summary and `aod bench`'s
/// report say), after the fallbacks.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct InForce {
    /// SCHED_FIFO is used (the priorities below apply).
    pub sched_fifo: bool,
    /// SCHED_FIFO priority per stage (empty: the normal scheduler).
    pub priorities: BTreeMap<String, u8>,
    /// CPU set per pinned stage (a stage not listed runs unpinned).
    pub cpus: BTreeMap<String, Vec<usize>>,
    /// The CPU wake-up latency held while the run lasts, microseconds (`null`: none).
    pub cpu_dma_latency_us: Option<u32>,
    /// Every stage process's memory is locked.
    pub mlockall: bool,
    /// One line per setting asked for that fell back, naming what was missing.
    pub fallbacks: Vec<String>,
}

impl InForce {
    /// One line: which settings were in force.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.sched_fifo {
            let lo = self.priorities.values().min().copied().unwrap_or(0);
            let hi = self.priorities.values().max().copied().unwrap_or(0);
            parts.push(format!("SCHED_FIFO {lo}..{hi}"));
        } else {
            parts.push("normal scheduler".into());
        }
        let first = self.cpus.values().next();
        if self.cpus.is_empty() {
            parts.push("unpinned".into());
        } else if self.cpus.len() == StageId::ALL.len()
            && self.cpus.values().all(|c| Some(c) == first)
        {
            parts.push(format!(
                "every stage on CPUs {:?}",
                first.cloned().unwrap_or_default()
            ));
        } else {
            let sets: Vec<String> = self
                .cpus
                .iter()
                .map(|(s, c)| format!("{s} {c:?}"))
                .collect();
            parts.push(format!("pinned ({})", sets.join(", ")));
        }
        parts.push(match self.cpu_dma_latency_us {
            Some(us) => format!("PM QoS ≤ {us} µs"),
            None => "no PM QoS hold".into(),
        });
        parts.push(if self.mlockall {
            "memory locked".into()
        } else {
            "memory not locked".into()
        });
        let mut s = parts.join(", ");
        if !self.fallbacks.is_empty() {
            s.push_str(&format!(" ({} fell back)", self.fallbacks.len()));
        }
        s
    }
}

/// The settings in force for `rt` given what the process may do, and one warning per
/// setting asked for that falls back, naming the missing capability.
pub fn decide(rt: &RtConfig, probe: &Probe) -> (InForce, Vec<String>) {
    let mut warnings = Vec::new();
    let mut f = InForce::default();
    if rt.priority > 0 {
        let top = u64::from(rt.priority_of(StageId::Plan));
        if probe.sys_nice || probe.rtprio_limit >= top {
            f.sched_fifo = true;
            for s in StageId::ALL {
                f.priorities.insert(s.name().into(), rt.priority_of(s));
            }
        } else {
            warnings.push(format!(
                "rt.priority: SCHED_FIFO {}..{top} not permitted: the process lacks \
                 CAP_SYS_NICE (and RLIMIT_RTPRIO is {}); the stages run at normal priority \
                 (grant CAP_SYS_NICE, or an rtprio limit of {top} in \
                 /etc/security/limits.conf)",
                rt.priority, probe.rtprio_limit
            ));
        }
    }
    let mut unavailable = Vec::new();
    for s in StageId::ALL {
        let want = rt.cpus.of(s);
        if want.is_empty() {
            continue;
        }
        let missing: Vec<usize> = want
            .iter()
            .copied()
            .filter(|c| !probe.cpus.is_empty() && !probe.cpus.contains(c))
            .collect();
        if missing.is_empty() {
            f.cpus.insert(s.name().into(), want.to_vec());
        } else {
            unavailable.push(format!("{} {missing:?}", s.name()));
        }
    }
    if !unavailable.is_empty() {
        warnings.push(format!(
            "rt.cpus: CPUs not available to this process ({}; it may use {:?}); those stages \
             run unpinned",
            unavailable.join(", "),
            probe.cpus
        ));
    }
    if let Some(us) = rt.cpu_dma_latency_us {
        if probe.dma_latency {
            f.cpu_dma_latency_us = Some(us);
        } else {
            warnings.push(format!(
                "rt.cpu_dma_latency_us: no write access to {CPU_DMA_LATENCY}; idle states stay \
                 as they are (run as root, or give the user write access to the device)"
            ));
        }
    }
    if rt.mlockall {
        if probe.ipc_lock {
            f.mlockall = true;
        } else {
            warnings.push(
                "rt.mlockall: the process lacks CAP_IPC_LOCK (and RLIMIT_MEMLOCK is limited); \
                 memory is not locked (grant CAP_IPC_LOCK, or memlock unlimited in \
                 /etc/security/limits.conf)"
                    .into(),
            );
        }
    }
    f.fallbacks = warnings.clone();
    (f, warnings)
}

/// The CPUs left to the processes beside the stages (a recorder, a bridge): those of
/// `online` that no pinned stage uses. Empty (run anywhere) when no stage is pinned or the
/// stages use every CPU. An observer on the stages' CPUs at normal priority is preempted by
/// them, but still shares their caches and wakes them from their idle; on the others it
/// costs them nothing.
pub fn housekeeping_cpus(f: &InForce, online: &[usize]) -> Vec<usize> {
    let used: std::collections::BTreeSet<usize> = f.cpus.values().flatten().copied().collect();
    if used.is_empty() {
        return Vec::new();
    }
    online
        .iter()
        .copied()
        .filter(|c| !used.contains(c))
        .collect()
}

/// A CPU list as the command line gives it (`0,2,3`; empty: none).
pub fn parse_cpus(text: &str) -> Result<Vec<usize>, String> {
    text.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<usize>()
                .map_err(|_| format!("CPU list {text:?}: {t:?} is not a CPU number"))
        })
        .collect()
}

/// `cpus` as the command line takes it (`0,2,3`; empty: none).
pub fn cpu_list(cpus: &[usize]) -> String {
    cpus.iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

/// Pins the calling thread to `cpus` (empty: nothing to do).
pub fn pin(cpus: &[usize]) -> Result<(), String> {
    if cpus.is_empty() {
        return Ok(());
    }
    let mut set = nix::sched::CpuSet::new();
    for &c in cpus {
        set.set(c)
            .map_err(|e| format!("CPU {c} cannot be used for affinity: {e}"))?;
    }
    nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set)
        .map_err(|e| format!("pinning to CPUs {cpus:?}: {e}"))
}

/// Puts the calling thread under SCHED_FIFO at `priority`, or back under the normal
/// scheduler when `priority` is 0 (threads inherit their creator's policy: a load generator
/// started by a real-time thread must leave it).
pub fn set_priority(priority: u8) -> Result<(), String> {
    use thread_priority::{
        NormalThreadSchedulePolicy, RealtimeThreadSchedulePolicy, ThreadPriority,
        ThreadPriorityOsValue, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let (prio, policy) = if priority == 0 {
        (
            // Nice 0: the OS value, not the cross-platform scale (which maps 0 to nice 19).
            ThreadPriority::Os(ThreadPriorityOsValue::default()),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
        )
    } else {
        (
            ThreadPriority::Crossplatform(
                ThreadPriorityValue::try_from(priority).map_err(|e| format!("{e:?}"))?,
            ),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        )
    };
    set_thread_priority_and_policy(thread_native_id(), prio, policy).map_err(|e| match priority {
        0 => format!("the normal scheduler: {e:?}"),
        p => format!("SCHED_FIFO priority {p}: {e:?}"),
    })
}

/// Moves the calling thread from a real-time policy to the normal scheduler; a thread
/// already under a normal policy keeps its policy and nice value.
pub fn leave_realtime() -> Result<(), String> {
    use thread_priority::ThreadSchedulePolicy;
    match thread_priority::unix::thread_schedule_policy() {
        Ok(ThreadSchedulePolicy::Realtime(_)) => set_priority(0),
        Ok(ThreadSchedulePolicy::Normal(_)) => Ok(()),
        Err(e) => Err(format!("reading the scheduling policy: {e:?}")),
    }
}

/// Locks the process's memory, present and future (`mlockall`).
pub fn lock_memory() -> Result<(), String> {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(|e| format!("mlockall: {e}"))
}

/// Applies what is in force for `stage` to the calling thread (and so to a stage process's
/// threads started later) and its process. Returns one warning per setting that failed
/// although the probe allowed it.
pub fn apply(stage: StageId, f: &InForce) -> Vec<String> {
    let mut warnings = Vec::new();
    let name = stage.name();
    if let Some(cpus) = f.cpus.get(name)
        && let Err(e) = pin(cpus)
    {
        warnings.push(format!("{name}: {e}; running unpinned"));
    }
    if let Some(&p) = f.priorities.get(name)
        && let Err(e) = set_priority(p)
    {
        warnings.push(format!("{name}: {e}; running at normal priority"));
    }
    if f.mlockall
        && let Err(e) = lock_memory()
    {
        warnings.push(format!("{name}: {e}; memory not locked"));
    }
    warnings
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::config::StageCpus;

    fn all_of_it() -> RtConfig {
        RtConfig {
            priority: 50,
            cpus: StageCpus::all(vec![1]),
            cpu_dma_latency_us: Some(0),
            mlockall: true,
        }
    }

    fn nothing_permitted() -> Probe {
        Probe {
            sys_nice: false,
            rtprio_limit: 0,
            ipc_lock: false,
            dma_latency: false,
            cpus: vec![0, 1],
        }
    }

    #[test]
    fn the_latency_hold_writes_a_binary_s32_and_names_the_device_on_failure() {
        let dir = tempfile::tempdir().unwrap();
        let dev = dir.path().join("cpu_dma_latency");
        std::fs::write(&dev, b"").unwrap();
        let hold = hold_at(&dev, 7).unwrap();
        assert_eq!(hold.us, 7);
        assert_eq!(std::fs::read(&dev).unwrap(), 7i32.to_ne_bytes());
        let missing = dir.path().join("no/such/device");
        let e = hold_at(&missing, 0).unwrap_err();
        assert!(
            e.contains("no/such/device") && e.contains("cannot open"),
            "{e}"
        );
        let e = hold_at(&dev, u32::MAX).unwrap_err();
        assert!(e.contains("too large"), "{e}");
    }

    #[test]
    fn nothing_asked_nothing_in_force_and_nothing_warned() {
        let (f, w) = decide(&RtConfig::default(), &nothing_permitted());
        assert_eq!((f, w), (InForce::default(), Vec::<String>::new()));
    }

    #[test]
    fn everything_permitted_everything_in_force() {
        let (f, w) = decide(&all_of_it(), &Probe::everything());
        assert!(w.is_empty(), "{w:?}");
        assert!(f.sched_fifo && f.mlockall);
        assert_eq!(f.cpu_dma_latency_us, Some(0));
        assert_eq!(f.priorities["arm"], 50);
        assert_eq!(f.priorities["plan"], 54);
        assert_eq!(f.cpus["detect"], vec![1]);
    }

    #[test]
    fn without_cap_sys_nice_sched_fifo_falls_back_with_one_warning_naming_it() {
        let probe = Probe {
            sys_nice: false,
            ..Probe::everything()
        };
        let probe = Probe {
            rtprio_limit: 0,
            ..probe
        };
        let (f, w) = decide(&all_of_it(), &probe);
        assert!(!f.sched_fifo && f.priorities.is_empty());
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("CAP_SYS_NICE"), "{w:?}");
    }

    #[test]
    fn an_rtprio_limit_high_enough_for_the_plan_stage_permits_sched_fifo() {
        let probe = Probe {
            sys_nice: false,
            rtprio_limit: 54,
            ..nothing_permitted()
        };
        let rt = RtConfig {
            priority: 50,
            ..RtConfig::default()
        };
        assert!(decide(&rt, &probe).0.sched_fifo);
    }

    #[test]
    fn without_cap_ipc_lock_memory_stays_unlocked_with_one_warning_naming_it() {
        let probe = Probe {
            ipc_lock: false,
            ..Probe::everything()
        };
        let (f, w) = decide(&all_of_it(), &probe);
        assert!(!f.mlockall);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("CAP_IPC_LOCK"), "{w:?}");
    }

    #[test]
    fn without_write_access_to_the_pm_qos_device_no_hold_with_one_warning_naming_it() {
        let probe = Probe {
            dma_latency: false,
            ..Probe::everything()
        };
        let (f, w) = decide(&all_of_it(), &probe);
        assert_eq!(f.cpu_dma_latency_us, None);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("/dev/cpu_dma_latency"), "{w:?}");
    }

    #[test]
    fn nothing_permitted_gives_one_warning_per_setting_and_the_pinning_stays() {
        let (f, w) = decide(&all_of_it(), &nothing_permitted());
        assert_eq!(w.len(), 3, "{w:?}");
        assert_eq!(f.cpus.len(), 5, "pinning needs no privilege: {f:?}");
        assert_eq!(f.fallbacks, w);
    }

    #[test]
    fn a_cpu_outside_the_affinity_mask_leaves_its_stages_unpinned_with_one_warning() {
        let rt = RtConfig {
            cpus: StageCpus::all(vec![7]),
            ..RtConfig::default()
        };
        let (f, w) = decide(&rt, &nothing_permitted());
        assert!(f.cpus.is_empty());
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("[7]"), "{w:?}");
    }

    #[test]
    fn the_description_says_which_settings_were_in_force() {
        let (f, _) = decide(&all_of_it(), &Probe::everything());
        let d = f.describe();
        assert!(
            d.contains("SCHED_FIFO 50..54") && d.contains("PM QoS ≤ 0 µs"),
            "{d}"
        );
        let (f, _) = decide(&all_of_it(), &nothing_permitted());
        assert!(
            f.describe().contains("normal scheduler"),
            "{}",
            f.describe()
        );
        assert!(f.describe().contains("3 fell back"), "{}", f.describe());
    }

    #[test]
    fn this_process_can_be_probed() {
        // Whatever it finds: the probe itself never fails.
        let p = Probe::this_process();
        assert!(p.cpus.len() <= nix::sched::CpuSet::count());
    }

    #[test]
    fn a_normal_thread_stays_as_it_is_when_leaving_realtime() {
        use thread_priority::ThreadSchedulePolicy;
        let before = thread_priority::unix::thread_schedule_policy().unwrap();
        leave_realtime().unwrap();
        let after = thread_priority::unix::thread_schedule_policy().unwrap();
        assert!(
            matches!(before, ThreadSchedulePolicy::Normal(_)),
            "{before:?}"
        );
        assert_eq!(before, after);
    }

    #[test]
    fn an_impossible_cpu_is_refused_by_pin() {
        assert!(pin(&[100_000]).unwrap_err().contains("100000"));
    }

    #[test]
    fn housekeeping_is_what_the_pinned_stages_leave() {
        let mut f = InForce::default();
        f.cpus.insert("detect".into(), vec![1]);
        f.cpus.insert("plan".into(), vec![1, 2]);
        assert_eq!(housekeeping_cpus(&f, &[0, 1, 2, 3]), [0, 3]);
    }

    #[test]
    fn with_no_stage_pinned_an_observer_runs_anywhere() {
        assert!(housekeeping_cpus(&InForce::default(), &[0, 1]).is_empty());
    }

    #[test]
    fn a_cpu_list_prints_as_it_parses() {
        let cpus = parse_cpus("0, 2,3").unwrap();
        assert_eq!(
            (cpus.as_slice(), cpu_list(&cpus).as_str()),
            (&[0, 2, 3][..], "0,2,3")
        );
    }

    #[test]
    fn an_empty_cpu_list_is_no_cpu() {
        assert!(parse_cpus("").unwrap().is_empty());
    }

    #[test]
    fn a_cpu_list_with_a_word_names_it() {
        assert!(parse_cpus("0,x").unwrap_err().contains("\"x\""));
    }
}
