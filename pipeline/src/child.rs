//! One child process, the one way this workspace starts one: spawned ([`Spawn`]), waited
//! for until it prints its ready line on stdout or stderr, its captured pipes drained on
//! threads of their own (so a chatty child never blocks on a full pipe, and what it wrote is
//! kept, the newest [`KEEP_BYTES`] of it), stopped (a signal, a grace period, SIGKILL), reaped
//! once, and its exit described ([`describe`]). A [`Child`] that is dropped unreaped is
//! SIGKILLed and reaped: no process outlives its owner.
//!
//! [`Observer`] is the contract of a process that watches a run from beside it (`aod record`,
//! `aod bridge`, `aod monitor --zenoh`): ready line on stdout, SIGTERM after the run, its
//! figures printed after the ready line.
//!
//! ```
//! use aod_pipeline::child::{Pipe, Spawn, Stream};
//! use std::process::Command;
//! use std::time::Duration;
//! let mut cmd = Command::new("sh");
//! cmd.args(["-c", "echo ready; echo figures; exec sleep 30"]);
//! let child = Spawn::new("example", cmd)
//!     .stdout(Pipe::Keep)
//!     .ready(Stream::Stdout, Some("ready"), Duration::from_secs(30))
//!     .start()?;
//! let ended = child.stop(nix::sys::signal::Signal::SIGTERM, Duration::from_secs(5))?;
//! assert_eq!((ended.stdout.trim(), ended.describe().as_str()), ("figures", "signal 15"));
//! # Ok::<(), aod_pipeline::child::ChildError>(())
//! ```

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use nix::sys::signal::Signal;
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The most of a captured stream that is kept: the newest bytes (older ones are dropped as
/// new ones come), so a child that writes without end costs bounded memory.
pub const KEEP_BYTES: usize = 1 << 20;

/// How often a wait with a limit looks at the child.
const POLL: Duration = Duration::from_millis(10);

/// How long, once the child has exited, its drains get to reach the end of its pipes: a
/// grandchild that inherited them may hold them open, and then what was read by then is
/// handed back.
const DRAIN_LIMIT: Duration = Duration::from_secs(2);

/// What went wrong with a child process; every variant names the child.
#[derive(Debug, thiserror::Error)]
pub enum ChildError {
    /// The process could not be started.
    #[error("{name}: cannot start {program}: {source}")]
    Spawn {
        /// The child's name.
        name: String,
        /// The program.
        program: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Its ready stream ended (it closed it or exited) before the ready line came.
    #[error("{name} ended ({status}) before it was ready{said}")]
    EndedEarly {
        /// The child's name.
        name: String,
        /// How it ended ([`describe`]).
        status: String,
        /// What it wrote on its captured streams, if anything (`; it said "…"`).
        said: String,
    },
    /// No ready line within the limit: it was killed.
    #[error("{name} was not ready within {within:?} and was killed{said}")]
    NotReady {
        /// The child's name.
        name: String,
        /// The limit.
        within: Duration,
        /// What it wrote on its captured streams, if anything (`; it said "…"`).
        said: String,
    },
    /// It did not end as its contract says (a non-zero status, or SIGKILLed after the grace).
    #[error("{name} {how}{said}")]
    Failed {
        /// The child's name.
        name: String,
        /// How it ended instead.
        how: String,
        /// What it wrote on its captured streams, if anything (`; it said "…"`).
        said: String,
    },
    /// Waiting for it failed.
    #[error("{name}: waiting for it: {source}")]
    Wait {
        /// The child's name.
        name: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// Where one of the child's output streams goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pipe {
    /// Nowhere (`/dev/null`; drained and dropped when it carries the ready line).
    Null,
    /// To this process's own stream (forwarded when it carries the ready line).
    Inherit,
    /// Drained on a thread and kept, the newest [`KEEP_BYTES`] ([`Child::said`]).
    Keep,
}

/// One of the child's output streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Its standard output.
    Stdout,
    /// Its standard error.
    Stderr,
}

/// The line a child prints once it is ready.
#[derive(Debug, Clone)]
struct Ready {
    on: Stream,
    /// The text of the line (surrounding white space aside); `None`: its first line.
    line: Option<String>,
    within: Duration,
}

/// How a child is started: its command, where its output goes, the ready line it is waited
/// for. Its standard input is always `/dev/null` (no child reads ours).
#[derive(Debug)]
pub struct Spawn {
    name: String,
    cmd: Command,
    stdout: Pipe,
    stderr: Pipe,
    merged: bool,
    ready: Option<Ready>,
}

impl Spawn {
    /// `cmd` (its arguments, environment and directory set) as the child `name` (in every
    /// error and warning), both output streams inherited.
    pub fn new(name: impl Into<String>, cmd: Command) -> Self {
        Spawn {
            name: name.into(),
            cmd,
            stdout: Pipe::Inherit,
            stderr: Pipe::Inherit,
            merged: false,
            ready: None,
        }
    }

    /// Where its standard output goes.
    pub fn stdout(mut self, pipe: Pipe) -> Self {
        self.stdout = pipe;
        self
    }

    /// Where its standard error goes.
    pub fn stderr(mut self, pipe: Pipe) -> Self {
        self.stderr = pipe;
        self.merged = false;
        self
    }

    /// Its standard error into the same pipe as its standard output (`2>&1`: one stream in
    /// the order written, kept as [`Stream::Stdout`]).
    pub fn stderr_to_stdout(mut self) -> Self {
        self.merged = true;
        self
    }

    /// [`Spawn::start`] returns once the child has printed `line` (`None`: any first line)
    /// on `on`; what it prints there before and after goes where that stream's [`Pipe`]
    /// says (a kept stream keeps only what follows the ready line). A child that ends that
    /// stream first, or is not ready `within`, is killed and the start fails.
    pub fn ready(mut self, on: Stream, line: Option<&str>, within: Duration) -> Self {
        self.ready = Some(Ready {
            on,
            line: line.map(str::to_string),
            within,
        });
        self
    }

    /// Starts the child (and, with [`Spawn::ready`], waits for its ready line).
    pub fn start(mut self) -> Result<Child, ChildError> {
        let ready_on = self.ready.as_ref().map(|r| r.on);
        let piped = |stream: Stream, pipe: Pipe| pipe == Pipe::Keep || ready_on == Some(stream);
        let out_piped = piped(Stream::Stdout, self.stdout);
        let spawn_error = |name: &str, cmd: &Command, source| ChildError::Spawn {
            name: name.to_string(),
            program: cmd.get_program().to_string_lossy().into_owned(),
            source,
        };
        // One OS pipe for both streams when merged (what `2>&1` does); the read end is
        // drained as stdout.
        let mut merged_read = None;
        if self.merged && out_piped {
            let (read, write) =
                std::io::pipe().map_err(|e| spawn_error(&self.name, &self.cmd, e))?;
            let write2 = write
                .try_clone()
                .map_err(|e| spawn_error(&self.name, &self.cmd, e))?;
            self.cmd.stdout(write).stderr(write2);
            merged_read = Some(read);
        } else {
            self.cmd.stdout(stdio(self.stdout, out_piped));
            if self.merged {
                // Where its stdout goes: nowhere, or our stdout.
                self.cmd.stderr(match self.stdout {
                    Pipe::Null => Stdio::null(),
                    Pipe::Inherit | Pipe::Keep => Stdio::from(std::io::stdout()),
                });
            } else {
                let err_piped = piped(Stream::Stderr, self.stderr);
                self.cmd.stderr(stdio(self.stderr, err_piped));
            }
        }
        self.cmd.stdin(Stdio::null());
        let spawned = self.cmd.spawn();
        // The write ends given to the child are closed here with the command (so the drain
        // sees the end when the child closes its copies).
        let mut inner = spawned.map_err(|e| spawn_error(&self.name, &self.cmd, e))?;
        drop(self.cmd);
        let mut drains = Vec::new();
        let ready_for = |s: Stream| self.ready.as_ref().filter(|r| r.on == s);
        if let Some(read) = merged_read {
            drains.push(Drain::start(
                Stream::Stdout,
                read,
                self.stdout,
                ready_for(Stream::Stdout),
            ));
        } else if let Some(out) = inner.stdout.take() {
            drains.push(Drain::start(
                Stream::Stdout,
                out,
                self.stdout,
                ready_for(Stream::Stdout),
            ));
        }
        if let Some(err) = inner.stderr.take() {
            drains.push(Drain::start(
                Stream::Stderr,
                err,
                self.stderr,
                ready_for(Stream::Stderr),
            ));
        }
        let mut child = Child {
            name: self.name,
            inner,
            status: None,
            drains,
        };
        if let Some(ready) = &self.ready {
            child.await_ready(ready)?;
        }
        Ok(child)
    }
}

/// The `Stdio` of a stream that is not merged.
fn stdio(pipe: Pipe, piped: bool) -> Stdio {
    match pipe {
        _ if piped => Stdio::piped(),
        Pipe::Null => Stdio::null(),
        Pipe::Inherit | Pipe::Keep => Stdio::inherit(),
    }
}

/// The newest bytes of a kept stream.
#[derive(Debug, Default)]
struct Kept {
    bytes: Vec<u8>,
}

impl Kept {
    fn push(&mut self, data: &[u8]) {
        self.bytes.extend_from_slice(data);
        // Trimmed in batches (at twice the bound), so a stream of small writes does not
        // move the buffer on every one.
        if self.bytes.len() > 2 * KEEP_BYTES {
            let cut = self.bytes.len() - KEEP_BYTES;
            self.bytes.drain(..cut);
        }
    }

    /// The newest [`KEEP_BYTES`] as text (the first line may be the end of a longer one).
    fn text(&self) -> String {
        let start = self.bytes.len().saturating_sub(KEEP_BYTES);
        String::from_utf8_lossy(&self.bytes[start..]).into_owned()
    }
}

/// What a drain thread tells the child's owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Event {
    /// The ready line came.
    Ready,
}

/// One captured stream, read on its own thread until its end.
#[derive(Debug)]
struct Drain {
    stream: Stream,
    kept: Arc<Mutex<Kept>>,
    /// [`Event::Ready`] once; disconnected when the thread has reached the stream's end.
    events: Receiver<Event>,
}

fn lock(kept: &Mutex<Kept>) -> MutexGuard<'_, Kept> {
    // A drain that panicked left valid bytes: every update is one push.
    kept.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Drain {
    fn start(
        stream: Stream,
        src: impl Read + Send + 'static,
        to: Pipe,
        ready: Option<&Ready>,
    ) -> Self {
        let kept = Arc::new(Mutex::new(Kept::default()));
        let (tx, events) = crossbeam_channel::bounded(1);
        let line = ready.map(|r| r.line.clone());
        let k = kept.clone();
        // A thread that cannot be started leaves the pipe undrained: the disconnected
        // channel then reads as the stream's end (the ready wait fails at once).
        let _ = std::thread::Builder::new()
            .name("child-drain".into())
            .spawn(move || drain(src, stream, to, line, &k, &tx));
        Drain {
            stream,
            kept,
            events,
        }
    }
}

/// Reads `src` to its end: first line by line until the ready line (when `ready` is some;
/// the text it must have, `None` for any), then in large chunks; everything goes where `to`
/// says.
fn drain(
    src: impl Read,
    stream: Stream,
    to: Pipe,
    ready: Option<Option<String>>,
    kept: &Mutex<Kept>,
    events: &Sender<Event>,
) {
    let mut reader = BufReader::with_capacity(64 * 1024, src);
    let put = |bytes: &[u8]| match to {
        Pipe::Null => {}
        Pipe::Keep => lock(kept).push(bytes),
        // Forwarded as the child wrote it; our own stream closed is no reason to stop
        // draining.
        Pipe::Inherit => {
            let _ = match stream {
                Stream::Stdout => std::io::stdout().lock().write_all(bytes),
                Stream::Stderr => std::io::stderr().lock().write_all(bytes),
            };
        }
    };
    if let Some(want) = ready {
        let mut line = Vec::new();
        loop {
            line.clear();
            // A line is at most what is kept: a child that writes without a newline
            // cannot make this buffer grow without bound.
            match (&mut reader)
                .take(KEEP_BYTES as u64)
                .read_until(b'\n', &mut line)
            {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
            put(&line);
            let text = String::from_utf8_lossy(&line);
            if want.as_deref().is_none_or(|w| text.trim() == w) {
                // What is kept is what follows the ready line.
                *lock(kept) = Kept::default();
                let _ = events.send(Event::Ready);
                break;
            }
        }
    }
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        match reader.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => put(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}

/// How a child ended, and what it wrote on its kept streams.
#[derive(Debug, Clone)]
pub struct Ended {
    /// Its exit status.
    pub status: ExitStatus,
    /// It did not exit within its grace and was SIGKILLed.
    pub killed: bool,
    /// Its kept standard output (with [`Spawn::ready`] on it: what followed the ready line).
    pub stdout: String,
    /// Its kept standard error.
    pub stderr: String,
}

impl Ended {
    /// `exit status N` or `signal N` ([`describe`]).
    pub fn describe(&self) -> String {
        describe(self.status)
    }

    /// The last `n` non-empty lines it wrote on its kept streams (stdout's, then stderr's),
    /// joined by ` | `: for an error message.
    pub fn tail(&self, n: usize) -> String {
        tail(&[&self.stdout, &self.stderr], n)
    }
}

/// The last `n` non-empty lines of `texts` taken one after the other, joined by ` | `.
fn tail(texts: &[&str], n: usize) -> String {
    let lines: Vec<&str> = texts
        .iter()
        .flat_map(|t| t.lines())
        .filter(|l| !l.trim().is_empty())
        .collect();
    lines[lines.len().saturating_sub(n)..].join(" | ")
}

/// `exit status N`, or `signal N` for a process a signal ended.
pub fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown".into(),
    }
}

/// A running (or exited, not yet dropped) child process.
#[derive(Debug)]
pub struct Child {
    name: String,
    inner: std::process::Child,
    /// Set once it has been reaped: its pid may then belong to another process, so it is
    /// never signalled again.
    status: Option<ExitStatus>,
    drains: Vec<Drain>,
}

impl Child {
    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.inner.id()
    }

    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Sends `signal` unless it has been reaped (an exited child not yet reaped keeps its
    /// pid, so the signal cannot reach another process); whether it was sent.
    pub fn signal(&self, signal: Signal) -> bool {
        if self.status.is_some() {
            return false;
        }
        let Ok(pid) = i32::try_from(self.inner.id()) else {
            return false;
        };
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), signal).is_ok()
    }

    /// Its exit status if it has exited (reaped then), without waiting.
    pub fn try_wait(&mut self) -> Result<Option<ExitStatus>, ChildError> {
        if self.status.is_none() {
            self.status = self.inner.try_wait().map_err(|e| self.wait_error(e))?;
        }
        Ok(self.status)
    }

    /// Waits at most `limit` for it to exit; its status if it did (reaped then).
    pub fn wait_within(&mut self, limit: Duration) -> Result<Option<ExitStatus>, ChildError> {
        let until = Instant::now() + limit;
        loop {
            if let Some(s) = self.try_wait()? {
                return Ok(Some(s));
            }
            if Instant::now() >= until {
                return Ok(None);
            }
            std::thread::sleep(POLL);
        }
    }

    /// SIGKILLs it (unless it has exited already) and reaps it.
    pub fn kill(&mut self) -> Result<ExitStatus, ChildError> {
        if let Some(s) = self.try_wait()? {
            return Ok(s);
        }
        // It may exit between the look and the kill: it is not reaped yet, so the signal
        // reaches it (a zombie) and nothing else.
        let _ = self.inner.kill();
        let s = self.inner.wait().map_err(|e| self.wait_error(e))?;
        self.status = Some(s);
        Ok(s)
    }

    /// Sends `signal`, waits at most `grace` for it to exit, SIGKILLs it if it has not.
    pub fn stop(self, signal: Signal, grace: Duration) -> Result<Ended, ChildError> {
        self.signal(signal);
        self.finish(grace)
    }

    /// Waits at most `limit` for it to exit by itself, SIGKILLs it if it has not; its
    /// status and what it wrote.
    pub fn finish(mut self, limit: Duration) -> Result<Ended, ChildError> {
        let (status, killed) = match self.wait_within(limit)? {
            Some(s) => (s, false),
            None => (self.kill()?, true),
        };
        let until = Instant::now() + DRAIN_LIMIT;
        for d in &self.drains {
            // Ready events are spent; the end of the stream is a disconnection.
            while let Ok(Event::Ready) = d
                .events
                .recv_timeout(until.saturating_duration_since(Instant::now()))
            {}
        }
        Ok(Ended {
            status,
            killed,
            stdout: self.said(Stream::Stdout),
            stderr: self.said(Stream::Stderr),
        })
    }

    /// What it has written on `stream` so far, if that stream is kept (empty otherwise);
    /// with a ready line on it, what followed that line.
    pub fn said(&self, stream: Stream) -> String {
        self.drains
            .iter()
            .find(|d| d.stream == stream)
            .map(|d| lock(&d.kept).text())
            .unwrap_or_default()
    }

    /// `; it said "…"` with the last lines it wrote on its kept streams, or nothing.
    fn said_note(&self) -> String {
        let (out, err) = (self.said(Stream::Stdout), self.said(Stream::Stderr));
        let t = tail(&[&out, &err], 6);
        if t.is_empty() {
            String::new()
        } else {
            format!("; it said {t:?}")
        }
    }

    fn wait_error(&self, source: std::io::Error) -> ChildError {
        ChildError::Wait {
            name: self.name.clone(),
            source,
        }
    }

    /// Waits for the ready line of `ready`; a child that is not ready is killed.
    fn await_ready(&mut self, ready: &Ready) -> Result<(), ChildError> {
        let Some(events) = self
            .drains
            .iter()
            .find(|d| d.stream == ready.on)
            .map(|d| d.events.clone())
        else {
            return Ok(());
        };
        match events.recv_timeout(ready.within) {
            Ok(Event::Ready) => Ok(()),
            Err(RecvTimeoutError::Disconnected) => {
                // The stream ended: it is exiting, or it closed the stream and lives on.
                let status = match self.wait_within(Duration::from_secs(1))? {
                    Some(s) => s,
                    None => self.kill()?,
                };
                Err(ChildError::EndedEarly {
                    name: self.name.clone(),
                    status: describe(status),
                    said: self.said_note(),
                })
            }
            Err(RecvTimeoutError::Timeout) => {
                self.kill()?;
                Err(ChildError::NotReady {
                    name: self.name.clone(),
                    within: ready.within,
                    said: self.said_note(),
                })
            }
        }
    }
}

impl Drop for Child {
    /// A child still running when its owner lets go (an early return, an error) is
    /// SIGKILLed and reaped.
    fn drop(&mut self) {
        if self.status.is_none() {
            let _ = self.inner.kill();
            let _ = self.inner.wait();
        }
    }
}

/// A process beside a run that watches it (`aod record`, `aod bridge`, `aod monitor
/// --zenoh`, the bench's observers): started, and subscribed, before the stages, stopped
/// after them. Its contract: its first line on stdout says it is ready (subscribed); on
/// SIGTERM it finishes its output, prints its figures (one JSON line for AOD's own) and exits
/// 0 within [`Observer::GRACE`]. Its standard error is ours.
#[derive(Debug)]
pub struct Observer(Child);

impl Observer {
    /// How long an observer may take to say it is ready.
    pub const READY_WITHIN: Duration = Duration::from_secs(60);
    /// How long an observer may take, after SIGTERM, to finish its output and exit.
    pub const GRACE: Duration = Duration::from_secs(60);

    /// Starts `cmd` as the observer `name` and waits for its ready line: `ready` (its text),
    /// or whatever its first line says (`None`).
    pub fn start(name: &str, cmd: Command, ready: Option<&str>) -> Result<Self, ChildError> {
        Spawn::new(name, cmd)
            .stdout(Pipe::Keep)
            .stderr(Pipe::Inherit)
            .ready(Stream::Stdout, ready, Self::READY_WITHIN)
            .start()
            .map(Observer)
    }

    /// Its name.
    pub fn name(&self) -> &str {
        self.0.name()
    }

    /// SIGTERM, then its figures: what it printed after its ready line, trimmed. An error
    /// if it had to be killed or did not exit 0.
    pub fn stop(self) -> Result<String, ChildError> {
        let name = self.0.name.clone();
        let ended = self.0.stop(Signal::SIGTERM, Self::GRACE)?;
        let said = ended.stdout.trim().to_string();
        let how = if ended.killed {
            format!(
                "did not stop within {:?} of SIGTERM and was killed",
                Self::GRACE
            )
        } else if !ended.status.success() {
            format!("failed ({})", ended.describe())
        } else {
            return Ok(said);
        };
        Err(ChildError::Failed {
            name,
            how,
            said: if said.is_empty() {
                String::new()
            } else {
                format!("; it said {said:?}")
            },
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use std::path::Path;

    fn sh(script: &str) -> Command {
        let mut cmd = Command::new("/bin/sh");
        cmd.args(["-c", script]);
        cmd
    }

    fn gone(pid: u32) -> bool {
        // Reaped: no /proc entry (not even a zombie's).
        !Path::new(&format!("/proc/{pid}")).exists()
    }

    const WITHIN: Duration = Duration::from_secs(30);

    /// `script` started as `name`, its stdout kept, waited for until it prints `ready` there.
    fn ready_on_stdout(
        name: &str,
        script: &str,
        ready: Option<&str>,
        within: Duration,
    ) -> Result<Child, ChildError> {
        Spawn::new(name, sh(script))
            .stdout(Pipe::Keep)
            .ready(Stream::Stdout, ready, within)
            .start()
    }

    #[test]
    fn a_child_is_ready_once_it_prints_its_ready_line_on_stdout() {
        let script = "echo starting; echo ready; echo after; exec sleep 30";
        let c = ready_on_stdout("t", script, Some("ready"), WITHIN).unwrap();
        let ended = c.stop(Signal::SIGTERM, WITHIN).unwrap();
        // What is kept is what followed the ready line.
        assert_eq!(ended.stdout, "after\n");
    }

    #[test]
    fn a_ready_line_on_stderr_is_waited_for_too() {
        // It exits by itself: what it wrote after the ready line is all drained by then (a
        // SIGTERM right after the ready line could land before `more` is written).
        let c = Spawn::new("t", sh("echo ready >&2; echo more >&2"))
            .stdout(Pipe::Null)
            .stderr(Pipe::Keep)
            .ready(Stream::Stderr, None, WITHIN)
            .start()
            .unwrap();
        let ended = c.finish(WITHIN).unwrap();
        assert_eq!(ended.stderr, "more\n");
    }

    #[test]
    fn a_child_that_never_prints_its_ready_line_is_killed_after_the_limit() {
        let script = "echo something-else; exec sleep 30";
        let e =
            ready_on_stdout("mute", script, Some("ready"), Duration::from_millis(300)).unwrap_err();
        match &e {
            ChildError::NotReady { name, said, .. } => {
                assert_eq!(name, "mute");
                assert!(said.contains("something-else"), "{e}");
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn a_child_that_exits_before_it_is_ready_says_how_it_ended() {
        let e = ready_on_stdout("quitter", "echo oops; exit 3", Some("ready"), WITHIN).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, ChildError::EndedEarly { .. }) && text.contains("exit status 3"),
            "{text}"
        );
        assert!(text.contains("oops"), "{text}");
    }

    #[test]
    fn a_missing_program_is_a_spawn_error_naming_the_child() {
        let e = Spawn::new("ghost", Command::new("/no/such/program"))
            .start()
            .unwrap_err();
        assert!(
            matches!(&e, ChildError::Spawn { name, .. } if name == "ghost"),
            "{e}"
        );
    }

    #[test]
    fn a_child_that_ignores_sigterm_is_killed_after_the_grace() {
        let script = "trap '' TERM; echo ready; while :; do sleep 0.05; done";
        let c = ready_on_stdout("stubborn", script, None, WITHIN).unwrap();
        let pid = c.pid();
        let ended = c.stop(Signal::SIGTERM, Duration::from_millis(200)).unwrap();
        assert!(ended.killed);
        assert_eq!(ended.describe(), "signal 9");
        assert!(gone(pid), "pid {pid} not reaped");
    }

    #[test]
    fn a_child_that_writes_megabytes_to_stderr_never_blocks() {
        // 8 MiB on stderr, far more than a pipe holds, then a clean exit.
        let c = Spawn::new(
            "chatty",
            sh("head -c 8388608 /dev/zero | tr '\\0' 'x' >&2; echo; echo done >&2"),
        )
        .stdout(Pipe::Null)
        .stderr(Pipe::Keep)
        .start()
        .unwrap();
        let ended = c.finish(Duration::from_secs(60)).unwrap();
        assert!(!ended.killed, "it blocked on its pipe");
        assert!(ended.status.success());
        // The newest bytes are kept, bounded.
        assert!(ended.stderr.len() <= KEEP_BYTES, "{}", ended.stderr.len());
        assert!(ended.stderr.ends_with("done\n"));
    }

    #[test]
    fn merged_streams_are_kept_in_the_order_written() {
        let c = Spawn::new("both", sh("echo one; echo two >&2; echo three"))
            .stdout(Pipe::Keep)
            .stderr_to_stdout()
            .start()
            .unwrap();
        let ended = c.finish(WITHIN).unwrap();
        assert_eq!(ended.stdout, "one\ntwo\nthree\n");
        assert_eq!(ended.stderr, "");
    }

    #[test]
    fn the_tail_is_the_last_non_empty_lines_of_both_streams() {
        assert_eq!(tail(&["a\n\nb\n", "c\n"], 2), "b | c");
    }

    #[test]
    fn a_reaped_child_is_not_signalled_again() {
        let mut c = Spawn::new("t", sh("exit 0")).start().unwrap();
        assert!(c.wait_within(WITHIN).unwrap().is_some());
        assert!(!c.signal(Signal::SIGKILL));
    }

    #[test]
    fn a_dropped_child_is_killed_and_reaped() {
        let c = Spawn::new("t", sh("exec sleep 30")).start().unwrap();
        let pid = c.pid();
        drop(c);
        assert!(gone(pid), "pid {pid} outlived its owner");
    }

    #[test]
    fn an_exit_is_described_by_its_status_or_its_signal() {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(describe(ExitStatus::from_raw(2 << 8)), "exit status 2");
        assert_eq!(describe(ExitStatus::from_raw(9)), "signal 9");
    }

    #[test]
    fn an_observer_hands_back_its_figures_after_sigterm() {
        let o = Observer::start(
            "obs",
            sh("trap 'echo \"{\\\"n\\\":1}\"; exit 0' TERM; echo ready; while :; do sleep 0.01; done"),
            Some("ready"),
        )
        .unwrap();
        assert_eq!(o.stop().unwrap(), "{\"n\":1}");
    }

    #[test]
    fn an_observer_that_fails_on_sigterm_is_an_error_with_what_it_said() {
        let o = Observer::start(
            "obs",
            sh("trap 'echo broken; exit 2' TERM; echo ready; while :; do sleep 0.01; done"),
            None,
        )
        .unwrap();
        let e = o.stop().unwrap_err().to_string();
        assert!(
            e.contains("obs failed (exit status 2)") && e.contains("broken"),
            "{e}"
        );
    }
}
