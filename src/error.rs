//! The one error type for everything that touches the outside world: files, weights, options, CLI.
//!
//! Engine misuse (wrong shapes inside the tape) panics instead; see the `# Panics` sections of the ops.

use std::path::PathBuf;

/// Errors from I/O, data sets, weights, configuration and the command line.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An image could not be decoded or encoded.
    #[error("{path}: cannot decode/encode image: {reason}")]
    Image { path: PathBuf, reason: String },
    /// A text file (calibration, poses, split, intrinsics…) has a malformed line.
    #[error("{path}:{line}: {reason}")]
    Parse {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// A data set is inconsistent (missing frame, wrong size, …).
    #[error("data: {0}")]
    Data(String),
    /// Weights (safetensors) are missing, unexpected, or have the wrong shape/dtype.
    #[error("weights: {0}")]
    Weights(String),
    /// An option or command-line value is invalid.
    #[error("config: {0}")]
    Config(String),
    /// Training hit a non-finite value or another numeric failure.
    #[error("numeric: {0}")]
    Numeric(String),
    /// A trainable parameter received no gradient (the optimiser refuses to step).
    #[error(
        "parameter `{0}` is trainable but received no gradient (freeze it explicitly with trainable = false)"
    )]
    MissingGradient(String),
}

/// Result alias used across the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Wraps an `std::io::Error` with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A parse error at `path:line`.
    pub fn parse(path: impl Into<PathBuf>, line: usize, reason: impl Into<String>) -> Self {
        Error::Parse {
            path: path.into(),
            line,
            reason: reason.into(),
        }
    }
}
