//! A copying transport over Unix domain sockets, for comparison with [`crate::ipc`].
//!
//! It moves messages the way a serialising middleware does: every message is encoded into a
//! byte stream (a fixed prefix, the header's bytes, the payload's bytes), written into one
//! socket per subscriber (a copy into the kernel) and read out again by each subscriber (a
//! copy out of the kernel, into a buffer of its own). Wake-ups come from the sockets
//! themselves: a receiver's [`UdsWaiter`] sleeps in an iceoryx2 WaitSet (epoll) on the
//! socket descriptors, so an idle stage uses no CPU and SIGTERM/SIGINT end the wait exactly
//! as with [`crate::ipc::IpcWaiter`]. It implements the same port traits, so every stage loop
//! of [`crate::host`] runs over it unchanged.
//!
//! Producers fill slices in place into the transport's own send buffer (as they fill a
//! loaned sample in shared memory), so the comparison charges the socket transport only for
//! its two copies and its wake-ups, not for an extra serialisation copy: a lower bound on
//! what a real serialising middleware costs.
//!
//! Layout: every subscriber binds a socket `<root>/uds/<prefix>/<service_prefix>/<service>/
//! <pid>-<n>.sock` (the directory is the service's [`Service::path`]); publishers connect to
//! every socket of their service when they are created and whenever [`Sender::refresh`] is
//! called (the stage host does so after every wake-up), and send a newly found subscriber the
//! last message first where the service keeps a history ([`Service::history`] > 0). Writes
//! block (with a timeout) while a subscriber's socket is full, as a stream-based
//! middleware's do; a subscriber that stops reading or goes away is dropped. A malformed or
//! truncated stream gives a [`PortError`], never a panic, and that connection is dropped.
//!
//! Limits: a history of at most [`MAX_HISTORY`] message (the detection service's longer
//! history, which only a restarted estimator needs, is not kept: the comparison restarts no
//! stage, and replaying a long history into a socket would block the publisher until the new
//! subscriber reads); any number of publishers and subscribers; no queue limit of its own
//! (a subscriber's socket buffer fills, then writes block, then the subscriber is dropped).
//!
//! Wire format of one message (native endianness: both ends are processes of one machine):
//! `b"AODU"`, version `u32`, header length `u32`, element size `u32`, payload element count
//! `u64`, then the header's bytes, then the payload's bytes.

use crate::config::IpcConfig;
use crate::port::{
    Element, Payload, PortError, Receiver, Sender, Service, SliceReceiver, SliceSample,
    SliceSender, Transport, Waiter, Wake,
};
use iceoryx2::prelude::*;
use std::cell::RefCell;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Duration;
use tracing::{debug, warn};

/// First bytes of every message.
pub const MAGIC: [u8; 4] = *b"AODU";
/// Version of the wire format.
pub const WIRE_VERSION: u32 = 1;
/// Bytes of the fixed prefix of every message.
pub const PREFIX_LEN: usize = 24;
/// Largest payload a receiver accepts, bytes (a sanity bound against garbage lengths).
pub const MAX_PAYLOAD_BYTES: u64 = 1 << 30;
/// How long a reader waits for the rest of a message it has started to read, and a writer
/// for a full subscriber socket to drain.
const IO_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest socket path the kernel accepts (`sun_path` less its NUL).
const MAX_SOCKET_PATH: usize = 107;
/// Messages a publisher keeps for a late subscriber, at most (see the module doc).
pub const MAX_HISTORY: usize = 1;

fn err(service: &str, op: &'static str, e: impl std::fmt::Display) -> PortError {
    PortError::Ipc {
        service: service.to_string(),
        op,
        message: e.to_string(),
    }
}

/// The directory of a pipeline's sockets: `<root>/uds/<prefix>/<service_prefix>`.
pub fn socket_dir(ipc: &IpcConfig) -> PathBuf {
    ipc.root
        .join("uds")
        .join(&ipc.prefix)
        .join(&ipc.service_prefix)
}

/// Removes a pipeline's socket directory (after a run, when no process uses it any more).
pub fn remove_leftovers(ipc: &IpcConfig) -> std::io::Result<()> {
    let dir = ipc.root.join("uds").join(&ipc.prefix);
    match std::fs::remove_dir_all(&dir) {
        Err(e) if e.kind() != ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// Encodes the prefix and the header of a message.
fn encode_head<H: Payload>(out: &mut Vec<u8>, header: &H, elem_size: usize, len: usize) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_ne_bytes());
    out.extend_from_slice(&(std::mem::size_of::<H>() as u32).to_ne_bytes());
    out.extend_from_slice(&(elem_size as u32).to_ne_bytes());
    out.extend_from_slice(&(len as u64).to_ne_bytes());
    out.extend_from_slice(bytemuck::bytes_of(header));
}

/// Decodes a header from its bytes: any bytes of the right length are a valid `H` (a
/// [`Payload`] is `bytemuck::Pod`), whoever wrote them.
fn decode_header<H: Payload>(name: &str, bytes: &[u8]) -> Result<H, PortError> {
    bytemuck::try_pod_read_unaligned(bytes).map_err(|e| {
        err(
            name,
            "receive",
            format!("a header of {} bytes: {e}", bytes.len()),
        )
    })
}

/// A descriptor for the WaitSet, borrowed from a socket that outlives it.
#[derive(Debug)]
struct Fd(FileDescriptor);

impl FileDescriptorBased for Fd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.0
    }
}
impl SynchronousMultiplexing for Fd {}

fn fd_of(s: &impl AsRawFd) -> Option<Fd> {
    FileDescriptor::non_owning_new(s.as_raw_fd()).map(Fd)
}

/// One process's connection to a pipeline's sockets.
pub struct Uds {
    /// `<root>/uds/<prefix>`, under which each service has its [`Service::path`].
    base: PathBuf,
    service_prefix: String,
    next: u32,
}

impl Uds {
    /// Opens (creates) the pipeline's socket directory under its root and prefix.
    pub fn new(ipc: &IpcConfig) -> Result<Self, PortError> {
        let dir = socket_dir(ipc);
        std::fs::create_dir_all(&dir).map_err(|e| err(&dir.display().to_string(), "mkdir", e))?;
        Ok(Uds {
            base: ipc.root.join("uds").join(&ipc.prefix),
            service_prefix: ipc.service_prefix.clone(),
            next: 0,
        })
    }

    /// The service's name (for errors) and its directory, created if need be.
    fn service_dir(&self, service: Service) -> Result<(String, PathBuf), PortError> {
        let name = service.path(&self.service_prefix);
        let dir = self.base.join(&name);
        std::fs::create_dir_all(&dir).map_err(|e| err(&name, "mkdir", e))?;
        Ok((name, dir))
    }

    fn subscribe(&mut self, service: Service) -> Result<Rc<RefCell<RxCore>>, PortError> {
        let (name, dir) = self.service_dir(service)?;
        self.next += 1;
        let path = dir.join(format!("{}-{}.sock", std::process::id(), self.next));
        if path.as_os_str().len() > MAX_SOCKET_PATH {
            return Err(err(
                &name,
                "bind",
                format!("socket path {} is too long", path.display()),
            ));
        }
        // Bound under a name publishers ignore, then renamed once it listens: a publisher
        // never finds a socket that refuses connections yet (and takes it for a dead one).
        let pending = path.with_extension("bind");
        let _ = std::fs::remove_file(&pending);
        let listener = UnixListener::bind(&pending).map_err(|e| err(&name, "bind", e))?;
        std::fs::rename(&pending, &path).map_err(|e| err(&name, "bind", e))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| err(&name, "bind", e))?;
        let fd = fd_of(&listener).ok_or_else(|| err(&name, "bind", "invalid descriptor"))?;
        Ok(Rc::new(RefCell::new(RxCore {
            name,
            path,
            listener,
            listener_fd: fd,
            conns: Vec::new(),
        })))
    }

    fn publisher(&self, service: Service) -> Result<PubCore, PortError> {
        let (name, dir) = self.service_dir(service)?;
        let mut p = PubCore {
            name,
            dir,
            conns: Vec::new(),
            keeps_last: service.history().min(MAX_HISTORY) > 0,
        };
        p.discover();
        Ok(p)
    }
}

/// A subscriber connection of a publisher.
struct PubConn {
    path: PathBuf,
    stream: UnixStream,
}

/// What every publisher does: find subscribers, write messages to all of them.
struct PubCore {
    name: String,
    dir: PathBuf,
    conns: Vec<PubConn>,
    /// Whether the last message goes to a newly found subscriber (the service's history).
    keeps_last: bool,
}

impl PubCore {
    /// Connects to the subscribers that appeared since the last call; returns how many
    /// connections are new (they are at the end of `conns`).
    fn discover(&mut self) -> usize {
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return 0;
        };
        let before = self.conns.len();
        for e in entries.flatten() {
            let path = e.path();
            if path.extension().is_none_or(|x| x != "sock")
                || self.conns.iter().any(|c| c.path == path)
            {
                continue;
            }
            match UnixStream::connect(&path) {
                Ok(stream) => {
                    let _ = stream.set_write_timeout(Some(IO_TIMEOUT));
                    self.conns.push(PubConn { path, stream });
                }
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => {
                    // Nobody listens: a dead subscriber's socket file.
                    let _ = std::fs::remove_file(&path);
                }
                Err(e) => debug!(service = %self.name, "connect {}: {e}", path.display()),
            }
        }
        self.conns.len() - before
    }

    /// Writes one message to connection `i`; false when that subscriber is gone.
    fn write_to(&mut self, i: usize, head: &[u8], body: &[u8]) -> bool {
        let Some(c) = self.conns.get_mut(i) else {
            return false;
        };
        let r = c
            .stream
            .write_all(head)
            .and_then(|()| c.stream.write_all(body));
        match r {
            Ok(()) => true,
            Err(e) => {
                if e.kind() != ErrorKind::BrokenPipe {
                    warn!(service = %self.name, "dropping subscriber {}: {e}", c.path.display());
                }
                false
            }
        }
    }

    /// Writes one message to every subscriber, dropping those that are gone.
    fn write_all(&mut self, head: &[u8], body: &[u8]) {
        let mut i = 0;
        while i < self.conns.len() {
            if self.write_to(i, head, body) {
                i += 1;
            } else {
                self.conns.swap_remove(i);
            }
        }
    }

    /// Finds new subscribers and sends them the last message, if there is one and the
    /// service keeps it.
    fn refresh(&mut self, last: Option<(&[u8], &[u8])>) {
        let new = self.discover();
        let Some((head, body)) = last.filter(|_| self.keeps_last) else {
            return;
        };
        let first = self.conns.len() - new;
        let mut i = first;
        while i < self.conns.len() {
            if self.write_to(i, head, body) {
                i += 1;
            } else {
                self.conns.swap_remove(i);
            }
        }
    }
}

/// A publisher's connection as a subscriber sees it.
struct RxConn {
    stream: UnixStream,
    fd: Fd,
}

/// What every receiver does: accept publishers, read whole messages.
struct RxCore {
    name: String,
    path: PathBuf,
    listener: UnixListener,
    listener_fd: Fd,
    conns: Vec<RxConn>,
}

impl Drop for RxCore {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// A message as read off a socket: its header bytes and its payload.
struct Raw<T> {
    header: Vec<u8>,
    payload: Vec<T>,
}

impl RxCore {
    fn accept(&mut self) {
        loop {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    let _ = stream.set_read_timeout(Some(IO_TIMEOUT));
                    match fd_of(&stream) {
                        Some(fd) => self.conns.push(RxConn { stream, fd }),
                        None => warn!(service = %self.name, "accepted an invalid descriptor"),
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return,
                Err(e) => {
                    warn!(service = %self.name, "accept: {e}");
                    return;
                }
            }
        }
    }

    /// The next whole message of any publisher. `buf` is reused for the payload when given.
    fn recv<T: Element>(
        &mut self,
        header_len: usize,
        fixed: bool,
        buf: Option<Vec<T>>,
    ) -> Result<Option<Raw<T>>, PortError> {
        self.accept();
        let mut buf = buf;
        let mut i = 0;
        while i < self.conns.len() {
            match read_message::<T>(&mut self.conns[i].stream, header_len, fixed, &mut buf) {
                Ok(Some(raw)) => return Ok(Some(raw)),
                Ok(None) => i += 1,
                Err(Closed) => {
                    self.conns.swap_remove(i);
                }
                Err(Malformed(why)) => {
                    self.conns.swap_remove(i);
                    return Err(err(&self.name, "receive", why));
                }
            }
        }
        Ok(None)
    }
}

/// Why a message could not be read.
enum ReadError {
    /// The publisher closed its end between messages.
    Closed,
    /// The stream does not hold a valid message (the reason).
    Malformed(String),
}
use ReadError::{Closed, Malformed};

fn read_exact(s: &mut UnixStream, buf: &mut [u8], what: &str) -> Result<(), ReadError> {
    s.read_exact(buf).map_err(|e| match e.kind() {
        ErrorKind::UnexpectedEof => Malformed(format!("stream truncated in the {what}")),
        ErrorKind::WouldBlock | ErrorKind::TimedOut => {
            Malformed(format!("stream stalled for {IO_TIMEOUT:?} in the {what}"))
        }
        _ => Malformed(format!("reading the {what}: {e}")),
    })
}

/// Reads one message if one has started to arrive (without blocking otherwise).
fn read_message<T: Element>(
    s: &mut UnixStream,
    header_len: usize,
    fixed: bool,
    buf: &mut Option<Vec<T>>,
) -> Result<Option<Raw<T>>, ReadError> {
    let mut prefix = [0u8; PREFIX_LEN];
    s.set_nonblocking(true)
        .map_err(|e| Malformed(e.to_string()))?;
    let first = s.read(&mut prefix);
    s.set_nonblocking(false)
        .map_err(|e| Malformed(e.to_string()))?;
    let n = match first {
        Ok(0) => return Err(Closed),
        Ok(n) => n,
        Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(None),
        Err(e) if e.kind() == ErrorKind::ConnectionReset => return Err(Closed),
        Err(e) => return Err(Malformed(format!("reading: {e}"))),
    };
    read_exact(s, &mut prefix[n..], "message prefix")?;
    let word =
        |i: usize| u32::from_ne_bytes([prefix[i], prefix[i + 1], prefix[i + 2], prefix[i + 3]]);
    if prefix[..4] != MAGIC {
        return Err(Malformed(format!(
            "not a message: starts with {:02x?}, expected {:02x?}",
            &prefix[..4],
            MAGIC
        )));
    }
    if word(4) != WIRE_VERSION {
        return Err(Malformed(format!(
            "wire version {} (this build speaks {WIRE_VERSION})",
            word(4)
        )));
    }
    let (hlen, esize) = (word(8) as usize, word(12) as usize);
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&prefix[16..24]);
    let len = u64::from_ne_bytes(len_bytes);
    let want_esize = if fixed { 0 } else { std::mem::size_of::<T>() };
    if hlen != header_len || esize != want_esize || (fixed && len != 0) {
        return Err(Malformed(format!(
            "header of {hlen} bytes with {len} elements of {esize} bytes: this service carries \
             a {header_len}-byte header and {want_esize}-byte elements"
        )));
    }
    if len.saturating_mul(esize as u64) > MAX_PAYLOAD_BYTES {
        return Err(Malformed(format!(
            "payload of {len} elements exceeds {MAX_PAYLOAD_BYTES} bytes"
        )));
    }
    let mut header = vec![0u8; hlen];
    read_exact(s, &mut header, "header")?;
    let mut payload = buf.take().unwrap_or_default();
    payload.resize(len as usize, T::default());
    read_exact(s, bytemuck::cast_slice_mut(&mut payload), "payload")?;
    Ok(Some(Raw { header, payload }))
}

/// Waits on the sockets of its receivers through an iceoryx2 WaitSet (epoll).
pub struct UdsWaiter {
    waitset: WaitSet<ipc::Service>,
    cores: Vec<Rc<RefCell<RxCore>>>,
}

impl Waiter for UdsWaiter {
    fn wait(&mut self, timeout: Duration) -> Result<Wake, PortError> {
        let mut borrowed = Vec::with_capacity(self.cores.len());
        for c in &self.cores {
            let mut core = c.borrow_mut();
            core.accept();
            drop(core);
            borrowed.push(c.borrow());
        }
        let mut guards = Vec::new();
        for core in &borrowed {
            guards.push(
                self.waitset
                    .attach_notification(&core.listener_fd)
                    .map_err(|e| err("waitset", "attach", format!("{e:?}")))?,
            );
            for conn in &core.conns {
                guards.push(
                    self.waitset
                        .attach_notification(&conn.fd)
                        .map_err(|e| err("waitset", "attach", format!("{e:?}")))?,
                );
            }
        }
        let mut woke = false;
        let result = self
            .waitset
            .wait_and_process_once_with_timeout(
                |_| {
                    woke = true;
                    CallbackProgression::Stop
                },
                timeout,
            )
            .map_err(|e| err("waitset", "wait", format!("{e:?}")))?;
        drop(guards);
        drop(borrowed);
        Ok(crate::ipc::wake_of(result, woke))
    }
}

/// Sends fixed-size messages to every subscriber's socket.
pub struct UdsTx<M: Payload> {
    core: PubCore,
    head: Vec<u8>,
    has_last: bool,
    _m: std::marker::PhantomData<fn(M)>,
}

impl<M: Payload> Sender<M> for UdsTx<M> {
    fn send(&mut self, msg: &M) -> Result<(), PortError> {
        encode_head(&mut self.head, msg, 0, 0);
        self.has_last = true;
        self.core.write_all(&self.head, &[]);
        Ok(())
    }

    fn refresh(&mut self) {
        let last = self.has_last.then_some((&self.head[..], &[][..]));
        self.core.refresh(last);
    }
}

/// Receives fixed-size messages.
pub struct UdsRx<M: Payload> {
    core: Rc<RefCell<RxCore>>,
    _m: std::marker::PhantomData<fn() -> M>,
}

impl<M: Payload> Receiver<M> for UdsRx<M> {
    fn try_recv(&mut self) -> Result<Option<M>, PortError> {
        let mut core = self.core.borrow_mut();
        match core.recv::<u8>(std::mem::size_of::<M>(), true, None)? {
            Some(r) => decode_header::<M>(&core.name, &r.header).map(Some),
            None => Ok(None),
        }
    }
}

/// Sends slices: filled in place into the send buffer, then written to every subscriber.
pub struct UdsSliceTx<H: Payload, T: Element> {
    core: PubCore,
    max_len: usize,
    scratch: Vec<T>,
    last: Vec<T>,
    head: Vec<u8>,
    has_last: bool,
    _h: std::marker::PhantomData<fn(H)>,
}

impl<H: Payload, T: Element> SliceSender<H, T> for UdsSliceTx<H, T> {
    fn send_with<E, F: FnOnce(&mut H, &mut [T]) -> Result<(), E>>(
        &mut self,
        len: usize,
        fill: F,
    ) -> Result<Result<(), E>, PortError> {
        if len > self.max_len {
            return Err(err(
                &self.core.name,
                "loan",
                format!("{len} elements exceed the maximum of {}", self.max_len),
            ));
        }
        self.scratch.resize(len, T::default());
        let mut header = H::default();
        if let Err(e) = fill(&mut header, &mut self.scratch) {
            return Ok(Err(e));
        }
        std::mem::swap(&mut self.scratch, &mut self.last);
        encode_head(&mut self.head, &header, std::mem::size_of::<T>(), len);
        self.has_last = true;
        self.core
            .write_all(&self.head, bytemuck::cast_slice(&self.last));
        Ok(Ok(()))
    }

    fn refresh(&mut self) {
        let last = self
            .has_last
            .then_some((&self.head[..], bytemuck::cast_slice(&self.last)));
        self.core.refresh(last);
    }
}

/// A received slice: a copy of its own, whose buffer goes back to the receiver when dropped.
pub struct UdsSlice<H, T> {
    header: H,
    data: Vec<T>,
    pool: Rc<RefCell<Vec<Vec<T>>>>,
}

impl<H, T> SliceSample<H, T> for UdsSlice<H, T> {
    fn header(&self) -> &H {
        &self.header
    }
    fn payload(&self) -> &[T] {
        &self.data
    }
}

impl<H, T> Drop for UdsSlice<H, T> {
    fn drop(&mut self) {
        let mut pool = self.pool.borrow_mut();
        if pool.len() < 4 {
            pool.push(std::mem::take(&mut self.data));
        }
    }
}

/// Receives slices.
pub struct UdsSliceRx<H: Payload, T: Element> {
    core: Rc<RefCell<RxCore>>,
    pool: Rc<RefCell<Vec<Vec<T>>>>,
    _h: std::marker::PhantomData<fn() -> H>,
}

impl<H: Payload, T: Element> SliceReceiver<H, T> for UdsSliceRx<H, T> {
    type Sample = UdsSlice<H, T>;
    fn try_recv(&mut self) -> Result<Option<UdsSlice<H, T>>, PortError> {
        let buf = self.pool.borrow_mut().pop();
        let mut core = self.core.borrow_mut();
        let Some(r) = core.recv::<T>(std::mem::size_of::<H>(), false, buf)? else {
            return Ok(None);
        };
        Ok(Some(UdsSlice {
            header: decode_header::<H>(&core.name, &r.header)?,
            data: r.payload,
            pool: self.pool.clone(),
        }))
    }
}

impl Transport for Uds {
    type Waiter = UdsWaiter;
    type Tx<M: Payload> = UdsTx<M>;
    type Rx<M: Payload> = UdsRx<M>;
    type SliceTx<H: Payload, T: Element> = UdsSliceTx<H, T>;
    type SliceRx<H: Payload, T: Element> = UdsSliceRx<H, T>;

    fn waiter(&mut self) -> Result<UdsWaiter, PortError> {
        Ok(UdsWaiter {
            waitset: crate::ipc::waitset()?,
            cores: Vec::new(),
        })
    }

    fn sender<M: Payload>(&mut self, service: Service) -> Result<UdsTx<M>, PortError> {
        Ok(UdsTx {
            core: self.publisher(service)?,
            head: Vec::new(),
            has_last: false,
            _m: std::marker::PhantomData,
        })
    }

    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut UdsWaiter,
    ) -> Result<UdsRx<M>, PortError> {
        let core = self.subscribe(service)?;
        waiter.cores.push(core.clone());
        Ok(UdsRx {
            core,
            _m: std::marker::PhantomData,
        })
    }

    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<UdsSliceTx<H, T>, PortError> {
        Ok(UdsSliceTx {
            core: self.publisher(service)?,
            max_len,
            scratch: Vec::new(),
            last: Vec::new(),
            head: Vec::new(),
            has_last: false,
            _h: std::marker::PhantomData,
        })
    }

    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut UdsWaiter,
    ) -> Result<UdsSliceRx<H, T>, PortError> {
        let core = self.subscribe(service)?;
        waiter.cores.push(core.clone());
        Ok(UdsSliceRx {
            core,
            pool: Rc::new(RefCell::new(Vec::new())),
            _h: std::marker::PhantomData,
        })
    }
}

/// Whether `path` is inside a pipeline's socket directory (for tests and cleanup checks).
pub fn sockets_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "sock") {
                out.push(p);
            }
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::msg::{CommandMsg, FrameHeader};

    fn config(dir: &Path) -> IpcConfig {
        IpcConfig {
            root: dir.to_path_buf(),
            prefix: "u_".into(),
            ..IpcConfig::default()
        }
    }

    fn wait_ready(w: &mut UdsWaiter) {
        for _ in 0..50 {
            if w.wait(Duration::from_millis(100)).unwrap() == Wake::Ready {
                return;
            }
        }
        panic!("never woke");
    }

    /// A frame larger than a socket's buffer: the writer blocks until the reader drains
    /// (what the conformance suite, single-threaded, cannot exercise).
    #[test]
    fn frames_larger_than_the_socket_buffer_arrive_whole_and_in_order() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = config(tmp.path());
        let mut a = Uds::new(&cfg).unwrap();
        let mut b = Uds::new(&cfg).unwrap();
        let mut w = b.waiter().unwrap();
        let mut frx = b
            .slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
            .unwrap();
        let mut ftx = a
            .slice_sender::<FrameHeader, u8>(Service::Frame, 1 << 20)
            .unwrap();
        let big: Vec<u8> = (0..(1 << 20)).map(|i| (i * 7 % 251) as u8).collect();
        let expect = big.clone();
        let writer = std::thread::spawn(move || {
            for k in 0..3u32 {
                let r: Result<(), ()> = ftx
                    .send_with(big.len(), |h, buf| {
                        h.width = k;
                        buf.copy_from_slice(&big);
                        buf[0] = k as u8;
                        Ok(())
                    })
                    .unwrap();
                r.unwrap();
            }
            ftx
        });
        let mut got = 0u32;
        while got < 3 {
            wait_ready(&mut w);
            while let Some(s) = frx.try_recv().unwrap() {
                assert_eq!(s.header().width, got);
                assert_eq!(s.payload()[0], got as u8);
                assert_eq!(&s.payload()[1..], &expect[1..]);
                got += 1;
            }
        }
        let _ftx = writer.join().unwrap();
        assert!(frx.try_recv().unwrap().is_none());
    }

    /// Connects straight to the one subscriber socket of `service`.
    fn raw_peer(cfg: &IpcConfig, service: Service) -> UnixStream {
        let dir = socket_dir(cfg).join(service.name());
        let path = sockets_under(&dir).pop().unwrap();
        UnixStream::connect(path).unwrap()
    }

    #[test]
    fn garbage_and_truncated_streams_give_errors_not_panics() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = config(tmp.path());
        let mut b = Uds::new(&cfg).unwrap();
        let mut w = b.waiter().unwrap();
        let mut rx = b.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
        let mut frx = b
            .slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
            .unwrap();

        // Garbage.
        let mut peer = raw_peer(&cfg, Service::Command);
        peer.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
            .unwrap();
        wait_ready(&mut w);
        let e = rx.try_recv().unwrap_err().to_string();
        assert!(e.contains("not a message") && e.contains("command"), "{e}");
        // The bad connection is gone; the receiver goes on.
        assert_eq!(rx.try_recv().unwrap(), None);

        // A prefix that claims a header of the wrong size.
        let mut peer = raw_peer(&cfg, Service::Command);
        let mut head = Vec::new();
        encode_head(&mut head, &0u64, 0, 0);
        peer.write_all(&head).unwrap();
        wait_ready(&mut w);
        let e = rx.try_recv().unwrap_err().to_string();
        assert!(e.contains("8 bytes"), "{e}");

        // A foreign wire version.
        let mut peer = raw_peer(&cfg, Service::Command);
        let mut head = Vec::new();
        encode_head(&mut head, &CommandMsg::default(), 0, 0);
        head[4..8].copy_from_slice(&99u32.to_ne_bytes());
        peer.write_all(&head).unwrap();
        wait_ready(&mut w);
        let e = rx.try_recv().unwrap_err().to_string();
        assert!(e.contains("wire version 99"), "{e}");

        // A slice message cut off in its payload.
        let mut peer = raw_peer(&cfg, Service::Frame);
        let mut head = Vec::new();
        encode_head(&mut head, &FrameHeader::default(), 1, 1000);
        peer.write_all(&head).unwrap();
        peer.write_all(&[7u8; 100]).unwrap();
        drop(peer);
        wait_ready(&mut w);
        let e = frx.try_recv().err().unwrap().to_string();
        assert!(e.contains("truncated in the payload"), "{e}");

        // An absurd length is refused before anything is allocated.
        let mut peer = raw_peer(&cfg, Service::Frame);
        let mut head = Vec::new();
        encode_head(&mut head, &FrameHeader::default(), 1, usize::MAX >> 1);
        peer.write_all(&head).unwrap();
        wait_ready(&mut w);
        let e = frx.try_recv().err().unwrap().to_string();
        assert!(e.contains("exceeds"), "{e}");

        // A prefix cut short, then the peer closes.
        let mut peer = raw_peer(&cfg, Service::Command);
        peer.write_all(&MAGIC).unwrap();
        drop(peer);
        wait_ready(&mut w);
        let e = rx.try_recv().unwrap_err().to_string();
        assert!(e.contains("truncated in the message prefix"), "{e}");

        // A peer that connects and leaves between messages is no error.
        drop(raw_peer(&cfg, Service::Command));
        wait_ready(&mut w);
        assert_eq!(rx.try_recv().unwrap(), None);
    }

    #[test]
    fn receivers_remove_their_sockets_and_dead_ones_are_skipped() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = config(tmp.path());
        let mut b = Uds::new(&cfg).unwrap();
        let mut w = b.waiter().unwrap();
        let rx = b.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
        assert_eq!(sockets_under(&socket_dir(&cfg)).len(), 1);
        drop(rx);
        drop(w);
        assert!(sockets_under(&socket_dir(&cfg)).is_empty());
        // A stale socket file (nobody listening) is removed by the next publisher.
        let stale = socket_dir(&cfg).join("command").join("1-1.sock");
        drop(UnixListener::bind(&stale).unwrap());
        let mut a = Uds::new(&cfg).unwrap();
        let mut tx = a.sender::<CommandMsg>(Service::Command).unwrap();
        tx.send(&CommandMsg::default()).unwrap();
        assert!(!stale.exists());
        remove_leftovers(&cfg).unwrap();
        assert!(!socket_dir(&cfg).exists());
    }
}
