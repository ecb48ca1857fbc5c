//! The four-panel loss figure of a training run (`figures/loss.png`), drawn in the
//! house style of [`host_support::figure`].

use std::path::Path;

use host_support::figure::{draw_panel, line_curve, write_png, Axes, Panel, PlotError, PALETTE};

use crate::metrics::EpochMetrics;

/// Size of the four-panel loss figure, in pixels.
pub const LOSS_FIGURE_SIZE: (u32, u32) = (1600, 1200);

/// Whether every finite loss of the rows is positive, so a log axis shows all of them.
fn losses_positive(rows: &[EpochMetrics]) -> bool {
    rows.iter()
        .flat_map(|r| [r.train_loss, r.val_loss])
        .filter(|v| v.is_finite())
        .all(|v| v > 0.0)
}

/// The paper's four panels in one PNG (2 × 2): training and validation loss against
/// epoch, against cumulative wall time and against cumulative work units, and the peak
/// heap per epoch in MiB. The loss axes are logarithmic when every finite loss is positive.
pub fn loss_figure(rows: &[EpochMetrics], path: &Path) -> Result<(), PlotError> {
    let log_y = losses_positive(rows);
    let loss_panel = |title: &str, x_label: &str, x: fn(&EpochMetrics) -> f64| {
        let axes = Axes {
            title: title.to_owned(),
            x_label: x_label.to_owned(),
            y_label: "loss (mean trajectory cost)".to_owned(),
            log_x: false,
            log_y,
        };
        Panel {
            curves: vec![
                line_curve(
                    "train",
                    PALETTE[0],
                    &axes,
                    rows.iter().map(|r| (x(r), r.train_loss)),
                ),
                line_curve(
                    "validation",
                    PALETTE[1],
                    &axes,
                    rows.iter().map(|r| (x(r), r.val_loss)),
                ),
            ],
            axes,
        }
    };
    let measured = rows.iter().any(|r| r.peak_heap_bytes > 0);
    let panels = [
        loss_panel("Loss vs epoch", "epoch", |r| r.epoch as f64),
        loss_panel("Loss vs wall time", "wall time (s)", |r| r.wall_time_s),
        loss_panel("Loss vs work units", "work units (VJPs through T)", |r| {
            r.work_units as f64
        }),
        Panel {
            axes: Axes {
                title: if measured {
                    "Peak heap per epoch".to_owned()
                } else {
                    "Peak heap per epoch (not measured)".to_owned()
                },
                x_label: "epoch".to_owned(),
                y_label: "peak heap (MiB)".to_owned(),
                ..Axes::default()
            },
            curves: vec![line_curve(
                "",
                PALETTE[2],
                &Axes::default(),
                rows.iter()
                    .map(|r| (r.epoch as f64, r.peak_heap_bytes as f64 / (1024.0 * 1024.0))),
            )],
        },
    ];
    write_png(path, LOSS_FIGURE_SIZE, |root| {
        for (area, panel) in root.split_evenly((2, 2)).iter().zip(&panels) {
            draw_panel(area, panel)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes the PNG and returns (width, height, number of distinct colours).
    fn inspect_png(path: &Path) -> (u32, u32, usize) {
        let bytes = std::fs::read(path).unwrap();
        let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        colours.sort_unstable();
        colours.dedup();
        (img.width(), img.height(), colours.len())
    }

    fn rows(n: u64) -> Vec<EpochMetrics> {
        (1..=n)
            .map(|e| EpochMetrics {
                epoch: e,
                train_loss: 10.0 * (-(e as f64) / 10.0).exp() + 0.1,
                val_loss: 11.0 * (-(e as f64) / 10.0).exp() + 0.12,
                lr: 1e-3,
                wall_time_s: 0.3 * e as f64,
                work_units: 12_500 * e,
                network_passes: 3 * e,
                peak_heap_bytes: (20 + e % 3) << 20,
                fp_iters_mean: 9.0,
                fp_iters_max: 30,
                max_iter_hits: 0,
                cosine_jfb_implicit: None,
            })
            .collect()
    }

    #[test]
    fn loss_figure_is_a_valid_non_uniform_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.png");
        loss_figure(&rows(40), &path).unwrap();
        let (w, h, colours) = inspect_png(&path);
        assert_eq!((w, h), LOSS_FIGURE_SIZE);
        // White background, axes, text (anti-aliased) and three colours of curves.
        assert!(colours > 20, "only {colours} colours");
        // Nothing but the figure in the directory (the temporary is gone).
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn loss_figure_copes_with_degenerate_data() {
        let dir = tempfile::tempdir().unwrap();
        // One epoch, a NaN loss, a zero loss (no log axis) and no heap measurement.
        let mut r = rows(2);
        r[0].train_loss = f64::NAN;
        r[1].val_loss = 0.0;
        r.iter_mut().for_each(|x| x.peak_heap_bytes = 0);
        loss_figure(&r, &dir.path().join("a.png")).unwrap();
        loss_figure(&rows(1), &dir.path().join("b.png")).unwrap();
        loss_figure(&[], &dir.path().join("c.png")).unwrap();
        for name in ["a.png", "b.png", "c.png"] {
            let (_, _, colours) = inspect_png(&dir.path().join(name));
            assert!(colours > 2, "{name}: {colours} colours");
        }
    }
}
