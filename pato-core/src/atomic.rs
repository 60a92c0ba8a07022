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

/// The same for writers that open the file themselves by name (the plotting backend): `write`
/// writes to a temporary path in the target's folder ending in the target's extension (the
/// writer picks the format by it), which is then renamed over `path`.
pub fn write_via_path(path: &Path, write: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), String> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let suffix = path.extension().map(|e| format!(".{}", e.to_string_lossy())).unwrap_or_default();
    let tmp = tempfile::Builder::new().prefix(".tmp").suffix(&suffix).tempfile_in(dir).map_err(|e| format!("cannot create a temporary file in {}: {e}", dir.display()))?;
    write(tmp.path())?;
    tmp.as_file().sync_all().map_err(|e| e.to_string())?;
    tmp.persist(path).map_err(|e| e.error.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("result.json");
        write_bytes(&path, b"old").unwrap();
        let err = write_with(&path, |f| {
            f.write_all(b"half").unwrap();
            Err("stopped".into())
        });
        assert_eq!(err.unwrap_err(), "stopped");
        let err = write_via_path(&path, |tmp| {
            assert!(tmp.file_name().unwrap().to_string_lossy().starts_with(".tmp") && tmp.extension().unwrap() == "json", "{tmp:?}");
            std::fs::write(tmp, b"half").unwrap();
            Err("stopped".into())
        });
        assert_eq!(err.unwrap_err(), "stopped");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "the temporary files are removed");
        write_via_path(&path, |tmp| std::fs::write(tmp, b"new").map_err(|e| e.to_string())).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }
}
