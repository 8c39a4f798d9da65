//! One error type for every dataset problem: it names the file and the dataset.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::Dataset;

/// What went wrong with a dataset file or folder.
#[derive(Debug)]
pub struct DatasetError {
    /// The dataset the file belongs to, when known.
    pub dataset: Option<Dataset>,
    /// The file or folder.
    pub path: PathBuf,
    /// What is wrong, in words a user can act on.
    pub reason: String,
}

impl DatasetError {
    /// An error about `path` of `dataset`.
    pub fn new(dataset: Option<Dataset>, path: &Path, reason: impl Into<String>) -> DatasetError {
        DatasetError {
            dataset,
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}

impl fmt::Display for DatasetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.dataset {
            Some(d) => write!(f, "{} ({}): {}", self.path.display(), d.name(), self.reason),
            None => write!(f, "{}: {}", self.path.display(), self.reason),
        }
    }
}

impl std::error::Error for DatasetError {}

impl From<DatasetError> for events::SourceError {
    fn from(e: DatasetError) -> Self {
        events::SourceError::Format {
            what: e.path.display().to_string(),
            at: e
                .dataset
                .map(|d| format!("{} dataset", d.name()))
                .unwrap_or_else(|| "dataset".into()),
            reason: e.reason,
        }
    }
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, DatasetError>;
