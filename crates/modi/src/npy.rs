//! Minimal NumPy `.npy` (format 1.0/2.0) reading and writing of little-endian float32 C-order arrays.

use std::path::Path;

/// Errors of `.npy` I/O; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("cannot read {path}: {error}")]
    Read { path: String, error: std::io::Error },
    #[error("cannot write {path}: {error}")]
    Write { path: String, error: std::io::Error },
    #[error("{path} is not a valid .npy file: {reason}")]
    Format { path: String, reason: String },
    #[error("{path}: dtype {found}, expected float32 ('<f4')")]
    Dtype { path: String, found: String },
    #[error("{path}: Fortran-ordered arrays are not supported; save with C order")]
    FortranOrder { path: String },
    #[error("{path}: shape {found:?}, expected {expected}")]
    Shape { path: String, found: Vec<usize>, expected: String },
    #[error("{path}: {count} NaN or infinite value(s), first at flat index {first}")]
    NonFinite { path: String, count: usize, first: usize },
}

/// A float32 array: shape and row-major values.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// The `.npy` version 1.0 header of a float32 array of `shape` (the data follows it, row-major little-endian).
pub fn header_bytes(shape: &[usize]) -> Vec<u8> {
    to_bytes(shape, &[])
}

/// Appends `data` to a streamed `.npy` file (after its [`header_bytes`]) as little-endian float32.
pub fn append(batch: &mut modi_core::io::AtomicBatch, id: modi_core::io::StreamId, path: &Path, data: &[f32]) -> Result<(), NpyError> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    batch.append(id, &bytes).map_err(|error| NpyError::Write { path: path.display().to_string(), error })
}

/// Opens a streamed `.npy` output of `shape` in an all-or-nothing batch: writes the header; the caller appends the
/// data in row-major chunks with [`append`] (exactly `shape.product()` values), and the batch's commit puts it in place.
pub fn stage_stream(batch: &mut modi_core::io::AtomicBatch, path: &Path, shape: &[usize]) -> Result<modi_core::io::StreamId, NpyError> {
    let err = |error| NpyError::Write { path: path.display().to_string(), error };
    let id = batch.stage_stream(path).map_err(err)?;
    batch.append(id, &header_bytes(shape)).map_err(err)?;
    Ok(id)
}

/// Serialises an array as `.npy` version 1.0.
pub fn to_bytes(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if shape.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Stages an array in an all-or-nothing batch of outputs (`modi_core::io::AtomicBatch`); written by its commit.
pub fn stage(batch: &mut modi_core::io::AtomicBatch, path: &Path, shape: &[usize], data: &[f32]) -> Result<(), NpyError> {
    debug_assert_eq!(shape.iter().product::<usize>(), data.len());
    batch.stage(path, &to_bytes(shape, data)).map_err(|error| NpyError::Write { path: path.display().to_string(), error })
}

/// Writes an array atomically (temporary file, then rename).
pub fn write(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), NpyError> {
    debug_assert_eq!(shape.iter().product::<usize>(), data.len());
    modi_core::io::write_atomic(path, &to_bytes(shape, data)).map_err(|error| NpyError::Write { path: path.display().to_string(), error })
}

fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    if rest.starts_with('(') {
        rest.find(')').map(|e| &rest[..=e])
    } else {
        let end = rest.find([',', '}']).unwrap_or(rest.len());
        Some(rest[..end].trim())
    }
}

/// Length of the `.npy` preamble and header (where the data starts) from the file's first 12 bytes (fewer for a
/// short file); `path` names the file in errors.
pub fn header_len(first: &[u8], path: &str) -> Result<usize, NpyError> {
    let fmt = |reason: &str| NpyError::Format { path: path.into(), reason: reason.into() };
    if first.len() < 10 || &first[..6] != b"\x93NUMPY" {
        return Err(fmt("missing the \\x93NUMPY magic"));
    }
    match first[6] {
        1 => Ok(10 + u16::from_le_bytes([first[8], first[9]]) as usize),
        2 | 3 if first.len() >= 12 => Ok(12 + u32::from_le_bytes([first[8], first[9], first[10], first[11]]) as usize),
        v => Err(fmt(&format!("unsupported format version {v}"))),
    }
}

/// Parses the header of `.npy` bytes (at least [`header_len`] of them): the shape of its float32 C-order array and
/// where the data starts. The data itself is not checked (see [`from_bytes`]).
pub fn parse_header(bytes: &[u8], path: &str) -> Result<(Vec<usize>, usize), NpyError> {
    let fmt = |reason: &str| NpyError::Format { path: path.into(), reason: reason.into() };
    let end = header_len(bytes, path)?;
    let start = if bytes[6] == 1 { 10 } else { 12 };
    let header = bytes.get(start..end).ok_or_else(|| fmt("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| fmt("header is not text"))?;
    let descr = header_value(header, "descr").ok_or_else(|| fmt("header lacks 'descr'"))?.trim_matches('\'');
    if descr != "<f4" && descr != "=f4" {
        return Err(NpyError::Dtype { path: path.into(), found: descr.into() });
    }
    if header_value(header, "fortran_order").ok_or_else(|| fmt("header lacks 'fortran_order'"))? != "False" {
        return Err(NpyError::FortranOrder { path: path.into() });
    }
    let shape_txt = header_value(header, "shape").ok_or_else(|| fmt("header lacks 'shape'"))?;
    let shape: Vec<usize> = shape_txt
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| fmt(&format!("bad shape {shape_txt}"))))
        .collect::<Result<_, _>>()?;
    Ok((shape, end))
}

/// Parses `.npy` bytes; `path` names the file in errors. Rejects non-float32, Fortran order and NaN/inf.
pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Array, NpyError> {
    let fmt = |reason: &str| NpyError::Format { path: path.into(), reason: reason.into() };
    let (shape, start) = parse_header(bytes, path)?;
    let shape_txt = format!("{shape:?}");
    let body = &bytes[start..];
    let count = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).filter(|n| n.checked_mul(4).is_some());
    let Some(count) = count else {
        return Err(fmt(&format!("shape {shape_txt} has more elements than fit in memory ({} data bytes found)", body.len())));
    };
    if body.len() != count * 4 {
        return Err(fmt(&format!("shape {shape:?} needs {} data bytes, found {}", count * 4, body.len())));
    }
    let data: Vec<f32> = body.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let bad: Vec<usize> = data.iter().enumerate().filter(|(_, v)| !v.is_finite()).map(|(i, _)| i).collect();
    if let Some(&first) = bad.first() {
        return Err(NpyError::NonFinite { path: path.into(), count: bad.len(), first });
    }
    Ok(Array { shape, data })
}

/// Largest `.npy` file `read` accepts (checked from the file's size before reading): 4 GiB, ~170 000 motions of the
/// official size.
pub const MAX_NPY_FILE_BYTES: u64 = 4 << 30;

/// Reads a float32 `.npy` file (at most `MAX_NPY_FILE_BYTES`, a regular file).
pub fn read(path: &Path) -> Result<Array, NpyError> {
    let bytes = modi_core::io::read_input(path, MAX_NPY_FILE_BYTES).map_err(|error| NpyError::Read { path: path.display().to_string(), error })?;
    from_bytes(&bytes, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_whose_element_count_overflows_is_refused() {
        // 2^62 x 512 elements wraps to 0 in 64 bits: it must not be taken as an empty array
        for shape in ["(4611686018427387904, 512)", "(18446744073709551615, 2)", "(4611686018427387904,)"] {
            let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
            header.push('\n');
            let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
            bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
            bytes.extend_from_slice(header.as_bytes());
            let e = from_bytes(&bytes, "huge.npy").unwrap_err().to_string();
            assert!(e.starts_with("huge.npy") && e.contains("more elements than fit"), "{shape}: {e}");
        }
    }

    #[test]
    fn round_trip_and_header_alignment() {
        for shape in [vec![3], vec![2, 3], vec![1, 4, 23, 64], vec![0, 5]] {
            let n: usize = shape.iter().product();
            let data: Vec<f32> = (0..n).map(|i| i as f32 * 0.5 - 3.0).collect();
            let bytes = to_bytes(&shape, &data);
            let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            assert_eq!((10 + hlen) % 64, 0);
            assert_eq!(from_bytes(&bytes, "x").unwrap(), Array { shape, data });
        }
    }

    #[test]
    fn rejects_bad_files() {
        let mut b = to_bytes(&[2], &[1.0, 2.0]);
        let mut s = b.clone();
        let at = s.windows(3).position(|w| w == b"<f4").unwrap();
        s[at..at + 3].copy_from_slice(b"<f8");
        assert!(matches!(from_bytes(&s, "d.npy"), Err(NpyError::Dtype { .. })), "{:?}", from_bytes(&s, "d.npy"));
        b.pop();
        assert!(matches!(from_bytes(&b, "t.npy"), Err(NpyError::Format { .. })));
        let nan = to_bytes(&[2], &[1.0, f32::NAN]);
        assert!(matches!(from_bytes(&nan, "n.npy"), Err(NpyError::NonFinite { first: 1, .. })));
        assert!(from_bytes(b"hello world!", "h.npy").unwrap_err().to_string().contains("h.npy"));
    }
}
