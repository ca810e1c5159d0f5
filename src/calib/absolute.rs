//! The laser tracker's calibration (the paper's Section 4.3, Eq. 12-13): kinematic parameters
//! that put the TCP where the tracker measured it, in the world frame.
//!
//! The base and the tool stay where the tracker's arcs put them ([`super::arcs`]): the paper
//! held them as control variables for both calibrations and the validation, so the models
//! differ in their kinematics alone. With the frames fixed, joint 1's offset and length are
//! identifiable too, so the candidates are all 28 MDH parameters and Algorithm 1 on the
//! measured configurations themselves removes what they cannot tell apart. A joint whose
//! torques change sign over the configurations gets its compliance, as in the sphere fit
//! ([`super::method::compliant_joints_of`]). Levenberg-Marquardt on the analytic Jacobian; the
//! covariance from the residuals' own scatter (an absolute fit's residuals are the tracker's
//! noise and what the model lacks, and nothing is shared between measurements).

use std::time::Instant;

use nalgebra::{DMatrix, DVector, Point3, Vector3};

use super::CalibError;
use super::identify::{observability_of, redundant_parameters};
use super::least_squares::{Residuals, minimize};
use super::validate::Measurement;
use crate::model::jacobian::{
    COMPLIANCE_COLUMN, MDH_PARAMETERS, correction_term, mdh_column, parameter_name,
};
use crate::model::{JointCorrection, JointVector, MdhChain, MdhRow, RobotModel};

/// An absolute fit's result.
#[derive(Clone, Debug)]
pub struct AbsoluteFit {
    /// The fitted chain, in the start's base and tool.
    pub chain: MdhChain,
    pub correction: JointCorrection,
    pub columns: Vec<usize>,
    /// Each column's fitted value (the parameter, not its change).
    pub values: Vec<f64>,
    pub std_devs: Vec<f64>,
    /// Why the candidates not fitted were left out.
    pub reasons: Vec<String>,
    /// Root mean square and largest distance between the fitted TCP and the measurements [mm].
    pub rms_mm: f64,
    pub max_mm: f64,
    pub initial_rms_mm: f64,
    pub condition: f64,
    pub measurements: usize,
    pub evaluations: usize,
    pub converged: bool,
    pub termination: String,
    pub wall_time_s: f64,
}

impl AbsoluteFit {
    /// The fitted model in `placement`'s base and tool (the ones it was fitted in).
    pub fn model(&self, placement: &RobotModel) -> RobotModel {
        placement.with_chain(self.chain.clone())
    }
}

/// The absolute problem: measured positions against the TCP of `start` with its parameters in
/// `columns` changed.
struct AbsoluteProblem<'a> {
    start: &'a RobotModel,
    measurements: &'a [Measurement],
    columns: &'a [usize],
}

impl AbsoluteProblem<'_> {
    fn estimate(&self, x: &DVector<f64>) -> (RobotModel, JointCorrection) {
        let mut rows = self.start.chain.rows().map(MdhRow::to_array);
        let mut correction = JointCorrection::default();
        for (&column, &delta) in self.columns.iter().zip(x.iter()) {
            if column < MDH_PARAMETERS {
                rows[column / 4][column % 4] += delta;
            } else if let Some((term, joint)) = correction_term(column) {
                correction.coefficients_mut(term)[joint] += delta;
            }
        }
        (
            self.start
                .with_chain(MdhChain::new(rows.map(MdhRow::from_array))),
            correction,
        )
    }

    fn corrected(correction: &JointCorrection, m: &Measurement) -> JointVector {
        correction.corrected(&m.joints, m.torque.as_ref())
    }

    fn residuals(&self, x: &DVector<f64>) -> DVector<f64> {
        let (model, correction) = self.estimate(x);
        let mut r = DVector::zeros(3 * self.measurements.len());
        for (i, m) in self.measurements.iter().enumerate() {
            let tcp = model.tcp_position(&Self::corrected(&correction, m));
            r.fixed_rows_mut::<3>(3 * i).copy_from(&(tcp - m.position));
        }
        r
    }

    fn jacobian(&self, x: &DVector<f64>) -> DMatrix<f64> {
        let (model, correction) = self.estimate(x);
        let mut j = DMatrix::zeros(3 * self.measurements.len(), self.columns.len());
        for (i, m) in self.measurements.iter().enumerate() {
            let full = model.parameter_jacobian(&Self::corrected(&correction, m));
            let torque = m.torque.unwrap_or_else(JointVector::zeros);
            for (c, &column) in self.columns.iter().enumerate() {
                for r in 0..3 {
                    j[(3 * i + r, c)] = match correction_term(column) {
                        // A correction term moves the TCP as its joint's offset does, times
                        // its basis.
                        Some((term, joint)) => {
                            full[(r, mdh_column(joint, 2))]
                                * term.basis(m.joints[joint], torque[joint])
                        }
                        None => full[(r, column)],
                    };
                }
            }
        }
        j
    }
}

impl Residuals for AbsoluteProblem<'_> {
    fn residuals_at(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        Some(self.residuals(x))
    }

    fn jacobian_at(&self, x: &DVector<f64>) -> Option<DMatrix<f64>> {
        Some(self.jacobian(x))
    }
}

/// Distances of `residuals` (three rows per measurement): RMS and largest.
fn distances(residuals: &DVector<f64>) -> (f64, f64) {
    let count = residuals.len() / 3;
    let norms = (0..count).map(|i| residuals.fixed_rows::<3>(3 * i).norm());
    let (sum, max) = norms.fold((0.0, 0.0f64), |(s, m), d| (s + d * d, m.max(d)));
    ((sum / count.max(1) as f64).sqrt(), max)
}

/// The columns an absolute fit of `start` to `measurements` takes: the MDH parameters
/// Algorithm 1 keeps on the measured configurations, and the compliance of each joint whose
/// torques change sign and span `compliance_torque_span_nm` (0: none); with the reasons.
pub fn absolute_columns(
    start: &RobotModel,
    measurements: &[Measurement],
    compliance_torque_span_nm: f64,
) -> Result<(Vec<usize>, Vec<String>), CalibError> {
    let configurations: Vec<JointVector> = measurements.iter().map(|m| m.joints).collect();
    let candidates: Vec<usize> = (0..MDH_PARAMETERS).collect();
    let identified = redundant_parameters(start, &configurations, &candidates)?;
    let mut reasons = vec![format!(
        "Algorithm 1 on the {} measured configurations with the frames from the arcs: rank {} of {}, redundant {}",
        configurations.len(),
        identified.rank,
        candidates.len(),
        if identified.redundant.is_empty() {
            "none".to_owned()
        } else {
            identified.redundant_names().join(", ")
        }
    )];
    let mut columns = identified.identifiable;
    if compliance_torque_span_nm > 0.0 {
        let torques: Vec<JointVector> = measurements.iter().filter_map(|m| m.torque).collect();
        if torques.len() == measurements.len() {
            let (joints, notes) =
                super::method::compliant_joints_of(&torques, compliance_torque_span_nm);
            columns.extend(joints.iter().map(|&j| COMPLIANCE_COLUMN + j));
            reasons.extend(notes);
        } else {
            reasons.push("no compliance: the measurements carry no torques".to_owned());
        }
    }
    Ok((columns, reasons))
}

/// Fits `columns` of `start` (its base and tool held) to `measurements`.
///
/// Errors on too few measurements for the columns and on a rank-deficient identification
/// Jacobian (naming the parameters the configurations cannot tell apart).
pub fn fit_absolute(
    start: &RobotModel,
    measurements: &[Measurement],
    columns: &[usize],
) -> Result<AbsoluteFit, CalibError> {
    let began = Instant::now();
    if columns.is_empty() {
        return Err(CalibError::Data("no parameters to fit".into()));
    }
    if let Some(&column) = columns
        .iter()
        .find(|&&c| c >= MDH_PARAMETERS && correction_term(c).is_none())
    {
        return Err(CalibError::Data(format!(
            "parameter {} is not fitted by the tracker's calibration (the base and tool are the arcs')",
            parameter_name(column)
        )));
    }
    if 3 * measurements.len() <= columns.len() {
        return Err(CalibError::Data(format!(
            "{} measurements for {} parameters: at least {} are needed",
            measurements.len(),
            columns.len(),
            columns.len() / 3 + 1
        )));
    }
    let problem = AbsoluteProblem {
        start,
        measurements,
        columns,
    };
    let x0 = DVector::zeros(columns.len());
    let report = observability_of(&problem.jacobian(&x0), measurements.len(), columns);
    if report.rank < columns.len() {
        let weakest = report.weakest();
        return Err(CalibError::Degenerate(format!(
            "the identification Jacobian has rank {} for {} parameters; the configurations cannot tell apart {}",
            report.rank,
            columns.len(),
            weakest.join(", ")
        )));
    }
    let (initial_rms_mm, _) = distances(&problem.residuals(&x0));
    let (x, lm) = minimize(&problem, x0);
    if lm.termination.was_usage_issue() {
        return Err(CalibError::Solver {
            solver: "Levenberg-Marquardt",
            message: format!("{:?}", lm.termination),
        });
    }
    let residuals = problem.residuals(&x);
    let jacobian = problem.jacobian(&x);
    let (rms_mm, max_mm) = distances(&residuals);
    let freedom = (residuals.len() - columns.len()).max(1) as f64;
    let variance = residuals.norm_squared() / freedom;
    let normal = jacobian.transpose() * &jacobian;
    let std_devs = normal
        .clone()
        .try_inverse()
        .map(|inverse| {
            (0..columns.len())
                .map(|k| (variance * inverse[(k, k)]).max(0.0).sqrt())
                .collect()
        })
        .ok_or_else(|| CalibError::Degenerate("the fitted normal matrix is singular".into()))?;
    let (model, correction) = problem.estimate(&x);
    let rows = model.chain.rows().map(MdhRow::to_array);
    let values = columns
        .iter()
        .map(|&c| match correction_term(c) {
            Some((term, joint)) => correction.coefficients(term)[joint],
            None => rows[c / 4][c % 4],
        })
        .collect();
    Ok(AbsoluteFit {
        chain: model.chain.clone(),
        correction,
        columns: columns.to_vec(),
        values,
        std_devs,
        reasons: Vec::new(),
        rms_mm,
        max_mm,
        initial_rms_mm,
        condition: report.condition,
        measurements: measurements.len(),
        evaluations: lm.number_of_evaluations,
        converged: lm.termination.was_successful(),
        termination: format!("{:?}", lm.termination),
        wall_time_s: began.elapsed().as_secs_f64(),
    })
}

/// The TCP of `model` at a measurement, its joints corrected by `correction`.
pub fn predicted(
    model: &RobotModel,
    correction: &JointCorrection,
    m: &Measurement,
) -> Vector3<f64> {
    let q = correction.corrected(&m.joints, m.torque.as_ref());
    (model.base * model.chain.flange(&q) * Point3::from(model.tool)).coords
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::validate::{TABLE3, spread_configurations};
    use rand::SeedableRng;
    use rand::rngs::SmallRng;
    use rand_distr::{Distribution, StandardNormal};

    fn measure(
        truth: &RobotModel,
        compliance: &JointVector,
        count: usize,
        noise: f64,
    ) -> Vec<Measurement> {
        let mut rng = SmallRng::seed_from_u64(9);
        spread_configurations(truth, &TABLE3, count, 4)
            .into_iter()
            .map(|q| {
                let torque = JointVector::from_fn(|j, _| 30.0 * ((j as f64 + 1.0) * q[1]).sin());
                let link = q + compliance.component_mul(&torque);
                Measurement {
                    joints: q,
                    position: truth.tcp_position(&link)
                        + Vector3::from_fn(|_, _| {
                            let z: f64 = StandardNormal.sample(&mut rng);
                            noise * z
                        }),
                    torque: Some(torque),
                }
            })
            .collect()
    }

    #[test]
    fn the_true_chain_and_compliances_are_recovered_within_their_deviations() {
        let mut truth =
            RobotModel::iiwa7_nominal().with_chain(MdhChain::new(crate::model::IIWA7_PAPER_TABLE6));
        truth.tool = nalgebra::Vector3::new(35.0, 0.0, 95.0);
        let compliance = JointVector::from_column_slice(&[0.0, 4e-6, 0.0, 6e-6, 0.0, 0.0, 0.0]);
        let measurements = measure(&truth, &compliance, 284, 0.02);
        let start = truth.with_chain(MdhChain::iiwa7_nominal());
        let (columns, reasons) = absolute_columns(&start, &measurements, 5.0).unwrap();
        println!("{reasons:#?}");
        assert!(reasons[0].contains("rank"), "{reasons:?}");
        let fit = fit_absolute(&start, &measurements, &columns).unwrap();
        assert!(fit.converged, "{}", fit.termination);
        assert!(fit.initial_rms_mm > 0.3, "{}", fit.initial_rms_mm);
        assert!(fit.rms_mm < 0.04, "{}", fit.rms_mm);
        let true_rows = truth.chain.rows().map(MdhRow::to_array);
        let mut outside = Vec::new();
        for ((&c, &v), &s) in fit.columns.iter().zip(&fit.values).zip(&fit.std_devs) {
            let truth_value = match correction_term(c) {
                Some((_, joint)) => compliance[joint],
                None => true_rows[c / 4][c % 4],
            };
            if (v - truth_value).abs() > 4.0 * s {
                outside.push(format!(
                    "{} {v} against {truth_value} +/- {s}",
                    parameter_name(c)
                ));
            }
        }
        assert!(outside.is_empty(), "{outside:?}");
        // Every fitted model reproduces the measurements as closely as the truth does.
        let fitted = fit.model(&start);
        let check = measure(&truth, &compliance, 50, 0.0);
        let worst = check
            .iter()
            .map(|m| (predicted(&fitted, &fit.correction, m) - m.position).norm())
            .fold(0.0, f64::max);
        assert!(worst < 0.05, "{worst}");
    }

    #[test]
    fn too_few_measurements_and_foreign_columns_are_refused() {
        let model = RobotModel::iiwa7_nominal();
        let measurements = measure(&model, &JointVector::zeros(), 3, 0.0);
        let error = fit_absolute(&model, &measurements, &(0..28).collect::<Vec<_>>())
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("3 measurements for 28 parameters"),
            "{error}"
        );
        let error = fit_absolute(
            &model,
            &measurements,
            &[crate::model::jacobian::TOOL_COLUMN],
        )
        .unwrap_err()
        .to_string();
        assert!(error.contains("not fitted by the tracker"), "{error}");
    }
}
