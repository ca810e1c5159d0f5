//! The dry-run's robot in its own process: `selfcal sim-robot` started as a child, talking
//! the FRI-style protocol over loopback, optionally through a fault proxy.

use std::io::{BufRead, BufReader, Read};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};

use super::RunError;
use crate::config::{Config, DEFAULT_CONFIG_NAME};
use crate::hal::fault_proxy::{FaultProxy, Faults, ProxyStats};
use crate::sim::fri_server::Protocol;

/// Cycles missed in a row after which either side gives the link up, in a dry-run over
/// loopback: 50 ms, not libfranka's 20, because the robot side and the daemon share one
/// machine whose scheduler now and then leaves a process waiting 10-30 ms (a shared 2-core VM
/// does); a real cell's robot has its own controller. A 200 ms silence still ends the session.
pub const LOOPBACK_MAX_MISSED: u32 = 50;

/// The line `selfcal sim-robot` prints first: `listening on ADDR period SECONDS`.
pub const LISTENING: &str = "listening on ";
/// The line it prints last, when it stops: `robot side: STATS`.
pub const STOPPED: &str = "robot side: ";

/// A running `sim-robot` child.
pub struct RobotProcess {
    child: Child,
    stdout: BufReader<ChildStdout>,
    /// The socket the client is to use (bound here, so the child can be told its address).
    pub client_socket: Option<UdpSocket>,
    /// Where the client sends: the robot side, or the proxy in front of it.
    pub robot_address: SocketAddr,
    pub period_s: f64,
    /// What the child speaks.
    pub protocol: Protocol,
    proxy: Option<FaultProxy>,
}

fn robot_error(message: impl std::fmt::Display) -> RunError {
    RunError::Robot(message.to_string())
}

impl RobotProcess {
    /// Starts `executable sim-robot` for `config`'s cell with `scenario_text` and `seed`,
    /// speaking `protocol`; its log goes to `folder/sim-robot.log`.
    pub fn start(
        executable: &Path,
        config: &Config,
        scenario_text: &str,
        seed: u64,
        folder: &Path,
        relay: Option<Faults>,
        protocol: Protocol,
    ) -> Result<Self, RunError> {
        let loopback: SocketAddr = ([127, 0, 0, 1], 0).into();
        let client_socket = UdpSocket::bind(loopback).map_err(robot_error)?;
        let client_address = client_socket.local_addr().map_err(robot_error)?;
        let proxy_socket = match relay {
            Some(_) => Some(UdpSocket::bind(loopback).map_err(robot_error)?),
            None => None,
        };
        let peer = match &proxy_socket {
            Some(socket) => socket.local_addr().map_err(robot_error)?,
            None => client_address,
        };
        let mut command = Command::new(executable);
        command
            .arg("sim-robot")
            .arg("--listen")
            .arg(loopback.to_string())
            .arg("--peer")
            .arg(peer.to_string())
            .arg("--seed")
            .arg(seed.to_string())
            .arg("--max-missed")
            .arg(LOOPBACK_MAX_MISSED.to_string())
            .arg("--stop-on-stdin-close");
        if let Protocol::KukaFri(version) = protocol {
            command
                .arg("--protocol")
                .arg("kuka-fri")
                .arg("--fri-version")
                .arg(version.name());
        }
        if config.source != Path::new(DEFAULT_CONFIG_NAME) {
            command.arg("--config").arg(&config.source);
        }
        if !scenario_text.is_empty() {
            let path = folder.join("sim-robot-scenario.toml");
            crate::files::write(&path, scenario_text).map_err(robot_error)?;
            command.arg("--scenario").arg(path);
        }
        let log = crate::files::create(&folder.join("sim-robot.log")).map_err(robot_error)?;
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .spawn()
            .map_err(|e| robot_error(format!("{}: {e}", executable.display())))?;
        let Some(stdout) = child.stdout.take() else {
            let _ = child.kill();
            return Err(robot_error("the robot side's output is not connected"));
        };
        let mut stdout = BufReader::new(stdout);
        let mut line = String::new();
        let read = stdout.read_line(&mut line).map_err(robot_error)?;
        let parsed = line.trim().strip_prefix(LISTENING).and_then(|rest| {
            let mut words = rest.split_whitespace();
            let address: SocketAddr = words.next()?.parse().ok()?;
            let period: f64 = match (words.next(), words.next()) {
                (Some("period"), Some(value)) => value.parse().ok()?,
                _ => return None,
            };
            Some((address, period))
        });
        let Some((robot_side, period_s)) = parsed else {
            let _ = child.kill();
            let _ = child.wait();
            let log = std::fs::read_to_string(folder.join("sim-robot.log")).unwrap_or_default();
            return Err(robot_error(format!(
                "sim-robot did not start ({}): {}",
                if read == 0 { "it exited" } else { line.trim() },
                log.trim()
            )));
        };
        let (robot_address, proxy) = match (proxy_socket, relay) {
            (Some(socket), Some(faults)) => {
                let proxy = FaultProxy::start(socket, client_address, robot_side, faults)
                    .map_err(robot_error)?;
                (proxy.address, Some(proxy))
            }
            _ => (robot_side, None),
        };
        Ok(Self {
            child,
            stdout,
            client_socket: Some(client_socket),
            robot_address,
            period_s,
            protocol,
            proxy,
        })
    }

    /// Stops the robot side (by closing its input) and returns its statistics line and the
    /// proxy's counters.
    pub fn stop(mut self) -> Result<(String, Option<ProxyStats>), RunError> {
        drop(self.child.stdin.take());
        let mut rest = String::new();
        self.stdout.read_to_string(&mut rest).map_err(robot_error)?;
        let status = self.child.wait().map_err(robot_error)?;
        let proxy = self.proxy.take().map(FaultProxy::stop);
        let report = rest
            .lines()
            .find_map(|l| l.strip_prefix(STOPPED))
            .unwrap_or_default()
            .to_owned();
        if !status.success() {
            return Err(robot_error(format!(
                "sim-robot ended with {status}: {rest}"
            )));
        }
        Ok((report, proxy))
    }
}

impl Drop for RobotProcess {
    fn drop(&mut self) {
        // Stopped already, or a failed campaign: never leave a robot running.
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
