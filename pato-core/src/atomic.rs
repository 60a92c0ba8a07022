//! Atomic file writes: a temporary file in the target's folder, synced, then renamed over the
//! target, so a reader (or a crash) never sees half a file.

use std::io::Write;
use std::path::Path;

/// Writes what `write` produces to `path` atomically. Errors are described as text for the
/// caller's typed error.
pub fn write_with(path: &Path, write: impl FnOnce(&mut std::fs::File) -> Result<(), String>) -> Result<(), String> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(|e| format!("cannot create a temporary file in {}: {e}", dir.display()))?;
    write(tmp.as_file_mut())?;
    tmp.as_file().sync_all().map_err(|e| e.to_string())?;
    tmp.persist(path).map_err(|e| e.error.to_string())?;
    Ok(())
}

pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), String> {
    write_with(path, |f| f.write_all(bytes).map_err(|e| e.to_string()))
}
