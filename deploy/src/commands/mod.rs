//! One module per subcommand; [`dispatch`] picks it.

pub(crate) mod actor;
pub(crate) mod bench;
pub(crate) mod experiment;
pub(crate) mod info;
pub(crate) mod inspect;
pub(crate) mod learner;
pub(crate) mod minari;
pub(crate) mod plot;
pub(crate) mod query;
pub(crate) mod replay;
pub(crate) mod resimulate;
pub(crate) mod run;
pub(crate) mod sample;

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
