//! One module per subcommand; [`dispatch`] picks it.

pub mod actor;
pub mod bench;
pub mod experiment;
pub mod info;
pub mod inspect;
pub mod learner;
pub mod minari;
pub mod plot;
pub mod query;
pub mod replay;
pub mod resimulate;
pub mod run;
pub mod sample;

use crate::cli::Command;

/// Runs a parsed subcommand.
pub fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Run(args) => run::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Actor(args) => actor::run(args),
        Command::Sample(args) => sample::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Resimulate(args) => resimulate::run(args),
        Command::Export(args) => minari::export(args),
        Command::ConfigReference => crate::output::emit(&crate::config_reference::config_reference()),
        Command::Import(args) => minari::import(args),
        Command::Info(args) => info::run(args),
        Command::Learner(args) => learner::run(args),
        Command::Query(args) => query::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Plot(args) => plot::run(args),
    }
}
