//! Where a restarted stage resumes from: the stages' checkpoints in the run directory.
//!
//! Under `aod run` every stage gets a run directory (`AOD_RUN_DIR`, made by the supervisor and
//! removed at the end of the run, unless it is a mission's that outlives its supervisor:
//! `aod run --run-dir`, [`crate::mission`]). The host stores each [`Stage::checkpoint`](crate::stage::Stage::checkpoint)
//! there through a [`Store`], atomically (write + rename):
//!
//! - the arm's [`ArmRecord`] (the last command accepted for motion) before the command goes
//!   to the robot, and its sequence number in a log of every command sent
//!   ([`arm_log_figures`]: a number twice would be a command executed twice);
//! - the estimator's [`Checkpoint`](crate::stage::estimate::Checkpoint) (the complete particle-filter state, its sufficient
//!   statistics included, with the number of the last detection handled and the count
//!   applied), in line ([`TomlFile`]), before the belief of its detection goes out. A restarted estimator restores it,
//!   then applies from the detection service's history only the detections numbered after
//!   it: each detection is applied exactly once, even when the detect stage (whose publisher
//!   holds that history) was restarted in between.

use crate::stage::Store;
use crate::stage::arm::ArmRecord;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use tracing::warn;

/// Environment variable naming the run directory the supervisor made.
pub const ENV_RUN_DIR: &str = "AOD_RUN_DIR";

/// The log of every command sent to the robot in a run (one sequence number a line, from
/// every arm process of the run): a number twice would be a command executed twice.
pub fn arm_log_path(run_dir: &Path) -> PathBuf {
    run_dir.join("arm.sent.log")
}

/// (commands sent to the robot, sequence numbers sent more than once) of a run.
pub fn arm_log_figures(run_dir: &Path) -> (u64, u64) {
    let text = std::fs::read_to_string(arm_log_path(run_dir)).unwrap_or_default();
    let mut seen = std::collections::BTreeSet::new();
    let (mut sent, mut twice) = (0, 0);
    for seq in text.lines().filter_map(|l| l.trim().parse::<u64>().ok()) {
        sent += 1;
        if !seen.insert(seq) {
            twice += 1;
        }
    }
    (sent, twice)
}

/// Reads a TOML checkpoint; `None` when there is none or it does not parse (logged).
fn load<S: DeserializeOwned>(path: &Path) -> Option<S> {
    let text = std::fs::read_to_string(path).ok()?;
    match toml::from_str(&text) {
        Ok(c) => Some(c),
        Err(e) => {
            warn!("checkpoint {}: {e}; starting afresh", path.display());
            None
        }
    }
}

/// Writes a TOML checkpoint atomically (write + rename). TOML: it keeps non-finite floats
/// (log weights may be -inf), which JSON cannot.
fn save<S: Serialize>(path: &Path, c: &S) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    let text = toml::to_string(c).map_err(std::io::Error::other)?;
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The arm stage's checkpoints in a run directory: `arm.last.toml`, and the log of every
/// command sent.
pub struct ArmStore {
    last: TomlFile,
    log: PathBuf,
}

impl ArmStore {
    /// The store of the run directory `run_dir`.
    pub fn new(run_dir: &Path) -> Self {
        ArmStore {
            last: TomlFile::new(run_dir.join("arm.last.toml")),
            log: arm_log_path(run_dir),
        }
    }
}

impl Store<ArmRecord> for ArmStore {
    fn load(&self) -> Option<ArmRecord> {
        self.last.load()
    }

    fn save(&mut self, r: ArmRecord) {
        self.last.save(r);
        let logged = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .and_then(|mut f| std::io::Write::write_all(&mut f, format!("{}\n", r.seq).as_bytes()));
        if let Err(e) = logged {
            warn!(
                "logging the arm's command {} in {}: {e}",
                r.seq,
                self.log.display()
            );
        }
    }
}

/// Where the estimator's checkpoint lives in a run directory.
pub fn checkpoint_path(run_dir: &Path) -> PathBuf {
    run_dir.join("estimate.checkpoint.toml")
}

/// The estimator's checkpoints in a run directory, written in line: each is on disk before
/// the belief of its detection goes out. (Written by a thread of their own, as they once were,
/// a checkpoint could still be in the writer's hands when the estimator was killed; with the
/// detect stage killed too before the restarted estimator read the old detection history, that
/// detection was lost: one mission in a 500-kill soak.)
pub fn estimate_store(run_dir: &Path) -> TomlFile {
    TomlFile::new(checkpoint_path(run_dir))
}

/// A checkpoint kept in one TOML file, written in line and atomically (write + rename).
pub struct TomlFile {
    path: PathBuf,
}

impl TomlFile {
    /// The store of the file `path`.
    pub fn new(path: PathBuf) -> Self {
        TomlFile { path }
    }
}

impl<S: Serialize + DeserializeOwned> Store<S> for TomlFile {
    fn load(&self) -> Option<S> {
        load(&self.path)
    }

    fn save(&mut self, state: S) {
        if let Err(e) = save(&self.path, &state) {
            warn!("writing the checkpoint {}: {e}", self.path.display());
        }
    }
}
