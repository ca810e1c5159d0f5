//! The configuration file as written: serde structs that mirror the TOML, strict (unknown keys
//! are errors), with the source span of every value that validation may have to point at.
//!
//! Serialising these structs prints the effective configuration in the same layout.

use serde::{Deserialize, Serialize};
use toml::Spanned;

pub type Vec3 = [f64; 3];

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    pub robot: RawRobot,
    pub tool: RawTool,
    pub cell: RawCell,
    pub process: RawProcess,
    pub backend: RawBackend,
    pub store: RawStore,
    /// `selfcal run`'s settings; every key has a default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub service: Option<RawService>,
    /// How `selfcal calibrate` fits a campaign; every key has a default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<RawCalibration>,
    /// The daemon's laser tracker, for tracker campaigns; every key has a default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracker: Option<RawTracker>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTracker {
    /// "none", "simulated" or "grpc".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<Spanned<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub address: Option<Spanned<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<Spanned<f64>>,
}

/// The kinematic parameters a calibration fits.
#[derive(Debug, Deserialize, Serialize)]
#[serde(untagged)]
pub enum RawParameters {
    /// "paper" or "algorithm1".
    Named(String),
    /// Parameter names ("alpha1", "a1", "theta2", "d2", ...).
    Listed(Vec<String>),
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCalibration {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameters: Option<Spanned<RawParameters>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_tool: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compliance_torque_span_nm: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_length_mm: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_offset_mm: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_angle_deg: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_compliance_rad_per_nm: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_gear_error: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_gear_rad: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_error_rad: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soft_zone_torque_nm: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soft_zone_compliance_rad_per_nm: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_ratio: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_wave_rad: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate_considered: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub white_scatter_mm: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub holdout_folds: Option<Spanned<u32>>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRobot {
    pub mdh: Spanned<[[f64; 4]; 7]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated_model: Option<Spanned<String>>,
    pub limits: RawLimits,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLimits {
    pub joint_position_deg: Spanned<[f64; 7]>,
    pub joint_velocity_deg_s: Spanned<[f64; 7]>,
    pub joint_torque_nm: Spanned<[f64; 7]>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTool {
    pub translation_mm: Spanned<Vec3>,
    pub mass_kg: Spanned<f64>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCell {
    pub sphere_diameter_mm: Spanned<f64>,
    pub sphere_centres_mm: Spanned<[Vec3; 3]>,
    pub magnet_pull_kg: Spanned<f64>,
    pub base: RawPlacement,
}

/// A pose as written: translation and fixed-axis roll, pitch, yaw.
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlacement {
    pub translation_mm: Spanned<Vec3>,
    pub rotation_rpy_deg: Spanned<Vec3>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawProcess {
    pub home_joints_deg: Spanned<[f64; 7]>,
    pub approach_height_mm: Spanned<f64>,
    pub contact_stiffness_n_per_m: Spanned<Vec3>,
    pub contact_velocity_mm_s: Spanned<f64>,
    pub contact_force_trigger_n: Spanned<f64>,
    pub contact_travel_limit_mm: Spanned<f64>,
    pub settle_stiffness_n_per_m: Spanned<f64>,
    pub settle_hold_s: Spanned<f64>,
    pub move_stiffness_n_per_m: Spanned<f64>,
    pub record_stiffness_n_per_m: Spanned<f64>,
    pub record_hold_s: Spanned<f64>,
    pub record_rate_hz: Spanned<f64>,
    pub rotational_stiffness_nm_per_rad: Spanned<f64>,
    pub damping_ratio: Spanned<f64>,
    pub free_velocity_mm_s: Spanned<f64>,
    pub sweep_angular_velocity_deg_s: Spanned<f64>,
    pub force_limit_n: Spanned<f64>,
    pub decouple_distance_mm: Spanned<f64>,
    /// Absent in configurations written before it existed: those held at
    /// [`super::HOLD_STIFFNESS_BEFORE_THE_KEY`].
    pub hold_stiffness_n_per_m: Option<Spanned<f64>>,
    pub max_retries: Spanned<u32>,
    pub sweep: RawSweep,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSweep {
    pub rotation_x_deg: Spanned<Vec<f64>>,
    pub rotation_y_deg: Spanned<Vec<f64>>,
    pub rotation_z_deg: Spanned<Vec<f64>>,
    pub arm_angle_deg: Spanned<Vec<f64>>,
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq)]
pub enum BackendKind {
    #[serde(rename = "sim")]
    Sim,
    #[serde(rename = "fri-udp")]
    FriUdp,
    #[serde(rename = "kuka-fri")]
    KukaFri,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBackend {
    pub kind: Spanned<BackendKind>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_lost_cycles: Option<Spanned<u32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub receive_timeout_periods: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim: Option<Spanned<RawSim>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fri_udp: Option<Spanned<RawFriUdp>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kuka_fri: Option<Spanned<RawKukaFri>>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSim {
    pub seed: u64,
    pub step_ms: Spanned<f64>,
    pub realtime: bool,
    /// Robot seconds per wall second when the simulator runs in real time (the daemon always
    /// does): 1 is the robot's pace; more is for rehearsals and tests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<Spanned<f64>>,
    /// A simulated cell and its faults (a file in `sim/`) for `selfcal run`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<Spanned<String>>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFriUdp {
    pub robot_address: Spanned<String>,
    pub local_address: Spanned<String>,
    pub send_period_ms: Spanned<u32>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawKukaFri {
    pub robot_address: Spanned<String>,
    pub local_address: Spanned<String>,
    pub send_period_ms: Spanned<u32>,
    pub version: Spanned<String>,
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Autostart {
    /// Wait for a StartCampaign call.
    Never,
    /// Resume the last campaign if it is unfinished; otherwise wait.
    Resume,
    /// Resume the last unfinished campaign, or start a new one.
    Always,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawService {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub listen: Option<Spanned<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token_file: Option<Spanned<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub autostart: Option<Spanned<Autostart>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poses_per_sphere: Option<Spanned<u32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrate: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_timeout_s: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realtime: Option<RawRealtime>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRealtime {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub priority: Option<Spanned<u32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lock_memory: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<Spanned<u32>>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawStore {
    pub path: Spanned<String>,
}

/// A calibrated model file, as `selfcal calibrate` writes it (Table 6's layout).
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCalibratedModel {
    pub mdh: Spanned<[[f64; 4]; 7]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_translation_mm: Option<Spanned<Vec3>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<RawPlacement>,
    /// Identified joint compliances [rad/Nm], joints 1..7.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compliance_rad_per_nm: Option<Spanned<[f64; 7]>>,
    /// Identified gear errors once per output turn, sine and cosine coefficients [rad].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_sine_rad: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gear_cosine_rad: Option<Spanned<[f64; 7]>>,
    /// Estimated gear errors twice per wave-generator turn: cycles per radian of the output
    /// (twice the ratio), sine and cosine coefficients [rad].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wave_cycles: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wave_sine_rad: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wave_cosine_rad: Option<Spanned<[f64; 7]>>,
    /// Estimated soft zones: each gear's first knee [Nm] and extra compliance below it
    /// [rad/Nm].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soft_zone_knee_nm: Option<Spanned<[f64; 7]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soft_zone_compliance_rad_per_nm: Option<Spanned<[f64; 7]>>,
    /// Free-form facts about the fit (solver, residuals, standard deviations): read by people,
    /// not by the daemon.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<toml::Table>,
}
