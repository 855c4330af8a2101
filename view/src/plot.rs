//! PNG plots with plotters and an embedded font (no system libraries).

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

/// Why a plot was not drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The image could not be drawn or written to `path`.
    #[error("plot {}: {reason}", path.display())]
    Draw {
        /// The PNG file.
        path: PathBuf,
        /// What the drawing library said.
        reason: String,
    },
}

impl PlotError {
    fn draw(path: &Path, e: impl std::fmt::Display) -> PlotError {
        PlotError::Draw {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    }
}

/// One line: `y(x)`, drawn in the panel named `panel`.
#[derive(Debug, Clone)]
pub struct Series {
    /// The panel's title (series with the same one share it).
    pub panel: String,
    /// The line's name in the legend.
    pub name: String,
    /// The abscissae.
    pub x: Vec<f64>,
    /// The ordinates, one per abscissa.
    pub y: Vec<f64>,
}

impl Series {
    /// An empty series.
    pub fn new(panel: &str, name: &str) -> Series {
        Series {
            panel: panel.to_string(),
            name: name.to_string(),
            x: Vec::new(),
            y: Vec::new(),
        }
    }
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font always parses; a failure would only lose text.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Tick text: plain for ordinary magnitudes, 3 significant digits in
/// exponent form for very small or large ones.
fn compact(v: f64) -> String {
    let a = v.abs();
    if a < 1e-15 {
        // Ticks at zero come out as rounding residue like -5.6e-17.
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.2e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

fn bounds(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = vals
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * lo.abs().max(1e-300) * 16.0 {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 1e-3 };
        return (lo - pad, hi + pad);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Draws the series grouped by panel into a grid of charts, two per row.
pub fn panels(
    path: &Path,
    title: &str,
    x_label: &str,
    series: &[Series],
    log_x: bool,
) -> Result<(), PlotError> {
    panels_scaled(path, title, x_label, series, log_x, false)
}

/// [`panels`] with a logarithmic y axis too when `log_y`.
pub fn panels_scaled(
    path: &Path,
    title: &str,
    x_label: &str,
    series: &[Series],
    log_x: bool,
    log_y: bool,
) -> Result<(), PlotError> {
    register_font();
    let mut names: Vec<&str> = Vec::new();
    for s in series {
        if !names.contains(&s.panel.as_str()) {
            names.push(&s.panel);
        }
    }
    let cols = if names.len() > 1 { 2 } else { 1 };
    let rows = names.len().div_ceil(cols).max(1);
    let root =
        BitMapBackend::new(path, (700 * cols as u32, 60 + 360 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| PlotError::draw(path, e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| PlotError::draw(path, e))?;
    let areas = root.split_evenly((rows, cols));
    for (area, name) in areas.iter().zip(&names) {
        let mine: Vec<&Series> = series.iter().filter(|s| s.panel == *name).collect();
        draw_panel(area, name, x_label, &mine, log_x, log_y)
            .map_err(|e| PlotError::draw(path, e))?;
    }
    root.present().map_err(|e| PlotError::draw(path, e))?;
    Ok(())
}

macro_rules! draw_into {
    ($chart:expr, $x_label:expr, $mine:expr) => {{
        let mut chart = $chart;
        chart
            .configure_mesh()
            .x_desc($x_label)
            .x_label_formatter(&|v| compact(*v))
            .y_label_formatter(&|v| compact(*v))
            .label_style(("sans-serif", 14))
            .draw()?;
        for (i, s) in $mine.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    s.x.iter()
                        .zip(&s.y)
                        .filter(|(_, y)| y.is_finite())
                        .map(|(a, b)| (*a, *b)),
                    color.stroke_width(2),
                ))?
                .label(s.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        if $mine.len() > 1 {
            chart
                .configure_series_labels()
                .label_font(("sans-serif", 14))
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }};
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    name: &str,
    x_label: &str,
    mine: &[&Series],
    log_x: bool,
    log_y: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let (x0, x1) = bounds(mine.iter().flat_map(|s| s.x.iter().copied()));
    let (y0, y1) = bounds(mine.iter().flat_map(|s| s.y.iter().copied()));
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(name, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80);
    if log_x {
        let (lx0, lx1) = {
            let xs: Vec<f64> = mine
                .iter()
                .flat_map(|s| s.x.iter().copied())
                .filter(|v| *v > 0.0)
                .collect();
            let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = xs.iter().copied().fold(0.0, f64::max);
            (lo / 1.2, hi * 1.2)
        };
        if log_y {
            let ys: Vec<f64> = mine
                .iter()
                .flat_map(|s| s.y.iter().copied())
                .filter(|v| *v > 0.0)
                .collect();
            let lo = ys.iter().copied().fold(f64::INFINITY, f64::min).min(1.0);
            let hi = ys.iter().copied().fold(0.0, f64::max).max(lo * 10.0);
            draw_into!(
                builder
                    .build_cartesian_2d((lx0..lx1).log_scale(), (lo / 1.5..hi * 1.5).log_scale())?,
                x_label,
                mine
            );
        } else {
            draw_into!(
                builder.build_cartesian_2d((lx0..lx1).log_scale(), y0..y1)?,
                x_label,
                mine
            );
        }
    } else {
        draw_into!(builder.build_cartesian_2d(x0..x1, y0..y1)?, x_label, mine);
    }
    Ok(())
}
