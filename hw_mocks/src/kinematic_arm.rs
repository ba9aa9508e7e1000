//! A kinematic stand-in for a robot arm: it reaches each target in a fixed move time along a
//! straight line, never faults, and reports through the same [`ArmDriver`] interface as the
//! UR client. Time comes from a [`Clock`], so tests drive it with a [`ManualClock`].

use aod_stages::pose::TcpPose;
use aod_stages::robot::{ArmDriver, ArmError, ArmStatus, SafetyStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A source of monotonic time.
pub trait Clock: Send {
    /// Time since the clock's epoch.
    fn now(&self) -> Duration;
}

/// The process's monotonic clock.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch: Instant,
}

impl MonotonicClock {
    /// A clock whose epoch is now.
    pub fn new() -> Self {
        MonotonicClock {
            epoch: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }
}

/// A clock that only moves when told; clones share the time.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    nanos: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock at zero.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the clock on.
    pub fn advance(&self, by: Duration) {
        let ns = u64::try_from(by.as_nanos()).unwrap_or(u64::MAX);
        self.nanos.fetch_add(ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    from: TcpPose,
    to: TcpPose,
    start: Duration,
}

/// The kinematic arm.
pub struct KinematicArm<C: Clock> {
    clock: C,
    move_time: Duration,
    pose: TcpPose,
    motion: Option<Motion>,
    last_seq: u64,
}

impl<C: Clock> KinematicArm<C> {
    /// An arm standing at `initial`, taking `move_time` for every move.
    pub fn new(initial: TcpPose, move_time: Duration, clock: C) -> Self {
        KinematicArm {
            clock,
            move_time,
            pose: initial,
            motion: None,
            last_seq: 0,
        }
    }

    fn advance(&mut self) {
        let Some(m) = self.motion else { return };
        let elapsed = self.clock.now().saturating_sub(m.start);
        if elapsed >= self.move_time {
            self.pose = m.to;
            self.motion = None;
            return;
        }
        let t = elapsed.as_secs_f64() / self.move_time.as_secs_f64();
        let mut p = m.from.0;
        for (v, to) in p.iter_mut().take(3).zip(m.to.0) {
            *v += (to - *v) * t;
        }
        self.pose = TcpPose(p);
    }
}

impl<C: Clock> ArmDriver for KinematicArm<C> {
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError> {
        if seq <= self.last_seq {
            return Err(ArmError::Refused(format!(
                "command {seq} already executed (last {})",
                self.last_seq
            )));
        }
        if !target.0.iter().all(|v| v.is_finite()) {
            return Err(ArmError::Refused(format!(
                "non-finite target {:?}",
                target.0
            )));
        }
        self.advance();
        if self.motion.is_some() {
            return Err(ArmError::Refused("a move is in progress".into()));
        }
        self.last_seq = seq;
        self.motion = Some(Motion {
            from: self.pose,
            to: *target,
            start: self.clock.now(),
        });
        self.advance();
        Ok(())
    }

    fn poll(&mut self) -> Result<ArmStatus, ArmError> {
        self.advance();
        Ok(ArmStatus {
            timestamp: self.clock.now().as_secs_f64(),
            pose: self.pose,
            settled: self.motion.is_none(),
            safety: SafetyStatus::Normal,
            last_command_seq: self.last_seq,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn reaches_the_target_after_the_move_time() {
        let clock = ManualClock::new();
        let start = TcpPose([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        let target = TcpPose([1.0, 0.0, 1.0, 0.1, 0.0, 0.0]);
        let mut arm = KinematicArm::new(start, Duration::from_millis(100), clock.clone());
        let s = arm.poll().unwrap();
        assert!(s.settled && s.pose == start && s.last_command_seq == 0);
        arm.move_to(&target, 1).unwrap();
        assert!(!arm.poll().unwrap().settled);
        clock.advance(Duration::from_millis(50));
        let s = arm.poll().unwrap();
        assert!(!s.settled);
        assert!((s.pose.0[0] - 0.5).abs() < 1e-9, "{:?}", s.pose);
        assert!(arm.move_to(&start, 2).is_err(), "busy");
        clock.advance(Duration::from_millis(50));
        let s = arm.poll().unwrap();
        assert!(s.settled && s.pose == target && s.last_command_seq == 1);
        assert!(arm.move_to(&start, 1).is_err(), "replayed sequence number");
        assert!(arm.move_to(&TcpPose([f64::NAN; 6]), 3).is_err());
        arm.move_to(&start, 4).unwrap();
        clock.advance(Duration::from_secs(1));
        assert_eq!(arm.poll().unwrap().pose, start);
    }

    #[test]
    fn zero_move_time_settles_at_once() {
        let mut arm = KinematicArm::new(TcpPose::default(), Duration::ZERO, ManualClock::new());
        let t = TcpPose([1.0; 6]);
        arm.move_to(&t, 1).unwrap();
        let s = arm.poll().unwrap();
        assert!(s.settled && s.pose == t);
    }
}
