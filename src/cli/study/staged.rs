//! The study on the stage logic of `aod run` (`--sensor render`, `--sensor oracle`): every
//! (method, run) pair is one [`aod_pipeline::lockstep::run`]: the five stages of `aod run` on
//! the same host code, turned in lock step in one thread, run in parallel on the study's rayon
//! pool. The arm is `aod-hw-mocks`' kinematic arm, settling at once.
//!
//! - `render`: the scenario's `[render]` world. Every run is a trial of it
//!   (`aod_hw_mocks::render::SyntheticCamera::trial` from the run's world seed: where the
//!   objects lie, the light, the camera's noise, the hand-eye and arrival errors of the
//!   world's `[randomise]`), drawn at the world's frame size. Each worker thread builds, the
//!   first time it takes a run, one ONNX Runtime session of the world's detector
//!   (`aod_drivers::onnx`, with the detector's `threads` intra-op threads, 1 in the shipped
//!   scenarios), and lends it to each run it takes; the detect stage of the run owns it only
//!   for the run.
//! - `oracle`: `aod run`'s oracle detector (the scenario's numerical sensor at the frame's
//!   pose, noise from its seed and the step) on 64x48 synthetic frames (the oracle reads the
//!   pose, not the pixels).
//!
//! Run `r` is the loop of a config with `seed = mission_seed(--seed, r)` (the same for every
//! method: a paired comparison); the JSON lists it per run, so any run can be replayed with
//! `aod run`. The world's trial is `LoopSeeds::derive(seed).world`'s, as in `aod run` with
//! that seed. The result does not depend on `--threads`: a run's frames, detections and
//! draws depend only on its seeds.

use super::{Sensor, StudyPlan, StudyReport, pool, progress_bar, report, tasks};
use anyhow::Context;
use aod_drivers::onnx::YoloDetector;
use aod_hw_mocks::kinematic_arm::{KinematicArm, ManualClock};
use aod_hw_mocks::render::{Resolution, SceneConfig, SyntheticCamera};
use aod_pipeline::lockstep::{self, Mission, StagedRun};
use aod_stages::domain::{AZIMUTH_COLUMNS, Cell, ELEVATION_ROWS};
use aod_stages::pose::TcpPose;
use aod_stages::robot::ArmDriver;
use aod_stages::scenario::{RenderWorld, Scenario};
use aod_stages::seed::{LoopSeeds, mission_seed};
use aod_stages::sim::RunResult;
use aod_stages::stage::StopReason;
use aod_stages::stage::capture::{
    CaptureError, FrameBuf, FrameGeometry, FrameSource, SyntheticPattern,
};
use aod_stages::stage::detect::{DetectError, Detector, DetectorOutput, FrameView, Oracle};
use nalgebra::Isometry3;
use rayon::prelude::*;
use serde::Serialize;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, PoisonError};
use std::time::{Duration, Instant};

/// The frames the oracle runs capture (any size would do: the oracle reads only the pose).
const ORACLE_FRAME: (u32, u32, f64) = (64, 48, 69.0);

/// What the loop on the stage logic adds to the study's JSON.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StagedReport {
    /// `render` or `oracle`.
    pub sensor: &'static str,
    /// The scene drawn (`render`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// The detector's model file (`render`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Measurements (frames captured and detected) over all runs.
    pub measurements: u64,
    /// Where the time went (wall clock: varies from one study to the next, unlike the rest).
    pub timing: Timing,
    /// Every run, method after method, in run order.
    pub runs: Vec<RunRecord>,
}

/// Where a study's time went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timing {
    /// Worker threads.
    pub threads: usize,
    /// Seconds the workers spent building their detector sessions and every run's trial
    /// camera, in all.
    pub setup_seconds: f64,
    /// Mean milliseconds per measurement in the frame source (the renderer).
    pub capture_ms: f64,
    /// Mean milliseconds per measurement in the detector (YOLO: pre-processing, inference,
    /// decoding).
    pub detect_ms: f64,
    /// Mean milliseconds per measurement in the rest of the loop: the particle filter's
    /// update, the planner, the stages' bookkeeping.
    pub estimate_plan_ms: f64,
}

/// One run of the study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    /// The planner.
    pub method: String,
    /// The run's index.
    pub run: usize,
    /// The config seed of the run (`seed = …` in a pipeline config replays it with `aod run`).
    pub seed: u64,
    /// The step at which it converged (`null`: not within the step limit).
    pub convergence: Option<usize>,
    /// Why it ended.
    pub stop: StopReason,
    /// Measurements taken.
    pub measurements: u64,
    /// `[elevation°, azimuth°]` of every viewpoint, `p₀` first.
    pub path: Vec<[f64; 2]>,
    /// The confidence measured at every step (`null`: a missed detection).
    pub measured: Vec<Option<f64>>,
}

/// A worker's camera or detector, lent to one run at a time: the stages own a `Box<dyn …>`
/// for the run, the worker keeps the object (and its ONNX Runtime session) for the next one.
/// It also adds the time spent inside it to a counter. Only the worker's own thread ever
/// locks it.
struct Lent<T> {
    inner: Arc<Mutex<T>>,
    spent: Arc<AtomicU64>,
}

impl<T> Clone for Lent<T> {
    fn clone(&self) -> Self {
        Lent {
            inner: self.inner.clone(),
            spent: self.spent.clone(),
        }
    }
}

impl<T> Lent<T> {
    fn new(inner: T, spent: Arc<AtomicU64>) -> Self {
        Lent {
            inner: Arc::new(Mutex::new(inner)),
            spent,
        }
    }

    fn lock(&self) -> MutexGuard<'_, T> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn timed<R>(&self, f: impl FnOnce(&mut T) -> R) -> R {
        let t = Instant::now();
        let r = f(&mut self.lock());
        self.spent.fetch_add(nanos(t.elapsed()), Ordering::Relaxed);
        r
    }
}

impl<T: FrameSource> FrameSource for Lent<T> {
    fn geometry(&self) -> FrameGeometry {
        self.lock().geometry()
    }

    fn draw(&mut self, pose: &TcpPose, step: u64, frame: FrameBuf<'_>) -> Result<(), CaptureError> {
        self.timed(|s| s.draw(pose, step, frame))
    }
}

impl<T: Detector> Detector for Lent<T> {
    fn name(&self) -> &'static str {
        self.lock().name()
    }

    fn detect(&mut self, frame: &FrameView<'_>) -> Result<DetectorOutput, DetectError> {
        self.timed(|d| d.detect(frame))
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// One worker's detector session (a run's camera is its own: each run is a trial).
type Worker = Lent<YoloDetector>;

/// The time counters of a study.
#[derive(Default)]
struct Clocks {
    capture: Arc<AtomicU64>,
    detect: Arc<AtomicU64>,
    runs: AtomicU64,
    setup: AtomicU64,
}

/// Runs the study with the loop on the stage logic (see the module docs).
pub fn compute(
    scenario: &Scenario,
    plan: &StudyPlan,
) -> anyhow::Result<(StudyReport, Vec<Vec<RunResult>>)> {
    let pool = pool(plan.threads)?;
    let threads = pool.current_num_threads();
    let world = match &plan.sensor {
        Sensor::Render(w) => {
            let scene = SceneConfig::load(&w.scene)
                .with_context(|| format!("the [render] scene of {}", scenario.name()))?;
            Some((w, scene))
        }
        Sensor::Oracle => None,
        Sensor::Analytic => anyhow::bail!("the analytic sensor has no stage loop"),
    };
    // The loop believes the camera is mounted as the rendered world mounts it (no calibration
    // error); the oracle's camera is at the TCP.
    let hand_eye = match &world {
        Some((w, scene)) => scene
            .camera
            .mount
            .isometry()
            .with_context(|| format!("{}: camera.mount", w.scene.display()))?,
        None => Isometry3::identity(),
    };
    let clocks = Clocks::default();
    let slots: Vec<OnceLock<Result<Worker, String>>> =
        (0..threads).map(|_| OnceLock::new()).collect();
    let worker = |slot: usize| -> anyhow::Result<Worker> {
        let Some((w, _)) = &world else {
            anyhow::bail!("no rendered world");
        };
        let built = slots[slot.min(threads - 1)].get_or_init(|| {
            let t = Instant::now();
            let detector = crate::hardware::load_detector(&w.detector)
                .map_err(|e| format!("loading the detector {}: {e}", w.detector.model.display()))?;
            clocks
                .setup
                .fetch_add(nanos(t.elapsed()), Ordering::Relaxed);
            Ok(Lent::new(detector, clocks.detect.clone()))
        });
        built.clone().map_err(anyhow::Error::msg)
    };
    let tasks = tasks(plan.methods.len(), plan.runs);
    let bar = progress_bar(tasks.len());
    // Off a terminal (a log, CI) a line per finished run stands in for the bar.
    let lines = !std::io::stderr().is_terminal();
    let done = AtomicUsize::new(0);
    let start = Instant::now();
    let results: Vec<anyhow::Result<(u64, StagedRun)>> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(m, r)| {
                let method = &plan.methods[m];
                let seed = mission_seed(plan.seed, r as u64);
                let seeds = LoopSeeds::derive(seed);
                let (source, detector): (Box<dyn FrameSource>, Box<dyn Detector>) =
                    if let Some((w, scene)) = &world {
                        let detector = worker(rayon::current_thread_index().unwrap_or(0))?;
                        // The run's trial of the world, as `aod run` with this seed draws it.
                        let t = Instant::now();
                        let resolution = Resolution {
                            width: w.width,
                            height: w.height,
                        };
                        let camera = SyntheticCamera::trial(scene, seeds.world, resolution)
                            .with_context(|| format!("{}: trial {}", w.scene.display(), seeds.world))?;
                        clocks
                            .setup
                            .fetch_add(nanos(t.elapsed()), Ordering::Relaxed);
                        (
                            Box::new(Lent::new(camera, clocks.capture.clone())),
                            Box::new(detector),
                        )
                    } else {
                        let (w, h, fov) = ORACLE_FRAME;
                        let g = FrameGeometry::new(w, h, fov).context("oracle frame geometry")?;
                        let oracle = Oracle::new(
                            scenario.simulated_sensor(),
                            scenario.hemisphere,
                            Isometry3::identity(),
                            seeds.detector,
                        );
                        (
                            Box::new(Lent::new(SyntheticPattern::new(g), clocks.capture.clone())),
                            Box::new(Lent::new(oracle, clocks.detect.clone())),
                        )
                    };
                let mission = Mission {
                    hand_eye,
                    ..Mission::seeded(scenario, method, plan.particles, seed, plan.steps, plan.rules)
                };
                let t = Instant::now();
                let arm = |start| {
                    Box::new(KinematicArm::new(start, Duration::ZERO, ManualClock::new()))
                        as Box<dyn ArmDriver>
                };
                let out = lockstep::run(&mission, source, detector, arm)
                    .with_context(|| format!("method {method}, run {r} (seed {seed})"))?;
                clocks.runs.fetch_add(nanos(t.elapsed()), Ordering::Relaxed);
                bar.inc(1);
                let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                if lines {
                    let end = match out.run.convergence {
                        Some(k) => format!("reached at step {k}"),
                        None => "step limit".to_string(),
                    };
                    eprintln!(
                        "aod study: {n}/{} runs: {method} run {r} (seed {seed}): {end}, {} measurements, {:.1} s",
                        tasks.len(),
                        out.run.measurements,
                        t.elapsed().as_secs_f64()
                    );
                }
                Ok((seed, out))
            })
            .collect()
    });
    let wall_seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut grouped: Vec<Vec<RunResult>> = vec![Vec::with_capacity(plan.runs); plan.methods.len()];
    let mut records = Vec::with_capacity(tasks.len());
    let mut measurements = 0;
    for (&(m, r), result) in tasks.iter().zip(results) {
        let (seed, out) = result?;
        measurements += out.run.measurements;
        records.push(RunRecord {
            method: plan.methods[m].clone(),
            run: r,
            seed,
            convergence: out.run.convergence,
            stop: out.stop,
            measurements: out.run.measurements,
            path: out
                .run
                .path
                .iter()
                .map(|c| [c.elevation_deg(), c.azimuth_deg()])
                .collect(),
            measured: out.measured,
        });
        grouped[m].push(out.run);
    }
    let per = |ns: u64| ns as f64 / 1e6 / measurements.max(1) as f64;
    let (capture, detect) = (
        clocks.capture.load(Ordering::Relaxed),
        clocks.detect.load(Ordering::Relaxed),
    );
    let rest = clocks
        .runs
        .load(Ordering::Relaxed)
        .saturating_sub(capture + detect);
    let (width, height) = match &world {
        Some((w, _)) => (w.width, w.height),
        None => (ORACLE_FRAME.0, ORACLE_FRAME.1),
    };
    let staged = StagedReport {
        sensor: plan.sensor.name(),
        scene: world.as_ref().map(|(w, _)| w.scene.display().to_string()),
        model: world
            .as_ref()
            .map(|(w, _)| w.detector.model.display().to_string()),
        width,
        height,
        measurements,
        timing: Timing {
            threads,
            setup_seconds: clocks.setup.load(Ordering::Relaxed) as f64 / 1e9,
            capture_ms: per(capture),
            detect_ms: per(detect),
            estimate_plan_ms: per(rest),
        },
        runs: records,
    };
    Ok((
        report(scenario, plan, wall_seconds, &grouped, Some(staged)),
        grouped,
    ))
}

/// The detector's confidence at every viewpoint of a rendered world (the data set of
/// `aod collect`, one frame per viewpoint), for the plots.
pub fn detector_map(world: &RenderWorld) -> anyhow::Result<super::plot::Map> {
    let scene = SceneConfig::load(&world.scene)?;
    let mut detector = crate::hardware::load_detector(&world.detector)
        .with_context(|| format!("loading the detector {}", world.detector.model.display()))?;
    let resolution = Resolution {
        width: world.width,
        height: world.height,
    };
    let (rows, _) = crate::cli::collect::collect(&scene, resolution, &mut detector, 1, None)?;
    let mut values = vec![None; ELEVATION_ROWS * AZIMUTH_COLUMNS];
    for r in &rows {
        let v = r.detected.then_some(r.confidence);
        if usize::from(r.row) == ELEVATION_ROWS - 1 {
            // The pole is one viewpoint: every pole cell shows it.
            for col in 0..AZIMUTH_COLUMNS {
                values[(ELEVATION_ROWS - 1) * AZIMUTH_COLUMNS + col] = v;
            }
        } else if let Some(c) = Cell::new(usize::from(r.row), usize::from(r.col)) {
            values[c.index()] = v;
        }
    }
    Ok(super::plot::Map {
        values,
        label: "detector confidence (aod collect)".to_string(),
    })
}

/// The lines the table adds for the loop on the stage logic.
pub fn table_lines(s: &StagedReport) -> String {
    let file = |p: &Option<String>| {
        p.as_deref()
            .map(|p| {
                std::path::Path::new(p)
                    .file_name()
                    .map_or(p.to_string(), |f| f.to_string_lossy().into_owned())
            })
            .unwrap_or_default()
    };
    let what = match s.sensor {
        "render" => format!(
            "scene {} at {}x{}, detector {}",
            file(&s.scene),
            s.width,
            s.height,
            file(&s.model)
        ),
        _ => format!(
            "aod run's oracle detector on {}x{} synthetic frames",
            s.width, s.height
        ),
    };
    let t = &s.timing;
    format!(
        "sensor {}: {what}; {} measurements, per measurement: capture {:.2} ms, detect {:.2} ms, estimate + plan {:.2} ms ({} workers, set-up {:.1} s)\n",
        s.sensor,
        s.measurements,
        t.capture_ms,
        t.detect_ms,
        t.estimate_plan_ms,
        t.threads,
        t.setup_seconds
    )
}
