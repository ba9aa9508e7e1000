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

pub(crate) mod plot;

use anyhow::{Context, bail};
use aod_stages::planner::{self, Revisit};
use aod_stages::scenario::Scenario;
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
    /// the study's definition) or `measured` (a noisy detection reaches it).
    #[arg(long, value_enum, default_value_t = HaltArg::True)]
    pub halt: HaltArg,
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
    /// Median convergence time, steps (never-reached runs count as the step limit).
    pub convergence_median: f64,
    /// Mean convergence time, steps (same convention).
    pub convergence_mean: f64,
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

/// Summarises the runs of one method.
pub fn summarise(method: &str, runs: &[RunResult], steps: usize) -> MethodSummary {
    let mut times: Vec<usize> = runs
        .iter()
        .map(|r| r.convergence.unwrap_or(steps))
        .collect();
    times.sort_unstable();
    let n = times.len();
    let median = if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        times[n / 2] as f64
    } else {
        0.5 * (times[n / 2 - 1] + times[n / 2]) as f64
    };
    let mean = times.iter().sum::<usize>() as f64 / n.max(1) as f64;
    let p90 = if n == 0 {
        f64::NAN
    } else {
        times[((0.9 * n as f64).ceil() as usize).clamp(1, n) - 1] as f64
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
    MethodSummary {
        method: method.to_string(),
        runs: n,
        reached: runs.iter().filter(|r| r.convergence.is_some()).count(),
        convergence_median: median,
        convergence_mean: mean,
        convergence_p90: p90,
        final_distance: distance_curve.last().copied().unwrap_or(f64::NAN),
        final_variance: variance_curve.last().copied().unwrap_or(f64::NAN),
        distance_curve,
        variance_curve,
    }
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
}

/// Everything `aod study` computes, without printing or writing: the report and every run
/// (grouped by method, in run order).
pub fn compute(
    scenario: &Scenario,
    plan: &StudyPlan,
) -> anyhow::Result<(StudyReport, Vec<Vec<RunResult>>)> {
    let StudyPlan {
        ref methods,
        runs,
        steps,
        particles,
        seed,
        threads,
        rules,
    } = *plan;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")?;
    let tasks: Vec<(usize, usize)> = (0..methods.len())
        .flat_map(|m| (0..runs).map(move |r| (m, r)))
        .collect();
    let bar = if std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(tasks.len() as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs ({eta} left)",
        ) {
            b.set_style(style);
        }
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let start = std::time::Instant::now();
    let results: Vec<Result<RunResult, sim::SimError>> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(m, r)| {
                let out = sim::run_ruled(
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
    let summaries = methods
        .iter()
        .zip(&grouped)
        .map(|(m, rs)| summarise(m, rs, steps))
        .collect();
    Ok((
        StudyReport {
            scenario: scenario.name().to_string(),
            particles,
            seed,
            runs,
            steps,
            revisit: rules.revisit,
            halt: match rules.halt {
                Halt::TrueConfidence => "true",
                Halt::Measured => "measured",
            },
            wall_seconds,
            methods: summaries,
        },
        grouped,
    ))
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
        "{:<14} {:>8} {:>8} {:>8} {:>8} {:>10} {:>12}\n",
        "method", "reached", "median", "mean", "p90", "final D", "final P"
    ));
    for m in &report.methods {
        s.push_str(&format!(
            "{:<14} {:>7.0}% {:>8.1} {:>8.2} {:>8.1} {:>10.4} {:>12.5}\n",
            m.method,
            100.0 * m.reached as f64 / m.runs.max(1) as f64,
            m.convergence_median,
            m.convergence_mean,
            m.convergence_p90,
            m.final_distance,
            m.final_variance
        ));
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
    tracing::info!(
        "study {} ({}): {} x {} runs, N = {particles}",
        scenario.name(),
        path.display(),
        methods.join(","),
        args.runs
    );
    let plan = StudyPlan {
        methods,
        runs: args.runs,
        steps: args.steps,
        particles,
        seed: args.seed,
        threads: args.threads,
        rules: Rules {
            halt: args.halt.into(),
            revisit: args.revisit.into(),
        },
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
        plot::all(dir, &scenario, &report, &runs)?;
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
        let s = summarise("x", &runs, 10);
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
        };
        let (a, ra) = compute(&s, &plan(9, 1)).unwrap();
        let (b, rb) = compute(&s, &plan(9, 2)).unwrap();
        assert_eq!(ra, rb);
        assert_eq!(a.methods, b.methods);
        let (c, _) = compute(&s, &plan(10, 2)).unwrap();
        assert_ne!(a.methods, c.methods);
    }
}
