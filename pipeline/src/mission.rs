//! Missions that outlive their supervisor: `aod run --run-dir DIR` keeps the mission in DIR,
//! and a later `aod run` on the same DIR finishes it.
//!
//! The run directory holds what the stages checkpoint anyway ([`crate::resume`]: the
//! estimator's filter with the history of every detection it handled, the arm's last accepted
//! command and the log of every move sent) and one file of the supervisor's own,
//! `mission.toml`: the format and aod version, the config it runs and its digest, whether the
//! mission is running or finished, and the counts no stage keeps ([`Carried`], written after
//! every step). A supervisor that starts on the directory of a running mission checks every
//! file ([`open`]) before a process starts, then resumes: the monitor from the estimator's
//! history (the trajectory is the whole mission's) and from the carried counts, the stages from
//! their checkpoints. A finished mission is not redone ([`Opened::Finished`]).
//!
//! The supervisor holds `DIR/lock` (`flock`) for the run and its stage processes inherit it,
//! so the directory of a supervisor that died is taken only once its last stage has gone, and
//! never by two supervisors at once.
//!
//! ```
//! use aod_pipeline::mission::{FORMAT, MissionFile, State};
//! let m = MissionFile::new("config/mock.toml".into(), "ab12".into());
//! assert_eq!((m.version, m.state), (FORMAT, State::Running));
//! ```

use crate::config::PipelineConfig;
use crate::monitor::Carried;
use crate::resume::{arm_log_path, checkpoint_path};
use crate::stage::arm::ArmRecord;
use crate::stage::estimate::{Checkpoint, Handled};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The run directory's format; a directory of another format is refused.
pub const FORMAT: u32 = 1;
/// The version of aod that writes it; a directory of another version is refused.
pub const AOD_VERSION: &str = env!("CARGO_PKG_VERSION");

/// The supervisor's file in a run directory.
pub fn mission_path(dir: &Path) -> PathBuf {
    dir.join("mission.toml")
}

/// The finished mission's summary (`aod run --json`'s), kept beside `mission.toml`.
pub fn summary_path(dir: &Path) -> PathBuf {
    dir.join("summary.json")
}

/// The finished mission's summary as `aod run` printed it.
pub fn rendered_path(dir: &Path) -> PathBuf {
    dir.join("summary.txt")
}

/// The arm's checkpoint in a run directory.
pub fn arm_record_path(dir: &Path) -> PathBuf {
    dir.join("arm.last.toml")
}

/// The fault log in a run directory.
pub fn fault_log_path(dir: &Path) -> PathBuf {
    dir.join("faults.log")
}

fn lock_path(dir: &Path) -> PathBuf {
    dir.join("lock")
}

/// Every file a run directory may hold: what `--new` removes (nothing else is touched).
fn known_files(dir: &Path) -> Vec<PathBuf> {
    let mut v = vec![
        mission_path(dir),
        summary_path(dir),
        rendered_path(dir),
        checkpoint_path(dir),
        arm_record_path(dir),
        arm_log_path(dir),
        fault_log_path(dir),
    ];
    let tmp: Vec<PathBuf> = v.iter().map(|p| p.with_extension("tmp")).collect();
    v.extend(tmp);
    v
}

/// Why a run directory cannot be used. Each names the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// A file could not be read, written or made.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// A file is truncated, corrupt or contradicts the others.
    #[error("{}: {what}; nothing was started (`--new` starts the mission over)", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The directory was written by another version of aod or in another format.
    #[error(
        "{}: written by aod {found} (run directory format {found_format}), this is aod \
         {AOD_VERSION} (format {FORMAT}): finish the mission with that version, or start over \
         with `--new`", path.display()
    )]
    Version {
        /// `mission.toml`.
        path: PathBuf,
        /// The aod version that wrote it.
        found: String,
        /// Its format.
        found_format: u32,
    },
    /// The mission runs another configuration.
    #[error(
        "{}: the mission runs {} (sha256 {was}), not {} (sha256 {now}): resume it with its own \
         config, or start over with `--new`", path.display(), config.display(), given.display()
    )]
    OtherConfig {
        /// `mission.toml`.
        path: PathBuf,
        /// The config the mission runs.
        config: PathBuf,
        /// Its digest.
        was: String,
        /// The config given now.
        given: PathBuf,
        /// Its digest.
        now: String,
    },
    /// Another supervisor, or the stages of one that died, still hold the directory.
    #[error(
        "{}: held by another `aod run` or by the stages of one that died, still after {waited:?}",
        path.display()
    )]
    InUse {
        /// The lock file.
        path: PathBuf,
        /// How long this one waited.
        waited: Duration,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> MissionError + '_ {
    move |error| MissionError::Io {
        path: path.to_path_buf(),
        error,
    }
}

fn corrupt(path: &Path, what: impl Into<String>) -> MissionError {
    MissionError::Corrupt {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// Whether the mission goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// Started and not finished: the next supervisor resumes it.
    Running,
    /// Ended (target reached or step limit): not redone.
    Finished,
}

/// `mission.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionFile {
    /// The run directory's format ([`FORMAT`]).
    pub version: u32,
    /// The aod version that wrote it.
    pub aod: String,
    /// The config the mission runs.
    pub config: PathBuf,
    /// The sha256 of that config and of its scenario ([`config_digest`]).
    pub config_sha256: String,
    /// Running or finished.
    pub state: State,
    /// The exit status `aod run` gave when the mission finished.
    pub exit_code: Option<u8>,
    /// The supervisor's counts, as of its last step.
    pub carried: Carried,
}

impl MissionFile {
    /// A mission just started.
    pub fn new(config: PathBuf, config_sha256: String) -> Self {
        MissionFile {
            version: FORMAT,
            aod: AOD_VERSION.to_string(),
            config,
            config_sha256,
            state: State::Running,
            exit_code: None,
            carried: Carried::default(),
        }
    }
}

/// The sha256 (hex) of a config as it decides the mission: its file's text and its
/// scenario's.
pub fn config_digest(config: &PipelineConfig) -> Result<String, MissionError> {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    let base = config.path.parent().unwrap_or(Path::new("."));
    for path in [config.path.clone(), base.join(&config.file.scenario)] {
        let path = &path;
        let bytes = std::fs::read(path).map_err(io(path))?;
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// What a resumed mission's supervisor starts from ([`crate::monitor::Monitor::resume`]).
#[derive(Debug, Clone, Default)]
pub struct Restored {
    /// Every detection the estimators handled, in order.
    pub history: Vec<Handled>,
    /// The counts the last supervisor carried.
    pub carried: Carried,
    /// The last command the arm accepted for motion.
    pub arm_seq: Option<u64>,
}

/// A run directory taken by this supervisor (its lock held until dropped).
#[derive(Debug)]
pub struct Mission {
    dir: PathBuf,
    file: MissionFile,
    /// Held for the run; inherited by the stage processes.
    _lock: nix::fcntl::Flock<File>,
}

/// What [`open`] found.
#[derive(Debug)]
pub enum Opened {
    /// A new mission (the directory was empty, or `--new`).
    Start(Mission),
    /// A running mission, every file checked.
    Resume(Mission, Restored),
    /// A finished mission: not redone.
    Finished {
        /// `aod run`'s summary of it, as printed.
        rendered: String,
        /// Its summary as `aod run --json` wrote it.
        json: String,
        /// Its exit status.
        code: u8,
    },
}

/// Takes the run directory `dir` for `config`: makes it, or checks every file of the mission
/// in it (see the module docs); `new` removes the mission's files first. Waits up to `wait`
/// for the lock of a supervisor that died (its stages stop by themselves).
pub fn open(
    dir: &Path,
    config: &PipelineConfig,
    new: bool,
    wait: Duration,
) -> Result<Opened, MissionError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let lock = take_lock(dir, wait)?;
    let digest = config_digest(config)?;
    if new {
        for f in known_files(dir) {
            match std::fs::remove_file(&f) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(io(&f)(e)),
            }
        }
    }
    let path = mission_path(dir);
    if !path.exists() {
        // Stage files without the supervisor's: not a mission this version can resume.
        if let Some(f) = known_files(dir).into_iter().find(|f| f.exists()) {
            return Err(corrupt(
                &f,
                format!(
                    "a run directory's file without its {}",
                    path.file_name().map_or("".into(), |n| n.to_string_lossy())
                ),
            ));
        }
        let mission = Mission {
            dir: dir.to_path_buf(),
            file: MissionFile::new(config.path.clone(), digest),
            _lock: lock,
        };
        mission.write()?;
        return Ok(Opened::Start(mission));
    }
    let file = read_mission(&path)?;
    if file.version != FORMAT || file.aod != AOD_VERSION {
        return Err(MissionError::Version {
            path,
            found: file.aod,
            found_format: file.version,
        });
    }
    if file.config_sha256 != digest {
        return Err(MissionError::OtherConfig {
            path,
            config: file.config,
            was: file.config_sha256,
            given: config.path.clone(),
            now: digest,
        });
    }
    if file.state == State::Finished {
        let code = file
            .exit_code
            .ok_or_else(|| corrupt(&path, "a finished mission without its `exit_code`"))?;
        let rendered_at = rendered_path(dir);
        let rendered = std::fs::read_to_string(&rendered_at).map_err(io(&rendered_at))?;
        let json = summary_path(dir);
        let text = std::fs::read_to_string(&json).map_err(io(&json))?;
        serde_json::from_str::<serde_json::Value>(&text)
            .map_err(|e| corrupt(&json, format!("not the summary's JSON: {e}")))?;
        return Ok(Opened::Finished {
            rendered,
            json: text,
            code,
        });
    }
    let restored = check_stage_files(dir, config, file.carried.clone())?;
    Ok(Opened::Resume(
        Mission {
            dir: dir.to_path_buf(),
            file,
            _lock: lock,
        },
        restored,
    ))
}

fn take_lock(dir: &Path, wait: Duration) -> Result<nix::fcntl::Flock<File>, MissionError> {
    use nix::fcntl::{FcntlArg, FdFlag, Flock, FlockArg, fcntl};
    let path = lock_path(dir);
    let start = Instant::now();
    loop {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(io(&path))?;
        match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
            Ok(lock) => {
                // The stage processes inherit the lock: the directory stays taken until the
                // last of them has gone, even when this supervisor dies first.
                fcntl(&*lock, FcntlArg::F_SETFD(FdFlag::empty()))
                    .map_err(|e| io(&path)(std::io::Error::from(e)))?;
                return Ok(lock);
            }
            Err((_, nix::errno::Errno::EWOULDBLOCK)) if start.elapsed() < wait => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err((_, nix::errno::Errno::EWOULDBLOCK)) => {
                return Err(MissionError::InUse {
                    path,
                    waited: start.elapsed(),
                });
            }
            Err((_, e)) => return Err(io(&path)(std::io::Error::from(e))),
        }
    }
}

fn read_mission(path: &Path) -> Result<MissionFile, MissionError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    toml::from_str(&text)
        .map_err(|e| corrupt(path, format!("truncated or corrupt: {}", e.message())))
}

/// A TOML checkpoint, `None` when there is none; truncated or corrupt is an error.
fn read_toml<S: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<S>, MissionError> {
    match std::fs::read_to_string(path) {
        Ok(text) => toml::from_str(&text)
            .map(Some)
            .map_err(|e| corrupt(path, format!("truncated or corrupt: {}", e.message()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io(path)(e)),
    }
}

/// Checks the stages' files of a running mission against each other and the config: what
/// the stages would resume from, read here in full first, so that nothing moves on a
/// half-read state.
fn check_stage_files(
    dir: &Path,
    config: &PipelineConfig,
    carried: Carried,
) -> Result<Restored, MissionError> {
    let cp_path = checkpoint_path(dir);
    let checkpoint: Option<Checkpoint> = read_toml(&cp_path)?;
    let history = match checkpoint {
        Some(c) => check_checkpoint(&cp_path, config, c)?,
        None => Vec::new(),
    };
    let last = history.last().map_or(0, |h| h.seq);
    let arm_path = arm_record_path(dir);
    let arm: Option<ArmRecord> = read_toml(&arm_path)?;
    if let Some(r) = &arm {
        if !r.target.iter().all(|v| v.is_finite()) {
            return Err(corrupt(&arm_path, "a non-finite target"));
        }
        // The arm accepted command R (the plan of step R−1) only after the estimator
        // handled detection R; detection R+1 needs the arm at step R.
        if last != r.seq && last != r.seq + 1 {
            return Err(corrupt(
                &arm_path,
                format!(
                    "command {} accepted, but the estimator's checkpoint {} handled detections \
                     up to {last}",
                    r.seq,
                    cp_path.display()
                ),
            ));
        }
    } else if last > 1 {
        return Err(corrupt(
            &arm_path,
            format!(
                "missing, but the estimator handled {last} detections: the arm must have moved"
            ),
        ));
    }
    check_arm_log(&arm_log_path(dir), arm.map(|r| r.seq))?;
    check_fault_log(&fault_log_path(dir))?;
    let max = config.file.max_steps;
    if history.len() as u64 > max {
        return Err(corrupt(
            &cp_path,
            format!(
                "{} detections handled, the mission has {max} steps",
                history.len()
            ),
        ));
    }
    Ok(Restored {
        history,
        carried,
        arm_seq: arm.map(|r| r.seq),
    })
}

fn check_checkpoint(
    path: &Path,
    config: &PipelineConfig,
    c: Checkpoint,
) -> Result<Vec<Handled>, MissionError> {
    if c.state.config != config.filter_config() {
        return Err(corrupt(
            path,
            "the particle filter of another configuration",
        ));
    }
    let history = c.history.clone();
    let (last_seq, applied) = (c.last_seq, c.applied);
    aod_stages::filter::particle::ParticleFilter::restore(c.state)
        .map_err(|e| corrupt(path, format!("the particle filter does not restore: {e}")))?;
    if history.windows(2).any(|w| w[1].seq <= w[0].seq) {
        return Err(corrupt(
            path,
            "the history's sequence numbers do not increase",
        ));
    }
    if history.last().map_or(0, |h| h.seq) != last_seq {
        return Err(corrupt(
            path,
            format!("`last_seq` {last_seq} is not the history's last detection"),
        ));
    }
    let applied_in_history = history.iter().filter(|h| !h.rejected).count() as u64;
    if applied_in_history != applied {
        return Err(corrupt(
            path,
            format!("`applied` {applied}, but the history applied {applied_in_history}"),
        ));
    }
    Ok(history)
}

fn check_arm_log(path: &Path, record: Option<u64>) -> Result<(), MissionError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(io(path)(e)),
    };
    if !text.is_empty() && !text.ends_with('\n') {
        return Err(corrupt(path, "truncated: its last line is cut off"));
    }
    let mut last = None;
    for (i, line) in text.lines().enumerate() {
        let seq: u64 = line.trim().parse().map_err(|_| {
            corrupt(
                path,
                format!("line {}: {line:?} is not a command number", i + 1),
            )
        })?;
        last = Some(seq);
    }
    // The arm stage writes its record, then logs the move: the log is at most one behind.
    match (last, record) {
        (None, _) => Ok(()),
        (Some(l), Some(r)) if l <= r && r - l <= 1 => Ok(()),
        (Some(l), r) => Err(corrupt(
            path,
            format!(
                "the last move sent is command {l}, but the arm's checkpoint accepted {}",
                r.map_or("none".to_string(), |r| r.to_string())
            ),
        )),
    }
}

fn check_fault_log(path: &Path) -> Result<(), MissionError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(path)(e)),
    };
    if !text.is_empty() && !text.ends_with('\n') {
        return Err(corrupt(path, "truncated: its last line is cut off"));
    }
    for (i, line) in text.lines().enumerate() {
        let ok = line.split_once(' ').is_some_and(|(step, spec)| {
            step.parse::<u64>().is_ok() && crate::fault::parse_all([spec]).is_ok()
        });
        if !ok {
            return Err(corrupt(
                path,
                format!(
                    "line {}: {line:?} is not `STEP SPEC` of an injected fault",
                    i + 1
                ),
            ));
        }
    }
    Ok(())
}

impl Mission {
    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The config the mission runs.
    pub fn file(&self) -> &MissionFile {
        &self.file
    }

    fn write(&self) -> Result<(), MissionError> {
        let path = mission_path(&self.dir);
        let text = toml::to_string(&self.file).map_err(|e| io(&path)(std::io::Error::other(e)))?;
        write_atomic(&path, text.as_bytes())
    }

    /// Keeps the supervisor's counts after a step.
    pub fn save(&mut self, carried: Carried) -> Result<(), MissionError> {
        self.file.carried = carried;
        self.write()
    }

    /// Marks the mission finished, with its summary (JSON and as printed) and exit status:
    /// a later `aod run` on the directory prints it and does not redo the mission.
    pub fn finish(&mut self, json: &str, rendered: &str, code: u8) -> Result<(), MissionError> {
        write_atomic(&summary_path(&self.dir), json.as_bytes())?;
        write_atomic(&rendered_path(&self.dir), rendered.as_bytes())?;
        self.file.state = State::Finished;
        self.file.exit_code = Some(code);
        self.write()
    }
}

/// Writes a file whole or not at all (write, fsync, rename).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), MissionError> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(io(&tmp))?;
    f.write_all(bytes).map_err(io(&tmp))?;
    f.sync_all().map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn oracle() -> PipelineConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/mock-oracle.toml");
        PipelineConfig::load(&path).unwrap()
    }

    fn log(text: &str, record: Option<u64>) -> Result<(), MissionError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("arm.sent.log");
        std::fs::write(&path, text).unwrap();
        check_arm_log(&path, record)
    }

    #[test]
    fn a_move_log_one_behind_the_arm_record_is_whole() {
        assert!(log("1\n2\n", Some(3)).is_ok());
        assert!(log("1\n2\n3\n", Some(3)).is_ok());
    }

    #[test]
    fn a_move_log_cut_mid_line_is_truncated() {
        let e = log("1\n2\n3", Some(3)).unwrap_err().to_string();
        assert!(e.contains("arm.sent.log") && e.contains("truncated"), "{e}");
    }

    #[test]
    fn a_move_log_ahead_of_the_arm_record_is_refused() {
        let e = log("1\n2\n3\n", Some(1)).unwrap_err().to_string();
        assert!(e.contains("command 3") && e.contains("accepted 1"), "{e}");
    }

    #[test]
    fn a_fault_log_line_that_is_not_a_fault_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("faults.log");
        std::fs::write(&path, "3 crash:estimate@step=3\n4 nonsense\n").unwrap();
        let e = check_fault_log(&path).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("nonsense"), "{e}");
    }

    #[test]
    fn a_new_directory_starts_a_mission_and_writes_its_file() {
        let dir = tempfile::tempdir().unwrap();
        let opened = open(dir.path(), &oracle(), false, Duration::ZERO).unwrap();
        assert!(matches!(opened, Opened::Start(_)));
        let file = read_mission(&mission_path(dir.path())).unwrap();
        assert_eq!((file.version, file.state), (FORMAT, State::Running));
        assert_eq!(file.config_sha256, config_digest(&oracle()).unwrap());
    }

    #[test]
    fn a_directory_held_by_a_supervisor_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let _held = open(dir.path(), &oracle(), false, Duration::ZERO).unwrap();
        let e = open(dir.path(), &oracle(), false, Duration::ZERO).unwrap_err();
        assert!(matches!(e, MissionError::InUse { .. }), "{e}");
    }

    #[test]
    fn stage_files_without_a_mission_file_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("arm.sent.log"), "1\n").unwrap();
        let e = open(dir.path(), &oracle(), false, Duration::ZERO)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("arm.sent.log") && e.contains("mission.toml"),
            "{e}"
        );
    }

    #[test]
    fn new_removes_the_last_missions_files_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("arm.sent.log"), "1\n").unwrap();
        std::fs::write(dir.path().join("notes.txt"), "mine").unwrap();
        let opened = open(dir.path(), &oracle(), true, Duration::ZERO).unwrap();
        assert!(matches!(opened, Opened::Start(_)));
        assert!(!dir.path().join("arm.sent.log").exists());
        assert!(dir.path().join("notes.txt").exists());
    }
}
