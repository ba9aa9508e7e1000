//! What the end-to-end tests share, so that each test reads set up → act → assert:
//!
//! - [`Domain`]: a test's own iceoryx2 domain (a temp dir and a unique prefix), removed with it;
//! - [`CellConfig`]: a shipped config moved into a domain ([`Domain::shipped`]) and made small
//!   and fast ([`Domain::fast`]), with the test's edits;
//! - [`Running`]: `aod run --json` as a real process under a watchdog, its stage processes, and
//!   [`Run`], what it left, after the checks that no process and no shared memory of it stays;
//! - [`StageProcess`]: `aod stage NAME` on its own; [`aod`]: any other `aod` command;
//! - [`onnx_runtime`]: the ONNX Runtime library scripts/setup.sh installs.
//!
//! ```ignore
//! let d = Domain::new("crash");
//! let r = d.oracle(12).run_with_faults(&["crash:estimate@step=5"]);
//! r.assert_completed();
//! assert_eq!(r.restarts_of("estimate"), 1, "{}", r.json);
//! ```

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, dead_code)]

use nix::sys::signal::Signal;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The `aod` binary under test.
pub const AOD: &str = env!("CARGO_BIN_EXE_aod");

/// How long one `aod` command of a test may take before its watchdog kills it (a watchdog, not
/// a timing assertion).
pub const WATCHDOG: Duration = Duration::from_secs(240);

/// How long a test waits for a state of the processes it drives (stages up, stages gone).
const WAIT: Duration = Duration::from_secs(60);

/// The five stages, as the CLI names them.
pub const STAGES: [&str; 5] = ["arm", "capture", "detect", "estimate", "plan"];

/// The repository root.
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else the cache scripts/setup.sh fills. A test
/// that needs it fails here, naming what is missing, when neither is there.
pub fn onnx_runtime() -> PathBuf {
    let p = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".cache/onnxruntime/libonnxruntime.so"));
    assert!(
        p.is_file(),
        "ONNX Runtime library {} missing: run scripts/setup.sh (it prints the path to set as \
         ORT_DYLIB_PATH)",
        p.display()
    );
    p
}

/// Starts `cmd` with stdout piped and waits for its first stdout line, which must be
/// `ready`; the rest of stdout stays readable in the returned reader.
pub fn ready_line(
    cmd: &mut Command,
    ready: &str,
) -> (Child, std::io::BufReader<std::process::ChildStdout>) {
    use std::io::BufRead;
    let mut child = cmd.stdout(Stdio::piped()).spawn().unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), ready, "{cmd:?} did not start");
    (child, out)
}

/// A TCP port free on 127.0.0.1 now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind(("127.0.0.1", 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A test's own domain: a temp dir (configs, summaries, iceoryx2 root) and a unique prefix.
pub struct Domain {
    pub dir: tempfile::TempDir,
    pub prefix: String,
}

impl Domain {
    pub fn new(name: &str) -> Self {
        Domain {
            dir: tempfile::tempdir().unwrap(),
            prefix: format!("f{}{name}_", std::process::id()),
        }
    }

    /// The domain's iceoryx2 root.
    pub fn ipc_root(&self) -> String {
        format!("{}/iox/", self.dir.path().display())
    }

    /// `config/<name>` as shipped, moved into this domain: its `[ipc]` root and prefix are the
    /// domain's, and its relative paths (scenario, scene, replay, model) are made absolute.
    pub fn shipped(&self, name: &str) -> CellConfig<'_> {
        let config = root().join("config");
        let text = std::fs::read_to_string(config.join(name)).unwrap();
        let mut cell = CellConfig {
            domain: self,
            table: toml::from_str(&text).unwrap(),
        };
        for key in [
            "scenario",
            "capture.scene",
            "capture.mcap",
            "detect.detector.model",
        ] {
            if let Some(relative) = cell.get(key).and_then(|v| v.as_str()) {
                let absolute = config.join(relative).display().to_string();
                cell = cell.set(key, absolute);
            }
        }
        cell.set("ipc.root", self.ipc_root())
            .set("ipc.prefix", self.prefix.clone())
    }

    /// [`Domain::shipped`], made small and fast: 160x120 frames, 300 particles, 5 ms moves,
    /// 50 ms heartbeats, quick restarts and stops. It still stops at the target as shipped;
    /// [`CellConfig::steps`] fixes the number of steps instead.
    pub fn fast(&self, name: &str) -> CellConfig<'_> {
        self.shipped(name)
            .set("ipc.heartbeat_ms", 50)
            .set("capture.width", 160)
            .set("capture.height", 120)
            .set("estimate.particles", 300)
            .set("arm.move_time_ms", 5.0)
            .set("supervisor.backoff_ms", 20)
            .set("supervisor.heartbeat_timeout_ms", 3000)
            .set("supervisor.stop_timeout_ms", 3000)
    }

    /// config/mock-oracle.toml, [fast](Domain::fast), for `steps` steps.
    pub fn oracle(&self, steps: u64) -> CellConfig<'_> {
        self.fast("mock-oracle.toml").steps(steps)
    }

    /// `aod ARGS` in this domain, not started: its iceoryx2 root and prefix in the environment
    /// (`AOD_IPC_ROOT`, `AOD_IPC_PREFIX`: what `aod bench` runs its cases in), stdout and
    /// stderr piped.
    pub fn command(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(AOD);
        cmd.args(args)
            .env("AOD_IPC_ROOT", self.ipc_root())
            .env("AOD_IPC_PREFIX", &self.prefix)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        cmd
    }

    /// [`Domain::command`] of `aod bench --config config/bench.toml ARGS`.
    pub fn bench(&self, args: &[&str]) -> Command {
        let config = root().join("config/bench.toml");
        let mut cmd = self.command(&["bench", "--config", config.to_str().unwrap()]);
        cmd.args(args);
        cmd
    }

    /// What of this domain is in /dev/shm.
    pub fn shm_leftovers(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&self.prefix))
            .collect()
    }

    /// Starts `aod run --config CONFIG --json SUMMARY ARGS...`.
    pub fn spawn(&self, config: &Path, args: &[&str]) -> Running<'_> {
        self.spawn_with_env(config, args, &[])
    }

    /// [`Domain::spawn`] with these variables in `aod run`'s environment.
    pub fn spawn_with_env(
        &self,
        config: &Path,
        args: &[&str],
        env: &[(&str, &std::ffi::OsStr)],
    ) -> Running<'_> {
        let json = self.dir.path().join("summary.json");
        let _ = std::fs::remove_file(&json);
        let child = Command::new(AOD)
            .envs(env.iter().copied())
            .arg("run")
            .arg("--config")
            .arg(config)
            .arg("--json")
            .arg(&json)
            .args(args)
            // The run directory (checkpoints, arm log) goes into the domain, so that a run
            // killed as a power cut would leave nothing in the machine's /tmp.
            .env("TMPDIR", self.dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut child = child;
        let stderr = Stderr::read(child.stderr.take());
        Running {
            domain: self,
            config: config.to_path_buf(),
            json,
            child,
            stderr,
        }
    }

    /// `aod run` on `config` to the end ([`Running::wait`]).
    pub fn run(&self, config: &Path, args: &[&str]) -> Run {
        self.spawn(config, args).wait()
    }

    /// Starts `aod stage STAGE --config CONFIG` on its own.
    pub fn stage(&self, stage: &str, config: &Path) -> StageProcess {
        let child = Command::new(AOD)
            .args(["stage", stage, "--config"])
            .arg(config)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        StageProcess { child }
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        for n in self.shm_leftovers() {
            let _ = std::fs::remove_file(Path::new("/dev/shm").join(n));
        }
    }
}

/// A pipeline config of a test, in its domain: a shipped file with the test's edits.
pub struct CellConfig<'a> {
    domain: &'a Domain,
    table: toml::Table,
}

impl<'a> CellConfig<'a> {
    /// A fixed number of steps: `max_steps = n` and `stop_at_target = false`.
    pub fn steps(self, n: u64) -> Self {
        self.set("max_steps", n as i64).set("stop_at_target", false)
    }

    /// Sets a dotted key (`"arm.move_time_ms"`), making the tables on the way.
    pub fn set(mut self, key: &str, value: impl Into<toml::Value>) -> Self {
        let (tables, last) = match key.rsplit_once('.') {
            Some((tables, last)) => (Some(tables), last),
            None => (None, key),
        };
        let mut t = &mut self.table;
        for name in tables.into_iter().flat_map(|k| k.split('.')) {
            t = t
                .entry(name)
                .or_insert(toml::Value::Table(Default::default()))
                .as_table_mut()
                .unwrap_or_else(|| panic!("`{name}` of `{key}` is not a table"));
        }
        t.insert(last.into(), value.into());
        self
    }

    /// The value of a dotted key, if the config has one.
    pub fn get(&self, key: &str) -> Option<&toml::Value> {
        let mut parts = key.split('.');
        let first = self.table.get(parts.next()?)?;
        parts.try_fold(first, |v, k| v.get(k))
    }

    /// Adds a fault plan, given as the TOML of its `[[faults]]` entries.
    pub fn faults(self, entries: &str) -> Self {
        let t: toml::Table = toml::from_str(entries).unwrap();
        self.set("faults", t["faults"].clone())
    }

    /// Writes the config to the domain's `pipeline.toml`; returns its path.
    pub fn write(&self) -> PathBuf {
        let path = self.domain.dir.path().join("pipeline.toml");
        std::fs::write(&path, toml::to_string(&self.table).unwrap()).unwrap();
        path
    }

    /// Writes the config and starts `aod run` on it ([`Domain::spawn`]).
    pub fn spawn(&self, args: &[&str]) -> Running<'a> {
        self.domain.spawn(&self.write(), args)
    }

    /// [`CellConfig::spawn`] with these variables in `aod run`'s environment.
    pub fn spawn_with_env(&self, args: &[&str], env: &[(&str, &std::ffi::OsStr)]) -> Running<'a> {
        self.domain.spawn_with_env(&self.write(), args, env)
    }

    /// Writes the config and runs `aod run ARGS...` on it to the end ([`Running::wait`]).
    pub fn run(&self, args: &[&str]) -> Run {
        self.spawn(args).wait()
    }

    /// [`CellConfig::run`] with a `--fault SPEC` for each of `specs`.
    pub fn run_with_faults(&self, specs: &[&str]) -> Run {
        let args: Vec<&str> = specs.iter().flat_map(|s| ["--fault", s]).collect();
        self.run(&args)
    }
}

/// A child's stderr, read line by line on a thread as it comes, so that a test can wait for
/// what the child says (`aod run`'s progress lines) instead of sleeping.
#[derive(Clone)]
struct Stderr(std::sync::Arc<(std::sync::Mutex<(String, bool)>, std::sync::Condvar)>);

impl Stderr {
    fn read(pipe: Option<impl Read + Send + 'static>) -> Self {
        let shared = Stderr(Default::default());
        let writer = shared.clone();
        std::thread::spawn(move || {
            if let Some(pipe) = pipe {
                for line in std::io::BufRead::lines(std::io::BufReader::new(pipe)) {
                    let Ok(line) = line else { break };
                    let (text, signal) = &*writer.0;
                    let mut t = text.lock().unwrap();
                    t.0.push_str(&line);
                    t.0.push('\n');
                    signal.notify_all();
                }
            }
            let (text, signal) = &*writer.0;
            text.lock().unwrap().1 = true;
            signal.notify_all();
        });
        shared
    }

    /// Waits (at most [`WAIT`]) until `done(text so far, at its end)` holds; its last answer.
    fn wait_until(&self, done: impl Fn(&str, bool) -> bool) -> (bool, String) {
        let (text, signal) = &*self.0;
        let start = Instant::now();
        let mut t = text.lock().unwrap();
        loop {
            if done(&t.0, t.1) || t.1 || start.elapsed() > WAIT {
                return (done(&t.0, t.1), t.0.clone());
            }
            t = signal
                .wait_timeout(t, Duration::from_millis(100))
                .unwrap()
                .0;
        }
    }
}

/// A started `aod run`.
pub struct Running<'a> {
    domain: &'a Domain,
    config: PathBuf,
    json: PathBuf,
    child: Child,
    stderr: Stderr,
}

impl Running<'_> {
    /// The supervisor's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The supervisor's five stage processes (pid, command line), once all are up; fails the
    /// test when they are not up within a minute.
    pub fn stages(&self) -> Vec<(u32, String)> {
        let start = Instant::now();
        loop {
            // A child between fork and exec still shows the supervisor's command line.
            let mut c = children_of(self.pid());
            c.retain(|(_, cmd)| cmd.contains(" stage "));
            if c.len() >= STAGES.len() {
                return c;
            }
            assert!(
                start.elapsed() < WAIT,
                "the supervisor's five stages never came up: {c:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The process id of one stage.
    pub fn stage_pid(&self, stage: &str) -> u32 {
        let children = self.stages();
        children
            .iter()
            .find(|(_, cmd)| cmd.contains(&format!(" stage {stage} ")))
            .map(|(p, _)| *p)
            .unwrap_or_else(|| panic!("no {stage} stage in {children:?}"))
    }

    /// SIGKILLs one stage.
    pub fn kill_stage(&self, stage: &str) {
        signal(self.stage_pid(stage), Signal::SIGKILL);
    }

    /// Sends `sig` to the supervisor.
    pub fn signal(&self, sig: Signal) {
        signal(self.pid(), sig);
    }

    /// Waits until the run has reported step `step` on its progress lines (so it needs no
    /// `--quiet`); fails the test when the run ends first or not within a minute.
    pub fn wait_for_step(&self, step: u64) {
        let line = format!("step {step:>3} ");
        let (seen, text) = self.stderr.wait_until(|t, _| t.contains(&line));
        assert!(seen, "the run never reported step {step}:\n{text}");
    }

    /// Waits for the run to end under the watchdog; then checks that no process of it is left
    /// and nothing of its domain stays in /dev/shm.
    pub fn wait(self) -> Run {
        let mut exit = Exit::of(wait_with_watchdog(self.child, WATCHDOG));
        let (ended, stderr) = self.stderr.wait_until(|_, end| end);
        assert!(
            ended,
            "a process the run left still holds its stderr:\n{stderr}"
        );
        exit.stderr = stderr;
        let left = processes_mentioning(self.config.to_str().unwrap());
        assert!(
            left.is_empty(),
            "processes left: {left:?}\nstderr:\n{}",
            exit.stderr
        );
        let shm = self.domain.shm_leftovers();
        assert!(
            shm.is_empty(),
            "left in /dev/shm: {shm:?}\nstderr:\n{}",
            exit.stderr
        );
        let json = std::fs::read_to_string(&self.json)
            .map(|t| serde_json::from_str(&t).unwrap())
            .unwrap_or(serde_json::Value::Null);
        Run {
            code: exit.code,
            stdout: exit.stdout,
            stderr: exit.stderr,
            json,
        }
    }

    /// SIGKILLs the supervisor alone (an OOM kill) and waits until its stages have stopped
    /// by themselves (they watch it); fails the test when one is still there after a minute.
    /// What they leave behind stays.
    pub fn kill_supervisor(mut self) {
        let stages = self.stages();
        signal(self.pid(), Signal::SIGKILL);
        self.child.wait().unwrap();
        let start = Instant::now();
        while !stages.iter().all(|(p, _)| gone(*p)) {
            assert!(
                start.elapsed() < WAIT,
                "stages outlived their supervisor: {stages:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILLs the supervisor and its stages at once, as a power cut would, and waits until
    /// all of them are gone. What they leave behind stays.
    pub fn kill_all(mut self) {
        let stages = self.stages();
        signal(self.pid(), Signal::SIGKILL);
        for (p, _) in &stages {
            signal(*p, Signal::SIGKILL);
        }
        self.child.wait().unwrap();
        let start = Instant::now();
        while !stages.iter().all(|(p, _)| gone(*p)) {
            assert!(
                start.elapsed() < WAIT,
                "stages survived SIGKILL: {stages:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// `aod stage NAME` started on its own.
pub struct StageProcess {
    child: Child,
}

impl StageProcess {
    /// The stage's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits for the stage to exit by itself, under the watchdog.
    pub fn wait(self) -> Exit {
        Exit::of(wait_with_watchdog(self.child, WATCHDOG))
    }

    /// SIGTERMs the stage and waits for it under the watchdog.
    pub fn stop(self) -> Exit {
        signal(self.pid(), Signal::SIGTERM);
        Exit::of(wait_with_watchdog(self.child, WATCHDOG))
    }
}

/// What a finished `aod` command left.
pub struct Exit {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl Exit {
    fn of(out: Output) -> Self {
        Exit {
            code: out.status.code(),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        }
    }

    /// Fails the test, with the command's output, unless it exited with `code`.
    pub fn assert_exit(&self, code: i32) {
        let output = format!("stdout:\n{}\nstderr:\n{}", self.stdout, self.stderr);
        assert_exit_status(self.code, code, &output);
    }

    /// Fails the test unless the command was refused: exit status 1, an error that says each of
    /// `says`, and no panic.
    pub fn assert_refused(&self, says: &[&str]) {
        assert_refused_with(self.code, &self.stderr, says);
    }
}

fn assert_exit_status(got: Option<i32>, want: i32, output: &str) {
    assert_eq!(got, Some(want), "exit status\n{output}");
}

fn assert_refused_with(code: Option<i32>, stderr: &str, says: &[&str]) {
    assert_exit_status(code, 1, stderr);
    for s in says {
        assert!(stderr.contains(s), "no {s:?} in:\n{stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// A [fast](Domain::fast) mock-oracle run of `steps` steps with a `--fault` for each of
/// `faults`, in its own domain named `name`, to the end ([`Running::wait`]).
pub fn oracle_run(name: &str, steps: u64, faults: &[&str]) -> Run {
    Domain::new(name).oracle(steps).run_with_faults(faults)
}

/// Runs the bash `script` in a private network namespace made for it (`unshare --net`, as
/// root; loopback brought up with multicast on before the script: DDS discovers by
/// multicast, and no packet leaves the namespace), with Cyclone DDS configured for it
/// (tests/third_party/cyclonedds.xml) and `envs`, under the watchdog `limit`.
pub fn in_private_network(
    script: &str,
    envs: &[(&str, &std::ffi::OsStr)],
    limit: Duration,
    what: &str,
) -> Output {
    let cyclone = format!(
        "file://{}",
        root().join("tests/third_party/cyclonedds.xml").display()
    );
    run_with_watchdog(
        Command::new("unshare")
            .args([
                "--net",
                "bash",
                "-c",
                &format!("ip link set lo up && ip link set lo multicast on && {{ {script}\n}}"),
            ])
            .env("CYCLONEDDS_URI", cyclone)
            .envs(envs.iter().copied()),
        limit,
        what,
    )
}

/// Runs `cmd` (its stdout and stderr piped) to the end under the watchdog.
pub fn finish(cmd: &mut Command) -> Exit {
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    Exit::of(wait_with_watchdog(child, WATCHDOG))
}

/// Runs `aod ARGS...` to the end under the watchdog.
pub fn aod(args: &[&str]) -> Exit {
    finish(Command::new(AOD).args(args))
}

/// Sends `sig` to `pid`; a process already gone is no error.
pub fn signal(pid: u32, sig: Signal) {
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig);
}

/// Runs `body` on a thread of its own under a watchdog: the test fails if it has not returned
/// within `limit`, and a panic of the body is the test's.
pub fn watchdog<F: FnOnce() + Send + 'static>(limit: Duration, body: F) {
    let (tx, rx) = mpsc::channel();
    let t = std::thread::spawn(move || {
        body();
        let _ = tx.send(());
    });
    match rx.recv_timeout(limit) {
        Ok(()) => t.join().unwrap(),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            if let Err(e) = t.join() {
                std::panic::resume_unwind(e);
            }
        }
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("watchdog: the test hung for {limit:?}"),
    }
}

/// Whether `pid` has exited (gone or a zombie).
pub fn gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(s) => s
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
    }
}

/// Reads a pipe to its end on a thread, so that a chatty child never blocks on a full pipe.
fn drain(pipe: Option<impl Read + Send + 'static>) -> mpsc::Receiver<Vec<u8>> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = Vec::new();
        if let Some(mut p) = pipe {
            let _ = p.read_to_end(&mut buf);
        }
        let _ = tx.send(buf);
    });
    rx
}

/// Starts `cmd` with no stdin and its output piped; `what` names it when it cannot start.
fn start(cmd: &mut Command, what: &str) -> Child {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"))
}

/// Runs `cmd` (no stdin, output piped) under [`wait_with_watchdog`]; `what` names it when it
/// cannot start.
pub fn run_with_watchdog(cmd: &mut Command, limit: Duration, what: &str) -> Output {
    wait_with_watchdog(start(cmd, what), limit)
}

/// [`run_with_watchdog`], which must exit 0.
pub fn run_ok(cmd: &mut Command, limit: Duration, what: &str) -> Output {
    wait_ok(start(cmd, what), limit, what)
}

/// [`wait_with_watchdog`] for a child that must exit 0: otherwise the test fails, naming it
/// `what`, with its stderr.
pub fn wait_ok(child: Child, limit: Duration, what: &str) -> Output {
    let out = wait_with_watchdog(child, limit);
    assert!(
        out.status.success(),
        "{what} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Waits for a child, killing it after `limit` (a watchdog, not a timing assertion). Its piped
/// output is read while it runs; a process it left holding the pipes fails the test.
pub fn wait_with_watchdog(mut child: Child, limit: Duration) -> Output {
    let (stdout, stderr) = (drain(child.stdout.take()), drain(child.stderr.take()));
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            let e = stderr.recv_timeout(WAIT).unwrap_or_default();
            panic!(
                "watchdog: killed after {limit:?}\nstderr:\n{}",
                String::from_utf8_lossy(&e)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let read = |rx: mpsc::Receiver<Vec<u8>>, name: &str| {
        rx.recv_timeout(WAIT)
            .unwrap_or_else(|_| panic!("a process the child left still holds its {name}"))
    };
    Output {
        status,
        stdout: read(stdout, "stdout"),
        stderr: read(stderr, "stderr"),
    }
}

/// Processes whose command line mentions `needle`.
pub fn processes_mentioning(needle: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().filter_map(|e| e.ok()) {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        // Zombies have an empty command line; only live processes count.
        if cmd.contains(needle) {
            out.push(p);
        }
    }
    out
}

/// What a finished `aod run` left: its exit status, output and summary (`--json`; `Null`
/// when it wrote none).
pub struct Run {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
    pub json: serde_json::Value,
}

impl Run {
    /// Fails the test, with the summary and stderr, unless the run exited with `code`.
    pub fn assert_exit(&self, code: i32) {
        let output = format!("summary: {}\nstderr:\n{}", self.json, self.stderr);
        assert_exit_status(self.code, code, &output);
    }

    /// Fails the test unless `aod run` was refused: exit status 1, an error that says each of
    /// `says`, and no panic.
    pub fn assert_refused(&self, says: &[&str]) {
        assert_refused_with(self.code, &self.stderr, says);
    }

    /// Fails the test unless the run reached its target (exit status 0) with a final measured
    /// confidence of at least `threshold`.
    pub fn assert_reached(&self, threshold: f64) {
        self.assert_exit(0);
        assert_eq!(self.json["reached"], true, "{}", self.json);
        let c = self.json["final_confidence"].as_f64();
        assert!(
            c.is_some_and(|c| c >= threshold),
            "final confidence under {threshold}: {}",
            self.json
        );
    }

    /// Fails the test unless the run ended at its step limit (exit status 2) with the figures
    /// every run must satisfy ([`Run::assert_invariants`]).
    pub fn assert_completed(&self) {
        self.assert_exit(2);
        self.assert_invariants();
    }

    /// The figures every run must satisfy, whatever was injected.
    pub fn assert_invariants(&self) {
        let j = &self.json;
        assert!(j.is_object(), "no summary\nstderr:\n{}", self.stderr);
        assert_eq!(
            j["detections_applied"], j["detections_produced"],
            "every valid detection applied exactly once: {j}"
        );
        assert_eq!(j["out_of_workspace_commands"], 0, "{j}");
        assert_eq!(j["commands_executed_twice"], 0, "{j}");
        assert_eq!(j["commands_to_robot"], j["commands_sent"], "{j}");
        assert_eq!(
            j["commands_executed"], j["commands_sent"],
            "every motion command executed once: {j}"
        );
    }

    pub fn restarts_of(&self, stage: &str) -> u64 {
        self.json["restarts_by_stage"][stage].as_u64().unwrap_or(0)
    }

    /// The causes of the summary's events of `stage` named `event`.
    pub fn events(&self, stage: &str, event: &str) -> Vec<String> {
        self.json["events"]
            .as_array()
            .unwrap_or_else(|| panic!("no events in the summary: {}", self.json))
            .iter()
            .filter(|e| e["stage"] == stage && e["event"] == event)
            .map(|e| e["cause"].as_str().unwrap().to_string())
            .collect()
    }

    /// The progress lines (`step N ... confidence X|miss`) by step.
    pub fn measured(&self) -> std::collections::BTreeMap<u64, Option<f64>> {
        let mut m = std::collections::BTreeMap::new();
        for line in self.stderr.lines() {
            let Some(rest) = line.strip_prefix("step ") else {
                continue;
            };
            let mut it = rest.split_whitespace();
            let Some(step) = it.next().and_then(|s| s.parse::<u64>().ok()) else {
                continue;
            };
            let Some(c) = line.split("confidence ").nth(1) else {
                continue;
            };
            let c = c.split_whitespace().next().unwrap_or("");
            m.insert(step, c.parse::<f64>().ok());
        }
        m
    }
}

/// Processes whose parent is `pid`, with their command lines.
pub fn children_of(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().filter_map(|e| e.ok()) {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: comm may hold spaces, so split after the last ')'.
        let Some(rest) = stat.rsplit_once(')').map(|r| r.1) else {
            continue;
        };
        let ppid: u32 = rest
            .split_whitespace()
            .nth(1)
            .unwrap_or("0")
            .parse()
            .unwrap_or(0);
        if ppid == pid {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
            out.push((p, String::from_utf8_lossy(&cmd).replace('\0', " ")));
        }
    }
    out
}

/// Foxglove's MCAP reader and protobuf decoder from PyPI, pinned: the venv of
/// tests/third_party/mcap_check.py.
pub const MCAP_READER: [&str; 4] = [
    "mcap==1.6.0",
    "lz4==4.4.5",
    "mcap-protobuf-support==0.6.0",
    "protobuf==7.37.0",
];

/// The python of the venv `.cache/venv-NAME` with `packages` (pinned: `name==version`)
/// installed from PyPI, made on first use with `$AOD_PYTHON` (default `python3`). One test
/// process installs under a file lock (nextest runs tests as parallel processes), the others
/// wait for it; a marker naming the packages makes a changed pin reinstall. A failed install
/// fails the test, naming the packages: CI reaches PyPI.
pub fn venv(name: &str, packages: &[&str]) -> PathBuf {
    let cache = root().join(".cache");
    std::fs::create_dir_all(&cache).unwrap();
    let venv = cache.join(format!("venv-{name}"));
    let py = venv.join("bin/python");
    let marker = venv.join(".aod-installed");
    let lock = std::fs::File::create(cache.join(format!("venv-{name}.lock"))).unwrap();
    lock.lock().unwrap();
    let want = packages.join(" ");
    if std::fs::read_to_string(&marker).is_ok_and(|m| m.trim() == want) {
        return py;
    }
    let base = std::env::var("AOD_PYTHON").unwrap_or_else(|_| "python3".into());
    let step = |cmd: &mut Command, what: &str| {
        let out = run_with_watchdog(cmd, Duration::from_secs(600), what);
        assert!(
            out.status.success(),
            "{what} failed (is PyPI reachable? CI installs from it):\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    };
    step(
        Command::new(&base).args(["-m", "venv"]).arg(&venv),
        &format!("{base} -m venv {}", venv.display()),
    );
    step(
        Command::new(&py)
            .args(["-m", "pip", "install", "--quiet"])
            .args(packages),
        &format!("pip install {want}"),
    );
    std::fs::write(&marker, &want).unwrap();
    py
}

/// The RGB image of every frame of a recording, in order, read by AOD's own MCAP reader.
pub fn recorded_rgb(recording: &Path) -> Vec<Vec<u8>> {
    aod_drivers::mcap::McapReader::open(recording)
        .unwrap()
        .images("/camera/rgb")
        .unwrap()
        .into_iter()
        .map(|(_, img)| img.data.to_vec())
        .collect()
}

/// What Python's `mcap` package (the third-party reader, in its venv) finds in a recording:
/// `tests/third_party/mcap_check.py`'s JSON. Fails the test when the reader fails.
pub fn mcap_check(recording: &Path) -> serde_json::Value {
    let py = venv("mcap", &MCAP_READER);
    let out = run_ok(
        Command::new(py)
            .arg(root().join("tests/third_party/mcap_check.py"))
            .arg(recording),
        Duration::from_secs(120),
        "the reader",
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
