//! Putting a campaign together: the configuration, the robot (a backend built from the
//! configuration), the control loop, the store and the campaign. The dry-run, the daemon and
//! `selfcal sim-robot` all go through here, so a backend is built in one place
//! ([`backend`]) and a campaign is opened (or resumed) in one.
//!
//! - [`backend`]: the simulated cell and the robot backends, from the configuration.
//! - [`robot_process`]: the dry-run's robot in its own process, over UDP on loopback.
//! - [`dry_run`]: `selfcal dry-run`, the campaign against the built-in simulator, then its
//!   calibration and validation.
//! - [`sim_robot`]: `selfcal sim-robot`, the simulated cell served over UDP.

pub mod backend;
pub mod dry_run;
pub mod robot_process;
pub mod sim_robot;

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::calib::laser::TrackerPlan;
use crate::campaign::plan_file::SweepPlan;
use crate::campaign::{CampaignError, CampaignSettings, Plan};
use crate::config::Config;
use crate::control::LoopSettings;
use crate::sim::{Scenario, ScenarioError, SimError};
use crate::store::{
    CampaignPlan, CampaignStatus, Contents, EventKind, PointKey, STORE_FILE, Store, StoreError,
    TrackerGroup,
};

pub use backend::{
    AnyBackend, CellTracker, TrackerSource, backend_from_config, scenario_of, simulator_of,
};

/// A flag set by the first SIGINT or SIGTERM: a command that runs until stopped checks it
/// and stops safely. A second signal exits at once with status 128 + the signal, whatever the
/// command is doing (the robot side holds when commands stop).
pub fn stop_on_signals() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>, RunError> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first, so it sees the flag as the first signal left it.
        signal_hook::flag::register_conditional_shutdown(
            signal,
            128 + signal,
            std::sync::Arc::clone(&stop),
        )
        .map_err(RunError::Signals)?;
        signal_hook::flag::register(signal, std::sync::Arc::clone(&stop))
            .map_err(RunError::Signals)?;
    }
    Ok(stop)
}

/// Why a campaign could not be put together or run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Campaign(#[from] CampaignError),
    #[error("cannot create the campaign folder {path}: {source}")]
    Folder {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start the robot side: {0}")]
    Robot(String),
    #[error("cannot listen on {address}: {source}")]
    Listen {
        address: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot install the signal handlers: {0}")]
    Signals(std::io::Error),
    #[error("--resume {folder}: no campaign store ({store}) in that folder")]
    NothingToResume { folder: PathBuf, store: PathBuf },
    #[error(
        "{requested} poses per sphere: the sweep has {grid} a sphere; ask for 1 to {grid}, or none for all of them"
    )]
    PosesOutOfRange { requested: usize, grid: usize },
    #[error(
        "{requested} poses per sphere cannot be calibrated: the fit needs at least {minimum} a sphere to determine its unknowns; ask for more, or run with --no-calibrate"
    )]
    TooFewToCalibrate { requested: usize, minimum: usize },
    #[error("cannot resume {path}: {reason}; nothing was written to it")]
    CannotResume { path: PathBuf, reason: String },
    #[error("the campaign's recordings are kept in {store}, but its calibration failed: {source}")]
    Calibration {
        store: PathBuf,
        // Boxed: a calibration's error is large, and every RunError would carry its size.
        source: Box<crate::calib::CalibError>,
    },
    #[error("validation failed: {0}")]
    Validation(Box<crate::calib::CalibError>),
    #[error("the tracker plan: {0}")]
    Plan(Box<crate::calib::CalibError>),
    #[error(transparent)]
    SweepPlan(#[from] crate::campaign::plan_file::PlanError),
    #[error(
        "sphere {sphere} of the plan has {poses} poses: the fit needs at least {minimum} on each of the three spheres; add poses, or record only, without calibrating"
    )]
    PlanTooSmall {
        sphere: usize,
        poses: usize,
        minimum: usize,
    },
    #[error(
        "{path} holds a campaign of {stored}, not {requested}: resume it as it is, or start a new one"
    )]
    PlanMismatch {
        path: PathBuf,
        stored: String,
        requested: String,
    },
    #[error("cannot start the control thread: {0}")]
    Thread(std::io::Error),
    #[error(
        "{path} holds a {stored} campaign, not a {requested} one: resume it as it is, or start a new campaign"
    )]
    OtherKind {
        path: PathBuf,
        stored: &'static str,
        requested: &'static str,
    },
    #[error(
        "{path} holds a campaign of {stored} poses per sphere, not {requested}: resume it without --poses-per-sphere, or start a new one"
    )]
    PosesMismatch {
        path: PathBuf,
        stored: String,
        requested: usize,
    },
    #[error(
        "{path} holds a campaign started with seed {stored}, not {requested}: resume it without --seed, or start a new one"
    )]
    SeedMismatch {
        path: PathBuf,
        stored: u64,
        requested: u64,
    },
}

/// The control loop's settings for `config`'s cell: its link limits, on the robot's clock or a
/// virtual one.
pub fn loop_settings(config: &Config, virtual_clock: bool) -> LoopSettings {
    LoopSettings {
        model: config.robot_model(),
        max_lost_cycles: config.link.max_lost_cycles,
        receive_timeout_periods: config.link.receive_timeout_periods,
        hold_impedance: crate::hal::Impedance::uniform(
            config.process.hold_stiffness,
            config.process.rotational_stiffness,
            config.process.damping_ratio,
        ),
        virtual_clock,
    }
}

/// A campaign folder opened for running: its store, its plan, and the cell and seed it was
/// started with (a resumed campaign keeps its own, whatever is asked now).
pub struct OpenCampaign {
    pub store: Store,
    pub store_path: PathBuf,
    pub plan: Plan,
    pub seed: u64,
    pub scenario: Scenario,
    pub scenario_text: String,
    /// For a resumed campaign, how its last run ended: `Running` if it never said (a kill,
    /// a crash, a power cut), `Aborted` after a safe stop.
    pub resumed: Option<CampaignStatus>,
}

/// Whether a campaign folder is to hold a new campaign or go on with the one it holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Opening {
    /// A new campaign (a store with our tables and no campaign yet is taken over).
    New,
    /// The campaign the store holds; anything else is refused before a byte is written.
    Resume,
}

/// The fewest poses a sphere a campaign that is to be calibrated may have: with 3 or 4 of the
/// paper's cell's grid the identification Jacobian is rank-deficient (rank 24 of 27 unknowns,
/// measured), so the campaign would run to its end only to be refused.
pub const MIN_POSES_TO_CALIBRATE: usize = 5;

/// Checks a reduced sweep's size against `config`'s grid: 1 to all of it (`None`: all).
pub fn check_poses_per_sphere(requested: Option<usize>, config: &Config) -> Result<(), RunError> {
    let grid = config.process.sweep.len();
    match requested {
        Some(requested) if requested == 0 || requested > grid => {
            Err(RunError::PosesOutOfRange { requested, grid })
        }
        _ => Ok(()),
    }
}

/// Checks that `store_path` holds a campaign to go on with, reading it only.
fn check_resumable(store_path: &Path) -> Result<(), RunError> {
    let reason = match Store::inspect(store_path)? {
        Contents::Campaign(_) => return Ok(()),
        Contents::Missing => "there is no store".to_owned(),
        Contents::Empty | Contents::NoCampaign => {
            "no campaign was started in it (a start stopped before its first write); start a new one".to_owned()
        }
        Contents::Foreign(reason) => format!("it is not a selfcal campaign store ({reason})"),
    };
    Err(RunError::CannotResume {
        path: store_path.to_owned(),
        reason,
    })
}

/// A campaign store opened (or created) and begun, before any plan.
pub struct OpenStore {
    pub store: Store,
    pub store_path: PathBuf,
    pub seed: u64,
    pub scenario: Scenario,
    pub scenario_text: String,
    pub resumed: Option<CampaignStatus>,
    pub poses_per_sphere: Option<usize>,
    /// The campaign's plan, when it runs one (a resumed campaign: the one its store holds).
    pub plan: Option<SweepPlan>,
}

/// Opens the store in `folder` for a new campaign or a resumed one ([`open_campaign`]'s
/// rules), writes its campaign row, and logs a resume.
pub fn open_store(
    folder: &Path,
    config: &Config,
    opening: Opening,
    poses_per_sphere: Option<usize>,
    plan: Option<&SweepPlan>,
    seed: Option<u64>,
    scenario: Option<&Path>,
) -> Result<OpenStore, RunError> {
    let store_path = folder.join(STORE_FILE);
    if opening == Opening::Resume {
        check_resumable(&store_path)?;
        // A damaged store is not resumed into: its recordings could not all be trusted.
        Store::open_read_only(&store_path)?.check_integrity()?;
    }
    crate::files::create_dir_all(folder).map_err(|source| RunError::Folder {
        path: folder.to_owned(),
        source,
    })?;
    let mut store = Store::open(&store_path)?;
    let stored_seed = store.campaign_seed()?;
    let configured_seed = config.backend.simulator_seed();
    let seed = match (stored_seed, seed) {
        (Some(stored), Some(requested)) if stored != requested => {
            return Err(RunError::SeedMismatch {
                path: store_path,
                stored,
                requested,
            });
        }
        (Some(stored), _) => stored,
        (None, Some(requested)) => requested,
        (None, None) => configured_seed,
    };
    // A resumed campaign runs in the cell it was started in, with its own sweep.
    let (stored_scenario, poses_per_sphere, plan) = if stored_seed.is_some() {
        let stored = store.campaign_poses_per_sphere()?;
        let stored_plan = match store.campaign_plan()? {
            Some(stored) => Some(SweepPlan::from_rows(
                &stored.origin,
                stored.record_hold_s,
                &store.poses()?,
            )),
            None => None,
        };
        check_same_sweep(
            &store_path,
            (stored, stored_plan.as_ref()),
            (poses_per_sphere, plan),
        )?;
        (store.campaign_scenario()?, stored, stored_plan)
    } else {
        (None, poses_per_sphere, plan.cloned())
    };
    let resumed = if stored_seed.is_some() {
        store.campaign_status()?
    } else {
        None
    };
    let (scenario, scenario_text) = scenario_of(scenario, stored_scenario)?;
    let centres = config.cell.sphere_centres.map(|c| [c.x, c.y, c.z]);
    let planned = plan.as_ref().map(SweepPlan::planned_poses);
    store.begin_campaign(
        seed,
        poses_per_sphere,
        plan.as_ref()
            .zip(planned.as_deref())
            .map(|(plan, poses)| CampaignPlan {
                origin: &plan.origin,
                record_hold_s: plan.record_hold_s,
                poses,
            }),
        &scenario_text,
        &config.text,
        &centres,
    )?;

    if let Some(previous) = resumed {
        let detail = match previous {
            CampaignStatus::Running => {
                "the last run was interrupted (it ended without a clean stop)"
            }
            CampaignStatus::Aborted => "the last run was aborted and stopped safely",
            CampaignStatus::Complete => "the campaign was complete",
        };
        store.event(0.0, EventKind::Resume, None, detail)?;
        store.set_status(CampaignStatus::Running)?;
    }
    Ok(OpenStore {
        store,
        store_path,
        seed,
        scenario,
        scenario_text,
        resumed,
        poses_per_sphere,
        plan,
    })
}

/// Refuses to resume a campaign with another sweep than its store's: `stored` and
/// `requested` are each a reduced grid's size and a plan (neither: the whole grid; nothing
/// requested: whatever is stored).
fn check_same_sweep(
    store_path: &Path,
    stored: (Option<usize>, Option<&SweepPlan>),
    requested: (Option<usize>, Option<&SweepPlan>),
) -> Result<(), RunError> {
    let describe = |(poses, plan): (Option<usize>, Option<&SweepPlan>)| match (poses, plan) {
        (_, Some(plan)) => match plan.record_hold_s {
            Some(hold) => format!(
                "{} poses from {}, recorded {hold} s each",
                plan.len(),
                plan.origin
            ),
            None => format!("{} poses from {}", plan.len(), plan.origin),
        },
        (Some(n), None) => format!("{n} poses per sphere"),
        (None, None) => "the full grid".to_owned(),
    };
    let mismatch = || RunError::PlanMismatch {
        path: store_path.to_owned(),
        stored: describe(stored),
        requested: describe(requested),
    };
    match (stored, requested) {
        (_, (None, None)) => Ok(()),
        ((stored, None), (Some(requested), None)) if stored != Some(requested) => {
            Err(RunError::PosesMismatch {
                path: store_path.to_owned(),
                stored: stored.map_or_else(|| "the full grid's".to_owned(), |n| n.to_string()),
                requested,
            })
        }
        ((_, Some(stored)), (None, Some(requested)))
            if stored.spheres != requested.spheres
                || stored.record_hold_s != requested.record_hold_s =>
        {
            Err(mismatch())
        }
        ((_, None), (_, Some(_))) | ((_, Some(_)), (Some(_), _)) => Err(mismatch()),
        _ => Ok(()),
    }
}

/// Refuses, before the robot moves, a plan with a sphere too small for the calibration (the
/// relative-distance fit measures every sphere).
pub fn check_plan_calibratable(plan: &SweepPlan) -> Result<(), RunError> {
    for (s, poses) in plan.spheres.iter().enumerate() {
        if poses.len() < MIN_POSES_TO_CALIBRATE {
            return Err(RunError::PlanTooSmall {
                sphere: s + 1,
                poses: poses.len(),
                minimum: MIN_POSES_TO_CALIBRATE,
            });
        }
    }
    Ok(())
}

/// Opens the campaign in `folder` and plans it, creating it for [`Opening::New`]:
/// `poses_per_sphere` (or a `plan`), `seed` and `scenario` apply to a new campaign; resuming
/// one with other values is an error.
pub fn open_campaign(
    folder: &Path,
    config: &Config,
    opening: Opening,
    poses_per_sphere: Option<usize>,
    plan: Option<&SweepPlan>,
    seed: Option<u64>,
    scenario: Option<&Path>,
) -> Result<OpenCampaign, RunError> {
    check_poses_per_sphere(poses_per_sphere, config)?;
    refuse_other_kind(folder, CampaignKind::Spheres)?;
    let OpenStore {
        mut store,
        store_path,
        seed,
        scenario,
        scenario_text,
        resumed,
        poses_per_sphere,
        plan,
    } = open_store(
        folder,
        config,
        opening,
        poses_per_sphere,
        plan,
        seed,
        scenario,
    )?;
    let mut settings = CampaignSettings::from_config(config);
    settings.poses_per_sphere = poses_per_sphere;
    settings.plan = plan;
    for sphere in 0..3 {
        if let Some(offset) = scenario.approach_offset(sphere) {
            settings.approach_offsets[sphere] = Vector3::from(offset);
        }
    }
    let plan = Plan::new(settings, &mut store)?;
    Ok(OpenCampaign {
        store,
        store_path,
        plan,
        seed,
        scenario,
        scenario_text,
        resumed,
    })
}

/// What a campaign measures: poses coupled to the spheres, or configurations for a tracker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CampaignKind {
    Spheres,
    Tracker,
}

impl CampaignKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Spheres => "sphere",
            Self::Tracker => "tracker",
        }
    }

    /// The kind of campaign the store in `folder` holds: a tracker campaign once its plan
    /// is stored; `None` when the folder holds no campaign store (what else it holds is for
    /// the opening to say) or one with neither plan.
    pub fn stored_in(folder: &Path) -> Result<Option<Self>, RunError> {
        let path = folder.join(STORE_FILE);
        if !path.is_file() || !matches!(Store::inspect(&path), Ok(Contents::Campaign(_))) {
            return Ok(None);
        }
        let store = Store::open_read_only(&path)?;
        Ok(if store.has_tracker_plan()? {
            Some(Self::Tracker)
        } else if store.has_planned_poses()? {
            Some(Self::Spheres)
        } else {
            None
        })
    }
}

/// Refuses, before a byte is written, to open the campaign in `folder` as `requested` when it
/// holds the other kind.
fn refuse_other_kind(folder: &Path, requested: CampaignKind) -> Result<(), RunError> {
    match CampaignKind::stored_in(folder)? {
        Some(stored) if stored != requested => Err(RunError::OtherKind {
            path: folder.join(STORE_FILE),
            stored: stored.name(),
            requested: requested.name(),
        }),
        _ => Ok(()),
    }
}

/// A tracker campaign's folder opened for running: its store and its plan (each arc's
/// configurations, then the calibration set's).
pub struct OpenTracker {
    pub store: Store,
    pub store_path: PathBuf,
    pub groups: Vec<TrackerGroup>,
    /// The planned configurations the robot cannot take, with the reason: stored as skipped
    /// (attempts 0) before the robot moves.
    pub refused: Vec<(PointKey, String)>,
    pub seed: u64,
    pub scenario: Scenario,
    pub resumed: Option<CampaignStatus>,
}

/// Opens the tracker campaign in `folder` ([`open_store`]'s rules) and plans it: `plan`, else
/// (resumed) the plan its store holds, else the paper's ([`TrackerPlan::paper`] on the nominal
/// model). A store holding a sphere campaign is refused before anything is written to it.
pub fn open_tracker_campaign(
    folder: &Path,
    config: &Config,
    opening: Opening,
    plan: Option<&TrackerPlan>,
    seed: Option<u64>,
    scenario: Option<&Path>,
) -> Result<OpenTracker, RunError> {
    refuse_other_kind(folder, CampaignKind::Tracker)?;
    let OpenStore {
        mut store,
        store_path,
        seed,
        scenario,
        resumed,
        ..
    } = open_store(folder, config, opening, None, None, seed, scenario)?;
    let stored = store.tracker_rows()?;
    let groups = match plan {
        Some(plan) => plan.store_groups(),
        None if !stored.is_empty() => TrackerGroup::from_rows(&stored),
        None => TrackerPlan::paper(
            &config.nominal_model(),
            seed ^ crate::calib::pipeline::LASER_PLAN_STREAM,
        )
        .store_groups(),
    };
    store.plan_tracker(&groups)?;
    let finished = store.tracker_finished()?;
    let refused = crate::calib::plan_file::refusals(&groups, &config.robot.limits.position);
    for (key, reason) in &refused {
        if !finished.contains(key) {
            store.skip_tracker_point(*key, 0, reason)?;
        }
    }
    Ok(OpenTracker {
        store,
        store_path,
        groups,
        refused,
        seed,
        scenario,
        resumed,
    })
}
