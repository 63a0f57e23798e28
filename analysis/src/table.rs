//! The markdown report of an experiment's results: the paper-format table, what the
//! numbers mean, and the paper's own numbers for comparison.

use std::fmt::Write as _;

use crate::paper::PENDULUM_TABLE1;
use crate::results::ExperimentResults;
use crate::stats::Summary;

fn list<T: std::fmt::Display>(values: &[T]) -> String {
    if values.is_empty() {
        return "–".to_string();
    }
    values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ")
}

fn range(values: &[usize]) -> String {
    match (values.first(), values.last()) {
        (Some(lo), Some(hi)) if lo == hi => lo.to_string(),
        (Some(lo), Some(hi)) => format!("{lo}–{hi}"),
        _ => "–".to_string(),
    }
}

impl ExperimentResults {
    /// The results as markdown: results.md.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        let name = self.dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let _ = writeln!(md, "# Results: {name}\n");
        match self.episode_seconds {
            Some(t) => {
                let _ = writeln!(md, "{}\n", crate::normalize::describe(t));
            }
            None => {
                let _ = writeln!(
                    md,
                    "Normalized return = 100 × return / (100 · T), the percentage of the episode spent upright (T from each run's episodes).\n"
                );
            }
        }
        let _ = writeln!(
            md,
            "Final performance: per seed and δt, the mean normalized return over the episodes of the run's last \
             evaluation; cells are mean ± 95 % confidence half-width over seeds (Student t, n − 1 degrees of \
             freedom; \"± –\" where only one seed). Average: each seed's mean over δt, then mean ± CI over seeds. \
             Reference columns are means over their episodes.\n"
        );
        self.write_table(&mut md);
        md.push('\n');
        self.write_details(&mut md);
        self.write_references(&mut md);
        write_paper_table(&mut md);
        md
    }

    fn write_table(&self, md: &mut String) {
        let mut header = vec!["δt".to_string()];
        header.extend(self.methods.iter().map(|m| m.display_name.clone()));
        header.extend(self.references.iter().map(|r| format!("{} (reference)", r.policy)));
        let _ = writeln!(md, "| {} |", header.join(" | "));
        let _ = writeln!(md, "|{}|", vec!["---"; header.len()].join("|"));
        for dt in &self.dts {
            let mut row = vec![dt.to_string()];
            row.extend(self.methods.iter().map(|m| m.at(*dt).map_or_else(|| "–".to_string(), |c| c.summary.format())));
            row.extend(self.references.iter().map(|r| {
                r.per_dt.iter().find(|(d, _)| d == dt).map_or_else(|| "–".to_string(), |(_, s)| s.format_mean())
            }));
            let _ = writeln!(md, "| {} |", row.join(" | "));
        }
        let mut row = vec!["Average".to_string()];
        row.extend(self.methods.iter().map(|m| m.average.format()));
        row.extend(
            self.references
                .iter()
                .map(|r| if r.average.is_nan() { "–".to_string() } else { format!("{:.1}", r.average) }),
        );
        let _ = writeln!(md, "| {} |", row.join(" | "));
    }

    fn write_details(&self, md: &mut String) {
        if self.methods.is_empty() {
            let _ = writeln!(md, "No complete runs to score.\n");
        }
        for m in &self.methods {
            let _ = writeln!(
                md,
                "- {}: {} seeds ({}); final evaluation at update step {}; eval episodes per final point: {}.",
                m.display_name,
                m.seeds.len(),
                list(&m.seeds),
                list(&m.final_steps),
                range(&m.eval_episodes)
            );
            if m.average.n < m.seeds.len() {
                let _ = writeln!(
                    md,
                    "  ({} of {} seeds lack a score at some δt and are left out of the average.)",
                    m.seeds.len() - m.average.n,
                    m.seeds.len()
                );
            }
        }
        let _ = writeln!(md, "- Updates per run: {}.", list(&self.updates));
        let _ = writeln!(md, "- Incomplete runs excluded: {}.", self.incomplete_runs);
        if self.unreadable_runs > 0 {
            let _ = writeln!(md, "- Runs with an unreadable unit.json excluded: {}.", self.unreadable_runs);
        }
        if self.malformed_lines > 0 {
            let _ = writeln!(md, "- Malformed metrics lines skipped: {}.", self.malformed_lines);
        }
        md.push('\n');
    }

    fn write_references(&self, md: &mut String) {
        if self.references.is_empty() {
            return;
        }
        let _ = writeln!(
            md,
            "Reference policies on the same scale (mean ± 95 % CI over episodes, episodes in brackets): behaviour = \
             the dataset's episodes, scripted = the noise-free swing-up controller, random = uniform random \
             torques. A swing-up from a random start takes about 1.7 s, so the scripted controller shows the \
             achievable ceiling.\n"
        );
        let _ = writeln!(md, "| policy | {} | Average |", list(&self.dts).replace(", ", " | "));
        let _ = writeln!(md, "|{}|", vec!["---"; self.dts.len() + 2].join("|"));
        for r in &self.references {
            let cells: Vec<String> = r.per_dt.iter().map(|(_, s)| format!("{} ({})", s.format(), s.n)).collect();
            let average = if r.average.is_nan() { "–".to_string() } else { format!("{:.1}", r.average) };
            let _ = writeln!(md, "| {} | {} | {} |", r.policy, cells.join(" | "), average);
        }
        md.push('\n');
    }
}

fn paper_cell((mean, ci): (f64, f64)) -> String {
    Summary { n: 5, mean, std: f64::NAN, ci95: ci }.format()
}

fn write_paper_table(md: &mut String) {
    let _ = writeln!(
        md,
        "The paper's Table 1 (pendulum; 5 seeds × 5 evaluation episodes, mean ± 95 % CI) for comparison:\n"
    );
    let _ = writeln!(md, "| δt | Naive mixing (paper) | Adaptive N-step (paper) |");
    let _ = writeln!(md, "|---|---|---|");
    for (dt, naive, adaptive) in PENDULUM_TABLE1 {
        let label = dt.map_or_else(|| "Average".to_string(), |d| d.to_string());
        let _ = writeln!(md, "| {label} | {} | {} |", paper_cell(naive), paper_cell(adaptive));
    }
}
