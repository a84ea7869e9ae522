//! The `tog` command-line tool: a thin layer over `tog-engine`.
//!
//! JSON results go to stdout, human messages to stderr. Exit codes: 0 success,
//! 1 an error (the message names what went wrong and how to fix it), 2 bad
//! command-line usage (from clap). A stdout closed by its reader
//! (`tog kb list kb | head -1`) is a normal end, not an error: see
//! `commands::out`.

// Results go through `commands::out`, which a closed stdout cannot crash.
#![deny(clippy::print_stdout)]

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;

/// Task-oriented grasping: native inference and the TD-TOG benchmark.
#[derive(Debug, Parser)]
#[command(name = "tog", version, about, long_about = None)]
pub struct Cli {
    /// Global options shared by every command.
    #[command(flatten)]
    pub global: GlobalArgs,
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Options every command accepts.
#[derive(Debug, clap::Args)]
pub struct GlobalArgs {
    /// Directory holding model weights (overrides the hub cache).
    #[arg(long, global = true, env = "TOG_WEIGHTS_DIR")]
    pub weights_dir: Option<std::path::PathBuf>,
    /// Worker threads for parallel work (default: all cores; at least 1).
    #[arg(long, global = true, value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,
}

/// Every `tog` command.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect, validate and extend a knowledge base.
    #[command(subcommand)]
    Kb(commands::kb::KbCommand),
    /// Turn a planar grasp into a 3-D gripper pose using aligned depth and intrinsics.
    Pose(commands::pose::PoseArgs),
    /// Draw a pipeline trace's per-stage overlays as PNGs.
    Viz(commands::viz::VizArgs),
    /// Score a predictions file against TD-TOG annotations (markdown + JSON report).
    Score(commands::score::ScoreArgs),
    /// The paper's tables from several `tog eval --framework` runs, side by side (markdown,
    /// JSON, a bar chart of TOG accuracy per subsplit).
    Report(commands::report::ReportArgs),
    /// Run a pipeline over a TD-TOG split, resumably, and score it.
    Eval(Box<commands::eval::EvalArgs>),
    /// Predict a task-oriented grasp for one object and task in one scene (JSON on stdout).
    Predict(Box<commands::predict::PredictArgs>),
    /// Load a framework once and answer requests (JSON Lines on stdin/stdout, or HTTP) until stopped.
    Serve(Box<commands::serve::ServeArgs>),
    /// List, download and verify model weights.
    #[command(subcommand)]
    Weights(commands::weights::WeightsCommand),
    /// Write datasets in TD-TOG's format (a synthetic mini dataset for tests and demos).
    #[command(subcommand)]
    Dataset(commands::dataset::DatasetCommand),
    /// Compare a network's intermediate outputs with its PyTorch reference's (a reference file
    /// from tools/parity/reference_taps.py): a table per stage, exit 1 at the first divergence.
    Parity(Box<commands::parity::ParityArgs>),
}

fn main() -> ExitCode {
    // Library errors (candle's among them) capture a backtrace when
    // RUST_BACKTRACE is set, and candle's `.pth` reader prints the errors it
    // skips with their backtrace: ~125 lines per skipped tensor on a
    // developer machine. tog's messages never show backtraces, so capturing
    // them is switched off here unless RUST_LIB_BACKTRACE asks for them;
    // panics still honour RUST_BACKTRACE. Set before any thread starts.
    if std::env::var_os("RUST_LIB_BACKTRACE").is_none() {
        std::env::set_var("RUST_LIB_BACKTRACE", "0");
    }
    // Large tensors freed by one operation are reused by the next instead of
    // being unmapped and faulted in again (see tog_nn::alloc).
    tog_nn::alloc::reuse_freed_memory();
    let cli = Cli::parse();
    // `TOG_CHECK_ARGS=1 tog …` checks a command line (exit 0, or 2 with
    // clap's message) without running it: for scripts, and for the test
    // that keeps every command in the README valid.
    if std::env::var_os("TOG_CHECK_ARGS").is_some_and(|v| v == "1") {
        return ExitCode::SUCCESS;
    }
    if let Some(n) = cli.global.threads {
        if let Err(err) = rayon::ThreadPoolBuilder::new()
            .num_threads(usize::from(n))
            .build_global()
        {
            eprintln!("error: cannot set up {n} worker threads: {err}");
            return ExitCode::FAILURE;
        }
    }
    match commands::run(cli) {
        Ok(code) => code,
        // The reader of stdout went away (`| head -c1`): a normal end.
        Err(err) if commands::out::is_broken_pipe(&err) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
