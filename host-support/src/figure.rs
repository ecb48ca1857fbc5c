//! PNG figures: line and band plots in one house style, and the panels that the
//! trainer's loss figure and the simulator's trajectory figures are drawn from.
//!
//! Figures are drawn with `plotters` into an in-memory RGB buffer, encoded to PNG in memory
//! and written with [`crate::atomic::write_atomic`], so a figure on disk is never half
//! written. Text uses DejaVu Sans, embedded in the binary (`assets/DejaVuSans.ttf`, Bitstream
//! Vera licence, see `assets/DejaVuSans-LICENSE.txt`) and registered once with plotters:
//! figures look the same on every machine and do not depend on system fonts.
//!
//! Only *drawable* values reach plotters ([`drawable`], [`drawable_on`]): finite, at most
//! [`LINEAR_MAX`] in magnitude on a linear axis, and within [[`LOG_MIN`], [`LOG_MAX`]] on
//! a log axis. Other points are skipped (a diverged epoch or trajectory leaves a gap
//! instead of breaking the axes): plotters' tick layout never returns for an axis whose
//! span overflows to ∞ (a state of 1.7e308 and one of −1.7e308 hung `firmware-sim
//! simulate`, issue 25 item 1), and a line to a point far outside the axes is drawn
//! pixel by pixel. Every figure of both binaries is drawn from points filtered here.
//! Colours follow a fixed palette in series order, so figures are deterministic.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::atomic::{write_atomic, WriteError};

/// The embedded font (DejaVu Sans).
pub static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Size of single-panel figures, in pixels.
pub const FIGURE_SIZE: (u32, u32) = (1000, 700);

/// The palette (matplotlib's "tab10"), used in series order.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// A figure could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Drawing or encoding failed.
    #[error("cannot draw the figure {}: {msg}", path.display())]
    Draw {
        /// The figure's target path.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
    /// Writing the PNG failed.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Axis labels and options of a single-panel figure.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Axes {
    /// Title above the plot (may be empty).
    pub title: String,
    /// Label of the x axis, with units.
    pub x_label: String,
    /// Label of the y axis, with units.
    pub y_label: String,
    /// Logarithmic x axis (non-positive values are then left out): for quantities that
    /// differ between series by orders of magnitude, such as work units.
    pub log_x: bool,
    /// Logarithmic y axis (non-positive values are then left out).
    pub log_y: bool,
}

/// A named curve of a line plot.
#[derive(Clone, Debug, PartialEq)]
pub struct LineSeries {
    /// Legend entry.
    pub name: String,
    /// (x, y) points, drawn in order.
    pub points: Vec<(f64, f64)>,
}

/// A named mean curve with a shaded min–max band (for example over seeds).
#[derive(Clone, Debug, PartialEq)]
pub struct BandSeries {
    /// Legend entry.
    pub name: String,
    /// x values.
    pub x: Vec<f64>,
    /// Mean at each x.
    pub mean: Vec<f64>,
    /// Lower edge of the band at each x.
    pub min: Vec<f64>,
    /// Upper edge of the band at each x.
    pub max: Vec<f64>,
}

/// Registers the embedded font with plotters, once per process. Plotters panics when it
/// draws text without a font, so every figure calls this first.
fn ensure_font() -> Result<(), String> {
    static RESULT: OnceLock<Result<(), String>> = OnceLock::new();
    RESULT
        .get_or_init(|| {
            // Register the families plotters may ask for, all mapped to the one face.
            for family in ["sans-serif", "serif", "monospace"] {
                plotters::style::register_font(family, FontStyle::Normal, FONT_BYTES)
                    .map_err(|_| "the embedded font could not be loaded".to_owned())?;
            }
            Ok(())
        })
        .clone()
}

/// Tick label: plain decimals in [1e-3, 1e5), otherwise one-decimal scientific notation.
fn format_tick(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".to_owned()
    } else if (1e-3..1e5).contains(&a) {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_owned()
    } else {
        format!("{v:.1e}")
    }
}

/// One curve of a panel after filtering: line points and optional band (x, lo, hi).
#[derive(Clone, Debug)]
pub struct Curve {
    /// The legend entry (empty: no legend).
    pub name: String,
    /// The line and band colour.
    pub color: RGBColor,
    /// The line's points.
    pub points: Vec<(f64, f64)>,
    /// The shaded band: (x, low, high).
    pub band: Vec<(f64, f64, f64)>,
}

/// A panel's labels and the curves on it.
#[derive(Clone, Debug)]
pub struct Panel {
    /// Title, labels and log axes.
    pub axes: Axes,
    /// The curves, drawn in order.
    pub curves: Vec<Curve>,
}

/// The largest magnitude a figure draws on a linear axis. Far above any quantity the
/// figures show (states, controls, costs, epochs, seconds), and far enough below f64's
/// maximum that an axis' span, its 5 % padding and its ticks stay finite and exact
/// enough to lay out.
pub const LINEAR_MAX: f64 = 1e15;
/// The smallest value a figure draws on a log axis.
pub const LOG_MIN: f64 = 1e-100;
/// The largest value a figure draws on a log axis.
pub const LOG_MAX: f64 = 1e100;

/// `true` when `v` can be laid out on a linear axis: finite and |v| ≤ [`LINEAR_MAX`].
pub fn drawable(v: f64) -> bool {
    v.is_finite() && v.abs() <= LINEAR_MAX
}

/// `true` when `v` can be laid out on an axis that is logarithmic when `log` is set
/// (then within [[`LOG_MIN`], [`LOG_MAX`]]), linear otherwise ([`drawable`]).
pub fn drawable_on(v: f64, log: bool) -> bool {
    if log {
        (LOG_MIN..=LOG_MAX).contains(&v)
    } else {
        drawable(v)
    }
}

/// `true` when both coordinates of a point are [`drawable`] on linear axes.
pub fn drawable_point(p: (f64, f64)) -> bool {
    drawable(p.0) && drawable(p.1)
}

/// The runs of consecutive [`drawable_point`]s of `points`, each of at least one
/// point: a curve that leaves the drawable range is drawn as the pieces inside it.
pub fn drawable_runs(points: impl IntoIterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    for p in points {
        if drawable_point(p) {
            current.push(p);
        } else if !current.is_empty() {
            runs.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        runs.push(current);
    }
    runs
}

/// Keeps the drawable points of `axes` ([`drawable_on`] for each coordinate).
fn keep(axes: &Axes) -> impl Fn(f64, f64) -> bool {
    let (log_x, log_y) = (axes.log_x, axes.log_y);
    move |x, y| drawable_on(x, log_x) && drawable_on(y, log_y)
}

/// Padded data range; a degenerate (single-value) range is widened so the axis is valid.
fn padded_range(min: f64, max: f64, log: bool) -> Range<f64> {
    if log {
        if max <= min {
            return min / 2.0..max * 2.0;
        }
        let pad = (max / min).powf(0.05);
        min / pad..max * pad
    } else {
        if max <= min {
            let w = if min == 0.0 { 1.0 } else { min.abs() * 0.1 };
            return min - w..max + w;
        }
        let pad = (max - min) * 0.05;
        min - pad..max + pad
    }
}

/// Tick positions of a log axis over [lo, hi] (lo > 0): labelled ("bold") ticks at
/// 1, 2, 5 × 10ᵏ when the range spans at most two decades, at powers of ten otherwise
/// (every few decades for very wide ranges); light grid lines at 1…9 × 10ᵏ. Plotters' own
/// choice labels only the powers of ten, which leaves a typical loss curve (one decade or
/// two) with a single label.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let k0 = lo.log10().floor() as i32;
    let k1 = hi.log10().ceil() as i32;
    let decades = (k1 - k0).max(1);
    let in_range = |v: f64| v >= lo && v <= hi;
    let at = |m: f64, k: i32| m * 10f64.powi(k);
    let mantissas: &[f64] = if decades <= 2 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    let stride = (decades + 7) / 8;
    let mut bold: Vec<f64> = (k0..=k1)
        .filter(|k| (k - k0) % stride == 0)
        .flat_map(|k| mantissas.iter().map(move |&m| at(m, k)))
        .filter(|&v| in_range(v))
        .collect();
    let light: Vec<f64> = if decades <= 6 {
        (k0..=k1)
            .flat_map(|k| (1..=9).map(move |m| at(f64::from(m), k)))
            .filter(|&v| in_range(v))
            .collect()
    } else {
        Vec::new()
    };
    if bold.len() < 2 {
        // A narrow range inside one decade: label the light ticks instead.
        bold = light.clone();
    }
    if bold.len() < 2 {
        bold = vec![lo, hi];
    }
    (bold, light)
}

fn min_max(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// The drawing area a figure is rendered into (an in-memory RGB bitmap).
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Draws one panel into `area`.
///
/// # Errors
/// The drawing backend's message.
pub fn draw_panel(area: &Area<'_>, panel: &Panel) -> Result<(), String> {
    // Whoever built the curves, only drawable points reach plotters.
    let panel = &drawable_panel(panel);
    let xs = panel.curves.iter().flat_map(|c| {
        c.points
            .iter()
            .map(|p| p.0)
            .chain(c.band.iter().map(|b| b.0))
    });
    let ys = panel.curves.iter().flat_map(|c| {
        c.points
            .iter()
            .map(|p| p.1)
            .chain(c.band.iter().flat_map(|b| [b.1, b.2]))
    });
    let (Some((x0, x1)), Some((y0, y1))) = (min_max(xs), min_max(ys)) else {
        // Nothing drawable: show the title and say so, rather than fail the whole figure.
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.axes.title, ("sans-serif", 22))
            .margin(10)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(std::iter::once(Text::new(
                "no data",
                (0.42, 0.5),
                ("sans-serif", 24),
            )))
            .map_err(|e| e.to_string())?;
        return Ok(());
    };
    let x_range = padded_range(x0, x1, panel.axes.log_x);
    let y_range = padded_range(y0, y1, panel.axes.log_y);
    match (panel.axes.log_x, panel.axes.log_y) {
        (false, false) => draw_chart(area, panel, x_range, y_range),
        (false, true) => draw_chart(area, panel, x_range, log_axis(y_range)),
        (true, false) => draw_chart(area, panel, log_axis(x_range), y_range),
        (true, true) => draw_chart(area, panel, log_axis(x_range), log_axis(y_range)),
    }
}

/// `panel` with only the points and band rows its axes can lay out ([`keep`]).
fn drawable_panel(panel: &Panel) -> Panel {
    let keep = keep(&panel.axes);
    Panel {
        axes: panel.axes.clone(),
        curves: panel
            .curves
            .iter()
            .map(|c| Curve {
                name: c.name.clone(),
                color: c.color,
                points: c
                    .points
                    .iter()
                    .copied()
                    .filter(|&(x, y)| keep(x, y))
                    .collect(),
                band: c
                    .band
                    .iter()
                    .copied()
                    .filter(|&(x, lo, hi)| keep(x, lo) && keep(x, hi))
                    .collect(),
            })
            .collect(),
    }
}

/// A log axis over `range` with the ticks of [`log_ticks`].
fn log_axis(
    range: Range<f64>,
) -> impl AsRangedCoord<Value = f64, CoordDescType: ValueFormatter<f64>> {
    let (bold, light) = log_ticks(range.start, range.end);
    range
        .log_scale()
        .with_key_points(bold)
        .with_light_points(light)
}

/// The part of [`draw_panel`] that depends on the coordinate types (linear or log).
fn draw_chart<X, Y>(area: &Area<'_>, panel: &Panel, x_spec: X, y_spec: Y) -> Result<(), String>
where
    X: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let err = |e: DrawingAreaErrorKind<_>| e.to_string();
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.axes.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x_spec, y_spec)
        .map_err(err)?;
    let tick = |v: &f64| format_tick(*v);
    chart
        .configure_mesh()
        .x_desc(panel.axes.x_label.as_str())
        .y_desc(panel.axes.y_label.as_str())
        .x_labels(7)
        .y_labels(7)
        .max_light_lines(4)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .draw()
        .map_err(err)?;
    // Bands first, so that every mean line is drawn on top of every band. A band of zero
    // width everywhere (one seed) is not drawn: it has nothing to show.
    for curve in &panel.curves {
        if curve.band.len() >= 2 && curve.band.iter().any(|b| b.2 > b.1) {
            let mut outline: Vec<(f64, f64)> = curve.band.iter().map(|b| (b.0, b.2)).collect();
            outline.extend(curve.band.iter().rev().map(|b| (b.0, b.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    curve.color.mix(0.2).filled(),
                )))
                .map_err(err)?;
        }
    }
    let mut labelled = false;
    for curve in &panel.curves {
        let color = curve.color;
        let style = color.stroke_width(2);
        // One element per segment: plotters joins the segments of a wide path with
        // miters, and at a near-reversal (a step up right after a step down, as peak heap
        // curves have) the miter shoots far out of the panel.
        let series = chart
            .draw_series(
                curve
                    .points
                    .windows(2)
                    .map(|w| PathElement::new(vec![w[0], w[1]], style)),
            )
            .map_err(err)?;
        if !curve.name.is_empty() {
            labelled = true;
            series.label(curve.name.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
            });
        }
        // A single point draws no line: mark it so it is visible.
        if curve.points.len() == 1 {
            chart
                .draw_series(
                    curve
                        .points
                        .iter()
                        .map(|&p| Circle::new(p, 4, color.filled())),
                )
                .map_err(err)?;
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Renders a figure of `size` pixels with `draw` and returns the PNG bytes.
fn render_png(
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), String>,
) -> Result<Vec<u8>, String> {
    ensure_font()?;
    let (w, h) = size;
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw(&root)?;
        root.present().map_err(|e| e.to_string())?;
    }
    let mut png = Vec::new();
    use image::ImageEncoder;
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&rgb, w, h, image::ColorType::Rgb8)
        .map_err(|e| format!("PNG encoding failed: {e}"))?;
    Ok(png)
}

/// Renders and writes atomically.
/// Renders a figure of `size` pixels with `draw` (fonts registered, white background)
/// and writes it to `path` as PNG, atomically. For figures the helpers here do not cover.
pub fn write_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), String>,
) -> Result<(), PlotError> {
    let png = render_png(size, draw).map_err(|msg| PlotError::Draw {
        path: path.to_path_buf(),
        msg,
    })?;
    write_atomic(path, &png)?;
    Ok(())
}

/// A line curve of the points that `axes` can draw (finite, positive on a log axis).
pub fn line_curve(
    name: &str,
    color: RGBColor,
    axes: &Axes,
    points: impl Iterator<Item = (f64, f64)>,
) -> Curve {
    let keep = keep(axes);
    Curve {
        name: name.to_owned(),
        color,
        points: points.filter(|&(x, y)| keep(x, y)).collect(),
        band: Vec::new(),
    }
}

/// A single-panel figure of several named series, each a mean curve with a shaded
/// min–max band. Points where the mean, min or max is not finite (or not positive on a
/// log axis) are left out.
///
/// # Errors
/// [`PlotError::Draw`] if a series' vectors do not all have the same length.
pub fn band_figure(series: &[BandSeries], axes: &Axes, path: &Path) -> Result<(), PlotError> {
    let curves = band_curves(series, axes, path)?;
    let panel = Panel {
        axes: axes.clone(),
        curves,
    };
    write_png(path, FIGURE_SIZE, |root| draw_panel(root, &panel))
}

/// A single-panel figure of several named line series, with a legend.
pub fn line_figure(series: &[LineSeries], axes: &Axes, path: &Path) -> Result<(), PlotError> {
    let curves = series
        .iter()
        .enumerate()
        .map(|(i, s)| {
            line_curve(
                &s.name,
                PALETTE[i % PALETTE.len()],
                axes,
                s.points.iter().copied(),
            )
        })
        .collect();
    let panel = Panel {
        axes: axes.clone(),
        curves,
    };
    write_png(path, FIGURE_SIZE, |root| draw_panel(root, &panel))
}

/// One panel of [`band_panels_figure`]: its axes and its band series.
#[derive(Clone, Debug, PartialEq)]
pub struct BandPanel {
    /// Labels and options of the panel.
    pub axes: Axes,
    /// The series (mean curve with min–max band each).
    pub series: Vec<BandSeries>,
}

/// Curves of band series, filtered for the axes' log scales (see [`band_figure`]).
fn band_curves(series: &[BandSeries], axes: &Axes, path: &Path) -> Result<Vec<Curve>, PlotError> {
    if let Some(s) = series
        .iter()
        .find(|s| s.mean.len() != s.x.len() || s.min.len() != s.x.len() || s.max.len() != s.x.len())
    {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            msg: format!(
                "series `{}` has {} x values but {} means, {} minima and {} maxima",
                s.name,
                s.x.len(),
                s.mean.len(),
                s.min.len(),
                s.max.len()
            ),
        });
    }
    let keep = keep(axes);
    Ok(series
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let rows = (0..s.x.len()).map(|j| (s.x[j], s.mean[j], s.min[j], s.max[j]));
            Curve {
                name: s.name.clone(),
                color: PALETTE[i % PALETTE.len()],
                points: rows
                    .clone()
                    .map(|r| (r.0, r.1))
                    .filter(|&(x, y)| keep(x, y))
                    .collect(),
                band: rows
                    .filter(|r| keep(r.0, r.2) && keep(r.0, r.3))
                    .map(|r| (r.0, r.2, r.3))
                    .collect(),
            }
        })
        .collect())
}

/// A multi-panel figure of band series (mean curve and shaded min–max band per series,
/// for example over seeds), `grid` = (rows, columns) of panels filled row by row, 800 ×
/// 600 pixels per panel. The same series order gives the same colour in every panel.
///
/// # Errors
/// [`PlotError::Draw`] if a series' vectors do not all have the same length or there
/// are more panels than grid cells.
pub fn band_panels_figure(
    panels: &[BandPanel],
    grid: (usize, usize),
    path: &Path,
) -> Result<(), PlotError> {
    let (rows, cols) = (grid.0.max(1), grid.1.max(1));
    if panels.len() > rows * cols {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            msg: format!("{} panels do not fit a {rows} × {cols} grid", panels.len()),
        });
    }
    let drawn: Vec<Panel> = panels
        .iter()
        .map(|p| {
            Ok(Panel {
                axes: p.axes.clone(),
                curves: band_curves(&p.series, &p.axes, path)?,
            })
        })
        .collect::<Result<_, PlotError>>()?;
    let size = (800 * cols as u32, 600 * rows as u32);
    write_png(path, size, |root| {
        for (area, panel) in root.split_evenly((rows, cols)).iter().zip(&drawn) {
            draw_panel(area, panel)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Checks the PNG signature and IHDR, decodes the image and returns (width, height,
    /// number of distinct colours).
    fn inspect_png(path: &Path) -> (u32, u32, usize) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&bytes[12..16], b"IHDR");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        assert_eq!((img.width(), img.height()), (w, h));
        let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        colours.sort_unstable();
        colours.dedup();
        (w, h, colours.len())
    }

    #[test]
    fn band_figure_renders_bands_and_log_axis() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bands.png");
        let x: Vec<f64> = (0..50).map(|i| i as f64).collect();
        let series: Vec<BandSeries> = ["jfb", "implicit", "unrolled"]
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let mean: Vec<f64> = x
                    .iter()
                    .map(|t| (k as f64 + 1.0) * (-t / 20.0).exp())
                    .collect();
                BandSeries {
                    name: name.to_string(),
                    x: x.clone(),
                    min: mean.iter().map(|m| m * 0.8).collect(),
                    max: mean.iter().map(|m| m * 1.25).collect(),
                    mean,
                }
            })
            .collect();
        let axes = Axes {
            title: "Training loss over 5 seeds".into(),
            x_label: "epoch".into(),
            y_label: "loss".into(),
            log_x: false,
            log_y: true,
        };
        band_figure(&series, &axes, &path).unwrap();
        let (w, h, colours) = inspect_png(&path);
        assert_eq!((w, h), FIGURE_SIZE);
        assert!(colours > 20);

        // Log-log, with x spanning eight decades and an x = 0 point that must be skipped.
        let wide: Vec<BandSeries> = series
            .iter()
            .enumerate()
            .map(|(k, s)| BandSeries {
                x: s.x
                    .iter()
                    .map(|t| t * 10f64.powi(3 * k as i32 + 1))
                    .collect(),
                ..s.clone()
            })
            .collect();
        let log_log = Axes {
            log_x: true,
            ..axes.clone()
        };
        let curves = band_curves(&wide, &log_log, &path).unwrap();
        assert!(curves
            .iter()
            .all(|c| c.points.len() == 49 && c.band.len() == 49));
        assert!(curves.iter().all(|c| c.points.iter().all(|p| p.0 > 0.0)));
        let path = dir.path().join("log-log.png");
        band_figure(&wide, &log_log, &path).unwrap();
        assert!(inspect_png(&path).2 > 20);
    }

    #[test]
    fn band_figure_rejects_ragged_series() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.png");
        let s = BandSeries {
            name: "a".into(),
            x: vec![0.0, 1.0],
            mean: vec![1.0],
            min: vec![0.0, 0.0],
            max: vec![2.0, 2.0],
        };
        let err = band_figure(&[s], &Axes::default(), &path).unwrap_err();
        assert!(err
            .to_string()
            .contains("series `a` has 2 x values but 1 means"));
        assert!(!path.exists());
    }

    #[test]
    fn line_figure_renders() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lines.png");
        let series = vec![
            LineSeries {
                name: "sin".into(),
                points: (0..100)
                    .map(|i| (i as f64 / 10.0, (i as f64 / 10.0).sin()))
                    .collect(),
            },
            LineSeries {
                name: "cos".into(),
                points: (0..100)
                    .map(|i| (i as f64 / 10.0, (i as f64 / 10.0).cos()))
                    .collect(),
            },
        ];
        let axes = Axes {
            title: String::new(),
            x_label: "t (s)".into(),
            y_label: "value".into(),
            log_x: false,
            log_y: false,
        };
        line_figure(&series, &axes, &path).unwrap();
        let (_, _, colours) = inspect_png(&path);
        assert!(colours > 20);
    }

    /// Issue 25 item 1: a curve with values near f64's maximum (a diverged state) made
    /// plotters' tick layout spin for ever. The curves keep only values that an axis
    /// can lay out, and the figure is drawn.
    #[test]
    fn item_1_figures_skip_values_their_library_cannot_lay_out() {
        let hostile = [
            (0.0, 1.0),
            (1.0, f64::MAX),
            (2.0, -f64::MAX),
            (3.0, 1e300),
            (f64::INFINITY, 2.0),
            (4.0, f64::NAN),
            (5.0, 3.0),
        ];
        for log_y in [false, true] {
            let axes = Axes {
                log_y,
                ..Axes::default()
            };
            let c = line_curve("x", PALETTE[0], &axes, hostile.iter().copied());
            assert!(
                c.points
                    .iter()
                    .all(|&(x, y)| drawable(x) && drawable_on(y, log_y)),
                "{:?}",
                c.points
            );
            assert_eq!(c.points.len(), 2, "{:?}", c.points);
            // The padded range of what is kept is finite.
            let ys = c.points.iter().map(|p| p.1);
            let (lo, hi) = min_max(ys).unwrap();
            let r = padded_range(lo, hi, log_y);
            assert!(r.start.is_finite() && r.end.is_finite(), "{r:?}");
        }
        // A hand-built panel is filtered at drawing time too, and the figure is written.
        let panel = Panel {
            axes: Axes::default(),
            curves: vec![Curve {
                name: "hostile".into(),
                color: PALETTE[0],
                points: hostile.to_vec(),
                band: vec![(0.0, -f64::MAX, f64::MAX), (1.0, 0.0, 1.0)],
            }],
        };
        let filtered = drawable_panel(&panel);
        assert_eq!(filtered.curves[0].points.len(), 2);
        assert_eq!(filtered.curves[0].band, vec![(1.0, 0.0, 1.0)]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("hostile.png");
        write_png(&path, FIGURE_SIZE, |root| draw_panel(root, &panel)).unwrap();
        assert!(inspect_png(&path).2 > 2);
        // A curve that leaves the drawable range is drawn as the pieces inside it.
        let runs = drawable_runs(hostile.iter().copied());
        assert_eq!(runs, vec![vec![(0.0, 1.0)], vec![(5.0, 3.0)]]);
    }

    #[test]
    fn tick_labels_are_compact() {
        assert_eq!(format_tick(0.0), "0");
        assert_eq!(format_tick(12500.0), "12500");
        assert_eq!(format_tick(0.25), "0.25");
        assert_eq!(format_tick(2.0), "2");
        assert_eq!(format_tick(1e-5), "1.0e-5");
        assert_eq!(format_tick(2.5e6), "2.5e6");
    }

    #[test]
    fn log_ticks_label_more_than_powers_of_ten() {
        let (bold, light) = log_ticks(1.5, 60.0);
        assert_eq!(bold, vec![2.0, 5.0, 10.0, 20.0, 50.0]);
        assert!(light.contains(&3.0) && light.contains(&40.0));
        let (bold, _) = log_ticks(1e-9, 1e3);
        assert!(bold.len() <= 9 && bold.len() >= 4, "{bold:?}");
        let (bold, _) = log_ticks(3.1, 3.9);
        assert_eq!(bold, vec![3.1, 3.9]);
        let (bold, _) = log_ticks(2.5, 8.5);
        assert_eq!(bold.len(), 6);
    }

    #[test]
    fn ranges_are_never_empty() {
        let r = padded_range(3.0, 3.0, false);
        assert!(r.start < 3.0 && r.end > 3.0);
        let r = padded_range(0.0, 0.0, false);
        assert!(r.start < 0.0 && r.end > 0.0);
        let r = padded_range(1e-3, 1e-3, true);
        assert!(r.start > 0.0 && r.start < 1e-3 && r.end > 1e-3);
    }

    /// A curve that steps down and at once back up (a resumed run's peak heap) stays in
    /// its own panel: no pixel of its colour may appear in the panel above it.
    #[test]
    fn sharp_reversals_stay_inside_their_panel() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("panels.png");
        let x: Vec<f64> = (0..1500).map(f64::from).collect();
        let y: Vec<f64> = x
            .iter()
            .map(|&e| match e as u32 {
                0..=299 => 9.64,
                300 => 9.397,
                _ => 9.427,
            })
            .collect();
        let series = |name: &str, y: Vec<f64>| BandSeries {
            name: name.into(),
            x: x.clone(),
            min: y.clone(),
            max: y.clone(),
            mean: y,
        };
        let panel = |series: Vec<BandSeries>| BandPanel {
            axes: Axes::default(),
            series,
        };
        // The top panel's curve takes PALETTE[0]; the bottom one's "b" takes PALETTE[1].
        let top = panel(vec![series("a", vec![1.0; 1500])]);
        let bottom = panel(vec![series("a", vec![f64::NAN; 1500]), series("b", y)]);
        band_panels_figure(&[top, bottom], (2, 1), &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let RGBColor(r, g, b) = PALETTE[1];
        let stray = (0..img.height() / 2)
            .flat_map(|row| (0..img.width()).map(move |col| (col, row)))
            .filter(|&(col, row)| img.get_pixel(col, row).0 == [r, g, b])
            .count();
        assert_eq!(stray, 0, "pixels of the bottom curve in the top panel");
        let own = (img.height() / 2..img.height())
            .flat_map(|row| (0..img.width()).map(move |col| (col, row)))
            .filter(|&(col, row)| img.get_pixel(col, row).0 == [r, g, b])
            .count();
        assert!(own > 100, "the bottom curve is drawn ({own} pixels)");
    }
}
