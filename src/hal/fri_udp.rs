//! The FRI-style UDP backend: the client side of [`crate::wire`]'s protocol.
//!
//! The robot side sends a monitoring message every send period; this backend blocks for it
//! (up to the loop's deadline), drains whatever else has arrived so the newest state wins, and
//! answers with one command at once. Datagrams from anyone but the configured robot address
//! are dropped and counted, as are corrupted, malformed, stale and duplicated ones. Nothing
//! here allocates once the socket is open: both buffers are fixed arrays.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use super::{Backend, BackendError, Command, RobotState, socket};
use crate::wire::{self, CommandMessage, Header, MAX_DATAGRAM, Message, Monitoring, Payload};

/// What the link saw, for the operator and the tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Monitoring messages accepted (the newest of each receive).
    pub accepted: u64,
    /// Valid monitoring messages passed over because a newer one arrived in the same receive.
    pub superseded: u64,
    /// Messages no newer than the last accepted one (duplicates, late reorderings).
    pub stale: u64,
    /// Datagrams from an address other than the robot's.
    pub foreign: u64,
    /// Datagrams whose checksum failed.
    pub corrupt: u64,
    /// Datagrams that were not a valid message of this protocol version.
    pub malformed: u64,
    /// Receives that ended at the deadline with nothing new.
    pub timeouts: u64,
    /// Commands sent, and sends the operating system refused.
    pub sent: u64,
    pub send_errors: u64,
    /// Times the robot side was silent long enough to be taken for a new session on its return
    /// (a restarted robot side counts from 1 again).
    pub new_sessions: u64,
}

impl std::fmt::Display for LinkStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} states accepted, {} superseded, {} stale, {} from strangers, {} corrupt, \
             {} malformed, {} receive timeouts; {} commands sent, {} refused by the OS; \
             {} new sessions",
            self.accepted,
            self.superseded,
            self.stale,
            self.foreign,
            self.corrupt,
            self.malformed,
            self.timeouts,
            self.sent,
            self.send_errors,
            self.new_sessions
        )
    }
}

/// Receives in a row with nothing new (100 ms at 1 kHz with the loop's 2-period deadline)
/// after which the next state is accepted whatever its sequence number: a robot side that
/// restarted counts from 1 again, and "newer than the last accepted" would otherwise refuse
/// it for as long as the old session had run. No datagram of the old session survives that
/// long in a queue, so nothing stale gets through.
const NEW_SESSION_AFTER_SILENT_RECEIVES: u32 = 50;

/// The client's socket and counters.
pub struct FriUdpBackend {
    socket: UdpSocket,
    robot: SocketAddr,
    period_s: f64,
    clock: Instant,
    receive_buffer: [u8; MAX_DATAGRAM],
    send_buffer: [u8; MAX_DATAGRAM],
    sequence: u32,
    /// The robot's counter of the last accepted monitoring message.
    last_accepted: Option<u32>,
    /// Receives in a row that ended with nothing new.
    silent_receives: u32,
    stats: LinkStats,
}

/// Whether counter `a` is after `b`, across the 32-bit wrap.
pub(super) fn is_newer(a: u32, b: u32) -> bool {
    (a.wrapping_sub(b) as i32) > 0
}

impl FriUdpBackend {
    /// Binds `local` and talks to the robot side at `robot`, whose send period is `period_s`.
    pub fn bind(local: SocketAddr, robot: SocketAddr, period_s: f64) -> std::io::Result<Self> {
        Self::from_socket(UdpSocket::bind(local)?, robot, period_s)
    }

    /// The backend on an already bound socket.
    pub fn from_socket(
        socket: UdpSocket,
        robot: SocketAddr,
        period_s: f64,
    ) -> std::io::Result<Self> {
        // Never blocking in a receive: waits are `ppoll`'s (see `wait_readable`).
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            robot,
            period_s,
            clock: Instant::now(),
            receive_buffer: [0; MAX_DATAGRAM],
            send_buffer: [0; MAX_DATAGRAM],
            sequence: 0,
            last_accepted: None,
            silent_receives: 0,
            stats: LinkStats::default(),
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn stats(&self) -> LinkStats {
        self.stats
    }
}

/// Sorts one datagram from `from`: the monitoring message it carries when it is valid, from
/// `robot` and newer than anything accepted (`last_accepted`) or kept so far (`newest`); every
/// refusal counted in `stats`.
fn sort(
    stats: &mut LinkStats,
    robot: SocketAddr,
    last_accepted: Option<u32>,
    bytes: &[u8],
    from: SocketAddr,
    newest: Option<&(u32, Monitoring)>,
) -> Option<(u32, Monitoring)> {
    if from != robot {
        stats.foreign += 1;
        return None;
    }
    let message = match wire::decode(bytes) {
        Ok(message) => message,
        Err(wire::DecodeError::Checksum) => {
            stats.corrupt += 1;
            return None;
        }
        Err(_) => {
            stats.malformed += 1;
            return None;
        }
    };
    let Payload::Monitoring(monitoring) = message.payload else {
        stats.malformed += 1;
        return None;
    };
    let sequence = message.header.sequence;
    let floor = newest.map(|(s, _)| *s).or(last_accepted);
    if floor.is_some_and(|floor| !is_newer(sequence, floor)) {
        stats.stale += 1;
        return None;
    }
    if newest.is_some() {
        stats.superseded += 1;
    }
    Some((sequence, monitoring))
}

impl Backend for FriUdpBackend {
    fn receive(&mut self, deadline: Duration) -> Result<RobotState, BackendError> {
        let (stats, robot, last_accepted) = (&mut self.stats, self.robot, self.last_accepted);
        let newest = socket::receive_newest(
            &self.socket,
            &mut self.receive_buffer,
            deadline,
            |bytes, from, newest| sort(stats, robot, last_accepted, bytes, from, newest),
        )?;
        let Some((sequence, monitoring)) = newest else {
            self.stats.timeouts += 1;
            self.silent_receives = self.silent_receives.saturating_add(1);
            if self.silent_receives == NEW_SESSION_AFTER_SILENT_RECEIVES
                && self.last_accepted.take().is_some()
            {
                self.stats.new_sessions += 1;
            }
            return Err(BackendError::Timeout(deadline));
        };
        self.silent_receives = 0;
        self.stats.accepted += 1;
        self.last_accepted = Some(sequence);
        Ok(monitoring.state(u64::from(sequence)))
    }

    fn send(&mut self, command: &Command) -> Result<(), BackendError> {
        self.sequence = self.sequence.wrapping_add(1);
        let message = Message {
            header: Header::new(
                self.sequence,
                self.last_accepted.unwrap_or(0),
                self.clock.elapsed(),
            ),
            payload: Payload::Command(CommandMessage::of(command)),
        };
        let length = wire::encode(&message, &mut self.send_buffer)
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
    fn counters_compare_across_the_wrap() {
        assert!(is_newer(5, 4));
        assert!(!is_newer(4, 4));
        assert!(!is_newer(3, 4));
        assert!(is_newer(2, u32::MAX - 1));
        assert!(!is_newer(u32::MAX - 1, 2));
    }
}
