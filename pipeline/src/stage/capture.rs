//! The capture stage on the loop: the arm's settled state in, a frame out, written in
//! place into the loaned sample.

use super::{Cx, Emit, Stage};
use crate::msg::{ArmStateMsg, FrameHeader, StageId, now_ns};
use crate::port::PortError;
use aod_stages::stage::capture::{CaptureError, CaptureStage, FrameGeometry};

/// The capture stage.
pub struct Capture {
    logic: CaptureStage,
    geometry: FrameGeometry,
}

impl Capture {
    /// The stage over `logic`.
    pub fn new(logic: CaptureStage) -> Self {
        Capture {
            geometry: logic.geometry(),
            logic,
        }
    }
}

impl Stage for Capture {
    const ID: StageId = StageId::Capture;
    type In = ArmStateMsg;
    type Out = FrameHeader;
    type State = ();

    fn out_len(&self) -> usize {
        self.geometry.len()
    }

    fn step(
        &mut self,
        state: &ArmStateMsg,
        _: &[u8],
        out: &mut impl Emit<FrameHeader>,
        cx: &mut Cx<'_>,
    ) -> Result<(), PortError> {
        let step = state.header.step;
        if !self.logic.wants(step, state.settled == 1) {
            return Ok(());
        }
        cx.handled(step);
        let fault = cx.faults.actions(step);
        let pose = state.tcp();
        let rgb_len = self.geometry.rgb_len();
        let logic = &mut self.logic;
        let sent = out.emit(Some(&state.header), step, self.geometry.len(), |h, buf| {
            let captured_ns = now_ns();
            let frame = logic.capture(step, &pose, buf)?;
            // Injected faults: a black frame (RGB zero), a lost frame (all zero: the camera
            // delivered nothing; an empty frame keeps the loop going and is detected as a
            // miss).
            if fault.dropped {
                buf.fill(0);
            } else if fault.black {
                buf[..rgb_len].fill(0);
            }
            h.header.capture_ns = captured_ns;
            h.set_frame(&frame);
            Ok::<(), CaptureError>(())
        })?;
        match sent {
            Ok(()) => cx.sent(),
            Err(e) => cx.error(Self::ID, format!("capture failed: {e}")),
        }
        Ok(())
    }
}
