//! JSON Lines on stdin/stdout: one request per line, one response per line.

use std::io::BufRead;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

use tog_engine::service::{ErrorKind, ScenePreparer};

use super::{error_json, respond, stopping, write_line, Log};

/// One line of input.
enum Line {
    /// A line (without its newline), at most the limit long.
    Text(Vec<u8>),
    /// A line over the limit (its length), skipped.
    TooLong(usize),
}

/// Reads `input` line by line into `tx`, never holding more than `limit`
/// bytes of a line. Returns at EOF, on a read error or when nobody listens.
fn read_lines(mut input: impl BufRead, limit: usize, tx: mpsc::Sender<Line>) {
    loop {
        let mut line = Vec::new();
        let mut len = 0usize;
        let mut eof = false;
        loop {
            let buf = match input.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    eprintln!("tog serve: reading stdin: {e}");
                    return;
                }
            };
            if buf.is_empty() {
                eof = true;
                break;
            }
            let (chunk, found) = match buf.iter().position(|&b| b == b'\n') {
                Some(i) => (&buf[..i], Some(i + 1)),
                None => (buf, None),
            };
            len += chunk.len();
            if len <= limit {
                line.extend_from_slice(chunk);
            } else {
                line = Vec::new();
            }
            let used = found.unwrap_or(chunk.len());
            input.consume(used);
            if found.is_some() {
                break;
            }
        }
        if len > 0 || !eof {
            let msg = if len > limit {
                Line::TooLong(len)
            } else {
                Line::Text(line)
            };
            if tx.send(msg).is_err() {
                return;
            }
        }
        if eof {
            return;
        }
    }
}

/// Serves stdin until EOF or a stop signal.
pub fn serve(
    preparer: &ScenePreparer,
    limit: usize,
    stop: &AtomicBool,
    log: &Log,
) -> anyhow::Result<()> {
    let (tx, rx) = mpsc::channel();
    // The reader blocks in read(2); it is left behind when a signal stops the server.
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        read_lines(stdin.lock(), limit, tx);
    });
    eprintln!("tog serve: reading JSON Lines requests on stdin");
    loop {
        if stopping(stop) {
            // The requests already read get an answer too.
            while let Ok(line) = rx.try_recv() {
                if matches!(&line, Line::Text(t) if t.iter().all(u8::is_ascii_whitespace)) {
                    continue;
                }
                let id = match line {
                    Line::Text(t) => serde_json::from_slice::<serde_json::Value>(&t)
                        .ok()
                        .and_then(|v| v.get("id").cloned()),
                    Line::TooLong(_) => None,
                };
                write_line(&error_json(
                    id.unwrap_or_default(),
                    ErrorKind::ShuttingDown,
                    "the server is stopping (SIGTERM or SIGINT): the request was not run",
                ))?;
            }
            return Ok(());
        }
        let line = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) => l,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        };
        let response = match line {
            Line::Text(t) if t.iter().all(u8::is_ascii_whitespace) => continue,
            Line::Text(t) => {
                let started = log.start("stdin");
                let r = respond(preparer, &t);
                log.done(started, r.error_kind());
                r.to_json()
            }
            Line::TooLong(n) => {
                let started = log.start("stdin");
                log.done(started, Some(ErrorKind::TooLarge));
                error_json(
                    serde_json::Value::Null,
                    ErrorKind::TooLarge,
                    format!("request of {n} bytes is over the limit of {limit} (--max-request-bytes); send the image as a path, or raise the limit"),
                )
            }
        };
        write_line(&response)?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(input: &str, limit: usize) -> Vec<String> {
        let (tx, rx) = mpsc::channel();
        read_lines(
            std::io::BufReader::with_capacity(4, input.as_bytes()),
            limit,
            tx,
        );
        rx.iter()
            .map(|l| match l {
                Line::Text(t) => String::from_utf8(t).unwrap_or_default(),
                Line::TooLong(n) => format!("<{n}>"),
            })
            .collect()
    }

    #[test]
    fn splits_lines_and_skips_long_ones_whole() {
        assert_eq!(lines("ab\ncdefgh\nij", 4), ["ab", "<6>", "ij"]);
        assert_eq!(lines("ab\n\n", 4), ["ab", ""]);
        assert_eq!(lines("", 4), Vec::<String>::new());
    }
}
