//! What the end-to-end tests share: an isolated iceoryx2 domain per test, a fast config, `aod
//! run` under a watchdog, the child processes of a pid, and the checks that nothing of a run stays
//! behind.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const AOD: &str = env!("CARGO_BIN_EXE_aod");

/// A test's own domain: a temp dir (config + iceoryx2 root) and a unique prefix.
pub struct Domain {
    pub dir: tempfile::TempDir,
    pub prefix: String,
}

/// What a finished `aod run` left.
pub struct Run {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
    pub json: serde_json::Value,
}

impl Domain {
    pub fn new(name: &str) -> Self {
        Domain {
            dir: tempfile::tempdir().unwrap(),
            prefix: format!("f{}{name}_", std::process::id()),
        }
    }

    /// `config/<name>`, made small and fast (few particles, small frames, short moves, quick
    /// heartbeats and restarts), `stop_at_target = false` (a fixed number of steps), then
    /// `edit` applied; written to the temp dir.
    pub fn config_from(
        &self,
        name: &str,
        steps: u64,
        edit: impl FnOnce(&mut toml::Table),
    ) -> PathBuf {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("config").join(name)).unwrap();
        let mut t: toml::Table = toml::from_str(&text).unwrap();
        let scenario = root.join("config").join(t["scenario"].as_str().unwrap());
        t.insert("scenario".into(), scenario.display().to_string().into());
        t.insert("max_steps".into(), (steps as i64).into());
        t.insert("stop_at_target".into(), false.into());
        let ipc = t["ipc"].as_table_mut().unwrap();
        ipc.insert(
            "root".into(),
            format!("{}/iox/", self.dir.path().display()).into(),
        );
        ipc.insert("prefix".into(), self.prefix.clone().into());
        ipc.insert("heartbeat_ms".into(), 50.into());
        let cap = t["capture"].as_table_mut().unwrap();
        cap.insert("width".into(), 160.into());
        cap.insert("height".into(), 120.into());
        t["estimate"]
            .as_table_mut()
            .unwrap()
            .insert("particles".into(), 300.into());
        t["arm"]
            .as_table_mut()
            .unwrap()
            .insert("move_time_ms".into(), 5.0.into());
        let sup = t
            .entry("supervisor")
            .or_insert(toml::Value::Table(Default::default()))
            .as_table_mut()
            .unwrap();
        sup.insert("backoff_ms".into(), 20.into());
        sup.insert("heartbeat_timeout_ms".into(), 3000.into());
        sup.insert("stop_timeout_ms".into(), 3000.into());
        edit(&mut t);
        let path = self.dir.path().join("pipeline.toml");
        std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
        path
    }

    pub fn config(&self, steps: u64, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
        self.config_from("mock-oracle.toml", steps, edit)
    }

    pub fn shm_leftovers(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&self.prefix))
            .collect()
    }

    /// `aod run --config CONFIG --json FILE ARGS...` under a watchdog; then checks that no
    /// process of the run is left and nothing of its domain stays in /dev/shm.
    pub fn run(&self, config: &Path, args: &[&str]) -> Run {
        let json = self.dir.path().join("summary.json");
        let _ = std::fs::remove_file(&json);
        let mut all = vec![
            "run",
            "--config",
            config.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ];
        all.extend_from_slice(args);
        let child = Command::new(AOD)
            .args(&all)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let out = wait_with_watchdog(child, Duration::from_secs(240));
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let left = processes_mentioning(config.to_str().unwrap());
        assert!(
            left.is_empty(),
            "processes left: {left:?}\nstderr:\n{stderr}"
        );
        let shm = self.shm_leftovers();
        assert!(
            shm.is_empty(),
            "left in /dev/shm: {shm:?}\nstderr:\n{stderr}"
        );
        let json = std::fs::read_to_string(&json)
            .map(|t| serde_json::from_str(&t).unwrap())
            .unwrap_or(serde_json::Value::Null);
        Run {
            code: out.status.code(),
            stdout,
            stderr,
            json,
        }
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        for n in self.shm_leftovers() {
            let _ = std::fs::remove_file(Path::new("/dev/shm").join(n));
        }
    }
}

/// Waits for a child, killing it after `limit` (a watchdog, not a timing assertion).
pub fn wait_with_watchdog(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "watchdog: killed after {limit:?}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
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

impl Run {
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

    pub fn events(&self, stage: &str, event: &str) -> Vec<String> {
        self.json["events"]
            .as_array()
            .unwrap()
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
