//! The grid of an experiment: one unit per learner to train.
//!
//! A unit is (method, seed) for the mixing methods and (individual, seed, δt)
//! for individual training; each has its own directory under `runs/`, whose
//! `unit.json` says whether it finished, so a rerun skips finished units.
//!
//! # Layout
//! - [`Unit`] — one learner with its evaluators.
//! - [`units`] — the grid of a spec.
//! - [`UnitRecord`] (owned by `stride_proto::experiment_records`), [`UnitFile`] — `unit.json` read and written.

use std::path::{Path, PathBuf};

use crate::experiment::spec::{ExperimentSpec, Method};

/// One learner with its evaluators.
#[derive(Debug, Clone, PartialEq)]
pub struct Unit {
    /// How it trains.
    pub method: Method,
    /// Learner seed.
    pub seed: u64,
    /// Individual training: the one δt it trains on.
    pub dt_filter: Option<f64>,
    /// δts its policy is evaluated at.
    pub eval_dts: Vec<f64>,
}

impl Unit {
    /// Directory name under `runs/`, e.g. `adaptive-s0` or `individual-s1-dt0.005`.
    pub fn name(&self) -> String {
        match self.dt_filter {
            Some(dt) => format!("{}-s{}-dt{dt}", self.method.name(), self.seed),
            None => format!("{}-s{}", self.method.name(), self.seed),
        }
    }

    /// `<experiment>/runs/<name>`.
    pub fn dir(&self, experiment: &Path) -> PathBuf {
        experiment.join("runs").join(self.name())
    }
}

/// Every unit of `spec`, seed-major so that a partial grid has every method.
pub fn units(spec: &ExperimentSpec) -> Vec<Unit> {
    let dts = spec.dts();
    let mut out = Vec::new();
    let most = spec.methods.iter().map(|&m| spec.seeds_of(m)).max().unwrap_or(0);
    for seed in 0..most {
        for &method in spec.methods.iter().filter(|&&m| seed < spec.seeds_of(m)) {
            if method == Method::Individual {
                for &dt in &dts {
                    out.push(Unit { method, seed, dt_filter: Some(dt), eval_dts: vec![dt] });
                }
            } else {
                out.push(Unit { method, seed, dt_filter: None, eval_dts: dts.clone() });
            }
        }
    }
    out
}

use stride_proto::experiment_records::UNIT_FILE;
pub use stride_proto::experiment_records::UnitRecord;

/// Reading and writing [`UnitRecord`]s in a unit's directory.
pub trait UnitFile: Sized {
    /// Reads `dir/unit.json`; `None` if missing or unreadable.
    fn read(dir: &Path) -> Option<Self>;
    /// Writes `dir/unit.json` (atomically: a crash never leaves half a file).
    fn write(&self, dir: &Path) -> anyhow::Result<()>;
}

impl UnitFile for UnitRecord {
    fn read(dir: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(dir.join(UNIT_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }

    fn write(&self, dir: &Path) -> anyhow::Result<()> {
        let tmp = dir.join(format!("{UNIT_FILE}.tmp"));
        std::fs::write(&tmp, serde_json::to_string_pretty(self)?)?;
        std::fs::rename(&tmp, dir.join(UNIT_FILE))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn individual_training_is_one_unit_per_dt() {
        let spec = ExperimentSpec::load("pendulum-scripted").expect("pendulum-scripted");
        let grid = units(&spec);
        // 5 seeds × (3 mixing methods + 3 individual learners).
        assert_eq!(grid.len(), 30);
        let individual: Vec<_> = grid.iter().filter(|u| u.method == Method::Individual && u.seed == 0).collect();
        assert_eq!(individual.len(), 3);
        assert!(individual.iter().all(|u| u.eval_dts == vec![u.dt_filter.expect("dt")]));
        assert_eq!(individual[2].name(), "individual-s0-dt0.005");
        let names: std::collections::HashSet<_> = grid.iter().map(Unit::name).collect();
        assert_eq!(names.len(), grid.len(), "unit directories are distinct");
    }

    #[test]
    fn seeds_by_method_sets_each_methods_seeds() {
        let mut spec = ExperimentSpec::load("pendulum-scripted").expect("pendulum-scripted");
        spec.methods.push(Method::Bc);
        spec.seeds_by_method = [(Method::MaxN, 3), (Method::Individual, 3), (Method::Bc, 2)].into();
        spec.validate().expect("valid");
        let grid = units(&spec);
        let count = |m: Method| grid.iter().filter(|u| u.method == m).count();
        assert_eq!(
            [
                count(Method::Naive),
                count(Method::Adaptive),
                count(Method::MaxN),
                count(Method::Individual),
                count(Method::Bc)
            ],
            [5, 5, 3, 9, 2]
        );
        assert_eq!(grid[0].method, Method::Naive, "seed-major: seed 0 of every method first");
        spec.seeds_by_method.insert(Method::Naive, 0);
        let message = spec.validate().expect_err("0 seeds").to_string();
        assert!(message.contains("seeds_by_method.naive: must be > 0"), "{message}");
    }
}
