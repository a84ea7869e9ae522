//! tog-affcorrs' errors.

/// What can go wrong in AffCorrs.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AffCorrsError {
    /// An input the algorithm cannot take (sizes, empty data); says what and why.
    #[error("AffCorrs input: {0}")]
    Input(String),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Result with [`AffCorrsError`].
pub type Result<T> = std::result::Result<T, AffCorrsError>;
