//! The supervisor-to-stage contract: what `aod run` hands every stage process it starts, in
//! one place.
//!
//! The supervisor writes a [`Handover`] into the child's environment ([`Handover::apply`]); the
//! child reads it back once ([`Handover::from_env`], the only reader of these variables) and
//! builds its [`StageContext`]: the run directory (checkpoint, arm log), the supervisor's pid
//! (the stage stops when it goes away) and the fault injector. The context is then passed to
//! the host; nothing below reaches for the environment or a global.
//!
//! ```
//! use aod_pipeline::context::{Handover, StageContext};
//! use aod_pipeline::msg::StageId;
//! let ctx = StageContext::standalone(StageId::Plan);
//! assert!(ctx.run_dir.is_none() && ctx.injector.is_empty());
//! let h = Handover::default();
//! assert!(h.faults.is_empty());
//! ```

use crate::config::{IpcConfig, PipelineConfig};
use crate::fault::{Fault, FaultError, Injector, parse_all};
use crate::msg::StageId;
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::Command;

/// The exit status of a stage process whose configuration does not let it start (a model
/// that does not load, a scene that is not there): sysexits' `EX_CONFIG`. The supervisor
/// never restarts a stage that exits with it, since the same configuration would stop it the
/// same way.
pub const EXIT_CONFIG: u8 = 78;

/// Extra fault specs, `;`-separated.
const FAULTS: &str = "AOD_FAULTS";
/// The run's fault log.
const FAULT_LOG: &str = "AOD_FAULT_LOG";
/// The run directory.
const RUN_DIR: &str = "AOD_RUN_DIR";
/// The supervisor's pid.
const SUPERVISOR_PID: &str = "AOD_SUPERVISOR_PID";
/// Replaces `ipc.root` (tests and parallel runs isolate their domains with it).
const IPC_ROOT: &str = "AOD_IPC_ROOT";
/// Replaces `ipc.prefix`.
const IPC_PREFIX: &str = "AOD_IPC_PREFIX";

/// What the supervisor hands a stage process.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Handover {
    /// Faults on top of the config's `[[faults]]` (`aod run --fault`).
    pub faults: Vec<String>,
    /// The run's fault log.
    pub fault_log: Option<PathBuf>,
    /// The run directory (estimator checkpoint, arm log), made and removed by the supervisor.
    pub run_dir: Option<PathBuf>,
    /// The supervisor's pid.
    pub supervisor_pid: Option<i32>,
}

impl Handover {
    /// Writes the handover into a child's environment.
    pub fn apply(&self, cmd: &mut Command) {
        cmd.env(FAULTS, self.faults.join(";"));
        if let Some(p) = &self.fault_log {
            cmd.env(FAULT_LOG, p);
        }
        if let Some(p) = &self.run_dir {
            cmd.env(RUN_DIR, p);
        }
        if let Some(p) = self.supervisor_pid {
            cmd.env(SUPERVISOR_PID, p.to_string());
        }
    }

    /// Reads what the supervisor handed this process (nothing, when started alone).
    pub fn from_env() -> Self {
        Self::from_vars(|k| std::env::var_os(k))
    }

    /// Reads a handover from the environment variables `var` looks up.
    fn from_vars(var: impl Fn(&str) -> Option<OsString>) -> Self {
        let path = |k: &str| var(k).filter(|v| !v.is_empty()).map(PathBuf::from);
        let text = |k: &str| var(k).and_then(|v| v.into_string().ok());
        Handover {
            faults: text(FAULTS)
                .map(|v| {
                    v.split(';')
                        .filter(|s| !s.trim().is_empty())
                        .map(str::to_string)
                        .collect()
                })
                .unwrap_or_default(),
            fault_log: path(FAULT_LOG),
            run_dir: path(RUN_DIR),
            supervisor_pid: text(SUPERVISOR_PID).and_then(|p| p.parse().ok()),
        }
    }
}

/// Applies `AOD_IPC_ROOT` and `AOD_IPC_PREFIX` to a loaded config (how tests and parallel
/// runs give every process of a run its own iceoryx2 domain).
pub fn ipc_overrides_from_env(ipc: &mut IpcConfig) {
    if let Some(root) = std::env::var_os(IPC_ROOT) {
        ipc.root = PathBuf::from(root);
    }
    if let Ok(prefix) = std::env::var(IPC_PREFIX) {
        ipc.prefix = prefix;
    }
}

/// Keeps this process's `AOD_IPC_ROOT` and `AOD_IPC_PREFIX` out of a child's environment,
/// for a child whose config names its domain already (`aod bench`'s case configs).
pub fn without_ipc_overrides(cmd: &mut Command) {
    cmd.env_remove(IPC_ROOT).env_remove(IPC_PREFIX);
}

/// What a stage process runs with besides its config.
#[derive(Debug)]
pub struct StageContext {
    /// The run directory (estimator checkpoint, arm log), when supervised.
    pub run_dir: Option<PathBuf>,
    /// The supervisor's pid, when supervised.
    pub supervisor_pid: Option<i32>,
    /// The stage's fault injector (empty: no faults).
    pub injector: Injector,
}

impl StageContext {
    /// A stage that runs alone: no run directory, no supervisor, no faults.
    pub fn standalone(stage: StageId) -> Self {
        StageContext {
            run_dir: None,
            supervisor_pid: None,
            injector: Injector::none(stage),
        }
    }

    /// The context of `stage` from the supervisor's handover: the config's parsed
    /// `[[faults]]` plus the handed-over specs.
    pub fn new(
        stage: StageId,
        config: &PipelineConfig,
        handover: &Handover,
    ) -> Result<Self, FaultError> {
        let mut faults: Vec<Fault> = config.faults.clone();
        faults.extend(parse_all(handover.faults.iter().map(String::as_str))?);
        Ok(StageContext {
            run_dir: handover.run_dir.clone(),
            supervisor_pid: handover.supervisor_pid,
            injector: Injector::new(stage, faults, config.file.seed, handover.fault_log.clone()),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_handover_survives_the_environment_of_a_child() {
        let h = Handover {
            faults: vec!["crash:plan@step=2".into(), "delay:detect=1ms".into()],
            fault_log: Some("/tmp/log".into()),
            run_dir: Some("/tmp/run".into()),
            supervisor_pid: Some(42),
        };
        // A real child (`env`) prints the environment it was given; read back from it.
        let mut cmd = Command::new("env");
        h.apply(&mut cmd);
        let ended = crate::child::Spawn::new("env", cmd)
            .stdout(crate::child::Pipe::Keep)
            .start()
            .unwrap()
            .finish(std::time::Duration::from_secs(30))
            .unwrap();
        let vars: std::collections::BTreeMap<&str, &str> = ended
            .stdout
            .lines()
            .filter_map(|l| l.split_once('='))
            .collect();
        let back = Handover::from_vars(|k| vars.get(k).map(OsString::from));
        assert_eq!(back, h);
    }
}
