//! The CLIP byte-level BPE tokenizer, from the hub's `tokenizer.json`.
//!
//! The `tokenizers` crate runs the same pipeline as transformers'
//! `CLIPTokenizer` (NFC, whitespace collapse, lower-case, CLIP's split regex,
//! byte-level BPE with `</w>`, `<|startoftext|> … <|endoftext|>`); we add the
//! 77-token truncation that keeps the end-of-text token last.

use crate::error::{ClipError, Result};
use std::path::Path;
use tokenizers::{Tokenizer, TruncationDirection, TruncationParams, TruncationStrategy};

/// CLIP's context length.
pub const CONTEXT_LENGTH: usize = 77;

/// A loaded CLIP tokenizer.
#[derive(Clone, Debug)]
pub struct ClipTokenizer {
    inner: Tokenizer,
    pad_id: u32,
    context_length: usize,
}

impl ClipTokenizer {
    /// Loads `tokenizer.json`; the error names the file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path)
            .map_err(|e| ClipError::Tokenizer(format!("{}: {e}", path.display())))?;
        Self::from_bytes(&bytes)
            .map_err(|e| ClipError::Tokenizer(format!("{}: {e}", path.display())))
    }

    /// Parses the contents of a `tokenizer.json`.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let mut inner =
            Tokenizer::from_bytes(bytes).map_err(|e| ClipError::Tokenizer(e.to_string()))?;
        let pad_id = inner
            .token_to_id("<|endoftext|>")
            .ok_or_else(|| ClipError::Tokenizer("vocabulary has no <|endoftext|> token".into()))?;
        inner
            .with_truncation(Some(TruncationParams {
                direction: TruncationDirection::Right,
                max_length: CONTEXT_LENGTH,
                strategy: TruncationStrategy::LongestFirst,
                stride: 0,
            }))
            .map_err(|e| ClipError::Tokenizer(e.to_string()))?;
        inner.with_padding(None);
        Ok(Self {
            inner,
            pad_id,
            context_length: CONTEXT_LENGTH,
        })
    }

    /// The id used for padding (`<|endoftext|>`, as transformers pads CLIP).
    pub fn pad_id(&self) -> u32 {
        self.pad_id
    }

    /// Ids of one text with start/end tokens, at most 77 long (end token kept).
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self
            .inner
            .encode(text, true)
            .map_err(|e| ClipError::Tokenizer(format!("{text:?}: {e}")))?;
        Ok(enc.get_ids().to_vec())
    }

    /// Encodes texts and right-pads them with [`Self::pad_id`] to the longest one.
    /// Returns the row-major ids and the common length.
    pub fn encode_batch(&self, texts: &[&str]) -> Result<(Vec<u32>, usize)> {
        let rows: Vec<Vec<u32>> = texts
            .iter()
            .map(|t| self.encode(t))
            .collect::<Result<_>>()?;
        let seq = rows
            .iter()
            .map(Vec::len)
            .max()
            .unwrap_or(0)
            .min(self.context_length);
        let mut ids = Vec::with_capacity(rows.len() * seq);
        for r in rows {
            let n = ids.len();
            ids.extend_from_slice(&r);
            ids.resize(n + seq, self.pad_id);
        }
        Ok((ids, seq))
    }
}
