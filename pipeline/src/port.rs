//! The port traits every stage host is written against, and the service names.
//!
//! Two transports implement them: [`crate::ipc`] (iceoryx2 shared memory between processes,
//! the real one) and [`crate::inproc`] (crossbeam channels in one process, for unit tests
//! and the deterministic in-process loop). A copying transport (e.g. a Unix socket) would
//! be a third [`Transport`].

use crate::msg::{ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, HeartbeatMsg};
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
pub trait Payload: Copy + Debug + Default + ZeroCopySend + Send + 'static {}
impl<T: Copy + Debug + Default + ZeroCopySend + Send + 'static> Payload for T {}

/// A slice element every bit pattern of which is a valid value (so that shared memory,
/// which the OS hands out zeroed, can be written in place without initialising it first).
pub trait Element: Copy + Debug + Default + ZeroCopySend + Send + Sync + 'static {}
impl Element for u8 {}
impl Element for f64 {}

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
