//! Standard output that a closed pipe cannot crash.
//!
//! `println!` panics when stdout is gone (`tog kb list kb | head -c1`), so
//! every command writes its results through [`print`]. A closed stdout
//! (`EPIPE`) is a normal end for a command-line tool: the first failed write
//! marks stdout closed, later prints are skipped, and the command goes on
//! with its other work (files it was asked to write are still written whole)
//! and exits with the status it would have had, printing nothing about the
//! pipe. Any other write error is returned.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};

static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);

/// Writes `text` to stdout and flushes it; a closed stdout is not an error
/// (see the module docs).
pub fn print(text: &str) -> std::io::Result<()> {
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return Ok(());
    }
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
            STDOUT_CLOSED.store(true, Ordering::Relaxed);
            Ok(())
        }
        other => other,
    }
}

/// [`print`] with a newline after `text`.
pub fn print_line(text: &str) -> std::io::Result<()> {
    let mut s = String::with_capacity(text.len() + 1);
    s.push_str(text);
    s.push('\n');
    print(&s)
}

/// Whether `err` comes from writing to a closed pipe (anywhere in its chain).
pub fn is_broken_pipe(err: &anyhow::Error) -> bool {
    let pipe = Some(std::io::ErrorKind::BrokenPipe);
    err.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().map(std::io::Error::kind) == pipe
            || c.downcast_ref::<serde_json::Error>()
                .and_then(serde_json::Error::io_error_kind)
                == pipe
    })
}
