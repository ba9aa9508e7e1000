//! The dora nodes: a source whose `frame` output is a raw byte output
//! (`DoraNode::send_output_raw`, written in place into the sample dora allocates, in shared
//! memory above dora's zero-copy threshold), and a sink that reads it as the `frame` input
//! and answers on its `ack` output, which is the source's `ack` input. The dataflow
//! (written by the launcher) runs under `dora run` (its own daemon, on this machine).

use crate::PeerError;
use crate::wire::{FrameWriter, NodeSpec, Recorder, pace};
use aod_pipeline::msg::now_ns;
use dora_node_api::dora_core::config::DataId;
use dora_node_api::{DoraNode, Event, EventStream, MetadataParameters};
use std::time::{Duration, Instant};

fn d(e: impl std::fmt::Display) -> PeerError {
    PeerError::Dora(e.to_string())
}

/// Waits for the sink's ack of `seq`; `Ok(false)` when none came within `wait`.
fn wait_ack(events: &mut EventStream, seq: u64, wait: Duration) -> Result<bool, PeerError> {
    let until = Instant::now() + wait;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(false);
        }
        match events.recv_timeout(left) {
            Some(Event::Input { id, data, .. }) if id.as_str() == "ack" => {
                let b: &[u8] = (&data).try_into().map_err(d)?;
                let acked = b
                    .get(..8)
                    .and_then(|b| b.try_into().ok())
                    .map_or(0, u64::from_le_bytes);
                if acked >= seq {
                    return Ok(true);
                }
            }
            Some(Event::Stop(_)) | None => {
                return Err(PeerError::Stalled(format!(
                    "dora: the dataflow stopped before frame {seq} was acknowledged"
                )));
            }
            Some(Event::Error(_)) => return Ok(false),
            Some(_) => {}
        }
    }
}

/// The source node.
pub(crate) fn source(spec: &NodeSpec) -> Result<(), PeerError> {
    let (mut node, mut events) = DoraNode::init_from_env().map_err(d)?;
    let len = spec.message_len()?;
    let mut writer = FrameWriter::new(spec.geometry()?);
    let output = DataId::from("frame".to_owned());
    let start = Instant::now();
    for step in 0..spec.frames {
        pace(start, step, spec.rate_hz);
        let mut written = Ok(0);
        node.send_output_raw(output.clone(), MetadataParameters::default(), len, |buf| {
            written = writer.write(step, buf);
        })
        .map_err(d)?;
        let seq = written?;
        // A warm-up frame may be lost while the nodes connect; a measured one may not.
        let wait = if step < spec.warmup {
            spec.watchdog.min(Duration::from_secs(1))
        } else {
            spec.watchdog
        };
        if !wait_ack(&mut events, seq, wait)? && step >= spec.warmup {
            return Err(PeerError::Stalled(format!(
                "dora: frame {seq} (step {step}) not acknowledged within {wait:?}"
            )));
        }
    }
    Ok(())
}

/// The sink node.
pub(crate) fn sink(spec: &NodeSpec) -> Result<(), PeerError> {
    let (mut node, mut events) = DoraNode::init_from_env().map_err(d)?;
    let ack = DataId::from("ack".to_owned());
    let mut rec = Recorder::default();
    loop {
        match events.recv_timeout(spec.watchdog) {
            Some(Event::Input { id, data, .. }) if id.as_str() == "frame" => {
                let recv = now_ns();
                let bytes: &[u8] = (&data).try_into().map_err(d)?;
                // dora does not tell a node whether an input came in shared memory.
                let (seq, step) = rec.on_frame(bytes, recv, false, spec)?;
                drop(data);
                node.send_output_bytes(
                    ack.clone(),
                    MetadataParameters::default(),
                    8,
                    &seq.to_le_bytes(),
                )
                .map_err(d)?;
                if step + 1 >= spec.frames {
                    break;
                }
            }
            Some(Event::Stop(_)) | None => {
                return Err(PeerError::Stalled(format!(
                    "dora: the dataflow stopped after {} frames",
                    rec.received
                )));
            }
            Some(Event::Error(e)) => {
                return Err(PeerError::Stalled(format!(
                    "dora: no frame after {} frames: {e}",
                    rec.received
                )));
            }
            Some(_) => {}
        }
    }
    rec.write(&spec.out)
}
