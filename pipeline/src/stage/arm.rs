//! The arm stage on the loop: a command in, the arm's state out once it has settled.
//!
//! A command accepted for motion is checkpointed (the host stores [`ArmRecord`]) before the
//! next [`Stage::tick`] sends it to the robot, so a restarted arm stage never executes it
//! again; the tick then polls the driver until the arm settles (every `poll` while moving).

use super::{Cx, Emit, Stage};
use crate::msg::{ArmStateMsg, CommandMsg, Header, StageId};
use crate::port::PortError;
use aod_stages::robot::ArmError;
use aod_stages::stage::arm::{ArmStage, CommandOutcome};
use serde::{Deserialize, Serialize};
use std::convert::Infallible;
use std::time::Duration;
use tracing::{info, trace};

/// The arm stage's checkpoint: the last command it accepted for motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmRecord {
    /// The command's sequence number.
    pub seq: u64,
    /// Its TCP target `[x, y, z, rx, ry, rz]`: where a restarted mock robot stands.
    pub target: [f64; 6],
}

/// The arm stage (see the module docs).
pub struct Arm {
    logic: ArmStage,
    /// The step the arm stands at (its next state's step).
    step: u64,
    /// The command being executed, stamped when it was received.
    upstream: Option<Header>,
    stop_reported: bool,
    /// Protective stops being cleared that were reported on the wire.
    clearings_reported: u64,
    poll: Duration,
    /// The last command checkpointed.
    kept: Option<u64>,
}

impl Arm {
    /// The stage over `logic`, polling the driver every `poll` while the arm moves.
    pub fn new(logic: ArmStage, poll: Duration) -> Self {
        Arm {
            step: logic.last_seq(),
            logic,
            upstream: None,
            stop_reported: false,
            clearings_reported: 0,
            poll,
            kept: None,
        }
    }

    /// The logic.
    pub fn logic(&self) -> &ArmStage {
        &self.logic
    }
}

impl Stage for Arm {
    const ID: StageId = StageId::Arm;
    type In = CommandMsg;
    type Out = ArmStateMsg;
    type State = ArmRecord;

    fn step(
        &mut self,
        cmd: &CommandMsg,
        _: &[u8],
        _out: &mut impl Emit<ArmStateMsg>,
        cx: &mut Cx<'_>,
    ) -> Result<(), PortError> {
        let me = Self::ID;
        let (seq, step) = (cmd.header.seq, cmd.header.step);
        let stop = match cmd.stop_reason() {
            Ok(s) => s,
            Err(e) => {
                cx.refuse(me, "command", e);
                return Ok(());
            }
        };
        if !self.logic.is_new(seq) {
            // A replay from the history after a restart: handled already.
            trace!(seq, "old command ignored");
            return Ok(());
        }
        cx.handled(step);
        // Robot faults go to the driver through the injector's `RobotFaults`.
        cx.faults.actions(step);
        match self.logic.command(seq, &cmd.tcp(), stop) {
            Ok(CommandOutcome::Moving) => {
                let mut h = cmd.header;
                h.stamp_mut(me).recv_ns = cx.recv_ns;
                self.upstream = Some(h);
                self.step = step + 1;
            }
            Ok(CommandOutcome::Held) => {
                info!(stage = me.name(), step, "run ended ({stop:?}); holding");
            }
            Err(e) => cx.error(me, format!("command {seq}: {e}; holding")),
        }
        Ok(())
    }

    fn tick(
        &mut self,
        out: &mut impl Emit<ArmStateMsg>,
        cx: &mut Cx<'_>,
    ) -> Result<Option<Duration>, PortError> {
        let me = Self::ID;
        let step = self.step;
        match self.logic.poll() {
            Ok(Some(status)) => {
                out.emit(self.upstream.as_ref(), step, 0, |m, _| {
                    // A new step begins: none of the last step's capture-to-plan timing.
                    let h = &mut m.header;
                    h.capture_ns = 0;
                    for s in [StageId::Capture, StageId::Detect, StageId::Estimate] {
                        *h.stamp_mut(s) = Default::default();
                    }
                    m.set_status(&status);
                    Ok::<(), Infallible>(())
                })?
                .ok();
                cx.sent();
                trace!(step, "arm settled");
            }
            Ok(None) => {
                // The driver began to clear a protective stop: said once, on the wire too
                // (safety code 100: not a halt), so the supervisor counts it.
                let started = self.logic.clearings_started();
                if started > self.clearings_reported {
                    self.clearings_reported = started;
                    info!(
                        stage = me.name(),
                        step, "protective stop: the driver clears it and resends the move"
                    );
                    let last = self.logic.last_seq();
                    out.emit(self.upstream.as_ref(), step, 0, |m, _| {
                        m.set_safety_stop(aod_stages::robot::SafetyStatus::Clearing, last);
                        Ok::<(), Infallible>(())
                    })?
                    .ok();
                }
            }
            Err(ArmError::SafetyStop(s)) => {
                // Reported once, then held: the arm never moves again by itself; an operator
                // clears the stop (and the run is started again).
                if !self.stop_reported {
                    self.stop_reported = true;
                    cx.error(
                        me,
                        format!(
                            "step {step}: the robot is in a safety stop ({s:?}): holding until an operator clears it"
                        ),
                    );
                    let last = self.logic.last_seq();
                    out.emit(self.upstream.as_ref(), step, 0, |m, _| {
                        m.set_safety_stop(s, last);
                        Ok::<(), Infallible>(())
                    })?
                    .ok();
                }
            }
            Err(e) => cx.error(me, format!("driver: {e}; holding")),
        }
        // A command may have started a move: poll the driver until it settles.
        Ok(self.logic.is_moving().then_some(self.poll))
    }

    fn checkpoint(&mut self) -> Option<ArmRecord> {
        let (seq, target) = self.logic.accepted()?;
        if self.kept == Some(seq) {
            return None;
        }
        self.kept = Some(seq);
        Some(ArmRecord {
            seq,
            target: target.0,
        })
    }

    fn restore(&mut self, r: ArmRecord) -> Result<(), String> {
        info!(
            "arm stage resumed after command {}: it is not executed again",
            r.seq
        );
        self.logic.resume(r.seq);
        self.step = r.seq;
        self.kept = Some(r.seq);
        Ok(())
    }
}
