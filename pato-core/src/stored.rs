//! Reading the files the stages store (manifests, results, evaluations, signals): a missing file
//! is `None`, and the stage recomputes it; a file that is there but cannot be read or parsed is an
//! error naming it and saying what to do, never taken for absent (that would silently redo, or
//! silently drop, hours of work). Writing is [`crate::files`]'s: a killed writer leaves only a
//! temporary file, which no reader looks at.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use crate::files::FileError;

/// A stored file that is there but unusable.
#[derive(Debug, thiserror::Error)]
pub enum StoredFileError {
    #[error(transparent)]
    Read(#[from] FileError),
    /// serde_json's message carries the line and column, or the missing or mistyped key.
    #[error("{path} is not a readable {kind} ({source}); it is damaged or was written by other code: {remedy}")]
    Json {
        path: PathBuf,
        kind: &'static str,
        remedy: &'static str,
        #[source]
        source: serde_json::Error,
    },
    /// toml's message carries the line, the column and the key.
    #[error("{path} is not a readable {kind} ({}); it is damaged or was written by other code: {remedy}", source.to_string().trim_end())]
    Toml {
        path: PathBuf,
        kind: &'static str,
        remedy: &'static str,
        #[source]
        source: toml::de::Error,
    },
    /// A binary file (an event log's Parquet) that its decoder refused.
    #[error("{path} is not a readable {kind} ({message}); it is damaged or was written by other code: {remedy}")]
    Decode { path: PathBuf, kind: &'static str, remedy: &'static str, message: String },
    /// A file that parses but holds a value no stage would have written (a hand edit gone wrong,
    /// a NaN): refused, since using it would decide sessions on it, and never written over.
    #[error("{path}{}: `{key}` = {value} {problem}; {remedy}", line.map_or(String::new(), |l| format!(", line {l}")))]
    Value {
        path: PathBuf,
        line: Option<usize>,
        key: String,
        value: String,
        problem: String,
        remedy: String,
    },
}

impl StoredFileError {
    /// The file that is unusable.
    pub fn path(&self) -> &Path {
        match self {
            Self::Read(e) => e.path(),
            Self::Json { path, .. } | Self::Toml { path, .. } | Self::Decode { path, .. } | Self::Value { path, .. } => path,
        }
    }
}

/// What a stored file is, and what the user does about a damaged one.
#[derive(Debug, Clone, Copy)]
pub struct FileKind {
    /// In words, e.g. "training manifest".
    pub name: &'static str,
    /// E.g. "delete it and run `pato-train train <config>` to retrain".
    pub remedy: &'static str,
}

/// The file's bytes; `None` when it does not exist.
pub fn read_bytes(path: &Path) -> Result<Option<Vec<u8>>, StoredFileError> {
    match std::fs::read(path) {
        Ok(bytes) => Ok(Some(bytes)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(FileError::Read { path: path.to_path_buf(), source }.into()),
    }
}

/// The file parsed as JSON; `None` when it does not exist.
pub fn read_json<T: DeserializeOwned>(path: &Path, kind: FileKind) -> Result<Option<T>, StoredFileError> {
    let Some(bytes) = read_bytes(path)? else { return Ok(None) };
    serde_json::from_slice(&bytes).map(Some).map_err(|source| StoredFileError::Json { path: path.to_path_buf(), kind: kind.name, remedy: kind.remedy, source })
}

/// The file parsed as TOML; `None` when it does not exist.
pub fn read_toml<T: DeserializeOwned>(path: &Path, kind: FileKind) -> Result<Option<T>, StoredFileError> {
    let Some(bytes) = read_bytes(path)? else { return Ok(None) };
    let text = String::from_utf8_lossy(&bytes);
    toml::from_str(&text).map(Some).map_err(|source| StoredFileError::Toml { path: path.to_path_buf(), kind: kind.name, remedy: kind.remedy, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    const KIND: FileKind = FileKind { name: "test file", remedy: "delete it" };

    #[test]
    fn a_missing_file_is_none_and_a_damaged_one_an_error_naming_it_and_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.json");
        assert!(read_json::<Vec<u32>>(&path, KIND).unwrap().is_none());
        std::fs::write(&path, "[1,\n2,").unwrap();
        let err = read_json::<Vec<u32>>(&path, KIND).unwrap_err().to_string();
        assert!(err.contains("x.json") && err.contains("line 2") && err.contains("test file") && err.contains("delete it"), "{err}");
        let toml_path = dir.path().join("x.toml");
        std::fs::write(&toml_path, "a = 1\nb = \n").unwrap();
        let err = read_toml::<toml::Table>(&toml_path, KIND).unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("line 2"), "{err}");
        // A folder where a file should be is an error, not absent.
        let err = read_bytes(dir.path()).unwrap_err();
        assert_eq!(err.path(), dir.path());
    }
}
