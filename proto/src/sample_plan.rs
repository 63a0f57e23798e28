//! The sampling plan: a `SampleRequest` checked, and resolved against table
//! summaries into the tables it draws from, each table's n draw, γ_δt and
//! share of the batch.
//!
//! The plan needs nothing but each table's key, size and widths
//! ([`PlanTable`]), so the replay (over its store, for every batch) and a
//! learner over several replay shards (over the tables of all of them, merged
//! from their `Info`) resolve it with this one code: a sharded replay samples
//! what one replay holding every table would.
//!
//! Request validation names the offending field (`INVALID_ARGUMENT`), so a
//! learner misconfiguration is fixed from the error alone. Unset enum fields take
//! the paper's defaults; values outside the enums are refused.
//!
//! # Layout
//! - [`SampleLimits`] — server-side bounds (max batch, max n, min size), also
//!   reported in `ReplayInfo.limits`.
//! - [`SampleSpec`] — the request with defaults applied and values checked.
//! - [`PlanTable`], [`TableSummary`] — what the plan reads of a table.
//! - [`SamplePlan`], [`TablePlan`] — selected tables, each one's n draw, γ_δt
//!   and share, and the resolved N, finest δt and discount references.

use crate::ServiceError;
use crate::horizon::{HorizonRule, Rounding, StepsDraw, per_step_gamma};
use crate::pb::{self, DiscountScaling, Mix};
use crate::table_key::TableKey;

/// Server-side bounds applied to every request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleLimits {
    /// Largest batch.
    pub max_batch_size: u32,
    /// Largest n any row may draw.
    pub max_n: u32,
    /// Transitions a table needs before it is sampled.
    pub min_size: u64,
}

impl From<SampleLimits> for pb::SampleLimits {
    fn from(limits: SampleLimits) -> Self {
        Self { max_batch_size: limits.max_batch_size, max_n: limits.max_n, min_size: limits.min_size }
    }
}

impl SampleLimits {
    /// The limits a replay reported; `None` from a replay too old to report them.
    pub fn from_wire(limits: Option<&pb::SampleLimits>) -> Option<Self> {
        limits.map(|l| Self { max_batch_size: l.max_batch_size, max_n: l.max_n, min_size: l.min_size })
    }
}

/// How rows are split across tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MixRule {
    /// B / k rows per table.
    EqualPerDt,
    /// Rows in proportion to transitions.
    Proportional,
}

/// A checked request.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleSpec {
    /// Rows per batch.
    pub batch_size: usize,
    /// Horizon rule.
    pub mode: crate::SampleMode,
    /// n of `fixed` (checked: 1 ..= the server's window limit); 0 otherwise.
    pub fixed_n: u32,
    /// N in seconds; `None` means the largest selected δt.
    pub horizon_seconds: Option<f64>,
    /// Rounding of fractional n.
    pub rounding: Rounding,
    /// γ per step of the coarsest table.
    pub gamma: f64,
    /// γ^(δt / max δt) when true, γ per step when false.
    pub per_dt_discount: bool,
    /// Row split.
    pub mix: MixRule,
    /// δt filter (empty: all).
    pub dt_filter: Vec<f64>,
    /// Env filter.
    pub env_id: Option<String>,
    /// Seed of the draws.
    pub seed: Option<u64>,
    /// Batches in flight for streams (`None`: server default).
    pub prefetch: Option<u32>,
    /// The δt `gamma` is per step of (`None`: the environment's coarsest table here).
    pub reference_dt: Option<f64>,
    /// Max-N's finest δt (`None`: the finest selected table here).
    pub finest_dt: Option<f64>,
}

impl SampleSpec {
    /// Checks a request against the limits and applies defaults.
    pub fn from_request(req: &pb::SampleRequest, limits: &SampleLimits) -> Result<Self, ServiceError> {
        if req.batch_size == 0 {
            return Err(ServiceError::invalid("batch_size", "must be > 0"));
        }
        if req.batch_size > limits.max_batch_size {
            return Err(ServiceError::invalid(
                "batch_size",
                format!("{} is above the server's maximum {}", req.batch_size, limits.max_batch_size),
            ));
        }
        let mode = crate::SampleMode::from_wire(req.mode)
            .ok_or_else(|| ServiceError::invalid("mode", format!("unknown sample mode {}", req.mode)))?;
        let fixed_n = match mode {
            crate::SampleMode::Fixed => {
                if req.fixed_n == 0 {
                    return Err(ServiceError::invalid("fixed_n", "SAMPLE_MODE_FIXED needs fixed_n >= 1"));
                }
                if req.fixed_n > limits.max_n {
                    return Err(ServiceError::invalid(
                        "fixed_n",
                        format!("{} is beyond the window limit {}", req.fixed_n, limits.max_n),
                    ));
                }
                req.fixed_n
            }
            _ => 0,
        };
        let rounding = match pb::Rounding::try_from(req.rounding) {
            Ok(pb::Rounding::Unspecified | pb::Rounding::Bernoulli) => Rounding::Bernoulli,
            Ok(pb::Rounding::Floor) => Rounding::Floor,
            Err(_) => {
                return Err(ServiceError::invalid("rounding", format!("unknown rounding {}", req.rounding)));
            }
        };
        let per_dt_discount = match DiscountScaling::try_from(req.discount_scaling) {
            Ok(DiscountScaling::Unspecified | DiscountScaling::PerDt) => true,
            Ok(DiscountScaling::Constant) => false,
            Err(_) => {
                return Err(ServiceError::invalid(
                    "discount_scaling",
                    format!("unknown discount scaling {}", req.discount_scaling),
                ));
            }
        };
        let mix = match Mix::try_from(req.mix) {
            Ok(Mix::Unspecified | Mix::EqualPerDt) => MixRule::EqualPerDt,
            Ok(Mix::Proportional) => MixRule::Proportional,
            Err(_) => {
                return Err(ServiceError::invalid("mix", format!("unknown mix {}", req.mix)));
            }
        };
        if !req.horizon_seconds.is_finite() || req.horizon_seconds < 0.0 {
            return Err(ServiceError::invalid("horizon_seconds", "must be finite and >= 0 (0: largest δt)"));
        }
        let gamma = if req.gamma == 0.0 { 0.99 } else { req.gamma };
        if !gamma.is_finite() || gamma <= 0.0 || gamma > 1.0 {
            return Err(ServiceError::invalid("gamma", format!("{} is not in (0, 1]", req.gamma)));
        }
        for (field, value) in [("reference_dt", req.reference_dt), ("finest_dt", req.finest_dt)] {
            if !value.is_finite() || value < 0.0 {
                return Err(ServiceError::invalid(field, "must be finite and >= 0 (0: from this replay's tables)"));
            }
        }
        if let Some(bad) = req.dt_filter.iter().find(|dt| !dt.is_finite() || **dt <= 0.0) {
            return Err(ServiceError::invalid("dt_filter", format!("{bad} is not a time step > 0")));
        }
        Ok(Self {
            batch_size: req.batch_size as usize,
            mode,
            fixed_n,
            horizon_seconds: (req.horizon_seconds > 0.0).then_some(req.horizon_seconds),
            rounding,
            gamma,
            per_dt_discount,
            mix,
            dt_filter: req.dt_filter.clone(),
            env_id: (!req.env_id.is_empty()).then(|| req.env_id.clone()),
            seed: req.seed,
            prefetch: (req.prefetch > 0).then_some(req.prefetch),
            reference_dt: (req.reference_dt > 0.0).then_some(req.reference_dt),
            finest_dt: (req.finest_dt > 0.0).then_some(req.finest_dt),
        })
    }
}

/// What the plan reads of a table.
pub trait PlanTable {
    /// Its environment and δt.
    fn key(&self) -> &TableKey;
    /// Transitions that can start a row.
    fn transitions(&self) -> u64;
    /// Observation and action widths.
    fn dims(&self) -> (usize, usize);
    /// Whether the table takes part in the mix at this minimum size.
    fn ready(&self, min_size: u64) -> bool {
        self.transitions() >= min_size
    }
}

/// A table as a replay's `Info` reports it, or several shards' reports of one
/// table merged.
#[derive(Debug, Clone, PartialEq)]
pub struct TableSummary {
    /// Environment and δt.
    pub key: TableKey,
    /// Transitions that can start a row.
    pub transitions: u64,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
}

impl From<&pb::TableInfo> for TableSummary {
    fn from(info: &pb::TableInfo) -> Self {
        Self {
            key: TableKey::new(&info.env_id, info.dt),
            transitions: info.transitions,
            obs_dim: info.obs_dim as usize,
            act_dim: info.act_dim as usize,
        }
    }
}

impl PlanTable for TableSummary {
    fn key(&self) -> &TableKey {
        &self.key
    }

    fn transitions(&self) -> u64 {
        self.transitions
    }

    fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }
}

/// One selected table with its share of the batch.
#[derive(Debug, Clone, PartialEq)]
pub struct TablePlan {
    /// Index into the tables the plan was made from.
    pub table: usize,
    /// The table's n draw.
    pub steps: StepsDraw,
    /// γ_δt of the table.
    pub gamma: f64,
    /// The δt `gamma` of the request is per step of: the request's, or the
    /// coarsest table of this table's environment.
    pub reference_dt: f64,
    /// Expected fraction of each batch drawn from this table; the shares of a
    /// plan sum to 1.
    pub share: f64,
}

/// A spec resolved against the current tables.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplePlan {
    /// Selected tables.
    pub tables: Vec<TablePlan>,
    /// Row split.
    pub mix: MixRule,
    /// Rows.
    pub batch_size: usize,
    /// Resolved horizon N, seconds.
    pub horizon_seconds: f64,
    /// Max-N's finest δt: the request's, or the finest matching table.
    pub finest_dt: f64,
    /// Tables the request matches that are below the minimum size: left out
    /// of the mix until they reach it (indices, as `TablePlan::table`).
    pub waiting: Vec<usize>,
}

/// Why a spec cannot be planned now.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanError {
    /// The request can never succeed as written.
    Invalid(ServiceError),
    /// Tables exist but are below the minimum size; waiting may help.
    TooSmall(String),
}

impl std::fmt::Display for PlanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Invalid(e) => write!(f, "{e}"),
            Self::TooSmall(why) => write!(f, "{why}"),
        }
    }
}

impl SampleSpec {
    /// Selects tables and fixes each table's n, γ_δt and share.
    pub fn plan<T: PlanTable>(&self, tables: &[T], limits: &SampleLimits) -> Result<SamplePlan, PlanError> {
        // A table that holds no transition (all evicted) takes no part in a
        // request that does not name it: it neither sets N nor fails the dims check.
        let selected: Vec<usize> = (0..tables.len())
            .filter(|&i| {
                let key = tables[i].key();
                let named = self.dt_filter.iter().any(|&dt| crate::dt::Dt::new(dt) == key.dt);
                self.env_id.as_ref().is_none_or(|env| &key.env_id == env)
                    && (named || (self.dt_filter.is_empty() && tables[i].transitions() > 0))
            })
            .collect();
        if selected.is_empty() {
            let of_env = tables.iter().any(|t| self.env_id.as_ref().is_none_or(|env| &t.key().env_id == env));
            if tables.is_empty() || (self.dt_filter.is_empty() && of_env) {
                return Err(PlanError::TooSmall("no data yet: the replay holds no transition".into()));
            }
            let have: Vec<String> = tables.iter().map(|t| t.key().topic()).collect();
            let field = if self.dt_filter.is_empty() { "env_id" } else { "dt_filter" };
            return Err(PlanError::Invalid(ServiceError::invalid(
                field,
                format!("matches no table; tables are {}", have.join(", ")),
            )));
        }
        let first = &tables[selected[0]];
        if let Some(&odd) = selected.iter().find(|&&i| tables[i].dims() != first.dims()) {
            return Err(PlanError::Invalid(ServiceError::invalid(
                "env_id",
                format!(
                    "selected tables {} and {} have different dims; select one environment",
                    first.key().topic(),
                    tables[odd].key().topic()
                ),
            )));
        }
        // Tables below the minimum size: a request that names its tables
        // (`dt_filter`) waits for all of them; otherwise they are left out of
        // the mix until they reach it, so a new or tiny table never holds up
        // batches from the others.
        let min_size = limits.min_size.max(1);
        let describe =
            |&i: &usize| format!("{} has {} of {min_size}", tables[i].key().topic(), tables[i].transitions());
        let (ready, small): (Vec<usize>, Vec<usize>) = selected.iter().partition(|&&i| tables[i].ready(min_size));
        if !small.is_empty() && (!self.dt_filter.is_empty() || ready.is_empty()) {
            let small: Vec<String> = small.iter().map(describe).collect();
            return Err(PlanError::TooSmall(format!("tables below the minimum size: {}", small.join(", "))));
        }
        // N and the finest δt come from every matching table, small ones
        // too, so a row's n does not change when a table joins the mix.
        let dts = selected.iter().map(|&i| tables[i].key().dt_seconds());
        let (selected, waiting) = (ready, small);
        let max_dt = dts.clone().fold(f64::MIN, f64::max);
        let finest_dt = self.finest_dt.unwrap_or_else(|| dts.fold(f64::MAX, f64::min));
        let horizon_seconds = self.horizon_seconds.unwrap_or(max_dt);
        let rule = match self.mode {
            crate::SampleMode::OneStep => HorizonRule::OneStep,
            crate::SampleMode::Adaptive => HorizonRule::Adaptive { horizon_seconds },
            crate::SampleMode::MaxN => HorizonRule::MaxN { horizon_seconds, min_dt: finest_dt },
            crate::SampleMode::Fixed => HorizonRule::Fixed(self.fixed_n),
        };
        let ready_transitions: u64 = selected.iter().map(|&i| tables[i].transitions()).sum();
        let mut plans = Vec::with_capacity(selected.len());
        for &i in &selected {
            let key = tables[i].key();
            let steps = StepsDraw::new(rule, key.dt_seconds(), self.rounding);
            if steps.max() > limits.max_n {
                return Err(PlanError::Invalid(ServiceError::invalid(
                    "horizon_seconds",
                    format!(
                        "N = {horizon_seconds} s needs n = {} at δt {} , beyond the window limit {}",
                        steps.max(),
                        key.dt,
                        limits.max_n
                    ),
                )));
            }
            // γ per second is fixed by the coarsest table of the environment in the
            // whole replay, so a δt filter (individual training) keeps the same γ_δt.
            let reference_dt = self.reference_dt.unwrap_or_else(|| {
                tables
                    .iter()
                    .filter(|t| t.key().env_id == key.env_id)
                    .map(|t| t.key().dt_seconds())
                    .fold(f64::MIN, f64::max)
            });
            let gamma = per_step_gamma(self.gamma, key.dt_seconds(), reference_dt, self.per_dt_discount);
            let share = match self.mix {
                MixRule::EqualPerDt => 1.0 / selected.len() as f64,
                MixRule::Proportional => tables[i].transitions() as f64 / ready_transitions as f64,
            };
            plans.push(TablePlan { table: i, steps, gamma, reference_dt, share });
        }
        Ok(SamplePlan {
            tables: plans,
            mix: self.mix,
            batch_size: self.batch_size,
            horizon_seconds,
            finest_dt,
            waiting,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pendulum table at `dt` holding `transitions`.
    fn table(dt: f64, transitions: u64) -> TableSummary {
        TableSummary { key: TableKey::new("pendulum", dt), transitions, obs_dim: 3, act_dim: 1 }
    }

    fn spec(dt_filter: Vec<f64>) -> SampleSpec {
        let request = pb::SampleRequest { batch_size: 64, dt_filter, ..pb::SampleRequest::default() };
        SampleSpec::from_request(&request, &LIMITS).expect("valid request")
    }

    const LIMITS: SampleLimits = SampleLimits { max_batch_size: 1024, max_n: 256, min_size: 100 };

    #[test]
    fn a_table_below_the_minimum_size_is_left_out_unless_named() {
        let tables = [table(0.01, 200), table(0.02, 5)];
        // The default mix serves the table that is ready, with N from both.
        let plan = spec(Vec::new()).plan(&tables, &LIMITS).expect("the 0.01 table is ready");
        assert_eq!(plan.tables.iter().map(|t| (t.table, t.share)).collect::<Vec<_>>(), vec![(0, 1.0)]);
        assert_eq!(plan.waiting, vec![1]);
        assert_eq!(plan.horizon_seconds, 0.02);
        // Named explicitly, the small table is waited for.
        assert!(
            matches!(spec(vec![0.02]).plan(&tables, &LIMITS), Err(PlanError::TooSmall(why)) if why.contains("dt_0.02"))
        );
        // Nothing ready at all: wait.
        assert!(matches!(spec(Vec::new()).plan(&[table(0.01, 5)], &LIMITS), Err(PlanError::TooSmall(_))));
    }

    #[test]
    fn shares_are_equal_per_dt_or_proportional_and_sum_to_one() {
        let tables = [table(0.02, 100), table(0.01, 300), table(0.005, 600)];
        let equal = spec(Vec::new()).plan(&tables, &LIMITS).expect("plan");
        assert!(equal.tables.iter().all(|t| (t.share - 1.0 / 3.0).abs() < 1e-15));
        let request = pb::SampleRequest { batch_size: 64, mix: Mix::Proportional as i32, ..Default::default() };
        let proportional = SampleSpec::from_request(&request, &LIMITS).expect("valid").plan(&tables, &LIMITS);
        let shares: Vec<f64> = proportional.expect("plan").tables.iter().map(|t| t.share).collect();
        assert_eq!(shares, vec![0.1, 0.3, 0.6]);
    }

    #[test]
    fn a_shard_given_the_whole_replays_references_plans_as_that_replay_would() {
        // One replay holding both tables; a shard holding only the 0.01 table,
        // told N, the coarsest and the finest δt.
        let whole = [table(0.01, 200), table(0.02, 200)];
        let shard = [table(0.01, 200)];
        for mode in [crate::SampleMode::Adaptive, crate::SampleMode::MaxN] {
            let request = pb::SampleRequest { batch_size: 64, mode: mode.wire() as i32, ..Default::default() };
            let one = SampleSpec::from_request(&request, &LIMITS).expect("valid").plan(&whole, &LIMITS).expect("plan");
            // The whole replay's plan for its 0.01 table (the first table).
            let one = one.tables.iter().find(|t| t.table == 0).expect("the 0.01 table is planned");
            let told = pb::SampleRequest {
                dt_filter: vec![0.01],
                horizon_seconds: 0.02,
                reference_dt: 0.02,
                finest_dt: 0.01,
                ..request.clone()
            };
            let sharded = SampleSpec::from_request(&told, &LIMITS).expect("valid").plan(&shard, &LIMITS).expect("plan");
            assert_eq!(one.steps, sharded.tables[0].steps, "{mode:?}");
            assert_eq!(one.gamma, sharded.tables[0].gamma, "{mode:?}");
            assert!((sharded.tables[0].gamma - 0.99f64.sqrt()).abs() < 1e-12);
            // Left to itself, the shard would take its own table as the coarsest.
            let alone =
                SampleSpec::from_request(&request, &LIMITS).expect("valid").plan(&shard, &LIMITS).expect("plan");
            assert_ne!(alone.tables[0].gamma, one.gamma);
        }
        let bad = pb::SampleRequest { batch_size: 8, reference_dt: f64::NAN, ..Default::default() };
        assert!(SampleSpec::from_request(&bad, &LIMITS).unwrap_err().to_string().contains("reference_dt"));
    }
}
