//! Panels of learning curves: a line per series, mean with a shaded 95 % CI band.

use std::path::Path;

use plotters::prelude::*;

use super::{Area, DrawResult, FONT, grid_for, render};
use crate::curves::Curve;
use crate::error::Result;

/// One line of a panel.
pub(crate) struct Series {
    /// Legend text.
    pub label: String,
    /// Line and band colour.
    pub colour: RGBColor,
    /// The curve; points with a NaN half-width get no band.
    pub curve: Curve,
}

/// Where a panel's legend sits; curves that rise want it low, and the reverse.
#[derive(Clone, Copy)]
pub(crate) enum Legend {
    /// Lower right corner.
    LowerRight,
    /// Upper left corner.
    UpperLeft,
}

/// One chart of a figure.
pub(crate) struct Panel {
    /// Title above the chart.
    pub title: String,
    /// X axis description.
    pub x_label: String,
    /// Y axis description.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Legend corner.
    pub legend: Legend,
    /// The values the quantity can take (a score in percent: 0–100); bands are
    /// clipped to it, since a t-interval over 3 seeds can reach far outside it
    /// and would otherwise set the axis.
    pub bounds: Option<(f64, f64)>,
}

/// The bounds of a score in percent.
pub(crate) const PERCENT: Option<(f64, f64)> = Some((0.0, 100.0));

/// Pads a range so lines do not sit on the frame, and widens an empty one.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn half_width(ci: f64) -> f64 {
    if ci.is_finite() { ci } else { 0.0 }
}

/// `v` inside `bounds`, where there are any.
fn clip(v: f64, bounds: Option<(f64, f64)>) -> f64 {
    bounds.map_or(v, |(lo, hi)| v.clamp(lo, hi))
}

/// The y axis of `panel`: every mean and band (clipped to the panel's bounds), padded.
fn y_extent(panel: &Panel) -> (f64, f64) {
    let points = panel.series.iter().flat_map(|s| s.curve.iter()).filter(|(_, s)| s.mean.is_finite());
    let (lo, hi) = points.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (_, s)| {
        let w = half_width(s.ci95);
        (lo.min(clip(s.mean - w, panel.bounds)), hi.max(clip(s.mean + w, panel.bounds)))
    });
    padded(lo, hi)
}

fn draw_panel(area: &Area<'_>, panel: &Panel) -> DrawResult {
    let points = || panel.series.iter().flat_map(|s| s.curve.iter()).filter(|(_, s)| s.mean.is_finite());
    let (x_lo, x_hi) =
        points().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (x, _)| (lo.min(*x as f64), hi.max(*x as f64)));
    let (x_lo, x_hi) = if x_lo.is_finite() && x_hi > x_lo { (x_lo, x_hi) } else { padded(x_lo, x_hi) };
    let (y_lo, y_hi) = y_extent(panel);

    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 22))
        .margin(12)
        // Room for the last x label, which is centred on the right edge.
        .margin_right(36)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()?;

    let finite = |series: &Series| -> Vec<(f64, f64, f64)> {
        series
            .curve
            .iter()
            .filter(|(_, s)| s.mean.is_finite())
            .map(|(x, s)| (*x as f64, s.mean, half_width(s.ci95)))
            .collect()
    };
    // Every band before any line, so no band tints another series' line.
    for series in &panel.series {
        let points = finite(series);
        if points.iter().any(|(_, _, w)| *w > 0.0) {
            let mut band: Vec<(f64, f64)> = points.iter().map(|(x, m, w)| (*x, clip(m + w, panel.bounds))).collect();
            band.extend(points.iter().rev().map(|(x, m, w)| (*x, clip(m - w, panel.bounds))));
            chart.draw_series(std::iter::once(Polygon::new(band, series.colour.mix(0.2).filled())))?;
        }
    }
    for series in &panel.series {
        let points = finite(series);
        let colour = series.colour;
        chart
            .draw_series(LineSeries::new(points.iter().map(|(x, m, _)| (*x, *m)), colour.stroke_width(2)))?
            .label(series.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3)));
        if points.len() == 1 {
            // A single point draws no line; mark it so it is visible.
            chart.draw_series(points.iter().map(|(x, m, _)| Circle::new((*x, *m), 4, colour.filled())))?;
        }
    }
    if !panel.series.is_empty() {
        let position = match panel.legend {
            Legend::LowerRight => SeriesLabelPosition::LowerRight,
            Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
        };
        chart
            .configure_series_labels()
            .position(position)
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

/// Draws `panels` in a grid under `title` and writes the figure to `path`.
pub(crate) fn draw_panels(path: &Path, title: &str, panels: &[Panel]) -> Result<()> {
    let (rows, cols) = grid_for(panels.len());
    let (panel_w, panel_h) = if panels.len() <= 1 { (1000, 560) } else { (620, 480) };
    let size = (panel_w * cols as u32, panel_h * rows as u32 + 50);
    render(path, size, |root| {
        let body = root.titled(title, (FONT, 26))?;
        for (area, panel) in body.split_evenly((rows, cols)).iter().zip(panels) {
            draw_panel(area, panel)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::Summary;

    fn panel(bounds: Option<(f64, f64)>, curve: Curve) -> Panel {
        let series = vec![Series { label: "s".into(), colour: BLACK, curve }];
        Panel {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            series,
            legend: Legend::LowerRight,
            bounds,
        }
    }

    /// Three seeds of 0, 0 and 100 % give a t-interval of ±143 around 33: a
    /// score panel keeps its axis at 0–100 (plus the 5 % pad), an unbounded
    /// quantity's axis follows the band.
    #[test]
    fn score_bands_are_clipped_to_their_bounds_and_other_bands_are_not() {
        let wide = Summary::of(&[0.0, 0.0, 100.0]);
        assert!(wide.mean - wide.ci95 < -100.0 && wide.mean + wide.ci95 > 150.0, "{wide:?}");
        let curve: Curve = vec![(0, Summary::of(&[10.0, 12.0])), (1000, wide)];
        assert_eq!(y_extent(&panel(PERCENT, curve.clone())), (-5.0, 105.0));
        let (lo, hi) = y_extent(&panel(None, curve));
        let span = 2.0 * wide.ci95;
        assert!((lo - (wide.mean - wide.ci95 - 0.05 * span)).abs() < 1e-9, "{lo}");
        assert!((hi - (wide.mean + wide.ci95 + 0.05 * span)).abs() < 1e-9, "{hi}");
        // A band inside the bounds is left as it is.
        let narrow: Curve = vec![(0, Summary::of(&[40.0, 60.0, 50.0]))];
        let s = narrow[0].1;
        let (lo, hi) = y_extent(&panel(PERCENT, narrow));
        assert!(
            (lo - (s.mean - s.ci95 - 0.1 * s.ci95)).abs() < 1e-9
                && (hi - (s.mean + s.ci95 + 0.1 * s.ci95)).abs() < 1e-9
        );
    }
}
