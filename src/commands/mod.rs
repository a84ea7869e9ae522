//! One module per `tog` command.

use std::process::ExitCode;

use crate::{Cli, Command};

pub mod kb;

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Kb(cmd) => kb::run(cmd, &cli.global),
    }
}
