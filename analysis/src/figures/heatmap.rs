//! Heatmaps of Q(s, π(s)) over the pendulum's (θ, θ̇) grid, one panel per δt.
//!
//! All panels share one colour scale, drawn as a bar on the right, because the point of the
//! figure (the paper's figure 9) is comparing value magnitudes across δt.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;

use super::{Area, DrawResult, FONT, render};
use crate::error::Result;
use crate::run::QGrid;

/// Cell edges from cell centres: midpoints inside, half a spacing beyond the ends.
fn edges(centres: &[f64]) -> Vec<f64> {
    match centres {
        [] => vec![],
        [only] => vec![only - 0.5, only + 0.5],
        _ => {
            let n = centres.len();
            let mut e = Vec::with_capacity(n + 1);
            e.push(centres[0] - 0.5 * (centres[1] - centres[0]));
            e.extend(centres.windows(2).map(|w| 0.5 * (w[0] + w[1])));
            e.push(centres[n - 1] + 0.5 * (centres[n - 1] - centres[n - 2]));
            e
        }
    }
}

/// Range of the finite Q values of all grids; a flat range is widened so colours exist.
fn value_range(grids: &[(String, &QGrid)]) -> (f64, f64) {
    let values = grids.iter().flat_map(|(_, g)| g.q.iter().flatten()).filter(|v| v.is_finite());
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 { (lo - 0.5, hi + 0.5) } else { (lo, hi) }
}

fn colour(v: f64, (lo, hi): (f64, f64)) -> RGBColor {
    if !v.is_finite() {
        return RGBColor(200, 200, 200);
    }
    ViridisRGB.get_color_normalized(v as f32, lo as f32, hi as f32)
}

fn draw_grid(area: &Area<'_>, title: &str, grid: &QGrid, range: (f64, f64)) -> DrawResult {
    let xs = edges(&grid.theta);
    let ys = edges(&grid.theta_dot);
    let (x_lo, x_hi) = (xs[0].min(xs[xs.len() - 1]), xs[0].max(xs[xs.len() - 1]));
    let (y_lo, y_hi) = (ys[0].min(ys[ys.len() - 1]), ys[0].max(ys[ys.len() - 1]));
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 20))
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("θ (rad, 0 = upright)")
        .y_desc("θ̇ (rad/s)")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .x_label_formatter(&|x| format!("{x:.1}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()?;
    let cells = grid.q.iter().enumerate().flat_map(|(row, values)| {
        let (ys, xs) = (&ys, &xs);
        values.iter().enumerate().map(move |(col, v)| {
            Rectangle::new([(xs[col], ys[row]), (xs[col + 1], ys[row + 1])], colour(*v, range).filled())
        })
    });
    chart.draw_series(cells)?;
    Ok(())
}

fn draw_colour_bar(area: &Area<'_>, (lo, hi): (f64, f64)) -> DrawResult {
    let mut chart = ChartBuilder::on(area)
        .caption("Q", (FONT, 18))
        .margin_top(40)
        .margin_bottom(55)
        .margin_right(10)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..1.0, lo..hi)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .label_style((FONT, 14))
        .y_label_formatter(&|y| format!("{y:.1}"))
        .draw()?;
    const STEPS: usize = 100;
    let step = (hi - lo) / STEPS as f64;
    chart.draw_series((0..STEPS).map(|i| {
        let y = lo + i as f64 * step;
        Rectangle::new([(0.0, y), (1.0, y + step)], colour(y + 0.5 * step, (lo, hi)).filled())
    }))?;
    Ok(())
}

/// Draws one heatmap per `(panel title, grid)` on a shared colour scale.
pub(crate) fn draw_q_grids(path: &Path, title: &str, grids: &[(String, &QGrid)]) -> Result<()> {
    let n = grids.len().max(1) as u32;
    let bar_w = 130;
    let size = (420 * n + bar_w, 520);
    let range = value_range(grids);
    render(path, size, |root| {
        let body = root.titled(title, (FONT, 22))?;
        let (panels, bar) = body.split_horizontally(size.0 - bar_w);
        for (area, (panel_title, grid)) in panels.split_evenly((1, grids.len().max(1))).iter().zip(grids) {
            draw_grid(area, panel_title, grid, range)?;
        }
        draw_colour_bar(&bar, range)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_bracket_centres() {
        assert_eq!(edges(&[0.0, 1.0, 2.0]), vec![-0.5, 0.5, 1.5, 2.5]);
        assert_eq!(edges(&[3.0]), vec![2.5, 3.5]);
    }
}
