//! The robot side of the FRI-style UDP protocol, or of KUKA's FRI itself, served by the
//! simulator (`selfcal sim-robot`).
//!
//! On its own clock, once per send period: step the simulated arm on the command in force, send
//! a monitoring message, and collect answers until the next period. The connection quality is
//! rated over a sliding window of cycles (missed answers, latency, jitter; the rules are in
//! docs/PROTOCOL.md), and the session moves through the FRI states: commanding starts only at
//! GOOD or better, and too many missed answers in a row end it: the arm holds where it is
//! until the client earns commanding back.
//!
//! Speaking KUKA's FRI ([`Protocol::KukaFri`]), it is a Sunrise application running a
//! joint-impedance overlay at zero stiffness in TORQUE client command mode: it starts the
//! overlay (COMMANDING_WAIT) once the session is ready, commands (COMMANDING_ACTIVE) after the
//! client has answered with joint setpoints for a while, steps the arm on the client's joint
//! torques, and, as a real controller, leaves COMMANDING_ACTIVE when the quality falls below
//! GOOD. Its messages are prost's code of proto/kuka_fri.proto (this side may allocate: it is
//! the simulated robot, not the daemon's cycle).

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use prost::Message as _;

use super::Simulator;
use crate::control::stats::Histogram;
use crate::hal::kuka_fri::generated as fri;
use crate::hal::kuka_fri::{FriVersion, messages as fri_messages};
use crate::hal::{Command, CommandMode, ConnectionQuality, RobotState, SafetyState, SessionState};
use crate::model::JointVector;
use crate::wire::{self, Header, MAX_DATAGRAM, Message, Monitoring, Payload};

/// The protocol the robot side speaks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Protocol {
    /// selfcal's own FRI-style protocol ([`crate::wire`]).
    #[default]
    Selfcal,
    /// KUKA's FRI of this version.
    KukaFri(FriVersion),
}

/// The command in force, as the protocol carried it.
#[derive(Clone, Copy, Debug)]
enum Received {
    Selfcal(Command),
    /// An FRI command: its joint setpoint and torques, when it carried them.
    Fri {
        joints: Option<JointVector>,
        torque: Option<JointVector>,
    },
}

impl Received {
    /// Whether the client asks to command: a selfcal command with a mode, an FRI command with
    /// a joint setpoint.
    fn commands(&self) -> bool {
        match self {
            Received::Selfcal(command) => command.mode != CommandMode::None,
            Received::Fri { joints, .. } => joints.is_some(),
        }
    }
}

/// How the robot side runs.
#[derive(Clone, Copy, Debug)]
pub struct ServerSettings {
    pub listen: SocketAddr,
    /// The only address whose datagrams are accepted, and where monitoring goes.
    pub peer: SocketAddr,
    /// Answers missed in a row after which commanding ends (libfranka stops after 20 at 1 kHz).
    pub max_missed_in_a_row: u32,
    /// Cycles the connection quality is rated over.
    pub window: usize,
    /// Answers in a row, at GOOD or better, before commanding starts.
    pub answers_to_command: u32,
    pub protocol: Protocol,
}

impl ServerSettings {
    pub fn new(listen: SocketAddr, peer: SocketAddr) -> Self {
        Self {
            listen,
            peer,
            max_missed_in_a_row: 20,
            window: 100,
            answers_to_command: 10,
            protocol: Protocol::Selfcal,
        }
    }

    /// Serving `protocol`. Over KUKA's FRI commanding ends whenever the quality falls below
    /// GOOD, so the quality is rated over a second (1000 cycles at 1 kHz) rather than 100 ms: a
    /// link that loses 1% of its datagrams each way must not be rated FAIR by a chance burst of
    /// losses in a tenth of a second, as a real controller's would not.
    pub fn with_protocol(mut self, protocol: Protocol) -> Self {
        self.protocol = protocol;
        if let Protocol::KukaFri(_) = protocol {
            self.window = KUKA_FRI_QUALITY_WINDOW;
        }
        self
    }
}

/// Cycles the quality is rated over when serving KUKA's FRI.
pub const KUKA_FRI_QUALITY_WINDOW: usize = 1000;

/// What the robot side saw.
#[derive(Clone, Debug, Default)]
pub struct ServerStats {
    pub cycles: u64,
    pub answered: u64,
    pub missed: u64,
    pub foreign: u64,
    pub corrupt: u64,
    pub malformed: u64,
    /// Commands no newer than the one in force (duplicates, reorderings).
    pub stale: u64,
    /// Times commanding ended (missed answers or quality).
    pub dropouts: u64,
    /// Session state changes.
    pub transitions: u64,
    /// Cycles that started more than a period late (the host did not schedule the server).
    pub overruns: u64,
    /// Cycles spent at each quality, POOR to EXCELLENT.
    pub quality_cycles: [u64; 4],
    /// Monitoring sent to answer received.
    pub latency: Histogram,
}

impl std::fmt::Display for ServerStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [poor, fair, good, excellent] = self.quality_cycles;
        write!(
            f,
            "cycles {} answered {} missed {} foreign {} corrupt {} malformed {} stale {} dropouts {} transitions {} overruns {}; quality poor {poor} fair {fair} good {good} excellent {excellent}; latency {}",
            self.cycles,
            self.answered,
            self.missed,
            self.foreign,
            self.corrupt,
            self.malformed,
            self.stale,
            self.dropouts,
            self.transitions,
            self.overruns,
            self.latency
        )
    }
}

/// The sliding window the quality is rated over.
#[derive(Clone, Debug)]
struct QualityWindow {
    /// Per cycle: the answer's latency [s], or `None` when it was missed.
    cycles: Vec<Option<f64>>,
    next: usize,
    filled: usize,
    /// Scratch for the percentiles, allocated once.
    sorted: Vec<f64>,
}

impl QualityWindow {
    fn new(size: usize) -> Self {
        Self {
            cycles: vec![None; size.max(1)],
            next: 0,
            filled: 0,
            sorted: Vec::with_capacity(size.max(1)),
        }
    }

    fn push(&mut self, latency: Option<f64>) {
        self.cycles[self.next] = latency;
        self.next = (self.next + 1) % self.cycles.len();
        self.filled = (self.filled + 1).min(self.cycles.len());
    }

    /// The quality over the window: the worst of three ratings, each against the period:
    /// missed answers (EXCELLENT to 2%, GOOD to 15%, FAIR to 30%), the median latency (to
    /// 0.2, 0.5, 1 period) and the jitter, the spread between the 10th and 90th percentile
    /// latencies (to 0.2, 0.5, 1 period). Percentiles, not mean and standard deviation: one
    /// late answer in a window must not cost the session. POOR until a fifth of the window has
    /// been seen.
    fn rate(&mut self, period_s: f64) -> ConnectionQuality {
        if self.filled < self.cycles.len().div_ceil(5) {
            return ConnectionQuality::Poor;
        }
        self.sorted.clear();
        self.sorted
            .extend(self.cycles[..self.filled].iter().flatten().copied());
        let missed = 1.0 - self.sorted.len() as f64 / self.filled as f64;
        let by_missed = rating(missed, [0.02, 0.15, 0.30]);
        if self.sorted.is_empty() {
            return ConnectionQuality::Poor;
        }
        self.sorted.sort_by(f64::total_cmp);
        let percentile =
            |q: f64| self.sorted[((self.sorted.len() - 1) as f64 * q).round() as usize];
        let median = percentile(0.5);
        let jitter = percentile(0.9) - percentile(0.1);
        let by_latency = rating(median / period_s, [0.2, 0.5, 1.0]);
        let by_jitter = rating(jitter / period_s, [0.2, 0.5, 1.0]);
        by_missed.min(by_latency).min(by_jitter)
    }
}

/// EXCELLENT up to `limits[0]`, GOOD up to `limits[1]`, FAIR up to `limits[2]`, else POOR.
fn rating(value: f64, limits: [f64; 3]) -> ConnectionQuality {
    if value <= limits[0] {
        ConnectionQuality::Excellent
    } else if value <= limits[1] {
        ConnectionQuality::Good
    } else if value <= limits[2] {
        ConnectionQuality::Fair
    } else {
        ConnectionQuality::Poor
    }
}

/// The simulated robot behind a UDP socket.
pub struct FriServer {
    socket: UdpSocket,
    settings: ServerSettings,
    simulator: Simulator,
    period: Duration,
    clock: Instant,
    session: SessionState,
    window: QualityWindow,
    quality: ConnectionQuality,
    sequence: u32,
    /// The newest command received and its counter.
    command: Option<(u32, Received)>,
    missed_in_a_row: u32,
    answered_in_a_row: u32,
    stats: ServerStats,
    receive_buffer: [u8; MAX_DATAGRAM],
    send_buffer: [u8; MAX_DATAGRAM],
}

impl FriServer {
    /// Binds the listening socket; the send period is the simulator's step.
    pub fn bind(settings: ServerSettings, simulator: Simulator) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(settings.listen)?;
        // Never blocking in a receive: waits are `ppoll`'s, precise to microseconds.
        socket.set_nonblocking(true)?;
        let period = Duration::from_secs_f64(simulator.cell().step_s);
        Ok(Self {
            socket,
            window: QualityWindow::new(settings.window),
            settings,
            simulator,
            period,
            clock: Instant::now(),
            session: SessionState::Idle,
            quality: ConnectionQuality::Poor,
            sequence: 0,
            command: None,
            missed_in_a_row: 0,
            answered_in_a_row: 0,
            stats: ServerStats::default(),
            receive_buffer: [0; MAX_DATAGRAM],
            send_buffer: [0; MAX_DATAGRAM],
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn stats(&self) -> &ServerStats {
        &self.stats
    }

    pub fn simulator(&self) -> &Simulator {
        &self.simulator
    }

    pub fn session(&self) -> SessionState {
        self.session
    }

    /// Serves until `stop` is set.
    pub fn serve(&mut self, stop: &AtomicBool) -> std::io::Result<()> {
        self.session = SessionState::MonitoringWait;
        let mut next = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let sent_at = self.send_monitoring()?;
            next += self.period;
            // Each answer gets at least half a period, even when this side started its cycle
            // late (the host did not schedule it): its own lateness is not the client's miss.
            let latency = self.collect_answers(next.max(sent_at + self.period / 2), sent_at)?;
            self.end_cycle(latency);
            let now = Instant::now();
            if now > next + self.period {
                self.stats.overruns += 1;
                next = now;
            }
        }
        Ok(())
    }

    /// Steps the arm on the command in force and sends its state.
    fn send_monitoring(&mut self) -> std::io::Result<Instant> {
        let mut torque = None;
        match (self.session, self.command) {
            (SessionState::CommandingActive, Some((_, Received::Selfcal(command)))) => {
                self.simulator.step(&command)
            }
            (
                SessionState::CommandingActive,
                Some((
                    _,
                    Received::Fri {
                        joints: Some(joints),
                        torque: Some(client_torque),
                    },
                )),
            ) => {
                torque = Some(client_torque);
                self.simulator.step_torque(&joints, &client_torque)
            }
            // Not commanding: the arm holds where it is.
            _ => self.simulator.step(&Command::default()),
        }
        let mut state = *self.simulator.state();
        state.session = self.session;
        state.quality = self.quality;
        self.sequence = self.sequence.wrapping_add(1);
        let reflected = self.command.map_or(0, |(s, _)| s);
        let length = match self.settings.protocol {
            Protocol::Selfcal => {
                let message = Message {
                    header: Header::new(self.sequence, reflected, self.clock.elapsed()),
                    payload: Payload::Monitoring(Monitoring::of(&state)),
                };
                wire::encode(&message, &mut self.send_buffer)
                    .map_err(|e| std::io::Error::other(e.to_string()))?
            }
            Protocol::KukaFri(version) => {
                let message = fri_monitoring(
                    &state,
                    self.sequence,
                    reflected,
                    torque.unwrap_or_default(),
                    version,
                    self.period,
                );
                frame(&message.encode_to_vec(), version, &mut self.send_buffer)?
            }
        };
        let sent_at = Instant::now();
        match self
            .socket
            .send_to(&self.send_buffer[..length], self.settings.peer)
        {
            Ok(_) => {}
            // Nobody listening yet (ICMP refused) is a missed answer, not a failure.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => {}
            Err(e) => return Err(e),
        }
        self.stats.cycles += 1;
        Ok(sent_at)
    }

    /// Receives until `until`; returns the latency of this cycle's answer, if one came.
    fn collect_answers(
        &mut self,
        until: Instant,
        sent_at: Instant,
    ) -> std::io::Result<Option<f64>> {
        let mut latency = None;
        loop {
            let remaining = until.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Ok(latency);
            }
            let (length, from) = match self.socket.recv_from(&mut self.receive_buffer) {
                Ok(received) => received,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    crate::hal::socket::wait_readable(&self.socket, remaining)?;
                    continue;
                }
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(e),
            };
            if from != self.settings.peer {
                self.stats.foreign += 1;
                continue;
            }
            let (sequence, reflected, command) = match self.decode(length) {
                Ok(decoded) => decoded,
                Err(Reject::Corrupt) => {
                    self.stats.corrupt += 1;
                    continue;
                }
                Err(Reject::Malformed) => {
                    self.stats.malformed += 1;
                    continue;
                }
            };
            if self
                .command
                .is_some_and(|(current, _)| (sequence.wrapping_sub(current) as i32) <= 0)
            {
                self.stats.stale += 1;
                continue;
            }
            self.command = Some((sequence, command));
            if reflected == self.sequence && latency.is_none() {
                let elapsed = sent_at.elapsed().as_secs_f64();
                self.stats.latency.record(elapsed);
                latency = Some(elapsed);
            }
        }
    }

    /// A command datagram's counter, the counter it reflects, and its command.
    fn decode(&self, length: usize) -> Result<(u32, u32, Received), Reject> {
        let bytes = &self.receive_buffer[..length];
        match self.settings.protocol {
            Protocol::Selfcal => {
                let message = wire::decode(bytes).map_err(|e| match e {
                    wire::DecodeError::Checksum => Reject::Corrupt,
                    _ => Reject::Malformed,
                })?;
                let Payload::Command(command) = message.payload else {
                    return Err(Reject::Malformed);
                };
                Ok((
                    message.header.sequence,
                    message.header.reflected,
                    Received::Selfcal(command.command()),
                ))
            }
            Protocol::KukaFri(version) => {
                let body = fri_messages::unframe(bytes, version).map_err(|e| match e {
                    fri_messages::DecodeError::Checksum
                    | fri_messages::DecodeError::FrameLength { .. } => Reject::Corrupt,
                    _ => Reject::Malformed,
                })?;
                let message =
                    fri::FriCommandMessage::decode(body).map_err(|_| Reject::Malformed)?;
                if message.header.message_identifier != fri_messages::COMMAND_MESSAGE_ID {
                    return Err(Reject::Malformed);
                }
                let joints_of = |values: &Option<fri::JointValues>| -> Result<_, Reject> {
                    match values {
                        None => Ok(None),
                        Some(values) if values.value.len() == fri_messages::JOINTS => {
                            Ok(Some(JointVector::from_column_slice(&values.value)))
                        }
                        Some(_) => Err(Reject::Malformed),
                    }
                };
                let (joints, torque) = match &message.command_data {
                    Some(data) => (
                        joints_of(&data.joint_position)?,
                        joints_of(&data.joint_torque)?,
                    ),
                    None => (None, None),
                };
                Ok((
                    message.header.sequence_counter,
                    message.header.reflected_sequence_counter,
                    Received::Fri { joints, torque },
                ))
            }
        }
    }

    /// Rates the link and moves the session.
    fn end_cycle(&mut self, latency: Option<f64>) {
        self.window.push(latency);
        if latency.is_some() {
            self.stats.answered += 1;
            self.missed_in_a_row = 0;
            self.answered_in_a_row += 1;
        } else {
            self.stats.missed += 1;
            self.missed_in_a_row += 1;
            self.answered_in_a_row = 0;
        }
        self.quality = self.window.rate(self.period.as_secs_f64());
        self.stats.quality_cycles[self.quality as usize] += 1;
        let good = self.quality >= ConnectionQuality::Good;
        let fri = matches!(self.settings.protocol, Protocol::KukaFri(_));
        // A Sunrise application starts its FRI overlay as soon as the session is ready; over
        // selfcal's protocol the client asks by commanding.
        let wants_command =
            latency.is_some() && (fri || self.command.is_some_and(|(_, c)| c.commands()));
        let commands = self.command.is_some_and(|(_, c)| c.commands());
        use SessionState::*;
        let before = self.session;
        self.session = match self.session {
            Idle => MonitoringWait,
            MonitoringWait if good => MonitoringReady,
            MonitoringReady if self.quality < ConnectionQuality::Fair => MonitoringWait,
            MonitoringReady if wants_command && good => CommandingWait,
            // Commanding starts at GOOD; once active it ends on missed answers in a row, the
            // measure of a link the arm cannot be steered over. The quality's dips (a host
            // that schedules late, a lossy link) cost samples, not the session.
            CommandingWait if !good => MonitoringReady,
            CommandingWait | CommandingActive
                if self.missed_in_a_row > self.settings.max_missed_in_a_row =>
            {
                if self.session == CommandingActive {
                    self.stats.dropouts += 1;
                }
                MonitoringReady
            }
            // KUKA's controller leaves commanding below GOOD.
            CommandingActive if fri && !good => {
                self.stats.dropouts += 1;
                MonitoringReady
            }
            CommandingWait
                if self.answered_in_a_row >= self.settings.answers_to_command && commands =>
            {
                CommandingActive
            }
            other => other,
        };
        if before != self.session {
            self.stats.transitions += 1;
        }
    }
}

/// Why a command datagram was dropped.
enum Reject {
    Corrupt,
    Malformed,
}

/// An FRI monitoring message of `state`, as a Sunrise controller running a joint-impedance
/// overlay in TORQUE mode fills it (every field KUKA's LBR client reads, and those of
/// `version`).
fn fri_monitoring(
    state: &RobotState,
    sequence: u32,
    reflected: u32,
    commanded_torque: JointVector,
    version: FriVersion,
    period: Duration,
) -> fri::FriMonitoringMessage {
    let values = |v: &JointVector| {
        Some(fri::JointValues {
            value: v.as_slice().to_vec(),
        })
    };
    let commanding = matches!(
        state.session,
        SessionState::CommandingWait | SessionState::CommandingActive
    );
    let stamp = Duration::from_secs_f64(state.time.max(0.0));
    let v1 = version == FriVersion::V1_15;
    fri::FriMonitoringMessage {
        header: fri::MessageHeader {
            message_identifier: fri_messages::MONITORING_MESSAGE_ID,
            sequence_counter: sequence,
            reflected_sequence_counter: reflected,
        },
        robot_info: Some(fri::RobotInfo {
            number_of_joints: Some(fri_messages::JOINTS as i32),
            safety_state: Some(match state.safety {
                SafetyState::Normal => fri::SafetyState::NormalOperation as i32,
                SafetyState::ProtectiveStop => fri::SafetyState::SafetyStopLevel1 as i32,
            }),
            drive_state: vec![fri::DriveState::Active as i32; fri_messages::JOINTS],
            operation_mode: Some(fri::OperationMode::AutomaticMode as i32),
            control_mode: Some(fri::ControlMode::JointImpedanceControlmode as i32),
        }),
        monitor_data: Some(fri::MessageMonitorData {
            measured_joint_position: values(&state.measured_joints),
            measured_torque: values(&state.measured_torque),
            commanded_joint_position: if v1 {
                values(&state.commanded_joints)
            } else {
                None
            },
            commanded_torque: values(&commanded_torque),
            external_torque: values(&state.external_torque),
            external_force: (version == FriVersion::V2_7).then(|| fri::CartesianVector {
                element: state
                    .external_force
                    .iter()
                    .chain(state.external_moment.iter())
                    .copied()
                    .collect(),
            }),
            read_io_request: Vec::new(),
            measured_cartesian_pose: None,
            measured_redundancy_information: None,
            timestamp: Some(fri::TimeStamp {
                sec: stamp.as_secs() as u32,
                nanosec: stamp.subsec_nanos(),
            }),
        }),
        connection_info: Some(fri::ConnectionInfo {
            session_state: state.session as i32,
            quality: state.quality as i32,
            send_period: Some(period.as_millis().max(1) as u32),
            receive_multiplier: Some(1),
        }),
        ipo_data: commanding.then(|| fri::MessageIpoData {
            joint_position: values(&state.commanded_joints),
            cartesian_pose: None,
            redundancy_information: None,
            client_command_mode: Some(fri::ClientCommandMode::Torque as i32),
            overlay_type: Some(fri::OverlayType::Joint as i32),
            tracking_performance: Some(1.0),
        }),
        requested_transformations: Vec::new(),
        end_of_message_data: None,
    }
}

/// `message` into `into` as a datagram of `version` (2.7: framed); its length.
fn frame(message: &[u8], version: FriVersion, into: &mut [u8]) -> std::io::Result<usize> {
    let overhead = if version.is_framed() { 8 } else { 0 };
    let length = message.len() + overhead;
    if length > into.len() {
        return Err(std::io::Error::other(format!(
            "an FRI monitoring message of {length} bytes does not fit a datagram"
        )));
    }
    if version.is_framed() {
        into[..4].copy_from_slice(&(message.len() as u32).to_le_bytes());
        into[4..4 + message.len()].copy_from_slice(message);
        into[4 + message.len()..length].copy_from_slice(&crc32fast::hash(message).to_le_bytes());
    } else {
        into[..length].copy_from_slice(message);
    }
    Ok(length)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quality_follows_missed_answers_and_latency() {
        let period = 1e-3;
        let mut window = QualityWindow::new(100);
        assert_eq!(window.rate(period), ConnectionQuality::Poor);
        for _ in 0..100 {
            window.push(Some(50e-6));
        }
        assert_eq!(window.rate(period), ConnectionQuality::Excellent);
        for i in 0..100 {
            window.push(if i % 10 == 0 { None } else { Some(50e-6) });
        }
        assert_eq!(window.rate(period), ConnectionQuality::Good);
        for i in 0..100 {
            window.push(if i % 4 == 0 { None } else { Some(50e-6) });
        }
        assert_eq!(window.rate(period), ConnectionQuality::Fair);
        for _ in 0..100 {
            window.push(Some(0.8e-3));
        }
        assert_eq!(window.rate(period), ConnectionQuality::Fair);
        // One answer 20 ms late among prompt ones costs nothing.
        for i in 0..100 {
            window.push(Some(if i == 50 { 20e-3 } else { 60e-6 }));
        }
        assert_eq!(window.rate(period), ConnectionQuality::Excellent);
        for _ in 0..100 {
            window.push(None);
        }
        assert_eq!(window.rate(period), ConnectionQuality::Poor);
    }
}
