//! The tracker campaign (the paper's Section 4.3): the robot visits each configuration of a
//! tracker plan in order (each arc's, then the calibration set's), holds still under a stiff
//! impedance, records its joints and torques, and the tracker measures the target at the end
//! of the recording.
//!
//! ```text
//!  start -> Move(p) -> Settle(p) -> Record(p) -> Measure(p) -> store -> Move(p + 1) ... -> Home
//!              |            |            |             |
//!              +------------+------------+-------------+--> fault: again, up to max_retries;
//!                                                           then skipped with the reason
//! ```
//!
//! Each point is stored in one transaction (the robot's means, the tracker's reading and the
//! point's number together), so a kill loses at most the point in progress and a resumed run
//! measures none twice. A lost robot link is waited out as in the sphere campaign; an
//! unreachable tracker stops the campaign, resumable.

use std::collections::HashSet;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector3;

use super::driver::Driver;
use super::{
    CampaignError, JOINT_MOVE_TIME_S, JOINT_MOVE_VELOCITY_FRACTION, LINK_RETRIES, Progress,
    link_lost,
};
use crate::config::ProcessConfig;
use crate::control::{ControlHandle, Hold, JointMove, MotionKind, MotionLimits, Outcome};
use crate::hal::{Backend, Impedance};
use crate::model::JointVector;
use crate::store::{
    CampaignStatus, EventKind, MeasuredPoint, PointKey, PoseKey, PoseSummary, Store, TrackerGroup,
};
use crate::tracker::{Tracker, TrackerError};

/// The hold the tracker measures in: the iiwa's stiffest Cartesian impedance, so the arm
/// stands as still as it can [N/m, Nm/rad].
const MEASURE_STIFFNESS: f64 = 5000.0;
const MEASURE_ROTATIONAL_STIFFNESS: f64 = 300.0;
/// The arm comes to rest after a joint move before the recording starts [s].
pub const SETTLE_S: f64 = 0.5;
/// The recording the tracker's reading is paired with: the joints and torques averaged over
/// it [s].
pub const RECORD_S: f64 = 0.2;
/// How far the TCP may drift in the hold before the point counts as failed [mm].
const HOLD_TRAVEL_MM: f64 = 1.0;
/// Extra time a hold may take beyond its length [s].
const HOLD_MARGIN_S: f64 = 5.0;

/// What the tracker campaign did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackerSummary {
    pub planned: usize,
    pub recorded: usize,
    pub skipped: usize,
    pub faults: usize,
    pub robot_time_s: f64,
    pub aborted: bool,
}

/// A tracker campaign over a control loop and a tracker.
pub struct TrackerCampaign<'a, B: Backend, T: Tracker> {
    driver: Driver<'a, B>,
    store: &'a mut Store,
    tracker: &'a mut T,
    progress: &'a mut dyn Progress,
    abort: Arc<AtomicBool>,
    groups: Vec<TrackerGroup>,
    process: ProcessConfig,
    summary: TrackerSummary,
}

/// How one attempt at a point ended.
enum Attempt {
    Measured(MeasuredPoint),
    /// The robot or the tracker failed it: try again.
    Failed(String),
    /// The link went away during the recording: waited out, tried again, not an attempt.
    LinkLost(String),
}

impl<'a, B: Backend, T: Tracker> TrackerCampaign<'a, B, T> {
    /// A campaign of `groups` (already planned in `store` by [`Store::plan_tracker`]).
    pub fn new(
        groups: Vec<TrackerGroup>,
        process: ProcessConfig,
        control: &'a mut ControlHandle<B>,
        store: &'a mut Store,
        tracker: &'a mut T,
        progress: &'a mut dyn Progress,
        abort: Arc<AtomicBool>,
    ) -> Self {
        let planned = groups.iter().map(|g| g.configurations.len()).sum();
        Self {
            driver: Driver::new(control),
            store,
            tracker,
            progress,
            abort,
            groups,
            process,
            summary: TrackerSummary {
                planned,
                ..TrackerSummary::default()
            },
        }
    }

    /// Measures every point the store does not hold yet, then goes home.
    pub fn run(mut self) -> Result<TrackerSummary, CampaignError> {
        let finished: HashSet<PointKey> = self.store.tracker_finished()?;
        self.progress.planned(self.summary.planned, finished.len());
        let points: Vec<(PointKey, JointVector)> = self
            .groups
            .iter()
            .enumerate()
            .flat_map(|(group, g)| {
                g.configurations
                    .iter()
                    .enumerate()
                    .map(move |(point, q)| (PointKey { group, point }, *q))
            })
            .filter(|(key, _)| !finished.contains(key))
            .collect();
        for (key, q) in points {
            if self.abort.load(Ordering::Relaxed) {
                self.summary.aborted = true;
                break;
            }
            self.point(key, &q)?;
        }
        let home = self.process.home_joints;
        let result = self.joint_move(home)?;
        if result != Outcome::Done {
            self.fault(None, &format!("move home: {result}"))?;
        }
        self.summary.robot_time_s = self.driver.last_state.time;
        self.store.set_status(if self.summary.aborted {
            CampaignStatus::Aborted
        } else {
            CampaignStatus::Complete
        })?;
        Ok(self.summary)
    }

    /// One point, tried up to `max_retries` + 1 times, stored or skipped.
    fn point(&mut self, key: PointKey, q: &JointVector) -> Result<(), CampaignError> {
        let attempts_allowed = self.process.max_retries + 1;
        let mut last = String::new();
        let mut attempt = 1;
        let mut link_cuts = 0;
        while attempt <= attempts_allowed {
            match self.attempt(q)? {
                Attempt::Measured(measured) => {
                    self.store.record_tracker_point(key, attempt, &measured)?;
                    self.summary.recorded += 1;
                    self.progress.pose_finished(pose_key(key), true);
                    return Ok(());
                }
                Attempt::Failed(what) => {
                    self.fault(Some(key), &what)?;
                    last = what;
                    attempt += 1;
                }
                Attempt::LinkLost(what) => {
                    self.fault(Some(key), &what)?;
                    link_cuts += 1;
                    if link_cuts > LINK_RETRIES {
                        return Err(CampaignError::LinkDown(format!(
                            "the recording was cut off {LINK_RETRIES} times"
                        )));
                    }
                    let hold = self.waiting_hold();
                    self.driver.wait_for_the_link(self.store, hold)?;
                }
            }
        }
        let reason = format!("failed {attempts_allowed} times, last: {last}");
        self.store
            .skip_tracker_point(key, attempts_allowed, &reason)?;
        self.summary.skipped += 1;
        self.progress.pose_finished(pose_key(key), false);
        Ok(())
    }

    /// Move, settle, record, measure.
    fn attempt(&mut self, q: &JointVector) -> Result<Attempt, CampaignError> {
        let moved = self.joint_move(*q)?;
        if moved != Outcome::Done {
            return Ok(Attempt::Failed(format!("joint move: {moved}")));
        }
        let settled = self.settle()?;
        if settled != Outcome::Done {
            return Ok(Attempt::Failed(format!("settle: {settled}")));
        }
        let recorded = self.record()?;
        if link_lost(recorded) {
            return Ok(Attempt::LinkLost(format!("record: {recorded}")));
        }
        if recorded != Outcome::Done || self.driver.samples.is_empty() {
            return Ok(Attempt::Failed(format!("record: {recorded}")));
        }
        // The robot holds still (on a virtual clock its time stands still) while the tracker
        // measures: the reading belongs to the recording just ended.
        let reading = match self.tracker.measure(self.driver.last_state.time) {
            Ok(reading) => reading,
            Err(TrackerError::Unreachable(message)) => {
                return Err(CampaignError::Tracker(message));
            }
            Err(error) => return Ok(Attempt::Failed(error.to_string())),
        };
        let summary = PoseSummary::of(&self.driver.samples);
        Ok(Attempt::Measured(MeasuredPoint {
            joints: summary.mean_joints.into(),
            torque: summary.mean_torque.into(),
            position_mm: reading.position_mm,
            sigma_mm: reading.sigma_mm,
            tracker_time_s: reading.time_s,
            robot_time_s: self.driver.last_state.time,
        }))
    }

    /// The waiting hold of a lost link: the measuring hold, briefly, with no force limit.
    fn waiting_hold(&self) -> (MotionKind, MotionLimits) {
        let kind = MotionKind::Hold(Hold {
            duration_s: 0.05,
            impedance: self.measure_impedance(),
        });
        let limits = MotionLimits {
            force_n: f64::INFINITY,
            time_s: 1.0,
            travel_mm: f64::INFINITY,
            anchor: None,
        };
        (kind, limits)
    }

    fn measure_impedance(&self) -> Impedance {
        Impedance {
            translational: Vector3::repeat(MEASURE_STIFFNESS),
            rotational: MEASURE_ROTATIONAL_STIFFNESS,
            damping_ratio: self.process.damping_ratio,
        }
    }

    fn joint_move(&mut self, target: JointVector) -> Result<Outcome, CampaignError> {
        let kind = MotionKind::Joint(JointMove {
            target,
            velocity_fraction: JOINT_MOVE_VELOCITY_FRACTION,
        });
        let limits = MotionLimits {
            force_n: self.process.force_limit_n,
            time_s: JOINT_MOVE_TIME_S,
            travel_mm: f64::INFINITY,
            anchor: None,
        };
        let hold = self.waiting_hold();
        let result =
            self.driver
                .run_motion_through_link(self.store, kind, limits, "joint move", hold)?;
        Ok(result.outcome)
    }

    /// The measuring hold of `duration_s`.
    fn measuring_hold(&self, duration_s: f64) -> (MotionKind, MotionLimits) {
        let kind = MotionKind::Hold(Hold {
            duration_s,
            impedance: self.measure_impedance(),
        });
        let limits = MotionLimits {
            force_n: self.process.force_limit_n,
            time_s: duration_s + HOLD_MARGIN_S,
            travel_mm: HOLD_TRAVEL_MM,
            anchor: None,
        };
        (kind, limits)
    }

    /// The settle before a recording (run again whenever the link takes it away).
    fn settle(&mut self) -> Result<Outcome, CampaignError> {
        let (kind, limits) = self.measuring_hold(SETTLE_S);
        let hold = self.waiting_hold();
        let result = self
            .driver
            .run_motion_through_link(self.store, kind, limits, "settle", hold)?;
        Ok(result.outcome)
    }

    /// The recording the tracker's reading goes with: its samples in the driver.
    fn record(&mut self) -> Result<Outcome, CampaignError> {
        let (kind, limits) = self.measuring_hold(RECORD_S);
        Ok(self
            .driver
            .run_motion(self.store, kind, limits, true)?
            .outcome)
    }

    fn fault(&mut self, key: Option<PointKey>, what: &str) -> Result<(), CampaignError> {
        self.summary.faults += 1;
        let detail = match key {
            Some(key) => format!(
                "tracker group {} point {}: {what}",
                key.group + 1,
                key.point + 1
            ),
            None => what.to_owned(),
        };
        self.store
            .event(self.driver.last_state.time, EventKind::Fault, None, &detail)?;
        self.progress.fault(&detail);
        Ok(())
    }
}

/// A point as the progress sink's pose (group as the sphere).
fn pose_key(key: PointKey) -> PoseKey {
    PoseKey {
        sphere: key.group,
        index: key.point,
    }
}
