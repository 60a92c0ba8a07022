//! Files on disk: writes are atomic (a temporary file in the target's folder, synced, then
//! renamed over the target, so a reader, or a crash, never sees half a file), and every I/O
//! failure of every layer is a [`FileError`] naming its path. Reading the stages' stored files
//! (missing, damaged or current) is [`crate::stored`]'s.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A file or folder that could not be read, written, created or removed.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot create the folder {path}: {source}")]
    CreateFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot remove {path}: {source}")]
    Remove {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A format's writer failed (Parquet, CSV, a plot): its own message.
    #[error("cannot write {path}: {message}")]
    Encode { path: PathBuf, message: String },
}

impl FileError {
    /// The file or folder it happened at.
    pub fn path(&self) -> &Path {
        match self {
            Self::Read { path, .. } | Self::Write { path, .. } | Self::CreateFolder { path, .. } | Self::Remove { path, .. } | Self::Encode { path, .. } => path,
        }
    }
}

pub fn read(path: &Path) -> Result<Vec<u8>, FileError> {
    std::fs::read(path).map_err(|source| FileError::Read { path: path.to_path_buf(), source })
}

pub fn read_to_string(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|source| FileError::Read { path: path.to_path_buf(), source })
}

pub fn open(path: &Path) -> Result<std::fs::File, FileError> {
    std::fs::File::open(path).map_err(|source| FileError::Read { path: path.to_path_buf(), source })
}

pub fn read_dir(path: &Path) -> Result<std::fs::ReadDir, FileError> {
    std::fs::read_dir(path).map_err(|source| FileError::Read { path: path.to_path_buf(), source })
}

pub fn create_dir_all(path: &Path) -> Result<(), FileError> {
    std::fs::create_dir_all(path).map_err(|source| FileError::CreateFolder { path: path.to_path_buf(), source })
}

pub fn remove_dir_all(path: &Path) -> Result<(), FileError> {
    std::fs::remove_dir_all(path).map_err(|source| FileError::Remove { path: path.to_path_buf(), source })
}

/// A rename within one folder (a finished session's partial folder to its final name).
pub fn rename(from: &Path, to: &Path) -> Result<(), FileError> {
    std::fs::rename(from, to).map_err(|source| FileError::Write { path: to.to_path_buf(), source })
}

/// The target's folder, created if it is not there.
fn folder_of(path: &Path) -> Result<&Path, FileError> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    create_dir_all(dir)?;
    Ok(dir)
}

/// A temporary file in `path`'s folder (ending in `suffix`), filled by `fill`, synced and renamed
/// over `path`; dropped, and so removed, if anything fails.
fn atomically(path: &Path, suffix: &str, fill: impl FnOnce(&mut tempfile::NamedTempFile) -> Result<(), FileError>) -> Result<(), FileError> {
    let failed = |source| FileError::Write { path: path.to_path_buf(), source };
    let mut tmp = tempfile::Builder::new().prefix(".tmp").suffix(suffix).tempfile_in(folder_of(path)?).map_err(failed)?;
    fill(&mut tmp)?;
    tmp.as_file().sync_all().map_err(failed)?;
    tmp.persist(path).map_err(|e| failed(e.error))?;
    kill_point::committed(path);
    Ok(())
}

/// For tests of kills that land between the writes of a stage, which polling for a file cannot
/// place: `PATO_TRACE_WRITES=1` prints each commit's number and path to stderr (`pato write 7:
/// <path>`), and `PATO_KILL_AFTER_WRITE=N` makes the process kill itself (SIGKILL, so nothing
/// cleans up) right after its N-th commit. A test traces a run, picks the writes of each
/// distinct step, and kills after each. Both unset in normal runs: one relaxed counter.
mod kill_point {
    use std::sync::OnceLock;
    use std::sync::atomic::{AtomicUsize, Ordering};

    static COMMITS: AtomicUsize = AtomicUsize::new(0);

    pub(super) fn committed(path: &std::path::Path) {
        static SETTINGS: OnceLock<(bool, Option<usize>)> = OnceLock::new();
        let (trace, kill_after) = *SETTINGS.get_or_init(|| (std::env::var_os("PATO_TRACE_WRITES").is_some(), std::env::var("PATO_KILL_AFTER_WRITE").ok().and_then(|v| v.parse().ok())));
        if !trace && kill_after.is_none() {
            return;
        }
        let n = COMMITS.fetch_add(1, Ordering::Relaxed) + 1;
        if trace {
            eprintln!("pato write {n}: {}", path.display());
        }
        if kill_after == Some(n) {
            // SAFETY: a signal to this process itself.
            unsafe {
                libc::kill(libc::getpid(), libc::SIGKILL);
            }
        }
    }
}

/// Writes what `write` produces to `path` atomically; `write`'s error is the format writer's
/// message.
pub fn write_with(path: &Path, write: impl FnOnce(&mut std::fs::File) -> Result<(), String>) -> Result<(), FileError> {
    atomically(path, "", |tmp| write(tmp.as_file_mut()).map_err(|message| FileError::Encode { path: path.to_path_buf(), message }))
}

pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    atomically(path, "", |tmp| tmp.as_file_mut().write_all(bytes).map_err(|source| FileError::Write { path: path.to_path_buf(), source }))
}

/// The same for writers that open the file themselves by name (the plotting backend): `write`
/// writes to a temporary path in the target's folder ending in the target's extension (the
/// writer picks the format by it), which is then renamed over `path`.
pub fn write_via_path(path: &Path, write: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), FileError> {
    let suffix = path.extension().map(|e| format!(".{}", e.to_string_lossy())).unwrap_or_default();
    atomically(path, &suffix, |tmp| write(tmp.path()).map_err(|message| FileError::Encode { path: path.to_path_buf(), message }))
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
        assert!(matches!(&err, Err(FileError::Encode { path: p, message }) if p == &path && message == "stopped"), "{err:?}");
        let err = write_via_path(&path, |tmp| {
            assert!(tmp.file_name().unwrap().to_string_lossy().starts_with(".tmp") && tmp.extension().unwrap() == "json", "{tmp:?}");
            std::fs::write(tmp, b"half").unwrap();
            Err("stopped".into())
        });
        assert!(matches!(&err, Err(FileError::Encode { message, .. }) if message == "stopped"), "{err:?}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "the temporary files are removed");
        write_via_path(&path, |tmp| std::fs::write(tmp, b"new").map_err(|e| e.to_string())).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }

    #[test]
    fn an_io_failure_names_the_path_it_happened_at() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a_file");
        write_bytes(&file, b"x").unwrap();
        // A folder cannot be made under a file.
        let below = file.join("result.json");
        let err = write_bytes(&below, b"y").unwrap_err();
        assert!(matches!(&err, FileError::CreateFolder { path, .. } if path == &file), "{err:?}");
        assert!(err.to_string().contains(&*file.to_string_lossy()), "{err}");
        let err = read(&dir.path().join("absent.json")).unwrap_err();
        assert!(matches!(&err, FileError::Read { source, .. } if source.kind() == std::io::ErrorKind::NotFound), "{err:?}");
        assert!(err.to_string().contains("absent.json"), "{err}");
    }
}
