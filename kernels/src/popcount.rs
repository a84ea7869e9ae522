//! Population counts over word slices, with run-time SIMD dispatch.
//!
//! Every kernel exists as a scalar reference ([`scalar`]), on x86-64 as a
//! hardware-`POPCNT` loop ([`popcnt`]), an AVX2 nibble-table version
//! ([`avx2`]) and an AVX-512 VPOPCNTDQ version ([`avx512`]), and on aarch64
//! as a NEON version ([`neon()`]: `vcntq_u8` byte counts widened pairwise into
//! `u64` lanes). The constructors of the SIMD sets return `None` when the
//! CPU lacks the features (or is of the other architecture), so a
//! [`Kernels`] value only exists for paths this CPU can run. [`best`] picks
//! the fastest available set once and caches it; [`kernels`] hands out the
//! set of any one [`Path`] (and [`available`] all of them), so tests compare
//! every path this CPU has with the scalar reference in-process, and the
//! pairwise `*_with` functions take a set to run on.
//!
//! Two-slice kernels work on the common prefix (`min(a.len(), b.len())`
//! words), like `Iterator::zip`.

use std::sync::OnceLock;

/// Which implementation a [`Kernels`] set uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Path {
    /// Portable Rust (`u64::count_ones` without target features).
    Scalar,
    /// x86-64 `POPCNT` instruction, one word at a time.
    Popcnt,
    /// AVX2: nibble lookup table with `vpshufb`, summed with `vpsadbw`.
    Avx2,
    /// AVX-512F + VPOPCNTDQ: `vpopcntq` on 8 words at a time, masked tails.
    Avx512,
    /// aarch64 NEON: `vcntq_u8` byte counts, 8 words a step, widened with
    /// `vpadalq_u8`/`vpaddlq_u16`/`vpadalq_u32` into `u64` lanes.
    Neon,
}

impl Path {
    /// Every path, scalar first (the order of [`available`]; the fastest
    /// path of each architecture last).
    pub const ALL: [Path; 5] = [
        Path::Scalar,
        Path::Popcnt,
        Path::Avx2,
        Path::Avx512,
        Path::Neon,
    ];

    /// `"scalar"`, `"popcnt"`, `"avx2"`, `"avx512"` or `"neon"` (reports,
    /// test output).
    pub fn name(self) -> &'static str {
        match self {
            Path::Scalar => "scalar",
            Path::Popcnt => "popcnt",
            Path::Avx2 => "avx2",
            Path::Avx512 => "avx512",
            Path::Neon => "neon",
        }
    }
}

impl std::fmt::Display for Path {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A rectangular window over two row-major word buffers of the same row
/// stride: rows `start + r * stride .. + len` for `r in 0..rows`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Index of the first word of the first row.
    pub start: usize,
    /// Words between the starts of consecutive rows.
    pub stride: usize,
    /// Words per row inside the window.
    pub len: usize,
    /// Number of rows.
    pub rows: usize,
}

/// One implementation of every counting kernel, as plain function pointers.
#[derive(Debug, Clone, Copy)]
pub struct Kernels {
    /// Which implementation this is.
    pub path: Path,
    /// Set bits of a slice.
    pub popcount: fn(&[u64]) -> u64,
    /// Set bits of `a & b`.
    pub and_popcount: fn(&[u64], &[u64]) -> u64,
    /// Set bits of `a & !b`.
    pub and_not_popcount: fn(&[u64], &[u64]) -> u64,
    /// Set bits of `a & b` summed over a [`Window`]; rows falling outside
    /// either buffer end the sum (they count as empty).
    pub and_popcount_window: fn(&[u64], &[u64], Window) -> u64,
    /// The pairwise matrices' scan (`pairwise::columns::scan`) compiled
    /// for this path, its popcounts inline.
    pub(crate) pair_scan: PairScan,
}

/// See [`Kernels::pair_scan`].
pub(crate) type PairScan = fn(
    &crate::pairwise::columns::Columns,
    &crate::pairwise::columns::Columns,
    bool,
    std::ops::Range<usize>,
    &mut Vec<crate::pairwise::columns::Hit>,
);

/// Visits the row slices of a window that lie inside both buffers.
#[inline(always)]
fn for_window_rows(a: &[u64], b: &[u64], w: Window, mut f: impl FnMut(&[u64], &[u64])) {
    for r in 0..w.rows {
        let Some(s) = r.checked_mul(w.stride).and_then(|o| o.checked_add(w.start)) else {
            return;
        };
        let Some(e) = s.checked_add(w.len) else {
            return;
        };
        match (a.get(s..e), b.get(s..e)) {
            (Some(x), Some(y)) => f(x, y),
            _ => return,
        }
    }
}

// ---------------------------------------------------------------- scalar

/// Number of set bits in `words` (scalar reference).
pub fn popcount_scalar(words: &[u64]) -> u64 {
    words.iter().map(|w| w.count_ones() as u64).sum()
}

/// Number of set bits in `a & b` (scalar reference).
pub fn and_popcount_scalar(a: &[u64], b: &[u64]) -> u64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x & y).count_ones() as u64)
        .sum()
}

/// Number of set bits in `a & !b` (scalar reference).
pub fn and_not_popcount_scalar(a: &[u64], b: &[u64]) -> u64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x & !y).count_ones() as u64)
        .sum()
}

/// [`Kernels::and_popcount_window`] (scalar reference).
pub fn and_popcount_window_scalar(a: &[u64], b: &[u64], w: Window) -> u64 {
    let mut t = 0;
    for_window_rows(a, b, w, |x, y| t += and_popcount_scalar(x, y));
    t
}

/// The scalar reference set (always available).
pub fn scalar() -> Kernels {
    Kernels {
        path: Path::Scalar,
        popcount: popcount_scalar,
        and_popcount: and_popcount_scalar,
        and_not_popcount: and_not_popcount_scalar,
        and_popcount_window: and_popcount_window_scalar,
        pair_scan: crate::pairwise::columns::scan_scalar,
    }
}

/// The hardware `POPCNT` set, if this CPU has it.
pub fn popcnt() -> Option<Kernels> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("popcnt") {
            return Some(x86::popcnt_kernels());
        }
    }
    None
}

/// The AVX2 set, if this CPU has AVX2 (and POPCNT for short tails).
pub fn avx2() -> Option<Kernels> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            return Some(x86::avx2_kernels());
        }
    }
    None
}

/// The AVX-512 VPOPCNTDQ set, if this CPU has AVX-512F, AVX-512BW (the
/// pair scan's interval kernel) and VPOPCNTDQ.
pub fn avx512() -> Option<Kernels> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vpopcntdq")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            return Some(x86::avx512_kernels());
        }
    }
    None
}

/// The NEON set, if this is an aarch64 CPU with NEON (every aarch64 CPU
/// Rust targets has it; the check is kept like the x86-64 paths' checks).
pub fn neon() -> Option<Kernels> {
    #[cfg(target_arch = "aarch64")]
    {
        if std::arch::is_aarch64_feature_detected!("neon") {
            return Some(neon::neon_kernels());
        }
    }
    None
}

/// The set of `path`, if this CPU can run it.
pub fn kernels(path: Path) -> Option<Kernels> {
    match path {
        Path::Scalar => Some(scalar()),
        Path::Popcnt => popcnt(),
        Path::Avx2 => avx2(),
        Path::Avx512 => avx512(),
        Path::Neon => neon(),
    }
}

/// Every set this CPU can run, scalar first.
pub fn available() -> Vec<Kernels> {
    Path::ALL.into_iter().filter_map(kernels).collect()
}

/// The fastest available set, chosen once (NEON on aarch64; AVX-512, then
/// AVX2, then POPCNT on x86-64; then scalar).
pub fn best() -> &'static Kernels {
    static BEST: OnceLock<Kernels> = OnceLock::new();
    BEST.get_or_init(|| {
        neon()
            .or_else(avx512)
            .or_else(avx2)
            .or_else(popcnt)
            .unwrap_or_else(scalar)
    })
}

/// Number of set bits in `words`, fastest available path.
pub fn popcount(words: &[u64]) -> u64 {
    (best().popcount)(words)
}

/// Number of set bits in `a & b`, fastest available path.
pub fn and_popcount(a: &[u64], b: &[u64]) -> u64 {
    (best().and_popcount)(a, b)
}

/// Number of set bits in `a & !b`, fastest available path.
pub fn and_not_popcount(a: &[u64], b: &[u64]) -> u64 {
    (best().and_not_popcount)(a, b)
}

/// Set bits of `a & b` over a [`Window`], fastest available path.
pub fn and_popcount_window(a: &[u64], b: &[u64], w: Window) -> u64 {
    (best().and_popcount_window)(a, b, w)
}

#[cfg(target_arch = "x86_64")]
mod x86;

#[cfg(target_arch = "aarch64")]
mod neon;
