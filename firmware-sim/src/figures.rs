//! Trajectory figures (PNG): the quadrotor's path in three projections and its controls
//! over time; the bicycles' paths in the plane with start and goal marks (the paper's
//! multi-bicycle figure); for any other problem the states and controls of the first
//! trajectory against time ([`generic_figure`]).
//!
//! Drawing goes through host-support's figure writer (embedded font, in-memory render,
//! atomic write), so a figure on disk is never half written. Only values that
//! [`host_support::figure::drawable`] accepts reach plotters: a diverged trajectory is
//! drawn up to where it leaves the drawable range (issue 25 item 1: a state of 1.7e308
//! made the axis layout spin for ever).

use std::path::Path;

use controller_core::models::ProblemModel;
use host_support::figure::{drawable_point, drawable_runs, write_png, Area, PlotError, PALETTE};
use plotters::prelude::*;

use crate::sim::Trajectory;

/// How many trajectories a figure draws at most (the first ones, in input order).
pub const MAX_DRAWN: usize = 24;

fn bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    let mut b: Option<(f64, f64, f64, f64)> = None;
    for (x, y) in points.filter(|&p| drawable_point(p)) {
        b = Some(match b {
            None => (x, x, y, y),
            Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
        });
    }
    b
}

/// The smallest half-width of an axis around `centre`: 1e-6, and wide enough that its
/// ends differ from the centre in f64.
fn min_half_width(centre: f64) -> f64 {
    1e-6_f64.max(centre.abs() * 1e-9)
}

/// Pads a range by 5% (and makes an empty one non-empty).
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).max(2.0 * min_half_width(0.5 * (lo + hi)));
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Square ranges around the data, so that distances look like distances.
fn equal_aspect(b: (f64, f64, f64, f64)) -> ((f64, f64), (f64, f64)) {
    let (x0, x1, y0, y1) = b;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let half = (0.5 * (x1 - x0).max(y1 - y0) * 1.1)
        .max(min_half_width(cx))
        .max(min_half_width(cy));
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
        for run in drawable_runs(t.states.iter().map(|s| (s[a], s[b]))) {
            chart
                .draw_series(LineSeries::new(run, color.stroke_width(2)))
                .map_err(err)?;
        }
        if let Some(s) = t.states.first().filter(|s| drawable_point((s[a], s[b]))) {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (s[a], s[b]),
                    5,
                    color.filled(),
                )))
                .map_err(err)?;
        }
    }
    if drawable_point((target[a], target[b])) {
        chart
            .draw_series(std::iter::once(Cross::new(
                (target[a], target[b]),
                9,
                BLACK.stroke_width(3),
            )))
            .map_err(err)?
            .label("target")
            .legend(|(x, y)| Cross::new((x, y), 6, BLACK.stroke_width(2)));
    }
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
    time_panel(
        area,
        "controls of the first trajectory",
        "control",
        &traj.times,
        &traj.controls,
        names,
    )
}

/// Coordinates of `rows` (row k at `times[k]`) against time, one line per name.
fn time_panel(
    area: &Area<'_>,
    caption: &str,
    y_desc: &str,
    times: &[f64],
    rows: &[Vec<f64>],
    names: &[&str],
) -> Result<(), String> {
    let pts = rows
        .iter()
        .zip(times)
        .flat_map(|(u, &t)| u.iter().map(move |&v| (t, v)));
    let Some((tx0, tx1, y0, y1)) = bounds(pts) else {
        return Ok(());
    };
    let (y0, y1) = padded(y0, y1);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(tx0..tx1.max(tx0 + 1e-9), y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("time t")
        .y_desc(y_desc)
        .draw()
        .map_err(err)?;
    for (j, name) in names.iter().enumerate() {
        let color = PALETTE[j % PALETTE.len()];
        let mut runs = drawable_runs(
            rows.iter()
                .zip(times)
                .filter_map(|(u, &t)| u.get(j).map(|&v| (t, v))),
        )
        .into_iter();
        // The legend entry goes with the first piece (an empty one if none is drawable).
        let first = runs.next().unwrap_or_default();
        for run in runs {
            chart
                .draw_series(LineSeries::new(run, color.stroke_width(2)))
                .map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(first, color.stroke_width(2)))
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

/// How many state and control coordinates the generic figure draws at most (the first
/// ones): more lines than colours of the palette only blur.
pub const MAX_GENERIC_LINES: usize = 12;

/// The figure of a problem without its own: the first trajectory's states and controls
/// against time (the first [`MAX_GENERIC_LINES`] coordinates of each), labelled z0, z1, …
/// and u0, u1, ….
pub fn generic_figure(trajs: &[Trajectory], path: &Path) -> Result<(), PlotError> {
    write_png(path, (1600, 1200), |root| {
        let panels = root.split_evenly((2, 1));
        let Some(first) = trajs.first() else {
            return Ok(());
        };
        let n = first
            .states
            .first()
            .map_or(0, Vec::len)
            .min(MAX_GENERIC_LINES);
        let m = first
            .controls
            .first()
            .map_or(0, Vec::len)
            .min(MAX_GENERIC_LINES);
        let z: Vec<String> = (0..n).map(|i| format!("z{i}")).collect();
        let u: Vec<String> = (0..m).map(|j| format!("u{j}")).collect();
        let z: Vec<&str> = z.iter().map(String::as_str).collect();
        let u: Vec<&str> = u.iter().map(String::as_str).collect();
        time_panel(
            &panels[0],
            "states of the first trajectory",
            "state",
            &first.times,
            &first.states,
            &z,
        )?;
        time_panel(
            &panels[1],
            "controls of the first trajectory",
            "control",
            &first.times,
            &first.controls,
            &u,
        )
    })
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
            for run in drawable_runs([(lane.start[0], lane.start[1]), (lane.goal[0], lane.goal[1])])
            {
                chart
                    .draw_series(LineSeries::new(run, color.mix(0.25).stroke_width(1)))
                    .map_err(err)?;
            }
        }
        for (k, t) in trajs.iter().enumerate().rev() {
            let width = if k == 0 { 3 } else { 1 };
            let alpha = if k == 0 { 1.0 } else { 0.35 };
            for i in 0..count {
                let color = PALETTE[i % PALETTE.len()];
                for run in drawable_runs(t.states.iter().map(|s| (s[4 * i], s[4 * i + 1]))) {
                    chart
                        .draw_series(LineSeries::new(run, color.mix(alpha).stroke_width(width)))
                        .map_err(err)?;
                }
            }
        }
        for (i, lane) in lanes.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let (start, goal) = ((lane.start[0], lane.start[1]), (lane.goal[0], lane.goal[1]));
            if drawable_point(start) {
                chart
                    .draw_series(std::iter::once(Circle::new(start, 7, color.filled())))
                    .map_err(err)?;
            }
            if drawable_point(goal) {
                chart
                    .draw_series(std::iter::once(Cross::new(goal, 9, color.stroke_width(3))))
                    .map_err(err)?;
            }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn trajectory(states: Vec<Vec<f64>>) -> Trajectory {
        let nt = states.len().saturating_sub(1);
        Trajectory {
            times: (0..=nt).map(|k| k as f64 * 0.1).collect(),
            controls: (0..nt)
                .map(|k| vec![if k == 1 { f64::MAX } else { 1.0 }; 4])
                .collect(),
            info: Vec::new(),
            latency_ns: Vec::new(),
            states,
        }
    }

    /// Issue 25 item 1: a state near f64's maximum made the quadrotor figure's axis
    /// layout spin for ever. The bounds keep only drawable values, and the figure of a
    /// trajectory that diverges (to ±1.8e308, ∞ and NaN) is written.
    #[test]
    fn item_1_trajectory_figures_skip_huge_and_non_finite_states() {
        let mut states = vec![vec![0.01; 12]; 5];
        states[0][0] = f64::MAX;
        states[2][1] = -f64::MAX;
        states[3][2] = f64::INFINITY;
        states[4][0] = f64::NAN;
        let b = bounds(states.iter().map(|s| (s[0], s[1]))).unwrap();
        assert!([b.0, b.1, b.2, b.3].iter().all(|v| v.abs() <= 1.0), "{b:?}");
        let ((x0, x1), (y0, y1)) = equal_aspect((1e15, 1e15, 1e15, 1e15));
        assert!(x0 < x1 && y0 < y1, "an axis at 1e15 keeps a width");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("quadrotor.png");
        quadrotor_figure(&[trajectory(states)], &[0.0; 12], &path).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }
}
