//! `tog serve`'s faults through the binary (issue 23, "nothing lost, nothing
//! hung"): a stalled HTTP client costs only its own connection, `/health` is
//! answered while a prediction runs, paths naming FIFOs, files outside
//! `--data-root` and missing files are refused alike and at once, 405 for a
//! wrong method, `--listen localhost:0`, 503 for queued clients on SIGTERM,
//! `--allow-remote` only with `--data-root`. Every socket has a timeout; only
//! loopback is used.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::server::{call, http, root, tiny_networks, Server, DEMO};
use common::{p, strs};
use serde_json::{json, Value};

fn post(url: &str, body: &Value) -> (u16, Value) {
    http("POST", &format!("{url}/predict"), Some(&body.to_string()))
}

fn get(url: &str, path: &str) -> (u16, Value) {
    http("GET", &format!("{url}{path}"), None)
}

/// `GET /health`, and how long it took.
fn timed_health(url: &str) -> (Duration, Value) {
    let t = Instant::now();
    let (s, v) = get(url, "/health");
    assert_eq!(s, 200, "{v}");
    (t.elapsed(), v)
}

fn demo_request(id: u64) -> Value {
    json!({"id": id, "image": "examples/demo/scene.png",
           "queries": [{"object": "hammer_01", "task": "handover"}]})
}

/// A server whose scenes take seconds: the tiny SAM (16² points) and CLIP checkpoints.
fn slow_networks() -> Vec<String> {
    let mut args = tiny_networks("16");
    args.extend(["--listen".into(), "127.0.0.1:0".into()]);
    args
}

fn with(base: &[&str], more: &[&str]) -> Vec<String> {
    base.iter().chain(more).map(|s| s.to_string()).collect()
}

#[test]
fn a_stalled_client_costs_only_its_own_connection() {
    let args = with(
        DEMO,
        &["--listen", "127.0.0.1:0", "--read-timeout-secs", "2"],
    );
    let mut s = Server::start(&strs(&args));
    let url = s.base_url();
    let addr = url.trim_start_matches("http://").to_string();
    // Content-Length 100000, 5 KB of it, then nothing; the socket held open.
    let mut stalled = TcpStream::connect(&addr).unwrap();
    stalled
        .set_read_timeout(Some(Duration::from_secs(15)))
        .unwrap();
    stalled
        .set_write_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let t0 = Instant::now();
    stalled
        .write_all(b"POST /predict HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n\r\n")
        .unwrap();
    stalled.write_all(&[b' '; 5000]).unwrap();
    // And one that stalls in the middle of its head.
    let mut half_head = TcpStream::connect(&addr).unwrap();
    half_head
        .set_read_timeout(Some(Duration::from_secs(15)))
        .unwrap();
    half_head.write_all(b"GET /heal").unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let (dt, v) = timed_health(&url);
    assert!(dt < Duration::from_secs(1), "/health took {dt:?}");
    assert_eq!(v["status"], "ok");
    // Predictions go on too.
    let (st, v) = post(&url, &demo_request(1));
    assert_eq!(st, 200, "{v}");
    // The stalled connections are answered 408 and closed after the read timeout.
    for (name, mut sock) in [("stalled body", stalled), ("stalled head", half_head)] {
        let mut answer = Vec::new();
        sock.read_to_end(&mut answer)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let answer = String::from_utf8_lossy(&answer);
        assert!(answer.starts_with("HTTP/1.1 408"), "{name}: {answer}");
        assert!(answer.contains("\"timeout\""), "{name}: {answer}");
    }
    let dt = t0.elapsed();
    assert!(
        dt >= Duration::from_millis(1900) && dt < Duration::from_secs(6),
        "dropped after {dt:?}"
    );
    s.wait_for("dropping the connection");
    let (dt, _) = timed_health(&url);
    assert!(dt < Duration::from_secs(1));
}

#[test]
fn health_is_answered_at_once_while_a_prediction_runs() {
    let args = slow_networks();
    let mut s = Server::start(&strs(&args));
    let url = s.base_url();
    let u = url.clone();
    let slow = std::thread::spawn(move || (post(&u, &demo_request(1)), Instant::now()));
    s.wait_for("request 1 started");
    let (dt, v) = timed_health(&url);
    let asked = Instant::now();
    assert!(dt < Duration::from_secs(1), "/health took {dt:?}");
    assert_eq!(v["busy"], true, "{v}");
    let (version_status, version) = get(&url, "/version");
    assert_eq!(version_status, 200);
    assert_eq!(version["stages"]["segmenter"], "sam-amg", "{version}");
    let ((st, v), answered) = slow.join().unwrap();
    assert_eq!(st, 200, "{v}");
    assert!(answered > asked, "the prediction was over before /health");
    let (_, v) = timed_health(&url);
    assert_eq!(v["busy"], false, "{v}");
}

/// Makes a FIFO at `path`.
fn mkfifo(path: &Path) {
    let st = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(st.success(), "mkfifo {}", path.display());
}

#[test]
fn fifos_outside_and_missing_paths_are_refused_alike_and_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::copy(
        root().join("examples/demo/scene.png"),
        data.join("scene.png"),
    )
    .unwrap();
    std::fs::copy(
        root().join("examples/demo/scene.png"),
        dir.path().join("outside.png"),
    )
    .unwrap();
    mkfifo(&data.join("fifo.png"));
    std::os::unix::fs::symlink(dir.path().join("outside.png"), data.join("link.png")).unwrap();
    let args = with(DEMO, &["--listen", "127.0.0.1:0", "--data-root", p(&data)]);
    let mut s = Server::start(&strs(&args));
    let url = s.base_url();

    let outside = dir.path().join("outside.png");
    let probes = [
        "fifo.png".to_string(),
        p(&data.join("fifo.png")).to_string(),
        p(&outside).to_string(),
        "../outside.png".to_string(),
        "link.png".to_string(),
        "missing.png".to_string(),
        "/etc/shadow".to_string(),
        "/etc/no-such-file".to_string(),
    ];
    let mut seen = None;
    for path in &probes {
        let t = Instant::now();
        let (st, v) = post(&url, &json!({"id": 1, "image": path, "queries": []}));
        assert!(
            t.elapsed() < Duration::from_secs(2),
            "{path}: {:?}",
            t.elapsed()
        );
        let msg = v["error"]["message"].as_str().unwrap().replace(path, "P");
        let got = (st, v["error"]["kind"].clone(), msg);
        assert_eq!(got.0, 400, "{path}: {v}");
        match &seen {
            None => seen = Some(got),
            Some(first) => assert_eq!(&got, first, "{path}"),
        }
    }
    let (_, kind, msg) = seen.unwrap();
    assert_eq!(kind, "bad_image");
    assert!(msg.contains("--data-root"), "{msg}");
    // The same for depth; segments outside the root (`/etc`) are refused too.
    let (st, v) = post(
        &url,
        &json!({"image": "scene.png", "depth": "fifo.png",
                "intrinsics": {"fx": 1.0, "fy": 1.0, "ppx": 0.0, "ppy": 0.0}}),
    );
    assert_eq!((st, &v["error"]["kind"]), (400, &json!("bad_image")), "{v}");
    for segs in ["/etc", "..", "fifo.png"] {
        let (st, v) = post(
            &url,
            &json!({"image": "scene.png", "segments": segs, "queries": []}),
        );
        assert_eq!(st, 400, "{segs}: {v}");
        assert!(
            v["error"]["message"]
                .as_str()
                .unwrap()
                .contains("--data-root"),
            "{segs}: {v}"
        );
    }
    // A path under the root (relative to it) works.
    let (st, v) = post(
        &url,
        &json!({"id": 2, "image": "scene.png", "queries": [{"object": "hammer_01", "task": "handover"}]}),
    );
    assert_eq!(st, 200, "{v}");
    s.term();
    assert!(s.wait_exit().success());
}

#[test]
fn json_lines_refuse_a_fifo_at_once_without_a_data_root() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("frame.png");
    mkfifo(&fifo);
    let mut s = Server::start(DEMO);
    let mut stdin = s.child.stdin.take().unwrap();
    writeln!(
        stdin,
        "{}",
        json!({"id": 1, "image": p(&fifo), "queries": []})
    )
    .unwrap();
    writeln!(
        stdin,
        "{}",
        json!({"id": 2, "segments": p(&fifo), "image": "examples/demo/scene.png"})
    )
    .unwrap();
    writeln!(stdin, "{}", demo_request(3)).unwrap();
    drop(stdin);
    let out = s.child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let mut answers = Vec::new();
    for _ in 0..3 {
        let l = rx.recv_timeout(Duration::from_secs(30)).expect("an answer");
        answers.push(serde_json::from_str::<Value>(&l).unwrap());
    }
    assert_eq!(answers[0]["error"]["kind"], "bad_image", "{}", answers[0]);
    assert!(answers[0]["error"]["message"]
        .as_str()
        .unwrap()
        .contains("FIFO"));
    assert_eq!(answers[1]["error"]["kind"], "bad_request", "{}", answers[1]);
    assert!(answers[1]["error"]["message"]
        .as_str()
        .unwrap()
        .contains("FIFO"));
    assert_eq!(answers[2]["id"], 3);
    assert!(answers[2]["results"].is_array(), "{}", answers[2]);
    assert!(s.wait_exit().success());
}

#[test]
fn a_wrong_method_is_405_with_allow_and_an_unknown_path_404() {
    let args = with(DEMO, &["--listen", "localhost:0"]);
    let mut s = Server::start(&strs(&args));
    let url = s.base_url();
    let (st, allow, v) = call("GET", &format!("{url}/predict"), None);
    assert_eq!((st, allow.as_deref()), (405, Some("POST")), "{v}");
    assert_eq!(v["error"]["kind"], "method_not_allowed");
    let (st, allow, _) = call("POST", &format!("{url}/health"), Some("{}"));
    assert_eq!((st, allow.as_deref()), (405, Some("GET")));
    let (st, allow, v) = call("GET", &format!("{url}/nope"), None);
    assert_eq!((st, allow), (404, None));
    assert_eq!(v["error"]["kind"], "not_found");
    // `--listen localhost:0` served all of this.
    let (dt, _) = timed_health(&url);
    assert!(dt < Duration::from_secs(1));
}

#[test]
fn sigterm_answers_the_running_request_and_503s_the_queued_ones() {
    let args = slow_networks();
    let mut s = Server::start(&strs(&args));
    let url = s.base_url();
    let u = url.clone();
    let running = std::thread::spawn(move || post(&u, &demo_request(1)));
    s.wait_for("request 1 started");
    let queued: Vec<_> = (2..4u64)
        .map(|i| {
            let u = url.clone();
            std::thread::spawn(move || post(&u, &demo_request(i)))
        })
        .collect();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (_, v) = timed_health(&url);
        if v["queued"] == 2 {
            break;
        }
        assert!(Instant::now() < deadline, "never 2 queued: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
    s.term();
    let (st, v) = running.join().unwrap();
    assert_eq!(st, 200, "{v}");
    assert!(v["results"].is_array());
    for q in queued {
        let (st, v) = q.join().unwrap();
        assert_eq!(st, 503, "{v}");
        assert_eq!(v["error"]["kind"], "shutting_down", "{v}");
    }
    assert!(s.wait_exit().success());
}

#[test]
fn allow_remote_needs_a_data_root_and_warns() {
    let mut a = vec!["serve"];
    a.extend(DEMO);
    a.extend(["--listen", "127.0.0.1:0", "--allow-remote"]);
    let out = common::tog(&a);
    assert_eq!(out.status.code(), Some(2));
    assert!(common::stderr(&out).contains("--data-root"));
    let args = with(
        DEMO,
        &[
            "--listen",
            "127.0.0.1:0",
            "--allow-remote",
            "--data-root",
            "examples/demo",
        ],
    );
    let mut s = Server::start(&strs(&args));
    s.wait_for("warning: --allow-remote");
    let url = s.base_url();
    let mut req = demo_request(1);
    req["image"] = json!("scene.png"); // relative to the data root
    let (st, v) = post(&url, &req);
    assert_eq!(st, 200, "{v}");
}
