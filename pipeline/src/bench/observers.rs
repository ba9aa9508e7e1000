//! Extra processes a case starts beside its stages: what the recorder or the bridge costs the
//! loop is measured by running the same case without them and with them, back to back.
//!
//! The bench knows nothing of what they are. An [`ObserverSpec`] is a name and the argument
//! lists of its processes, each started as `exe ARGS...` in order, with `{config}` replaced by
//! the case's config file, `{dir}` by the bench's scratch directory, `{case}` by the case's
//! index, `{port}` by a TCP port free on 127.0.0.1 (one per case) and `{cpus}` by the CPUs
//! the case's pinned stages leave free (`0,2`; empty when the stages are not pinned). Each
//! process keeps the observer contract ([`Observer`]): it says it is ready (subscribed) with
//! its first line on stdout, before the stages start; after the stages have stopped it gets
//! SIGTERM, and what it printed after its first line (its figures) is kept in the report.

use crate::child::Observer;
use std::path::Path;
use std::process::Command;

/// One kind of extra process set of a case: `none` (no process), `record`, `bridge`, ...
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObserverSpec {
    /// The name in the report (`none` for no observer).
    pub name: String,
    /// The argument list of each process, started in this order.
    pub processes: Vec<Vec<String>>,
}

impl ObserverSpec {
    /// No observer: the baseline.
    pub fn none() -> Self {
        ObserverSpec {
            name: "none".into(),
            processes: Vec::new(),
        }
    }
}

/// The processes of one case's observer, running.
pub(super) struct Running {
    children: Vec<Observer>,
}

/// A TCP port free on 127.0.0.1 now.
fn free_port() -> Result<u16, String> {
    std::net::TcpListener::bind(("127.0.0.1", 0))
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| format!("finding a free port: {e}"))
}

/// Where a case's observers run: what the placeholders stand for.
pub(super) struct Place<'a> {
    /// `{config}`: the case's config file.
    pub config: &'a Path,
    /// `{dir}`: the bench's scratch directory.
    pub dir: &'a Path,
    /// `{case}`: the case's index.
    pub case: usize,
    /// `{cpus}`: the CPUs the stages leave free.
    pub cpus: &'a [usize],
}

/// `args` with the placeholders replaced.
fn expand(args: &[String], place: &Place<'_>, port: u16) -> Vec<String> {
    args.iter()
        .map(|a| {
            a.replace("{config}", &place.config.display().to_string())
                .replace("{dir}", &place.dir.display().to_string())
                .replace("{case}", &place.case.to_string())
                .replace("{port}", &port.to_string())
                .replace("{cpus}", &crate::rt::cpu_list(place.cpus))
        })
        .collect()
}

/// Starts `spec`'s processes for a case and waits for each one's first line.
pub(super) fn start(spec: &ObserverSpec, exe: &Path, place: &Place<'_>) -> Result<Running, String> {
    let port = if spec.processes.is_empty() {
        0
    } else {
        free_port()?
    };
    let mut running = Running {
        children: Vec::new(),
    };
    for args in &spec.processes {
        let args = expand(args, place, port);
        let mut cmd = Command::new(exe);
        // The case config names its own domain, as for the stages.
        crate::context::without_ipc_overrides(&mut cmd);
        cmd.args(&args);
        let name = format!("observer {} ({args:?})", spec.name);
        let observer = Observer::start(&name, cmd, None).map_err(|e| e.to_string())?;
        running.children.push(observer);
    }
    Ok(running)
}

impl Running {
    /// SIGTERM to every process, last started first, each stopped as its contract says.
    /// What each printed after its first line, one entry each, or why it did not stop as it
    /// should.
    pub(super) fn stop(self) -> Vec<Result<String, String>> {
        let mut said: Vec<Result<String, String>> = self
            .children
            .into_iter()
            .rev()
            .map(|o| o.stop().map_err(|e| e.to_string()))
            .collect();
        said.reverse();
        said
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A place whose paths are never opened (the observers here are shell scripts).
    fn nowhere() -> Place<'static> {
        Place {
            config: Path::new("c"),
            dir: Path::new("d"),
            case: 0,
            cpus: &[],
        }
    }

    #[test]
    fn every_placeholder_is_replaced() {
        let args = [
            "--config={config}",
            "{dir}/{case}.mcap",
            "tcp/127.0.0.1:{port}",
            "--cpus={cpus}",
        ]
        .map(String::from);
        let place = Place {
            config: Path::new("/c.toml"),
            dir: Path::new("/d"),
            case: 3,
            cpus: &[0, 2],
        };
        let got = expand(&args, &place, 7447);
        assert_eq!(
            got,
            [
                "--config=/c.toml",
                "/d/3.mcap",
                "tcp/127.0.0.1:7447",
                "--cpus=0,2"
            ]
        );
    }

    #[test]
    fn an_observer_that_says_nothing_is_not_ready() {
        let spec = ObserverSpec {
            name: "mute".into(),
            processes: vec![vec!["-c".into(), "exit 0".into()]],
        };
        let e = start(&spec, Path::new("/bin/sh"), &nowhere())
            .err()
            .unwrap();
        assert!(
            e.contains("mute") && e.contains("before it was ready"),
            "{e}"
        );
    }

    #[test]
    fn an_observer_stopped_hands_back_what_it_printed_after_its_ready_line() {
        let spec = ObserverSpec {
            name: "echo".into(),
            processes: vec![vec![
                "-c".into(),
                "trap 'echo figures; exit 0' TERM; echo ready; while :; do sleep 0.01; done".into(),
            ]],
        };
        let r = start(&spec, Path::new("/bin/sh"), &nowhere()).unwrap();
        assert_eq!(r.stop(), [Ok("figures".to_string())]);
    }
}
