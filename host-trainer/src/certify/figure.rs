//! The certificate's figure: the empirical distribution function of the ratio
//! closed-loop cost / optimum over the N states, R as a vertical line, the worst states
//! as labelled points, and the statement's numbers in the title.

use std::path::Path;

use host_support::figure::{drawable, write_png, FIGURE_SIZE, PALETTE};
use plotters::prelude::*;

use super::{Certificate, StateRecord};
use crate::error::Error;

/// Draws `figures/ratio.png`. States without a finite ratio are left out of the curve
/// (they count as failures; the title says how many there are).
pub fn ratio_figure(
    records: &[StateRecord],
    certificate: &Certificate,
    path: &Path,
) -> Result<(), Error> {
    let mut ratios: Vec<f64> = records
        .iter()
        .map(StateRecord::ratio)
        .filter(|r| drawable(*r))
        .collect();
    ratios.sort_by(f64::total_cmp);
    let n = records.len().max(1) as f64;
    // The step function F(x) = #{ratio ≤ x} / N, drawn as its corners.
    let mut points = Vec::with_capacity(2 * ratios.len() + 1);
    let mut below = 0.0;
    for (i, &r) in ratios.iter().enumerate() {
        points.push((r, below));
        below = (i + 1) as f64 / n;
        points.push((r, below));
    }
    let r_bound = certificate.ratio_bound;
    let lo = ratios.first().copied().unwrap_or(1.0).min(1.0);
    let hi = ratios.last().copied().unwrap_or(r_bound).max(r_bound);
    let pad = ((hi - lo) * 0.05).max(1e-6);
    let x_range = (lo - pad)..(hi + pad);
    let title = format!(
        "{}: N = {}, k = {} failed, ε = {:.3e} at β = {:.1e}, R = {}",
        certificate.problem,
        certificate.count,
        certificate.failures,
        certificate.epsilon,
        certificate.beta,
        r_bound
    );
    let worst: Vec<(f64, f64, usize)> = certificate
        .worst_states
        .iter()
        .filter(|(_, r)| drawable(*r))
        .map(|&(index, r)| {
            let rank = ratios.iter().filter(|&&x| x <= r).count() as f64 / n;
            (r, rank, index)
        })
        .collect();
    write_png(path, FIGURE_SIZE, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(&title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x_range.clone(), 0.0..1.05)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("closed-loop cost / optimum (best of the starts)")
            .y_desc("fraction of states with a ratio ≤ x")
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(points.clone(), PALETTE[0].stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label("empirical distribution of the ratio")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], PALETTE[0].stroke_width(2)));
        chart
            .draw_series(LineSeries::new(
                [(r_bound, 0.0), (r_bound, 1.05)],
                PALETTE[3].stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(format!("R = {r_bound}"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], PALETTE[3].stroke_width(2)));
        chart
            .draw_series(
                worst
                    .iter()
                    .map(|&(r, y, _)| Circle::new((r, y), 5, PALETTE[1].filled())),
            )
            .map_err(|e| e.to_string())?
            .label("worst states")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, PALETTE[1].filled()));
        // Each worst point carries its rank; the list at the lower right names them.
        chart
            .draw_series(worst.iter().enumerate().map(|(i, &(r, y, _))| {
                Text::new(format!("{}", i + 1), (r, y - 0.035), ("sans-serif", 15))
            }))
            .map_err(|e| e.to_string())?;
        let (x_lo, x_hi) = (x_range.start, x_range.end);
        let x_text = x_lo + 0.62 * (x_hi - x_lo);
        let lines = std::iter::once("worst states (rank: state, ratio)".to_owned()).chain(
            worst
                .iter()
                .enumerate()
                .map(|(i, &(r, _, index))| format!("{}: #{index}, {r:.5}", i + 1)),
        );
        chart
            .draw_series(lines.enumerate().map(|(i, line)| {
                Text::new(line, (x_text, 0.35 - 0.05 * i as f64), ("sans-serif", 16))
            }))
            .map_err(|e| e.to_string())?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
        Ok(())
    })?;
    Ok(())
}
