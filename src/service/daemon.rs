//! `selfcal run`: the backend and control loop for the daemon's whole life, one campaign at a
//! time on request, the API, signals, systemd.
//!
//! Threads: the control loop (real-time, owns the backend); the supervisor (owns the loop's
//! queues, runs campaigns, writes the store); the API (tokio, reads the store read-only);
//! signals; the watchdog. The supervisor is the only writer of a campaign's store, so the API's
//! streams are consistent by construction: they read only committed poses.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

use tokio::sync::watch;

use super::proto::{CampaignKind as ProtoKind, DaemonState, Status};
use super::shared::{
    ResumeError, ServiceError, Shared, StartError, StartRequest, Started, TrackerStart,
    latest_campaign, next_campaign_name, read_token,
};
use super::{notify, realtime};
use crate::calib::laser::TrackerPlan;
use crate::calib::pipeline::LASER_MODEL_FILE;
use crate::campaign::tracker::TrackerCampaign;
use crate::campaign::{self, Campaign, CampaignError, Progress};
use crate::config::{Autostart, Config, TrackerConfig};
use crate::control::{self, ControlHandle, LOOP_STALL, StallWatch};
use crate::run::{
    AnyBackend, CampaignKind, OpenCampaign, OpenTracker, Opening, TrackerSource,
    backend_from_config, loop_settings, open_campaign, open_tracker_campaign,
};
use crate::store::{CampaignStatus, Contents, EventKind, PoseKey, PoseStatus, STORE_FILE, Store};

/// The status's outcome of a campaign that ended in an error (the others are the store's
/// [`CampaignStatus`] words).
const OUTCOME_FAILED: &str = "failed";
/// ... and of one a restarted daemon finds still running in its store.
const OUTCOME_INTERRUPTED: &str = "interrupted";

/// Longest the API may take to close its connections at the end.
const API_DRAIN: Duration = Duration::from_secs(5);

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
        tracing::warn!("{warning}");
    }
    let backend = backend_from_config(&config).map_err(|e| ServiceError::Backend(e.to_string()))?;
    serve(config_path, config, token, backend)
}

fn serve(
    config_path: &Path,
    config: Config,
    token: Option<String>,
    mut backend: AnyBackend,
) -> Result<(), ServiceError> {
    // The simulated tracker taps the simulated cell: made before the loop takes the backend.
    let tracker = TrackerSource::from_config(&config, &mut backend)
        .map_err(|e| ServiceError::Backend(e.to_string()))?;
    let settings = loop_settings(&config, false);
    let max_lost_cycles = settings.max_lost_cycles;
    let control = control::spawn(backend, settings).map_err(ServiceError::Thread)?;
    for warning in realtime::make_realtime(&control.thread, &config.service.realtime) {
        tracing::warn!("{warning}");
    }
    let (starts, start_requests) = std::sync::mpsc::channel();
    let shared = Arc::new(Shared {
        status: watch::Sender::new(last_campaign_status(&config.store.path)),
        telemetry: Arc::clone(&control.telemetry),
        abort: Arc::new(AtomicBool::new(false)),
        busy: AtomicBool::new(false),
        stopping: AtomicBool::new(false),
        starts: Mutex::new(starts),
        store_root: config.store.path.clone(),
        token: RwLock::new(token),
        config: RwLock::new(config.clone()),
        closing: watch::Sender::new(false),
        pose_streams: std::sync::atomic::AtomicUsize::new(0),
        loop_stalled: AtomicBool::new(false),
        run_started: std::sync::atomic::AtomicU64::new(f64::NAN.to_bits()),
    });
    crate::files::create_dir_all(&config.store.path).map_err(|e| {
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
    let monitor = start_monitor(Arc::clone(&shared), Arc::clone(&done), max_lost_cycles)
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
                tracker,
                shared: supervisor_shared,
                stall_watch: StallWatch::default(),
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
    // Streams end (a watcher or a slow reader must not hold the stop up), then the server.
    shared.closing.send_replace(true);
    supervisor_done.notify_one();
    if runtime
        .block_on(async { tokio::time::timeout(API_DRAIN, served).await })
        .is_err()
    {
        tracing::warn!(
            "the API did not close within {} s; closing its connections",
            API_DRAIN.as_secs()
        );
    }
    runtime.shutdown_timeout(Duration::from_secs(1));
    done.store(true, Ordering::Relaxed);
    if let Some(watchdog) = watchdog {
        let _ = watchdog.join();
    }
    let _ = monitor.join();
    let (backend, stats, campaign, root) = outcome??;
    let robot_time = shared.telemetry.robot_time();
    let detail = format!(
        "{}; robot time {robot_time:.3} s; {} cycles, {} lost",
        backend.last_word(),
        stats.cycles,
        stats.lost_cycles
    );
    tracing::info!("stopped: {detail}");
    if !campaign.is_empty() {
        let path = root.join(&campaign).join(STORE_FILE);
        if let Ok(mut store) = Store::open(&path) {
            let _ = store.event(robot_time, EventKind::ServiceStop, None, &detail);
            let _ = store.flush();
        }
    }
    Ok(())
}

/// Puts the opened campaign in the status (before StartCampaign answers, so a stream asked
/// for right after finds it), as its store holds it (`counts`).
fn announce(shared: &Shared, kind: CampaignKind, name: &str, folder: &Path, counts: &PoseCounts) {
    let state = if shared.abort.load(Ordering::SeqCst) {
        DaemonState::Aborting
    } else {
        DaemonState::Running
    };
    shared.set_state(state);
    shared.status.send_modify(|s| {
        s.campaign = name.to_owned();
        s.kind = proto_kind(kind) as i32;
        s.planned = counts.planned;
        s.recorded = counts.recorded;
        s.skipped = counts.skipped;
        s.sphere = 0;
        s.last_sequence = counts.last_sequence;
        s.remaining_robot_time = 0.0;
        s.remaining_wall_time = 0.0;
        s.outcome.clear();
        s.last_error.clear();
        s.calibrated = folder.join(model_file(kind)).is_file();
    });
}

/// The status's word for `kind`.
fn proto_kind(kind: CampaignKind) -> ProtoKind {
    match kind {
        CampaignKind::Spheres => ProtoKind::Spheres,
        CampaignKind::Tracker => ProtoKind::Tracker,
    }
}

/// The model file a completed campaign of `kind` is calibrated into.
fn model_file(kind: CampaignKind) -> &'static str {
    match kind {
        CampaignKind::Spheres => crate::calib::pipeline::MODEL_FILE,
        CampaignKind::Tracker => LASER_MODEL_FILE,
    }
}

/// How a run of a campaign ended, of either kind.
struct RunEnd {
    recorded: usize,
    skipped: usize,
    aborted: bool,
}

/// Where a start's answer goes.
type StartReply = tokio::sync::oneshot::Sender<Result<Started, StartError>>;

/// Runs campaigns on request and keeps the loop's event ring drained between them.
struct Supervisor {
    config: Config,
    control: ControlHandle<AnyBackend>,
    shared: Arc<Shared>,
    /// The loop's heartbeat, watched between campaigns: the status says when it stalls.
    stall_watch: StallWatch,
    /// Where tracker campaigns measure (`None`: no tracker configured when the daemon
    /// started; a reloaded bridge address replaces it at the next tracker start).
    tracker: Option<TrackerSource>,
}

impl Supervisor {
    fn run(&mut self, requests: Receiver<StartRequest>, autostart: Autostart) {
        let unfinished =
            latest_campaign(&self.shared.store_root).and_then(|name| self.unfinished(&name));
        let resume = autostart != Autostart::Never && unfinished.is_some();
        if (resume || autostart == Autostart::Always) && self.shared.claim().is_ok() {
            // An unfinished campaign resumes as what it is.
            let tracker = unfinished
                .filter(|_| resume)
                .map(|name| self.shared.store_root.join(name))
                .and_then(|folder| CampaignKind::stored_in(&folder).ok().flatten())
                == Some(CampaignKind::Tracker);
            self.start(StartRequest {
                new_campaign: false,
                poses_per_sphere: self.config.service.poses_per_sphere,
                plan: None,
                tracker: tracker.then_some(TrackerStart { plan: None }),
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
        let stalled = self.stall_watch.stalled(&self.control.telemetry);
        if !stalled {
            self.shared.loop_stalled.store(false, Ordering::Relaxed);
        } else if !self.shared.loop_stalled.swap(true, Ordering::Relaxed) {
            self.report_error(&format!(
                "the control loop has not cycled for {} s: the robot driver hangs (restart the daemon)",
                LOOP_STALL.as_secs()
            ));
        }
        if self.control.thread.is_finished() {
            let message = "the control thread stopped".to_owned();
            self.shared
                .status
                .send_modify(|s| s.last_error = message.clone());
            return Err(CampaignError::ControlLost(message));
        }
        Ok(())
    }

    /// The campaign `name` if it holds a campaign that is unfinished; a folder whose start
    /// was stopped before its campaign was written holds nothing to resume.
    fn unfinished(&self, name: &str) -> Option<String> {
        match Store::inspect(&self.shared.store_root.join(name).join(STORE_FILE)).ok()? {
            Contents::Campaign(Some(CampaignStatus::Complete)) => None,
            Contents::Campaign(_) => Some(name.to_owned()),
            _ => None,
        }
    }

    /// Opens and runs a campaign; the caller has claimed the slot, released here.
    fn start(&mut self, request: StartRequest) {
        if self.shared.stopping.load(Ordering::SeqCst) {
            return self.refuse(request.reply, StartError::Stopping);
        }
        self.config = self.shared.running_config();
        let resume = if request.new_campaign {
            None
        } else {
            latest_campaign(&self.shared.store_root).and_then(|name| self.unfinished(&name))
        };
        let pushed_plan = request.plan.is_some()
            || request
                .tracker
                .as_ref()
                .is_some_and(|tracker| tracker.plan.is_some());
        if let (Some(name), true) = (&resume, pushed_plan) {
            let refused = StartError::PlanWouldResume { name: name.clone() };
            return self.refuse(request.reply, refused);
        }
        let requested = if request.tracker.is_some() {
            CampaignKind::Tracker
        } else {
            CampaignKind::Spheres
        };
        if let Some(name) = &resume {
            let stored = CampaignKind::stored_in(&self.shared.store_root.join(name));
            if let Ok(Some(stored)) = stored
                && stored != requested
            {
                let refused = StartError::OtherKind {
                    name: name.clone(),
                    stored: stored.name(),
                    requested: requested.name(),
                };
                return self.refuse(request.reply, refused);
            }
        }
        let resumed = resume.is_some();
        let name = resume.unwrap_or_else(|| next_campaign_name(&self.shared.store_root));
        let folder = self.shared.store_root.join(&name);
        if let Some(tracker) = request.tracker {
            return self.start_tracker(&name, &folder, resumed, tracker.plan, request.reply);
        }
        let scenario = self.config.backend.scenario().map(Path::to_path_buf);
        let poses = if resumed {
            None
        } else {
            request.poses_per_sphere
        };
        // A resumed campaign goes on with the process it was started with, whatever has been
        // reloaded since: one campaign, one set of parameters.
        let config = self.campaign_config(&name, &folder, resumed);
        let opened = config.and_then(|config| {
            let opening = if resumed {
                Opening::Resume
            } else {
                Opening::New
            };
            let plan = request.plan.as_ref();
            open_campaign(
                &folder,
                &config,
                opening,
                poses,
                plan,
                None,
                scenario.as_deref(),
            )
            .map(|opened| (opened, config))
            .map_err(|source| StartError::Open {
                name: name.clone(),
                source,
            })
        });
        let (opened, config) = match opened {
            Ok(opened) => opened,
            Err(refused) => return refuse_start(&self.shared, request.reply, refused, true),
        };
        tracing::info!(
            "campaign {name} {}: {} poses planned",
            if resumed { "resumed" } else { "started" },
            opened.plan.len()
        );
        let counts = PoseCounts {
            planned: opened.plan.len() as u32,
            ..PoseCounts::of(&opened.store)
        };
        announce(&self.shared, CampaignKind::Spheres, &name, &folder, &counts);
        let with_poses_left = counts.with_poses_left;
        if let Some(reply) = request.reply {
            let _ = reply.send(Ok(Started {
                campaign: name.clone(),
                resumed,
                planned: opened.plan.len(),
                unreachable: opened.plan.unreachable(),
                refused_points: Vec::new(),
            }));
        }
        self.run_campaign(&name, &folder, opened, &config, with_poses_left);
        // Free for the next start before saying idle: a client that reads idle may start at
        // once. (Starts queue for this thread, so the next cannot begin before this returns.)
        self.shared.release();
        self.shared.set_state(DaemonState::Idle);
        self.shared.status.send_modify(|s| s.sphere = 0);
    }

    /// Answers a start that did not happen, and frees the slot.
    fn refuse(&self, reply: Option<StartReply>, refused: StartError) {
        refuse_start(&self.shared, reply, refused, false);
    }

    /// The configuration a campaign in `folder` runs with: a resumed one's own process, else
    /// the running configuration.
    fn campaign_config(
        &self,
        name: &str,
        folder: &Path,
        resumed: bool,
    ) -> Result<Config, StartError> {
        if resumed {
            self.resume_config(name, folder)
                .map_err(|source| StartError::Resume {
                    name: name.to_owned(),
                    source,
                })
        } else {
            Ok(self.config.clone())
        }
    }

    /// Opens (or resumes) and runs the tracker campaign `name`; the slot is released here.
    fn start_tracker(
        &mut self,
        name: &str,
        folder: &Path,
        resumed: bool,
        plan: Option<TrackerPlan>,
        reply: Option<StartReply>,
    ) {
        let scenario = self.config.backend.scenario().map(Path::to_path_buf);
        let opening = if resumed {
            Opening::Resume
        } else {
            Opening::New
        };
        let config = match self.campaign_config(name, folder, resumed) {
            Ok(config) => config,
            Err(refused) => return refuse_start(&self.shared, reply, refused, true),
        };
        // A new campaign starts on a clean event ring.
        let loop_alive = self.drain_events().is_ok();
        // The tracker first: a bridge that is down refuses the start before a folder exists.
        let source = match campaign_tracker(&self.config.tracker, &mut self.tracker) {
            Ok(source) => source,
            Err(refused) => return refuse_start(&self.shared, reply, refused, false),
        };
        let described = source.describe();
        let mut tracker = match source.tracker() {
            Ok(tracker) => tracker,
            Err(source) => {
                let refused = StartError::Tracker {
                    name: name.to_owned(),
                    source,
                };
                return refuse_start(&self.shared, reply, refused, true);
            }
        };
        let opened = open_tracker_campaign(
            folder,
            &config,
            opening,
            plan.as_ref(),
            None,
            scenario.as_deref(),
        );
        let opened = match opened {
            Ok(opened) => opened,
            Err(source) => {
                let refused = StartError::Open {
                    name: name.to_owned(),
                    source,
                };
                return refuse_start(&self.shared, reply, refused, true);
            }
        };
        let OpenTracker {
            mut store,
            groups,
            refused,
            ..
        } = opened;
        let counts = PoseCounts::of_tracker(&store);
        tracing::info!(
            "tracker campaign {name} {}: {} configurations planned, measured by {described}",
            if resumed { "resumed" } else { "started" },
            counts.planned
        );
        announce(&self.shared, CampaignKind::Tracker, name, folder, &counts);
        if let Some(reply) = reply {
            let _ = reply.send(Ok(Started {
                campaign: name.to_owned(),
                resumed,
                planned: counts.planned as usize,
                unreachable: Vec::new(),
                refused_points: refused,
            }));
        }
        let result = if loop_alive {
            let _campaign_span = tracing::info_span!("tracker campaign", name).entered();
            let mut progress = TrackerProgress::new(&self.shared);
            TrackerCampaign::new(
                groups,
                config.process.clone(),
                &mut self.control,
                &mut store,
                &mut tracker,
                &mut progress,
                Arc::clone(&self.shared.abort),
            )
            .run()
        } else {
            Err(CampaignError::ControlLost(
                "the control thread stopped".into(),
            ))
        };
        drop(tracker);
        let _ = store.flush();
        drop(store);
        let ended = result.map(|summary| RunEnd {
            recorded: summary.recorded,
            skipped: summary.skipped,
            aborted: summary.aborted,
        });
        self.finish_run(CampaignKind::Tracker, name, folder, &config, ended);
        self.shared.release();
        self.shared.set_state(DaemonState::Idle);
    }

    /// The configuration to resume campaign `name` with: the running one with the process the
    /// campaign was started with; refused when the campaign was started in another cell.
    fn resume_config(&self, name: &str, folder: &Path) -> Result<Config, ResumeError> {
        let store = Store::open_read_only(&folder.join(STORE_FILE))?;
        let text = store.campaign_config()?.unwrap_or_default();
        let base = self
            .config
            .source
            .parent()
            .map(Path::to_owned)
            .unwrap_or_default();
        let label = folder.join("(configuration stored with the campaign)");
        let stored = Config::parse(&text, &label, &base).map_err(ResumeError::StoredConfig)?;
        let running = &self.config;
        let same_cell = stored.robot.nominal == running.robot.nominal
            && stored.robot.limits == running.robot.limits
            && stored.robot.calibrated.as_ref().map(|c| &c.chain)
                == running.robot.calibrated.as_ref().map(|c| &c.chain)
            && stored.tool.translation == running.tool.translation
            && stored.cell.sphere_centres == running.cell.sphere_centres
            && stored.cell.base == running.cell.base;
        if !same_cell {
            return Err(ResumeError::OtherCell {
                name: name.to_owned(),
            });
        }
        Ok(Config {
            process: stored.process,
            text: stored.text,
            ..running.clone()
        })
    }

    fn run_campaign(
        &mut self,
        name: &str,
        folder: &Path,
        opened: OpenCampaign,
        config: &Config,
        with_poses_left: [bool; 3],
    ) {
        let OpenCampaign {
            mut store, plan, ..
        } = opened;
        if self.drain_events().is_err() {
            return;
        }
        let _campaign_span = tracing::info_span!("campaign", name).entered();
        let mut progress = StatusProgress::new(&self.shared, &plan.robot_time(), with_poses_left);
        let result = Campaign::new(
            plan,
            &mut self.control,
            &mut store,
            &mut progress,
            Arc::clone(&self.shared.abort),
        )
        .run();
        let _ = store.flush();
        let ended = result.map(|summary| RunEnd {
            recorded: summary.recorded,
            skipped: summary.skipped,
            aborted: summary.aborted,
        });
        self.finish_run(CampaignKind::Spheres, name, folder, config, ended);
    }

    /// Says how a run of campaign `name` ended (the log, the status's outcome), calibrates a
    /// completed one (with `service.calibrate`), and clears the run's clock and estimates.
    fn finish_run(
        &mut self,
        kind: CampaignKind,
        name: &str,
        folder: &Path,
        config: &Config,
        ended: Result<RunEnd, CampaignError>,
    ) {
        let (what, done) = match kind {
            CampaignKind::Spheres => ("campaign", "recorded"),
            CampaignKind::Tracker => ("tracker campaign", "measured"),
        };
        match ended {
            Ok(run) if run.aborted => {
                tracing::warn!(
                    "{what} {name} aborted: {} {done}, {} skipped; the rest resumes on the next start",
                    run.recorded,
                    run.skipped
                );
                self.shared
                    .status
                    .send_modify(|s| s.outcome = CampaignStatus::Aborted.to_string());
            }
            Ok(run) => {
                tracing::info!(
                    "{what} {name} complete: {} {done}, {} skipped",
                    run.recorded,
                    run.skipped
                );
                self.shared
                    .status
                    .send_modify(|s| s.outcome = CampaignStatus::Complete.to_string());
                if self.config.service.calibrate && !self.shared.stopping.load(Ordering::Relaxed) {
                    self.calibrate(kind, name, folder, config);
                }
            }
            Err(e) => {
                self.report_error(&format!("{what} {name} failed: {e}"));
                self.shared
                    .status
                    .send_modify(|s| s.outcome = OUTCOME_FAILED.to_owned());
            }
        }
        self.shared
            .run_started
            .store(f64::NAN.to_bits(), Ordering::Relaxed);
        self.shared.status.send_modify(|s| {
            s.remaining_robot_time = 0.0;
            s.remaining_wall_time = 0.0;
        });
    }

    /// To the log as an error and into the status's last error.
    fn report_error(&self, message: &str) {
        tracing::error!("{message}");
        self.shared
            .status
            .send_modify(|s| s.last_error = message.to_owned());
    }

    /// Calibrates the completed campaign `name` into its folder: ours from a sphere
    /// campaign's store, the laser calibration from a tracker campaign's.
    fn calibrate(&mut self, kind: CampaignKind, name: &str, folder: &Path, config: &Config) {
        self.shared
            .status
            .send_modify(|s| s.state = DaemonState::Calibrating as i32);
        let (what, fitted) = match kind {
            CampaignKind::Spheres => (
                "campaign",
                crate::calib::pipeline::calibrate_store(
                    folder,
                    Some(config.clone()),
                    &crate::calib::pipeline::MethodSpec::Ours,
                    None,
                )
                .map(|calibration| calibration.model_path),
            ),
            CampaignKind::Tracker => (
                "tracker campaign",
                crate::calib::pipeline::calibrate_tracker_store(folder, config),
            ),
        };
        match fitted {
            Ok(path) => {
                tracing::info!("{what} {name} calibrated: {}", path.display());
                self.shared.status.send_modify(|s| s.calibrated = true);
            }
            Err(e) => {
                self.report_error(&format!("{what} {name} could not be calibrated: {e}"));
            }
        }
    }
}

/// The tracker a tracker campaign measures with, as the running configuration (`configured`)
/// names it: a bridge's address as reloaded, or the simulated tracker the daemon started with.
fn campaign_tracker<'a>(
    configured: &TrackerConfig,
    tracker: &'a mut Option<TrackerSource>,
) -> Result<&'a mut TrackerSource, StartError> {
    match configured {
        TrackerConfig::None => return Err(StartError::NoTracker),
        TrackerConfig::Grpc { address, timeout } => {
            *tracker = Some(TrackerSource::Grpc {
                address: address.clone(),
                timeout: *timeout,
            });
        }
        TrackerConfig::Simulated => {
            if !matches!(tracker, Some(TrackerSource::Simulated(_))) {
                return Err(StartError::NoTracker);
            }
        }
    }
    tracker.as_mut().ok_or(StartError::NoTracker)
}

/// Answers a start that did not happen (with `report`, logged as an error and put in the
/// status's last error), and frees the campaign slot.
fn refuse_start(shared: &Shared, reply: Option<StartReply>, refused: StartError, report: bool) {
    if report {
        tracing::error!("{refused}");
        shared
            .status
            .send_modify(|s| s.last_error = refused.to_string());
    }
    if let Some(reply) = reply {
        let _ = reply.send(Err(refused));
    }
    shared.release();
}

/// Robot time per pose, and per sphere besides its poses (home, approach, contact, settle,
/// pull-off), when the plan predicts none (it has no reachable pose): the full campaign's.
const ROBOT_SECONDS_PER_POSE_ESTIMATE: f64 = 2.23;
const SPHERE_OVERHEAD_ESTIMATE_S: f64 = 15.0;

/// Poses of a run after which its own pace replaces the plan's prediction (the first includes
/// the approach to the first sphere).
const POSES_BEFORE_OWN_PACE: u32 = 3;

/// The campaign's progress, into the status every API watcher sees, and into the log.
struct StatusProgress<'a> {
    shared: &'a Shared,
    /// The wall clock when this run started (its robot clock is `Shared::run_started`, from
    /// which a status derives the run's robot time), and the poses it has finished.
    started_wall: std::time::Instant,
    finished: u32,
    sphere_span: Option<tracing::span::EnteredSpan>,
    /// The plan's predicted robot time a pose, and a sphere besides its poses
    /// ([`crate::campaign::estimate`]).
    per_pose_s: f64,
    per_sphere_s: f64,
    /// The spheres with poses left when this run began.
    with_poses_left: [bool; 3],
}

/// The spheres whose approach, contact and pull-off are still ahead, `current` the 1-based
/// sphere under way (0: none yet): those after it with poses left.
fn spheres_ahead(with_poses_left: [bool; 3], current: u32) -> u32 {
    (1..=3u32)
        .filter(|&sphere| sphere > current && with_poses_left[sphere as usize - 1])
        .count() as u32
}

impl<'a> StatusProgress<'a> {
    fn new(
        shared: &'a Shared,
        predicted: &crate::campaign::estimate::RobotTime,
        with_poses_left: [bool; 3],
    ) -> Self {
        shared
            .run_started
            .store(shared.telemetry.robot_time().to_bits(), Ordering::Relaxed);
        let progress = Self {
            shared,
            started_wall: std::time::Instant::now(),
            finished: 0,
            sphere_span: None,
            per_pose_s: predicted
                .per_pose_s()
                .unwrap_or(ROBOT_SECONDS_PER_POSE_ESTIMATE),
            per_sphere_s: predicted
                .per_sphere_s()
                .unwrap_or(SPHERE_OVERHEAD_ESTIMATE_S),
            with_poses_left,
        };
        progress.update_estimates();
        progress
    }

    fn update_estimates(&self) {
        let started = f64::from_bits(self.shared.run_started.load(Ordering::Relaxed));
        let robot_time = self.shared.telemetry.robot_time() - started;
        let wall_time = self.started_wall.elapsed().as_secs_f64();
        let (finished, own_pace) = (self.finished, self.finished >= POSES_BEFORE_OWN_PACE);
        let (per_pose_s, per_sphere_s) = (self.per_pose_s, self.per_sphere_s);
        let with_poses_left = self.with_poses_left;
        self.shared.status.send_modify(|s| {
            let left = s.planned.saturating_sub(s.recorded + s.skipped);
            let per_pose = if own_pace {
                robot_time / f64::from(finished)
            } else {
                per_pose_s
            };
            // The spheres not begun yet still have their approaches and contacts ahead.
            let spheres_ahead = spheres_ahead(with_poses_left, s.sphere);
            s.remaining_robot_time = per_pose * f64::from(left)
                + per_sphere_s * f64::from(if left > 0 { spheres_ahead } else { 0 });
            s.remaining_wall_time = if finished > 0 {
                wall_time / f64::from(finished) * f64::from(left)
            } else {
                0.0
            };
        });
    }
}

impl Progress for StatusProgress<'_> {
    fn sphere_started(&mut self, sphere: usize, poses: usize) {
        self.sphere_span = None;
        self.sphere_span = Some(tracing::info_span!("sphere", number = sphere + 1).entered());
        tracing::info!("{poses} poses to go on sphere {}", sphere + 1);
        self.shared
            .status
            .send_modify(|s| s.sphere = sphere as u32 + 1);
        self.update_estimates();
    }

    fn pose_finished(&mut self, key: PoseKey, recorded: bool) {
        self.finished += 1;
        self.shared.status.send_modify(|s| {
            if recorded {
                s.recorded += 1;
            } else {
                s.skipped += 1;
            }
            s.last_sequence += 1;
        });
        if !recorded {
            tracing::warn!(
                "pose {} of sphere {} skipped",
                key.index + 1,
                key.sphere + 1
            );
        } else {
            tracing::debug!(
                "pose {} of sphere {} recorded",
                key.index + 1,
                key.sphere + 1
            );
        }
        self.update_estimates();
    }

    fn fault(&mut self, what: &str) {
        tracing::warn!("fault: {what}");
        self.shared
            .status
            .send_modify(|s| s.last_error = what.to_owned());
    }
}

/// A tracker campaign's progress, into the status and the log: its configurations measured
/// and skipped, and the robot time left at this run's own pace.
struct TrackerProgress<'a> {
    shared: &'a Shared,
    started_wall: std::time::Instant,
    finished: u32,
}

impl<'a> TrackerProgress<'a> {
    fn new(shared: &'a Shared) -> Self {
        shared
            .run_started
            .store(shared.telemetry.robot_time().to_bits(), Ordering::Relaxed);
        Self {
            shared,
            started_wall: std::time::Instant::now(),
            finished: 0,
        }
    }
}

impl Progress for TrackerProgress<'_> {
    fn pose_finished(&mut self, key: PoseKey, recorded: bool) {
        // The tracker campaign names its points by group and index in the pose key's fields.
        let (group, point) = (key.sphere + 1, key.index + 1);
        if recorded {
            tracing::debug!("configuration {point} of group {group} measured");
        } else {
            tracing::warn!("configuration {point} of group {group} skipped");
        }
        self.finished += 1;
        let started = f64::from_bits(self.shared.run_started.load(Ordering::Relaxed));
        let robot_time = self.shared.telemetry.robot_time() - started;
        let wall_time = self.started_wall.elapsed().as_secs_f64();
        let finished = f64::from(self.finished);
        self.shared.status.send_modify(|s| {
            if recorded {
                s.recorded += 1;
            } else {
                s.skipped += 1;
            }
            let left = f64::from(s.planned.saturating_sub(s.recorded + s.skipped));
            s.remaining_robot_time = robot_time / finished * left;
            s.remaining_wall_time = wall_time / finished * left;
        });
    }

    fn fault(&mut self, what: &str) {
        tracing::warn!("fault: {what}");
        self.shared
            .status
            .send_modify(|s| s.last_error = what.to_owned());
    }
}

/// What a campaign's store holds, for the status.
#[derive(Clone, Copy, Debug, Default)]
struct PoseCounts {
    planned: u32,
    recorded: u32,
    skipped: u32,
    last_sequence: u64,
    /// The spheres with a pose still to record: those a run will visit (a resumed campaign's
    /// finished spheres, and a plan's empty ones, have no approach ahead). Unread, every
    /// sphere counts: the remaining time errs long.
    with_poses_left: [bool; 3],
}

impl PoseCounts {
    /// A tracker campaign's configurations (no spheres, no pose sequence).
    fn of_tracker(store: &Store) -> Self {
        let rows = store.tracker_rows().unwrap_or_default();
        let count = |status| rows.iter().filter(|p| p.status == status).count() as u32;
        Self {
            planned: rows.len() as u32,
            recorded: count(PoseStatus::Recorded),
            skipped: count(PoseStatus::Skipped),
            last_sequence: 0,
            with_poses_left: [false; 3],
        }
    }

    fn of(store: &Store) -> Self {
        let read = store.poses();
        let with_poses_left = read.as_ref().map_or([true; 3], |rows| {
            let mut left = [false; 3];
            for row in rows {
                if row.status == PoseStatus::Pending && row.planned.key.sphere < 3 {
                    left[row.planned.key.sphere] = true;
                }
            }
            left
        });
        let poses = read.unwrap_or_default();
        let count = |status| poses.iter().filter(|p| p.status == status).count() as u32;
        Self {
            planned: poses.len() as u32,
            recorded: count(PoseStatus::Recorded),
            skipped: count(PoseStatus::Skipped),
            last_sequence: store.last_sequence().unwrap_or(0),
            with_poses_left,
        }
    }
}

/// The status at start: the last campaign as its store left it, so a restarted daemon shows
/// what it holds, not "0 of 0".
fn last_campaign_status(root: &Path) -> Status {
    let mut status = Status {
        state: DaemonState::Idle as i32,
        ..Status::default()
    };
    let Some(name) = latest_campaign(root) else {
        return status;
    };
    let folder = root.join(&name);
    if let Ok(store) = Store::open_read_only(&folder.join(STORE_FILE)) {
        let tracker = store.has_tracker_plan().unwrap_or(false);
        let counts = if tracker {
            PoseCounts::of_tracker(&store)
        } else {
            PoseCounts::of(&store)
        };
        let kind = if tracker {
            CampaignKind::Tracker
        } else {
            CampaignKind::Spheres
        };
        status.kind = proto_kind(kind) as i32;
        status.planned = counts.planned;
        status.recorded = counts.recorded;
        status.skipped = counts.skipped;
        status.last_sequence = counts.last_sequence;
        status.outcome = match store.campaign_status() {
            Ok(Some(CampaignStatus::Running)) => OUTCOME_INTERRUPTED.to_owned(),
            Ok(Some(done)) => done.to_string(),
            _ => String::new(),
        };
        status.calibrated = folder.join(model_file(kind)).is_file();
    }
    status.campaign = name;
    status
}

/// How often the monitor looks at the link and the progress.
const MONITOR_PERIOD: Duration = Duration::from_millis(100);

/// Logs the robot link's changes (within a monitor period of the loop noticing), and keeps
/// systemd's STATUS= line on the campaign's progress; ends when `done` is set.
fn start_monitor(
    shared: Arc<Shared>,
    done: Arc<AtomicBool>,
    max_lost_cycles: u32,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("selfcal-monitor".into())
        .spawn(move || {
            let mut was_lost = false;
            let mut last_line = String::new();
            while !done.load(Ordering::Relaxed) {
                let lost = shared.telemetry.link_lost();
                if lost && !was_lost {
                    tracing::warn!(
                        "robot link lost: no robot state for more than {max_lost_cycles} cycles; \
                         a campaign waits for it and a start is refused until it is back \
                         (is the robot side running and its address the configured one?)"
                    );
                } else if !lost && was_lost {
                    tracing::info!(
                        "robot link back: {}",
                        super::shared::session_name(shared.telemetry.session())
                    );
                }
                was_lost = lost;
                let line = status_line(&shared.status.borrow(), lost);
                if line != last_line {
                    notify::status(&line);
                    last_line = line;
                }
                std::thread::sleep(MONITOR_PERIOD);
            }
        })
}

/// systemd's one-line status: the state, the campaign's progress and what is wrong.
fn status_line(status: &Status, link_lost: bool) -> String {
    let state = DaemonState::try_from(status.state).unwrap_or(DaemonState::Idle);
    let verb = if state == DaemonState::Running {
        "running"
    } else {
        "aborting"
    };
    let mut line = match state {
        DaemonState::Running | DaemonState::Aborting
            if status.kind == ProtoKind::Tracker as i32 =>
        {
            format!(
                "{verb} tracker campaign {}: {} of {} configurations measured, {} skipped, about {:.0} min of robot time left",
                status.campaign,
                status.recorded,
                status.planned,
                status.skipped,
                status.remaining_robot_time / 60.0
            )
        }
        DaemonState::Running | DaemonState::Aborting => format!(
            "{verb} campaign {}: sphere {} of 3, {} of {} poses recorded, {} skipped, about {:.0} min of robot time left",
            status.campaign,
            status.sphere,
            status.recorded,
            status.planned,
            status.skipped,
            status.remaining_robot_time / 60.0
        ),
        DaemonState::Calibrating => format!("calibrating campaign {}", status.campaign),
        DaemonState::Stopping => "stopping safely".to_owned(),
        _ => "idle".to_owned(),
    };
    if link_lost {
        line.push_str("; robot link lost");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::spheres_ahead;

    #[test]
    fn only_spheres_after_the_current_one_with_poses_left_are_ahead() {
        // The whole grid from the start: three approaches ahead, then two, one, none.
        assert_eq!(spheres_ahead([true; 3], 0), 3);
        assert_eq!(spheres_ahead([true; 3], 1), 2);
        assert_eq!(spheres_ahead([true; 3], 3), 0);
        // A plan with no pose on sphere 2: it is never approached.
        assert_eq!(spheres_ahead([true, false, true], 0), 2);
        assert_eq!(spheres_ahead([true, false, true], 1), 1);
        // A campaign resumed on sphere 3: the first two are done.
        assert_eq!(spheres_ahead([false, false, true], 0), 1);
        assert_eq!(spheres_ahead([false; 3], 0), 0);
    }
}
