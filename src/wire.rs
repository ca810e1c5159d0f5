//! The FRI-style UDP protocol's messages and their encoding (docs/PROTOCOL.md is the
//! reference a robot-side bridge is written from).
//!
//! A datagram is a postcard-encoded [`Message`] followed by the CRC-32 (IEEE) of those bytes,
//! little-endian. Every message carries a [`Header`]: magic, protocol version, the sender's
//! sequence counter, the counter of the last message it received (reflected), and the sender's
//! clock. Decoding never panics and never allocates, whatever the bytes: a bad datagram is a
//! [`DecodeError`], counted and dropped by the receiver.

use serde::{Deserialize, Serialize};

use crate::hal::{
    Command, CommandMode, ConnectionQuality, Impedance, RobotState, SafetyState, SessionState,
};
use crate::model::{JointVector, Pose};

/// The first two bytes of every message's header ("SC", little-endian).
pub const MAGIC: u16 = 0x4353;
/// The protocol version this build speaks; a datagram of another version is rejected.
pub const PROTOCOL_VERSION: u16 = 1;
/// The largest datagram either side sends or accepts (an Ethernet MTU).
pub const MAX_DATAGRAM: usize = 1500;
/// KUKA's FRI port, the default of both sides.
pub const DEFAULT_PORT: u16 = 30200;

/// What every message starts with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub magic: u16,
    pub version: u16,
    /// The sender's message counter, one per message sent.
    pub sequence: u32,
    /// The `sequence` of the last message the sender received from its peer.
    pub reflected: u32,
    /// The sender's monotonic clock when it sent the message: seconds and nanoseconds.
    pub stamp_s: u64,
    pub stamp_ns: u32,
}

impl Header {
    pub fn new(sequence: u32, reflected: u32, stamp: std::time::Duration) -> Self {
        Self {
            magic: MAGIC,
            version: PROTOCOL_VERSION,
            sequence,
            reflected,
            stamp_s: stamp.as_secs(),
            stamp_ns: stamp.subsec_nanos(),
        }
    }
}

/// The robot's state, sent by the robot side once per send period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Monitoring {
    pub session: SessionState,
    pub quality: ConnectionQuality,
    pub safety: SafetyState,
    /// The mode of the command the robot is executing.
    pub mode: CommandMode,
    /// The robot's control clock [s].
    pub robot_time_s: f64,
    /// [rad]
    pub measured_joints: [f64; 7],
    /// [rad]
    pub commanded_joints: [f64; 7],
    /// [Nm]
    pub measured_torque: [f64; 7],
    /// [Nm]
    pub external_torque: [f64; 7],
    /// At the TCP, world frame [N].
    pub external_force: [f64; 3],
    /// About the TCP, world frame [Nm].
    pub external_moment: [f64; 3],
}

/// The client's answer to one monitoring message.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CommandMessage {
    pub mode: CommandMode,
    /// Joint setpoint [rad] (joint-position mode).
    pub joints: [f64; 7],
    /// TCP setpoint in the world frame, nominal model: position [mm] and rotation matrix,
    /// row by row (Cartesian-impedance mode).
    pub position_mm: [f64; 3],
    pub rotation: [f64; 9],
    /// Arm angle setpoint [rad].
    pub arm_angle: f64,
    /// Per axis of the setpoint frame [N/m].
    pub translational_stiffness: [f64; 3],
    /// [Nm/rad]
    pub rotational_stiffness: f64,
    pub damping_ratio: f64,
}

/// The payload: the message identifier is its variant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Payload {
    Monitoring(Monitoring),
    Command(CommandMessage),
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Message {
    pub header: Header,
    pub payload: Payload,
}

/// Why a datagram was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("datagram of {0} bytes is too short for a message and its checksum")]
    TooShort(usize),
    #[error("datagram of {0} bytes is longer than the {MAX_DATAGRAM}-byte limit")]
    TooLong(usize),
    #[error("checksum mismatch: the datagram was corrupted")]
    Checksum,
    #[error("the bytes are not a message of this protocol")]
    Malformed,
    #[error("protocol version {0}, this side speaks {PROTOCOL_VERSION}")]
    Version(u16),
    #[error("a message field is out of range (non-finite number or not a rotation)")]
    InvalidField,
}

/// Why a message could not be encoded (a buffer too small: a bug, not an input).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the message does not fit the {0}-byte buffer")]
pub struct EncodeError(pub usize);

const CHECKSUM_BYTES: usize = 4;

/// Encodes `message` into `buffer`; returns the datagram's length.
pub fn encode(message: &Message, buffer: &mut [u8; MAX_DATAGRAM]) -> Result<usize, EncodeError> {
    let body_room = MAX_DATAGRAM - CHECKSUM_BYTES;
    let length = postcard::to_slice(message, &mut buffer[..body_room])
        .map_err(|_| EncodeError(MAX_DATAGRAM))?
        .len();
    let checksum = crc32fast::hash(&buffer[..length]);
    buffer[length..length + CHECKSUM_BYTES].copy_from_slice(&checksum.to_le_bytes());
    Ok(length + CHECKSUM_BYTES)
}

/// Decodes one datagram, checking the checksum, magic, version and that every number is
/// finite (and a command's rotation orthonormal).
pub fn decode(datagram: &[u8]) -> Result<Message, DecodeError> {
    if datagram.len() > MAX_DATAGRAM {
        return Err(DecodeError::TooLong(datagram.len()));
    }
    let Some(body_length) = datagram.len().checked_sub(CHECKSUM_BYTES) else {
        return Err(DecodeError::TooShort(datagram.len()));
    };
    if body_length == 0 {
        return Err(DecodeError::TooShort(datagram.len()));
    }
    let (body, trailer) = datagram.split_at(body_length);
    let mut expected = [0u8; CHECKSUM_BYTES];
    expected.copy_from_slice(trailer);
    if crc32fast::hash(body) != u32::from_le_bytes(expected) {
        return Err(DecodeError::Checksum);
    }
    let (message, rest): (Message, _) =
        postcard::take_from_bytes(body).map_err(|_| DecodeError::Malformed)?;
    if !rest.is_empty() || message.header.magic != MAGIC {
        return Err(DecodeError::Malformed);
    }
    if message.header.version != PROTOCOL_VERSION {
        return Err(DecodeError::Version(message.header.version));
    }
    if message.header.stamp_ns >= 1_000_000_000 || !fields_are_valid(&message.payload) {
        return Err(DecodeError::InvalidField);
    }
    Ok(message)
}

fn fields_are_valid(payload: &Payload) -> bool {
    let finite = |values: &[f64]| values.iter().all(|v| v.is_finite());
    match payload {
        Payload::Monitoring(m) => {
            m.robot_time_s.is_finite()
                && finite(&m.measured_joints)
                && finite(&m.commanded_joints)
                && finite(&m.measured_torque)
                && finite(&m.external_torque)
                && finite(&m.external_force)
                && finite(&m.external_moment)
        }
        Payload::Command(c) => {
            finite(&c.joints)
                && finite(&c.position_mm)
                && finite(&c.rotation)
                && finite(&c.translational_stiffness)
                && c.arm_angle.is_finite()
                && c.rotational_stiffness.is_finite()
                && c.damping_ratio.is_finite()
                && is_rotation(&c.rotation)
        }
    }
}

fn is_rotation(rows: &[f64; 9]) -> bool {
    let m = nalgebra::Matrix3::from_row_slice(rows);
    let orthonormal = (m.transpose() * m - nalgebra::Matrix3::identity()).amax() < 1e-9;
    orthonormal && m.determinant() > 0.0
}

impl Monitoring {
    pub fn of(state: &RobotState) -> Self {
        Self {
            session: state.session,
            quality: state.quality,
            safety: state.safety,
            mode: state.mode,
            robot_time_s: state.time,
            measured_joints: state.measured_joints.into(),
            commanded_joints: state.commanded_joints.into(),
            measured_torque: state.measured_torque.into(),
            external_torque: state.external_torque.into(),
            external_force: state.external_force.into(),
            external_moment: state.external_moment.into(),
        }
    }

    /// The state this message reports; `sequence` is the robot's message counter.
    pub fn state(&self, sequence: u64) -> RobotState {
        RobotState {
            time: self.robot_time_s,
            sequence,
            session: self.session,
            quality: self.quality,
            safety: self.safety,
            mode: self.mode,
            measured_joints: JointVector::from(self.measured_joints),
            commanded_joints: JointVector::from(self.commanded_joints),
            measured_torque: JointVector::from(self.measured_torque),
            external_torque: JointVector::from(self.external_torque),
            external_force: self.external_force.into(),
            external_moment: self.external_moment.into(),
        }
    }
}

impl CommandMessage {
    pub fn of(command: &Command) -> Self {
        let rotation = command.pose.rotation.matrix();
        Self {
            mode: command.mode,
            joints: command.joints.into(),
            position_mm: command.pose.translation.vector.into(),
            rotation: std::array::from_fn(|k| rotation[(k / 3, k % 3)]),
            arm_angle: command.arm_angle,
            translational_stiffness: command.impedance.translational.into(),
            rotational_stiffness: command.impedance.rotational,
            damping_ratio: command.impedance.damping_ratio,
        }
    }

    /// The command this message carries (its rotation was checked by [`decode`]).
    pub fn command(&self) -> Command {
        let rotation = nalgebra::Rotation3::from_matrix_unchecked(
            nalgebra::Matrix3::from_row_slice(&self.rotation),
        );
        Command {
            mode: self.mode,
            joints: JointVector::from(self.joints),
            pose: Pose::from_parts(
                nalgebra::Translation3::from(nalgebra::Vector3::from(self.position_mm)),
                rotation,
            ),
            arm_angle: self.arm_angle,
            impedance: Impedance {
                translational: self.translational_stiffness.into(),
                rotational: self.rotational_stiffness,
                damping_ratio: self.damping_ratio,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn monitoring() -> Message {
        let state = RobotState {
            time: 12.5,
            sequence: 7,
            measured_joints: JointVector::from_fn(|i, _| 0.1 * i as f64),
            external_force: nalgebra::Vector3::new(1.0, -2.0, 7.5),
            ..RobotState::default()
        };
        Message {
            header: Header::new(7, 6, std::time::Duration::new(3, 250)),
            payload: Payload::Monitoring(Monitoring::of(&state)),
        }
    }

    #[test]
    fn messages_round_trip_and_fit_a_datagram() {
        let mut buffer = [0u8; MAX_DATAGRAM];
        let message = monitoring();
        let length = encode(&message, &mut buffer).unwrap();
        assert!(length < 400, "{length} bytes");
        assert_eq!(decode(&buffer[..length]).unwrap(), message);
        let command = Command {
            mode: CommandMode::CartesianImpedance,
            pose: Pose::from_parts(
                nalgebra::Translation3::new(1.0, 2.0, 3.0),
                nalgebra::Rotation3::from_euler_angles(0.1, 0.2, 0.3),
            ),
            arm_angle: 0.25,
            ..Command::default()
        };
        let message = Message {
            header: Header::new(8, 7, std::time::Duration::ZERO),
            payload: Payload::Command(CommandMessage::of(&command)),
        };
        let length = encode(&message, &mut buffer).unwrap();
        let decoded = decode(&buffer[..length]).unwrap();
        let Payload::Command(c) = decoded.payload else {
            panic!("not a command")
        };
        assert_eq!(c.command(), command, "the pose crosses the wire exactly");
    }

    #[test]
    fn every_single_bit_flip_is_rejected() {
        let mut buffer = [0u8; MAX_DATAGRAM];
        let length = encode(&monitoring(), &mut buffer).unwrap();
        for bit in 0..length * 8 {
            let mut corrupted = buffer;
            corrupted[bit / 8] ^= 1 << (bit % 8);
            assert!(decode(&corrupted[..length]).is_err(), "bit {bit}");
        }
        assert_eq!(decode(&buffer[..3]), Err(DecodeError::TooShort(3)));
        assert_eq!(decode(&[0u8; 1600]), Err(DecodeError::TooLong(1600)));
    }

    #[test]
    fn a_valid_checksum_on_bad_content_is_still_rejected() {
        let mut buffer = [0u8; MAX_DATAGRAM];
        let mut message = monitoring();
        message.header.version = 2;
        let length = encode(&message, &mut buffer).unwrap();
        assert_eq!(decode(&buffer[..length]), Err(DecodeError::Version(2)));
        let mut message = monitoring();
        if let Payload::Monitoring(m) = &mut message.payload {
            m.measured_joints[3] = f64::NAN;
        }
        let length = encode(&message, &mut buffer).unwrap();
        assert_eq!(decode(&buffer[..length]), Err(DecodeError::InvalidField));
        let mut command = CommandMessage::of(&Command::default());
        command.rotation[0] = 2.0;
        let message = Message {
            header: Header::new(1, 0, std::time::Duration::ZERO),
            payload: Payload::Command(command),
        };
        let length = encode(&message, &mut buffer).unwrap();
        assert_eq!(decode(&buffer[..length]), Err(DecodeError::InvalidField));
    }
}
