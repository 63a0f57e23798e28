//! `stride bench`: the benchmarks that need running services, measured on the
//! machine at hand with the binary a user runs, as a Markdown report.
//!
//! The micro-benchmarks (GEMM, one CQL update, tensor wire format, the store's
//! memory, ingest and batch building) are divan targets in the crates they
//! measure: `cargo bench -p stride-policy`, `-p stride-learner`,
//! `-p stride-proto`, `-p stride-replay`. `stride bench learner` repeats the
//! update rate for users of the binary.
//!
//! Each measurement is wall-clock over `--seconds`; the report states the CPU
//! count and model, the build profile, and the CPU steal during each block
//! (the development machines are shared).
//!
//! # Layout
//! - [`machine`] — CPU, profile, steal.
//! - [`local_replay`] — a real replay server in this process.
//! - [`ingest`] — iceoryx2 ingest into the replay against bare pub/sub.
//! - [`sample`] — adaptive-N sampling over loopback gRPC.
//! - [`shards`] — the learner's feed from 1, 2 and 4 replay shards.
//! - [`act`] — `Act` latency against a bare unary ping.
//! - [`learner`] — CQL updates per second and the GEMM rate.
//! - [`python_actor`] — a Python actor's publishing cost over iceoryx2 and `Insert`.

pub mod act;
pub mod ingest;
pub mod learner;
pub mod local_replay;
pub mod machine;
pub mod python_actor;
pub mod sample;
pub mod shards;

use std::fmt::Write as _;

use anyhow::Context;

use crate::cli::{BenchArgs, BenchKind};
use crate::output::emit;

/// Runs the selected benchmarks and prints a Markdown report.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let mut report = String::new();
    let which = clap::ValueEnum::to_possible_value(&args.which).map(|v| v.get_name().to_owned()).unwrap_or_default();
    let precision = match args.which {
        BenchKind::All | BenchKind::Learner => format!(" --precision {}", args.precision),
        _ => String::new(),
    };
    let _ = writeln!(
        report,
        "machine: {} CPUs ({}); command: `stride bench {which} --seconds {}{precision}` ({} build)",
        machine::cpus(),
        machine::cpu_model(),
        args.seconds,
        machine::profile()
    );
    let all = args.which == BenchKind::All;
    if all || args.which == BenchKind::Ingest {
        ingest::report(args.seconds, &mut report)?;
    }
    if all || args.which == BenchKind::Sample {
        sample::report(args.seconds, &mut report)?;
    }
    if all || args.which == BenchKind::Shards {
        shards::report(args.seconds, &mut report)?;
    }
    if all || args.which == BenchKind::Learner {
        learner::report(args.seconds, args.precision, &mut report);
    }
    if all || args.which == BenchKind::Act {
        act::report(&mut report)?;
    }
    if all || args.which == BenchKind::PythonActor {
        python_actor::report(&mut report)?;
    }
    if let Some(path) = &args.out {
        std::fs::write(path, &report).with_context(|| format!("writing {}", path.display()))?;
    }
    emit(&report)
}
