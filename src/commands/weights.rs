//! `tog weights`: list the manifest, pull (download) a model's files, verify them.
//!
//! `list` and `verify` never touch the network. `pull` is the only command
//! of tog that downloads (into the Hugging Face hub cache, or `--cache DIR`).
//! `verify` checks each resolved file's size and SHA-256 where the manifest
//! records a digest; for files without one it reports the size and checks
//! the checkpoint's tensors load as the model expects (missing, mis-shaped
//! and unused tensors from the load report). Exit 1 when anything fails.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use tog_weights::{ModelEntry, ResolvedFiles, Resolver, MANIFEST};

use super::out::print_line;
use crate::GlobalArgs;

/// `tog weights` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum WeightsCommand {
    /// Print the manifest (every model id, hub repository, revision, files) and where each file resolves.
    List,
    /// Download a model's files from the Hugging Face hub into the hub cache.
    Pull(PullArgs),
    /// Check resolved files: SHA-256 and size where known, otherwise that the tensors load.
    Verify(VerifyArgs),
}

/// Arguments of `tog weights pull`.
#[derive(Debug, clap::Args)]
pub struct PullArgs {
    /// Model id from `tog weights list`, e.g. clip-vit-b32.
    pub id: String,
    /// Hub cache directory to download into (default: $HF_HUB_CACHE, $HF_HOME/hub or ~/.cache/huggingface/hub).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
}

/// Arguments of `tog weights verify`.
#[derive(Debug, clap::Args)]
pub struct VerifyArgs {
    /// Model id to verify (default: every model of the manifest).
    pub id: Option<String>,
    /// Skip the tensor load check of files without a recorded digest.
    #[arg(long)]
    pub no_load: bool,
}

/// Runs a `tog weights` subcommand.
pub fn run(cmd: WeightsCommand, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let resolver = Resolver::new(global.weights_dir.clone());
    match cmd {
        WeightsCommand::List => {
            print_line(&serde_json::to_string_pretty(&list(&resolver))?)?;
            Ok(ExitCode::SUCCESS)
        }
        WeightsCommand::Pull(args) => pull(&args, &resolver),
        WeightsCommand::Verify(args) => {
            let entries = selected(args.id.as_deref())?;
            let reports: Vec<Value> = entries
                .iter()
                .map(|e| verify_entry(e, &resolver, !args.no_load))
                .collect();
            let ok = reports.iter().all(|r| r["ok"] == Value::Bool(true));
            print_line(&serde_json::to_string_pretty(
                &json!({ "ok": ok, "models": reports }),
            )?)?;
            Ok(if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
    }
}

/// The manifest entries `id` selects (all when `None`).
pub fn selected(id: Option<&str>) -> anyhow::Result<Vec<&'static ModelEntry>> {
    match id {
        None => Ok(MANIFEST.iter().collect()),
        Some(id) => Ok(vec![tog_weights::entry(id)?]),
    }
}

fn entry_json(e: &ModelEntry) -> Value {
    json!({
        "id": e.id,
        "repo": e.repo,
        "revision": e.revision,
        "weights": e.weights,
        "extra": e.extra,
        "sha256": e.sha256,
        "format": format!("{:?}", e.format),
    })
}

/// The manifest as JSON, with where each file resolves now (`null` when not found).
pub fn list(resolver: &Resolver) -> Value {
    let models: Vec<Value> = MANIFEST
        .iter()
        .map(|e| {
            let mut v = entry_json(e);
            let found: serde_json::Map<String, Value> = e
                .files()
                .map(|f| {
                    let p = resolver
                        .candidates(e, f)
                        .into_iter()
                        .find(|p| p.is_file())
                        .map(|p| json!(p));
                    (f.to_string(), p.unwrap_or(Value::Null))
                })
                .collect();
            v["resolved"] = Value::Object(found);
            v
        })
        .collect();
    json!({
        "weights_dir": resolver.weights_dir,
        "hub_cache": resolver.hub_cache,
        "models": models,
    })
}

fn pull(args: &PullArgs, resolver: &Resolver) -> anyhow::Result<ExitCode> {
    let entry = tog_weights::entry(&args.id)?;
    let mut r = resolver.clone();
    if let Some(c) = &args.cache {
        r.hub_cache = Some(c.clone());
    }
    let files = download(entry, &r)?;
    let paths: serde_json::Map<String, Value> = files
        .paths
        .iter()
        .map(|(f, p)| (f.clone(), json!(p)))
        .collect();
    print_line(&serde_json::to_string_pretty(
        &json!({ "id": entry.id, "repo": entry.repo, "files": paths }),
    )?)?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "download")]
fn download(entry: &ModelEntry, r: &Resolver) -> anyhow::Result<ResolvedFiles> {
    eprintln!(
        "downloading {} ({}@{}) into {}",
        entry.id,
        entry.repo,
        entry.revision,
        r.hub_cache
            .as_deref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "the default hub cache".to_string())
    );
    r.download(entry)
        .with_context(|| format!("pulling {} from {}", entry.id, entry.repo))
}

#[cfg(not(feature = "download"))]
fn download(entry: &ModelEntry, _r: &Resolver) -> anyhow::Result<ResolvedFiles> {
    anyhow::bail!(
        "this tog was built without download support (cargo feature `download`); fetch {:?} from https://huggingface.co/{} into --weights-dir",
        entry.files().collect::<Vec<_>>(),
        entry.repo
    )
}

/// Size and SHA-256 (lower-case hex) of a file.
pub fn file_digest(path: &Path) -> anyhow::Result<(u64, String)> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    sha256_stream(f).with_context(|| format!("reading {}", path.display()))
}

/// Size and SHA-256 (lower-case hex) of everything `r` yields, read in 1 MiB blocks.
pub fn sha256_stream(mut r: impl Read) -> std::io::Result<(u64, String)> {
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut size = 0u64;
    loop {
        let n = r.read(&mut buf)?;
        if n == 0 {
            break;
        }
        size += n as u64;
        hasher.update(&buf[..n]);
    }
    let hex = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    Ok((size, hex))
}

/// Verifies one model's resolved files; the JSON has `ok` and one record per file.
pub fn verify_entry(e: &ModelEntry, resolver: &Resolver, load: bool) -> Value {
    let files = match resolver.resolve(e) {
        Ok(f) => f,
        Err(err) => return json!({ "id": e.id, "ok": false, "error": err.to_string() }),
    };
    let mut ok = true;
    let mut records = Vec::new();
    let mut undigested = Vec::new();
    for (i, name) in e.weights.iter().enumerate() {
        let Some(path) = files.path(name) else {
            continue;
        };
        let want = e.sha256.get(i).copied().flatten();
        let rec = match file_digest(path) {
            Err(err) => {
                ok = false;
                json!({ "file": name, "path": path, "ok": false, "error": format!("{err:#}") })
            }
            Ok((size, got)) => match want {
                Some(w) => {
                    // A manifest digest shorter than 64 digits is a prefix (torchvision's 8).
                    let good = got.len() >= w.len() && got[..w.len()].eq_ignore_ascii_case(w);
                    ok &= good;
                    json!({ "file": name, "path": path, "size": size, "sha256": got,
                            "expected_sha256": w, "ok": good })
                }
                None => {
                    undigested.push(path.to_path_buf());
                    json!({ "file": name, "path": path, "size": size, "sha256": got,
                            "expected_sha256": null, "ok": true })
                }
            },
        };
        records.push(rec);
    }
    let mut out = json!({ "id": e.id, "files": records });
    if load && !undigested.is_empty() {
        match load_check(&files) {
            Ok(v) => out["load"] = v,
            Err(err) => {
                ok = false;
                out["load"] = json!({ "ok": false, "error": format!("{err:#}") });
            }
        }
    }
    out["ok"] = json!(ok);
    out
}

/// Builds the model from the resolved files: every tensor the model needs is
/// present with the right shape (the load report lists the unused ones).
fn load_check(files: &ResolvedFiles) -> anyhow::Result<Value> {
    let report = tog_engine::adapters::load_check(files)?;
    Ok(json!({
        "ok": true,
        "tensors_used": report.used.len(),
        "tensors_unused": report.unused,
    }))
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct T {
        #[command(subcommand)]
        cmd: WeightsCommand,
    }

    /// A reader that yields at most `step` bytes a call.
    struct Steps<'a>(&'a [u8], usize);

    impl Read for Steps<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = self.1.min(buf.len()).min(self.0.len());
            buf[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    #[test]
    fn sha256_matches_fips_vectors() {
        let digest = |data: &[u8], step: usize| {
            let (size, hex) = sha256_stream(Steps(data, step.max(1))).unwrap();
            assert_eq!(size, data.len() as u64);
            hex
        };
        // FIPS 180-4 examples ("abc", the 448-bit message, the empty string).
        assert_eq!(
            digest(b"abc", 1),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let m = b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
        for step in [1, 7, 56, 64] {
            assert_eq!(
                digest(m, step),
                "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
            );
        }
        assert_eq!(
            digest(b"", 1),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        // One million 'a' (more than one read buffer, in uneven reads).
        let a = vec![b'a'; 1_000_000];
        for step in [4096 + 3, 1 << 20] {
            assert_eq!(
                digest(&a, step),
                "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"
            );
        }
    }

    #[test]
    fn argument_handling() {
        let t = T::try_parse_from(["t", "pull", "clip-vit-b32", "--cache", "/c"]).unwrap();
        match t.cmd {
            WeightsCommand::Pull(a) => {
                assert_eq!(a.id, "clip-vit-b32");
                assert_eq!(a.cache, Some(PathBuf::from("/c")));
            }
            other => panic!("{other:?}"),
        }
        assert!(
            T::try_parse_from(["t", "pull"]).is_err(),
            "pull needs an id"
        );
        let t = T::try_parse_from(["t", "verify"]).unwrap();
        assert!(matches!(
            t.cmd,
            WeightsCommand::Verify(VerifyArgs { id: None, .. })
        ));
        assert_eq!(selected(None).unwrap().len(), MANIFEST.len());
        let msg = selected(Some("nope")).unwrap_err().to_string();
        assert!(
            msg.contains("nope") && msg.contains("clip-vit-b32"),
            "{msg}"
        );
        // pull rejects an unknown id before any network access.
        let r = Resolver::default();
        let a = PullArgs {
            id: "nope".into(),
            cache: None,
        };
        assert!(pull(&a, &r)
            .unwrap_err()
            .to_string()
            .contains("unknown model id"));
    }

    #[test]
    fn verify_checks_recorded_digests() {
        // A manifest-shaped entry whose digest is FIPS 180-4's "abc" vector.
        static ENTRY: ModelEntry = ModelEntry {
            id: "test-abc",
            repo: "example/abc",
            revision: "main",
            weights: &["w.bin"],
            extra: &[],
            sha256: &[Some(
                "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad",
            )],
            format: tog_weights::WeightFormat::SafetensorsTransformers,
            url: None,
        };
        let tmp = tempfile::tempdir().unwrap();
        let r = Resolver {
            weights_dir: Some(tmp.path().to_path_buf()),
            hub_cache: None,
        };
        std::fs::write(tmp.path().join("w.bin"), b"abc").unwrap();
        let good = verify_entry(&ENTRY, &r, true);
        assert_eq!(good["ok"], true, "{good}");
        assert_eq!(good["files"][0]["size"], 3);
        assert!(good.get("load").is_none(), "a digest needs no load check");
        std::fs::write(tmp.path().join("w.bin"), b"abd").unwrap();
        let bad = verify_entry(&ENTRY, &r, true);
        assert_eq!(bad["ok"], false, "{bad}");
        assert_eq!(bad["files"][0]["ok"], false);
        // A short digest is a prefix (torchvision's file-name hashes).
        static PREFIX: ModelEntry = ModelEntry {
            sha256: &[Some("BA7816BF")],
            ..ENTRY
        };
        std::fs::write(tmp.path().join("w.bin"), b"abc").unwrap();
        assert_eq!(verify_entry(&PREFIX, &r, true)["ok"], true);
        std::fs::write(tmp.path().join("w.bin"), b"abd").unwrap();
        assert_eq!(verify_entry(&PREFIX, &r, true)["ok"], false);
    }

    #[test]
    fn list_and_verify_resolve_in_the_weights_dir() {
        let tmp = tempfile::tempdir().unwrap();
        let r = Resolver {
            weights_dir: Some(tmp.path().to_path_buf()),
            hub_cache: None,
        };
        let e = tog_weights::entry("clip-vit-b32").unwrap();
        let v = list(&r);
        let m = &v["models"][0];
        assert_eq!(m["id"], "clip-vit-b32");
        assert_eq!(m["resolved"]["model.safetensors"], Value::Null);
        let bad = verify_entry(e, &r, true);
        assert_eq!(bad["ok"], false);
        assert!(bad["error"]
            .as_str()
            .unwrap()
            .contains("tog weights pull clip-vit-b32"));

        // The tiny CLIP fixture stands in for the real files: digest and load check.
        let fx = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/clip/tiny");
        let dir = tmp.path().join("clip-vit-b32");
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["model.safetensors", "tokenizer.json", "config.json"] {
            std::fs::copy(fx.join(f), dir.join(f)).unwrap();
        }
        let v = list(&r);
        assert_eq!(
            v["models"][0]["resolved"]["config.json"],
            json!(dir.join("config.json"))
        );
        let good = verify_entry(e, &r, true);
        assert_eq!(good["ok"], true, "{good}");
        let size = std::fs::metadata(dir.join("model.safetensors"))
            .unwrap()
            .len();
        assert_eq!(good["files"][0]["size"], size);
        assert!(good["load"]["tensors_used"].as_u64().unwrap() > 0);

        // A truncated checkpoint fails the load check.
        std::fs::write(dir.join("model.safetensors"), b"not safetensors").unwrap();
        let broken = verify_entry(e, &r, true);
        assert_eq!(broken["ok"], false, "{broken}");
    }
}
