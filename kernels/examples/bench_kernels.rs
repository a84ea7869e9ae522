//! Our side of `tools/bench/kernels_vs_python.sh`: reads the masks and
//! rectangles the Python side generated, times the named operations
//! (`reps` runs each, reading and conversion excluded) and prints one JSON
//! object of per-run times; writes our outputs next to the data so the
//! script can check both sides computed the same thing.
//!
//! `cargo run --release -p tog-kernels --example bench_kernels -- <dir> <reps> iou_300 ssf_300 encode_300 decode_300 rot`
//!
//! With only `<dir>` it serves stdin instead: one operation per line, one
//! JSON line back (one timed run), so the driver can alternate ours and the
//! reference pair by pair; `info` gives the popcount path and threads.
//!
//! Files (little-endian): `masks_<n>.bin` = `b"TOGM"`, u32 n, h, w, then for
//! each mask `h * ceil(w/64)` u64 row words (BitMask layout);
//! `rects.bin` = `b"TOGR"`, u32 n, then `2n × 5` f64 (`a` then `b`).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tog_kernels::pairwise::{iou_matrix, size_subset_filter};
use tog_kernels::rotated::rotated_iou_pairs;
use tog_kernels::{BitMask, Rle, RotatedRect};

type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn u32_at(b: &[u8], i: usize) -> Res<u32> {
    let s = b.get(i..i + 4).ok_or("truncated header")?;
    Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

fn read_masks(p: &Path) -> Res<Vec<BitMask>> {
    let b = std::fs::read(p)?;
    if b.get(..4) != Some(b"TOGM") {
        return Err(format!("{}: not a mask file", p.display()).into());
    }
    let (n, h, w) = (
        u32_at(&b, 4)? as usize,
        u32_at(&b, 8)? as usize,
        u32_at(&b, 12)? as usize,
    );
    let wpr = BitMask::words_for_width(w);
    let per = h * wpr * 8;
    if b.len() != 16 + n * per {
        return Err(format!("{}: wrong length", p.display()).into());
    }
    (0..n)
        .map(|i| {
            let words = b[16 + i * per..16 + (i + 1) * per]
                .chunks_exact(8)
                .map(|c| u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect();
            Ok(BitMask::from_words(w, h, words)?)
        })
        .collect()
}

fn read_rects(p: &Path) -> Res<(Vec<RotatedRect>, Vec<RotatedRect>)> {
    let b = std::fs::read(p)?;
    if b.get(..4) != Some(b"TOGR") {
        return Err("not a rect file".into());
    }
    let n = u32_at(&b, 4)? as usize;
    let f: Vec<f64> = b[8..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    if f.len() != 10 * n {
        return Err("wrong rect file length".into());
    }
    let r = |k: usize| {
        RotatedRect::new(
            f[5 * k],
            f[5 * k + 1],
            f[5 * k + 2],
            f[5 * k + 3],
            f[5 * k + 4],
        )
    };
    Ok(((0..n).map(r).collect(), (n..2 * n).map(r).collect()))
}

/// Wall times in seconds of `reps` runs of `f`, and the last result.
fn timed<T>(reps: usize, mut f: impl FnMut() -> T) -> (Vec<f64>, T) {
    let t = Instant::now();
    let mut v = f();
    let mut times = vec![t.elapsed().as_secs_f64()];
    for _ in 1..reps.max(1) {
        let t = Instant::now();
        v = f();
        times.push(t.elapsed().as_secs_f64());
    }
    (times, v)
}

fn list<T: std::fmt::Display>(v: &[T]) -> String {
    let s: Vec<String> = v.iter().map(|x| x.to_string()).collect();
    format!("[{}]", s.join(","))
}

/// Runs one operation (`iou_<n>`, `ssf_<n>`, `encode_300`, `decode_300`,
/// `rot`) and returns its JSON fields.
fn run(
    dir: &Path,
    reps: usize,
    op: &str,
    cache: &mut HashMap<String, Vec<BitMask>>,
) -> Res<Vec<String>> {
    let mut out = vec![];
    // Read once per process and lent, not copied, to every timed run:
    // re-reading a 38 MB file, or cloning it, before each run would evict
    // the caches and churn the allocator the reference keeps warm.
    let mask_set = op
        .strip_prefix("iou_")
        .or_else(|| op.strip_prefix("ssf_"))
        .or_else(|| op.ends_with("_300").then_some("300"));
    if let Some(n) = mask_set {
        if !cache.contains_key(n) {
            let m = read_masks(&dir.join(format!("masks_{n}.bin")))?;
            cache.insert(n.to_string(), m);
        }
    }
    let masks_of = |n: &str| -> Res<&Vec<BitMask>> {
        cache
            .get(n)
            .ok_or_else(|| format!("masks_{n}.bin not loaded").into())
    };
    if let Some(n) = op.strip_prefix("iou_") {
        let masks = masks_of(n)?;
        let (t, m) = timed(reps, || iou_matrix(masks));
        out.push(format!("\"{op}\":{}", list(&t)));
        out.push(format!("\"{op}_sum\":{}", m?.iter().sum::<f64>()));
    } else if let Some(n) = op.strip_prefix("ssf_") {
        let masks = masks_of(n)?;
        let (t, keep) = timed(reps, || size_subset_filter(masks, 400, 50_000, 0.75));
        out.push(format!("\"{op}\":{}", list(&t)));
        out.push(format!("\"{op}_keep\":{}", list(&keep?)));
    } else if op == "encode_300" || op == "decode_300" {
        let masks = masks_of("300")?;
        let (t, rles) = timed(reps, || {
            masks.iter().map(Rle::encode).collect::<Result<Vec<_>, _>>()
        });
        let rles = rles?;
        if op == "encode_300" {
            out.push(format!("\"{op}\":{}", list(&t)));
            let mut f = std::fs::File::create(dir.join("ours_rle_300.txt"))?;
            for r in &rles {
                writeln!(f, "{}", r.to_compressed())?;
            }
        } else {
            let (t, dec) = timed(reps, || {
                rles.iter().map(Rle::decode).collect::<Result<Vec<_>, _>>()
            });
            if dec?.iter().zip(masks.iter()).any(|(a, b)| a != b) {
                return Err("decode(encode(m)) != m".into());
            }
            out.push(format!("\"{op}\":{}", list(&t)));
        }
    } else if op == "rot" {
        let (a, b) = read_rects(&dir.join("rects.bin"))?;
        let (t, ious) = timed(reps, || rotated_iou_pairs(&a, &b));
        out.push(format!("\"{op}\":{}", list(&t)));
        let bytes: Vec<u8> = ious?.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(dir.join("ours_rot.bin"), bytes)?;
    } else {
        return Err(format!("unknown op {op}").into());
    }
    Ok(out)
}

/// Answers one command per stdin line with one JSON line: `info` (popcount
/// path and threads), an operation (its fields, one timed run), `quit`.
fn serve(dir: &Path) -> Res<()> {
    use std::io::BufRead;
    let stdout = std::io::stdout();
    let mut cache = HashMap::new();
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let op = line.trim();
        let fields = match op {
            "quit" => break,
            "info" => vec![
                format!("\"simd\":\"{:?}\"", tog_kernels::popcount::best().path),
                format!("\"threads\":{}", rayon::current_num_threads()),
            ],
            _ => run(dir, 1, op, &mut cache)?,
        };
        let mut out = stdout.lock();
        writeln!(out, "{{{}}}", fields.join(","))?;
        out.flush()?;
    }
    Ok(())
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(
        args.get(1)
            .ok_or("usage: bench_kernels <dir> [<reps> <op>...]  (no reps: serve stdin)")?,
    );
    let Some(reps) = args.get(2) else {
        return serve(&dir);
    };
    let reps: usize = reps.parse()?;
    let mut out = vec![];
    for op in &args[3.min(args.len())..] {
        out.extend(run(&dir, reps, op, &mut HashMap::new())?);
    }
    out.push(format!("\"threads\":{}", rayon::current_num_threads()));
    println!("{{{}}}", out.join(","));
    Ok(())
}
