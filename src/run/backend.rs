//! The robot as the configuration describes it: the simulated cell, and every backend the
//! control loop drives, each built here and nowhere else.

use std::path::Path;
use std::time::Duration;

use super::RunError;
use super::robot_process::RobotProcess;
use crate::config::{BackendConfig, Config};
use crate::hal::fri_udp::{FriUdpBackend, LinkStats};
use crate::hal::kuka_fri::KukaFriBackend;
use crate::hal::{Backend, BackendError, Command, RobotState};
use crate::sim::fri_server::Protocol;
use crate::sim::{Cell, CouplingState, Scenario, ScenarioError, SimBackend, Simulator};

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
