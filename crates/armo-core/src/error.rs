//! The one error type of the core. Every failure on user data is an [`ArmoError`];
//! panics are reserved for bugs.

use thiserror::Error;

/// Everything that can go wrong in armo-core on user input.
#[derive(Debug, Error)]
pub enum ArmoError {
    /// A model file could not be read from disk.
    #[error("cannot read model file {path}: {source}")]
    Io {
        /// The path that failed.
        path: String,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// A model file is not valid glTF or lacks what armo needs (skin, positions, ...).
    #[error("invalid model file {path}: {message}")]
    ModelFile {
        /// The file, or `<bytes>` for in-memory data.
        path: String,
        /// What was wrong and what would be right.
        message: String,
    },
    /// A body model is internally inconsistent (tree, weights, keypoints, bounds).
    #[error("invalid body model: {0}")]
    InvalidModel(String),
    /// Array shapes that do not agree with each other or with the model.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// A value that is NaN, infinite or out of its allowed range.
    #[error("invalid value: {0}")]
    Value(String),
    /// An optimisation whose loss stopped being finite.
    #[error("{0}")]
    Diverged(String),
    /// A long job stopped because its caller asked it to.
    #[error("cancelled: {0}")]
    Cancelled(String),
}

/// Result alias used throughout the core.
pub type Result<T> = std::result::Result<T, ArmoError>;
