//! The port traits every stage host is written against, the services and what each keeps.
//!
//! Three transports implement them: [`crate::ipc`] (iceoryx2 shared memory between processes,
//! the real one), [`crate::inproc`] (crossbeam channels in one process, for unit tests and the
//! deterministic in-process loop) and [`crate::uds`] (Unix sockets, the copying comparison);
//! `Memcpy` wraps one to copy every slice into its sample. One conformance suite
//! (`pipeline/tests/transport_conformance.rs`) runs against all of them.
//!
//! What a service keeps and admits ([`Service::history`], [`Service::buffer`],
//! [`Service::max_publishers`], [`Service::max_subscribers`]) and what it is called
//! ([`Service::path`]) is decided here, once, for every transport.

use crate::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg, Stamp,
};
use bytemuck::Pod;
use iceoryx2::prelude::ZeroCopySend;
use std::fmt::Debug;
use std::time::Duration;

/// A port operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PortError {
    /// The shared-memory layer failed (names the service and the operation).
    #[error("{service}: {op}: {message}")]
    Ipc {
        /// The service.
        service: String,
        /// What was being done.
        op: &'static str,
        /// The layer's error.
        message: String,
    },
    /// The peer's message type does not match ours.
    #[error("{0}: incompatible message type")]
    IncompatibleType(String),
}

/// Why a wait returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// A notification arrived: input may be waiting.
    Ready,
    /// The timeout passed.
    Timeout,
    /// The process was asked to stop (SIGTERM, SIGINT, or the in-process stop).
    Stop,
}

/// Blocks until one of the receivers it was given is notified, the timeout passes, or a
/// stop is requested. No busy polling: an idle stage sleeps in here.
pub trait Waiter {
    /// Waits at most `timeout`.
    fn wait(&mut self, timeout: Duration) -> Result<Wake, PortError>;

    /// A stage loop: waits at most `first`, then calls `body` with why it woke, again and
    /// again, each time waiting at most the timeout `body` returns, until `body` returns
    /// `None` (it sees [`Wake::Stop`] once before the loop ends, if it goes on after one).
    /// Transports override this to set up their wait once for the whole loop.
    fn run(
        &mut self,
        first: Duration,
        body: &mut dyn FnMut(Wake) -> Result<Option<Duration>, PortError>,
    ) -> Result<(), PortError> {
        let mut timeout = first;
        loop {
            let wake = self.wait(timeout)?;
            match body(wake)? {
                Some(t) if wake != Wake::Stop => timeout = t,
                _ => return Ok(()),
            }
        }
    }
}

/// Sends fixed-size messages (and wakes the receivers).
pub trait Sender<M> {
    /// Sends one message.
    fn send(&mut self, msg: &M) -> Result<(), PortError>;
    /// Lets late subscribers receive the history (call when idle).
    fn refresh(&mut self) {}
}

/// Receives fixed-size messages.
pub trait Receiver<M> {
    /// The next message, if any.
    fn try_recv(&mut self) -> Result<Option<M>, PortError>;
}

/// A received slice message: a header and a payload, borrowed from the transport (shared
/// memory in the pipeline) for as long as the sample lives.
pub trait SliceSample<H, T> {
    /// The user header.
    fn header(&self) -> &H;
    /// The payload.
    fn payload(&self) -> &[T];
}

/// Sends slice messages, written in place into the transport's buffer (the loaned sample).
pub trait SliceSender<H, T> {
    /// Loans `len` elements, lets `fill` write the header and the payload in place, and sends
    /// the sample unless `fill` fails (the error is handed back, nothing is sent).
    fn send_with<E, F: FnOnce(&mut H, &mut [T]) -> Result<(), E>>(
        &mut self,
        len: usize,
        fill: F,
    ) -> Result<Result<(), E>, PortError>;
    /// Lets late subscribers receive the history (call when idle).
    fn refresh(&mut self) {}
}

/// Receives slice messages.
pub trait SliceReceiver<H, T> {
    /// A received sample.
    type Sample: SliceSample<H, T>;
    /// The next sample, if any.
    fn try_recv(&mut self) -> Result<Option<Self::Sample>, PortError>;
}

/// What a fixed-size payload or a user header must be.
///
/// The transports' unsafe code relies on two promises about it: every byte of a value is
/// initialised (no padding), so a value can be handed to a socket as its bytes; and every bit
/// pattern is a valid value, so bytes read from a socket or found in shared memory can be
/// taken as one. Those are exactly the promises of [`bytemuck::Pod`] (itself an `unsafe
/// trait`), so that is the bound rather than an unsafe trait of our own: bytemuck (already in
/// the dependency tree, now a workspace dependency) then does the byte views safely
/// (`bytes_of`, `pod_read_unaligned`), and a type makes the promise with an `unsafe impl` that
/// must say why it holds. The message types make it below, checked at compile time.
pub trait Payload: Pod + Debug + Default + ZeroCopySend + Send + 'static {}
impl<T: Pod + Debug + Default + ZeroCopySend + Send + 'static> Payload for T {}

/// A slice element: [`bytemuck::Pod`] for the same reasons as [`Payload`]. Every bit pattern
/// being valid is what lets [`crate::ipc`] hand a loaned sample (shared memory, which the OS
/// hands out zeroed and which afterwards only holds elements written whole) to the producer
/// without initialising it first, and lets [`crate::uds`] read elements straight off a socket.
pub trait Element: Pod + Debug + Default + ZeroCopySend + Send + Sync + 'static {}
impl<T: Pod + Debug + Default + ZeroCopySend + Send + Sync + 'static> Element for T {}

/// What a field of a message may be: plain data, every bit pattern of which is a valid value
/// and every byte of which is initialised (for the check of [`plain!`]). Not bytemuck's
/// `Pod` itself only because bytemuck implements that for arrays of some lengths alone (all
/// of them behind a feature whose switch would rebuild half the dependency tree).
///
/// # Safety
///
/// Implement it only for such types.
#[allow(unsafe_code)]
unsafe trait Plain {}
macro_rules! plain_numbers {
    ($($t:ty),*) => {$(
        // SAFETY: a primitive number: no padding, and every bit pattern is a value of it.
        #[allow(unsafe_code)]
        unsafe impl Plain for $t {}
    )*};
}
plain_numbers!(u8, u32, i32, u64, f32, f64);
// SAFETY: an array is its elements back to back (its size is `N * size_of::<T>()`, and the
// size of a type is a multiple of its alignment), so it is plain when they are.
#[allow(unsafe_code)]
unsafe impl<T: Plain, const N: usize> Plain for [T; N] {}

/// The size of the field `f` selects, which must itself be [`Plain`] (for [`plain!`]).
const fn field_size<T, F: Plain>(_f: fn(&T) -> &F) -> usize {
    std::mem::size_of::<F>()
}

/// Makes message types [`Pod`], each with the list of all its fields in declaration order;
/// a compile-time check proves the list is the type's whole layout: the first field starts at
/// 0, each next one where the one before ends, and the last ends at the type's size. So the
/// type has no padding and no field the list leaves out, and each field is [`Plain`] itself
/// (`field_size` requires it); the type becomes `Plain` too, for the types that contain it.
macro_rules! plain {
    ($($t:ty { $($f:ident),+ $(,)? })*) => {$(
        // SAFETY: the check below proves that `$t`'s bytes are exactly those of its fields,
        // each of which is `Plain`; so every byte of a `$t` is initialised, every bit pattern
        // (the all-zero one included) is a valid `$t`, and it holds no pointer. `$t` is
        // `#[repr(C)]` (crate::msg) and `Copy + 'static`.
        #[allow(unsafe_code)]
        unsafe impl bytemuck::Zeroable for $t {}
        // SAFETY: as for `Zeroable` just above.
        #[allow(unsafe_code)]
        unsafe impl Plain for $t {}
        // SAFETY: as for `Zeroable` just above.
        #[allow(unsafe_code)]
        unsafe impl bytemuck::Pod for $t {}
        const _: () = {
            let mut end = 0;
            $(
                assert!(
                    std::mem::offset_of!($t, $f) == end,
                    concat!(stringify!($t), ": padding before `", stringify!($f),
                        "`, or the field list is not the declaration order")
                );
                end += field_size(|m: &$t| &m.$f);
            )+
            assert!(
                end == std::mem::size_of::<$t>(),
                concat!(stringify!($t), ": padding at the end, or a field not listed")
            );
        };
    )*};
}

plain! {
    Stamp { recv_ns, sent_ns }
    Header { schema, stage, seq, step, capture_ns, stamps }
    ArmStateMsg { header, pose, settled, _pad, safety, last_command_seq }
    FrameHeader {
        header, width, height, pixel_format, stride, depth_offset, depth_scale, intrinsics, pose,
    }
    DetectionMsg {
        header, frame_seq, pose, position, row, col, detected, _pad, confidence, bbox, infer_ns,
    }
    BeliefHeader {
        header, particles, dim, last_detection_seq, detections_applied, ess, mean, covariance,
        row, col, detected, best_row, best_col, _pad, confidence, best_confidence,
    }
    CommandMsg { header, belief_seq, pose, scores, row, col, action, stop, _pad }
    HeartbeatMsg {
        header, pid, ready, processed, sent, deadline_misses, refused, errors, last_step,
        max_busy_ns, timed, pre_ns, infer_ns, post_ns,
    }
}

/// Detections the detection service keeps for late subscribers: a restarted estimator
/// receives them all and replays them into a fresh filter (whose draws depend only on the
/// seed and the measurement count), which rebuilds the lost state exactly for runs of up to
/// this many steps.
pub const DETECTION_HISTORY: usize = 1024;

/// The services of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Service {
    /// [`ArmStateMsg`], arm → capture.
    ArmState,
    /// `[u8]` + [`FrameHeader`], capture → detect.
    Frame,
    /// [`DetectionMsg`], detect → estimate.
    Detection,
    /// `[f64]` + [`BeliefHeader`], estimate → plan.
    Belief,
    /// [`CommandMsg`], plan → arm.
    Command,
    /// [`HeartbeatMsg`], every stage → the supervisor.
    Heartbeat,
}

impl Service {
    /// Every service.
    pub const ALL: [Service; 6] = [
        Service::ArmState,
        Service::Frame,
        Service::Detection,
        Service::Belief,
        Service::Command,
        Service::Heartbeat,
    ];

    /// The service's name under the configured service prefix.
    pub fn name(self) -> &'static str {
        match self {
            Service::ArmState => "arm_state",
            Service::Frame => "frame",
            Service::Detection => "detection",
            Service::Belief => "belief",
            Service::Command => "command",
            Service::Heartbeat => "heartbeat",
        }
    }

    /// The service's full name, `<service_prefix>/<name>`, the same in every transport (an
    /// iceoryx2 service name; a directory under a socket transport's root).
    pub fn path(self, service_prefix: &str) -> String {
        format!("{service_prefix}/{}", self.name())
    }

    /// Messages the service keeps for a subscriber that comes late (a stage started or
    /// restarted after its input was sent): the last one of a data service; the detections of
    /// a whole run ([`DETECTION_HISTORY`]), which a restarted estimator replays; none of the
    /// heartbeats, which are periodic and only ever wanted fresh.
    pub fn history(self) -> usize {
        match self {
            Service::Heartbeat => 0,
            Service::Detection => DETECTION_HISTORY,
            _ => 1,
        }
    }

    /// Messages a subscriber's queue holds before the oldest is dropped (in a transport with
    /// bounded queues): two frames (each a whole frame; a stage behind by more wants the
    /// newest), the whole detection history, 16 of anything else.
    pub fn buffer(self) -> usize {
        match self {
            Service::Frame => 2,
            Service::Detection => DETECTION_HISTORY,
            _ => 16,
        }
    }

    /// Publishers the service admits (in a transport with limits): one stage, and a
    /// restarted one that may overlap its predecessor; every stage sends heartbeats.
    pub fn max_publishers(self) -> usize {
        match self {
            Service::Heartbeat => 8,
            _ => 2,
        }
    }

    /// Subscribers the service admits (in a transport with limits): the consumer stage, the
    /// supervisor, a restarted stage, a tool such as `aod bench`.
    pub fn max_subscribers(self) -> usize {
        4
    }
}

/// A way of connecting stages: creates waiters and ports.
pub trait Transport {
    /// Waits on receivers.
    type Waiter: Waiter;
    /// Sends fixed-size messages.
    type Tx<M: Payload>: Sender<M>;
    /// Receives fixed-size messages.
    type Rx<M: Payload>: Receiver<M>;
    /// Sends slices.
    type SliceTx<H: Payload, T: Element>: SliceSender<H, T>;
    /// Receives slices.
    type SliceRx<H: Payload, T: Element>: SliceReceiver<H, T>;

    /// A waiter (attach receivers to it when creating them).
    fn waiter(&mut self) -> Result<Self::Waiter, PortError>;
    /// A sender on a fixed-size service.
    fn sender<M: Payload>(&mut self, service: Service) -> Result<Self::Tx<M>, PortError>;
    /// A receiver on a fixed-size service whose notifications wake `waiter`.
    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::Rx<M>, PortError>;
    /// A receiver on a fixed-size service that does not wake anyone: drained when its owner
    /// wakes for another reason (the supervisor listens to everything but wakes only on
    /// commands, so it does not compete with the stages on every hop). By default the same
    /// as [`Transport::receiver`].
    fn quiet_receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::Rx<M>, PortError> {
        self.receiver(service, waiter)
    }
    /// The slice counterpart of [`Transport::quiet_receiver`].
    fn quiet_slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::SliceRx<H, T>, PortError> {
        self.slice_receiver(service, waiter)
    }
    /// A sender on a slice service, of at most `max_len` elements a sample.
    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<Self::SliceTx<H, T>, PortError>;
    /// A receiver on a slice service whose notifications wake `waiter`.
    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::SliceRx<H, T>, PortError>;
}

/// The message type of each service, for documentation and static checks.
pub mod types {
    use super::*;
    /// The arm state service's payload.
    pub type ArmState = ArmStateMsg;
    /// The frame service's header.
    pub type Frame = FrameHeader;
    /// The detection service's payload.
    pub type Detection = DetectionMsg;
    /// The belief service's header.
    pub type Belief = BeliefHeader;
    /// The command service's payload.
    pub type Command = CommandMsg;
    /// The heartbeat service's payload.
    pub type Heartbeat = HeartbeatMsg;
}
