//! Run-time selection of AVX-512F / AVX2 builds of vectorisable loops.
//!
//! A loop written once (an `#[inline(always)]` function the compiler
//! vectorises) is compiled by [`simd_dispatch!`](crate::simd_dispatch) for
//! each [`Path`]: AVX-512F, AVX2 and the baseline target. The plain function
//! runs the fastest build the CPU has ([`Path::best`]); beside it, a module
//! of the same name hands out every build this CPU can run
//! (`name::on(path)`), so tests compare the SIMD builds with the baseline
//! in-process, on whatever machine runs them (tract's way), and the QEMU
//! check (`tools/check_cpu_paths.sh`) comes on top.

use std::fmt;

/// One build of a [`simd_dispatch!`](crate::simd_dispatch) loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Path {
    /// Compiled with AVX-512F enabled (x86-64).
    Avx512f,
    /// Compiled with AVX2 enabled (x86-64).
    Avx2,
    /// The compile target's baseline (SSE2 on x86-64); runs everywhere.
    Baseline,
}

impl Path {
    /// Every path, fastest first: the order dispatch tries them in.
    pub const ALL: [Path; 3] = [Path::Avx512f, Path::Avx2, Path::Baseline];

    /// `"avx512f"`, `"avx2"` or `"baseline"` (benchmark reports, test output).
    pub fn name(self) -> &'static str {
        match self {
            Path::Avx512f => "avx512f",
            Path::Avx2 => "avx2",
            Path::Baseline => "baseline",
        }
    }

    /// Whether this CPU can run the path (detected at run time).
    pub fn is_available(self) -> bool {
        match self {
            Path::Avx512f => has_avx512f(),
            Path::Avx2 => has_avx2(),
            Path::Baseline => true,
        }
    }

    /// The path [`simd_dispatch!`](crate::simd_dispatch) functions take on this CPU.
    pub fn best() -> Path {
        if has_avx512f() {
            Path::Avx512f
        } else if has_avx2() {
            Path::Avx2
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
/// Beside it, `$vis mod $name` holds each build: `$name::on(path)` is the
/// function pointer of `path`'s build when this CPU can run it ([`Path`]),
/// `None` otherwise, so tests can compare every path with the baseline.
#[macro_export]
macro_rules! simd_dispatch {
    ($(#[$doc:meta])* $vis:vis fn $name:ident => $imp:ident ($($arg:ident : $ty:ty),*)) => {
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

            /// The build for `path`, if this CPU can run it.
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
                    #[allow(unreachable_patterns)]
                    _ => None,
                }
            }
        }
    };
}

/// The build [`simd_dispatch!`](crate::simd_dispatch) functions take on
/// this CPU: `"avx512f"`, `"avx2"` or `"baseline"` (for benchmark reports).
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

/// [`tog_testkit::simd::each_path`] for this crate's loops.
#[cfg(test)]
pub(crate) fn each_path(what: &str, mut check: impl FnMut(Path)) {
    tog_testkit::simd::each_path(what, |p| check(own_path(p)));
}

/// [`tog_testkit::simd::assert_same_bits`] for this crate's loops.
#[cfg(test)]
pub(crate) fn assert_same_bits(what: &str, path: Path, got: &[f32], want: &[f32]) {
    tog_testkit::simd::assert_same_bits(what, kit_path(path), got, want);
}

/// [`tog_testkit::simd::compare_paths`] for this crate's loops.
#[cfg(test)]
pub(crate) fn compare_paths(what: &str, mut run: impl FnMut(Path) -> Vec<f32>) -> Vec<f32> {
    tog_testkit::simd::compare_paths(what, |p| run(own_path(p)))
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

    fn halve_impl(x: &mut [f32]) {
        x.iter_mut().for_each(|v| *v *= 0.5);
    }

    crate::simd_dispatch! {
        /// A loop for the macro's own test.
        fn halve => halve_impl(x: &mut [f32])
    }

    #[test]
    fn the_macro_hands_out_exactly_the_available_builds() {
        for p in Path::ALL {
            assert_eq!(halve::on(p).is_some(), p.is_available(), "{p}");
        }
        let mut want = vec![1.0f32, -3.0, 7.5];
        halve(&mut want);
        assert_eq!(want, [0.5, -1.5, 3.75]);
        each_path("halve", |p| {
            let mut got = vec![1.0f32, -3.0, 7.5];
            halve::on(p).expect("an available path has a build")(&mut got);
            assert_same_bits("halve", p, &got, &want);
        });
    }
}
