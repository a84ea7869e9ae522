//! One module per `tog` command.

use std::process::ExitCode;

use crate::{Cli, Command};

pub mod affordance;
pub mod common;
pub mod dataset;
pub mod eval;
pub mod eval_merge;
pub mod framework_args;
pub mod grasps;
pub mod kb;
pub mod maskrcnn;
pub mod out;
pub mod parity;
pub mod pose;
pub mod predict;
pub mod recognizer;
pub mod report;
pub mod score;
pub mod serve;
pub mod viz;
pub mod weights;

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Kb(cmd) => kb::run(cmd, &cli.global),
        Command::Pose(args) => pose::run(args, &cli.global),
        Command::Viz(args) => viz::run(args, &cli.global),
        Command::Score(args) => score::run(args, &cli.global),
        Command::Report(args) => report::run(args, &cli.global),
        Command::Eval(args) => eval::run(*args, &cli.global),
        Command::Predict(args) => predict::run(*args, &cli.global),
        Command::Serve(args) => serve::run(*args, &cli.global),
        Command::Weights(cmd) => weights::run(cmd, &cli.global),
        Command::Dataset(cmd) => dataset::run(cmd, &cli.global),
        Command::Parity(args) => parity::run(*args),
    }
}
