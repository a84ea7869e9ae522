//! tog-testkit: what tog's tests, parity checks and benchmarks share, kept
//! out of the libraries (a dev-dependency of the crates that use it; never
//! published).
//!
//! - [`compare`] / [`assert_close`] with the [`Tolerance`] tiers of
//!   `docs/conventions.md`: exact for integers and masks, `1e-5` for single layers,
//!   `1e-4` absolute / `1e-3` relative for full encoders. A failure names
//!   the worst element (flat and multi-dimensional index, our value, the
//!   reference value) so a broken layer is easy to find.
//! - [`fixture_path`] / [`fixtures_dir`] / [`load_fixture`]: the workspace's
//!   `tests/fixtures/`, located from this crate's own manifest directory at
//!   compile time, so `cargo test -p <crate>` finds it from any directory.
//! - [`RandomWeights`] builds full-size models with random weights for the
//!   benchmarks (speed does not depend on the values); [`ShapeRecorder`]
//!   logs the tensors a preset asks for.
//! - [`peak_rss_mib`] and [`bench_server`]: the benchmark servers' memory
//!   report and stdin loop (`tools/bench/*`).
//! - [`simd`]: every build of a `tog_nn::simd_dispatch!` loop (`name::on(path)`)
//!   compared with the baseline's bits ([`simd::compare_builds`]), a path the
//!   CPU lacks skipped with a printed line or, where `TOG_SIMD_REQUIRE` names
//!   it, failed, and a path the loop has no build for (NEON, for loops
//!   without a hand-written one) reported ([`simd::each_build`]).

#![warn(missing_docs)]

use candle_core::{DType, Device, Tensor};
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// An accepted difference: `|ours - reference| <= abs + rel * |reference|`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    /// Absolute part.
    pub abs: f64,
    /// Relative part (scaled by the reference value's magnitude).
    pub rel: f64,
}

impl Tolerance {
    /// Integers and masks: bit-for-bit.
    pub const EXACT: Tolerance = Tolerance { abs: 0.0, rel: 0.0 };
    /// One layer in f32.
    pub const LAYER: Tolerance = Tolerance {
        abs: 1e-5,
        rel: 0.0,
    };
    /// A full encoder in f32.
    pub const ENCODER: Tolerance = Tolerance {
        abs: 1e-4,
        rel: 1e-3,
    };
    /// A tolerance of `abs` alone.
    pub const fn abs(abs: f64) -> Self {
        Tolerance { abs, rel: 0.0 }
    }
}

/// The outcome of a comparison: where the largest excess over tolerance is.
#[derive(Clone, Debug)]
pub struct Report {
    /// What was compared.
    pub name: String,
    /// Shape of both tensors.
    pub shape: Vec<usize>,
    /// Number of elements outside tolerance.
    pub failures: usize,
    /// Flat index of the worst element.
    pub worst_index: usize,
    /// Our value there.
    pub ours: f64,
    /// The reference value there.
    pub reference: f64,
    /// Largest absolute difference anywhere.
    pub max_abs: f64,
    /// Mean absolute difference.
    pub mean_abs: f64,
}

impl Report {
    /// The multi-dimensional index of the worst element.
    pub fn worst_position(&self) -> Vec<usize> {
        let mut rest = self.worst_index;
        let mut pos = vec![0; self.shape.len()];
        for (p, d) in pos.iter_mut().zip(&self.shape).rev() {
            *p = rest % d.max(&1);
            rest /= d.max(&1);
        }
        pos
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} of {} elements out of tolerance; worst at {:?} (flat {}): ours {} vs reference {}; max |Δ| {:.3e}, mean |Δ| {:.3e}",
            self.name,
            self.failures,
            self.shape.iter().product::<usize>(),
            self.worst_position(),
            self.worst_index,
            self.ours,
            self.reference,
            self.max_abs,
            self.mean_abs
        )
    }
}

/// Compares two tensors element-wise. Errors (as text) on a shape mismatch.
pub fn compare(
    name: &str,
    ours: &Tensor,
    reference: &Tensor,
    tol: Tolerance,
) -> Result<Report, String> {
    if ours.dims() != reference.dims() {
        return Err(format!(
            "{name}: shape {:?} vs reference {:?}",
            ours.dims(),
            reference.dims()
        ));
    }
    let flat = |t: &Tensor| -> Result<Vec<f64>, String> {
        t.to_dtype(DType::F64)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f64>())
            .map_err(|e| format!("{name}: {e}"))
    };
    let (a, b) = (flat(ours)?, flat(reference)?);
    let mut report = Report {
        name: name.to_string(),
        shape: ours.dims().to_vec(),
        failures: 0,
        worst_index: 0,
        ours: a.first().copied().unwrap_or(0.0),
        reference: b.first().copied().unwrap_or(0.0),
        max_abs: 0.0,
        mean_abs: 0.0,
    };
    let mut worst_excess = f64::NEG_INFINITY;
    let mut sum = 0.0;
    for (i, (&x, &y)) in a.iter().zip(&b).enumerate() {
        let d = (x - y).abs();
        let d = if d.is_nan() { f64::INFINITY } else { d };
        sum += d;
        report.max_abs = report.max_abs.max(d);
        let excess = d - (tol.abs + tol.rel * y.abs());
        if excess > 0.0 {
            report.failures += 1;
        }
        if excess > worst_excess {
            worst_excess = excess;
            report.worst_index = i;
            report.ours = x;
            report.reference = y;
        }
    }
    report.mean_abs = if a.is_empty() {
        0.0
    } else {
        sum / a.len() as f64
    };
    Ok(report)
}

/// Panics with the worst element when `ours` and `reference` differ beyond `tol`
/// (for tests); returns the report so the caller can print the error statistics.
#[allow(clippy::panic)]
pub fn assert_close(name: &str, ours: &Tensor, reference: &Tensor, tol: Tolerance) -> Report {
    match compare(name, ours, reference, tol) {
        Ok(r) if r.failures == 0 => r,
        Ok(r) => panic!("{r}"),
        Err(e) => panic!("{e}"),
    }
}

/// Loads every tensor of a safetensors fixture onto the CPU; panics naming the file on failure.
#[allow(clippy::panic)]
pub fn load_fixture(path: impl AsRef<Path>) -> HashMap<String, Tensor> {
    let path = path.as_ref();
    match candle_core::safetensors::load(path, &Device::Cpu) {
        Ok(t) => t,
        Err(e) => panic!("cannot load fixture {}: {e}", path.display()),
    }
}

/// The workspace's `tests/fixtures/` folder. This crate sits one level below
/// the workspace root (`testkit/`), so the folder is found from its manifest
/// directory, fixed at compile time: no walking up from the current directory.
pub fn fixtures_dir() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")));
    root.join("tests").join("fixtures")
}

/// Path of a workspace fixture, `tests/fixtures/<rel>` (see [`fixtures_dir`]).
pub fn fixture_path(rel: &str) -> PathBuf {
    fixtures_dir().join(rel)
}

/// The process's peak resident set size in MiB (`VmHWM`; −1 where `/proc` has none), for benchmarks.
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(-1.0, |kib| kib / 1024.0)
}

/// A `VarBuilder` backend that hands out N(0, 0.02) values of whatever shape a
/// model asks for, and ones for batch-norm variances (`*running_var`) so
/// folded normalizations stay finite. For benchmarks of full-size models.
pub struct RandomWeights;

impl RandomWeights {
    /// A `VarBuilder` over random weights (f32, CPU).
    pub fn var_builder() -> candle_nn::VarBuilder<'static> {
        candle_nn::VarBuilder::from_backend(Box::new(RandomWeights), DType::F32, Device::Cpu)
    }
}

impl candle_nn::var_builder::SimpleBackend for RandomWeights {
    fn get(
        &self,
        s: candle_core::Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        if name.ends_with("running_var") {
            Tensor::ones(s, dtype, dev)
        } else {
            Tensor::randn(0f32, 0.02, s, dev)?.to_dtype(dtype)
        }
    }
    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        Err(candle_core::Error::CannotFindTensor {
            path: name.to_string(),
        })
    }
    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// The stdin loop of the benchmark servers the paired bench drivers
/// (`tools/bench/*_vs_*.py`) talk to: one command per line, one JSON line
/// back. `info` (the SIMD path, threads and `extra_info`, a string of further
/// `,"key":value` fields), `mem` (peak RSS) and `quit` are answered here;
/// every other line goes to `run`, which returns its JSON line.
pub fn bench_server(
    extra_info: &str,
    mut run: impl FnMut(&str) -> std::result::Result<String, Box<dyn std::error::Error>>,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    use std::io::{BufRead, Write};
    let stdout = std::io::stdout();
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let out = match line.trim() {
            "" => continue,
            "quit" => break,
            "info" => format!(
                "{{\"impl\":\"tog\",\"simd\":\"{}\",\"threads\":{}{extra_info}}}",
                tog_nn::simd::path_name(),
                rayon::current_num_threads()
            ),
            "mem" => format!("{{\"peak_rss_mib\":{:.1}}}", peak_rss_mib()),
            cmd => run(cmd)?,
        };
        let mut o = stdout.lock();
        writeln!(o, "{out}")?;
        o.flush()?;
    }
    Ok(())
}

/// The `(name, shape)` requests a [`ShapeRecorder`] saw, in order.
pub type ShapeRequests = std::sync::Arc<std::sync::Mutex<Vec<(String, Vec<usize>)>>>;

/// A `VarBuilder` backend that hands out zeros of whatever shape a model
/// asks for and records every request: checks that a full-size preset reads
/// exactly the tensors (names and shapes) of the upstream checkpoint, without
/// the weights.
pub struct ShapeRecorder(pub ShapeRequests);

impl ShapeRecorder {
    /// A `VarBuilder` over a new recorder, and the log it fills.
    pub fn var_builder() -> (candle_nn::VarBuilder<'static>, ShapeRequests) {
        let log = ShapeRequests::default();
        let vb = candle_nn::VarBuilder::from_backend(
            Box::new(ShapeRecorder(log.clone())),
            DType::F32,
            Device::Cpu,
        );
        (vb, log)
    }
}

impl candle_nn::var_builder::SimpleBackend for ShapeRecorder {
    fn get(
        &self,
        s: candle_core::Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.0
            .lock()
            .map_err(|_| candle_core::Error::Msg("shape recorder poisoned".into()))?
            .push((name.to_string(), s.dims().to_vec()));
        Tensor::zeros(s, dtype, dev)
    }
    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        Err(candle_core::Error::CannotFindTensor { path: name.into() })
    }
    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// Per-path checks of `tog_nn::simd_dispatch!` loops: each build a loop's
/// `name::on(path)` hands out runs on the same fixed inputs as the baseline
/// and must give the same bits (`docs/conventions.md`, SIMD dispatch).
///
/// ```ignore
/// use tog_testkit::simd::{compare_builds, test_values};
/// let x = test_values(67, 1, 4.0);
/// compare_builds("relu", relu::on, |f| {
///     let mut y = x.clone();
///     f(&mut y);
///     y
/// });
/// ```
///
/// [`compare_builds`](crate::simd::compare_builds) /
/// [`each_build`](crate::simd::each_build) are given the loop's `on`, so they
/// tell a path this CPU lacks (skipped, or failed under `TOG_SIMD_REQUIRE`)
/// from a path the loop has no build for (`Path::Neon` for a loop without a
/// hand-written NEON build: reported, and dispatch runs the baseline build
/// there). The older [`compare_paths`](crate::simd::compare_paths) /
/// [`each_path`](crate::simd::each_path) hand their closure a path and cannot
/// ask the loop, so they leave `Path::Neon` out, with a line saying so.
pub mod simd {
    pub use tog_nn::simd::Path;

    /// Runs `check` once for every build of one loop this CPU has: `on` is
    /// the loop's `name::on` (or a hand-dispatched loop's equivalent), and
    /// `check` gets the path and its build. Prints, for each path, whether
    /// it ran, was skipped because the CPU lacks it (a failure where
    /// `TOG_SIMD_REQUIRE` names it, see [`each_path`]) or is a path the loop
    /// has no build for (dispatch runs the baseline build there); the
    /// baseline must have a build.
    #[allow(clippy::panic)]
    pub fn each_build<F>(
        what: &str,
        on: impl Fn(Path) -> Option<F>,
        mut check: impl FnMut(Path, F),
    ) {
        for p in Path::ALL {
            if !p.is_available() {
                skipped(what, p);
                continue;
            }
            match on(p) {
                Some(f) => {
                    check(p, f);
                    eprintln!("simd {what}: {p} ran");
                }
                None if p == Path::Baseline => panic!("simd {what}: the loop has no baseline build"),
                None => eprintln!(
                    "simd {what}: {p} NOT RUN, this loop has no {p} build (dispatch runs its baseline build)"
                ),
            }
        }
    }

    /// Runs `run` on every build of one loop this CPU has ([`each_build`];
    /// `on` is the loop's `name::on`) and asserts each gives the baseline's
    /// bits; returns the baseline's output.
    #[allow(clippy::panic)]
    pub fn compare_builds<F>(
        what: &str,
        on: impl Fn(Path) -> Option<F>,
        mut run: impl FnMut(F) -> Vec<f32>,
    ) -> Vec<f32> {
        let Some(baseline) = on(Path::Baseline) else {
            panic!("simd {what}: the loop has no baseline build");
        };
        let want = run(baseline);
        each_build(what, on, |p, f| assert_same_bits(what, p, &run(f), &want));
        want
    }

    /// Runs `check` once for every [`Path`] this CPU has and prints, for each
    /// path, whether it ran or was skipped (so a skip is never silent). A path
    /// named in `TOG_SIMD_REQUIRE` (comma-separated name prefixes, e.g.
    /// `avx512,avx2`, or `all`: every path of the compile target's
    /// architecture) that this CPU lacks fails the test instead: a CI
    /// runner known to have AVX-512 sets it so that a detection bug cannot turn
    /// the comparison into a skip.
    ///
    /// `check` cannot tell this function whether its loop has a build for a
    /// path, and only hand-written loops have a `Path::Neon` build, so
    /// `Path::Neon` is left out here with a printed line: compare loops with
    /// [`each_build`] / [`compare_builds`], which ask the loop.
    pub fn each_path(what: &str, mut check: impl FnMut(Path)) {
        for p in Path::ALL {
            if !p.is_available() {
                skipped(what, p);
            } else if p == Path::Neon {
                eprintln!(
                    "simd {what}: {p} NOT RUN by this check (it cannot ask the loop for its {p} build; \
                     tog_testkit::simd::each_build / compare_builds can)"
                );
            } else {
                check(p);
                eprintln!("simd {what}: {p} ran");
            }
        }
    }

    /// Reports that `path` was not run for `what` because this CPU lacks it:
    /// prints the skip line, or fails when `TOG_SIMD_REQUIRE` names the path
    /// (as [`each_path`] does; for hand-dispatched loops outside
    /// `simd_dispatch!` that test their own builds).
    pub fn skipped(what: &str, path: Path) {
        assert!(
            !is_required(path),
            "simd {what}: {path} is required (TOG_SIMD_REQUIRE) but this CPU lacks it"
        );
        if path.is_of_this_target() {
            eprintln!("simd {what}: {path} SKIPPED, not available on this CPU");
        } else {
            eprintln!("simd {what}: {path} SKIPPED, not a path of this architecture");
        }
    }

    /// Whether `TOG_SIMD_REQUIRE` (comma-separated name prefixes, or `all`
    /// for every path of the compile target's architecture) names `path`.
    pub fn is_required(path: Path) -> bool {
        std::env::var("TOG_SIMD_REQUIRE")
            .unwrap_or_default()
            .split(',')
            .map(str::trim)
            .any(|r| {
                (r == "all" && path.is_of_this_target())
                    || (!r.is_empty() && r != "all" && path.name().starts_with(r))
            })
    }

    /// Asserts that `got` (the build of `path`) and `want` (the baseline's) are
    /// the same bits.
    pub fn assert_same_bits(what: &str, path: Path, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "simd {what}: {path} length");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                g.to_bits() == w.to_bits(),
                "simd {what}: {path} gives {g} at {i}, the baseline {w}"
            );
        }
    }

    /// Runs `run` (a loop's build for the given path, on fixed inputs) for
    /// every available path ([`each_path`]: not `Path::Neon`) and asserts
    /// each gives the baseline's bits; returns the baseline's output.
    /// [`compare_builds`] also covers hand-written NEON builds.
    pub fn compare_paths(what: &str, mut run: impl FnMut(Path) -> Vec<f32>) -> Vec<f32> {
        let want = run(Path::Baseline);
        each_path(what, |p| assert_same_bits(what, p, &run(p), &want));
        want
    }

    /// `n` reproducible values in `[-scale, scale]` (xorshift), for the path comparisons.
    pub fn test_values(n: usize, seed: u32, scale: f32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(0x9e37_79b9) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                ((s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0) * scale
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_the_worst_element() {
        let a = Tensor::new(&[[1.0f32, 2.0], [3.0, 4.0]], &Device::Cpu).unwrap();
        let b = Tensor::new(&[[1.0f32, 2.0], [3.5, 4.00001]], &Device::Cpu).unwrap();
        let r = compare("t", &a, &b, Tolerance::ENCODER).unwrap();
        assert_eq!(r.failures, 1);
        assert_eq!(r.worst_position(), vec![1, 0]);
        assert_eq!((r.ours, r.reference), (3.0, 3.5));
        assert!(r.to_string().contains("[1, 0]"));
        assert!(compare(
            "t",
            &a,
            &a.t().unwrap().reshape(4).unwrap(),
            Tolerance::EXACT
        )
        .is_err());
        assert_eq!(compare("t", &a, &a, Tolerance::EXACT).unwrap().failures, 0);
    }

    #[test]
    fn fixtures_are_found_from_the_manifest_not_the_current_directory() {
        let dir = fixtures_dir();
        assert!(dir.is_absolute(), "{}", dir.display());
        assert!(dir.is_dir(), "no fixtures folder at {}", dir.display());
        assert!(!dir
            .components()
            .any(|c| c == std::path::Component::ParentDir));
        let tok = fixture_path("clip/tokenizer/tokenizer.json");
        assert!(tok.is_file(), "{}", tok.display());
        assert_eq!(tok.parent(), Some(dir.join("clip/tokenizer").as_path()));
    }

    #[test]
    fn simd_helpers_compare_bits_and_name_required_paths() {
        use simd::*;
        let x = test_values(9, 3, 2.0);
        assert_eq!(x, test_values(9, 3, 2.0));
        assert!(x.iter().all(|v| v.abs() <= 2.0) && x[0] != x[1]);
        let mut ran = Vec::new();
        let want = compare_paths("copy", |p| {
            ran.push(p);
            x.clone()
        });
        assert_eq!(want, x);
        let checked = |p: &Path| *p != Path::Neon;
        let available = tog_nn::simd::available_paths();
        assert_eq!(
            ran.len(),
            1 + available.iter().filter(|p| checked(p)).count()
        );
        // The loop-aware twins run exactly the builds `on` hands out.
        let mut built = Vec::new();
        let on = |p: Path| (p != Path::Avx2).then_some(p);
        let want = compare_builds("copy", on, |p| {
            built.push(p);
            x.clone()
        });
        assert_eq!(want, x);
        let mut expected = vec![Path::Baseline];
        expected.extend(available.iter().filter(|&&p| p != Path::Avx2));
        assert_eq!(built, expected);
        let no_baseline = std::panic::catch_unwind(|| {
            compare_builds("none", |_| None::<()>, |_| Vec::new());
        });
        assert!(no_baseline.is_err());
        // -0.0 == 0.0 but the bits differ.
        let same = std::panic::catch_unwind(|| {
            assert_same_bits("zero", Path::Baseline, &[0.0], &[-0.0]);
        });
        assert!(same.is_err());
        assert_same_bits("nan", Path::Baseline, &[f32::NAN], &[f32::NAN]);
    }
}
