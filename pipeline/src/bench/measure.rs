//! What one case measured, from the stamps of the messages the bench's listener received:
//! the hop latencies (recorded by the monitor's [`Histograms`], the same as `aod run`'s),
//! each stage's processing time, the pipeline overhead, the frame counts; and the CPU time of
//! the stage processes.

use crate::listen::Handler;
use crate::monitor::{Histograms, Hop, end_to_end_ns};
use crate::msg::{ArmStateMsg, CommandMsg, Header, HeartbeatMsg, StageId};
use std::collections::BTreeMap;

/// The stages whose receive → send time a command's header carries (the arm's is in the
/// next arm state, which carries no processing of interest: the move).
pub(super) const PROCESSING: [StageId; 4] = [
    StageId::Capture,
    StageId::Detect,
    StageId::Estimate,
    StageId::Plan,
];

/// CPU time samples of one stage process, nanoseconds: at the first measured frame, at the
/// loop's end, at the start and at the end of the idle interval.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct CpuSamples {
    pub busy_start: u64,
    pub busy_end: u64,
    pub idle_start: u64,
    pub idle_end: u64,
}

/// What one case measured.
pub(super) struct Measured {
    /// Per hop, after the warm-up.
    pub hops: Histograms<Hop>,
    /// Per stage, receive → send, after the warm-up.
    pub processing: Histograms<StageId>,
    /// Commands received (distinct sequence numbers), warm-up included.
    pub commands: u64,
    /// Commands measured (after the warm-up).
    pub measured: u64,
    /// Capture time of the last measured frame, nanoseconds.
    last_capture_ns: u64,
    /// Capture-to-capture intervals between measured frames, and their sum (ns): the
    /// achieved rate, over every run of the case.
    intervals: u64,
    span_ns: u64,
    /// Frames the capture stage sent in the earlier runs of the case (pooled).
    captured_earlier: u64,
    /// Each stage's last heartbeat, by stage index (of the last run).
    pub beats: BTreeMap<usize, HeartbeatMsg>,
    /// CPU samples per stage (of the last run).
    pub cpu: BTreeMap<StageId, CpuSamples>,
    /// Length of the idle interval, seconds (of the last run).
    pub idle_s: f64,
    /// Why the case did not run as asked.
    pub error: Option<String>,
    /// What each observer process printed after its ready line (its figures).
    pub observer_said: Vec<String>,
    /// The loop's last command (a stop) was received.
    pub done: bool,
    /// Steps before the measured ones (counted, not measured).
    warmup: u64,
    last_command: u64,
    last_arm: u64,
}

impl Measured {
    /// Nothing measured yet, every step measured.
    pub fn new() -> Self {
        Self::with_warmup(0)
    }

    /// Nothing measured yet; the first `warmup` steps are counted, not measured.
    pub fn with_warmup(warmup: u64) -> Self {
        Measured {
            hops: Histograms::new(),
            processing: Histograms::new(),
            commands: 0,
            measured: 0,
            last_capture_ns: 0,
            intervals: 0,
            span_ns: 0,
            captured_earlier: 0,
            beats: BTreeMap::new(),
            cpu: BTreeMap::new(),
            idle_s: 0.0,
            error: None,
            observer_said: Vec::new(),
            done: false,
            warmup,
            last_command: 0,
            last_arm: 0,
        }
    }

    /// Nothing measured, for this reason.
    pub fn failed(error: String) -> Self {
        Measured {
            error: Some(error),
            ..Measured::new()
        }
    }

    /// Frames the capture stage sent, over every run of the case.
    pub fn captured(&self) -> u64 {
        self.captured_earlier
            + self
                .beats
                .get(&StageId::Capture.index())
                .map_or(0, |b| b.sent)
    }

    /// Frames captured that never came back as a command.
    pub fn dropped(&self) -> u64 {
        self.captured().saturating_sub(self.commands)
    }

    /// Frames a second achieved between measured frames (0 with fewer than two).
    pub fn fps(&self) -> f64 {
        if self.span_ns == 0 {
            0.0
        } else {
            self.intervals as f64 * 1e9 / self.span_ns as f64
        }
    }

    /// Pools `later`, the same case run again, into this: latencies and counts add up;
    /// heartbeats, CPU samples and the idle interval are the later run's; the first error
    /// stays.
    pub fn absorb(&mut self, later: Measured) {
        self.hops.absorb(&later.hops);
        self.processing.absorb(&later.processing);
        self.captured_earlier = self.captured() + later.captured_earlier;
        self.beats = later.beats;
        self.cpu = later.cpu;
        self.idle_s = later.idle_s;
        self.commands += later.commands;
        self.measured += later.measured;
        self.intervals += later.intervals;
        self.span_ns += later.span_ns;
        self.error = self.error.take().or(later.error);
        self.observer_said.extend(later.observer_said);
        self.done &= later.done;
    }
}

/// The bench's listener hands it the commands, arm states and heartbeats of the loop.
impl Handler for Measured {
    /// A command: the four hops it carries, end to end, overhead and the stages' processing,
    /// once per sequence number and only after the warm-up.
    fn on_command(&mut self, c: &CommandMsg) {
        if c.header.check().is_err() || c.header.seq <= self.last_command {
            return;
        }
        self.last_command = c.header.seq;
        self.commands += 1;
        if c.stop != 0 {
            self.done = true;
        }
        let h = &c.header;
        if h.step < self.warmup {
            return;
        }
        self.measured += 1;
        if self.last_capture_ns > 0 && h.capture_ns > self.last_capture_ns {
            self.intervals += 1;
            self.span_ns += h.capture_ns - self.last_capture_ns;
        }
        self.last_capture_ns = h.capture_ns;
        self.hops.record_command(h);
        for s in PROCESSING {
            let st = h.stamp(s);
            if st.recv_ns > 0 && st.sent_ns >= st.recv_ns {
                self.processing.record(s, st.sent_ns - st.recv_ns);
            }
        }
        if let Some(ns) = overhead_ns(h) {
            self.hops.record(Hop::Overhead, ns);
        }
    }

    /// An arm state: the plan → arm hop, once per sequence number and only for the commands
    /// after the warm-up.
    fn on_arm_state(&mut self, a: &ArmStateMsg) {
        if a.header.check().is_err() || a.header.seq <= self.last_arm {
            return;
        }
        self.last_arm = a.header.seq;
        // The arm state of step k answers the command of step k - 1.
        if a.header.step > self.warmup {
            self.hops.record_arm_state(&a.header);
        }
    }

    /// A heartbeat: the stage's counters (the capture stage's frames sent).
    fn on_heartbeat(&mut self, h: &HeartbeatMsg) {
        if h.header.check().is_ok() {
            self.beats.insert(h.header.stage as usize, *h);
        }
    }
}

/// End to end less the two pieces of hardware time in it: the camera's readout (frame
/// started → capture's send) and the detector's processing.
pub(super) fn overhead_ns(h: &Header) -> Option<u64> {
    let e2e = end_to_end_ns(h)?;
    let d = h.stamp(StageId::Detect);
    let detect = d.sent_ns.saturating_sub(d.recv_ns);
    // The frame source's fill is the camera's readout (the mock writes in place, as a
    // camera's DMA would): hardware time, like the detector's inference.
    let readout = h
        .stamp(StageId::Capture)
        .sent_ns
        .saturating_sub(h.capture_ns);
    Some(e2e.saturating_sub(detect).saturating_sub(readout))
}

/// CPU time of a process, all its threads, nanoseconds: `/proc/<pid>/task/*/schedstat`,
/// else `/proc/<pid>/stat` (clock ticks). `None` when the process is gone.
pub fn cpu_time_ns(pid: u32) -> Option<u64> {
    let mut total = 0u64;
    let mut any = false;
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) else {
                continue;
            };
            if let Some(ns) = s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
            {
                total += ns;
                any = true;
            }
        }
    }
    if any {
        return Some(total);
    }
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the command: state(0) ppid(1) ... utime(11) stime(12), in ticks.
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks * 10_000_000)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::monitor::tests::{stamped_arm_state, stamped_command as command};

    fn max<K: Ord + Copy>(h: &Histograms<K>, key: K) -> Option<u64> {
        h.get(key).map(|h| h.max())
    }

    #[test]
    fn a_measured_command_fills_every_hop_it_carries_and_end_to_end() {
        let mut m = Measured::with_warmup(2);
        m.on_command(&command(2));
        assert_eq!(max(&m.hops, Hop::ArmToCapture), Some(50));
        assert_eq!(max(&m.hops, Hop::CaptureToDetect), Some(100));
        assert_eq!(max(&m.hops, Hop::DetectToEstimate), Some(50));
        assert_eq!(max(&m.hops, Hop::EstimateToPlan), Some(50));
        assert_eq!(max(&m.hops, Hop::EndToEnd), Some(1_400));
    }

    #[test]
    fn overhead_is_end_to_end_less_the_readout_and_the_detector() {
        let mut m = Measured::with_warmup(2);
        m.on_command(&command(2));
        // 1 400 − readout (capture sent 1 100 − frame started 1 000) − detector 100.
        assert_eq!(max(&m.hops, Hop::Overhead), Some(1_200));
    }

    #[test]
    fn processing_is_each_stages_receive_to_send() {
        let mut m = Measured::with_warmup(2);
        m.on_command(&command(2));
        assert_eq!(max(&m.processing, StageId::Capture), Some(150));
        assert_eq!(max(&m.processing, StageId::Detect), Some(100));
        assert_eq!(max(&m.processing, StageId::Estimate), Some(650));
        assert_eq!(max(&m.processing, StageId::Plan), Some(350));
        assert_eq!(max(&m.processing, StageId::Arm), None);
    }

    #[test]
    fn a_command_received_twice_counts_once() {
        let mut m = Measured::with_warmup(2);
        m.on_command(&command(2));
        m.on_command(&command(2));
        assert_eq!((m.commands, m.measured), (1, 1));
        assert_eq!(m.hops.get(Hop::EndToEnd).map(|h| h.len()), Some(1));
    }

    #[test]
    fn a_case_run_again_pools_its_latencies_and_counts() {
        let mut m = Measured::with_warmup(2);
        m.on_command(&command(2));
        let mut again = Measured::with_warmup(2);
        again.on_command(&command(2));
        m.absorb(again);
        assert_eq!((m.commands, m.measured), (2, 2));
        assert_eq!(m.hops.get(Hop::EndToEnd).map(|h| h.len()), Some(2));
    }

    #[test]
    fn a_warm_up_command_counts_but_is_not_measured() {
        let mut m = Measured::with_warmup(2);
        m.on_command(&command(1));
        assert_eq!((m.commands, m.measured), (1, 0));
        assert!(m.hops.get(Hop::EndToEnd).is_none());
    }

    #[test]
    fn a_stop_command_ends_the_case() {
        let mut m = Measured::with_warmup(2);
        let mut c = command(2);
        c.stop = 2;
        m.on_command(&c);
        assert!(m.done);
    }

    #[test]
    fn the_arm_state_answering_a_measured_command_records_plan_to_arm() {
        let mut m = Measured::with_warmup(2);
        m.on_arm_state(&stamped_arm_state(3));
        assert_eq!(max(&m.hops, Hop::PlanToArm), Some(30));
    }

    #[test]
    fn the_arm_state_answering_a_warm_up_command_is_not_measured() {
        let mut m = Measured::with_warmup(2);
        m.on_arm_state(&stamped_arm_state(2));
        assert!(m.hops.get(Hop::PlanToArm).is_none());
    }

    #[test]
    fn this_process_has_used_cpu_time() {
        assert!(cpu_time_ns(std::process::id()).unwrap() > 0);
    }

    #[test]
    fn a_process_that_does_not_exist_has_no_cpu_time() {
        assert!(cpu_time_ns(u32::MAX).is_none());
    }
}
