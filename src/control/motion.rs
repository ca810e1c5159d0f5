//! The motions the loop runs, each planned once when it starts and stepped every cycle.

use nalgebra::{Rotation3, Translation3, Vector3};

use super::Outcome;
use crate::hal::{Command, CommandMode, Impedance, RobotState};
use crate::model::{JOINTS, JointVector, Pose, RobotModel, rotation_vector};
use crate::planner::position::PositionLimits;
use crate::planner::{DofState, PositionInput, Synchronization, Trajectory, plan_position};

/// What a motion does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionKind {
    /// A time-optimal, jerk-limited joint move (position-controlled), every joint at
    /// `velocity_fraction` of its velocity limit at most.
    Joint {
        target: JointVector,
        velocity_fraction: f64,
    },
    /// A task-space move of the setpoint to `pose` and `arm_angle` along a straight line and
    /// the shortest rotation, under `impedance`; a pose with the same position as the current
    /// setpoint rotates about a fixed TCP. `arm_angle: None` keeps the current one and does
    /// not wait for it.
    Cartesian {
        pose: Pose,
        arm_angle: Option<f64>,
        impedance: Impedance,
        linear_mm_s: f64,
        angular_rad_s: f64,
    },
    /// Moves the setpoint along `direction` (world, unit) at `speed_mm_s` until the averaged
    /// external force against the motion exceeds `trigger_n`.
    UntilForce {
        direction: Vector3<f64>,
        speed_mm_s: f64,
        impedance: Impedance,
        trigger_n: f64,
    },
    /// Holds the setpoint for `duration_s` (a whole number of cycles) under `impedance`.
    Hold {
        duration_s: f64,
        impedance: Impedance,
    },
    /// Changes the impedance of the setpoint being held, per axis, and ends at once.
    SetImpedance { impedance: Impedance },
    /// Pulls the coupling off: the setpoint moves `distance_mm` back along the tool axis at
    /// `speed_mm_s` under `impedance` (stiff enough to beat the magnet); done once the TCP has
    /// followed at least half way.
    Decouple {
        distance_mm: f64,
        speed_mm_s: f64,
        impedance: Impedance,
    },
}

/// The limits every motion carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionLimits {
    /// Largest averaged external force [N].
    pub force_n: f64,
    /// Longest the motion may take [s].
    pub time_s: f64,
    /// Farthest the controller's TCP may get from `anchor` (or from where it started) [mm];
    /// for [`MotionKind::UntilForce`], the farthest it may travel along the motion.
    pub travel_mm: f64,
    pub anchor: Option<Vector3<f64>>,
}

/// A motion request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    pub id: u32,
    pub kind: MotionKind,
    pub limits: MotionLimits,
    /// Push every cycle's sample to the supervisor.
    pub record: bool,
}

/// Joint moves' acceleration and jerk per unit of velocity limit [1/s], [1/s^2].
const JOINT_ACCELERATION_PER_VELOCITY: f64 = 2.0;
const JOINT_JERK_PER_VELOCITY: f64 = 10.0;
/// Path parameter's acceleration and jerk per unit of its velocity.
const PATH_ACCELERATION_PER_VELOCITY: f64 = 4.0;
const PATH_JERK_PER_VELOCITY: f64 = 40.0;
/// A Cartesian move is reached when the orientation and the arm angle are within this of the
/// setpoint [rad]...
const REACHED_ORIENTATION: f64 = 2e-3;
/// ...for this many cycles in a row, so a recording that follows starts on a settled arm.
const SETTLED_CYCLES: u32 = 100;
/// ...and the joints (joint moves) within this [rad].
const REACHED_JOINTS: f64 = 2e-3;
/// How long after the planned end a move may take to settle before it counts as not reached.
const SETTLE_S: f64 = 3.0;

// Inline, not boxed: a plan is built in the cycle, which must not allocate.
#[allow(clippy::large_enum_variant)]
enum Plan {
    Joint(Trajectory<JOINTS>),
    Path {
        trajectory: Trajectory<1>,
        translation: Vector3<f64>,
        rotation: Vector3<f64>,
        arm_angle: f64,
    },
    Fixed,
}

/// A motion in progress.
pub(super) struct Active {
    pub motion: Motion,
    elapsed: f64,
    cycles: u64,
    settled_cycles: u32,
    start_pose: Pose,
    start_arm_angle: f64,
    anchor: Vector3<f64>,
    /// The arm's configuration when the motion started, kept for the command's joints.
    config: Option<crate::model::ArmConfig>,
    /// The setpoint whose joints `command.joints` holds.
    solved: Option<(Pose, f64)>,
    plan: Plan,
}

/// Symmetric limits: `velocity`, and acceleration and jerk in proportion to it.
fn proportional_limits(
    velocity: f64,
    acceleration_per_velocity: f64,
    jerk_per_velocity: f64,
) -> PositionLimits {
    PositionLimits::symmetric(
        velocity,
        acceleration_per_velocity * velocity,
        jerk_per_velocity * velocity,
    )
}

fn joint_limits(model: &RobotModel, fraction: f64) -> [PositionLimits; JOINTS] {
    std::array::from_fn(|i| {
        proportional_limits(
            fraction * model.limits.velocity[i],
            JOINT_ACCELERATION_PER_VELOCITY,
            JOINT_JERK_PER_VELOCITY,
        )
    })
}

fn path_plan(velocity: f64) -> Result<Trajectory<1>, Outcome> {
    let limits = proportional_limits(
        velocity,
        PATH_ACCELERATION_PER_VELOCITY,
        PATH_JERK_PER_VELOCITY,
    );
    plan_position(&PositionInput {
        current: [DofState::new(0.0, 0.0, 0.0)],
        target: [DofState::new(1.0, 0.0, 0.0)],
        limits: [limits],
        synchronization: Synchronization::Time,
    })
    .map_err(|_| Outcome::PlanFailed)
}

impl Active {
    /// Plans `motion` from the robot's `state` and the `command` last sent.
    pub fn start(
        motion: Motion,
        model: &RobotModel,
        state: &RobotState,
        command: &Command,
    ) -> Result<Self, Outcome> {
        let q = state.measured_joints;
        let tcp = model.tcp(&q);
        // Continue from the setpoint being held, so a new motion never jumps it; except a
        // pull-off, which stiffens the impedance a hundredfold: from a setpoint held deep in the
        // sphere (a contact move's, during the settle) that would push, not pull. It starts
        // where the TCP is, with the held orientation.
        let (start_pose, start_arm_angle) = match (command.mode, motion.kind) {
            (CommandMode::CartesianImpedance, MotionKind::Decouple { .. }) => (
                Pose::from_parts(tcp.translation, command.pose.rotation),
                command.arm_angle,
            ),
            (CommandMode::CartesianImpedance, _) => (command.pose, command.arm_angle),
            _ => (tcp, model.arm_angle(&q).map_or(0.0, |(psi, _)| psi)),
        };
        let plan = match motion.kind {
            MotionKind::Joint {
                target,
                velocity_fraction,
            } => {
                if model.limits.position_violation(&target).is_some()
                    || !(velocity_fraction > 0.0 && velocity_fraction <= 1.0)
                {
                    return Err(Outcome::PlanFailed);
                }
                let input = PositionInput {
                    current: std::array::from_fn(|i| DofState::new(q[i], 0.0, 0.0)),
                    target: std::array::from_fn(|i| DofState::new(target[i], 0.0, 0.0)),
                    limits: joint_limits(model, velocity_fraction),
                    synchronization: Synchronization::Time,
                };
                Plan::Joint(plan_position(&input).map_err(|_| Outcome::PlanFailed)?)
            }
            MotionKind::Cartesian {
                pose,
                arm_angle,
                linear_mm_s,
                angular_rad_s,
                ..
            } => {
                let translation = pose.translation.vector - start_pose.translation.vector;
                let rotation = rotation_vector(&(pose.rotation * start_pose.rotation.inverse()));
                let arm_angle = arm_angle.unwrap_or(start_arm_angle);
                let turn = rotation.norm().max((arm_angle - start_arm_angle).abs());
                let time = (translation.norm() / linear_mm_s).max(turn / angular_rad_s);
                if !time.is_finite() {
                    return Err(Outcome::PlanFailed);
                }
                if time < 1e-9 {
                    Plan::Fixed
                } else {
                    Plan::Path {
                        trajectory: path_plan(1.0 / time)?,
                        translation,
                        rotation,
                        arm_angle: arm_angle - start_arm_angle,
                    }
                }
            }
            MotionKind::UntilForce { .. }
            | MotionKind::Hold { .. }
            | MotionKind::Decouple { .. }
            | MotionKind::SetImpedance { .. } => Plan::Fixed,
        };
        Ok(Self {
            motion,
            elapsed: 0.0,
            cycles: 0,
            settled_cycles: 0,
            start_pose,
            start_arm_angle,
            anchor: motion.limits.anchor.unwrap_or(tcp.translation.vector),
            config: model.arm_angle(&q).ok().map(|(_, config)| config),
            solved: None,
            plan,
        })
    }

    /// Advances one cycle: writes the command, returns the outcome once the motion ends.
    pub fn step(
        &mut self,
        model: &RobotModel,
        state: &RobotState,
        filtered_force: &Vector3<f64>,
        period: f64,
        command: &mut Command,
    ) -> Option<Outcome> {
        self.elapsed += period;
        self.cycles += 1;
        let limits = self.motion.limits;
        if filtered_force.norm() > limits.force_n {
            return Some(Outcome::ForceLimit);
        }
        let q = state.measured_joints;
        let tcp = model.tcp(&q);
        let t = self.elapsed;
        let outcome = match (&self.plan, self.motion.kind) {
            (Plan::Joint(trajectory), MotionKind::Joint { target, .. }) => {
                let samples = trajectory.at(t.min(trajectory.duration));
                command.mode = CommandMode::JointPosition;
                command.joints = JointVector::from_fn(|i, _| samples[i].0.position);
                let reached = (q - target).amax() < REACHED_JOINTS;
                if t >= trajectory.duration && reached {
                    Some(Outcome::Done)
                } else if t > trajectory.duration + SETTLE_S {
                    Some(Outcome::NotReached)
                } else {
                    None
                }
            }
            (
                plan,
                MotionKind::Cartesian {
                    pose,
                    arm_angle,
                    impedance,
                    ..
                },
            ) => {
                let duration = match plan {
                    Plan::Path {
                        trajectory,
                        translation,
                        rotation,
                        arm_angle: turn,
                    } => {
                        let s = trajectory.at(t.min(trajectory.duration))[0].0.position;
                        command.pose = Pose::from_parts(
                            Translation3::from(
                                self.start_pose.translation.vector + translation * s,
                            ),
                            Rotation3::new(rotation * s) * self.start_pose.rotation,
                        );
                        command.arm_angle = self.start_arm_angle + turn * s;
                        trajectory.duration
                    }
                    _ => {
                        command.pose = pose;
                        command.arm_angle = arm_angle.unwrap_or(self.start_arm_angle);
                        0.0
                    }
                };
                command.mode = CommandMode::CartesianImpedance;
                command.impedance = impedance;
                // Whether the arm has settled on the target, once the setpoint is there.
                let settled = t >= duration && {
                    let error = rotation_vector(&(pose.rotation * tcp.rotation.inverse())).norm();
                    let arm_error = match arm_angle {
                        Some(target) => model
                            .arm_angle(&q)
                            .map_or(f64::INFINITY, |(psi, _)| (psi - target).abs()),
                        None => 0.0,
                    };
                    error < REACHED_ORIENTATION && arm_error < REACHED_ORIENTATION
                };
                if settled {
                    self.settled_cycles += 1;
                } else {
                    self.settled_cycles = 0;
                }
                if self.settled_cycles >= SETTLED_CYCLES {
                    Some(Outcome::Done)
                } else if t > duration + SETTLE_S {
                    Some(Outcome::NotReached)
                } else {
                    None
                }
            }
            (
                _,
                MotionKind::UntilForce {
                    direction,
                    speed_mm_s,
                    impedance,
                    trigger_n,
                },
            ) => {
                let travel = speed_mm_s * t;
                command.mode = CommandMode::CartesianImpedance;
                command.impedance = impedance;
                command.pose = Translation3::from(direction * travel) * self.start_pose;
                command.arm_angle = self.start_arm_angle;
                // No contact: the TCP itself has run on past the travel limit (in contact it
                // stops while the setpoint runs ahead, building the force).
                let tcp_travel = (tcp.translation.vector - self.anchor).dot(&direction);
                if -filtered_force.dot(&direction) > trigger_n {
                    Some(Outcome::Triggered)
                } else if tcp_travel > limits.travel_mm {
                    Some(Outcome::TravelLimit)
                } else {
                    None
                }
            }
            (
                _,
                MotionKind::Hold {
                    duration_s,
                    impedance,
                },
            ) => {
                command.mode = CommandMode::CartesianImpedance;
                command.impedance = impedance;
                command.pose = self.start_pose;
                command.arm_angle = self.start_arm_angle;
                let cycles = (duration_s / period).round() as u64;
                (self.cycles >= cycles).then_some(Outcome::Done)
            }
            (_, MotionKind::SetImpedance { impedance }) => {
                command.mode = CommandMode::CartesianImpedance;
                command.impedance = impedance;
                command.pose = self.start_pose;
                command.arm_angle = self.start_arm_angle;
                Some(Outcome::Done)
            }
            (
                _,
                MotionKind::Decouple {
                    distance_mm,
                    speed_mm_s,
                    impedance,
                },
            ) => {
                // Back along the tool axis, away from the sphere.
                let away = -(self.start_pose.rotation * Vector3::z());
                let travel = (speed_mm_s * t).min(distance_mm);
                command.mode = CommandMode::CartesianImpedance;
                command.impedance = impedance;
                command.pose = Translation3::from(away * travel) * self.start_pose;
                command.arm_angle = self.start_arm_angle;
                let followed = (tcp.translation.vector - self.anchor).dot(&away);
                (travel >= distance_mm && followed >= 0.5 * distance_mm).then_some(Outcome::Done)
            }
            _ => Some(Outcome::PlanFailed),
        };
        if command.mode == CommandMode::CartesianImpedance {
            // The joints of the Cartesian setpoint, for backends that take joint positions and
            // for the record; a setpoint without a solution keeps the last ones.
            // Solved only when the setpoint moves: a hold costs nothing.
            let moved = self.solved != Some((command.pose, command.arm_angle));
            if moved
                && let Some(config) = self.config
                && let Ok(joints) = model.inverse(&command.pose, command.arm_angle, config)
            {
                command.joints = joints;
                self.solved = Some((command.pose, command.arm_angle));
            }
        }
        if outcome.is_some() {
            return outcome;
        }
        let checks_travel = matches!(
            self.motion.kind,
            MotionKind::Cartesian { .. } | MotionKind::Hold { .. }
        );
        if checks_travel && (tcp.translation.vector - self.anchor).norm() > limits.travel_mm {
            return Some(Outcome::TravelLimit);
        }
        if t > limits.time_s {
            return Some(Outcome::TimeLimit);
        }
        None
    }
}
