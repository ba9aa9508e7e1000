//! Per-stage CPU affinity and real-time priority (for the cell PC). Failing to get either is
//! not fatal: the stage runs on, and the caller logs the returned warning.

use crate::config::HostConfig;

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
