//! `hlr`: the highlight-removal stage for COLMAP workspaces.
//!
//! Owns the command line, progress and logging, reports and atomic output. The maths is `hlr-solver`, the files
//! `colmap-io`; this crate only wires them together. It also picks the process's allocator (`allocator.rs`,
//! mimalloc with huge pages: the one place with unsafe code).

mod allocator;
mod cli;
mod convert;
mod eval;
mod inspect;
mod output;
mod output_lock;
mod report;
mod run;
mod single_image;
mod synth;

use anyhow::Result;
use clap::Parser;

use cli::{Cli, Command};

fn main() -> std::process::ExitCode {
    allocator::configure();
    let cli = Cli::parse();
    init_logging(cli.quiet, cli.verbose);
    match dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // Whatever went to stdout first ends its line before the error gets one of its own.
            let _ = std::io::Write::flush(&mut std::io::stdout());
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Inspect(args) => inspect::run(&args, cli.quiet),
        Command::Convert(args) => convert::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Run(args) => run::run(&args, cli.quiet),
        Command::Synth(args) => synth::run(&args, cli.quiet),
        Command::Report(args) => report::run(&args, cli.quiet),
    }
}

/// Logs to stderr through `tracing`; `RUST_LOG` overrides the level given by `--quiet` / `-v`.
fn init_logging(quiet: bool, verbose: u8) {
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "info",
        (false, 1) => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .with_writer(std::io::stderr)
        .init();
}
