//! Command-line definitions. Each option says what it does in `--help`; config
//! files hold everything else, and the options here override a few fields.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::logging::LogFormat;

/// stride: offline RL from robot data at different control frequencies.
#[derive(Debug, Parser)]
#[command(name = "stride", version, about, long_about = None)]
pub struct Cli {
    /// Log filter (tracing `EnvFilter` syntax); `RUST_LOG` takes precedence.
    #[arg(long = "log", global = true, default_value = "info")]
    pub log_filter: String,
    /// Log line format.
    #[arg(long, global = true, value_enum, default_value = "text")]
    pub log_format: LogFormat,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the whole loop from one config (embedded default: the pendulum at δt
    /// 0.02 / 0.01 / 0.005): a replay and one actor per δt collect a dataset, a
    /// learner trains on it while evaluators follow its versions, and the final
    /// policy is compared with the behaviour and random policies per δt.
    Run(RunArgs),
    /// Serve the replay: iceoryx2 ingest, MCAP recording, n-step batches over gRPC.
    Replay(ReplayArgs),
    /// Run one actor: an environment at one δt publishing chunks over iceoryx2.
    Actor(ActorArgs),
    /// Pull one batch from a replay and print a per-δt summary (or write JSON).
    Sample(SampleArgs),
    /// Summarise MCAP datasets: tables, δt, episodes, transitions, returns.
    Inspect(InspectArgs),
    /// Play every recorded episode again from the files alone (each episode's
    /// record builds its env and its start) and compare observations and
    /// rewards with the recording; fails unless all come back.
    Resimulate(ResimulateArgs),
    /// Write recordings as Minari datasets, one per (env, δt) table, loadable
    /// by `minari.load_dataset` (and so by d3rlpy and CORL).
    Export(ExportArgs),
    /// Turn a Minari dataset into a stride recording (`stride replay --load` serves
    /// it), after checking every episode; a refused dataset writes nothing.
    Import(ImportArgs),
    /// Print docs/CONFIG.md: every key of every config file, with its type,
    /// default and meaning, from the config types themselves.
    ConfigReference,
    /// Show a running replay's tables, actors and rejection counters.
    Info(InfoArgs),
    /// Train CQL on batches streamed from a replay and serve the policy over gRPC.
    Learner(LearnerArgs),
    /// Ask a learner for actions (the `Act` RPC).
    Query(QueryArgs),
    /// Measure ingest, sampling, Act latency and learner updates on this
    /// machine; prints a Markdown report (micro-benchmarks: `cargo bench`).
    Bench(BenchArgs),
    /// Reproduce the paper's comparison: one dataset per δt, naive / adaptive /
    /// max-N / individual learners × seeds, results table and figures (resumable).
    Experiment(ExperimentArgs),
    /// Redraw every figure of a run or experiment directory from its JSONL metrics.
    Plot(PlotArgs),
}

/// `stride experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Built-in spec (`pendulum`: online-agent data, about 90 minutes on two
    /// cores; `door-open`: the paper's settings on online-agent data;
    /// `kitchen`: FrankaKitchen's four sub-tasks on scripted data at frame skips
    /// 40 and 30; `pendulum-scripted`, `door-open-scripted`: noisy scripted data;
    /// `pendulum-paper`, `door-open-paper`, `kitchen-paper`: the paper's scale) or a
    /// TOML file.
    #[arg(default_value = "pendulum")]
    pub spec: String,
    /// Experiment directory (overrides the spec's `dir`).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Learners at once (overrides the spec; 0: one per core).
    #[arg(long)]
    pub slots: Option<usize>,
    /// Set any field of the spec, e.g. `--set learner.policy_lr=3e-5` or
    /// `--set learner.sampler.discount_scaling=constant` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Print the effective spec and exit.
    #[arg(long)]
    pub print_spec: bool,
}

/// `stride plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// A run directory (`stride run`) or an experiment directory.
    pub dir: PathBuf,
    /// Where the PNGs go (default: `<dir>/figures`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `stride run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Run config (TOML); without it the embedded default is used.
    pub config: Option<PathBuf>,
    /// Directory for logs, configs and data of this run (overrides the config).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Print the effective config (the embedded default if no file) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Offline: train on these MCAP datasets (glob, repeatable) instead of collecting.
    #[arg(long)]
    pub dataset: Vec<String>,
    /// Online: during training, actors act with the learner's latest policy
    /// (with their configured noise) and keep adding data.
    #[arg(long)]
    pub online: bool,
    /// Set any field of the config, e.g. `--set learner.policy_lr=3e-5` or
    /// `--set learner.objective=bc` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// `stride replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Replay config (TOML, see `deploy/replay.toml`); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// gRPC listen address, e.g. 127.0.0.1:50051 (port 0: any free port).
    #[arg(long)]
    pub listen: Option<String>,
    /// Serve Prometheus metrics at http://<addr>/metrics, e.g. 127.0.0.1:9464.
    #[arg(long)]
    pub metrics_listen: Option<String>,
    /// Serve only the gRPC health service, plaintext, here (for probes such as the kubelet's).
    #[arg(long)]
    pub health_listen: Option<String>,
    /// MCAP datasets to load before serving (glob, repeatable), e.g. 'data/*.mcap'.
    #[arg(long)]
    pub load: Vec<String>,
    /// Record every accepted chunk to MCAP segments in this directory.
    #[arg(long)]
    pub record_dir: Option<PathBuf>,
    /// Restart after a crash: read back the segments already in the record
    /// directory (tables and actors' sequence state), then record on.
    #[arg(long)]
    pub resume: bool,
    /// iceoryx2 service prefix the actors publish under.
    #[arg(long)]
    pub service_prefix: Option<String>,
    /// Do not take chunks from iceoryx2 (serve loaded datasets only).
    #[arg(long)]
    pub no_shm: bool,
    /// Skip (with a warning) `--load` files that are not stride recordings instead of failing.
    #[arg(long)]
    pub skip_bad: bool,
    /// Token, TLS and listen-address options.
    #[command(flatten)]
    pub security: SecurityArgs,
    /// File with the bearer token that reads (Sample, SampleStream, Info)
    /// require; the --token-file token may read too. Without it reads need
    /// the --token-file token (if one is set).
    #[arg(long)]
    pub read_token_file: Option<PathBuf>,
    /// Transitions a table needs before it is sampled.
    #[arg(long)]
    pub min_size: Option<u64>,
    /// Write the bound address to this file once the replay serves.
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
}

/// `stride actor`.
#[derive(Debug, Args)]
pub struct ActorArgs {
    /// Actor config (TOML, see `deploy/actor.toml`); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Actor id (unique per replay).
    #[arg(long)]
    pub actor_id: Option<u32>,
    /// Control time step δt in seconds.
    #[arg(long)]
    pub dt: Option<f64>,
    /// Seed of every random draw of this actor.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Episodes to run, then exit (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Behaviour policy.
    #[arg(long, value_enum)]
    pub policy: Option<PolicyArg>,
    /// iceoryx2 service prefix of the replay.
    #[arg(long)]
    pub service_prefix: Option<String>,
    /// A replay on another host (`http://host:port` or `https://…`): publish over gRPC Insert instead of iceoryx2.
    #[arg(long)]
    pub replay: Option<String>,
    /// File with the bearer token the replay's Insert or the learner requires.
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// CA certificate (PEM) for https:// replay and learner addresses.
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// Act with the learner's latest policy from this PolicyService address.
    #[arg(long)]
    pub learner: Option<String>,
    /// Act with the policy in this safetensors file (stride's policy format).
    #[arg(long, conflicts_with = "learner")]
    pub weights: Option<PathBuf>,
    /// With a learned policy: deterministic actions (evaluation).
    #[arg(long)]
    pub deterministic: bool,
    /// Do not publish chunks (an evaluator: play episodes, report returns).
    #[arg(long)]
    pub no_publish: bool,
    /// Append one JSON line per episode (return, policy version, …) to this file.
    #[arg(long)]
    pub metrics: Option<PathBuf>,
}

/// Who may use a service and how it is reached: the same options for the
/// replay and the learner.
#[derive(Debug, Clone, Default, Args)]
pub struct SecurityArgs {
    /// File with the bearer token that writes (replay `Insert`) or weight reads (learner) require.
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// TLS certificate chain (PEM); with --tls-key the service speaks TLS only.
    #[arg(long)]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long)]
    pub tls_key: Option<PathBuf>,
    /// Listen on a non-loopback address without TLS and a token (anyone who reaches the port can use it).
    #[arg(long)]
    pub insecure: bool,
}

impl SecurityArgs {
    /// Applies the options given to a service's serving settings of the same names.
    pub fn apply(&self, serving: &mut stride_service::ServingConfig) {
        let fields = [
            (&self.token_file, &mut serving.token_file),
            (&self.tls_cert, &mut serving.tls_cert),
            (&self.tls_key, &mut serving.tls_key),
        ];
        for (given, field) in fields {
            if given.is_some() {
                field.clone_from(given);
            }
        }
        serving.insecure |= self.insecure;
    }
}

/// Behaviour policy choices on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PolicyArg {
    /// Energy swing-up and balance with OU / ε-random noise.
    Scripted,
    /// Uniform random actions.
    Random,
}

/// `stride sample`.
#[derive(Debug, Args)]
pub struct SampleArgs {
    /// Replay address.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub addr: String,
    /// File with the replay's read (or write) token, if it requires one.
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// CA certificate (PEM) for an https:// replay address.
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// Rows in the batch.
    #[arg(long, default_value_t = 256)]
    pub batch_size: u32,
    /// Horizon rule: one_step (naive mixing), adaptive (n = N / δt), max_n
    /// (n = N / the finest δt) or fixed (n = --fixed-n), as in learner configs.
    #[arg(long, default_value = "adaptive")]
    pub mode: stride_proto::SampleMode,
    /// Horizon N in seconds (0: the largest δt present).
    #[arg(long, default_value_t = 0.0)]
    pub horizon: f64,
    /// n for `--mode fixed`.
    #[arg(long, default_value_t = 0)]
    pub fixed_n: u32,
    /// Round fractional n down instead of by a Bernoulli draw.
    #[arg(long)]
    pub floor: bool,
    /// γ per step of the coarsest δt.
    #[arg(long, default_value_t = 0.99)]
    pub gamma: f64,
    /// Same γ per step for every δt (instead of γ^(δt / max δt)).
    #[arg(long)]
    pub constant_gamma: bool,
    /// Rows in proportion to table sizes (instead of equal per δt).
    #[arg(long)]
    pub proportional: bool,
    /// Only tables with this δt (repeatable).
    #[arg(long = "dt")]
    pub dt_filter: Vec<f64>,
    /// Seed for reproducible draws.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Wait up to this many seconds for tables to reach their minimum size.
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    /// Write the whole batch as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `stride learner`.
#[derive(Debug, Args)]
pub struct LearnerArgs {
    /// Learner config (TOML, see `deploy/learner.toml`); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Replay address, e.g. http://127.0.0.1:50051; repeat it once per shard
    /// of a sharded replay (the learner samples them together).
    #[arg(long)]
    pub replay: Vec<String>,
    /// Serve Prometheus metrics at http://<addr>/metrics, e.g. 127.0.0.1:9465.
    #[arg(long)]
    pub metrics_listen: Option<String>,
    /// Serve only the gRPC health service, plaintext, here (for probes such as the kubelet's).
    #[arg(long)]
    pub health_listen: Option<String>,
    /// PolicyService listen address (port 0: any free port).
    #[arg(long)]
    pub listen: Option<String>,
    /// Updates to run.
    #[arg(long)]
    pub updates: Option<u64>,
    /// Write the bound address to this file once the learner serves.
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
    /// Checkpoint directory.
    #[arg(long)]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the checkpoint in the checkpoint directory.
    #[arg(long)]
    pub resume: bool,
    /// Token, TLS and listen-address options.
    #[command(flatten)]
    pub security: SecurityArgs,
    /// File with the replay's read (or write) token, sent with every call to it.
    #[arg(long)]
    pub replay_token_file: Option<PathBuf>,
    /// Append training metrics (JSON lines) to this file.
    #[arg(long)]
    pub metrics: Option<PathBuf>,
    /// Set any field of the config, e.g. `--set policy_lr=3e-5`,
    /// `--set reward_scale=10`, `--set sampler.discount_scaling=constant`,
    /// `--set objective=bc` (repeatable; applied before the options above).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// `stride query`.
#[derive(Debug, Args)]
pub struct QueryArgs {
    /// Learner address.
    #[arg(long, default_value = "http://127.0.0.1:50052")]
    pub addr: String,
    /// Observation(s), comma-separated floats (a whole number of observations).
    #[arg(long, allow_hyphen_values = true)]
    pub obs: String,
    /// Control time step of the observation, seconds.
    #[arg(long)]
    pub dt: f64,
    /// Sample with exploration noise instead of the deterministic action.
    #[arg(long)]
    pub stochastic: bool,
    /// File with the learner's bearer token, if it requires one.
    #[arg(long)]
    pub token_file: Option<std::path::PathBuf>,
    /// CA certificate (PEM) for an https:// learner address.
    #[arg(long)]
    pub tls_ca: Option<std::path::PathBuf>,
}

/// `stride info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Replay address; repeat it once per shard of a sharded replay.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub addr: Vec<String>,
    /// CA certificate (PEM) for https:// addresses.
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// File with the replay's read (or write) token, if it requires one.
    #[arg(long)]
    pub token_file: Option<PathBuf>,
}

/// `stride inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// MCAP files or glob patterns, e.g. 'data/*.mcap'.
    #[arg(required = true)]
    pub patterns: Vec<String>,
    /// Skip (with a warning) files that are not stride recordings instead of failing.
    #[arg(long)]
    pub skip_bad: bool,
    /// Print every episode's record (JSON, one line each) after the summary.
    #[arg(long)]
    pub records: bool,
}

/// `stride resimulate`.
#[derive(Debug, Args)]
pub struct ResimulateArgs {
    /// MCAP files or glob patterns, e.g. 'data/**/*.mcap'.
    #[arg(required = true)]
    pub patterns: Vec<String>,
    /// Largest accepted |recorded − re-simulated| (0: bit for bit).
    #[arg(long, default_value_t = 0.0)]
    pub tolerance: f64,
}

/// `stride export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Namespace of the Minari datasets: `NAME/<env>-dt<δt in µs>us-v0` per table.
    #[arg(long, value_name = "NAME")]
    pub minari: String,
    /// MCAP files or glob patterns, e.g. 'data/**/*.mcap'.
    #[arg(required = true)]
    pub patterns: Vec<String>,
    /// Where Minari keeps datasets (default: `MINARI_DATASETS_PATH`, else ~/.minari/datasets).
    #[arg(long)]
    pub minari_dir: Option<PathBuf>,
}

/// `stride import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The Minari dataset id, as `minari.load_dataset` takes it.
    #[arg(long, value_name = "DATASET_ID")]
    pub minari: String,
    /// Directory for the recording (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Control period in seconds (default: the dataset's stride metadata, else its env's `dt`).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Env id of the table (default: the dataset's stride metadata, else its env spec's id).
    #[arg(long)]
    pub env_id: Option<String>,
    /// Actor id for the episodes of a dataset stride did not write.
    #[arg(long, default_value_t = 0)]
    pub actor_id: u32,
    /// Where Minari keeps datasets (default: `MINARI_DATASETS_PATH`, else ~/.minari/datasets).
    #[arg(long)]
    pub minari_dir: Option<PathBuf>,
}

/// `stride bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Which benchmark.
    #[arg(value_enum, default_value = "all")]
    pub which: BenchKind,
    /// Seconds each measurement runs.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Write the Markdown report to this file as well.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The learner benchmark's operand precision: f32, bf16 or auto (bf16
    /// where the CPU has AVX512-BF16 and the hidden layers are at least 128
    /// wide, per network size), as the learner's `precision`.
    #[arg(long, default_value = "auto")]
    pub precision: stride_learner::config::PrecisionSetting,
}

/// Benchmarks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchKind {
    /// Every benchmark.
    All,
    /// iceoryx2 ingest with 3 actors next to bare pub/sub.
    Ingest,
    /// Adaptive-N sampling over loopback gRPC.
    Sample,
    /// The learner's batch feed from 1, 2 and 4 replay shards over loopback.
    Shards,
    /// CQL updates per second at 256-256 and 64-64 (obs 4, act 1, batch 256), with
    /// the GEMM kernel, the time split and the fraction of this machine's FLOP limit.
    Learner,
    /// Act latency and rate over loopback gRPC next to a bare unary ping.
    Act,
    /// A Python actor (Meta-World door-open) stepping only, then publishing
    /// over iceoryx2 and over gRPC Insert: the cost of publishing per step.
    PythonActor,
}
