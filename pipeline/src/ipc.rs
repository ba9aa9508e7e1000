//! The iceoryx2 transport: zero-copy shared memory between processes.
//!
//! Each [`Service`] is a publish-subscribe service (`<service_prefix>/<name>`) paired with an
//! event service (`<service_prefix>/<name>.event`): a sender publishes, then notifies; a
//! receiver's listener is attached to its [`IpcWaiter`], whose WaitSet sleeps until a
//! notification, a timeout or SIGTERM/SIGINT. Slices (frames, beliefs) are written straight
//! into the loaned sample and read in place by the receivers: never copied.
//!
//! Every data service keeps a history of one sample, so a stage that starts (or restarts)
//! late still receives the last message of its input.

use crate::config::IpcConfig;
use crate::port::{
    Element, Payload, PortError, Receiver, Sender, Service, SliceReceiver, SliceSample,
    SliceSender, Transport, Waiter, Wake,
};
use iceoryx2::node::NodeState;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::Duration;

/// Publishers a service admits (one stage; a restarted one may overlap its predecessor).
const MAX_PUBLISHERS: usize = 2;
/// Subscribers a service admits: the consumer stage, the supervisor, a restarted stage, a
/// tool such as `aod bench`.
const MAX_SUBSCRIBERS: usize = 4;
/// Per-subscriber queue for small messages.
const SMALL_BUFFER: usize = 16;
/// Per-subscriber queue for frames (each sample is a whole frame).
const FRAME_BUFFER: usize = 2;
/// Detections the detection service keeps for late subscribers: a restarted estimator
/// receives them all and replays them into a fresh filter (whose draws depend only on the
/// seed and the measurement count), which rebuilds the lost state exactly for runs of up to
/// this many steps.
pub const DETECTION_HISTORY: usize = 1024;

fn err(service: &str, op: &'static str, e: impl std::fmt::Debug) -> PortError {
    PortError::Ipc {
        service: service.to_string(),
        op,
        message: format!("{e:?}"),
    }
}

/// The iceoryx2 configuration for a pipeline's root path and prefix.
pub fn iceoryx_config(ipc: &IpcConfig) -> Result<Config, PortError> {
    let mut c = Config::default();
    let root = ipc.root.to_string_lossy();
    let mut root = root.to_string();
    if !root.ends_with('/') {
        root.push('/');
    }
    let path = Path::new(root.as_bytes()).map_err(|e| err("config", "ipc.root", e))?;
    c.global.set_root_path(&path);
    c.global.prefix =
        FileName::new(ipc.prefix.as_bytes()).map_err(|e| err("config", "ipc.prefix", e))?;
    Ok(c)
}

/// Removes what dead nodes of this configuration left behind; returns how many were cleaned.
pub fn cleanup_dead_nodes(ipc: &IpcConfig) -> Result<usize, PortError> {
    let config = iceoryx_config(ipc)?;
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(d) = state {
            dead.push(d);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("nodes", "list", e))?;
    let mut cleaned = 0;
    for d in dead {
        if d.try_remove_stale_resources().is_ok() {
            cleaned += 1;
        }
    }
    Ok(cleaned)
}

/// Counts the nodes of this configuration that are still alive.
pub fn alive_nodes(ipc: &IpcConfig) -> Result<usize, PortError> {
    let config = iceoryx_config(ipc)?;
    let mut alive = 0;
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("nodes", "list", e))?;
    Ok(alive)
}

/// One process's connection to the shared memory: its node and service settings.
pub struct Ipc {
    node: Node<ipc::Service>,
    service_prefix: String,
}

impl Ipc {
    /// Creates the process's node `name` under the pipeline's root and prefix, after removing
    /// the leftovers of dead nodes.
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
        })
    }

    fn names(&self, service: Service) -> Result<(String, ServiceName, ServiceName), PortError> {
        let full = format!("{}/{}", self.service_prefix, service.name());
        let data = ServiceName::new(&full).map_err(|e| err(&full, "service name", e))?;
        let event = ServiceName::new(&format!("{full}.event"))
            .map_err(|e| err(&full, "service name", e))?;
        Ok((full, data, event))
    }

    fn event(&self, name: &ServiceName, full: &str) -> Result<PortFactoryEvent, PortError> {
        self.node
            .service_builder(name)
            .event()
            .max_notifiers(if is_heartbeat(full) {
                8
            } else {
                MAX_PUBLISHERS
            })
            .max_listeners(MAX_SUBSCRIBERS)
            .open_or_create()
            .map_err(|e| err(full, "open event service", e))
    }

    /// A listener on the service's event, attached to `waiter`: what wakes a receiver.
    fn listen(
        &self,
        event: &ServiceName,
        full: &str,
        waiter: &mut IpcWaiter,
    ) -> Result<(), PortError> {
        let listener = self
            .event(event, full)?
            .listener_builder()
            .create()
            .map_err(|e| err(full, "create listener", e))?;
        waiter.listeners.push(listener);
        Ok(())
    }
}

type PortFactoryEvent = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn is_heartbeat(full: &str) -> bool {
    full.ends_with("/heartbeat")
}

/// Waits on the listeners of its receivers through a WaitSet.
pub struct IpcWaiter {
    waitset: WaitSet<ipc::Service>,
    listeners: Vec<Listener<ipc::Service>>,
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
        let mut guards = Vec::with_capacity(self.listeners.len());
        for l in &self.listeners {
            guards.push(
                self.waitset
                    .attach_notification(l)
                    .map_err(|e| err("waitset", "attach", e))?,
            );
        }
        let listeners = &self.listeners;
        let mut timeout = first;
        loop {
            let mut woke = false;
            let result = self
                .waitset
                .wait_and_process_once_with_timeout(
                    |_| {
                        woke = true;
                        for l in listeners {
                            // Drain, or the WaitSet would wake again at once.
                            let _ = l.try_wait(|_| {});
                        }
                        CallbackProgression::Continue
                    },
                    timeout,
                )
                .map_err(|e| err("waitset", "wait", e))?;
            let wake = wake_of(result, woke);
            match body(wake)? {
                Some(t) if wake != Wake::Stop => timeout = t,
                _ => break,
            }
        }
        drop(guards);
        Ok(())
    }
}

fn wake_of(result: WaitSetRunResult, woke: bool) -> Wake {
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
        // SAFETY: the payload is `n` elements of `T` in this process's mapping of the
        // publisher's data segment, exclusively ours while loaned. Its bytes are always
        // initialised: the segment is a shared-memory object the OS hands out zero-filled,
        // and afterwards it only ever holds values written through this function. `T` is
        // an `Element` (u8, f64), for which every bit pattern is a valid value.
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
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| err("waitset", "create", e))?;
        Ok(IpcWaiter {
            waitset,
            listeners: Vec::new(),
        })
    }

    fn sender<M: Payload>(&mut self, service: Service) -> Result<IpcTx<M>, PortError> {
        let (full, data, event) = self.names(service)?;
        let svc = self.pubsub::<M>(&data, &full, service)?;
        let publisher = svc
            .publisher_builder()
            .create()
            .map_err(|e| err(&full, "create publisher", e))?;
        let notifier = self
            .event(&event, &full)?
            .notifier_builder()
            .create()
            .map_err(|e| err(&full, "create notifier", e))?;
        Ok(IpcTx {
            name: full,
            publisher,
            notifier,
        })
    }

    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut IpcWaiter,
    ) -> Result<IpcRx<M>, PortError> {
        let (full, data, event) = self.names(service)?;
        let svc = self.pubsub::<M>(&data, &full, service)?;
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(buffer_of(service))
            .create()
            .map_err(|e| err(&full, "create subscriber", e))?;
        self.listen(&event, &full, waiter)?;
        Ok(IpcRx {
            name: full,
            subscriber,
        })
    }

    fn quiet_receiver<M: Payload>(
        &mut self,
        service: Service,
        _waiter: &mut IpcWaiter,
    ) -> Result<IpcRx<M>, PortError> {
        let (full, data, _) = self.names(service)?;
        let subscriber = self
            .pubsub::<M>(&data, &full, service)?
            .subscriber_builder()
            .buffer_size(buffer_of(service))
            .create()
            .map_err(|e| err(&full, "create subscriber", e))?;
        Ok(IpcRx {
            name: full,
            subscriber,
        })
    }

    fn quiet_slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        _waiter: &mut IpcWaiter,
    ) -> Result<IpcSliceRx<H, T>, PortError> {
        let (full, data, _) = self.names(service)?;
        let subscriber = self
            .slice_pubsub::<H, T>(&data, &full, service)?
            .subscriber_builder()
            .buffer_size(buffer_of(service))
            .create()
            .map_err(|e| err(&full, "create subscriber", e))?;
        Ok(IpcSliceRx {
            name: full,
            subscriber,
        })
    }

    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<IpcSliceTx<H, T>, PortError> {
        let (full, data, event) = self.names(service)?;
        let svc = self.slice_pubsub::<H, T>(&data, &full, service)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| err(&full, "create publisher", e))?;
        let notifier = self
            .event(&event, &full)?
            .notifier_builder()
            .create()
            .map_err(|e| err(&full, "create notifier", e))?;
        Ok(IpcSliceTx {
            name: full,
            publisher,
            notifier,
        })
    }

    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut IpcWaiter,
    ) -> Result<IpcSliceRx<H, T>, PortError> {
        let (full, data, event) = self.names(service)?;
        let svc = self.slice_pubsub::<H, T>(&data, &full, service)?;
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(buffer_of(service))
            .create()
            .map_err(|e| err(&full, "create subscriber", e))?;
        self.listen(&event, &full, waiter)?;
        Ok(IpcSliceRx {
            name: full,
            subscriber,
        })
    }
}

fn buffer_of(service: Service) -> usize {
    match service {
        Service::Frame => FRAME_BUFFER,
        Service::Detection => DETECTION_HISTORY,
        _ => SMALL_BUFFER,
    }
}

type PubSub<P, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, P, H>;

impl Ipc {
    fn pubsub<M: Payload>(
        &self,
        name: &ServiceName,
        full: &str,
        service: Service,
    ) -> Result<PubSub<M, ()>, PortError> {
        let heartbeat = is_heartbeat(full);
        let history = match service {
            Service::Heartbeat => 0,
            Service::Detection => DETECTION_HISTORY,
            _ => 1,
        };
        self.node
            .service_builder(name)
            .publish_subscribe::<M>()
            .max_publishers(if heartbeat { 8 } else { MAX_PUBLISHERS })
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(buffer_of(service))
            .history_size(history)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(full, "open service", e))
    }

    fn slice_pubsub<H: Payload, T: Element>(
        &self,
        name: &ServiceName,
        full: &str,
        service: Service,
    ) -> Result<PubSub<[T], H>, PortError> {
        self.node
            .service_builder(name)
            .publish_subscribe::<[T]>()
            .user_header::<H>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(buffer_of(service))
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(full, "open service", e))
    }
}

/// After a run: when no node of this configuration is alive any more, removes the dead
/// nodes' leftovers and iceoryx2's per-domain management segment (the one file iceoryx2
/// keeps in `/dev/shm` after every process has gone), so nothing of the run stays behind.
/// Returns whether the domain is now clean.
pub fn remove_domain_leftovers(ipc: &IpcConfig) -> Result<bool, PortError> {
    cleanup_dead_nodes(ipc)?;
    if alive_nodes(ipc)? > 0 {
        return Ok(false);
    }
    let config = iceoryx_config(ipc)?;
    #[allow(unsafe_code)]
    // SAFETY: iceoryx2 requires that no process uses the domain (root + prefix) while its
    // management segment is removed; we checked that no node of the domain is alive. A
    // domain is one pipeline's own (the config's prefix), so no unrelated user shares it.
    let removed = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) };
    removed.map_err(|e| err("domain", "remove management segment", e))?;
    let unfinished = remove_unfinished_segments(std::path::Path::new(SHM_DIR), &ipc.prefix);
    if unfinished > 0 {
        tracing::warn!(
            "removed {unfinished} shared-memory segment(s) left unfinished by a killed process"
        );
    }
    Ok(true)
}

/// Where POSIX shared memory lives on Linux.
const SHM_DIR: &str = "/dev/shm";

/// Removes the domain's segments in `dir` whose creation a killed process did not finish:
/// iceoryx2 creates a segment write-only and makes it readable once it is initialised, and no
/// node owns one left write-only. Only names of the form `<prefix><40 hex digits>[_.]…` count,
/// so a domain whose prefix extends this one is never touched. Call it only when no node of
/// the domain is alive. Returns how many were removed.
fn remove_unfinished_segments(dir: &std::path::Path, prefix: &str) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let ours = |name: &str| {
        name.strip_prefix(prefix).is_some_and(|rest| {
            let b = rest.as_bytes();
            b.len() > 40
                && b[..40].iter().all(u8::is_ascii_hexdigit)
                && matches!(b[40], b'_' | b'.')
        })
    };
    remove_files_where(dir, |name, meta| {
        ours(name) && meta.permissions().mode() & 0o777 == 0o200
    })
    .len()
}

/// Removes the files directly in `dir` for which `doomed(name, metadata)` holds; returns the
/// names removed (none when `dir` cannot be read).
pub(crate) fn remove_files_where(
    dir: &std::path::Path,
    doomed: impl Fn(&str, &std::fs::Metadata) -> bool,
) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for e in entries.filter_map(|e| e.ok()) {
        let name = e.file_name().to_string_lossy().into_owned();
        let Ok(meta) = e.metadata() else { continue };
        if doomed(&name, &meta) && std::fs::remove_file(e.path()).is_ok() {
            removed.push(name);
        }
    }
    removed
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn only_the_domains_unfinished_segments_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let hash = "33c1ac61b54bf6edd0a0a8390f0c2fd7cf74d745";
        let make = |name: &str, mode: u32| {
            let p = dir.path().join(name);
            std::fs::write(&p, b"x").unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            p
        };
        let unfinished = make(&format!("dom_{hash}_1.event_mgmt"), 0o200);
        let finished = make(&format!("dom_{hash}_2.event_mgmt"), 0o600);
        let other_domain = make(&format!("dom_x_{hash}_3.event_mgmt"), 0o200);
        let not_a_segment = make("dom_notes", 0o200);
        assert_eq!(remove_unfinished_segments(dir.path(), "dom_"), 1);
        assert!(!unfinished.exists());
        assert!(finished.exists() && other_domain.exists() && not_a_segment.exists());
        assert_eq!(
            remove_unfinished_segments(&dir.path().join("missing"), "dom_"),
            0
        );
    }
}
