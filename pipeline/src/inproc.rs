//! The in-process transport: the same port traits over crossbeam channels, so any stage can
//! be driven in a unit test and the whole loop can run in one process.
//!
//! Semantics follow the iceoryx2 services: every receiver gets every message sent after it
//! subscribed, plus the service's history of what was sent before ([`Service::history`]); a
//! send wakes the receivers' waiters. Slices are shared between receivers through an `Arc`
//! (no copy). Unlike shared memory it has no limits: any number of publishers and
//! subscribers, and queues that grow (a bus lives in one process, for tests and the
//! deterministic loop). Its waiters wake on the bus's [`Stop`] token as on a message, so
//! one request ([`Bus::stop`], or SIGTERM through [`crate::stop::on_termination_signals`])
//! ends every stage thread's wait and the listener's at once.

use crate::port::{
    Element, Payload, PortError, Receiver, Sender, Service, SliceReceiver, SliceSample,
    SliceSender, Transport, Waiter, Wake,
};
use crate::stop::Stop;
use crossbeam_channel as cb;
use std::any::Any;
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

struct Sub<M> {
    tx: cb::Sender<M>,
    wake: cb::Sender<()>,
}

#[derive(Default)]
struct Slot {
    subs: Vec<Box<dyn Any + Send>>,
    /// The last [`Service::history`] messages, oldest first.
    history: VecDeque<Box<dyn Any + Send>>,
}

#[derive(Default)]
struct Inner {
    slots: HashMap<Service, Slot>,
}

/// The shared bus: clone it into every thread.
#[derive(Clone, Default)]
pub struct Bus {
    inner: Arc<Mutex<Inner>>,
    stop: Stop,
}

impl Bus {
    /// A new, empty bus with a stop token of its own ([`Bus::stop`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// A new, empty bus whose waiters stop when `stop` is requested (by [`Bus::stop`] or
    /// by anyone else holding the token).
    pub fn with_stop(stop: Stop) -> Self {
        Bus {
            inner: Arc::default(),
            stop,
        }
    }

    /// Asks every waiter on the bus to return [`Wake::Stop`]: each wakes now.
    pub fn stop(&self) {
        self.stop.request();
    }

    /// Whether the bus's stop was requested.
    pub fn stopped(&self) -> bool {
        self.stop.requested()
    }

    fn publish<M: Clone + Send + 'static>(
        &self,
        service: Service,
        msg: M,
    ) -> Result<(), PortError> {
        let mut inner = self.inner.lock().map_err(|_| {
            PortError::IncompatibleType(format!("{}: bus poisoned", service.name()))
        })?;
        let slot = inner.slots.entry(service).or_default();
        for sub in &slot.subs {
            let sub = sub
                .downcast_ref::<Sub<M>>()
                .ok_or_else(|| PortError::IncompatibleType(service.name().into()))?;
            // A receiver that is gone is simply skipped, as in shared memory.
            if sub.tx.send(msg.clone()).is_ok() {
                let _ = sub.wake.try_send(());
            }
        }
        if service.history() > 0 {
            if slot.history.len() == service.history() {
                slot.history.pop_front();
            }
            slot.history.push_back(Box::new(msg));
        }
        Ok(())
    }

    fn subscribe<M: Clone + Send + 'static>(
        &self,
        service: Service,
        waiter: &InprocWaiter,
    ) -> Result<cb::Receiver<M>, PortError> {
        let (tx, rx) = cb::unbounded();
        let mut inner = self.inner.lock().map_err(|_| {
            PortError::IncompatibleType(format!("{}: bus poisoned", service.name()))
        })?;
        let slot = inner.slots.entry(service).or_default();
        for old in &slot.history {
            let old = old
                .downcast_ref::<M>()
                .ok_or_else(|| PortError::IncompatibleType(service.name().into()))?;
            let _ = tx.send(old.clone());
        }
        if !slot.history.is_empty() {
            let _ = waiter.tx.try_send(());
        }
        slot.subs.push(Box::new(Sub {
            tx,
            wake: waiter.tx.clone(),
        }));
        Ok(rx)
    }
}

/// Waits for notifications on the bus, and for its stop.
pub struct InprocWaiter {
    tx: cb::Sender<()>,
    rx: cb::Receiver<()>,
    stop: Stop,
    /// Whether this waiter has reported the stop: from then on it no longer selects on the
    /// token's channel, which stays disconnected and would end every wait at once; it
    /// sleeps as usual and says [`Wake::Stop`] when it wakes (as [`crate::ipc::IpcWaiter`]).
    stop_seen: bool,
}

impl Waiter for InprocWaiter {
    fn wait(&mut self, timeout: Duration) -> Result<Wake, PortError> {
        let woke = if self.stop_seen {
            self.rx.recv_timeout(timeout).is_ok()
        } else {
            cb::select! {
                recv(self.rx) -> m => m.is_ok(),
                recv(self.stop.closed()) -> _ => false,
                default(timeout) => false,
            }
        };
        while self.rx.try_recv().is_ok() {}
        Ok(self.stop.wake(woke, &mut self.stop_seen))
    }
}

/// Sends fixed-size messages on the bus.
pub struct InprocTx<M> {
    bus: Bus,
    service: Service,
    _m: std::marker::PhantomData<fn(M)>,
}

impl<M: Payload> Sender<M> for InprocTx<M> {
    fn send(&mut self, msg: &M) -> Result<(), PortError> {
        self.bus.publish(self.service, *msg)
    }
}

/// Receives fixed-size messages from the bus.
pub struct InprocRx<M> {
    rx: cb::Receiver<M>,
}

impl<M: Payload> Receiver<M> for InprocRx<M> {
    fn try_recv(&mut self) -> Result<Option<M>, PortError> {
        Ok(self.rx.try_recv().ok())
    }
}

/// A slice message on the bus.
#[derive(Debug, Clone)]
pub struct InprocSlice<H, T> {
    header: H,
    data: Arc<Vec<T>>,
}

impl<H, T> SliceSample<H, T> for InprocSlice<H, T> {
    fn header(&self) -> &H {
        &self.header
    }
    fn payload(&self) -> &[T] {
        &self.data
    }
}

/// Sends slices on the bus.
pub struct InprocSliceTx<H, T> {
    bus: Bus,
    service: Service,
    max_len: usize,
    _m: std::marker::PhantomData<fn(H, T)>,
}

impl<H: Payload, T: Element> SliceSender<H, T> for InprocSliceTx<H, T> {
    fn send_with<E, F: FnOnce(&mut H, &mut [T]) -> Result<(), E>>(
        &mut self,
        len: usize,
        fill: F,
    ) -> Result<Result<(), E>, PortError> {
        if len > self.max_len {
            return Err(PortError::Ipc {
                service: self.service.name().into(),
                op: "loan",
                message: format!("{len} elements exceed the maximum of {}", self.max_len),
            });
        }
        let mut header = H::default();
        let mut data = vec![T::default(); len];
        if let Err(e) = fill(&mut header, &mut data) {
            return Ok(Err(e));
        }
        self.bus.publish(
            self.service,
            InprocSlice {
                header,
                data: Arc::new(data),
            },
        )?;
        Ok(Ok(()))
    }
}

/// Receives slices from the bus.
pub struct InprocSliceRx<H, T> {
    rx: cb::Receiver<InprocSlice<H, T>>,
}

impl<H: Payload, T: Element> SliceReceiver<H, T> for InprocSliceRx<H, T> {
    type Sample = InprocSlice<H, T>;
    fn try_recv(&mut self) -> Result<Option<Self::Sample>, PortError> {
        Ok(self.rx.try_recv().ok())
    }
}

impl Transport for Bus {
    type Waiter = InprocWaiter;
    type Tx<M: Payload> = InprocTx<M>;
    type Rx<M: Payload> = InprocRx<M>;
    type SliceTx<H: Payload, T: Element> = InprocSliceTx<H, T>;
    type SliceRx<H: Payload, T: Element> = InprocSliceRx<H, T>;

    fn waiter(&mut self) -> Result<InprocWaiter, PortError> {
        let (tx, rx) = cb::bounded(1);
        Ok(InprocWaiter {
            tx,
            rx,
            stop: self.stop.clone(),
            stop_seen: false,
        })
    }

    fn sender<M: Payload>(&mut self, service: Service) -> Result<InprocTx<M>, PortError> {
        Ok(InprocTx {
            bus: self.clone(),
            service,
            _m: std::marker::PhantomData,
        })
    }

    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut InprocWaiter,
    ) -> Result<InprocRx<M>, PortError> {
        Ok(InprocRx {
            rx: self.subscribe::<M>(service, waiter)?,
        })
    }

    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<InprocSliceTx<H, T>, PortError> {
        Ok(InprocSliceTx {
            bus: self.clone(),
            service,
            max_len,
            _m: std::marker::PhantomData,
        })
    }

    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut InprocWaiter,
    ) -> Result<InprocSliceRx<H, T>, PortError> {
        Ok(InprocSliceRx {
            rx: self.subscribe::<InprocSlice<H, T>>(service, waiter)?,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::msg::CommandMsg;

    /// Longer than any wait should take: a watchdog, never the expected duration.
    const WATCHDOG: Duration = Duration::from_secs(60);

    /// A waiter of `bus` and a receiver of the commands attached to it.
    fn on_commands(bus: &mut Bus) -> (InprocWaiter, InprocRx<CommandMsg>) {
        let mut w = bus.waiter().unwrap();
        let rx = bus
            .receiver::<CommandMsg>(Service::Command, &mut w)
            .unwrap();
        (w, rx)
    }

    /// `n` waiters of `bus`, each waiting (under the watchdog) on a thread of its own; what
    /// each woke with.
    fn waiting(bus: &Bus, n: usize) -> Vec<std::thread::JoinHandle<Wake>> {
        (0..n)
            .map(|_| {
                let mut bus = bus.clone();
                let (mut w, _rx) = on_commands(&mut bus);
                std::thread::spawn(move || w.wait(WATCHDOG).unwrap())
            })
            .collect()
    }

    #[test]
    fn a_stop_wakes_every_waiter_of_the_bus() {
        let bus = Bus::new();
        let waiters = waiting(&bus, 3);
        bus.stop();
        for w in waiters {
            assert_eq!(w.join().unwrap(), Wake::Stop);
        }
    }

    #[test]
    fn a_request_of_the_token_stops_the_bus_made_with_it() {
        let stop = Stop::new();
        let bus = Bus::with_stop(stop.clone());
        let waiters = waiting(&bus, 2);
        stop.request();
        for w in waiters {
            assert_eq!(w.join().unwrap(), Wake::Stop);
        }
        assert!(bus.stopped());
    }

    #[test]
    fn a_waiter_made_after_the_stop_sees_it_at_once() {
        let mut bus = Bus::new();
        bus.stop();
        assert_eq!(bus.waiter().unwrap().wait(WATCHDOG).unwrap(), Wake::Stop);
    }

    #[test]
    fn after_the_stop_a_waiter_still_wakes_on_a_message_and_says_stop() {
        let mut bus = Bus::new();
        let (mut w, _rx) = on_commands(&mut bus);
        bus.stop();
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Stop);
        // It no longer returns at once on the stop (a loop that goes on waiting would spin);
        // a message still wakes it, and it still says why it should end.
        bus.sender::<CommandMsg>(Service::Command)
            .unwrap()
            .send(&CommandMsg::default())
            .unwrap();
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Stop);
    }

    #[test]
    fn a_bus_that_is_not_stopped_delivers_and_wakes_as_before() {
        let mut bus = Bus::new();
        let (mut w, mut rx) = on_commands(&mut bus);
        bus.sender::<CommandMsg>(Service::Command)
            .unwrap()
            .send(&CommandMsg::default())
            .unwrap();
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Ready);
        assert!(rx.try_recv().unwrap().is_some());
        assert_eq!(w.wait(Duration::from_millis(1)).unwrap(), Wake::Timeout);
    }
}
