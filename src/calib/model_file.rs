//! The calibrated model as a file: Table 6's layout (one `[alpha, a, theta, d]` row per joint),
//! the identified tool translation and base placement, and a `[report]` of the fit that people
//! read and the daemon ignores. `robot.calibrated_model` in a cell configuration loads it.

use std::path::Path;

use toml::{Table, Value};

use nalgebra::Vector3;

use super::CalibError;
use super::fit::Fit;
use super::laser::LaserCalibration;
use crate::model::jacobian::parameter_name;
use crate::model::{JointCorrection, MdhChain, MdhRow, Pose};

/// The model's own keys: `chain`'s rows, `tool`, the joint corrections that are fitted, and
/// `base` (the base placement in the world frame) when the frames were identified.
fn model_table(
    chain: &MdhChain,
    tool: &Vector3<f64>,
    correction: &JointCorrection,
    base: Option<&Pose>,
) -> Table {
    let floats =
        |values: &mut dyn Iterator<Item = f64>| Value::Array(values.map(Value::Float).collect());
    let mut table = Table::new();
    let rows: Vec<Value> = chain
        .rows()
        .iter()
        .map(|row| floats(&mut MdhRow::to_array(*row).into_iter()))
        .collect();
    table.insert("mdh".into(), Value::Array(rows));
    table.insert(
        "tool_translation_mm".into(),
        floats(&mut tool.iter().copied()),
    );
    let set = |values: &crate::model::JointVector| values.iter().any(|&c| c != 0.0);
    // A term's cycles or knees go with its coefficients, whatever their own values.
    let (waves, zones) = (
        correction.has_wave_error(),
        set(&correction.soft_zone_compliance),
    );
    for (key, values, written) in [
        (
            "compliance_rad_per_nm",
            &correction.compliance,
            set(&correction.compliance),
        ),
        (
            "gear_sine_rad",
            &correction.gear_sine,
            set(&correction.gear_sine),
        ),
        (
            "gear_cosine_rad",
            &correction.gear_cosine,
            set(&correction.gear_cosine),
        ),
        ("wave_cycles", &correction.wave_cycles, waves),
        ("wave_sine_rad", &correction.wave_sine, waves),
        ("wave_cosine_rad", &correction.wave_cosine, waves),
        ("soft_zone_knee_nm", &correction.soft_zone_knee_nm, zones),
        (
            "soft_zone_compliance_rad_per_nm",
            &correction.soft_zone_compliance,
            zones,
        ),
    ] {
        if written {
            table.insert(key.into(), floats(&mut values.iter().copied()));
        }
    }
    if let Some(base) = base {
        let mut placement = Table::new();
        placement.insert(
            "translation_mm".into(),
            floats(&mut base.translation.vector.iter().copied()),
        );
        let (roll, pitch, yaw) = base.rotation.euler_angles();
        placement.insert(
            "rotation_rpy_deg".into(),
            floats(&mut [roll, pitch, yaw].into_iter().map(f64::to_degrees)),
        );
        table.insert("base".into(), Value::Table(placement));
    }
    table
}

/// The file's text: `fit`'s chain and tool, and `base` (the base placement in the world frame)
/// when the frames were identified.
pub fn render(fit: &Fit, base: Option<&Pose>) -> String {
    let mut table = model_table(&fit.chain, &fit.tool, &fit.correction, base);
    let mut report = Table::new();
    report.insert("solver".into(), Value::String(fit.solver.name().into()));
    report.insert("poses".into(), Value::Integer(fit.poses as i64));
    report.insert("fitness_mm2".into(), Value::Float(fit.fitness));
    report.insert(
        "initial_fitness_mm2".into(),
        Value::Float(fit.initial_fitness),
    );
    report.insert("rms_deviation_mm".into(), Value::Float(fit.rms_deviation()));
    report.insert("condition_number".into(), Value::Float(fit.condition));
    report.insert("outliers".into(), Value::Integer(fit.outliers.len() as i64));
    report.insert("converged".into(), Value::Boolean(fit.converged));
    report.insert("termination".into(), Value::String(fit.termination.clone()));
    if let Some(deviations) = &fit.std_devs {
        let mut std_devs = Table::new();
        for (&column, &std) in fit.columns.iter().zip(deviations) {
            std_devs.insert(parameter_name(column), Value::Float(std));
        }
        report.insert("std_devs".into(), Value::Table(std_devs));
    }
    table.insert("report".into(), Value::Table(report));
    let body = toml::to_string(&table).unwrap_or_default();
    format!(
        "# Calibrated kinematic model of the KUKA LBR iiwa 7 R800, written by `selfcal calibrate`.\n\
         # mdh: one row per joint i = 1..7, [alpha_(i-1) rad, a_(i-1) mm, theta_i offset rad, d_i mm]\n\
         # (the paper's Table 6 layout). Load it with `robot.calibrated_model` in the cell config.\n\
         # compliance_rad_per_nm (when fitted): joint i's corrected angle is the reported one plus\n\
         # compliance times its measured torque; gear_sine_rad and gear_cosine_rad (when fitted): it\n\
         # also gains sine sin(q) + cosine cos(q), q the reported angle (the gear's error once per\n\
         # output turn); wave_sine_rad and wave_cosine_rad (when estimated): sine sin(c q) + cosine\n\
         # cos(c q), c = wave_cycles (the gear's error twice per wave-generator turn);\n\
         # soft_zone_compliance_rad_per_nm (when estimated): compliance times the torque clamped at\n\
         # soft_zone_knee_nm (the gear's soft zone).\n\
         # [report] is for people: the daemon ignores it. std_devs are one standard deviation\n\
         # from the fit's covariance (mm, rad or rad/Nm; the possible effect of the unfitted gear\n\
         # error, the gears' soft zone and their wave-generator error included, [calibration]\n\
         # gear_error_rad, soft_zone_*, gear_wave_rad), written only for a converged fit.\n\n{body}"
    )
}

/// Writes [`render`]'s text to `path`, through a temporary file so a crash never leaves half a
/// model behind.
pub fn write(path: &Path, fit: &Fit, base: Option<&Pose>) -> Result<(), CalibError> {
    write_text(path, render(fit, base))
}

/// The laser calibration's model file: the fitted chain with the base and the tool the
/// tracker's arcs gave (held in the fit), loadable as `robot.calibrated_model`; its
/// `[report]` says how the frames were obtained, with their standard deviations.
pub fn render_laser(laser: &LaserCalibration) -> String {
    let model = laser.model();
    let fit = &laser.fit;
    let mut table = model_table(
        &model.chain,
        &model.tool,
        &fit.correction,
        Some(&model.base),
    );
    let mut report = Table::new();
    report.insert(
        "method".into(),
        Value::String(
            "absolute positions from a laser tracker (the paper's Eq. 12), Levenberg-Marquardt"
                .into(),
        ),
    );
    report.insert(
        "measurements".into(),
        Value::Integer(fit.measurements as i64),
    );
    report.insert("rms_mm".into(), Value::Float(fit.rms_mm));
    report.insert("max_mm".into(), Value::Float(fit.max_mm));
    report.insert("initial_rms_mm".into(), Value::Float(fit.initial_rms_mm));
    report.insert("condition_number".into(), Value::Float(fit.condition));
    report.insert("converged".into(), Value::Boolean(fit.converged));
    report.insert("termination".into(), Value::String(fit.termination.clone()));
    let mut std_devs = Table::new();
    for (&column, &std) in fit.columns.iter().zip(&fit.std_devs) {
        std_devs.insert(parameter_name(column), Value::Float(std));
    }
    report.insert("std_devs".into(), Value::Table(std_devs));
    let floats = |v: &Vector3<f64>, scale: f64| {
        Value::Array(v.iter().map(|&x| Value::Float(x * scale)).collect())
    };
    let u = &laser.uncertainty;
    let mut frames = Table::new();
    frames.insert(
        "obtained".into(),
        Value::String(
            "from the tracker's arcs: circles fitted to the TCP while joints 1 and 2 turned (the base: joint 1's axis, joint 2's axes meeting it at the shoulder) and joints 5, 6, 7 (the tool: their meeting point and joint 7's circle); held in the fit"
                .into(),
        ),
    );
    frames.insert(
        "base_translation_sigma_mm".into(),
        floats(&u.base_translation_mm, 1.0),
    );
    frames.insert(
        "base_rotation_sigma_deg".into(),
        floats(&u.base_rotation_rad, 1.0_f64.to_degrees()),
    );
    frames.insert("tool_sigma_mm".into(), floats(&u.tool_mm, 1.0));
    frames.insert(
        "bootstrap_redraws".into(),
        Value::Integer(u.replicates as i64),
    );
    report.insert("frames".into(), Value::Table(frames));
    table.insert("report".into(), Value::Table(report));
    let body = toml::to_string(&table).unwrap_or_default();
    format!(
        "# Calibrated kinematic model of the KUKA LBR iiwa 7 R800 from a laser tracker's campaign,\n\
         # written by `selfcal dry-run --tracker` or the daemon. mdh: one row per joint i = 1..7,\n\
         # [alpha_(i-1) rad, a_(i-1) mm, theta_i offset rad, d_i mm]; base and tool as the\n\
         # tracker's arcs measured them. Load it with `robot.calibrated_model` in the cell\n\
         # config. [report] is for people.\n\n{body}"
    )
}

/// Writes [`render_laser`]'s text to `path`, whole.
pub fn write_laser(path: &Path, laser: &LaserCalibration) -> Result<(), CalibError> {
    write_text(path, render_laser(laser))
}

fn write_text(path: &Path, text: String) -> Result<(), CalibError> {
    let io = |source: std::io::Error| CalibError::Io {
        path: path.display().to_string(),
        source,
    };
    let temporary = path.with_extension("toml.partial");
    crate::files::write(&temporary, text).map_err(io)?;
    std::fs::rename(&temporary, path).map_err(io)
}
