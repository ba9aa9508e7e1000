//! Per-stage CPU affinity and real-time priority (for the cell PC), and the PM QoS hold on
//! CPU idle states a latency measurement wants. Failing to get any of them is not fatal: the
//! stage runs on, and the caller logs the returned warning.

use crate::config::HostConfig;
use std::io::Write;
use std::path::Path;

/// The kernel's PM QoS interface for the CPUs' wake-up latency.
pub const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// While held, no CPU enters an idle state whose exit latency exceeds the value asked
/// (the PM QoS request `cyclictest` makes by default); dropping it releases the request.
#[derive(Debug)]
pub struct CpuLatencyHold {
    _file: std::fs::File,
    /// The latency held, microseconds.
    pub us: u32,
}

/// Asks the kernel to keep every CPU's wake-up latency at most `us` microseconds while the
/// returned hold lives (needs root). The error names the device.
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

/// Applies the host settings to the calling thread (and so to a single-threaded stage
/// process). Returns one warning per setting that could not be applied.
pub fn apply(stage: &str, host: &HostConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    if !host.cpus.is_empty() {
        let mut set = nix::sched::CpuSet::new();
        let mut ok = true;
        for &c in &host.cpus {
            if let Err(e) = set.set(c) {
                warnings.push(format!("{stage}: CPU {c} cannot be used for affinity: {e}"));
                ok = false;
            }
        }
        if ok && let Err(e) = nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set) {
            warnings.push(format!(
                "{stage}: not permitted to pin to CPUs {:?} ({e}); running unpinned",
                host.cpus
            ));
        }
    }
    if host.rt_priority > 0 {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
        };
        let result = ThreadPriorityValue::try_from(host.rt_priority)
            .map_err(|e| format!("{e:?}"))
            .and_then(|v| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(v),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|e| format!("{e:?}"))
            });
        if let Err(e) = result {
            warnings.push(format!(
                "{stage}: not permitted to use SCHED_FIFO priority {} ({e}); running at normal \
                 priority (grant CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf)",
                host.rt_priority
            ));
        }
    }
    warnings
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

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
    fn nothing_asked_nothing_warned_and_impossible_cpus_warn() {
        assert!(apply("t", &HostConfig::default()).is_empty());
        let w = apply(
            "t",
            &HostConfig {
                cpus: vec![1023],
                ..HostConfig::default()
            },
        );
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("t:"), "{w:?}");
    }
}
