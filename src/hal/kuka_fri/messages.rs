//! FRI's two messages as the client handles them every cycle: the monitoring message decoded
//! into fixed-size plain data, the command message encoded from it, into and from byte slices
//! the caller owns.
//!
//! FRI is protobuf on the wire (proto/kuka_fri.proto has the field numbers and where each
//! version has them). A general protobuf decoder allocates for every repeated field, and
//! prost's errors allocate too, so the client's side is written here against the wire format
//! itself: varints, fixed64 doubles, length-delimited submessages. Nothing allocates and
//! nothing panics, whatever the bytes. The simulated robot side encodes and decodes with prost's
//! code generated from the same .proto, and the tests check both against Python's protobuf:
//! three implementations that must agree byte for byte.

use super::FriVersion;

/// The LBR iiwa's joint count: every joint array on the wire carries exactly this many values.
pub const JOINTS: usize = 7;
/// `MessageHeader.messageIdentifier` of an LBR's monitoring message.
pub const MONITORING_MESSAGE_ID: u32 = 0x24_5142;
/// `MessageHeader.messageIdentifier` of an LBR's command message.
pub const COMMAND_MESSAGE_ID: u32 = 0x3_4001;
/// The largest datagram either side sends (KUKA's client buffers are this size).
pub const MAX_DATAGRAM: usize = 1500;
/// 2.7's frame around a message: its length before it, its CRC-32 after it.
const FRAME_OVERHEAD: usize = 8;

/// Why bytes are not a valid message. Plain data: a corrupt datagram costs no allocation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("the message ends inside a field")]
    Truncated,
    #[error("a varint is longer than 10 bytes")]
    Varint,
    #[error("field {field} has wire type {wire_type}, which its type never has")]
    WireType { field: u32, wire_type: u8 },
    #[error("field {field} carries more values than it can ({limit})")]
    TooManyValues { field: u32, limit: usize },
    #[error("the required field {0} is missing")]
    Missing(&'static str),
    #[error("the frame's length field says {said} bytes but {actual} follow")]
    FrameLength { said: usize, actual: usize },
    #[error("the frame's CRC-32 does not match its message")]
    Checksum,
    #[error("field number 0 or a reserved wire type: not protobuf")]
    NotProtobuf,
}

/// Why a message did not fit the caller's buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the encoded message needs {needed} bytes; the buffer has {available}")]
pub struct EncodeError {
    pub needed: usize,
    pub available: usize,
}

/// `MessageHeader`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Header {
    pub message_identifier: u32,
    pub sequence_counter: u32,
    pub reflected_sequence_counter: u32,
}

/// A `JointValues` or `CartesianVector`: up to `N` values as they came.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Values<const N: usize> {
    pub values: [f64; N],
    pub count: usize,
}

impl<const N: usize> Default for Values<N> {
    fn default() -> Self {
        Self {
            values: [0.0; N],
            count: 0,
        }
    }
}

impl<const N: usize> Values<N> {
    pub fn full(values: [f64; N]) -> Self {
        Self { values, count: N }
    }

    /// The values when all `N` came, as an FRI joint array must.
    pub fn complete(&self) -> Option<[f64; N]> {
        (self.count == N).then_some(self.values)
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.count]
    }

    fn push(&mut self, value: f64, field: u32) -> Result<(), DecodeError> {
        if self.count == N {
            return Err(DecodeError::TooManyValues { field, limit: N });
        }
        self.values[self.count] = value;
        self.count += 1;
        Ok(())
    }
}

pub type JointValues = Values<JOINTS>;
/// A Cartesian wrench: force [N], then torque [Nm].
pub type CartesianVector = Values<6>;

/// `TimeStamp`: the controller's clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TimeStamp {
    pub sec: u32,
    pub nanosec: u32,
}

impl TimeStamp {
    pub fn seconds(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `ConnectionInfo`, its enums as their numbers (an unknown one is the reader's to refuse).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConnectionInfo {
    pub session_state: i32,
    pub quality: i32,
    /// [ms]
    pub send_period: Option<u32>,
    pub receive_multiplier: Option<u32>,
}

/// `RobotInfo`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RobotInfo {
    pub number_of_joints: Option<i32>,
    pub safety_state: Option<i32>,
    pub drive_state: [i32; JOINTS],
    pub drive_state_count: usize,
    pub operation_mode: Option<i32>,
    pub control_mode: Option<i32>,
}

/// A `Transformation` (1.x: 12 matrix values) or `QuaternionTransformation` (2.x: 7
/// elements); the name is checked to be a string and not kept.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Transformation {
    pub elements: Values<12>,
    pub timestamp: Option<TimeStamp>,
}

/// `RedundancyInformation` (2.x).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Redundancy {
    pub strategy: i32,
    pub value: f64,
}

/// `MessageMonitorData`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MonitorData {
    pub measured_joint_position: Option<JointValues>,
    pub measured_torque: Option<JointValues>,
    /// 1.x only.
    pub commanded_joint_position: Option<JointValues>,
    pub commanded_torque: Option<JointValues>,
    pub external_torque: Option<JointValues>,
    /// 2.7.
    pub external_force: Option<CartesianVector>,
    /// How many I/O values came (their contents are not used).
    pub read_io_requests: u32,
    /// 2.x.
    pub measured_cartesian_pose: Option<Transformation>,
    /// 2.x.
    pub measured_redundancy: Option<Redundancy>,
    pub timestamp: Option<TimeStamp>,
}

/// `MessageIpoData`: what the controller interpolates while commanding.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IpoData {
    pub joint_position: Option<JointValues>,
    /// 2.x.
    pub cartesian_pose: Option<Transformation>,
    /// 2.x.
    pub redundancy: Option<Redundancy>,
    pub client_command_mode: Option<i32>,
    pub overlay_type: Option<i32>,
    pub tracking_performance: Option<f64>,
}

/// `MessageEndOf` (1.x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EndOfMessage {
    pub message_length: Option<i32>,
    /// `messageChecksum`: `None` when absent, `Some(None)` when present but empty.
    pub checksum: Option<Option<i32>>,
}

/// `FRIMonitoringMessage`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Monitoring {
    pub header: Header,
    pub robot_info: Option<RobotInfo>,
    pub monitor_data: Option<MonitorData>,
    pub connection_info: Option<ConnectionInfo>,
    pub ipo_data: Option<IpoData>,
    /// How many transformations the controller asks a transformation client for (selfcal
    /// provides none).
    pub requested_transformations: u32,
    pub end_of_message: Option<EndOfMessage>,
}

/// `FRICommandMessage` as selfcal sends it: the header and the command data a joint-impedance
/// overlay takes (joint positions, joint torques, or a wrench). I/O, transformations and
/// Cartesian poses are never sent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CommandMessage {
    pub header: Header,
    pub joint_position: Option<[f64; JOINTS]>,
    pub wrench: Option<[f64; 6]>,
    pub joint_torque: Option<[f64; JOINTS]>,
}

// ---- Decoding ----------------------------------------------------------------------------

const VARINT: u8 = 0;
const FIXED64: u8 = 1;
const LENGTH_DELIMITED: u8 = 2;
const FIXED32: u8 = 5;

/// Reads protobuf's wire format from a byte slice.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes }
    }

    fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    fn varint(&mut self) -> Result<u64, DecodeError> {
        let mut value = 0u64;
        for (index, &byte) in self.bytes.iter().enumerate().take(10) {
            value |= u64::from(byte & 0x7f) << (7 * index);
            if byte & 0x80 == 0 {
                self.bytes = &self.bytes[index + 1..];
                return Ok(value);
            }
        }
        if self.bytes.len() < 10 {
            Err(DecodeError::Truncated)
        } else {
            Err(DecodeError::Varint)
        }
    }

    fn take(&mut self, length: usize) -> Result<&'a [u8], DecodeError> {
        if self.bytes.len() < length {
            return Err(DecodeError::Truncated);
        }
        let (head, tail) = self.bytes.split_at(length);
        self.bytes = tail;
        Ok(head)
    }

    fn fixed64(&mut self) -> Result<f64, DecodeError> {
        let bytes = self.take(8)?;
        let mut array = [0u8; 8];
        array.copy_from_slice(bytes);
        Ok(f64::from_le_bytes(array))
    }

    fn length_delimited(&mut self) -> Result<Reader<'a>, DecodeError> {
        let length = self.varint()?;
        let length = usize::try_from(length).map_err(|_| DecodeError::Truncated)?;
        Ok(Reader::new(self.take(length)?))
    }

    /// The next field's number and wire type.
    fn key(&mut self) -> Result<(u32, u8), DecodeError> {
        let key = self.varint()?;
        let field = u32::try_from(key >> 3).map_err(|_| DecodeError::NotProtobuf)?;
        let wire_type = (key & 7) as u8;
        if field == 0 || !matches!(wire_type, VARINT | FIXED64 | LENGTH_DELIMITED | FIXED32) {
            return Err(DecodeError::NotProtobuf);
        }
        Ok((field, wire_type))
    }

    /// Skips a field this decoder does not read (an unknown or unused one).
    fn skip(&mut self, wire_type: u8) -> Result<(), DecodeError> {
        match wire_type {
            VARINT => self.varint().map(drop),
            FIXED64 => self.take(8).map(drop),
            LENGTH_DELIMITED => self.length_delimited().map(drop),
            _ => self.take(4).map(drop),
        }
    }
}

fn expect(field: u32, wire_type: u8, wanted: u8) -> Result<(), DecodeError> {
    if wire_type == wanted {
        Ok(())
    } else {
        Err(DecodeError::WireType { field, wire_type })
    }
}

/// A varint field as the 32-bit value protobuf truncates it to (int32, uint32 and enums alike).
fn varint32(reader: &mut Reader, field: u32, wire_type: u8) -> Result<u32, DecodeError> {
    expect(field, wire_type, VARINT)?;
    Ok(reader.varint()? as u32)
}

fn double(reader: &mut Reader, field: u32, wire_type: u8) -> Result<f64, DecodeError> {
    expect(field, wire_type, FIXED64)?;
    reader.fixed64()
}

/// A submessage field: its bytes, to be merged into what came before (protobuf's rule for a
/// message field that appears twice).
fn submessage<'a>(
    reader: &mut Reader<'a>,
    field: u32,
    wire_type: u8,
) -> Result<Reader<'a>, DecodeError> {
    expect(field, wire_type, LENGTH_DELIMITED)?;
    reader.length_delimited()
}

/// Appends a repeated double, unpacked (one value) or packed (a run of them).
fn repeated_double<const N: usize>(
    reader: &mut Reader,
    field: u32,
    wire_type: u8,
    into: &mut Values<N>,
) -> Result<(), DecodeError> {
    match wire_type {
        FIXED64 => into.push(reader.fixed64()?, field),
        LENGTH_DELIMITED => {
            let mut packed = reader.length_delimited()?;
            if packed.bytes.len() % 8 != 0 {
                return Err(DecodeError::Truncated);
            }
            while !packed.is_empty() {
                into.push(packed.fixed64()?, field)?;
            }
            Ok(())
        }
        _ => Err(DecodeError::WireType { field, wire_type }),
    }
}

/// A `JointValues` or `CartesianVector` submessage, merged into `into`.
fn values<const N: usize>(mut reader: Reader, into: &mut Values<N>) -> Result<(), DecodeError> {
    while !reader.is_empty() {
        match reader.key()? {
            (1, wire_type) => repeated_double(&mut reader, 1, wire_type, into)?,
            (_, wire_type) => reader.skip(wire_type)?,
        }
    }
    Ok(())
}

fn values_field<const N: usize>(
    reader: &mut Reader,
    field: u32,
    wire_type: u8,
    into: &mut Option<Values<N>>,
) -> Result<(), DecodeError> {
    let sub = submessage(reader, field, wire_type)?;
    values(sub, into.get_or_insert_with(Values::default))
}

fn timestamp(mut reader: Reader, into: &mut TimeStamp) -> Result<(), DecodeError> {
    let (mut sec, mut nanosec) = (false, false);
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => {
                into.sec = varint32(&mut reader, 1, w)?;
                sec = true;
            }
            (2, w) => {
                into.nanosec = varint32(&mut reader, 2, w)?;
                nanosec = true;
            }
            (_, w) => reader.skip(w)?,
        }
    }
    if !(sec && nanosec) {
        return Err(DecodeError::Missing("TimeStamp.sec and .nanosec"));
    }
    Ok(())
}

fn timestamp_field(
    reader: &mut Reader,
    field: u32,
    wire_type: u8,
    into: &mut Option<TimeStamp>,
) -> Result<(), DecodeError> {
    let sub = submessage(reader, field, wire_type)?;
    timestamp(sub, into.get_or_insert_with(TimeStamp::default))
}

fn transformation(mut reader: Reader, into: &mut Transformation) -> Result<(), DecodeError> {
    let mut named = false;
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => {
                expect(1, w, LENGTH_DELIMITED)?;
                reader.length_delimited()?;
                named = true;
            }
            (2, w) => repeated_double(&mut reader, 2, w, &mut into.elements)?,
            (3, w) => timestamp_field(&mut reader, 3, w, &mut into.timestamp)?,
            (_, w) => reader.skip(w)?,
        }
    }
    if !named {
        return Err(DecodeError::Missing("Transformation.name"));
    }
    Ok(())
}

fn transformation_field(
    reader: &mut Reader,
    field: u32,
    wire_type: u8,
    into: &mut Option<Transformation>,
) -> Result<(), DecodeError> {
    let sub = submessage(reader, field, wire_type)?;
    transformation(sub, into.get_or_insert_with(Transformation::default))
}

fn redundancy_field(
    reader: &mut Reader,
    field: u32,
    wire_type: u8,
    into: &mut Option<Redundancy>,
) -> Result<(), DecodeError> {
    let mut sub = submessage(reader, field, wire_type)?;
    let redundancy = into.get_or_insert_with(Redundancy::default);
    let (mut strategy, mut value) = (false, false);
    while !sub.is_empty() {
        match sub.key()? {
            (1, w) => {
                redundancy.strategy = varint32(&mut sub, 1, w)? as i32;
                strategy = true;
            }
            (2, w) => {
                redundancy.value = double(&mut sub, 2, w)?;
                value = true;
            }
            (_, w) => sub.skip(w)?,
        }
    }
    if !(strategy && value) {
        return Err(DecodeError::Missing(
            "RedundancyInformation.strategy and .value",
        ));
    }
    Ok(())
}

/// A repeated submessage whose contents selfcal does not use: checked to be one, and counted.
fn counted_submessage(
    reader: &mut Reader,
    field: u32,
    wire_type: u8,
    count: &mut u32,
) -> Result<(), DecodeError> {
    submessage(reader, field, wire_type)?;
    *count = count.saturating_add(1);
    Ok(())
}

fn header(mut reader: Reader, into: &mut Header) -> Result<(), DecodeError> {
    let mut seen = [false; 3];
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => {
                into.message_identifier = varint32(&mut reader, 1, w)?;
                seen[0] = true;
            }
            (2, w) => {
                into.sequence_counter = varint32(&mut reader, 2, w)?;
                seen[1] = true;
            }
            (3, w) => {
                into.reflected_sequence_counter = varint32(&mut reader, 3, w)?;
                seen[2] = true;
            }
            (_, w) => reader.skip(w)?,
        }
    }
    if seen != [true; 3] {
        return Err(DecodeError::Missing(
            "MessageHeader.messageIdentifier, .sequenceCounter and .reflectedSequenceCounter",
        ));
    }
    Ok(())
}

fn robot_info(mut reader: Reader, into: &mut RobotInfo) -> Result<(), DecodeError> {
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => into.number_of_joints = Some(varint32(&mut reader, 1, w)? as i32),
            (2, w) => into.safety_state = Some(varint32(&mut reader, 2, w)? as i32),
            (5, VARINT) => push_drive_state(into, reader.varint()? as i32)?,
            (5, LENGTH_DELIMITED) => {
                let mut packed = reader.length_delimited()?;
                while !packed.is_empty() {
                    push_drive_state(into, packed.varint()? as i32)?;
                }
            }
            (5, wire_type) => {
                return Err(DecodeError::WireType {
                    field: 5,
                    wire_type,
                });
            }
            (6, w) => into.operation_mode = Some(varint32(&mut reader, 6, w)? as i32),
            (7, w) => into.control_mode = Some(varint32(&mut reader, 7, w)? as i32),
            (_, w) => reader.skip(w)?,
        }
    }
    Ok(())
}

fn push_drive_state(into: &mut RobotInfo, state: i32) -> Result<(), DecodeError> {
    if into.drive_state_count == JOINTS {
        return Err(DecodeError::TooManyValues {
            field: 5,
            limit: JOINTS,
        });
    }
    into.drive_state[into.drive_state_count] = state;
    into.drive_state_count += 1;
    Ok(())
}

fn monitor_data(mut reader: Reader, into: &mut MonitorData) -> Result<(), DecodeError> {
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => values_field(&mut reader, 1, w, &mut into.measured_joint_position)?,
            (2, w) => values_field(&mut reader, 2, w, &mut into.measured_torque)?,
            (3, w) => values_field(&mut reader, 3, w, &mut into.commanded_joint_position)?,
            (4, w) => values_field(&mut reader, 4, w, &mut into.commanded_torque)?,
            (5, w) => values_field(&mut reader, 5, w, &mut into.external_torque)?,
            (6, w) => values_field(&mut reader, 6, w, &mut into.external_force)?,
            (8, w) => counted_submessage(&mut reader, 8, w, &mut into.read_io_requests)?,
            (9, w) => transformation_field(&mut reader, 9, w, &mut into.measured_cartesian_pose)?,
            (10, w) => redundancy_field(&mut reader, 10, w, &mut into.measured_redundancy)?,
            (15, w) => timestamp_field(&mut reader, 15, w, &mut into.timestamp)?,
            (_, w) => reader.skip(w)?,
        }
    }
    Ok(())
}

fn connection_info(mut reader: Reader, into: &mut ConnectionInfo) -> Result<(), DecodeError> {
    let (mut session, mut quality) = (false, false);
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => {
                into.session_state = varint32(&mut reader, 1, w)? as i32;
                session = true;
            }
            (2, w) => {
                into.quality = varint32(&mut reader, 2, w)? as i32;
                quality = true;
            }
            (3, w) => into.send_period = Some(varint32(&mut reader, 3, w)?),
            (4, w) => into.receive_multiplier = Some(varint32(&mut reader, 4, w)?),
            (_, w) => reader.skip(w)?,
        }
    }
    if !(session && quality) {
        return Err(DecodeError::Missing(
            "ConnectionInfo.sessionState and .quality",
        ));
    }
    Ok(())
}

fn ipo_data(mut reader: Reader, into: &mut IpoData) -> Result<(), DecodeError> {
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => values_field(&mut reader, 1, w, &mut into.joint_position)?,
            (2, w) => transformation_field(&mut reader, 2, w, &mut into.cartesian_pose)?,
            (3, w) => redundancy_field(&mut reader, 3, w, &mut into.redundancy)?,
            (10, w) => into.client_command_mode = Some(varint32(&mut reader, 10, w)? as i32),
            (11, w) => into.overlay_type = Some(varint32(&mut reader, 11, w)? as i32),
            (12, w) => into.tracking_performance = Some(double(&mut reader, 12, w)?),
            (_, w) => reader.skip(w)?,
        }
    }
    Ok(())
}

fn end_of_message(mut reader: Reader, into: &mut EndOfMessage) -> Result<(), DecodeError> {
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => into.message_length = Some(varint32(&mut reader, 1, w)? as i32),
            (2, w) => {
                let mut sub = submessage(&mut reader, 2, w)?;
                let checksum = into.checksum.get_or_insert(None);
                while !sub.is_empty() {
                    match sub.key()? {
                        (1, w) => *checksum = Some(varint32(&mut sub, 1, w)? as i32),
                        (_, w) => sub.skip(w)?,
                    }
                }
            }
            (_, w) => reader.skip(w)?,
        }
    }
    Ok(())
}

/// The message inside a datagram of `version`: 2.7's frame checked and taken off.
pub fn unframe(datagram: &[u8], version: FriVersion) -> Result<&[u8], DecodeError> {
    if !version.is_framed() {
        return Ok(datagram);
    }
    if datagram.len() < FRAME_OVERHEAD {
        return Err(DecodeError::Truncated);
    }
    let said = u32::from_le_bytes([datagram[0], datagram[1], datagram[2], datagram[3]]) as usize;
    let actual = datagram.len() - FRAME_OVERHEAD;
    if said != actual {
        return Err(DecodeError::FrameLength { said, actual });
    }
    let (message, crc) = datagram[4..].split_at(actual);
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if crc32fast::hash(message) != crc {
        return Err(DecodeError::Checksum);
    }
    Ok(message)
}

/// Decodes a monitoring message (unframed: see [`unframe`]).
pub fn decode_monitoring(bytes: &[u8]) -> Result<Monitoring, DecodeError> {
    let mut reader = Reader::new(bytes);
    let mut message = Monitoring::default();
    let mut has_header = false;
    while !reader.is_empty() {
        match reader.key()? {
            (1, w) => {
                header(submessage(&mut reader, 1, w)?, &mut message.header)?;
                has_header = true;
            }
            (2, w) => robot_info(
                submessage(&mut reader, 2, w)?,
                message.robot_info.get_or_insert_with(RobotInfo::default),
            )?,
            (3, w) => monitor_data(
                submessage(&mut reader, 3, w)?,
                message
                    .monitor_data
                    .get_or_insert_with(MonitorData::default),
            )?,
            (4, w) => connection_info(
                submessage(&mut reader, 4, w)?,
                message
                    .connection_info
                    .get_or_insert_with(ConnectionInfo::default),
            )?,
            (5, w) => ipo_data(
                submessage(&mut reader, 5, w)?,
                message.ipo_data.get_or_insert_with(IpoData::default),
            )?,
            (6, w) => {
                counted_submessage(&mut reader, 6, w, &mut message.requested_transformations)?
            }
            (15, w) => end_of_message(
                submessage(&mut reader, 15, w)?,
                message
                    .end_of_message
                    .get_or_insert_with(EndOfMessage::default),
            )?,
            (_, w) => reader.skip(w)?,
        }
    }
    if !has_header {
        return Err(DecodeError::Missing("FRIMonitoringMessage.header"));
    }
    Ok(message)
}

// ---- Encoding ----------------------------------------------------------------------------

/// Writes protobuf's wire format into a byte slice; the caller has checked the length.
struct Writer<'a> {
    bytes: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn byte(&mut self, byte: u8) {
        self.bytes[self.at] = byte;
        self.at += 1;
    }

    fn varint(&mut self, mut value: u64) {
        while value >= 0x80 {
            self.byte((value as u8) | 0x80);
            value >>= 7;
        }
        self.byte(value as u8);
    }

    fn key(&mut self, field: u32, wire_type: u8) {
        self.varint(u64::from(field) << 3 | u64::from(wire_type));
    }

    fn double(&mut self, value: f64) {
        self.bytes[self.at..self.at + 8].copy_from_slice(&value.to_le_bytes());
        self.at += 8;
    }

    fn u32_le(&mut self, value: u32) {
        self.bytes[self.at..self.at + 4].copy_from_slice(&value.to_le_bytes());
        self.at += 4;
    }

    fn doubles(&mut self, field: u32, values: &[f64]) {
        self.key(field, LENGTH_DELIMITED);
        self.varint(values.len() as u64 * 9);
        for &value in values {
            self.key(1, FIXED64);
            self.double(value);
        }
    }
}

fn varint_len(value: u64) -> usize {
    (64 - (value | 1).leading_zeros() as usize).div_ceil(7)
}

/// Length of a `JointValues`/`CartesianVector` of `count` unpacked values, with its key and
/// length prefix (field numbers here are all below 16: one-byte keys).
fn doubles_len(count: usize) -> usize {
    let body = count * 9;
    1 + varint_len(body as u64) + body
}

fn header_body_len(header: &Header) -> usize {
    3 + varint_len(u64::from(header.message_identifier))
        + varint_len(u64::from(header.sequence_counter))
        + varint_len(u64::from(header.reflected_sequence_counter))
}

impl CommandMessage {
    fn command_data_len(&self) -> usize {
        self.joint_position.map_or(0, |_| doubles_len(JOINTS))
            + self.wrench.map_or(0, |_| doubles_len(6))
            + self.joint_torque.map_or(0, |_| doubles_len(JOINTS))
    }

    fn has_command_data(&self) -> bool {
        self.joint_position.is_some() || self.wrench.is_some() || self.joint_torque.is_some()
    }

    /// The message's length unframed.
    pub fn encoded_len(&self) -> usize {
        let header = header_body_len(&self.header);
        let mut length = 1 + varint_len(header as u64) + header;
        if self.has_command_data() {
            let data = self.command_data_len();
            length += 1 + varint_len(data as u64) + data;
        }
        length
    }
}

/// Encodes `message` into `into` as a datagram of `version` (2.7: framed), in field order as
/// KUKA's client does; returns its length.
pub fn encode_command(
    message: &CommandMessage,
    version: FriVersion,
    into: &mut [u8],
) -> Result<usize, EncodeError> {
    let body = message.encoded_len();
    let framing = if version.is_framed() {
        FRAME_OVERHEAD
    } else {
        0
    };
    let needed = body + framing;
    if needed > into.len() || needed > MAX_DATAGRAM {
        return Err(EncodeError {
            needed,
            available: into.len().min(MAX_DATAGRAM),
        });
    }
    let mut writer = Writer { bytes: into, at: 0 };
    if version.is_framed() {
        writer.u32_le(body as u32);
    }
    let start = writer.at;
    let header = &message.header;
    writer.key(1, LENGTH_DELIMITED);
    writer.varint(header_body_len(header) as u64);
    writer.key(1, VARINT);
    writer.varint(u64::from(header.message_identifier));
    writer.key(2, VARINT);
    writer.varint(u64::from(header.sequence_counter));
    writer.key(3, VARINT);
    writer.varint(u64::from(header.reflected_sequence_counter));
    if message.has_command_data() {
        writer.key(2, LENGTH_DELIMITED);
        writer.varint(message.command_data_len() as u64);
        if let Some(q) = &message.joint_position {
            writer.doubles(1, q);
        }
        if let Some(wrench) = &message.wrench {
            writer.doubles(2, wrench);
        }
        if let Some(tau) = &message.joint_torque {
            writer.doubles(3, tau);
        }
    }
    if version.is_framed() {
        let crc = crc32fast::hash(&writer.bytes[start..writer.at]);
        writer.u32_le(crc);
    }
    Ok(writer.at)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command() -> CommandMessage {
        CommandMessage {
            header: Header {
                message_identifier: COMMAND_MESSAGE_ID,
                sequence_counter: 300,
                reflected_sequence_counter: 1 << 31,
            },
            joint_position: Some([0.1, -0.2, 0.3, -1.4, 0.5, 0.6, -0.7]),
            wrench: None,
            joint_torque: Some([1.0, -2.0, 3.0, 0.0, -0.5, 0.25, 1e-3]),
        }
    }

    /// The bytes KUKA's own FRI client SDK 1.15 writes for [`command`] (its nanopb 0.2.8
    /// encoder, `CommandMessageEncoder`, built from lbr-stack/fri's fri-1.15 branch outside
    /// this repository and run once; docs/REAL_CELL.md, "Versions").
    const KUKA_CLIENT_SDK_1_15_COMMAND: &str = "0a0d0881800d10ac021880808080081282010a3f099a9999999999b93f099a9999999999c9bf09333333333333d33f09666666666666f6bf09000000000000e03f09333333333333e33f09666666666666e6bf1a3f09000000000000f03f0900000000000000c009000000000000084009000000000000000009000000000000e0bf09000000000000d03f09fca9f1d24d62503f";

    #[test]
    fn a_command_is_the_bytes_kukas_client_sdk_writes() {
        let mut bytes = [0u8; MAX_DATAGRAM];
        let n = encode_command(&command(), FriVersion::V1_15, &mut bytes).unwrap();
        let hex: String = bytes[..n].iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, KUKA_CLIENT_SDK_1_15_COMMAND);
    }

    #[test]
    fn varint_lengths_match_the_writer() {
        for value in [
            0u64,
            1,
            127,
            128,
            16_383,
            16_384,
            u64::from(u32::MAX),
            u64::MAX,
        ] {
            let mut bytes = [0u8; 10];
            let mut writer = Writer {
                bytes: &mut bytes,
                at: 0,
            };
            writer.varint(value);
            let written = writer.at;
            assert_eq!(written, varint_len(value), "{value}");
            let mut reader = Reader::new(&bytes[..written]);
            assert_eq!(reader.varint(), Ok(value));
        }
    }

    #[test]
    fn a_frame_carries_its_length_and_checksum() {
        let message = command();
        let mut plain = [0u8; MAX_DATAGRAM];
        let mut framed = [0u8; MAX_DATAGRAM];
        let n = encode_command(&message, FriVersion::V1_15, &mut plain).unwrap();
        let m = encode_command(&message, FriVersion::V2_7, &mut framed).unwrap();
        assert_eq!(n, message.encoded_len());
        assert_eq!(m, n + 8);
        assert_eq!(&framed[4..4 + n], &plain[..n]);
        assert_eq!(unframe(&framed[..m], FriVersion::V2_7), Ok(&plain[..n]));
        framed[10] ^= 0x40;
        assert_eq!(
            unframe(&framed[..m], FriVersion::V2_7),
            Err(DecodeError::Checksum)
        );
        assert_eq!(
            unframe(&framed[..m - 1], FriVersion::V2_7),
            Err(DecodeError::FrameLength {
                said: n,
                actual: n - 1
            })
        );
    }

    #[test]
    fn a_small_buffer_is_an_error() {
        let mut small = [0u8; 16];
        let error = encode_command(&command(), FriVersion::V1_15, &mut small).unwrap_err();
        assert_eq!(error.available, 16);
        assert!(error.needed > 16);
    }

    #[test]
    fn packed_and_unpacked_joint_values_decode_alike() {
        // JointValues{value: [1.5, -2.0]} both ways.
        let mut unpacked = vec![];
        for v in [1.5f64, -2.0] {
            unpacked.push(0x09);
            unpacked.extend_from_slice(&v.to_le_bytes());
        }
        let mut packed = vec![0x0a, 16];
        for v in [1.5f64, -2.0] {
            packed.extend_from_slice(&v.to_le_bytes());
        }
        for body in [unpacked, packed] {
            let mut into = JointValues::default();
            values(Reader::new(&body), &mut into).unwrap();
            assert_eq!(into.as_slice(), &[1.5, -2.0]);
        }
    }

    #[test]
    fn eight_joint_values_are_refused() {
        let mut body = vec![];
        for _ in 0..8 {
            body.push(0x09);
            body.extend_from_slice(&1.0f64.to_le_bytes());
        }
        let mut into = JointValues::default();
        assert_eq!(
            values(Reader::new(&body), &mut into),
            Err(DecodeError::TooManyValues { field: 1, limit: 7 })
        );
    }

    #[test]
    fn a_message_without_its_header_is_refused() {
        assert_eq!(
            decode_monitoring(&[]),
            Err(DecodeError::Missing("FRIMonitoringMessage.header"))
        );
        // A header missing its reflected counter.
        assert!(matches!(
            decode_monitoring(&[0x0a, 0x04, 0x08, 0x01, 0x10, 0x02]),
            Err(DecodeError::Missing(_))
        ));
    }

    #[test]
    fn garbage_never_panics() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        let mut bytes = [0u8; 256];
        for _ in 0..20_000 {
            let length = rng.random_range(0..bytes.len());
            for byte in &mut bytes[..length] {
                *byte = rng.random();
            }
            let _ = decode_monitoring(&bytes[..length]);
            let _ = unframe(&bytes[..length], FriVersion::V2_7);
        }
    }
}
