//! The jobs `selfcal calibrate` and `selfcal validate` run, and the dry-run's last step: from a
//! campaign folder to a model file, a validation table and figures.
//!
//! A campaign folder holds the store (`campaign.sqlite`); calibration adds `calibrated.toml`,
//! `plots/`, and in a dry-run the simulated tracker's `validation.csv`.

use std::path::{Path, PathBuf};

use super::fit::{Fit, FitOptions, Problem, fit};
use super::frames::{Registration, register};
use super::holdout::{Holdout, cross_validate};
use super::identify::observability_of;
use super::laser::{
    FrameErrors, LaserCalibration, TrackerMeasurements, TrackerPlan, laser_calibration,
};
use super::method::{Method, MethodName, Unknowns};
use super::validate::{
    Measurement, PAPER_LASER, PAPER_NOMINAL, PAPER_SPHERE, Table5, errors_with_correction,
    measure_in_simulator, simulated_measurements,
};
use super::{CalibError, PoseSet, model_file, plot};
use crate::config::{CalibratedModel, Config};
use crate::model::JointCorrection;
use crate::model::RobotModel;
use crate::model::jacobian::{BASE_ROTATION_COLUMN, parameter_name};
use crate::sim::{Cell, Scenario};
use crate::store::STORE_FILE;
use crate::store::Store;

pub const MODEL_FILE: &str = "calibrated.toml";
/// Where an implausible fit's model goes, for inspection; never loaded by anything.
pub const REJECTED_MODEL_FILE: &str = "calibrated.rejected.toml";
pub const MEASUREMENTS_FILE: &str = "validation.csv";
pub const PLOTS_FOLDER: &str = "plots";

/// What `calibrate` produced.
#[derive(Debug)]
pub struct StoreCalibration {
    /// The cell the campaign ran in.
    pub config: Config,
    pub method: Method,
    /// What the method fitted, and why.
    pub unknowns: Unknowns,
    pub set: PoseSet,
    pub fit: Fit,
    /// The base placement from the fitted sphere centres.
    pub registration: Registration,
    /// The held-out check on the sphere data, when the method runs one.
    pub holdout: Option<Holdout>,
    /// What a calibration engineer should know about the fit: poor conditioning, an
    /// unconverged solver.
    pub warnings: Vec<String>,
    pub model_path: PathBuf,
    pub plots: Vec<PathBuf>,
}

impl StoreCalibration {
    /// The calibrated model with its own frames: the registered base, the fitted tool.
    pub fn own_frames_model(&self) -> RobotModel {
        let mut model = self.fit.model(&self.config.nominal_model());
        model.base = self.registration.base_pose;
        model
    }

    /// The calibrated chain in the configured frames (the paper's view).
    pub fn shared_frames_model(&self) -> RobotModel {
        self.config
            .nominal_model()
            .with_chain(self.fit.chain.clone())
    }
}

/// Which method a calibration runs.
#[derive(Clone, Debug, PartialEq)]
pub enum MethodSpec {
    /// Ours, as the campaign's configuration (or the one given) sets it.
    Ours,
    /// The paper's.
    Paper,
    /// This one.
    Given(Box<Method>),
}

impl MethodSpec {
    fn resolve(&self, config: &Config) -> Method {
        match self {
            Self::Ours => Method::ours(&config.calibration),
            Self::Paper => Method::paper(),
            Self::Given(method) => (**method).clone(),
        }
    }
}

/// The model file of a fit: `calibrated.toml` for the one the cell loads, else
/// `calibrated.<method>.<solver>.toml` (one per method and solver, so a comparison leaves each).
pub fn model_file_name(method: &Method, primary: bool) -> String {
    if primary {
        MODEL_FILE.to_owned()
    } else {
        format!(
            "calibrated.{}.{}.toml",
            method.name.slug(),
            method.options.solver.slug()
        )
    }
}

/// A fit whose condition number is this many times the full grid's is poorly determined.
const CONDITION_WARNING_FACTOR: f64 = 10.0;

/// The store of a campaign folder (or the store file itself), opened for reading.
pub fn open_store(folder: &Path) -> Result<(Store, PathBuf), CalibError> {
    let path = if folder.is_dir() {
        folder.join(STORE_FILE)
    } else {
        folder.to_owned()
    };
    if !path.is_file() {
        return Err(CalibError::Data(format!(
            "{} is not a campaign store (expected a folder holding {STORE_FILE}, as `selfcal dry-run --out` writes)",
            path.display()
        )));
    }
    let store = Store::open_read_only(&path)?;
    // Nothing is calibrated from a damaged store: the problem is named instead.
    store.check_integrity()?;
    Ok((store, path))
}

/// The configuration a store's campaign was started with.
pub fn stored_config(store: &Store, folder: &Path) -> Result<Config, CalibError> {
    let text = store.campaign_config()?.ok_or_else(|| {
        CalibError::Data(format!(
            "{} holds no campaign: run one first (selfcal dry-run, or selfcal run)",
            folder.display()
        ))
    })?;
    let name = folder.join("(the configuration stored with the campaign)");
    Config::parse(&text, &name, folder).map_err(|e| {
        CalibError::Data(format!(
            "the configuration stored with the campaign cannot be read ({e}); pass the cell's configuration with --config"
        ))
    })
}

/// Algorithm 1 on one placement of the tool, as `selfcal identify` reports it.
pub struct ToolIdentifiability {
    /// Which tool: the paper's (the TCP at the flange) or the configured one.
    pub tool: &'static str,
    pub result: super::identify::Identifiability,
}

/// What `selfcal identify` reports: Algorithm 1 on Halton-spread configurations for the
/// paper's tool and the configured one, then the observability of the relative-distance
/// identification Jacobian of a pose set in the paper's 21 parameters and the world's rotation.
pub struct IdentifyReport {
    pub configurations: usize,
    /// Algorithm 1's candidates (the paper's).
    pub candidates: usize,
    pub algorithm1: Vec<ToolIdentifiability>,
    /// True for a campaign's recorded poses, false for the planned sweep of the ideal cell.
    pub recorded: bool,
    pub poses: usize,
    pub per_sphere: [usize; 3],
    pub observability: super::identify::Observability,
}

/// Runs `selfcal identify`: on a campaign's recorded poses (`store`, its configuration or
/// `config`), or on the planned sweep of `config`'s ideal cell (the paper's cell if `None`).
pub fn identify(
    store: Option<&Path>,
    config: Option<Config>,
    configurations: usize,
) -> Result<IdentifyReport, CalibError> {
    use super::identify::{
        flange_model, halton_configurations, paper_candidates, redundant_parameters,
    };
    let (config, set) = match store {
        Some(folder) => {
            let recordings = Recordings::open(folder, config)?;
            (recordings.config, recordings.set)
        }
        None => {
            let config = match config {
                Some(config) => config,
                None => Config::paper_default()?,
            };
            let set = super::ideal_sweep(&config, &config.nominal_model(), None)?;
            (config, set)
        }
    };
    let nominal = config.nominal_model();
    let candidates = paper_candidates();
    let mut algorithm1 = Vec::new();
    for (tool, model) in [
        ("TCP at the flange, as the paper", flange_model(&nominal)),
        ("the configured tool", nominal.clone()),
    ] {
        let q = halton_configurations(&model, configurations);
        let result = redundant_parameters(&model, &q, &candidates)?;
        algorithm1.push(ToolIdentifiability { tool, result });
    }
    let columns = FitOptions::default().columns;
    let problem = Problem::new(&nominal, &set, &columns)?;
    let mut unknowns = columns;
    unknowns.extend(BASE_ROTATION_COLUMN..BASE_ROTATION_COLUMN + 3);
    let observability = observability_of(
        &problem.jacobian(&problem.start_point()),
        set.poses.len(),
        &unknowns,
    );
    Ok(IdentifyReport {
        configurations,
        candidates: candidates.len(),
        algorithm1,
        recorded: store.is_some(),
        poses: set.poses.len(),
        per_sphere: set.per_sphere(),
        observability,
    })
}

/// Calibrates the campaign in `folder` by `method`: fit, held-out check, base registration,
/// model file (`file_name`, or `calibrated.rejected.toml` for a refused fit) and figures.
/// `config` overrides the configuration stored with the campaign.
pub fn calibrate_store(
    folder: &Path,
    config: Option<Config>,
    method: &MethodSpec,
    file_name: Option<&str>,
) -> Result<StoreCalibration, CalibError> {
    Recordings::open(folder, config)?.calibrate(method, file_name)
}

/// A campaign's recordings, opened, checked and read once for any number of fits (the store's
/// integrity check and the poses' summaries take a second or two on a full campaign).
pub struct Recordings {
    store: Store,
    folder: PathBuf,
    config: Config,
    set: PoseSet,
}

impl Recordings {
    /// The campaign in `folder` (or the store file itself) and the configuration in effect:
    /// `config`, or the one stored with the campaign.
    pub fn open(folder: &Path, config: Option<Config>) -> Result<Self, CalibError> {
        let (store, store_path) = open_store(folder)?;
        let folder = store_path.parent().map(Path::to_owned).unwrap_or_default();
        let config = match config {
            Some(config) => config,
            None => stored_config(&store, &folder)?,
        };
        let set = PoseSet::from_store(&store, config.cell.sphere_centres)?;
        Ok(Self {
            store,
            folder,
            config,
            set,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Fits `method` to the recordings, as [`calibrate_store`] does.
    pub fn calibrate(
        &self,
        method: &MethodSpec,
        file_name: Option<&str>,
    ) -> Result<StoreCalibration, CalibError> {
        let (store, folder, config) = (&self.store, &self.folder, self.config.clone());
        let method = method.resolve(&config);
        let mut set = self.set.clone();
        if let Some(n) = method.sample_per_sphere {
            set = set.sample(n);
        }
        let unknowns = method.unknowns(&config, &set)?;
        let options = method.fit_options(&unknowns);
        let nominal = config.nominal_model();
        let fit = fit(&nominal, &set, &options)?;
        let mut warnings = Vec::new();
        if !fit.converged {
            warnings.push(format!(
            "{} did not converge ({}): its parameters are where it stopped, and it reports no standard deviations",
            fit.solver.name(),
            fit.termination
        ));
        }
        if let Some(warning) = conditioning_warning(&config, &fit, &options) {
            warnings.push(warning);
        }
        if let Some(considered) = fit.considered.filter(|c| !c.kept) {
            warnings.push(format!(
                "the considered gear and soft-zone errors, estimated, leave {:.1} of the poses' {:.1} um scatter: they are not this cell's (check [calibration] gear_ratio against the arm's gears), so the plain fit was kept",
                considered.left_mm * 1e3,
                considered.plain_mm * 1e3
            ));
        }
        let holdout = if method.holdout_folds >= 2 {
            Some(cross_validate(
                &nominal,
                &set,
                &options,
                method.holdout_folds,
            )?)
        } else {
            None
        };
        let registration = register(&fit.centres_base, &config.cell.sphere_centres)
            .map_err(CalibError::Degenerate)?;
        let mut problems = fit.implausibilities(&nominal);
        if let Some(h) = &holdout
            && h.calibrated_rms_mm >= h.nominal_rms_mm
        {
            problems.push(format!(
            "on poses it did not see, the calibrated model is {:.1} um (RMS) from their spheres, the nominal model {:.1} um: it is no better than no calibration",
            h.calibrated_rms_mm * 1e3,
            h.nominal_rms_mm * 1e3
        ));
        }
        if !problems.is_empty() {
            let rejected = folder.join(REJECTED_MODEL_FILE);
            model_file::write(&rejected, &fit, Some(&registration.base_pose))?;
            return Err(CalibError::Implausible {
                problems,
                rejected: rejected.display().to_string(),
            });
        }
        let model_path = folder.join(file_name.unwrap_or(MODEL_FILE));
        model_file::write(&model_path, &fit, Some(&registration.base_pose))?;

        let plots_folder = folder.join(PLOTS_FOLDER);
        crate::files::create_dir_all(&plots_folder).map_err(|source| CalibError::Io {
            path: plots_folder.display().to_string(),
            source,
        })?;
        let mut plots = Vec::new();
        // Each fit its own residuals figure: calibrated.toml's is residuals.svg, the others'
        // carry their model file's name (calibrated.paper.nelder-mead.toml: residuals.paper...).
        let model_name = file_name.unwrap_or(MODEL_FILE);
        let residuals = plots_folder.join(
            model_name
                .strip_prefix("calibrated")
                .and_then(|rest| rest.strip_suffix(".toml"))
                .map_or_else(
                    || "residuals.svg".to_owned(),
                    |tag| format!("residuals{tag}.svg"),
                ),
        );
        plot::residuals(&residuals, &fit.deviations)?;
        plots.push(residuals);
        if let Some(contact) = (0..3)
            .filter_map(|s| {
                store
                    .streams(s, crate::store::StreamKind::Contact)
                    .ok()?
                    .into_iter()
                    .next()
            })
            .find(|stream| !stream.is_empty())
        {
            let path = plots_folder.join("contact-force.svg");
            plot::contact_force(&path, &contact)?;
            plots.push(path);
        }
        Ok(StoreCalibration {
            config,
            method,
            unknowns,
            set,
            fit,
            registration,
            holdout,
            warnings,
            model_path,
            plots,
        })
    }
}

/// What `selfcal calibrate` did: each fit, and the validation when there were measurements.
pub struct CalibrationJob {
    /// The fits, in the order asked; the first is the cell's model.
    pub calibrations: Vec<StoreCalibration>,
    /// `calibrated.toml`: the first fit's model (absent when the validation refused it).
    pub model_path: PathBuf,
    pub validation: Option<JobValidation>,
}

/// The validation of a calibration job against a tracker's measurements.
pub struct JobValidation {
    pub path: PathBuf,
    pub count: usize,
    pub validation: Validation,
    pub plots: Vec<PathBuf>,
    /// Why the first fit was refused, when it is no better than the nominal model on the
    /// measurements: its `calibrated.toml` is then `calibrated.rejected.toml`.
    pub refusal: Option<String>,
}

/// `selfcal calibrate`: fits the campaign in `store` by each method `methods` asks for (from the
/// configuration in effect: `config`, or the one stored with the campaign), each into its own
/// model file and the first also into `calibrated.toml`; with measurements (`measurements`,
/// or the campaign folder's `validation.csv`), Table 5 for all of them, Figures 11 and 12, and
/// the refusal of a first fit no better than the nominal model.
pub fn calibrate_folder(
    store: &Path,
    config: Option<Config>,
    methods: impl FnOnce(&Config) -> Vec<Method>,
    measurements: Option<&Path>,
) -> Result<CalibrationJob, CalibError> {
    let recordings = Recordings::open(store, config)?;
    let folder = recordings.folder.clone();
    let config = recordings.config.clone();
    let methods = methods(&config);
    if methods.is_empty() {
        return Err(CalibError::Data("no calibration method asked for".into()));
    }
    let measurements_path = measurements
        .map(Path::to_owned)
        .or_else(|| Some(folder.join(MEASUREMENTS_FILE)).filter(|p| p.is_file()));
    let measurements = measurements_path
        .as_deref()
        .map(super::validate::read_measurements)
        .transpose()?;
    let model_path = folder.join(MODEL_FILE);
    let mut calibrations = Vec::new();
    for (k, method) in methods.iter().enumerate() {
        // Each fit leaves its own file; the first is the cell's model too.
        let calibration = recordings.calibrate(
            &MethodSpec::Given(Box::new(method.clone())),
            Some(&model_file_name(method, false)),
        )?;
        if k == 0 {
            std::fs::copy(&calibration.model_path, &model_path).map_err(|source| {
                CalibError::Io {
                    path: model_path.display().to_string(),
                    source,
                }
            })?;
        }
        calibrations.push(calibration);
    }
    let validation = match (measurements_path, measurements) {
        (Some(path), Some(measurements)) => Some(validate_job(
            &config,
            &folder,
            &calibrations,
            path,
            &measurements,
            &model_path,
        )?),
        _ => None,
    };
    Ok(CalibrationJob {
        calibrations,
        model_path,
        validation,
    })
}

/// Table 5 of a job's fits on `measurements`, its figures, and the refusal of a first fit no
/// better than the nominal model (its `model_path` moved to `calibrated.rejected.toml`).
fn validate_job(
    config: &Config,
    folder: &Path,
    calibrations: &[StoreCalibration],
    path: PathBuf,
    measurements: &[Measurement],
    model_path: &Path,
) -> Result<JobValidation, CalibError> {
    let models = calibrations
        .iter()
        .map(|c| CalibratedModel::load(&c.model_path))
        .collect::<Result<Vec<_>, _>>()?;
    let ours_fits = calibrations
        .iter()
        .filter(|c| c.method.name == MethodName::Ours)
        .count();
    let names: Vec<(String, String)> = calibrations
        .iter()
        .map(|c| {
            let name = match c.method.name {
                MethodName::Paper => PAPER_METHOD.to_owned(),
                MethodName::Ours if ours_fits > 1 => format!("{OURS} ({})", c.fit.solver.name()),
                MethodName::Ours => OURS.to_owned(),
            };
            let own = format!("{name}, own frames");
            (name, own)
        })
        .collect();
    let candidates: Vec<Candidate> = models
        .iter()
        .zip(&names)
        .map(|(model, (name, own))| Candidate {
            name,
            model,
            paper: Some(PAPER_SPHERE),
            own_frames: Some(own),
        })
        .collect();
    let validation =
        validate_candidates(config, &config.nominal_model(), &candidates, measurements);
    // The figures compare what a cell without independently measured frames has: the nominal
    // model placed as configured, each calibration in its own frames.
    let paper_own = names
        .iter()
        .zip(calibrations)
        .find(|(_, c)| c.method.name == MethodName::Paper)
        .map_or_else(String::new, |((_, own), _)| own.clone());
    let plots = validation_plots(
        &validation,
        &folder.join(PLOTS_FOLDER),
        &names[0].1,
        &paper_own,
    )?;
    // A calibration worse than none on the tracker's measurements is refused, like an
    // implausible one: the cell must not load it.
    let nominal_mean = validation.table.get(NOMINAL).map(|s| s.mean);
    let first_mean = validation.table.get(&names[0].0).map(|s| s.mean);
    let refusal = match (nominal_mean, first_mean) {
        (Some(nominal), Some(first)) if first >= nominal => {
            let rejected = folder.join(REJECTED_MODEL_FILE);
            std::fs::rename(model_path, &rejected).map_err(|source| CalibError::Io {
                path: model_path.display().to_string(),
                source,
            })?;
            Some(format!(
                "the calibration is refused: on the tracker's measurements it is {first:.3} mm off on average, the nominal model {nominal:.3} mm; check that the measurements are of this cell, in the world frame, with the configured base and tool; the refused model is {}",
                rejected.display()
            ))
        }
        _ => None,
    };
    Ok(JobValidation {
        path,
        count: measurements.len(),
        validation,
        plots,
        refusal,
    })
}

/// A warning when `fit`'s condition number is far above what the cell's full sweep would give
/// for the same unknowns, naming the weakest parameters.
fn conditioning_warning(config: &Config, fit: &Fit, options: &FitOptions) -> Option<String> {
    let grid = super::ideal_sweep(config, &config.nominal_model(), None).ok()?;
    let problem = Problem::new(&config.nominal_model(), &grid, &options.columns).ok()?;
    let mut unknowns = options.columns.clone();
    unknowns.extend(BASE_ROTATION_COLUMN..BASE_ROTATION_COLUMN + 3);
    let full = observability_of(
        &problem.jacobian(&problem.start_point()),
        grid.poses.len(),
        &unknowns,
    );
    if fit.condition <= CONDITION_WARNING_FACTOR * full.condition {
        return None;
    }
    let weakest: Vec<String> = fit
        .weakest
        .iter()
        .take(3)
        .map(|&c| parameter_name(c))
        .collect();
    Some(format!(
        "the poses determine the parameters poorly: condition number {:.2e}, {:.0} times the full sweep's {:.2e}; the weakest are {} (record the full sweep, or a sample spread over all its rotations and arm angles)",
        fit.condition,
        fit.condition / full.condition,
        full.condition,
        weakest.join(", ")
    ))
}

/// Table 5 rows for the nominal model and calibrated ones.
pub struct Validation {
    pub table: Table5,
    /// Per row of the table, the errors behind it [mm].
    pub errors: Vec<(String, Vec<f64>)>,
}

impl Validation {
    fn new() -> Self {
        Self {
            table: Table5::default(),
            errors: Vec::new(),
        }
    }

    fn push(
        &mut self,
        name: &str,
        model: &RobotModel,
        correction: Option<&JointCorrection>,
        measurements: &[Measurement],
        paper: Option<usize>,
    ) {
        let e = errors_with_correction(model, correction, measurements);
        self.table.push_beside(name, &e, paper);
        self.errors.push((name.to_owned(), e));
    }

    pub fn errors_of(&self, name: &str) -> Option<&[f64]> {
        self.errors
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, e)| e.as_slice())
    }
}

pub const NOMINAL: &str = "nominal";
pub const CALIBRATED_SHARED: &str = "calibrated";
pub const CALIBRATED_OWN: &str = "calibrated, own frames";
pub const NOMINAL_CONFIGURED: &str = "nominal, configured frames";
pub const TRUE_MODEL: &str = "true rigid model";
pub const PAPER_METHOD: &str = "the paper's method";
pub const OURS: &str = "ours";
pub const OURS_OWN: &str = "ours, own frames";

/// A calibrated model to validate, under a name.
pub struct Candidate<'a> {
    pub name: &'a str,
    pub model: &'a CalibratedModel,
    /// The paper's row it reproduces, printed beside it.
    pub paper: Option<usize>,
    /// The name of its row in its own frames, when its file identified them.
    pub own_frames: Option<&'a str>,
}

/// Validates `candidates` against `measurements`: the nominal model and each candidate's chain
/// in the base and tool of `frames` (the paper's view: frames measured independently and shared,
/// so only the kinematics differ; for a real cell, the configuration's), and each candidate in
/// its own frames when its file identified them.
pub fn validate_candidates(
    config: &Config,
    frames: &RobotModel,
    candidates: &[Candidate],
    measurements: &[Measurement],
) -> Validation {
    let nominal = config.nominal_model();
    let mut shared = frames.with_chain(nominal.chain.clone());
    shared.limits = nominal.limits.clone();
    let mut validation = Validation::new();
    validation.push(NOMINAL, &shared, None, measurements, Some(PAPER_NOMINAL));
    for candidate in candidates {
        let model = candidate.model;
        validation.push(
            candidate.name,
            &shared.with_chain(model.chain.clone()),
            model.correction.as_ref(),
            measurements,
            candidate.paper,
        );
    }
    for candidate in candidates {
        let (Some(name), Some(base)) = (candidate.own_frames, candidate.model.base) else {
            continue;
        };
        let mut own = nominal.with_chain(candidate.model.chain.clone());
        own.base = base;
        if let Some(tool) = candidate.model.tool {
            own.tool = tool;
        }
        validation.push(
            name,
            &own,
            candidate.model.correction.as_ref(),
            measurements,
            None,
        );
    }
    validation
}

/// [`validate_candidates`] for one calibrated model: the rows "calibrated" and "calibrated,
/// own frames" (`selfcal validate`).
pub fn validate_models(
    config: &Config,
    frames: &RobotModel,
    calibrated: &CalibratedModel,
    measurements: &[Measurement],
) -> Validation {
    validate_candidates(
        config,
        frames,
        &[Candidate {
            name: CALIBRATED_SHARED,
            model: calibrated,
            paper: Some(PAPER_SPHERE),
            own_frames: Some(CALIBRATED_OWN),
        }],
        measurements,
    )
}

/// The dry-run's validation: the simulated tracker measures 125 configurations spread like
/// Table 4 on the warm arm, written to `validation.csv` (joints, positions and torques); Table
/// 5 for the nominal chain and each calibration (`ours`, and the paper's method when given) in
/// the frames the tracker measures (the simulator's true base and tool, which the paper
/// measured with its tracker's arcs and shared between the models), ours in its own frames, the
/// nominal model in the configured frames (what a user has before any calibration), and the
/// true chain as a rigid model (what no kinematic calibration beats: the rest is the cell's
/// errors beyond its geometry and the tracker's); Figures 11 (nominal against ours) and 12 (the
/// paper's method against ours) in `plots/`.
pub fn validate_in_simulator(
    ours: &StoreCalibration,
    paper: Option<&StoreCalibration>,
    scenario: &Scenario,
    seed: u64,
    count: usize,
) -> Result<(Validation, Vec<PathBuf>), CalibError> {
    let config = &ours.config;
    let cell = Cell::new(config, scenario, seed);
    let true_rigid = cell.true_robot.with_chain(cell.warm_chain(scenario));
    let measured_frames = cell.true_robot.clone();
    let measurements = simulated_measurements(cell, scenario.clone(), count, seed)?;
    let folder = ours
        .model_path
        .parent()
        .map(Path::to_owned)
        .unwrap_or_default();
    super::validate::write_measurements(&folder.join(MEASUREMENTS_FILE), &measurements)?;
    let ours_model = CalibratedModel::load(&ours.model_path)?;
    let paper_model = paper
        .map(|p| CalibratedModel::load(&p.model_path))
        .transpose()?;
    let mut candidates = Vec::new();
    if let Some(model) = &paper_model {
        candidates.push(Candidate {
            name: PAPER_METHOD,
            model,
            paper: Some(PAPER_SPHERE),
            own_frames: None,
        });
    }
    candidates.push(Candidate {
        name: OURS,
        model: &ours_model,
        paper: Some(PAPER_SPHERE),
        own_frames: Some(OURS_OWN),
    });
    let mut validation = validate_candidates(config, &measured_frames, &candidates, &measurements);
    validation.push(
        NOMINAL_CONFIGURED,
        &config.nominal_model(),
        None,
        &measurements,
        None,
    );
    validation.push(TRUE_MODEL, &true_rigid, None, &measurements, None);
    let plots = validation_plots(&validation, &folder.join(PLOTS_FOLDER), OURS, PAPER_METHOD)?;
    Ok((validation, plots))
}

/// The laser calibration in the simulator: the tracker campaign of [`TrackerPlan::paper`]
/// (planned on the nominal model) measured in the campaign's own cell (`seed`), each group
/// written to `folder` (`laser/`), and calibrated with the configuration's compliance rule.
pub struct SimulatedLaser {
    pub calibration: LaserCalibration,
    /// The frames the arcs give the simulator's true (warm) chain against its true base and
    /// tool: what the arcs' uncertainty should cover.
    pub frame_errors: FrameErrors,
    pub measurements: TrackerMeasurements,
    pub folder: PathBuf,
}

/// The folder of a dry-run's tracker measurements.
pub const LASER_FOLDER: &str = "laser";

/// The laser calibration's model file, in the tracker campaign's folder.
pub const LASER_MODEL_FILE: &str = "calibrated.laser.toml";

/// The laser calibration of the tracker campaign in `folder` (its store's measurements: the
/// frames from the arcs, the fit to the calibration set), written to its
/// [`LASER_MODEL_FILE`]; the file's path.
pub fn calibrate_tracker_store(folder: &Path, config: &Config) -> Result<PathBuf, CalibError> {
    let store = Store::open_read_only(&folder.join(STORE_FILE))?;
    store.check_integrity()?;
    let measured = TrackerMeasurements::from_rows(&store.tracker_rows()?);
    let seed = store.campaign_seed()?.unwrap_or_default();
    let calibration = laser_calibration(
        &config.nominal_model(),
        &measured,
        config.calibration.compliance_torque_span_nm,
        seed,
    )?;
    let path = folder.join(LASER_MODEL_FILE);
    super::model_file::write_laser(&path, &calibration)?;
    Ok(path)
}

/// Runs the tracker campaign in `config`'s simulated cell (seed `seed`) and calibrates from it.
pub fn laser_in_simulator(
    config: &Config,
    scenario: &Scenario,
    seed: u64,
    folder: &Path,
) -> Result<SimulatedLaser, CalibError> {
    let cell = Cell::new(config, scenario, seed);
    let truth = cell.true_robot.with_chain(cell.warm_chain(scenario));
    let nominal = config.nominal_model();
    let plan = TrackerPlan::paper(&nominal, seed ^ LASER_PLAN_STREAM);
    let groups = measure_in_simulator(cell, scenario.clone(), seed ^ LASER_STREAM, &plan.groups())?;
    let folder = folder.join(LASER_FOLDER);
    crate::files::create_dir_all(&folder).map_err(|source| CalibError::Io {
        path: folder.display().to_string(),
        source,
    })?;
    for (group, file) in groups.iter().zip(plan.group_names()) {
        super::validate::write_measurements(&folder.join(file), group)?;
    }
    let measurements = TrackerMeasurements::from_groups(&plan, groups)?;
    let calibration = laser_calibration(
        &nominal,
        &measurements,
        config.calibration.compliance_torque_span_nm,
        seed ^ LASER_PLAN_STREAM,
    )?;
    super::model_file::write_laser(&folder.join(LASER_MODEL_FILE), &calibration)?;
    Ok(SimulatedLaser {
        frame_errors: FrameErrors::of(&calibration.frames, &truth),
        calibration,
        measurements,
        folder,
    })
}

/// Seeds the tracker campaign's configurations and its readings (apart from the validation's);
/// the dry-run's tracker campaign plans with the first.
pub const LASER_PLAN_STREAM: u64 = 0x1a5e_4000_0000_0001;
const LASER_STREAM: u64 = 0x1a5e_4000_0000_0002;

pub const LASER: &str = "laser";
pub const LASER_PAPER: &str = "laser, the paper's parameters";

/// Table 5 as the paper computed it: every model in the frames the tracker's arcs measured
/// (each chain with the base and tool the arcs give it), the nominal chain, the laser
/// calibration and each candidate; Figure 12 (laser against `sphere`) in `plots`.
pub fn validate_in_arc_frames(
    config: &Config,
    laser: &LaserCalibration,
    candidates: &[Candidate],
    measurements: &[Measurement],
    sphere: &str,
    plots: &Path,
) -> Result<(Validation, Vec<PathBuf>), CalibError> {
    let frames = &laser.frames;
    let placed = |model: &RobotModel| {
        let mut placed = model.clone();
        placed.base = frames.base_for(&model.chain);
        placed.tool = frames.tool_for(&model.chain);
        placed
    };
    let nominal = config.nominal_model();
    let mut validation = Validation::new();
    validation.push(
        NOMINAL,
        &placed(&nominal),
        None,
        measurements,
        Some(PAPER_NOMINAL),
    );
    validation.push(
        LASER_PAPER,
        &laser.paper_model(),
        None,
        measurements,
        Some(PAPER_LASER),
    );
    validation.push(
        LASER,
        &laser.model(),
        Some(&laser.fit.correction),
        measurements,
        Some(PAPER_LASER),
    );
    for candidate in candidates {
        let model = candidate.model;
        validation.push(
            candidate.name,
            &placed(&nominal.with_chain(model.chain.clone())),
            model.correction.as_ref(),
            measurements,
            candidate.paper,
        );
    }
    crate::files::create_dir_all(plots).map_err(|source| CalibError::Io {
        path: plots.display().to_string(),
        source,
    })?;
    let mut written = Vec::new();
    if let (Some(l), Some(s)) = (validation.errors_of(LASER), validation.errors_of(sphere)) {
        let path = plots.join("figure-12-laser-vs-sphere.svg");
        plot::error_histogram(
            &path,
            "Figure 12: validation errors of the laser and the sphere calibrations",
            &[(LASER, l), (sphere, s)],
        )?;
        written.push(path);
    }
    Ok((validation, written))
}

/// Figures 11 (the nominal model against the row `calibrated`) and 12 (the row
/// `paper_method` against `calibrated`, when the validation has both) in `folder`.
pub fn validation_plots(
    validation: &Validation,
    folder: &Path,
    calibrated: &str,
    paper_method: &str,
) -> Result<Vec<PathBuf>, CalibError> {
    crate::files::create_dir_all(folder).map_err(|source| CalibError::Io {
        path: folder.display().to_string(),
        source,
    })?;
    let mut plots = Vec::new();
    let pairs = [
        (
            "figure-11-nominal-vs-calibrated.svg",
            "Figure 11: validation errors of the nominal and the calibrated model",
            [NOMINAL, calibrated],
        ),
        (
            "figure-12-calibrations.svg",
            "Figure 12: validation errors of the two calibrations",
            [paper_method, calibrated],
        ),
    ];
    for (file, title, names) in pairs {
        let series: Vec<(&str, &[f64])> = names
            .iter()
            .filter_map(|&n| validation.errors_of(n).map(|e| (n, e)))
            .collect();
        if series.len() == names.len() {
            let path = folder.join(file);
            plot::error_histogram(&path, title, &series)?;
            plots.push(path);
        }
    }
    Ok(plots)
}
