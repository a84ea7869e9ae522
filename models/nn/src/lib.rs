//! tog-nn: the neural-network building blocks tog's model crates share.
//!
//! candle gives us tensors, safetensors loading and `VarBuilder`; this crate
//! adds what it lacks or does slowly on CPU:
//!
//! - [`alloc`]: malloc settings for programs that run the models (freed
//!   buffers are reused instead of going back to the kernel);
//! - [`gemm`]: a bounds-checked, strided f32 matrix product on the `gemm` crate
//!   (runtime AVX2/AVX-512 dispatch on x86-64, NEON on aarch64), with optional accumulation so a bias can
//!   be fused into the product;
//! - [`dense`]: transformer layers on plain row-major `f32` buffers
//!   (linear with fused bias, fused QKV, layer norm, QuickGELU, residual add,
//!   multi-head attention without materialised head transposes);
//! - [`conv`]: 2-D convolution (im2col-tiled GEMM, folded batch norm, fused
//!   bias / residual / ReLU) and pooling on channels-last maps;
//! - [`fastmath`]: a vectorisable `exp` (a few ulp) and lane folds;
//! - [`simd`]: `simd_dispatch!`, run-time AVX-512F / AVX2 builds of vectorisable
//!   loops and hand-written NEON builds on aarch64, each build also reachable
//!   by its [`simd::Path`] so tests compare them;
//! - [`resize`]: PIL-exact bicubic resizing of 8-bit images;
//! - [`interpolate`]: PyTorch-exact bilinear resizing of `f32` maps;
//! - [`taps`]: named intermediate outputs and their comparison with a
//!   reference's (what `tog parity` reports);
//! - [`roi_align`]: torchvision-exact RoIAlign on channels-last maps
//!   (torchvision's [`csrc/ops/cpu/roi_align_kernel.cpp`](https://github.com/pytorch/vision/blob/cfa26f222842b270ffda2bc7b03305ffafd85417/torchvision/csrc/ops/cpu/roi_align_kernel.cpp)).
//!
//! The parity-test helpers (tolerance tiers, fixtures, random weights, the
//! bench servers' loop) live in the unpublished `tog-testkit` crate, a
//! dev-dependency of the crates whose tests use them.

#![warn(missing_docs)]

pub mod alloc;
pub mod conv;
pub mod dense;
pub mod fastmath;
pub mod gemm;
pub mod interpolate;
pub mod resize;
pub mod roi_align;
pub mod simd;
pub mod taps;

pub use candle_core;
pub use candle_nn;
