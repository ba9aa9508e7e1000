//! What a restarted stage resumes from: the estimator's checkpoint.
//!
//! Under `aod run` every stage gets a run directory (`AOD_RUN_DIR`, made and removed by the
//! supervisor). After each detection it handles (applied, or rejected as corrupt), the
//! estimate stage writes the complete particle-filter state (`ParticleFilter::state()`, the
//! sufficient statistics included) together with the number of the last detection handled
//! and the count applied, atomically (write + rename). A restarted estimator restores it
//! (`ParticleFilter::restore`), then applies from the detection service's history only the
//! detections numbered after it: each detection is applied exactly once, even when the
//! detect stage (whose publisher holds that history) was restarted in between.

use aod_stages::domain::Hemisphere;
use aod_stages::filter::particle::{FilterState, ParticleFilter};
use aod_stages::filter::{Belief, Estimator, ParticleView, Predictive};
use aod_stages::reward::{Basis, Features};
use aod_stages::sensor::Measurement;
use aod_stages::stage::estimate::EstimateStage;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use tracing::{info, warn};

/// Environment variable naming the run directory the supervisor made.
pub const ENV_RUN_DIR: &str = "AOD_RUN_DIR";

/// What the arm stage records of each command it accepts for motion.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmRecord {
    seq: u64,
    target: [f64; 6],
}

fn arm_path(run_dir: &Path) -> PathBuf {
    run_dir.join("arm.last.toml")
}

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

/// The last command the arm stage of this run accepted (sequence number, target), if any:
/// a restarted arm stage never executes it again, and a mock robot restarted with the stage
/// starts where that command took it (a real one reports its own pose).
pub fn load_arm(run_dir: &Path) -> Option<(u64, aod_stages::pose::TcpPose)> {
    let text = std::fs::read_to_string(arm_path(run_dir)).ok()?;
    let r: ArmRecord = toml::from_str(&text).ok()?;
    Some((r.seq, aod_stages::pose::TcpPose(r.target)))
}

/// Records each accepted command in the run directory (write + rename) before it is sent.
pub fn arm_recorder(run_dir: &Path) -> aod_stages::stage::arm::AcceptHook {
    let path = arm_path(run_dir);
    Box::new(move |seq, target| {
        let r = ArmRecord {
            seq,
            target: target.0,
        };
        let tmp = path.with_extension("tmp");
        let written = toml::to_string(&r)
            .map_err(std::io::Error::other)
            .and_then(|t| std::fs::write(&tmp, t))
            .and_then(|()| std::fs::rename(&tmp, &path));
        let logged = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(arm_log_path(path.parent().unwrap_or(Path::new("."))))
            .and_then(|mut f| std::io::Write::write_all(&mut f, format!("{seq}\n").as_bytes()));
        if let Err(e) = written.and(logged) {
            warn!(
                "recording the arm's command {seq} in {}: {e}",
                path.display()
            );
        }
    })
}

/// The estimator's checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// The filter.
    pub state: FilterState,
    /// The last detection handled (applied or rejected).
    pub last_seq: u64,
    /// Detections applied.
    pub applied: u64,
}

/// Where the estimator's checkpoint lives in a run directory.
pub fn checkpoint_path(run_dir: &Path) -> PathBuf {
    run_dir.join("estimate.checkpoint.toml")
}

/// Reads a checkpoint; `None` when there is none or it does not parse (logged).
pub fn load(path: &Path) -> Option<Checkpoint> {
    let text = std::fs::read_to_string(path).ok()?;
    match toml::from_str(&text) {
        Ok(c) => Some(c),
        Err(e) => {
            warn!(
                "estimator checkpoint {}: {e}; starting from the prior",
                path.display()
            );
            None
        }
    }
}

fn save(path: &Path, c: &Checkpoint) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    // TOML: it keeps non-finite floats (log weights may be -inf), which JSON cannot.
    let text = toml::to_string(c).map_err(std::io::Error::other)?;
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// A particle filter whose state after every update is kept for the checkpoint.
struct Snapshotting {
    inner: ParticleFilter,
    latest: Arc<Mutex<FilterState>>,
}

impl Belief for Snapshotting {
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn mean(&self) -> Vec<f64> {
        self.inner.mean()
    }
    fn covariance(&self) -> DMatrix<f64> {
        self.inner.covariance()
    }
    fn ess(&self) -> f64 {
        self.inner.ess()
    }
    fn predictive(&self, features: &Features) -> Predictive {
        self.inner.predictive(features)
    }
    fn particles(&self) -> ParticleView<'_> {
        self.inner.particles()
    }
    fn covariance_trace(&self) -> f64 {
        self.inner.covariance_trace()
    }
}

impl Estimator for Snapshotting {
    fn update(&mut self, measurement: &Measurement) {
        self.inner.update(measurement);
        if let Ok(mut l) = self.latest.lock() {
            *l = self.inner.state();
        }
    }
    fn measurements(&self) -> u64 {
        self.inner.measurements()
    }
}

/// The estimate stage's logic for `filter`: resumed from the run directory's checkpoint when
/// there is one (a restart), and checkpointing after every detection. Without a run
/// directory (`aod stage` alone, in-process runs) it is the plain stage.
pub fn estimate_stage(
    filter: ParticleFilter,
    basis: Basis,
    hemisphere: Hemisphere,
    run_dir: Option<&Path>,
) -> EstimateStage {
    let Some(dir) = run_dir else {
        return EstimateStage::new(Box::new(filter), basis, hemisphere);
    };
    let path = checkpoint_path(dir);
    let (filter, last_seq, applied) = match load(&path) {
        Some(c) if c.state.config == *filter.config() => {
            let (last_seq, applied) = (c.last_seq, c.applied);
            match ParticleFilter::restore(c.state) {
                Ok(f) => {
                    info!(
                        "estimator resumed from its checkpoint: {applied} detections applied, \
                         the last handled number {last_seq}"
                    );
                    (f, last_seq, applied)
                }
                Err(e) => {
                    warn!(
                        "estimator checkpoint {}: {e}; starting from the prior",
                        path.display()
                    );
                    (filter, 0, 0)
                }
            }
        }
        Some(_) => {
            warn!("estimator checkpoint of another configuration: starting from the prior");
            (filter, 0, 0)
        }
        None => (filter, 0, 0),
    };
    let latest = Arc::new(Mutex::new(filter.state()));
    let snap = Snapshotting {
        inner: filter,
        latest: latest.clone(),
    };
    let mut logic = EstimateStage::resume(Box::new(snap), basis, hemisphere, last_seq, applied);
    let writer = CheckpointWriter::spawn(path);
    logic.on_handled(Box::new(move |last_seq, applied| {
        let Ok(state) = latest.lock() else { return };
        writer.write(Checkpoint {
            state: state.clone(),
            last_seq,
            applied,
        });
    }));
    logic
}

/// Writes checkpoints off the estimator's critical path (a TOML file of 10 000 particles takes
/// milliseconds): the newest checkpoint wins and one not yet written when a newer one arrives
/// is dropped. That is safe because a restarted estimator applies every detection newer than
/// its checkpoint from the detection history; the checkpoint only bounds how far back that is.
struct CheckpointWriter {
    path: PathBuf,
    /// The next checkpoint to write, and the writer thread's wake-up; `None` when no thread
    /// could be started (then writes are synchronous).
    slot: Option<Arc<(Mutex<Option<Checkpoint>>, Condvar)>>,
}

impl CheckpointWriter {
    fn spawn(path: PathBuf) -> Self {
        let slot = Arc::new((Mutex::new(None::<Checkpoint>), Condvar::new()));
        let shared = slot.clone();
        let target = path.clone();
        let started = std::thread::Builder::new()
            .name("checkpoint".into())
            .spawn(move || {
                let (lock, wake) = &*shared;
                loop {
                    let next = {
                        let Ok(mut guard) = lock.lock() else { return };
                        loop {
                            if let Some(c) = guard.take() {
                                break c;
                            }
                            guard = match wake.wait(guard) {
                                Ok(g) => g,
                                Err(_) => return,
                            };
                        }
                    };
                    if let Err(e) = save(&target, &next) {
                        warn!("writing the estimator checkpoint {}: {e}", target.display());
                    }
                }
            });
        match started {
            Ok(_) => CheckpointWriter {
                path,
                slot: Some(slot),
            },
            Err(e) => {
                warn!("no checkpoint writer thread ({e}): checkpoints are written in line");
                CheckpointWriter { path, slot: None }
            }
        }
    }

    fn write(&self, c: Checkpoint) {
        match &self.slot {
            Some(slot) => {
                let (lock, wake) = &**slot;
                if let Ok(mut guard) = lock.lock() {
                    *guard = Some(c);
                    wake.notify_one();
                }
            }
            None => {
                if let Err(e) = save(&self.path, &c) {
                    warn!(
                        "writing the estimator checkpoint {}: {e}",
                        self.path.display()
                    );
                }
            }
        }
    }
}
