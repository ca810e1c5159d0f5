//! The cell described in TOML: robot model, tool, spheres and placement, the process parameters
//! of Algorithm 2, the backend, and the store.
//!
//! Two stages, as in ripgrep: [`raw`] parses the file strictly (unknown keys and wrong types are
//! errors), then [`Config::from_raw`] validates every value once into a resolved [`Config`] in
//! the units the code uses (mm, rad, s, N, N/m). The resolved value is passed explicitly from
//! the edge of the program: no globals, and no default that hides a choice.
//! Every error names the file, line, column and key, and says what is expected.

pub mod raw;

use std::net::SocketAddr;
use std::ops::Range;
use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Translation3, Vector3};
use toml::Spanned;

use crate::model::{
    JOINTS, JointCorrection, JointLimits, JointVector, MdhChain, MdhRow, Pose, RobotModel, SrsArm,
};
pub use raw::{Autostart, BackendKind};
use raw::{RawCalibratedModel, RawConfig, RawPlacement};

/// The paper's cell, as shipped in `config/default.toml`.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../config/default.toml");
/// The name errors give the built-in configuration.
pub const DEFAULT_CONFIG_NAME: &str = "config/default.toml (built in)";

/// What is wrong with a configuration, and where.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // The OS error is part of the message, not a `source`: a chain printed whole (`{:#}`)
    // would say it twice.
    #[error("{}: cannot read the file: {error}", path.display())]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    /// `key` is empty for an error of the file's syntax, which belongs to no key.
    #[error("{}:{line}:{column}: {}{message}", file.display(), key_prefix(key))]
    Invalid {
        file: PathBuf,
        line: usize,
        column: usize,
        key: String,
        message: String,
    },
}

fn key_prefix(key: &str) -> String {
    if key.is_empty() {
        String::new()
    } else {
        format!("key `{key}`: ")
    }
}

/// A resolved, validated configuration.
#[derive(Clone, Debug)]
pub struct Config {
    /// The file it came from (or [`DEFAULT_CONFIG_NAME`]).
    pub source: PathBuf,
    /// The text it was parsed from: what a campaign's store keeps, so the recordings can be
    /// calibrated later in the cell they were made in.
    pub text: String,
    pub robot: RobotConfig,
    pub tool: ToolConfig,
    pub cell: CellConfig,
    pub process: ProcessConfig,
    pub backend: BackendConfig,
    pub link: LinkConfig,
    pub store: StoreConfig,
    pub service: ServiceConfig,
    pub calibration: CalibrationConfig,
    pub tracker: TrackerConfig,
}

/// The laser tracker the daemon's tracker campaigns measure with (`[tracker]`).
#[derive(Clone, Debug, PartialEq)]
pub enum TrackerConfig {
    /// No tracker: tracker campaigns are refused. The default beside a real robot.
    None,
    /// The simulated cell's tracker (with `backend.kind = "sim"` only; its default there).
    Simulated,
    /// A tracker bridge serving proto/tracker.proto at `address` ("http://host:port"),
    /// each call given `timeout`.
    Grpc {
        address: String,
        timeout: std::time::Duration,
    },
}

/// Longest a tracker call may be given [s] (a measurement takes well under a second).
pub const TRACKER_TIMEOUT_RANGE_S: (f64, f64) = (0.0, 600.0);

#[derive(Clone, Debug)]
pub struct RobotConfig {
    /// The nominal chain; it also defines the arm angle.
    pub nominal: MdhChain,
    /// A calibrated model, when the configuration names one.
    pub calibrated: Option<CalibratedModel>,
    pub limits: JointLimits,
}

/// A calibrated model loaded from its own file.
#[derive(Clone, Debug)]
pub struct CalibratedModel {
    pub source: PathBuf,
    pub chain: MdhChain,
    /// Identified tool translation [mm], replacing the configured one when present.
    pub tool: Option<Vector3<f64>>,
    /// Identified base pose in the world frame, replacing the configured one when present.
    pub base: Option<Pose>,
    /// Identified corrections of the reported joint angles (compliances, gear errors), when
    /// the file has any.
    pub correction: Option<JointCorrection>,
}

#[derive(Clone, Debug)]
pub struct ToolConfig {
    /// TCP in the flange frame [mm].
    pub translation: Vector3<f64>,
    pub mass_kg: f64,
}

#[derive(Clone, Debug)]
pub struct CellConfig {
    pub sphere_diameter_mm: f64,
    /// Sphere centres in the world frame [mm].
    pub sphere_centres: [Vector3<f64>; 3],
    /// Pull of the coupling's magnet [N].
    pub magnet_pull_n: f64,
    /// Pose of the robot base in the world frame.
    pub base: Pose,
}

/// The hold stiffness of a configuration written before `process.hold_stiffness_n_per_m`
/// existed (a campaign stored with one resumes as it ran) [N/m].
pub const HOLD_STIFFNESS_BEFORE_THE_KEY: f64 = 500.0;

/// Most attempts `process.max_retries` may allow a pose or a coupling.
pub const MAX_RETRIES: u32 = 100;

/// Most poses a sphere's sweep grid may have: sixteen times the paper's 625 (a campaign of
/// that size takes about two days of robot time).
pub const MAX_SWEEP_POSES: usize = 10_000;

/// The shortest and longest recording of a pose [s]: at least 10 samples at 1 kHz for a mean
/// and a deviation; beyond 10 minutes a pose is not a recording but a stall.
pub const RECORD_HOLD_RANGE_S: (f64, f64) = (0.01, 600.0);

/// Algorithm 2's parameters, in SI-with-millimetres units.
#[derive(Clone, Debug)]
pub struct ProcessConfig {
    /// [rad]
    pub home_joints: JointVector,
    /// [mm]
    pub approach_height_mm: f64,
    /// Translational stiffness x, y, z during the contact move [N/m].
    pub contact_stiffness: Vector3<f64>,
    /// [mm/s]
    pub contact_velocity_mm_s: f64,
    /// [N]
    pub contact_force_trigger_n: f64,
    /// [mm]
    pub contact_travel_limit_mm: f64,
    /// [N/m]
    pub settle_stiffness: f64,
    /// [s]
    pub settle_hold_s: f64,
    /// [N/m]
    pub move_stiffness: f64,
    /// [N/m]
    pub record_stiffness: f64,
    /// [s]
    pub record_hold_s: f64,
    /// [Hz]
    pub record_rate_hz: f64,
    /// [Nm/rad]
    pub rotational_stiffness: f64,
    pub damping_ratio: f64,
    /// [mm/s]
    pub free_velocity_mm_s: f64,
    /// [rad/s]
    pub sweep_angular_velocity: f64,
    /// [N]
    pub force_limit_n: f64,
    /// [mm]
    pub decouple_distance_mm: f64,
    /// Translational stiffness the control loop holds the TCP with when no motion runs [N/m].
    pub hold_stiffness: f64,
    pub max_retries: u32,
    pub sweep: SweepGrid,
}

/// The sweep grid [rad]: every combination of the four lists is one pose.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepGrid {
    pub rotation_x: Vec<f64>,
    pub rotation_y: Vec<f64>,
    pub rotation_z: Vec<f64>,
    pub arm_angle: Vec<f64>,
}

impl SweepGrid {
    /// The four axes' values, in a pose's order: rotations about x, y, z, then the arm angle.
    pub fn axes(&self) -> [&[f64]; 4] {
        [
            &self.rotation_x,
            &self.rotation_y,
            &self.rotation_z,
            &self.arm_angle,
        ]
    }

    /// Poses per sphere.
    pub fn len(&self) -> usize {
        // Saturating: a hostile file's lists must not wrap their product to a small one.
        self.rotation_x
            .len()
            .saturating_mul(self.rotation_y.len())
            .saturating_mul(self.rotation_z.len())
            .saturating_mul(self.arm_angle.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum BackendConfig {
    Sim(SimConfig),
    FriUdp(FriUdpConfig),
    KukaFri(KukaFriConfig),
}

impl BackendConfig {
    /// The simulator's seed: the configured one, or 1 for a configuration of a real robot
    /// (its dry-runs and `sim-robot`).
    pub fn simulator_seed(&self) -> u64 {
        match self {
            BackendConfig::Sim(sim) => sim.seed,
            BackendConfig::FriUdp(_) | BackendConfig::KukaFri(_) => 1,
        }
    }

    /// The robot's cycle [s]: the simulator's step or the link's send period.
    pub fn period_s(&self) -> f64 {
        match self {
            BackendConfig::Sim(sim) => sim.step_s,
            BackendConfig::FriUdp(udp) => f64::from(udp.send_period_ms) * 1e-3,
            BackendConfig::KukaFri(fri) => f64::from(fri.send_period_ms) * 1e-3,
        }
    }

    /// The simulated cell's scenario file (a simulator backend's only).
    pub fn scenario(&self) -> Option<&Path> {
        match self {
            BackendConfig::Sim(sim) => sim.scenario.as_deref(),
            BackendConfig::FriUdp(_) | BackendConfig::KukaFri(_) => None,
        }
    }
}

/// How the control loop treats the robot's silence (`[backend]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkConfig {
    /// Cycles lost in a row after which the link is given up (the motion ends, the campaign
    /// recovers). Default 20, libfranka's at 1 kHz.
    pub max_lost_cycles: u32,
    /// How long `receive` waits for the robot's next state, in send periods. Default 2.
    pub receive_timeout_periods: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub seed: u64,
    /// [s]
    pub step_s: f64,
    pub realtime: bool,
    /// Robot seconds per wall second in real time.
    pub speed: f64,
    /// The simulated cell's scenario file, for `selfcal run`.
    pub scenario: Option<PathBuf>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct FriUdpConfig {
    pub robot_address: SocketAddr,
    pub local_address: SocketAddr,
    /// [ms], 1 to 5.
    pub send_period_ms: u32,
}

/// A KUKA Sunrise controller's FRI session (`[backend.kuka_fri]`).
#[derive(Clone, Debug, PartialEq)]
pub struct KukaFriConfig {
    pub robot_address: SocketAddr,
    pub local_address: SocketAddr,
    /// [ms], 1 to 5: the FRI application's send period.
    pub send_period_ms: u32,
    pub version: crate::hal::kuka_fri::FriVersion,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StoreConfig {
    pub path: PathBuf,
}

/// Which kinematic parameters a calibration fits.
#[derive(Clone, Debug, PartialEq)]
pub enum ParameterChoice {
    /// The paper's Table 2: 21 MDH parameters.
    Paper,
    /// Algorithm 1 on the configured cell, its tool included.
    Algorithm1,
    /// These columns ([`crate::model::jacobian`]).
    Listed(Vec<usize>),
}

/// How `selfcal calibrate` fits a campaign (`[calibration]`; every key has a default).
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationConfig {
    /// Default [`ParameterChoice::Paper`].
    pub parameters: ParameterChoice,
    /// Fit the tool's translation where the data identifies it. Default true.
    pub fit_tool: bool,
    /// A joint's compliance is fitted when its recorded torques change sign and span at least
    /// this much [Nm]; 0 fits none. Default 5.
    pub compliance_torque_span_nm: f64,
    /// Fit each joint's gear error once per output turn (a sine and a cosine coefficient).
    /// Default false: on the simulated real cell it moved the validation by less than the
    /// seeds differ (docs/CALIBRATION.md).
    pub fit_gear_error: bool,
    /// The prior on the parameters' changes (a maximum a posteriori fit); `None` for plain
    /// least squares. Default on, with the standard deviations below.
    pub prior: Option<PriorConfig>,
    /// The gears' once-per-output-turn error a fit that leaves it out still has in its data:
    /// each sine and cosine coefficient's standard deviation [rad], whose effect on the
    /// parameters the reported deviations include (0: none). Default
    /// [`GEAR_ERROR_CATALOGUE_RAD`].
    pub gear_error_rad: f64,
    /// Each joint's gear soft zone a fit still has in its data: its first knee [Nm]
    /// ([`SOFT_ZONE_CATALOGUE_TORQUE_NM`]) ...
    pub soft_zone_torque_nm: [f64; 7],
    /// ... and how much softer the gear is below it than beyond, `1/K1 - 1/K2` [rad/Nm]
    /// ([`SOFT_ZONE_CATALOGUE_RAD_PER_NM`]): the reported deviations include what it may do
    /// to the parameters (0 for a joint: not considered).
    pub soft_zone_compliance_rad_per_nm: [f64; 7],
    /// Each gear's reduction ratio (default [`GEAR_RATIO`]) ...
    pub gear_ratio: [f64; 7],
    /// ... and the amplitude of its error twice per wave-generator turn [rad]
    /// ([`GEAR_WAVE_CATALOGUE_RAD`]): the reported deviations include what it may do to the
    /// parameters (0 for a joint: not considered).
    pub gear_wave_rad: [f64; 7],
    /// Estimate the considered errors (the gears' once-per-turn error, soft zone and
    /// wave-generator error) beside the parameters, a generalised least-squares fit, and keep
    /// the estimate where it explains most of the poses' scatter. Default true.
    pub estimate_considered: bool,
    /// The per-axis scatter of the poses that nothing modelled explains [mm], which weighs the
    /// considered errors' priors against the poses. Default [`WHITE_SCATTER_MM`].
    pub white_scatter_mm: f64,
    /// Folds of the held-out check on the sphere data. Default 5.
    pub holdout_folds: usize,
}

/// The poses' scatter no modelled error explains, per axis [mm]: the coupling's repeatability
/// and the encoders' leave 1-4 um on the simulated real cell; 10 um leaves room for a real
/// cell's unmodelled rest, so that the considered errors keep their priors' weight (on the
/// simulated cell 5 and 10 um validate alike, 20 um 10% worse; docs/CALIBRATION.md).
pub const WHITE_SCATTER_MM: f64 = 0.01;

/// The reduction ratio taken for every joint's gear where the configuration gives none (the
/// simulated cell's; an arm's own belong in `[calibration] gear_ratio`).
pub const GEAR_RATIO: [f64; 7] = [100.0; 7];
/// The catalogue's transmission accuracy (1 arcmin peak to peak; 1.5 for the size-14 gears of
/// joints 6 and 7), half of it twice per wave-generator turn, as an amplitude [rad].
pub const GEAR_WAVE_CATALOGUE_RAD: [f64; 7] = [
    7.27e-5, 7.27e-5, 7.27e-5, 7.27e-5, 7.27e-5, 1.091e-4, 1.091e-4,
];

/// The first knee `T1` of the harmonic drives an iiwa 7 carries (Harmonic Drive CSF/CSG
/// catalogue, sizes 25, 25, 20, 20, 20, 14, 14) [Nm].
pub const SOFT_ZONE_CATALOGUE_TORQUE_NM: [f64; 7] = [14.0, 14.0, 7.0, 7.0, 7.0, 2.0, 2.0];
/// The same gears' `1/K1 - 1/K2` (`K1` 25000, 13000, 3400 Nm/rad below `T1`; `K2` 34000,
/// 18000, 4700 beyond) [rad/Nm].
pub const SOFT_ZONE_CATALOGUE_RAD_PER_NM: [f64; 7] = [
    1.059e-5, 1.059e-5, 2.137e-5, 2.137e-5, 2.137e-5, 8.135e-5, 8.135e-5,
];

/// The catalogue's transmission accuracy as an amplitude: 1 arcmin peak to peak, half of it
/// once per output turn [rad].
pub const GEAR_ERROR_CATALOGUE_RAD: f64 = 7.3e-5;

/// Standard deviations of the parameters' changes from the nominal model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorConfig {
    /// Link lengths `d` and the tool [mm]. Default 0.5.
    pub length_mm: f64,
    /// Axis offsets `a` [mm]. Default 0.1.
    pub offset_mm: f64,
    /// Twists `alpha` and joint zeros `theta` [rad]. Default 0.03 deg.
    pub angle_rad: f64,
    /// Joint compliances [rad/Nm]. Default 2e-5.
    pub compliance_rad_per_nm: f64,
    /// The gear errors' sine and cosine coefficients [rad]. Default 2.5e-5 (the catalogue's
    /// 1 arcmin peak to peak, half of it once per output turn, is an amplitude of 7.3e-5; the
    /// tighter prior validated better on the simulated real cell).
    pub gear_rad: f64,
}

impl CalibrationConfig {
    /// The defaults of `[calibration]`.
    pub fn defaults() -> Self {
        Self {
            parameters: ParameterChoice::Paper,
            fit_tool: true,
            compliance_torque_span_nm: 5.0,
            fit_gear_error: false,
            prior: Some(PriorConfig {
                length_mm: 0.5,
                offset_mm: 0.1,
                angle_rad: 0.03f64.to_radians(),
                compliance_rad_per_nm: 2e-5,
                gear_rad: 2.5e-5,
            }),
            gear_error_rad: GEAR_ERROR_CATALOGUE_RAD,
            soft_zone_torque_nm: SOFT_ZONE_CATALOGUE_TORQUE_NM,
            soft_zone_compliance_rad_per_nm: SOFT_ZONE_CATALOGUE_RAD_PER_NM,
            gear_ratio: GEAR_RATIO,
            gear_wave_rad: GEAR_WAVE_CATALOGUE_RAD,
            estimate_considered: true,
            white_scatter_mm: WHITE_SCATTER_MM,
            holdout_folds: 5,
        }
    }
}

/// `selfcal run`'s settings (`[service]`).
#[derive(Clone, Debug, PartialEq)]
pub struct ServiceConfig {
    /// Where the gRPC API listens. Default `127.0.0.1:50051`.
    pub listen: SocketAddr,
    /// A file holding the bearer token every call must carry. Required on any address but
    /// loopback.
    pub token_file: Option<PathBuf>,
    pub autostart: Autostart,
    /// Poses per sphere of the campaigns the daemon starts by itself (`None`: the full grid).
    pub poses_per_sphere: Option<usize>,
    /// Calibrate a campaign when it completes. Default true.
    pub calibrate: bool,
    /// How long a safe stop (SIGTERM) may take before the daemon gives up and exits non-zero [s].
    pub stop_timeout_s: f64,
    pub realtime: RealtimeConfig,
}

/// Real-time set-up of the control thread (`[service.realtime]`).
#[derive(Clone, Debug, PartialEq)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority, 1 to 99; 0 leaves the thread to the normal scheduler. Default 80.
    pub priority: u32,
    /// `mlockall` the process, so no page fault stalls the loop. Default true.
    pub lock_memory: bool,
    /// Pin the control thread to this CPU. Default: not pinned.
    pub cpu: Option<usize>,
}

/// The API's default address: loopback only, where no token is needed.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:50051";

/// Stiffness range of the iiwa's Cartesian impedance controller [N/m].
const TRANSLATIONAL_STIFFNESS_RANGE: (f64, f64) = (0.0, 5000.0);
/// [Nm/rad]
const ROTATIONAL_STIFFNESS_RANGE: (f64, f64) = (0.0, 300.0);
/// Standard gravity, to turn the magnet's rated pull [kg] into a force.
const STANDARD_GRAVITY: f64 = 9.80665;
/// Smallest sine of the angle at any corner of the sphere triangle: below it, the three centres
/// are too close to a line to define the world frame's orientation.
const MIN_SPHERE_TRIANGLE_SINE: f64 = 0.05;

impl Config {
    /// Reads, parses and validates the file at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
            path: path.to_owned(),
            error,
        })?;
        let base_dir = path.parent().map(Path::to_owned).unwrap_or_default();
        Self::parse(&text, path, &base_dir)
    }

    /// The paper's cell (the built-in `config/default.toml`); relative paths are relative to
    /// the working directory.
    pub fn paper_default() -> Result<Self, ConfigError> {
        Self::parse(
            DEFAULT_CONFIG_TOML,
            Path::new(DEFAULT_CONFIG_NAME),
            Path::new(""),
        )
    }

    /// Parses and validates `text`, naming it `name` in errors; relative paths resolve
    /// against `base_dir`.
    pub fn parse(text: &str, name: &Path, base_dir: &Path) -> Result<Self, ConfigError> {
        let source = Source::new(name, text);
        let raw: RawConfig = source.deserialize()?;
        Self::from_raw(&raw, &source, base_dir)
    }

    /// The effective configuration as TOML, in the file's own layout.
    pub fn effective_toml(text: &str, name: &Path) -> Result<String, ConfigError> {
        let source = Source::new(name, text);
        let raw: RawConfig = source.deserialize()?;
        toml::to_string(&raw).map_err(|e| source.invalid_at(0..0, "", e.to_string()))
    }

    fn from_raw(raw: &RawConfig, source: &Source, base_dir: &Path) -> Result<Self, ConfigError> {
        let robot = resolve_robot(raw, source, base_dir)?;
        let tool = ToolConfig {
            translation: Vector3::from(
                source.finite_array(&raw.tool.translation_mm, "tool.translation_mm")?,
            ),
            mass_kg: source.in_range(
                &raw.tool.mass_kg,
                "tool.mass_kg",
                0.0,
                14.0,
                "a payload of 0 to 14 kg (the iiwa 7's rating is 7 kg)",
            )?,
        };
        let cell = resolve_cell(raw, source)?;
        let process = resolve_process(raw, source, &robot.limits)?;
        let backend = resolve_backend(raw, source, base_dir)?;
        let link = LinkConfig {
            max_lost_cycles: match &raw.backend.max_lost_cycles {
                None => 20,
                Some(value) if !(1..=10_000).contains(value.get_ref()) => {
                    return Err(source.invalid(
                        value,
                        "backend.max_lost_cycles",
                        format!(
                            "{} is out of range: expected 1 to 10000 cycles",
                            value.get_ref()
                        ),
                    ));
                }
                Some(value) => *value.get_ref(),
            },
            receive_timeout_periods: match &raw.backend.receive_timeout_periods {
                None => 2.0,
                Some(value) => source.in_range(
                    value,
                    "backend.receive_timeout_periods",
                    0.0,
                    100.0,
                    "above 0 and at most 100 send periods",
                )?,
            },
        };
        let store_path = &raw.store.path;
        if store_path.get_ref().trim().is_empty() {
            return Err(source.invalid(store_path, "store.path", "must name a folder"));
        }
        let store = StoreConfig {
            path: base_dir.join(store_path.get_ref()),
        };
        let service = resolve_service(raw, source, base_dir)?;
        let calibration = resolve_calibration(raw, source)?;
        let tracker = resolve_tracker(raw, source, &backend)?;
        Ok(Self {
            source: source.name.clone(),
            text: source.text.to_owned(),
            robot,
            tool,
            cell,
            process,
            backend,
            link,
            store,
            service,
            calibration,
            tracker,
        })
    }

    /// The nominal robot in this cell.
    pub fn nominal_model(&self) -> RobotModel {
        let arm = self.nominal_arm();
        RobotModel::new(
            self.robot.nominal.clone(),
            self.cell.base,
            self.tool.translation,
            self.robot.limits.clone(),
            arm,
        )
    }

    /// The robot the daemon drives: the calibrated model when one is configured, with its
    /// identified tool and base where it has them, else the nominal one.
    pub fn robot_model(&self) -> RobotModel {
        let nominal = self.nominal_model();
        match &self.robot.calibrated {
            None => nominal,
            Some(calibrated) => {
                let mut model = nominal.with_chain(calibrated.chain.clone());
                if let Some(tool) = calibrated.tool {
                    model.tool = tool;
                }
                if let Some(base) = calibrated.base {
                    model.base = base;
                }
                model
            }
        }
    }

    /// The ideal arm that defines the arm angle: the nominal chain's, which validation has
    /// checked is an SRS arm.
    fn nominal_arm(&self) -> SrsArm {
        SrsArm::from_chain(&self.robot.nominal, self.robot.limits.clone())
            .unwrap_or_else(|_| SrsArm::iiwa7(self.robot.limits.clone()))
    }
}

fn resolve_robot(
    raw: &RawConfig,
    source: &Source,
    base_dir: &Path,
) -> Result<RobotConfig, ConfigError> {
    let nominal = source.mdh(&raw.robot.mdh, "robot.mdh")?;
    let limits_raw = &raw.robot.limits;
    let position = source.each_in_range(
        &limits_raw.joint_position_deg,
        "robot.limits.joint_position_deg",
        0.0,
        180.0,
        "a limit above 0 and at most 180 deg",
    )?;
    let velocity = source.each_in_range(
        &limits_raw.joint_velocity_deg_s,
        "robot.limits.joint_velocity_deg_s",
        0.0,
        1000.0,
        "a velocity above 0 and at most 1000 deg/s",
    )?;
    let torque = source.each_in_range(
        &limits_raw.joint_torque_nm,
        "robot.limits.joint_torque_nm",
        0.0,
        1000.0,
        "a torque above 0 and at most 1000 Nm",
    )?;
    let limits = JointLimits::from_degrees(position, velocity, torque);
    if let Err(error) = SrsArm::from_chain(&nominal, limits.clone()) {
        return Err(source.invalid(
            &raw.robot.mdh,
            "robot.mdh",
            format!(
                "the nominal table must be an ideal iiwa (spherical shoulder and wrist): {error}"
            ),
        ));
    }
    let calibrated = match &raw.robot.calibrated_model {
        None => None,
        Some(path) => Some(load_calibrated(path, source, base_dir)?),
    };
    Ok(RobotConfig {
        nominal,
        calibrated,
        limits,
    })
}

fn load_calibrated(
    path: &Spanned<String>,
    source: &Source,
    base_dir: &Path,
) -> Result<CalibratedModel, ConfigError> {
    let file = base_dir.join(path.get_ref());
    let text = std::fs::read_to_string(&file).map_err(|error| {
        source.invalid(
            path,
            "robot.calibrated_model",
            format!(
                "cannot read the calibrated model {}: {error}",
                file.display()
            ),
        )
    })?;
    CalibratedModel::parse(&file, &text)
}

impl CalibratedModel {
    /// Loads a calibrated model file (as `selfcal calibrate` writes it).
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(file).map_err(|error| ConfigError::Read {
            path: file.to_owned(),
            error,
        })?;
        Self::parse(file, &text)
    }

    /// Parses a calibrated model's text; errors name `file`, line, column and key.
    pub fn parse(file: &Path, text: &str) -> Result<Self, ConfigError> {
        let model_source = Source::new(file, text);
        let raw: RawCalibratedModel = model_source.deserialize()?;
        let chain = model_source.mdh(&raw.mdh, "mdh")?;
        let tool = match &raw.tool_translation_mm {
            None => None,
            Some(t) => Some(Vector3::from(
                model_source.finite_array(t, "tool_translation_mm")?,
            )),
        };
        let base = match &raw.base {
            None => None,
            Some(placement) => Some(model_source.placement(placement, "base")?),
        };
        let joints =
            |key: &str, value: &Option<toml::Spanned<[f64; 7]>>, limit: f64, what: &str| {
                let Some(v) = value else {
                    return Ok(None);
                };
                let values = model_source.finite_array(v, key)?;
                if values.iter().any(|x| x.abs() > limit) {
                    return Err(model_source.invalid(v, key, what));
                }
                Ok(Some(JointVector::from(values)))
            };
        let compliance = joints(
            "compliance_rad_per_nm",
            &raw.compliance_rad_per_nm,
            1e-2,
            "a compliance above 0.01 rad/Nm is no iiwa joint",
        )?;
        let gear_limit = "a gear error above 0.01 rad (34 arcmin) is no harmonic drive";
        let gear_sine = joints("gear_sine_rad", &raw.gear_sine_rad, 1e-2, gear_limit)?;
        let gear_cosine = joints("gear_cosine_rad", &raw.gear_cosine_rad, 1e-2, gear_limit)?;
        let wave_cycles = joints(
            "wave_cycles",
            &raw.wave_cycles,
            2000.0,
            "more than 2000 cycles a radian is no harmonic drive's wave generator (twice a ratio of at most 1000)",
        )?;
        let wave_sine = joints("wave_sine_rad", &raw.wave_sine_rad, 1e-2, gear_limit)?;
        let wave_cosine = joints("wave_cosine_rad", &raw.wave_cosine_rad, 1e-2, gear_limit)?;
        let coefficients = [
            ("wave_sine_rad", &raw.wave_sine_rad),
            ("wave_cosine_rad", &raw.wave_cosine_rad),
        ];
        if let (None, Some((key, value))) = (
            wave_cycles,
            coefficients
                .into_iter()
                .find_map(|(key, value)| value.as_ref().map(|v| (key, v))),
        ) {
            return Err(model_source.invalid(
                value,
                key,
                "a wave-generator error needs its wave_cycles (twice each gear's ratio)",
            ));
        }
        let soft_zone_knee_nm = joints(
            "soft_zone_knee_nm",
            &raw.soft_zone_knee_nm,
            200.0,
            "a soft-zone knee above 200 Nm is beyond any torque an iiwa 7 joint carries",
        )?;
        let soft_zone_compliance = joints(
            "soft_zone_compliance_rad_per_nm",
            &raw.soft_zone_compliance_rad_per_nm,
            1e-2,
            "a compliance above 0.01 rad/Nm is no iiwa joint",
        )?;
        if let (Some(value), None) = (&raw.soft_zone_compliance_rad_per_nm, &soft_zone_knee_nm) {
            return Err(model_source.invalid(
                value,
                "soft_zone_compliance_rad_per_nm",
                "a soft zone needs its soft_zone_knee_nm",
            ));
        }
        let parts = [
            compliance,
            gear_sine,
            gear_cosine,
            wave_cycles,
            wave_sine,
            wave_cosine,
            soft_zone_knee_nm,
            soft_zone_compliance,
        ];
        let correction = parts.iter().any(Option::is_some).then(|| JointCorrection {
            compliance: compliance.unwrap_or_default(),
            gear_sine: gear_sine.unwrap_or_default(),
            gear_cosine: gear_cosine.unwrap_or_default(),
            wave_cycles: wave_cycles.unwrap_or_default(),
            wave_sine: wave_sine.unwrap_or_default(),
            wave_cosine: wave_cosine.unwrap_or_default(),
            soft_zone_knee_nm: soft_zone_knee_nm.unwrap_or_default(),
            soft_zone_compliance: soft_zone_compliance.unwrap_or_default(),
        });
        Ok(CalibratedModel {
            source: file.to_owned(),
            chain,
            tool,
            base,
            correction,
        })
    }
}

fn resolve_cell(raw: &RawConfig, source: &Source) -> Result<CellConfig, ConfigError> {
    let cell = &raw.cell;
    // A precision sphere a magnetic cup can seat on: a 2 mm ball or a 1 m one is a typo.
    let diameter = source.plausible(
        &cell.sphere_diameter_mm,
        "cell.sphere_diameter_mm",
        (5.0, 200.0),
        "mm",
    )?;
    let key = "cell.sphere_centres_mm";
    let centres_raw = cell.sphere_centres_mm.get_ref();
    if centres_raw.iter().flatten().any(|x| !x.is_finite()) {
        return Err(source.invalid(
            &cell.sphere_centres_mm,
            key,
            "every coordinate must be a finite number",
        ));
    }
    let centres = centres_raw.map(Vector3::from);
    for (i, j) in [(0, 1), (1, 2), (0, 2)] {
        let distance = (centres[i] - centres[j]).norm();
        if distance <= diameter {
            return Err(source.invalid(
                &cell.sphere_centres_mm,
                key,
                format!(
                    "spheres {} and {} are {distance:.3} mm apart, closer than a sphere diameter",
                    i + 1,
                    j + 1
                ),
            ));
        }
    }
    let smallest_sine = (0..3)
        .map(|k| {
            let (a, b) = (
                centres[(k + 1) % 3] - centres[k],
                centres[(k + 2) % 3] - centres[k],
            );
            a.cross(&b).norm() / (a.norm() * b.norm())
        })
        .fold(f64::INFINITY, f64::min);
    if smallest_sine < MIN_SPHERE_TRIANGLE_SINE {
        return Err(source.invalid(
            &cell.sphere_centres_mm,
            key,
            format!(
                "the three sphere centres are (nearly) collinear: the sharpest corner of their triangle is {:.2} deg, at least {:.2} deg is needed to define the world frame",
                smallest_sine.asin().to_degrees(),
                MIN_SPHERE_TRIANGLE_SINE.asin().to_degrees()
            ),
        ));
    }
    let magnet = source.in_range(
        &cell.magnet_pull_kg,
        "cell.magnet_pull_kg",
        0.0,
        50.0,
        "a pull above 0 and at most 50 kg",
    )?;
    Ok(CellConfig {
        sphere_diameter_mm: diameter,
        sphere_centres: centres,
        magnet_pull_n: magnet * STANDARD_GRAVITY,
        base: source.placement(&cell.base, "cell.base")?,
    })
}

fn resolve_process(
    raw: &RawConfig,
    source: &Source,
    limits: &JointLimits,
) -> Result<ProcessConfig, ConfigError> {
    let p = &raw.process;
    let key = |name: &str| format!("process.{name}");
    let (k_lo, k_hi) = TRANSLATIONAL_STIFFNESS_RANGE;
    let stiffness = |value: &Spanned<f64>, name: &str| {
        source.in_range(
            value,
            &key(name),
            k_lo,
            k_hi,
            "a stiffness above 0 and at most 5000 N/m",
        )
    };
    let positive = |value: &Spanned<f64>, name: &str, max: f64, what: &str| {
        source.in_range(value, &key(name), 0.0, max, what)
    };
    let home_deg = source.finite_array(&p.home_joints_deg, "process.home_joints_deg")?;
    let home_joints = JointVector::from(home_deg.map(f64::to_radians));
    if let Some(v) = limits.position_violation(&home_joints) {
        return Err(source.invalid(
            &p.home_joints_deg,
            "process.home_joints_deg",
            format!(
                "joint {} at {:.3} deg is outside its limit of +/-{:.3} deg",
                v.joint,
                v.value.to_degrees(),
                v.limit.to_degrees()
            ),
        ));
    }
    let contact_stiffness = source.each_in_range(
        &p.contact_stiffness_n_per_m,
        &key("contact_stiffness_n_per_m"),
        k_lo,
        k_hi,
        "a stiffness above 0 and at most 5000 N/m",
    )?;
    let (r_lo, r_hi) = ROTATIONAL_STIFFNESS_RANGE;
    // Below 0.5 N the trigger fires on the force sensor's noise.
    let trigger = source.plausible(
        &p.contact_force_trigger_n,
        "process.contact_force_trigger_n",
        (0.5, 100.0),
        "N",
    )?;
    let force_limit = positive(
        &p.force_limit_n,
        "force_limit_n",
        200.0,
        "a force above 0 and at most 200 N",
    )?;
    if force_limit <= trigger {
        return Err(source.invalid(
            &p.force_limit_n,
            "process.force_limit_n",
            format!("must exceed process.contact_force_trigger_n ({trigger} N), or every contact would be a fault"),
        ));
    }
    let damping_ratio = source.in_range(
        &p.damping_ratio,
        "process.damping_ratio",
        0.0,
        1.0,
        "a damping ratio above 0 and at most 1",
    )?;
    let record_rate = positive(
        &p.record_rate_hz,
        "record_rate_hz",
        1000.0,
        "a rate above 0 and at most the 1000 Hz cycle",
    )?;
    let sweep = &p.sweep;
    let grid = |value: &Spanned<Vec<f64>>, name: &str| -> Result<Vec<f64>, ConfigError> {
        let full = format!("process.sweep.{name}");
        let list = value.get_ref();
        if list.is_empty() {
            return Err(source.invalid(value, &full, "needs at least one angle"));
        }
        if let Some(bad) = list.iter().find(|x| !(x.is_finite() && x.abs() <= 90.0)) {
            return Err(source.invalid(
                value,
                &full,
                format!("{bad} deg is not an angle within +/-90 deg"),
            ));
        }
        Ok(list.iter().map(|x| x.to_radians()).collect())
    };
    Ok(ProcessConfig {
        home_joints,
        approach_height_mm: positive(
            &p.approach_height_mm,
            "approach_height_mm",
            500.0,
            "a height above 0 and at most 500 mm",
        )?,
        contact_stiffness: Vector3::from(contact_stiffness),
        // Below 0.5 mm/s a contact move of the approach height takes minutes.
        contact_velocity_mm_s: source.plausible(
            &p.contact_velocity_mm_s,
            "process.contact_velocity_mm_s",
            (0.5, 250.0),
            "mm/s",
        )?,
        contact_force_trigger_n: trigger,
        contact_travel_limit_mm: positive(
            &p.contact_travel_limit_mm,
            "contact_travel_limit_mm",
            500.0,
            "a distance above 0 and at most 500 mm",
        )?,
        settle_stiffness: stiffness(&p.settle_stiffness_n_per_m, "settle_stiffness_n_per_m")?,
        settle_hold_s: positive(
            &p.settle_hold_s,
            "settle_hold_s",
            600.0,
            "a time above 0 and at most 600 s",
        )?,
        move_stiffness: stiffness(&p.move_stiffness_n_per_m, "move_stiffness_n_per_m")?,
        record_stiffness: stiffness(&p.record_stiffness_n_per_m, "record_stiffness_n_per_m")?,
        record_hold_s: source.plausible(
            &p.record_hold_s,
            "process.record_hold_s",
            RECORD_HOLD_RANGE_S,
            "s",
        )?,
        record_rate_hz: record_rate,
        rotational_stiffness: source.in_range(
            &p.rotational_stiffness_nm_per_rad,
            "process.rotational_stiffness_nm_per_rad",
            r_lo,
            r_hi,
            "a stiffness above 0 and at most 300 Nm/rad",
        )?,
        damping_ratio,
        free_velocity_mm_s: source.plausible(
            &p.free_velocity_mm_s,
            "process.free_velocity_mm_s",
            (1.0, 1000.0),
            "mm/s",
        )?,
        sweep_angular_velocity: positive(
            &p.sweep_angular_velocity_deg_s,
            "sweep_angular_velocity_deg_s",
            90.0,
            "an angular velocity above 0 and at most 90 deg/s",
        )?
        .to_radians(),
        force_limit_n: force_limit,
        decouple_distance_mm: positive(
            &p.decouple_distance_mm,
            "decouple_distance_mm",
            300.0,
            "a distance above 0 and at most 300 mm",
        )?,
        hold_stiffness: match &p.hold_stiffness_n_per_m {
            Some(value) => stiffness(value, "hold_stiffness_n_per_m")?,
            None => HOLD_STIFFNESS_BEFORE_THE_KEY,
        },
        max_retries: match *p.max_retries.get_ref() {
            retries if retries <= MAX_RETRIES => retries,
            retries => {
                return Err(source.invalid(
                    &p.max_retries,
                    "process.max_retries",
                    format!("{retries} is more than {MAX_RETRIES}: a pose or coupling that fails that often will not succeed"),
                ));
            }
        },
        sweep: {
            let sweep = SweepGrid {
                rotation_x: grid(&sweep.rotation_x_deg, "rotation_x_deg")?,
                rotation_y: grid(&sweep.rotation_y_deg, "rotation_y_deg")?,
                rotation_z: grid(&sweep.rotation_z_deg, "rotation_z_deg")?,
                arm_angle: grid(&sweep.arm_angle_deg, "arm_angle_deg")?,
            };
            if sweep.len() > MAX_SWEEP_POSES {
                return Err(source.invalid(
                    &p.sweep.rotation_x_deg,
                    "process.sweep",
                    format!(
                        "{} poses a sphere (the product of the four lists) is more than {MAX_SWEEP_POSES}: the paper's grid is 625",
                        sweep.len()
                    ),
                ));
            }
            sweep
        },
    })
}

fn resolve_calibration(raw: &RawConfig, source: &Source) -> Result<CalibrationConfig, ConfigError> {
    let defaults = CalibrationConfig::defaults();
    let Some(c) = &raw.calibration else {
        return Ok(defaults);
    };
    let parameters = match &c.parameters {
        None => defaults.parameters,
        Some(value) => match value.get_ref() {
            raw::RawParameters::Named(name) if name == "paper" => ParameterChoice::Paper,
            raw::RawParameters::Named(name) if name == "algorithm1" => ParameterChoice::Algorithm1,
            raw::RawParameters::Named(name) => {
                return Err(source.invalid(
                    value,
                    "calibration.parameters",
                    format!(
                        "{name:?} is not a parameter set: expected \"paper\", \"algorithm1\" or a list of names such as [\"alpha1\", \"a1\", \"theta2\", \"d2\"]"
                    ),
                ));
            }
            raw::RawParameters::Listed(names) => {
                let mut columns = Vec::with_capacity(names.len());
                for name in names {
                    let column = crate::model::jacobian::column_of_name(name)
                        .filter(|c| (4..crate::model::jacobian::MDH_PARAMETERS).contains(c))
                        .ok_or_else(|| {
                            source.invalid(
                                value,
                                "calibration.parameters",
                                format!(
                                    "{name:?} is not a fittable MDH parameter: expected alpha1..alpha6, a1..a6, theta2..theta7, d2..d7 (joint 1's four go with the world frame)"
                                ),
                            )
                        })?;
                    if columns.contains(&column) {
                        return Err(source.invalid(
                            value,
                            "calibration.parameters",
                            format!("{name:?} is listed twice"),
                        ));
                    }
                    columns.push(column);
                }
                if columns.is_empty() {
                    return Err(source.invalid(
                        value,
                        "calibration.parameters",
                        "the list is empty: name at least one parameter",
                    ));
                }
                ParameterChoice::Listed(columns)
            }
        },
    };
    let span = match &c.compliance_torque_span_nm {
        None => defaults.compliance_torque_span_nm,
        Some(value) if *value.get_ref() == 0.0 => 0.0,
        Some(value) => source.in_range(
            value,
            "calibration.compliance_torque_span_nm",
            0.0,
            500.0,
            "0 (no compliance) or a torque span up to 500 Nm",
        )?,
    };
    let default_prior = defaults.prior.unwrap_or(PriorConfig {
        length_mm: 0.5,
        offset_mm: 0.1,
        angle_rad: 0.03f64.to_radians(),
        compliance_rad_per_nm: 2e-5,
        gear_rad: 2.5e-5,
    });
    let sigma =
        |value: &Option<toml::Spanned<f64>>, key: &str, default: f64, hi: f64, unit: &str| {
            match value {
                None => Ok(default),
                Some(v) => {
                    source.in_range(v, key, 0.0, hi, &format!("above 0 and at most {hi} {unit}"))
                }
            }
        };
    let prior = if c.prior.unwrap_or(true) {
        Some(PriorConfig {
            length_mm: sigma(
                &c.prior_length_mm,
                "calibration.prior_length_mm",
                default_prior.length_mm,
                10.0,
                "mm",
            )?,
            offset_mm: sigma(
                &c.prior_offset_mm,
                "calibration.prior_offset_mm",
                default_prior.offset_mm,
                10.0,
                "mm",
            )?,
            angle_rad: sigma(
                &c.prior_angle_deg,
                "calibration.prior_angle_deg",
                default_prior.angle_rad.to_degrees(),
                1.0,
                "deg",
            )?
            .to_radians(),
            compliance_rad_per_nm: sigma(
                &c.prior_compliance_rad_per_nm,
                "calibration.prior_compliance_rad_per_nm",
                default_prior.compliance_rad_per_nm,
                1e-3,
                "rad/Nm",
            )?,
            gear_rad: sigma(
                &c.prior_gear_rad,
                "calibration.prior_gear_rad",
                default_prior.gear_rad,
                1e-2,
                "rad",
            )?,
        })
    } else {
        None
    };
    let holdout_folds = match &c.holdout_folds {
        None => defaults.holdout_folds,
        Some(value) if *value.get_ref() == 1 || *value.get_ref() > 20 => {
            return Err(source.invalid(
                value,
                "calibration.holdout_folds",
                format!(
                    "{} folds: expected 0 (no held-out check) or 2 to 20",
                    value.get_ref()
                ),
            ));
        }
        Some(value) => *value.get_ref() as usize,
    };
    let gear_error_rad = match &c.gear_error_rad {
        None => defaults.gear_error_rad,
        Some(value) => source.plausible(value, "calibration.gear_error_rad", (0.0, 1e-2), "rad")?,
    };
    let soft_zone_torque_nm = match &c.soft_zone_torque_nm {
        None => defaults.soft_zone_torque_nm,
        Some(value) => source.each_in_range(
            value,
            "calibration.soft_zone_torque_nm",
            0.0,
            200.0,
            "above 0 and at most 200 Nm (the iiwa 7's joints carry at most 176)",
        )?,
    };
    let soft_zone_compliance_rad_per_nm = match &c.soft_zone_compliance_rad_per_nm {
        None => defaults.soft_zone_compliance_rad_per_nm,
        Some(value) => source.each_zero_to(
            value,
            "calibration.soft_zone_compliance_rad_per_nm",
            1e-3,
            "0 (not considered) to 1e-3 rad/Nm",
        )?,
    };
    let gear_ratio = match &c.gear_ratio {
        None => defaults.gear_ratio,
        Some(value) => source.each_in_range(
            value,
            "calibration.gear_ratio",
            1.0,
            1000.0,
            "above 1 and at most 1000 (a harmonic drive's ratio: 30 to 160)",
        )?,
    };
    let gear_wave_rad = match &c.gear_wave_rad {
        None => defaults.gear_wave_rad,
        Some(value) => source.each_zero_to(
            value,
            "calibration.gear_wave_rad",
            1e-2,
            "0 (not considered) to 0.01 rad",
        )?,
    };
    let white_scatter_mm = match &c.white_scatter_mm {
        None => defaults.white_scatter_mm,
        Some(value) => {
            source.plausible(value, "calibration.white_scatter_mm", (1e-4, 1.0), "mm")?
        }
    };
    Ok(CalibrationConfig {
        parameters,
        fit_tool: c.fit_tool.unwrap_or(defaults.fit_tool),
        compliance_torque_span_nm: span,
        fit_gear_error: c.fit_gear_error.unwrap_or(defaults.fit_gear_error),
        prior,
        gear_error_rad,
        soft_zone_torque_nm,
        soft_zone_compliance_rad_per_nm,
        gear_ratio,
        gear_wave_rad,
        estimate_considered: c
            .estimate_considered
            .unwrap_or(defaults.estimate_considered),
        white_scatter_mm,
        holdout_folds,
    })
}

fn resolve_tracker(
    raw: &RawConfig,
    source: &Source,
    backend: &BackendConfig,
) -> Result<TrackerConfig, ConfigError> {
    let Some(tracker) = &raw.tracker else {
        return Ok(match backend {
            BackendConfig::Sim(_) => TrackerConfig::Simulated,
            _ => TrackerConfig::None,
        });
    };
    let simulated_backend = matches!(backend, BackendConfig::Sim(_));
    let kind = tracker.kind.as_ref().map(|k| (k.get_ref().as_str(), k));
    let extra = |key: &str, value: Option<std::ops::Range<usize>>, kind: &str| match value {
        Some(span) => Err(source.invalid_at(
            span,
            &format!("tracker.{key}"),
            format!("a tracker of kind \"{kind}\" has no {key}"),
        )),
        None => Ok(()),
    };
    let address_span = tracker.address.as_ref().map(Spanned::span);
    let timeout_span = tracker.timeout_s.as_ref().map(Spanned::span);
    match kind {
        None if tracker.address.is_none() => {
            extra("timeout_s", timeout_span, "simulated")?;
            Ok(if simulated_backend {
                TrackerConfig::Simulated
            } else {
                TrackerConfig::None
            })
        }
        Some(("none", _)) => {
            extra("address", address_span, "none")?;
            extra("timeout_s", timeout_span, "none")?;
            Ok(TrackerConfig::None)
        }
        Some(("simulated", value)) => {
            extra("address", address_span, "simulated")?;
            extra("timeout_s", timeout_span, "simulated")?;
            if !simulated_backend {
                return Err(source.invalid(
                    value,
                    "tracker.kind",
                    "the simulated tracker measures the simulated cell: it needs backend.kind = \"sim\" (beside a real robot, \"grpc\" with the address of the tracker's bridge)",
                ));
            }
            Ok(TrackerConfig::Simulated)
        }
        // An address alone means a bridge.
        None | Some(("grpc", _)) => {
            let Some(address) = &tracker.address else {
                let message =
                    "a \"grpc\" tracker needs tracker.address, its bridge's \"http://host:port\"";
                return Err(match &tracker.kind {
                    Some(value) => source.invalid(value, "tracker.kind", message),
                    None => source.invalid_at(0..0, "tracker.address", message),
                });
            };
            let text = address.get_ref().trim();
            let rest = match text.split_once("://") {
                Some(("http" | "https", rest)) => Some(rest),
                Some(_) => None,
                None => Some(text),
            };
            let valid = rest.is_some_and(|rest| {
                rest.contains(':') && !rest.starts_with(':') && !rest.contains(char::is_whitespace)
            });
            if !valid {
                return Err(source.invalid(
                    address,
                    "tracker.address",
                    format!(
                        "{:?} is not a bridge's address: expected \"http://host:port\" or \"host:port\"",
                        address.get_ref()
                    ),
                ));
            }
            let timeout_s = match &tracker.timeout_s {
                Some(value) => source.in_range(
                    value,
                    "tracker.timeout_s",
                    TRACKER_TIMEOUT_RANGE_S.0,
                    TRACKER_TIMEOUT_RANGE_S.1,
                    "above 0 and at most 600 s",
                )?,
                None => crate::tracker::grpc::DEFAULT_TIMEOUT.as_secs_f64(),
            };
            Ok(TrackerConfig::Grpc {
                address: text.to_owned(),
                timeout: std::time::Duration::from_secs_f64(timeout_s),
            })
        }
        Some((other, value)) => Err(source.invalid(
            value,
            "tracker.kind",
            format!("{other:?} is not a tracker: expected \"none\", \"simulated\" or \"grpc\""),
        )),
    }
}

fn resolve_service(
    raw: &RawConfig,
    source: &Source,
    base_dir: &Path,
) -> Result<ServiceConfig, ConfigError> {
    let defaults = raw::RawService {
        listen: None,
        token_file: None,
        autostart: None,
        poses_per_sphere: None,
        calibrate: None,
        stop_timeout_s: None,
        realtime: None,
    };
    let service = raw.service.as_ref().unwrap_or(&defaults);
    let listen = match &service.listen {
        Some(value) => value.get_ref().parse::<SocketAddr>().map_err(|e| {
            source.invalid(
                value,
                "service.listen",
                format!(
                    "{:?} is not an IP address and port such as \"{DEFAULT_LISTEN}\": {e}",
                    value.get_ref()
                ),
            )
        })?,
        None => DEFAULT_LISTEN
            .parse()
            .map_err(|_| source.invalid_at(0..0, "service.listen", "bad built-in default"))?,
    };
    let token_file = match &service.token_file {
        Some(value) if value.get_ref().trim().is_empty() => {
            return Err(source.invalid(value, "service.token_file", "must name a file"));
        }
        Some(value) => Some(base_dir.join(value.get_ref())),
        None => None,
    };
    if !listen.ip().is_loopback() && token_file.is_none() {
        let message = format!(
            "{listen} is reachable from other machines: set service.token_file to a file holding \
             the bearer token every call must carry, or listen on 127.0.0.1"
        );
        return Err(match &service.listen {
            Some(value) => source.invalid(value, "service.listen", message),
            None => source.invalid_at(0..0, "service.listen", message),
        });
    }
    let poses_per_sphere = match &service.poses_per_sphere {
        Some(value) if *value.get_ref() == 0 => {
            return Err(source.invalid(
                value,
                "service.poses_per_sphere",
                "0 poses: expected at least 1 (leave the key out for the full grid)",
            ));
        }
        Some(value) => Some(*value.get_ref() as usize),
        None => None,
    };
    let stop_timeout_s = match &service.stop_timeout_s {
        Some(value) => source.in_range(
            value,
            "service.stop_timeout_s",
            0.0,
            3600.0,
            "above 0 and at most 3600 s",
        )?,
        None => 120.0,
    };
    let realtime = match &service.realtime {
        None => RealtimeConfig {
            priority: 80,
            lock_memory: true,
            cpu: None,
        },
        Some(rt) => {
            let priority = match &rt.priority {
                Some(value) if *value.get_ref() > 99 => {
                    return Err(source.invalid(
                        value,
                        "service.realtime.priority",
                        format!(
                            "{} is out of range: expected 1 to 99 (SCHED_FIFO), or 0 for the normal scheduler",
                            value.get_ref()
                        ),
                    ));
                }
                Some(value) => *value.get_ref(),
                None => 80,
            };
            // CPU_SETSIZE; whether the CPU exists on this machine is checked when the daemon
            // pins the thread (a configuration may be checked on another machine).
            let cpu = match &rt.cpu {
                Some(value) if *value.get_ref() >= 1024 => {
                    return Err(source.invalid(
                        value,
                        "service.realtime.cpu",
                        format!(
                            "CPU {} is out of range: expected 0 to 1023",
                            value.get_ref()
                        ),
                    ));
                }
                Some(value) => Some(*value.get_ref() as usize),
                None => None,
            };
            RealtimeConfig {
                priority,
                lock_memory: rt.lock_memory.unwrap_or(true),
                cpu,
            }
        }
    };
    Ok(ServiceConfig {
        listen,
        token_file,
        autostart: service
            .autostart
            .as_ref()
            .map_or(Autostart::Never, |a| *a.get_ref()),
        poses_per_sphere,
        calibrate: service.calibrate.unwrap_or(true),
        stop_timeout_s,
        realtime,
    })
}

fn resolve_backend(
    raw: &RawConfig,
    source: &Source,
    base_dir: &Path,
) -> Result<BackendConfig, ConfigError> {
    let backend = &raw.backend;
    match backend.kind.get_ref() {
        BackendKind::Sim => {
            let Some(sim) = &backend.sim else {
                return Err(source.invalid(
                    &backend.kind,
                    "backend.kind",
                    "is \"sim\" but there is no [backend.sim] table",
                ));
            };
            let sim_ref = sim.get_ref();
            let step_ms = source.in_range(
                &sim_ref.step_ms,
                "backend.sim.step_ms",
                0.0,
                100.0,
                "a step above 0 and at most 100 ms",
            )?;
            let speed = match &sim_ref.speed {
                Some(value) => source.in_range(
                    value,
                    "backend.sim.speed",
                    0.0,
                    1000.0,
                    "above 0 and at most 1000 robot seconds per wall second",
                )?,
                None => 1.0,
            };
            let scenario = match &sim_ref.scenario {
                Some(value) if value.get_ref().trim().is_empty() => {
                    return Err(source.invalid(value, "backend.sim.scenario", "must name a file"));
                }
                Some(value) => Some(base_dir.join(value.get_ref())),
                None => None,
            };
            Ok(BackendConfig::Sim(SimConfig {
                seed: sim_ref.seed,
                step_s: step_ms * 1e-3,
                realtime: sim_ref.realtime,
                speed,
                scenario,
            }))
        }
        BackendKind::FriUdp => {
            let Some(fri) = &backend.fri_udp else {
                return Err(source.invalid(
                    &backend.kind,
                    "backend.kind",
                    "is \"fri-udp\" but there is no [backend.fri_udp] table",
                ));
            };
            let fri = fri.get_ref();
            Ok(BackendConfig::FriUdp(FriUdpConfig {
                robot_address: address(
                    source,
                    &fri.robot_address,
                    "backend.fri_udp.robot_address",
                )?,
                local_address: address(
                    source,
                    &fri.local_address,
                    "backend.fri_udp.local_address",
                )?,
                send_period_ms: send_period(
                    source,
                    &fri.send_period_ms,
                    "backend.fri_udp.send_period_ms",
                )?,
            }))
        }
        BackendKind::KukaFri => {
            let Some(fri) = &backend.kuka_fri else {
                return Err(source.invalid(
                    &backend.kind,
                    "backend.kind",
                    "is \"kuka-fri\" but there is no [backend.kuka_fri] table",
                ));
            };
            let fri = fri.get_ref();
            let version =
                fri.version.get_ref().parse().map_err(|e: String| {
                    source.invalid(&fri.version, "backend.kuka_fri.version", e)
                })?;
            Ok(BackendConfig::KukaFri(KukaFriConfig {
                robot_address: address(
                    source,
                    &fri.robot_address,
                    "backend.kuka_fri.robot_address",
                )?,
                local_address: address(
                    source,
                    &fri.local_address,
                    "backend.kuka_fri.local_address",
                )?,
                send_period_ms: send_period(
                    source,
                    &fri.send_period_ms,
                    "backend.kuka_fri.send_period_ms",
                )?,
                version,
            }))
        }
    }
}

fn address(source: &Source, value: &Spanned<String>, key: &str) -> Result<SocketAddr, ConfigError> {
    value.get_ref().parse::<SocketAddr>().map_err(|e| {
        source.invalid(
            value,
            key,
            format!(
                "{:?} is not an IP address and port such as \"127.0.0.1:30200\": {e}",
                value.get_ref()
            ),
        )
    })
}

fn send_period(source: &Source, value: &Spanned<u32>, key: &str) -> Result<u32, ConfigError> {
    let period = *value.get_ref();
    if !(1..=5).contains(&period) {
        return Err(source.invalid(
            value,
            key,
            format!("{period} ms is outside the FRI send periods of 1 to 5 ms"),
        ));
    }
    Ok(period)
}

/// A file being parsed: its name and text, to turn byte spans into lines and columns.
struct Source<'a> {
    name: PathBuf,
    text: &'a str,
}

impl<'a> Source<'a> {
    fn new(name: &Path, text: &'a str) -> Self {
        Self {
            name: name.to_owned(),
            text,
        }
    }

    fn deserialize<T: serde::de::DeserializeOwned>(&self) -> Result<T, ConfigError> {
        let deserializer = toml::Deserializer::parse(self.text)
            .map_err(|e| self.invalid_at(e.span().unwrap_or(0..0), "", e.message().to_owned()))?;
        serde_path_to_error::deserialize(deserializer).map_err(|error| {
            // `Spanned` adds a private field to the path; the user's key is what precedes it.
            let key = error
                .path()
                .to_string()
                .split('.')
                .filter(|segment| !segment.starts_with("$__") && !segment.is_empty())
                .collect::<Vec<_>>()
                .join(".");
            let inner = error.into_inner();
            self.invalid_at(
                inner.span().unwrap_or(0..0),
                &key,
                inner.message().to_owned(),
            )
        })
    }

    fn invalid_at(&self, span: Range<usize>, key: &str, message: impl Into<String>) -> ConfigError {
        let (line, column) = line_column(self.text, span.start);
        ConfigError::Invalid {
            file: self.name.clone(),
            line,
            column,
            key: key.to_owned(),
            message: crate::text::bounded_message(&suggest(key, &message.into())),
        }
    }

    fn invalid<T>(&self, value: &Spanned<T>, key: &str, message: impl Into<String>) -> ConfigError {
        self.invalid_at(value.span(), key, message)
    }

    /// `lo <= value <= hi`, the range of values a real cell uses: outside it is a typo or a
    /// unit mistake (0.025 for 25 mm/s), refused with the range.
    fn plausible(
        &self,
        value: &Spanned<f64>,
        key: &str,
        (lo, hi): (f64, f64),
        unit: &str,
    ) -> Result<f64, ConfigError> {
        let x = *value.get_ref();
        if (lo..=hi).contains(&x) {
            Ok(x)
        } else {
            Err(self.invalid(
                value,
                key,
                format!("{x} {unit} is not plausible: expected {lo} to {hi} {unit}"),
            ))
        }
    }

    /// `lo < value <= hi`.
    fn in_range(
        &self,
        value: &Spanned<f64>,
        key: &str,
        lo: f64,
        hi: f64,
        expected: &str,
    ) -> Result<f64, ConfigError> {
        let x = *value.get_ref();
        if x > lo && x <= hi {
            Ok(x)
        } else {
            Err(self.invalid(
                value,
                key,
                format!("{x} is out of range: expected {expected}"),
            ))
        }
    }

    /// Every element in `0 <= x <= hi` (0 turning the element's joint off).
    fn each_zero_to<const N: usize>(
        &self,
        value: &Spanned<[f64; N]>,
        key: &str,
        hi: f64,
        expected: &str,
    ) -> Result<[f64; N], ConfigError> {
        self.each_where(value, key, |x| (0.0..=hi).contains(&x), expected)
    }

    /// Every element in `lo < x <= hi`.
    fn each_in_range<const N: usize>(
        &self,
        value: &Spanned<[f64; N]>,
        key: &str,
        lo: f64,
        hi: f64,
        expected: &str,
    ) -> Result<[f64; N], ConfigError> {
        self.each_where(value, key, |x| x > lo && x <= hi, expected)
    }

    /// Every element `accepted`; the first that is not is named with `expected`.
    fn each_where<const N: usize>(
        &self,
        value: &Spanned<[f64; N]>,
        key: &str,
        accepted: impl Fn(f64) -> bool,
        expected: &str,
    ) -> Result<[f64; N], ConfigError> {
        let values = *value.get_ref();
        match values.iter().position(|&x| !accepted(x)) {
            Some(i) => Err(self.invalid(
                value,
                key,
                format!(
                    "element {} ({}) is out of range: expected {expected}",
                    i + 1,
                    values[i]
                ),
            )),
            None => Ok(values),
        }
    }

    fn finite_array<const N: usize>(
        &self,
        value: &Spanned<[f64; N]>,
        key: &str,
    ) -> Result<[f64; N], ConfigError> {
        let values = *value.get_ref();
        if let Some(i) = values.iter().position(|x| !x.is_finite()) {
            return Err(self.invalid(
                value,
                key,
                format!("element {} is not a finite number", i + 1),
            ));
        }
        Ok(values)
    }

    fn mdh(&self, value: &Spanned<[[f64; 4]; JOINTS]>, key: &str) -> Result<MdhChain, ConfigError> {
        let rows = *value.get_ref();
        for (i, row) in rows.iter().enumerate() {
            if row.iter().any(|x| !x.is_finite()) {
                return Err(self.invalid(
                    value,
                    key,
                    format!("row {} has a value that is not a finite number", i + 1),
                ));
            }
            if row[0].abs() > std::f64::consts::PI || row[2].abs() > std::f64::consts::PI {
                return Err(self.invalid(
                    value,
                    key,
                    format!(
                        "row {}: alpha and theta are in radians and must lie within +/-pi",
                        i + 1
                    ),
                ));
            }
            if row[1].abs() > 2000.0 || row[3].abs() > 2000.0 {
                return Err(self.invalid(
                    value,
                    key,
                    format!(
                        "row {}: a and d are in millimetres and must lie within +/-2000 mm",
                        i + 1
                    ),
                ));
            }
        }
        Ok(MdhChain::new(rows.map(MdhRow::from_array)))
    }

    fn placement(&self, raw: &RawPlacement, key: &str) -> Result<Pose, ConfigError> {
        let t = self.finite_array(&raw.translation_mm, &format!("{key}.translation_mm"))?;
        let rpy = self.finite_array(&raw.rotation_rpy_deg, &format!("{key}.rotation_rpy_deg"))?;
        if rpy.iter().any(|x| x.abs() > 360.0) {
            return Err(self.invalid(
                &raw.rotation_rpy_deg,
                &format!("{key}.rotation_rpy_deg"),
                "angles are in degrees and must lie within +/-360",
            ));
        }
        let [r, p, y] = rpy.map(f64::to_radians);
        Ok(Pose::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            Rotation3::from_euler_angles(r, p, y),
        ))
    }
}

/// 1-based line and column (in characters) of byte `offset`.
/// serde's "unknown field `x`, expected one of `a`, `b`, ..." (or "unknown variant"), with the
/// nearest expected name as a suggestion and the list only when none is near; other messages
/// as they are. A missing section or key ("missing field `x`" in the table at `key`) is named
/// in full.
fn suggest(key: &str, message: &str) -> String {
    if let Some(rest) = message.strip_prefix("missing field `")
        && let Some((field, _)) = rest.split_once('`')
    {
        let full = if key.is_empty() {
            format!("[{field}]")
        } else {
            format!("{key}.{field}")
        };
        return format!(
            "`{full}` is missing (`selfcal config default` prints every section and key)"
        );
    }
    let (kind, rest) = match (
        message.strip_prefix("unknown field `"),
        message.strip_prefix("unknown variant `"),
    ) {
        (Some(rest), _) => ("key", rest),
        (_, Some(rest)) => ("value", rest),
        _ => return message.to_owned(),
    };
    let Some((given, rest)) = rest.split_once('`') else {
        return message.to_owned();
    };
    let expected: Vec<&str> = rest
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|name| !name.is_empty())
        .collect();
    let nearest = expected
        .iter()
        .map(|name| (strsim::damerau_levenshtein(given, name), *name))
        .min();
    match nearest {
        Some((distance, name)) if distance <= (given.len() / 3).max(2) => {
            format!("unknown {kind} `{given}`: did you mean `{name}`?")
        }
        _ if expected.is_empty() => format!("unknown {kind} `{given}`: none is expected here"),
        _ => format!(
            "unknown {kind} `{given}`: expected one of {}",
            expected
                .iter()
                .map(|n| format!("`{n}`"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_configuration_is_the_papers_cell() {
        let config = Config::paper_default().unwrap();
        assert_eq!(config.robot.nominal, MdhChain::iiwa7_nominal());
        assert_eq!(config.process.sweep.len(), 625);
        assert_eq!(config.process.contact_force_trigger_n, 7.5);
        assert_eq!(
            config.process.contact_stiffness,
            Vector3::new(50.0, 50.0, 100.0)
        );
        assert!((config.cell.magnet_pull_n - 26.478).abs() < 1e-3);
        assert!(matches!(config.backend, BackendConfig::Sim(_)));
    }

    #[test]
    fn line_and_column_count_characters() {
        assert_eq!(line_column("ab\ncd", 4), (2, 2));
        assert_eq!(line_column("é = 1", 3), (1, 3));
        assert_eq!(line_column("x", 99), (1, 2));
    }
}
