//! systemd's side: READY, STOPPING, STATUS, and a watchdog that pings only while the control
//! loop's heartbeat advances, so a stalled loop gets the service restarted rather than a
//! daemon that looks alive while the robot is uncommanded.
//!
//! Without `NOTIFY_SOCKET` every call is a no-op; without `WATCHDOG_USEC` there is no watchdog.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use sd_notify::NotifyState;

use crate::control::Telemetry;

/// Tells the service manager the daemon is up (backend and API).
pub fn ready(status: &str) {
    // A manager that cannot be told is not ours to fix; the daemon runs on.
    let _ = sd_notify::notify(&[NotifyState::Ready, NotifyState::Status(status)]);
}

pub fn stopping(status: &str) {
    let _ = sd_notify::notify(&[NotifyState::Stopping, NotifyState::Status(status)]);
}

/// A reload begins (SIGHUP): RELOADING=1 with the monotonic time systemd's `notify-reload`
/// wants; [`reloaded`] ends it.
pub fn reloading() {
    let mut states = vec![NotifyState::Reloading];
    if let Ok(now) = NotifyState::monotonic_usec_now() {
        states.push(now);
    }
    let _ = sd_notify::notify(&states);
}

/// The reload is over, whether it took or was refused: the daemon is ready as before.
pub fn reloaded(status: &str) {
    let _ = sd_notify::notify(&[NotifyState::Ready, NotifyState::Status(status)]);
}

pub fn status(status: &str) {
    let _ = sd_notify::notify(&[NotifyState::Status(status)]);
}

/// Decides, once per ping period, whether the loop has shown life since the last ping.
#[derive(Debug)]
pub struct Heartbeat {
    last: Option<u64>,
}

impl Heartbeat {
    pub fn new() -> Self {
        Self { last: None }
    }

    /// True when `count` moved since the last call (the first call counts as moved only if
    /// the loop has run at all).
    pub fn advanced(&mut self, count: u64) -> bool {
        let moved = match self.last {
            Some(last) => count != last,
            None => count > 0,
        };
        self.last = Some(count);
        moved
    }
}

impl Default for Heartbeat {
    fn default() -> Self {
        Self::new()
    }
}

/// Starts the watchdog thread if the service manager asked for one; it pings at half the
/// watchdog interval while the loop's heartbeat advances, and stops for good when `done` is set.
pub fn start_watchdog(
    telemetry: Arc<Telemetry>,
    done: Arc<AtomicBool>,
) -> std::io::Result<Option<std::thread::JoinHandle<()>>> {
    let Some(interval) = sd_notify::watchdog_enabled() else {
        return Ok(None);
    };
    let period = (interval / 2).max(Duration::from_millis(1));
    std::thread::Builder::new()
        .name("selfcal-watchdog".into())
        .spawn(move || {
            let mut beat = Heartbeat::new();
            let mut warned = false;
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(period);
                if beat.advanced(telemetry.heartbeat()) {
                    let _ = sd_notify::notify(&[NotifyState::Watchdog]);
                    warned = false;
                } else if !warned {
                    tracing::error!(
                        "the control loop has not cycled for {} ms: watchdog pings stopped",
                        period.as_millis()
                    );
                    warned = true;
                }
            }
        })
        .map(Some)
}

#[cfg(test)]
mod tests {
    use super::Heartbeat;

    #[test]
    fn a_heartbeat_that_stops_stops_counting_as_alive() {
        let mut beat = Heartbeat::new();
        assert!(!beat.advanced(0), "a loop that never ran is not alive");
        assert!(beat.advanced(5));
        assert!(beat.advanced(9));
        assert!(!beat.advanced(9));
        assert!(!beat.advanced(9));
        assert!(beat.advanced(10));
    }
}
