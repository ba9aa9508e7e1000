//! `aod study`: the paper's numerical study, a Monte-Carlo comparison of planners.
//!
//! Every (method, run) pair is an independent closed-loop run ([`aod_stages::sim`]) with its
//! own seeds derived from `(--seed, method, run index)`, so the result is the same for a seed
//! whatever `--threads` is. Runs go in parallel on a local rayon pool. By default a move may
//! not return to a viewpoint already measured from while a new neighbour exists
//! (`--revisit forbid`, the rule of the authors' code; `allow` admits all five actions).
//!
//! Per method it reports the convergence time (first step whose viewpoint has **true**
//! confidence ≥ the scenario's threshold; the camera halts there and the curves hold their
//! last value): median, mean and 90th percentile, where a run that never got there within
//! `--steps` counts as `--steps` (so these are lower bounds when `reached < runs`), and the
//! share of runs that got there; the mean `D_k` (distance to the best grid viewpoint p*) and
//! `P_k` (trace of the posterior covariance) curves, and their final values.
//!
//! Outputs: a table on stdout, `--json FILE`, and with `--out DIR` the plots
//! `distance.{png,svg}`, `variance.{png,svg}`, `trajectory.{png,svg}` and
//! `confidence_map.{png,svg}`.
//!
//! `--sensor` chooses what measures. `analytic` (the default) is the paper's numerical
//! sensor in the closed loop of [`aod_stages::sim`]. `render` runs every run on the stage
//! logic of `aod run` ([`aod_stages::sim::staged`]): the renderer draws the frame at the
//! camera pose, the scenario's YOLO detector measures on it (one ONNX Runtime session per
//! worker thread), the estimate and plan stages act; it halts on the detector's measured
//! confidence unless `--halt true` ([`staged`]). `oracle` is that loop with `aod run`'s
//! oracle detector (the numerical sensor read at the frame's pose): the control that
//! separates what the pixels change from what the loop changes.

pub(crate) mod plot;
pub(crate) mod staged;

use anyhow::{Context, bail};
use aod_stages::planner::{self, Revisit};
use aod_stages::scenario::{RenderWorld, Scenario};
use aod_stages::sim::{self, Halt, Rules, RunResult};
use rayon::prelude::*;
use serde::Serialize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

/// Arguments of `aod study`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (s1, s2, s3: `config/scenarios/NAME.toml`) or a scenario TOML file.
    #[arg(long, default_value = "s1")]
    pub scenario: String,
    /// Planners to compare, comma-separated (dcee, dcee-nominal, dcee-sampled, mpc, entropy,
    /// ucb, thompson).
    #[arg(long, default_value = "dcee,mpc,entropy", value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Independent runs per method.
    #[arg(long, default_value_t = 100)]
    pub runs: usize,
    /// Step limit per run (moves).
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Particles per filter; overrides the scenario's `particles` (default: the scenario's,
    /// else 10000).
    #[arg(long)]
    pub particles: Option<usize>,
    /// Seed of the whole study.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the plots (PNG and SVG) into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// What ends a run: `true` (the true confidence at the viewpoint reaches the threshold,
    /// the study's definition; for a rendered scenario the confidence of its identified
    /// model) or `measured` (a noisy detection reaches it). Default: `measured` with
    /// `--sensor render` (as the paper's experiments and `aod run` halt), else `true`.
    #[arg(long, value_enum)]
    pub halt: Option<HaltArg>,
    /// What measures: `analytic` (the paper's numerical sensor, `aod_stages::sim`),
    /// `render` (the scenario's `[render]` scene drawn at the camera pose, its YOLO detector
    /// on the frames, on the stage logic of `aod run`), or `oracle` (the numerical sensor as
    /// `aod run`'s oracle detector, on that same stage logic).
    #[arg(long, value_enum, default_value_t = SensorArg::Analytic)]
    pub sensor: SensorArg,
    /// Whether a move may return to a viewpoint already measured from: `forbid` (the rule of
    /// the authors' published MATLAB planners: the best-scoring unvisited neighbour, the
    /// same rule for every method) or `allow` (all five actions of the paper's U, `stay`
    /// included).
    #[arg(long, value_enum, default_value_t = RevisitArg::Forbid)]
    pub revisit: RevisitArg,
}

/// `--revisit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RevisitArg {
    /// Every action is admissible.
    Allow,
    /// Visited viewpoints only when every neighbour has been visited.
    Forbid,
}

impl From<RevisitArg> for Revisit {
    fn from(r: RevisitArg) -> Self {
        match r {
            RevisitArg::Allow => Revisit::Allow,
            RevisitArg::Forbid => Revisit::Forbid,
        }
    }
}

/// `--sensor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SensorArg {
    /// The paper's numerical sensor in the study's own closed loop.
    Analytic,
    /// Rendered frames through the scenario's YOLO detector, on `aod run`'s stage logic.
    Render,
    /// The numerical sensor as the oracle detector, on `aod run`'s stage logic.
    Oracle,
}

/// What measures in a study: [`SensorArg`] with the rendered world resolved.
#[derive(Debug, Clone, PartialEq)]
pub enum Sensor {
    /// The paper's numerical sensor ([`aod_stages::sim`]).
    Analytic,
    /// The oracle detector on the stage logic ([`aod_stages::sim::staged`]).
    Oracle,
    /// The scenario's rendered world (paths resolved) on the stage logic.
    Render(RenderWorld),
}

impl Sensor {
    /// The name `--sensor` spells.
    pub fn name(&self) -> &'static str {
        match self {
            Sensor::Analytic => "analytic",
            Sensor::Oracle => "oracle",
            Sensor::Render(_) => "render",
        }
    }
}

/// `--halt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HaltArg {
    /// The true confidence reaches the threshold.
    True,
    /// A measured confidence reaches the threshold.
    Measured,
}

impl From<HaltArg> for Halt {
    fn from(h: HaltArg) -> Self {
        match h {
            HaltArg::True => Halt::TrueConfidence,
            HaltArg::Measured => Halt::Measured,
        }
    }
}

/// The study's results for one method (the JSON schema).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodSummary {
    /// Planner name.
    pub method: String,
    /// Runs made.
    pub runs: usize,
    /// Runs that reached the threshold within the step limit.
    pub reached: usize,
    /// `reached / runs`.
    pub success_rate: f64,
    /// Median convergence time, steps (never-reached runs count as the step limit).
    pub convergence_median: f64,
    /// Its 95 % bootstrap interval (`aod_stages::stats`, seeded by the study seed).
    pub convergence_median_ci95: [f64; 2],
    /// Mean convergence time, steps (same convention).
    pub convergence_mean: f64,
    /// Its 95 % bootstrap interval.
    pub convergence_mean_ci95: [f64; 2],
    /// Distinct paths (viewpoint sequences) among the runs: how many trials the runs were.
    pub distinct_paths: usize,
    /// 90th percentile (nearest rank) of the convergence time, steps (same convention).
    pub convergence_p90: f64,
    /// Mean final distance to p*.
    pub final_distance: f64,
    /// Mean final trace of the posterior covariance.
    pub final_variance: f64,
    /// Mean `D_k`, `k = 0..=steps`.
    pub distance_curve: Vec<f64>,
    /// Mean `P_k`, `k = 0..=steps`.
    pub variance_curve: Vec<f64>,
}

/// The whole study (the JSON document).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyReport {
    /// Scenario name.
    pub scenario: String,
    /// Particles per filter.
    pub particles: usize,
    /// Study seed.
    pub seed: u64,
    /// Runs per method.
    pub runs: usize,
    /// Step limit.
    pub steps: usize,
    /// What ended a run: `true` or `measured` confidence.
    pub halt: &'static str,
    /// Whether moves could return to visited viewpoints: `allow` or `forbid`.
    pub revisit: Revisit,
    /// Wall-clock seconds of the runs (not the plots).
    pub wall_seconds: f64,
    /// Per method, in the order asked.
    pub methods: Vec<MethodSummary>,
    /// The first method against each other, run by run over the same trials (every method
    /// meets the same prior draw and sensor noise): convergence steps `first − other`.
    pub paired: Vec<aod_stages::stats::PairedDifference>,
    /// The loop on the stage logic (`--sensor render` or `oracle`): the sensor, where the
    /// time went, every run; absent for the analytic sensor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub staged: Option<staged::StagedReport>,
}

/// Finds a scenario: an existing file, else `config/scenarios/NAME.toml` under the current
/// directory, else under the source tree the binary was built from.
pub fn resolve_scenario(name: &str) -> anyhow::Result<PathBuf> {
    let direct = Path::new(name);
    if direct.is_file() {
        return Ok(direct.to_path_buf());
    }
    if name.ends_with(".toml") || name.contains('/') {
        bail!("--scenario: no such file {name}");
    }
    let file = format!("{name}.toml");
    let tried = [
        Path::new("config/scenarios").join(&file),
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/scenarios")
            .join(&file),
    ];
    for p in &tried {
        if p.is_file() {
            return Ok(p.clone());
        }
    }
    bail!(
        "--scenario: no scenario named `{name}` (looked for {} and {})",
        tried[0].display(),
        tried[1].display()
    )
}

/// The convergence time of every run, steps (a run that never got there counts as the step
/// limit).
fn convergence_times(runs: &[RunResult], steps: usize) -> Vec<f64> {
    runs.iter()
        .map(|r| r.convergence.unwrap_or(steps) as f64)
        .collect()
}

/// Summarises the runs of one method; `seed` draws the bootstrap resamples.
pub fn summarise(method: &str, runs: &[RunResult], steps: usize, seed: u64) -> MethodSummary {
    use aod_stages::stats::{RESAMPLES, bootstrap_ci, mean, median};
    let times = convergence_times(runs, steps);
    let n = times.len();
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let p90 = if n == 0 {
        f64::NAN
    } else {
        sorted[((0.9 * n as f64).ceil() as usize).clamp(1, n) - 1]
    };
    let curve = |f: &dyn Fn(&RunResult) -> &Vec<f64>| -> Vec<f64> {
        let mut c = vec![0.0; steps + 1];
        for r in runs {
            for (a, v) in c.iter_mut().zip(f(r)) {
                *a += v;
            }
        }
        c.iter_mut().for_each(|v| *v /= n.max(1) as f64);
        c
    };
    let distance_curve = curve(&|r| &r.distance);
    let variance_curve = curve(&|r| &r.variance);
    let reached = runs.iter().filter(|r| r.convergence.is_some()).count();
    let paths: std::collections::BTreeSet<Vec<(u8, u8)>> = runs
        .iter()
        .map(|r| r.path.iter().map(|c| (c.row, c.col)).collect())
        .collect();
    let seed = aod_stages::seed::mix64(seed ^ 0xB007);
    MethodSummary {
        method: method.to_string(),
        runs: n,
        reached,
        success_rate: reached as f64 / n.max(1) as f64,
        convergence_median: median(&times),
        convergence_median_ci95: bootstrap_ci(&times, median, RESAMPLES, seed),
        convergence_mean: mean(&times),
        convergence_mean_ci95: bootstrap_ci(&times, mean, RESAMPLES, seed ^ 1),
        distinct_paths: paths.len(),
        convergence_p90: p90,
        final_distance: distance_curve.last().copied().unwrap_or(f64::NAN),
        final_variance: variance_curve.last().copied().unwrap_or(f64::NAN),
        distance_curve,
        variance_curve,
    }
}

/// The first method against each other one, run by run (`first − other`).
fn paired(
    methods: &[String],
    grouped: &[Vec<RunResult>],
    steps: usize,
    seed: u64,
) -> Vec<aod_stages::stats::PairedDifference> {
    let (Some(first), Some(first_runs)) = (methods.first(), grouped.first()) else {
        return Vec::new();
    };
    let a = convergence_times(first_runs, steps);
    methods
        .iter()
        .zip(grouped)
        .skip(1)
        .map(|(m, runs)| {
            let b = convergence_times(runs, steps);
            aod_stages::stats::PairedDifference::of(
                (first, &a),
                (m, &b),
                aod_stages::stats::RESAMPLES,
                aod_stages::seed::mix64(seed ^ 0xD1FF),
            )
        })
        .collect()
}

/// What to run: the validated arguments of `aod study`.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyPlan {
    /// Planner names.
    pub methods: Vec<String>,
    /// Runs per method.
    pub runs: usize,
    /// Step limit per run.
    pub steps: usize,
    /// Particles per filter.
    pub particles: usize,
    /// Study seed.
    pub seed: u64,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// What ends a run and which moves are admissible.
    pub rules: Rules,
    /// What measures.
    pub sensor: Sensor,
}

/// Everything `aod study` computes, without printing or writing: the report and every run
/// (grouped by method, in run order).
pub fn compute(
    scenario: &Scenario,
    plan: &StudyPlan,
) -> anyhow::Result<(StudyReport, Vec<Vec<RunResult>>)> {
    if plan.sensor != Sensor::Analytic {
        return staged::compute(scenario, plan);
    }
    let StudyPlan {
        ref methods,
        runs,
        steps,
        particles,
        seed,
        rules,
        ..
    } = *plan;
    let pool = pool(plan.threads)?;
    let tasks = tasks(methods.len(), runs);
    let bar = progress_bar(tasks.len());
    let start = std::time::Instant::now();
    let results: Vec<Result<RunResult, sim::SimError>> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(m, r)| {
                let out = sim::run(
                    scenario,
                    &methods[m],
                    particles,
                    steps,
                    seed,
                    r as u64,
                    rules,
                );
                bar.inc(1);
                out
            })
            .collect()
    });
    let wall_seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut grouped: Vec<Vec<RunResult>> = vec![Vec::with_capacity(runs); methods.len()];
    for (&(m, _), r) in tasks.iter().zip(results) {
        grouped[m].push(r.with_context(|| format!("method {}", methods[m]))?);
    }
    Ok((
        report(scenario, plan, wall_seconds, &grouped, None),
        grouped,
    ))
}

/// The worker pool (`threads` 0: one per core).
fn pool(threads: usize) -> anyhow::Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")
}

/// Every (method, run) pair, method after method.
fn tasks(methods: usize, runs: usize) -> Vec<(usize, usize)> {
    (0..methods)
        .flat_map(|m| (0..runs).map(move |r| (m, r)))
        .collect()
}

/// A progress bar over `len` runs on stderr when it is a terminal, else a hidden one.
fn progress_bar(len: usize) -> indicatif::ProgressBar {
    if std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(len as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs ({eta} left)",
        ) {
            b.set_style(style);
        }
        b
    } else {
        indicatif::ProgressBar::hidden()
    }
}

/// The report of a study from its runs, grouped by method.
fn report(
    scenario: &Scenario,
    plan: &StudyPlan,
    wall_seconds: f64,
    grouped: &[Vec<RunResult>],
    staged: Option<staged::StagedReport>,
) -> StudyReport {
    let methods = plan
        .methods
        .iter()
        .zip(grouped)
        .map(|(m, rs)| summarise(m, rs, plan.steps, plan.seed))
        .collect();
    let paired = paired(&plan.methods, grouped, plan.steps, plan.seed);
    StudyReport {
        scenario: scenario.name().to_string(),
        particles: plan.particles,
        seed: plan.seed,
        runs: plan.runs,
        steps: plan.steps,
        revisit: plan.rules.revisit,
        halt: match plan.rules.halt {
            Halt::TrueConfidence => "true",
            Halt::Measured => "measured",
        },
        wall_seconds,
        methods,
        paired,
        staged,
    }
}

/// The table printed on stdout.
pub fn table(report: &StudyReport) -> String {
    let mut s = format!(
        "scenario {}: {} runs x {} steps max, N = {}, seed {}, {:.2} s{}{}\n",
        report.scenario,
        report.runs,
        report.steps,
        report.particles,
        report.seed,
        report.wall_seconds,
        if report.halt == "true" {
            ""
        } else {
            ", halting on the measured confidence"
        },
        match report.revisit {
            Revisit::Allow => "",
            Revisit::Forbid => ", no revisits",
        }
    );
    s.push_str(&format!(
        "{:<14} {:>8} {:>8} {:>13} {:>8} {:>15} {:>8} {:>6} {:>10} {:>12}\n",
        "method",
        "reached",
        "median",
        "(95% CI)",
        "mean",
        "(95% CI)",
        "p90",
        "paths",
        "final D",
        "final P"
    ));
    let ci = |c: [f64; 2], digits: usize| format!("[{:.*}, {:.*}]", digits, c[0], digits, c[1]);
    for m in &report.methods {
        s.push_str(&format!(
            "{:<14} {:>7.0}% {:>8.1} {:>13} {:>8.2} {:>15} {:>8.1} {:>6} {:>10.4} {:>12.5}\n",
            m.method,
            100.0 * m.success_rate,
            m.convergence_median,
            ci(m.convergence_median_ci95, 1),
            m.convergence_mean,
            ci(m.convergence_mean_ci95, 2),
            m.convergence_p90,
            m.distinct_paths,
            m.final_distance,
            m.final_variance
        ));
    }
    for d in &report.paired {
        s.push_str(&format!(
            "{} - {}: mean {:+.2} {}, median {:+.1} {}; {} fewer steps in {} of {} trials, {} in {}\n",
            d.a,
            d.b,
            d.mean,
            ci(d.mean_ci95, 2),
            d.median,
            ci(d.median_ci95, 1),
            d.a,
            d.a_fewer,
            d.pairs,
            d.b,
            d.b_fewer
        ));
    }
    if let Some(st) = &report.staged {
        s.push_str(&staged::table_lines(st));
    }
    s
}

/// Runs the study.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let path = resolve_scenario(&args.scenario)?;
    let scenario = Scenario::load(&path)?;
    if args.runs == 0 {
        bail!("--runs: must be at least 1");
    }
    if args.steps == 0 {
        bail!("--steps: must be at least 1");
    }
    let particles = args.particles.or(scenario.file.particles).unwrap_or(10_000);
    if particles == 0 {
        bail!("--particles: must be at least 1");
    }
    let mut methods: Vec<String> = Vec::new();
    for m in &args.methods {
        let m = m.trim();
        planner::build(m, None, 0).with_context(|| format!("--methods: `{m}`"))?;
        if methods.iter().any(|x| x == m) {
            bail!("--methods: `{m}` given twice");
        }
        methods.push(m.to_string());
    }
    if methods.is_empty() {
        bail!("--methods: none given");
    }
    let sensor = match args.sensor {
        SensorArg::Analytic => Sensor::Analytic,
        SensorArg::Oracle => Sensor::Oracle,
        SensorArg::Render => {
            let world = scenario.file.render.as_ref().with_context(|| {
                format!(
                    "--sensor render: {} has no [render] table (the rendered scenarios are \
                     s1-render, s2-render and s3-render)",
                    path.display()
                )
            })?;
            Sensor::Render(world.resolved(path.parent().unwrap_or(Path::new("."))))
        }
    };
    let halt = args.halt.unwrap_or(match args.sensor {
        SensorArg::Render => HaltArg::Measured,
        SensorArg::Analytic | SensorArg::Oracle => HaltArg::True,
    });
    tracing::info!(
        "study {} ({}): {} x {} runs, N = {particles}, sensor {}",
        scenario.name(),
        path.display(),
        methods.join(","),
        args.runs,
        sensor.name()
    );
    let plan = StudyPlan {
        methods,
        runs: args.runs,
        steps: args.steps,
        particles,
        seed: args.seed,
        threads: args.threads,
        rules: Rules {
            halt: halt.into(),
            revisit: args.revisit.into(),
        },
        sensor,
    };
    let (report, runs) = compute(&scenario, &plan)?;
    print!("{}", table(&report));
    if let Some(file) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(file, text + "\n")
            .with_context(|| format!("cannot write {}", file.display()))?;
    }
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let map = match &plan.sensor {
            Sensor::Render(world) => Some(staged::detector_map(world)?),
            Sensor::Analytic | Sensor::Oracle => None,
        };
        plot::all(dir, &scenario, &report, &runs, map.as_ref())?;
    }
    Ok(0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn s1() -> Scenario {
        Scenario::load(&resolve_scenario("s1").unwrap()).unwrap()
    }

    #[test]
    fn summary_statistics_count_misses_as_the_step_limit() {
        let mk = |c: Option<usize>| RunResult {
            convergence: c,
            distance: vec![1.0; 11],
            variance: vec![2.0; 11],
            path: vec![],
            measurements: 0,
        };
        let runs = [mk(Some(2)), mk(Some(4)), mk(None), mk(Some(6))];
        let s = summarise("x", &runs, 10, 1);
        assert_eq!(s.reached, 3);
        assert_eq!(s.convergence_median, 5.0);
        assert_eq!(s.convergence_mean, 5.5);
        assert_eq!(s.convergence_p90, 10.0);
        assert_eq!(s.distance_curve.len(), 11);
        assert_eq!(s.final_variance, 2.0);
    }

    #[test]
    fn thread_count_does_not_change_the_result() {
        let s = s1();
        let plan = |seed, threads| StudyPlan {
            methods: vec!["dcee".to_string(), "entropy".to_string()],
            runs: 4,
            steps: 30,
            particles: 300,
            seed,
            threads,
            rules: Rules::default(),
            sensor: Sensor::Analytic,
        };
        let (a, ra) = compute(&s, &plan(9, 1)).unwrap();
        let (b, rb) = compute(&s, &plan(9, 2)).unwrap();
        assert_eq!(ra, rb);
        assert_eq!(a.methods, b.methods);
        let (c, _) = compute(&s, &plan(10, 2)).unwrap();
        assert_ne!(a.methods, c.methods);
    }
}
