//! A `tog serve` process for the serve tests: started from the repository
//! root, its stderr collected line by line by a thread, killed on drop.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

/// The repository root (the serve tests' working directory).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The demo's framework flags (given masks, mean colour: no weights).
pub const DEMO: &[&str] = &[
    "--kb",
    "examples/demo/kb",
    "--segments",
    "examples/demo/segments",
    "--recognizer",
    "mean-colour",
];

/// `method url` (with a JSON `body`): the status, the `Allow` header and the
/// JSON body of the answer (an error status is an answer too).
pub fn call(method: &str, url: &str, body: Option<&str>) -> (u16, Option<String>, Value) {
    let agent = ureq::AgentBuilder::new()
        .timeout(Duration::from_secs(300))
        .build();
    let r = match body {
        Some(b) => agent
            .request(method, url)
            .set("Content-Type", "application/json")
            .send_string(b),
        None => agent.request(method, url).call(),
    };
    let resp = match r {
        Ok(resp) => resp,
        Err(ureq::Error::Status(_, resp)) => resp,
        Err(e) => panic!("{method} {url}: {e}"),
    };
    let status = resp.status();
    let allow = resp.header("Allow").map(str::to_string);
    let text = resp.into_string().unwrap();
    let v = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    (status, allow, v)
}

/// `method url` with `body`: the status and the JSON body.
pub fn http(method: &str, url: &str, body: Option<&str>) -> (u16, Value) {
    let (s, _, v) = call(method, url, body);
    (s, v)
}

/// Flags of a server with real networks: the tiny SAM (`points` per side)
/// and CLIP test checkpoints, the aligned-transfer affordance stage.
pub fn tiny_networks(points: &str) -> Vec<String> {
    let sam = super::fixture_path("sam/tiny_sam.safetensors");
    let cfg = super::fixture_path("sam/tiny_sam_config.json");
    let clip = super::fixture_path("clip/tiny");
    [
        "--kb",
        "examples/demo/kb",
        "--segmenter",
        "sam",
        "--sam-checkpoint",
        super::p(&sam),
        "--sam-config",
        super::p(&cfg),
        "--sam-points-per-side",
        points,
        "--recognizer",
        "clip",
        "--weights-dir",
        super::p(&clip),
        "--affordance",
        "aligned-transfer",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// A running `tog serve`, its stderr lines collected by a thread.
pub struct Server {
    /// The process.
    pub child: Child,
    stderr: mpsc::Receiver<String>,
    /// The stderr lines read so far.
    pub log: Vec<String>,
}

impl Server {
    pub fn start(args: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_tog"))
            .current_dir(root())
            .arg("serve")
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let err = child.stderr.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Server {
            child,
            stderr: rx,
            log: Vec::new(),
        }
    }

    /// Waits for a stderr line containing `needle` and returns it.
    pub fn wait_for(&mut self, needle: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            if let Ok(l) = self.stderr.recv_timeout(Duration::from_millis(200)) {
                self.log.push(l.clone());
                if l.contains(needle) {
                    return l;
                }
            }
        }
        panic!("no stderr line with {needle:?}; got {:?}", self.log)
    }

    pub fn base_url(&mut self) -> String {
        let l = self.wait_for("listening on http://");
        l.rsplit(' ').next().unwrap().to_string()
    }

    pub fn stdin(&mut self) -> &mut ChildStdin {
        self.child.stdin.as_mut().unwrap()
    }

    pub fn rss_kib(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
        line.split_whitespace().nth(1).unwrap().parse().unwrap()
    }

    pub fn term(&self) {
        let st = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
    }

    pub fn wait_exit(mut self) -> std::process::ExitStatus {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(Instant::now() < deadline, "tog serve did not exit");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
