//! An experiment directory read into memory: the reference returns and every unit's run.
//!
//! ```text
//! <exp>/reference.json          optional reference-policy returns
//! <exp>/runs/<unit>/unit.json   method, seed, δt filter, length, complete flag
//! <exp>/runs/<unit>/*.jsonl     the unit's metrics (see [`crate::run`])
//! ```
//!
//! A unit whose `unit.json` cannot be read is skipped with a warning and counted, not an
//! error: a running experiment may be writing one while it is being plotted.

use std::path::{Path, PathBuf};

use stride_records::experiment_records::TaskScore;
use tracing::warn;

use crate::dt::{Dt, sort_coarse_first};
use crate::error::{AnalysisError, Result};
use crate::method;
use crate::reference::Reference;
use crate::run::{RunData, load_run};
use crate::unit::{self, UNIT_FILE, UnitSpec};

/// Folder of an experiment that holds one sub-folder per unit.
pub const RUNS_DIR: &str = "runs";

/// One unit of an experiment: its description and its metrics.
#[derive(Debug, Clone)]
pub struct Unit {
    /// The unit's folder name under `runs/`.
    pub name: String,
    /// Its `unit.json`.
    pub spec: UnitSpec,
    /// Its metrics.
    pub data: RunData,
}

impl Unit {
    /// The δts this unit contributes scores for: only its `dt_filter` if it has one (an
    /// individually trained unit speaks for its own δt only), else every δt it evaluated.
    pub fn scored_dts(&self) -> Vec<Dt> {
        match self.spec.dt_filter {
            Some(dt) => vec![Dt::new(dt)],
            None => self.data.evals.keys().copied().collect(),
        }
    }
}

/// A whole experiment.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The experiment directory.
    pub dir: PathBuf,
    /// `reference.json`, if present.
    pub reference: Option<Reference>,
    /// Every readable unit, complete or not, sorted by method, seed, δt filter, name.
    pub units: Vec<Unit>,
    /// Units whose `unit.json` could not be read.
    pub unreadable_units: usize,
    /// How the task is scored, settled once at load (see [`Experiment::score`]).
    score: TaskScore,
}

/// True if `dir` has `runs/*/unit.json`.
pub fn is_experiment_dir(dir: &Path) -> bool {
    unit_dirs(dir).is_ok_and(|dirs| !dirs.is_empty())
}

fn unit_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let runs = dir.join(RUNS_DIR);
    let entries = std::fs::read_dir(&runs).map_err(|e| AnalysisError::io("reading", &runs, e))?;
    let mut dirs: Vec<PathBuf> =
        entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.join(UNIT_FILE).is_file()).collect();
    dirs.sort();
    Ok(dirs)
}

/// See [`Experiment::score`]; computed once, since every scored point asks.
fn settled_score(units: &[Unit], reference: Option<&Reference>) -> TaskScore {
    units
        .iter()
        .find_map(|u| u.spec.score)
        .or_else(|| reference.and_then(|r| r.score))
        .unwrap_or_else(|| crate::run::inferred_score(units.iter().flat_map(|u| u.data.evals.values().flatten())))
}

/// Reads an experiment directory.
pub fn load_experiment(dir: &Path) -> Result<Experiment> {
    let dirs = unit_dirs(dir).map_err(|_| AnalysisError::NotAnalysable(dir.to_path_buf()))?;
    if dirs.is_empty() {
        return Err(AnalysisError::NotAnalysable(dir.to_path_buf()));
    }
    let reference = Reference::load(dir)?;
    if reference.is_none() {
        warn!(dir = %dir.display(), "no reference.json: reference policies left out of the table");
    }
    let mut units = Vec::new();
    let mut unreadable_units = 0;
    for unit_dir in dirs {
        let name = unit_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let spec = match unit::load(&unit_dir) {
            Ok(spec) => spec,
            Err(error) => {
                warn!(unit = %name, %error, "skipping unit with unreadable unit.json");
                unreadable_units += 1;
                continue;
            }
        };
        // 0: an older unit.json without it.
        let data = load_run(&unit_dir, Some(spec.eval_every).filter(|&e| e > 0))?;
        units.push(Unit { name, spec, data });
    }
    units.sort_by(|a, b| {
        let key = |u: &Unit| (method::sort_key(&u.spec.method), u.spec.seed, u.spec.dt_filter.map(Dt::new));
        key(a).cmp(&key(b)).then_with(|| a.name.cmp(&b.name))
    });
    let score = settled_score(&units, reference.as_ref());
    Ok(Experiment { dir: dir.to_path_buf(), reference, units, unreadable_units, score })
}

impl Experiment {
    /// Episode length T for normalizing `unit`'s returns: its own, else the reference's,
    /// else `fallback` (the length seen in the episodes).
    pub fn episode_seconds(&self, unit: &Unit, fallback: Option<f64>) -> Option<f64> {
        unit.spec.episode_seconds.or_else(|| self.reference.as_ref().and_then(|r| r.episode_seconds)).or(fallback)
    }

    /// How the task is scored: as its units (or else its reference file) say, else
    /// inferred from the first evaluation (max success where it has a success signal).
    pub fn score(&self) -> TaskScore {
        self.score
    }

    /// Every δt of the experiment, coarse first: the reference's, the units' evaluation
    /// δts and any δt found in their data.
    pub fn dts(&self) -> Vec<Dt> {
        let mut dts: Vec<Dt> = self.reference.iter().flat_map(|r| r.dts.iter().copied()).collect();
        for unit in &self.units {
            dts.extend(unit.spec.eval_dts.iter().map(|dt| Dt::new(*dt)));
            dts.extend(unit.scored_dts());
        }
        sort_coarse_first(&mut dts);
        dts
    }

    /// The methods present, in table order.
    pub fn methods(&self) -> Vec<String> {
        let mut methods: Vec<String> = self.units.iter().map(|u| u.spec.method.clone()).collect();
        methods.sort_by_key(|m| method::sort_key(m));
        methods.dedup();
        methods
    }

    /// The units of `method`, complete or not.
    pub fn units_of<'a>(&'a self, method: &'a str) -> impl Iterator<Item = &'a Unit> + 'a {
        self.units.iter().filter(move |u| u.spec.method == method)
    }
}
