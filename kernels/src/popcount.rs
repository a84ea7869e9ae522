//! Population counts over word slices, with run-time SIMD dispatch.
//!
//! Scalar reference implementation; SIMD variants are added beside it and
//! chosen at run time.

/// Number of set bits in `words` (scalar reference).
pub fn popcount_scalar(words: &[u64]) -> u64 {
    words.iter().map(|w| w.count_ones() as u64).sum()
}

/// Number of set bits in `a & b` (scalar reference).
pub fn and_popcount_scalar(a: &[u64], b: &[u64]) -> u64 {
    a.iter().zip(b).map(|(x, y)| (x & y).count_ones() as u64).sum()
}

/// Number of set bits in `words`, fastest available path.
pub fn popcount(words: &[u64]) -> u64 {
    popcount_scalar(words)
}

/// Number of set bits in `a & b`, fastest available path.
pub fn and_popcount(a: &[u64], b: &[u64]) -> u64 {
    and_popcount_scalar(a, b)
}
