//! The detect stage on the loop: a frame in, a detection (or a miss) out.

use super::{Cx, Emit, Stage};
use crate::msg::{DetectionMsg, FrameHeader, StageId, now_ns};
use crate::port::PortError;
use aod_stages::stage::detect::DetectStage;
use std::convert::Infallible;
use tracing::trace;

/// The detect stage.
pub struct Detect {
    logic: DetectStage,
}

impl Detect {
    /// The stage over `logic`.
    pub fn new(logic: DetectStage) -> Self {
        Detect { logic }
    }
}

impl Stage for Detect {
    const ID: StageId = StageId::Detect;
    type In = FrameHeader;
    type Out = DetectionMsg;
    type State = ();

    fn step(
        &mut self,
        fh: &FrameHeader,
        pixels: &[u8],
        out: &mut impl Emit<DetectionMsg>,
        cx: &mut Cx<'_>,
    ) -> Result<(), PortError> {
        let me = Self::ID;
        let (seq, step) = (fh.header.seq, fh.header.step);
        let view = match fh.view(pixels) {
            Ok(v) => v,
            Err(e) => {
                cx.refuse(me, "frame", e);
                return Ok(());
            }
        };
        if !self.logic.is_new(seq) {
            trace!(frame = seq, "frame seen already");
            return Ok(());
        }
        cx.handled(step);
        let fault = cx.faults.actions(step);
        let t0 = now_ns();
        match self.logic.detect(seq, &view) {
            Ok(Some(d)) => {
                let infer_ns = now_ns().saturating_sub(t0);
                if let Some(t) = self.logic.last_timings() {
                    cx.timed(&t);
                }
                out.emit(Some(&fh.header), step, 0, |m, _| {
                    m.set_detection(fh, &d, infer_ns);
                    if let Some(how) = fault.corrupt {
                        crate::fault::corrupt(m, how);
                    }
                    Ok::<(), Infallible>(())
                })?
                .ok();
                cx.sent();
            }
            Ok(None) => trace!(frame = seq, "frame seen already"),
            Err(e) => cx.error(me, format!("frame {seq}: {e}")),
        }
        Ok(())
    }
}
