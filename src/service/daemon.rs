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

use super::proto::{DaemonState, Status};
use super::shared::{
    ResumeError, ServiceError, Shared, StartError, StartRequest, latest_campaign,
    next_campaign_name, read_token,
};
use super::{notify, realtime};
use crate::campaign::{self, Campaign, CampaignError, Progress};
use crate::config::{Autostart, Config};
use crate::control::{self, ControlHandle, LOOP_STALL, StallWatch};
use crate::run::{
    AnyBackend, OpenCampaign, Opening, backend_from_config, loop_settings, open_campaign,
};
use crate::store::{CampaignStatus, Contents, EventKind, PoseKey, PoseStatus, STORE_FILE, Store};

/// The status's outcome of a campaign that ended in an error (the others are the store's
/// [`CampaignStatus`] words).
const OUTCOME_FAILED: &str = "failed";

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
        eprintln!("selfcal: warning: {warning}");
    }
    let backend = backend_from_config(&config).map_err(|e| ServiceError::Backend(e.to_string()))?;
    serve(config_path, config, token, backend)
}

fn serve(
    config_path: &Path,
    config: Config,
    token: Option<String>,
    backend: AnyBackend,
) -> Result<(), ServiceError> {
    let settings = loop_settings(&config, false);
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
        config: RwLock::new(config.clone()),
        closing: watch::Sender::new(false),
        pose_streams: std::sync::atomic::AtomicUsize::new(0),
        loop_stalled: AtomicBool::new(false),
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
        eprintln!(
            "selfcal: the API did not close within {} s; closing its connections",
            API_DRAIN.as_secs()
        );
    }
    runtime.shutdown_timeout(Duration::from_secs(1));
    done.store(true, Ordering::Relaxed);
    if let Some(watchdog) = watchdog {
        let _ = watchdog.join();
    }
    let (backend, stats, campaign, root) = outcome??;
    let robot_time = shared.telemetry.robot_time();
    let detail = format!(
        "{}; robot time {robot_time:.3} s; {} cycles, {} lost",
        backend.last_word(),
        stats.cycles,
        stats.lost_cycles
    );
    eprintln!("selfcal: stopped: {detail}");
    if !campaign.is_empty() {
        let path = root.join(&campaign).join(STORE_FILE);
        if let Ok(mut store) = Store::open(&path) {
            let _ = store.event(robot_time, EventKind::ServiceStop, None, &detail);
            let _ = store.flush();
        }
    }
    Ok(())
}

/// Runs campaigns on request and keeps the loop's event ring drained between them.
struct Supervisor {
    config: Config,
    control: ControlHandle<AnyBackend>,
    shared: Arc<Shared>,
    /// The loop's heartbeat, watched between campaigns: the status says when it stalls.
    stall_watch: StallWatch,
}

impl Supervisor {
    fn run(&mut self, requests: Receiver<StartRequest>, autostart: Autostart) {
        let resume = autostart != Autostart::Never
            && latest_campaign(&self.shared.store_root)
                .and_then(|name| self.unfinished(&name))
                .is_some();
        if (resume || autostart == Autostart::Always) && self.shared.claim().is_ok() {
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
            if let Some(reply) = request.reply {
                let _ = reply.send(Err(StartError::Stopping));
            }
            self.shared.release();
            return;
        }
        self.config = self.shared.running_config();
        let resume = if request.new_campaign {
            None
        } else {
            latest_campaign(&self.shared.store_root).and_then(|name| self.unfinished(&name))
        };
        let resumed = resume.is_some();
        let name = resume.unwrap_or_else(|| next_campaign_name(&self.shared.store_root));
        let folder = self.shared.store_root.join(&name);
        let scenario = match &self.config.backend {
            crate::config::BackendConfig::Sim(sim) => sim.scenario.clone(),
            crate::config::BackendConfig::FriUdp(_) => None,
        };
        let poses = if resumed {
            None
        } else {
            request.poses_per_sphere
        };
        // A resumed campaign goes on with the process it was started with, whatever has been
        // reloaded since: one campaign, one set of parameters.
        let config = if resumed {
            self.resume_config(&name, &folder)
                .map_err(|source| StartError::Resume {
                    name: name.clone(),
                    source,
                })
        } else {
            Ok(self.config.clone())
        };
        let opened = config.and_then(|config| {
            let opening = if resumed {
                Opening::Resume
            } else {
                Opening::New
            };
            open_campaign(&folder, &config, opening, poses, None, scenario.as_deref())
                .map(|opened| (opened, config))
                .map_err(|source| StartError::Open {
                    name: name.clone(),
                    source,
                })
        });
        let (opened, config) = match opened {
            Ok(opened) => opened,
            Err(refused) => {
                self.report_error(&refused.to_string());
                if let Some(reply) = request.reply {
                    let _ = reply.send(Err(refused));
                }
                self.shared.release();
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
        self.run_campaign(&name, &folder, opened, &config);
        self.shared.set_state(DaemonState::Idle);
        self.shared.status.send_modify(|s| s.sphere = 0);
        self.shared.release();
    }

    /// Puts the opened campaign in the status (before StartCampaign answers, so a stream asked
    /// for right after finds it).
    fn announce(&self, name: &str, folder: &Path, opened: &OpenCampaign) {
        let counts = opened.store.poses().map(|poses| {
            let recorded = poses
                .iter()
                .filter(|p| p.status == PoseStatus::Recorded)
                .count();
            let skipped = poses
                .iter()
                .filter(|p| p.status == PoseStatus::Skipped)
                .count();
            (recorded as u32, skipped as u32)
        });
        let last_sequence = opened.store.last_sequence().unwrap_or(0);
        let (recorded, skipped) = counts.unwrap_or((0, 0));
        let state = if self.shared.abort.load(Ordering::SeqCst) {
            DaemonState::Aborting
        } else {
            DaemonState::Running
        };
        self.shared.set_state(state);
        self.shared.status.send_modify(|s| {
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

    fn run_campaign(&mut self, name: &str, folder: &Path, opened: OpenCampaign, config: &Config) {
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
                    .send_modify(|s| s.outcome = CampaignStatus::Aborted.to_string());
            }
            Ok(summary) => {
                eprintln!(
                    "selfcal: campaign {name} complete: {} recorded, {} skipped",
                    summary.recorded, summary.skipped
                );
                self.shared
                    .status
                    .send_modify(|s| s.outcome = CampaignStatus::Complete.to_string());
                if self.config.service.calibrate && !self.shared.stopping.load(Ordering::Relaxed) {
                    self.calibrate(name, folder, config);
                }
            }
            Err(e) => {
                self.report_error(&format!("campaign {name} failed: {e}"));
                self.shared
                    .status
                    .send_modify(|s| s.outcome = OUTCOME_FAILED.to_owned());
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

    fn calibrate(&mut self, name: &str, folder: &Path, config: &Config) {
        self.shared
            .status
            .send_modify(|s| s.state = DaemonState::Calibrating as i32);
        let fitted = crate::calib::pipeline::calibrate_store(
            folder,
            Some(config.clone()),
            &crate::calib::pipeline::MethodSpec::Ours,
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
