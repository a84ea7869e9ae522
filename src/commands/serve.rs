//! `tog serve`: loads the framework once and answers requests until stopped.
//!
//! Transports: JSON Lines on stdin/stdout (default: one request per line,
//! one response per line, in order; EOF ends the server), or HTTP/1.1 with
//! `--listen ADDR:PORT` (`POST /predict` with the request as the body,
//! `GET /health`, `GET /version`). Only loopback addresses are accepted
//! unless `--allow-remote` is given: the server has no authentication.
//!
//! Requests are answered one at a time in arrival order; HTTP clients that
//! arrive while one is being answered wait in the queue (tiny_http accepts
//! and buffers their connections). SIGTERM or SIGINT lets the current
//! request finish and be answered, then the process exits 0.
//!
//! A request is JSON (see [`request::Request`]): `image` (a path) or
//! `image_base64` (PNG/JPEG bytes), optional `segments`, `depth` /
//! `depth_base64` with `intrinsics`, `scene_id` and `queries: [{object,
//! task}]`. With `scene_id` and an image the prepared scene is cached; with
//! `scene_id` alone the cached scene is queried (the cache keeps the last
//! `--cache-scenes` scenes, 8 by default, least recently used evicted). The
//! response is `{"id", "scene_id", "results": [...]}` — each result the
//! record `tog predict` prints — or `{"id", "error": {"kind", "message"}}`.
//! A request over `--max-request-bytes` (64 MiB by default) gets a
//! `too_large` error without being parsed.

use std::io::Write;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use serde_json::Value;

use super::framework_args::FrameworkArgs;
use crate::GlobalArgs;

mod cache;
mod handler;
mod http;
mod lines;
pub mod request;

use handler::Handler;
use request::ErrorKind;

/// Arguments of `tog serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The framework: knowledge base, stages and their weights (as for `tog predict`).
    #[command(flatten)]
    pub framework: FrameworkArgs,
    /// Serve HTTP/1.1 on this address (e.g. 127.0.0.1:8080; port 0 picks a free one)
    /// instead of JSON Lines on stdin/stdout.
    #[arg(long, value_name = "ADDR:PORT")]
    pub listen: Option<SocketAddr>,
    /// Accept a --listen address that is not loopback (the server has no authentication).
    #[arg(long, requires = "listen")]
    pub allow_remote: bool,
    /// Prepared scenes kept for later requests by `scene_id` (least recently used evicted).
    #[arg(long, default_value_t = 8)]
    pub cache_scenes: usize,
    /// Largest request accepted, in bytes (a JSON line, or an HTTP body).
    #[arg(long, default_value_t = 64 << 20)]
    pub max_request_bytes: usize,
}

/// Set by SIGTERM / SIGINT; checked between requests.
fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, flag.clone())
            .with_context(|| format!("installing the handler of signal {sig}"))?;
    }
    Ok(flag)
}

/// Counts requests and logs each on stderr.
#[derive(Debug, Default)]
struct Log {
    n: usize,
}

impl Log {
    fn start(&mut self, what: &str) -> (usize, Instant) {
        self.n += 1;
        eprintln!("tog serve: request {} started ({what})", self.n);
        (self.n, Instant::now())
    }
    fn done(&self, (n, t): (usize, Instant), kind: Option<ErrorKind>) {
        let outcome = kind.map_or("ok".to_string(), |k| format!("error {k:?}"));
        eprintln!(
            "tog serve: request {n} done in {:.3} s: {outcome}",
            t.elapsed().as_secs_f64()
        );
    }
}

/// Runs `tog serve`.
pub fn run(args: ServeArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    if let Some(addr) = args.listen {
        if !addr.ip().is_loopback() && !args.allow_remote {
            bail!(
                "--listen {addr}: not a loopback address; the server has no authentication, so it \
                 listens on 127.0.0.1 / ::1 only unless --allow-remote is given"
            );
        }
    }
    let stop = stop_flag()?;
    let kb = args.framework.load_kb()?;
    let config = args.framework.config()?;
    let t = Instant::now();
    let framework = args.framework.build(&config, kb, global)?;
    let stages = framework.stages();
    eprintln!(
        "tog serve: framework {} ({} → {} → {} → {}) loaded in {:.2} s (SIMD kernels: {})",
        framework.name(),
        stages.segmenter,
        stages.recognizer,
        stages.affordance,
        stages.proposer,
        t.elapsed().as_secs_f64(),
        tog_nn::simd::path_name()
    );
    let mut handler = Handler::new(&framework, &args.framework, args.cache_scenes);
    match args.listen {
        Some(addr) => http::serve(addr, &mut handler, args.max_request_bytes, &stop)?,
        None => lines::serve(&mut handler, args.max_request_bytes, &stop)?,
    }
    eprintln!("tog serve: stopped");
    Ok(ExitCode::SUCCESS)
}

/// Writes one response line to stdout.
fn write_line(v: &Value) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, v).context("writing a response")?;
    out.write_all(b"\n").context("writing a response")?;
    out.flush().context("writing a response")
}

/// Whether a signal asked the server to stop.
fn stopping(stop: &AtomicBool) -> bool {
    stop.load(Ordering::SeqCst)
}
