//! A validated `SampleRequest`, and the plan it resolves to against the tables.
//!
//! Request validation names the offending field (`INVALID_ARGUMENT`), so a
//! learner misconfiguration is fixed from the error alone. Unset enum fields take
//! the paper's defaults; values outside the enums are refused.
//!
//! # Layout
//! - [`SampleLimits`] — server-side bounds (max batch, max n, min size).
//! - [`SampleSpec`] — the request with defaults applied and values checked.
//! - [`SamplePlan`] — selected tables, rows per table and each table's n draw.

use stride_proto::ServiceError;
use stride_proto::pb::{self, DiscountScaling, Mix};

use crate::horizon::{HorizonRule, Rounding, StepsDraw, per_step_gamma};
use crate::store::ReplayStore;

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
    pub mode: stride_proto::SampleMode,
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
        let mode = stride_proto::SampleMode::from_wire(req.mode)
            .ok_or_else(|| ServiceError::invalid("mode", format!("unknown sample mode {}", req.mode)))?;
        let fixed_n = match mode {
            stride_proto::SampleMode::Fixed => {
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

/// One selected table with its share of the batch.
#[derive(Debug, Clone, PartialEq)]
pub struct TablePlan {
    /// Index into the store's tables.
    pub table: usize,
    /// The table's n draw.
    pub steps: StepsDraw,
    /// γ_δt of the table.
    pub gamma: f64,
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
}

/// Why a spec cannot be planned now.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanError {
    /// The request can never succeed as written.
    Invalid(ServiceError),
    /// Tables exist but are below the minimum size; waiting may help.
    TooSmall(String),
}

impl SampleSpec {
    /// Selects tables and fixes each table's n.
    pub fn plan(&self, store: &ReplayStore, limits: &SampleLimits) -> Result<SamplePlan, PlanError> {
        let tables = store.tables();
        // A table that holds no transition (all evicted) takes no part in a
        // request that does not name it: it neither sets N nor fails the dims check.
        let selected: Vec<usize> = (0..tables.len())
            .filter(|&i| {
                let key = tables[i].key();
                let named = self.dt_filter.iter().any(|&dt| stride_proto::dt::Dt::new(dt) == key.dt);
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
        if let Some(&odd) =
            selected.iter().find(|&&i| tables[i].obs_dim() != first.obs_dim() || tables[i].act_dim() != first.act_dim())
        {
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
        let (ready, small): (Vec<usize>, Vec<usize>) =
            selected.iter().partition(|&&i| tables[i].transitions() >= min_size);
        if !small.is_empty() && (!self.dt_filter.is_empty() || ready.is_empty()) {
            let small: Vec<String> = small.iter().map(describe).collect();
            return Err(PlanError::TooSmall(format!("tables below the minimum size: {}", small.join(", "))));
        }
        // N and the finest δt come from every matching table, small ones
        // too, so a row's n does not change when a table joins the mix.
        let dts = selected.iter().map(|&i| tables[i].key().dt_seconds());
        let selected = ready;
        let max_dt = dts.clone().fold(f64::MIN, f64::max);
        let min_dt = self.finest_dt.unwrap_or_else(|| dts.fold(f64::MAX, f64::min));
        let horizon_seconds = self.horizon_seconds.unwrap_or(max_dt);
        let rule = match self.mode {
            stride_proto::SampleMode::OneStep => HorizonRule::OneStep,
            stride_proto::SampleMode::Adaptive => HorizonRule::Adaptive { horizon_seconds },
            stride_proto::SampleMode::MaxN => HorizonRule::MaxN { horizon_seconds, min_dt },
            stride_proto::SampleMode::Fixed => HorizonRule::Fixed(self.fixed_n),
        };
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
            plans.push(TablePlan { table: i, steps, gamma });
        }
        Ok(SamplePlan { tables: plans, mix: self.mix, batch_size: self.batch_size, horizon_seconds })
    }
}

#[cfg(test)]
mod tests {
    use stride_proto::pb::Chunk;
    use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};

    use super::*;
    use crate::ingest_limits::IngestLimits;
    use crate::store::Origin;

    /// One finished episode of `steps` steps from `actor` at `dt`.
    fn episode(store: &mut ReplayStore, actor: u32, dt: f64, steps: u32) {
        let s = steps as usize;
        let chunk = Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 1,
            actor_id: actor,
            env_id: "pendulum".into(),
            dt,
            obs_dim: 3,
            act_dim: 1,
            step_count: steps,
            episode_start: true,
            truncated: true,
            obs: vec![0.1; s * 3],
            act: vec![0.2; s],
            reward: vec![1.0; s],
            final_obs: vec![0.3; 3],
            ..Chunk::default()
        };
        store.ingest(&Origin::Live, &ChunkView::from_proto(&chunk).expect("layout"));
    }

    fn spec(dt_filter: Vec<f64>) -> SampleSpec {
        let request = pb::SampleRequest { batch_size: 64, dt_filter, ..pb::SampleRequest::default() };
        SampleSpec::from_request(&request, &LIMITS).expect("valid request")
    }

    const LIMITS: SampleLimits = SampleLimits { max_batch_size: 1024, max_n: 256, min_size: 100 };

    #[test]
    fn a_table_below_the_minimum_size_is_left_out_unless_named() {
        let mut store = ReplayStore::new(u64::MAX, IngestLimits::default());
        episode(&mut store, 1, 0.01, 200);
        episode(&mut store, 2, 0.02, 5);
        // The default mix serves the table that is ready, with N from both.
        let plan = spec(Vec::new()).plan(&store, &LIMITS).expect("the 0.01 table is ready");
        assert_eq!(plan.tables.iter().map(|t| t.table).collect::<Vec<_>>(), vec![0]);
        assert_eq!(plan.horizon_seconds, 0.02);
        // Named explicitly, the small table is waited for.
        assert!(
            matches!(spec(vec![0.02]).plan(&store, &LIMITS), Err(PlanError::TooSmall(why)) if why.contains("dt_0.02"))
        );
        // Nothing ready at all: wait.
        let mut tiny = ReplayStore::new(u64::MAX, IngestLimits::default());
        episode(&mut tiny, 1, 0.01, 5);
        assert!(matches!(spec(Vec::new()).plan(&tiny, &LIMITS), Err(PlanError::TooSmall(_))));
    }

    #[test]
    fn a_shard_given_the_whole_replays_references_plans_as_that_replay_would() {
        // One replay holding both tables.
        let mut whole = ReplayStore::new(u64::MAX, IngestLimits::default());
        episode(&mut whole, 1, 0.01, 200);
        episode(&mut whole, 2, 0.02, 200);
        // A shard holding only the 0.01 table, told N, the coarsest and the finest δt.
        let mut shard = ReplayStore::new(u64::MAX, IngestLimits::default());
        episode(&mut shard, 1, 0.01, 200);
        for mode in [stride_proto::SampleMode::Adaptive, stride_proto::SampleMode::MaxN] {
            let request = pb::SampleRequest { batch_size: 64, mode: mode.wire() as i32, ..Default::default() };
            let one = SampleSpec::from_request(&request, &LIMITS).expect("valid").plan(&whole, &LIMITS).expect("plan");
            // The whole replay's plan for its 0.01 table (the first table stored).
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
