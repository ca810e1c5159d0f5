//! Poses chosen by what they teach the fit: a D-optimal design over the reachable grid.
//!
//! Most of a full sweep's 1875 poses repeat what their neighbours say. The fit's information
//! about its unknowns is the sum of each pose's `B_i^T B_i`, where `B_i` is the pose's
//! sensitivity (its TCP's change with the fitted parameters, and with its sphere's centre,
//! which the fit also places), on top of what is known before any pose: the prior (each
//! parameter within its manufacturing tolerance), the spheres' known distances (the plate), and
//! the configured centres and world rotation. The spheres take turns; each adds the candidate
//! that raises the log-determinant of that information the most (greedy D-optimality; a 3-row
//! block's gain is `log det(I + B_i P B_i^T)`, `P` the current inverse, recomputed whole after
//! each pick), never the same pose twice, until the count is reached. The chosen poses of each
//! sphere are then ordered for the robot: a nearest-neighbour tour in joint space from the
//! sweep's start, improved by 2-opt.
//!
//! The design is computed on the configured (nominal) model, at the joints the campaign's own
//! inverse kinematics gives each pose; the compliances are not in it (their sensitivity is the
//! joint torque, which the planner does not model), so it serves the geometry and the tool.
//! Measured on the simulated real cell (docs/PERFORMANCE.md, "Plans"), it has more information
//! than the grid's even spread of as many poses yet validates no better: that cell's errors
//! are mostly not noise, and a noise-optimal design favours the extreme poses where they are
//! largest. It is offered as `plan spheres --optimal`; the spread stays the default.
//!
//! [`factorial`] is the classical alternative, a design by balance rather than by information:
//! each axis's extremes and middle, all combinations or a regular fraction of them. Where the
//! errors are systematic, a balanced design averages them over the grid the way the full sweep
//! does: on the simulated real cell the whole factorial (241 poses, 12.6 minutes) calibrates as
//! well as the full grid, its two-thirds fraction (160 poses, 9 minutes) within 6% of it over
//! ten seeds (docs/PERFORMANCE.md, "Plans").
//!
//! [`Design::predicted_accuracy`] is what a plan is expected to validate at: the fit's
//! covariance propagated to configurations spread like Table 4, beside the cell's unmodelled
//! error, which no plan changes. Both are a plain fit's (the gears' errors left in the
//! residuals, `estimate_considered = false`): estimating them validates the simulated cell's
//! full grid at 0.142 mm where this predicts 0.33, an upper figure until the design models
//! the estimate.

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::CalibError;
use super::fit::Prior;
use crate::campaign::plan_file::SweepPlan;
use crate::campaign::sweep::{self, SweepPose};
use crate::config::Config;
use crate::model::jacobian::TOOL_COLUMN;
use crate::model::{JointVector, RobotModel};

/// The per-axis scatter of a recorded pose about its sphere's centre that the design assumes
/// [mm]: a real cell's (the simulated real cell's fits leave 40-50 um an axis). It only sets
/// how much a pose weighs against the prior.
pub const DATA_SIGMA_MM: f64 = 0.04;

/// The prior assumed when the configuration has none: weak (1 mm, 0.01 rad), only so that the
/// first poses have a well-posed information to add to.
const WEAK_PRIOR: Prior = Prior {
    length_mm: 1.0,
    offset_mm: 1.0,
    angle_rad: 0.01,
    compliance_rad_per_nm: 1e-4,
    gear_rad: 1e-3,
};

/// Weight of the plate's known distances against a pose's scatter: the plate is known to 4 um
/// where a pose scatters 40 um an axis.
const PLATE_WEIGHT: f64 = 10.0;

/// What is known of each sphere's centre before its poses [mm] (the configured cell, to its
/// teaching), and of the world's rotation [rad], in the units of a pose's scatter.
const CENTRE_SIGMA_MM: f64 = 10.0;
const ROTATION_SIGMA_RAD: f64 = 0.01;
/// A lever arm that turns the rotation's uncertainty into millimetres at the spheres [mm].
const ROTATION_LEVER_MM: f64 = 1000.0;

/// A reachable candidate pose: its sphere, its place in the grid, and the joints that take it.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    sphere: usize,
    pose: SweepPose,
    joints: JointVector,
}

/// Where a sphere's sweep starts, or why it cannot.
type Start = Result<JointVector, String>;

/// What the selection did.
#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    pub plan: SweepPlan,
    /// The fitted columns the design is for.
    pub columns: Vec<usize>,
    /// Reachable candidates per sphere.
    pub candidates: [usize; 3],
    /// The information the poses add on the parameters: the log-determinant of their
    /// covariance before (the prior's) over after [nats; each unit a factor e less volume].
    pub information: f64,
}

/// The reachable candidates of a cell, what each would tell the fit, and what is known before
/// any pose.
pub struct Design {
    candidates: Vec<Candidate>,
    blocks: Vec<DMatrix<f64>>,
    /// The information before any pose.
    prior: DMatrix<f64>,
    /// Where each sphere's sweep starts (coupled at its approach orientation, arm angle 0), or
    /// why it cannot.
    starts: [Start; 3],
    /// Fitted columns (the first unknowns; the centres and the rotation follow).
    columns: usize,
    /// The TCP's sensitivity to the fitted columns at the configurations a prediction averages
    /// over ([`PREDICTION_CONFIGURATIONS`] spread like Table 4), 3 x columns each.
    validation: Vec<DMatrix<f64>>,
}

/// The validation error no parameter of the fit explains [mm], which no plan changes: on the
/// simulated real cell, the full grid's validation mean (0.337 mm over seeds 1-5, 0.341 over
/// 6-10) less its parameters' share (0.14 mm), measured with the gears' errors left in the
/// residuals (`estimate_considered = false`; estimated, the full grid validates at 0.142, so
/// this is conservative for the default fit). A cell's own is measured once, by a full
/// campaign validated with a tracker (`plan spheres --unmodelled-error-mm`).
pub const UNMODELLED_ERROR_MM: f64 = 0.30;

/// Configurations a predicted accuracy averages over: as many as the dry-run's validation,
/// spread like Table 4, drawn with their own seed.
const PREDICTION_CONFIGURATIONS: usize = 125;
const PREDICTION_SEED: u64 = 1;

/// What a calibration from a plan is predicted to validate at, before the robot moves: at each
/// configuration the expected position error of the fitted model, `sqrt(u^2 + tr(J C J^T))`,
/// the unmodelled error `u` beside the fit's covariance `C` (poses scattering
/// [`DATA_SIGMA_MM`] an axis about their sphere) propagated through the configuration's
/// sensitivity `J`; averaged over the configurations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PredictedAccuracy {
    /// The predicted validation mean [mm].
    pub mean_mm: f64,
    /// The parameters' share alone: the mean of `sqrt(tr(J C J^T))` [mm].
    pub parameters_mm: f64,
    pub unmodelled_mm: f64,
}

impl Design {
    /// The design of `config`'s grid for fitting `columns`.
    pub fn new(config: &Config, columns: &[usize]) -> Result<Self, CalibError> {
        let model = config.robot_model();
        let (candidates, starts) = reachable_candidates(config, &model)?;
        let mut chassis = model.clone();
        chassis.base = crate::model::Pose::identity();
        let blocks = candidates
            .iter()
            .map(|c| sensitivity(&chassis, columns, c))
            .collect();
        let prior = config.calibration.prior.map_or(WEAK_PRIOR, |p| Prior {
            length_mm: p.length_mm,
            offset_mm: p.offset_mm,
            angle_rad: p.angle_rad,
            compliance_rad_per_nm: p.compliance_rad_per_nm,
            gear_rad: p.gear_rad,
        });
        let prior = prior_information(config, &chassis, columns, &prior, &candidates);
        if prior.clone().cholesky().is_none() {
            return Err(CalibError::Degenerate(
                "the prior information is not positive definite".into(),
            ));
        }
        let validation = super::validate::validation_configurations(
            &model,
            PREDICTION_CONFIGURATIONS,
            PREDICTION_SEED,
        )
        .iter()
        .map(|q| fitted_sensitivity(&chassis, columns, q))
        .collect();
        Ok(Self {
            candidates,
            blocks,
            prior,
            starts,
            columns: columns.len(),
            validation,
        })
    }

    /// Reachable candidates per sphere.
    pub fn candidates_per_sphere(&self) -> [usize; 3] {
        std::array::from_fn(|s| self.candidates.iter().filter(|c| c.sphere == s).count())
    }

    /// The information a plan's poses add (see [`Selection::information`]), each matched to
    /// the grid pose it is (a pose off the grid, or unreachable, adds nothing).
    pub fn information_of_plan(&self, plan: &SweepPlan) -> f64 {
        self.information(&self.information_matrix_of_plan(plan))
    }

    /// The validation a calibration from `plan`'s poses is predicted to reach (see
    /// [`PredictedAccuracy`]); `None` when the plan's information is singular.
    pub fn predicted_accuracy(
        &self,
        plan: &SweepPlan,
        unmodelled_mm: f64,
    ) -> Option<PredictedAccuracy> {
        let k = self.columns;
        let covariance = covariance(&self.information_matrix_of_plan(plan))?
            .view((0, 0), (k, k))
            .clone_owned()
            * DATA_SIGMA_MM.powi(2);
        let n = self.validation.len().max(1) as f64;
        let variances: Vec<f64> = self
            .validation
            .iter()
            .map(|j| (j * &covariance * j.transpose()).trace().max(0.0))
            .collect();
        Some(PredictedAccuracy {
            mean_mm: variances
                .iter()
                .map(|v| (unmodelled_mm.powi(2) + v).sqrt())
                .sum::<f64>()
                / n,
            parameters_mm: variances.iter().map(|v| v.sqrt()).sum::<f64>() / n,
            unmodelled_mm,
        })
    }

    /// The prior's information plus each of `plan`'s poses' that is a reachable grid pose.
    fn information_matrix_of_plan(&self, plan: &SweepPlan) -> DMatrix<f64> {
        let same = |a: &SweepPose, b: &SweepPose| {
            a.rotation
                .iter()
                .zip(&b.rotation)
                .all(|(x, y)| (x - y).abs() < 1e-9)
                && (a.arm_angle - b.arm_angle).abs() < 1e-9
        };
        let mut information = self.prior.clone();
        for (k, c) in self.candidates.iter().enumerate() {
            if plan.spheres[c.sphere]
                .iter()
                .any(|pose| same(pose, &c.pose))
            {
                information += self.blocks[k].transpose() * &self.blocks[k];
            }
        }
        information
    }

    /// What `information` tells of the parameters beyond the prior: the log-determinant of
    /// their covariance (the centres and the rotation marginalised out) before over after.
    fn information(&self, information: &DMatrix<f64>) -> f64 {
        let k = self.columns;
        let log_det_covariance = |m: &DMatrix<f64>| {
            covariance(m).map_or(f64::NAN, |c| {
                c.view((0, 0), (k, k))
                    .clone_owned()
                    .cholesky()
                    .map_or(f64::NAN, |l| {
                        2.0 * l.l().diagonal().iter().map(|d| d.ln()).sum::<f64>()
                    })
            })
        };
        log_det_covariance(&self.prior) - log_det_covariance(information)
    }
}

/// The inverse of an information matrix (symmetric positive definite), by Cholesky.
fn covariance(information: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    information.clone().cholesky().map(|c| c.inverse())
}

/// The columns the design serves: ours, as `config` configures it, without the compliances
/// (see the module doc).
pub fn design_columns(config: &Config) -> Result<Vec<usize>, CalibError> {
    let method = super::method::Method::ours(&config.calibration);
    let set = super::ideal_sweep(config, &config.robot_model(), Some(27))?;
    Ok(method.unknowns(config, &set)?.columns)
}

/// Chooses `count` poses (at least `minimum_per_sphere` on each sphere) of `config`'s grid for
/// fitting `columns`, ordered for the robot.
pub fn select(
    config: &Config,
    columns: &[usize],
    count: usize,
    minimum_per_sphere: usize,
) -> Result<Selection, CalibError> {
    let design = Design::new(config, columns)?;
    let (candidates, blocks) = (&design.candidates, &design.blocks);
    let per_sphere = design.candidates_per_sphere();
    if let Some(s) = (0..3).find(|&s| per_sphere[s] < minimum_per_sphere) {
        return Err(CalibError::Data(format!(
            "sphere {} has {} reachable poses on the grid, fewer than the {minimum_per_sphere} a sphere the fit needs",
            s + 1,
            per_sphere[s]
        )));
    }
    let count = count.min(candidates.len()).max(3 * minimum_per_sphere);
    let mut information = design.prior.clone();
    let mut inverse = covariance(&information)
        .ok_or_else(|| CalibError::Degenerate("the prior information is singular".into()))?;
    let mut chosen = vec![false; candidates.len()];
    let mut taken = [0usize; 3];
    let best = |inverse: &DMatrix<f64>, chosen: &[bool], sphere: usize| {
        let mut best: Option<(f64, usize)> = None;
        for (k, b) in blocks.iter().enumerate() {
            if chosen[k] || candidates[k].sphere != sphere {
                continue;
            }
            let gain = (b * inverse * b.transpose() + DMatrix::identity(3, 3))
                .determinant()
                .ln();
            if best.is_none_or(|(g, _)| gain > g) {
                best = Some((gain, k));
            }
        }
        best.map(|(_, k)| k)
    };
    // Round the spheres, each taking its best candidate in turn: the fit places every sphere's
    // centre from its own poses, and a design left to itself spends most poses on one sphere
    // (71 of 81 on sphere 1 of the paper's cell), which validated worse still.
    while taken.iter().sum::<usize>() < count {
        let Some(sphere) = (0..3)
            .filter(|&s| taken[s] < per_sphere[s])
            .min_by_key(|&s| taken[s])
        else {
            break;
        };
        let Some(k) = best(&inverse, &chosen, sphere) else {
            break;
        };
        // The information grows by the pose's block; its inverse is recomputed whole (35 by 35:
        // microseconds), which stays exact where rank updates of the inverse drift.
        information += blocks[k].transpose() * &blocks[k];
        let Some(next) = covariance(&information) else {
            break;
        };
        inverse = next;
        chosen[k] = true;
        taken[sphere] += 1;
    }
    let spheres = toured(candidates, &design.starts, |k| chosen[k])?;
    Ok(Selection {
        plan: SweepPlan {
            origin: format!("a D-optimal selection of {count} poses from the grid"),
            spheres,
            record_hold_s: None,
        },
        columns: columns.to_vec(),
        candidates: per_sphere,
        information: design.information(&information),
    })
}

/// Which poses of the three-level factorial of the grid a [`factorial`] plan keeps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fraction {
    /// All of them: 3^4 = 81 a sphere.
    Whole,
    /// Two of the three blocks of a 3^(4-1) design: 54 a sphere.
    TwoThirds,
    /// One block: 27 a sphere.
    Third,
}

/// A plan of each axis's first, middle and last value (every value of an axis with fewer than
/// three), all their combinations or a regular fraction of them, on every sphere; the poses
/// the robot cannot reach left out, the rest ordered for the robot as [`select`]'s are.
///
/// The fraction keeps the combinations whose levels (-1, 0, +1 an axis) sum to one of its
/// residues modulo 3: each block of a 3^(4-1) design sees every pair of two axes' levels
/// equally often, so a fraction stays balanced over the grid the way the full factorial is.
pub fn factorial(config: &Config, fraction: Fraction) -> Result<SweepPlan, CalibError> {
    // Each axis's value -> its level, for the values the factorial keeps.
    let level = |values: &[f64], value: f64| -> Option<i64> {
        let n = values.len();
        let position = values.iter().position(|&v| v == value)?;
        if n < 3 {
            return Some(position as i64);
        }
        match position {
            0 => Some(-1),
            p if p == n - 1 => Some(1),
            p if p == (n - 1) / 2 => Some(0),
            _ => None,
        }
    };
    let residues: &[i64] = match fraction {
        Fraction::Whole => &[0, 1, 2],
        Fraction::TwoThirds => &[0, 1],
        Fraction::Third => &[0],
    };
    let axes = config.process.sweep.axes();
    let keep = |pose: &SweepPose| {
        let [x, y, z] = pose.rotation;
        let levels: Option<Vec<i64>> = axes
            .iter()
            .zip([x, y, z, pose.arm_angle])
            .map(|(values, value)| level(values, value))
            .collect();
        levels.is_some_and(|l| residues.contains(&l.iter().sum::<i64>().rem_euclid(3)))
    };
    let model = config.robot_model();
    let (candidates, starts) = reachable_candidates(config, &model)?;
    let spheres = toured(&candidates, &starts, |k| keep(&candidates[k].pose))?;
    Ok(SweepPlan {
        origin: format!("a three-level factorial of the grid ({fraction:?})"),
        spheres,
        record_hold_s: None,
    })
}

/// The candidates `chosen` (by their place in `candidates`), each sphere's ordered for the
/// robot from its start ([`tour`]) and indexed in that order.
fn toured(
    candidates: &[Candidate],
    starts: &[Start; 3],
    chosen: impl Fn(usize) -> bool,
) -> Result<[Vec<SweepPose>; 3], CalibError> {
    let mut spheres: [Vec<SweepPose>; 3] = Default::default();
    for (s, list) in spheres.iter_mut().enumerate() {
        let picked: Vec<&Candidate> = candidates
            .iter()
            .enumerate()
            .filter(|&(k, c)| c.sphere == s && chosen(k))
            .map(|(_, c)| c)
            .collect();
        let start = match (&starts[s], picked.is_empty()) {
            (_, true) => None,
            (Ok(q), false) => Some(*q),
            (Err(why), false) => return Err(CalibError::Data(why.clone())),
        };
        *list = tour(&picked, start.as_ref())
            .into_iter()
            .enumerate()
            .map(|(index, k)| SweepPose {
                index,
                ..picked[k].pose
            })
            .collect();
    }
    Ok(spheres)
}

/// Every pose of the configured grid the robot can reach, on each sphere, with its joints; and
/// where each sphere's sweep starts (coupled at its approach orientation, arm angle 0: the
/// campaign's [`sweep::SweepPoint::COUPLED`]), or why it cannot.
fn reachable_candidates(
    config: &Config,
    model: &RobotModel,
) -> Result<(Vec<Candidate>, [Start; 3]), CalibError> {
    let (_, arm_config) = model
        .arm_angle(&config.process.home_joints)
        .map_err(|e| CalibError::Data(format!("the home posture has no arm angle: {e}")))?;
    let grid = sweep::ordered(&config.process.sweep, None);
    let mut candidates = Vec::new();
    // Each sphere's is set below (the cell has three).
    let mut starts: [Start; 3] = std::array::from_fn(|_| Err(String::new()));
    for (sphere, centre) in config.cell.sphere_centres.iter().enumerate() {
        let (approach, reach) = sweep::plan_sphere(
            model,
            centre,
            config.process.approach_height_mm,
            &grid,
            &grid,
            arm_config,
        );
        candidates.extend(reach.into_iter().filter_map(|(pose, reach)| {
            reach.ok().map(|joints| Candidate {
                sphere,
                pose,
                joints,
            })
        }));
        let coupled = crate::model::Pose::from_parts((*centre).into(), approach);
        starts[sphere] = model
            .inverse(&coupled, 0.0, arm_config)
            .map_err(|e| format!("sphere {}'s coupled start: {e}", sphere + 1));
    }
    Ok((candidates, starts))
}

/// Number of unknowns beyond the fitted columns: three centres.
const CENTRES: usize = 9;

/// A candidate's 3-row sensitivity: its TCP (base frame) against the columns, and against
/// its sphere's centre (the residual is TCP minus centre).
fn sensitivity(chassis: &RobotModel, columns: &[usize], candidate: &Candidate) -> DMatrix<f64> {
    let k = columns.len();
    let mut block = DMatrix::zeros(3, k + CENTRES + 3);
    block
        .view_mut((0, 0), (3, k))
        .copy_from(&fitted_sensitivity(chassis, columns, &candidate.joints));
    for r in 0..3 {
        block[(r, k + 3 * candidate.sphere + r)] = -1.0;
    }
    block
}

/// The TCP's sensitivity at `q` to the fitted `columns` (3 x columns): the geometry's and the
/// tool's; the compliances and gear errors, whose sensitivity is a torque or an angle the
/// planner does not model, have none here.
fn fitted_sensitivity(chassis: &RobotModel, columns: &[usize], q: &JointVector) -> DMatrix<f64> {
    let full = chassis.parameter_jacobian(q);
    DMatrix::from_fn(3, columns.len(), |r, c| {
        if columns[c] < TOOL_COLUMN + 3 {
            full[(r, columns[c])]
        } else {
            0.0
        }
    })
}

/// The information before any pose: the prior on the columns, the plate's three distances
/// (which tie the centres together up to the world's rotation, itself an unknown), and what
/// the configuration says of the centres and the rotation.
fn prior_information(
    config: &Config,
    chassis: &RobotModel,
    columns: &[usize],
    prior: &Prior,
    candidates: &[Candidate],
) -> DMatrix<f64> {
    let k = columns.len();
    let n = k + CENTRES + 3;
    let mut information = DMatrix::zeros(n, n);
    for (c, &column) in columns.iter().enumerate() {
        information[(c, c)] = (DATA_SIGMA_MM / prior.sigma(column)).powi(2);
    }
    for d in k..k + CENTRES {
        information[(d, d)] = (DATA_SIGMA_MM / CENTRE_SIGMA_MM).powi(2);
    }
    for d in k + CENTRES..n {
        information[(d, d)] = (DATA_SIGMA_MM / (ROTATION_SIGMA_RAD * ROTATION_LEVER_MM)).powi(2);
    }
    // The centres in the base frame, as the nominal model places them (any candidate's TCP).
    let mut centres = [Vector3::zeros(); 3];
    for (s, centre) in centres.iter_mut().enumerate() {
        if let Some(c) = candidates.iter().find(|c| c.sphere == s) {
            *centre = chassis.tcp(&c.joints).translation.vector;
        }
    }
    let rotation = *config.robot_model().base.rotation.matrix();
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        // d/dc of R (c_a - c_b), and d/dw of exp(w) R (c_a - c_b) = -[R u]x.
        let mut rows = DMatrix::zeros(3, n);
        rows.view_mut((0, k + 3 * a), (3, 3)).copy_from(&rotation);
        rows.view_mut((0, k + 3 * b), (3, 3))
            .copy_from(&(-rotation));
        let turned: Vector3<f64> = rotation * (centres[a] - centres[b]);
        let cross: Matrix3<f64> = -turned.cross_matrix();
        rows.view_mut((0, k + CENTRES), (3, 3)).copy_from(&cross);
        information += rows.transpose() * rows * PLATE_WEIGHT.powi(2);
    }
    information
}

/// An order of `picked` for the robot: nearest neighbour from `start` (the largest joint
/// change as the distance), then 2-opt until no swap of a stretch shortens the tour.
///
/// In joint space rather than by the turn that times a coupled move: a tour by turn was
/// shorter on paper (309 s predicted for 81 poses against 320 s) but put far-apart joint
/// configurations next to each other, and 5 of 81 moves ended on another arm-angle branch
/// (faults, retried: 409 s on the robot's clock against 322 s).
fn tour(picked: &[&Candidate], start: Option<&JointVector>) -> Vec<usize> {
    let n = picked.len();
    if n == 0 {
        return Vec::new();
    }
    let distance = |a: &JointVector, b: &JointVector| (a - b).amax();
    let mut order = Vec::with_capacity(n);
    let mut left: Vec<usize> = (0..n).collect();
    let mut at = start.copied().unwrap_or(picked[0].joints);
    while !left.is_empty() {
        let (position, _) = left
            .iter()
            .enumerate()
            .map(|(p, &k)| (p, distance(&at, &picked[k].joints)))
            .fold((0, f64::INFINITY), |best, next| {
                if next.1 < best.1 { next } else { best }
            });
        let k = left.swap_remove(position);
        at = picked[k].joints;
        order.push(k);
    }
    let origin = start.copied().unwrap_or(picked[order[0]].joints);
    let point = |order: &[usize], i: usize| -> JointVector {
        if i == 0 {
            origin
        } else {
            picked[order[i - 1]].joints
        }
    };
    // 2-opt on the open path from the start: reversing order[i..=j] replaces the legs into i
    // and out of j.
    let mut improved = true;
    let mut rounds = 0;
    while improved && rounds < 50 {
        improved = false;
        rounds += 1;
        for i in 0..n {
            for j in i + 1..n {
                let before = point(&order, i);
                let first = picked[order[i]].joints;
                let last = picked[order[j]].joints;
                let old = distance(&before, &first)
                    + if j + 1 < n {
                        distance(&last, &picked[order[j + 1]].joints)
                    } else {
                        0.0
                    };
                let new = distance(&before, &last)
                    + if j + 1 < n {
                        distance(&first, &picked[order[j + 1]].joints)
                    } else {
                        0.0
                    };
                if new < old - 1e-12 {
                    order[i..=j].reverse();
                    improved = true;
                }
            }
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_selection_takes_distinct_reachable_poses_evenly_and_beats_a_spread_of_as_many() {
        let config = Config::paper_default().unwrap();
        let columns = design_columns(&config).unwrap();
        let chosen = select(&config, &columns, 45, 5).unwrap();
        assert_eq!(chosen.plan.spheres.each_ref().map(Vec::len), [15; 3]);
        assert_eq!(
            chosen,
            select(&config, &columns, 45, 5).unwrap(),
            "deterministic"
        );
        let design = Design::new(&config, &columns).unwrap();
        for (s, poses) in chosen.plan.spheres.iter().enumerate() {
            for (k, pose) in poses.iter().enumerate() {
                assert_eq!(pose.index, k, "indexed in the plan's order");
                assert!(
                    design.candidates.iter().any(|c| c.sphere == s
                        && c.pose.rotation == pose.rotation
                        && c.pose.arm_angle == pose.arm_angle),
                    "a reachable grid pose: {pose:?}"
                );
                assert!(
                    !poses[..k]
                        .iter()
                        .any(|p| p.rotation == pose.rotation && p.arm_angle == pose.arm_angle),
                    "taken twice: {pose:?}"
                );
            }
        }
        // What it maximises: more than the grid's even spread of as many poses, less than the
        // whole grid.
        let spread =
            design.information_of_plan(&SweepPlan::from_grid(&config.process.sweep, Some(15)));
        let whole = design.information_of_plan(&SweepPlan::from_grid(&config.process.sweep, None));
        assert!((chosen.information - design.information_of_plan(&chosen.plan)).abs() < 1e-6);
        assert!(
            spread < chosen.information && chosen.information < whole,
            "spread {spread}, chosen {}, whole {whole}",
            chosen.information
        );
    }

    /// The levels (-1, 0, +1) of a factorial plan's pose on the paper's grid (+-20, 0 deg).
    fn levels(pose: &SweepPose) -> [i64; 4] {
        let [x, y, z] = pose.rotation;
        [x, y, z, pose.arm_angle].map(|v| (v.to_degrees() / 20.0).round() as i64)
    }

    #[test]
    fn a_factorial_plan_takes_each_axis_extremes_and_middle_balanced_and_reachable() {
        let config = Config::paper_default().unwrap();
        let design = Design::new(&config, &design_columns(&config).unwrap()).unwrap();
        let whole = factorial(&config, Fraction::Whole).unwrap();
        let two_thirds = factorial(&config, Fraction::TwoThirds).unwrap();
        let third = factorial(&config, Fraction::Third).unwrap();
        // Sphere 2 cannot reach two of the 81 (joint 5 beyond its limit).
        assert_eq!(whole.spheres.each_ref().map(Vec::len), [81, 79, 81]);
        assert_eq!(third.spheres[0].len(), 27);
        assert_eq!(two_thirds.spheres[0].len(), 54);
        for plan in [&whole, &two_thirds, &third] {
            for (s, poses) in plan.spheres.iter().enumerate() {
                let mut seen = std::collections::HashSet::new();
                for (k, pose) in poses.iter().enumerate() {
                    assert_eq!(pose.index, k, "indexed in the plan's order");
                    let l = levels(pose);
                    assert!(
                        [
                            pose.rotation[0],
                            pose.rotation[1],
                            pose.rotation[2],
                            pose.arm_angle
                        ]
                        .iter()
                        .all(|v| [-20.0_f64, 0.0, 20.0]
                            .iter()
                            .any(|d| (v.to_degrees() - d).abs() < 1e-9)),
                        "an extreme or the middle of each axis: {pose:?}"
                    );
                    assert!(seen.insert(l), "taken twice: {pose:?}");
                    assert!(
                        design.candidates.iter().any(|c| c.sphere == s
                            && c.pose.rotation == pose.rotation
                            && c.pose.arm_angle == pose.arm_angle),
                        "a reachable grid pose: {pose:?}"
                    );
                }
            }
        }
        // The third is the 3^(4-1) block whose levels sum to 0 modulo 3: each pair of axes sees
        // each of its 9 level pairs 3 times; the two-thirds add the block of residue 1.
        for pose in &third.spheres[0] {
            assert_eq!(levels(pose).iter().sum::<i64>().rem_euclid(3), 0);
        }
        for a in 0..4 {
            for b in a + 1..4 {
                let mut count = std::collections::HashMap::new();
                for pose in &third.spheres[0] {
                    let l = levels(pose);
                    *count.entry((l[a], l[b])).or_insert(0) += 1;
                }
                assert_eq!(count.len(), 9, "axes {a}, {b}");
                assert!(count.values().all(|&n| n == 3), "axes {a}, {b}: {count:?}");
            }
        }
        assert!(
            two_thirds.spheres[0]
                .iter()
                .all(|p| levels(p).iter().sum::<i64>().rem_euclid(3) != 2)
        );
    }

    #[test]
    fn the_predicted_accuracy_falls_with_the_poses_towards_the_unmodelled_error() {
        let config = Config::paper_default().unwrap();
        let design = Design::new(&config, &design_columns(&config).unwrap()).unwrap();
        let grid = &config.process.sweep;
        let predict =
            |plan: &SweepPlan, unmodelled| design.predicted_accuracy(plan, unmodelled).unwrap();
        let ten = predict(&SweepPlan::from_grid(grid, Some(10)), UNMODELLED_ERROR_MM);
        let factorial = predict(&factorial(&config, Fraction::Whole).unwrap(), 0.3);
        let whole = predict(&SweepPlan::from_grid(grid, None), UNMODELLED_ERROR_MM);
        assert_eq!(ten.unmodelled_mm, UNMODELLED_ERROR_MM);
        // The parameters' share at the design's scatter of 40 um a pose: measured on the
        // simulated real cell, 10 a sphere validated at 0.665 mm, the whole grid at 0.337.
        assert!((0.4..0.8).contains(&ten.parameters_mm), "{ten:?}");
        assert!((0.05..0.25).contains(&whole.parameters_mm), "{whole:?}");
        assert!(ten.parameters_mm > factorial.parameters_mm);
        assert!(factorial.parameters_mm > whole.parameters_mm);
        for p in [ten, factorial, whole] {
            // Each configuration's error is the unmodelled and the parameters' in quadrature.
            assert!(
                p.mean_mm >= p.unmodelled_mm && p.mean_mm >= p.parameters_mm,
                "{p:?}"
            );
            assert!(p.mean_mm <= p.unmodelled_mm + p.parameters_mm, "{p:?}");
        }
        // Without an unmodelled error the prediction is the parameters' share alone.
        let bare = predict(&SweepPlan::from_grid(grid, None), 0.0);
        assert!((bare.mean_mm - bare.parameters_mm).abs() < 1e-12);
        assert!((bare.parameters_mm - whole.parameters_mm).abs() < 1e-12);
    }

    #[test]
    fn the_tour_is_no_longer_than_the_grid_order_and_visits_each_pose_once() {
        let config = Config::paper_default().unwrap();
        let model = config.robot_model();
        let (candidates, starts) = reachable_candidates(&config, &model).unwrap();
        // Every 40th of sphere 2's candidates: far apart, as a selection's are.
        let picked: Vec<&Candidate> = candidates
            .iter()
            .filter(|c| c.sphere == 1)
            .step_by(40)
            .collect();
        let start = starts[1].clone().unwrap();
        let order = tour(&picked, Some(&start));
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..picked.len()).collect::<Vec<_>>());
        let length = |order: &[usize]| {
            let mut at = start;
            let mut sum = 0.0;
            for &k in order {
                sum += (picked[k].joints - at).amax();
                at = picked[k].joints;
            }
            sum
        };
        let listed: Vec<usize> = (0..picked.len()).collect();
        assert!(
            length(&order) <= length(&listed),
            "{} against {}",
            length(&order),
            length(&listed)
        );
    }
}
