//! `selfcal run`: the backend and control loop for the daemon's whole life, one campaign at a
//! time on request, the API, signals, systemd.
//!
//! Threads: the control loop (real-time, owns the backend); the supervisor (owns the loop's
//! queues, runs campaigns, writes the store); the API (tokio, reads the store read-only);
//! signals; the watchdog. The supervisor is the only writer of a campaign's store, so the API's
//! streams are consistent by construction: they read only committed poses.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

use tokio::sync::{oneshot, watch};

use super::proto::{DaemonState, Status};
use super::{notify, realtime};
use crate::calib::fit::FitOptions;
use crate::campaign::dry_run::{self, OpenCampaign, STORE_FILE};
use crate::campaign::{self, Campaign, CampaignError, Progress};
use crate::config::{Autostart, BackendConfig, Config, ConfigError};
use crate::control::{self, ControlHandle, LoopSettings, Telemetry};
use crate::hal::fri_udp::FriUdpBackend;
use crate::hal::sim::SimBackend;
use crate::hal::{Backend, SessionState};
use crate::sim::{Cell, CouplingState, Scenario, Simulator};
use crate::store::{PoseKey, Store};

/// Prefix of the campaign folders the daemon creates under the store path.
pub const CAMPAIGN_PREFIX: &str = "campaign-";

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("cannot read the API token from {path}: {reason}")]
    Token { path: PathBuf, reason: String },
    #[error("cannot start the backend: {0}")]
    Backend(String),
    #[error("cannot listen on {address}: {source}; is another selfcal running?")]
    Listen {
        address: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot start a thread: {0}")]
    Thread(std::io::Error),
    #[error("the API server failed: {0}")]
    Api(String),
    #[error("the control loop died: {0}; the robot is no longer commanded")]
    ControlLost(String),
}

/// A request to start (or resume) a campaign, and where to say how it went.
pub(crate) struct StartRequest {
    pub new_campaign: bool,
    pub poses_per_sphere: Option<usize>,
    pub reply: Option<oneshot::Sender<Result<(String, bool), String>>>,
}

/// What the supervisor, the API and the signal thread share.
pub(crate) struct Shared {
    pub status: watch::Sender<Status>,
    pub telemetry: Arc<Telemetry>,
    /// The running campaign's abort flag.
    pub abort: Arc<AtomicBool>,
    /// A campaign is starting or running: at most one at a time.
    pub busy: AtomicBool,
    /// A stop signal arrived: no new campaign starts.
    pub stopping: AtomicBool,
    pub starts: Mutex<Sender<StartRequest>>,
    pub store_root: PathBuf,
    /// The bearer token every call must carry, if any (reloaded on SIGHUP).
    pub token: RwLock<Option<String>>,
    /// A configuration reloaded on SIGHUP, for the next campaign.
    pub reloaded: Mutex<Option<Config>>,
    /// The configuration in effect: the one started with, or the last reloaded.
    pub config: RwLock<Config>,
}

impl Shared {
    pub fn status_now(&self) -> Status {
        let mut status = self.status.borrow().clone();
        status.heartbeat = self.telemetry.heartbeat();
        status.robot_time = self.telemetry.robot_time();
        status.external_force = self.telemetry.external_force();
        status.session = session_name(self.telemetry.session()).to_owned();
        status
    }

    /// The folder of campaign `name` (empty: the current or last one).
    pub fn campaign_folder(&self, name: &str) -> Result<(String, PathBuf), String> {
        let name = if name.is_empty() {
            let current = self.status.borrow().campaign.clone();
            if current.is_empty() {
                latest_campaign(&self.store_root)
                    .ok_or_else(|| "no campaign has been run yet".to_owned())?
            } else {
                current
            }
        } else {
            name.to_owned()
        };
        if name.contains(['/', '\\']) || name.starts_with('.') {
            return Err(format!("{name:?} is not a campaign name"));
        }
        let folder = self.store_root.join(&name);
        if !folder.join(STORE_FILE).is_file() {
            return Err(format!("there is no campaign {name:?}"));
        }
        Ok((name, folder))
    }
}

/// The newest campaign folder under `root` (names sort by their start time).
pub fn latest_campaign(root: &Path) -> Option<String> {
    std::fs::read_dir(root)
        .ok()?
        .filter_map(|entry| entry.ok())
        .filter(|entry| entry.path().join(STORE_FILE).is_file())
        .filter_map(|entry| entry.file_name().into_string().ok())
        .filter(|name| name.starts_with(CAMPAIGN_PREFIX))
        .max()
}

/// Reads the token file: its first line, which must not be empty.
pub fn read_token(path: &Path) -> Result<String, ServiceError> {
    let text = std::fs::read_to_string(path).map_err(|e| ServiceError::Token {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    let token = text.lines().next().unwrap_or("").trim().to_owned();
    if token.is_empty() {
        return Err(ServiceError::Token {
            path: path.to_owned(),
            reason: "the file is empty (expected the token on its first line)".into(),
        });
    }
    Ok(token)
}

/// Runs the daemon until a stop signal (exit 0 after a safe stop) or a fatal error.
pub fn run(config_path: &Path) -> Result<(), ServiceError> {
    let config = Config::load(config_path)?;
    let token = match &config.service.token_file {
        Some(path) => Some(read_token(path)?),
        None => None,
    };
    if config.service.realtime.lock_memory
        && let Err(warning) = realtime::lock_memory()
    {
        eprintln!("selfcal: warning: {warning}");
    }
    match config.backend.clone() {
        BackendConfig::Sim(sim) => {
            let scenario = match &sim.scenario {
                Some(path) => {
                    Scenario::load(path).map_err(|e| ServiceError::Backend(e.to_string()))?
                }
                None => Scenario::default(),
            };
            let cell = Cell::new(&config, &scenario);
            let simulator = Simulator::new(cell, scenario, sim.seed, config.process.home_joints)
                .map_err(|e| ServiceError::Backend(e.to_string()))?;
            let backend = SimBackend::new(simulator, true).with_speed(sim.speed);
            serve(
                config_path,
                config,
                token,
                backend,
                20,
                |backend| match backend.simulator().ground_truth().coupling {
                    CouplingState::Free => "the simulated coupling is free".to_owned(),
                    CouplingState::Seated { sphere } => {
                        format!(
                            "the simulated coupling is still seated on sphere {}",
                            sphere + 1
                        )
                    }
                },
            )
        }
        BackendConfig::FriUdp(fri) => {
            let backend = FriUdpBackend::bind(
                fri.local_address,
                fri.robot_address,
                f64::from(fri.send_period_ms) * 1e-3,
            )
            .map_err(|e| {
                ServiceError::Backend(format!("cannot bind {}: {e}", fri.local_address))
            })?;
            serve(
                config_path,
                config,
                token,
                backend,
                campaign::udp_robot::MAX_MISSED,
                |backend| format!("link at the end: {:?}", backend.stats()),
            )
        }
    }
}

fn serve<B: Backend + 'static>(
    config_path: &Path,
    config: Config,
    token: Option<String>,
    backend: B,
    max_lost_cycles: u32,
    last_word: impl FnOnce(&B) -> String,
) -> Result<(), ServiceError> {
    let settings = LoopSettings {
        model: config.robot_model(),
        max_lost_cycles,
        receive_timeout_periods: 2.0,
        virtual_clock: false,
    };
    let control = control::spawn(backend, settings).map_err(ServiceError::Thread)?;
    for warning in realtime::make_realtime(&control.thread, &config.service.realtime) {
        eprintln!("selfcal: warning: {warning}");
    }
    let (starts, start_requests) = std::sync::mpsc::channel();
    let shared = Arc::new(Shared {
        status: watch::Sender::new(Status {
            state: DaemonState::Idle as i32,
            campaign: latest_campaign(&config.store.path).unwrap_or_default(),
            ..Status::default()
        }),
        telemetry: Arc::clone(&control.telemetry),
        abort: Arc::new(AtomicBool::new(false)),
        busy: AtomicBool::new(false),
        stopping: AtomicBool::new(false),
        starts: Mutex::new(starts),
        store_root: config.store.path.clone(),
        token: RwLock::new(token),
        reloaded: Mutex::new(None),
        config: RwLock::new(config.clone()),
    });
    std::fs::create_dir_all(&config.store.path).map_err(|e| {
        ServiceError::Backend(format!(
            "cannot create the store folder {}: {e}",
            config.store.path.display()
        ))
    })?;
    let done = Arc::new(AtomicBool::new(false));
    super::signals::start(
        config_path.to_owned(),
        Arc::clone(&shared),
        Arc::clone(&done),
    )
    .map_err(ServiceError::Thread)?;
    let watchdog = notify::start_watchdog(Arc::clone(&shared.telemetry), Arc::clone(&done))
        .map_err(ServiceError::Thread)?;

    let listen = config.service.listen;
    let autostart = config.service.autostart;
    let supervisor_shared = Arc::clone(&shared);
    let supervisor = std::thread::Builder::new()
        .name("selfcal-supervisor".into())
        .spawn(move || {
            let mut supervisor = Supervisor {
                config,
                control,
                shared: supervisor_shared,
            };
            supervisor.run(start_requests, autostart);
            let campaign = supervisor.shared.status.borrow().campaign.clone();
            let root = supervisor.shared.store_root.clone();
            let (backend, stats) = campaign::shutdown(supervisor.control)
                .map_err(|e| ServiceError::ControlLost(e.to_string()))?;
            Ok::<_, ServiceError>((backend, stats, campaign, root))
        })
        .map_err(ServiceError::Thread)?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("selfcal-api")
        .enable_all()
        .build()
        .map_err(ServiceError::Thread)?;
    let api_shared = Arc::clone(&shared);
    let supervisor_done = Arc::new(tokio::sync::Notify::new());
    let api_done = Arc::clone(&supervisor_done);
    let served = runtime.spawn(async move {
        super::api::serve(listen, api_shared, async move { api_done.notified().await }).await
    });
    // The supervisor ends on a stop signal (after the safe stop) or when the loop dies.
    let outcome = loop {
        if supervisor.is_finished() {
            break supervisor
                .join()
                .map_err(|_| ServiceError::ControlLost("the supervisor panicked".into()));
        }
        if served.is_finished() {
            // The API could not start (or died): stop the robot side safely, then report.
            shared.stopping.store(true, Ordering::Relaxed);
            shared.abort.store(true, Ordering::Relaxed);
            let _ = supervisor.join();
            done.store(true, Ordering::Relaxed);
            let result = runtime
                .block_on(served)
                .map_err(|e| ServiceError::Api(e.to_string()))?;
            return result.and(Err(ServiceError::Api("the API stopped".into())));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    supervisor_done.notify_one();
    let _ = runtime.block_on(served);
    done.store(true, Ordering::Relaxed);
    if let Some(watchdog) = watchdog {
        let _ = watchdog.join();
    }
    let (backend, stats, campaign, root) = outcome??;
    let robot_time = shared.telemetry.robot_time();
    let detail = format!(
        "{}; robot time {robot_time:.3} s; {} cycles, {} lost",
        last_word(&backend),
        stats.cycles,
        stats.lost_cycles
    );
    eprintln!("selfcal: stopped: {detail}");
    if !campaign.is_empty() {
        let path = root.join(&campaign).join(STORE_FILE);
        if let Ok(mut store) = Store::open(&path) {
            let _ = store.event(robot_time, "service-stop", None, &detail);
            let _ = store.flush();
        }
    }
    Ok(())
}

/// Runs campaigns on request and keeps the loop's event ring drained between them.
struct Supervisor<B: Backend> {
    config: Config,
    control: ControlHandle<B>,
    shared: Arc<Shared>,
}

impl<B: Backend> Supervisor<B> {
    fn run(&mut self, requests: Receiver<StartRequest>, autostart: Autostart) {
        let resume = autostart != Autostart::Never
            && latest_campaign(&self.shared.store_root)
                .and_then(|name| self.unfinished(&name))
                .is_some();
        if resume || autostart == Autostart::Always {
            self.start(StartRequest {
                new_campaign: false,
                poses_per_sphere: self.config.service.poses_per_sphere,
                reply: None,
            });
        }
        while !self.shared.stopping.load(Ordering::Relaxed) {
            match requests.recv_timeout(Duration::from_millis(50)) {
                Ok(request) => self.start(request),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if self.drain_events().is_err() {
                break;
            }
        }
    }

    /// Drops the loop's pending events (a new campaign starts on a clean ring); `Err` when the
    /// loop is gone.
    fn drain_events(&mut self) -> Result<(), CampaignError> {
        while self.control.events.pop().is_ok() {}
        if self.control.thread.is_finished() {
            let message = "the control thread stopped".to_owned();
            self.shared
                .status
                .send_modify(|s| s.last_error = message.clone());
            return Err(CampaignError::ControlLost(message));
        }
        Ok(())
    }

    /// The campaign `name` if it is unfinished.
    fn unfinished(&self, name: &str) -> Option<String> {
        let store =
            Store::open_read_only(&self.shared.store_root.join(name).join(STORE_FILE)).ok()?;
        match store.campaign_status().ok()?.as_deref() {
            Some("complete") => None,
            _ => Some(name.to_owned()),
        }
    }

    fn start(&mut self, request: StartRequest) {
        if let Some(config) = self.shared.reloaded.lock().ok().and_then(|mut c| c.take()) {
            self.config = config;
        }
        let resume = if request.new_campaign {
            None
        } else {
            latest_campaign(&self.shared.store_root).and_then(|name| self.unfinished(&name))
        };
        let resumed = resume.is_some();
        let name = resume.unwrap_or_else(new_campaign_name);
        let folder = self.shared.store_root.join(&name);
        let scenario = match &self.config.backend {
            BackendConfig::Sim(sim) => sim.scenario.clone(),
            BackendConfig::FriUdp(_) => None,
        };
        let poses = if resumed {
            None
        } else {
            request.poses_per_sphere
        };
        self.shared.abort.store(false, Ordering::Relaxed);
        let opened =
            dry_run::open_campaign(&folder, &self.config, poses, None, scenario.as_deref());
        let opened = match opened {
            Ok(opened) => opened,
            Err(e) => {
                let message = format!("cannot start campaign {name}: {e}");
                self.report_error(&message);
                if let Some(reply) = request.reply {
                    let _ = reply.send(Err(message));
                }
                self.shared.busy.store(false, Ordering::Release);
                return;
            }
        };
        eprintln!(
            "selfcal: campaign {name} {}",
            if resumed { "resumed" } else { "started" }
        );
        self.announce(&name, &folder, &opened);
        if let Some(reply) = request.reply {
            let _ = reply.send(Ok((name.clone(), resumed)));
        }
        self.run_campaign(&name, &folder, opened);
        self.shared.status.send_modify(|s| {
            s.state = DaemonState::Idle as i32;
            s.sphere = 0;
        });
        self.shared.busy.store(false, Ordering::Release);
    }

    /// Puts the opened campaign in the status (before StartCampaign answers, so a stream asked
    /// for right after finds it).
    fn announce(&self, name: &str, folder: &Path, opened: &OpenCampaign) {
        let counts = opened.store.poses().map(|poses| {
            let recorded = poses.iter().filter(|p| p.status == "recorded").count();
            let skipped = poses.iter().filter(|p| p.status == "skipped").count();
            (recorded as u32, skipped as u32)
        });
        let last_sequence = opened.store.last_sequence().unwrap_or(0);
        let (recorded, skipped) = counts.unwrap_or((0, 0));
        self.shared.status.send_modify(|s| {
            s.state = if self.shared.stopping.load(Ordering::Relaxed) {
                DaemonState::Stopping as i32
            } else {
                DaemonState::Running as i32
            };
            s.campaign = name.to_owned();
            s.planned = opened.plan.len() as u32;
            s.recorded = recorded;
            s.skipped = skipped;
            s.last_sequence = last_sequence;
            s.outcome.clear();
            s.last_error.clear();
            s.calibrated = folder.join(crate::calib::pipeline::MODEL_FILE).is_file();
        });
    }

    fn run_campaign(&mut self, name: &str, folder: &Path, opened: OpenCampaign) {
        let OpenCampaign {
            mut store, plan, ..
        } = opened;
        if self.drain_events().is_err() {
            return;
        }
        notify::status(&format!("running campaign {name}"));
        let mut progress = StatusProgress {
            shared: &self.shared,
        };
        let result = Campaign::new(
            plan,
            &mut self.control,
            &mut store,
            &mut progress,
            Arc::clone(&self.shared.abort),
        )
        .run();
        let _ = store.flush();
        match result {
            Ok(summary) if summary.aborted => {
                eprintln!(
                    "selfcal: campaign {name} aborted: {} recorded, {} skipped; the rest resumes on the next start",
                    summary.recorded, summary.skipped
                );
                self.shared
                    .status
                    .send_modify(|s| s.outcome = "aborted".into());
            }
            Ok(summary) => {
                eprintln!(
                    "selfcal: campaign {name} complete: {} recorded, {} skipped",
                    summary.recorded, summary.skipped
                );
                self.shared
                    .status
                    .send_modify(|s| s.outcome = "complete".into());
                if self.config.service.calibrate && !self.shared.stopping.load(Ordering::Relaxed) {
                    self.calibrate(name, folder);
                }
            }
            Err(e) => {
                self.report_error(&format!("campaign {name} failed: {e}"));
                self.shared
                    .status
                    .send_modify(|s| s.outcome = "failed".into());
            }
        }
        notify::status("idle");
    }

    /// To the journal and into the status's last error.
    fn report_error(&self, message: &str) {
        eprintln!("selfcal: {message}");
        self.shared
            .status
            .send_modify(|s| s.last_error = message.to_owned());
    }

    fn calibrate(&mut self, name: &str, folder: &Path) {
        self.shared
            .status
            .send_modify(|s| s.state = DaemonState::Calibrating as i32);
        let fitted = crate::calib::pipeline::calibrate_store(
            folder,
            Some(self.config.clone()),
            &FitOptions::default(),
            None,
        );
        match fitted {
            Ok(calibration) => {
                eprintln!(
                    "selfcal: campaign {name} calibrated: {}",
                    calibration.model_path.display()
                );
                self.shared.status.send_modify(|s| s.calibrated = true);
            }
            Err(e) => {
                self.report_error(&format!("campaign {name} could not be calibrated: {e}"));
            }
        }
    }
}

fn new_campaign_name() -> String {
    let seconds = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    format!("{CAMPAIGN_PREFIX}{seconds}")
}

fn session_name(session: SessionState) -> &'static str {
    match session {
        SessionState::CommandingActive => "commanding",
        SessionState::CommandingWait => "commanding-wait",
        SessionState::MonitoringReady | SessionState::MonitoringWait => "monitoring",
        SessionState::Idle => "idle",
    }
}

/// The campaign's progress, into the status every API watcher sees.
struct StatusProgress<'a> {
    shared: &'a Shared,
}

impl Progress for StatusProgress<'_> {
    fn sphere_started(&mut self, sphere: usize, _poses: usize) {
        self.shared
            .status
            .send_modify(|s| s.sphere = sphere as u32 + 1);
    }

    fn pose_finished(&mut self, _key: PoseKey, recorded: bool) {
        self.shared.status.send_modify(|s| {
            if recorded {
                s.recorded += 1;
            } else {
                s.skipped += 1;
            }
            s.last_sequence += 1;
        });
    }

    fn fault(&mut self, what: &str) {
        self.shared
            .status
            .send_modify(|s| s.last_error = what.to_owned());
    }
}
