//! One listener of the loop: the receivers of the loop's services opened over any
//! [`Transport`] ([`Listener::open`], which services, and which of them wake it:
//! [`Subscriptions`]), and one drain that hands every message received to a [`Handler`].
//! The supervisor (its monitor), `aod bench` (its measurements) and the observers (`aod
//! record`, `aod bridge`) all listen through it.
//!
//! The drain reads the commands FIRST and hands them to the handler LAST. A step's command is
//! its last message: its detection and belief were published before it, so once a command is
//! read they are queued, and the drains after it find them. Read after the beliefs (as the
//! supervisor once did), a belief that arrived between the belief drain and the command drain
//! was left behind by a run that ends on that command's stop: the summary then said one
//! detection fewer applied than produced (about one soak mission in 150; the test
//! `a_belief_that_arrives_during_the_drain_is_handed_before_its_command` provokes it).
//!
//! ```
//! use aod_pipeline::inproc::Bus;
//! use aod_pipeline::listen::{Handler, Listener, Subscriptions, Take};
//! use aod_pipeline::msg::CommandMsg;
//! use aod_pipeline::port::{Sender, Service, Transport};
//! use std::time::Duration;
//! struct Count(u32);
//! impl Handler for Count {
//!     fn on_command(&mut self, _: &CommandMsg) {
//!         self.0 += 1;
//!     }
//! }
//! let mut bus = Bus::new();
//! let mut listener = Listener::open(
//!     &mut bus,
//!     Subscriptions { command: Take::Wakes, ..Subscriptions::all(Take::Not) },
//! )?;
//! bus.sender::<CommandMsg>(Service::Command)?.send(&CommandMsg::default())?;
//! let mut count = Count(0);
//! listener.pump(Duration::from_secs(5), &mut count)?;
//! assert_eq!(count.0, 1);
//! # Ok::<(), aod_pipeline::port::PortError>(())
//! ```

use crate::msg::{ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, HeartbeatMsg};
use crate::port::{
    PortError, Receiver, Service, SliceReceiver, SliceSample, Transport, Waiter, Wake,
};
use std::time::Duration;

/// How a listener takes one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Take {
    /// Not at all: no receiver (so the service has one subscriber fewer to deliver to).
    Not,
    /// A receiver that wakes no one ([`Transport::quiet_receiver`]): drained whenever the
    /// listener wakes for another reason.
    Quiet,
    /// A receiver whose messages wake the listener.
    Wakes,
}

/// Which services a listener opens, and which of them wake it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Subscriptions {
    /// [`Service::ArmState`].
    pub arm_state: Take,
    /// [`Service::Frame`] (whole frames: a listener that does not look at them leaves them).
    pub frame: Take,
    /// [`Service::Detection`].
    pub detection: Take,
    /// [`Service::Belief`].
    pub belief: Take,
    /// [`Service::Command`].
    pub command: Take,
    /// [`Service::Heartbeat`].
    pub heartbeat: Take,
}

impl Subscriptions {
    /// Every service taken the same way (a base for `..Subscriptions::all(Take::Not)`).
    pub const fn all(take: Take) -> Self {
        Subscriptions {
            arm_state: take,
            frame: take,
            detection: take,
            belief: take,
            command: take,
            heartbeat: take,
        }
    }
}

/// What a listener hands each message to. Every method does nothing unless implemented: a
/// handler takes what it wants. Samples (frames, beliefs) are borrowed from the transport
/// (shared memory) for the call only.
pub trait Handler {
    /// An arm state.
    fn on_arm_state(&mut self, _arm: &ArmStateMsg) {}
    /// A frame: its header and its payload (RGB rows, then depth).
    fn on_frame(&mut self, _header: &FrameHeader, _payload: &[u8]) {}
    /// A detection.
    fn on_detection(&mut self, _detection: &DetectionMsg) {}
    /// A belief: its header and its particles (values, then weights).
    fn on_belief(&mut self, _header: &BeliefHeader, _particles: &[f64]) {}
    /// A command (handed over after everything else of the same drain but the heartbeats).
    fn on_command(&mut self, _command: &CommandMsg) {}
    /// A heartbeat.
    fn on_heartbeat(&mut self, _beat: &HeartbeatMsg) {}
}

/// The receivers of the loop's services, on transport `T`, and their waiter.
pub struct Listener<T: Transport> {
    waiter: T::Waiter,
    arm: Option<T::Rx<ArmStateMsg>>,
    frame: Option<T::SliceRx<FrameHeader, u8>>,
    det: Option<T::Rx<DetectionMsg>>,
    belief: Option<T::SliceRx<BeliefHeader, f64>>,
    cmd: Option<T::Rx<CommandMsg>>,
    beat: Option<T::Rx<HeartbeatMsg>>,
    /// The commands of the drain under way, read first and handed over last (kept to
    /// spare an allocation per drain).
    commands: Vec<CommandMsg>,
}

/// A receiver of `service` as `take` says.
fn open<T: Transport, M: crate::port::Payload>(
    t: &mut T,
    service: Service,
    take: Take,
    waiter: &mut T::Waiter,
) -> Result<Option<T::Rx<M>>, PortError> {
    match take {
        Take::Not => Ok(None),
        Take::Quiet => t.quiet_receiver(service, waiter).map(Some),
        Take::Wakes => t.receiver(service, waiter).map(Some),
    }
}

/// The slice counterpart of [`open`].
fn open_slice<T: Transport, H: crate::port::Payload, E: crate::port::Element>(
    t: &mut T,
    service: Service,
    take: Take,
    waiter: &mut T::Waiter,
) -> Result<Option<T::SliceRx<H, E>>, PortError> {
    match take {
        Take::Not => Ok(None),
        Take::Quiet => t.quiet_slice_receiver(service, waiter).map(Some),
        Take::Wakes => t.slice_receiver(service, waiter).map(Some),
    }
}

impl<T: Transport> Listener<T> {
    /// Opens the receivers `subs` asks for; messages published from now on reach it.
    pub fn open(t: &mut T, subs: Subscriptions) -> Result<Self, PortError> {
        let mut waiter = t.waiter()?;
        Ok(Listener {
            arm: open(t, Service::ArmState, subs.arm_state, &mut waiter)?,
            frame: open_slice(t, Service::Frame, subs.frame, &mut waiter)?,
            det: open(t, Service::Detection, subs.detection, &mut waiter)?,
            belief: open_slice(t, Service::Belief, subs.belief, &mut waiter)?,
            cmd: open(t, Service::Command, subs.command, &mut waiter)?,
            beat: open(t, Service::Heartbeat, subs.heartbeat, &mut waiter)?,
            waiter,
            commands: Vec::new(),
        })
    }

    /// Waits at most `timeout` (for a waking service's message, or a stop request), then
    /// drains everything that arrived into `h`; why it woke.
    pub fn pump(&mut self, timeout: Duration, h: &mut dyn Handler) -> Result<Wake, PortError> {
        let wake = self.waiter.wait(timeout)?;
        self.drain(h)?;
        Ok(wake)
    }

    /// Hands everything that has arrived to `h`, without waiting: the commands read first
    /// and handed over last (see the module's page), then the heartbeats.
    pub fn drain(&mut self, h: &mut dyn Handler) -> Result<(), PortError> {
        self.commands.clear();
        each(&mut self.cmd, |c| self.commands.push(c))?;
        each(&mut self.arm, |a| h.on_arm_state(&a))?;
        each_slice(&mut self.frame, |head, p| h.on_frame(head, p))?;
        each(&mut self.det, |d| h.on_detection(&d))?;
        each_slice(&mut self.belief, |head, p| h.on_belief(head, p))?;
        for c in &self.commands {
            h.on_command(c);
        }
        each(&mut self.beat, |b| h.on_heartbeat(&b))
    }
}

/// Every message waiting in `rx` (if it is open) to `f`.
fn each<M>(rx: &mut Option<impl Receiver<M>>, mut f: impl FnMut(M)) -> Result<(), PortError> {
    if let Some(rx) = rx {
        while let Some(m) = rx.try_recv()? {
            f(m);
        }
    }
    Ok(())
}

/// Every sample waiting in `rx` (if it is open) to `f`, borrowed for the call.
fn each_slice<H, E>(
    rx: &mut Option<impl SliceReceiver<H, E>>,
    mut f: impl FnMut(&H, &[E]),
) -> Result<(), PortError> {
    if let Some(rx) = rx {
        while let Some(s) = rx.try_recv()? {
            f(s.header(), s.payload());
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::inproc::{Bus, InprocRx, InprocSliceRx, InprocSliceTx, InprocTx, InprocWaiter};
    use crate::monitor::tests::{belief, detection};
    use crate::msg::{Header, StageId};
    use crate::port::{Element, Payload, Sender, SliceSender};
    use std::sync::{Arc, Mutex};

    /// The order in which messages were handed over, by service name.
    #[derive(Default)]
    struct Order(Vec<&'static str>);

    impl Handler for Order {
        fn on_arm_state(&mut self, _: &ArmStateMsg) {
            self.0.push("arm_state");
        }
        fn on_frame(&mut self, _: &FrameHeader, _: &[u8]) {
            self.0.push("frame");
        }
        fn on_detection(&mut self, _: &DetectionMsg) {
            self.0.push("detection");
        }
        fn on_belief(&mut self, _: &BeliefHeader, _: &[f64]) {
            self.0.push("belief");
        }
        fn on_command(&mut self, _: &CommandMsg) {
            self.0.push("command");
        }
        fn on_heartbeat(&mut self, _: &HeartbeatMsg) {
            self.0.push("heartbeat");
        }
    }

    /// Sends one default message on `service`.
    fn send<M: Payload>(bus: &mut Bus, service: Service) {
        bus.sender::<M>(service)
            .unwrap()
            .send(&M::default())
            .unwrap();
    }

    /// Sends one default slice message of `len` elements on `service`.
    fn send_slice<H: Payload, E: Element>(bus: &mut Bus, service: Service, len: usize) {
        bus.slice_sender::<H, E>(service, len)
            .unwrap()
            .send_with::<PortError, _>(len, |_, _| Ok(()))
            .unwrap()
            .unwrap();
    }

    fn stop_command() -> CommandMsg {
        let mut stop = CommandMsg {
            header: Header::next(None, StageId::Plan, 1, 0),
            ..CommandMsg::default()
        };
        stop.stop = aod_stages::stage::StopReason::StepLimit.code();
        stop
    }

    #[test]
    fn every_service_is_handed_over_commands_after_the_rest_and_heartbeats_last() {
        let mut bus = Bus::new();
        let mut l = Listener::open(&mut bus, Subscriptions::all(Take::Quiet)).unwrap();
        // Published in reverse of the loop's order.
        send::<HeartbeatMsg>(&mut bus, Service::Heartbeat);
        send::<CommandMsg>(&mut bus, Service::Command);
        send_slice::<BeliefHeader, f64>(&mut bus, Service::Belief, 0);
        send::<DetectionMsg>(&mut bus, Service::Detection);
        send_slice::<FrameHeader, u8>(&mut bus, Service::Frame, 4);
        send::<ArmStateMsg>(&mut bus, Service::ArmState);
        let mut order = Order::default();
        l.drain(&mut order).unwrap();
        assert_eq!(
            order.0,
            [
                "arm_state",
                "frame",
                "detection",
                "belief",
                "command",
                "heartbeat"
            ]
        );
    }

    /// A hook run once, the first time the belief receiver runs dry.
    type Late = Arc<Mutex<Option<Box<dyn FnOnce() + Send>>>>;

    /// The in-process bus, noting how each receiver was opened, with a hook in its belief
    /// receiver.
    #[derive(Clone)]
    struct Probe {
        bus: Bus,
        late: Late,
        opened: Arc<Mutex<Vec<(Service, Take)>>>,
    }

    impl Probe {
        fn new(bus: &Bus) -> Self {
            Probe {
                bus: bus.clone(),
                late: Arc::default(),
                opened: Arc::default(),
            }
        }

        /// A receiver on `service`, noted as opened the `take` way.
        fn rx<M: Payload>(
            &mut self,
            service: Service,
            waiter: &mut InprocWaiter,
            take: Take,
        ) -> Result<InprocRx<M>, PortError> {
            self.opened.lock().unwrap().push((service, take));
            self.bus.receiver(service, waiter)
        }

        /// The slice counterpart of [`Probe::rx`], with the hook.
        fn slice_rx<H: Payload, T: Element>(
            &mut self,
            service: Service,
            waiter: &mut InprocWaiter,
            take: Take,
        ) -> Result<ProbeSliceRx<H, T>, PortError> {
            self.opened.lock().unwrap().push((service, take));
            Ok(ProbeSliceRx {
                inner: self.bus.slice_receiver(service, waiter)?,
                late: self.late.clone(),
            })
        }
    }

    struct ProbeSliceRx<H, T> {
        inner: InprocSliceRx<H, T>,
        late: Late,
    }

    impl<H: Payload, T: Element> SliceReceiver<H, T> for ProbeSliceRx<H, T> {
        type Sample = <InprocSliceRx<H, T> as SliceReceiver<H, T>>::Sample;
        fn try_recv(&mut self) -> Result<Option<Self::Sample>, PortError> {
            let got = self.inner.try_recv()?;
            if got.is_none()
                && let Some(run) = self.late.lock().unwrap().take()
            {
                run();
            }
            Ok(got)
        }
    }

    impl Transport for Probe {
        type Waiter = InprocWaiter;
        type Tx<M: Payload> = InprocTx<M>;
        type Rx<M: Payload> = InprocRx<M>;
        type SliceTx<H: Payload, T: Element> = InprocSliceTx<H, T>;
        type SliceRx<H: Payload, T: Element> = ProbeSliceRx<H, T>;
        fn waiter(&mut self) -> Result<InprocWaiter, PortError> {
            self.bus.waiter()
        }
        fn sender<M: Payload>(&mut self, service: Service) -> Result<InprocTx<M>, PortError> {
            self.bus.sender(service)
        }
        fn receiver<M: Payload>(
            &mut self,
            service: Service,
            waiter: &mut InprocWaiter,
        ) -> Result<InprocRx<M>, PortError> {
            self.rx(service, waiter, Take::Wakes)
        }
        fn quiet_receiver<M: Payload>(
            &mut self,
            service: Service,
            waiter: &mut InprocWaiter,
        ) -> Result<InprocRx<M>, PortError> {
            self.rx(service, waiter, Take::Quiet)
        }
        fn slice_sender<H: Payload, T: Element>(
            &mut self,
            service: Service,
            max_len: usize,
        ) -> Result<InprocSliceTx<H, T>, PortError> {
            self.bus.slice_sender(service, max_len)
        }
        fn slice_receiver<H: Payload, T: Element>(
            &mut self,
            service: Service,
            waiter: &mut InprocWaiter,
        ) -> Result<ProbeSliceRx<H, T>, PortError> {
            self.slice_rx(service, waiter, Take::Wakes)
        }
        fn quiet_slice_receiver<H: Payload, T: Element>(
            &mut self,
            service: Service,
            waiter: &mut InprocWaiter,
        ) -> Result<ProbeSliceRx<H, T>, PortError> {
            self.slice_rx(service, waiter, Take::Quiet)
        }
    }

    #[test]
    fn each_service_is_opened_as_its_subscription_says() {
        let probe = Probe::new(&Bus::new());
        let subs = Subscriptions {
            frame: Take::Quiet,
            belief: Take::Wakes,
            command: Take::Wakes,
            heartbeat: Take::Quiet,
            ..Subscriptions::all(Take::Not)
        };
        Listener::open(&mut probe.clone(), subs).unwrap();
        let mut opened = probe.opened.lock().unwrap().clone();
        opened.sort_by_key(|(s, _)| s.name());
        assert_eq!(
            opened,
            [
                (Service::Belief, Take::Wakes),
                (Service::Command, Take::Wakes),
                (Service::Frame, Take::Quiet),
                (Service::Heartbeat, Take::Quiet),
            ]
        );
    }

    mod late_belief {
        //! The listener against a belief that arrives while it drains: the probe's belief
        //! receiver, the first time it runs dry, lets the estimator and the planner run
        //! (publishes the step's belief and its stop command).
        use super::*;

        /// What a run's end depends on: whether the belief of the stop's step was seen
        /// when the stop was.
        #[derive(Default)]
        struct Ending {
            beliefs: u32,
            beliefs_at_stop: Option<u32>,
        }

        impl Handler for Ending {
            fn on_belief(&mut self, _: &BeliefHeader, _: &[f64]) {
                self.beliefs += 1;
            }
            fn on_command(&mut self, c: &CommandMsg) {
                if c.stop != 0 {
                    self.beliefs_at_stop = Some(self.beliefs);
                }
            }
        }

        #[test]
        fn a_belief_that_arrives_during_the_drain_is_handed_before_its_command() {
            let mut bus = Bus::new();
            let mut det = bus.sender::<DetectionMsg>(Service::Detection).unwrap();
            let mut bel = bus
                .slice_sender::<BeliefHeader, f64>(Service::Belief, 4)
                .unwrap();
            let mut cmd = bus.sender::<CommandMsg>(Service::Command).unwrap();
            let mut probe = Probe::new(&bus);
            let late = probe.late.clone();
            // As the supervisor listens: woken by the command only.
            let mut l = Listener::open(
                &mut probe,
                Subscriptions {
                    detection: Take::Quiet,
                    belief: Take::Quiet,
                    command: Take::Wakes,
                    ..Subscriptions::all(Take::Not)
                },
            )
            .unwrap();
            // Step 0: the detection is queued; its belief and the stop command it leads to
            // are published while the listener drains (after it found no belief yet).
            det.send(&detection(1, 3, 4, Some(0.9))).unwrap();
            *late.lock().unwrap() = Some(Box::new(move || {
                bel.send_with::<PortError, _>(0, |h, _| {
                    *h = belief(1, 1, 1);
                    Ok(())
                })
                .unwrap()
                .unwrap();
                cmd.send(&stop_command()).unwrap();
            }));
            let mut ending = Ending::default();
            // The run loop: pump until the stop is seen (watchdog: 20 pumps).
            for _ in 0..20 {
                l.pump(Duration::from_millis(10), &mut ending).unwrap();
                if ending.beliefs_at_stop.is_some() {
                    break;
                }
            }
            assert_eq!(
                ending.beliefs_at_stop,
                Some(1),
                "the late belief was left behind"
            );
        }
    }
}
