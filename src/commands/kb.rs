//! `tog kb`: list, check and extend a knowledge base.

use std::process::ExitCode;

use crate::GlobalArgs;

/// `tog kb` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum KbCommand {
    /// List the entries of a knowledge base.
    List {
        /// Knowledge-base directory (with kb.json).
        dir: std::path::PathBuf,
    },
}

/// Runs a `tog kb` subcommand.
pub fn run(cmd: KbCommand, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    match cmd {
        KbCommand::List { dir } => anyhow::bail!("kb list is not built yet ({})", dir.display()),
    }
}
