//! The `tog` command-line tool.
use std::process::ExitCode;

fn main() -> ExitCode {
    ExitCode::SUCCESS
}
