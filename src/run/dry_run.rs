//! The campaign against the built-in simulator: `selfcal dry-run`. [`run`] runs (or resumes)
//! it; [`calibrate_and_validate`] fits our method and the paper's to its recordings and
//! measures both with the simulated tracker, as the paper's Table 5 does.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use super::backend::{TRACKER_READINGS_STREAM, child_client, sim_backend, simulator_of};
use super::robot_process::{LOOPBACK_MAX_MISSED, RobotProcess};
use super::{
    OpenCampaign, OpenTracker, Opening, RunError, loop_settings, open_campaign,
    open_tracker_campaign,
};
use crate::calib::laser::{FrameErrors, LaserCalibration, TrackerMeasurements, laser_calibration};
use crate::calib::pipeline::{self, MethodSpec, StoreCalibration, Validation};
use crate::calib::plan_file::read_plan;
use crate::calib::validate::{PAPER_SPHERE, read_measurements};
use crate::calib::{CalibError, method::Method};
use crate::campaign::plan_file::SweepPlan;
use crate::campaign::tracker::{TrackerCampaign, TrackerSummary};
use crate::campaign::{Campaign, Progress, Summary, shutdown};
use crate::config::{CalibratedModel, Config};
use crate::control::{self, LoopStats};
use crate::sim::{Scenario, SimulatedTracker, Simulator};
use crate::store::STORE_FILE;
use crate::tracker::Tracker;
use crate::tracker::grpc::{self, GrpcTracker};

/// Where the simulated robot runs.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum RobotSide {
    /// In this process, behind the simulator backend (a virtual clock unless `realtime`).
    #[default]
    InProcess,
    /// In its own process (`selfcal sim-robot`, started from `executable`), over the FRI-style
    /// UDP protocol on loopback, in real time. `relay` puts a fault proxy between the two.
    Udp {
        executable: PathBuf,
        relay: Option<crate::hal::fault_proxy::Faults>,
        /// selfcal's FRI-style protocol, or KUKA's FRI (the impedance on this side).
        protocol: crate::sim::fri_server::Protocol,
    },
}

/// What to run.
#[derive(Clone, Debug)]
pub struct DryRunOptions {
    pub config: Config,
    pub poses_per_sphere: Option<usize>,
    /// The poses to record instead of the grid's (`poses_per_sphere` is then `None`).
    pub plan: Option<SweepPlan>,
    pub realtime: bool,
    /// `None`: the configuration's seed (or, resuming, the stored one).
    pub seed: Option<u64>,
    /// The scenario file and its text; `None` is the paper's cell.
    pub scenario: Option<PathBuf>,
    /// The campaign folder (created) holding the store.
    pub folder: PathBuf,
    /// New (or go on with what the folder holds), or strictly resume (`--resume`).
    pub opening: Opening,
    pub robot: RobotSide,
}

/// What happened.
pub struct DryRunReport {
    pub summary: Summary,
    /// The campaign's seed (stored with it; a resumed campaign keeps its own).
    pub seed: u64,
    pub store_path: PathBuf,
    pub wall_time_s: f64,
    pub stats: LoopStats,
    /// The simulator at the end, with its hidden truth (for validation and tests), when it
    /// ran in this process.
    pub simulator: Option<Simulator>,
    /// The simulated cell's scenario.
    pub scenario: Scenario,
    /// Over UDP: the client's link counters, the robot side's report, and the proxy's.
    pub link: Option<LinkReport>,
    /// For a resumed campaign, how its last run ended (see [`super::OpenCampaign::resumed`]).
    pub resumed: Option<crate::store::CampaignStatus>,
    /// Where the poses came from when the campaign ran a plan.
    pub plan_origin: Option<String>,
    /// The robot time the plan was predicted to take, before the robot moved (all of it,
    /// the part a resumed campaign had done included).
    pub predicted: crate::campaign::estimate::RobotTime,
}

/// What the UDP link saw, both ends.
#[derive(Clone, Debug)]
pub struct LinkReport {
    pub client: crate::hal::fri_udp::LinkStats,
    /// The robot side's statistics line (`selfcal sim-robot` prints it when it stops).
    pub robot_side: String,
    pub proxy: Option<crate::hal::fault_proxy::ProxyStats>,
}

impl DryRunOptions {
    /// Poses per sphere the campaign plans: the requested count, at most the whole grid.
    pub fn planned_per_sphere(&self) -> usize {
        let grid = self.config.process.sweep.len();
        self.poses_per_sphere.unwrap_or(grid).min(grid)
    }

    /// Poses the campaign plans over all spheres.
    pub fn planned(&self) -> usize {
        match &self.plan {
            Some(plan) => plan.len(),
            None => 3 * self.planned_per_sphere(),
        }
    }
}

/// The campaign folder of a dry-run: the one `resume`d (it must hold a store), the one given
/// as `out`, or a new one under the configuration's store path named for the time.
pub fn campaign_folder(
    resume: Option<&Path>,
    out: Option<&Path>,
    config: &Config,
) -> Result<PathBuf, RunError> {
    Ok(match (resume, out) {
        (Some(folder), _) => {
            let store = folder.join(STORE_FILE);
            if !store.is_file() {
                return Err(RunError::NothingToResume {
                    folder: folder.to_owned(),
                    store,
                });
            }
            folder.to_owned()
        }
        (None, Some(folder)) => folder.to_owned(),
        (None, None) => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            config.store.path.join(format!("dry-run-{stamp}"))
        }
    })
}

impl DryRunOptions {
    /// Refuses, before the robot moves, a campaign too small for the calibration at its end.
    pub fn check_calibratable(&self) -> Result<(), RunError> {
        if let Some(plan) = &self.plan {
            return super::check_plan_calibratable(plan);
        }
        super::check_poses_per_sphere(self.poses_per_sphere, &self.config)?;
        let requested = self.planned_per_sphere();
        if requested < super::MIN_POSES_TO_CALIBRATE {
            return Err(RunError::TooFewToCalibrate {
                requested,
                minimum: super::MIN_POSES_TO_CALIBRATE,
            });
        }
        Ok(())
    }
}

/// Configurations the simulated tracker measures, as the paper's validation (Table 4).
pub const VALIDATION_POSES: usize = 125;

/// A finished dry-run's calibration and validation.
pub struct DryRunCalibration {
    /// Our method: the cell's model.
    pub ours: StoreCalibration,
    /// The paper's method on the same recordings, for the comparison; its failure is
    /// reported, not fatal.
    pub paper: Result<StoreCalibration, CalibError>,
    /// Table 5's rows from the simulated tracker.
    pub validation: Validation,
    pub plots: Vec<PathBuf>,
    /// Where the tracker's measurements were written.
    pub measurements: PathBuf,
    /// The tracker's own campaign and calibration, and Table 5 in the frames its arcs
    /// measured; its failure is reported, not fatal.
    pub laser: Result<LaserValidation, CalibError>,
}

/// The laser calibration of a dry-run's cell and the validation beside it.
pub struct LaserValidation {
    pub laser: pipeline::SimulatedLaser,
    /// Table 5 in the frames from the arcs: nominal, laser, the paper's method and ours.
    pub validation: Validation,
    pub plots: Vec<PathBuf>,
}

/// Fits our method and the paper's to a finished dry-run's recordings and validates both
/// with the simulated tracker at [`VALIDATION_POSES`] configurations.
pub fn calibrate_and_validate(report: &DryRunReport) -> Result<DryRunCalibration, RunError> {
    let folder = report
        .store_path
        .parent()
        .map(Path::to_owned)
        .unwrap_or_default();
    let failed = |source| RunError::Calibration {
        store: report.store_path.clone(),
        source: Box::new(source),
    };
    // Opened and checked once for both fits.
    let recordings = pipeline::Recordings::open(&folder, None).map_err(failed)?;
    let ours = recordings
        .calibrate(&MethodSpec::Ours, None)
        .map_err(failed)?;
    let paper = recordings.calibrate(
        &MethodSpec::Paper,
        Some(&pipeline::model_file_name(&Method::paper(), false)),
    );
    let (validation, plots) = pipeline::validate_in_simulator(
        &ours,
        paper.as_ref().ok(),
        &report.scenario,
        report.seed,
        VALIDATION_POSES,
    )
    .map_err(|error| RunError::Validation(Box::new(error)))?;
    let measurements = folder.join(pipeline::MEASUREMENTS_FILE);
    let laser = laser_validation(report, &folder, &measurements, &ours, paper.as_ref().ok());
    Ok(DryRunCalibration {
        ours,
        paper,
        validation,
        plots,
        measurements,
        laser,
    })
}

/// The tracker's campaign in the dry-run's cell, its calibration, and Table 5 in its arcs'
/// frames on the validation's `measurements`.
fn laser_validation(
    report: &DryRunReport,
    folder: &Path,
    measurements: &Path,
    ours: &StoreCalibration,
    paper: Option<&StoreCalibration>,
) -> Result<LaserValidation, CalibError> {
    let config = &ours.config;
    let laser = pipeline::laser_in_simulator(config, &report.scenario, report.seed, folder)?;
    let measured = read_measurements(measurements)?;
    let ours_model = CalibratedModel::load(&ours.model_path)?;
    let paper_model = paper
        .map(|p| CalibratedModel::load(&p.model_path))
        .transpose()?;
    let mut candidates = Vec::new();
    if let Some(model) = &paper_model {
        candidates.push(pipeline::Candidate {
            name: pipeline::PAPER_METHOD,
            model,
            paper: None,
            own_frames: None,
        });
    }
    candidates.push(pipeline::Candidate {
        name: pipeline::OURS,
        model: &ours_model,
        paper: Some(PAPER_SPHERE),
        own_frames: None,
    });
    let (validation, plots) = pipeline::validate_in_arc_frames(
        config,
        &laser.calibration,
        &candidates,
        &measured,
        pipeline::OURS,
        &folder.join(pipeline::PLOTS_FOLDER),
    )?;
    Ok(LaserValidation {
        laser,
        validation,
        plots,
    })
}

/// What `dry-run --tracker` did: the tracker campaign through the simulated robot, and the
/// laser calibration from its store.
pub struct TrackerDryRunReport {
    pub summary: TrackerSummary,
    pub seed: u64,
    pub store_path: PathBuf,
    pub wall_time_s: f64,
    pub scenario: Scenario,
    pub resumed: Option<crate::store::CampaignStatus>,
}

/// How `dry-run --tracker` measures.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackerOptions {
    /// The simulated tracker served on loopback by the tracker service and measured through
    /// its client, as a bridge would be.
    pub over_grpc: bool,
    /// A plan file ([`crate::calib::plan_file`]); `None`: [`TrackerPlan::paper`]. A resumed
    /// campaign keeps the plan its store holds.
    pub plan: Option<PathBuf>,
}

/// Runs (or resumes) a tracker campaign in `options.folder` against the simulator and its
/// tracker, in-process on the virtual clock (or in real time). Configurations beyond a joint
/// limit are stored as skipped, with the reason, before the robot moves.
pub fn run_tracker(
    options: &DryRunOptions,
    tracker_options: &TrackerOptions,
    progress: &mut dyn Progress,
    abort: Arc<AtomicBool>,
) -> Result<TrackerDryRunReport, RunError> {
    let config = &options.config;
    let started = Instant::now();
    if options.robot != RobotSide::InProcess {
        return Err(RunError::Robot(
            "the tracker campaign runs against the in-process simulator only".into(),
        ));
    }
    let plan = match &tracker_options.plan {
        Some(path) => Some(read_plan(path).map_err(|e| RunError::Plan(Box::new(e)))?),
        None => None,
    };
    let OpenTracker {
        mut store,
        store_path,
        groups,
        seed,
        scenario,
        resumed,
        ..
    } = open_tracker_campaign(
        &options.folder,
        config,
        options.opening,
        plan.as_ref(),
        options.seed,
        options.scenario.as_deref(),
    )?;
    let mut simulator = simulator_of(config, scenario.clone(), seed)?;
    let simulated = SimulatedTracker::new(
        simulator.truth_tap(),
        scenario.tracker.clone(),
        seed ^ TRACKER_READINGS_STREAM,
    );
    // Kept until the campaign ends: dropping it stops the service.
    let mut served = None;
    let mut tracker: Box<dyn Tracker> = if tracker_options.over_grpc {
        let loopback = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
        let service = grpc::serve(simulated, "the simulated laser tracker", loopback)
            .map_err(|e| RunError::Robot(format!("cannot serve the simulated tracker: {e}")))?;
        let client = GrpcTracker::connect(&service.address.to_string(), grpc::DEFAULT_TIMEOUT)
            .map_err(|e| {
                RunError::Campaign(crate::campaign::CampaignError::Tracker(e.to_string()))
            })?;
        served = Some(service);
        Box::new(client)
    } else {
        Box::new(simulated)
    };
    let backend = sim_backend(simulator, options.realtime, 1.0);
    let settings = loop_settings(config, !options.realtime);
    let mut control = control::spawn(backend, settings).map_err(RunError::Thread)?;
    let outcome = TrackerCampaign::new(
        groups,
        config.process.clone(),
        &mut control,
        &mut store,
        &mut tracker,
        progress,
        abort,
    )
    .run();
    let shut = shutdown(control);
    drop(served);
    let summary = outcome?;
    shut?;
    Ok(TrackerDryRunReport {
        summary,
        seed,
        store_path,
        wall_time_s: started.elapsed().as_secs_f64(),
        scenario,
        resumed,
    })
}

/// The laser calibration from a tracker campaign's store, and the frames' errors against the
/// simulated cell's truth.
pub fn laser_from_tracker_store(
    report: &TrackerDryRunReport,
    config: &Config,
) -> Result<(LaserCalibration, FrameErrors, TrackerMeasurements), CalibError> {
    let store = crate::store::Store::open_read_only(&report.store_path)?;
    store.check_integrity()?;
    let measured = TrackerMeasurements::from_rows(&store.tracker_rows()?);
    let calibration = laser_calibration(
        &config.nominal_model(),
        &measured,
        config.calibration.compliance_torque_span_nm,
        report.seed,
    )?;
    let cell = crate::sim::Cell::new(config, &report.scenario, report.seed);
    let truth = cell
        .true_robot
        .with_chain(cell.warm_chain(&report.scenario));
    let errors = FrameErrors::of(&calibration.frames, &truth);
    Ok((calibration, errors, measured))
}

impl DryRunReport {
    /// Robot time over wall time.
    pub fn speed_up(&self) -> f64 {
        self.summary.robot_time_s / self.wall_time_s.max(1e-9)
    }
}

/// Runs (or resumes) a campaign in `options.folder` against the simulator.
pub fn run(
    options: &DryRunOptions,
    progress: &mut dyn Progress,
    abort: Arc<AtomicBool>,
) -> Result<DryRunReport, RunError> {
    let config = &options.config;
    let started = Instant::now();
    // Planned before the robot's clock starts.
    let OpenCampaign {
        mut store,
        store_path,
        plan,
        seed,
        scenario,
        scenario_text,
        resumed,
    } = open_campaign(
        &options.folder,
        config,
        options.opening,
        options.poses_per_sphere,
        options.plan.as_ref(),
        options.seed,
        options.scenario.as_deref(),
    )?;
    let plan_origin = plan.plan_origin().map(str::to_owned);
    let predicted = plan.robot_time();
    let mut loop_settings = loop_settings(
        config,
        !options.realtime && options.robot == RobotSide::InProcess,
    );
    let (summary, stats, simulator, link) = match &options.robot {
        RobotSide::InProcess => {
            let simulator = simulator_of(config, scenario.clone(), seed)?;
            let backend = sim_backend(simulator, options.realtime, 1.0);
            let mut control = control::spawn(backend, loop_settings).map_err(RunError::Thread)?;
            let outcome = Campaign::new(plan, &mut control, &mut store, progress, abort).run();
            // The campaign's own error first: a hung loop also fails the shutdown.
            let shut = shutdown(control);
            let outcome = outcome?;
            let (backend, stats) = shut?;
            (outcome, stats, Some(backend.into_simulator()), None)
        }
        RobotSide::Udp {
            executable,
            relay,
            protocol,
        } => {
            let mut robot = RobotProcess::start(
                executable,
                config,
                &scenario_text,
                seed,
                &options.folder,
                relay.clone(),
                *protocol,
            )?;
            let backend = child_client(&mut robot, config)?;
            // Both ends on one shared machine: its scheduler's pauses, not the link, set how
            // many cycles may go missing (see LOOPBACK_MAX_MISSED).
            loop_settings.max_lost_cycles = loop_settings.max_lost_cycles.max(LOOPBACK_MAX_MISSED);
            let mut control = control::spawn(backend, loop_settings).map_err(RunError::Thread)?;
            let outcome = Campaign::new(plan, &mut control, &mut store, progress, abort).run();
            let shut = shutdown(control);
            let (robot_side, proxy) = robot.stop()?;
            let outcome = outcome?;
            let (backend, stats) = shut?;
            let link = LinkReport {
                client: backend.link_stats().unwrap_or_default(),
                robot_side,
                proxy,
            };
            (outcome, stats, None, Some(link))
        }
    };
    Ok(DryRunReport {
        summary,
        seed,
        store_path,
        wall_time_s: started.elapsed().as_secs_f64(),
        stats,
        simulator,
        scenario,
        link,
        resumed,
        plan_origin,
        predicted,
    })
}
