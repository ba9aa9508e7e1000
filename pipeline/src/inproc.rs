//! The in-process transport: the same port traits over crossbeam channels, so any stage can
//! be driven in a unit test and the whole loop can run in one process.
//!
//! Semantics follow the iceoryx2 services: every receiver gets every message sent after it
//! subscribed, plus the service's history of what was sent before ([`Service::history`]); a
//! send wakes the receivers' waiters. Slices are shared between receivers through an `Arc`
//! (no copy). Unlike shared memory it has no limits: any number of publishers and
//! subscribers, and queues that grow (a bus lives in one process, for tests and the
//! deterministic loop).

use crate::port::{
    Element, Payload, PortError, Receiver, Sender, Service, SliceReceiver, SliceSample,
    SliceSender, Transport, Waiter, Wake,
};
use crossbeam_channel as cb;
use std::any::Any;
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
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
    wakers: Vec<cb::Sender<()>>,
}

/// The shared bus: clone it into every thread.
#[derive(Clone, Default)]
pub struct Bus {
    inner: Arc<Mutex<Inner>>,
    stop: Arc<AtomicBool>,
}

impl Bus {
    /// A new, empty bus.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks every waiter on the bus to return [`Wake::Stop`].
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Ok(inner) = self.inner.lock() {
            for w in &inner.wakers {
                let _ = w.try_send(());
            }
        }
    }

    /// Whether [`Bus::stop`] was called.
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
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

/// Waits for notifications on the bus.
pub struct InprocWaiter {
    tx: cb::Sender<()>,
    rx: cb::Receiver<()>,
    stop: Arc<AtomicBool>,
}

impl Waiter for InprocWaiter {
    fn wait(&mut self, timeout: Duration) -> Result<Wake, PortError> {
        if self.stop.load(Ordering::SeqCst) {
            return Ok(Wake::Stop);
        }
        let woke = self.rx.recv_timeout(timeout).is_ok();
        while self.rx.try_recv().is_ok() {}
        Ok(if self.stop.load(Ordering::SeqCst) {
            Wake::Stop
        } else if woke {
            Wake::Ready
        } else {
            Wake::Timeout
        })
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
        if let Ok(mut inner) = self.inner.lock() {
            inner.wakers.push(tx.clone());
        }
        Ok(InprocWaiter {
            tx,
            rx,
            stop: self.stop.clone(),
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
