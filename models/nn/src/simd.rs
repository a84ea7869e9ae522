//! Run-time selection of AVX-512F / AVX2 / NEON builds of vectorisable loops.
//!
//! A loop written once (an `#[inline(always)]` function the compiler
//! vectorises) is compiled by [`simd_dispatch!`](crate::simd_dispatch) for
//! each x86-64 [`Path`]: AVX-512F, AVX2 and the baseline target. The plain
//! function runs the fastest build the CPU has ([`Path::best`]); beside it, a
//! module of the same name hands out every build this CPU can run
//! (`name::on(path)`), so tests compare the SIMD builds with the baseline
//! in-process, on whatever machine runs them (tract's way), and the QEMU
//! check (`tools/check_cpu_paths.sh`) comes on top.
//!
//! ## aarch64
//!
//! NEON is part of the aarch64 baseline target, so the baseline build of a
//! portable loop already is NEON code there, and recompiling the same loop
//! "for NEON" would give the baseline again. [`Path::Neon`] is therefore not
//! a recompilation: it is a *hand-written* `std::arch::aarch64` build that a
//! loop names with the macro's `neon = fn_name` clause (the softmax rows, the
//! exact GELUs of [`crate::fastmath`]; tog-sam's `threshold_row` is
//! dispatched by hand beside its AVX2 twin). Those builds use the scalar
//! code's operations in its order (`vmulq_f32`/`vaddq_f32`, never a fused
//! `vfmaq_f32`, and [`crate::fastmath::lane_fold`]'s 16-lane association as
//! four q-registers), so they give the baseline's bits, which the per-path
//! tests check. On aarch64 dispatch takes the NEON build where a loop has
//! one and the baseline build elsewhere; `name::on(Path::Neon)` is `None`
//! for a loop without one, and the tests' reports say so.
//!
//! The loops that stay portable are NEON-vectorised by the compiler. In a
//! release cross-build for `aarch64-unknown-linux-gnu` (rustc 1.96, the
//! tog-nn test binary, `aarch64-linux-gnu-objdump -d`) their baseline builds
//! are four-lane loops: `dense::norm::normalize_rows` sums, centres, squares
//! and scales with `fadd`/`fsub`/`fmul v.4s`; `dense::bias_quick_gelu_rows`
//! runs QuickGELU's `exp` and division on `fmul`/`fadd`/`fdiv v.4s` (the
//! clamp as `fcmgt` + `bsl`); `conv::deform::sample_patches` weights its
//! bilinear taps with `fmul v.4s, v.4s, v.s[0]` and `fadd v.4s`; and
//! `conv2d::relu`, inlined into `Conv2d::forward`, is `fmaxnm v.4s`. None of
//! them contains a fused `fmla`/`fmadd`.
//!
//! Matrix products go through the `gemm` crate, which picks its own NEON
//! kernels: `gemm-common`'s `gemm_def!` takes `neon::gemm_basic` when
//! `is_aarch64_feature_detected!("neon")`, which is a constant on aarch64.
//! The binary holds only that `gemm_f32::gemm::f32::neon::gemm_basic` and
//! its microkernels `gemm_f32::microkernel::neon::f32::x1x1` … `x4x4`
//! (`fmla v.4s, v.4s, v.s[k]`), and tog-nn's gemm tests run them under QEMU
//! (`qemu-aarch64 -d in_asm`).

use std::fmt;

/// One build of a [`simd_dispatch!`](crate::simd_dispatch) loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Path {
    /// Compiled with AVX-512F enabled (x86-64).
    Avx512f,
    /// Compiled with AVX2 enabled (x86-64).
    Avx2,
    /// A hand-written `std::arch::aarch64` NEON build (aarch64 only; the
    /// variant exists everywhere, as the x86-64 ones do, so code naming it
    /// compiles on every target). Only loops with the macro's `neon = …`
    /// clause have one; the others run their baseline build on aarch64.
    Neon,
    /// The compile target's baseline (SSE2 on x86-64, NEON on aarch64); runs everywhere.
    Baseline,
}

impl Path {
    /// Every path, fastest first: the order dispatch tries them in.
    pub const ALL: [Path; 4] = [Path::Avx512f, Path::Avx2, Path::Neon, Path::Baseline];

    /// `"avx512f"`, `"avx2"`, `"neon"` or `"baseline"` (benchmark reports, test output).
    pub fn name(self) -> &'static str {
        match self {
            Path::Avx512f => "avx512f",
            Path::Avx2 => "avx2",
            Path::Neon => "neon",
            Path::Baseline => "baseline",
        }
    }

    /// Whether this CPU can run the path (detected at run time).
    pub fn is_available(self) -> bool {
        match self {
            Path::Avx512f => has_avx512f(),
            Path::Avx2 => has_avx2(),
            Path::Neon => has_neon(),
            Path::Baseline => true,
        }
    }

    /// Whether the path belongs to the compile target's architecture (the
    /// x86-64 paths on x86-64, NEON on aarch64, the baseline everywhere),
    /// whatever this CPU has.
    pub fn is_of_this_target(self) -> bool {
        match self {
            Path::Avx512f | Path::Avx2 => cfg!(target_arch = "x86_64"),
            Path::Neon => cfg!(target_arch = "aarch64"),
            Path::Baseline => true,
        }
    }

    /// The path [`simd_dispatch!`](crate::simd_dispatch) functions take on
    /// this CPU (on aarch64 [`Path::Neon`]: loops with a NEON build run it,
    /// the others their compiler-vectorised baseline build).
    pub fn best() -> Path {
        if has_avx512f() {
            Path::Avx512f
        } else if has_avx2() {
            Path::Avx2
        } else if has_neon() {
            Path::Neon
        } else {
            Path::Baseline
        }
    }
}

impl fmt::Display for Path {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

fn has_avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn has_neon() -> bool {
    #[cfg(target_arch = "aarch64")]
    {
        std::arch::is_aarch64_feature_detected!("neon")
    }
    #[cfg(not(target_arch = "aarch64"))]
    {
        false
    }
}

/// The paths this CPU can run, fastest first (always ends with
/// [`Path::Baseline`]).
pub fn available_paths() -> Vec<Path> {
    Path::ALL.into_iter().filter(|p| p.is_available()).collect()
}

/// Defines `$vis fn $name(args)` running `$imp` (an `#[inline(always)]`
/// function written so the compiler vectorises it) compiled for AVX-512F or
/// AVX2 when the CPU has them, else the baseline build. Without fused
/// multiply-adds in `$imp` every path gives the same bits.
///
/// An optional trailing `, neon = $neon` names a hand-written NEON build:
/// an `unsafe fn` with the same arguments, defined (under
/// `#[cfg(target_arch = "aarch64")]`) beside the macro call, whose safety
/// condition is that the CPU has NEON. On aarch64 the function runs it when
/// NEON is detected; without the clause it runs the baseline build there
/// (see [`crate::simd`] for why no NEON recompilation exists).
///
/// Beside it, `$vis mod $name` holds each build: `$name::on(path)` is the
/// function pointer of `path`'s build when this CPU can run it and the loop
/// has that build ([`Path`]; [`Path::Neon`] only with the clause), `None`
/// otherwise, so tests can compare every path with the baseline.
///
/// ```ignore
/// simd_dispatch! {
///     /// Softmax rows.
///     pub fn softmax_rows => softmax_rows_impl(x: &mut [f32], row: usize, scale: f32),
///         neon = neon::softmax_rows
/// }
/// ```
#[macro_export]
macro_rules! simd_dispatch {
    // `$name::neon()`: the hand-written NEON build, where the loop has one
    // and this CPU has NEON.
    (@neon [] ($($arg:ident : $ty:ty),*)) => {
        /// This loop has no hand-written NEON build (on aarch64 it runs its
        /// baseline build, which the compiler vectorises with NEON).
        #[allow(dead_code)]
        pub(super) fn neon() -> Option<fn($($ty),*)> {
            None
        }
    };
    (@neon [$neon:path] ($($arg:ident : $ty:ty),*)) => {
        /// The hand-written NEON build, if this CPU has NEON (aarch64).
        #[allow(dead_code)]
        pub(super) fn neon() -> Option<fn($($ty),*)> {
            #[cfg(target_arch = "aarch64")]
            if std::arch::is_aarch64_feature_detected!("neon") {
                // SAFETY: NEON was detected at run time, the build's only condition.
                let f: fn($($ty),*) = |$($arg),*| unsafe { $neon($($arg),*) };
                return Some(f);
            }
            None
        }
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident => $imp:ident ($($arg:ident : $ty:ty),*) $(, neon = $neon:path)?) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the feature was detected at run time.
                    return unsafe { $name::avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the feature was detected at run time.
                    return unsafe { $name::avx2($($arg),*) };
                }
            }
            #[cfg(target_arch = "aarch64")]
            if let Some(f) = $name::neon() {
                return f($($arg),*);
            }
            $imp($($arg),*)
        }

        #[doc = concat!(
            "The builds of `", stringify!($name), "()`, one per `tog_nn::simd::Path`: ",
            "`on(path)` hands out those this CPU can run, for tests comparing them."
        )]
        $vis mod $name {
            #[allow(unused_imports)]
            use super::*;

            /// # Safety
            /// The CPU must support AVX-512F.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f")]
            pub(super) unsafe fn avx512($($arg: $ty),*) {
                $imp($($arg),*)
            }

            /// # Safety
            /// The CPU must support AVX2.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            pub(super) unsafe fn avx2($($arg: $ty),*) {
                $imp($($arg),*)
            }

            $crate::simd_dispatch!(@neon [$($neon)?] ($($arg : $ty),*));

            /// The build for `path`, if this CPU can run it and the loop has
            /// it (`Path::Neon`: only a hand-written NEON build).
            // Crates that do not compare the paths of a private loop leave this unused.
            #[allow(dead_code)]
            pub fn on(path: $crate::simd::Path) -> Option<fn($($ty),*)> {
                if !path.is_available() {
                    return None;
                }
                match path {
                    $crate::simd::Path::Baseline => {
                        let f: fn($($ty),*) = |$($arg),*| $imp($($arg),*);
                        Some(f)
                    }
                    #[cfg(target_arch = "x86_64")]
                    $crate::simd::Path::Avx512f => {
                        // SAFETY: `is_available` detected AVX-512F on this CPU.
                        let f: fn($($ty),*) = |$($arg),*| unsafe { avx512($($arg),*) };
                        Some(f)
                    }
                    #[cfg(target_arch = "x86_64")]
                    $crate::simd::Path::Avx2 => {
                        // SAFETY: `is_available` detected AVX2 on this CPU.
                        let f: fn($($ty),*) = |$($arg),*| unsafe { avx2($($arg),*) };
                        Some(f)
                    }
                    $crate::simd::Path::Neon => neon(),
                    #[allow(unreachable_patterns)]
                    _ => None,
                }
            }
        }
    };
}

/// The build [`simd_dispatch!`](crate::simd_dispatch) functions take on
/// this CPU: `"avx512f"`, `"avx2"`, `"neon"` or `"baseline"` (for benchmark
/// reports; `"neon"` means the hand-written NEON builds where a loop has one).
pub fn path_name() -> &'static str {
    Path::best().name()
}

// The path-comparison helpers are tog-testkit's (`tog_testkit::simd`). This
// crate's unit tests are a second build of tog-nn, so their `Path` is not the
// `tog_nn::simd::Path` tog-testkit was built against; these thin wrappers
// convert between the two by name and leave all the logic to tog-testkit.

/// This build's `path` as tog-testkit's.
#[cfg(test)]
fn kit_path(path: Path) -> tog_testkit::simd::Path {
    tog_testkit::simd::Path::ALL
        .into_iter()
        .find(|k| k.name() == path.name())
        .expect("the same paths")
}

/// tog-testkit's `path` as this build's.
#[cfg(test)]
fn own_path(path: tog_testkit::simd::Path) -> Path {
    Path::ALL
        .into_iter()
        .find(|p| p.name() == path.name())
        .expect("the same paths")
}

/// [`tog_testkit::simd::each_build`] for this crate's loops (`on`: a loop's `name::on`).
#[cfg(test)]
pub(crate) fn each_build<F>(
    what: &str,
    on: impl Fn(Path) -> Option<F>,
    mut check: impl FnMut(Path, F),
) {
    tog_testkit::simd::each_build(what, |k| on(own_path(k)), |k, f| check(own_path(k), f));
}

/// [`tog_testkit::simd::assert_same_bits`] for this crate's loops.
#[cfg(test)]
pub(crate) fn assert_same_bits(what: &str, path: Path, got: &[f32], want: &[f32]) {
    tog_testkit::simd::assert_same_bits(what, kit_path(path), got, want);
}

/// [`tog_testkit::simd::compare_builds`] for this crate's loops (`on`: a loop's `name::on`).
#[cfg(test)]
pub(crate) fn compare_builds<F>(
    what: &str,
    on: impl Fn(Path) -> Option<F>,
    run: impl FnMut(F) -> Vec<f32>,
) -> Vec<f32> {
    tog_testkit::simd::compare_builds(what, |k| on(own_path(k)), run)
}

#[cfg(test)]
pub(crate) use tog_testkit::simd::test_values;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_path_is_available_and_baseline_always_is() {
        let paths = available_paths();
        assert_eq!(paths.last(), Some(&Path::Baseline));
        assert_eq!(paths.first(), Some(&Path::best()));
        assert_eq!(path_name(), Path::best().name());
        for p in Path::ALL {
            assert_eq!(paths.contains(&p), p.is_available(), "{p}");
            // A CPU never runs another architecture's path.
            assert!(p.is_of_this_target() || !p.is_available(), "{p}");
        }
        #[cfg(target_arch = "x86_64")]
        {
            assert_eq!(
                Path::Avx2.is_available(),
                std::arch::is_x86_feature_detected!("avx2")
            );
            assert_eq!(
                Path::Avx512f.is_available(),
                std::arch::is_x86_feature_detected!("avx512f")
            );
            assert!(!Path::Neon.is_available() && !Path::Neon.is_of_this_target());
        }
        for p in Path::ALL {
            assert_eq!(own_path(kit_path(p)), p);
            assert_eq!(kit_path(p).is_available(), p.is_available(), "{p}");
        }
        eprintln!(
            "simd paths on this CPU: {paths:?}; dispatch takes {}",
            Path::best()
        );
    }

    /// Every aarch64 CPU has NEON (Advanced SIMD is mandatory in ARMv8-A), so
    /// on aarch64 the NEON path is detected and is the one dispatch takes.
    #[cfg(target_arch = "aarch64")]
    #[test]
    fn on_aarch64_neon_is_detected_and_is_the_best_path() {
        assert!(std::arch::is_aarch64_feature_detected!("neon"));
        assert!(Path::Neon.is_available() && Path::Neon.is_of_this_target());
        assert_eq!(Path::best(), Path::Neon);
        assert_eq!(path_name(), "neon");
        assert_eq!(available_paths(), [Path::Neon, Path::Baseline]);
        assert!(!Path::Avx2.is_available() && !Path::Avx512f.is_of_this_target());
    }

    fn halve_impl(x: &mut [f32]) {
        x.iter_mut().for_each(|v| *v *= 0.5);
    }

    crate::simd_dispatch! {
        /// A loop for the macro's own test (no NEON build).
        fn halve => halve_impl(x: &mut [f32])
    }

    /// `x = -x`, a stand-in for a hand-written NEON build (it only has to be
    /// told apart from the baseline's `halve_impl`).
    #[cfg(target_arch = "aarch64")]
    unsafe fn negate_neon(x: &mut [f32]) {
        x.iter_mut().for_each(|v| *v = -*v);
    }

    crate::simd_dispatch! {
        /// A loop for the macro's own test, with a "NEON build" on aarch64.
        fn halve_or_negate => halve_impl(x: &mut [f32]), neon = negate_neon
    }

    #[test]
    fn the_macro_hands_out_exactly_the_available_builds() {
        for p in Path::ALL {
            // Without a `neon =` clause the loop has no NEON build, even
            // where the CPU has NEON.
            let has = p.is_available() && p != Path::Neon;
            assert_eq!(halve::on(p).is_some(), has, "{p}");
            let with_neon = halve_or_negate::on(p).is_some();
            assert_eq!(with_neon, p.is_available(), "{p} with a neon clause");
        }
        let mut want = vec![1.0f32, -3.0, 7.5];
        halve(&mut want);
        assert_eq!(want, [0.5, -1.5, 3.75]);
        let mut builds = Vec::new();
        each_build("halve", halve::on, |p, f| {
            let mut got = vec![1.0f32, -3.0, 7.5];
            f(&mut got);
            assert_same_bits("halve", p, &got, &want);
            builds.push(p);
        });
        assert_eq!(
            builds,
            available_paths()
                .into_iter()
                .filter(|&p| p != Path::Neon)
                .collect::<Vec<_>>()
        );
        // The clause's build is what `on(Path::Neon)` and, on aarch64, the
        // dispatching function run.
        let mut x = vec![1.0f32, -3.0];
        halve_or_negate(&mut x);
        if Path::best() == Path::Neon {
            assert_eq!(x, [-1.0, 3.0]);
            let mut y = vec![2.0f32];
            halve_or_negate::on(Path::Neon).expect("neon is available")(&mut y);
            assert_eq!(y, [-2.0]);
        } else {
            assert_eq!(x, [0.5, -1.5]);
        }
    }
}
