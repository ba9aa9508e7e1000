//! Benchmarks of the DCEE kernels: `cargo bench -p aod-stages --bench kernels`.
//!
//! - `update/{reweight,resample_move}/N`: one particle-filter update without resampling, and
//!   with a forced systematic resampling + MH move, at N = 1 000, 10 000, 100 000 (cost linear
//!   in N);
//! - `history/resample_move/{10,1000}`: the same forced resample + move after 10 and after 1000
//!   past measurements at N = 10 000 (cost independent of the history);
//! - `plan/<method>/N`: one planning step of each planner at N = 1 000, 10 000, 100 000;
//! - `step/dcee/N`: one estimate + plan step (DCEE) at the states of a real S1 run.
//!
//! Before criterion runs, the bench prints the per-step distribution (median, p90, mean) of
//! real closed-loop steps — estimate + plan, one core — over S1 runs at N = 1 000, 10 000 and
//! 100 000 (only under `cargo bench`; `AOD_BENCH_SKIP_STEPS=1` skips it there too), with the
//! instruction set the filter's kernels ran on (the best the CPU has), then the N = 10 000
//! distribution again on each instruction set the CPU has
//! ([`aod_stages::filter::Isa`], passed to each filter).

use aod_stages::domain::Action;
use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
use aod_stages::filter::{Belief, Estimator, Isa};
use aod_stages::planner::{self, PlanContext};
use aod_stages::scenario::Scenario;
use aod_stages::sensor::Measurement;
use aod_stages::sim::RunSeeds;
use criterion::{BenchmarkId, Criterion};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

/// Whether this is `cargo bench` (full sizes) rather than a test runner's smoke run.
static BENCHING: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// `n`, or at most 1 000 particles in a smoke run (debug build under a test runner).
fn size(n: usize) -> usize {
    if BENCHING.load(std::sync::atomic::Ordering::Relaxed) {
        n
    } else {
        n.min(1_000)
    }
}

fn s1() -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml");
    match Scenario::load(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
}

fn filter(s: &Scenario, n: usize, ess: f64) -> ParticleFilter {
    let cfg = ParticleFilterConfig {
        particles: n,
        ess_threshold_fraction: ess,
        mh_steps: 1,
        seed: 11,
    };
    match ParticleFilter::from_scenario(&cfg, s) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
}

/// Measurements along a fixed sweep of the grid (deterministic).
fn measurements(s: &Scenario, count: usize) -> Vec<Measurement> {
    let sensor = s.simulated_sensor();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut cell = s.start;
    (0..count)
        .map(|k| {
            let m = sensor.measure(cell, s.hemisphere.relative_position(cell), &mut rng);
            cell = cell.apply(Action::ALL[1 + k % 4]);
            m
        })
        .collect()
}

/// A filter that has seen `history` measurements (ordinary ESS threshold), then switched to
/// the given threshold for the benchmarked update.
fn prepared(s: &Scenario, n: usize, history: usize, ess: f64) -> (ParticleFilter, Measurement) {
    let ms = measurements(s, history + 1);
    let mut f = filter(s, n, 0.5);
    for m in &ms[..history] {
        f.update(m);
    }
    let mut state = f.state();
    state.config.ess_threshold_fraction = ess;
    let f = match ParticleFilter::restore(state) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    (f, ms[history])
}

/// Per-step timings of real closed-loop DCEE runs on S1 (estimate + plan), one core.
fn step_distribution(s: &Scenario, n: usize, runs: u64, isa: Isa) -> (f64, f64, f64, usize) {
    let sensor = s.simulated_sensor();
    let mut times = Vec::new();
    for run in 0..runs {
        let seeds = RunSeeds::derive(1, "dcee", run);
        let cfg = ParticleFilterConfig {
            particles: n,
            seed: seeds.filter,
            ..ParticleFilterConfig::default()
        };
        let Ok(f) = ParticleFilter::from_scenario(&cfg, s) else {
            return (0.0, 0.0, 0.0, 0);
        };
        let mut f = f.with_isa(isa);
        let Ok(mut p) = planner::build("dcee", None, seeds.planner) else {
            return (0.0, 0.0, 0.0, 0);
        };
        let mut rng = Pcg64Mcg::seed_from_u64(seeds.sensor);
        let mut cell = s.start;
        for _ in 0..100 {
            if s.true_confidence(cell) >= s.file.threshold {
                break;
            }
            let m = sensor.measure(cell, s.hemisphere.relative_position(cell), &mut rng);
            let ctx = PlanContext {
                hemisphere: &s.hemisphere,
                basis: s.file.basis,
                noise_variance: s.sensor.noise_variance,
                current: cell,
            };
            let t = Instant::now();
            f.update(&m);
            let d = p.plan(&f, &ctx);
            times.push(t.elapsed().as_secs_f64() * 1e6);
            cell = d.target;
        }
    }
    times.sort_by(f64::total_cmp);
    let k = times.len();
    if k == 0 {
        return (0.0, 0.0, 0.0, 0);
    }
    let mean = times.iter().sum::<f64>() / k as f64;
    (times[k / 2], times[(k * 9) / 10], mean, k)
}

/// Times `iters` updates, each on a fresh copy of `base` (copied and touched outside the
/// timing, so the update runs on warm memory as in a real loop).
fn timed_updates(base: &ParticleFilter, m: &Measurement, iters: u64) -> Duration {
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        let mut f = base.clone();
        black_box(f.particle_values().iter().sum::<f64>() + f.weights().iter().sum::<f64>());
        let t = Instant::now();
        f.update(black_box(m));
        total += t.elapsed();
        black_box(f.ess());
    }
    total
}

fn benches(c: &mut Criterion) {
    let s = s1();
    let mut g = c.benchmark_group("update");
    g.sample_size(20);
    for n in [1_000, 10_000, 100_000] {
        // Set-up inside each closure, so that a runner executing one benchmark (nextest,
        // `cargo test --benches`) prepares only that one.
        g.bench_with_input(BenchmarkId::new("reweight", n), &n, |b, &n| {
            let (f, m) = prepared(&s, size(n), 10, 1e-9);
            b.iter_custom(|iters| timed_updates(&f, &m, iters))
        });
        g.bench_with_input(BenchmarkId::new("resample_move", n), &n, |b, &n| {
            let (f, m) = prepared(&s, size(n), 10, 1.0);
            b.iter_custom(|iters| timed_updates(&f, &m, iters))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("history");
    g.sample_size(20);
    for h in [10, 1000] {
        g.bench_with_input(BenchmarkId::new("resample_move", h), &h, |b, &h| {
            let (f, m) = prepared(&s, size(10_000), h, 1.0);
            b.iter_custom(|iters| timed_updates(&f, &m, iters))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("plan");
    g.sample_size(30);
    let ctx = PlanContext {
        hemisphere: &s.hemisphere,
        basis: s.file.basis,
        noise_variance: s.sensor.noise_variance,
        current: s.start,
    };
    for method in planner::METHODS {
        for n in [1_000, 10_000, 100_000] {
            let Ok(mut p) = planner::build(method, None, 3) else {
                continue;
            };
            g.bench_with_input(BenchmarkId::new(*method, n), &n, |b, &n| {
                let (f, _) = prepared(&s, size(n), 15, 0.5);
                b.iter(|| black_box(p.plan(&f, &ctx)))
            });
        }
    }
    g.finish();

    let mut g = c.benchmark_group("step");
    g.sample_size(20);
    for n in [1_000, 10_000, 100_000] {
        let mut p = match planner::build("dcee", None, 1) {
            Ok(p) => p,
            Err(_) => continue,
        };
        g.bench_with_input(BenchmarkId::new("dcee", n), &n, |b, &n| {
            // The states of one sweep: measurement k applied to the state after k−1.
            let ms = measurements(&s, 30);
            let mut states = Vec::new();
            let mut f = filter(&s, size(n), 0.5);
            for m in &ms {
                states.push((f.clone(), *m));
                f.update(m);
            }
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for k in 0..iters {
                    let (base, m) = &states[k as usize % states.len()];
                    let mut f = base.clone();
                    black_box(f.particle_values().iter().sum::<f64>());
                    let ctx = PlanContext {
                        hemisphere: &s.hemisphere,
                        basis: s.file.basis,
                        noise_variance: s.sensor.noise_variance,
                        current: m.cell,
                    };
                    let t = Instant::now();
                    f.update(m);
                    black_box(p.plan(&f, &ctx));
                    total += t.elapsed();
                }
                total
            })
        });
    }
    g.finish();
}

fn main() {
    let s = s1();
    // The closed-loop distribution only under `cargo bench` (which passes `--bench`), not
    // when a test runner lists or smoke-runs the benchmarks.
    let args: Vec<String> = std::env::args().collect();
    let benching = args.iter().any(|a| a == "--bench") && !args.iter().any(|a| a == "--list");
    BENCHING.store(benching, std::sync::atomic::Ordering::Relaxed);
    if std::env::var_os("AOD_BENCH_SKIP_STEPS").is_none() && benching {
        println!(
            "closed-loop DCEE steps on S1 (estimate + plan, one core, {} kernels):",
            Isa::best()
        );
        for (n, runs) in [(1_000, 20), (10_000, 20), (100_000, 3)] {
            let (median, p90, mean, k) = step_distribution(&s, n, runs, Isa::best());
            println!(
                "  N = {n:>6}: median {median:8.1} us, p90 {p90:8.1} us, mean {mean:8.1} us over {k} steps"
            );
        }
        // Every instruction set the CPU has, side by side (the same bits on each: tested).
        println!("the same at N = 10 000 on each instruction set the CPU has:");
        for isa in Isa::ALL.into_iter().filter(|i| i.is_supported()) {
            let (median, p90, mean, k) = step_distribution(&s, 10_000, 20, isa);
            println!(
                "  {:>8}: median {median:8.1} us, p90 {p90:8.1} us, mean {mean:8.1} us over {k} steps",
                isa.name()
            );
        }
    }
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c);
    c.final_summary();
}
