//! The markdown report of an experiment's results: the paper-format table, what the
//! numbers mean, and the paper's own numbers for comparison.

use std::fmt::Write as _;

use stride_records::experiment_records::TaskScore;

use crate::paper::{DOOR_OPEN_TABLE1, KITCHEN_TABLE1, PENDULUM_TABLE1};
use crate::results::{ExperimentResults, LAST_EVALUATIONS, MethodResults, ScoreTable};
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
        match (self.score, self.episode_seconds) {
            (TaskScore::MaxSuccess, _) => {
                let _ = writeln!(
                    md,
                    "Score = max success: the percentage of evaluation episodes in which the task succeeded at \
                     some step (Meta-World's `info[\"success\"]`), the paper's door-open metric.\n"
                );
            }
            (TaskScore::SubTasks(n), _) => {
                let _ = writeln!(
                    md,
                    "Score = 100 × return / {n}: the percentage of the episode's {n} sub-tasks completed (reward 1 \
                     per completed sub-task), the paper's kitchen metric (D4RL's normalized kitchen score).\n"
                );
            }
            (_, Some(t)) => {
                let _ = writeln!(md, "{}\n", crate::normalize::describe(t));
            }
            (_, None) => {
                let _ = writeln!(
                    md,
                    "Normalized return = 100 × return / (100 · T), the percentage of the episode spent upright (T from each run's episodes).\n"
                );
            }
        }
        let _ = writeln!(
            md,
            "Final performance: per seed and δt, the mean {} over the episodes of the run's last \
             evaluation; cells are mean ± 95 % confidence half-width over seeds (Student t, n − 1 degrees of \
             freedom; \"± –\" where only one seed). Average: each seed's mean over δt, then mean ± CI over seeds. \
             Reference columns are means over their episodes.\n",
            self.score
        );
        self.write_table(&mut md);
        md.push('\n');
        self.write_details(&mut md);
        self.write_end_of_training(&mut md);
        self.write_over_training(&mut md);
        self.write_orderings(&mut md);
        self.write_references(&mut md);
        write_paper_table(&mut md, self.score);
        md
    }

    /// The paper's claim is an ordering (adaptive N-step above the other
    /// methods), so say per row whether it holds here and whether the 95 %
    /// intervals separate.
    fn write_orderings(&self, md: &mut String) {
        let others: Vec<&str> = self.methods.iter().map(|m| m.method.as_str()).filter(|m| *m != "adaptive").collect();
        let comparisons: Vec<_> = others.iter().filter_map(|w| self.compare("adaptive", w)).collect();
        if comparisons.is_empty() {
            return;
        }
        let _ = writeln!(
            md,
            "Ordering (the paper's claim: adaptive N-step above the others). \"yes\" = higher mean here, \
             \"yes, separated\" = and the 95 % intervals do not overlap. In brackets the paired difference \
             adaptive − other over seeds (seed k of every method uses the same seed and the same evaluation start \
             states), mean ± 95 % CI; an interval above 0 means adaptive is better in a paired test:\n"
        );
        let mut header = String::from("| adaptive vs |");
        let mut rule = String::from("|---|");
        for dt in &self.dts {
            header.push_str(&format!(" {dt} |"));
            rule.push_str("---|");
        }
        header.push_str(" Average |");
        rule.push_str("---|");
        let _ = writeln!(md, "{header}\n{rule}");
        for c in comparisons {
            let cells: Vec<String> = c
                .rows
                .iter()
                .map(|r| {
                    let verdict = match (r.holds, r.separated) {
                        (true, true) => "yes, separated",
                        (true, false) => "yes",
                        (false, _) if r.better_mean.is_nan() || r.worse_mean.is_nan() => "–",
                        (false, _) => "no",
                    };
                    let d = &r.paired_difference;
                    if d.n == 0 || d.mean.is_nan() {
                        verdict.to_string()
                    } else if d.ci95.is_nan() {
                        format!("{verdict} ({:+.1})", d.mean)
                    } else {
                        format!("{verdict} ({:+.1} ± {:.1})", d.mean, d.ci95)
                    }
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", crate::method::display_name(&c.worse), cells.join(" | "));
        }
        md.push('\n');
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

    /// One point of a policy that flickers between versions (CQL's on door-open)
    /// makes a final score of 0 or 100 by luck, so the paper's end-of-training
    /// mean over the last points is shown beside it.
    fn write_end_of_training(&self, md: &mut String) {
        let intro = format!(
            "End of training: per seed and δt, the mean {} over the last {LAST_EVALUATIONS} evaluation points \
             (the paper's \"5 evaluations from each run\"; fewer where a run has fewer); mean ± 95 % CI over seeds:",
            self.score
        );
        self.write_score_table(md, &intro, |m| &m.end_of_training);
    }

    /// Final scores hide how fast a method gets there (the paper's figure 7
    /// argument for adaptive over max-N), so the mean over training is shown too.
    fn write_over_training(&self, md: &mut String) {
        let intro = format!(
            "Learning speed: per seed and δt, the mean {} over every evaluation point of training \
             (the area under the curves of figure 7 divided by their length); mean ± 95 % CI over seeds:",
            self.score
        );
        self.write_score_table(md, &intro, |m| &m.over_training);
    }

    /// A table of one kind of score, one column per method, after `intro`.
    fn write_score_table(&self, md: &mut String, intro: &str, table: impl Fn(&MethodResults) -> &ScoreTable) {
        if self.methods.is_empty() {
            return;
        }
        let _ = writeln!(md, "{intro}\n");
        let mut header = vec!["δt".to_string()];
        header.extend(self.methods.iter().map(|m| m.display_name.clone()));
        let _ = writeln!(md, "| {} |", header.join(" | "));
        let _ = writeln!(md, "|{}|", vec!["---"; header.len()].join("|"));
        for dt in &self.dts {
            let mut row = vec![dt.to_string()];
            row.extend(self.methods.iter().map(|m| {
                table(m).per_dt.iter().find(|c| c.dt == *dt).map_or_else(|| "–".to_string(), |c| c.summary.format())
            }));
            let _ = writeln!(md, "| {} |", row.join(" | "));
        }
        let mut row = vec!["Average".to_string()];
        row.extend(self.methods.iter().map(|m| table(m).average.format()));
        let _ = writeln!(md, "| {} |\n", row.join(" | "));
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
        if !self.missing_evaluations.is_empty() {
            let _ = writeln!(
                md,
                "- Runs with fewer evaluation points than scheduled (an evaluator missed versions; their final \
                 score stands, their learning speed averages fewer points): {}.",
                self.missing_evaluations.join("; ")
            );
        }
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
        let what = match self.score {
            TaskScore::MaxSuccess => {
                "behaviour = the dataset's episodes (the collection actors' own episode lines), scripted = Meta-World's \
                 scripted door-open policy without noise, random = uniform random actions."
            }
            TaskScore::SubTasks(_) => {
                "behaviour = the dataset's episodes, scripted = stride's FrankaKitchen script without noise, random = \
                 uniform random actions."
            }
            TaskScore::NormalizedReturn => {
                "behaviour = the dataset's episodes, scripted = the noise-free swing-up controller, random = uniform \
                 random torques. A swing-up from a random start takes about 1.7 s, so the scripted controller shows \
                 the achievable ceiling."
            }
        };
        let _ = writeln!(
            md,
            "Reference policies on the same scale (mean ± 95 % CI over episodes, episodes in brackets): {what}\n"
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

fn write_paper_table(md: &mut String, score: TaskScore) {
    let (task, first, rows): (&str, &str, &[crate::paper::PaperRow]) = match score {
        TaskScore::MaxSuccess => ("door-open, max success %", "frame skip", &DOOR_OPEN_TABLE1),
        TaskScore::SubTasks(_) => ("kitchen-complete, % of the 4 sub-tasks", "frame skip", &KITCHEN_TABLE1),
        TaskScore::NormalizedReturn => ("pendulum", "δt", &PENDULUM_TABLE1),
    };
    let _ =
        writeln!(md, "The paper's Table 1 ({task}; 5 seeds × 5 evaluation episodes, mean ± 95 % CI) for comparison:\n");
    let _ = writeln!(md, "| {first} | Naive mixing (paper) | Adaptive N-step (paper) |");
    let _ = writeln!(md, "|---|---|---|");
    for &(dt, naive, adaptive) in rows {
        let label = dt.map_or_else(|| "Average".to_string(), |d| d.to_string());
        let _ = writeln!(md, "| {label} | {} | {} |", paper_cell(naive), paper_cell(adaptive));
    }
}
