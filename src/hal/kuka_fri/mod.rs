//! The `kuka-fri` backend: the client side of KUKA's Fast Robot Interface itself, the protocol
//! a Sunrise controller's FRI session speaks, so a real iiwa needs no bridge of ours.
//!
//! The controller sends a monitoring message every send period; the client answers every
//! `receiveMultiplier`-th one with a command message (never one to IDLE). The session moves
//! MONITORING_WAIT -> MONITORING_READY -> COMMANDING_WAIT -> COMMANDING_ACTIVE on the
//! controller's side, and falls back when the connection quality drops below GOOD. The robot
//! application runs a joint-impedance overlay at zero stiffness in TORQUE client command mode
//! (docs/REAL_CELL.md): the robot compensates gravity and holds on its own outside
//! COMMANDING_ACTIVE, and in it adds the torques this backend computes every cycle with
//! [`ImpedanceController`], the Cartesian impedance of Algorithm 2 on our side.
//!
//! What the loop sees is the same [`RobotState`] as from any backend: FRI's session states and
//! quality map one to one; FRI 1.x reports no external force, so it is estimated from the
//! external joint torques through the nominal Jacobian. FRI 1.x datagrams carry no checksum,
//! so a state whose joints are not finite or jump faster than any joint moves is dropped as
//! corrupt; 2.7's frame carries a CRC-32. Nothing allocates once the socket is open.

pub mod messages;

/// prost's code for proto/kuka_fri.proto: the simulated robot side's messages, and the tests'
/// second implementation. The client's cycle never uses it (it allocates).
#[allow(clippy::all, missing_docs)]
pub mod generated {
    include!(concat!(env!("OUT_DIR"), "/selfcal.kuka_fri.rs"));
}

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use super::fri_udp::{LinkStats, is_newer};
use super::impedance::{ImpedanceController, ImpedanceSettings, external_wrench};
use super::{
    Backend, BackendError, Command, CommandMode, ConnectionQuality, RobotState, SafetyState,
    SessionState, socket,
};
use crate::model::{JointVector, RobotModel};
use messages::{
    COMMAND_MESSAGE_ID, CommandMessage, Header, JOINTS, MAX_DATAGRAM, MONITORING_MESSAGE_ID,
    Monitoring,
};

/// The FRI versions this backend speaks, by their wire format.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FriVersion {
    /// 1.14 to 1.16 (wire-identical): no frame.
    #[default]
    #[serde(rename = "1.15")]
    V1_15,
    /// 2.5: new fields, no frame.
    #[serde(rename = "2.5")]
    V2_5,
    /// 2.7: every datagram framed with its length and a CRC-32.
    #[serde(rename = "2.7")]
    V2_7,
}

impl FriVersion {
    pub const ALL: [FriVersion; 3] = [FriVersion::V1_15, FriVersion::V2_5, FriVersion::V2_7];

    pub fn is_framed(self) -> bool {
        self == FriVersion::V2_7
    }

    pub fn name(self) -> &'static str {
        match self {
            FriVersion::V1_15 => "1.15",
            FriVersion::V2_5 => "2.5",
            FriVersion::V2_7 => "2.7",
        }
    }
}

impl std::str::FromStr for FriVersion {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "1.14" | "1.15" | "1.16" => Ok(FriVersion::V1_15),
            "2.5" => Ok(FriVersion::V2_5),
            "2.7" => Ok(FriVersion::V2_7),
            other => Err(format!(
                "FRI version {other:?} is not one selfcal speaks: 1.14, 1.15, 1.16, 2.5 or 2.7"
            )),
        }
    }
}

/// FRI's `ClientCommandMode.TORQUE`: the only one the client-side impedance can drive.
const TORQUE_COMMAND_MODE: i32 = 3;
/// No joint of an iiwa turns faster than this [rad/s] (its fastest is 3.1): a measured joint
/// that jumps faster between two states is corruption (FRI 1.x has no checksum).
const PLAUSIBLE_JOINT_SPEED_RAD_S: f64 = 10.0;
/// ...plus this much [rad] for rounding and the encoders' noise.
const PLAUSIBLE_JOINT_JUMP_RAD: f64 = 1e-3;
/// A measured joint beyond this [rad] is no iiwa joint (their limits are within 175 deg).
const PLAUSIBLE_JOINT_RAD: f64 = 3.2;
/// Receives in a row with nothing new after which the next state is accepted whatever its
/// counter (a restarted controller), as in `fri_udp`.
const NEW_SESSION_AFTER_SILENT_RECEIVES: u32 = 50;

/// What the last accepted monitoring message said that the answer needs.
#[derive(Clone, Copy, Debug)]
struct Accepted {
    sequence: u32,
    session: SessionState,
    receive_multiplier: u32,
    /// The controller's interpolated joints (in the commanding states), else the measured.
    ipo_joints: JointVector,
    measured: JointVector,
    time: f64,
}

/// Sorts one datagram from `from`: its monitoring message when it is valid, from `robot` and
/// newer than anything accepted (`last_accepted`) or kept so far (`newest`); every refusal
/// counted in `stats`.
fn sort(
    stats: &mut LinkStats,
    (robot, version, last_accepted): (SocketAddr, FriVersion, Option<u32>),
    bytes: &[u8],
    from: SocketAddr,
    newest: Option<&Monitoring>,
) -> Option<Monitoring> {
    if from != robot {
        stats.foreign += 1;
        return None;
    }
    let message = match messages::unframe(bytes, version).and_then(messages::decode_monitoring) {
        Ok(message) => message,
        // A frame whose length or CRC does not add up was damaged on the way.
        Err(messages::DecodeError::Checksum | messages::DecodeError::FrameLength { .. }) => {
            stats.corrupt += 1;
            return None;
        }
        Err(_) => {
            stats.malformed += 1;
            return None;
        }
    };
    if message.header.message_identifier != MONITORING_MESSAGE_ID
        || message.connection_info.is_none()
    {
        stats.malformed += 1;
        return None;
    }
    let sequence = message.header.sequence_counter;
    let floor = newest.map(|m| m.header.sequence_counter).or(last_accepted);
    if floor.is_some_and(|floor| !is_newer(sequence, floor)) {
        stats.stale += 1;
        return None;
    }
    if newest.is_some() {
        stats.superseded += 1;
    }
    Some(message)
}

/// The FRI client: socket, counters and the client-side impedance.
pub struct KukaFriBackend {
    socket: UdpSocket,
    robot: SocketAddr,
    version: FriVersion,
    period_s: f64,
    model: RobotModel,
    controller: ImpedanceController,
    receive_buffer: [u8; MAX_DATAGRAM],
    send_buffer: [u8; MAX_DATAGRAM],
    sequence: u32,
    last: Option<Accepted>,
    silent_receives: u32,
    /// Monitoring messages since the last answer.
    since_answer: u32,
    /// The mode of the last command the controller executed in COMMANDING_ACTIVE.
    executing: CommandMode,
    stats: LinkStats,
}

impl KukaFriBackend {
    /// Binds `local` and talks to the controller at `robot` speaking `version`, whose send
    /// period is `period_s`; `model` is the nominal model the impedance is computed with.
    pub fn bind(
        local: SocketAddr,
        robot: SocketAddr,
        version: FriVersion,
        period_s: f64,
        model: RobotModel,
    ) -> std::io::Result<Self> {
        Self::from_socket(UdpSocket::bind(local)?, robot, version, period_s, model)
    }

    pub fn from_socket(
        socket: UdpSocket,
        robot: SocketAddr,
        version: FriVersion,
        period_s: f64,
        model: RobotModel,
    ) -> std::io::Result<Self> {
        socket.set_nonblocking(true)?;
        let settings = ImpedanceSettings::for_model(&model);
        Ok(Self {
            socket,
            robot,
            version,
            period_s,
            controller: ImpedanceController::new(model.clone(), settings),
            model,
            receive_buffer: [0; MAX_DATAGRAM],
            send_buffer: [0; MAX_DATAGRAM],
            sequence: 0,
            last: None,
            silent_receives: 0,
            since_answer: 0,
            executing: CommandMode::None,
            stats: LinkStats::default(),
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    pub fn version(&self) -> FriVersion {
        self.version
    }

    /// The loop's state from a monitoring message, or `None` when it is not a plausible one.
    fn state_of(&self, message: &Monitoring) -> Option<(RobotState, Accepted)> {
        let info = message.connection_info?;
        let session = match info.session_state {
            0 => SessionState::Idle,
            1 => SessionState::MonitoringWait,
            2 => SessionState::MonitoringReady,
            3 => SessionState::CommandingWait,
            4 => SessionState::CommandingActive,
            _ => return None,
        };
        let quality = match info.quality {
            0 => ConnectionQuality::Poor,
            1 => ConnectionQuality::Fair,
            2 => ConnectionQuality::Good,
            3 => ConnectionQuality::Excellent,
            _ => return None,
        };
        let data = message.monitor_data.as_ref()?;
        let measured = JointVector::from(data.measured_joint_position?.complete()?);
        let joints_of = |values: Option<messages::JointValues>| {
            values.and_then(|v| v.complete()).map(JointVector::from)
        };
        let measured_torque = joints_of(data.measured_torque).unwrap_or_default();
        let external_torque = joints_of(data.external_torque).unwrap_or_default();
        let ipo = message
            .ipo_data
            .and_then(|ipo| joints_of(ipo.joint_position));
        let commanded = ipo
            .or(joints_of(data.commanded_joint_position))
            .unwrap_or(measured);
        let finite = |v: &JointVector| v.iter().all(|x| x.is_finite());
        if !(finite(&measured) && finite(&measured_torque) && finite(&external_torque))
            || measured.amax() > PLAUSIBLE_JOINT_RAD
        {
            return None;
        }
        let time = match data.timestamp {
            Some(stamp) => stamp.seconds(),
            None => self.last.map_or(0.0, |a| a.time) + self.period_s,
        };
        if let Some(last) = self.last {
            let elapsed = (time - last.time).abs().max(self.period_s);
            let jump = (measured - last.measured).amax();
            if jump > PLAUSIBLE_JOINT_SPEED_RAD_S * elapsed + PLAUSIBLE_JOINT_JUMP_RAD {
                return None;
            }
        }
        let safety = match message.robot_info.and_then(|r| r.safety_state) {
            None | Some(0) => SafetyState::Normal,
            Some(_) => SafetyState::ProtectiveStop,
        };
        let (external_force, external_moment) =
            external_wrench(&self.model, &measured, &external_torque);
        let state = RobotState {
            time,
            sequence: u64::from(message.header.sequence_counter),
            session,
            quality,
            safety,
            mode: if session == SessionState::CommandingActive {
                self.executing
            } else {
                CommandMode::None
            },
            measured_joints: measured,
            commanded_joints: commanded,
            measured_torque,
            external_torque,
            external_force,
            external_moment,
        };
        let accepted = Accepted {
            sequence: message.header.sequence_counter,
            session,
            receive_multiplier: info.receive_multiplier.unwrap_or(1).max(1),
            ipo_joints: ipo.unwrap_or(measured),
            measured,
            time,
        };
        Some((state, accepted))
    }
}

impl Backend for KukaFriBackend {
    fn receive(&mut self, deadline: Duration) -> Result<RobotState, BackendError> {
        let link = (self.robot, self.version, self.last.map(|a| a.sequence));
        let stats = &mut self.stats;
        let newest = socket::receive_newest(
            &self.socket,
            &mut self.receive_buffer,
            deadline,
            |bytes, from, newest| sort(stats, link, bytes, from, newest),
        )?;
        let accepted = newest.as_ref().and_then(|message| {
            let state = self.state_of(message);
            if state.is_none() {
                self.stats.corrupt += 1;
            }
            state.map(|state| (message, state))
        });
        let Some((message, (state, accepted))) = accepted else {
            self.stats.timeouts += 1;
            self.silent_receives = self.silent_receives.saturating_add(1);
            if self.silent_receives == NEW_SESSION_AFTER_SILENT_RECEIVES
                && self.last.take().is_some()
            {
                self.stats.new_sessions += 1;
            }
            return Err(BackendError::Timeout(deadline));
        };
        if accepted.session == SessionState::CommandingActive {
            let mode = message.ipo_data.and_then(|ipo| ipo.client_command_mode);
            if mode.is_some_and(|mode| mode != TORQUE_COMMAND_MODE) {
                return Err(BackendError::Closed(format!(
                    "the robot application commands in client command mode {} (ipoData.clientCommandMode), \
                     not TORQUE (3): selfcal's Cartesian impedance needs a joint-impedance FRI overlay \
                     in TORQUE mode (docs/REAL_CELL.md)",
                    mode.unwrap_or_default()
                )));
            }
        }
        let was_active = self
            .last
            .is_some_and(|last| last.session == SessionState::CommandingActive);
        if accepted.session == SessionState::CommandingActive && !was_active {
            // The robot held on its own meanwhile: ramp the torque up from zero.
            self.controller.restart();
            self.executing = CommandMode::None;
        }
        self.controller.observe(&accepted.measured, accepted.time);
        self.silent_receives = 0;
        self.stats.accepted += 1;
        self.since_answer += 1;
        self.last = Some(accepted);
        Ok(state)
    }

    fn send(&mut self, command: &Command) -> Result<(), BackendError> {
        let Some(last) = self.last else {
            return Ok(());
        };
        // The controller expects no answer in IDLE, and one every receiveMultiplier states.
        if last.session == SessionState::Idle || self.since_answer < last.receive_multiplier {
            return Ok(());
        }
        self.since_answer = 0;
        self.sequence = self.sequence.wrapping_add(1);
        let header = Header {
            message_identifier: COMMAND_MESSAGE_ID,
            sequence_counter: self.sequence,
            reflected_sequence_counter: last.sequence,
        };
        let mut message = CommandMessage {
            header,
            ..CommandMessage::default()
        };
        match last.session {
            SessionState::CommandingWait => {
                // Mirror the interpolated joints, add nothing: the robot still holds itself.
                message.joint_position = Some(last.ipo_joints.into());
                message.joint_torque = Some([0.0; JOINTS]);
            }
            SessionState::CommandingActive => {
                let out = self.controller.step(&last.measured, command, self.period_s);
                self.executing = command.mode;
                message.joint_position = Some(out.joints.into());
                message.joint_torque = Some(out.torque.into());
            }
            _ => {}
        }
        let length = messages::encode_command(&message, self.version, &mut self.send_buffer)
            .map_err(|e| BackendError::Closed(e.to_string()))?;
        socket::send_counted(
            &self.socket,
            &self.send_buffer[..length],
            self.robot,
            &mut self.stats,
        );
        Ok(())
    }

    fn period(&self) -> f64 {
        self.period_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_parse_by_their_names() {
        for version in FriVersion::ALL {
            assert_eq!(version.name().parse::<FriVersion>(), Ok(version));
        }
        assert_eq!("1.16".parse::<FriVersion>(), Ok(FriVersion::V1_15));
        assert!("3.0".parse::<FriVersion>().unwrap_err().contains("1.15"));
    }
}
