//! The web view's HTTP/1.1 server: read-only, on std's sockets, every resource bounded.
//!
//! | path | what |
//! |---|---|
//! | `/` | the page (`page.html`, embedded in the binary: nothing is fetched from elsewhere) |
//! | `/state.json?cell=NAME` | the page's state now ([`super::State`]) |
//! | `/events?cell=NAME` | the same as server-sent events, at most every [`Limits::min_interval`] |
//! | `/frame.jpg?cell=NAME` | the cell's latest picture |
//! | `/healthz` | `ok` |
//!
//! Only GET and HEAD are served (405 otherwise): no endpoint changes anything. Each
//! connection carries one request (`Connection: close`). At most [`Limits::connections`] are
//! served at once; one more is answered 503 and closed by the accepting thread. A request
//! head must arrive within [`Limits::read_timeout`] and fit [`Limits::header_bytes`] (431
//! otherwise); a write that a client does not read within [`Limits::write_timeout`] drops
//! that client. An event stream carries only the latest state, never a queue of old ones, so
//! a slow client costs no memory, and the run never waits for any client: the sources only
//! take the hub's lock for one record's bookkeeping.

use super::Hub;
use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

/// The page, embedded.
pub const PAGE: &str = include_str!("page.html");

/// The server's bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Connections served at once (event streams included).
    pub connections: usize,
    /// The largest request head taken, bytes.
    pub header_bytes: usize,
    /// How long a request head may take to arrive.
    pub read_timeout: Duration,
    /// How long a write may wait for a client to read.
    pub write_timeout: Duration,
    /// The shortest time between two events of one stream.
    pub min_interval: Duration,
    /// The longest: an idle stream gets the state again after this, so that the heartbeats'
    /// ages keep growing on the page once the stages are gone.
    pub refresh: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            connections: 32,
            header_bytes: 8 * 1024,
            read_timeout: Duration::from_secs(5),
            write_timeout: Duration::from_secs(3),
            min_interval: Duration::from_millis(100),
            refresh: Duration::from_secs(1),
        }
    }
}

/// What the server did, for the observer's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ServerStats {
    /// Requests answered (any status).
    pub requests: u64,
    /// Answered 4xx (malformed, unknown path, method, head too large).
    pub client_errors: u64,
    /// Connections refused with 503 (over the limit).
    pub refused: u64,
    /// Connections dropped: no request head in time, or a client that did not read.
    pub dropped: u64,
    /// Events sent on the streams.
    pub events: u64,
    /// Pictures sent.
    pub pictures: u64,
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    client_errors: AtomicU64,
    refused: AtomicU64,
    dropped: AtomicU64,
    events: AtomicU64,
    pictures: AtomicU64,
}

impl Counters {
    fn stats(&self) -> ServerStats {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ServerStats {
            requests: g(&self.requests),
            client_errors: g(&self.client_errors),
            refused: g(&self.refused),
            dropped: g(&self.dropped),
            events: g(&self.events),
            pictures: g(&self.pictures),
        }
    }
}

fn bump(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

struct Shared {
    hub: Arc<Hub>,
    limits: Limits,
    counters: Counters,
    active: AtomicUsize,
    shutdown: AtomicBool,
}

/// A running server: its accepting thread and its connections' threads.
pub struct Server {
    addr: SocketAddr,
    shared: Arc<Shared>,
    accept: Option<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

/// Whether `addr` is a loopback address (the only kind served without an explicit flag).
pub fn is_loopback(addr: &SocketAddr) -> bool {
    addr.ip().is_loopback()
}

impl Server {
    /// Binds `addr` (port 0: any free port) and serves `hub` on a thread of its own.
    pub fn bind(addr: SocketAddr, hub: Arc<Hub>, limits: Limits) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            hub,
            limits,
            counters: Counters::default(),
            active: AtomicUsize::new(0),
            shutdown: AtomicBool::new(false),
        });
        let s = shared.clone();
        let accept = std::thread::Builder::new()
            .name("web-accept".into())
            .spawn(move || accept_loop(&listener, &s))?;
        Ok(Server {
            addr,
            shared,
            accept: Some(accept),
        })
    }

    /// The address served (with the port chosen when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// What the server did so far.
    pub fn stats(&self) -> ServerStats {
        self.shared.counters.stats()
    }

    /// Stops accepting, ends every event stream, and returns the figures. Connections in the
    /// middle of a request end on their own timeouts.
    pub fn shutdown(mut self) -> ServerStats {
        self.stop();
        self.stats()
    }

    fn stop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        self.shared.hub.close();
        // The accepting thread waits in accept(): one connection wakes it to see the flag.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_secs(1));
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if self.accept.is_some() {
            self.stop();
        }
    }
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    loop {
        let stream = match listener.accept() {
            Ok((s, _)) => s,
            Err(e) => {
                if shared.shutdown.load(Ordering::SeqCst) {
                    return;
                }
                // Out of descriptors or a connection reset before it was taken: try again
                // in a moment rather than spin.
                tracing::debug!("web: accept: {e}");
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
        };
        if shared.shutdown.load(Ordering::SeqCst) {
            return;
        }
        if shared.active.fetch_add(1, Ordering::SeqCst) >= shared.limits.connections {
            shared.active.fetch_sub(1, Ordering::SeqCst);
            bump(&shared.counters.refused);
            // Answered from this thread with a short timeout: a client that does not read
            // even this is simply closed.
            let _ = stream.set_write_timeout(Some(Duration::from_millis(100)));
            let mut s = stream;
            let _ = s.write_all(
                b"HTTP/1.1 503 Service Unavailable\r\nRetry-After: 1\r\nContent-Length: 0\r\n\
                  Connection: close\r\n\r\n",
            );
            let _ = s.shutdown(Shutdown::Both);
            continue;
        }
        let s = shared.clone();
        let spawned = std::thread::Builder::new()
            .name("web-conn".into())
            .spawn(move || {
                serve(stream, &s);
                s.active.fetch_sub(1, Ordering::SeqCst);
            });
        if spawned.is_err() {
            shared.active.fetch_sub(1, Ordering::SeqCst);
            bump(&shared.counters.dropped);
        }
    }
}

/// One parsed request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// `GET` or `HEAD` (others are refused before this).
    pub head_only: bool,
    /// The path, without the query.
    pub path: String,
    /// The `cell` query parameter, decoded.
    pub cell: Option<String>,
}

/// Why a request head was refused: its status line and a short reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refusal {
    /// The status code.
    pub status: u16,
    /// The reason, sent as the body.
    pub why: &'static str,
}

/// Parses a request head (everything up to the blank line).
pub fn parse(head: &[u8]) -> Result<Request, Refusal> {
    let bad = |why| Refusal { status: 400, why };
    let text = std::str::from_utf8(head).map_err(|_| bad("the request is not text"))?;
    let line = text.split("\r\n").next().unwrap_or("");
    let mut parts = line.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad("the request line is not METHOD TARGET VERSION"));
    };
    if !version.starts_with("HTTP/1.") {
        return Err(bad("only HTTP/1.x is served"));
    }
    if !target.starts_with('/') {
        return Err(bad("the target is not a path"));
    }
    let head_only = match method {
        "GET" => false,
        "HEAD" => true,
        _ => {
            return Err(Refusal {
                status: 405,
                why: "read-only: GET and HEAD only",
            });
        }
    };
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let cell = query
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == "cell")
        .map(|(_, v)| decode(v))
        .transpose()
        .map_err(|_| bad("the cell name does not decode"))?
        .filter(|c| !c.is_empty());
    Ok(Request {
        head_only,
        path: path.to_string(),
        cell,
    })
}

/// Percent-decoding of a query value (`+` is a space).
fn decode(v: &str) -> Result<String, ()> {
    let b = v.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = b.get(i + 1..i + 3).ok_or(())?;
                let s = std::str::from_utf8(hex).map_err(|_| ())?;
                out.push(u8::from_str_radix(s, 16).map_err(|_| ())?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).map_err(|_| ())
}

/// Reads a request head: `Ok(None)` when the client closed or timed out first.
fn read_head(stream: &mut TcpStream, limit: usize) -> Result<Option<Vec<u8>>, Refusal> {
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 1024];
    loop {
        let n = match stream.read(&mut buf) {
            Ok(0) => return Ok(None),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => return Ok(None),
        };
        head.extend_from_slice(&buf[..n]);
        if let Some(end) = head.windows(4).position(|w| w == b"\r\n\r\n") {
            head.truncate(end);
            return Ok(Some(head));
        }
        if head.len() > limit {
            return Err(Refusal {
                status: 431,
                why: "the request head is too large",
            });
        }
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        204 => "No Content",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "Error",
    }
}

fn respond(
    stream: &mut TcpStream,
    status: u16,
    content_type: &str,
    body: &[u8],
    head_only: bool,
) -> std::io::Result<()> {
    let allow = if status == 405 {
        "Allow: GET, HEAD\r\n"
    } else {
        ""
    };
    let head = format!(
        "HTTP/1.1 {status} {}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\
         Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\n{allow}\
         Connection: close\r\n\r\n",
        reason(status),
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    if !head_only {
        stream.write_all(body)?;
    }
    stream.flush()
}

fn serve(mut stream: TcpStream, shared: &Shared) {
    let limits = shared.limits;
    let c = &shared.counters;
    let _ = stream.set_read_timeout(Some(limits.read_timeout));
    let _ = stream.set_write_timeout(Some(limits.write_timeout));
    let _ = stream.set_nodelay(true);
    let request = match read_head(&mut stream, limits.header_bytes).and_then(|h| match h {
        Some(h) => parse(&h).map(Some),
        None => Ok(None),
    }) {
        Ok(Some(r)) => r,
        Ok(None) => {
            bump(&c.dropped);
            return;
        }
        Err(refusal) => {
            bump(&c.requests);
            bump(&c.client_errors);
            let _ = respond(
                &mut stream,
                refusal.status,
                "text/plain; charset=utf-8",
                refusal.why.as_bytes(),
                false,
            );
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
    };
    bump(&c.requests);
    let hub = &shared.hub;
    let cell = request.cell.as_deref();
    let head_only = request.head_only;
    let done = match request.path.as_str() {
        "/" | "/index.html" => respond(
            &mut stream,
            200,
            "text/html; charset=utf-8",
            PAGE.as_bytes(),
            head_only,
        ),
        "/healthz" => respond(&mut stream, 200, "text/plain", b"ok", head_only),
        // Browsers ask for it unbidden: no icon, and no client error either.
        "/favicon.ico" => respond(&mut stream, 204, "image/x-icon", b"", head_only),
        "/state.json" => match serde_json::to_vec(&hub.state_of(cell)) {
            Ok(body) => respond(&mut stream, 200, "application/json", &body, head_only),
            Err(_) => respond(&mut stream, 500, "text/plain", b"state", head_only),
        },
        "/frame.jpg" => match hub.latest_picture(cell) {
            Some(p) => {
                bump(&c.pictures);
                respond(&mut stream, 200, p.content_type, &p.bytes, head_only)
            }
            None => {
                bump(&c.client_errors);
                respond(&mut stream, 404, "text/plain", b"no picture yet", head_only)
            }
        },
        "/events" if !head_only => events(&mut stream, shared, cell),
        "/events" => respond(&mut stream, 200, "text/event-stream", b"", true),
        _ => {
            bump(&c.client_errors);
            respond(
                &mut stream,
                404,
                "text/plain; charset=utf-8",
                b"unknown path",
                head_only,
            )
        }
    };
    if done.is_err() {
        // A client that did not read within the write timeout, or went away.
        bump(&c.dropped);
    }
    let _ = stream.shutdown(Shutdown::Both);
}

/// An event stream: the state now, then the state whenever it changed (at most every
/// `min_interval`, at least every `refresh`); until the client goes, a write times out, or
/// the server shuts down.
fn events(stream: &mut TcpStream, shared: &Shared, cell: Option<&str>) -> std::io::Result<()> {
    stream.write_all(
        b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\n\
          Connection: close\r\n\r\n",
    )?;
    let hub = &shared.hub;
    let limits = shared.limits;
    loop {
        let state = hub.state_of(cell);
        let seen = state.version;
        let json = serde_json::to_string(&state).map_err(std::io::Error::other)?;
        stream.write_all(format!("event: state\ndata: {json}\n\n").as_bytes())?;
        stream.flush()?;
        bump(&shared.counters.events);
        std::thread::sleep(limits.min_interval);
        if shared.shutdown.load(Ordering::SeqCst) || hub.wait_past(seen, limits.refresh).is_none() {
            return Ok(());
        }
    }
}

/// What a follower got (see [`follow`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Followed {
    /// State events read.
    pub events: u64,
    /// Pictures fetched.
    pub pictures: u64,
    /// Bytes read in all.
    pub bytes: u64,
}

/// One GET of `path` on `addr`: the whole response (head and body), read until the server
/// closes (every response of this server does).
pub fn get(addr: SocketAddr, path: &str) -> std::io::Result<Vec<u8>> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes())?;
    let mut out = Vec::new();
    s.read_to_end(&mut out)?;
    Ok(out)
}

/// Follows the page at `addr` as a browser does: the event stream of the first cell, and the
/// picture each time the state names a new frame; until `stop` says so or the server ends
/// the stream. `aod bench --observers web` runs one beside the web view, so that its cost is
/// measured with a client attached.
pub fn follow(addr: SocketAddr, stop: &dyn Fn() -> bool) -> std::io::Result<Followed> {
    let mut got = Followed::default();
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_read_timeout(Some(Duration::from_millis(200)))?;
    s.write_all(format!("GET /events HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes())?;
    let mut pending = Vec::new();
    let mut buf = vec![0u8; 64 * 1024];
    let mut shown: Option<u64> = None;
    while !stop() {
        let n = match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e),
        };
        got.bytes += n as u64;
        pending.extend_from_slice(&buf[..n]);
        while let Some(end) = pending.windows(2).position(|w| w == b"\n\n") {
            let event: Vec<u8> = pending.drain(..end + 2).collect();
            let Some(data) = event
                .split(|b| *b == b'\n')
                .find_map(|line| line.strip_prefix(b"data: "))
            else {
                continue;
            };
            got.events += 1;
            let seq = serde_json::from_slice::<serde_json::Value>(data)
                .ok()
                .and_then(|v| v.pointer("/view/frame/seq").and_then(|s| s.as_u64()));
            if let Some(seq) = seq
                && shown != Some(seq)
            {
                let picture = get(addr, &format!("/frame.jpg?seq={seq}"))?;
                got.bytes += picture.len() as u64;
                got.pictures += 1;
                shown = Some(seq);
            }
        }
    }
    Ok(got)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_get_with_a_cell_parses() {
        let r = parse(b"GET /events?x=1&cell=cell%2D1+a HTTP/1.1\r\nHost: x").unwrap();
        assert_eq!(r.path, "/events");
        assert_eq!(r.cell.as_deref(), Some("cell-1 a"));
        assert!(!r.head_only);
    }

    #[test]
    fn a_method_that_would_change_something_is_refused_with_405() {
        for m in ["POST", "PUT", "DELETE", "PATCH"] {
            let r = parse(format!("{m} / HTTP/1.1").as_bytes());
            assert_eq!(r.map_err(|e| e.status), Err(405), "{m}");
        }
    }

    #[test]
    fn malformed_request_lines_are_refused_with_400() {
        for head in [
            &b"GET"[..],
            b"GET / HTTP/1.1 extra",
            b"GET /",
            b"GET / SPDY/3",
            b"GET http://elsewhere/ HTTP/1.1",
            b"\xff\xfe / HTTP/1.1",
            b"GET /?cell=%zz HTTP/1.1",
        ] {
            assert_eq!(parse(head).map_err(|e| e.status), Err(400), "{head:?}");
        }
    }

    fn serving(limits: Limits) -> (Server, Arc<Hub>) {
        let hub = Arc::new(Hub::new());
        let server = Server::bind("127.0.0.1:0".parse().unwrap(), hub.clone(), limits).unwrap();
        (server, hub)
    }

    /// Sends `bytes` as they are and reads the answer to its end.
    fn raw(addr: SocketAddr, bytes: &[u8]) -> Vec<u8> {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        s.write_all(bytes).unwrap();
        let mut out = Vec::new();
        s.read_to_end(&mut out).unwrap();
        out
    }

    fn status(response: &[u8]) -> u16 {
        let text = String::from_utf8_lossy(response);
        text.split(' ')
            .nth(1)
            .and_then(|s| s.parse().ok())
            .unwrap_or(0)
    }

    fn body(response: &[u8]) -> &[u8] {
        let at = response.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
        &response[at + 4..]
    }

    #[test]
    fn the_page_its_state_and_its_health_are_served() {
        let (server, _hub) = serving(Limits::default());
        let addr = server.local_addr();
        let page = get(addr, "/").unwrap();
        assert_eq!(status(&page), 200);
        assert!(String::from_utf8_lossy(body(&page)).contains(r#"data-testid="camera""#));
        let state = get(addr, "/state.json").unwrap();
        let v: serde_json::Value = serde_json::from_slice(body(&state)).unwrap();
        assert_eq!(v["cells"], serde_json::json!([]));
        assert_eq!(body(&get(addr, "/healthz").unwrap()), b"ok");
    }

    #[test]
    fn an_unknown_path_is_404_and_a_missing_picture_too() {
        let (server, _hub) = serving(Limits::default());
        let addr = server.local_addr();
        assert_eq!(status(&get(addr, "/admin").unwrap()), 404);
        assert_eq!(status(&get(addr, "/frame.jpg").unwrap()), 404);
        assert_eq!(server.stats().client_errors, 2);
    }

    #[test]
    fn head_answers_without_a_body_and_post_is_refused() {
        let (server, _hub) = serving(Limits::default());
        let addr = server.local_addr();
        let head = raw(addr, b"HEAD / HTTP/1.1\r\n\r\n");
        assert_eq!((status(&head), body(&head).len()), (200, 0));
        let post = raw(
            addr,
            b"POST /state.json HTTP/1.1\r\nContent-Length: 2\r\n\r\n{}",
        );
        assert_eq!(status(&post), 405);
        assert!(String::from_utf8_lossy(&post).contains("Allow: GET, HEAD"));
    }

    #[test]
    fn garbage_is_answered_400() {
        let (server, _hub) = serving(Limits::default());
        let r = raw(server.local_addr(), b"\x00\x01garbage\r\n\r\n");
        assert_eq!(status(&r), 400);
    }

    #[test]
    fn a_request_head_over_the_limit_is_answered_431() {
        let (server, _hub) = serving(Limits::default());
        let mut req = b"GET / HTTP/1.1\r\nX-Long: ".to_vec();
        req.extend(std::iter::repeat_n(b'a', 20_000));
        req.extend_from_slice(b"\r\n\r\n");
        assert_eq!(status(&raw(server.local_addr(), &req)), 431);
    }

    #[test]
    fn connections_over_the_limit_are_refused_and_served_again_once_they_go() {
        let limits = Limits {
            connections: 4,
            ..Limits::default()
        };
        let (server, _hub) = serving(limits);
        let addr = server.local_addr();
        // Held open, sending nothing: each occupies its slot until its read timeout.
        let held: Vec<TcpStream> = (0..4).map(|_| TcpStream::connect(addr).unwrap()).collect();
        // The accepting thread takes them in order: wait until all four are taken.
        while server.shared.active.load(Ordering::SeqCst) < 4 {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(status(&get(addr, "/healthz").unwrap()), 503);
        drop(held);
        // Dropped by the clients: their threads see the end and free the slots.
        loop {
            let r = get(addr, "/healthz").unwrap();
            if status(&r) == 200 {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(server.stats().refused >= 1);
    }

    #[test]
    fn a_client_that_never_reads_its_events_is_dropped_and_never_holds_the_sources_back() {
        let limits = Limits {
            write_timeout: Duration::from_millis(200),
            min_interval: Duration::ZERO,
            ..Limits::default()
        };
        let (server, hub) = serving(limits);
        let mut idle = TcpStream::connect(server.local_addr()).unwrap();
        idle.write_all(b"GET /events HTTP/1.1\r\n\r\n").unwrap();
        // A belief makes every state a few kilobytes: the client's socket fills.
        let mut b = aod_pipeline::msg::BeliefHeader {
            dim: 6,
            ..Default::default()
        };
        b.covariance[0] = 1.0;
        let d = aod_pipeline::msg::DetectionMsg {
            position: [0.3, 0.0, 0.3],
            ..Default::default()
        };
        hub.record("c", "detection", &serde_json::to_vec(&d).unwrap());
        let mut offered = 0u64;
        while server.stats().dropped == 0 {
            b.header.step = offered % 4;
            hub.record("c", "belief", &serde_json::to_vec(&b).unwrap());
            offered += 1;
        }
        assert_eq!(hub.heard().records, offered + 1);
        drop(idle);
    }

    #[test]
    fn shutting_down_ends_the_event_streams() {
        let (server, _hub) = serving(Limits::default());
        let addr = server.local_addr();
        let reader = std::thread::spawn(move || get(addr, "/events").unwrap());
        while server.stats().events == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
        let stats = server.shutdown();
        let got = reader.join().unwrap();
        assert!(String::from_utf8_lossy(&got).contains("event: state"));
        assert_eq!(stats.events, 1);
    }
}
