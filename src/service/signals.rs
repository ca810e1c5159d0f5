//! SIGTERM / SIGINT: a safe stop (the campaign aborts the way an AbortCampaign does: the pose
//! in progress finished or dropped, the coupling pulled off, the robot home, the store
//! flushed), then exit 0; bounded by `service.stop_timeout_s`, past which the daemon exits 1.
//! A second one: exit at once (status 128 + signal); the robot side holds when commands stop,
//! and the store is consistent at every commit.
//! SIGHUP: reload the settings that are safe to change while running (see [`reload`]).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

use super::notify;
use super::proto::DaemonState;
use super::shared::{ServiceError, Shared, read_token};
use crate::config::{Config, ConfigError};

/// Why a SIGHUP reloaded nothing.
#[derive(Debug, thiserror::Error)]
enum ReloadError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{} changed: restart the service to apply them", .0.join(", "))]
    NeedsRestart(Vec<&'static str>),
    #[error(transparent)]
    Token(#[from] ServiceError),
}

pub(crate) fn start(
    config_path: PathBuf,
    shared: Arc<Shared>,
    done: Arc<AtomicBool>,
) -> std::io::Result<()> {
    let mut signals = Signals::new([SIGTERM, SIGINT, SIGHUP])?;
    std::thread::Builder::new()
        .name("selfcal-signals".into())
        .spawn(move || {
            let mut stops = 0;
            for signal in signals.forever() {
                if signal == SIGHUP {
                    notify::reloading();
                    match reload(&config_path, &shared) {
                        Ok(message) => {
                            tracing::info!("SIGHUP: {message}");
                            notify::reloaded("reloaded");
                        }
                        Err(refused) => {
                            tracing::warn!("SIGHUP: nothing reloaded: {refused}");
                            notify::reloaded("reload refused: the running settings stay");
                        }
                    }
                    continue;
                }
                stops += 1;
                if stops > 1 {
                    tracing::warn!("second stop signal: exiting now");
                    std::process::exit(128 + signal);
                }
                tracing::info!("stop signal: stopping safely (send it again to exit at once)");
                shared.stopping.store(true, Ordering::SeqCst);
                shared.abort.store(true, Ordering::SeqCst);
                shared
                    .status
                    .send_modify(|s| s.state = DaemonState::Stopping as i32);
                notify::stopping("stopping safely");
                let timeout = shared.stop_timeout();
                let done = Arc::clone(&done);
                // The bound: a stop that hangs (a robot that never answers) must not hang the
                // service manager too.
                let _ = std::thread::Builder::new()
                    .name("selfcal-stop-timer".into())
                    .spawn(move || {
                        std::thread::sleep(timeout);
                        if !done.load(Ordering::Relaxed) {
                            tracing::error!(
                                "the safe stop took longer than {} s: exiting",
                                timeout.as_secs_f64()
                            );
                            std::process::exit(1);
                        }
                    });
            }
        })?;
    Ok(())
}

/// Re-reads the configuration file. The token file, the process parameters of the next new
/// campaign, the service's poses per sphere, calibrate and the stop timeout, and the tracker
/// bridge's address take effect (autostart is read at start only); a file that changes
/// anything else (robot, tool, cell, backend, store, listen address, real-time set-up, the
/// simulated tracker on or off) is refused whole, naming what needs a restart.
fn reload(config_path: &std::path::Path, shared: &Shared) -> Result<&'static str, ReloadError> {
    let new = Config::load(config_path)?;
    let old = shared.running_config();
    let mut restart = Vec::new();
    if new.robot.nominal != old.robot.nominal
        || new.robot.limits != old.robot.limits
        || new.robot.calibrated.as_ref().map(|c| &c.chain)
            != old.robot.calibrated.as_ref().map(|c| &c.chain)
    {
        restart.push("robot");
    }
    if new.tool.translation != old.tool.translation || new.tool.mass_kg != old.tool.mass_kg {
        restart.push("tool");
    }
    if new.cell.sphere_centres != old.cell.sphere_centres
        || new.cell.sphere_diameter_mm != old.cell.sphere_diameter_mm
        || new.cell.magnet_pull_n != old.cell.magnet_pull_n
        || new.cell.base != old.cell.base
    {
        restart.push("cell");
    }
    if new.backend != old.backend {
        restart.push("backend");
    }
    if new.store != old.store {
        restart.push("store");
    }
    if new.service.listen != old.service.listen {
        restart.push("service.listen");
    }
    if new.service.realtime != old.service.realtime {
        restart.push("service.realtime");
    }
    // The simulated tracker taps the simulated cell when the daemon starts; a bridge's
    // address is read at each tracker campaign's start.
    let simulated = |config: &Config| config.tracker == crate::config::TrackerConfig::Simulated;
    if simulated(&new) != simulated(&old) {
        restart.push("tracker");
    }
    if !restart.is_empty() {
        return Err(ReloadError::NeedsRestart(restart));
    }
    let token = match &new.service.token_file {
        Some(path) => Some(read_token(path)?),
        None => None,
    };
    if let Ok(mut current) = shared.token.write() {
        *current = token;
    }
    if let Ok(mut running) = shared.config.write() {
        *running = new;
    }
    Ok("token, process and service settings reloaded (the running campaign keeps its own)")
}

impl Shared {
    fn stop_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.running_config().service.stop_timeout_s)
    }
}
