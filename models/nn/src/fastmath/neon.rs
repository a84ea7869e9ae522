//! Hand-written NEON (`std::arch::aarch64`) builds of the softmax rows and
//! the exact GELUs, dispatched to on aarch64 by the `neon = …` clauses in
//! [`super`].
//!
//! They give the portable code's bits: every lane runs the scalar code's
//! operations in its order (`vmulq_f32` then `vaddq_f32` where the scalar
//! code writes `p * r + c`, never a fused `vfmaq_f32`; the division is
//! `vdivq_f32`, correctly rounded as `/` is), the magic-number rounding and
//! the exponent bits are the same integer operations on the reinterpreted
//! lanes, and the max / sum folds keep [`super::lane_fold`]'s 16 lanes as
//! four q-registers (element `i` of a row into lane `i mod 16`), the tail
//! and the final fold over the 16 lanes done in scalar code in the same
//! order. The elementwise passes take one q-register at a time; the last
//! `len mod 4` elements go through the same vector code in a zero-padded copy.

use std::arch::aarch64::*;

use super::{ERF_MAX, ERF_P, ERF_Q, EXP_MAX, EXP_MIN, EXP_P, LN2_HI, LN2_LO, LOG2_E, ROUND_MAGIC};

/// 16 consecutive floats in four q-registers: element `i` in lane `i mod 4`
/// of register `i / 4` (so lane `j` of [`super::lane_fold`] is lane `j mod 4`
/// of register `j / 4`).
type V16 = [float32x4_t; 4];

#[inline]
#[target_feature(enable = "neon")]
fn load16(x: &[f32; 16]) -> V16 {
    // SAFETY: `x` holds the 16 floats (64 bytes) `vld1q_f32_x4` reads.
    let v = unsafe { vld1q_f32_x4(x.as_ptr()) };
    [v.0, v.1, v.2, v.3]
}

#[inline]
#[target_feature(enable = "neon")]
fn store16(x: &mut [f32; 16], v: V16) {
    // SAFETY: `x` holds the 16 floats (64 bytes) `vst1q_f32_x4` writes.
    unsafe { vst1q_f32_x4(x.as_mut_ptr(), float32x4x4_t(v[0], v[1], v[2], v[3])) }
}

#[inline]
#[target_feature(enable = "neon")]
fn load4(x: &[f32; 4]) -> float32x4_t {
    // SAFETY: `x` holds the 4 floats (16 bytes) `vld1q_f32` reads.
    unsafe { vld1q_f32(x.as_ptr()) }
}

#[inline]
#[target_feature(enable = "neon")]
fn store4(x: &mut [f32; 4], v: float32x4_t) {
    // SAFETY: `x` holds the 4 floats (16 bytes) `vst1q_f32` writes.
    unsafe { vst1q_f32(x.as_mut_ptr(), v) }
}

/// `x[i] = f(x[i])`, one q-register at a time (a wider unroll runs out of
/// registers for the polynomials' constants, and the cores overlap the
/// iterations anyway); the last `len mod 4` elements through a zero-padded
/// copy, so they take the same vector code.
#[inline]
#[target_feature(enable = "neon")]
fn map_in_place(x: &mut [f32], f: impl Fn(float32x4_t) -> float32x4_t) {
    let (quads, tail) = x.as_chunks_mut::<4>();
    for q in quads {
        store4(q, f(load4(q)));
    }
    if !tail.is_empty() {
        let mut pad = [0f32; 4];
        pad[..tail.len()].copy_from_slice(tail);
        let v = f(load4(&pad));
        store4(&mut pad, v);
        tail.copy_from_slice(&pad[..tail.len()]);
    }
}

/// [`super::lane_fold`] with `vf` (four lanes) and `f` (one) the same
/// operation: 16 lanes in four q-registers over the full groups of 16, then
/// the tail into lanes `0..len mod 16` and the fold over the 16 lanes from
/// `init`, in scalar code in `lane_fold`'s order.
#[inline]
#[target_feature(enable = "neon")]
fn fold16(
    r: &[f32],
    init: f32,
    vf: impl Fn(float32x4_t, float32x4_t) -> float32x4_t,
    f: impl Fn(f32, f32) -> f32,
) -> f32 {
    let mut acc: V16 = [vdupq_n_f32(init); 4];
    let (groups, tail) = r.as_chunks::<16>();
    for g in groups {
        for (a, v) in acc.iter_mut().zip(load16(g)) {
            *a = vf(*a, v);
        }
    }
    let mut lanes = [0f32; 16];
    store16(&mut lanes, acc);
    for (a, &v) in lanes.iter_mut().zip(tail) {
        *a = f(*a, v);
    }
    lanes.iter().fold(init, |a, &v| f(a, v))
}

/// `f32::clamp` on four lanes, as it is written (`if x < min { min }`, then
/// `if x > max { max }`) and as the compiler builds the baseline: compare
/// and select, so a NaN passes through unchanged. (`vmaxq_f32`/`vminq_f32`
/// agree on every other input, and QEMU emulates them far more slowly.)
#[inline]
#[target_feature(enable = "neon")]
fn clamp4(x: float32x4_t, min: f32, max: f32) -> float32x4_t {
    let (lo, hi) = (vdupq_n_f32(min), vdupq_n_f32(max));
    let x = vbslq_f32(vcltq_f32(x, lo), lo, x);
    vbslq_f32(vcgtq_f32(x, hi), hi, x)
}

/// [`super::exp`] on four lanes.
#[inline]
#[target_feature(enable = "neon")]
fn exp4(x: float32x4_t) -> float32x4_t {
    let x = clamp4(x, EXP_MIN, EXP_MAX);
    let magic = vdupq_n_f32(ROUND_MAGIC);
    let t = vaddq_f32(vmulq_f32(x, vdupq_n_f32(LOG2_E)), magic);
    let n_bits = vsubq_s32(
        vreinterpretq_s32_f32(t),
        vdupq_n_s32(ROUND_MAGIC.to_bits() as i32),
    );
    let n = vsubq_f32(t, magic);
    let r = vsubq_f32(
        vsubq_f32(x, vmulq_f32(n, vdupq_n_f32(LN2_HI))),
        vmulq_f32(n, vdupq_n_f32(LN2_LO)),
    );
    let mut p = vdupq_n_f32(EXP_P[0]);
    for &c in &EXP_P[1..] {
        p = vaddq_f32(vmulq_f32(p, r), vdupq_n_f32(c));
    }
    // p·r·r + r + 1, left to right.
    let y = vaddq_f32(
        vaddq_f32(vmulq_f32(vmulq_f32(p, r), r), r),
        vdupq_n_f32(1.0),
    );
    // 2^n: (n + 127) << 23 as the bits of an f32.
    let two_n = vreinterpretq_f32_s32(vshlq_n_s32::<23>(vaddq_s32(n_bits, vdupq_n_s32(127))));
    vmulq_f32(y, two_n)
}

/// [`super::erf`] on four lanes.
#[inline]
#[target_feature(enable = "neon")]
fn erf4(x: float32x4_t) -> float32x4_t {
    let x = clamp4(x, -ERF_MAX, ERF_MAX);
    let x2 = vmulq_f32(x, x);
    let mut p = vdupq_n_f32(ERF_P[0]);
    for &c in &ERF_P[1..] {
        p = vaddq_f32(vmulq_f32(p, x2), vdupq_n_f32(c));
    }
    let mut q = vdupq_n_f32(ERF_Q[0]);
    for &c in &ERF_Q[1..] {
        q = vaddq_f32(vmulq_f32(q, x2), vdupq_n_f32(c));
    }
    vdivq_f32(vmulq_f32(x, p), q)
}

/// [`super::gelu`] on four lanes: `(0.5·x)·(1 + erf(x·(1/√2)))`.
#[inline]
#[target_feature(enable = "neon")]
fn gelu4(x: float32x4_t) -> float32x4_t {
    let e = erf4(vmulq_f32(x, vdupq_n_f32(std::f32::consts::FRAC_1_SQRT_2)));
    vmulq_f32(
        vmulq_f32(vdupq_n_f32(0.5), x),
        vaddq_f32(vdupq_n_f32(1.0), e),
    )
}

/// [`super::softmax_rows`]'s NEON build: per row the 16-lane max (the
/// compare-and-select keeps `a` on ties and NaN as the scalar
/// `if v > a { v } else { a }` does), `exp((v − max)·scale)` in place, the
/// 16-lane sum and the scaling by `1 / Σ`.
///
/// # Safety
/// The CPU must have NEON.
#[target_feature(enable = "neon")]
pub(super) unsafe fn softmax_rows(x: &mut [f32], row: usize, scale: f32) {
    for r in x.chunks_exact_mut(row.max(1)) {
        let max = fold16(
            r,
            f32::NEG_INFINITY,
            |a, v| vbslq_f32(vcgtq_f32(v, a), v, a),
            |a, v| if v > a { v } else { a },
        );
        let (max, scale) = (vdupq_n_f32(max), vdupq_n_f32(scale));
        map_in_place(r, |v| exp4(vmulq_f32(vsubq_f32(v, max), scale)));
        let sum = fold16(r, 0.0, |a, v| vaddq_f32(a, v), |a, v| a + v);
        let inv = vdupq_n_f32(1.0 / sum);
        map_in_place(r, |v| vmulq_f32(v, inv));
    }
}

/// [`super::gelu_in_place`]'s NEON build.
///
/// # Safety
/// The CPU must have NEON.
#[target_feature(enable = "neon")]
pub(super) unsafe fn gelu_in_place(x: &mut [f32]) {
    map_in_place(x, |v| gelu4(v));
}

/// [`super::gelu_shifted_in_place`]'s NEON build: `gelu(v + bias)`.
///
/// # Safety
/// The CPU must have NEON.
#[target_feature(enable = "neon")]
pub(super) unsafe fn gelu_shifted_in_place(x: &mut [f32], bias: f32) {
    let bias = vdupq_n_f32(bias);
    map_in_place(x, |v| gelu4(vaddq_f32(v, bias)));
}
