//! Recordings out of the store, in formats other tools open: CSV for spreadsheets and scripts,
//! MCAP for Foxglove and the robotics tool chain.
//!
//! Both read a campaign's store (read-only, so an export can run beside a live campaign) and
//! write the finished poses in the order they finished, the same order and numbering as the
//! API's pose stream (`sequence`).

mod csv_export;
mod mcap_export;

use std::path::PathBuf;

use crate::store::{FinishedPose, Store, StoreError};

pub use csv_export::{POSE_COLUMNS, SAMPLE_COLUMNS, write_csv};
pub use mcap_export::{TOPICS, write_mcap};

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

/// Calls `each` for every finished pose of the store, in sequence order.
fn for_each_finished(
    store: &Store,
    mut each: impl FnMut(&FinishedPose) -> Result<(), EmitError>,
) -> Result<(), EmitError> {
    let mut from = 1;
    loop {
        let batch = store.finished_since(from, BATCH)?;
        let Some(last) = batch.last() else {
            return Ok(());
        };
        from = last.sequence + 1;
        for pose in &batch {
            each(pose)?;
        }
    }
}
