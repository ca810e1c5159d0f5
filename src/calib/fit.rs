//! The relative-distance fit of Eq. 9-11: kinematic parameters that make the TCP differences
//! between coupled poses equal the differences between the spheres they were coupled to.
//!
//! Eq. 11 sums `|D_sphere(i,j) - D_TCP(i,j)|^2` over pose pairs. Two things make it practical:
//!
//! - **The world's orientation is a nuisance.** `D_sphere` is known in the world frame (Table 1),
//!   `D_TCP` in the robot's base frame; comparing them needs the rotation between the two, which
//!   a self-calibration does not know yet (the base is identified afterwards, from the fitted
//!   centres: [`super::frames`]). So the rotation is fitted with the parameters, as a rotation
//!   vector about an initial estimate; translation cancels in every difference.
//! - **All pairs in linear time.** For pairs within a sphere `D_sphere = 0`; summed over all of
//!   them, and over the pairs between spheres, the objective splits exactly into per-pose
//!   deviations from each sphere's centroid and one term per pair of spheres:
//!   `f = N sum_i |P_i - C_s(i)|^2 + sum_{a<b} n_a n_b |D_ab - R (C_a - C_b)|^2`
//!   (`C_s` the centroid of sphere `s`'s TCP positions, `N` all poses). The residual vector
//!   behind it has `3N + 9` rows, so Levenberg-Marquardt on 1875 poses is a matter of
//!   milliseconds, and the literal pair sum ([`Problem::pairwise_fitness`]) checks it in tests.
//!
//! Solvers: Levenberg-Marquardt on analytic Jacobians (the default) and the paper's Nelder-Mead,
//! set up as MATLAB's `fminsearch` is by default (the reference the paper used). A Huber loss
//! on the per-pose deviations, by iteratively reweighted least squares, keeps a slipped coupling
//! or a bad recording from pulling the model; poses far outside the noise are reported.

use std::time::Instant;

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

use super::identify::{observability_of, paper_parameters};
use super::least_squares::{Residuals, minimize};
use super::{CalibError, PoseSet};
use crate::model::jacobian::{
    BASE_ROTATION_COLUMN, COMPLIANCE_COLUMN, GEAR_SINE_COLUMN, MDH_PARAMETERS, TOOL_COLUMN,
    UNKNOWNS, correction_term, mdh_column, parameter_name,
};
use crate::model::{CorrectionTerm, JOINTS, JointCorrection, JointVector};
use crate::model::{MdhChain, MdhRow, Pose, RobotModel};
use crate::store::PoseKey;

/// Pairs of spheres, in residual order.
const SPHERE_PAIRS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

/// Which solver minimises the objective.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    /// Levenberg-Marquardt with analytic Jacobians (the `levenberg-marquardt` crate).
    LevenbergMarquardt,
    /// Nelder-Mead (argmin), set up as `fminsearch`'s defaults: the paper's solver.
    NelderMead,
}

impl Solver {
    pub fn name(self) -> &'static str {
        match self {
            Self::LevenbergMarquardt => "Levenberg-Marquardt",
            Self::NelderMead => "Nelder-Mead",
        }
    }

    /// The word in file names.
    pub fn slug(self) -> &'static str {
        match self {
            Self::LevenbergMarquardt => "levenberg-marquardt",
            Self::NelderMead => "nelder-mead",
        }
    }
}

/// The loss on the per-pose deviations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Loss {
    /// Plain least squares, as Eq. 11.
    Squared,
    /// Huber's loss (by reweighting): quadratic within 3 robust standard deviations of the
    /// deviation's norm, linear beyond.
    Huber,
}

/// What to fit and how.
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    pub solver: Solver,
    pub loss: Loss,
    /// Parameter columns to fit (see [`crate::model::jacobian`]): MDH and tool columns only.
    /// Default: the paper's 21 (Table 2).
    pub columns: Vec<usize>,
    /// Evaluation budget of Nelder-Mead; `None` is 2,500 per unknown.
    pub nelder_mead_evaluations: Option<u64>,
    /// A prior on the parameters' changes from the start (none: plain least squares).
    pub prior: Option<Prior>,
    /// The standard deviation of each gear-error coefficient the fit leaves out, whose effect
    /// the reported deviations include [rad] (0: none; see [`considered_covariance`]).
    pub considered_gear_rad: f64,
    /// The gears' soft zone, whose effect the reported deviations include (`None`: none).
    pub considered_soft_zone: Option<SoftZone>,
    /// The gears' error twice per wave-generator turn, likewise (`None`: none).
    pub considered_wave: Option<WaveError>,
    /// Estimate the considered errors' coefficients beside the parameters (generalised least
    /// squares; see [`estimate_considered`]) instead of leaving them in the residuals, with
    /// this per-axis scatter [mm] left for what nothing modelled explains (`None`: leave them).
    pub estimate_considered: Option<f64>,
}

/// What estimating the considered errors did (see [`FitOptions::estimate_considered`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConsideredOutcome {
    /// The poses' per-axis scatter about their spheres after the plain fit [mm].
    pub plain_mm: f64,
    /// What the considered errors, estimated, leave of it [mm].
    pub left_mm: f64,
    /// Whether the estimate was kept: it explains enough of the scatter
    /// ([`CONSIDERED_KEPT_SCATTER`]); otherwise the fit is the plain one.
    pub kept: bool,
}

/// A harmonic drive's kinematic error twice per turn of its wave generator: at `2 ratio`
/// periods per output turn it is no smooth function a fit could take, and a joint that hardly
/// moves over a sphere's poses carries nearly one value of it there, so it acts on each
/// sphere as a geometric error would.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WaveError {
    /// Each gear's reduction ratio.
    pub ratio: [f64; JOINTS],
    /// Each gear's amplitude of it [rad] (0 leaves a joint's out); its phase is unknown, so
    /// its sine and cosine coefficients are considered with `amplitude / sqrt(2)` each.
    pub amplitude_rad: [f64; JOINTS],
}

/// A harmonic drive's soft zone: below its first knee `T1` the gear is softer than the linear
/// stiffness beyond it (the catalogue's `K1` against `K2`), so a joint carrying torque `tau`
/// twists by `(1/K1 - 1/K2) clamp(tau, -T1, T1)` more than a linear model says: an error no
/// compliance times torque absorbs where the torques cross zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftZone {
    /// Each joint's first knee `T1` [Nm].
    pub knee_nm: [f64; JOINTS],
    /// Each joint's `1/K1 - 1/K2` [rad/Nm], the considered standard deviation of the zone's
    /// extra compliance (0 leaves a joint's out).
    pub compliance_rad_per_nm: [f64; JOINTS],
}

/// How far the parameters are expected to lie from the starting model's: the manufacturing
/// tolerances a fit should not leave without evidence (a maximum a posteriori fit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    /// Standard deviation of a link length's (`d`) change, and of the tool's [mm].
    pub length_mm: f64,
    /// Standard deviation of an axis offset's (`a`) change [mm].
    pub offset_mm: f64,
    /// Standard deviation of a twist's (`alpha`) or a joint zero's (`theta`) change [rad].
    pub angle_rad: f64,
    /// Standard deviation of a joint's compliance [rad/Nm].
    pub compliance_rad_per_nm: f64,
    /// Standard deviation of a gear error's sine or cosine coefficient [rad].
    pub gear_rad: f64,
}

impl Prior {
    /// The standard deviation of `column`'s change.
    pub fn sigma(&self, column: usize) -> f64 {
        match correction_term(column) {
            Some((CorrectionTerm::Compliance, _)) => return self.compliance_rad_per_nm,
            Some((CorrectionTerm::GearSine | CorrectionTerm::GearCosine, _)) => {
                return self.gear_rad;
            }
            None => {}
        }
        if column >= MDH_PARAMETERS {
            return self.length_mm;
        }
        match column % 4 {
            1 => self.offset_mm,
            3 => self.length_mm,
            _ => self.angle_rad,
        }
    }
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            solver: Solver::LevenbergMarquardt,
            loss: Loss::Huber,
            columns: paper_parameters(),
            nelder_mead_evaluations: None,
            prior: None,
            considered_gear_rad: 0.0,
            considered_soft_zone: None,
            considered_wave: None,
            estimate_considered: None,
        }
    }
}

impl FitOptions {
    /// The paper's 21 parameters plus the tool's x and y (its z is `d7`'s direction, so the two
    /// cannot be told apart; `d7` stays).
    pub fn with_tool(mut self) -> Self {
        self.columns.extend([TOOL_COLUMN, TOOL_COLUMN + 1]);
        self
    }
}

/// Largest change of a length parameter a calibration may make [mm].
pub const PLAUSIBLE_LENGTH_CHANGE_MM: f64 = 5.0;
/// Largest change of an angle parameter a calibration may make [rad] (about 0.57 deg).
pub const PLAUSIBLE_ANGLE_CHANGE_RAD: f64 = 0.01;
/// Largest joint compliance a calibration may find [rad/Nm]: a joint three times softer than
/// the softest gear an iiwa carries (a size-14 harmonic drive below its first knee, 3400 Nm/rad).
pub const PLAUSIBLE_COMPLIANCE_RAD_PER_NM: f64 = 1e-3;
/// Largest gear error coefficient a calibration may find [rad]: 34 arcmin, twenty times a
/// harmonic drive's whole catalogue transmission accuracy.
pub const PLAUSIBLE_GEAR_ERROR_RAD: f64 = 1e-2;
/// Largest RMS deviation of the poses from their spheres' centres of a plausible fit [mm]. The
/// coupling repeats to a micrometre, but a real arm's errors beyond its geometry (the gears'
/// transmission errors, the elastic joints) leave 60-80 um that no kinematic model explains
/// (the simulated real cell, `sim/README.md`); a slipped coupling or a moved sphere leaves
/// millimetres.
pub const PLAUSIBLE_RESIDUAL_MM: f64 = 0.2;
/// Largest error of a fitted distance between two spheres against Table 1's of a plausible
/// fit [mm]: the fit places each sphere's centre from hundreds of poses, so even a real cell's
/// errors leave it within about 12 um (the plate itself is known to 2.7 um).
pub const PLAUSIBLE_DISTANCE_ERROR_MM: f64 = 0.05;

/// A pose the robust loss found far outside the noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outlier {
    pub key: PoseKey,
    /// Distance of the pose's TCP from its sphere's fitted centre [mm].
    pub deviation_mm: f64,
    /// The same in robust standard deviations of the deviations.
    pub sigmas: f64,
}

/// A fitted model and everything known about how well it fits.
#[derive(Clone, Debug)]
pub struct Fit {
    pub solver: Solver,
    pub chain: MdhChain,
    /// Tool translation (fitted when the columns include it, else the starting model's).
    pub tool: Vector3<f64>,
    /// Joint compliances and gear errors (fitted when the columns include them, else zero).
    pub correction: JointCorrection,
    /// The fitted columns, their values and standard deviations (from the covariance; none
    /// when the solver did not converge: they would describe a minimum it did not reach).
    pub columns: Vec<usize>,
    pub values: Vec<f64>,
    pub std_devs: Option<Vec<f64>>,
    /// Whether the solver reached its minimum.
    pub converged: bool,
    /// Orientation of the world frame in the base frame's terms: `world = R * base`.
    pub world_rotation: Rotation3<f64>,
    /// Fitted sphere centres in the base frame: the centroid of each sphere's TCP positions.
    pub centres_base: [Vector3<f64>; 3],
    /// Eq. 11 over all pairs of the poses used, at the start and at the end (the model as
    /// written, any estimated errors included) [mm^2].
    pub initial_fitness: f64,
    pub fitness: f64,
    /// Per pose: distance of its TCP from its sphere's centre [mm], in the set's order.
    pub deviations: Vec<(PoseKey, f64)>,
    /// Per sphere pair (1-2, 1-3, 2-3): fitted minus true distance [mm].
    pub distance_errors: [f64; 3],
    pub outliers: Vec<Outlier>,
    /// What estimating the considered errors did, when the options asked for it and the
    /// fit considers any.
    pub considered: Option<ConsideredOutcome>,
    /// Rank and condition number of the identification Jacobian at the solution.
    pub rank: usize,
    pub condition: f64,
    /// The fitted unknowns the poses determine worst, weakest first (column-pivoted QR).
    pub weakest: Vec<usize>,
    pub poses: usize,
    pub evaluations: usize,
    /// Why the (last) solve stopped, in the solver's words.
    pub termination: String,
    pub wall_time_s: f64,
}

impl Fit {
    /// RMS of the per-pose deviations [mm].
    pub fn rms_deviation(&self) -> f64 {
        let n = self.deviations.len().max(1) as f64;
        (self.deviations.iter().map(|(_, d)| d * d).sum::<f64>() / n).sqrt()
    }

    /// What makes this fit implausible as a calibration of the robot it started from (empty
    /// when nothing does): parameters far from `start`'s (more than
    /// [`PLAUSIBLE_LENGTH_CHANGE_MM`] or [`PLAUSIBLE_ANGLE_CHANGE_RAD`]: a real iiwa is within
    /// a millimetre and a few hundredths of a degree of its data sheet), or poses that no
    /// kinematic model of the chain can put on their spheres (deviations above
    /// [`PLAUSIBLE_RESIDUAL_MM`], sphere distances off by more than
    /// [`PLAUSIBLE_DISTANCE_ERROR_MM`]): a sphere off its Table 1 position, a slipped coupling
    /// on many poses, the wrong cell configuration.
    pub fn implausibilities(&self, start: &RobotModel) -> Vec<String> {
        let mut problems = Vec::new();
        let rows = start.chain.rows().map(MdhRow::to_array);
        for (&column, &value) in self.columns.iter().zip(&self.values) {
            let (nominal, limit, unit) = if column < MDH_PARAMETERS {
                let is_angle = column % 2 == 0;
                if is_angle {
                    (
                        rows[column / 4][column % 4],
                        PLAUSIBLE_ANGLE_CHANGE_RAD,
                        "rad",
                    )
                } else {
                    (
                        rows[column / 4][column % 4],
                        PLAUSIBLE_LENGTH_CHANGE_MM,
                        "mm",
                    )
                }
            } else if let Some((term, _)) = correction_term(column) {
                match term {
                    CorrectionTerm::Compliance => (0.0, PLAUSIBLE_COMPLIANCE_RAD_PER_NM, "rad/Nm"),
                    CorrectionTerm::GearSine | CorrectionTerm::GearCosine => {
                        (0.0, PLAUSIBLE_GEAR_ERROR_RAD, "rad")
                    }
                }
            } else {
                (
                    start.tool[column - TOOL_COLUMN],
                    PLAUSIBLE_LENGTH_CHANGE_MM,
                    "mm",
                )
            };
            let change = value - nominal;
            if !change.is_finite() || change.abs() > limit {
                problems.push(format!(
                    "{} moved {change:+.6} {unit} from its starting value (plausible: within {limit} {unit})",
                    parameter_name(column),
                ));
            }
        }
        let rms = self.rms_deviation();
        if rms.is_nan() || rms > PLAUSIBLE_RESIDUAL_MM {
            problems.push(format!(
                "the poses stay {:.1} um (RMS) from their spheres' fitted centres (plausible: below {:.0} um)",
                rms * 1e3,
                PLAUSIBLE_RESIDUAL_MM * 1e3
            ));
        }
        for (k, &(a, b)) in SPHERE_PAIRS.iter().enumerate() {
            let error = self.distance_errors[k];
            if error.is_nan() || error.abs() > PLAUSIBLE_DISTANCE_ERROR_MM {
                problems.push(format!(
                    "the fitted distance between spheres {} and {} is {:+.1} um off Table 1's (plausible: within {:.0} um)",
                    a + 1,
                    b + 1,
                    error * 1e3,
                    PLAUSIBLE_DISTANCE_ERROR_MM * 1e3
                ));
            }
        }
        problems
    }

    /// The fitted model, placed as `placement` (its base; tool from the fit).
    pub fn model(&self, placement: &RobotModel) -> RobotModel {
        let mut model = placement.with_chain(self.chain.clone());
        model.tool = self.tool;
        model
    }
}

/// The model a parameter vector stands for: chain, tool, joint corrections.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    pub chain: MdhChain,
    pub tool: Vector3<f64>,
    pub correction: JointCorrection,
}

impl Estimate {
    /// The TCP in the base frame at reported joints `q` carrying torques `torque`.
    pub fn tcp_in_base(&self, q: &JointVector, torque: &JointVector) -> Vector3<f64> {
        let corrected = self.correction.corrected(q, Some(torque));
        (self.chain.flange(&corrected) * nalgebra::Point3::from(self.tool)).coords
    }
}

/// The relative-distance problem over a pose set.
#[derive(Clone, Debug)]
pub struct Problem {
    /// Model at the start: chain and tool (its base is never used).
    start: RobotModel,
    spheres: [Vector3<f64>; 3],
    keys: Vec<PoseKey>,
    spheres_of: Vec<usize>,
    joints: Vec<JointVector>,
    /// Each pose's mean joint torques [Nm].
    torques: Vec<JointVector>,
    columns: Vec<usize>,
    /// Per-pose weights of the robust loss (1 for plain least squares).
    weights: Vec<f64>,
    /// Initial estimate of the world's orientation; the fit's rotation vector is about it.
    rotation0: Rotation3<f64>,
    /// Weights of the prior's rows, one per column (none: no prior).
    prior: Option<Vec<f64>>,
}

impl Problem {
    /// The problem of fitting `columns` of `start` to `set`: MDH parameters, the tool's
    /// translation, and joint compliances ([`COMPLIANCE_COLUMN`]).
    pub fn new(start: &RobotModel, set: &PoseSet, columns: &[usize]) -> Result<Self, CalibError> {
        set.check()?;
        if columns.is_empty() {
            return Err(CalibError::Data("no parameters to fit".into()));
        }
        if let Some(&column) = columns
            .iter()
            .find(|&&c| (TOOL_COLUMN + 3..COMPLIANCE_COLUMN).contains(&c) || c >= UNKNOWNS)
        {
            return Err(CalibError::Data(format!(
                "parameter {} cannot be fitted by relative distances (the base is identified from the fitted centres)",
                parameter_name(column)
            )));
        }
        let mut unique = columns.to_vec();
        unique.sort_unstable();
        unique.dedup();
        if unique.len() != columns.len() {
            return Err(CalibError::Data("a parameter is listed twice".into()));
        }
        let mut start = start.clone();
        start.base = Pose::identity();
        let mut problem = Self {
            start,
            spheres: set.spheres,
            keys: set.poses.iter().map(|p| p.key).collect(),
            spheres_of: set.poses.iter().map(|p| p.key.sphere).collect(),
            joints: set.poses.iter().map(|p| p.joints).collect(),
            torques: set.poses.iter().map(|p| p.torque).collect(),
            columns: columns.to_vec(),
            weights: vec![1.0; set.poses.len()],
            rotation0: Rotation3::identity(),
            prior: None,
        };
        let centres =
            problem.centroids(&problem.positions(&problem.estimate(&problem.start_point())));
        problem.rotation0 = super::frames::register(&centres, &set.spheres)
            .map_err(|e| CalibError::Data(format!("the spheres cannot be registered: {e}")))?
            .rotation;
        Ok(problem)
    }

    /// Number of unknowns: the fitted columns and the world's rotation vector.
    pub fn dimension(&self) -> usize {
        self.columns.len() + 3
    }

    /// The model at parameter vector `x` (deltas from the start, then the rotation).
    pub fn estimate(&self, x: &DVector<f64>) -> Estimate {
        let mut rows = self.start.chain.rows().map(MdhRow::to_array);
        let mut tool = self.start.tool;
        let mut correction = JointCorrection::default();
        for (&column, &delta) in self.columns.iter().zip(x.iter()) {
            if column < MDH_PARAMETERS {
                rows[column / 4][column % 4] += delta;
            } else if let Some((term, joint)) = correction_term(column) {
                correction.coefficients_mut(term)[joint] += delta;
            } else {
                tool[column - TOOL_COLUMN] += delta;
            }
        }
        Estimate {
            chain: MdhChain::new(rows.map(MdhRow::from_array)),
            tool,
            correction,
        }
    }

    fn rotation(&self, x: &DVector<f64>) -> Rotation3<f64> {
        let k = self.columns.len();
        let omega = Vector3::new(x[k], x[k + 1], x[k + 2]);
        Rotation3::new(omega) * self.rotation0
    }

    /// Each pose's joints corrected by `correction`.
    fn corrected(&self, correction: &JointCorrection) -> impl Iterator<Item = JointVector> + '_ {
        let correction = *correction;
        self.joints
            .iter()
            .zip(&self.torques)
            .map(move |(q, t)| correction.corrected(q, Some(t)))
    }

    /// TCP positions in the base frame.
    fn positions(&self, estimate: &Estimate) -> Vec<Vector3<f64>> {
        self.corrected(&estimate.correction)
            .map(|q| (estimate.chain.flange(&q) * nalgebra::Point3::from(estimate.tool)).coords)
            .collect()
    }

    /// Sets a prior on the changes of the columns: each change is expected within
    /// `sigmas[k]` of zero, against a per-axis scatter of the poses of `data_sigma_mm`
    /// (the weighted Eq. 11 counts each pose's deviation once per pose, so the prior's rows
    /// carry the same factor).
    pub fn set_prior(&mut self, sigmas: &[f64], data_sigma_mm: f64) {
        let total = self.joints.len() as f64;
        self.prior = Some(
            sigmas
                .iter()
                .map(|s| total.sqrt() * data_sigma_mm / s)
                .collect(),
        );
    }

    fn weight_sums(&self, weights: &[f64]) -> [f64; 3] {
        let mut sums = [0.0; 3];
        for (&s, &w) in self.spheres_of.iter().zip(weights) {
            sums[s] += w;
        }
        sums
    }

    /// Weighted centroid of each sphere's positions.
    fn weighted_centroids(&self, positions: &[Vector3<f64>], weights: &[f64]) -> [Vector3<f64>; 3] {
        let sums = self.weight_sums(weights);
        let mut centres = [Vector3::zeros(); 3];
        for ((&s, p), &w) in self.spheres_of.iter().zip(positions).zip(weights) {
            centres[s] += p * (w / sums[s]);
        }
        centres
    }

    fn centroids(&self, positions: &[Vector3<f64>]) -> [Vector3<f64>; 3] {
        self.weighted_centroids(positions, &vec![1.0; positions.len()])
    }

    /// The residual vector of the weighted objective (its squared norm is the weighted Eq. 11
    /// over all pairs).
    pub fn residuals(&self, x: &DVector<f64>) -> DVector<f64> {
        let positions = self.positions(&self.estimate(x));
        let data = self.residuals_at(&positions, &self.rotation(x), &self.weights);
        match &self.prior {
            None => data,
            Some(weights) => {
                let n = data.len();
                let mut all = data.resize_vertically(n + weights.len(), 0.0);
                for (k, w) in weights.iter().enumerate() {
                    all[n + k] = w * x[k];
                }
                all
            }
        }
    }

    fn residuals_at(
        &self,
        positions: &[Vector3<f64>],
        rotation: &Rotation3<f64>,
        weights: &[f64],
    ) -> DVector<f64> {
        let n = positions.len();
        let sums = self.weight_sums(weights);
        let total: f64 = sums.iter().sum();
        let centres = self.weighted_centroids(positions, weights);
        let mut r = DVector::zeros(3 * n + 9);
        for (i, ((&s, p), &w)) in self
            .spheres_of
            .iter()
            .zip(positions)
            .zip(weights)
            .enumerate()
        {
            let row = (total * w).sqrt() * (p - centres[s]);
            r.fixed_rows_mut::<3>(3 * i).copy_from(&row);
        }
        for (k, &(a, b)) in SPHERE_PAIRS.iter().enumerate() {
            let row = (sums[a] * sums[b]).sqrt()
                * ((self.spheres[a] - self.spheres[b]) - rotation * (centres[a] - centres[b]));
            r.fixed_rows_mut::<3>(3 * n + 3 * k).copy_from(&row);
        }
        r
    }

    /// Each pose's deviation from its sphere's centre in residual rows [mm] (their squared norm
    /// is the pose's weight times the total weight times the deviation's).
    fn deviations_in(&self, rows: &DVector<f64>) -> Vec<f64> {
        let total: f64 = self.weights.iter().sum();
        self.weights
            .iter()
            .enumerate()
            .map(|(i, &w)| rows.fixed_rows::<3>(3 * i).norm() / (total * w).sqrt().max(1e-300))
            .collect()
    }

    /// Per sphere pair, the fitted minus the true distance in residual rows [mm]: each pair's
    /// rows are `sqrt(w_a w_b) (D_ab - R (c_a - c_b))`.
    fn distance_errors_in(&self, rows: &DVector<f64>) -> [f64; 3] {
        let n = self.joints.len();
        let sums = self.weight_sums(&self.weights);
        std::array::from_fn(|p| {
            let (a, b) = SPHERE_PAIRS[p];
            let known = self.spheres[a] - self.spheres[b];
            let scale = (sums[a] * sums[b]).sqrt().max(1e-300);
            (known - rows.fixed_rows::<3>(3 * n + 3 * p) / scale).norm() - known.norm()
        })
    }

    /// Eq. 11 over all pairs of the set's poses, unweighted, through the centroid split [mm^2].
    pub fn fitness(&self, x: &DVector<f64>) -> f64 {
        let positions = self.positions(&self.estimate(x));
        self.residuals_at(&positions, &self.rotation(x), &vec![1.0; positions.len()])
            .norm_squared()
    }

    /// Eq. 11 summed literally over every pair of poses: `O(N^2)`, to check [`Problem::fitness`].
    pub fn pairwise_fitness(&self, x: &DVector<f64>) -> f64 {
        let positions = self.positions(&self.estimate(x));
        let rotation = self.rotation(x);
        let mut sum = 0.0;
        for i in 0..positions.len() {
            for j in i + 1..positions.len() {
                let d_sphere = self.spheres[self.spheres_of[i]] - self.spheres[self.spheres_of[j]];
                let d_tcp = rotation * (positions[i] - positions[j]);
                sum += (d_sphere - d_tcp).norm_squared();
            }
        }
        sum
    }

    /// Analytic Jacobian of [`Problem::residuals`].
    pub fn jacobian(&self, x: &DVector<f64>) -> DMatrix<f64> {
        let estimate = self.estimate(x);
        let mut model = self.start.with_chain(estimate.chain.clone());
        model.tool = estimate.tool;
        let positions = self.positions(&estimate);
        let k = self.columns.len();
        let n = positions.len();
        let sums = self.weight_sums(&self.weights);
        let total: f64 = sums.iter().sum();
        let centres = self.weighted_centroids(&positions, &self.weights);
        // Per pose: d P_i / d parameters, 3 x k; and each sphere's weighted mean of them.
        let mut per_pose = DMatrix::zeros(3 * n, k);
        let mut mean = [
            DMatrix::zeros(3, k),
            DMatrix::zeros(3, k),
            DMatrix::zeros(3, k),
        ];
        for (i, q) in self.corrected(&estimate.correction).enumerate() {
            let full = model.parameter_jacobian(&q);
            let s = self.spheres_of[i];
            let w = self.weights[i] / sums[s];
            let reported = &self.joints[i];
            for (c, &column) in self.columns.iter().enumerate() {
                for r in 0..3 {
                    // A correction term moves the TCP as its joint's offset does, times its
                    // basis (the torque, or the sine or cosine of the reported angle).
                    let entry = match correction_term(column) {
                        Some((term, joint)) => {
                            full[(r, mdh_column(joint, 2))]
                                * term.basis(reported[joint], self.torques[i][joint])
                        }
                        None => full[(r, column)],
                    };
                    per_pose[(3 * i + r, c)] = entry;
                    mean[s][(r, c)] += w * entry;
                }
            }
        }
        let prior_rows = self.prior.as_ref().map_or(0, Vec::len);
        let mut jacobian = DMatrix::zeros(3 * n + 9 + prior_rows, k + 3);
        if let Some(weights) = &self.prior {
            for (c, w) in weights.iter().enumerate() {
                jacobian[(3 * n + 9 + c, c)] = *w;
            }
        }
        for i in 0..n {
            let s = self.spheres_of[i];
            let scale = (total * self.weights[i]).sqrt();
            let block = (per_pose.rows(3 * i, 3) - &mean[s]) * scale;
            jacobian.view_mut((3 * i, 0), (3, k)).copy_from(&block);
        }
        let rotation = self.rotation(x);
        let omega = Vector3::new(x[k], x[k + 1], x[k + 2]);
        let left_jacobian = so3_left_jacobian(&omega);
        for (p, &(a, b)) in SPHERE_PAIRS.iter().enumerate() {
            let scale = (sums[a] * sums[b]).sqrt();
            let row = 3 * n + 3 * p;
            let rotation_matrix = DMatrix::from_iterator(3, 3, rotation.matrix().iter().copied());
            let block = -(rotation_matrix * (&mean[a] - &mean[b])) * scale;
            jacobian.view_mut((row, 0), (3, k)).copy_from(&block);
            let turned = rotation * (centres[a] - centres[b]);
            // d(exp(w) u)/dw = -[exp(w) u]x J_l(w), and the residual carries a minus sign.
            let block = turned.cross_matrix() * left_jacobian * scale;
            jacobian.fixed_view_mut::<3, 3>(row, k).copy_from(&block);
        }
        jacobian
    }

    /// The unknowns at the start: no change, no extra rotation.
    pub fn start_point(&self) -> DVector<f64> {
        DVector::zeros(self.dimension())
    }
}

/// Left Jacobian of SO(3) at rotation vector `omega`.
fn so3_left_jacobian(omega: &Vector3<f64>) -> Matrix3<f64> {
    let angle = omega.norm();
    let skew = omega.cross_matrix();
    if angle < 1e-8 {
        return Matrix3::identity() + 0.5 * skew;
    }
    let a = (1.0 - angle.cos()) / (angle * angle);
    let b = (angle - angle.sin()) / (angle * angle * angle);
    Matrix3::identity() + a * skew + b * skew * skew
}

impl Residuals for Problem {
    fn residuals_at(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        Some(self.residuals(x))
    }

    fn jacobian_at(&self, x: &DVector<f64>) -> Option<DMatrix<f64>> {
        Some(self.jacobian(x))
    }
}

/// Nelder-Mead's view: the weighted objective as a cost.
struct NmCost<'a> {
    problem: &'a Problem,
}

impl CostFunction for NmCost<'_> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, argmin::core::Error> {
        let cost = self.problem.residuals(x).norm_squared();
        Ok(if cost.is_finite() { cost } else { f64::MAX })
    }
}

/// What one solve ended with.
struct Solved {
    x: DVector<f64>,
    evaluations: usize,
    /// Whether the solver reached its minimum (within its tolerances and budget).
    converged: bool,
    termination: String,
}

/// Nelder-Mead's default budget, per unknown: enough for the minimum of the paper's
/// 24-unknown problem (about 25,000 evaluations) with restarts to confirm it.
const NM_DEFAULT_EVALUATIONS_PER_UNKNOWN: u64 = 2500;

/// One solve from `x0` with the problem's current weights.
fn solve(problem: &Problem, x0: &DVector<f64>, options: &FitOptions) -> Result<Solved, CalibError> {
    match options.solver {
        Solver::LevenbergMarquardt => {
            let (x, report) = minimize(problem, x0.clone());
            if report.termination.was_usage_issue() {
                return Err(CalibError::Solver {
                    solver: Solver::LevenbergMarquardt.name(),
                    message: format!("{:?}", report.termination),
                });
            }
            Ok(Solved {
                x,
                evaluations: report.number_of_evaluations,
                converged: report.termination.was_successful(),
                termination: lm_termination(&report.termination),
            })
        }
        Solver::NelderMead => nelder_mead(problem, x0, options),
    }
}

/// Nelder-Mead's relative tolerance on the spread of the simplex's costs: a round ends when
/// their standard deviation is below this share of the best cost (or an absolute floor for a
/// cost near zero).
const NM_RELATIVE_TOLERANCE: f64 = 1e-10;
/// A restart that improves the cost by less than this share means the minimum was reached.
const NM_RESTART_GAIN: f64 = 1e-9;
const NM_MAX_ROUNDS: usize = 12;

/// Nelder-Mead from `x0` with `fminsearch`'s initial simplex (5% of each nonzero parameter,
/// 0.00025 where it is zero: the paper started from the nominal model), the adaptive
/// coefficients of Gao and Han (2012) where argmin allows them, a tolerance relative to the
/// cost, and restarts from the best vertex until a restart gains nothing: converged only then,
/// and only within the evaluation budget.
fn nelder_mead(
    problem: &Problem,
    x0: &DVector<f64>,
    options: &FitOptions,
) -> Result<Solved, CalibError> {
    let n = x0.len();
    let budget = options
        .nelder_mead_evaluations
        .unwrap_or(NM_DEFAULT_EVALUATIONS_PER_UNKNOWN * n as u64);
    let cost = NmCost { problem };
    let mut best = x0.clone();
    let mut best_cost = cost.cost(&best).map_err(|e| nm_error(&e))?;
    let (mut evaluations, mut rounds) = (0u64, 0usize);
    let mut converged = false;
    while rounds < NM_MAX_ROUNDS && evaluations < budget {
        rounds += 1;
        let values = parameter_values(problem, &best);
        let mut vertices = vec![best.clone()];
        for i in 0..n {
            let mut vertex = best.clone();
            vertex[i] += if values[i] != 0.0 {
                0.05 * values[i]
            } else {
                0.00025
            };
            vertices.push(vertex);
        }
        let dimension = n as f64;
        let solver = NelderMead::new(vertices)
            .with_sd_tolerance(NM_RELATIVE_TOLERANCE * best_cost.max(1e-12))
            .and_then(|s| s.with_gamma(1.0 + 2.0 / dimension))
            .and_then(|s| s.with_sigma(1.0 - 1.0 / dimension))
            .map_err(|e| nm_error(&e))?;
        // Each iteration costs one to n + 2 evaluations: the iteration cap keeps the budget.
        let remaining = (budget - evaluations).max(1);
        let result = Executor::new(NmCost { problem }, solver)
            .configure(|state| state.max_iters(remaining).counting(true))
            .run()
            .map_err(|e| nm_error(&e))?;
        let state = result.state();
        evaluations += state
            .get_func_counts()
            .get("cost_count")
            .copied()
            .unwrap_or(0);
        let reached_tolerance = matches!(
            state.get_termination_status(),
            argmin::core::TerminationStatus::Terminated(
                argmin::core::TerminationReason::SolverConverged
            )
        );
        let round_best = state
            .get_best_param()
            .cloned()
            .unwrap_or_else(|| best.clone());
        let round_cost = cost.cost(&round_best).map_err(|e| nm_error(&e))?;
        let gain = (best_cost - round_cost) / best_cost.max(1e-300);
        if round_cost < best_cost {
            best = round_best;
            best_cost = round_cost;
        }
        if reached_tolerance && gain < NM_RESTART_GAIN && rounds > 1 {
            converged = true;
            break;
        }
    }
    Ok(Solved {
        x: best,
        evaluations: evaluations as usize,
        converged,
        termination: if converged {
            format!("converged after {rounds} rounds, {evaluations} evaluations")
        } else {
            format!(
                "not converged: the budget of {budget} evaluations ran out after {rounds} rounds"
            )
        },
    })
}

/// Levenberg-Marquardt's reason for stopping, in words.
fn lm_termination(termination: &levenberg_marquardt::TerminationReason) -> String {
    use levenberg_marquardt::TerminationReason as Reason;
    match termination {
        Reason::Converged { ftol: true, .. } => "converged (the cost stopped falling)".into(),
        Reason::Converged { xtol: true, .. } => "converged (the parameters stopped moving)".into(),
        Reason::Converged { .. } => "converged".into(),
        Reason::Orthogonal => "converged (the residuals are orthogonal to the Jacobian)".into(),
        Reason::ResidualsZero => "converged (the residuals vanished)".into(),
        Reason::LostPatience => "not converged: the evaluation budget ran out".into(),
        Reason::NoImprovementPossible(what) => {
            format!("stopped: no further improvement possible ({what})")
        }
        other => format!("stopped: {other:?}"),
    }
}

fn nm_error(error: &argmin::core::Error) -> CalibError {
    CalibError::Solver {
        solver: Solver::NelderMead.name(),
        message: error.to_string(),
    }
}

/// The value each unknown stands for at `x`: the parameter (start plus change), or the
/// rotation vector's component.
fn parameter_values(problem: &Problem, x: &DVector<f64>) -> Vec<f64> {
    let estimate = problem.estimate(x);
    let rows = estimate.chain.rows().map(MdhRow::to_array);
    let mut values: Vec<f64> = problem
        .columns
        .iter()
        .map(|&c| {
            if c < MDH_PARAMETERS {
                rows[c / 4][c % 4]
            } else if let Some((term, joint)) = correction_term(c) {
                estimate.correction.coefficients(term)[joint]
            } else {
                estimate.tool[c - TOOL_COLUMN]
            }
        })
        .collect();
    let k = problem.columns.len();
    values.extend([x[k], x[k + 1], x[k + 2]]);
    values
}

/// What the errors the fit leaves out add to its parameters' covariance, each "considered"
/// (known to exist, not estimated): the gears' once-per-turn error where its coefficients are
/// not fitted (each of standard deviation `gear_rad`), the gears' soft zone (`soft_zone`) and
/// their error twice per wave-generator turn (`wave`).
/// Each such coefficient `c` of standard deviation `sigma` shifts the estimate by the fit's
/// sensitivity to it, `(J^T J)^-1 J^T J_c sigma`, whatever the poses' scatter; the spread of
/// those shifts is added. Zero when nothing is considered.
fn considered_covariance(
    problem: &Problem,
    x: &DVector<f64>,
    jacobian: &DMatrix<f64>,
    inverse: &DMatrix<f64>,
    gear_rad: f64,
    soft_zone: Option<&SoftZone>,
    wave: Option<&WaveError>,
) -> DMatrix<f64> {
    let dimension = jacobian.ncols();
    let Some((moved_rows, _)) =
        considered_rows(problem, x, jacobian.nrows(), gear_rad, soft_zone, wave)
    else {
        return DMatrix::zeros(dimension, dimension);
    };
    let sensitivity = inverse * jacobian.transpose() * moved_rows;
    &sensitivity * sensitivity.transpose()
}

/// The considered coefficients' columns of derivatives of the residual rows (`rows` of them,
/// the prior's included, which the coefficients do not move), each times its sigma; `None`
/// when nothing is considered.
fn considered_rows(
    problem: &Problem,
    x: &DVector<f64>,
    rows: usize,
    gear_rad: f64,
    soft_zone: Option<&SoftZone>,
    wave: Option<&WaveError>,
) -> Option<(DMatrix<f64>, Vec<ConsideredTerm>)> {
    // Each considered coefficient's column of data-row derivatives, times its sigma.
    let mut moved: Vec<DVector<f64>> = Vec::new();
    let mut terms = Vec::new();
    if gear_rad > 0.0 {
        let considered: Vec<usize> = (GEAR_SINE_COLUMN..UNKNOWNS)
            .filter(|c| !problem.columns.contains(c))
            .collect();
        let sigmas = vec![gear_rad; considered.len()];
        moved.extend(considered_columns(problem, x, &considered, &sigmas));
        terms.extend(considered.iter().map(|&c| (Term::Gear(c), gear_rad)));
    }
    if let Some(zone) = soft_zone {
        // The zone's term is a compliance's with the torque clamped at the knee: the
        // compliance columns of the same poses carrying the clamped torques.
        let mut clamped = problem.clone();
        for torque in &mut clamped.torques {
            for (j, t) in torque.iter_mut().enumerate() {
                *t = t.clamp(-zone.knee_nm[j], zone.knee_nm[j]);
            }
        }
        let (columns, sigmas) = compliance_columns(&zone.compliance_rad_per_nm, 1.0);
        moved.extend(considered_columns(&clamped, x, &columns, &sigmas));
        terms.extend(
            columns
                .iter()
                .zip(&sigmas)
                .map(|(&c, &sigma)| (Term::SoftZone(c - COMPLIANCE_COLUMN), sigma)),
        );
    }
    if let Some(wave) = wave {
        // A term `c sin(2 ratio q + phase)` is a compliance's with that in place of the
        // torque.
        let (columns, sigmas) =
            compliance_columns(&wave.amplitude_rad, std::f64::consts::FRAC_1_SQRT_2);
        for (phase, sine) in [(0.0, true), (std::f64::consts::FRAC_PI_2, false)] {
            let mut waved = problem.clone();
            for (basis, q) in waved.torques.iter_mut().zip(&problem.joints) {
                for j in 0..JOINTS {
                    basis[j] = (2.0 * wave.ratio[j] * q[j] + phase).sin();
                }
            }
            moved.extend(considered_columns(&waved, x, &columns, &sigmas));
            terms.extend(columns.iter().zip(&sigmas).map(|(&c, &sigma)| {
                let joint = c - COMPLIANCE_COLUMN;
                let term = if sine {
                    Term::WaveSine(joint)
                } else {
                    Term::WaveCosine(joint)
                };
                (term, sigma)
            }));
        }
    }
    if moved.is_empty() {
        return None;
    }
    // The considered columns move the data rows only (they have no prior row).
    let mut moved_rows = DMatrix::zeros(rows, moved.len());
    for (k, column) in moved.iter().enumerate() {
        moved_rows
            .view_mut((0, k), (column.len(), 1))
            .copy_from(column);
    }
    Some((moved_rows, terms))
}

/// What a considered coefficient stands for: a gear-error column, or a joint's soft zone or
/// wave-generator sine or cosine.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Term {
    Gear(usize),
    SoftZone(usize),
    WaveSine(usize),
    WaveCosine(usize),
}

/// A considered coefficient and its sigma.
type ConsideredTerm = (Term, f64);

/// The considered errors' coefficients as the fit estimated them, each in units of its sigma,
/// and what they move the residual rows by.
struct ConsideredEstimate {
    /// The residual rows' derivatives in the coefficients ([`considered_rows`]).
    moved: DMatrix<f64>,
    terms: Vec<ConsideredTerm>,
    coefficients: DVector<f64>,
    /// The weight of a coefficient's prior row: the rows' white scatter per unit of sigma.
    weight: f64,
}

impl ConsideredEstimate {
    /// `correction` with the estimated errors added: the gear errors' coefficients, each
    /// joint's soft zone at its knee and its wave-generator error at its cycles.
    fn add_to(
        &self,
        correction: &mut JointCorrection,
        zone: Option<&SoftZone>,
        wave: Option<&WaveError>,
    ) {
        for (&(term, sigma), &coefficient) in self.terms.iter().zip(self.coefficients.iter()) {
            let value = coefficient * sigma;
            match term {
                Term::Gear(column) => {
                    if let Some((kind, joint)) = correction_term(column) {
                        correction.coefficients_mut(kind)[joint] += value;
                    }
                }
                Term::SoftZone(joint) => {
                    correction.soft_zone_compliance[joint] += value;
                    correction.soft_zone_knee_nm[joint] = zone.map_or(0.0, |z| z.knee_nm[joint]);
                }
                Term::WaveSine(joint) => {
                    correction.wave_sine[joint] += value;
                    correction.wave_cycles[joint] = wave.map_or(0.0, |w| 2.0 * w.ratio[joint]);
                }
                Term::WaveCosine(joint) => {
                    correction.wave_cosine[joint] += value;
                    correction.wave_cycles[joint] = wave.map_or(0.0, |w| 2.0 * w.ratio[joint]);
                }
            }
        }
    }

    /// What the coefficients move the residual rows by.
    fn shift(&self) -> DVector<f64> {
        &self.moved * &self.coefficients
    }

    /// The coefficients' prior rows.
    fn coefficient_rows(&self) -> DVector<f64> {
        &self.coefficients * self.weight
    }

    /// The Jacobian of the residual and prior rows in the unknowns and the coefficients.
    fn augmented(&self, jacobian: &DMatrix<f64>) -> DMatrix<f64> {
        let (rows, unknowns) = jacobian.shape();
        let m = self.moved.ncols();
        let mut augmented = DMatrix::zeros(rows + m, unknowns + m);
        augmented
            .view_mut((0, 0), (rows, unknowns))
            .copy_from(jacobian);
        augmented
            .view_mut((0, unknowns), (rows, m))
            .copy_from(&self.moved);
        for i in 0..m {
            augmented[(rows + i, unknowns + i)] = self.weight;
        }
        augmented
    }
}

/// Gauss-Newton steps from a converged fit that estimate the considered errors' coefficients
/// beside the unknowns, each with a prior of its sigma: generalised least squares with the
/// covariance the considered errors give the residuals. A plain fit reads the part of a gear
/// or soft-zone error that the poses of a sphere share as a change of the geometry, a
/// distortion that shows wherever the arm leaves the spheres; here the poses' own pattern
/// decides how much of it is the geometry's. `white_mm` is the per-axis scatter nothing
/// modelled explains, which weighs the coefficients' priors against the poses. The estimated
/// coefficients become joint corrections of the model ([`ConsideredEstimate::add_to`]). `None`
/// when the system is singular.
fn estimate_considered(
    problem: &Problem,
    x: &DVector<f64>,
    (moved, terms): (DMatrix<f64>, Vec<ConsideredTerm>),
    white_mm: f64,
) -> Option<(DVector<f64>, ConsideredEstimate)> {
    let total: f64 = problem.weights.iter().sum();
    let mut estimate = ConsideredEstimate {
        coefficients: DVector::zeros(moved.ncols()),
        weight: total.sqrt() * white_mm,
        moved,
        terms,
    };
    let mut x = x.clone();
    for _ in 0..CONSIDERED_STEPS {
        let jacobian = problem.jacobian(&x);
        let augmented = estimate.augmented(&jacobian);
        let mut rows =
            (problem.residuals(&x) + estimate.shift()).resize_vertically(augmented.nrows(), 0.0);
        let m = estimate.coefficients.len();
        rows.rows_mut(augmented.nrows() - m, m)
            .copy_from(&estimate.coefficient_rows());
        let step = (augmented.transpose() * &augmented)
            .cholesky()?
            .solve(&(augmented.transpose() * -rows));
        let unknowns = jacobian.ncols();
        x += step.rows(0, unknowns);
        estimate.coefficients += step.rows(unknowns, m);
    }
    x.iter().all(|v| v.is_finite()).then_some((x, estimate))
}

/// The per-axis RMS of the poses' deviations in residual rows [mm].
fn pose_scatter(problem: &Problem, rows: &DVector<f64>) -> f64 {
    let total: f64 = problem.weights.iter().sum();
    let pose_rows = 3 * problem.joints.len();
    (rows.rows(0, pose_rows).norm_squared() / (3.0 * total * total)).sqrt()
}

/// The largest share of a plain fit's scatter the considered errors may leave for their
/// estimate to be kept: errors that explain less of it are not this cell's (a wrong gear
/// ratio puts the wave generator's error at another period), and estimating them distorts
/// the geometry instead. On the simulated real cell they leave 6% of it; with the ratios 20%
/// off, or the wave generator's error left out, 95-98%.
pub const CONSIDERED_KEPT_SCATTER: f64 = 0.5;

/// Gauss-Newton steps of [`estimate_considered`]: the problem is nearly linear about a
/// converged fit, so the first does most of the work and the rest settle the scatter.
const CONSIDERED_STEPS: usize = 4;

/// The compliance columns of the joints with a non-zero `size`, and each one's sigma: its
/// size times `scale`.
fn compliance_columns(size: &[f64; JOINTS], scale: f64) -> (Vec<usize>, Vec<f64>) {
    (0..JOINTS)
        .filter(|&j| size[j] > 0.0)
        .map(|j| (COMPLIANCE_COLUMN + j, size[j] * scale))
        .unzip()
}

/// The data rows' derivatives in `columns` (unknowns the fit has not) at the fit's solution
/// `x` of `problem`, each times its `sigmas` entry.
fn considered_columns(
    problem: &Problem,
    x: &DVector<f64>,
    columns: &[usize],
    sigmas: &[f64],
) -> Vec<DVector<f64>> {
    if columns.is_empty() {
        return Vec::new();
    }
    let (k, m) = (problem.columns.len(), columns.len());
    let mut extended = problem.clone();
    extended.columns.extend(columns);
    extended.prior = None;
    let mut at = DVector::zeros(k + m + 3);
    at.rows_mut(0, k).copy_from(&x.rows(0, k));
    at.rows_mut(k + m, 3).copy_from(&x.rows(k, 3));
    let with_considered = extended.jacobian(&at);
    (0..m)
        .map(|i| with_considered.column(k + i) * sigmas[i])
        .collect()
}

/// Robust scale of 3-D deviations: the median norm over the median of a chi(3) variable.
fn robust_sigma(deviations: &[f64]) -> f64 {
    let mut sorted = deviations.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
    median / 1.5382
}

/// Beyond this many robust standard deviations a pose is reported as an outlier.
const OUTLIER_SIGMAS: f64 = 6.0;
/// Huber's threshold in robust standard deviations.
const HUBER_SIGMAS: f64 = 3.0;
const MAX_REWEIGHTS: usize = 10;

/// Fits `options.columns` of `start` to `set`.
///
/// Errors on a set that cannot support the fit ([`PoseSet::check`]) and on a rank-deficient
/// identification Jacobian at the start (the poses cannot tell the parameters apart: say which).
pub fn fit(start: &RobotModel, set: &PoseSet, options: &FitOptions) -> Result<Fit, CalibError> {
    let began = Instant::now();
    let mut problem = Problem::new(start, set, &options.columns)?;
    let x0 = problem.start_point();
    // The world's rotation is the base's: name its unknowns so.
    let mut unknowns = options.columns.clone();
    unknowns.extend(BASE_ROTATION_COLUMN..BASE_ROTATION_COLUMN + 3);
    let report = observability_of(&problem.jacobian(&x0), set.poses.len(), &unknowns);
    if report.rank < problem.dimension() {
        let weakest = report.weakest();
        return Err(CalibError::Degenerate(format!(
            "the identification Jacobian has rank {} for {} unknowns; the poses cannot tell apart {} (vary the orientations and arm angles, or fit fewer parameters)",
            report.rank,
            problem.dimension(),
            weakest.join(", ")
        )));
    }
    let initial_fitness = problem.fitness(&x0);
    let first = solve(&problem, &x0, options)?;
    let (mut x, mut evaluations) = (first.x, first.evaluations);
    let (mut termination, mut converged) = (first.termination, first.converged);
    if let Some(prior) = &options.prior {
        // The prior weighs the changes against the poses' own scatter, known once they fit.
        let positions = problem.positions(&problem.estimate(&x));
        let centres = problem.weighted_centroids(&positions, &problem.weights);
        let scatter = (positions
            .iter()
            .zip(&problem.spheres_of)
            .map(|(p, &s)| (p - centres[s]).norm_squared())
            .sum::<f64>()
            / (3 * positions.len()) as f64)
            .sqrt();
        let sigmas: Vec<f64> = problem.columns.iter().map(|&c| prior.sigma(c)).collect();
        problem.set_prior(&sigmas, scatter.max(1e-6));
        let next = solve(&problem, &x, options)?;
        x = next.x;
        evaluations += next.evaluations;
        termination = next.termination;
        converged = next.converged;
    }
    if options.loss == Loss::Huber {
        for _ in 0..MAX_REWEIGHTS {
            let deviations = problem.deviations_in(&problem.residuals(&x));
            let sigma = robust_sigma(&deviations);
            if sigma <= 0.0 {
                break;
            }
            let threshold = HUBER_SIGMAS * sigma;
            let weights: Vec<f64> = deviations
                .iter()
                .map(|&d| if d <= threshold { 1.0 } else { threshold / d })
                .collect();
            let change = weights
                .iter()
                .zip(&problem.weights)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            problem.weights = weights;
            if change < 1e-3 {
                break;
            }
            let next = solve(&problem, &x, options)?;
            x = next.x;
            evaluations += next.evaluations;
            termination = next.termination;
            converged = next.converged;
        }
    }
    // The considered errors estimated beside the parameters: what they move is then no
    // longer read as a parameter's change.
    let mut considered = None;
    let mut estimated = None;
    if let Some(white_mm) = options.estimate_considered {
        let plain_rows = problem.residuals(&x);
        let moved = considered_rows(
            &problem,
            &x,
            plain_rows.len(),
            options.considered_gear_rad,
            options.considered_soft_zone.as_ref(),
            options.considered_wave.as_ref(),
        );
        if let Some((at, estimate)) =
            moved.and_then(|moved| estimate_considered(&problem, &x, moved, white_mm))
        {
            let plain_mm = pose_scatter(&problem, &plain_rows);
            let left_mm = pose_scatter(&problem, &(problem.residuals(&at) + estimate.shift()));
            let kept = left_mm <= CONSIDERED_KEPT_SCATTER * plain_mm;
            considered = Some(ConsideredOutcome {
                plain_mm,
                left_mm,
                kept,
            });
            if kept {
                x = at;
                estimated = Some(estimate);
            }
        }
    }
    // The model as it is written: the fitted columns, and the considered errors where they
    // were estimated. Its rows give the poses' deviations, the spheres' centres and their
    // distances; the covariance reads the linearised rows the estimate solved.
    let estimate = problem.estimate(&x);
    let mut correction = estimate.correction;
    if let Some(estimated) = &estimated {
        estimated.add_to(
            &mut correction,
            options.considered_soft_zone.as_ref(),
            options.considered_wave.as_ref(),
        );
    }
    let model = Estimate {
        correction,
        ..estimate
    };
    let positions = problem.positions(&model);
    let rotation = problem.rotation(&x);
    let model_rows = problem.residuals_at(&positions, &rotation, &problem.weights);
    // Eq. 11 of the model as written, unweighted (the estimated errors included).
    let fitness = problem
        .residuals_at(&positions, &rotation, &vec![1.0; positions.len()])
        .norm_squared();
    let deviations = problem.deviations_in(&model_rows);
    let mut explained = problem.residuals(&x);
    if let Some(estimated) = &estimated {
        explained += estimated.shift();
    }
    // A pose is an outlier beyond the noise the fit assumed too: with the considered errors
    // estimated the rows keep a few micrometres, and 6 of those is no slipped coupling.
    let sigma = robust_sigma(&deviations).max(options.estimate_considered.unwrap_or(0.0));
    let outliers = problem
        .keys
        .iter()
        .zip(&deviations)
        .filter(|&(_, &d)| sigma > 0.0 && d > OUTLIER_SIGMAS * sigma)
        .map(|(&key, &d)| Outlier {
            key,
            deviation_mm: d,
            sigmas: d / sigma,
        })
        .collect();

    // Covariance: s^2 (J^T J)^-1, with s^2 from the residuals over the degrees of freedom
    // (rows less unknowns less the three centroids each sphere's rows determine).
    let jacobian = problem.jacobian(&x);
    let rows = explained.len();
    let dimension = problem.dimension();
    let covariance = match &estimated {
        // The coefficients are unknowns too: the parameters' covariance is their block of
        // the whole problem's, which is wider by what the coefficients could also explain.
        Some(estimated) => {
            let augmented = estimated.augmented(&jacobian);
            let unknowns = augmented.ncols();
            let dof = rows.saturating_sub(unknowns + 9).max(1);
            // The rows' scatter is taken as the plain fit's: what little the estimate
            // leaves is no measure of the errors it could not tell apart (on the simulated
            // real cell the deviations from its own scatter covered 69% of the true
            // parameters within 2 sigma, with the plain fit's all 184 of 8 seeds).
            let shown = (explained.norm_squared() + estimated.coefficient_rows().norm_squared())
                / dof as f64;
            let total: f64 = problem.weights.iter().sum();
            let plain = considered.map_or(0.0, |c| c.plain_mm * c.plain_mm * total);
            let variance = shown.max(plain);
            let inverse = (augmented.transpose() * &augmented)
                .pseudo_inverse(1e-300)
                .map_err(|e| CalibError::Degenerate(e.to_owned()))?;
            inverse.view((0, 0), (dimension, dimension)) * variance
        }
        None => {
            let dof = rows.saturating_sub(dimension + 9).max(1);
            let variance = explained.norm_squared() / dof as f64;
            let inverse = (jacobian.transpose() * &jacobian)
                .pseudo_inverse(1e-300)
                .map_err(|e| CalibError::Degenerate(e.to_owned()))?;
            // What the errors left in the residuals may do to the parameters.
            &inverse * variance
                + considered_covariance(
                    &problem,
                    &x,
                    &jacobian,
                    &inverse,
                    options.considered_gear_rad,
                    options.considered_soft_zone.as_ref(),
                    options.considered_wave.as_ref(),
                )
        }
    };
    let k = problem.columns.len();
    // A covariance describes the minimum: an unconverged fit has none to report.
    let std_devs = converged.then(|| (0..k).map(|i| covariance[(i, i)].max(0.0).sqrt()).collect());
    let solution_report = observability_of(&jacobian, set.poses.len(), &unknowns);

    let centres_base = problem.weighted_centroids(&positions, &problem.weights);
    let distance_errors = problem.distance_errors_in(&model_rows);
    let values = parameter_values(&problem, &x)[..k].to_vec();
    Ok(Fit {
        solver: options.solver,
        fitness,
        initial_fitness,
        chain: model.chain,
        tool: model.tool,
        correction: model.correction,
        columns: problem.columns.clone(),
        values,
        std_devs,
        world_rotation: rotation,
        centres_base,
        deviations: problem.keys.iter().copied().zip(deviations).collect(),
        distance_errors,
        outliers,
        considered,
        rank: solution_report.rank,
        condition: solution_report.condition,
        weakest: solution_report
            .pivot_order
            .iter()
            .rev()
            .copied()
            .filter(|c| !(BASE_ROTATION_COLUMN..COMPLIANCE_COLUMN).contains(c))
            .collect(),
        poses: set.poses.len(),
        evaluations,
        termination,
        converged,
        wall_time_s: began.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::RecordedPose;
    use crate::model::IIWA7_PAPER_TABLE6;
    use crate::model::jacobian::{GEAR_COSINE_COLUMN, GEAR_SINE_COLUMN};

    fn synthetic_set(truth: &RobotModel, per_sphere: usize) -> PoseSet {
        let spheres = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(300.0, 0.0, 0.0),
            Vector3::new(150.0, 260.0, 0.0),
        ];
        // Poses are random joint vectors whose TCP is made to hit the sphere through IK of
        // the true model: the fit sees joints only.
        let mut poses = Vec::new();
        for (s, centre) in spheres.iter().enumerate() {
            for index in 0..per_sphere {
                let f = index as f64 / per_sphere as f64;
                let rotation =
                    crate::model::rotation_xyz(
                        0.35 * (6.0 * f).sin(),
                        0.35 * (5.0 * f + 1.0).cos(),
                        0.35 * (7.0 * f).sin(),
                    ) * Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
                let pose = Pose::from_parts((*centre).into(), rotation);
                let psi = 0.35 * (3.0 * f).cos();
                let solution = crate::model::ArmConfig::ALL
                    .iter()
                    .find_map(|&config| truth.inverse(&pose, psi, config).ok());
                if let Some(q) = solution {
                    poses.push(RecordedPose {
                        key: PoseKey { sphere: s, index },
                        joints: q,
                        torque: JointVector::zeros(),
                    });
                }
            }
        }
        PoseSet { poses, spheres }
    }

    fn truth() -> RobotModel {
        let mut nominal = RobotModel::iiwa7_nominal();
        nominal.base = Pose::translation(-350.0, 130.0, 150.0);
        nominal.tool = Vector3::new(35.0, 0.0, 95.0);
        nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6))
    }

    #[test]
    fn the_centroid_split_equals_the_pair_sum() {
        let truth = truth();
        let set = synthetic_set(&truth, 12);
        let mut start = truth.clone();
        start.chain = MdhChain::iiwa7_nominal();
        let problem = Problem::new(&start, &set, &paper_parameters()).unwrap();
        let mut x = problem.start_point();
        x[3] = 0.3;
        x[20] = 1e-3;
        let split = problem.fitness(&x);
        let pairs = problem.pairwise_fitness(&x);
        assert!((split - pairs).abs() <= 1e-9 * pairs, "{split} vs {pairs}");
    }

    /// Each column of the analytic Jacobian at `x` against central differences.
    fn jacobian_matches_central_differences(problem: &Problem, x: &DVector<f64>) {
        let analytic = problem.jacobian(x);
        for c in 0..x.len() {
            let h = 1e-6;
            let mut plus = x.clone();
            plus[c] += h;
            let mut minus = x.clone();
            minus[c] -= h;
            let numeric = (problem.residuals(&plus) - problem.residuals(&minus)) / (2.0 * h);
            let error = (analytic.column(c) - &numeric).norm();
            assert!(
                error <= 1e-5 * numeric.norm().max(1.0),
                "column {c}: {error}"
            );
        }
    }

    #[test]
    fn the_jacobian_matches_central_differences() {
        let truth = truth();
        let set = synthetic_set(&truth, 6);
        let start = truth.with_chain(MdhChain::iiwa7_nominal());
        let mut problem =
            Problem::new(&start, &set, &FitOptions::default().with_tool().columns).unwrap();
        problem.weights = (0..set.poses.len())
            .map(|i| 0.5 + (i % 3) as f64 * 0.25)
            .collect();
        let mut x = problem.start_point();
        for i in 0..x.len() {
            x[i] = 1e-3 * ((i as f64) * 0.7).sin();
        }
        jacobian_matches_central_differences(&problem, &x);
    }

    #[test]
    fn a_slipped_pose_is_reported_and_the_huber_fit_ignores_it() {
        let truth = truth();
        let mut set = synthetic_set(&truth, 40);
        // Encoder-level noise on every pose, and one pose whose coupling slipped: its joints
        // put the TCP 0.3 mm off the sphere (joint 1 turned by 0.3 mm over its lever).
        let mut state = 12345u64;
        let mut noise = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 4e-6
        };
        for pose in &mut set.poses {
            for q in pose.joints.iter_mut() {
                *q += noise();
            }
        }
        let slipped = set.poses[17].key;
        set.poses[17].joints[0] += 0.3 / 450.0;
        let start = truth.with_chain(MdhChain::iiwa7_nominal());
        let huber = fit(&start, &set, &FitOptions::default()).unwrap();
        assert_eq!(huber.outliers.len(), 1, "{:?}", huber.outliers);
        assert_eq!(huber.outliers[0].key, slipped);
        assert!(huber.outliers[0].sigmas > 6.0);
        let squared = fit(
            &start,
            &set,
            &FitOptions {
                loss: Loss::Squared,
                ..FitOptions::default()
            },
        )
        .unwrap();
        // The robust fit's model is the better one: compare the TCP over the poses' joints.
        let error = |fit: &Fit| {
            let model = fit.model(&truth);
            set.poses
                .iter()
                .map(|p| {
                    let predicted =
                        model.chain.flange(&p.joints) * nalgebra::Point3::from(model.tool);
                    let actual = truth.chain.flange(&p.joints) * nalgebra::Point3::from(truth.tool);
                    (predicted - actual).norm()
                })
                .fold(0.0, f64::max)
        };
        assert!(
            error(&huber) < 0.5 * error(&squared),
            "{} vs {}",
            error(&huber),
            error(&squared)
        );
    }

    #[test]
    fn noise_free_poses_recover_the_true_chain() {
        let truth = truth();
        let set = synthetic_set(&truth, 40);
        let start = truth.with_chain(MdhChain::iiwa7_nominal());
        let fit = fit(&start, &set, &FitOptions::default()).unwrap();
        let true_rows = truth.chain.rows().map(MdhRow::to_array);
        for (&c, &value) in fit.columns.iter().zip(&fit.values) {
            let expected = true_rows[c / 4][c % 4];
            assert!(
                (value - expected).abs() < 1e-6,
                "{}: {value} vs {expected}",
                parameter_name(c)
            );
        }
        assert!(fit.fitness < 1e-9 * fit.initial_fitness);
    }

    /// The gear-error and compliance columns' analytic derivatives, like the geometry's.
    #[test]
    fn the_jacobian_of_the_joint_corrections_matches_central_differences() {
        let truth = truth();
        let mut set = synthetic_set(&truth, 6);
        for (k, pose) in set.poses.iter_mut().enumerate() {
            pose.torque = JointVector::from_fn(|j, _| 20.0 * ((k + 3 * j) as f64).sin());
        }
        let start = truth.with_chain(MdhChain::iiwa7_nominal());
        let mut columns = FitOptions::default().with_tool().columns;
        columns.extend([COMPLIANCE_COLUMN + 1, COMPLIANCE_COLUMN + 3]);
        columns.extend((0..7).flat_map(|j| [GEAR_SINE_COLUMN + j, GEAR_COSINE_COLUMN + j]));
        let problem = Problem::new(&start, &set, &columns).unwrap();
        let mut x = problem.start_point();
        for i in 0..x.len() {
            x[i] = 1e-4 * ((i as f64) * 0.7).sin();
        }
        jacobian_matches_central_differences(&problem, &x);
    }

    /// Each pose's joints as gears with `error` report them: the reported angle r is the one
    /// whose correction is the true angle, r + e(r) = q.
    fn report_through_gears(set: &mut PoseSet, error: &JointCorrection) {
        for pose in &mut set.poses {
            let link = pose.joints;
            let mut reported = link;
            for _ in 0..6 {
                reported = link - (error.corrected(&reported, None) - reported);
            }
            pose.joints = reported;
        }
    }

    /// Joints reported through gears with an error once per output turn: the fit finds the
    /// error's coefficients, and the chain with them.
    #[test]
    fn a_gear_error_once_per_output_turn_is_recovered() {
        let truth = truth();
        let mut set = synthetic_set(&truth, 40);
        let mut error = JointCorrection::default();
        for j in 1..6 {
            error.gear_sine[j] = 8e-5 * (j as f64).cos();
            error.gear_cosine[j] = -6e-5 * (2.0 * j as f64).sin();
        }
        report_through_gears(&mut set, &error);
        let start = truth.with_chain(MdhChain::iiwa7_nominal());
        let mut options = FitOptions::default();
        options
            .columns
            .extend((1..6).flat_map(|j| [GEAR_SINE_COLUMN + j, GEAR_COSINE_COLUMN + j]));
        let fitted = fit(&start, &set, &options).unwrap();
        for j in 1..6 {
            for (found, expected) in [
                (fitted.correction.gear_sine[j], error.gear_sine[j]),
                (fitted.correction.gear_cosine[j], error.gear_cosine[j]),
            ] {
                assert!(
                    (found - expected).abs() < 1e-7,
                    "joint {}: {found} vs {expected}",
                    j + 1
                );
            }
        }
        assert!(fitted.fitness < 1e-9 * fitted.initial_fitness);
        // Without them, the same poses leave a residual no chain explains.
        let rigid = fit(&start, &set, &FitOptions::default()).unwrap();
        assert!(
            rigid.fitness > 1e3 * fitted.fitness,
            "{} vs {}",
            rigid.fitness,
            fitted.fitness
        );
    }

    /// Exact joints through gears whose once-per-turn error is as large as the prior says it
    /// may be: a fit that leaves the error out is moved by it, and its deviations say so.
    #[test]
    fn the_deviations_of_a_fit_without_the_gear_error_cover_what_it_moves() {
        let truth = truth();
        let mut set = synthetic_set(&truth, 40);
        let prior = Prior {
            length_mm: 0.5,
            offset_mm: 0.1,
            angle_rad: 0.03f64.to_radians(),
            compliance_rad_per_nm: 2e-5,
            gear_rad: 2.5e-5,
        };
        let mut error = JointCorrection::default();
        for j in 0..7 {
            error.gear_sine[j] = prior.gear_rad * (1.0 + j as f64).cos();
            error.gear_cosine[j] = prior.gear_rad * (2.0 + 3.0 * j as f64).sin();
        }
        report_through_gears(&mut set, &error);
        // Started at the truth, so every change is the error's doing.
        let options = FitOptions {
            prior: Some(prior),
            considered_gear_rad: prior.gear_rad,
            ..FitOptions::default()
        };
        let fitted = fit(&truth, &set, &options).unwrap();
        let deviations = fitted.std_devs.as_deref().unwrap();
        let rows = truth.chain.rows().map(MdhRow::to_array);
        let mut moved = 0;
        for ((&column, &value), &sigma) in fitted.columns.iter().zip(&fitted.values).zip(deviations)
        {
            let true_value = if column < MDH_PARAMETERS {
                rows[column / 4][column % 4]
            } else {
                truth.tool[column - TOOL_COLUMN]
            };
            let shift = (value - true_value).abs();
            if shift > 0.5 * sigma {
                moved += 1;
            }
            assert!(
                shift <= 2.0 * sigma,
                "{}: moved {shift:.3e}, sigma {sigma:.3e}",
                parameter_name(column)
            );
        }
        assert!(moved > 0, "the gear error moves the fit");
    }

    /// Each fitted parameter's distance from `truth`'s value in its reported deviations.
    fn shifts_in_sigmas(truth: &RobotModel, fitted: &Fit) -> Vec<(String, f64)> {
        let rows = truth.chain.rows().map(MdhRow::to_array);
        let deviations = fitted.std_devs.as_deref().unwrap();
        fitted
            .columns
            .iter()
            .zip(&fitted.values)
            .zip(deviations)
            .map(|((&column, &value), &sigma)| {
                let true_value = if column < MDH_PARAMETERS {
                    rows[column / 4][column % 4]
                } else {
                    truth.tool[column - TOOL_COLUMN]
                };
                (parameter_name(column), (value - true_value).abs() / sigma)
            })
            .collect()
    }

    /// The synthetic set read through gears with a slow wave-generator error (a ratio of 1.5)
    /// at the catalogue's amplitude, a phase of its own per joint; and that error.
    fn slow_wave_set(truth: &RobotModel) -> (PoseSet, WaveError) {
        let mut set = synthetic_set(truth, 40);
        let wave = WaveError {
            ratio: [1.5; JOINTS],
            amplitude_rad: crate::config::GEAR_WAVE_CATALOGUE_RAD,
        };
        for pose in &mut set.poses {
            let q = pose.joints;
            for j in 0..JOINTS {
                pose.joints[j] -=
                    wave.amplitude_rad[j] * (2.0 * wave.ratio[j] * q[j] + j as f64).sin();
            }
        }
        (set, wave)
    }

    /// Exact link angles reported through gears with an error twice per wave-generator turn,
    /// at the catalogue's amplitude: the deviations that consider it cover every shift it
    /// makes, where the plain ones do not. Over these poses every joint sweeps far, so the
    /// error is made slow (a ratio of 1.5, three periods a turn) to be as systematic over a
    /// sphere as a real ratio's is for the joints that hardly move there.
    #[test]
    fn the_deviations_that_consider_the_wave_generator_error_cover_what_it_moves() {
        let truth = truth();
        let (set, wave) = slow_wave_set(&truth);
        let worst = |fitted: &Fit| {
            shifts_in_sigmas(&truth, fitted)
                .into_iter()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap()
        };
        let plain = FitOptions {
            loss: Loss::Squared,
            ..FitOptions::default()
        };
        let uncovered = worst(&fit(&truth, &set, &plain).unwrap());
        let considered = FitOptions {
            considered_wave: Some(wave),
            ..plain
        };
        let covered = worst(&fit(&truth, &set, &considered).unwrap());
        assert!(
            uncovered.1 > 2.0,
            "plain deviations cover it: {uncovered:?}"
        );
        assert!(covered.1 <= 2.0, "{covered:?}");
    }

    /// The wave-generator error of the test above, estimated beside the parameters with the
    /// gears' ratio: the fitted chain's TCP lands three times closer to the true one over the
    /// workspace than the plain fit's, and the estimate explains the poses' scatter. With
    /// another ratio it explains little, and the plain fit is kept.
    #[test]
    fn estimating_the_wave_generator_error_keeps_it_out_of_the_geometry() {
        let truth = truth();
        let (set, wave) = slow_wave_set(&truth);
        let configurations = crate::calib::validate::validation_configurations(&truth, 100, 7);
        let error_rms = |fitted: &Fit| {
            let model = fitted.model(&truth);
            let sum: f64 = configurations
                .iter()
                .map(|q| (model.tcp_position(q) - truth.tcp_position(q)).norm_squared())
                .sum();
            (sum / configurations.len() as f64).sqrt()
        };
        let plain = FitOptions {
            loss: Loss::Squared,
            considered_wave: Some(wave),
            ..FitOptions::default()
        };
        let plain_fit = fit(&truth, &set, &plain).unwrap();
        assert_eq!(plain_fit.considered, None);
        let estimating = FitOptions {
            estimate_considered: Some(crate::config::WHITE_SCATTER_MM),
            ..plain.clone()
        };
        let estimated = fit(&truth, &set, &estimating).unwrap();
        let outcome = estimated.considered.unwrap();
        assert!(outcome.kept, "{outcome:?}");
        assert!(outcome.left_mm < 0.2 * outcome.plain_mm, "{outcome:?}");
        let (plain_error, estimated_error) = (error_rms(&plain_fit), error_rms(&estimated));
        assert!(
            estimated_error < 0.4 * plain_error,
            "plain {plain_error:.4} mm, estimated {estimated_error:.4} mm"
        );
        // The model's Eq. 11 counts the estimate: below the plain fit's.
        assert!(estimated.fitness < plain_fit.fitness);
        // The sphere distances are read with the estimate: they stay at Table 1's.
        assert!(estimated.distance_errors.iter().all(|e| e.abs() < 1e-3));
        // The model carries the estimated error at its cycles, and so does its file.
        assert!(estimated.correction.has_wave_error());
        assert!(estimated.correction.wave_cycles.iter().all(|&c| c == 3.0));
        // The estimated coefficients are the injected error's: `A sin(3 q + j)` is
        // `A cos j` times the sine and `A sin j` times the cosine.
        let (mut off, mut size) = (0.0, 0.0);
        for j in 0..JOINTS {
            let amplitude = wave.amplitude_rad[j];
            let (sine, cosine) = (amplitude * (j as f64).cos(), amplitude * (j as f64).sin());
            off += (estimated.correction.wave_sine[j] - sine).powi(2)
                + (estimated.correction.wave_cosine[j] - cosine).powi(2);
            size += sine * sine + cosine * cosine;
        }
        assert!(
            off.sqrt() < 0.5 * size.sqrt(),
            "off by {:.2e} rad of {:.2e}: {:?}",
            off.sqrt(),
            size.sqrt(),
            estimated.correction
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("estimated.toml");
        crate::calib::model_file::write(&path, &estimated, None).unwrap();
        let loaded = crate::config::CalibratedModel::load(&path).unwrap();
        assert_eq!(loaded.correction, Some(estimated.correction));
        let deviations = estimated.std_devs.as_deref().unwrap();
        assert!(deviations.iter().all(|d| d.is_finite() && *d > 0.0));

        let wrong = FitOptions {
            considered_wave: Some(WaveError {
                ratio: [40.0; JOINTS],
                ..wave
            }),
            ..estimating
        };
        let refused = fit(&truth, &set, &wrong).unwrap();
        let outcome = refused.considered.unwrap();
        assert!(!outcome.kept, "{outcome:?}");
        let unestimated = fit(
            &truth,
            &set,
            &FitOptions {
                estimate_considered: None,
                ..wrong
            },
        )
        .unwrap();
        assert_eq!(refused.values, unestimated.values);
    }

    /// Exact link angles reported through gears with the catalogue's soft zone, the joints
    /// carrying torques that cross it: a fit that leaves the zone out is moved by it beyond
    /// its plain deviations, and the deviations that consider the zone cover every shift.
    #[test]
    fn the_deviations_that_consider_the_soft_zone_cover_what_it_moves() {
        let truth = truth();
        let mut set = synthetic_set(&truth, 40);
        let zone = SoftZone {
            knee_nm: crate::config::SOFT_ZONE_CATALOGUE_TORQUE_NM,
            compliance_rad_per_nm: crate::config::SOFT_ZONE_CATALOGUE_RAD_PER_NM,
        };
        for pose in &mut set.poses {
            let q = pose.joints;
            for j in 0..JOINTS {
                // Torques that follow the posture, as the arm's weight's do: from well below
                // each knee to twice it, both signs.
                let torque = 2.0 * zone.knee_nm[j] * (q[1] + 0.5 * q[3] + 0.8 * j as f64).sin();
                pose.torque[j] = torque;
                // The link is the reading less the zone's extra twist.
                pose.joints[j] +=
                    zone.compliance_rad_per_nm[j] * torque.clamp(-zone.knee_nm[j], zone.knee_nm[j]);
            }
        }
        let shifts = |fitted: &Fit| shifts_in_sigmas(&truth, fitted);
        let plain = FitOptions {
            loss: Loss::Squared,
            ..FitOptions::default()
        };
        let uncovered = shifts(&fit(&truth, &set, &plain).unwrap());
        assert!(
            uncovered.iter().any(|(_, sigmas)| *sigmas > 2.0),
            "the zone moves some parameter beyond its plain deviations: {uncovered:?}"
        );
        let considered = FitOptions {
            considered_soft_zone: Some(zone),
            ..plain
        };
        for (name, sigmas) in shifts(&fit(&truth, &set, &considered).unwrap()) {
            assert!(sigmas <= 2.0, "{name}: moved {sigmas:.2} sigma");
        }
    }
}
