//! The calibrated model as a file: Table 6's layout (one `[alpha, a, theta, d]` row per joint),
//! the identified tool translation and base placement, and a `[report]` of the fit that people
//! read and the daemon ignores. `robot.calibrated_model` in a cell configuration loads it.

use std::path::Path;

use toml::{Table, Value};

use super::CalibError;
use super::fit::Fit;
use crate::model::jacobian::parameter_name;
use crate::model::{MdhRow, Pose};

/// The file's text: `fit`'s chain and tool, and `base` (the base placement in the world frame)
/// when the frames were identified.
pub fn render(fit: &Fit, base: Option<&Pose>) -> String {
    let mut table = Table::new();
    let rows: Vec<Value> = fit
        .chain
        .rows()
        .iter()
        .map(|row| {
            Value::Array(
                MdhRow::to_array(*row)
                    .iter()
                    .map(|&v| Value::Float(v))
                    .collect(),
            )
        })
        .collect();
    table.insert("mdh".into(), Value::Array(rows));
    table.insert(
        "tool_translation_mm".into(),
        Value::Array(fit.tool.iter().map(|&v| Value::Float(v)).collect()),
    );
    let correction = &fit.correction;
    for (key, values) in [
        ("compliance_rad_per_nm", &correction.compliance),
        ("gear_sine_rad", &correction.gear_sine),
        ("gear_cosine_rad", &correction.gear_cosine),
    ] {
        if values.iter().any(|&c| c != 0.0) {
            table.insert(
                key.into(),
                Value::Array(values.iter().map(|&v| Value::Float(v)).collect()),
            );
        }
    }
    if let Some(base) = base {
        let mut placement = Table::new();
        placement.insert(
            "translation_mm".into(),
            Value::Array(
                base.translation
                    .vector
                    .iter()
                    .map(|&v| Value::Float(v))
                    .collect(),
            ),
        );
        let (roll, pitch, yaw) = base.rotation.euler_angles();
        placement.insert(
            "rotation_rpy_deg".into(),
            Value::Array(
                [roll, pitch, yaw]
                    .iter()
                    .map(|v| Value::Float(v.to_degrees()))
                    .collect(),
            ),
        );
        table.insert("base".into(), Value::Table(placement));
    }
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
         # output turn).\n\
         # [report] is for people: the daemon ignores it. std_devs are one standard deviation\n\
         # from the fit's covariance (mm, rad or rad/Nm), written only for a converged fit.\n\n{body}"
    )
}

/// Writes [`render`]'s text to `path`, through a temporary file so a crash never leaves half a
/// model behind.
pub fn write(path: &Path, fit: &Fit, base: Option<&Pose>) -> Result<(), CalibError> {
    let io = |source: std::io::Error| CalibError::Io {
        path: path.display().to_string(),
        source,
    };
    let temporary = path.with_extension("toml.partial");
    crate::files::write(&temporary, render(fit, base)).map_err(io)?;
    std::fs::rename(&temporary, path).map_err(io)
}
