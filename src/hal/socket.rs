//! Waiting on a UDP socket without blocking in a receive: what the FRI-style client, the robot
//! side it talks to and the fault proxy between them share.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use super::BackendError;
use super::fri_udp::LinkStats;

/// Waits up to `deadline` for datagrams on `socket`, handing each (its bytes and sender) to
/// `sort` with the newest kept so far, and keeps what `sort` returns; stops waiting once one is
/// kept, after draining what is already queued, so the newest state wins. `None` when the
/// deadline passed with nothing kept. What both UDP backends receive with.
pub fn receive_newest<T>(
    socket: &UdpSocket,
    buffer: &mut [u8],
    deadline: Duration,
    mut sort: impl FnMut(&[u8], SocketAddr, Option<&T>) -> Option<T>,
) -> Result<Option<T>, BackendError> {
    let until = Instant::now() + deadline;
    let mut newest: Option<T> = None;
    loop {
        loop {
            match socket.recv_from(buffer) {
                Ok((length, from)) => {
                    if let Some(found) = sort(&buffer[..length], from, newest.as_ref()) {
                        newest = Some(found);
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                // ICMP port unreachable from an earlier send shows up here on Linux: the
                // robot side is not listening (yet); keep waiting until the deadline.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(BackendError::Closed(e.to_string())),
            }
        }
        let remaining = until.saturating_duration_since(Instant::now());
        if newest.is_some() || remaining.is_zero() {
            return Ok(newest);
        }
        wait_readable(socket, remaining).map_err(|e| BackendError::Closed(e.to_string()))?;
    }
}

/// Sends one datagram to the robot side, counting it in `stats`. A refused or dropped send
/// costs the robot one answer, which it counts; the next cycle tries again, so it is not an
/// error here.
pub fn send_counted(socket: &UdpSocket, bytes: &[u8], to: SocketAddr, stats: &mut LinkStats) {
    match socket.send_to(bytes, to) {
        Ok(_) => stats.sent += 1,
        Err(_) => stats.send_errors += 1,
    }
}

/// Waits until `socket` has a datagram or `timeout` passes; `true` when one is there.
///
/// `ppoll` with a nanosecond timeout, not the socket's read timeout: Linux rounds socket
/// timeouts up to the scheduler tick (4 ms at 250 Hz), four periods of a 1 kHz link.
pub fn wait_readable(socket: &UdpSocket, timeout: Duration) -> std::io::Result<bool> {
    use rustix::event::{PollFd, PollFlags, Timespec, poll};
    let mut fds = [PollFd::new(socket, PollFlags::IN)];
    let timeout = Timespec {
        tv_sec: timeout.as_secs() as _,
        tv_nsec: timeout.subsec_nanos() as _,
    };
    match poll(&mut fds, Some(&timeout)) {
        Ok(ready) => Ok(ready > 0),
        Err(rustix::io::Errno::INTR) => Ok(false),
        Err(e) => Err(e.into()),
    }
}
