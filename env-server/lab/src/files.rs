//! Files in and out, bounded.

use std::io::Read;
use std::path::Path;

use crate::error::{LabError, Result};

/// Reads a UTF-8 file of at most `max_bytes`. The bound holds for devices and pipes too
/// (`/dev/zero`, a FIFO), whose metadata says 0 bytes: at most `max_bytes + 1` are read.
pub fn read_bounded(path: &Path, max_bytes: u64) -> Result<String> {
    String::from_utf8(read_bounded_bytes(path, max_bytes)?).map_err(|_| LabError::Io {
        what: "reading",
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"),
    })
}

/// Reads a file of at most `max_bytes`, bounded as [`read_bounded`] is.
pub fn read_bounded_bytes(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let file = std::fs::File::open(path).map_err(LabError::io("reading", path))?;
    let mut bytes = Vec::new();
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(LabError::io("reading", path))?;
    if bytes.len() as u64 > max_bytes {
        return Err(LabError::TooLarge {
            path: path.to_path_buf(),
            max: max_bytes,
        });
    }
    Ok(bytes)
}

/// Writes a whole file, naming it if that fails.
pub fn write(path: &Path, contents: impl AsRef<[u8]>) -> Result<()> {
    std::fs::write(path, contents).map_err(LabError::io("writing", path))
}
