//! `stride`: the command line of the stride services. Thin: parse, set up
//! logging, dispatch to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = stride_deploy::cli::Cli::parse();
    stride_deploy::logging::init(cli.log_format, &cli.log_filter);
    match stride_deploy::commands::dispatch(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "stride failed");
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
