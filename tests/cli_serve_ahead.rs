//! `tog serve` with frames sent ahead of their questions: `POST /scene`
//! (JSON Lines: `"op": "scene"`) is answered at once with the scene's id,
//! the scene is prepared in the background, `GET /scene/ID` (`"op":
//! "scene_state"`) says where it stands, and a question on it gets the
//! answer a request with the image would have got.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::io::{BufRead, BufReader, Write};
use std::time::{Duration, Instant};

use common::server::{Server, DEMO};
use serde_json::{json, Value};

fn http(method: &str, url: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
    let body = body.map(Value::to_string);
    common::server::http(method, &format!("{url}{path}"), body.as_deref())
}

/// The records of a response without their wall times.
fn untimed(v: &Value) -> Vec<Value> {
    v["results"]
        .as_array()
        .unwrap_or_else(|| panic!("no results: {v}"))
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.as_object_mut().unwrap().remove("timings");
            r
        })
        .collect()
}

const QUERIES: &str =
    r#"[{"object": "hammer_01", "task": "handover"}, {"object": "hammer_01", "task": "hitting"}]"#;

fn queries() -> Value {
    serde_json::from_str(QUERIES).unwrap()
}

/// Polls `GET /scene/ID` until the scene is no longer queued or preparing.
fn settled(url: &str, id: &str) -> (u16, Value) {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let (st, v) = http("GET", url, &format!("/scene/{id}"), None);
        if !(v["state"] == "queued" || v["state"] == "preparing") || Instant::now() > until {
            return (st, v);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_frame_sent_ahead_over_http_answers_like_one_sent_with_its_questions() {
    let mut args = DEMO.to_vec();
    args.extend(["--listen", "127.0.0.1:0", "--cache-scenes", "3"]);
    let mut s = Server::start(&args);
    let url = s.base_url();

    // The reference: image and questions in one request.
    let (st, inline) = http(
        "POST",
        &url,
        "/predict",
        Some(&json!({"image": "examples/demo/scene.png", "queries": queries()})),
    );
    assert_eq!(st, 200, "{inline}");

    // The frame first (answered at once), the questions later.
    let (st, v) = http(
        "POST",
        &url,
        "/scene",
        Some(&json!({"id": 1, "scene_id": "view-1", "image": "examples/demo/scene.png"})),
    );
    assert!(st == 202 || st == 200, "{st} {v}");
    assert_eq!((&v["id"], &v["scene_id"]), (&json!(1), &json!("view-1")));
    assert!(
        ["queued", "preparing", "ready"].contains(&v["state"].as_str().unwrap()),
        "{v}"
    );
    // A question right away waits for the preparation and gets the same answer.
    let (st, later) = http(
        "POST",
        &url,
        "/predict",
        Some(&json!({"id": 2, "scene_id": "view-1", "queries": queries()})),
    );
    assert_eq!(st, 200, "{later}");
    assert_eq!(untimed(&later), untimed(&inline));
    let (st, v) = http("GET", &url, "/scene/view-1", None);
    assert_eq!((st, &v["state"]), (200, &json!("ready")), "{v}");

    // Without an id the server names the scene.
    let (_, v) = http(
        "POST",
        &url,
        "/scene",
        Some(&json!({"image": "examples/demo/scene.png"})),
    );
    let id = v["scene_id"].as_str().unwrap().to_string();
    assert!(id.starts_with("scene-"), "{v}");
    assert_eq!(settled(&url, &id).1["state"], "ready");

    // A frame that cannot be decoded fails in the background: the state says
    // so with the error, and a question on it gets that error.
    let (st, v) = http(
        "POST",
        &url,
        "/scene",
        Some(&json!({"scene_id": "bad", "image_base64": "aGVsbG8="})),
    );
    assert!(st == 202 || st == 200, "{st} {v}");
    let (st, v) = settled(&url, "bad");
    assert_eq!((st, &v["state"]), (200, &json!("failed")), "{v}");
    assert_eq!(v["error"]["kind"], "bad_image", "{v}");
    let (st, v) = http(
        "POST",
        &url,
        "/predict",
        Some(&json!({"scene_id": "bad", "queries": queries()})),
    );
    assert_eq!((st, &v["error"]["kind"]), (400, &json!("bad_image")), "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("could not be prepared"),
        "{v}"
    );

    // Refusals, at once and with their reason.
    let (st, v) = http("GET", &url, "/scene/never-sent", None);
    assert_eq!(
        (st, &v["error"]["kind"]),
        (404, &json!("unknown_scene")),
        "{v}"
    );
    let (st, v) = http(
        "POST",
        &url,
        "/scene",
        Some(&json!({"image": "examples/demo/scene.png", "queries": queries()})),
    );
    assert_eq!(
        (st, &v["error"]["kind"]),
        (400, &json!("bad_request")),
        "{v}"
    );
    let (st, v) = http("POST", &url, "/scene", Some(&json!({"scene_id": "x"})));
    assert_eq!(
        (st, &v["error"]["kind"]),
        (400, &json!("bad_request")),
        "{v}"
    );
    let (st, v) = http(
        "POST",
        &url,
        "/scene",
        Some(&json!({"image": "examples/demo/no-such.png"})),
    );
    assert_eq!((st, &v["error"]["kind"]), (400, &json!("bad_image")), "{v}");
    let (st, v) = http("DELETE", &url, "/scene/view-1", None);
    assert_eq!(st, 405, "{v}");
    let (st, v) = http("GET", &url, "/health", None);
    assert_eq!(st, 200);
    assert_eq!(v["scenes_waiting"], 0, "{v}");
    assert!(v["cached_scenes"].as_u64().unwrap() >= 2, "{v}");
}

#[test]
fn json_lines_take_the_same_verbs() {
    let mut s = Server::start(DEMO);
    let lines = [
        json!({"id": 1, "op": "scene", "scene_id": "v", "image": "examples/demo/scene.png"}),
        json!({"id": 2, "scene_id": "v", "queries": queries()}),
        json!({"id": 3, "op": "scene_state", "scene_id": "v"}),
        json!({"id": 4, "image": "examples/demo/scene.png", "queries": queries()}),
        json!({"id": 5, "op": "scene_state", "scene_id": "nope"}),
    ];
    let stdin = s.stdin();
    for l in &lines {
        writeln!(stdin, "{l}").unwrap();
    }
    drop(s.child.stdin.take());
    let out = BufReader::new(s.child.stdout.take().unwrap());
    let answers: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(&l.unwrap()).unwrap())
        .collect();
    assert_eq!(answers.len(), lines.len(), "{answers:?}");
    assert_eq!(answers[0]["scene_id"], "v");
    assert!(answers[0]["state"].is_string(), "{}", answers[0]);
    assert_eq!(untimed(&answers[1]), untimed(&answers[3]));
    assert_eq!(answers[2]["state"], "ready");
    assert_eq!(answers[4]["error"]["kind"], "unknown_scene");
}
