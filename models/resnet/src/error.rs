//! tog-resnet's errors.

/// What can go wrong building or running a ResNet.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ResNetError {
    /// The configuration does not describe a network.
    #[error("ResNet configuration: {message}")]
    Config {
        /// What is wrong.
        message: String,
    },
    /// An input image or tensor the network cannot take.
    #[error("ResNet input: {message}")]
    Input {
        /// What is wrong and how to fix it.
        message: String,
    },
    /// The network asked for something the weights or the tensors could not give.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Result with [`ResNetError`].
pub type Result<T> = std::result::Result<T, ResNetError>;
