//! The study's figures, with plotters, each as PNG and SVG:
//! - `distance`: mean `D_k` per method (the paper's convergence-distance comparison);
//! - `variance`: mean `P_k` per method, log scale (the estimation-variance comparison);
//! - `trajectory`: one representative run per method (the run whose convergence time is
//!   closest to the method's median) over the true confidence map of the hemisphere,
//!   azimuth × elevation;
//! - `confidence_map`: the true confidence over the grid, the best cell and the start marked.
//!
//! A rendered study (`--sensor render`) draws its maps from the detector's confidence at every
//! viewpoint (the data set `aod collect` makes, misses grey), the map its halting rule sees,
//! instead of the identified model's; `p*` (the cross) stays the identified model's best cell.
//!
//! Text needs a font: the first of `$AOD_FONT`, DejaVu Sans (Debian `fonts-dejavu-core`,
//! which `scripts/setup.sh` installs), Liberation Sans is loaded at run time; nothing is
//! embedded. Without one the plots are skipped with a warning and the study still succeeds.

use super::StudyReport;
use anyhow::anyhow;
use aod_stages::domain::{AZIMUTH_STEP_DEG, Cell, ELEVATION_STEP_DEG};
use aod_stages::scenario::Scenario;
use aod_stages::sim::RunResult;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use std::path::Path;
use std::sync::OnceLock;

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a system font as "sans-serif" once; false when none could be loaded.
pub(crate) fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        let candidates = std::env::var("AOD_FONT")
            .ok()
            .into_iter()
            .chain(FONT_PATHS.iter().map(|s| s.to_string()));
        for path in candidates {
            if let Ok(bytes) = std::fs::read(&path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    tracing::debug!("plots use the font {path}");
                    return true;
                }
            }
        }
        false
    })
}

const PALETTE: [RGBColor; 7] = [
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
    RGBColor(0x17, 0xbe, 0xcf),
];

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plot: {e}")
}

/// The confidence a map shows at every cell (by [`Cell::index`]; `None` a missed detection)
/// and what it is.
pub struct Map {
    /// Per cell.
    pub values: Vec<Option<f64>>,
    /// What the values are, for the titles ("true confidence C(p, θ)").
    pub label: String,
}

impl Map {
    /// The true confidence of the scenario's model.
    pub fn truth(scenario: &Scenario) -> Self {
        Map {
            values: scenario
                .truth
                .confidence_map(&scenario.hemisphere)
                .into_iter()
                .map(Some)
                .collect(),
            label: "true confidence C(p, θ)".to_string(),
        }
    }
}

/// Writes every figure into `dir`; the maps show `map` (default: [`Map::truth`]).
pub fn all(
    dir: &Path,
    scenario: &Scenario,
    report: &StudyReport,
    runs: &[Vec<RunResult>],
    map: Option<&Map>,
) -> anyhow::Result<()> {
    if !font_ready() {
        tracing::warn!("no font found (set AOD_FONT or install fonts-dejavu-core): plots skipped");
        eprintln!("aod: warning: no font found (AOD_FONT, fonts-dejavu-core): plots skipped");
        return Ok(());
    }
    let curves = |f: &dyn Fn(&super::MethodSummary) -> &Vec<f64>| -> Vec<(String, Vec<f64>)> {
        report
            .methods
            .iter()
            .map(|m| (m.method.clone(), f(m).clone()))
            .collect()
    };
    let distance = curves(&|m| &m.distance_curve);
    let variance = curves(&|m| &m.variance_curve);
    let dtitle = format!(
        "{}: mean distance to p* ({} runs)",
        report.scenario, report.runs
    );
    let vtitle = format!(
        "{}: mean estimation variance tr(P) ({} runs)",
        report.scenario, report.runs
    );
    let truth;
    let map = match map {
        Some(m) => m,
        None => {
            truth = Map::truth(scenario);
            &truth
        }
    };
    let reps: Vec<(String, Vec<Cell>)> = report
        .methods
        .iter()
        .zip(runs)
        .map(|(m, rs)| (m.method.clone(), representative(rs, report.steps).to_vec()))
        .collect();
    for ext in ["png", "svg"] {
        let file = |name: &str| dir.join(format!("{name}.{ext}"));
        macro_rules! draw {
            ($name:expr, $w:expr, $h:expr, $f:expr) => {{
                let path = file($name);
                if ext == "png" {
                    let root = BitMapBackend::new(&path, ($w, $h)).into_drawing_area();
                    $f(root)?;
                } else {
                    let root = SVGBackend::new(&path, ($w, $h)).into_drawing_area();
                    $f(root)?;
                }
            }};
        }
        draw!("distance", 900, 540, |r| line_chart(
            r, &dtitle, "D_k", &distance, false
        ));
        draw!("variance", 900, 540, |r| line_chart(
            r, &vtitle, "P_k", &variance, true
        ));
        draw!("trajectory", 1000, 560, |r| map_chart(
            r,
            scenario,
            map,
            &format!(
                "{}: representative trajectories over the {}",
                report.scenario,
                map.label.split(" C(").next().unwrap_or(&map.label)
            ),
            &reps
        ));
        draw!("confidence_map", 1000, 560, |r| map_chart(
            r,
            scenario,
            map,
            &format!("{}: {} over the grid", report.scenario, map.label),
            &[]
        ));
    }
    Ok(())
}

/// The run whose convergence time is closest to the median (first such run).
fn representative(runs: &[RunResult], steps: usize) -> &[Cell] {
    let mut times: Vec<usize> = runs
        .iter()
        .map(|r| r.convergence.unwrap_or(steps))
        .collect();
    times.sort_unstable();
    let Some(&median) = times.get(times.len() / 2) else {
        return &[];
    };
    runs.iter()
        .min_by_key(|r| r.convergence.unwrap_or(steps).abs_diff(median))
        .map(|r| r.path.as_slice())
        .unwrap_or(&[])
}

fn line_chart<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    ylabel: &str,
    curves: &[(String, Vec<f64>)],
    log_y: bool,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let len = curves
        .iter()
        .map(|(_, c)| c.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let vals = curves.iter().flat_map(|(_, c)| c.iter().copied());
    let (mut lo, mut hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let mut chart = ChartBuilder::on(&root);
    chart
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(70);
    let xr = 0f64..(len - 1) as f64;
    if log_y {
        let lo = lo.max(1e-12 * hi.max(1e-300)).max(1e-300);
        let mut c = chart
            .build_cartesian_2d(xr, (lo * 0.8..hi * 1.25).log_scale())
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("step k")
            .y_desc(ylabel)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(err)?;
        draw_curves(&mut c, curves, |v| v.max(lo))?;
    } else {
        let mut c = chart
            .build_cartesian_2d(xr, 0f64..hi.max(lo + 1e-9) * 1.05)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("step k")
            .y_desc(ylabel)
            .draw()
            .map_err(err)?;
        draw_curves(&mut c, curves, |v| v)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Draws each curve in its palette colour with its legend entry, then the legend; `y` puts a
/// value on the axis (a log axis floors it).
fn draw_curves<'a, DB: DrawingBackend + 'a, Y: Ranged<ValueType = f64>>(
    c: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, Y>>,
    curves: &[(String, Vec<f64>)],
    y: impl Fn(f64) -> f64,
) -> anyhow::Result<()> {
    for (i, (name, curve)) in curves.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        c.draw_series(LineSeries::new(
            curve.iter().enumerate().map(|(k, v)| (k as f64, y(*v))),
            color.stroke_width(2),
        ))
        .map_err(err)?
        .label(name.as_str())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    legend(c, 0.8, 16)
}

/// The chart's legend of its labelled series: on white at `opacity`, framed in black,
/// `font_px` sans-serif.
fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    c: &mut ChartContext<'a, DB, CT>,
    opacity: f64,
    font_px: u32,
) -> anyhow::Result<()> {
    c.configure_series_labels()
        .background_style(WHITE.mix(opacity))
        .border_style(BLACK)
        .label_font(("sans-serif", font_px))
        .draw()
        .map_err(err)
}

/// The confidence map in azimuth × elevation with paths on top.
fn map_chart<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    scenario: &Scenario,
    map: &Map,
    title: &str,
    paths: &[(String, Vec<Cell>)],
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let (main, bar) = root.split_horizontally(880);
    let map = &map.values;
    let (mut lo, mut hi) = map
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        (lo, hi) = (0.0, 1.0);
    }
    let (ha, he) = (AZIMUTH_STEP_DEG / 2.0, ELEVATION_STEP_DEG / 2.0);
    let mut c = ChartBuilder::on(&main)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-ha..360.0 - ha, -he..90.0 + he)
        .map_err(err)?;
    c.configure_mesh()
        .disable_mesh()
        .x_desc("azimuth (deg)")
        .y_desc("elevation (deg)")
        .draw()
        .map_err(err)?;
    let threshold = scenario.file.threshold;
    c.draw_series(scenario.hemisphere.cells().map(|cell| {
        let (a, e) = (cell.azimuth_deg(), cell.elevation_deg());
        let color = match map.get(cell.index()).copied().flatten() {
            Some(v) => ViridisRGB::get_color_normalized(v, lo, hi),
            // A missed detection.
            None => RGBColor(200, 200, 200),
        };
        Rectangle::new([(a - ha, e - he), (a + ha, e + he)], color.filled())
    }))
    .map_err(err)?;
    // Cells inside the optimal region get a white outline.
    c.draw_series(
        scenario
            .hemisphere
            .cells()
            .filter(|cell| {
                map.get(cell.index())
                    .copied()
                    .flatten()
                    .is_some_and(|v| v >= threshold)
            })
            .map(|cell| {
                let (a, e) = (cell.azimuth_deg(), cell.elevation_deg());
                Rectangle::new(
                    [(a - ha + 0.6, e - he + 0.4), (a + ha - 0.6, e + he - 0.4)],
                    WHITE.stroke_width(2),
                )
            }),
    )
    .map_err(err)?;
    let (best, _) = scenario.best_cell();
    let start = scenario.start;
    c.draw_series(std::iter::once(Cross::new(
        (best.azimuth_deg(), best.elevation_deg()),
        8,
        WHITE.stroke_width(3),
    )))
    .map_err(err)?;
    c.draw_series(std::iter::once(Circle::new(
        (start.azimuth_deg(), start.elevation_deg()),
        7,
        WHITE.stroke_width(3),
    )))
    .map_err(err)?;
    for (i, (name, path)) in paths.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        // Offset each method a little so overlapping paths stay visible.
        let off = (i as f64 - (paths.len() as f64 - 1.0) / 2.0) * 1.5;
        let mut pts: Vec<(f64, f64)> = path
            .iter()
            .map(|c| (c.azimuth_deg() + off, c.elevation_deg() + off))
            .collect();
        // Repeated points (the `stay` action) would make zero-length thick segments.
        pts.dedup();
        // One segment per move (no joins, so reversals draw cleanly); a move across the
        // 0°/360° seam is left out.
        let moves: Vec<[(f64, f64); 2]> = pts
            .windows(2)
            .filter(|w| (w[0].0 - w[1].0).abs() <= 180.0)
            .map(|w| [w[0], w[1]])
            .collect();
        c.draw_series(
            moves
                .iter()
                .map(|m| PathElement::new(m.to_vec(), color.stroke_width(3))),
        )
        .map_err(err)?
        .label(format!("{name} ({} steps)", path.len().saturating_sub(1)))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
    }
    if !paths.is_empty() {
        legend(&mut c, 0.85, 15)?;
    }
    // Colour bar.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(40)
        .margin_bottom(50)
        .margin_right(10)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..1f64, lo..hi)
        .map_err(err)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_label_style(("sans-serif", 14))
        .y_desc("C")
        .draw()
        .map_err(err)?;
    let steps = 100;
    cb.draw_series((0..steps).map(|k| {
        let a = lo + (hi - lo) * k as f64 / steps as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            ViridisRGB::get_color_normalized(a, lo, hi).filled(),
        )
    }))
    .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}
