//! The motions the loop runs: one type per kind, each planned once when it starts and stepped
//! every cycle (a joint move's plan is computed beside the loop: [`super::planning`]).
//!
//! A request names its kind with its parameters ([`MotionKind`]); starting it builds the
//! running form of that same kind ([`Running`]), which holds what the plan computed (a
//! trajectory, a path) beside the parameters. Each running kind steps itself, so a plan of one
//! kind can never be stepped as another.

use nalgebra::{Rotation3, Translation3, Vector3};

use super::Outcome;
use crate::hal::{Command, CommandMode, Impedance, RobotState};
use crate::model::{ArmConfig, JOINTS, JointVector, Pose, RobotModel, rotation_vector};
use crate::planner::position::PositionLimits;
use crate::planner::{DofState, PositionInput, Synchronization, Trajectory, plan_position};

/// A time-optimal, jerk-limited joint move (position-controlled), every joint at
/// `velocity_fraction` of its velocity limit at most.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointMove {
    pub target: JointVector,
    pub velocity_fraction: f64,
}

/// A task-space move of the setpoint to `pose` and `arm_angle` along a straight line and the
/// shortest rotation, under `impedance`; a pose with the same position as the current setpoint
/// rotates about a fixed TCP. `arm_angle: None` keeps the current one and does not wait for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartesianMove {
    pub pose: Pose,
    pub arm_angle: Option<f64>,
    pub impedance: Impedance,
    pub linear_mm_s: f64,
    pub angular_rad_s: f64,
}

/// Moves the setpoint along `direction` (world, unit) at `speed_mm_s` until the averaged
/// external force against the motion exceeds `trigger_n`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UntilForce {
    pub direction: Vector3<f64>,
    pub speed_mm_s: f64,
    pub impedance: Impedance,
    pub trigger_n: f64,
}

/// Holds the setpoint for `duration_s` (a whole number of cycles) under `impedance`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hold {
    pub duration_s: f64,
    pub impedance: Impedance,
}

/// Pulls the coupling off: the setpoint moves `distance_mm` back along the tool axis at
/// `speed_mm_s` under `impedance` (stiff enough to beat the magnet); done once the TCP has
/// followed at least half way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decouple {
    pub distance_mm: f64,
    pub speed_mm_s: f64,
    pub impedance: Impedance,
}

/// What a motion does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionKind {
    Joint(JointMove),
    Cartesian(CartesianMove),
    UntilForce(UntilForce),
    Hold(Hold),
    /// Changes the impedance of the setpoint being held, per axis, and ends at once.
    SetImpedance(Impedance),
    Decouple(Decouple),
}

impl MotionKind {
    /// What the motion is called in the campaign's log.
    pub fn name(&self) -> &'static str {
        match self {
            MotionKind::Joint(_) => "joint move",
            MotionKind::Cartesian(_) => "cartesian move",
            MotionKind::UntilForce(_) => "move until force",
            MotionKind::Hold(_) => "hold",
            MotionKind::SetImpedance(_) => "set impedance",
            MotionKind::Decouple(_) => "decouple",
        }
    }

    /// The Cartesian impedance it commands (a joint move is position-controlled).
    pub fn impedance(&self) -> Option<Impedance> {
        match *self {
            MotionKind::Joint(_) => None,
            MotionKind::Cartesian(CartesianMove { impedance, .. })
            | MotionKind::UntilForce(UntilForce { impedance, .. })
            | MotionKind::Hold(Hold { impedance, .. })
            | MotionKind::SetImpedance(impedance)
            | MotionKind::Decouple(Decouple { impedance, .. }) => Some(impedance),
        }
    }
}

/// The limits every motion carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionLimits {
    /// Largest averaged external force [N].
    pub force_n: f64,
    /// Longest the motion may take [s].
    pub time_s: f64,
    /// Farthest the controller's TCP may get from `anchor` (or from where it started) [mm];
    /// for [`UntilForce`], the farthest it may travel along the motion.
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
/// ...the arm angle within this [rad]: it is only the sweep's coordinate, and a real arm held
/// by the coupling cannot take the nominal joints of its target, so the arm angle the nominal
/// model reads from its joints can stay a tenth of a degree off...
const REACHED_ARM_ANGLE: f64 = 1e-2;
/// ...for this many cycles in a row, so a recording that follows starts on a settled arm.
const SETTLED_CYCLES: u32 = 100;
/// ...and the joints (joint moves) within this [rad].
const REACHED_JOINTS: f64 = 2e-3;
/// How long after the planned end a move may take to settle before it counts as not reached.
const SETTLE_S: f64 = 3.0;

/// Where a motion started: the setpoint it continues from, and the point its travel is
/// measured from.
#[derive(Clone, Copy, Debug)]
struct Start {
    pose: Pose,
    arm_angle: f64,
    anchor: Vector3<f64>,
}

/// What every motion's step reads of this cycle.
struct Cycle<'a> {
    model: &'a RobotModel,
    q: JointVector,
    tcp: Pose,
    filtered_force: &'a Vector3<f64>,
    period: f64,
    /// Since the motion started [s], this cycle included.
    elapsed: f64,
    /// Cycles since the motion started, this one included.
    cycles: u64,
    start: &'a Start,
    limits: &'a MotionLimits,
}

/// Writes a Cartesian setpoint into the command.
fn command_cartesian(command: &mut Command, impedance: Impedance, pose: Pose, arm_angle: f64) {
    command.mode = CommandMode::CartesianImpedance;
    command.impedance = impedance;
    command.pose = pose;
    command.arm_angle = arm_angle;
}

/// A joint move: its problem until the planner's trajectory comes back, then the trajectory.
struct RunningJoint {
    target: JointVector,
    /// Where the joints are held until the trajectory arrives (its start).
    from: JointVector,
    input: PositionInput<JOINTS>,
    /// The trajectory and the motion's elapsed time when it arrived.
    trajectory: Option<(Trajectory<JOINTS>, f64)>,
}

impl RunningJoint {
    fn start(goal: JointMove, model: &RobotModel, q: &JointVector) -> Result<Self, Outcome> {
        if model.limits.position_violation(&goal.target).is_some()
            || !(goal.velocity_fraction > 0.0 && goal.velocity_fraction <= 1.0)
        {
            return Err(Outcome::PlanFailed);
        }
        let input = PositionInput {
            current: std::array::from_fn(|i| DofState::new(q[i], 0.0, 0.0)),
            target: std::array::from_fn(|i| DofState::new(goal.target[i], 0.0, 0.0)),
            limits: joint_limits(model, goal.velocity_fraction),
            synchronization: Synchronization::Time,
        };
        Ok(Self {
            target: goal.target,
            from: *q,
            input,
            trajectory: None,
        })
    }

    fn step(&self, cycle: &Cycle<'_>, command: &mut Command) -> Option<Outcome> {
        command.mode = CommandMode::JointPosition;
        let Some((trajectory, arrived_at)) = &self.trajectory else {
            // The loop gives up on a plan that does not come (`control::PLAN_WAIT`).
            command.joints = self.from;
            return None;
        };
        let t = cycle.elapsed - arrived_at;
        let duration = trajectory.duration;
        let samples = trajectory.at(t.min(duration));
        command.joints = JointVector::from_fn(|i, _| samples[i].0.position);
        let reached = (cycle.q - self.target).amax() < REACHED_JOINTS;
        if t >= duration && reached {
            Some(Outcome::Done)
        } else if t > duration + SETTLE_S {
            Some(Outcome::NotReached)
        } else {
            None
        }
    }
}

/// The straight line and shortest rotation of a Cartesian move, timed by its path parameter.
struct Path {
    trajectory: Trajectory<1>,
    translation: Vector3<f64>,
    rotation: Vector3<f64>,
    arm_angle: f64,
}

/// A Cartesian move with its path (none when the setpoint is already there).
struct RunningCartesian {
    goal: CartesianMove,
    path: Option<Path>,
    settled_cycles: u32,
}

impl RunningCartesian {
    fn start(goal: CartesianMove, start: &Start) -> Result<Self, Outcome> {
        let translation = goal.pose.translation.vector - start.pose.translation.vector;
        let rotation = rotation_vector(&(goal.pose.rotation * start.pose.rotation.inverse()));
        let arm_angle = goal.arm_angle.unwrap_or(start.arm_angle);
        let turn = rotation.norm().max((arm_angle - start.arm_angle).abs());
        let time = (translation.norm() / goal.linear_mm_s).max(turn / goal.angular_rad_s);
        if !time.is_finite() {
            return Err(Outcome::PlanFailed);
        }
        let path = if time < 1e-9 {
            None
        } else {
            Some(Path {
                trajectory: path_plan(1.0 / time)?,
                translation,
                rotation,
                arm_angle: arm_angle - start.arm_angle,
            })
        };
        Ok(Self {
            goal,
            path,
            settled_cycles: 0,
        })
    }

    fn step(&mut self, cycle: &Cycle<'_>, command: &mut Command) -> Option<Outcome> {
        let t = cycle.elapsed;
        let goal = &self.goal;
        let start = cycle.start;
        let (pose, arm_angle, duration) = match &self.path {
            Some(path) => {
                let s = path.trajectory.at(t.min(path.trajectory.duration))[0]
                    .0
                    .position;
                let pose = Pose::from_parts(
                    Translation3::from(start.pose.translation.vector + path.translation * s),
                    Rotation3::new(path.rotation * s) * start.pose.rotation,
                );
                (
                    pose,
                    start.arm_angle + path.arm_angle * s,
                    path.trajectory.duration,
                )
            }
            None => (goal.pose, goal.arm_angle.unwrap_or(start.arm_angle), 0.0),
        };
        command_cartesian(command, goal.impedance, pose, arm_angle);
        // Whether the arm has settled on the target, once the setpoint is there.
        let settled = t >= duration && {
            let error =
                rotation_vector(&(goal.pose.rotation * cycle.tcp.rotation.inverse())).norm();
            let arm_error = match goal.arm_angle {
                Some(target) => cycle
                    .model
                    .arm_angle(&cycle.q)
                    .map_or(f64::INFINITY, |(psi, _)| (psi - target).abs()),
                None => 0.0,
            };
            error < REACHED_ORIENTATION && arm_error < REACHED_ARM_ANGLE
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
}

impl UntilForce {
    fn step(&self, cycle: &Cycle<'_>, command: &mut Command) -> Option<Outcome> {
        let travel = self.speed_mm_s * cycle.elapsed;
        let start = cycle.start;
        let pose = Translation3::from(self.direction * travel) * start.pose;
        command_cartesian(command, self.impedance, pose, start.arm_angle);
        // No contact: the TCP itself has run on past the travel limit (in contact it stops
        // while the setpoint runs ahead, building the force).
        let tcp_travel = (cycle.tcp.translation.vector - start.anchor).dot(&self.direction);
        if -cycle.filtered_force.dot(&self.direction) > self.trigger_n {
            Some(Outcome::Triggered)
        } else if tcp_travel > cycle.limits.travel_mm {
            Some(Outcome::TravelLimit)
        } else {
            None
        }
    }
}

impl Hold {
    fn step(&self, cycle: &Cycle<'_>, command: &mut Command) -> Option<Outcome> {
        let start = cycle.start;
        command_cartesian(command, self.impedance, start.pose, start.arm_angle);
        let cycles = (self.duration_s / cycle.period).round() as u64;
        (cycle.cycles >= cycles).then_some(Outcome::Done)
    }
}

impl Decouple {
    fn step(&self, cycle: &Cycle<'_>, command: &mut Command) -> Option<Outcome> {
        let start = cycle.start;
        // Back along the tool axis, away from the sphere.
        let away = -(start.pose.rotation * Vector3::z());
        let travel = (self.speed_mm_s * cycle.elapsed).min(self.distance_mm);
        let pose = Translation3::from(away * travel) * start.pose;
        command_cartesian(command, self.impedance, pose, start.arm_angle);
        let followed = (cycle.tcp.translation.vector - start.anchor).dot(&away);
        (travel >= self.distance_mm && followed >= 0.5 * self.distance_mm).then_some(Outcome::Done)
    }
}

/// A started motion of each kind, with what its plan computed.
// Inline, not boxed: a motion starts in the cycle, which must not allocate.
#[allow(clippy::large_enum_variant)]
enum Running {
    Joint(RunningJoint),
    Cartesian(RunningCartesian),
    UntilForce(UntilForce),
    Hold(Hold),
    SetImpedance(Impedance),
    Decouple(Decouple),
}

impl Running {
    fn start(
        kind: MotionKind,
        model: &RobotModel,
        q: &JointVector,
        start: &Start,
    ) -> Result<Self, Outcome> {
        Ok(match kind {
            MotionKind::Joint(goal) => Running::Joint(RunningJoint::start(goal, model, q)?),
            MotionKind::Cartesian(goal) => {
                Running::Cartesian(RunningCartesian::start(goal, start)?)
            }
            MotionKind::UntilForce(motion) => Running::UntilForce(motion),
            MotionKind::Hold(motion) => Running::Hold(motion),
            MotionKind::SetImpedance(impedance) => Running::SetImpedance(impedance),
            MotionKind::Decouple(motion) => Running::Decouple(motion),
        })
    }

    fn step(&mut self, cycle: &Cycle<'_>, command: &mut Command) -> Option<Outcome> {
        match self {
            Running::Joint(motion) => motion.step(cycle, command),
            Running::Cartesian(motion) => motion.step(cycle, command),
            Running::UntilForce(motion) => motion.step(cycle, command),
            Running::Hold(motion) => motion.step(cycle, command),
            Running::SetImpedance(impedance) => {
                command_cartesian(command, *impedance, cycle.start.pose, cycle.start.arm_angle);
                Some(Outcome::Done)
            }
            Running::Decouple(motion) => motion.step(cycle, command),
        }
    }

    /// Whether the TCP must stay within the travel limit of the anchor throughout (a contact
    /// move measures its travel along the motion instead; free moves have none).
    fn keeps_to_the_anchor(&self) -> bool {
        matches!(self, Running::Cartesian(_) | Running::Hold(_))
    }
}

/// A motion in progress.
pub(super) struct Active {
    pub id: u32,
    pub record: bool,
    limits: MotionLimits,
    elapsed: f64,
    cycles: u64,
    start: Start,
    /// The arm's configuration when the motion started, kept for the command's joints.
    config: Option<ArmConfig>,
    /// The setpoint whose joints `command.joints` holds.
    solved: Option<(Pose, f64)>,
    running: Running,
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

/// How long a joint move from `from` to `to` at `velocity_fraction` of the joints' limits runs
/// [s]: its planned duration (what the control loop plans for it); `None` when no plan exists.
pub fn joint_move_duration(
    model: &RobotModel,
    from: &JointVector,
    to: &JointVector,
    velocity_fraction: f64,
) -> Option<f64> {
    let input = PositionInput {
        current: std::array::from_fn(|i| DofState::new(from[i], 0.0, 0.0)),
        target: std::array::from_fn(|i| DofState::new(to[i], 0.0, 0.0)),
        limits: joint_limits(model, velocity_fraction),
        synchronization: Synchronization::Time,
    };
    plan_position(&input).ok().map(|t| t.duration)
}

/// How long the path of a Cartesian move of `translation_mm` and a turn of `turn_rad` (the
/// rotation or the arm angle's change, the larger) runs at `linear_mm_s` and `angular_rad_s`
/// [s]: its planned duration (the arm then settles on the target, the caller's to add).
pub fn cartesian_path_duration(
    translation_mm: f64,
    turn_rad: f64,
    linear_mm_s: f64,
    angular_rad_s: f64,
) -> Option<f64> {
    let time = (translation_mm / linear_mm_s).max(turn_rad / angular_rad_s);
    if !time.is_finite() {
        return None;
    }
    if time < 1e-9 {
        return Some(0.0);
    }
    path_plan(1.0 / time).ok().map(|path| path.duration)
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
        let (pose, arm_angle) = match (command.mode, motion.kind) {
            (CommandMode::CartesianImpedance, MotionKind::Decouple(_)) => (
                Pose::from_parts(tcp.translation, command.pose.rotation),
                command.arm_angle,
            ),
            (CommandMode::CartesianImpedance, _) => (command.pose, command.arm_angle),
            _ => (tcp, model.arm_angle(&q).map_or(0.0, |(psi, _)| psi)),
        };
        let start = Start {
            pose,
            arm_angle,
            anchor: motion.limits.anchor.unwrap_or(tcp.translation.vector),
        };
        let running = Running::start(motion.kind, model, &q, &start)?;
        Ok(Self {
            id: motion.id,
            record: motion.record,
            limits: motion.limits,
            elapsed: 0.0,
            cycles: 0,
            start,
            config: model.arm_angle(&q).ok().map(|(_, config)| config),
            solved: None,
            running,
        })
    }

    /// The problem this motion waits to have planned beside the loop, if it is a joint move
    /// whose trajectory has not come yet.
    pub fn plan_wanted(&self) -> Option<&PositionInput<JOINTS>> {
        match &self.running {
            Running::Joint(joint) if joint.trajectory.is_none() => Some(&joint.input),
            _ => None,
        }
    }

    /// Takes the planner's trajectory; the move starts from it in the next step. `None` (no
    /// plan exists) ends the motion.
    pub fn deliver_plan(&mut self, trajectory: Option<Trajectory<JOINTS>>) -> Result<(), Outcome> {
        let Running::Joint(joint) = &mut self.running else {
            return Ok(());
        };
        let trajectory = trajectory.ok_or(Outcome::PlanFailed)?;
        joint.trajectory = Some((trajectory, self.elapsed));
        Ok(())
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
        let limits = self.limits;
        if filtered_force.norm() > limits.force_n {
            return Some(Outcome::ForceLimit);
        }
        let q = state.measured_joints;
        let tcp = model.tcp(&q);
        let cycle = Cycle {
            model,
            q,
            tcp,
            filtered_force,
            period,
            elapsed: self.elapsed,
            cycles: self.cycles,
            start: &self.start,
            limits: &limits,
        };
        let outcome = self.running.step(&cycle, command);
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
        if self.running.keeps_to_the_anchor()
            && (tcp.translation.vector - self.start.anchor).norm() > limits.travel_mm
        {
            return Some(Outcome::TravelLimit);
        }
        if self.elapsed > limits.time_s {
            return Some(Outcome::TimeLimit);
        }
        None
    }
}
