//! The crate's error type: every fallible function returns [`MotionError`], never panics on user data.

use std::path::PathBuf;

/// Errors of modi-motion. Messages name the file / line / field and the expected vs found value.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// A BVH file could not be parsed; `line` is 1-based (0 = end of file).
    #[error("{file}:{line}: {msg}")]
    Bvh { file: String, line: usize, msg: String },
    /// A skeleton is inconsistent (parents order, names, offsets, fps, feet).
    #[error("invalid skeleton: {0}")]
    Skeleton(String),
    /// A buffer or table has the wrong size.
    #[error("shape mismatch in {what}: expected {expected}, found {found}")]
    Shape { what: String, expected: String, found: String },
    /// NaN or infinity in motion data.
    #[error("non-finite value in {what} at {at}")]
    NonFinite { what: String, at: String },
    /// Any other invalid argument (bad option, degenerate quaternion, unknown joint name, ...).
    #[error("invalid input: {0}")]
    Invalid(String),
    /// Reading or writing a file failed.
    #[error("I/O error on {path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    /// PNG encoding failed.
    #[error("PNG encoding of {path}: {msg}")]
    Image { path: PathBuf, msg: String },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, MotionError>;

pub(crate) fn shape(what: impl Into<String>, expected: impl ToString, found: impl ToString) -> MotionError {
    MotionError::Shape { what: what.into(), expected: expected.to_string(), found: found.to_string() }
}
