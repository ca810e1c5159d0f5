//! The campaign's durable record: one SQLite file (WAL mode, synchronous FULL) per campaign.
//!
//! One transaction per pose: its raw samples, its summary and its status land together or not
//! at all, so a kill at any instant loses at most the pose in progress and never leaves half of
//! one. A restarted run reads which poses are recorded and does not repeat them.
//!
//! Tables: `campaign` (one row: seed, scenario, the effective configuration, status), `spheres`,
//! `poses` (target, status, attempts, reason), `samples` (per pose, the raw 1 kHz samples as a
//! blob in the versioned format of [`record`], not the loop's struct), `summaries` (per pose: mean and standard deviation of each
//! joint [rad], mean of each measured torque [Nm]), `streams` (the contact moves' samples, so
//! the trigger can be audited), `events` (stiffness changes, triggers, faults, recoveries).

use std::collections::HashSet;
use std::path::Path;

use rusqlite::{Connection, OptionalExtension, params};

use crate::control::Sample;

pub mod record;
pub mod status;
pub mod tracker;

pub use status::{CampaignStatus, EventKind, PoseStatus, SphereStatus, StreamKind};
use tracker::TRACKER_SCHEMA;
pub use tracker::{MeasuredPoint, PointKey, TrackerGroup, TrackerRow};

/// The largest sequence number a store can hold (SQLite's integers are signed 64-bit).
pub const MAX_SEQUENCE: u64 = i64::MAX as u64;

/// File name of the store inside a campaign folder.
pub const STORE_FILE: &str = "campaign.sqlite";

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store {path}: {source}")]
    Sqlite {
        path: String,
        source: rusqlite::Error,
    },
    #[error("store {path}: cannot encode or decode samples: {source}")]
    Encoding {
        path: String,
        source: record::RecordError,
    },
    #[error("store {path} is not a selfcal campaign store ({reason})")]
    NotACampaign { path: String, reason: String },
    #[error(
        "store {path} is damaged: {}; nothing was read from it. Restore it from a backup, or resume into a new campaign",
        problems.join("; ")
    )]
    Damaged { path: String, problems: Vec<String> },
    #[error(
        "store {path}: the samples of sphere {} pose {} are damaged ({reason}); the pose must be recorded again",
        pose.sphere + 1,
        pose.index
    )]
    DamagedSamples {
        path: String,
        pose: PoseKey,
        reason: String,
    },
}

/// Identifies a pose: sphere (0-based) and its index in the sphere's sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PoseKey {
    pub sphere: usize,
    pub index: usize,
}

/// A planned pose as the store keeps it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedPose {
    pub key: PoseKey,
    /// Rotations about the base axes [rad] and arm angle [rad].
    pub rotation: [f64; 3],
    pub arm_angle: f64,
}

/// A campaign's plan as [`Store::begin_campaign`] takes it.
#[derive(Clone, Copy, Debug)]
pub struct CampaignPlan<'a> {
    /// Where it came from ("the plan file x.toml").
    pub origin: &'a str,
    /// Each pose's recording [s]; `None`: the configured one.
    pub record_hold_s: Option<f64>,
    pub poses: &'a [PlannedPose],
}

/// What a store keeps of its campaign's plan beside the poses.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredPlan {
    pub origin: String,
    pub record_hold_s: Option<f64>,
}

/// Per-pose statistics of a recording.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseSummary {
    pub mean_joints: [f64; 7],
    pub std_joints: [f64; 7],
    pub mean_torque: [f64; 7],
}

impl PoseSummary {
    pub fn of(samples: &[Sample]) -> Self {
        let n = samples.len().max(1) as f64;
        let mut mean_joints = [0.0; 7];
        let mut mean_torque = [0.0; 7];
        for sample in samples {
            for j in 0..7 {
                mean_joints[j] += sample.joints[j] / n;
                mean_torque[j] += sample.torque[j] / n;
            }
        }
        let mut std_joints = [0.0; 7];
        if samples.len() > 1 {
            for sample in samples {
                for j in 0..7 {
                    std_joints[j] += (sample.joints[j] - mean_joints[j]).powi(2);
                }
            }
            for value in &mut std_joints {
                *value = (*value / (n - 1.0)).sqrt();
            }
        }
        Self {
            mean_joints,
            std_joints,
            mean_torque,
        }
    }
}

/// A finished pose in the order poses finished: what live subscribers and exports read.
#[derive(Clone, Debug, PartialEq)]
pub struct FinishedPose {
    /// 1, 2, 3, ... in the order the poses finished (recorded or skipped).
    pub sequence: u64,
    pub row: PoseRow,
    /// Recorded poses only.
    pub summary: Option<PoseSummary>,
}

/// A pose's status in the store.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseRow {
    pub planned: PlannedPose,
    pub status: PoseStatus,
    pub attempts: u32,
    pub reason: Option<String>,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS campaign (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    created TEXT NOT NULL,
    seed INTEGER NOT NULL,
    poses_per_sphere INTEGER,
    scenario TEXT NOT NULL,
    config TEXT NOT NULL,
    status TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS campaign_plan (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    source TEXT NOT NULL
);
-- A plan's own recording length, when it sets one (its own table: a store from before it
-- existed gains it empty, and its plan records as configured).
CREATE TABLE IF NOT EXISTS campaign_plan_recording (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    record_hold_s REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS spheres (
    sphere INTEGER PRIMARY KEY,
    x_mm REAL NOT NULL, y_mm REAL NOT NULL, z_mm REAL NOT NULL,
    status TEXT NOT NULL,
    reason TEXT
);
CREATE TABLE IF NOT EXISTS poses (
    sphere INTEGER NOT NULL,
    pose_index INTEGER NOT NULL,
    rx REAL NOT NULL, ry REAL NOT NULL, rz REAL NOT NULL, arm_angle REAL NOT NULL,
    status TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    reason TEXT,
    PRIMARY KEY (sphere, pose_index)
);
CREATE TABLE IF NOT EXISTS samples (
    sphere INTEGER NOT NULL,
    pose_index INTEGER NOT NULL,
    count INTEGER NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (sphere, pose_index)
);
CREATE TABLE IF NOT EXISTS summaries (
    sphere INTEGER NOT NULL,
    pose_index INTEGER NOT NULL,
    mean_q BLOB NOT NULL,
    std_q BLOB NOT NULL,
    mean_tau BLOB NOT NULL,
    PRIMARY KEY (sphere, pose_index)
);
CREATE TABLE IF NOT EXISTS streams (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    sphere INTEGER NOT NULL,
    kind TEXT NOT NULL,
    count INTEGER NOT NULL,
    data BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS pose_log (
    sequence INTEGER PRIMARY KEY AUTOINCREMENT,
    sphere INTEGER NOT NULL,
    pose_index INTEGER NOT NULL,
    UNIQUE (sphere, pose_index)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot_time REAL NOT NULL,
    kind TEXT NOT NULL,
    sphere INTEGER,
    pose_index INTEGER,
    detail TEXT NOT NULL
);
";

/// Adds the planned poses that are not in the store yet, inside `tx`.
fn insert_planned(tx: &rusqlite::Transaction, poses: &[PlannedPose]) -> rusqlite::Result<()> {
    let mut insert = tx.prepare(
        "INSERT OR IGNORE INTO poses (sphere, pose_index, rx, ry, rz, arm_angle, status)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
    )?;
    for pose in poses {
        insert.execute(params![
            pose.key.sphere as i64,
            pose.key.index as i64,
            pose.rotation[0],
            pose.rotation[1],
            pose.rotation[2],
            pose.arm_angle,
            PoseStatus::Pending
        ])?;
    }
    Ok(())
}

/// The tables every campaign store has had (the pose log came later).
const CAMPAIGN_TABLES: [&str; 5] = ["campaign", "spheres", "poses", "samples", "summaries"];

/// What a file at a store's path holds, judged without writing to it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Contents {
    /// No file.
    Missing,
    /// An empty file, or an SQLite database without tables: nothing was ever written.
    Empty,
    /// Our tables without a campaign row: a start stopped before its campaign was written.
    NoCampaign,
    /// A campaign: resumable unless complete.
    Campaign(Option<CampaignStatus>),
    /// Something else (another program's database, a damaged file): never to be written to.
    Foreign(String),
}

/// Numbers the finished poses the pose log misses (only a store from before the log has any);
/// `?1`, `?2`: the recorded and skipped statuses.
const BACKFILL_POSE_LOG: &str = "
INSERT OR IGNORE INTO pose_log (sphere, pose_index)
SELECT p.sphere, p.pose_index FROM poses p
WHERE p.status IN (?1, ?2)
  AND NOT EXISTS (SELECT 1 FROM pose_log l WHERE l.sphere = p.sphere AND l.pose_index = p.pose_index)
ORDER BY p.sphere, p.pose_index;
";

/// An event waiting for the next transaction.
struct PendingEvent {
    robot_time: f64,
    kind: EventKind,
    pose: Option<PoseKey>,
    detail: String,
}

/// The open store of one campaign.
///
/// Events are buffered and written in the next transaction (a pose, a skip, a status change,
/// a stream) or when the store is dropped, so the log costs no synchronous write of its own; a
/// kill loses at most the events since the last pose, with the pose in progress.
pub struct Store {
    connection: Connection,
    path: String,
    /// The sample format of the file's blobs (its `user_version`, checked at opening).
    sample_format: i64,
    pending: Vec<PendingEvent>,
}

fn wrap(path: &str) -> impl Fn(rusqlite::Error) -> StoreError {
    let path = path.to_owned();
    move |source| StoreError::Sqlite {
        path: path.clone(),
        source,
    }
}

fn floats_blob(values: &[f64; 7]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Decodes a 7-float blob written by the store.
pub fn blob_floats(blob: &[u8]) -> Option<[f64; 7]> {
    if blob.len() != 56 {
        return None;
    }
    let mut out = [0.0; 7];
    for (i, chunk) in blob.chunks_exact(8).enumerate() {
        out[i] = f64::from_le_bytes(chunk.try_into().ok()?);
    }
    Some(out)
}

/// The file name of `path`, for its journal files' names.
fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|name| name.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The sample format of an open file (its `user_version`), refused if this build cannot read it.
fn sample_format(connection: &Connection, path: &str) -> Result<i64, StoreError> {
    let format: i64 = connection
        .query_row("PRAGMA user_version", [], |row| row.get(0))
        .map_err(wrap(path))?;
    record::check_format(format).map_err(|source| StoreError::Encoding {
        path: path.to_owned(),
        source,
    })?;
    Ok(format)
}

impl Store {
    /// What the file at `path` holds, read without writing to it (not even a journal).
    pub fn inspect(path: &Path) -> Result<Contents, StoreError> {
        let metadata = match std::fs::metadata(path) {
            Ok(metadata) => metadata,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Contents::Missing),
            Err(e) => {
                return Err(StoreError::NotACampaign {
                    path: path.display().to_string(),
                    reason: format!("cannot read it: {e}"),
                });
            }
        };
        if !metadata.is_file() {
            return Ok(Contents::Foreign("not a file".to_owned()));
        }
        if metadata.len() == 0 {
            return Ok(Contents::Empty);
        }
        let connection = match Connection::open_with_flags(
            path,
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
        ) {
            Ok(connection) => connection,
            Err(e) => return Ok(Contents::Foreign(format!("not an SQLite database ({e})"))),
        };
        let tables: Result<Vec<String>, rusqlite::Error> = connection
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table'")
            .and_then(|mut query| {
                query
                    .query_map([], |row| row.get(0))?
                    .collect::<Result<Vec<String>, _>>()
            });
        let tables = match tables {
            Ok(tables) => tables,
            Err(e) => return Ok(Contents::Foreign(format!("not an SQLite database ({e})"))),
        };
        let ours = CAMPAIGN_TABLES
            .iter()
            .filter(|table| tables.iter().any(|t| t == *table))
            .count();
        if tables.is_empty() {
            return Ok(Contents::Empty);
        }
        if ours < CAMPAIGN_TABLES.len() {
            return Ok(Contents::Foreign(if ours == 0 {
                "another program's database: none of a campaign's tables".to_owned()
            } else {
                "some of a campaign's tables are missing".to_owned()
            }));
        }
        let status: Result<Option<Option<String>>, rusqlite::Error> = connection
            .query_row("SELECT status FROM campaign WHERE id = 1", [], |row| {
                row.get(0)
            })
            .optional();
        match status {
            Ok(None) => Ok(Contents::NoCampaign),
            Ok(Some(status)) => Ok(Contents::Campaign(
                status.and_then(|word| word.parse::<CampaignStatus>().ok()),
            )),
            Err(e) => Ok(Contents::Foreign(format!(
                "its campaign table cannot be read ({e})"
            ))),
        }
    }

    /// Opens (creating if needed) the store at `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let name = path.display().to_string();
        // Never write our tables into a file that is not ours.
        let contents = Self::inspect(path)?;
        if let Contents::Foreign(reason) = contents {
            return Err(StoreError::NotACampaign { path: name, reason });
        }
        // The owner's alone (SQLite gives its journal files the database file's mode).
        let private = if contents == Contents::Missing {
            crate::files::create(path).map(drop)
        } else {
            // A store an older selfcal left with wider modes, its journal files too.
            ["-wal", "-shm"]
                .iter()
                .map(|suffix| path.with_file_name(format!("{}{suffix}", file_name(path))))
                .filter(|journal| journal.exists())
                .try_for_each(|journal| crate::files::restrict(&journal))
                .and_then(|()| crate::files::restrict(path))
        };
        private.map_err(|e| StoreError::NotACampaign {
            path: name.clone(),
            reason: format!("cannot create it or make it private: {e}"),
        })?;
        let sqlite = |source| StoreError::Sqlite {
            path: name.clone(),
            source,
        };
        let connection = Connection::open(path).map_err(sqlite)?;
        // Readers (an export, a monitoring tool) may hold the file for a moment: wait for them
        // rather than fail a pose.
        connection
            .busy_timeout(std::time::Duration::from_secs(30))
            .map_err(sqlite)?;
        connection
            .pragma_update(None, "journal_mode", "WAL")
            .map_err(sqlite)?;
        connection
            .pragma_update(None, "synchronous", "FULL")
            .map_err(sqlite)?;
        let sample_format = sample_format(&connection, &name)?;
        // All tables or none: a kill while creating them leaves no half-made store.
        connection
            .execute_batch(&format!("BEGIN IMMEDIATE;{SCHEMA}{TRACKER_SCHEMA}COMMIT;"))
            .map_err(sqlite)?;
        // A store without a campaign holds no samples yet: it gets this build's format. One
        // with a campaign keeps its own; from before the version was written, that is 1.
        let sample_format = match (&contents, sample_format) {
            (Contents::Campaign(_), 0) => record::UNCHECKED_FORMAT,
            (Contents::Campaign(_), format) => format,
            _ => record::SAMPLE_FORMAT,
        };
        connection
            .pragma_update(None, "user_version", sample_format)
            .map_err(sqlite)?;
        // A store written before the pose log existed: its finished poses get numbers in
        // sphere and pose order (the order they were recorded in is not known).
        connection
            .execute(
                BACKFILL_POSE_LOG,
                params![PoseStatus::Recorded, PoseStatus::Skipped],
            )
            .map_err(sqlite)?;
        Ok(Self {
            connection,
            path: name,
            sample_format,
            pending: Vec::new(),
        })
    }

    /// Opens an existing store for reading only (a monitor, an export): it never takes a write
    /// lock, so it cannot hold up a running campaign.
    pub fn open_read_only(path: &Path) -> Result<Self, StoreError> {
        let name = path.display().to_string();
        let sqlite = |source| StoreError::Sqlite {
            path: name.clone(),
            source,
        };
        let connection = Connection::open_with_flags(
            path,
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(sqlite)?;
        connection
            .busy_timeout(std::time::Duration::from_secs(30))
            .map_err(sqlite)?;
        let sample_format = sample_format(&connection, &name)?;
        // A store written before the pose log existed, never opened for writing since: read it
        // through a temporary view in the order the backfill would give (the file is not
        // touched).
        let has_log: bool = connection
            .query_row(
                "SELECT COUNT(*) > 0 FROM sqlite_master WHERE type = 'table' AND name = 'pose_log'",
                [],
                |row| row.get(0),
            )
            .map_err(sqlite)?;
        if !has_log {
            // A view takes no parameters: the words are this module's own constants.
            connection
                .execute_batch(&format!(
                    "CREATE TEMP VIEW pose_log AS
                     SELECT ROW_NUMBER() OVER (ORDER BY sphere, pose_index) AS sequence,
                            sphere, pose_index
                     FROM poses WHERE status IN ('{}', '{}')",
                    PoseStatus::Recorded,
                    PoseStatus::Skipped
                ))
                .map_err(sqlite)?;
        }
        Ok(Self {
            connection,
            path: name,
            sample_format,
            pending: Vec::new(),
        })
    }

    fn encode(&self, samples: &[Sample]) -> Result<Vec<u8>, StoreError> {
        record::encode(self.sample_format, samples).map_err(|source| StoreError::Encoding {
            path: self.path.clone(),
            source,
        })
    }

    fn decode(&self, blob: &[u8]) -> Result<Vec<Sample>, StoreError> {
        record::decode(self.sample_format, blob).map_err(|source| StoreError::Encoding {
            path: self.path.clone(),
            source,
        })
    }

    fn sqlite(&self, source: rusqlite::Error) -> StoreError {
        StoreError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    /// Writes the campaign row the first time; later opens keep the first one. A campaign of
    /// a plan stores its poses in the same transaction: it is never begun without them.
    pub fn begin_campaign(
        &mut self,
        seed: u64,
        poses_per_sphere: Option<usize>,
        plan: Option<CampaignPlan<'_>>,
        scenario: &str,
        config: &str,
        spheres: &[[f64; 3]; 3],
    ) -> Result<(), StoreError> {
        let err = wrap(&self.path);
        let created = crate::text::utc_timestamp(std::time::SystemTime::now());
        let tx = self
            .connection
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(&err)?;
        tx.execute(
            "INSERT OR IGNORE INTO campaign (id, created, seed, poses_per_sphere, scenario, config, status)
             VALUES (1, ?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                created,
                seed as i64,
                poses_per_sphere.map(|n| n as i64),
                scenario,
                config,
                CampaignStatus::Running
            ],
        )
        .map_err(&err)?;
        for (i, c) in spheres.iter().enumerate() {
            tx.execute(
                "INSERT OR IGNORE INTO spheres (sphere, x_mm, y_mm, z_mm, status)
                 VALUES (?1, ?2, ?3, ?4, ?5)",
                params![i as i64, c[0], c[1], c[2], SphereStatus::Pending],
            )
            .map_err(&err)?;
        }
        if let Some(plan) = plan {
            tx.execute(
                "INSERT OR IGNORE INTO campaign_plan (id, source) VALUES (1, ?1)",
                params![plan.origin],
            )
            .map_err(&err)?;
            if let Some(hold) = plan.record_hold_s {
                tx.execute(
                    "INSERT OR IGNORE INTO campaign_plan_recording (id, record_hold_s) VALUES (1, ?1)",
                    params![hold],
                )
                .map_err(&err)?;
            }
            insert_planned(&tx, plan.poses).map_err(&err)?;
        }
        tx.commit().map_err(&err)
    }

    /// Where a campaign's plan came from and its recording length, when it runs one rather
    /// than the configured grid.
    pub fn campaign_plan(&self) -> Result<Option<StoredPlan>, StoreError> {
        // A store from before plans had their own recording length, opened read-only, has no
        // table for it: its plan records as configured.
        let has_recording: bool = self
            .connection
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM sqlite_master
                 WHERE type = 'table' AND name = 'campaign_plan_recording')",
                [],
                |row| row.get(0),
            )
            .map_err(|e| self.sqlite(e))?;
        let query = if has_recording {
            "SELECT source, record_hold_s FROM campaign_plan
             LEFT JOIN campaign_plan_recording USING (id) WHERE id = 1"
        } else {
            "SELECT source, NULL FROM campaign_plan WHERE id = 1"
        };
        self.connection
            .query_row(query, [], |row| {
                Ok(StoredPlan {
                    origin: row.get(0)?,
                    record_hold_s: row.get(1)?,
                })
            })
            .optional()
            .map_err(|e| self.sqlite(e))
    }

    /// The seed the campaign was started with, if it was.
    pub fn campaign_seed(&self) -> Result<Option<u64>, StoreError> {
        self.connection
            .query_row("SELECT seed FROM campaign WHERE id = 1", [], |row| {
                row.get::<_, i64>(0)
            })
            .optional()
            .map(|seed| seed.map(|s| s as u64))
            .map_err(|e| self.sqlite(e))
    }

    /// The sweep reduction the campaign was started with (`None`: the full grid).
    pub fn campaign_poses_per_sphere(&self) -> Result<Option<usize>, StoreError> {
        self.connection
            .query_row(
                "SELECT poses_per_sphere FROM campaign WHERE id = 1",
                [],
                |row| row.get::<_, Option<i64>>(0),
            )
            .optional()
            .map(|n| n.flatten().map(|n| n as usize))
            .map_err(|e| self.sqlite(e))
    }

    /// The scenario text the campaign was started with.
    pub fn campaign_scenario(&self) -> Result<Option<String>, StoreError> {
        self.connection
            .query_row("SELECT scenario FROM campaign WHERE id = 1", [], |row| {
                row.get(0)
            })
            .optional()
            .map_err(|e| self.sqlite(e))
    }

    /// When the campaign was started (UTC, ISO 8601; stores before 2026-12-18 hold Rust's
    /// `SystemTime { tv_sec: .., tv_nsec: .. }` text: [`crate::text::parse_utc_timestamp`]
    /// reads both).
    pub fn campaign_created(&self) -> Result<Option<String>, StoreError> {
        self.connection
            .query_row("SELECT created FROM campaign WHERE id = 1", [], |row| {
                row.get(0)
            })
            .optional()
            .map_err(|e| self.sqlite(e))
    }

    /// The configuration text the campaign was started with.
    pub fn campaign_config(&self) -> Result<Option<String>, StoreError> {
        self.connection
            .query_row("SELECT config FROM campaign WHERE id = 1", [], |row| {
                row.get(0)
            })
            .optional()
            .map_err(|e| self.sqlite(e))
    }

    /// Adds the planned poses that are not in the store yet.
    pub fn plan(&mut self, poses: &[PlannedPose]) -> Result<(), StoreError> {
        let err = wrap(&self.path);
        let tx = self
            .connection
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(&err)?;
        insert_planned(&tx, poses).map_err(&err)?;
        tx.commit().map_err(&err)
    }

    /// Whether the store holds planned sphere poses: a sphere campaign's.
    pub fn has_planned_poses(&self) -> Result<bool, StoreError> {
        self.connection
            .query_row("SELECT EXISTS (SELECT 1 FROM poses)", [], |row| row.get(0))
            .map_err(|e| self.sqlite(e))
    }

    /// Poses already finished (recorded or skipped): a resumed run does not repeat them.
    pub fn finished(&self) -> Result<HashSet<PoseKey>, StoreError> {
        let mut query = self
            .connection
            .prepare("SELECT sphere, pose_index FROM poses WHERE status IN (?1, ?2)")
            .map_err(|e| self.sqlite(e))?;
        let rows = query
            .query_map(params![PoseStatus::Recorded, PoseStatus::Skipped], |row| {
                Ok(PoseKey {
                    sphere: row.get::<_, i64>(0)? as usize,
                    index: row.get::<_, i64>(1)? as usize,
                })
            })
            .map_err(|e| self.sqlite(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sqlite(e))
    }

    /// Records a pose: samples, summary and status in one transaction.
    pub fn record_pose(
        &mut self,
        key: PoseKey,
        attempts: u32,
        samples: &[Sample],
    ) -> Result<(), StoreError> {
        let blob = self.encode(samples)?;
        let summary = PoseSummary::of(samples);
        let err = wrap(&self.path);
        let tx = self
            .connection
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(&err)?;
        let (sphere, index) = (key.sphere as i64, key.index as i64);
        tx.execute(
            "INSERT OR REPLACE INTO samples (sphere, pose_index, count, data) VALUES (?1, ?2, ?3, ?4)",
            params![sphere, index, samples.len() as i64, blob],
        )
        .map_err(&err)?;
        tx.execute(
            "INSERT OR REPLACE INTO summaries (sphere, pose_index, mean_q, std_q, mean_tau)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                sphere,
                index,
                floats_blob(&summary.mean_joints),
                floats_blob(&summary.std_joints),
                floats_blob(&summary.mean_torque)
            ],
        )
        .map_err(&err)?;
        let updated = tx
            .execute(
                "UPDATE poses SET status = ?4, attempts = ?3, reason = NULL
                 WHERE sphere = ?1 AND pose_index = ?2",
                params![sphere, index, attempts, PoseStatus::Recorded],
            )
            .map_err(&err)?;
        if updated != 1 {
            return Err(StoreError::NotACampaign {
                path: self.path.clone(),
                reason: format!("pose {key:?} was never planned"),
            });
        }
        Self::log_finished(&tx, key, &err)?;
        Self::write_events(&mut self.pending, &tx, &err)?;
        tx.commit().map_err(&err)
    }

    /// Marks a pose skipped with its reason.
    pub fn skip_pose(
        &mut self,
        key: PoseKey,
        attempts: u32,
        reason: &str,
    ) -> Result<(), StoreError> {
        self.in_transaction(|tx, err| {
            tx.execute(
                "UPDATE poses SET status = ?5, attempts = ?3, reason = ?4
                 WHERE sphere = ?1 AND pose_index = ?2",
                params![
                    key.sphere as i64,
                    key.index as i64,
                    attempts,
                    reason,
                    PoseStatus::Skipped
                ],
            )
            .map_err(err)?;
            Self::log_finished(tx, key, err)
        })
    }

    /// Gives a pose the next sequence number the first time it finishes (a pose finishes once:
    /// a resumed campaign never repeats it).
    fn log_finished(
        tx: &rusqlite::Transaction<'_>,
        key: PoseKey,
        err: &dyn Fn(rusqlite::Error) -> StoreError,
    ) -> Result<(), StoreError> {
        tx.prepare_cached("INSERT OR IGNORE INTO pose_log (sphere, pose_index) VALUES (?1, ?2)")
            .and_then(|mut insert| insert.execute(params![key.sphere as i64, key.index as i64]))
            .map(|_| ())
            .map_err(err)
    }

    /// The sequence number of the last finished pose (0 before the first).
    pub fn last_sequence(&self) -> Result<u64, StoreError> {
        self.connection
            .query_row(
                "SELECT COALESCE(MAX(sequence), 0) FROM pose_log",
                [],
                |row| row.get::<_, i64>(0),
            )
            .map(|n| n as u64)
            .map_err(|e| self.sqlite(e))
    }

    /// Up to `limit` finished poses from sequence `from` on, in order, with their summaries.
    pub fn finished_since(&self, from: u64, limit: usize) -> Result<Vec<FinishedPose>, StoreError> {
        let mut query = self
            .connection
            .prepare_cached(
                "SELECT l.sequence, p.sphere, p.pose_index, p.rx, p.ry, p.rz, p.arm_angle,
                        p.status, p.attempts, p.reason, s.mean_q, s.std_q, s.mean_tau
                 FROM pose_log l
                 JOIN poses p ON p.sphere = l.sphere AND p.pose_index = l.pose_index
                 LEFT JOIN summaries s ON s.sphere = l.sphere AND s.pose_index = l.pose_index
                 WHERE l.sequence >= ?1
                 ORDER BY l.sequence
                 LIMIT ?2",
            )
            .map_err(|e| self.sqlite(e))?;
        // SQLite's integers are signed: no sequence lies beyond i64::MAX.
        let Ok(from) = i64::try_from(from) else {
            return Ok(Vec::new());
        };
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        type Raw = (i64, PoseRow, Option<[Vec<u8>; 3]>);
        let rows: Vec<Raw> = query
            .query_map(params![from, limit], |row| {
                let blobs = match (
                    row.get::<_, Option<Vec<u8>>>(10)?,
                    row.get::<_, Option<Vec<u8>>>(11)?,
                    row.get::<_, Option<Vec<u8>>>(12)?,
                ) {
                    (Some(mean), Some(std), Some(torque)) => Some([mean, std, torque]),
                    _ => None,
                };
                Ok((
                    row.get(0)?,
                    PoseRow {
                        planned: PlannedPose {
                            key: PoseKey {
                                sphere: row.get::<_, i64>(1)? as usize,
                                index: row.get::<_, i64>(2)? as usize,
                            },
                            rotation: [row.get(3)?, row.get(4)?, row.get(5)?],
                            arm_angle: row.get(6)?,
                        },
                        status: row.get(7)?,
                        attempts: row.get(8)?,
                        reason: row.get(9)?,
                    },
                    blobs,
                ))
            })
            .map_err(|e| self.sqlite(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| self.sqlite(e))?;
        rows.into_iter()
            .map(|(sequence, row, blobs)| {
                let summary = match blobs.filter(|_| row.status == PoseStatus::Recorded) {
                    Some([mean, std, torque]) => Some(PoseSummary {
                        mean_joints: self.summary_floats(&mean, row.planned.key)?,
                        std_joints: self.summary_floats(&std, row.planned.key)?,
                        mean_torque: self.summary_floats(&torque, row.planned.key)?,
                    }),
                    None => None,
                };
                Ok(FinishedPose {
                    sequence: sequence as u64,
                    row,
                    summary,
                })
            })
            .collect()
    }

    fn summary_floats(&self, blob: &[u8], key: PoseKey) -> Result<[f64; 7], StoreError> {
        blob_floats(blob).ok_or_else(|| StoreError::NotACampaign {
            path: self.path.clone(),
            reason: format!(
                "the summary of sphere {} pose {} is {} bytes, not 56",
                key.sphere + 1,
                key.index,
                blob.len()
            ),
        })
    }

    /// The campaign's status, if it was begun.
    pub fn campaign_status(&self) -> Result<Option<CampaignStatus>, StoreError> {
        self.connection
            .query_row("SELECT status FROM campaign WHERE id = 1", [], |row| {
                row.get(0)
            })
            .optional()
            .map_err(|e| self.sqlite(e))
    }

    pub fn set_sphere(
        &mut self,
        sphere: usize,
        status: SphereStatus,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        self.in_transaction(|tx, err| {
            tx.execute(
                "UPDATE spheres SET status = ?2, reason = ?3 WHERE sphere = ?1",
                params![sphere as i64, status, reason],
            )
            .map(|_| ())
            .map_err(err)
        })
    }

    pub fn set_status(&mut self, status: CampaignStatus) -> Result<(), StoreError> {
        self.in_transaction(|tx, err| {
            tx.execute(
                "UPDATE campaign SET status = ?1 WHERE id = 1",
                params![status],
            )
            .map(|_| ())
            .map_err(err)
        })
    }

    /// Logs an event; written with the next transaction.
    pub fn event(
        &mut self,
        robot_time: f64,
        kind: EventKind,
        pose: Option<PoseKey>,
        detail: &str,
    ) -> Result<(), StoreError> {
        self.pending.push(PendingEvent {
            robot_time,
            kind,
            pose,
            detail: detail.to_owned(),
        });
        Ok(())
    }

    /// Writes the buffered events inside `tx`.
    fn write_events(
        pending: &mut Vec<PendingEvent>,
        tx: &rusqlite::Transaction<'_>,
        err: &dyn Fn(rusqlite::Error) -> StoreError,
    ) -> Result<(), StoreError> {
        if pending.is_empty() {
            return Ok(());
        }
        let mut insert = tx
            .prepare_cached(
                "INSERT INTO events (robot_time, kind, sphere, pose_index, detail) VALUES (?1, ?2, ?3, ?4, ?5)",
            )
            .map_err(err)?;
        for event in pending.drain(..) {
            insert
                .execute(params![
                    event.robot_time,
                    event.kind,
                    event.pose.map(|p| p.sphere as i64),
                    event.pose.map(|p| p.index as i64),
                    event.detail
                ])
                .map_err(err)?;
        }
        Ok(())
    }

    /// Writes the buffered events now.
    pub fn flush(&mut self) -> Result<(), StoreError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        self.in_transaction(|_, _| Ok(()))
    }

    /// Runs `work` in one transaction with the buffered events.
    fn in_transaction(
        &mut self,
        work: impl FnOnce(
            &rusqlite::Transaction<'_>,
            &dyn Fn(rusqlite::Error) -> StoreError,
        ) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        let err = wrap(&self.path);
        let tx = self
            .connection
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
            .map_err(&err)?;
        Self::write_events(&mut self.pending, &tx, &err)?;
        work(&tx, &err)?;
        tx.commit().map_err(&err)
    }

    /// Keeps the samples of a contact move or a settle.
    pub fn stream(
        &mut self,
        sphere: usize,
        kind: StreamKind,
        samples: &[Sample],
    ) -> Result<(), StoreError> {
        let blob = self.encode(samples)?;
        self.in_transaction(|tx, err| {
            tx.execute(
                "INSERT INTO streams (sphere, kind, count, data) VALUES (?1, ?2, ?3, ?4)",
                params![sphere as i64, kind, samples.len() as i64, blob],
            )
            .map(|_| ())
            .map_err(err)
        })
    }

    /// Every pose with its status.
    pub fn poses(&self) -> Result<Vec<PoseRow>, StoreError> {
        let mut query = self
            .connection
            .prepare(
                "SELECT sphere, pose_index, rx, ry, rz, arm_angle, status, attempts, reason
                 FROM poses ORDER BY sphere, pose_index",
            )
            .map_err(|e| self.sqlite(e))?;
        let rows = query
            .query_map([], |row| {
                Ok(PoseRow {
                    planned: PlannedPose {
                        key: PoseKey {
                            sphere: row.get::<_, i64>(0)? as usize,
                            index: row.get::<_, i64>(1)? as usize,
                        },
                        rotation: [row.get(2)?, row.get(3)?, row.get(4)?],
                        arm_angle: row.get(5)?,
                    },
                    status: row.get(6)?,
                    attempts: row.get(7)?,
                    reason: row.get(8)?,
                })
            })
            .map_err(|e| self.sqlite(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sqlite(e))
    }

    /// The summary of every recorded pose, in sphere and pose order.
    pub fn summaries(&self) -> Result<Vec<(PoseKey, PoseSummary)>, StoreError> {
        let mut query = self
            .connection
            .prepare(
                "SELECT s.sphere, s.pose_index, s.mean_q, s.std_q, s.mean_tau
                 FROM summaries s JOIN poses p
                   ON p.sphere = s.sphere AND p.pose_index = s.pose_index
                 WHERE p.status = ?1
                 ORDER BY s.sphere, s.pose_index",
            )
            .map_err(|e| self.sqlite(e))?;
        let rows = query
            .query_map(params![PoseStatus::Recorded], |row| {
                Ok((
                    row.get::<_, i64>(0)?,
                    row.get::<_, i64>(1)?,
                    row.get::<_, Vec<u8>>(2)?,
                    row.get::<_, Vec<u8>>(3)?,
                    row.get::<_, Vec<u8>>(4)?,
                ))
            })
            .map_err(|e| self.sqlite(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sqlite(e))?;
        rows.into_iter()
            .map(|(sphere, index, mean, std, torque)| {
                let key = PoseKey {
                    sphere: sphere as usize,
                    index: index as usize,
                };
                let decode = |blob: &[u8]| self.summary_floats(blob, key);
                Ok((
                    key,
                    PoseSummary {
                        mean_joints: decode(&mean)?,
                        std_joints: decode(&std)?,
                        mean_torque: decode(&torque)?,
                    },
                ))
            })
            .collect()
    }

    /// The raw samples of a recorded pose.
    pub fn samples(&self, key: PoseKey) -> Result<Option<Vec<Sample>>, StoreError> {
        let blob: Option<Vec<u8>> = self
            .connection
            .query_row(
                "SELECT data FROM samples WHERE sphere = ?1 AND pose_index = ?2",
                params![key.sphere as i64, key.index as i64],
                |row| row.get(0),
            )
            .optional()
            .map_err(|e| self.sqlite(e))?;
        blob.map(|b| {
            record::decode(self.sample_format, &b).map_err(|e| StoreError::DamagedSamples {
                path: self.path.clone(),
                pose: key,
                reason: e.to_string(),
            })
        })
        .transpose()
    }

    /// Checks the whole store before a job reads it: SQLite's own check of the file, every
    /// finished pose in the pose log, every recorded pose with its samples, and every
    /// samples blob against its checksum and count. The first problems found are the error.
    pub fn check_integrity(&self) -> Result<(), StoreError> {
        const SHOWN: usize = 5;
        let damaged = |problems: Vec<String>| StoreError::Damaged {
            path: self.path.clone(),
            problems,
        };
        let lines =
            |sql: &str, values: &[&dyn rusqlite::ToSql]| -> Result<Vec<String>, StoreError> {
                let mut query = self.connection.prepare(sql).map_err(|e| self.sqlite(e))?;
                let rows = query
                    .query_map(values, |row| row.get::<_, String>(0))
                    .map_err(|e| self.sqlite(e))?
                    .take(SHOWN)
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| self.sqlite(e))?;
                Ok(rows)
            };
        let mut query = self
            .connection
            .prepare("PRAGMA quick_check")
            .map_err(|e| damaged(vec![e.to_string()]))?;
        let report: Vec<String> = query
            .query_map([], |row| row.get::<_, String>(0))
            .and_then(|rows| rows.take(SHOWN).collect())
            .map_err(|e| damaged(vec![e.to_string()]))?;
        drop(query);
        if report != ["ok"] {
            return Err(damaged(report));
        }
        let unlogged = lines(
            "SELECT 'sphere ' || (p.sphere + 1) || ' pose ' || p.pose_index || ' is finished but not in the pose log'
             FROM poses p WHERE p.status IN (?1, ?2)
               AND NOT EXISTS (SELECT 1 FROM pose_log l WHERE l.sphere = p.sphere AND l.pose_index = p.pose_index)",
            params![PoseStatus::Recorded, PoseStatus::Skipped],
        )?;
        let unsampled = lines(
            "SELECT 'sphere ' || (p.sphere + 1) || ' pose ' || p.pose_index || ' is recorded but has no samples'
             FROM poses p WHERE p.status = ?1
               AND NOT EXISTS (SELECT 1 FROM samples s WHERE s.sphere = p.sphere AND s.pose_index = p.pose_index)",
            params![PoseStatus::Recorded],
        )?;
        let problems: Vec<String> = unlogged.into_iter().chain(unsampled).take(SHOWN).collect();
        if !problems.is_empty() {
            return Err(damaged(problems));
        }
        self.verify_samples()
    }

    /// Checks every samples blob against its checksum (or, in a format without one, decodes
    /// it) and its stored count, without keeping the samples.
    pub fn verify_samples(&self) -> Result<(), StoreError> {
        let mut query = self
            .connection
            .prepare(
                "SELECT sphere, pose_index, count, data FROM samples ORDER BY sphere, pose_index",
            )
            .map_err(|e| self.sqlite(e))?;
        let mut rows = query.query([]).map_err(|e| self.sqlite(e))?;
        while let Some(row) = rows.next().map_err(|e| self.sqlite(e))? {
            let read = |row: &rusqlite::Row<'_>| -> rusqlite::Result<(i64, i64, i64, Vec<u8>)> {
                Ok((row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?))
            };
            let (sphere, index, count, blob) = read(row).map_err(|e| self.sqlite(e))?;
            let pose = PoseKey {
                sphere: sphere.max(0) as usize,
                index: index.max(0) as usize,
            };
            record::verify(self.sample_format, &blob, count.max(0) as usize).map_err(|e| {
                StoreError::DamagedSamples {
                    path: self.path.clone(),
                    pose,
                    reason: e.to_string(),
                }
            })?;
        }
        Ok(())
    }

    /// The streams (`contact`, `settle`) of a sphere, in order.
    pub fn streams(&self, sphere: usize, kind: StreamKind) -> Result<Vec<Vec<Sample>>, StoreError> {
        let mut query = self
            .connection
            .prepare("SELECT data FROM streams WHERE sphere = ?1 AND kind = ?2 ORDER BY id")
            .map_err(|e| self.sqlite(e))?;
        let blobs = query
            .query_map(params![sphere as i64, kind], |row| row.get::<_, Vec<u8>>(0))
            .map_err(|e| self.sqlite(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sqlite(e))?;
        blobs.iter().map(|b| self.decode(b)).collect()
    }

    /// Details of the events of one kind, in order.
    pub fn events(&self, kind: EventKind) -> Result<Vec<String>, StoreError> {
        let mut query = self
            .connection
            .prepare("SELECT detail FROM events WHERE kind = ?1 ORDER BY id")
            .map_err(|e| self.sqlite(e))?;
        let rows = query
            .query_map(params![kind], |row| row.get(0))
            .map_err(|e| self.sqlite(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sqlite(e))
    }

    /// The robot time and detail of the events of one kind, in order.
    pub fn timed_events(&self, kind: EventKind) -> Result<Vec<(f64, String)>, StoreError> {
        let mut query = self
            .connection
            .prepare("SELECT robot_time, detail FROM events WHERE kind = ?1 ORDER BY id")
            .map_err(|e| self.sqlite(e))?;
        let rows = query
            .query_map(params![kind], |row| Ok((row.get(0)?, row.get(1)?)))
            .map_err(|e| self.sqlite(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sqlite(e))
    }

    /// Counts of events by kind.
    pub fn event_count(&self, kind: EventKind) -> Result<u64, StoreError> {
        self.connection
            .query_row(
                "SELECT COUNT(*) FROM events WHERE kind = ?1",
                params![kind],
                |row| row.get::<_, i64>(0),
            )
            .map(|n| n as u64)
            .map_err(|e| self.sqlite(e))
    }

    /// Rows of the samples table (one per recorded pose), for integrity checks.
    pub fn sample_rows(&self) -> Result<u64, StoreError> {
        self.connection
            .query_row("SELECT COUNT(*) FROM samples", [], |row| {
                row.get::<_, i64>(0)
            })
            .map(|n| n as u64)
            .map_err(|e| self.sqlite(e))
    }
}

impl Drop for Store {
    fn drop(&mut self) {
        // Best effort: a store that cannot be written to now has already reported why.
        if !self.pending.is_empty() {
            let _ = self.flush();
        }
    }
}
