//! `tog serve` and `tog predict --query` through the binary: JSON Lines on
//! stdin/stdout and HTTP with a real client (ureq), answers equal to
//! `tog predict`'s, 500 requests in a row (malformed ones included) with the
//! process's RSS after the 50th and the last, a second HTTP client queued
//! behind a running request, and SIGTERM in the middle of a request.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::io::{BufRead, BufReader, Write};
use std::process::Command;
use std::time::Instant;

use common::server::{http, root, tiny_networks, Server, DEMO};
use common::{ok_json, strs};
use serde_json::{json, Value};

fn tog(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_tog"))
        .current_dir(root())
        .args(args)
        .output()
        .unwrap()
}

/// `tog predict` on the demo scene for one question.
fn predict(object: &str, task: &str) -> Value {
    let mut args = vec!["predict", "--image", "examples/demo/scene.png"];
    args.extend(DEMO);
    args.extend(["--object", object, "--task", task]);
    ok_json(&tog(&args))
}

/// A record without its wall times (the only field that differs between runs).
fn untimed(v: &Value) -> Value {
    let mut v = v.clone();
    let t = v.as_object_mut().unwrap().remove("timings");
    let t = t.expect("a record has timings");
    for k in [
        "segment_s",
        "ssf_crops_s",
        "recognizer_prepare_s",
        "recognize_s",
        "affordance_s",
        "grasps_s",
        "query_s",
    ] {
        assert!(t[k].as_f64().unwrap() >= 0.0, "timings.{k}: {t}");
    }
    v
}

fn demo_request(id: u64, scene_id: Option<&str>) -> Value {
    json!({
        "id": id,
        "scene_id": scene_id,
        "image": "examples/demo/scene.png",
        "queries": [
            {"object": "hammer_01", "task": "handover"},
            {"object": "hammer_01", "task": "hitting"},
        ],
    })
}

#[test]
fn predict_with_several_queries_prints_one_record_per_query_like_single_runs() {
    let mut args = vec!["predict", "--image", "examples/demo/scene.png"];
    args.extend(DEMO);
    args.extend([
        "--query",
        "hammer_01:handover",
        "--query",
        "mug_01:handover",
        "--query",
        "hammer_01:hitting",
    ]);
    let out = tog(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    let expected = [
        ("hammer_01", "handover"),
        ("mug_01", "handover"),
        ("hammer_01", "hitting"),
    ];
    for (got, (o, t)) in lines.iter().zip(expected) {
        assert_eq!(untimed(got), untimed(&predict(o, t)), "{o}/{t}");
    }
    // The scene work ran once: every record reports the same scene timings.
    assert_eq!(
        lines[0]["timings"]["ssf_crops_s"],
        lines[2]["timings"]["ssf_crops_s"]
    );
    // A malformed question is a usage error naming the form.
    let mut bad = vec!["predict", "--image", "examples/demo/scene.png"];
    bad.extend(DEMO);
    bad.extend(["--query", "hammer_01"]);
    let out = tog(&bad);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("OBJECT:TASK"));
}

#[test]
fn standard_tog_without_its_trained_detector_names_the_flag() {
    let mut args = vec![
        "predict",
        "--image",
        "examples/demo/scene.png",
        "--kb",
        "examples/demo/kb",
    ];
    args.extend([
        "--object",
        "hammer_01",
        "--task",
        "handover",
        "--framework",
        "standard-tog",
    ]);
    args.extend([
        "--segments",
        "examples/demo/segments",
        "--recognizer",
        "mean-colour",
    ]);
    let out = tog(&args);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--maskrcnn-checkpoint") && err.contains("not public"),
        "{err}"
    );
    assert!(out.stdout.is_empty());
}

#[test]
fn serve_over_stdin_answers_like_predict_and_caches_scenes() {
    let mut s = Server::start(DEMO);
    let requests = [
        demo_request(1, Some("frame-1")),
        json!({"id": 2, "scene_id": "frame-1", "queries": [{"object": "mug_01", "task": "handover"}]}),
        json!({"id": 3, "scene_id": "frame-9", "queries": []}),
    ];
    for r in &requests {
        writeln!(s.stdin(), "{r}").unwrap();
    }
    drop(s.child.stdin.take()); // EOF ends the server after the last answer
    let out = s.child.stdout.take().unwrap();
    let answers: Vec<Value> = BufReader::new(out)
        .lines()
        .map(|l| serde_json::from_str(&l.unwrap()).unwrap())
        .collect();
    assert_eq!(answers.len(), 3);
    assert_eq!(answers[0]["id"], 1);
    assert_eq!(
        untimed(&answers[0]["results"][0]),
        untimed(&predict("hammer_01", "handover"))
    );
    assert_eq!(
        untimed(&answers[0]["results"][1]),
        untimed(&predict("hammer_01", "hitting"))
    );
    assert_eq!(
        untimed(&answers[1]["results"][0]),
        untimed(&predict("mug_01", "handover"))
    );
    assert_eq!(answers[2]["error"]["kind"], "unknown_scene");
    assert!(s.wait_exit().success());
}

fn http_post(url: &str, body: &str) -> (u16, Value) {
    http("POST", &format!("{url}/predict"), Some(body))
}

fn http_get(url: &str, path: &str) -> (u16, Value) {
    http("GET", &format!("{url}{path}"), None)
}

fn scene_base64() -> String {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD
        .encode(std::fs::read(root().join("examples/demo/scene.png")).unwrap())
}

#[test]
fn serve_over_http_answers_like_predict_through_500_requests_with_steady_memory() {
    let limit = 100_000usize;
    let limit_s = limit.to_string();
    let mut args = DEMO.to_vec();
    args.extend([
        "--listen",
        "127.0.0.1:0",
        "--max-request-bytes",
        &limit_s,
        "--cache-scenes",
        "2",
    ]);
    let mut s = Server::start(&args);
    let url = s.base_url();

    let (st, health) = http_get(&url, "/health");
    assert_eq!((st, &health["status"]), (200, &json!("ok")));
    let (_, version) = http_get(&url, "/version");
    assert_eq!(version["tog"], env!("CARGO_PKG_VERSION"));
    assert_eq!(version["stages"]["recognizer"], "mean-colour");
    let err = ureq::get(&format!("{url}/nope")).call().unwrap_err();
    assert!(matches!(err, ureq::Error::Status(404, _)));

    let b64 = scene_base64();
    let truncated = &b64[..b64.len() / 2 / 4 * 4];
    let handover = untimed(&predict("hammer_01", "handover"));
    let hitting = untimed(&predict("hammer_01", "hitting"));
    let oversize = format!("{{\"id\": 0, \"pad\": \"{}\"}}", "x".repeat(limit));
    let mut rss_50 = 0;
    for i in 0..500u64 {
        let (body, want): (String, &str) = match i % 10 {
            0 => (demo_request(i, Some(&format!("s{}", i / 10))).to_string(), "ok"),
            1 | 4 | 6 | 8 => (
                json!({"id": i, "scene_id": format!("s{}", i / 10), "queries": [{"object": "hammer_01", "task": "hitting"}]}).to_string(),
                "ok",
            ),
            2 => ("{\"id\": 2, \"queries\": [".to_string(), "bad_request"),
            3 => (json!({"id": i, "image_base64": truncated, "queries": []}).to_string(), "bad_image"),
            5 => (
                json!({"id": i, "scene_id": format!("s{}", i / 10), "queries": [{"object": "wrench_02", "task": "handover"}]}).to_string(),
                "unknown_object",
            ),
            7 => (json!({"id": i, "scene_id": "never-sent", "queries": []}).to_string(), "unknown_scene"),
            _ => (oversize.clone(), "too_large"),
        };
        let (status, v) = http_post(&url, &body);
        if want == "ok" {
            assert_eq!(status, 200, "request {i}: {v}");
            assert_eq!(v["id"], i);
            if i % 10 == 0 {
                assert_eq!(untimed(&v["results"][0]), handover, "request {i}");
            }
            let last = v["results"].as_array().unwrap().last().unwrap();
            assert_eq!(untimed(last), hitting, "request {i}");
        } else {
            assert_eq!(v["error"]["kind"], want, "request {i}: {v}");
            assert!(status >= 400, "request {i}: status {status}");
            assert!(!v["error"]["message"].as_str().unwrap().is_empty());
        }
        if i == 49 {
            rss_50 = s.rss_kib();
        }
    }
    let rss_500 = s.rss_kib();
    println!("RSS after request 50: {rss_50} KiB, after request 500: {rss_500} KiB");
    let ratio = rss_500 as f64 / rss_50 as f64;
    assert!(
        (0.9..=1.1).contains(&ratio),
        "RSS after 50 requests {rss_50} KiB, after 500 {rss_500} KiB"
    );
    // The evicted scene (cache of 2) is gone, the last one is there.
    let (_, v) = http_post(&url, &json!({"scene_id": "s0", "queries": []}).to_string());
    assert_eq!(v["error"]["kind"], "unknown_scene");
    let (st, _) = http_post(&url, &json!({"scene_id": "s49", "queries": []}).to_string());
    assert_eq!(st, 200);
    s.term();
    assert!(s.wait_exit().success());
}

#[test]
fn a_second_http_client_waits_for_the_running_request() {
    let mut args = tiny_networks("8");
    args.extend(["--listen".into(), "127.0.0.1:0".into()]);
    let mut s = Server::start(&strs(&args));
    let url = s.base_url();
    let slow = demo_request(1, None).to_string();
    let u = url.clone();
    let first = std::thread::spawn(move || {
        let r = http_post(&u, &slow);
        (r, Instant::now())
    });
    s.wait_for("request 1 started");
    // While request 1 runs SAM, a second client asks for a scene given as masks.
    let fast = json!({"id": 2, "image": "examples/demo/scene.png", "segments": "examples/demo/segments",
                      "queries": [{"object": "hammer_01", "task": "handover"}]});
    let (st2, v2) = http_post(&url, &fast.to_string());
    let second_done = Instant::now();
    let ((st1, v1), first_done) = first.join().unwrap();
    assert_eq!((st1, st2), (200, 200), "{v1}\n{v2}");
    assert_eq!(v1["results"][0]["stages"]["segmenter"], "sam-amg");
    assert_eq!(v2["id"], 2);
    assert!(
        first_done <= second_done,
        "the second request was answered first"
    );
    s.wait_for("request 2 done");
    assert!(
        s.log.iter().position(|l| l.contains("request 1 done"))
            < s.log.iter().position(|l| l.contains("request 2 started"))
    );
}

#[test]
fn sigterm_mid_request_answers_it_and_exits_0() {
    let args = tiny_networks("8");
    let mut s = Server::start(&strs(&args));
    writeln!(s.stdin(), "{}", demo_request(7, None)).unwrap();
    s.wait_for("request 1 started");
    s.term();
    let out = s.child.stdout.take().unwrap();
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line).unwrap();
    let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"));
    assert_eq!(v["id"], 7);
    assert_eq!(v["results"].as_array().unwrap().len(), 2, "{v}");
    assert!(s.wait_exit().success());
}

#[test]
fn serve_refuses_a_remote_address_without_allow_remote() {
    let mut args = DEMO.to_vec();
    args.extend(["--listen", "0.0.0.0:0"]);
    let mut a = vec!["serve"];
    a.extend(args);
    let out = tog(&a);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--allow-remote"));
}
