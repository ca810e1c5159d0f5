//! What the daemon's threads share: the supervisor, the API and the signal thread each hold
//! one [`Shared`], and a campaign starts when the API or a signal sends a [`StartRequest`].
//! Its own module so that none of them imports another's.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex, RwLock};

use tokio::sync::{oneshot, watch};

use super::proto::{DaemonState, Status};
use crate::calib::laser::TrackerPlan;
use crate::campaign::plan_file::SweepPlan;
use crate::config::{Config, ConfigError};
use crate::control::Telemetry;
use crate::hal::SessionState;
use crate::run::RunError;
use crate::store::{PointKey, PoseKey, STORE_FILE, StoreError};

/// Prefix of the campaign folders the daemon creates under the store path, followed by the
/// campaign's number (1, 2, ...; six digits).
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

/// Why a campaign did not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("campaign {campaign} is running: abort it first (AbortCampaign, selfcal ctl abort)")]
    Busy { campaign: String },
    #[error("the daemon is stopping")]
    Stopping,
    #[error("cannot start campaign {name}: {source}")]
    Resume { name: String, source: ResumeError },
    #[error("cannot start campaign {name}: {source}")]
    Open { name: String, source: RunError },
    #[error(
        "campaign {name} is unfinished and would be resumed with its own poses, not the plan: start the plan as a new campaign (new_campaign), or resume {name} without one"
    )]
    PlanWouldResume { name: String },
    #[error(
        "campaign {name} is an unfinished {stored} campaign: resume it as one, or start the {requested} campaign as a new one (new_campaign)"
    )]
    OtherKind {
        name: String,
        stored: &'static str,
        requested: &'static str,
    },
    #[error(
        "no tracker is configured: set [tracker] in the configuration (kind \"grpc\" and the bridge's address; docs/TRACKER.md) and reload"
    )]
    NoTracker,
    #[error("cannot start tracker campaign {name}: {source}")]
    Tracker {
        name: String,
        source: crate::tracker::TrackerError,
    },
}

/// Why an unfinished campaign cannot be resumed by the daemon as it runs now.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("its stored configuration does not load ({0}); start a new campaign")]
    StoredConfig(ConfigError),
    #[error(
        "campaign {name} was started with another robot, tool or cell than the daemon runs \
         now; start a new campaign (StartCampaign with new_campaign)"
    )]
    OtherCell { name: String },
}

/// Why a campaign named in a request has no folder.
#[derive(Debug, thiserror::Error)]
pub enum FolderError {
    #[error("no campaign has been run yet")]
    NoneYet,
    #[error("{0:?} is not a campaign name")]
    NotAName(String),
    #[error("there is no campaign {0:?}")]
    Missing(String),
}

/// Longest campaign name looked up (a file name's limit on Linux) [bytes].
const MAX_NAME_BYTES: usize = 255;

/// A started campaign.
pub(crate) struct Started {
    pub campaign: String,
    pub resumed: bool,
    pub planned: usize,
    /// The planned poses the robot cannot reach, with the reason (skipped before it moves).
    pub unreachable: Vec<(PoseKey, String)>,
    /// A tracker campaign's configurations beyond a joint limit, likewise.
    pub refused_points: Vec<(PointKey, String)>,
}

/// A request to start (or resume) a campaign, and where to say how it went.
pub(crate) struct StartRequest {
    pub new_campaign: bool,
    pub poses_per_sphere: Option<usize>,
    /// The poses to record instead of the grid's: a new campaign only.
    pub plan: Option<SweepPlan>,
    /// A tracker campaign instead of the spheres', with its plan (`None`: the paper's, or a
    /// resumed campaign's own).
    pub tracker: Option<TrackerStart>,
    pub reply: Option<oneshot::Sender<Result<Started, StartError>>>,
}

/// A tracker campaign's start: its plan, when one is pushed (a new campaign only).
pub(crate) struct TrackerStart {
    pub plan: Option<TrackerPlan>,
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
    /// The configuration in effect: the one started with, or the last reloaded (SIGHUP); each
    /// campaign starts with the one in effect then.
    pub config: RwLock<Config>,
    /// Set when the daemon closes: streams end, so the API can drain.
    pub closing: watch::Sender<bool>,
    /// Pose streams open now (each is a thread).
    pub pose_streams: std::sync::atomic::AtomicUsize,
    /// The supervisor saw the loop's heartbeat stand still (a hung robot driver).
    pub loop_stalled: AtomicBool,
    /// The robot clock when the running campaign's run began (f64 bits; NaN when none runs),
    /// so a status tells its robot time so far at any moment, not only at the last pose.
    pub run_started: std::sync::atomic::AtomicU64,
}

impl Shared {
    /// Claims the one campaign slot: `Err` with the reason when a campaign is running or the
    /// daemon is stopping. The abort flag is cleared here, before the stop check, so a stop
    /// signal (which sets `stopping` first, then `abort`) is either seen here or lands on the
    /// new campaign: never lost.
    pub fn claim(&self) -> Result<(), StartError> {
        if self
            .busy
            .compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst)
            .is_err()
        {
            let campaign = self.status.borrow().campaign.clone();
            return Err(StartError::Busy { campaign });
        }
        self.abort.store(false, Ordering::SeqCst);
        if self.stopping.load(Ordering::SeqCst) {
            self.release();
            return Err(StartError::Stopping);
        }
        Ok(())
    }

    pub fn release(&self) {
        self.busy.store(false, Ordering::SeqCst);
    }

    /// Asks the running (or starting) campaign to abort; false when there is none to abort
    /// (none running, or it is being calibrated: the recording is over).
    pub fn request_abort(&self) -> bool {
        if !self.busy.load(Ordering::SeqCst)
            || self.status.borrow().state == DaemonState::Calibrating as i32
        {
            return false;
        }
        self.abort.store(true, Ordering::SeqCst);
        self.set_state(DaemonState::Aborting);
        true
    }

    /// The state after a step of a campaign: STOPPING, once set, stays.
    pub(crate) fn set_state(&self, state: DaemonState) {
        self.status.send_modify(|s| {
            if s.state != DaemonState::Stopping as i32 {
                s.state = state as i32;
            }
        });
    }

    /// The configuration in effect (the last one reloaded).
    pub fn running_config(&self) -> Config {
        match self.config.read() {
            Ok(config) => config.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    pub fn status_now(&self) -> Status {
        let mut status = self.status.borrow().clone();
        status.heartbeat = self.telemetry.heartbeat();
        status.robot_time = self.telemetry.robot_time();
        status.external_force = self.telemetry.external_force();
        let started = f64::from_bits(self.run_started.load(Ordering::Relaxed));
        if started.is_finite() {
            status.campaign_robot_time = (status.robot_time - started).max(0.0);
        }
        status.session = if self.loop_stalled.load(Ordering::Relaxed) {
            "stalled".to_owned()
        } else if self.telemetry.link_lost() {
            "lost".to_owned()
        } else {
            session_name(self.telemetry.session()).to_owned()
        };
        status
    }

    /// The folder of campaign `name` (empty: the current or last one).
    pub fn campaign_folder(&self, name: &str) -> Result<(String, PathBuf), FolderError> {
        let name = if name.is_empty() {
            let current = self.status.borrow().campaign.clone();
            if current.is_empty() {
                latest_campaign(&self.store_root).ok_or(FolderError::NoneYet)?
            } else {
                current
            }
        } else {
            name.to_owned()
        };
        // The names this daemon gives are short; a name a file system would refuse is no
        // campaign, and comes back in the error only as an excerpt.
        if name.contains(['/', '\\', '\0']) || name.starts_with('.') || name.len() > MAX_NAME_BYTES
        {
            return Err(FolderError::NotAName(crate::text::excerpt(&name)));
        }
        let folder = self.store_root.join(&name);
        if !folder.join(STORE_FILE).is_file() {
            return Err(FolderError::Missing(crate::text::excerpt(&name)));
        }
        Ok((name, folder))
    }
}

/// The campaign folders under `root` with their numbers (`campaign-000042` is 42).
fn campaigns(root: &Path) -> Vec<(u64, String)> {
    let Ok(entries) = std::fs::read_dir(root) else {
        return Vec::new();
    };
    entries
        .filter_map(|entry| entry.ok())
        .filter(|entry| entry.path().join(STORE_FILE).is_file())
        .filter_map(|entry| entry.file_name().into_string().ok())
        .filter_map(|name| {
            let number = name.strip_prefix(CAMPAIGN_PREFIX)?.parse().ok()?;
            Some((number, name))
        })
        .collect()
}

/// The newest campaign under `root`: the highest number, whatever the clock said when each
/// was started (a clock stepped back at boot must not make an old campaign the latest).
pub fn latest_campaign(root: &Path) -> Option<String> {
    campaigns(root).into_iter().max().map(|(_, name)| name)
}

/// The name of the next new campaign under `root`.
pub(crate) fn next_campaign_name(root: &Path) -> String {
    let next = campaigns(root)
        .into_iter()
        .map(|(n, _)| n)
        .max()
        .unwrap_or(0)
        + 1;
    format!("{CAMPAIGN_PREFIX}{next:06}")
}

/// Reads the token file: its first line, which must not be empty. A file other users can
/// read holds no secret: one open to others (or writable by its group) is refused, as ssh
/// refuses such a key; its group may read it (0640, a systemd credential's 0440).
pub fn read_token(path: &Path) -> Result<String, ServiceError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path)
        .map_err(|e| ServiceError::Token {
            path: path.to_owned(),
            reason: e.to_string(),
        })?
        .permissions()
        .mode();
    if mode & 0o027 != 0 {
        return Err(ServiceError::Token {
            path: path.to_owned(),
            reason: format!(
                "other users can read or write it (mode {:04o}): make it the owner's alone with `chmod 600 {}` (0640 for a group that reads it)",
                mode & 0o7777,
                path.display()
            ),
        });
    }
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

pub(crate) fn session_name(session: SessionState) -> &'static str {
    match session {
        SessionState::CommandingActive => "commanding",
        SessionState::CommandingWait => "commanding-wait",
        SessionState::MonitoringReady | SessionState::MonitoringWait => "monitoring",
        SessionState::Idle => "idle",
    }
}
