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
mod plan;
mod report;
mod run;
mod single_image;
mod sparse_mesh;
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
        Command::OrientedPoints(args) => sparse_mesh::run(&args, cli.quiet),
    }
}

/// Logs to stderr through `tracing`; `RUST_LOG` overrides the level given by `--quiet` / `-v`.
///
/// Without `-v` the stage's own notices (target `hlr`) are shown at INFO and everything else, the solver's
/// progress lines included, only from WARN up: a run prints its one-line start, the progress bar and the
/// summary, which already says what those lines would. `-v` shows DEBUG and up of every crate, `-vv` TRACE.
/// Colour escapes are written only when stderr is a terminal (and `NO_COLOR` is unset).
fn init_logging(quiet: bool, verbose: u8) {
    use std::io::IsTerminal;
    let level = log_filter(quiet, verbose);
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let ansi = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .init();
}

/// The `EnvFilter` directives of `--quiet` / `-v` (the binary's target is `hlr`; `hlr=` would also match
/// `hlr_solver`, so the solver is named after it, the longer target winning).
fn log_filter(quiet: bool, verbose: u8) -> &'static str {
    match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn,hlr=info,hlr_solver=warn",
        (false, 1) => "debug",
        _ => "trace",
    }
}
