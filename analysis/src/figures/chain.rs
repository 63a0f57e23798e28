//! The gridworld figure: the chain's values after k sweeps, for the fine, coarse and fine
//! N-step agents, as rows of coloured cells with the value written inside.
//!
//! Rows are grouped by k so each group shows the three agents side by side at the same
//! amount of computation, which is the comparison of the paper's figures 2 and 4.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{FONT, render};
use crate::error::Result;
use crate::gridworld::{Agent, CELLS, GOAL_VALUE, values};

const LABEL_W: i32 = 300;
const CELL: i32 = 78;
const ROW_H: i32 = 44;
const GROUP_GAP: i32 = 18;
const TOP: i32 = 90;

/// White at 0 to blue at the goal's value.
fn cell_colour(v: f64) -> RGBColor {
    let t = (v / GOAL_VALUE).clamp(0.0, 1.0);
    let mix = |white: f64, full: f64| (white + t * (full - white)).round() as u8;
    RGBColor(mix(255.0, 33.0), mix(255.0, 102.0), mix(255.0, 172.0))
}

/// Four decimals without trailing zeros: 9, 8.1, 7.29, 5.9049.
fn trimmed(v: f64) -> String {
    let s = format!("{v:.4}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Draws the chain for sweeps `ks` and writes it to `path`.
pub(crate) fn draw_chain(path: &Path, ks: &[usize]) -> Result<()> {
    let agents = [Agent::fine(), Agent::coarse(), Agent::fine_n_step(2.0)];
    let rows = (ks.len() * agents.len()) as i32;
    let width = (LABEL_W + CELL * (CELLS as i32 + 1) + 20) as u32;
    let height = (TOP + rows * ROW_H + ks.len() as i32 * GROUP_GAP + 20) as u32;
    render(path, (width, height), |root| {
        let centre = Pos::new(HPos::Center, VPos::Center);
        let title = TextStyle::from((FONT, 24).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        root.draw(&Text::new(
            "Value propagation on a chain (goal = 10, γ = 0.9 per unit time), after k sweeps",
            (width as i32 / 2, 12),
            title,
        ))?;
        let header = TextStyle::from((FONT, 16).into_font()).pos(centre);
        for d in 0..=CELLS {
            let x = LABEL_W + CELL * d as i32 + CELL / 2;
            let text = if d == 0 { "goal".to_string() } else { format!("d = {d}") };
            root.draw(&Text::new(text, (x, TOP - 22), header.clone()))?;
        }
        let label = TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Right, VPos::Center));
        let value_text = TextStyle::from((FONT, 15).into_font()).pos(centre);
        let mut y = TOP;
        for k in ks {
            for agent in &agents {
                let v = values(agent, *k);
                root.draw(&Text::new(
                    format!("{}, k = {k}", agent.name),
                    (LABEL_W - 10, y + ROW_H / 2),
                    label.clone(),
                ))?;
                for (d, value) in std::iter::once(GOAL_VALUE).chain(v).enumerate() {
                    let x = LABEL_W + CELL * d as i32;
                    root.draw(&Rectangle::new([(x, y), (x + CELL, y + ROW_H)], cell_colour(value).filled()))?;
                    root.draw(&Rectangle::new([(x, y), (x + CELL, y + ROW_H)], BLACK.stroke_width(1)))?;
                    let colour = if value > 0.6 * GOAL_VALUE { WHITE } else { BLACK };
                    let text = trimmed(value);
                    root.draw(&Text::new(text, (x + CELL / 2, y + ROW_H / 2), value_text.clone().color(&colour)))?;
                }
                y += ROW_H;
            }
            y += GROUP_GAP;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_print_without_trailing_zeros() {
        assert_eq!(trimmed(9.0), "9");
        assert_eq!(trimmed(0.0), "0");
        assert_eq!(trimmed(5.31441), "5.3144");
        assert_eq!(trimmed(7.29), "7.29");
    }
}
