//! The hardware-abstraction layer: what the control loop sees of a robot.
//!
//! The robot is the clock. A backend blocks until the robot's next state arrives (or a
//! deadline passes), the loop answers with exactly one command, and the next state follows one
//! period later. The types are plain data, libfranka-style: a [`RobotState`] in, a [`Command`]
//! out, so the same loop drives the built-in simulator and the FRI-style UDP bridge.

pub mod fault_proxy;
pub mod fri_udp;
pub mod impedance;
pub mod kuka_fri;
pub mod socket;

use std::time::Duration;

use nalgebra::Vector3;

use crate::model::{JointVector, Pose};

/// How the robot is being commanded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum CommandMode {
    /// No command: the robot holds where it is.
    #[default]
    None,
    /// Joint positions, tracked stiffly.
    JointPosition,
    /// A TCP pose and arm angle under Cartesian impedance.
    CartesianImpedance,
}

/// The robot's session with its controller (the FRI session states).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SessionState {
    #[default]
    Idle,
    MonitoringWait,
    MonitoringReady,
    CommandingWait,
    CommandingActive,
}

/// How well the link between the robot and the client performs, rated by the robot side over
/// a sliding window (latency, jitter, missed answers). Commanding needs [`ConnectionQuality::Good`]
/// or better.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    serde::Serialize,
    serde::Deserialize,
)]
pub enum ConnectionQuality {
    #[default]
    Poor,
    Fair,
    Good,
    Excellent,
}

/// The robot's safety controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SafetyState {
    #[default]
    Normal,
    /// The robot stopped itself; commands are ignored until it clears.
    ProtectiveStop,
}

/// One state message of the robot, once per cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotState {
    /// The robot's clock at the sample [s].
    pub time: f64,
    /// The robot's message counter; a gap means cycles were lost.
    pub sequence: u64,
    pub session: SessionState,
    /// The link's quality as the robot rates it (an in-process backend: excellent).
    pub quality: ConnectionQuality,
    pub safety: SafetyState,
    /// The mode of the command the robot is executing.
    pub mode: CommandMode,
    /// Measured joint positions [rad].
    pub measured_joints: JointVector,
    /// The joint positions the robot's controller is commanding [rad].
    pub commanded_joints: JointVector,
    /// Measured joint torques [Nm].
    pub measured_torque: JointVector,
    /// Estimated external joint torques [Nm].
    pub external_torque: JointVector,
    /// Estimated external force on the TCP, world frame [N] (what the environment pushes with).
    pub external_force: Vector3<f64>,
    /// Estimated external torque about the TCP, world frame [Nm].
    pub external_moment: Vector3<f64>,
}

/// Translational stiffness per axis of the setpoint frame [N/m], rotational stiffness [Nm/rad]
/// and Lehr's damping ratio, as a Cartesian impedance controller takes them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Impedance {
    pub translational: Vector3<f64>,
    pub rotational: f64,
    pub damping_ratio: f64,
}

impl Impedance {
    pub fn uniform(translational: f64, rotational: f64, damping_ratio: f64) -> Self {
        Self {
            translational: Vector3::repeat(translational),
            rotational,
            damping_ratio,
        }
    }
}

/// One command, once per cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    pub mode: CommandMode,
    /// Joint setpoint [rad] ([`CommandMode::JointPosition`]).
    pub joints: JointVector,
    /// TCP setpoint in the world frame, in the controller's nominal model [mm]
    /// ([`CommandMode::CartesianImpedance`]).
    pub pose: Pose,
    /// Arm angle setpoint [rad]: the null-space target of the impedance controller.
    pub arm_angle: f64,
    pub impedance: Impedance,
}

/// No command yet: the robot holds where it is. The setpoints are unused in that mode, and the
/// impedance is zero so that a Cartesian command built from it must set one.
impl Default for Command {
    fn default() -> Self {
        Self {
            mode: CommandMode::None,
            joints: JointVector::zeros(),
            pose: Pose::identity(),
            arm_angle: 0.0,
            impedance: Impedance::uniform(0.0, 0.0, 0.0),
        }
    }
}

/// Why a backend could not deliver the next state.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BackendError {
    #[error("no state from the robot within {0:?}: the cycle was lost")]
    Timeout(Duration),
    #[error(
        "the robot's session is {0:?}, not commanding: wait for it to return to COMMANDING_ACTIVE"
    )]
    SessionLost(SessionState),
    #[error("the backend has shut down: {0}")]
    Closed(String),
}

/// A robot: the clock of the control loop.
///
/// `receive` blocks until the next state (or `deadline` passes); `send` answers it. The loop
/// calls them alternately, one pair per cycle. Neither may allocate once running.
pub trait Backend: Send {
    fn receive(&mut self, deadline: Duration) -> Result<RobotState, BackendError>;
    fn send(&mut self, command: &Command) -> Result<(), BackendError>;
    /// The nominal period of the robot's cycle [s].
    fn period(&self) -> f64;
}
