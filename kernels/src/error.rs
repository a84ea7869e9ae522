//! Error type of the kernels crate.

/// Everything that can go wrong in a kernel: all of it is bad input.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum KernelError {
    /// Two masks (or a mask and a buffer) that must share a size do not.
    #[error("size mismatch: expected {expected_w}x{expected_h}, got {got_w}x{got_h}")]
    SizeMismatch {
        /// Expected width in pixels.
        expected_w: usize,
        /// Expected height in pixels.
        expected_h: usize,
        /// Actual width in pixels.
        got_w: usize,
        /// Actual height in pixels.
        got_h: usize,
    },
    /// A buffer's length does not match `width * height`.
    #[error("buffer length {got} does not match {width}x{height} = {expected}")]
    BufferLength {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A run-length encoding that cannot be decoded.
    #[error("invalid RLE: {0}")]
    InvalidRle(String),
    /// Any other malformed argument (NaN coordinates, negative sizes, …).
    #[error("invalid input: {0}")]
    InvalidInput(String),
}

/// Result alias of the kernels crate.
pub type Result<T> = std::result::Result<T, KernelError>;
