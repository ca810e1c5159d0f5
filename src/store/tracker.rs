//! The tracker campaign's rows in a campaign's store: its plan (each arc's configurations and
//! the calibration set's, in order) and each point's measurement, one transaction per point,
//! numbered in the order they were measured.

use std::collections::HashSet;

use nalgebra::Vector3;
use rusqlite::params;

use super::{PoseStatus, Store, StoreError, blob_floats, floats_blob};
use crate::model::JointVector;

/// The tracker tables (created with the rest of the schema).
pub(super) const TRACKER_SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS tracker_points (
    arc INTEGER NOT NULL,
    point INTEGER NOT NULL,
    joint INTEGER,
    q BLOB NOT NULL,
    status TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    reason TEXT,
    mean_q BLOB,
    mean_tau BLOB,
    x_mm REAL, y_mm REAL, z_mm REAL,
    sigma_mm REAL,
    tracker_time REAL,
    robot_time REAL,
    sequence INTEGER UNIQUE,
    PRIMARY KEY (arc, point)
);
";

/// One group of a tracker plan: an arc of `joint` (0-based) or, `None`, the calibration set.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerGroup {
    pub joint: Option<usize>,
    pub configurations: Vec<JointVector>,
}

impl TrackerGroup {
    /// The plan a store holds, from its rows (in plan order).
    pub fn from_rows(rows: &[TrackerRow]) -> Vec<Self> {
        let mut groups: Vec<Self> = Vec::new();
        for row in rows {
            if groups.len() <= row.key.group {
                groups.resize_with(row.key.group + 1, || Self {
                    joint: row.joint,
                    configurations: Vec::new(),
                });
            }
            groups[row.key.group].configurations.push(row.planned);
        }
        groups
    }
}

/// A point of the tracker campaign: group and index in it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PointKey {
    pub group: usize,
    pub point: usize,
}

/// A measured point as the store holds it.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerRow {
    pub key: PointKey,
    pub joint: Option<usize>,
    pub planned: JointVector,
    pub status: PoseStatus,
    pub attempts: u32,
    pub reason: Option<String>,
    /// The robot's mean measured joints and torques over the recording, and the tracker's
    /// reading, when recorded.
    pub measured: Option<MeasuredPoint>,
    /// The order it finished in (1 for the first).
    pub sequence: Option<u64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredPoint {
    pub joints: JointVector,
    pub torque: JointVector,
    pub position_mm: Vector3<f64>,
    pub sigma_mm: f64,
    pub tracker_time_s: f64,
    pub robot_time_s: f64,
}

impl Store {
    /// Records the tracker plan, or checks that a resumed store holds the same one.
    pub fn plan_tracker(&mut self, groups: &[TrackerGroup]) -> Result<(), StoreError> {
        let stored = self.tracker_rows()?;
        let planned: usize = groups.iter().map(|g| g.configurations.len()).sum();
        if !stored.is_empty() {
            let same = stored.len() == planned
                && stored.iter().all(|row| {
                    groups.get(row.key.group).is_some_and(|g| {
                        g.joint == row.joint
                            && g.configurations.get(row.key.point) == Some(&row.planned)
                    })
                });
            return if same {
                Ok(())
            } else {
                Err(StoreError::NotACampaign {
                    path: self.path.clone(),
                    reason: format!(
                        "its tracker plan ({} points) is not this one ({planned} points): resume it with the plan it was started with, or start a new campaign",
                        stored.len()
                    ),
                })
            };
        }
        self.in_transaction(|tx, err| {
            let mut insert = tx
                .prepare(
                    "INSERT INTO tracker_points (arc, point, joint, q, status) VALUES (?1, ?2, ?3, ?4, ?5)",
                )
                .map_err(err)?;
            for (g, group) in groups.iter().enumerate() {
                for (p, q) in group.configurations.iter().enumerate() {
                    let q: [f64; 7] = (*q).into();
                    insert
                        .execute(params![
                            g as i64,
                            p as i64,
                            group.joint.map(|j| j as i64),
                            floats_blob(&q),
                            PoseStatus::Pending
                        ])
                        .map_err(err)?;
                }
            }
            Ok(())
        })
    }

    /// Whether the store holds a tracker plan: a tracker campaign's (a store written before
    /// tracker campaigns existed holds none).
    pub fn has_tracker_plan(&self) -> Result<bool, StoreError> {
        let has_table: bool = self
            .connection
            .query_row(
                "SELECT COUNT(*) > 0 FROM sqlite_master WHERE type = 'table' AND name = 'tracker_points'",
                [],
                |row| row.get(0),
            )
            .map_err(|e| self.sqlite(e))?;
        if !has_table {
            return Ok(false);
        }
        self.connection
            .query_row("SELECT EXISTS (SELECT 1 FROM tracker_points)", [], |row| {
                row.get(0)
            })
            .map_err(|e| self.sqlite(e))
    }

    /// Points already finished (recorded or skipped).
    pub fn tracker_finished(&self) -> Result<HashSet<PointKey>, StoreError> {
        Ok(self
            .tracker_rows()?
            .into_iter()
            .filter(|row| row.status.is_finished())
            .map(|row| row.key)
            .collect())
    }

    /// Records a point: the robot's means, the tracker's reading, its status and its number,
    /// in one transaction.
    pub fn record_tracker_point(
        &mut self,
        key: PointKey,
        attempts: u32,
        measured: &MeasuredPoint,
    ) -> Result<(), StoreError> {
        let path = self.path.clone();
        self.in_transaction(|tx, err| {
            let joints: [f64; 7] = measured.joints.into();
            let torque: [f64; 7] = measured.torque.into();
            let updated = tx
                .execute(
                    "UPDATE tracker_points SET status = ?3, attempts = ?4, reason = NULL,
                        mean_q = ?5, mean_tau = ?6, x_mm = ?7, y_mm = ?8, z_mm = ?9,
                        sigma_mm = ?10, tracker_time = ?11, robot_time = ?12,
                        sequence = (SELECT COALESCE(MAX(sequence), 0) + 1 FROM tracker_points)
                     WHERE arc = ?1 AND point = ?2 AND sequence IS NULL",
                    params![
                        key.group as i64,
                        key.point as i64,
                        PoseStatus::Recorded,
                        attempts,
                        floats_blob(&joints),
                        floats_blob(&torque),
                        measured.position_mm.x,
                        measured.position_mm.y,
                        measured.position_mm.z,
                        measured.sigma_mm,
                        measured.tracker_time_s,
                        measured.robot_time_s
                    ],
                )
                .map_err(err)?;
            if updated == 1 {
                Ok(())
            } else {
                Err(StoreError::NotACampaign {
                    path,
                    reason: format!("tracker point {key:?} was never planned or is finished"),
                })
            }
        })
    }

    /// Marks a point skipped with its reason.
    pub fn skip_tracker_point(
        &mut self,
        key: PointKey,
        attempts: u32,
        reason: &str,
    ) -> Result<(), StoreError> {
        self.in_transaction(|tx, err| {
            tx.execute(
                "UPDATE tracker_points SET status = ?3, attempts = ?4, reason = ?5,
                    sequence = (SELECT COALESCE(MAX(sequence), 0) + 1 FROM tracker_points)
                 WHERE arc = ?1 AND point = ?2 AND sequence IS NULL",
                params![
                    key.group as i64,
                    key.point as i64,
                    PoseStatus::Skipped,
                    attempts,
                    reason
                ],
            )
            .map(drop)
            .map_err(err)
        })
    }

    /// Every planned point, in plan order.
    pub fn tracker_rows(&self) -> Result<Vec<TrackerRow>, StoreError> {
        let mut query = self
            .connection
            .prepare(
                "SELECT arc, point, joint, q, status, attempts, reason, mean_q, mean_tau,
                        x_mm, y_mm, z_mm, sigma_mm, tracker_time, robot_time, sequence
                 FROM tracker_points ORDER BY arc, point",
            )
            .map_err(|e| self.sqlite(e))?;
        let path = self.path.clone();
        let damaged = |what: &str| StoreError::Damaged {
            path: path.clone(),
            problems: vec![format!("a tracker point's {what} is not 7 numbers")],
        };
        let rows = query
            .query_map([], |row| {
                Ok((
                    row.get::<_, i64>(0)?,
                    row.get::<_, i64>(1)?,
                    row.get::<_, Option<i64>>(2)?,
                    row.get::<_, Vec<u8>>(3)?,
                    row.get::<_, PoseStatus>(4)?,
                    row.get::<_, i64>(5)?,
                    row.get::<_, Option<String>>(6)?,
                    row.get::<_, Option<Vec<u8>>>(7)?,
                    row.get::<_, Option<Vec<u8>>>(8)?,
                    [
                        row.get::<_, Option<f64>>(9)?,
                        row.get::<_, Option<f64>>(10)?,
                        row.get::<_, Option<f64>>(11)?,
                        row.get::<_, Option<f64>>(12)?,
                        row.get::<_, Option<f64>>(13)?,
                        row.get::<_, Option<f64>>(14)?,
                    ],
                    row.get::<_, Option<i64>>(15)?,
                ))
            })
            .map_err(|e| self.sqlite(e))?;
        let mut out = Vec::new();
        for row in rows {
            let (
                group,
                point,
                joint,
                q,
                status,
                attempts,
                reason,
                mean_q,
                mean_tau,
                values,
                sequence,
            ) = row.map_err(|e| self.sqlite(e))?;
            let planned = blob_floats(&q).ok_or_else(|| damaged("planned joints"))?;
            let measured = match (status, mean_q, mean_tau, values) {
                (
                    PoseStatus::Recorded,
                    Some(mean_q),
                    Some(mean_tau),
                    [
                        Some(x),
                        Some(y),
                        Some(z),
                        Some(sigma),
                        Some(tracker),
                        Some(robot),
                    ],
                ) => Some(MeasuredPoint {
                    joints: blob_floats(&mean_q)
                        .ok_or_else(|| damaged("mean joints"))?
                        .into(),
                    torque: blob_floats(&mean_tau)
                        .ok_or_else(|| damaged("mean torques"))?
                        .into(),
                    position_mm: Vector3::new(x, y, z),
                    sigma_mm: sigma,
                    tracker_time_s: tracker,
                    robot_time_s: robot,
                }),
                (PoseStatus::Recorded, ..) => return Err(damaged("measurement")),
                _ => None,
            };
            out.push(TrackerRow {
                key: PointKey {
                    group: group as usize,
                    point: point as usize,
                },
                joint: joint.map(|j| j as usize),
                planned: planned.into(),
                status,
                attempts: attempts as u32,
                reason,
                measured,
                sequence: sequence.map(|s| s as u64),
            });
        }
        Ok(out)
    }
}
