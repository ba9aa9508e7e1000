//! The fault plan: faults injected into a running loop, for tests, the soak and drills.
//!
//! A fault is written `KIND[:STAGE][@step=A[..B]][=VALUE]` (`--fault SPEC` on `aod run`, or a
//! `[[faults]]` table in the pipeline config with the same parts as fields):
//!
//! | spec | what the stage does |
//! |---|---|
//! | `crash:estimate@step=5` | SIGKILLs itself when it handles step 5 (once per run) |
//! | `hang:detect@step=3` | stops working (no output, no heartbeat) at step 3 (once per run) |
//! | `delay:plan=40ms` | sleeps 40 ms before handling each input (in the step range, if any) |
//! | `drop:capture=0.2` | loses each frame with probability 0.2 (seeded): an empty frame goes out |
//! | `corrupt:detect=nan` | publishes corrupt detections (`nan`, `inf`, `cell`, `flag`) |
//! | `black-frames:capture@step=4..6` | publishes black frames at steps 4 to 6 |
//! | `protective-stop:arm@step=7` | the robot makes a protective stop at step 7 (`ur` backend) |
//! | `disconnect:arm@step=8` | the robot drops its connections at step 8 (`ur` backend) |
//! | `stale-shm` | the supervisor first leaves the shared memory of a SIGKILLed stage behind |
//!
//! Injection is deterministic: step-bound faults fire at their steps, probabilistic ones draw
//! from the config's seed and the step only. One-shot faults (crash, hang, protective stop,
//! disconnect) fire once per run, not again in the restarted stage: each injection is appended
//! to the run's fault log (named by the supervisor, see [`crate::context`]), which the
//! restarted stage reads, and from which the supervisor counts `faults_injected`.
//!
//! A stage's [`Injector`] is built once by `aod stage` (in its [`crate::context::StageContext`])
//! and handed to the host, which asks it twice per input: [`Injector::disrupt`] acts on the
//! process itself (crash, hang, delay) before the input is handled, [`Injector::actions`] only
//! says what to do to the data (drop, blacken, corrupt) and hands robot faults to the
//! [`RobotFaults`] the arm's driver holds.

use crate::msg::StageId;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tracing::warn;

/// How a detection is corrupted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corruption {
    /// Confidence NaN.
    Nan,
    /// Confidence +∞.
    Inf,
    /// A cell off the grid.
    Cell,
    /// An invalid `detected` flag.
    Flag,
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// SIGKILL of the stage process.
    Crash,
    /// The stage stops working and beating.
    Hang,
    /// Each input is handled this much later.
    Delay(Duration),
    /// Frames are lost with this probability.
    Drop(f64),
    /// Detections are corrupted.
    Corrupt(Corruption),
    /// Frames are black.
    BlackFrames,
    /// The robot makes a protective stop.
    ProtectiveStop,
    /// The robot drops its connections.
    Disconnect,
    /// Leftovers of a killed earlier run in shared memory.
    StaleShm,
}

impl FaultKind {
    /// The kind's name in a spec.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Crash => "crash",
            FaultKind::Hang => "hang",
            FaultKind::Delay(_) => "delay",
            FaultKind::Drop(_) => "drop",
            FaultKind::Corrupt(_) => "corrupt",
            FaultKind::BlackFrames => "black-frames",
            FaultKind::ProtectiveStop => "protective-stop",
            FaultKind::Disconnect => "disconnect",
            FaultKind::StaleShm => "stale-shm",
        }
    }

    /// Whether it fires once per run.
    pub fn one_shot(&self) -> bool {
        matches!(
            self,
            FaultKind::Crash | FaultKind::Hang | FaultKind::ProtectiveStop | FaultKind::Disconnect
        )
    }
}

/// One fault of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// What it does.
    pub kind: FaultKind,
    /// The stage it hits (`None` only for `stale-shm`).
    pub stage: Option<StageId>,
    /// The steps it applies to, inclusive (`None`: every step).
    pub steps: Option<(u64, u64)>,
    /// The spec it was parsed from.
    pub spec: String,
}

/// A spec that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("fault `{spec}`: {message}")]
pub struct FaultError {
    /// The spec.
    pub spec: String,
    /// What is wrong with it.
    pub message: String,
}

fn stage_named(s: &str) -> Option<StageId> {
    StageId::ALL.into_iter().find(|x| x.name() == s)
}

fn parse_duration(v: &str) -> Option<Duration> {
    let (num, scale) = if let Some(n) = v.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = v.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = v.strip_suffix('s') {
        (n, 1.0)
    } else {
        return None;
    };
    let x: f64 = num.trim().parse().ok()?;
    (x.is_finite() && x >= 0.0 && x * scale < 3600.0).then(|| Duration::from_secs_f64(x * scale))
}

impl Fault {
    /// Parses `KIND[:STAGE][@step=A[..B]][=VALUE]`.
    pub fn parse(spec: &str) -> Result<Fault, FaultError> {
        let err = |m: &str| FaultError {
            spec: spec.to_string(),
            message: m.to_string(),
        };
        let s = spec.trim();
        let (head, value) = match s.find('@') {
            Some(at) => {
                let (h, rest) = s.split_at(at);
                let rest = rest[1..]
                    .strip_prefix("step=")
                    .ok_or_else(|| err("expected `@step=N` or `@step=A..B`"))?;
                let (range, value) = match rest.split_once('=') {
                    Some((r, v)) => (r, Some(v)),
                    None => (rest, None),
                };
                (format!("{h}@{range}"), value.map(str::to_string))
            }
            None => match s.split_once('=') {
                Some((h, v)) => (h.to_string(), Some(v.to_string())),
                None => (s.to_string(), None),
            },
        };
        let (head, steps) = match head.split_once('@') {
            Some((h, r)) => {
                let parse = |x: &str| x.trim().parse::<u64>().map_err(|_| err("bad step number"));
                let steps = match r.split_once("..") {
                    Some((a, b)) => (parse(a)?, parse(b)?),
                    None => (parse(r)?, parse(r)?),
                };
                if steps.0 > steps.1 {
                    return Err(err("empty step range"));
                }
                (h.to_string(), Some(steps))
            }
            None => (head, None),
        };
        let (kind, stage) = match head.split_once(':') {
            Some((k, st)) => (
                k.to_string(),
                Some(stage_named(st.trim()).ok_or_else(|| {
                    err("unknown stage (arm, capture, detect, estimate or plan)")
                })?),
            ),
            None => (head.clone(), None),
        };
        let need_value = |what: &str| value.as_deref().ok_or_else(|| err(what));
        let kind = match kind.trim() {
            "crash" => FaultKind::Crash,
            "hang" => FaultKind::Hang,
            "delay" => FaultKind::Delay(
                parse_duration(need_value("needs `=DURATION`, e.g. `=40ms`")?)
                    .ok_or_else(|| err("bad duration (e.g. 40ms, 1.5s)"))?,
            ),
            "drop" => {
                let p: f64 = need_value("needs `=PROBABILITY`")?
                    .parse()
                    .map_err(|_| err("bad probability"))?;
                if !(0.0..=1.0).contains(&p) {
                    return Err(err("probability must be in 0..=1"));
                }
                FaultKind::Drop(p)
            }
            "corrupt" => FaultKind::Corrupt(match value.as_deref().unwrap_or("nan") {
                "nan" => Corruption::Nan,
                "inf" => Corruption::Inf,
                "cell" => Corruption::Cell,
                "flag" => Corruption::Flag,
                _ => return Err(err("corruption must be nan, inf, cell or flag")),
            }),
            "black-frames" => FaultKind::BlackFrames,
            "protective-stop" => FaultKind::ProtectiveStop,
            "disconnect" => FaultKind::Disconnect,
            "stale-shm" => FaultKind::StaleShm,
            _ => return Err(err("unknown fault kind")),
        };
        let want = match kind {
            FaultKind::Drop(_) | FaultKind::BlackFrames => Some(StageId::Capture),
            FaultKind::Corrupt(_) => Some(StageId::Detect),
            FaultKind::ProtectiveStop | FaultKind::Disconnect => Some(StageId::Arm),
            FaultKind::StaleShm => None,
            _ => stage,
        };
        let stage = match (kind, stage) {
            (FaultKind::StaleShm, None) => None,
            (FaultKind::StaleShm, Some(_)) => return Err(err("stale-shm takes no stage")),
            (_, None) => {
                return Err(err(&format!(
                    "needs a stage, e.g. `{}:{}`",
                    kind.name(),
                    want.map_or("estimate", |s| s.name())
                )));
            }
            (_, Some(s)) if want.is_some_and(|w| w != s) => {
                return Err(err(&format!(
                    "{} applies to the {} stage only",
                    kind.name(),
                    want.map_or("?", |w| w.name())
                )));
            }
            (_, s) => s,
        };
        if kind.one_shot() && steps.is_none() {
            return Err(err("needs `@step=N`"));
        }
        Ok(Fault {
            kind,
            stage,
            steps,
            spec: s.to_string(),
        })
    }

    /// Whether it applies to `stage` at `step`.
    pub fn hits(&self, stage: StageId, step: u64) -> bool {
        self.stage == Some(stage) && self.steps.is_none_or(|(a, b)| (a..=b).contains(&step))
    }
}

/// A `[[faults]]` table: the parts of a spec as fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultEntry {
    /// `crash`, `hang`, `delay`, `drop`, `corrupt`, `black-frames`, `protective-stop`,
    /// `disconnect` or `stale-shm`.
    pub kind: String,
    /// The stage it hits.
    #[serde(default)]
    pub stage: Option<String>,
    /// The step (`5`) or steps (`"4..6"`) it applies to.
    #[serde(default)]
    pub step: Option<toml::Value>,
    /// The value (`"40ms"`, `0.2`, `"nan"`).
    #[serde(default)]
    pub value: Option<toml::Value>,
}

impl FaultEntry {
    /// The entry as a spec string.
    pub fn spec(&self) -> String {
        let plain = |v: &toml::Value| match v {
            toml::Value::String(s) => s.clone(),
            other => other.to_string(),
        };
        let mut s = self.kind.clone();
        if let Some(st) = &self.stage {
            s.push(':');
            s.push_str(st);
        }
        if let Some(step) = &self.step {
            s.push_str("@step=");
            s.push_str(&plain(step));
        }
        if let Some(v) = &self.value {
            s.push('=');
            s.push_str(&plain(v));
        }
        s
    }

    /// The entry parsed.
    pub fn fault(&self) -> Result<Fault, FaultError> {
        Fault::parse(&self.spec())
    }
}

/// Parses a list of specs.
pub fn parse_all<'a>(specs: impl IntoIterator<Item = &'a str>) -> Result<Vec<Fault>, FaultError> {
    specs
        .into_iter()
        .filter(|s| !s.trim().is_empty())
        .map(Fault::parse)
        .collect()
}

/// What a stage is to do with one input, as the plan says.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Actions {
    /// Deliver a black frame.
    pub black: bool,
    /// The frame is lost (an empty frame goes out).
    pub dropped: bool,
    /// Corrupt the detection.
    pub corrupt: Option<Corruption>,
    /// Make the robot stop (protective stop).
    pub protective_stop: bool,
    /// Make the robot drop its connections.
    pub disconnect: bool,
}

/// Robot faults due at the arm stage's current step, shared between the arm's [`Injector`]
/// (which sets them) and the mock robot's driver (which takes them when it sends the step's
/// move and makes the mock controller act).
#[derive(Debug, Default)]
pub struct RobotFaults {
    due: Mutex<RobotDue>,
}

/// The robot faults due now.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RobotDue {
    /// A protective stop.
    pub protective_stop: bool,
    /// Dropped connections.
    pub disconnect: bool,
}

impl RobotFaults {
    /// Takes (and clears) the faults due.
    pub fn take(&self) -> RobotDue {
        match self.due.lock() {
            Ok(mut d) => std::mem::take(&mut *d),
            Err(_) => RobotDue::default(),
        }
    }

    fn add(&self, a: &Actions) {
        if (a.protective_stop || a.disconnect)
            && let Ok(mut d) = self.due.lock()
        {
            d.protective_stop |= a.protective_stop;
            d.disconnect |= a.disconnect;
        }
    }
}

/// The faults of one stage process, with the run's fault log.
#[derive(Debug)]
pub struct Injector {
    stage: StageId,
    faults: Vec<Fault>,
    seed: u64,
    log: Option<PathBuf>,
    fired: Mutex<Vec<String>>,
    robot: Arc<RobotFaults>,
}

/// The line a fault's injection writes to the log.
fn log_line(f: &Fault, step: u64) -> String {
    format!("{} {}", step, f.spec)
}

/// Reads a fault log: one line per injection (`STEP SPEC`).
pub fn read_log(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .map(|t| t.lines().map(str::to_string).collect())
        .unwrap_or_default()
}

impl Injector {
    /// An injector that injects nothing (in-process runs, benchmarks, tests).
    pub fn none(stage: StageId) -> Self {
        Injector::new(stage, Vec::new(), 0, None)
    }

    /// The robot faults this injector hands to the arm's driver.
    pub fn robot_faults(&self) -> Arc<RobotFaults> {
        Arc::clone(&self.robot)
    }

    /// Whether it has any fault for its stage.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// The injector of `stage` for `faults`, logging to `log`.
    pub fn new(stage: StageId, faults: Vec<Fault>, seed: u64, log: Option<PathBuf>) -> Self {
        let faults: Vec<Fault> = faults
            .into_iter()
            .filter(|f| f.stage == Some(stage))
            .collect();
        let fired = log.as_deref().map(read_log).unwrap_or_default();
        Injector {
            stage,
            faults,
            seed,
            log,
            fired: Mutex::new(fired),
            robot: Arc::default(),
        }
    }

    fn record(&self, f: &Fault, step: u64) -> bool {
        let line = log_line(f, step);
        let Ok(mut fired) = self.fired.lock() else {
            return false;
        };
        if f.kind.one_shot()
            && fired
                .iter()
                .any(|l| l.split_once(' ').map(|x| x.1) == Some(&f.spec))
        {
            return false;
        }
        if !f.kind.one_shot() && fired.contains(&line) {
            // Already injected at this step (a replayed input after a restart).
            return true;
        }
        fired.push(line.clone());
        warn!(
            stage = self.stage.name(),
            step, "fault injected: {}", f.spec
        );
        if let Some(path) = &self.log {
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path);
            match file {
                Ok(mut file) => {
                    let _ = file.write_all(format!("{line}\n").as_bytes());
                    let _ = file.sync_data();
                }
                Err(e) => warn!("fault log {}: {e}", path.display()),
            }
        }
        true
    }

    /// A deterministic draw in [0, 1) for `step` and fault number `i`.
    fn draw(&self, step: u64, i: usize) -> f64 {
        let mut x = self
            .seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(step.wrapping_mul(0xBF58_476D_1CE4_E5B9))
            .wrapping_add(i as u64 + 1);
        // splitmix64 finaliser.
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^= x >> 31;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Acts on the process before it handles the input of `step`, as planned: SIGKILLs it
    /// (`crash`), stops it for good (`hang`) or sleeps (`delay`).
    pub fn disrupt(&self, step: u64) {
        for f in self.faults.iter().filter(|f| f.hits(self.stage, step)) {
            match f.kind {
                FaultKind::Crash if self.record(f, step) => {
                    let _ = nix::sys::signal::kill(
                        nix::unistd::Pid::this(),
                        nix::sys::signal::Signal::SIGKILL,
                    );
                }
                FaultKind::Hang if self.record(f, step) => loop {
                    std::thread::sleep(Duration::from_secs(3600));
                },
                FaultKind::Delay(d) => {
                    self.record(f, step);
                    std::thread::sleep(d);
                }
                _ => {}
            }
        }
    }

    /// What to do to the data of `step` (drop, blacken, corrupt), as planned; robot faults
    /// go to [`Injector::robot_faults`] as well. Touches nothing but the fault log.
    pub fn actions(&self, step: u64) -> Actions {
        let mut a = Actions::default();
        for (i, f) in self.faults.iter().enumerate() {
            if !f.hits(self.stage, step) {
                continue;
            }
            match f.kind {
                FaultKind::Drop(p) => {
                    if self.draw(step, i) < p && self.record(f, step) {
                        a.dropped = true;
                    }
                }
                FaultKind::Corrupt(c) => {
                    if self.record(f, step) {
                        a.corrupt = Some(c);
                    }
                }
                FaultKind::BlackFrames => a.black |= self.record(f, step),
                FaultKind::ProtectiveStop => a.protective_stop |= self.record(f, step),
                FaultKind::Disconnect => a.disconnect |= self.record(f, step),
                FaultKind::Crash | FaultKind::Hang | FaultKind::Delay(_) | FaultKind::StaleShm => {}
            }
        }
        self.robot.add(&a);
        a
    }
}

/// One supervision event: a stage died, hung, was restarted, a fault was injected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Event {
    /// Milliseconds since the supervisor started.
    pub t_ms: u64,
    /// The stage (or `supervisor`).
    pub stage: String,
    /// `exited`, `hung`, `restarted`, `gave-up`, `stale-shm`.
    pub event: String,
    /// Why (exit status, signal, heartbeat age, fault spec).
    pub cause: String,
}

/// Supervision and fault figures of a run (part of the `--json` summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FaultFigures {
    /// Restarts per stage.
    pub restarts_by_stage: std::collections::BTreeMap<String, u64>,
    /// Faults the stages (and the supervisor) injected, from the fault log.
    pub faults_injected: u64,
    /// Detections the estimator rejected (corrupt), never applied.
    pub detections_rejected: u64,
    /// Motion commands the planner sent (distinct sequence numbers, stop commands excluded).
    pub commands_sent: u64,
    /// Commands the arm reports executed (distinct sequence numbers).
    pub commands_executed: u64,
    /// Moves sent to the robot, counted by the arm processes themselves (every process of
    /// the run appends to one log).
    pub commands_to_robot: u64,
    /// Commands sent to the robot more than once (must be 0).
    pub commands_executed_twice: u64,
    /// Motion commands outside the arm's workspace.
    pub out_of_workspace_commands: u64,
    /// The robot's safety stop that halted the loop (`ProtectiveStop`, ...), if any.
    pub safety_stop: Option<String>,
    /// Protective stops the arm's driver cleared by itself (`on_protective_stop =
    /// "recover"`), in order.
    pub protective_stops_recovered: Vec<RecoveredStop>,
    /// What the supervisor saw and did, in order.
    pub events: Vec<Event>,
}

/// A protective stop cleared without an operator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveredStop {
    /// The step it interrupted.
    pub step: u64,
    /// From the arm's first report of it to the arm's next normal state (the unlock, the
    /// controller's NORMAL and the interrupted move done), seconds.
    pub cleared_after_s: f64,
}

/// Corrupts a detection as `how` says.
pub fn corrupt(d: &mut crate::msg::DetectionMsg, how: Corruption) {
    match how {
        Corruption::Nan => {
            d.detected = 1;
            d.confidence = f64::NAN;
        }
        Corruption::Inf => {
            d.detected = 1;
            d.confidence = f64::INFINITY;
        }
        Corruption::Cell => d.row = u8::MAX,
        Corruption::Flag => d.detected = 7,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn the_issue_examples_parse() {
        let f = Fault::parse("crash:estimate@step=5").unwrap();
        assert_eq!(
            (f.kind, f.stage, f.steps),
            (FaultKind::Crash, Some(StageId::Estimate), Some((5, 5)))
        );
        assert_eq!(
            Fault::parse("hang:detect@step=3").unwrap().kind,
            FaultKind::Hang
        );
        assert_eq!(
            Fault::parse("delay:plan=40ms").unwrap().kind,
            FaultKind::Delay(Duration::from_millis(40))
        );
        assert_eq!(
            Fault::parse("drop:capture=0.2").unwrap().kind,
            FaultKind::Drop(0.2)
        );
        assert_eq!(
            Fault::parse("corrupt:detect=nan").unwrap().kind,
            FaultKind::Corrupt(Corruption::Nan)
        );
        let b = Fault::parse("black-frames:capture@step=4..6").unwrap();
        assert_eq!((b.kind, b.steps), (FaultKind::BlackFrames, Some((4, 6))));
        let c = Fault::parse("corrupt:detect@step=2..3=cell").unwrap();
        assert_eq!(
            (c.kind, c.steps),
            (FaultKind::Corrupt(Corruption::Cell), Some((2, 3)))
        );
        assert_eq!(
            Fault::parse("protective-stop:arm@step=7").unwrap().kind,
            FaultKind::ProtectiveStop
        );
        assert_eq!(
            Fault::parse("disconnect:arm@step=8").unwrap().kind,
            FaultKind::Disconnect
        );
        assert_eq!(Fault::parse("stale-shm").unwrap().stage, None);
    }

    #[test]
    fn a_step_range_hits_its_stage_from_its_first_to_its_last_step() {
        let b = Fault::parse("black-frames:capture@step=4..6").unwrap();
        let hit: Vec<u64> = (0..10).filter(|k| b.hits(StageId::Capture, *k)).collect();
        assert_eq!(hit, [4, 5, 6]);
    }

    #[test]
    fn a_fault_hits_no_other_stage() {
        let b = Fault::parse("black-frames:capture@step=4..6").unwrap();
        assert!(!b.hits(StageId::Detect, 5));
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        for (spec, says) in [
            ("crash:estimate", "@step"),
            ("crash:nowhere@step=1", "unknown stage"),
            ("explode:plan@step=1", "unknown fault kind"),
            ("delay:plan=40", "bad duration"),
            ("drop:capture=1.5", "0..=1"),
            ("drop:detect=0.5", "capture stage only"),
            ("black-frames:capture@step=6..4", "empty step range"),
            ("corrupt:detect=zero", "nan, inf, cell or flag"),
            ("hang@step=3", "needs a stage"),
        ] {
            let e = Fault::parse(spec).unwrap_err();
            assert!(e.to_string().contains(says), "{spec}: {e}");
            assert!(e.to_string().contains(spec), "{e}");
        }
    }

    #[test]
    fn config_entries_are_specs() {
        let t: toml::Table = toml::from_str(
            "[[faults]]\nkind = \"black-frames\"\nstage = \"capture\"\nstep = \"4..6\"\n\
             [[faults]]\nkind = \"drop\"\nstage = \"capture\"\nvalue = 0.25\n\
             [[faults]]\nkind = \"crash\"\nstage = \"plan\"\nstep = 2\n",
        )
        .unwrap();
        let entries: Vec<FaultEntry> = t["faults"].clone().try_into().unwrap();
        let specs: Vec<String> = entries.iter().map(FaultEntry::spec).collect();
        assert_eq!(
            specs,
            [
                "black-frames:capture@step=4..6",
                "drop:capture=0.25",
                "crash:plan@step=2"
            ]
        );
        assert!(entries.iter().all(|e| e.fault().is_ok()));
    }

    /// Which of steps 0..2000 a capture injector of `drop:capture=0.2` drops under `seed`.
    fn drops(seed: u64) -> Vec<bool> {
        let f = vec![Fault::parse("drop:capture=0.2").unwrap()];
        let i = Injector::new(StageId::Capture, f, seed, None);
        (0..2000).map(|k| i.actions(k).dropped).collect()
    }

    #[test]
    fn drops_are_a_function_of_the_seed() {
        for seed in [7, 8] {
            assert_eq!(drops(seed), drops(seed), "seed {seed} again");
        }
        assert_ne!(drops(7), drops(8), "another seed");
    }

    #[test]
    fn drops_come_near_their_rate() {
        let rate = drops(7).iter().filter(|d| **d).count() as f64 / 2000.0;
        assert!((0.15..0.25).contains(&rate), "{rate}");
    }

    fn protective_stop_at_3(log: &std::path::Path) -> Injector {
        let f = vec![Fault::parse("protective-stop:arm@step=3").unwrap()];
        Injector::new(StageId::Arm, f, 1, Some(log.to_path_buf()))
    }

    #[test]
    fn a_one_shot_fault_fires_at_its_step_only_once() {
        let dir = tempfile::tempdir().unwrap();
        let i = protective_stop_at_3(&dir.path().join("faults.log"));
        let fired: Vec<bool> = [2, 3, 3]
            .iter()
            .map(|k| i.actions(*k).protective_stop)
            .collect();
        assert_eq!(fired, [false, true, false]);
    }

    #[test]
    fn a_restarted_stage_does_not_fire_a_one_shot_fault_again() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("faults.log");
        assert!(protective_stop_at_3(&log).actions(3).protective_stop);
        // The restarted stage reads the log.
        assert!(!protective_stop_at_3(&log).actions(3).protective_stop);
    }

    #[test]
    fn a_fired_fault_is_logged_with_its_step() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("faults.log");
        protective_stop_at_3(&log).actions(3);
        assert_eq!(read_log(&log), ["3 protective-stop:arm@step=3"]);
    }
}
