//! Recordings out of the store, in formats other tools open: CSV for spreadsheets and scripts,
//! MCAP for Foxglove and the robotics tool chain.
//!
//! Both read a campaign's store (read-only, so an export can run beside a live campaign) and
//! write the finished poses in the order they finished, the same order and numbering as the
//! API's pose stream (`sequence`).

mod csv_export;
mod mcap_export;

use std::path::{Path, PathBuf};

use crate::store::{FinishedPose, STORE_FILE, Store, StoreError};

pub use csv_export::{POSE_COLUMNS, SAMPLE_COLUMNS, write_csv};
pub use mcap_export::{METADATA_NAME, TOPICS, messages, write_mcap};

#[derive(Debug, thiserror::Error)]
pub enum EmitError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{folder} holds no campaign ({STORE_FILE} is missing)")]
    NoCampaign { folder: PathBuf },
}

/// The formats of `selfcal export`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    /// `poses.csv` and `samples.csv` in a folder (default `<campaign>/export-csv`).
    Csv,
    /// One MCAP file (default `<campaign>/campaign.mcap`).
    Mcap,
}

/// Exports the campaign in `folder` as `format` to `out` (or the format's default place in
/// the folder); returns the campaign's name (its folder's) and what was written.
pub fn export_campaign(
    folder: &Path,
    format: ExportFormat,
    out: Option<PathBuf>,
    progress: &mut dyn ExportProgress,
) -> Result<(String, ExportReport), EmitError> {
    let path = folder.join(STORE_FILE);
    if !path.is_file() {
        return Err(EmitError::NoCampaign {
            folder: folder.to_owned(),
        });
    }
    let store = Store::open_read_only(&path)?;
    // An export of a damaged store would drop or garble poses without a word.
    store.check_integrity()?;
    let campaign = folder
        .file_name()
        .map(|name| name.to_string_lossy().into_owned())
        .unwrap_or_default();
    let report = match format {
        ExportFormat::Csv => {
            let target = out.unwrap_or_else(|| folder.join("export-csv"));
            write_csv(&store, &campaign, &target, progress)?
        }
        ExportFormat::Mcap => {
            let target = out.unwrap_or_else(|| folder.join("campaign.mcap"));
            write_mcap(&store, &campaign, &target, progress)?
        }
    };
    Ok((campaign, report))
}

/// What an export wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExportReport {
    pub files: Vec<PathBuf>,
    pub poses: usize,
    pub samples: usize,
}

/// Poses read from the store per query: bounded memory whatever the campaign's size.
const BATCH: usize = 256;

/// Where an export says how far it is (the command line's progress bar).
pub trait ExportProgress {
    /// `done` of the campaign's `total` finished poses written.
    fn poses(&mut self, done: u64, total: u64);
}

/// Calls `each` for every finished pose of the store, in sequence order, and tells `progress`
/// after each batch.
fn for_each_finished(
    store: &Store,
    progress: &mut dyn ExportProgress,
    mut each: impl FnMut(&FinishedPose) -> Result<(), EmitError>,
) -> Result<(), EmitError> {
    let total = store.last_sequence()?;
    let mut from = 1;
    progress.poses(0, total);
    loop {
        let batch = store.finished_since(from, BATCH)?;
        let Some(last) = batch.last() else {
            return Ok(());
        };
        from = last.sequence + 1;
        for pose in &batch {
            each(pose)?;
            progress.poses(pose.sequence, total);
        }
    }
}
