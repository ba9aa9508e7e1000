//! The Zenoh nodes: two peers on loopback (the consumer listens, the producer connects; no
//! scouting), the frame allocated from a POSIX shared-memory provider and written in place,
//! published on an express (unbatched) publisher that blocks rather than drops; the consumer
//! takes samples from the subscriber's default FIFO channel, as Zenoh's `z_sub_shm` example
//! does, and acknowledges each frame on a second key.

use crate::PeerError;
use crate::wire::{FrameWriter, NodeSpec, Recorder, pace};
use aod_pipeline::msg::now_ns;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::shm::{BlockOn, GarbageCollect, ShmProviderBuilder};

const FRAME_KEY: &str = "aod/bench/frame";
const ACK_KEY: &str = "aod/bench/ack";

fn z(e: impl std::fmt::Display) -> PeerError {
    PeerError::Zenoh(e.to_string())
}

/// Peer mode, loopback only, shared memory on, no multicast scouting: the consumer listens
/// on the spec's port, the producer connects to it.
fn config(spec: &NodeSpec, listen: bool) -> Result<zenoh::Config, PeerError> {
    let mut c = zenoh::Config::default();
    let endpoint = format!("[\"tcp/127.0.0.1:{}\"]", spec.port);
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| PeerError::Zenoh(format!("config {k} = {v}: {e}")))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "transport/shared_memory/enabled", "true")?;
    if listen {
        set(&mut c, "listen/endpoints", &endpoint)?;
    } else {
        set(&mut c, "listen/endpoints", "[\"tcp/127.0.0.1:0\"]")?;
        set(&mut c, "connect/endpoints", &endpoint)?;
    }
    Ok(c)
}

/// Waits until the other peer's subscriber matches `p`.
fn wait_matching(p: &zenoh::pubsub::Publisher<'_>, within: Duration) -> Result<(), PeerError> {
    let until = Instant::now() + within;
    while !p.matching_status().wait().map_err(z)?.matching() {
        if Instant::now() > until {
            return Err(PeerError::Stalled(format!(
                "zenoh: no subscriber for {} within {within:?}",
                p.key_expr()
            )));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// One node's end of the two keys: an express publisher on `send` that blocks rather than
/// drops, and a subscriber (its default FIFO channel) on `recv`; returned once the other
/// node's subscriber matches the publisher (within `watchdog`).
fn link(
    session: &zenoh::Session,
    send: &'static str,
    recv: &'static str,
    watchdog: Duration,
) -> Result<
    (
        zenoh::pubsub::Publisher<'static>,
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    ),
    PeerError,
> {
    let publisher = session
        .declare_publisher(send)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(z)?;
    let subscriber = session.declare_subscriber(recv).wait().map_err(z)?;
    wait_matching(&publisher, watchdog)?;
    Ok((publisher, subscriber))
}

/// The producer: a frame per step into shared memory, each sent after the last one's ack.
pub(crate) fn producer(spec: &NodeSpec) -> Result<(), PeerError> {
    let session = zenoh::open(config(spec, false)?).wait().map_err(z)?;
    let len = spec.message_len()?;
    // Room for a few frames: one in flight, one being written, and the garbage collector's
    // slack.
    let provider = ShmProviderBuilder::default_backend(4 * len)
        .wait()
        .map_err(z)?;
    let (publisher, acks) = link(&session, FRAME_KEY, ACK_KEY, spec.watchdog)?;
    let mut writer = FrameWriter::new(spec.geometry()?);
    let start = Instant::now();
    for step in 0..spec.frames {
        pace(start, step, spec.rate_hz);
        let mut buf = provider
            .alloc(len)
            .with_policy::<BlockOn<GarbageCollect>>()
            .wait()
            .map_err(|e| PeerError::Zenoh(format!("allocating {len} bytes: {e:?}")))?;
        let seq = writer.write(step, &mut buf)?;
        publisher.put(buf).wait().map_err(z)?;
        // A warm-up frame may be lost while the routes settle; a measured one may not.
        let wait = if step < spec.warmup {
            spec.watchdog.min(Duration::from_secs(1))
        } else {
            spec.watchdog
        };
        let until = Instant::now() + wait;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match acks.recv_timeout(left).map_err(z)? {
                Some(s) => {
                    let b = s.payload().to_bytes();
                    let acked = b
                        .get(..8)
                        .and_then(|b| b.try_into().ok())
                        .map_or(0, u64::from_le_bytes);
                    if acked >= seq {
                        break;
                    }
                }
                None if step < spec.warmup => break,
                None => {
                    return Err(PeerError::Stalled(format!(
                        "zenoh: frame {seq} (step {step}) not acknowledged within {wait:?}"
                    )));
                }
            }
        }
    }
    session.close().wait().map_err(z)?;
    Ok(())
}

/// The consumer: every frame's hop until the last step's frame, each acknowledged.
pub(crate) fn consumer(spec: &NodeSpec) -> Result<(), PeerError> {
    let session = zenoh::open(config(spec, true)?).wait().map_err(z)?;
    let (ack, frames) = link(&session, ACK_KEY, FRAME_KEY, spec.watchdog)?;
    let mut rec = Recorder::default();
    loop {
        let Some(sample) = frames.recv_timeout(spec.watchdog).map_err(z)? else {
            return Err(PeerError::Stalled(format!(
                "zenoh: no frame for {:?} after {} frames",
                spec.watchdog, rec.received
            )));
        };
        let recv = now_ns();
        let payload = sample.payload();
        let (seq, step) = match payload.as_shm() {
            Some(shm) => rec.on_frame(shm, recv, true, spec)?,
            None => rec.on_frame(&payload.to_bytes(), recv, false, spec)?,
        };
        // The frame's memory goes back to the producer's provider before the ack.
        drop(sample);
        ack.put(seq.to_le_bytes().to_vec()).wait().map_err(z)?;
        if step + 1 >= spec.frames {
            break;
        }
    }
    rec.write(&spec.out)?;
    session.close().wait().map_err(z)?;
    Ok(())
}
