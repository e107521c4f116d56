//! Small PNG plots for kairos logs: line plots and heat maps.
//!
//! Text uses the DejaVu Sans font embedded in the binary (registered once with
//! plotters' `ab_glyph` backend), so plotting works on machines without system fonts.

use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;
use thiserror::Error;

/// One named curve of a line plot.
#[derive(Clone, Debug, Default)]
pub struct Series {
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Draw as points instead of a line (for sparse data such as solve times).
    pub points: bool,
}

impl Series {
    pub fn new(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self {
            label: label.into(),
            x,
            y,
            points: false,
        }
    }
    /// Same, drawn as points.
    pub fn points(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self {
            points: true,
            ..Self::new(label, x, y)
        }
    }
}

/// Errors name the bad series or the drawing step.
#[derive(Debug, Error)]
pub enum PlotError {
    #[error("series `{label}`: x has {nx} values, y has {ny}")]
    Length { label: String, nx: usize, ny: usize },
    #[error("no finite data to plot")]
    Empty,
    #[error("heat map: {rows} rows x {cols} columns given, but {n} values")]
    HeatMapShape { rows: usize, cols: usize, n: usize },
    #[error("font registration failed")]
    Font,
    #[error("drawing failed: {0}")]
    Draw(String),
}

/// Image size of every plot (pixels).
pub const WIDTH: u32 = 1000;
pub const HEIGHT: u32 = 600;

static FONT: Once = Once::new();
static mut FONT_OK: bool = false;

fn ensure_font() -> Result<(), PlotError> {
    FONT.call_once(|| {
        let ok = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        )
        .is_ok();
        // SAFETY: written once inside call_once, read only after it.
        unsafe { FONT_OK = ok };
    });
    // SAFETY: see above.
    if unsafe { FONT_OK } {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

fn draw_err<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

/// Finite min/max of the values, widened when degenerate.
fn range(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    if hi - lo < 1e-12 {
        let pad = if lo.abs() > 1e-12 {
            0.05 * lo.abs()
        } else {
            1.0
        };
        return Some((lo - pad, hi + pad));
    }
    let pad = 0.03 * (hi - lo);
    Some((lo - pad, hi + pad))
}

/// Colour of series `i` (a fixed palette, cycled).
pub fn color(i: usize) -> RGBColor {
    const P: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    P[i % P.len()]
}

/// Line plot of several series into a PNG at `path`. Non-finite points are skipped.
pub fn line_plot(
    path: impl AsRef<Path>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), PlotError> {
    for s in series {
        if s.x.len() != s.y.len() {
            return Err(PlotError::Length {
                label: s.label.clone(),
                nx: s.x.len(),
                ny: s.y.len(),
            });
        }
    }
    let (x0, x1) =
        range(series.iter().flat_map(|s| s.x.iter().copied())).ok_or(PlotError::Empty)?;
    let (y0, y1) =
        range(series.iter().flat_map(|s| s.y.iter().copied())).ok_or(PlotError::Empty)?;
    ensure_font()?;
    let root = BitMapBackend::new(path.as_ref(), (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(draw_err)?;
    for (i, s) in series.iter().enumerate() {
        let c = color(i);
        let finite = |p: &(&f64, &f64)| p.0.is_finite() && p.1.is_finite();
        let anno = if s.points {
            let pts = s.x.iter().zip(&s.y).filter(finite);
            chart
                .draw_series(pts.map(|(&x, &y)| Circle::new((x, y), 2, c.filled())))
                .map_err(draw_err)?
        } else {
            // A non-finite point breaks the line (a gap is data, e.g. a foot off the ground).
            let mut segs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for p in s.x.iter().zip(&s.y) {
                if finite(&p) {
                    segs.last_mut().unwrap().push((*p.0, *p.1));
                } else if !segs.last().unwrap().is_empty() {
                    segs.push(Vec::new());
                }
            }
            chart
                .draw_series(
                    segs.into_iter()
                        .map(|seg| PathElement::new(seg, c.stroke_width(2))),
                )
                .map_err(draw_err)?
        };
        if !s.label.is_empty() {
            anno.label(s.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
            });
        }
    }
    if series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}

/// A grid of values for [`heat_map`]: `values[r * cols + c]` is the cell at
/// (`x[c]`, `y[r]`). NaN cells are drawn grey.
#[derive(Clone, Debug, Default)]
pub struct HeatMap {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub values: Vec<f64>,
    /// Colour scale ends; `None` = data range.
    pub range: Option<(f64, f64)>,
    /// Write each cell's value into it.
    pub annotate: bool,
}

/// Blue (low) → red (high) colour of `t` in [0, 1].
fn heat(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64, s: f64| (a + (b - a) * s).round() as u8;
    if t < 0.5 {
        let s = t / 0.5;
        RGBColor(
            lerp(49.0, 245.0, s),
            lerp(54.0, 245.0, s),
            lerp(149.0, 245.0, s),
        )
    } else {
        let s = (t - 0.5) / 0.5;
        RGBColor(
            lerp(245.0, 165.0, s),
            lerp(245.0, 0.0, s),
            lerp(245.0, 38.0, s),
        )
    }
}

/// Heat map of a 2-D grid into a PNG at `path`. Cells are centred on the given
/// x/y coordinates (which need not be uniform).
pub fn heat_map(
    path: impl AsRef<Path>,
    title: &str,
    x_label: &str,
    y_label: &str,
    map: &HeatMap,
) -> Result<(), PlotError> {
    let (rows, cols) = (map.y.len(), map.x.len());
    if rows == 0 || cols == 0 || map.values.len() != rows * cols {
        return Err(PlotError::HeatMapShape {
            rows,
            cols,
            n: map.values.len(),
        });
    }
    let (v0, v1) = match map.range {
        Some(r) => r,
        None => range(map.values.iter().copied()).unwrap_or((0.0, 1.0)),
    };
    // Cell edges halfway between centres.
    let edges = |c: &[f64]| -> Vec<f64> {
        let n = c.len();
        let mut e = Vec::with_capacity(n + 1);
        let w0 = if n > 1 { c[1] - c[0] } else { 1.0 };
        e.push(c[0] - 0.5 * w0);
        for i in 1..n {
            e.push(0.5 * (c[i - 1] + c[i]));
        }
        let wn = if n > 1 { c[n - 1] - c[n - 2] } else { 1.0 };
        e.push(c[n - 1] + 0.5 * wn);
        e
    };
    let (ex, ey) = (edges(&map.x), edges(&map.y));
    ensure_font()?;
    let root = BitMapBackend::new(path.as_ref(), (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let (xa, xb) = (ex[0].min(ex[cols]), ex[0].max(ex[cols]));
    let (ya, yb) = (ey[0].min(ey[rows]), ey[0].max(ey[rows]));
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(xa..xb, ya..yb)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(draw_err)?;
    let span = if v1 > v0 { v1 - v0 } else { 1.0 };
    chart
        .draw_series((0..rows).flat_map(|r| {
            let ey = &ey;
            let ex = &ex;
            (0..cols).map(move |c| {
                let v = map.values[r * cols + c];
                let col = if v.is_finite() {
                    heat((v - v0) / span)
                } else {
                    RGBColor(200, 200, 200)
                };
                Rectangle::new([(ex[c], ey[r]), (ex[c + 1], ey[r + 1])], col.filled())
            })
        }))
        .map_err(draw_err)?;
    if map.annotate {
        chart
            .draw_series((0..rows).flat_map(|r| {
                (0..cols).map(move |c| {
                    let v = map.values[r * cols + c];
                    let s = if v.is_finite() {
                        format!("{v:.2}")
                    } else {
                        "-".into()
                    };
                    Text::new(s, (map.x[c], map.y[r]), ("sans-serif", 13).into_font())
                })
            }))
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}
