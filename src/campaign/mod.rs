//! Algorithm 2 as an explicit state machine, driven from the supervisor's thread.
//!
//! ```text
//!                        no contact, approach move failed
//!                     +-------- Retreat(s) <--------+
//!                     v                             |
//!  start -> Approach(s) -> Contact(s) -> Settle(s) -> Move(s,p) <-> Record(s,p) -> Release(s)
//!                     ^        |            |          |             |              |
//!                     |        +------------+----------+-------------+              v
//!                     |             | fault (the coupling may be seated)       Home(then)
//!                     |             v                                           |      |
//!                     |        Recover(s) -> Contact(s)  (aborted: Home)        |      v
//!                     |                                                         |     Done
//!                     +------------------------- next sphere -------------------+
//!
//!  out of coupling attempts (Approach, Contact, Settle) or approach frame unreachable:
//!      SkipSphere(s) -> Approach(next sphere) | Home
//!  no safe path to a pose from the last one, but from the coupled start:
//!      Move(s,p) -> Recouple(s) -> Contact(s) -> Settle(s) -> Move(s,p)
//! ```
//!
//! Every state runs its work (one function named for it: a motion of the control loop or a
//! few) and [`Campaign::step`] picks the next state from how it ended: every transition is in
//! that one match. A failed pose is logged and counted, the coupling recovered, and the pose
//! tried again after re-coupling; a pose that fails `max_retries` times is skipped with its
//! reason, and so is a sphere whose coupling fails that often. An abort request takes any
//! state that has moved the robot to `Recover` and then home. Each recorded pose is stored in
//! one transaction; a resumed campaign skips what the store already holds.

mod driver;
pub mod estimate;
pub mod plan_file;
pub mod sweep;
pub mod tracker;

use driver::{Driver, MotionResult};

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use nalgebra::{Rotation3, Translation3, Vector3};

use crate::config::{Config, ProcessConfig};
use crate::control::{
    CartesianMove, ControlHandle, Decouple, Hold, JointMove, MotionKind, MotionLimits, Outcome,
    Request, Sample, UntilForce,
};
use crate::hal::{Backend, Impedance, RobotState, SafetyState, SessionState};
use crate::model::{ArmConfig, JointVector, Pose, RobotModel};
use crate::store::{
    CampaignStatus, EventKind, PlannedPose, PoseKey, PoseRow, PoseStatus, SphereStatus, Store,
    StoreError, StreamKind,
};
use sweep::{Route, SweepPoint, SweepPose};

/// Stiffness of free moves between home and the approach frames [N/m].
const FREE_STIFFNESS: f64 = 1000.0;
/// Rotational stiffness of free moves [Nm/rad].
const FREE_ROTATIONAL_STIFFNESS: f64 = 150.0;
/// Joint moves run at this share of the joint velocity limits.
const JOINT_MOVE_VELOCITY_FRACTION: f64 = 0.3;
/// Longest a joint move may take: the longest between home and an approach posture at that
/// share of the limits is well under half of it [s].
const JOINT_MOVE_TIME_S: f64 = 60.0;
/// Pull-off stiffness: with the configured distance it pulls well beyond the magnet [N/m].
const DECOUPLE_STIFFNESS: f64 = 2000.0;
const DECOUPLE_SPEED_MM_S: f64 = 50.0;
/// A retreat reorients at this multiple of the sweep's angular velocity: it is uncoupled.
const RETREAT_ANGULAR_SPEED_FACTOR: f64 = 2.0;
/// Longest a retreat to the approach frame may take [s].
const RETREAT_TIME_S: f64 = 30.0;
/// How far the controller's TCP may wander from the coupled centre before the coupling
/// counts as lost [mm] (the nominal model's own error moves it about 1 mm over a sweep).
const COUPLED_TRAVEL_MM: f64 = 2.5;
/// The settle may move the TCP further while the coupling seats [mm].
const SETTLE_TRAVEL_MM: f64 = COUPLED_TRAVEL_MM * 4.0;
/// A coupled move's time limit covers this reorientation (wider than any grid step) at the
/// sweep's angular velocity, this many times over, plus the margin [deg].
const COUPLED_MOVE_SPAN_DEG: f64 = 80.0;
const COUPLED_MOVE_TIME_FACTOR: f64 = 2.0;
/// Extra time a motion may take beyond its plan [s].
const TIME_MARGIN_S: f64 = 5.0;
/// Samples at the end of the settle averaged for the coupled centre.
const CENTRE_SAMPLES: usize = 500;
/// How long to wait for a protective stop (or the commanding session) to clear before
/// recovering anyway [s].
const STOP_WAIT_S: f64 = 10.0;
/// One hold of a wait for a stop, a push or the link [s], and its time limit [s].
const WAITING_HOLD_S: f64 = 0.05;
const WAITING_HOLD_TIME_LIMIT_S: f64 = 1.0;
/// Share of a recording's cycles that must arrive for the pose to be kept: a link that loses
/// a datagram now and then (UDP) costs samples, not poses; the mean of the rest is as good.
const RECORDING_MIN_FRACTION: f64 = 0.9;
/// Wall time the campaign waits for a lost link (or commanding session) to return before it
/// stops, resumable: long enough for a robot controller to re-open its session.
const LINK_WAIT: Duration = Duration::from_secs(30);
/// Times one motion is tried again after the link returned before the campaign stops: a link
/// that keeps failing that often is no link to calibrate over.
const LINK_RETRIES: u32 = 20;
/// Wall time the loop's thread is given to stop after a shutdown request.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(5);
/// Hold attempts after which that wait gives up when no states arrive to clock it.
const STOP_WAIT_ATTEMPTS: u32 = 2_000;

#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("the control loop stopped answering: {0}")]
    ControlLost(String),
    #[error("the home posture is unusable: {0}")]
    Home(String),
    #[error(
        "the robot link is down ({0}): the campaign stopped with everything recorded so far; resume it once the robot is back"
    )]
    LinkDown(String),
    #[error(
        "the tracker cannot be reached ({0}): the campaign stopped with everything measured so far; resume it once the tracker is back"
    )]
    Tracker(String),
}

/// Whether a motion ended because the link or the commanding session went away: a wait for
/// the link, never a failed attempt at a pose or a coupling.
fn link_lost(outcome: Outcome) -> bool {
    matches!(outcome, Outcome::CommunicationLost | Outcome::SessionLost)
}

/// What a campaign reports as it goes.
pub trait Progress {
    /// The campaign's size, and how much of it a resumed store already holds.
    fn planned(&mut self, _poses: usize, _finished: usize) {}
    fn sphere_started(&mut self, _sphere: usize, _poses: usize) {}
    /// The contact move reached the trigger force: the coupling is seating.
    fn contact(&mut self, _sphere: usize) {}
    fn pose_finished(&mut self, _key: PoseKey, _recorded: bool) {}
    fn fault(&mut self, _what: &str) {}
}

/// A progress sink that ignores everything.
pub struct Quiet;
impl Progress for Quiet {}

/// The campaign's result.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    pub planned: usize,
    pub recorded: usize,
    pub skipped: usize,
    /// Poses recorded after at least one failed attempt.
    pub retried: usize,
    pub faults: usize,
    pub recoveries: usize,
    /// Couplings seated again to reach a pose from the coupled start (not faults).
    pub recouplings: usize,
    pub skipped_spheres: Vec<(usize, String)>,
    /// The robot's clock at the end [s].
    pub robot_time_s: f64,
    pub aborted: bool,
}

/// What the campaign needs to know of the cell.
#[derive(Clone, Debug)]
pub struct CampaignSettings {
    pub process: ProcessConfig,
    /// The daemon's model.
    pub model: RobotModel,
    /// Sphere centres as configured (world, mm).
    pub spheres: [Vector3<f64>; 3],
    /// The taught approach frames' error (a scenario's fault), per sphere [mm].
    pub approach_offsets: [Vector3<f64>; 3],
    pub poses_per_sphere: Option<usize>,
    /// The poses to record instead of the grid's ([`plan_file`]).
    pub plan: Option<plan_file::SweepPlan>,
}

impl CampaignSettings {
    pub fn from_config(config: &Config) -> Self {
        Self {
            process: config.process.clone(),
            model: config.robot_model(),
            spheres: config.cell.sphere_centres,
            approach_offsets: [Vector3::zeros(); 3],
            poses_per_sphere: None,
            plan: None,
        }
    }
}

/// One sphere's plan.
struct SpherePlan {
    approach: Rotation3<f64>,
    config: ArmConfig,
    poses: Vec<(SweepPose, Result<(), String>)>,
}

/// Where the state machine is. The diagram in the module doc is this enum with [`Campaign::step`].
#[derive(Clone, Debug, PartialEq)]
enum State {
    /// Joint move to the sphere's approach posture.
    Approach {
        sphere: usize,
    },
    /// Along the approach axis until the trigger force.
    Contact {
        sphere: usize,
    },
    /// The coupling seats under a low stiffness; its end gives the coupled centre.
    Settle {
        sphere: usize,
    },
    /// Coupled reorientation to the pose.
    Move {
        sphere: usize,
        pose: usize,
    },
    /// Hold and record the pose.
    Record {
        sphere: usize,
        pose: usize,
    },
    /// Uncoupled after a failed approach or contact: back to the approach frame.
    Retreat {
        sphere: usize,
    },
    /// Perhaps coupled after a fault: wait for the link and a stop, decouple, retreat.
    Recover {
        sphere: usize,
    },
    /// Coupled, before a pose no safe path reaches from where the sweep is: decouple and
    /// retreat, to seat the coupling again and reach the pose from the coupled start.
    Recouple {
        sphere: usize,
    },
    /// Out of coupling attempts: leave the sphere and skip what is left of it.
    SkipSphere {
        sphere: usize,
        leave: Leave,
        reason: String,
    },
    /// Every pose of the sphere finished: decouple and retreat.
    Release {
        sphere: usize,
    },
    /// Joint move home, then the next sphere (`then`) or the end.
    Home {
        then: Option<usize>,
    },
    Done,
}

/// How a skipped sphere is left.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Leave {
    /// The robot never moved towards it (its approach frame is unreachable).
    AsIs,
    /// Uncoupled: back to the approach frame.
    Retreat,
    /// Perhaps coupled: wait for a stop to clear, decouple, back to the approach frame.
    Decouple,
}

/// How the approach ended.
enum Approached {
    Reached,
    /// The approach frame has no inverse kinematics solution.
    Unreachable(String),
    Failed,
}

/// How the contact move ended.
enum Contacted {
    Triggered,
    /// The travel limit passed without the trigger force: nothing is there.
    NoContact,
    Failed(Outcome),
}

/// A pose's move or recording that failed, with what to log.
struct PoseFailure {
    what: String,
    outcome: Outcome,
}

/// How a pose's coupled move ended.
enum Moved {
    Reached,
    Failed(PoseFailure),
    /// Not begun: only from the coupled start does a safe path reach the pose.
    Recouple,
}

/// A campaign running over a control loop.
pub struct Campaign<'a, B: Backend> {
    settings: CampaignSettings,
    driver: Driver<'a, B>,
    store: &'a mut Store,
    progress: &'a mut dyn Progress,
    abort: Arc<AtomicBool>,
    plans: Vec<SpherePlan>,
    summary: Summary,
    pose_attempts: HashMap<PoseKey, u32>,
    /// Poses finished (recorded or skipped), read from the store once and kept with it: asking
    /// the store at every pose would scan it every time.
    finished: HashSet<PoseKey>,
    contact_failures: [u32; 3],
    /// The coupled centre as the controller sees it, per sphere.
    centre: Vector3<f64>,
    /// Where the coupled setpoint is in the sweep's coordinates.
    at: SweepPoint,
    /// Coupled steps the link has cut off since a pose was last recorded.
    link_cuts: u32,
}

fn impedance(translational: Vector3<f64>, process: &ProcessConfig) -> Impedance {
    Impedance {
        translational,
        rotational: process.rotational_stiffness,
        damping_ratio: process.damping_ratio,
    }
}

/// Why an unreachable pose is skipped, as the store keeps it.
fn unreachable_reason(reason: &str) -> String {
    format!("unreachable: {reason}")
}

/// The campaign's plan: per sphere, the approach orientation and the ordered poses with their
/// reachability. Computed before the robot moves (it takes a moment: the approach search solves
/// the inverse kinematics of every pose for each candidate orientation).
pub struct Plan {
    settings: CampaignSettings,
    spheres: Vec<SpherePlan>,
    planned: usize,
}

impl Plan {
    /// Plans the campaign and records the planned poses in `store`.
    pub fn new(settings: CampaignSettings, store: &mut Store) -> Result<Self, CampaignError> {
        let (plan, planned) = Self::compute(settings)?;
        store.plan(&planned)?;
        Ok(plan)
    }

    /// Plans the campaign without a store (to check a plan): the plan and its poses' rows.
    pub fn compute(
        mut settings: CampaignSettings,
    ) -> Result<(Self, Vec<PlannedPose>), CampaignError> {
        // A plan's own recording length is the campaign's, its estimate's and its resume's.
        if let Some(hold) = settings.plan.as_ref().and_then(|plan| plan.record_hold_s) {
            settings.process.record_hold_s = hold;
        }
        let (_, config) = settings
            .model
            .arm_angle(&settings.process.home_joints)
            .map_err(|e| CampaignError::Home(e.to_string()))?;
        let grid_poses = sweep::ordered(&settings.process.sweep, settings.poses_per_sphere);
        let full_grid = sweep::ordered(&settings.process.sweep, None);
        let mut spheres = Vec::with_capacity(3);
        let mut planned = Vec::new();
        for (sphere, centre) in settings.spheres.iter().enumerate() {
            let poses = match &settings.plan {
                Some(plan) => &plan.spheres[sphere],
                None => &grid_poses,
            };
            let (approach, reach) = sweep::plan_sphere(
                &settings.model,
                centre,
                settings.process.approach_height_mm,
                poses,
                &full_grid,
                config,
            );
            let poses: Vec<_> = reach
                .into_iter()
                .map(|(pose, reach)| (pose, reach.map(|_| ())))
                .collect();
            for (pose, _) in &poses {
                planned.push(PlannedPose {
                    key: PoseKey {
                        sphere,
                        index: pose.index,
                    },
                    rotation: pose.rotation,
                    arm_angle: pose.arm_angle,
                });
            }
            spheres.push(SpherePlan {
                approach,
                config,
                poses,
            });
        }
        let plan = Self {
            settings,
            spheres,
            planned: planned.len(),
        };
        Ok((plan, planned))
    }

    /// Poses planned over all spheres.
    pub fn len(&self) -> usize {
        self.planned
    }

    /// Where the poses came from when they are a plan's rather than the configured grid's.
    pub fn plan_origin(&self) -> Option<&str> {
        self.settings.plan.as_ref().map(|plan| plan.origin.as_str())
    }

    /// The planned poses the robot cannot reach, with the reason: skipped before it moves.
    pub fn unreachable(&self) -> Vec<(PoseKey, String)> {
        self.spheres
            .iter()
            .enumerate()
            .flat_map(|(sphere, plan)| {
                plan.poses.iter().filter_map(move |(pose, reach)| {
                    reach.as_ref().err().map(|reason| {
                        (
                            PoseKey {
                                sphere,
                                index: pose.index,
                            },
                            unreachable_reason(reason),
                        )
                    })
                })
            })
            .collect()
    }

    pub fn is_empty(&self) -> bool {
        self.planned == 0
    }
}

impl<'a, B: Backend> Campaign<'a, B> {
    pub fn new(
        plan: Plan,
        control: &'a mut ControlHandle<B>,
        store: &'a mut Store,
        progress: &'a mut dyn Progress,
        abort: Arc<AtomicBool>,
    ) -> Self {
        let summary = Summary {
            planned: plan.planned,
            ..Summary::default()
        };
        Self {
            settings: plan.settings,
            driver: Driver::new(control),
            store,
            progress,
            abort,
            plans: plan.spheres,
            summary,
            pose_attempts: HashMap::new(),
            finished: HashSet::new(),
            contact_failures: [0; 3],
            centre: Vector3::zeros(),
            at: SweepPoint::COUPLED,
            link_cuts: 0,
        }
    }

    /// Runs the campaign to its end (or an abort) and returns its summary.
    pub fn run(mut self) -> Result<Summary, CampaignError> {
        self.finished = self.store.finished()?;
        self.progress
            .planned(self.summary.planned, self.finished.len());
        // Unreachable poses are skipped before the robot moves.
        for sphere in 0..3 {
            for (pose, reach) in &self.plans[sphere].poses {
                let key = PoseKey {
                    sphere,
                    index: pose.index,
                };
                if let Err(reason) = reach
                    && !self.finished.contains(&key)
                {
                    self.store.skip_pose(key, 0, &unreachable_reason(reason))?;
                    self.finished.insert(key);
                    self.progress.pose_finished(key, false);
                }
            }
        }
        for sphere in 0..3 {
            if self.poses_left(sphere) == 0 {
                self.store.set_sphere(sphere, SphereStatus::Done, None)?;
            }
        }
        let mut state = match self.sphere_from(0) {
            Some(sphere) => State::Approach { sphere },
            None => State::Home { then: None },
        };
        while state != State::Done {
            if self.abort.load(Ordering::Relaxed) && !self.summary.aborted {
                state = self.on_abort(state)?;
            }
            state = self.step(state)?;
        }
        let poses = self.store.poses()?;
        let recorded = |p: &&PoseRow| p.status == PoseStatus::Recorded;
        self.summary.recorded = poses.iter().filter(recorded).count();
        self.summary.skipped = poses
            .iter()
            .filter(|p| p.status == PoseStatus::Skipped)
            .count();
        self.summary.retried = poses
            .iter()
            .filter(recorded)
            .filter(|p| p.attempts > 1)
            .count();
        self.summary.robot_time_s = self.driver.last_state.time;
        let status = if self.summary.aborted {
            CampaignStatus::Aborted
        } else {
            CampaignStatus::Complete
        };
        self.store.set_status(status)?;
        Ok(self.summary)
    }

    /// Where an abort request takes the campaign from `state`: the robot decouples and goes
    /// home from wherever it is, unless it has not moved yet.
    fn on_abort(&mut self, state: State) -> Result<State, CampaignError> {
        self.summary.aborted = true;
        self.store.event(
            self.driver.last_state.time,
            EventKind::Abort,
            None,
            "abort requested",
        )?;
        let moved = self.driver.moved();
        Ok(match state {
            _ if !moved => State::Done,
            State::Approach { sphere }
            | State::Contact { sphere }
            | State::Settle { sphere }
            | State::Move { sphere, .. }
            | State::Record { sphere, .. }
            | State::Retreat { sphere }
            | State::Recouple { sphere }
            | State::SkipSphere { sphere, .. }
            | State::Release { sphere } => State::Recover { sphere },
            State::Recover { .. } | State::Home { .. } | State::Done => state,
        })
    }

    /// Runs `state`'s work and returns the next state: every transition of the diagram is here.
    fn step(&mut self, state: State) -> Result<State, CampaignError> {
        let max_retries = self.settings.process.max_retries;
        Ok(match state {
            State::Approach { sphere } => match self.approach(sphere)? {
                Approached::Reached => State::Contact { sphere },
                Approached::Unreachable(reason) => State::SkipSphere {
                    sphere,
                    leave: Leave::AsIs,
                    reason: format!("approach frame unreachable: {reason}"),
                },
                Approached::Failed => match self.count_contact_failure(sphere) {
                    attempts if attempts > max_retries => State::SkipSphere {
                        sphere,
                        leave: Leave::Retreat,
                        reason: format!("the approach move failed ({attempts} attempts)"),
                    },
                    _ => State::Retreat { sphere },
                },
            },
            State::Contact { sphere } => match self.contact(sphere)? {
                Contacted::Triggered => State::Settle { sphere },
                Contacted::NoContact => match self.count_contact_failure(sphere) {
                    attempts if attempts > max_retries => State::SkipSphere {
                        sphere,
                        leave: Leave::Retreat,
                        reason: format!("no contact within the travel limit ({attempts} attempts)"),
                    },
                    _ => State::Retreat { sphere },
                },
                Contacted::Failed(outcome) => self.coupling_failed(sphere, outcome)?,
            },
            State::Settle { sphere } => match self.settle(sphere)? {
                Ok(()) => {
                    self.contact_failures[sphere] = 0;
                    match self.next_pose(sphere, 0) {
                        Some(pose) => State::Move { sphere, pose },
                        None => State::Release { sphere },
                    }
                }
                Err(outcome) => self.coupling_failed(sphere, outcome)?,
            },
            State::Move { sphere, pose } => match self.move_to(sphere, pose)? {
                Moved::Reached => State::Record { sphere, pose },
                Moved::Failed(failure) => {
                    self.pose_failed(sphere, pose, failure)?;
                    State::Recover { sphere }
                }
                // The pose stays the sphere's next: after the settle the sweep starts there.
                Moved::Recouple => State::Recouple { sphere },
            },
            State::Record { sphere, pose } => match self.record(sphere, pose)? {
                Ok(()) => match self.next_pose(sphere, pose + 1) {
                    Some(next) => State::Move { sphere, pose: next },
                    None => State::Release { sphere },
                },
                Err(failure) => {
                    self.pose_failed(sphere, pose, failure)?;
                    State::Recover { sphere }
                }
            },
            State::Retreat { sphere } => {
                self.retreat_to_try_again(sphere)?;
                State::Contact { sphere }
            }
            State::Recover { sphere } => {
                self.recover(sphere)?;
                if self.summary.aborted {
                    State::Home { then: None }
                } else {
                    State::Contact { sphere }
                }
            }
            State::Recouple { sphere } => {
                self.decouple_and_retreat(sphere, "decouple to seat the coupling again")?;
                State::Contact { sphere }
            }
            State::SkipSphere {
                sphere,
                leave,
                reason,
            } => {
                self.skip_sphere(sphere, leave, &reason)?;
                match self.sphere_from(sphere + 1) {
                    Some(next) => State::Approach { sphere: next },
                    None => State::Home { then: None },
                }
            }
            State::Release { sphere } => {
                self.release(sphere)?;
                // Algorithm 2 starts and ends every sphere at the safe home frame.
                State::Home {
                    then: self.sphere_from(sphere + 1),
                }
            }
            State::Home { then } => {
                self.go_home()?;
                match then {
                    Some(sphere) if !self.summary.aborted => State::Approach { sphere },
                    _ => State::Done,
                }
            }
            State::Done => State::Done,
        })
    }

    /// Counts a failed attempt at coupling `sphere`; returns the attempts so far.
    fn count_contact_failure(&mut self, sphere: usize) -> u32 {
        self.contact_failures[sphere] += 1;
        self.contact_failures[sphere]
    }

    /// After a fault that may have left the coupling seated: recover and couple again, or
    /// leave the sphere when out of attempts.
    fn coupling_failed(&mut self, sphere: usize, outcome: Outcome) -> Result<State, CampaignError> {
        if link_lost(outcome) {
            // The recovery waits for the link first; the attempt was not the coupling's.
            self.count_link_cut()?;
            return Ok(State::Recover { sphere });
        }
        let attempts = self.count_contact_failure(sphere);
        Ok(if attempts > self.settings.process.max_retries {
            State::SkipSphere {
                sphere,
                leave: Leave::Decouple,
                reason: format!("coupling failed {attempts} times, last: {outcome}"),
            }
        } else {
            State::Recover { sphere }
        })
    }

    /// Counts a coupled step the link cut off since the last one that got through: a link that
    /// comes back only to fail again, step after step, stops the campaign (resumable) rather
    /// than keep it going round for ever.
    fn count_link_cut(&mut self) -> Result<(), CampaignError> {
        self.link_cuts += 1;
        if self.link_cuts > LINK_RETRIES {
            return Err(CampaignError::LinkDown(format!(
                "{} steps in a row were cut off by it",
                self.link_cuts
            )));
        }
        Ok(())
    }

    /// Poses of `sphere` not finished yet (recorded or skipped).
    fn poses_left(&self, sphere: usize) -> usize {
        self.plans[sphere]
            .poses
            .iter()
            .filter(|(pose, _)| {
                !self.finished.contains(&PoseKey {
                    sphere,
                    index: pose.index,
                })
            })
            .count()
    }

    /// The first sphere from `from` on with poses left.
    fn sphere_from(&self, from: usize) -> Option<usize> {
        (from..3).find(|&sphere| self.poses_left(sphere) > 0)
    }

    /// The next pose of `sphere` from position `from` in its order that is still to record.
    fn next_pose(&self, sphere: usize, from: usize) -> Option<usize> {
        self.plans[sphere]
            .poses
            .iter()
            .enumerate()
            .skip(from)
            .find(|(_, (pose, reach))| {
                reach.is_ok()
                    && !self.finished.contains(&PoseKey {
                        sphere,
                        index: pose.index,
                    })
            })
            .map(|(position, _)| position)
    }

    fn approach_pose(&self, sphere: usize) -> Pose {
        let centre = self.settings.spheres[sphere] + self.settings.approach_offsets[sphere];
        sweep::approach_frame(
            &centre,
            &self.plans[sphere].approach,
            self.settings.process.approach_height_mm,
        )
    }

    fn limits(&self, time_s: f64, travel_mm: f64, anchor: Option<Vector3<f64>>) -> MotionLimits {
        MotionLimits {
            force_n: self.settings.process.force_limit_n,
            time_s,
            travel_mm,
            anchor,
        }
    }

    /// Logs a failed step (`sphere: None` for the moves home, which belong to no sphere).
    fn fault(
        &mut self,
        sphere: Option<usize>,
        pose: Option<PoseKey>,
        what: &str,
        outcome: Outcome,
    ) -> Result<(), CampaignError> {
        self.summary.faults += 1;
        let detail = match sphere {
            Some(sphere) => format!("sphere {}: {what}: {outcome}", sphere + 1),
            None => format!("{what}: {outcome}"),
        };
        self.store
            .event(self.driver.last_state.time, EventKind::Fault, pose, &detail)?;
        self.progress.fault(&detail);
        Ok(())
    }

    // Each state's work, in the order of the diagram.

    fn approach(&mut self, sphere: usize) -> Result<Approached, CampaignError> {
        self.progress
            .sphere_started(sphere, self.poses_left(sphere));
        self.store.set_sphere(sphere, SphereStatus::Running, None)?;
        let target = self.approach_pose(sphere);
        let q = match self
            .settings
            .model
            .inverse(&target, 0.0, self.plans[sphere].config)
        {
            Ok(q) => q,
            Err(reason) => return Ok(Approached::Unreachable(reason.to_string())),
        };
        let result = self.joint_move(q)?;
        if result.outcome == Outcome::Done {
            return Ok(Approached::Reached);
        }
        self.fault(Some(sphere), None, "approach", result.outcome)?;
        Ok(Approached::Failed)
    }

    fn contact(&mut self, sphere: usize) -> Result<Contacted, CampaignError> {
        let process = &self.settings.process;
        let kind = MotionKind::UntilForce(UntilForce {
            direction: self.plans[sphere].approach * Vector3::z(),
            speed_mm_s: process.contact_velocity_mm_s,
            impedance: impedance(process.contact_stiffness, process),
            trigger_n: process.contact_force_trigger_n,
        });
        // The setpoint runs on past the contact until the spring builds the trigger force.
        let spring_travel_mm = 1e3 * process.contact_force_trigger_n / process.contact_stiffness.z;
        let time = (process.contact_travel_limit_mm + spring_travel_mm)
            / process.contact_velocity_mm_s
            + TIME_MARGIN_S;
        let limits = self.limits(time, process.contact_travel_limit_mm, None);
        let result = self.run_motion(kind, limits, true)?;
        self.store
            .stream(sphere, StreamKind::Contact, &self.driver.samples)?;
        Ok(match result.outcome {
            Outcome::Triggered => {
                self.store.event(
                    result.state.time,
                    EventKind::Trigger,
                    None,
                    &format!("sphere {}: contact force reached", sphere + 1),
                )?;
                self.progress.contact(sphere);
                Contacted::Triggered
            }
            Outcome::TravelLimit => {
                self.fault(
                    Some(sphere),
                    None,
                    "no contact within the travel limit",
                    Outcome::TravelLimit,
                )?;
                Contacted::NoContact
            }
            outcome => {
                self.fault(Some(sphere), None, "contact", outcome)?;
                Contacted::Failed(outcome)
            }
        })
    }

    /// Holds while the coupling seats; on success the coupled centre is the mean of the end.
    fn settle(&mut self, sphere: usize) -> Result<Result<(), Outcome>, CampaignError> {
        let process = &self.settings.process;
        let kind = MotionKind::Hold(Hold {
            duration_s: process.settle_hold_s,
            impedance: impedance(Vector3::repeat(process.settle_stiffness), process),
        });
        let limits = self.limits(
            process.settle_hold_s + TIME_MARGIN_S,
            SETTLE_TRAVEL_MM,
            None,
        );
        let result = self.run_motion(kind, limits, true)?;
        self.store
            .stream(sphere, StreamKind::Settle, &self.driver.samples)?;
        if result.outcome != Outcome::Done {
            self.fault(Some(sphere), None, "settle", result.outcome)?;
            return Ok(Err(result.outcome));
        }
        let tail = &self.driver.samples[self.driver.samples.len().saturating_sub(CENTRE_SAMPLES)..];
        let mean = JointVector::from_fn(|j, _| {
            tail.iter().map(|s| s.joints[j]).sum::<f64>() / tail.len().max(1) as f64
        });
        self.centre = self.settings.model.tcp_position(&mean);
        self.at = SweepPoint::COUPLED;
        Ok(Ok(()))
    }

    /// The coupled reorientation to pose `pose` of `sphere`, through the staircase's waypoints.
    fn move_to(&mut self, sphere: usize, pose: usize) -> Result<Moved, CampaignError> {
        let (sweep_pose, _) = self.plans[sphere].poses[pose];
        let plan = &self.plans[sphere];
        let approach = plan.approach;
        let coupled = sweep::Coupled {
            model: &self.settings.model,
            centre: &self.centre,
            approach: &approach,
            config: plan.config,
        };
        let waypoints = match coupled.route(self.at, SweepPoint::from(&sweep_pose)) {
            Route::FromCoupledStart(_) => {
                let key = PoseKey {
                    sphere,
                    index: sweep_pose.index,
                };
                let detail = format!(
                    "sphere {}: no coupled move reaches pose_index {} from the last pose without passing a joint limit; seating the coupling again to start from the coupled start",
                    sphere + 1,
                    sweep_pose.index
                );
                self.store.event(
                    self.driver.last_state.time,
                    EventKind::Recouple,
                    Some(key),
                    &detail,
                )?;
                self.summary.recouplings += 1;
                return Ok(Moved::Recouple);
            }
            route => route.waypoints().to_vec(),
        };
        let process = &self.settings.process;
        let move_impedance = impedance(Vector3::repeat(process.move_stiffness), process);
        let (linear_mm_s, angular_rad_s) =
            (process.free_velocity_mm_s, process.sweep_angular_velocity);
        // Generous: the largest reorientation at the sweep speed, with room to settle.
        let time = COUPLED_MOVE_TIME_FACTOR * (COUPLED_MOVE_SPAN_DEG.to_radians() / angular_rad_s)
            + TIME_MARGIN_S;
        let mut last = None;
        for point in waypoints {
            let target = Pose::from_parts(
                Translation3::from(self.centre),
                point.orientation(&approach),
            );
            let kind = MotionKind::Cartesian(CartesianMove {
                pose: target,
                arm_angle: Some(point.arm_angle),
                impedance: move_impedance,
                linear_mm_s,
                angular_rad_s,
            });
            let limits = self.limits(time, COUPLED_TRAVEL_MM, Some(self.centre));
            let result = self.run_motion(kind, limits, false)?;
            if result.outcome != Outcome::Done {
                last = Some(result);
                break;
            }
            self.at = point;
        }
        let Some(failed) = last else {
            return Ok(Moved::Reached);
        };
        let q = failed.state.measured_joints;
        let model = &self.settings.model;
        let tcp = model.tcp(&q);
        let orientation = sweep_pose.orientation(&approach);
        let orientation_error =
            crate::model::rotation_vector(&(orientation * tcp.rotation.inverse())).norm();
        let arm_error = model
            .arm_angle(&q)
            .map_or(f64::NAN, |(psi, _)| psi - sweep_pose.arm_angle);
        let what = format!(
            "move (orientation {:.2} deg and arm angle {:.2} deg from the target, TCP {:.2} mm from the centre)",
            orientation_error.to_degrees(),
            arm_error.to_degrees(),
            (tcp.translation.vector - self.centre).norm()
        );
        Ok(Moved::Failed(PoseFailure {
            what,
            outcome: failed.outcome,
        }))
    }

    /// Holds pose `pose` of `sphere` and stores its recording: whole, or not at all.
    fn record(
        &mut self,
        sphere: usize,
        pose: usize,
    ) -> Result<Result<(), PoseFailure>, CampaignError> {
        let process = &self.settings.process;
        let kind = MotionKind::Hold(Hold {
            duration_s: process.record_hold_s,
            impedance: impedance(Vector3::repeat(process.record_stiffness), process),
        });
        let expected = (process.record_hold_s * process.record_rate_hz).round() as usize;
        let limits = self.limits(
            process.record_hold_s + TIME_MARGIN_S,
            COUPLED_TRAVEL_MM,
            Some(self.centre),
        );
        let result = self.run_motion(kind, limits, true)?;
        if result.outcome != Outcome::Done {
            return Ok(Err(PoseFailure {
                what: "record".into(),
                outcome: result.outcome,
            }));
        }
        let whole = self.driver.samples.len() as f64 >= RECORDING_MIN_FRACTION * expected as f64
            && self.driver.samples.len() <= expected
            && on_the_cycle_grid(&self.driver.samples);
        if !whole {
            return Ok(Err(PoseFailure {
                what: "recording had lost cycles".into(),
                outcome: Outcome::CommunicationLost,
            }));
        }
        let key = PoseKey {
            sphere,
            index: self.plans[sphere].poses[pose].0.index,
        };
        let attempts = self.pose_attempts.get(&key).copied().unwrap_or(0) + 1;
        self.store
            .record_pose(key, attempts, &self.driver.samples)?;
        self.link_cuts = 0;
        self.finished.insert(key);
        self.progress.pose_finished(key, true);
        Ok(Ok(()))
    }

    /// A failed pose: log it, count the attempt, and skip the pose when out of attempts.
    fn pose_failed(
        &mut self,
        sphere: usize,
        pose: usize,
        failure: PoseFailure,
    ) -> Result<(), CampaignError> {
        let PoseFailure { what, outcome } = failure;
        let key = PoseKey {
            sphere,
            index: self.plans[sphere].poses[pose].0.index,
        };
        self.fault(Some(sphere), Some(key), &what, outcome)?;
        if link_lost(outcome) {
            // Tried again after the recovery, which waits for the link: not an attempt.
            return self.count_link_cut();
        }
        let attempts = self.pose_attempts.entry(key).or_insert(0);
        *attempts += 1;
        let attempts = *attempts;
        if attempts > self.settings.process.max_retries {
            let reason = format!("{what} failed {attempts} times, last: {outcome}");
            self.store.skip_pose(key, attempts, &reason)?;
            self.finished.insert(key);
            self.progress.pose_finished(key, false);
        }
        Ok(())
    }

    /// Uncoupled after a failed approach or contact: once a stop has cleared, back to the
    /// approach frame to try the contact again.
    fn retreat_to_try_again(&mut self, sphere: usize) -> Result<(), CampaignError> {
        self.summary.recoveries += 1;
        self.wait_for_stop_to_clear()?;
        self.retreat(sphere)
    }

    /// After a fault that may have left the coupling seated: waits for the link and for a stop
    /// to clear (moving before would spend every retry at once), then decouples and retreats.
    fn recover(&mut self, sphere: usize) -> Result<(), CampaignError> {
        self.summary.recoveries += 1;
        self.wait_for_the_link()?;
        self.wait_for_stop_to_clear()?;
        self.decouple_and_retreat(sphere, "decouple during recovery")
    }

    /// Leaves `sphere` as `leave` says and skips every pose of it not finished yet.
    fn skip_sphere(
        &mut self,
        sphere: usize,
        leave: Leave,
        reason: &str,
    ) -> Result<(), CampaignError> {
        match leave {
            Leave::AsIs => {}
            Leave::Retreat => self.retreat(sphere)?,
            Leave::Decouple => {
                self.summary.recoveries += 1;
                self.wait_for_stop_to_clear()?;
                self.decouple_and_retreat(sphere, "decouple before skipping the sphere")?;
            }
        }
        for (pose, _) in &self.plans[sphere].poses {
            let key = PoseKey {
                sphere,
                index: pose.index,
            };
            if self.finished.insert(key) {
                self.store
                    .skip_pose(key, 0, &format!("sphere skipped: {reason}"))?;
                self.progress.pose_finished(key, false);
            }
        }
        self.store
            .set_sphere(sphere, SphereStatus::Skipped, Some(reason))?;
        self.summary
            .skipped_spheres
            .push((sphere, reason.to_owned()));
        Ok(())
    }

    fn release(&mut self, sphere: usize) -> Result<(), CampaignError> {
        self.decouple_and_retreat(sphere, "decouple")?;
        self.store.set_sphere(sphere, SphereStatus::Done, None)?;
        Ok(())
    }

    fn go_home(&mut self) -> Result<(), CampaignError> {
        let result = self.joint_move(self.settings.process.home_joints)?;
        if result.outcome != Outcome::Done {
            self.fault(None, None, "return home", result.outcome)?;
        }
        Ok(())
    }

    // The motions the states are made of.

    /// Pulls the coupling off the sphere and moves back to its approach frame.
    fn decouple_and_retreat(&mut self, sphere: usize, what: &str) -> Result<(), CampaignError> {
        let process = &self.settings.process;
        let kind = MotionKind::Decouple(Decouple {
            distance_mm: process.decouple_distance_mm,
            speed_mm_s: DECOUPLE_SPEED_MM_S,
            impedance: impedance(Vector3::repeat(DECOUPLE_STIFFNESS), process),
        });
        let time = process.decouple_distance_mm / DECOUPLE_SPEED_MM_S + TIME_MARGIN_S;
        let limits = self.limits(time, f64::INFINITY, None);
        let result = self.run_motion_through_link(kind, limits, what)?;
        if result.outcome != Outcome::Done {
            self.fault(Some(sphere), None, what, result.outcome)?;
        }
        self.retreat(sphere)
    }

    /// Back to the approach frame of `sphere`: along a straight line under a free-space
    /// impedance, then a joint move onto the approach posture, which also restores the arm's
    /// configuration if a fault left it in another one.
    fn retreat(&mut self, sphere: usize) -> Result<(), CampaignError> {
        let process = &self.settings.process;
        let target = self.approach_pose(sphere);
        let kind = MotionKind::Cartesian(CartesianMove {
            pose: target,
            arm_angle: None,
            impedance: Impedance::uniform(
                FREE_STIFFNESS,
                FREE_ROTATIONAL_STIFFNESS,
                process.damping_ratio,
            ),
            linear_mm_s: process.free_velocity_mm_s,
            angular_rad_s: process.sweep_angular_velocity * RETREAT_ANGULAR_SPEED_FACTOR,
        });
        let limits = self.limits(RETREAT_TIME_S, f64::INFINITY, None);
        let result = self.run_motion_through_link(kind, limits, "retreat")?;
        if result.outcome != Outcome::Done {
            self.fault(Some(sphere), None, "retreat", result.outcome)?;
        }
        let config = self.plans[sphere].config;
        if let Ok(q) = self.settings.model.inverse(&target, 0.0, config) {
            let result = self.joint_move(q)?;
            if result.outcome != Outcome::Done {
                self.fault(
                    Some(sphere),
                    None,
                    "move to the approach posture",
                    result.outcome,
                )?;
            }
        }
        Ok(())
    }

    /// Before recovering: holds until a protective stop has cleared and the external force
    /// (a push, a collision) has fallen below half the force limit, for at most
    /// [`STOP_WAIT_S`].
    fn wait_for_stop_to_clear(&mut self) -> Result<(), CampaignError> {
        let threshold = 0.5 * self.settings.process.force_limit_n;
        // A stop, a push, or a robot that is not (yet) back in its commanding session.
        let blocked = |state: &RobotState| {
            state.safety == SafetyState::ProtectiveStop
                || state.session != SessionState::CommandingActive
                || state.external_force.norm() > threshold
        };
        if !blocked(&self.driver.last_state) {
            return Ok(());
        }
        let (kind, limits) = self.waiting_hold();
        let start = self.driver.last_state.time;
        // The robot's clock bounds the wait while states arrive; the count bounds it when
        // none do (a silent link: each attempt then ends after the loop's lost-cycle limit).
        let mut attempts = 0;
        while blocked(&self.driver.last_state)
            && self.driver.last_state.time - start < STOP_WAIT_S
            && attempts < STOP_WAIT_ATTEMPTS
        {
            attempts += 1;
            self.run_motion(kind, limits, false)?;
        }
        Ok(())
    }

    /// [`Driver::wait_for_the_link`] with the waiting hold.
    fn wait_for_the_link(&mut self) -> Result<(), CampaignError> {
        let hold = self.waiting_hold();
        self.driver.wait_for_the_link(self.store, hold)
    }

    /// [`Driver::run_motion_through_link`], waiting with the waiting hold.
    fn run_motion_through_link(
        &mut self,
        kind: MotionKind,
        limits: MotionLimits,
        what: &str,
    ) -> Result<MotionResult, CampaignError> {
        let hold = self.waiting_hold();
        self.driver
            .run_motion_through_link(self.store, kind, limits, what, hold)
    }

    /// A short hold at the settle stiffness, with no force limit: what waiting for a stop, a
    /// push or the link does.
    fn waiting_hold(&self) -> (MotionKind, MotionLimits) {
        let process = &self.settings.process;
        let kind = MotionKind::Hold(Hold {
            duration_s: WAITING_HOLD_S,
            impedance: Impedance::uniform(
                process.settle_stiffness,
                process.rotational_stiffness,
                process.damping_ratio,
            ),
        });
        let limits = MotionLimits {
            force_n: f64::INFINITY,
            ..self.limits(WAITING_HOLD_TIME_LIMIT_S, f64::INFINITY, None)
        };
        (kind, limits)
    }

    fn joint_move(&mut self, target: JointVector) -> Result<MotionResult, CampaignError> {
        let kind = MotionKind::Joint(JointMove {
            target,
            velocity_fraction: JOINT_MOVE_VELOCITY_FRACTION,
        });
        let limits = self.limits(JOINT_MOVE_TIME_S, f64::INFINITY, None);
        self.run_motion_through_link(kind, limits, "joint move")
    }

    fn run_motion(
        &mut self,
        kind: MotionKind,
        limits: MotionLimits,
        record: bool,
    ) -> Result<MotionResult, CampaignError> {
        self.driver.run_motion(self.store, kind, limits, record)
    }
}

/// Whether samples are one robot cycle apart throughout (no lost cycle inside a recording).
/// Whether the samples are in time order, one per robot cycle at most, each a whole number of
/// cycles after the one before (a lost cycle leaves a gap, never a duplicate or a reordering).
fn on_the_cycle_grid(samples: &[Sample]) -> bool {
    let Some(period) = samples
        .windows(2)
        .map(|pair| pair[1].time - pair[0].time)
        .reduce(f64::min)
    else {
        return true;
    };
    period > 0.0
        && samples.windows(2).all(|pair| {
            let cycles = (pair[1].time - pair[0].time) / period;
            cycles >= 1.0 - 1e-6 && (cycles - cycles.round()).abs() < 1e-3
        })
}

/// Stops the loop and waits for its thread, at most [`SHUTDOWN_WAIT`]: a thread stuck in a
/// hung driver is left behind (the process ends it) rather than waited for forever.
pub fn shutdown<B: Backend>(
    mut control: ControlHandle<B>,
) -> Result<(B, crate::control::LoopStats), CampaignError> {
    let began = std::time::Instant::now();
    let stuck = || {
        CampaignError::ControlLost(format!(
            "the control thread did not stop within {} s: its robot driver hangs",
            SHUTDOWN_WAIT.as_secs()
        ))
    };
    while control.requests.push(Request::Shutdown).is_err() {
        if began.elapsed() > SHUTDOWN_WAIT {
            return Err(stuck());
        }
        std::thread::sleep(Duration::from_micros(50));
    }
    while !control.thread.is_finished() {
        if began.elapsed() > SHUTDOWN_WAIT {
            return Err(stuck());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    control
        .thread
        .join()
        .map_err(|_| CampaignError::ControlLost("the control thread panicked".into()))
}
