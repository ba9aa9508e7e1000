//! `aod replay FILE.mcap`: the estimate and plan stages of a recorded run, run again on the
//! recorded detections, must make every decision the recording holds, bit for bit.
//!
//! The recording's `aod` metadata holds the run's config; the two stages are built from it
//! exactly as `aod run` builds them (`aod_pipeline::launch::run_stage`, same seeds, same
//! particle count) and run over the in-process transport. Each recorded detection is sent in
//! turn; the command the plan stage answers with is compared field by field (target cell,
//! action, stop code, the five scores and the TCP pose, as `f64` bits) with the recorded one.
//! The first step that differs is reported.

use aod_drivers::mcap::McapReader;
use aod_pipeline::config::{PipelineConfig, PipelineFile};
use aod_pipeline::context::StageContext;
use aod_pipeline::inproc::Bus;
use aod_pipeline::launch::{Hardware, run_stage};
use aod_pipeline::msg::{CommandMsg, DetectionMsg, HeartbeatMsg, StageId};
use aod_pipeline::port::{Receiver, Sender, Service, Transport, Waiter};
use aod_stages::pose::TcpPose;
use aod_stages::robot::ArmDriver;
use aod_stages::stage::capture::FrameSource;
use aod_stages::stage::detect::Detector;
use serde::Serialize;
use std::path::Path;
use std::time::{Duration, Instant};

/// Why a replay could not run (a difference is not an error: see [`ReplayReport`]).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The recording could not be read.
    #[error(transparent)]
    File(#[from] aod_drivers::mcap::McapError),
    /// The recording lacks what a replay needs.
    #[error("{path}: {message}")]
    Recording {
        /// The recording.
        path: String,
        /// What is missing or malformed.
        message: String,
    },
    /// The recorded config does not load any more.
    #[error("{path}: the recorded config: {source}")]
    Config {
        /// The recording.
        path: String,
        /// Why.
        source: aod_pipeline::config::ConfigError,
    },
    /// The stages did not answer.
    #[error("replay: {0}")]
    Stage(String),
}

/// The first decision that differs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// The step.
    pub step: u64,
    /// The field that differs first (`target`, `action`, `stop`, `scores`, `pose`, `missing`).
    pub field: String,
    /// The recorded value.
    pub recorded: String,
    /// The replayed value.
    pub replayed: String,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// Detections replayed.
    pub detections: u64,
    /// Recorded commands compared.
    pub decisions_compared: u64,
    /// Decisions identical to the recording, bit for bit.
    pub identical: u64,
    /// The first difference, if any.
    pub first_difference: Option<Difference>,
}

impl ReplayReport {
    /// One line for a person.
    pub fn render(&self) -> String {
        match &self.first_difference {
            None => format!(
                "replay: {} detections, {} decisions, all identical to the recording",
                self.detections, self.decisions_compared
            ),
            Some(d) => format!(
                "replay: decisions differ from step {}: {} recorded {}, replayed {} ({} of {} \
                 identical before)",
                d.step, d.field, d.recorded, d.replayed, self.identical, self.decisions_compared
            ),
        }
    }
}

/// The estimate and plan stages need no hardware.
struct NoHardware;

impl Hardware for NoHardware {
    fn arm_driver(&self, _: &PipelineConfig, _: TcpPose) -> Result<Box<dyn ArmDriver>, String> {
        Err("replay runs no arm".into())
    }
    fn frame_source(&self, _: &PipelineConfig) -> Result<Box<dyn FrameSource>, String> {
        Err("replay runs no camera".into())
    }
    fn detector(&self, _: &PipelineConfig) -> Result<Box<dyn Detector>, String> {
        Err("replay runs no detector".into())
    }
}

fn json_records<T: serde::de::DeserializeOwned>(
    r: &McapReader,
    path: &str,
    topic: &str,
) -> Result<Vec<T>, ReplayError> {
    r.messages(topic)?
        .into_iter()
        .map(|m| {
            serde_json::from_slice(&m.data).map_err(|e| ReplayError::Recording {
                path: path.into(),
                message: format!("topic {topic}: message {}: {e}", m.sequence),
            })
        })
        .collect()
}

/// The config a recording was made with.
pub fn recorded_config(r: &McapReader, path: &Path) -> Result<PipelineConfig, ReplayError> {
    let p = path.display().to_string();
    let missing = |what: &str| ReplayError::Recording {
        path: p.clone(),
        message: format!("no `{what}` in its `aod` metadata (not recorded by aod record?)"),
    };
    let text = r
        .metadata("aod", "config")
        .ok_or_else(|| missing("config"))?;
    let origin = r
        .metadata("aod", "config_path")
        .ok_or_else(|| missing("config_path"))?;
    let origin = Path::new(&origin);
    let file: PipelineFile =
        aod_stages::config_file::parse_toml(&text, &origin.display().to_string()).map_err(|e| {
            ReplayError::Config {
                path: p.clone(),
                source: e.into(),
            }
        })?;
    let base = origin.parent().unwrap_or(Path::new("."));
    PipelineConfig::from_file(file, origin, base)
        .map_err(|source| ReplayError::Config { path: p, source })
}

fn compare(step: u64, rec: &CommandMsg, got: &CommandMsg) -> Option<Difference> {
    let diff = |field: &str, a: String, b: String| {
        Some(Difference {
            step,
            field: field.into(),
            recorded: a,
            replayed: b,
        })
    };
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    if (rec.row, rec.col) != (got.row, got.col) {
        return diff(
            "target",
            format!("({}, {})", rec.row, rec.col),
            format!("({}, {})", got.row, got.col),
        );
    }
    if rec.action != got.action {
        return diff("action", rec.action.to_string(), got.action.to_string());
    }
    if rec.stop != got.stop {
        return diff("stop", rec.stop.to_string(), got.stop.to_string());
    }
    if bits(&rec.scores) != bits(&got.scores) {
        return diff(
            "scores",
            format!("{:?}", rec.scores),
            format!("{:?}", got.scores),
        );
    }
    if bits(&rec.pose) != bits(&got.pose) {
        return diff("pose", format!("{:?}", rec.pose), format!("{:?}", got.pose));
    }
    None
}

/// Replays `path`; `limit` bounds the wait for each decision.
pub fn replay(path: &Path, limit: Duration) -> Result<ReplayReport, ReplayError> {
    let p = path.display().to_string();
    let r = McapReader::open(path)?;
    // A ROS 2 bag carries the ROS 2 messages, which drop what a decision is compared on
    // (the scores, the action, the detections' exact fields): refused before anything runs.
    if r.profile()? == "ros2" {
        return Err(ReplayError::Recording {
            path: p,
            message: "a recording of the ROS 2 profile (`--record-profile ros2`) holds ROS 2 \
                      messages, not AOD's records: replay needs one of the `foxglove` profile \
                      (the default)"
                .into(),
        });
    }
    let config = recorded_config(&r, path)?;
    let detections: Vec<DetectionMsg> = json_records(&r, &p, "/aod/detection")?;
    let commands: Vec<CommandMsg> = json_records(&r, &p, "/aod/command")?;
    if detections.is_empty() {
        return Err(ReplayError::Recording {
            path: p,
            message: "no detections recorded".into(),
        });
    }
    let mut bus = Bus::new();
    let mut waiter = bus
        .waiter()
        .map_err(|e| ReplayError::Stage(e.to_string()))?;
    let mut cmd_rx = bus
        .receiver::<CommandMsg>(Service::Command, &mut waiter)
        .map_err(|e| ReplayError::Stage(e.to_string()))?;
    let mut beat_rx = bus
        .quiet_receiver::<HeartbeatMsg>(Service::Heartbeat, &mut waiter)
        .map_err(|e| ReplayError::Stage(e.to_string()))?;
    let mut det_tx = bus
        .sender::<DetectionMsg>(Service::Detection)
        .map_err(|e| ReplayError::Stage(e.to_string()))?;
    let config = &config;
    std::thread::scope(|scope| {
        for stage in [StageId::Estimate, StageId::Plan] {
            let mut b = bus.clone();
            scope.spawn(move || {
                let ctx = StageContext::standalone(stage);
                run_stage(stage, config, &NoHardware, &ctx, &mut b)
            });
        }
        let result = (|| {
            // Both stages up (first heartbeat each) before the first detection.
            let mut up = [false; 2];
            let t0 = Instant::now();
            while !(up[0] && up[1]) {
                if t0.elapsed() > limit {
                    return Err(ReplayError::Stage("the stages did not start".into()));
                }
                let _ = waiter.wait(Duration::from_millis(20));
                while let Ok(Some(h)) = beat_rx.try_recv() {
                    match StageId::from_index(h.header.stage as usize) {
                        Some(StageId::Estimate) => up[0] = true,
                        Some(StageId::Plan) => up[1] = true,
                        _ => {}
                    }
                }
            }
            let mut report = ReplayReport {
                detections: 0,
                decisions_compared: 0,
                identical: 0,
                first_difference: None,
            };
            for d in &detections {
                det_tx
                    .send(d)
                    .map_err(|e| ReplayError::Stage(e.to_string()))?;
                report.detections += 1;
                let recorded = commands.iter().find(|c| c.header.step == d.header.step);
                let t0 = Instant::now();
                let got = loop {
                    if let Ok(Some(c)) = cmd_rx.try_recv() {
                        if c.header.step == d.header.step {
                            break Some(c);
                        }
                        continue;
                    }
                    if t0.elapsed() > limit {
                        break None;
                    }
                    let _ = waiter.wait(Duration::from_millis(20));
                };
                let Some(rec) = recorded else { continue };
                report.decisions_compared += 1;
                let difference = match got {
                    Some(c) => compare(d.header.step, rec, &c),
                    None => Some(Difference {
                        step: d.header.step,
                        field: "missing".into(),
                        recorded: format!("({}, {})", rec.row, rec.col),
                        replayed: "no decision".into(),
                    }),
                };
                match difference {
                    None => report.identical += 1,
                    Some(diff) => {
                        report.first_difference = Some(diff);
                        break;
                    }
                }
            }
            Ok(report)
        })();
        bus.stop();
        result
    })
}
