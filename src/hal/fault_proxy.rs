//! A loopback UDP relay that misbehaves on purpose: it forwards datagrams between a client and
//! a robot side and drops, delays, duplicates, reorders and corrupts them at set rates, and can
//! go silent for a time. The tests put it between the FRI-style backend and `selfcal sim-robot`.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};

use crate::wire::MAX_DATAGRAM;

/// What the relay does to each datagram, independently per direction.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Faults {
    /// Probability that a datagram is dropped.
    pub loss: f64,
    /// Probability that a datagram is sent twice.
    pub duplicate: f64,
    /// Probability that a datagram is held back and sent after the next one.
    pub reorder: f64,
    /// Probability that one byte of a datagram is flipped.
    pub corrupt: f64,
    /// Probability that a datagram is delayed, and by how long [ms].
    pub delay: f64,
    pub delay_ms: f64,
    /// Everything is dropped in each `(start_s, duration_s)` window (from the relay's start).
    pub silences: Vec<(f64, f64)>,
    /// Every this many datagrams to the client, a copy also goes to it from another address
    /// (a stranger on the network), which the client must drop.
    pub foreign_every: Option<u64>,
    pub seed: u64,
}

/// What the relay did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProxyStats {
    pub forwarded: u64,
    pub dropped: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub corrupted: u64,
    pub delayed: u64,
    pub silenced: u64,
    /// Datagrams from neither end.
    pub strangers: u64,
    /// Copies sent to the client from the stranger's address.
    pub foreign_sent: u64,
}

/// A running relay.
pub struct FaultProxy {
    pub address: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<ProxyStats>,
}

impl FaultProxy {
    /// Relays on `socket` (both ends send to its address) between `client` and `robot`.
    pub fn start(
        socket: UdpSocket,
        client: SocketAddr,
        robot: SocketAddr,
        faults: Faults,
    ) -> std::io::Result<Self> {
        let address = socket.local_addr()?;
        socket.set_nonblocking(true)?;
        let stranger = UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0)))?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("fault-proxy".into())
            .spawn(move || relay(&socket, &stranger, client, robot, &faults, &flag))?;
        Ok(Self {
            address,
            stop,
            thread,
        })
    }

    pub fn stop(self) -> ProxyStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap_or_default()
    }
}

fn relay(
    socket: &UdpSocket,
    stranger: &UdpSocket,
    client: SocketAddr,
    robot: SocketAddr,
    faults: &Faults,
    stop: &AtomicBool,
) -> ProxyStats {
    let mut rng = SmallRng::seed_from_u64(faults.seed);
    let mut stats = ProxyStats::default();
    let mut buffer = [0u8; MAX_DATAGRAM];
    // One held-back datagram per direction (to the robot, to the client).
    let mut held: [Option<Vec<u8>>; 2] = [None, None];
    // Delayed datagrams and when they are due.
    let mut late: Vec<(Instant, SocketAddr, Vec<u8>)> = Vec::new();
    let started = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        late.retain(|(due, to, datagram)| {
            if *due > now {
                return true;
            }
            if socket.send_to(datagram, *to).is_ok() {
                stats.forwarded += 1;
            }
            false
        });
        let (length, from) = match socket.recv_from(&mut buffer) {
            Ok(received) => received,
            Err(_) => {
                let next_due = late.iter().map(|(due, _, _)| *due).min();
                let wait = next_due
                    .map_or(Duration::from_millis(1), |due| {
                        due.saturating_duration_since(now)
                    })
                    .min(Duration::from_millis(1));
                let _ = super::socket::wait_readable(socket, wait);
                continue;
            }
        };
        let (direction, to) = if from == client {
            (0, robot)
        } else if from == robot {
            (1, client)
        } else {
            stats.strangers += 1;
            continue;
        };
        let now = started.elapsed().as_secs_f64();
        if faults
            .silences
            .iter()
            .any(|&(start, duration)| now >= start && now < start + duration)
        {
            stats.silenced += 1;
            continue;
        }
        if rng.random::<f64>() < faults.loss {
            stats.dropped += 1;
            continue;
        }
        let mut datagram = buffer[..length].to_vec();
        if rng.random::<f64>() < faults.corrupt && !datagram.is_empty() {
            let index = rng.random_range(0..datagram.len());
            datagram[index] ^= 1 << rng.random_range(0..8);
            stats.corrupted += 1;
        }
        let copies = if rng.random::<f64>() < faults.duplicate {
            stats.duplicated += 1;
            2
        } else {
            1
        };
        if rng.random::<f64>() < faults.delay {
            stats.delayed += 1;
            let due = Instant::now() + Duration::from_secs_f64(faults.delay_ms * 1e-3);
            late.push((due, to, datagram));
            continue;
        }
        if held[direction].is_none() && rng.random::<f64>() < faults.reorder {
            stats.reordered += 1;
            held[direction] = Some(datagram);
            continue;
        }
        for _ in 0..copies {
            if socket.send_to(&datagram, to).is_ok() {
                stats.forwarded += 1;
            }
        }
        if direction == 1
            && let Some(every) = faults.foreign_every
            && every > 0
            && stats.forwarded % every == 0
            && stranger.send_to(&datagram, client).is_ok()
        {
            stats.foreign_sent += 1;
        }
        if let Some(late) = held[direction].take()
            && socket.send_to(&late, to).is_ok()
        {
            stats.forwarded += 1;
        }
    }
    stats
}
