//! `aod identify DATA.csv`: least squares of the 20-term and 6-term reward bases on a data
//! set from `aod collect`, printed as the paper's tables (θ per term and the mean error), and
//! a scenario TOML that `aod study` and `aod run` accept.

use anyhow::{Context, bail};
use aod_stages::identify::{Fit, Sample, fit, parse_csv};
use aod_stages::reward::Basis;
use aod_stages::scenario::{Prior, Scenario, ScenarioFile, Start};
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `aod identify`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The data set (CSV from `aod collect`).
    pub data: PathBuf,
    /// Write a scenario with the fit of this basis here.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Basis of the scenario written.
    #[arg(long, value_enum, default_value = "reduced")]
    pub basis: BasisArg,
    /// Scenario name (default: the data set's scene, suffixed `-identified`).
    #[arg(long)]
    pub name: Option<String>,
    /// Confidence threshold of the scenario (capped just under the fit's best viewpoint).
    #[arg(long, default_value_t = 0.9)]
    pub threshold: f64,
    /// Start viewpoint of the scenario, `ELEVATION,AZIMUTH` in degrees.
    #[arg(long, default_value = "27,0")]
    pub start: String,
    /// Fit detected viewpoints only (default: misses count as confidence 0, as in the paper).
    #[arg(long)]
    pub detected_only: bool,
    /// Print the fits as JSON.
    #[arg(long)]
    pub json: bool,
}

/// A basis on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BasisArg {
    /// The 6-term basis.
    Reduced,
    /// The 20-term basis.
    Full,
}

impl From<BasisArg> for Basis {
    fn from(b: BasisArg) -> Basis {
        match b {
            BasisArg::Reduced => Basis::Reduced,
            BasisArg::Full => Basis::Full,
        }
    }
}

#[derive(Debug, Serialize)]
struct FitReport {
    basis: Basis,
    terms: Vec<&'static str>,
    theta: Vec<f64>,
    mean_error: f64,
    rmse: f64,
    samples: usize,
    rank: usize,
}

impl From<&Fit> for FitReport {
    fn from(f: &Fit) -> Self {
        FitReport {
            basis: f.basis,
            terms: f.basis.term_names().to_vec(),
            theta: f.theta.clone(),
            mean_error: f.mean_error,
            rmse: f.rmse,
            samples: f.samples,
            rank: f.rank,
        }
    }
}

/// The table the paper prints for one fit.
pub fn table(f: &Fit) -> String {
    let mut s = format!(
        "{}-term basis: mean error {:.4} (rmse {:.4}, {} samples, rank {}{})\n",
        f.basis.len(),
        f.mean_error,
        f.rmse,
        f.samples,
        f.rank,
        if f.rank < f.basis.len() {
            ": θ not unique on one radius, minimum-norm solution"
        } else {
            ""
        }
    );
    for (i, (name, t)) in f.basis.term_names().iter().zip(&f.theta).enumerate() {
        s.push_str(&format!("  θ{:<2} {:<5} {:>12.6}\n", i + 1, name, t));
    }
    s
}

/// Builds (and validates by loading it back) the scenario of a fit.
pub fn scenario_toml(
    f: &Fit,
    name: &str,
    radius: f64,
    centre: [f64; 3],
    threshold: f64,
    start: Start,
    noise_variance: f64,
) -> anyhow::Result<(Scenario, String)> {
    let prior = if f.theta.iter().all(|t| t.abs() > 1e-12) {
        Prior::Factors {
            low: 0.5,
            high: 2.0,
        }
    } else {
        Prior::Box {
            low: -3.0,
            high: 3.0,
        }
    };
    let mut file = ScenarioFile {
        name: name.to_string(),
        description: format!(
            "identified by aod identify ({}-term basis, mean error {:.4})",
            f.basis.len(),
            f.mean_error
        ),
        radius,
        centre,
        basis: f.basis,
        theta: f.theta.clone(),
        noise_variance: noise_variance.max(1e-6),
        detection: None,
        threshold,
        start,
        prior,
        particles: None,
        render: None,
    };
    // The threshold must be reachable: cap it just under the fit's best viewpoint.
    let model = f.model().context("fit gave an invalid model")?;
    let hemisphere = aod_stages::domain::Hemisphere::new(radius, nalgebra::Vector3::from(centre))
        .context("data set radius")?;
    let (_, best) = model.best_cell(&hemisphere);
    if file.threshold > best {
        file.threshold = (best - 0.02 * best.abs()).max(0.0).min(best);
    }
    let scenario = Scenario::from_file(file, name)?;
    let text = scenario.to_toml()?;
    let back = Scenario::from_toml_str(&text, name)?;
    Ok((back, text))
}

/// Runs `aod identify`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let file = args.data.display().to_string();
    let text = std::fs::read_to_string(&args.data).with_context(|| format!("reading {file}"))?;
    let rows = parse_csv(&text, &file)?;
    let Some(first) = rows.first() else {
        bail!("{file}: no data rows");
    };
    let samples: Vec<Sample> = rows.iter().map(|r| r.sample()).collect();
    let full = fit(Basis::Full, &samples, args.detected_only)?;
    let reduced = fit(Basis::Reduced, &samples, args.detected_only)?;
    if args.json {
        let reports = [FitReport::from(&full), FitReport::from(&reduced)];
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        println!(
            "{file}: {} viewpoints, {} detected",
            rows.len(),
            rows.iter().filter(|r| r.detected).count()
        );
        print!("{}", table(&full));
        print!("{}", table(&reduced));
    }
    if let Some(out) = &args.out {
        let chosen = match Basis::from(args.basis) {
            Basis::Full => &full,
            Basis::Reduced => &reduced,
        };
        let (e, a) = args
            .start
            .split_once(',')
            .with_context(|| format!("--start `{}` is not ELEVATION,AZIMUTH", args.start))?;
        let start = Start {
            elevation_deg: e.trim().parse().context("--start elevation")?,
            azimuth_deg: a.trim().parse().context("--start azimuth")?,
        };
        let radius = first.position.norm();
        let name = args
            .name
            .clone()
            .unwrap_or_else(|| format!("{}-identified", first.scene));
        let (scenario, toml) = scenario_toml(
            chosen,
            &name,
            radius,
            first.centre.into(),
            args.threshold,
            start,
            chosen.rmse * chosen.rmse,
        )?;
        std::fs::write(out, &toml).with_context(|| format!("writing {}", out.display()))?;
        Scenario::load(out)?;
        if !args.json {
            let (best, c) = scenario.best_cell();
            println!(
                "wrote {} ({}-term, best viewpoint {best} at {c:.3}, threshold {:.3})",
                out.display(),
                chosen.basis.len(),
                scenario.file.threshold
            );
        }
    }
    Ok(0)
}
