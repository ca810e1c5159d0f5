//! How a campaign is calibrated: which unknowns, which solver, which prior.
//!
//! Two methods, side by side in the dry-run:
//! - **the paper's**: Table 2's 21 MDH parameters with the configured tool, Eq. 11 as it is
//!   (squared), Nelder-Mead from the nominal model on 100 poses a sphere;
//! - **ours** (the configuration's `[calibration]`): the same relative distances over every
//!   recorded pose by Levenberg-Marquardt with a robust loss, the tool's translation where the
//!   data identifies it, the compliance of every joint whose recorded torques show it, a
//!   prior that keeps each parameter within its manufacturing tolerance unless the poses say
//!   otherwise (a maximum a posteriori fit), and the gears' errors estimated beside the
//!   parameters where they explain the poses' scatter (see `fit::estimate_considered`).
//!
//! Why a prior: three spheres constrain the arm only around them, so a few directions of the
//! parameters are poorly determined (condition numbers of 2e4), and a real cell's errors
//! beyond its geometry (gear errors, the joints' soft zone) push a plain least-squares fit
//! far along them, a distortion that costs accuracy everywhere else in the workspace. Why the
//! compliance rule: a joint whose torque keeps one sign over the campaign cannot tell a
//! compliance from a zero offset, and extrapolating its compliance to the other sign is a guess.

use super::CalibError;
use super::PoseSet;
use super::fit::{FitOptions, Loss, Prior, SoftZone, Solver, WaveError};
use super::identify::{
    halton_configurations, paper_candidates, paper_parameters, redundant_parameters,
};
use crate::config::{CalibrationConfig, Config, ParameterChoice};
use crate::model::jacobian::{
    COMPLIANCE_COLUMN, GEAR_COSINE_COLUMN, GEAR_SINE_COLUMN, TOOL_COLUMN, mdh_column,
    parameter_name,
};
use crate::model::{JOINTS, JointVector};

/// Which method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodName {
    Paper,
    Ours,
}

impl MethodName {
    pub fn label(self) -> &'static str {
        match self {
            Self::Paper => "the paper's method",
            Self::Ours => "ours",
        }
    }

    /// The word in file names.
    pub fn slug(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Ours => "ours",
        }
    }
}

/// The paper's sample: 100 poses a sphere (44,850 pairs).
pub const PAPER_POSES_PER_SPHERE: usize = 100;

/// A calibration method: what it fits and how.
#[derive(Clone, Debug, PartialEq)]
pub struct Method {
    pub name: MethodName,
    /// Solver, loss and prior (its columns are chosen by [`Method::unknowns`]).
    pub options: FitOptions,
    /// Fit at most this many poses a sphere, spread over each sweep; `None` for all.
    pub sample_per_sphere: Option<usize>,
    pub parameters: ParameterChoice,
    pub fit_tool: bool,
    /// See [`CalibrationConfig::compliance_torque_span_nm`].
    pub compliance_torque_span_nm: f64,
    /// See [`CalibrationConfig::fit_gear_error`].
    pub fit_gear_error: bool,
    /// Folds of the held-out check (0: none).
    pub holdout_folds: usize,
}

/// The fits a user asks for (`selfcal calibrate`): ours with each of `ours_solvers` (none:
/// not ours), then the paper's if `paper`.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodRequest {
    pub ours_solvers: Vec<Solver>,
    pub loss: Loss,
    /// See [`Method::sample_per_sphere`] (ours only: the paper's is its own 100).
    pub sample_per_sphere: Option<usize>,
    pub paper: bool,
}

impl MethodRequest {
    /// The methods asked for, ours from `calibration` (the campaign's configuration).
    pub fn methods(&self, calibration: &CalibrationConfig) -> Vec<Method> {
        let ours = self.ours_solvers.iter().map(|&solver| {
            let mut method = Method::ours(calibration);
            method.options.solver = solver;
            method.options.loss = self.loss;
            method.sample_per_sphere = self.sample_per_sphere;
            method
        });
        ours.chain(self.paper.then(Method::paper)).collect()
    }
}

impl Method {
    /// The paper's method (Sections 3.2 and 4.2).
    pub fn paper() -> Self {
        Self {
            name: MethodName::Paper,
            options: FitOptions {
                solver: Solver::NelderMead,
                loss: Loss::Squared,
                ..FitOptions::default()
            },
            sample_per_sphere: Some(PAPER_POSES_PER_SPHERE),
            parameters: ParameterChoice::Paper,
            fit_tool: false,
            compliance_torque_span_nm: 0.0,
            fit_gear_error: false,
            holdout_folds: 0,
        }
    }

    /// Ours, as `calibration` configures it.
    pub fn ours(calibration: &CalibrationConfig) -> Self {
        Self {
            name: MethodName::Ours,
            options: FitOptions {
                solver: Solver::LevenbergMarquardt,
                loss: Loss::Huber,
                prior: calibration.prior.map(|p| Prior {
                    length_mm: p.length_mm,
                    offset_mm: p.offset_mm,
                    angle_rad: p.angle_rad,
                    compliance_rad_per_nm: p.compliance_rad_per_nm,
                    gear_rad: p.gear_rad,
                }),
                considered_gear_rad: calibration.gear_error_rad,
                considered_soft_zone: calibration
                    .soft_zone_compliance_rad_per_nm
                    .iter()
                    .any(|&c| c > 0.0)
                    .then_some(SoftZone {
                        knee_nm: calibration.soft_zone_torque_nm,
                        compliance_rad_per_nm: calibration.soft_zone_compliance_rad_per_nm,
                    }),
                considered_wave: calibration
                    .gear_wave_rad
                    .iter()
                    .any(|&a| a > 0.0)
                    .then_some(WaveError {
                        ratio: calibration.gear_ratio,
                        amplitude_rad: calibration.gear_wave_rad,
                    }),
                estimate_considered: calibration
                    .estimate_considered
                    .then_some(calibration.white_scatter_mm),
                ..FitOptions::default()
            },
            sample_per_sphere: None,
            parameters: calibration.parameters.clone(),
            fit_tool: calibration.fit_tool,
            compliance_torque_span_nm: calibration.compliance_torque_span_nm,
            fit_gear_error: calibration.fit_gear_error,
            holdout_folds: calibration.holdout_folds,
        }
    }

    /// The unknowns this method fits on `set` in `config`'s cell, and why.
    pub fn unknowns(&self, config: &Config, set: &PoseSet) -> Result<Unknowns, CalibError> {
        let mut reasons = Vec::new();
        let tool = [TOOL_COLUMN, TOOL_COLUMN + 1, TOOL_COLUMN + 2];
        let mut columns = match &self.parameters {
            ParameterChoice::Paper => {
                reasons.push(
                    "the paper's 21 MDH parameters (Table 2: joint 1's go with the world frame; d6, a6, theta7 are redundant with the TCP at the flange)"
                        .to_owned(),
                );
                let mut columns = paper_parameters();
                if self.fit_tool {
                    // The tool's z is d7's direction: d7 stays and takes it.
                    columns.extend(&tool[..2]);
                    reasons.push("the tool's x and y (its z is d7's direction)".to_owned());
                }
                columns
            }
            ParameterChoice::Algorithm1 => {
                let model = config.nominal_model();
                let mut candidates = paper_candidates();
                if self.fit_tool {
                    candidates.extend(tool);
                }
                let configurations = halton_configurations(&model, 29);
                let result = redundant_parameters(&model, &configurations, &candidates)?;
                reasons.push(format!(
                    "Algorithm 1 on 29 configurations with the configured tool: rank {} of {}, redundant {}",
                    result.rank,
                    candidates.len(),
                    if result.redundant.is_empty() {
                        "none".to_owned()
                    } else {
                        result.redundant_names().join(", ")
                    }
                ));
                result.identifiable
            }
            ParameterChoice::Listed(listed) => {
                reasons.push(format!("the configuration's {} parameters", listed.len()));
                let mut columns = listed.clone();
                if self.fit_tool {
                    let takes_z = !columns.contains(&mdh_column(6, 3));
                    columns.extend(&tool[..if takes_z { 3 } else { 2 }]);
                    reasons.push(if takes_z {
                        "the tool's translation".to_owned()
                    } else {
                        "the tool's x and y (its z is d7's direction)".to_owned()
                    });
                }
                columns
            }
        };
        if self.compliance_torque_span_nm > 0.0 {
            let (fitted, notes) = compliant_joints(set, self.compliance_torque_span_nm);
            columns.extend(fitted.iter().map(|&j| COMPLIANCE_COLUMN + j));
            reasons.extend(notes);
        }
        if self.fit_gear_error {
            columns
                .extend((0..JOINTS).flat_map(|j| [GEAR_SINE_COLUMN + j, GEAR_COSINE_COLUMN + j]));
            reasons.push(
                "each joint's gear error once per output turn (a sine and a cosine of its angle: a harmonic drive's kinematic error at the output's own period, which neighbouring poses share)"
                    .to_owned(),
            );
        }
        Ok(Unknowns { columns, reasons })
    }

    /// The fit options with `unknowns`' columns.
    pub fn fit_options(&self, unknowns: &Unknowns) -> FitOptions {
        FitOptions {
            columns: unknowns.columns.clone(),
            ..self.options.clone()
        }
    }
}

/// What a method fits, and why, in words.
#[derive(Clone, Debug, PartialEq)]
pub struct Unknowns {
    pub columns: Vec<usize>,
    pub reasons: Vec<String>,
}

/// The joints (0-based) whose recorded torques change sign and span at least `span_nm`, and a
/// line for each joint with why it is or is not fitted.
pub fn compliant_joints(set: &PoseSet, span_nm: f64) -> (Vec<usize>, Vec<String>) {
    let torques: Vec<JointVector> = set.poses.iter().map(|p| p.torque).collect();
    compliant_joints_of(&torques, span_nm)
}

/// [`compliant_joints`] over any set of recorded `torques`.
pub fn compliant_joints_of(torques: &[JointVector], span_nm: f64) -> (Vec<usize>, Vec<String>) {
    let mut fitted = Vec::new();
    let mut notes = Vec::new();
    for joint in 0..JOINTS {
        let (low, high) = torques
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), t| {
                (l.min(t[joint]), h.max(t[joint]))
            });
        let name = parameter_name(COMPLIANCE_COLUMN + joint);
        if low < 0.0 && high > 0.0 && high - low >= span_nm {
            fitted.push(joint);
            notes.push(format!(
                "{name}: its torques span {low:+.1} to {high:+.1} Nm, both signs"
            ));
        } else if high - low >= span_nm {
            notes.push(format!(
                "{name} not fitted: its torques stay at {low:+.1} to {high:+.1} Nm, one sign, where a compliance looks like a zero offset"
            ));
        } else {
            notes.push(format!(
                "{name} not fitted: its torques span only {:.1} Nm (at least {span_nm:.1} needed)",
                (high - low).max(0.0)
            ));
        }
    }
    (fitted, notes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::RecordedPose;
    use crate::model::JointVector;
    use crate::store::PoseKey;

    #[test]
    fn a_request_gives_ours_with_each_solver_then_the_papers() {
        let calibration = Config::paper_default().unwrap().calibration;
        let request = MethodRequest {
            ours_solvers: vec![Solver::LevenbergMarquardt, Solver::NelderMead],
            loss: Loss::Squared,
            sample_per_sphere: Some(27),
            paper: true,
        };
        let methods = request.methods(&calibration);
        let described: Vec<_> = methods
            .iter()
            .map(|m| {
                (
                    m.name,
                    m.options.solver,
                    m.options.loss,
                    m.sample_per_sphere,
                )
            })
            .collect();
        assert_eq!(
            described,
            [
                (
                    MethodName::Ours,
                    Solver::LevenbergMarquardt,
                    Loss::Squared,
                    Some(27)
                ),
                (
                    MethodName::Ours,
                    Solver::NelderMead,
                    Loss::Squared,
                    Some(27)
                ),
                (
                    MethodName::Paper,
                    Solver::NelderMead,
                    Loss::Squared,
                    Some(100)
                ),
            ]
        );
        assert_eq!(methods[2], Method::paper());
        let paper_only = MethodRequest {
            ours_solvers: Vec::new(),
            paper: true,
            ..request
        };
        assert_eq!(paper_only.methods(&calibration), [Method::paper()]);
    }

    fn set_with_torques(torques: &[[f64; 7]]) -> PoseSet {
        PoseSet {
            poses: torques
                .iter()
                .enumerate()
                .map(|(index, t)| RecordedPose {
                    key: PoseKey {
                        sphere: index % 3,
                        index,
                    },
                    joints: JointVector::zeros(),
                    torque: JointVector::from(*t),
                })
                .collect(),
            spheres: Default::default(),
        }
    }

    #[test]
    fn a_compliance_needs_torques_of_both_signs_over_the_span() {
        let set = set_with_torques(&[
            [0.1, -71.0, -8.5, 0.3, -1.2, -1.2, 0.0],
            [0.2, -50.0, 8.5, 20.2, 0.8, 2.5, 0.1],
        ]);
        let (fitted, notes) = compliant_joints(&set, 5.0);
        assert_eq!(fitted, vec![2]);
        assert!(notes[1].contains("one sign"), "{}", notes[1]);
        assert!(notes[5].contains("span only 3.7 Nm"), "{}", notes[5]);
        assert!(compliant_joints(&set, 20.0).0.is_empty());
    }

    #[test]
    fn the_papers_method_is_table_2_by_nelder_mead_on_100_poses() {
        let config = Config::paper_default().unwrap();
        let set = set_with_torques(&[[0.0; 7]]);
        let paper = Method::paper();
        let unknowns = paper.unknowns(&config, &set).unwrap();
        assert_eq!(unknowns.columns, paper_parameters());
        assert_eq!(paper.options.solver, Solver::NelderMead);
        assert_eq!(paper.sample_per_sphere, Some(100));
        let ours = Method::ours(&config.calibration);
        let unknowns = ours.unknowns(&config, &set).unwrap();
        assert_eq!(unknowns.columns.len(), 23, "{:?}", unknowns.reasons);
        assert!(ours.options.prior.is_some());
        // With the gear errors: each joint's sine and cosine too.
        let mut geared = config.calibration.clone();
        geared.fit_gear_error = true;
        let unknowns = Method::ours(&geared).unknowns(&config, &set).unwrap();
        assert_eq!(unknowns.columns.len(), 23 + 14, "{:?}", unknowns.reasons);
        assert!(unknowns.columns.contains(&(GEAR_COSINE_COLUMN + 6)));
    }
}
