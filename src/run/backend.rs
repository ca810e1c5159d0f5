//! The robot as the configuration describes it: the simulated cell, and every backend the
//! control loop drives, each built here and nowhere else.

use std::path::Path;
use std::time::Duration;

use super::RunError;
use super::robot_process::RobotProcess;
use crate::config::{BackendConfig, Config, TrackerConfig};
use crate::hal::fri_udp::{FriUdpBackend, LinkStats};
use crate::hal::kuka_fri::KukaFriBackend;
use crate::hal::{Backend, BackendError, Command, RobotState};
use crate::sim::fri_server::Protocol;
use crate::sim::{
    Cell, CouplingState, Scenario, ScenarioError, SimBackend, SimulatedTracker, Simulator,
};
use crate::tracker::grpc::GrpcTracker;
use crate::tracker::{Tracker, TrackerError, TrackerReading};

/// The scenario in `stored` (a resumed campaign's own), else in the file at `path`, else the
/// built-in real cell; and its text, which a new campaign stores.
pub fn scenario_of(
    path: Option<&Path>,
    stored: Option<String>,
) -> Result<(Scenario, String), RunError> {
    if let Some(text) = stored {
        let scenario = Scenario::parse(&text, Path::new("(scenario stored in the campaign)"))?;
        return Ok((scenario, text));
    }
    match path {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
                path: path.to_owned(),
                source,
            })?;
            Ok((Scenario::parse(&text, path)?, text))
        }
        // The built-in cell, stored whole with the campaign: a resumed campaign runs in the
        // cell it began in, whatever a later version's defaults are.
        None => {
            let text = crate::sim::scenario::REAL_CELL_TOML;
            let scenario = Scenario::parse(text, Path::new("(the built-in real cell)"))?;
            Ok((scenario, text.to_owned()))
        }
    }
}

/// The simulated cell of `config` with `scenario`, at the home posture, every draw from `seed`.
pub fn simulator_of(config: &Config, scenario: Scenario, seed: u64) -> Result<Simulator, RunError> {
    let cell = Cell::new(config, &scenario, seed);
    Ok(Simulator::new(
        cell,
        scenario,
        seed,
        config.process.home_joints,
    )?)
}

/// The simulator as a backend: on a virtual clock, or in real time at `speed` robot seconds
/// per wall second.
pub fn sim_backend(simulator: Simulator, realtime: bool, speed: f64) -> SimBackend {
    SimBackend::new(simulator, realtime).with_speed(speed)
}

/// The client of a `selfcal sim-robot` child, on the socket the child was told to answer,
/// speaking the child's protocol (over KUKA's FRI, with `config`'s model for the impedance).
pub fn child_client(robot: &mut RobotProcess, config: &Config) -> Result<AnyBackend, RunError> {
    let socket = robot
        .client_socket
        .take()
        .ok_or_else(|| RunError::Robot("the client socket is gone".into()))?;
    match robot.protocol {
        Protocol::Selfcal => {
            FriUdpBackend::from_socket(socket, robot.robot_address, robot.period_s)
                .map(|backend| AnyBackend::FriUdp(Box::new(backend)))
        }
        Protocol::KukaFri(version) => KukaFriBackend::from_socket(
            socket,
            robot.robot_address,
            version,
            robot.period_s,
            config.robot_model(),
        )
        .map(|backend| AnyBackend::KukaFri(Box::new(backend))),
    }
    .map_err(RunError::Thread)
}

/// Every backend the control loop drives, behind one type (each boxed: the simulator holds
/// several kilobytes of state, the UDP client its datagram buffers).
pub enum AnyBackend {
    Sim(Box<SimBackend>),
    FriUdp(Box<FriUdpBackend>),
    KukaFri(Box<KukaFriBackend>),
}

impl Backend for AnyBackend {
    fn receive(&mut self, deadline: Duration) -> Result<RobotState, BackendError> {
        match self {
            Self::Sim(backend) => backend.receive(deadline),
            Self::FriUdp(backend) => backend.receive(deadline),
            Self::KukaFri(backend) => backend.receive(deadline),
        }
    }

    fn send(&mut self, command: &Command) -> Result<(), BackendError> {
        match self {
            Self::Sim(backend) => backend.send(command),
            Self::FriUdp(backend) => backend.send(command),
            Self::KukaFri(backend) => backend.send(command),
        }
    }

    fn period(&self) -> f64 {
        match self {
            Self::Sim(backend) => backend.period(),
            Self::FriUdp(backend) => backend.period(),
            Self::KukaFri(backend) => backend.period(),
        }
    }
}

impl AnyBackend {
    /// The link's counters (a UDP backend's).
    pub fn link_stats(&self) -> Option<LinkStats> {
        match self {
            Self::Sim(_) => None,
            Self::FriUdp(backend) => Some(backend.stats()),
            Self::KukaFri(backend) => Some(backend.stats()),
        }
    }

    /// One line on the robot at the end of a run: the simulated coupling's state, or the link's
    /// counters.
    pub fn last_word(&self) -> String {
        match self {
            Self::Sim(backend) => match backend.simulator().ground_truth().coupling {
                CouplingState::Free => "the simulated coupling is free".to_owned(),
                CouplingState::Seated { sphere } => format!(
                    "the simulated coupling is still seated on sphere {}",
                    sphere + 1
                ),
            },
            Self::FriUdp(backend) => format!("link at the end: {}", backend.stats()),
            Self::KukaFri(backend) => format!(
                "FRI {} link at the end: {}",
                backend.version().name(),
                backend.stats()
            ),
        }
    }
}

/// The daemon's robot, as `config` names it: the simulated cell in real time (its scenario
/// file, or the built-in real cell), or the FRI-style UDP client bound to its address.
pub fn backend_from_config(config: &Config) -> Result<AnyBackend, RunError> {
    match &config.backend {
        BackendConfig::Sim(sim) => {
            let (scenario, _) = scenario_of(sim.scenario.as_deref(), None)?;
            let simulator = simulator_of(config, scenario, sim.seed)?;
            Ok(AnyBackend::Sim(Box::new(sim_backend(
                simulator, true, sim.speed,
            ))))
        }
        BackendConfig::FriUdp(fri) => FriUdpBackend::bind(
            fri.local_address,
            fri.robot_address,
            f64::from(fri.send_period_ms) * 1e-3,
        )
        .map(|backend| AnyBackend::FriUdp(Box::new(backend)))
        .map_err(|e| RunError::Robot(format!("cannot bind {}: {e}", fri.local_address))),
        BackendConfig::KukaFri(fri) => KukaFriBackend::bind(
            fri.local_address,
            fri.robot_address,
            fri.version,
            f64::from(fri.send_period_ms) * 1e-3,
            config.robot_model(),
        )
        .map(|backend| AnyBackend::KukaFri(Box::new(backend)))
        .map_err(|e| RunError::Robot(format!("cannot bind {}: {e}", fri.local_address))),
    }
}

/// Seeds the simulated tracker's readings (the dry-run's tracker campaign and the daemon's).
pub const TRACKER_READINGS_STREAM: u64 = 0x1a5e_4000_0000_0003;

/// Where the daemon's tracker campaigns measure, as `config.tracker` names it: the simulated
/// cell's tracker (its readings drawn from one stream over the daemon's life) or a bridge,
/// connected to at each campaign's start so a bridge that is down is a clear refusal.
pub enum TrackerSource {
    Simulated(Box<SimulatedTracker>),
    Grpc { address: String, timeout: Duration },
}

impl TrackerSource {
    /// The tracker of `config` beside `backend` (`None`: none configured). The simulated one
    /// taps the simulated backend's cell, so it is made before the loop takes the backend.
    pub fn from_config(
        config: &Config,
        backend: &mut AnyBackend,
    ) -> Result<Option<Self>, RunError> {
        match (&config.tracker, backend) {
            (TrackerConfig::None, _) => Ok(None),
            (TrackerConfig::Simulated, AnyBackend::Sim(sim)) => {
                let seed = config.backend.simulator_seed() ^ TRACKER_READINGS_STREAM;
                let simulator = sim.simulator_mut();
                let spec = simulator.scenario().tracker.clone();
                Ok(Some(Self::Simulated(Box::new(SimulatedTracker::new(
                    simulator.truth_tap(),
                    spec,
                    seed,
                )))))
            }
            (TrackerConfig::Simulated, _) => Err(RunError::Robot(
                "the simulated tracker measures the simulated cell: it needs the sim backend"
                    .into(),
            )),
            (TrackerConfig::Grpc { address, timeout }, _) => Ok(Some(Self::Grpc {
                address: address.clone(),
                timeout: *timeout,
            })),
        }
    }

    /// The tracker for one campaign: the simulated one, or a new connection to the bridge.
    pub fn tracker(&mut self) -> Result<CellTracker<'_>, TrackerError> {
        match self {
            Self::Simulated(tracker) => Ok(CellTracker::Simulated(tracker)),
            Self::Grpc { address, timeout } => GrpcTracker::connect(address, *timeout)
                .map(|client| CellTracker::Grpc(Box::new(client))),
        }
    }

    /// What it is, for the log.
    pub fn describe(&self) -> String {
        match self {
            Self::Simulated(_) => "the simulated cell's laser tracker".to_owned(),
            Self::Grpc { address, .. } => format!("the tracker bridge at {address}"),
        }
    }
}

/// One campaign's tracker ([`TrackerSource::tracker`]).
pub enum CellTracker<'a> {
    Simulated(&'a mut SimulatedTracker),
    Grpc(Box<GrpcTracker>),
}

impl Tracker for CellTracker<'_> {
    fn measure(&mut self, robot_time_s: f64) -> Result<TrackerReading, TrackerError> {
        match self {
            Self::Simulated(tracker) => tracker.measure(robot_time_s),
            Self::Grpc(tracker) => tracker.measure(robot_time_s),
        }
    }
}
