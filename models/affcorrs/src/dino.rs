//! DINO v1 ViT (S/8, B/8) as AffCorrs runs it.
//!
//! - [`Dino`]: the network on `tog_nn`'s dense layers, loading
//!   `timm/vit_small_patch8_224.dino` / torch-hub `dino_deitsmall8_pretrain.pth`
//!   names; a patch-stride override (AffCorrs: 4, grid `1 + (H − 8)/4`);
//! - [`pos_embed`]: the bicubic position-embedding interpolation of the
//!   AffCorrs extractor (`_fix_pos_enc`: A = −0.75, align_corners=False,
//!   scale factor `(n + 0.1)/G` used as given);
//! - taps ([`BlockTap`] → [`BlockFeatures`]) for any block's q/k/v facets
//!   (`(B, heads, T, head_dim)`, as the reference's hooks), output tokens and
//!   attention probabilities (CLS row or full); the forward stops after the
//!   last tapped block;
//! - attention computed head by head and row block by row block: never more
//!   than one `rows × T` score block per thread (see `attention`).
//!
//! The parity test `tests/dino_parity.rs` checks all of it against the
//! reference code (`tools/parity/dino.py`).

mod attention;
mod config;
mod math;
mod model;
pub mod pos_embed;

pub use attention::AttentionProbs;
pub use config::DinoConfig;
pub use model::{BlockFeatures, BlockTap, Dino, DinoEmbedding, DinoFeatures};
