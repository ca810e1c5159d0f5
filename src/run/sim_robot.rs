//! `selfcal sim-robot`: the simulated cell served over the FRI-style protocol, the robot side
//! a dry-run over UDP (or a test, or a fault proxy) talks to.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::{RunError, scenario_of, simulator_of};
use crate::config::Config;
use crate::sim::fri_server::{FriServer, Protocol, ServerSettings};

/// What to serve, and to whom.
#[derive(Clone, Debug)]
pub struct SimRobotOptions {
    pub config: Config,
    /// The scenario file; `None` is the built-in real cell.
    pub scenario: Option<PathBuf>,
    /// `None`: the configuration's simulator seed (1 for a configuration of a real robot).
    pub seed: Option<u64>,
    pub listen: SocketAddr,
    /// The only client whose datagrams are accepted.
    pub peer: SocketAddr,
    /// Answers missed in a row after which commanding ends.
    pub max_missed: u32,
    pub protocol: Protocol,
}

/// The robot side, bound and ready to [`FriServer::serve`].
pub fn bind(options: &SimRobotOptions) -> Result<FriServer, RunError> {
    let (scenario, _) = scenario_of(options.scenario.as_deref(), None)?;
    let seed = options
        .seed
        .unwrap_or(options.config.backend.simulator_seed());
    let simulator = simulator_of(&options.config, scenario, seed)?;
    let mut settings =
        ServerSettings::new(options.listen, options.peer).with_protocol(options.protocol);
    settings.max_missed_in_a_row = options.max_missed;
    FriServer::bind(settings, simulator).map_err(|source| RunError::Listen {
        address: options.listen,
        source,
    })
}

/// Sets `stop` once standard input closes: a parent that owns this process ends it by
/// closing the pipe, or by dying.
pub fn stop_when_stdin_closes(stop: Arc<AtomicBool>) {
    std::thread::spawn(move || {
        let mut sink = Vec::new();
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
        stop.store(true, Ordering::Relaxed);
    });
}
