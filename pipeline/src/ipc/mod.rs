//! The iceoryx2 transport: zero-copy shared memory between processes.
//!
//! Each [`Service`] is a publish-subscribe service (`<service_prefix>/<name>`) paired with an
//! event service (`<service_prefix>/<name>.event`): a sender publishes, then notifies; a
//! receiver's listener is attached to its [`IpcWaiter`], whose WaitSet sleeps until a
//! notification, a timeout or a stop: the process's [`Stop`] token (whose descriptor every
//! WaitSet of the process has attached, so one request wakes them all at once) or, where no
//! signal thread takes them ([`crate::stop::on_termination_signals`]), SIGTERM/SIGINT
//! through iceoryx2's own handler. Slices (frames, beliefs) are written straight
//! into the loaned sample and read in place by the receivers: never copied.
//!
//! What each service keeps and admits ([`Service::history`], [`Service::buffer`],
//! [`Service::max_publishers`], [`Service::max_subscribers`]) is set on the iceoryx2 service
//! from [`crate::port::Service`]: a stage that starts (or restarts) late still receives the
//! last message of its input, and a restarted estimator the whole detection history.
//!
//! [`cleanup`] removes what killed processes leave behind in the domain.

use crate::config::IpcConfig;
use crate::port::{
    Element, Payload, PortError, Receiver, Sender, Service, SliceReceiver, SliceSample,
    SliceSender, Transport, Waiter, Wake,
};
use crate::stop::{Stop, StopFd};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;
use std::fmt::Debug;
use std::time::Duration;

pub mod cleanup;

/// The old path of [`cleanup::remove_domain_leftovers`], for callers outside this module's
/// change (`bench`, `tests/e2e/run_mock.rs`) until they name `ipc::cleanup`.
#[doc(no_inline)]
pub use cleanup::remove_domain_leftovers;

fn err(service: &str, op: &'static str, e: impl std::fmt::Debug) -> PortError {
    PortError::Ipc {
        service: service.to_string(),
        op,
        message: format!("{e:?}"),
    }
}

/// The iceoryx2 configuration for a pipeline's root path and prefix; the first one a process
/// makes also sets iceoryx2's global configuration (see [`install_fallback_config`]).
pub fn iceoryx_config(ipc: &IpcConfig) -> Result<Config, PortError> {
    let c = config_at(&ipc.root, &ipc.prefix)?;
    install_fallback_config(&c, &ipc.root);
    Ok(c)
}

/// The default iceoryx2 configuration with root path `root` and prefix `prefix`.
fn config_at(root: &std::path::Path, prefix: &str) -> Result<Config, PortError> {
    let mut c = Config::default();
    let mut root = root.to_string_lossy().to_string();
    if !root.ends_with('/') {
        root.push('/');
    }
    let path = Path::new(root.as_bytes()).map_err(|e| err("config", "ipc.root", e))?;
    c.global.set_root_path(&path);
    c.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| err("config", "ipc.prefix", e))?;
    Ok(c)
}

/// The directory under a pipeline's root that iceoryx2's global configuration points at.
pub const FALLBACK_DIR: &str = ".iceoryx2-fallback";

/// Gives iceoryx2 its process-wide configuration explicitly, once per process, before any node
/// exists. iceoryx2 uses it only where it is handed none: cleaning up a dead node whose details
/// it cannot read. Left unset, that fallback searched for config files and warned on every
/// stage restart that it found none (124 times in a 40-kill soak), then cleaned up under
/// iceoryx2's default root, where nothing of the pipeline is, so it did nothing. It is set to
/// the pipeline's configuration rooted in an empty directory of its own, [`FALLBACK_DIR`]:
/// still nothing to clean up, and no warning. (Rooted at the pipeline's own root, the fallback
/// cleaned up for real and could wait forever opening a connection its dead creator had left
/// half-made: a soak's supervisor hung there.) iceoryx2 takes a global configuration only from
/// a file: the config is written to a private file under the root, loaded and removed.
fn install_fallback_config(config: &Config, root: &std::path::Path) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let prefix = String::from_utf8_lossy(config.global.prefix.as_bytes()).into_owned();
        let text = config_at(&root.join(FALLBACK_DIR), &prefix)
            .map_err(|e| e.to_string())
            .and_then(|c| toml::to_string(&c).map_err(|e| e.to_string()));
        let text = match text {
            Ok(t) => t,
            Err(e) => {
                tracing::warn!("iceoryx2's fallback configuration: {e}");
                return;
            }
        };
        let file = root.join(format!(".aod-iceoryx2-{}.toml", std::process::id()));
        let written = std::fs::create_dir_all(root).and_then(|()| std::fs::write(&file, text));
        if let Err(e) = written {
            tracing::warn!(
                "cannot write iceoryx2's configuration {}: {e}",
                file.display()
            );
            return;
        }
        match FilePath::new(file.as_os_str().as_encoded_bytes()) {
            Ok(path) => {
                if let Err(e) = Config::setup_global_config_from_file(&path) {
                    tracing::warn!("iceoryx2 did not take its configuration: {e:?}");
                }
            }
            Err(e) => tracing::warn!("{}: not a file path for iceoryx2: {e:?}", file.display()),
        }
        let _ = std::fs::remove_file(&file);
    });
}

/// A service's names: `<service_prefix>/<name>` (for errors), its data and its event service.
struct Names {
    full: String,
    data: ServiceName,
    event: ServiceName,
}

type PortFactoryEvent = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;
type PubSub<P, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, P, H>;
type PubSubBuilder<P, H> =
    iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>;

/// Sets what [`Service`] says a publish-subscribe service keeps and admits (for fixed-size
/// and slice payloads alike; opening differs between them).
fn limits<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    builder: PubSubBuilder<P, H>,
    service: Service,
) -> PubSubBuilder<P, H> {
    builder
        .max_publishers(service.max_publishers())
        .max_subscribers(service.max_subscribers())
        .subscriber_max_buffer_size(service.buffer())
        .history_size(service.history())
        .enable_safe_overflow(true)
}

/// A subscriber of `svc` with the service's queue.
fn subscriber<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    svc: &PubSub<P, H>,
    n: &Names,
    service: Service,
) -> Result<Subscriber<ipc::Service, P, H>, PortError> {
    svc.subscriber_builder()
        .buffer_size(service.buffer())
        .create()
        .map_err(|e| err(&n.full, "create subscriber", e))
}

/// A WaitSet whose wait ends on SIGTERM/SIGINT: what [`IpcWaiter`] and the socket
/// transport's waiter sleep in.
pub(crate) fn waitset() -> Result<WaitSet<ipc::Service>, PortError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| err("waitset", "create", e))
}

/// One process's connection to the shared memory: its node, service settings and the stop
/// token its waiters wake on.
pub struct Ipc {
    node: Node<ipc::Service>,
    service_prefix: String,
    stop: Stop,
}

impl Ipc {
    /// Creates the process's node `name` under the pipeline's root and prefix, after removing
    /// the leftovers of dead nodes. Its waiters stop on a token of their own (and on
    /// SIGTERM/SIGINT through iceoryx2's handler) unless [`Ipc::stopped_by`] hands it one.
    pub fn new(ipc: &IpcConfig, name: &str) -> Result<Self, PortError> {
        let config = iceoryx_config(ipc)?;
        let node_name = NodeName::new(name).map_err(|e| err(name, "node name", e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<ipc::Service>()
            .map_err(|e| err(name, "create node", e))?;
        let _ = node.try_cleanup_dead_nodes();
        Ok(Ipc {
            node,
            service_prefix: ipc.service_prefix.clone(),
            stop: Stop::new(),
        })
    }

    /// The same connection, whose waiters (made from now on) wake with [`Wake::Stop`] as soon
    /// as `stop` is requested, from any thread.
    pub fn stopped_by(mut self, stop: Stop) -> Self {
        self.stop = stop;
        self
    }

    fn names(&self, service: Service) -> Result<Names, PortError> {
        let full = service.path(&self.service_prefix);
        let data = ServiceName::new(&full).map_err(|e| err(&full, "service name", e))?;
        let event = ServiceName::new(&format!("{full}.event"))
            .map_err(|e| err(&full, "service name", e))?;
        Ok(Names { full, data, event })
    }

    /// The service's event service: one notifier per publisher, one listener per subscriber.
    fn event(&self, n: &Names, service: Service) -> Result<PortFactoryEvent, PortError> {
        self.node
            .service_builder(&n.event)
            .event()
            .max_notifiers(service.max_publishers())
            .max_listeners(service.max_subscribers())
            .open_or_create()
            .map_err(|e| err(&n.full, "open event service", e))
    }

    /// What a sender notifies after each publish.
    fn notifier(&self, n: &Names, service: Service) -> Result<Notifier<ipc::Service>, PortError> {
        self.event(n, service)?
            .notifier_builder()
            .create()
            .map_err(|e| err(&n.full, "create notifier", e))
    }

    /// A listener on the service's event, attached to `waiter`: what wakes a receiver.
    fn listen(&self, service: Service, waiter: &mut IpcWaiter) -> Result<(), PortError> {
        let n = self.names(service)?;
        let listener = self
            .event(&n, service)?
            .listener_builder()
            .create()
            .map_err(|e| err(&n.full, "create listener", e))?;
        waiter.listeners.push(listener);
        Ok(())
    }

    fn pubsub<M: Payload>(&self, n: &Names, service: Service) -> Result<PubSub<M, ()>, PortError> {
        limits(
            self.node.service_builder(&n.data).publish_subscribe::<M>(),
            service,
        )
        .open_or_create()
        .map_err(|e| err(&n.full, "open service", e))
    }

    fn slice_pubsub<H: Payload, T: Element>(
        &self,
        n: &Names,
        service: Service,
    ) -> Result<PubSub<[T], H>, PortError> {
        limits(
            self.node
                .service_builder(&n.data)
                .publish_subscribe::<[T]>()
                .user_header::<H>(),
            service,
        )
        .open_or_create()
        .map_err(|e| err(&n.full, "open service", e))
    }
}

/// Waits on the listeners of its receivers, and on its stop token, through a WaitSet.
pub struct IpcWaiter {
    waitset: WaitSet<ipc::Service>,
    listeners: Vec<Listener<ipc::Service>>,
    stop: Stop,
    /// The token's descriptor, attached to the WaitSet until this waiter has reported the
    /// stop once: it stays readable, so a wait after that (the supervisor's while its stages
    /// exit) would return at once again and again; it sleeps as usual instead and says
    /// [`Wake::Stop`] when it wakes.
    stop_fd: StopFd,
    stop_seen: bool,
}

impl Waiter for IpcWaiter {
    fn wait(&mut self, timeout: Duration) -> Result<Wake, PortError> {
        // One turn of `run`: attach, wait once, detach.
        let mut wake = Wake::Timeout;
        self.run(timeout, &mut |w| {
            wake = w;
            Ok(None)
        })?;
        Ok(wake)
    }

    /// Attaches the listeners once for the whole loop (no attach/detach per wake).
    fn run(
        &mut self,
        first: Duration,
        body: &mut dyn FnMut(Wake) -> Result<Option<Duration>, PortError>,
    ) -> Result<(), PortError> {
        let mut guards = Vec::with_capacity(self.listeners.len() + 1);
        for l in &self.listeners {
            guards.push(
                self.waitset
                    .attach_notification(l)
                    .map_err(|e| err("waitset", "attach", e))?,
            );
        }
        let stop_guard = if self.stop_seen {
            None
        } else {
            Some(
                self.waitset
                    .attach_notification(&self.stop_fd)
                    .map_err(|e| err("waitset", "attach the stop", e))?,
            )
        };
        let mut timeout = first;
        loop {
            let (mut result, mut woke) = wait_once(&self.waitset, &self.listeners, timeout)?;
            if matches!(result, WaitSetRunResult::Interrupt) {
                // An interrupted wait (EINTR) is no stop by itself: any signal with a handler
                // interrupts it (iceoryx2 installs one for SIGCONT, SIGURG, SIGPROF and more,
                // and a tracer attaching interrupts it too: a run ended "interrupted" when
                // strace attached to its supervisor). A second look, at once, starts with
                // iceoryx2's check of its SIGTERM/SIGINT flag.
                let (again, more) = wait_once(&self.waitset, &self.listeners, Duration::ZERO)?;
                result = again;
                woke |= more;
            }
            if matches!(result, WaitSetRunResult::TerminationRequest) {
                // iceoryx2's handler took SIGTERM/SIGINT (no signal thread in this process):
                // its flag is gone once read, so the request goes to the token, for every
                // other waiter of the process too.
                self.stop.request();
            }
            let wake = self.stop.wake(woke, &mut self.stop_seen);
            match body(wake)? {
                Some(t) if wake != Wake::Stop => timeout = t,
                _ => break,
            }
        }
        drop(stop_guard);
        drop(guards);
        Ok(())
    }
}

/// One wait of `waitset`, at most `timeout`: its result, and whether a listener woke it
/// (drained: each listener's notifications are read, or the WaitSet would wake again at once).
fn wait_once(
    waitset: &WaitSet<ipc::Service>,
    listeners: &[Listener<ipc::Service>],
    timeout: Duration,
) -> Result<(WaitSetRunResult, bool), PortError> {
    let mut woke = false;
    let result = waitset
        .wait_and_process_once_with_timeout(
            |_| {
                woke = true;
                for l in listeners {
                    let _ = l.try_wait(|_| {});
                }
                CallbackProgression::Continue
            },
            timeout,
        )
        .map_err(|e| err("waitset", "wait", e))?;
    Ok((result, woke))
}

/// Why a WaitSet's wait returned: a stop request, a notification (`woke`), or the timeout.
pub(crate) fn wake_of(result: WaitSetRunResult, woke: bool) -> Wake {
    match result {
        WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Wake::Stop,
        _ if woke => Wake::Ready,
        _ => Wake::Timeout,
    }
}

/// Sends fixed-size messages: a publisher and its notifier.
pub struct IpcTx<M: Payload> {
    name: String,
    publisher: Publisher<ipc::Service, M, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<M: Payload> Sender<M> for IpcTx<M> {
    fn send(&mut self, msg: &M) -> Result<(), PortError> {
        self.publisher
            .send_copy(*msg)
            .map_err(|e| err(&self.name, "send", e))?;
        self.notifier
            .notify()
            .map_err(|e| err(&self.name, "notify", e))?;
        Ok(())
    }

    fn refresh(&mut self) {
        let _ = self.publisher.update_connections();
    }
}

/// Receives fixed-size messages.
pub struct IpcRx<M: Payload> {
    name: String,
    subscriber: Subscriber<ipc::Service, M, ()>,
}

impl<M: Payload> Receiver<M> for IpcRx<M> {
    fn try_recv(&mut self) -> Result<Option<M>, PortError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| err(&self.name, "receive", e))?;
        Ok(sample.map(|s| *s.payload()))
    }
}

/// Sends slices, written in place into the loaned sample.
pub struct IpcSliceTx<H: Payload, T: Element> {
    name: String,
    publisher: Publisher<ipc::Service, [T], H>,
    notifier: Notifier<ipc::Service>,
}

impl<H: Payload, T: Element> SliceSender<H, T> for IpcSliceTx<H, T> {
    fn send_with<E, F: FnOnce(&mut H, &mut [T]) -> Result<(), E>>(
        &mut self,
        len: usize,
        fill: F,
    ) -> Result<Result<(), E>, PortError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| err(&self.name, "loan", e))?;
        *sample.user_header_mut() = H::default();
        let uninit = sample.payload_mut();
        let ptr = uninit.as_mut_ptr().cast::<T>();
        let n = uninit.len();
        #[allow(unsafe_code)]
        // SAFETY: the payload is `n` elements of `T` (`loan_slice_uninit` sized and aligned
        // it for `[T]`) in this process's mapping of the publisher's data segment, exclusively
        // ours while loaned. Its bytes are always initialised: the segment is a shared-memory
        // object the OS hands out zero-filled, and afterwards it only ever holds whole
        // elements written through this function. `T` is an `Element`, hence
        // `bytemuck::Pod`: every bit pattern of those bytes is a valid `T`.
        let payload: &mut [T] = unsafe { std::slice::from_raw_parts_mut(ptr, n) };
        let mut header = H::default();
        if let Err(e) = fill(&mut header, payload) {
            return Ok(Err(e));
        }
        *sample.user_header_mut() = header;
        #[allow(unsafe_code)]
        // SAFETY: every element was initialised (see above) and written by `fill`.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| err(&self.name, "send", e))?;
        self.notifier
            .notify()
            .map_err(|e| err(&self.name, "notify", e))?;
        Ok(Ok(()))
    }

    fn refresh(&mut self) {
        let _ = self.publisher.update_connections();
    }
}

/// A received slice, read in place in shared memory.
pub struct IpcSlice<H: Payload, T: Element>(Sample<ipc::Service, [T], H>);

impl<H: Payload, T: Element> SliceSample<H, T> for IpcSlice<H, T> {
    fn header(&self) -> &H {
        self.0.user_header()
    }
    fn payload(&self) -> &[T] {
        self.0.payload()
    }
}

/// Receives slices.
pub struct IpcSliceRx<H: Payload, T: Element> {
    name: String,
    subscriber: Subscriber<ipc::Service, [T], H>,
}

impl<H: Payload, T: Element> SliceReceiver<H, T> for IpcSliceRx<H, T> {
    type Sample = IpcSlice<H, T>;
    fn try_recv(&mut self) -> Result<Option<IpcSlice<H, T>>, PortError> {
        let s = self
            .subscriber
            .receive()
            .map_err(|e| err(&self.name, "receive", e))?;
        Ok(s.map(IpcSlice))
    }
}

impl Transport for Ipc {
    type Waiter = IpcWaiter;
    type Tx<M: Payload> = IpcTx<M>;
    type Rx<M: Payload> = IpcRx<M>;
    type SliceTx<H: Payload, T: Element> = IpcSliceTx<H, T>;
    type SliceRx<H: Payload, T: Element> = IpcSliceRx<H, T>;

    fn waiter(&mut self) -> Result<IpcWaiter, PortError> {
        Ok(IpcWaiter {
            waitset: waitset()?,
            listeners: Vec::new(),
            stop_fd: self
                .stop
                .descriptor()
                .map_err(|e| err("waitset", "stop descriptor", e))?,
            stop: self.stop.clone(),
            stop_seen: false,
        })
    }

    fn sender<M: Payload>(&mut self, service: Service) -> Result<IpcTx<M>, PortError> {
        let n = self.names(service)?;
        let publisher = self
            .pubsub::<M>(&n, service)?
            .publisher_builder()
            .create()
            .map_err(|e| err(&n.full, "create publisher", e))?;
        Ok(IpcTx {
            notifier: self.notifier(&n, service)?,
            name: n.full,
            publisher,
        })
    }

    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut IpcWaiter,
    ) -> Result<IpcRx<M>, PortError> {
        let rx = self.quiet_receiver(service, waiter)?;
        self.listen(service, waiter)?;
        Ok(rx)
    }

    /// A subscriber without a listener: nothing it receives wakes the waiter.
    fn quiet_receiver<M: Payload>(
        &mut self,
        service: Service,
        _waiter: &mut IpcWaiter,
    ) -> Result<IpcRx<M>, PortError> {
        let n = self.names(service)?;
        let subscriber = subscriber(&self.pubsub::<M>(&n, service)?, &n, service)?;
        Ok(IpcRx {
            name: n.full,
            subscriber,
        })
    }

    fn quiet_slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        _waiter: &mut IpcWaiter,
    ) -> Result<IpcSliceRx<H, T>, PortError> {
        let n = self.names(service)?;
        let subscriber = subscriber(&self.slice_pubsub::<H, T>(&n, service)?, &n, service)?;
        Ok(IpcSliceRx {
            name: n.full,
            subscriber,
        })
    }

    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<IpcSliceTx<H, T>, PortError> {
        let n = self.names(service)?;
        let publisher = self
            .slice_pubsub::<H, T>(&n, service)?
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| err(&n.full, "create publisher", e))?;
        Ok(IpcSliceTx {
            notifier: self.notifier(&n, service)?,
            name: n.full,
            publisher,
        })
    }

    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut IpcWaiter,
    ) -> Result<IpcSliceRx<H, T>, PortError> {
        let rx = self.quiet_slice_receiver(service, waiter)?;
        self.listen(service, waiter)?;
        Ok(rx)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::msg::CommandMsg;

    /// Longer than any wait should take: a watchdog, never the expected duration.
    const WATCHDOG: Duration = Duration::from_secs(60);

    /// A test's own iceoryx2 domain, removed with it.
    struct Domain {
        _dir: tempfile::TempDir,
        cfg: IpcConfig,
    }

    impl Domain {
        fn new(name: &str) -> Self {
            let dir = tempfile::tempdir().unwrap();
            let cfg = IpcConfig {
                root: dir.path().join("iox"),
                prefix: format!("u{}{name}_", std::process::id()),
                ..IpcConfig::default()
            };
            Domain { _dir: dir, cfg }
        }

        fn ipc(&self, node: &str, stop: &Stop) -> Ipc {
            Ipc::new(&self.cfg, node).unwrap().stopped_by(stop.clone())
        }
    }

    impl Drop for Domain {
        fn drop(&mut self) {
            let _ = cleanup::remove_domain_leftovers(&self.cfg);
        }
    }

    /// A waiter of `ipc` and a receiver of the commands attached to it.
    fn on_commands(ipc: &mut Ipc) -> (IpcWaiter, IpcRx<CommandMsg>) {
        let mut w = ipc.waiter().unwrap();
        let rx = ipc
            .receiver::<CommandMsg>(Service::Command, &mut w)
            .unwrap();
        (w, rx)
    }

    #[test]
    fn a_request_wakes_the_waitset_of_every_thread() {
        let d = Domain::new("every");
        let stop = Stop::new();
        let (ready_tx, ready) = crossbeam_channel::unbounded();
        let threads: Vec<_> = (0..3)
            .map(|i| {
                let (cfg, stop, ready) = (d.cfg.clone(), stop.clone(), ready_tx.clone());
                std::thread::spawn(move || {
                    // iceoryx2's nodes and WaitSets stay in the thread that made them.
                    let mut ipc = Ipc::new(&cfg, &format!("t{i}")).unwrap().stopped_by(stop);
                    let (mut w, _rx) = on_commands(&mut ipc);
                    ready.send(()).unwrap();
                    w.wait(WATCHDOG).unwrap()
                })
            })
            .collect();
        for _ in 0..3 {
            ready.recv_timeout(WATCHDOG).unwrap();
        }
        stop.request();
        for t in threads {
            assert_eq!(t.join().unwrap(), Wake::Stop);
        }
    }

    #[test]
    fn a_waiter_with_a_stop_token_still_sees_its_messages() {
        let d = Domain::new("msgs");
        let mut ipc = d.ipc("m", &Stop::new());
        let (mut w, mut rx) = on_commands(&mut ipc);
        let mut tx = ipc.sender::<CommandMsg>(Service::Command).unwrap();
        let sent = CommandMsg {
            row: 3,
            ..CommandMsg::default()
        };
        tx.send(&sent).unwrap();
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Ready);
        assert_eq!(rx.try_recv().unwrap().map(|m| m.row), Some(3));
        assert_eq!(w.wait(Duration::from_millis(1)).unwrap(), Wake::Timeout);
    }

    #[test]
    fn a_waiter_made_after_the_request_sees_it_at_once() {
        let d = Domain::new("late");
        let stop = Stop::new();
        stop.request();
        let mut ipc = d.ipc("l", &stop);
        let (mut w, _rx) = on_commands(&mut ipc);
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Stop);
    }

    #[test]
    fn after_the_stop_a_waiter_still_wakes_on_a_message_and_says_stop() {
        let d = Domain::new("after");
        let stop = Stop::new();
        let mut ipc = d.ipc("a", &stop);
        let (mut w, _rx) = on_commands(&mut ipc);
        stop.request();
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Stop);
        // The stop's descriptor is no longer attached (it would end every wait at once); a
        // message still wakes the waiter, which still says why it should end.
        let mut tx = ipc.sender::<CommandMsg>(Service::Command).unwrap();
        tx.send(&CommandMsg::default()).unwrap();
        assert_eq!(w.wait(WATCHDOG).unwrap(), Wake::Stop);
    }

    #[test]
    fn a_run_ends_at_the_request_with_one_stop() {
        let d = Domain::new("run");
        let stop = Stop::new();
        let mut ipc = d.ipc("r", &stop);
        let (mut w, _rx) = on_commands(&mut ipc);
        let asker = stop.clone();
        let t = std::thread::spawn(move || asker.request());
        let mut wakes = Vec::new();
        w.run(WATCHDOG, &mut |wake| {
            wakes.push(wake);
            Ok(Some(WATCHDOG))
        })
        .unwrap();
        t.join().unwrap();
        assert_eq!(wakes.last(), Some(&Wake::Stop));
        assert_eq!(wakes.iter().filter(|&&w| w == Wake::Stop).count(), 1);
    }
}
