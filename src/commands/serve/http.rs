//! HTTP/1.1 on a (loopback) address: `POST /predict`, `GET /health`,
//! `GET /version`.
//!
//! Threads: an acceptor; one thread per connection (at most
//! [`MAX_CONNECTIONS`]), which reads its request whole before
//! `--read-timeout-secs` (see [`wire`](super::wire)), answers `/health`,
//! `/version` and every error itself, and hands `POST /predict` bodies to
//! the prediction worker — the caller's thread — through a channel; the
//! worker answers them one at a time in the order they arrived and never
//! touches a socket. On a stop signal the worker finishes and answers the
//! running request, every queued one gets `503 shutting_down`, the acceptor
//! stops, and the server waits (at most the read timeout and a few seconds)
//! for the connection threads to finish their answers.

use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use serde_json::Value;

use tog_engine::service::{ErrorKind, Op, Request, ScenePreparer};

use super::state::{State, VersionInfo};
use super::wire::{self, ReadError};
use super::{error_json, respond, stopping, Log};

/// The most connections served at once; more are answered `503 busy`.
pub const MAX_CONNECTIONS: usize = 64;

/// How the HTTP transport reads requests.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    /// The largest body accepted (`--max-request-bytes`).
    pub limit: usize,
    /// The time a client has to send a whole request (`--read-timeout-secs`);
    /// also the longest a response may take to write.
    pub read_timeout: Duration,
}

/// A prediction for the worker, and where its answer goes.
struct Job {
    what: String,
    body: Vec<u8>,
    reply: mpsc::Sender<(u16, Value)>,
}

/// What every connection thread shares.
struct Shared {
    opts: Options,
    stop: Arc<AtomicBool>,
    log: Arc<Log>,
    state: State,
    version: VersionInfo,
    preparer: Arc<ScenePreparer>,
    /// Open connections.
    active: AtomicUsize,
}

/// An answer: its status, body, error kind and `Allow` header.
struct Answer {
    status: u16,
    body: Value,
    kind: Option<ErrorKind>,
    allow: Option<&'static str>,
}

/// An error answer.
fn error_answer(kind: ErrorKind, message: String) -> Answer {
    Answer {
        status: kind.http_status(),
        body: error_json(Value::Null, kind, message),
        kind: Some(kind),
        allow: None,
    }
}

/// A 200 answer.
fn ok(body: Value) -> Answer {
    Answer {
        status: 200,
        body,
        kind: None,
        allow: None,
    }
}

/// The answer to a request that comes while the server stops.
fn shutting_down() -> Answer {
    error_answer(
        ErrorKind::ShuttingDown,
        "the server is stopping (SIGTERM or SIGINT): the request was not run; send it to the next server".into(),
    )
}

/// The paths the server has, and the method each takes.
const ROUTES: [(&str, &str); 4] = [
    ("/predict", "POST"),
    ("/scene", "POST"),
    ("/health", "GET"),
    ("/version", "GET"),
];

/// The prefix of `GET /scene/ID`.
const SCENE_STATE: &str = "/scene/";

/// The answer to `req` (a prediction runs through `jobs`).
fn route(sh: &Shared, req: wire::HttpRequest, jobs: &mpsc::Sender<Job>) -> Answer {
    let what = format!("{} {}", req.method, req.path);
    let route = ROUTES
        .iter()
        .find(|(p, _)| *p == req.path)
        .copied()
        .or_else(|| {
            (req.path.len() > SCENE_STATE.len() && req.path.starts_with(SCENE_STATE))
                .then_some((SCENE_STATE, "GET"))
        });
    let Some((path, allow)) = route else {
        return error_answer(
            ErrorKind::NotFound,
            format!("no {what}: the server has POST /predict, POST /scene, GET /scene/ID, GET /health and GET /version"),
        );
    };
    if req.method != allow {
        let m = format!("{} takes {allow}, not {}", req.path, req.method);
        let mut a = error_answer(ErrorKind::MethodNotAllowed, m);
        a.allow = Some(allow);
        return a;
    }
    if stopping(&sh.stop) {
        return shutting_down();
    }
    match path {
        "/health" => ok(sh.state.health(&sh.preparer)),
        "/version" => ok(sh.version.get()),
        // Scenes are queued for the preparing thread and answered here, at
        // once (logged by the connection, as every request but /predict).
        "/scene" | SCENE_STATE => {
            let r = if path == SCENE_STATE {
                sh.preparer
                    .handle(Request::scene_state(&req.path[SCENE_STATE.len()..]))
            } else {
                match Request::parse(&req.body) {
                    Ok(mut r) => {
                        r.op = Op::Scene;
                        sh.preparer.handle(r)
                    }
                    Err(r) => r,
                }
            };
            Answer {
                status: r.http_status(),
                body: r.to_json(),
                kind: r.error_kind(),
                allow: None,
            }
        }
        _ => {
            let (tx, rx) = mpsc::channel();
            sh.state.queued.fetch_add(1, Ordering::SeqCst);
            let job = Job {
                what,
                body: req.body,
                reply: tx,
            };
            if jobs.send(job).is_err() {
                sh.state.queued.fetch_sub(1, Ordering::SeqCst);
                return shutting_down();
            }
            match rx.recv() {
                Ok((status, body)) => Answer {
                    status,
                    body,
                    kind: None,
                    allow: None,
                },
                // The worker stopped before it took the job: dropped unanswered.
                Err(_) => shutting_down(),
            }
        }
    }
}

/// Serves one connection: reads its request, answers it, closes it.
fn connection(sh: &Shared, stream: &TcpStream, peer: SocketAddr, jobs: &mpsc::Sender<Job>) {
    let timeout = sh.opts.read_timeout;
    let deadline = Instant::now() + timeout;
    let limit = sh.opts.limit;
    // After an error the client may still be sending: what it sends is read
    // and dropped for a while, so that closing does not reset the
    // connection before it reads the answer.
    let mut drain = Some(Instant::now() + Duration::from_secs(1));
    let answer = match wire::read_request(stream, deadline, limit) {
        Ok(req) => {
            drain = None;
            // The worker logs predictions; the rest is logged here.
            if req.path == "/predict" && req.method == "POST" {
                route(sh, req, jobs)
            } else {
                let started = sh.log.start(&format!("{} {}", req.method, req.path));
                let a = route(sh, req, jobs);
                sh.log.done(started, a.kind);
                a
            }
        }
        Err(ReadError::Closed) => return,
        Err(ReadError::Timeout) => {
            eprintln!(
                "tog serve: dropping the connection from {peer}: no whole request within {} s (--read-timeout-secs)",
                timeout.as_secs_f64()
            );
            let m = format!(
                "the request did not arrive whole within {} s (--read-timeout-secs)",
                timeout.as_secs_f64()
            );
            error_answer(ErrorKind::Timeout, m)
        }
        Err(ReadError::Malformed(m)) => error_answer(ErrorKind::BadRequest, m),
        Err(ReadError::TooLarge(n)) => {
            // Read (and drop) what the client still sends, so it gets the answer.
            drain = drain.map(|d| d.max(deadline));
            let m = match n {
                Some(n) => format!("request body of {n} bytes is over the limit of {limit} (--max-request-bytes); send the image as a path, or raise the limit"),
                None => "the request head is over 64 KiB".to_string(),
            };
            error_answer(ErrorKind::TooLarge, m)
        }
    };
    let extra: Vec<(&str, &str)> = answer.allow.iter().map(|a| ("Allow", *a)).collect();
    let text = answer.body.to_string() + "\n";
    // A client that went away gets no answer; the server goes on.
    let sent = wire::respond(stream, answer.status, &extra, &text, timeout, drain);
    if let Err(e) = sent {
        eprintln!("tog serve: writing a response to {peer}: {e}");
    }
}

/// Accepts connections until `closed` (then woken by a connection of its
/// own), each on its own thread.
fn accept(
    listener: TcpListener,
    sh: Arc<Shared>,
    jobs: mpsc::Sender<Job>,
    closed: Arc<AtomicBool>,
) {
    loop {
        let accepted = listener.accept();
        if closed.load(Ordering::SeqCst) {
            return;
        }
        let (stream, peer) = match accepted {
            Ok(c) => c,
            Err(e) => {
                // Out of file descriptors, a connection reset before accept, ...
                eprintln!("tog serve: accepting a connection: {e}");
                std::thread::sleep(Duration::from_millis(100));
                continue;
            }
        };
        if sh.active.load(Ordering::SeqCst) >= MAX_CONNECTIONS {
            let a = error_answer(
                ErrorKind::Busy,
                format!("over {MAX_CONNECTIONS} connections are open; try again later"),
            );
            let text = a.body.to_string() + "\n";
            let _ = wire::respond(&stream, a.status, &[], &text, Duration::from_secs(1), None);
            continue;
        }
        sh.active.fetch_add(1, Ordering::SeqCst);
        let (sh2, jobs2) = (sh.clone(), jobs.clone());
        let spawned = std::thread::Builder::new()
            .name("tog-serve-conn".into())
            .spawn(move || {
                connection(&sh2, &stream, peer, &jobs2);
                sh2.active.fetch_sub(1, Ordering::SeqCst);
            });
        if let Err(e) = spawned {
            eprintln!("tog serve: starting a connection thread: {e}");
            sh.active.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

/// The address a connection to the listening address `addr` goes to (the
/// loopback address for a wildcard one).
fn wake_address(addr: SocketAddr) -> SocketAddr {
    let mut a = addr;
    if a.ip().is_unspecified() {
        a.set_ip(match a {
            SocketAddr::V4(_) => Ipv4Addr::LOCALHOST.into(),
            SocketAddr::V6(_) => Ipv6Addr::LOCALHOST.into(),
        });
    }
    a
}

/// Serves HTTP on `listener` until a stop signal.
pub fn serve(
    listener: TcpListener,
    preparer: Arc<ScenePreparer>,
    version: VersionInfo,
    opts: Options,
    stop: &Arc<AtomicBool>,
    log: &Arc<Log>,
) -> anyhow::Result<()> {
    let addr = listener.local_addr().context("the listening address")?;
    let sh = Arc::new(Shared {
        opts,
        stop: stop.clone(),
        log: log.clone(),
        state: State::default(),
        version,
        preparer: preparer.clone(),
        active: AtomicUsize::new(0),
    });
    let (tx, rx) = mpsc::channel::<Job>();
    let closed = Arc::new(AtomicBool::new(false));
    let (accept_done, acceptor) = mpsc::channel::<()>();
    {
        let (sh, closed) = (sh.clone(), closed.clone());
        std::thread::Builder::new()
            .name("tog-serve-accept".into())
            .spawn(move || {
                accept(listener, sh, tx, closed);
                let _ = accept_done.send(());
            })
            .context("starting the acceptor thread")?;
    }
    eprintln!("tog serve: listening on http://{addr}");
    let result = loop {
        if stopping(stop) {
            break Ok(());
        }
        let job = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(j) => j,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break Err(anyhow!("the acceptor thread died")),
        };
        sh.state.queued.fetch_sub(1, Ordering::SeqCst);
        sh.state.busy.store(true, Ordering::SeqCst);
        let started = log.start(&job.what);
        let r = respond(&preparer, &job.body);
        log.done(started, r.error_kind());
        sh.state.busy.store(false, Ordering::SeqCst);
        // A client that went away: its connection thread is gone, nothing to do.
        let _ = job.reply.send((r.http_status(), r.to_json()));
    };
    // Stopping: the queued requests are answered 503, new ones too.
    let mut refused = 0;
    while let Ok(job) = rx.try_recv() {
        sh.state.queued.fetch_sub(1, Ordering::SeqCst);
        let a = shutting_down();
        let _ = job.reply.send((a.status, a.body));
        refused += 1;
    }
    drop(rx);
    if refused > 0 {
        eprintln!("tog serve: {refused} queued request(s) answered 503 shutting_down");
    }
    closed.store(true, Ordering::SeqCst);
    // Wakes the acceptor, blocked in accept(2), with a connection of our own.
    let _ = TcpStream::connect_timeout(&wake_address(addr), Duration::from_secs(1));
    if acceptor.recv_timeout(Duration::from_secs(2)).is_err() {
        eprintln!("tog serve: the acceptor thread did not stop; leaving it");
    }
    let until = Instant::now() + opts.read_timeout + Duration::from_secs(5);
    while sh.active.load(Ordering::SeqCst) > 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    result
}
