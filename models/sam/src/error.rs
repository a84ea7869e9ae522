//! Errors of tog-sam, split by concern.

/// Everything that can go wrong in tog-sam.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SamError {
    /// The caller's input (image, prompt, parameter) is unusable; the text says why and what to do.
    #[error("invalid input: {0}")]
    Input(String),
    /// A tensor operation or weight lookup failed (the source, candle's error, names a missing tensor).
    #[error("model")]
    Model(#[from] candle_core::Error),
    /// A mask/box kernel rejected its input.
    #[error("mask kernel")]
    Kernel(#[from] tog_kernels::KernelError),
    /// A feature of the reference that tog-sam does not implement.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The network produced NaN or infinite values (broken weights, or an
    /// overflow): the text says which output.
    #[error("non-finite output: {0}")]
    NonFinite(String),
    /// A prompt was given before an image was set on the predictor.
    #[error("no image set: call `SamPredictor::set_image` first")]
    NoImage,
}

/// Result with [`SamError`].
pub type Result<T> = std::result::Result<T, SamError>;

/// Shorthand for an input error.
pub(crate) fn input(msg: impl Into<String>) -> SamError {
    SamError::Input(msg.into())
}
