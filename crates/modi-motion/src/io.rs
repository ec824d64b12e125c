//! File I/O of motion files, over the project's one implementation in `modi_core::io`: atomic writes (a reader
//! never sees a half-written file) and bounded reads (an input path never causes an unbounded allocation).

use crate::error::{MotionError, Result};
use std::path::Path;

/// Write `bytes` to `path` atomically (`modi_core::io::write_atomic`: temp file in the same directory, fsync,
/// rename). On error the temporary file is removed and `path` is left untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if path.file_name().is_none() {
        return Err(MotionError::Invalid(format!("output path {} has no file name", path.display())));
    }
    modi_core::io::write_atomic(path, bytes).map_err(|error| MotionError::Io { path: path.to_path_buf(), error })
}

/// Read a whole input file of at most `limit` bytes that must be a regular file (`modi_core::io::read_input`).
pub fn read_input(path: &Path, limit: u64) -> Result<Vec<u8>> {
    modi_core::io::read_input(path, limit).map_err(|error| MotionError::Io { path: path.to_path_buf(), error })
}
