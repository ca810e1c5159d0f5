//! Validation against a laser tracker: Table 5's statistics of the absolute position error
//! `|P_measured - P_TCP(q)|` (Eq. 13), for any model.
//!
//! Measurements are a CSV file with a header row and these columns, in any order (other
//! columns are ignored):
//!
//! | column | unit | meaning |
//! |---|---|---|
//! | `q1_rad` .. `q7_rad` | rad | measured joint angles of the configuration |
//! | `x_mm`, `y_mm`, `z_mm` | mm | the tracker's TCP position in the **world** frame |
//! | `tau1_nm` .. `tau7_nm` (optional) | Nm | measured joint torques, for a model with compliances |
//!
//! In a dry-run, [`simulated_measurements`] produces the file: the simulator's arm is placed at
//! 125 configurations spread over the workspace like the paper's Table 4 and its virtual
//! tracker (the hidden true model, +/-49 um) reads each one.

use std::path::Path;

use nalgebra::Vector3;
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};

use super::CalibError;
use crate::model::{JOINTS, JointCorrection, JointVector, RobotModel};
use crate::sim::{Cell, Simulator};

/// One tracker measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    pub joints: JointVector,
    /// TCP position in the world frame [mm].
    pub position: Vector3<f64>,
    /// Measured joint torques [Nm], when the file has them.
    pub torque: Option<JointVector>,
}

const JOINT_COLUMNS: [&str; JOINTS] = [
    "q1_rad", "q2_rad", "q3_rad", "q4_rad", "q5_rad", "q6_rad", "q7_rad",
];
const TORQUE_COLUMNS: [&str; JOINTS] = [
    "tau1_nm", "tau2_nm", "tau3_nm", "tau4_nm", "tau5_nm", "tau6_nm", "tau7_nm",
];
const POSITION_COLUMNS: [&str; 3] = ["x_mm", "y_mm", "z_mm"];

/// Reads a measurements file (columns in the module documentation).
/// The largest magnitude a measurements column may hold, and its unit: a joint beyond a full
/// turn is degrees written as radians, a position beyond 10 m or a torque beyond 10 kNm is
/// not this cell's.
fn bound_of(column: &str) -> (f64, &'static str) {
    if column.ends_with("_rad") {
        (std::f64::consts::TAU, "rad")
    } else if column.ends_with("_mm") {
        (10_000.0, "mm")
    } else {
        (10_000.0, "Nm")
    }
}

pub fn read_measurements(path: &Path) -> Result<Vec<Measurement>, CalibError> {
    let name = path.display().to_string();
    let error = |message: String| CalibError::Measurements {
        path: name.clone(),
        message,
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_path(path)
        .map_err(|e| error(e.to_string()))?;
    let headers = reader.headers().map_err(|e| error(e.to_string()))?.clone();
    for (k, column) in headers.iter().enumerate() {
        if headers.iter().skip(k + 1).any(|other| other == column) {
            return Err(error(format!(
                "column `{}` appears twice in the header",
                crate::text::excerpt(column)
            )));
        }
    }
    let index_of = |column: &str| {
        headers.iter().position(|h| h == column).ok_or_else(|| {
            error(format!(
                "missing column `{column}` (the header must name q1_rad..q7_rad, x_mm, y_mm, z_mm)"
            ))
        })
    };
    let mut indices = [0usize; JOINTS + 3];
    for (slot, column) in indices
        .iter_mut()
        .zip(JOINT_COLUMNS.iter().chain(&POSITION_COLUMNS))
    {
        *slot = index_of(column)?;
    }
    // The torques are all there or not at all.
    let torque_indices: Vec<Option<usize>> = TORQUE_COLUMNS
        .iter()
        .map(|c| headers.iter().position(|h| h == *c))
        .collect();
    let torque_indices: Option<Vec<usize>> = if torque_indices.iter().all(Option::is_none) {
        None
    } else if let Some(k) = torque_indices.iter().position(Option::is_none) {
        return Err(error(format!(
            "missing column `{}`: the torque columns tau1_nm..tau7_nm come all together or not at all",
            TORQUE_COLUMNS[k]
        )));
    } else {
        Some(torque_indices.into_iter().flatten().collect())
    };
    let mut measurements = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| error(e.to_string()))?;
        let line = record.position().map_or(0, |p| p.line());
        let value_of = |index: usize, column: &str| -> Result<f64, CalibError> {
            let text = record
                .get(index)
                .ok_or_else(|| error(format!("line {line}: no value for `{column}`")))?;
            let value: f64 = text.parse().map_err(|_| {
                error(format!(
                    "line {line}: `{column}` is `{}`, not a number",
                    crate::text::excerpt(text)
                ))
            })?;
            if !value.is_finite() {
                return Err(error(format!(
                    "line {line}: `{column}` is {value}: every value must be finite"
                )));
            }
            let (bound, unit) = bound_of(column);
            if value.abs() > bound {
                return Err(error(format!(
                    "line {line}: `{column}` is {}, beyond +/-{bound:.3} {unit}: not a measurement of this cell (wrong unit?)",
                    crate::text::excerpt(text)
                )));
            }
            Ok(value)
        };
        let mut values = [0.0; JOINTS + 3];
        for (k, (&index, column)) in indices
            .iter()
            .zip(JOINT_COLUMNS.iter().chain(&POSITION_COLUMNS))
            .enumerate()
        {
            values[k] = value_of(index, column)?;
        }
        let torque = match &torque_indices {
            None => None,
            Some(indices) => {
                let mut torque = JointVector::zeros();
                for (j, (&index, column)) in indices.iter().zip(&TORQUE_COLUMNS).enumerate() {
                    torque[j] = value_of(index, column)?;
                }
                Some(torque)
            }
        };
        measurements.push(Measurement {
            joints: JointVector::from_fn(|j, _| values[j]),
            position: Vector3::new(values[JOINTS], values[JOINTS + 1], values[JOINTS + 2]),
            torque,
        });
    }
    if measurements.is_empty() {
        return Err(error("no measurements (only a header)".into()));
    }
    Ok(measurements)
}

/// Writes measurements in the format [`read_measurements`] reads.
pub fn write_measurements(path: &Path, measurements: &[Measurement]) -> Result<(), CalibError> {
    let io = |source: std::io::Error| CalibError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut writer = csv::Writer::from_writer(crate::files::create(path).map_err(io)?);
    let with_torque = measurements.iter().all(|m| m.torque.is_some());
    let mut header: Vec<&str> = JOINT_COLUMNS
        .iter()
        .chain(&POSITION_COLUMNS)
        .copied()
        .collect();
    if with_torque {
        header.extend(TORQUE_COLUMNS);
    }
    writer.write_record(&header).map_err(|e| io(e.into()))?;
    for m in measurements {
        let torque = m.torque.filter(|_| with_torque);
        let fields: Vec<String> = m
            .joints
            .iter()
            .chain(m.position.iter())
            .chain(torque.iter().flat_map(|t| t.iter()))
            .map(|v| format!("{v:.17e}"))
            .collect();
        writer.write_record(&fields).map_err(|e| io(e.into()))?;
    }
    writer.flush().map_err(io)
}

/// Mean, standard deviation, minimum and maximum of a set of errors [mm] (Table 5's columns;
/// the standard deviation is the population's, as NumPy's default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorStats {
    pub count: usize,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl ErrorStats {
    pub fn of(errors: &[f64]) -> Self {
        let n = errors.len().max(1) as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let variance = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n;
        Self {
            count: errors.len(),
            mean,
            std: variance.sqrt(),
            min: errors.iter().copied().fold(f64::INFINITY, f64::min),
            max: errors.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// Per measurement: `|P_measured - P_TCP(q)|` for `model` [mm] (Eq. 13).
pub fn errors(model: &RobotModel, measurements: &[Measurement]) -> Vec<f64> {
    errors_with_correction(model, None, measurements)
}

/// [`errors`] of a model with joint corrections: each measurement's joints corrected by its
/// gear errors and, with its torques, its compliances (a measurement without torques keeps
/// its joints' compliances out).
pub fn errors_with_correction(
    model: &RobotModel,
    correction: Option<&JointCorrection>,
    measurements: &[Measurement],
) -> Vec<f64> {
    measurements
        .iter()
        .map(|m| {
            let joints = match correction {
                Some(c) => c.corrected(&m.joints, m.torque.as_ref()),
                None => m.joints,
            };
            (m.position - model.tcp_position(&joints)).norm()
        })
        .collect()
}

/// The paper's Table 5 [mm]: mean, std, min, max.
pub const PAPER_TABLE5: [(&str, [f64; 4]); 3] = [
    ("laser (paper)", [0.645, 0.192, 0.168, 0.932]),
    ("sphere (paper)", [0.677, 0.206, 0.225, 0.990]),
    ("nominal (paper)", [1.403, 0.392, 0.325, 2.381]),
];

/// A Table 5-style comparison: named rows of statistics, each with the paper's row it
/// reproduces, if any.
#[derive(Clone, Debug, Default)]
pub struct Table5 {
    pub rows: Vec<(String, ErrorStats)>,
    /// Per row, the index in [`PAPER_TABLE5`] of the paper's row beside it.
    pub paper: Vec<Option<usize>>,
}

/// [`PAPER_TABLE5`]'s rows.
pub const PAPER_LASER: usize = 0;
pub const PAPER_SPHERE: usize = 1;
pub const PAPER_NOMINAL: usize = 2;

impl Table5 {
    pub fn push(&mut self, name: &str, errors: &[f64]) {
        self.push_beside(name, errors, None);
    }

    /// A row printed beside the paper's row `paper` (an index in [`PAPER_TABLE5`]).
    pub fn push_beside(&mut self, name: &str, errors: &[f64], paper: Option<usize>) {
        self.rows.push((name.to_owned(), ErrorStats::of(errors)));
        self.paper.push(paper);
    }

    pub fn get(&self, name: &str) -> Option<&ErrorStats> {
        self.rows.iter().find(|(n, _)| n == name).map(|(_, s)| s)
    }
}

impl std::fmt::Display for Table5 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let width = self
            .rows
            .iter()
            .map(|(n, _)| n.len())
            .chain(PAPER_TABLE5.iter().map(|(n, _)| n.len()))
            .max()
            .unwrap_or(8);
        let beside = self.paper.iter().any(Option::is_some);
        write!(
            f,
            "{:width$}  {:>7} {:>7} {:>7} {:>7}",
            "model (mm)", "mean", "std", "min", "max",
        )?;
        if beside {
            write!(f, "   paper: {:>6} {:>6}", "mean", "max")?;
        }
        writeln!(
            f,
            "  ({} measurements)",
            self.rows.first().map_or(0, |(_, s)| s.count)
        )?;
        for (k, (name, s)) in self.rows.iter().enumerate() {
            write!(
                f,
                "{name:width$}  {:7.3} {:7.3} {:7.3} {:7.3}",
                s.mean, s.std, s.min, s.max
            )?;
            if let Some(Some(index)) = self.paper.get(k) {
                let (paper_name, [mean, _, _, max]) = PAPER_TABLE5[*index];
                write!(
                    f,
                    "   {:>6} {mean:6.3} {max:6.3} ({:+.0}% / {:+.0}%)",
                    paper_name.trim_end_matches(" (paper)"),
                    100.0 * (s.mean / mean - 1.0),
                    100.0 * (s.max / max - 1.0)
                )?;
            }
            writeln!(f)?;
        }
        // The paper's rows no row here reproduces, for reference.
        for (index, (name, [mean, std, min, max])) in PAPER_TABLE5.iter().enumerate() {
            if !self.paper.contains(&Some(index)) {
                writeln!(f, "{name:width$}  {mean:7.3} {std:7.3} {min:7.3} {max:7.3}")?;
            }
        }
        Ok(())
    }
}

/// How a set of tracker configurations spreads its TCP positions in the base frame [mm]: the
/// box they lie in (min and max per axis) and their mean and standard deviation per axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub bounds: [[f64; 2]; 3],
    pub mean_std: [[f64; 2]; 3],
}

/// Table 4: the paper's 125 validation configurations.
pub const TABLE4: Spread = Spread {
    bounds: [[-24.214, 995.460], [-578.336, 523.221], [137.178, 1135.052]],
    mean_std: [[501.986, 211.902], [-7.856, 252.262], [750.930, 227.457]],
};

/// Table 3: the paper's 284 configurations for the laser calibration.
pub const TABLE3: Spread = Spread {
    bounds: [[-7.304, 947.042], [-560.339, 452.969], [198.322, 1197.046]],
    mean_std: [[525.872, 160.031], [-69.712, 220.397], [650.021, 186.840]],
};

/// Joint vectors for validation: [`spread_configurations`] like Table 4.
pub fn validation_configurations(model: &RobotModel, count: usize, seed: u64) -> Vec<JointVector> {
    spread_configurations(model, &TABLE4, count, seed)
}

/// Joint vectors uniform within 90% of the joint limits, kept when the TCP (of `model`, in
/// its base frame) lies in `spread`'s box, and then with a probability shaped like its normal
/// spread on each axis, so the set's mean and spread resemble the paper's (the joint-space
/// draw alone puts the TCP nearer the base than the paper's measurements).
pub fn spread_configurations(
    model: &RobotModel,
    spread: &Spread,
    count: usize,
    seed: u64,
) -> Vec<JointVector> {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut configurations = Vec::with_capacity(count);
    // The box holds a large share of the joint space: the bound is a guard, never reached.
    for _ in 0..count * 10_000 {
        if configurations.len() == count {
            break;
        }
        let q = JointVector::from_fn(|j, _| {
            let limit = 0.9 * model.limits.position[j];
            rng.random_range(-limit..=limit)
        });
        let tcp = model.base.inverse() * nalgebra::Point3::from(model.tcp_position(&q));
        if !tcp
            .iter()
            .zip(&spread.bounds)
            .all(|(x, [lo, hi])| lo <= x && x <= hi)
        {
            continue;
        }
        // The joint-space draw is itself spread: a target shape wider than the table's leaves
        // the product about as wide as the table.
        const WIDEN: f64 = 1.3;
        let shape: f64 = tcp
            .iter()
            .zip(&spread.mean_std)
            .map(|(x, [mean, std])| (-0.5 * ((x - mean) / (WIDEN * std)).powi(2)).exp())
            .product();
        if rng.random::<f64>() < shape {
            configurations.push(q);
        }
    }
    configurations
}

/// The simulator's tracker campaign: the arm placed at each of `count` validation
/// configurations, its measured (motor-side) joints and the tracker's reading of its true TCP.
/// The arm is warm, as after a campaign: the validation is of the robot as it works.
pub fn simulated_measurements(
    cell: Cell,
    scenario: crate::sim::Scenario,
    count: usize,
    seed: u64,
) -> Result<Vec<Measurement>, CalibError> {
    let configurations = validation_configurations(&cell.true_robot, count, seed);
    if configurations.is_empty() {
        return Err(CalibError::Data(
            "no validation configuration found inside Table 4's box".into(),
        ));
    }
    let mut measured =
        measure_in_simulator(cell, scenario, seed ^ 0x7a11_da7e, &[&configurations])?;
    Ok(measured.remove(0))
}

/// The simulated tracker's readings at each group of `configurations`, in order: the warm arm
/// placed at each one (at rest under its weight), its measured joints and torques and the
/// tracker's reading of its true TCP. One simulator for all groups, so one `seed` gives one
/// stream of readings.
pub fn measure_in_simulator(
    cell: Cell,
    scenario: crate::sim::Scenario,
    seed: u64,
    configurations: &[&[JointVector]],
) -> Result<Vec<Vec<Measurement>>, CalibError> {
    let Some(&start) = configurations.iter().find_map(|group| group.first()) else {
        return Err(CalibError::Data("no configuration to measure".into()));
    };
    let mut simulator = Simulator::new(cell, scenario, seed, start)
        .map_err(|e| CalibError::Data(format!("the simulator cannot start: {e}")))?;
    simulator.warm_up_to(f64::INFINITY);
    Ok(configurations
        .iter()
        .map(|group| {
            group
                .iter()
                .map(|&q| {
                    simulator.place(q);
                    let state = *simulator.state();
                    Measurement {
                        joints: state.measured_joints,
                        position: simulator.tracker_measurement(),
                        torque: Some(state.measured_torque),
                    }
                })
                .collect()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `read_measurements` on a file of `header` and `row`, as its error's text.
    fn refused(header: &str, row: &str) -> String {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("measurements.csv");
        std::fs::write(&path, format!("{header}\n{row}\n")).unwrap();
        match read_measurements(&path) {
            Ok(rows) => panic!("{header} / {row}: accepted as {rows:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn measurements_out_of_any_cell_are_refused_with_the_line_and_column() {
        let header = "q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,q7_rad,x_mm,y_mm,z_mm";
        let good = "0.1,0.2,0.3,-1.0,0.5,0.6,0.7,500.0,20.0,300.0";
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("good.csv");
        std::fs::write(&path, format!("{header}\n{good}\n")).unwrap();
        assert_eq!(read_measurements(&path).unwrap().len(), 1);
        let message = refused(header, "0.1,0.2,0.3,-1.0,0.5,0.6,0.7,500.0,1e308,300.0");
        assert!(
            message.contains("line 2: `y_mm` is 1e308, beyond +/-10000.000 mm"),
            "{message}"
        );
        let message = refused(header, "1000000,0.2,0.3,-1.0,0.5,0.6,0.7,500.0,20.0,300.0");
        assert!(
            message.contains("`q1_rad` is 1000000, beyond +/-6.283 rad"),
            "{message}"
        );
        let message = refused(&format!("{header},y_mm"), &format!("{good},21.0"));
        assert!(message.contains("column `y_mm` appears twice"), "{message}");
        let long = "9".repeat(100_000) + "x";
        let message = refused(
            header,
            &format!("{long},0.2,0.3,-1.0,0.5,0.6,0.7,500.0,20.0,300.0"),
        );
        assert!(
            message.contains("not a number") && message.len() < 400,
            "{message}"
        );
    }

    #[test]
    fn statistics_are_numpys() {
        let s = ErrorStats::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.std - 1.118_033_988_749_895).abs() < 1e-15);
        assert_eq!((s.min, s.max, s.count), (1.0, 4.0, 4));
    }

    #[test]
    fn validation_configurations_spread_like_table_4() {
        let mut model = RobotModel::iiwa7_nominal();
        model.tool = Vector3::new(35.0, 0.0, 95.0);
        let q = validation_configurations(&model, 125, 11);
        assert_eq!(q.len(), 125);
        for (axis, [mean, std]) in TABLE4.mean_std.iter().enumerate() {
            let values: Vec<f64> = q.iter().map(|q| model.tcp_position(q)[axis]).collect();
            let stats = ErrorStats::of(&values);
            println!(
                "axis {axis}: mean {:.1} std {:.1} (Table 4: {mean} {std})",
                stats.mean, stats.std
            );
            assert!(
                (stats.mean - mean).abs() < 0.3 * std,
                "axis {axis}: {stats:?}"
            );
            assert!(
                (stats.std - std).abs() < 0.3 * std,
                "axis {axis}: {stats:?}"
            );
        }
    }

    #[test]
    fn measurements_round_trip_through_csv() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        let mut m = vec![Measurement {
            joints: JointVector::from_fn(|j, _| 0.1 * j as f64 - 0.3),
            position: Vector3::new(1.5, -2.25, 1e-3),
            torque: None,
        }];
        write_measurements(&path, &m).unwrap();
        assert_eq!(read_measurements(&path).unwrap(), m);
        m[0].torque = Some(JointVector::from_fn(|j, _| 3.0 - j as f64));
        write_measurements(&path, &m).unwrap();
        assert_eq!(read_measurements(&path).unwrap(), m);
    }
}
