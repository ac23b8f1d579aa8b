//! The report's plots (PNG, drawn with plotters' bitmap backend and encoded with `image`).
//!
//! [`write_plots`] writes, for every τ of the report and the geodesic labels:
//!
//! | file | content | size (px) |
//! |---|---|---|
//! | `reliability_tau<τ>.png` | 10-bin reliability diagram per method, side by side: observed failure frequency against predicted failure probability, bin counts over the bars, ECE in the title | [`PANEL_SIZE_PX`] wide per method × its height |
//! | `violin_tau<τ>.png` | per method, mirrored-KDE violins of the predicted failure probability for true successes and true failures, with quartile box and median | as above |
//! | `roc_tau<τ>.png` | ROC curves of every method on one chart, AUROC in the legend | [`CHART_SIZE_PX`] |
//! | `pr_tau<τ>.png` | precision–recall curves of every method, AP in the legend, the failure rate as chance level | [`CHART_SIZE_PX`] |
//! | `sample_efficiency_tau<τ>.png` | AUROC against training samples per object (log axis), mean ± std band, per method; only when [`SampleEfficiency`] results for τ are passed | [`CHART_SIZE_PX`] |
//! | `visibility_tau<τ>.png` | per occlusion bin, failure rate ε_τ and each method's AUROC as grouped bars, detections per bin on top | [`CHART_SIZE_PX`] |
//!
//! `<τ>` is τ in degrees as Rust prints an `f64` (`5`, `7.5`). Reliability diagrams, violins,
//! ROC, PR and the visibility chart use the **pooled test predictions** stored in
//! [`Record::p_fail`]: each detection's probability is the mean over the k − 1 detectors of the
//! reverse k-fold protocol that tested it ([`analysis::pooled`]); their AUROC/AP/ECE are
//! therefore of the pooled predictions, not the report's mean ± std over folds.
//!
//! # Font
//! plotters draws text with `ab_glyph` from a TrueType file loaded at run time: `$METAPOSE_FONT`
//! when set, else DejaVu Sans from the usual system paths ([`FONT_CANDIDATES`]; Debian package
//! `fonts-dejavu-core`, installed by `launch-free-scripts/setup.sh`). Without one,
//! [`write_plots`] fails with [`FontError::Missing`] before drawing anything.

use std::error::Error as StdError;
use std::ffi::OsString;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::analysis::{
    self, by_visibility, methods_at, pooled, pr_curve, roc_curve, Pooled, SampleEfficiency,
    VisibilityTable,
};
use super::records::Record;
use super::report::Report;
use super::risk_gate::RiskGateRow;
use crate::metrics::{auprc, auroc, ece};

/// Size of a single-chart plot (ROC, PR, sample efficiency, visibility), px (width, height).
pub const CHART_SIZE_PX: (u32, u32) = (960, 720);
/// Size of one method's panel in the side-by-side plots (reliability, violins), px.
pub const PANEL_SIZE_PX: (u32, u32) = (640, 640);
/// Environment variable naming the TrueType font file to draw text with.
pub const FONT_ENV: &str = "METAPOSE_FONT";
/// Where DejaVu Sans is looked for when [`FONT_ENV`] is unset: Debian/Ubuntu
/// (`fonts-dejavu-core`), Arch, Fedora.
pub const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
];

/// Why no font could be set up for the plots.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FontError {
    /// No candidate font file exists.
    #[error(
        "no font for the plots: none of {tried:?} exists; install the Debian package \
         fonts-dejavu-core (launch-free-scripts/setup.sh does) or set {FONT_ENV} to a TrueType file"
    )]
    Missing {
        /// The paths looked at.
        tried: Vec<String>,
    },
    /// The font file could not be read.
    #[error("font {path}: {message}")]
    Unreadable {
        /// The file.
        path: String,
        /// The I/O error.
        message: String,
    },
    /// The file is not a font plotters can use.
    #[error("font {path}: not a TrueType/OpenType font")]
    Invalid {
        /// The file.
        path: String,
    },
}

/// Why the plots could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No usable font.
    #[error(transparent)]
    Font(#[from] FontError),
    /// The output folder could not be created.
    #[error("{path}: {source}")]
    Io {
        /// The folder.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// plotters failed while drawing.
    #[error("{path}: drawing failed: {message}")]
    Draw {
        /// The plot being drawn.
        path: String,
        /// plotters' message.
        message: String,
    },
    /// The PNG could not be encoded or written.
    #[error("{path}: {source}")]
    Encode {
        /// The file.
        path: String,
        /// The cause.
        source: image::ImageError,
    },
}

/// The font file to use: `env` (the value of [`FONT_ENV`]) when set, else the first existing
/// candidate.
///
/// # Errors
/// [`FontError::Missing`] listing the paths tried.
pub fn resolve_font(env: Option<OsString>, candidates: &[&str]) -> Result<PathBuf, FontError> {
    let tried: Vec<PathBuf> = match env.filter(|v| !v.is_empty()) {
        Some(v) => vec![PathBuf::from(v)],
        None => candidates.iter().map(PathBuf::from).collect(),
    };
    tried
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| FontError::Missing {
            tried: tried.iter().map(|p| p.display().to_string()).collect(),
        })
}

/// Loads the font once per process (see the module docs) and registers it with plotters as
/// `sans-serif`; returns its path.
///
/// # Errors
/// [`FontError`] when no font file exists or it cannot be used.
pub fn load_font() -> Result<&'static Path, FontError> {
    static FONT: OnceLock<Result<PathBuf, FontError>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = resolve_font(std::env::var_os(FONT_ENV), &FONT_CANDIDATES)?;
        let shown = path.display().to_string();
        let bytes = std::fs::read(&path).map_err(|e| FontError::Unreadable {
            path: shown.clone(),
            message: e.to_string(),
        })?;
        // plotters keeps `&'static` font data; this is leaked once per process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| FontError::Invalid { path: shown })?;
        Ok(path)
    })
    .as_ref()
    .map(PathBuf::as_path)
    .map_err(Clone::clone)
}

/// A linear f64 axis whose labelled ticks are exactly the given values (category centres);
/// plotters' own `with_key_points` cannot take a label formatter in 0.3.7.
struct FixedTicks {
    linear: RangedCoordf64,
    ticks: Vec<f64>,
}

impl FixedTicks {
    fn new(range: std::ops::Range<f64>, ticks: Vec<f64>) -> Self {
        Self {
            linear: range.into(),
            ticks,
        }
    }
}

impl Ranged for FixedTicks {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.linear.map(value, limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        // Bold points only (labels); no light grid lines between categories.
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.linear.range()
    }
}

type DrawResult = Result<(), Box<dyn StdError + Send + Sync>>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn font(size: u32) -> TextStyle<'static> {
    TextStyle::from(("sans-serif", size).into_font())
}

/// Tableau colours, in method order.
const PALETTE: [RGBColor; 4] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x94, 0x67, 0xbd),
];
/// Height of the footnote strip under single charts, px.
const FOOTNOTE_PX: u32 = 26;
const GREY: RGBColor = RGBColor(0x80, 0x80, 0x80);
const SUCCESS: RGBColor = RGBColor(0x2c, 0xa0, 0x2c);
const FAILURE: RGBColor = RGBColor(0xd6, 0x27, 0x28);

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn fmt_metric(x: Option<f64>) -> String {
    x.filter(|v| v.is_finite())
        .map_or("–".into(), |v| format!("{v:.3}"))
}

/// Draws into an RGB buffer and writes it as PNG.
fn render<F>(path: &Path, (w, h): (u32, u32), draw: F) -> Result<(), PlotError>
where
    F: FnOnce(&Area<'_>) -> DrawResult,
{
    let shown = || path.display().to_string();
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let result = root
            .fill(&WHITE)
            .map_err(|e| e.into())
            .and_then(|()| draw(&root))
            .and_then(|()| root.present().map_err(|e| e.into()));
        result.map_err(|e: Box<dyn StdError + Send + Sync>| PlotError::Draw {
            path: shown(),
            message: e.to_string(),
        })?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| PlotError::Draw {
        path: shown(),
        message: "buffer size mismatch".into(),
    })?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| PlotError::Encode {
            path: shown(),
            source,
        })
}

/// Writes the report's plots into `dir` (created if missing) and returns the files written, in
/// order: per τ of `report.results` (ascending), reliability, violin, ROC, PR, sample
/// efficiency (when `efficiency` holds geodesic results for τ), visibility. Which files and
/// what each shows: see the module docs. Plots built on test predictions are skipped for a τ
/// where no record has any; the visibility plot is skipped when no labelled detection has a
/// `visib_fract`.
///
/// `records` are those [`evaluate`](super::report::evaluate) filled in (folds and `p_fail`);
/// `efficiency` is the output of
/// [`sample_efficiency_all`](super::analysis::sample_efficiency_all) (or empty).
///
/// # Errors
/// [`PlotError`]: no font, the folder cannot be created, drawing or PNG encoding failed.
pub fn write_plots(
    dir: &Path,
    records: &[Record],
    report: &Report,
    efficiency: &[SampleEfficiency],
) -> Result<Vec<PathBuf>, PlotError> {
    load_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut taus: Vec<f64> = report
        .results
        .iter()
        .map(|r| r.row.tau_deg)
        .filter(|t| t.is_finite())
        .collect();
    taus.sort_by(f64::total_cmp);
    taus.dedup();
    let mut written = Vec::new();
    for tau in taus {
        let methods = methods_at(records, tau);
        let pools: Vec<(String, Pooled)> = methods
            .iter()
            .map(|m| (m.clone(), pooled(records, m, tau)))
            .filter(|(_, p)| !p.labels.is_empty())
            .collect();
        if !pools.is_empty() {
            let side = (PANEL_SIZE_PX.0 * pools.len() as u32, PANEL_SIZE_PX.1);
            let path = dir.join(format!("reliability_tau{tau}.png"));
            render(&path, side, |root| draw_reliability(root, tau, &pools))?;
            written.push(path);
            let path = dir.join(format!("violin_tau{tau}.png"));
            render(&path, side, |root| draw_violins(root, tau, &pools))?;
            written.push(path);
            let path = dir.join(format!("roc_tau{tau}.png"));
            render(&path, CHART_SIZE_PX, |root| draw_roc(root, tau, &pools))?;
            written.push(path);
            let path = dir.join(format!("pr_tau{tau}.png"));
            render(&path, CHART_SIZE_PX, |root| draw_pr(root, tau, &pools))?;
            written.push(path);
        }
        let gate: Vec<&RiskGateRow> = report
            .risk_gate
            .iter()
            .filter(|r| r.tau_deg == tau && r.object == "all")
            .collect();
        let metapose = pooled(records, "metapose", tau);
        if !gate.is_empty() && !metapose.labels.is_empty() {
            let path = dir.join(format!("risk_coverage_tau{tau}.png"));
            render(&path, CHART_SIZE_PX, |root| {
                draw_risk_coverage(root, tau, &metapose, &gate)
            })?;
            written.push(path);
        }
        let curves: Vec<&SampleEfficiency> = efficiency
            .iter()
            .filter(|e| e.tau_deg == tau && e.labels == "geodesic")
            .filter(|e| e.points.iter().any(|p| p.auroc.mean.is_finite()))
            .collect();
        if !curves.is_empty() {
            let path = dir.join(format!("sample_efficiency_tau{tau}.png"));
            render(&path, CHART_SIZE_PX, |root| {
                draw_efficiency(root, tau, &curves)
            })?;
            written.push(path);
        }
        let table = by_visibility(records, tau);
        if table.bins.iter().any(|b| b.detections > 0) {
            let path = dir.join(format!("visibility_tau{tau}.png"));
            render(&path, CHART_SIZE_PX, |root| draw_visibility(root, &table))?;
            written.push(path);
        }
    }
    Ok(written)
}

/// A markdown section embedding the plots in `report.md`: one image link per file, relative to
/// `dir` (the report folder), under a heading.
pub fn plots_markdown(dir: &Path, files: &[PathBuf]) -> String {
    let mut md = String::from("## Plots\n\nPooled test predictions, geodesic labels.\n\n");
    for f in files {
        let rel = f.strip_prefix(dir).unwrap_or(f);
        let name = rel.display().to_string();
        let _ = writeln!(md, "![{}]({})\n", name.trim_end_matches(".png"), name);
    }
    md
}

fn draw_reliability(root: &Area<'_>, tau: f64, pools: &[(String, Pooled)]) -> DrawResult {
    let panels = root.split_evenly((1, pools.len()));
    for (i, (area, (name, p))) in panels.iter().zip(pools).enumerate() {
        let bins = analysis::reliability(&p.labels, &p.p_fail, 10);
        let e = ece(&p.labels, &p.p_fail, 10).ok();
        let c = colour(i);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "{name}, τ = {tau}°: ECE {} (n = {})",
                    fmt_metric(e),
                    p.labels.len()
                ),
                font(22),
            )
            .margin(15)
            .x_label_area_size(55)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..1f64, 0f64..1.32f64)?;
        let y_fmt = |y: &f64| {
            if *y > 1.0 + 1e-9 {
                String::new()
            } else {
                format!("{y:.1}")
            }
        };
        chart
            .configure_mesh()
            .x_desc("predicted failure probability")
            .y_desc("observed failure frequency")
            .axis_desc_style(font(18))
            .label_style(font(15))
            .y_label_formatter(&y_fmt)
            .light_line_style(WHITE)
            .draw()?;
        chart
            .draw_series(bins.iter().filter(|b| b.count > 0).map(|b| {
                Rectangle::new(
                    [(b.lo + 0.006, 0.0), (b.hi - 0.006, b.observed)],
                    c.mix(0.55).filled(),
                )
            }))?
            .label("observed failure frequency (bar), bin count above")
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 6), (x + 18, y + 6)], c.mix(0.55).filled())
            });
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, 0.0), (1.0, 1.0)],
                6,
                4,
                BLACK.stroke_width(1),
            ))?
            .label("perfect calibration")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK));
        chart
            .draw_series(
                bins.iter()
                    .filter(|b| b.count > 0)
                    .map(|b| Circle::new((b.mean_predicted, b.observed), 4, BLACK.filled())),
            )?
            .label("(mean predicted, observed) per bin")
            .legend(|(x, y)| Circle::new((x + 9, y), 4, BLACK.filled()));
        chart.draw_series(bins.iter().filter(|b| b.count > 0).map(|b| {
            Text::new(
                b.count.to_string(),
                ((b.lo + b.hi) / 2.0, b.observed + 0.01),
                font(13).pos(Pos::new(HPos::Center, VPos::Bottom)),
            )
        }))?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(font(14))
            .background_style(WHITE.mix(0.85))
            .border_style(GREY)
            .draw()?;
    }
    Ok(())
}

/// Gaussian kernel density of `values` (in [0, 1]) on `grid`, reflected at 0 and 1 so that no
/// mass leaks outside the probability range; Silverman's bandwidth, at least 0.01.
fn kde(values: &[f64], grid: &[f64]) -> Vec<f64> {
    let n = values.len();
    if n == 0 {
        return vec![0.0; grid.len()];
    }
    let nf = n as f64;
    let mean = values.iter().sum::<f64>() / nf;
    let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / nf).sqrt();
    let iqr = quantile(values, 0.75) - quantile(values, 0.25);
    let sigma = if iqr > 0.0 { std.min(iqr / 1.34) } else { std };
    let h = (0.9 * sigma * nf.powf(-0.2)).max(0.01);
    let phi = |z: f64| (-0.5 * z * z).exp();
    grid.iter()
        .map(|&y| {
            values
                .iter()
                .map(|&v| phi((y - v) / h) + phi((y + v) / h) + phi((y - (2.0 - v)) / h))
                .sum::<f64>()
                / (nf * h * (2.0 * std::f64::consts::PI).sqrt())
        })
        .collect()
}

/// Linear-interpolated quantile (numpy's default).
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

fn draw_violins(root: &Area<'_>, tau: f64, pools: &[(String, Pooled)]) -> DrawResult {
    let panels = root.split_evenly((1, pools.len()));
    let grid: Vec<f64> = (0..=200).map(|i| f64::from(i) / 200.0).collect();
    for (area, (name, p)) in panels.iter().zip(pools) {
        let groups: [(Vec<f64>, RGBColor); 2] = [
            (
                p.labels
                    .iter()
                    .zip(&p.p_fail)
                    .filter(|(l, _)| !**l)
                    .map(|(_, &v)| v)
                    .collect(),
                SUCCESS,
            ),
            (
                p.labels
                    .iter()
                    .zip(&p.p_fail)
                    .filter(|(l, _)| **l)
                    .map(|(_, &v)| v)
                    .collect(),
                FAILURE,
            ),
        ];
        let counts = [groups[0].0.len(), groups[1].0.len()];
        let a = auroc(&p.labels, &p.p_fail).ok();
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{name}, τ = {tau}°: AUROC {}", fmt_metric(a)),
                font(22),
            )
            .margin(15)
            .x_label_area_size(55)
            .y_label_area_size(70)
            .build_cartesian_2d(FixedTicks::new(-0.6..1.6, vec![0.0, 1.0]), 0f64..1f64)?;
        let x_fmt = |x: &f64| {
            if x.abs() < 1e-9 {
                format!("true successes (n = {})", counts[0])
            } else {
                format!("true failures (n = {})", counts[1])
            }
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc(format!("ground truth (rotation error ≤ / > {tau}°)"))
            .y_desc("predicted failure probability")
            .x_label_formatter(&x_fmt)
            .axis_desc_style(font(18))
            .label_style(font(15))
            .light_line_style(WHITE)
            .draw()?;
        for (g, (values, c)) in groups.iter().enumerate() {
            let centre = g as f64;
            if values.is_empty() {
                chart.draw_series([Text::new(
                    "no samples",
                    (centre, 0.5),
                    font(16).pos(Pos::new(HPos::Center, VPos::Center)),
                )])?;
                continue;
            }
            let d = kde(values, &grid);
            let peak = d.iter().copied().fold(0.0, f64::max).max(1e-12);
            let half = |i: usize| 0.4 * d[i] / peak;
            // Trim the tails where the violin is thinner than 0.5 % of its width.
            let first = (0..grid.len()).find(|&i| d[i] > 0.005 * peak).unwrap_or(0);
            let last = (0..grid.len())
                .rfind(|&i| d[i] > 0.005 * peak)
                .unwrap_or(grid.len() - 1);
            let outline: Vec<(f64, f64)> = (first..=last)
                .map(|i| (centre - half(i), grid[i]))
                .chain((first..=last).rev().map(|i| (centre + half(i), grid[i])))
                .collect();
            chart.draw_series([Polygon::new(outline.clone(), c.mix(0.45).filled())])?;
            chart.draw_series([PathElement::new(outline, c.stroke_width(2))])?;
            let (q1, med, q3) = (
                quantile(values, 0.25),
                quantile(values, 0.5),
                quantile(values, 0.75),
            );
            chart.draw_series([Rectangle::new(
                [(centre - 0.025, q1), (centre + 0.025, q3)],
                BLACK.filled(),
            )])?;
            chart.draw_series([Circle::new((centre, med), 5, WHITE.filled())])?;
        }
    }
    Ok(())
}

fn draw_roc(root: &Area<'_>, tau: f64, pools: &[(String, Pooled)]) -> DrawResult {
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("ROC, τ = {tau}° (pooled test predictions)"),
            font(24),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(75)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)?;
    chart
        .configure_mesh()
        .x_desc("false positive rate (successes flagged)")
        .y_desc("true positive rate (failures caught)")
        .axis_desc_style(font(18))
        .label_style(font(15))
        .light_line_style(WHITE)
        .draw()?;
    for (i, (name, p)) in pools.iter().enumerate() {
        let c = colour(i);
        let a = auroc(&p.labels, &p.p_fail).ok();
        chart
            .draw_series(LineSeries::new(
                roc_curve(&p.labels, &p.p_fail),
                c.stroke_width(3),
            ))?
            .label(format!(
                "{name}: AUROC {} (n = {})",
                fmt_metric(a),
                p.labels.len()
            ))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 22, y)], c.stroke_width(3)));
    }
    chart
        .draw_series(DashedLineSeries::new(
            [(0.0, 0.0), (1.0, 1.0)],
            6,
            4,
            GREY.stroke_width(1),
        ))?
        .label("chance")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 22, y)], GREY));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(font(16))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()?;
    Ok(())
}

fn draw_pr(root: &Area<'_>, tau: f64, pools: &[(String, Pooled)]) -> DrawResult {
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("Precision–recall, τ = {tau}° (pooled test predictions)"),
            font(24),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(75)
        .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)?;
    chart
        .configure_mesh()
        .x_desc("recall (failures caught)")
        .y_desc("precision (flagged that are failures)")
        .axis_desc_style(font(18))
        .label_style(font(15))
        .light_line_style(WHITE)
        .draw()?;
    for (i, (name, p)) in pools.iter().enumerate() {
        let c = colour(i);
        let ap = auprc(&p.labels, &p.p_fail).ok();
        let mut steps = Vec::new();
        let mut r0 = 0.0;
        for (r, prec) in pr_curve(&p.labels, &p.p_fail) {
            steps.push((r0, prec));
            steps.push((r, prec));
            r0 = r;
        }
        chart
            .draw_series(LineSeries::new(steps, c.stroke_width(3)))?
            .label(format!("{name}: AP {}", fmt_metric(ap)))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 22, y)], c.stroke_width(3)));
    }
    if let Some((_, p)) = pools.first() {
        let rate = p.failures() as f64 / p.labels.len().max(1) as f64;
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, rate), (1.0, rate)],
                6,
                4,
                GREY.stroke_width(1),
            ))?
            .label(format!("chance: failure rate {rate:.3}"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 22, y)], GREY));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .label_font(font(16))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()?;
    Ok(())
}

/// Failure rate among accepted poses against the share accepted, as the threshold on the
/// pooled test probabilities sweeps from strict to loose.
fn risk_coverage_curve(p: &Pooled) -> Vec<(f64, f64)> {
    let mut order: Vec<usize> = (0..p.p_fail.len()).collect();
    order.sort_by(|&a, &b| p.p_fail[a].total_cmp(&p.p_fail[b]));
    let n = order.len().max(1) as f64;
    let mut failures = 0usize;
    order
        .iter()
        .enumerate()
        .map(|(j, &i)| {
            failures += usize::from(p.labels[i]);
            ((j + 1) as f64 / n, failures as f64 / (j + 1) as f64)
        })
        .collect()
}

fn draw_risk_coverage(
    root: &Area<'_>,
    tau: f64,
    pool: &Pooled,
    gate: &[&RiskGateRow],
) -> DrawResult {
    let curve = risk_coverage_curve(pool);
    let top = curve
        .iter()
        .map(|c| c.1)
        .fold(0.0f64, f64::max)
        .clamp(0.12, 1.0)
        * 1.05;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("Risk–coverage, τ = {tau}° (Meta Pose, pooled test predictions)"),
            font(24),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(75)
        .build_cartesian_2d(0f64..1f64, 0f64..top)?;
    chart
        .configure_mesh()
        .x_desc("coverage (share of poses accepted)")
        .y_desc("risk (failures among accepted)")
        .axis_desc_style(font(18))
        .label_style(font(15))
        .light_line_style(WHITE)
        .draw()?;
    chart
        .draw_series(LineSeries::new(curve, BLACK.stroke_width(2)))?
        .label(format!(
            "any threshold on the test data itself (n = {})",
            pool.labels.len()
        ))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 22, y)], BLACK.stroke_width(2)));
    for (i, r) in gate.iter().enumerate() {
        let g = colour(i);
        chart.draw_series(DashedLineSeries::new(
            [(0.0, r.target), (1.0, r.target)],
            6,
            4,
            g.stroke_width(1),
        ))?;
        let label = match r.achieved {
            Some(a) => format!(
                "gate at {:.0} %: achieved {:.1} %, coverage {:.1} %",
                100.0 * r.target,
                100.0 * a,
                100.0 * r.coverage
            ),
            None => format!("gate at {:.0} %: accepts nothing", 100.0 * r.target),
        };
        // A gate that accepts nothing has no point: it appears in the legend only.
        let point = r
            .achieved
            .map(|a| Circle::new((r.coverage, a), 7, g.filled()));
        chart
            .draw_series(point)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 11, y), 6, g.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(font(16))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()?;
    Ok(())
}

fn draw_efficiency(root: &Area<'_>, tau: f64, curves: &[&SampleEfficiency]) -> DrawResult {
    let (root, foot) = root.split_vertically(CHART_SIZE_PX.1 - FOOTNOTE_PX);
    let root = &root;
    let pts = |e: &SampleEfficiency| -> Vec<(f64, f64, f64, bool)> {
        e.points
            .iter()
            .filter(|p| p.auroc.mean.is_finite() && p.train_samples > 0.0)
            .map(|p| {
                (
                    p.train_samples,
                    p.auroc.mean,
                    p.auroc.std,
                    p.requested.is_none(),
                )
            })
            .collect()
    };
    let all: Vec<(f64, f64, f64, bool)> = curves.iter().flat_map(|e| pts(e)).collect();
    let x_lo = all.iter().map(|p| p.0).fold(f64::INFINITY, f64::min) * 0.8;
    let x_hi = all.iter().map(|p| p.0).fold(0.0, f64::max) * 1.25;
    // Down to a multiple of 0.1 with some room below the lowest band, at most 0.5 (chance).
    let lowest = all.iter().map(|p| p.1 - p.2).fold(0.5, f64::min);
    let y_lo = (((lowest - 0.02) * 10.0).floor() / 10.0).clamp(0.0, 0.9);
    let folds = curves.first().map_or(0, |e| e.folds);
    let mut chart = ChartBuilder::on(root)
        .caption(format!("Sample efficiency, τ = {tau}°"), font(24))
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(75)
        .build_cartesian_2d((x_lo..x_hi).log_scale(), y_lo..1.0f64)?;
    // Label 1, 2, 3 and 5 × 10^k only: the log axis has a grid line at every integer multiple.
    let x_fmt = |x: &f64| {
        let m = x / 10f64.powf(x.log10().floor());
        if [1.0, 2.0, 3.0, 5.0].iter().any(|v| (m - v).abs() < 1e-6) {
            format!("{x:.0}")
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .x_desc("training samples per object (count, log scale)")
        .y_desc("AUROC on the other folds (pooled over objects)")
        .x_label_formatter(&x_fmt)
        .axis_desc_style(font(18))
        .label_style(font(15))
        .light_line_style(WHITE)
        .draw()?;
    for (i, e) in curves.iter().enumerate() {
        let c = colour(i);
        let p = pts(e);
        let band: Vec<(f64, f64)> = p
            .iter()
            .map(|q| (q.0, (q.1 + q.2).min(1.0)))
            .chain(p.iter().rev().map(|q| (q.0, (q.1 - q.2).max(y_lo))))
            .collect();
        chart.draw_series([Polygon::new(band, c.mix(0.2).filled())])?;
        chart
            .draw_series(LineSeries::new(
                p.iter().map(|q| (q.0, q.1)),
                c.stroke_width(3),
            ))?
            .label(format!("{}: mean ± std", e.method))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 22, y)], c.stroke_width(3)));
        chart.draw_series(p.iter().map(|q| Circle::new((q.0, q.1), 5, c.filled())))?;
        chart.draw_series(p.iter().filter(|q| q.3).map(|q| {
            Text::new(
                format!("all ({:.0})", q.0),
                (q.0, q.1 + 0.01),
                font(14).pos(Pos::new(HPos::Right, VPos::Bottom)),
            )
        }))?;
    }
    if y_lo < 0.5 {
        chart
            .draw_series(DashedLineSeries::new(
                [(x_lo, 0.5), (x_hi, 0.5)],
                6,
                4,
                GREY.stroke_width(1),
            ))?
            .label("chance")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 22, y)], GREY));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(font(16))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()?;
    foot.draw(&Text::new(
        format!(
            "each training fold subsampled (seeded) to n per object, tested on the other {} folds; band: ± std over folds × repeats",
            folds.saturating_sub(1)
        ),
        (20, 4),
        font(14),
    ))?;
    Ok(())
}

fn draw_visibility(root: &Area<'_>, table: &VisibilityTable) -> DrawResult {
    let (root, foot) = root.split_vertically(CHART_SIZE_PX.1 - FOOTNOTE_PX);
    let root = &root;
    let tau = table.tau_deg;
    let n_bins = table.bins.len();
    let series = 1 + table.methods.len();
    let width = 0.8 / series as f64;
    let keys: Vec<f64> = (0..n_bins).map(|i| i as f64 + 0.5).collect();
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("Failure rate and AUROC by occlusion, τ = {tau}°"),
            font(24),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(75)
        .build_cartesian_2d(FixedTicks::new(0.0..n_bins as f64, keys), 0f64..1.3f64)?;
    let labels: Vec<String> = table
        .bins
        .iter()
        .map(|b| format!("{:.0}–{:.0} %", b.occlusion_pct[0], b.occlusion_pct[1]))
        .collect();
    let x_fmt = |x: &f64| {
        labels
            .get(x.floor().max(0.0) as usize)
            .cloned()
            .unwrap_or_default()
    };
    let y_fmt = |y: &f64| {
        if *y > 1.0 + 1e-9 {
            String::new()
        } else {
            format!("{y:.1}")
        }
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_desc("occlusion = 1 − visib_fract (%)")
        .y_desc("failure rate ε, AUROC (fraction)")
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .axis_desc_style(font(18))
        .label_style(font(15))
        .light_line_style(WHITE)
        .draw()?;
    let bar = |bin: usize, s: usize| {
        let x0 = bin as f64 + 0.1 + s as f64 * width;
        (x0 + 0.005, x0 + width - 0.005)
    };
    let value_label = |x: f64, v: f64| {
        Text::new(
            format!("{:.0}", 100.0 * v),
            (x, v + 0.01),
            font(12).pos(Pos::new(HPos::Center, VPos::Bottom)),
        )
    };
    let rates: Vec<(usize, f64)> = table
        .bins
        .iter()
        .enumerate()
        .filter_map(|(i, b)| b.failure_rate.map(|r| (i, r)))
        .collect();
    chart
        .draw_series(rates.iter().map(|&(i, r)| {
            let (x0, x1) = bar(i, 0);
            Rectangle::new([(x0, 0.0), (x1, r)], GREY.mix(0.7).filled())
        }))?
        .label(format!("failure rate ε (rotation error > {tau}°)"))
        .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], GREY.mix(0.7).filled()));
    chart.draw_series(rates.iter().map(|&(i, r)| {
        let (x0, x1) = bar(i, 0);
        value_label((x0 + x1) / 2.0, r)
    }))?;
    for (m, name) in table.methods.iter().enumerate() {
        let c = colour(m);
        let vals: Vec<(usize, f64)> = table
            .bins
            .iter()
            .enumerate()
            .filter_map(|(i, b)| b.auroc.get(name).copied().flatten().map(|a| (i, a)))
            .collect();
        chart
            .draw_series(vals.iter().map(|&(i, a)| {
                let (x0, x1) = bar(i, m + 1);
                Rectangle::new([(x0, 0.0), (x1, a)], c.mix(0.8).filled())
            }))?
            .label(format!("AUROC {name}"))
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 6), (x + 18, y + 6)], c.mix(0.8).filled())
            });
        chart.draw_series(vals.iter().map(|&(i, a)| {
            let (x0, x1) = bar(i, m + 1);
            value_label((x0 + x1) / 2.0, a)
        }))?;
    }
    chart.draw_series(table.bins.iter().enumerate().map(|(i, b)| {
        Text::new(
            format!("n = {}", b.detections),
            (i as f64 + 0.5, 1.08),
            font(14).pos(Pos::new(HPos::Center, VPos::Bottom)),
        )
    }))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(font(15))
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .draw()?;
    foot.draw(&Text::new(
        "values over bars in %; n: labelled detections per bin; no AUROC bar: one class only in the bin",
        (20, 4),
        font(14),
    ))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn risk_coverage_sweeps_from_the_lowest_probability() {
        let p = Pooled {
            labels: vec![true, false, false, true],
            p_fail: vec![0.9, 0.1, 0.2, 0.3],
        };
        assert_eq!(
            risk_coverage_curve(&p),
            [(0.25, 0.0), (0.5, 0.0), (0.75, 1.0 / 3.0), (1.0, 0.5)]
        );
    }
    use crate::eval::analysis::{EfficiencyPoint, EfficiencySettings};
    use crate::eval::protocol::{ResultRow, Summary};
    use crate::eval::report::{ProtocolInfo, ReportRow};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;
    use std::collections::BTreeMap;

    fn synthetic_records(n: usize, seed: u64) -> Vec<Record> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let visib: f64 = rng.random();
                // Failures more likely under occlusion.
                let failed = rng.random_bool(0.15 + 0.5 * (1.0 - visib));
                let err = if failed {
                    5.0 + rng.random::<f64>() * 40.0
                } else {
                    rng.random::<f64>() * 5.0
                };
                let f = f64::from(u8::from(failed));
                let good = (0.25 + 0.45 * f + 0.6 * (rng.random::<f64>() - 0.5)).clamp(0.0, 1.0);
                let weak = (0.4 + 0.15 * f + 0.4 * (rng.random::<f64>() - 0.5)).clamp(0.0, 1.0);
                let mut p_fail = BTreeMap::new();
                p_fail.insert("metapose@5".to_string(), good);
                p_fail.insert("max-confidence@5".to_string(), weak);
                Record {
                    bag: None,
                    stamp_ns: None,
                    scene_id: 1,
                    im_id: i as u32,
                    obj_id: 1 + (i % 2) as u32,
                    inst: 0,
                    status: "ok".into(),
                    reason: None,
                    visib_fract: Some(visib),
                    bbox: [0.0; 4],
                    k: [0.0; 9],
                    r: None,
                    t: None,
                    r_gt: [0.0; 9],
                    t_gt: [0.0; 3],
                    keypoints: Vec::new(),
                    rot_err_deg: Some(err),
                    rot_err_sym_deg: Some(err),
                    trans_err_mm: None,
                    fold: Some(i % 5),
                    p_fail,
                    conformal: None,
                    render: None,
                    temporal: None,
                    consensus_err_deg: None,
                    timing_us: BTreeMap::new(),
                }
            })
            .collect()
    }

    fn report(taus: &[f64]) -> Report {
        let s = Summary {
            mean: 0.9,
            std: 0.01,
        };
        Report {
            dataset: "synthetic".into(),
            detections: 0,
            scored: 0,
            unscored: BTreeMap::new(),
            protocol: ProtocolInfo {
                name: "reverse-k-fold".into(),
                folds: 5,
                seed: 0,
            },
            results: taus
                .iter()
                .map(|&tau_deg| ReportRow {
                    row: ResultRow {
                        tau_deg,
                        method: "metapose".into(),
                        object: "all".into(),
                        failure_rate: 0.3,
                        accuracy: s,
                        f1: s,
                        auroc: s,
                        auprc: s,
                        ece: s,
                    },
                    labels: "geodesic".into(),
                    share_of_diameter: None,
                })
                .collect(),
            conformal: None,
            runtime: None,
            timing_us: BTreeMap::new(),
            visibility: Vec::new(),
            accuracy: Vec::new(),
            sample_efficiency: Vec::new(),
            risk_gate: Vec::new(),
            repair: Vec::new(),
            temporal: None,
        }
    }

    fn efficiency(method: &str, base: f64) -> SampleEfficiency {
        let sizes = [10usize, 20, 50, 100, 200];
        let mut points: Vec<EfficiencyPoint> = sizes
            .iter()
            .enumerate()
            .map(|(i, &n)| EfficiencyPoint {
                requested: Some(n),
                train_samples: n as f64,
                auroc: Summary {
                    mean: base + 0.04 * i as f64,
                    std: 0.06 - 0.01 * i as f64,
                },
                runs: 25,
                skipped: 0,
            })
            .collect();
        points.push(EfficiencyPoint {
            requested: None,
            train_samples: 412.0,
            auroc: Summary {
                mean: base + 0.2,
                std: 0.01,
            },
            runs: 5,
            skipped: 0,
        });
        SampleEfficiency {
            tau_deg: 5.0,
            method: method.into(),
            labels: "geodesic".into(),
            folds: 5,
            points,
        }
    }

    #[test]
    fn resolve_font_prefers_env_and_explains_absence() {
        let missing = "/nonexistent/metapose-font.ttf";
        let err = resolve_font(Some(missing.into()), &FONT_CANDIDATES).unwrap_err();
        assert_eq!(
            err,
            FontError::Missing {
                tried: vec![missing.to_string()]
            }
        );
        assert!(err.to_string().contains("fonts-dejavu-core"), "{err}");
        let err = resolve_font(None, &[missing]).unwrap_err();
        assert!(err.to_string().contains(FONT_ENV));
        let here = env!("CARGO_MANIFEST_DIR").to_string() + "/Cargo.toml";
        assert_eq!(
            resolve_font(None, &[missing, &here]).unwrap(),
            PathBuf::from(&here)
        );
    }

    #[test]
    fn write_plots_writes_decodable_pngs_of_the_documented_size() {
        let dir = std::env::temp_dir().join(format!("metapose-plots-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let records = synthetic_records(600, 7);
        // τ = 10 has no test predictions: only the visibility plot is written for it.
        let eff = [
            efficiency("metapose", 0.62),
            efficiency("max-confidence", 0.55),
        ];
        let files = write_plots(&dir, &records, &report(&[5.0, 10.0]), &eff).unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "reliability_tau5.png",
                "violin_tau5.png",
                "roc_tau5.png",
                "pr_tau5.png",
                "sample_efficiency_tau5.png",
                "visibility_tau5.png",
                "visibility_tau10.png",
            ]
        );
        for f in &files {
            let img = image::open(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            let name = f.file_name().unwrap().to_string_lossy();
            let expected = if name.starts_with("reliability") || name.starts_with("violin") {
                (2 * PANEL_SIZE_PX.0, PANEL_SIZE_PX.1)
            } else {
                CHART_SIZE_PX
            };
            assert_eq!((img.width(), img.height()), expected, "{name}");
            // Not blank: a good share of the pixels is not white.
            let rgb = img.to_rgb8();
            let inked = rgb.pixels().filter(|p| p.0 != [255, 255, 255]).count();
            assert!(
                inked > rgb.pixels().len() / 50,
                "{name}: {inked} inked pixels"
            );
        }
        let md = plots_markdown(&dir, &files);
        assert!(md.contains("![roc_tau5](roc_tau5.png)"), "{md}");
        if std::env::var_os("METAPOSE_KEEP_PLOTS").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    fn random_axis(rng: &mut Pcg64Mcg) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
        )
    }

    /// Records with real keypoints and poses: the keypoints are the ground truth's projections
    /// (1 px noise), the PnP pose is the ground truth turned by 0–15°, so the reprojection
    /// features reveal the error; confidences only weakly.
    /// Object id → (name, model keypoints in mm), as [`evaluate`](crate::eval::report::evaluate) takes.
    type Models = BTreeMap<u32, (String, Vec<nalgebra::Vector3<f64>>)>;

    fn feature_records(n_per_object: usize, seed: u64) -> (Vec<Record>, Models) {
        use crate::geometry::{axis_angle, rotation_error_deg, Pose};
        use nalgebra::Vector3;
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let k = [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0];
        let cube: Vec<Vector3<f64>> = (0..8)
            .map(|i| {
                let c = |b: usize| if i & b != 0 { 40.0 } else { -40.0 };
                Vector3::new(c(1), c(2), c(4) * 0.7)
            })
            .collect();
        let mut models = BTreeMap::new();
        models.insert(1, ("cube".to_string(), cube.clone()));
        models.insert(
            2,
            ("brick".to_string(), cube.iter().map(|p| p * 1.5).collect()),
        );
        let mut records = Vec::new();
        for (obj_id, (_, model)) in &models {
            for i in 0..n_per_object {
                let r_gt = axis_angle(random_axis(&mut rng), rng.random::<f64>() * 3.0);
                let t_gt = Vector3::new(
                    (rng.random::<f64>() - 0.5) * 100.0,
                    (rng.random::<f64>() - 0.5) * 100.0,
                    500.0 + rng.random::<f64>() * 400.0,
                );
                let gt = Pose::new(r_gt, t_gt);
                let turn = (rng.random::<f64>() * 15.0).to_radians();
                let est = Pose::new(axis_angle(random_axis(&mut rng), turn) * r_gt, t_gt);
                let err = rotation_error_deg(&est.rotation, &r_gt);
                let keypoints = model
                    .iter()
                    .map(|x| {
                        let p = gt.transform(x);
                        [
                            k[0] * p.x / p.z + k[2] + rng.random::<f64>() - 0.5,
                            k[4] * p.y / p.z + k[5] + rng.random::<f64>() - 0.5,
                            (0.9 - 0.01 * err + 0.3 * (rng.random::<f64>() - 0.5)).clamp(0.0, 1.0),
                        ]
                    })
                    .collect();
                records.push(Record {
                    bag: None,
                    stamp_ns: None,
                    scene_id: 1,
                    im_id: i as u32,
                    obj_id: *obj_id,
                    inst: 0,
                    status: "ok".into(),
                    reason: None,
                    visib_fract: Some(rng.random()),
                    bbox: [0.0; 4],
                    k,
                    r: Some(est.rotation_row_major()),
                    t: Some(est.translation_list_mm()),
                    r_gt: gt.rotation_row_major(),
                    t_gt: gt.translation_list_mm(),
                    keypoints,
                    rot_err_deg: Some(err),
                    rot_err_sym_deg: Some(err),
                    trans_err_mm: Some(0.0),
                    fold: None,
                    p_fail: BTreeMap::new(),
                    conformal: None,
                    render: None,
                    temporal: None,
                    consensus_err_deg: None,
                    timing_us: BTreeMap::new(),
                });
            }
        }
        (records, models)
    }

    #[test]
    fn evaluate_then_analyses_then_plots_end_to_end() {
        use crate::eval::analysis::sample_efficiency_all;
        use crate::eval::report::{evaluate, ProtocolSettings};
        let (mut records, models) = feature_records(150, 11);
        let settings = ProtocolSettings {
            taus_deg: vec![5.0],
            folds: 5,
            seed: 3,
        };
        let report = evaluate(
            "synthetic",
            &mut records,
            &models,
            &settings,
            BTreeMap::new(),
            Default::default(),
        );
        let eff_settings = EfficiencySettings {
            sizes: vec![10, 20],
            include_all: true,
            repeats: 1,
            seed: 0,
        };
        let eff = sample_efficiency_all(&records, &models, &settings, &eff_settings);
        assert_eq!(eff.len(), 2);
        assert_eq!(
            eff.iter()
                .map(|e| (e.tau_deg, e.method.as_str()))
                .collect::<Vec<_>>(),
            [(5.0, "metapose"), (5.0, "max-confidence")]
        );
        // The full folds are the protocol: 30 training samples per object and fold.
        assert_eq!(eff[0].points[2].requested, None);
        assert_eq!(eff[0].points[2].train_samples, 30.0);
        let full = eff[0].points[2].auroc.mean;
        // The full-fold point is the protocol itself: the report's pooled ("all") AUROC.
        let row = report
            .results
            .iter()
            .find(|r| r.labels == "geodesic" && r.row.method == "metapose" && r.row.object == "all")
            .unwrap();
        assert!(
            (row.row.auroc.mean - full).abs() < 1e-12,
            "{row:?} vs {full}"
        );
        assert!((row.row.auroc.std - eff[0].points[2].auroc.std).abs() < 1e-12);
        assert!(full > 0.8, "{eff:?}");
        assert!(full > eff[1].points[2].auroc.mean, "{eff:?}");
        let table = by_visibility(&records, 5.0);
        assert_eq!(table.bins.iter().map(|b| b.detections).sum::<usize>(), 300);
        let dir = std::env::temp_dir().join(format!("metapose-plots-e2e-{}", std::process::id()));
        let files = write_plots(&dir, &records, &report, &eff).unwrap();
        assert_eq!(files.len(), 6, "{files:?}");
        if std::env::var_os("METAPOSE_KEEP_PLOTS").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn write_plots_with_nothing_to_plot_writes_nothing() {
        let dir = std::env::temp_dir().join(format!("metapose-plots-empty-{}", std::process::id()));
        let files = write_plots(&dir, &[], &report(&[5.0]), &[]).unwrap();
        assert!(files.is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn kde_integrates_to_one_inside_the_unit_interval() {
        let grid: Vec<f64> = (0..=1000).map(|i| f64::from(i) / 1000.0).collect();
        for values in [vec![0.0, 0.01, 0.02, 0.5], vec![0.99; 10], vec![0.3]] {
            let d = kde(&values, &grid);
            let integral: f64 = d.windows(2).map(|w| (w[0] + w[1]) / 2.0 / 1000.0).sum();
            assert!((integral - 1.0).abs() < 0.02, "{values:?}: {integral}");
        }
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), 2.5);
    }

    #[test]
    fn efficiency_settings_default_is_the_issues_grid() {
        let s = EfficiencySettings::default();
        assert_eq!(s.sizes, [10, 20, 50, 100, 200]);
        assert!(s.include_all);
    }
}
