//! `tog serve`: loads the framework once and answers requests until stopped.
//!
//! Transports: JSON Lines on stdin/stdout (default: one request per line,
//! one response per line, in order; EOF ends the server), or HTTP/1.1 with
//! `--listen HOST:PORT` (`POST /predict` with the request as the body,
//! `POST /scene` and `GET /scene/ID` for frames sent ahead of their
//! questions, `GET /health`, `GET /version`; a wrong method on one of these paths is
//! `405` with an `Allow` header, any other path `404`). The host may be a
//! name (`localhost:8080`); every address it resolves to must be loopback
//! unless `--allow-remote` is given — the server has no authentication —
//! and `--allow-remote` requires `--data-root` and prints a warning.
//!
//! Predictions are answered one at a time in arrival order by one worker;
//! scenes sent ahead (`POST /scene`, JSON Lines `"op": "scene"`) are
//! prepared one at a time, in order, by tog-engine's `ScenePreparer`
//! thread, and a question on one waits until it is ready.
//! Each HTTP connection has its own thread, which must receive the whole
//! request within `--read-timeout-secs` (10 s by default; then `408` and
//! the connection is closed), answers `/health` and `/version` at once even
//! while a prediction runs, and hands complete `/predict` bodies to the
//! worker, which never waits on a client's socket. Every response closes its
//! connection (`Connection: close`). SIGTERM or SIGINT lets the current
//! request finish and be answered; the requests still queued, and any that
//! arrive meanwhile, get `503` with the error kind `shutting_down` (JSON
//! Lines: the lines already read get that error), then the process exits 0.
//!
//! A request is JSON (see [`tog_engine::service::Request`]; tog-engine's
//! [`Session`] answers it, this module is the transport only): `image` (a path) or
//! `image_base64` (PNG/JPEG bytes), optional `segments`, `depth` /
//! `depth_base64` with `intrinsics`, `scene_id` and `queries: [{object,
//! task}]`. The paths must name regular files (`segments`: or a folder of
//! them), checked before anything is opened, so a FIFO or a device is
//! refused instead of blocking; with `--data-root DIR` they must lie under
//! DIR after symbolic links are resolved (relative paths are relative to
//! DIR), and every refusal has the same message (see [`paths`]). With
//! `scene_id` and an image the prepared scene is cached; with `scene_id`
//! alone the cached scene is queried (the cache keeps the last
//! `--cache-scenes` scenes, 8 by default, least recently used evicted). The
//! response is `{"id", "scene_id", "results": [...]}` — each result the
//! record `tog predict` prints — or `{"id", "error": {"kind", "message"}}`.
//! A request over `--max-request-bytes` (64 MiB by default) gets a
//! `too_large` error without being parsed.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, ToSocketAddrs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde_json::Value;

use super::framework_args::FrameworkArgs;
use crate::GlobalArgs;

mod http;
mod lines;
mod state;
mod wire;

use tog_engine::service::{
    ErrorBody, ErrorKind, PathPolicy, Response, ScenePreparer, SegmentsSource, Session,
    DEFAULT_CACHED_SCENES,
};

/// Arguments of `tog serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The framework: knowledge base, stages and their weights (as for `tog predict`).
    #[command(flatten)]
    pub framework: FrameworkArgs,
    /// Serve HTTP/1.1 on this address (e.g. 127.0.0.1:8080 or localhost:8080; port 0 picks a
    /// free one) instead of JSON Lines on stdin/stdout. Every address the host resolves to must
    /// be loopback unless --allow-remote is given.
    #[arg(long, value_name = "HOST:PORT")]
    pub listen: Option<String>,
    /// Accept a --listen address that is not loopback (the server has no authentication;
    /// requires --data-root).
    #[arg(long, requires = "listen", requires = "data_root")]
    pub allow_remote: bool,
    /// Only files under this folder (after resolving symbolic links) may be named by requests;
    /// relative request paths are relative to it. Refusals all read alike, so clients learn
    /// nothing about files outside it.
    #[arg(long, value_name = "DIR")]
    pub data_root: Option<PathBuf>,
    /// Seconds an HTTP client has to send a whole request (head and body); a stalled client's
    /// connection is then answered 408 and closed.
    #[arg(long, value_name = "SECS", default_value_t = 10,
          value_parser = clap::value_parser!(u64).range(1..=86_400))]
    pub read_timeout_secs: u64,
    /// Prepared scenes kept for later requests by `scene_id` (least recently used evicted).
    #[arg(long, default_value_t = DEFAULT_CACHED_SCENES)]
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

/// Counts requests and logs each on stderr (from any thread).
#[derive(Debug, Default)]
struct Log {
    n: AtomicUsize,
}

impl Log {
    fn start(&self, what: &str) -> (usize, Instant) {
        let n = self.n.fetch_add(1, Ordering::SeqCst) + 1;
        eprintln!("tog serve: request {n} started ({what})");
        (n, Instant::now())
    }
    fn done(&self, (n, t): (usize, Instant), kind: Option<ErrorKind>) {
        let outcome = kind.map_or("ok".to_string(), |k| format!("error {k:?}"));
        eprintln!(
            "tog serve: request {n} done in {:.3} s: {outcome}",
            t.elapsed().as_secs_f64()
        );
    }
}

/// The addresses `--listen spec` names, every one loopback unless `allow_remote`.
fn listen_addrs(spec: &str, allow_remote: bool) -> anyhow::Result<Vec<SocketAddr>> {
    let addrs: Vec<SocketAddr> = spec
        .to_socket_addrs()
        .with_context(|| {
            format!("--listen {spec}: expected HOST:PORT (127.0.0.1:8080, localhost:8080, [::1]:8080) with a host that resolves")
        })?
        .collect();
    if addrs.is_empty() {
        bail!("--listen {spec}: the host resolves to no address");
    }
    if !allow_remote {
        if let Some(a) = addrs.iter().find(|a| !a.ip().is_loopback()) {
            bail!(
                "--listen {spec}: {} is not a loopback address; the server has no authentication,                  so it listens on loopback (127.0.0.1, ::1, localhost) only unless --allow-remote                  (with --data-root) is given",
                a.ip()
            );
        }
    }
    Ok(addrs)
}

/// Runs `tog serve`.
pub fn run(args: ServeArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let addrs = match &args.listen {
        Some(spec) => Some(listen_addrs(spec, args.allow_remote)?),
        None => None,
    };
    let policy = PathPolicy::new(args.data_root.as_deref())?;
    if args.allow_remote {
        let root = policy
            .root()
            .map_or("?".into(), |r| r.display().to_string());
        eprintln!(
            "tog serve: warning: --allow-remote: there is no authentication; anyone who can reach              {} can run predictions and read any image under {root}",
            args.listen.as_deref().unwrap_or("the address")
        );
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
    let version = state::VersionInfo::new(&framework);
    let session = Session::new(framework)
        .with_files(policy)
        .with_cached_scenes(args.cache_scenes)
        .with_default_segments(
            args.framework
                .stages
                .segments
                .clone()
                .map(SegmentsSource::Path),
        );
    let preparer = Arc::new(
        ScenePreparer::start(Arc::new(session)).context("starting the scene-preparing thread")?,
    );
    let log = Arc::new(Log::default());
    match addrs {
        Some(addrs) => {
            let spec = args.listen.as_deref().unwrap_or("");
            let listener = TcpListener::bind(&addrs[..])
                .with_context(|| format!("cannot listen on {spec}"))?;
            let opts = http::Options {
                limit: args.max_request_bytes,
                read_timeout: Duration::from_secs(args.read_timeout_secs),
            };
            http::serve(listener, preparer, version, opts, &stop, &log)?
        }
        None => lines::serve(&preparer, args.max_request_bytes, &stop, &log)?,
    }
    eprintln!("tog serve: stopped");
    Ok(ExitCode::SUCCESS)
}

/// The session's response to `body`; its remarks go to the log.
fn respond(preparer: &ScenePreparer, body: &[u8]) -> Response {
    let r = preparer.respond(body);
    for w in r.warnings() {
        eprintln!("tog serve: warning: {w}");
    }
    r
}

/// The error response `{"id", "error": {kind, message}}`.
fn error_json(id: Value, kind: ErrorKind, message: impl Into<String>) -> Value {
    Response::error(id, ErrorBody::new(kind, message)).to_json()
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
