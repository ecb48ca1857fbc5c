//! Trajectory figures (PNG): the quadrotor's path in three projections and its controls
//! over time; the bicycles' paths in the plane with start and goal marks (the paper's
//! multi-bicycle figure).
//!
//! Drawing goes through host-trainer's figure writer (embedded font, in-memory render,
//! atomic write), so a figure on disk is never half written.

use std::path::Path;

use controller_core::models::ProblemModel;
use host_support::figure::{write_png, Area, PlotError, PALETTE};
use plotters::prelude::*;

use crate::sim::Trajectory;

/// How many trajectories a figure draws at most (the first ones, in input order).
pub const MAX_DRAWN: usize = 24;

fn bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    let mut b: Option<(f64, f64, f64, f64)> = None;
    for (x, y) in points.filter(|p| p.0.is_finite() && p.1.is_finite()) {
        b = Some(match b {
            None => (x, x, y, y),
            Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
        });
    }
    b
}

/// Pads a range by 5% (and makes an empty one non-empty).
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Square ranges around the data, so that distances look like distances.
fn equal_aspect(b: (f64, f64, f64, f64)) -> ((f64, f64), (f64, f64)) {
    let (x0, x1, y0, y1) = b;
    let half = 0.5 * (x1 - x0).max(y1 - y0).max(1e-6) * 1.1;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    ((cx - half, cx + half), (cy - half, cy + half))
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// One projection panel of the quadrotor's path: coordinates `a` and `b` of the state.
fn path_panel(
    area: &Area<'_>,
    trajs: &[Trajectory],
    target: &[f64],
    (a, b): (usize, usize),
    labels: (&str, &str),
) -> Result<(), String> {
    let pts = trajs
        .iter()
        .flat_map(|t| t.states.iter().map(move |s| (s[a], s[b])))
        .chain(std::iter::once((target[a], target[b])));
    let Some(bb) = bounds(pts) else {
        return Ok(());
    };
    let ((x0, x1), (y0, y1)) = equal_aspect(bb);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("{} – {} projection", labels.0, labels.1),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc(labels.0)
        .y_desc(labels.1)
        .draw()
        .map_err(err)?;
    for (i, t) in trajs.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                t.states.iter().map(|s| (s[a], s[b])),
                color.stroke_width(2),
            ))
            .map_err(err)?;
        if let Some(s) = t.states.first() {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (s[a], s[b]),
                    5,
                    color.filled(),
                )))
                .map_err(err)?;
        }
    }
    chart
        .draw_series(std::iter::once(Cross::new(
            (target[a], target[b]),
            9,
            BLACK.stroke_width(3),
        )))
        .map_err(err)?
        .label("target")
        .legend(|(x, y)| Cross::new((x, y), 6, BLACK.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// The controls of the first trajectory over time (one line per coordinate).
fn controls_panel(area: &Area<'_>, traj: &Trajectory, names: &[&str]) -> Result<(), String> {
    let pts = traj
        .controls
        .iter()
        .zip(&traj.times)
        .flat_map(|(u, &t)| u.iter().map(move |&v| (t, v)));
    let Some((tx0, tx1, y0, y1)) = bounds(pts) else {
        return Ok(());
    };
    let (y0, y1) = padded(y0, y1);
    let mut chart = ChartBuilder::on(area)
        .caption("controls of the first trajectory", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(tx0..tx1.max(tx0 + 1e-9), y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("time t")
        .y_desc("control")
        .draw()
        .map_err(err)?;
    for (j, name) in names.iter().enumerate() {
        let color = PALETTE[j % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                traj.controls
                    .iter()
                    .zip(&traj.times)
                    .map(|(u, &t)| (t, u[j])),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// The quadrotor figure: x–y, x–z and y–z projections of every drawn path with the
/// target, and the first trajectory's controls over time.
pub fn quadrotor_figure(
    trajs: &[Trajectory],
    target: &[f64],
    path: &Path,
) -> Result<(), PlotError> {
    let trajs = &trajs[..trajs.len().min(MAX_DRAWN)];
    write_png(path, (1600, 1200), |root| {
        let panels = root.split_evenly((2, 2));
        path_panel(&panels[0], trajs, target, (0, 1), ("x", "y"))?;
        path_panel(&panels[1], trajs, target, (0, 2), ("x", "z"))?;
        path_panel(&panels[2], trajs, target, (1, 2), ("y", "z"))?;
        if let Some(first) = trajs.first() {
            controls_panel(&panels[3], first, &["thrust", "τψ", "τθ", "τφ"])?;
        }
        Ok(())
    })
}

/// The bicycles figure: each bicycle's path in the plane (one colour per bicycle),
/// its start (filled circle), goal (cross) and straight reference (thin dashed-looking
/// light line), for the first trajectory; further trajectories are drawn thinner.
pub fn bicycles_figure(
    trajs: &[Trajectory],
    model: &ProblemModel<f64>,
    path: &Path,
) -> Result<(), PlotError> {
    let ProblemModel::Bicycles(b) = model else {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            msg: "not a bicycles problem".into(),
        });
    };
    let trajs = &trajs[..trajs.len().min(MAX_DRAWN)];
    let count = b.count;
    write_png(path, (1200, 1200), |root| {
        let lanes: Vec<_> = (0..count).map(|i| b.lane(i)).collect();
        let pts = trajs
            .iter()
            .flat_map(|t| {
                t.states
                    .iter()
                    .flat_map(|s| s.chunks_exact(4).map(|c| (c[0], c[1])))
            })
            .chain(
                lanes
                    .iter()
                    .flat_map(|l| [(l.start[0], l.start[1]), (l.goal[0], l.goal[1])]),
            );
        let Some(bb) = bounds(pts) else {
            return Ok(());
        };
        let ((x0, x1), (y0, y1)) = equal_aspect(bb);
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "{count} bicycles: closed-loop paths ({} initial states)",
                    trajs.len()
                ),
                ("sans-serif", 26),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .x_desc("x")
            .y_desc("y")
            .draw()
            .map_err(err)?;
        for (i, lane) in lanes.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(
                    [(lane.start[0], lane.start[1]), (lane.goal[0], lane.goal[1])],
                    color.mix(0.25).stroke_width(1),
                ))
                .map_err(err)?;
        }
        for (k, t) in trajs.iter().enumerate().rev() {
            let width = if k == 0 { 3 } else { 1 };
            let alpha = if k == 0 { 1.0 } else { 0.35 };
            for i in 0..count {
                let color = PALETTE[i % PALETTE.len()];
                chart
                    .draw_series(LineSeries::new(
                        t.states.iter().map(|s| (s[4 * i], s[4 * i + 1])),
                        color.mix(alpha).stroke_width(width),
                    ))
                    .map_err(err)?;
            }
        }
        for (i, lane) in lanes.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(std::iter::once(Circle::new(
                    (lane.start[0], lane.start[1]),
                    7,
                    color.filled(),
                )))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Cross::new(
                    (lane.goal[0], lane.goal[1]),
                    9,
                    color.stroke_width(3),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(std::iter::once(Circle::new((x0, y0), 0, WHITE)))
            .map_err(err)?
            .label("start: dot, goal: cross, reference: thin line")
            .legend(|(x, y)| EmptyElement::at((x, y)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        Ok(())
    })
}
