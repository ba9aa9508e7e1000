//! One stop request that reaches every waiter of a process at once.
//!
//! A [`Stop`] is a token; its clones share one request. A transport is handed the token
//! ([`crate::ipc::Ipc::stopped_by`], [`crate::inproc::Bus::with_stop`]) and every waiter it
//! makes wakes the moment [`Stop::request`] is called, from whichever thread: an iceoryx2
//! WaitSet has the token's socket attached (one byte is written into it on the request and
//! never read, so it stays readable for every WaitSet, however late it waits), an in-process
//! waiter selects on the token's channel (disconnected on the request). So the five stage
//! threads and the listener of `aod run --in-process`, or a stage process's loop, all see
//! [`Wake::Stop`] at once, not at their next timeout.
//!
//! [`on_termination_signals`] turns SIGTERM and SIGINT into a request: it blocks them in the
//! calling thread, and so in every thread started from it afterwards (a new thread inherits
//! the mask), and takes them in one thread of its own (`sigwait`). Without it a signal runs
//! iceoryx2's handler on whichever thread it lands on, which only sets a process-wide flag
//! that the first WaitSet to look consumes: a WaitSet in another thread saw it at its next
//! timeout (the heartbeat period), the in-process stages never (the default action ended the
//! process, with no summary).
//!
//! ```
//! use aod_pipeline::inproc::Bus;
//! use aod_pipeline::port::{Transport, Waiter, Wake};
//! use aod_pipeline::stop::Stop;
//! use std::time::Duration;
//! let stop = Stop::new();
//! let mut bus = Bus::with_stop(stop.clone());
//! let mut waiter = bus.waiter()?;
//! let asker = std::thread::spawn(move || stop.request());
//! // The watchdog's timeout, not the expected wait: the request ends the wait.
//! assert_eq!(waiter.wait(Duration::from_secs(60))?, Wake::Stop);
//! asker.join().ok();
//! # Ok::<(), aod_pipeline::port::PortError>(())
//! ```

use crate::port::Wake;
use crossbeam_channel as cb;
use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use tracing::{info, warn};

/// A stop request could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum StopError {
    /// The socket pair that wakes WaitSets could not be made (names the OS error).
    #[error("the stop request's wake-up socket: {0}")]
    Socket(std::io::Error),
    /// SIGTERM and SIGINT could not be blocked (or unblocked) in the calling thread.
    #[error("masking SIGTERM and SIGINT: {0}")]
    Mask(nix::Error),
    /// The thread that takes the signals could not be started.
    #[error("starting the signal thread: {0}")]
    Thread(std::io::Error),
    /// [`on_termination_signals`] was called before in this process.
    #[error("the signal thread runs already (one per process)")]
    AlreadyInstalled,
}

/// The socket pair of a token: a WaitSet watches `read`, the request writes into `write`.
struct Socket {
    read: Arc<UnixStream>,
    write: UnixStream,
}

impl Socket {
    fn new() -> Result<Self, StopError> {
        let (read, write) = UnixStream::pair().map_err(StopError::Socket)?;
        // The request must never block, whatever the socket's buffer holds.
        write.set_nonblocking(true).map_err(StopError::Socket)?;
        Ok(Socket {
            read: Arc::new(read),
            write,
        })
    }

    /// Makes `read` readable for good. A full buffer (`WouldBlock`) is readable already.
    fn ring(&self) {
        let _ = (&self.write).write(&[1]);
    }
}

struct Inner {
    requested: AtomicBool,
    /// Dropped on the request, which disconnects `closed` for every receiver at once.
    open: Mutex<Option<cb::Sender<()>>>,
    closed: cb::Receiver<()>,
    /// Made on first use (only iceoryx2 waiters need it), under the same lock as the request
    /// rings it, so a socket made after the request is rung at once.
    socket: Mutex<Option<Socket>>,
}

/// A stop request shared by every waiter that was handed it (clone it freely).
#[derive(Clone)]
pub struct Stop(Arc<Inner>);

impl std::fmt::Debug for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stop")
            .field("requested", &self.requested())
            .finish()
    }
}

impl Default for Stop {
    fn default() -> Self {
        let (open, closed) = cb::bounded(0);
        Stop(Arc::new(Inner {
            requested: AtomicBool::new(false),
            open: Mutex::new(Some(open)),
            closed,
            socket: Mutex::new(None),
        }))
    }
}

impl Stop {
    /// A token nobody has asked to stop yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks every waiter of the token to stop: each wakes now and returns
    /// [`Wake::Stop`]. Idempotent.
    pub fn request(&self) {
        // A poisoned lock still holds its value: the request must get through regardless.
        let socket = self.0.socket.lock().unwrap_or_else(|p| p.into_inner());
        self.0.requested.store(true, Ordering::SeqCst);
        if let Some(s) = socket.as_ref() {
            s.ring();
        }
        drop(socket);
        self.0.open.lock().unwrap_or_else(|p| p.into_inner()).take();
    }

    /// Whether [`Stop::request`] was called.
    pub fn requested(&self) -> bool {
        self.0.requested.load(Ordering::SeqCst)
    }

    /// What a wait that ended, woken by a notification (`woke`) or not, says: [`Wake::Stop`]
    /// once the stop is requested (and `seen` records that the waiter has said it), else
    /// [`Wake::Ready`] or [`Wake::Timeout`].
    pub(crate) fn wake(&self, woke: bool, seen: &mut bool) -> Wake {
        if self.requested() {
            *seen = true;
            Wake::Stop
        } else if woke {
            Wake::Ready
        } else {
            Wake::Timeout
        }
    }

    /// A channel that is disconnected once the stop is requested (a receive returns at once
    /// from then on): what an in-process waiter selects on.
    pub(crate) fn closed(&self) -> &cb::Receiver<()> {
        &self.0.closed
    }

    /// A descriptor that becomes readable once the stop is requested and stays so: what an
    /// iceoryx2 WaitSet has attached.
    pub(crate) fn descriptor(&self) -> Result<StopFd, StopError> {
        let mut socket = self.0.socket.lock().unwrap_or_else(|p| p.into_inner());
        let s = match socket.as_mut() {
            Some(s) => s,
            None => {
                let s = Socket::new()?;
                if self.requested() {
                    s.ring();
                }
                socket.insert(s)
            }
        };
        let read = s.read.clone();
        FileDescriptor::non_owning_new(read.as_raw_fd())
            .map(|fd| StopFd { fd, _read: read })
            .ok_or_else(|| {
                StopError::Socket(std::io::Error::other("the socket has no valid descriptor"))
            })
    }
}

/// The read end of a token's socket as a WaitSet attachment; it keeps the socket open for
/// as long as it lives, so the descriptor it borrows stays valid.
#[derive(Debug)]
pub(crate) struct StopFd {
    fd: FileDescriptor,
    _read: Arc<UnixStream>,
}

impl FileDescriptorBased for StopFd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}
impl SynchronousMultiplexing for StopFd {}

/// The termination signals, as a set.
fn termination_signals() -> nix::sys::signal::SigSet {
    use nix::sys::signal::{SigSet, Signal};
    let mut set = SigSet::empty();
    set.add(Signal::SIGTERM);
    set.add(Signal::SIGINT);
    set
}

/// Makes SIGTERM and SIGINT requests of `stop`: blocks them in the calling thread and takes
/// them in a thread of its own. Call it first thing, before any other thread is started:
/// threads inherit the mask from the thread that starts them, and one started before would
/// not block the signals, so one could land there (and run iceoryx2's handler, or the default
/// action) instead of reaching the signal thread.
///
/// Child processes inherit the mask too (`std::process::Command` leaves it as it is), so a
/// program started from here gets SIGTERM and SIGINT blocked: every `aod` process clears them
/// first thing ([`unblock_termination_signals`]), which covers all that `aod run` and
/// `aod stage` start (stages, recorder, bridge).
///
/// One per process, hence the one static of this module: a second signal thread would take
/// some of the signals for another token, and neither token would get them all.
pub fn on_termination_signals(stop: &Stop) -> Result<(), StopError> {
    static INSTALLED: AtomicBool = AtomicBool::new(false);
    if INSTALLED.swap(true, Ordering::SeqCst) {
        return Err(StopError::AlreadyInstalled);
    }
    let set = termination_signals();
    if let Err(e) = set.thread_block() {
        INSTALLED.store(false, Ordering::SeqCst);
        return Err(StopError::Mask(e));
    }
    let stop = stop.clone();
    let spawned = std::thread::Builder::new()
        .name("stop-signals".into())
        .spawn(move || {
            // It goes on taking them after the first: blocked everywhere, a second one would
            // otherwise stay pending for good, which is harmless; taken, it is logged.
            loop {
                match set.wait() {
                    Ok(signal) if stop.requested() => info!("{signal}: already stopping"),
                    Ok(signal) => {
                        info!("{signal}: stopping");
                        stop.request();
                    }
                    Err(e) => {
                        warn!("waiting for SIGTERM/SIGINT: {e}");
                        return;
                    }
                }
            }
        });
    spawned.map(drop).map_err(|e| {
        // Unblocked again, the signals work as before (the default action, or iceoryx2's
        // handler) rather than waiting for a thread that is not there.
        let _ = set.thread_unblock();
        INSTALLED.store(false, Ordering::SeqCst);
        StopError::Thread(e)
    })
}

/// Unblocks SIGTERM and SIGINT in the calling thread: what a process started by one that
/// blocks them ([`on_termination_signals`]) inherited. Call it first thing, before any other
/// thread is started; then the signals work as in any process (the default action, or
/// iceoryx2's handler) until [`on_termination_signals`] takes them.
pub fn unblock_termination_signals() -> Result<(), StopError> {
    termination_signals()
        .thread_unblock()
        .map_err(StopError::Mask)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use iceoryx2::prelude::*;
    use std::time::Duration;

    /// Longer than any wait should take: a watchdog, never the expected duration.
    const WATCHDOG: Duration = Duration::from_secs(60);

    fn waitset() -> WaitSet<ipc::Service> {
        WaitSetBuilder::new().create::<ipc::Service>().unwrap()
    }

    /// Waits (under the watchdog) on `fd` alone: whether it was what woke the WaitSet.
    fn woken_by(fd: &StopFd) -> bool {
        let ws = waitset();
        let guard = ws.attach_notification(fd).unwrap();
        let mut woke = false;
        ws.wait_and_process_once_with_timeout(
            |id| {
                woke |= id.has_event_from(&guard);
                CallbackProgression::Continue
            },
            WATCHDOG,
        )
        .unwrap();
        woke
    }

    #[test]
    fn a_new_token_is_not_requested() {
        assert!(!Stop::new().requested());
    }

    #[test]
    fn a_request_is_seen_by_every_clone() {
        let a = Stop::new();
        let b = a.clone();
        b.request();
        assert!(a.requested() && b.requested());
    }

    #[test]
    fn tokens_made_apart_are_apart() {
        let a = Stop::new();
        Stop::new().request();
        assert!(!a.requested());
    }

    #[test]
    fn a_request_from_another_thread_wakes_a_waitset_that_sleeps() {
        let stop = Stop::new();
        let fd = stop.descriptor().unwrap();
        let asker = stop.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            asker.request();
        });
        assert!(woken_by(&fd));
        t.join().unwrap();
    }

    #[test]
    fn a_descriptor_made_after_the_request_is_readable_at_once() {
        let stop = Stop::new();
        stop.request();
        assert!(woken_by(&stop.descriptor().unwrap()));
    }

    #[test]
    fn the_descriptor_stays_readable_for_every_waitset() {
        let stop = Stop::new();
        let (a, b) = (stop.descriptor().unwrap(), stop.descriptor().unwrap());
        stop.request();
        assert!(woken_by(&a));
        assert!(woken_by(&a), "a second wait on the same descriptor");
        assert!(woken_by(&b));
    }

    #[test]
    fn a_request_disconnects_the_channel_of_every_receiver() {
        let stop = Stop::new();
        let receivers: Vec<_> = (0..3).map(|_| stop.closed().clone()).collect();
        let asker = stop.clone();
        let t = std::thread::spawn(move || asker.request());
        for r in receivers {
            assert_eq!(
                r.recv_timeout(WATCHDOG),
                Err(cb::RecvTimeoutError::Disconnected)
            );
        }
        t.join().unwrap();
    }

    #[test]
    fn requesting_twice_is_harmless() {
        let stop = Stop::new();
        let fd = stop.descriptor().unwrap();
        stop.request();
        stop.request();
        assert!(stop.requested() && woken_by(&fd));
    }
}
