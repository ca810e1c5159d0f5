//! Which kinematic parameters a pose set can identify, and how well.
//!
//! [`redundant_parameters`] is the paper's Algorithm 1, step for step: stack the TCP-position
//! Jacobian in the candidate parameters over a set of configurations, and while its rank is below
//! its column count, remove the column whose removal keeps the rank and lowers the condition
//! number most. [`observability`] reports any stacked Jacobian: singular values, rank, condition
//! number, the column-pivoted QR order (weakest columns last), and the observability indices
//! O1-O5 of the calibration literature, so two pose sets can be compared before a campaign is run.

use nalgebra::{DMatrix, DVector};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};

use super::CalibError;
use crate::model::jacobian::{MDH_PARAMETERS, mdh_column, parameter_name};
use crate::model::{JointVector, RobotModel};

/// The paper's candidate set: the 28 MDH parameters less joint 1's four (`alpha0`, `a0`,
/// `theta1`, `d1`), which the world frame absorbs.
pub fn paper_candidates() -> Vec<usize> {
    (mdh_column(1, 0)..MDH_PARAMETERS).collect()
}

/// The paper's Table 2: the candidates less `d6`, `a6` and `theta7` (21 parameters).
pub fn paper_parameters() -> Vec<usize> {
    let redundant = [mdh_column(5, 3), mdh_column(6, 1), mdh_column(6, 2)];
    paper_candidates()
        .into_iter()
        .filter(|c| !redundant.contains(c))
        .collect()
}

/// `count` joint vectors spread uniformly over the joint space by a Halton sequence (bases 2, 3,
/// 5, ..., 17; the first point, all zeros, skipped): the paper's "29 uniformly-distributed joint
/// configurations", deterministic, so Algorithm 1's answer does not depend on a draw.
///
/// It can: with the TCP at the flange, `alpha6` moves it exactly as `d6` does (126 mm times as
/// much) and `theta6` exactly as `a6` does, so one of each pair must go and which one keeps the
/// better condition depends on the configurations. On this set Algorithm 1 removes `d6`, `a6`
/// and `theta7`, as the paper found; on random draws the rank is always 21 and `theta7` always
/// goes, but either member of each pair may (tests/calib.rs counts them).
pub fn halton_configurations(model: &RobotModel, count: usize) -> Vec<JointVector> {
    const BASES: [u32; 7] = [2, 3, 5, 7, 11, 13, 17];
    let radical_inverse = |mut index: u32, base: u32| {
        let (mut fraction, mut value) = (1.0, 0.0);
        while index > 0 {
            fraction /= f64::from(base);
            value += fraction * f64::from(index % base);
            index /= base;
        }
        value
    };
    (1..=count as u32)
        .map(|k| {
            JointVector::from_fn(|j, _| {
                model.limits.position[j] * (2.0 * radical_inverse(k, BASES[j]) - 1.0)
            })
        })
        .collect()
}

/// `count` joint vectors drawn uniformly inside the joint limits, from `seed`.
pub fn uniform_configurations(model: &RobotModel, count: usize, seed: u64) -> Vec<JointVector> {
    let mut rng = SmallRng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            JointVector::from_fn(|j, _| {
                let limit = model.limits.position[j];
                rng.random_range(-limit..=limit)
            })
        })
        .collect()
}

/// The TCP-position Jacobian in `columns` (see [`crate::model::jacobian`]), stacked over
/// `configurations`: three rows per configuration.
pub fn stacked_jacobian(
    model: &RobotModel,
    configurations: &[JointVector],
    columns: &[usize],
) -> DMatrix<f64> {
    let mut stacked = DMatrix::zeros(3 * configurations.len(), columns.len());
    for (k, q) in configurations.iter().enumerate() {
        let jacobian = model.parameter_jacobian(q);
        for (c, &column) in columns.iter().enumerate() {
            for r in 0..3 {
                stacked[(3 * k + r, c)] = jacobian[(r, column)];
            }
        }
    }
    stacked
}

/// Rank as NumPy's `matrix_rank` defines it (the paper's tool): singular values above
/// `max(s) * max(m, n) * eps` count. The condition number is `s_max / s_r`, `s_r` the smallest
/// singular value that counts: NumPy's `cond` (`s_max / s_min`) for a full-rank matrix, and for
/// a rank-deficient one the condition of its rank-`r` part. (NumPy's value there divides by a
/// rounding-level singular value, or by zero, so comparing two of them compares noise; the
/// greedy step of Algorithm 1 needs a comparison that means something.)
pub fn rank_and_condition(matrix: &DMatrix<f64>) -> (usize, f64) {
    let singular = matrix.singular_values();
    rank_and_condition_of(&singular, matrix.nrows().max(matrix.ncols()))
}

fn rank_and_condition_of(singular: &DVector<f64>, size: usize) -> (usize, f64) {
    if singular.is_empty() {
        return (0, f64::INFINITY);
    }
    let largest = singular.max();
    let tolerance = largest * size as f64 * f64::EPSILON;
    let rank = singular.iter().filter(|&&s| s > tolerance).count();
    let smallest_counted = singular
        .iter()
        .copied()
        .filter(|&s| s > tolerance)
        .fold(f64::INFINITY, f64::min);
    let condition = if rank > 0 {
        largest / smallest_counted
    } else {
        f64::INFINITY
    };
    (rank, condition)
}

/// The result of Algorithm 1.
#[derive(Clone, Debug)]
pub struct Identifiability {
    /// Rank of the stacked Jacobian in the candidate columns.
    pub rank: usize,
    /// Condition number of the candidate columns' Jacobian.
    pub initial_condition: f64,
    /// Columns removed, in the order Algorithm 1 removed them.
    pub redundant: Vec<usize>,
    /// The columns kept: as many as the rank.
    pub identifiable: Vec<usize>,
    /// Condition number of the kept columns' Jacobian.
    pub condition: f64,
}

impl Identifiability {
    pub fn redundant_names(&self) -> Vec<String> {
        self.redundant.iter().map(|&c| parameter_name(c)).collect()
    }
}

/// Algorithm 1 on the Jacobian stacked over `configurations` in the `candidates` columns.
///
/// Errors when no removal keeps the rank (which cannot happen for a rank below the column
/// count unless the matrix is all zeros) or when the configurations are fewer than needed for
/// an overdetermined system.
pub fn redundant_parameters(
    model: &RobotModel,
    configurations: &[JointVector],
    candidates: &[usize],
) -> Result<Identifiability, CalibError> {
    if 3 * configurations.len() < candidates.len() {
        return Err(CalibError::Degenerate(format!(
            "{} configurations give {} equations for {} parameters: at least {} configurations are needed",
            configurations.len(),
            3 * configurations.len(),
            candidates.len(),
            candidates.len().div_ceil(3)
        )));
    }
    let full = stacked_jacobian(model, configurations, candidates);
    let (rank, initial_condition) = rank_and_condition(&full);
    let mut kept: Vec<usize> = (0..candidates.len()).collect();
    let mut condition = initial_condition;
    let mut redundant = Vec::new();
    while rank < kept.len() {
        let mut best: Option<(usize, f64)> = None;
        for position in 0..kept.len() {
            let trial: Vec<usize> = kept
                .iter()
                .enumerate()
                .filter(|&(p, _)| p != position)
                .map(|(_, &c)| c)
                .collect();
            let (trial_rank, trial_condition) = rank_and_condition(&full.select_columns(&trial));
            if trial_rank == rank && best.is_none_or(|(_, c)| trial_condition < c) {
                best = Some((position, trial_condition));
            }
        }
        let Some((position, trial_condition)) = best else {
            return Err(CalibError::Degenerate(format!(
                "Algorithm 1 found no column whose removal keeps rank {rank} (condition number {condition:.3e})"
            )));
        };
        redundant.push(candidates[kept.remove(position)]);
        condition = trial_condition;
    }
    Ok(Identifiability {
        rank,
        initial_condition,
        redundant,
        identifiable: kept.iter().map(|&p| candidates[p]).collect(),
        condition,
    })
}

/// Rank-revealing facts about a stacked Jacobian and the observability indices O1-O5.
#[derive(Clone, Debug)]
pub struct Observability {
    /// Number of configurations (three rows each).
    pub configurations: usize,
    pub columns: Vec<usize>,
    /// Singular values, largest first.
    pub singular_values: Vec<f64>,
    pub rank: usize,
    pub condition: f64,
    /// Columns in the order column-pivoted QR picks them: the best-determined first, so the
    /// last ones are the weakest (or dependent) directions.
    pub pivot_order: Vec<usize>,
    /// `|R_kk|` of the pivoted QR, in the pivot order.
    pub pivot_magnitudes: Vec<f64>,
    /// Borm & Menq: `(s_1 ... s_n)^(1/n) / sqrt(configurations)`.
    pub o1: f64,
    /// Driels & Pathre: `s_min / s_max` (the inverse condition number).
    pub o2: f64,
    /// Nahvi & Hollerbach: `s_min`.
    pub o3: f64,
    /// Nahvi & Hollerbach, noise amplification: `s_min^2 / s_max`.
    pub o4: f64,
    /// Sun & Hollerbach: `1 / sum(1 / s_i)`.
    pub o5: f64,
}

/// [`Observability`] of the Jacobian stacked over `configurations` in `columns`.
pub fn observability(
    model: &RobotModel,
    configurations: &[JointVector],
    columns: &[usize],
) -> Result<Observability, CalibError> {
    if configurations.is_empty() || columns.is_empty() {
        return Err(CalibError::Degenerate(
            "an observability report needs at least one configuration and one parameter".into(),
        ));
    }
    let jacobian = stacked_jacobian(model, configurations, columns);
    Ok(observability_of(&jacobian, configurations.len(), columns))
}

/// [`Observability`] of any Jacobian whose columns are `columns` (three rows per configuration
/// or not: `configurations` only scales O1).
pub fn observability_of(
    jacobian: &DMatrix<f64>,
    configurations: usize,
    columns: &[usize],
) -> Observability {
    let mut singular: Vec<f64> = jacobian.singular_values().iter().copied().collect();
    singular.sort_by(|a, b| b.total_cmp(a));
    let (rank, condition) = rank_and_condition_of(
        &DVector::from_vec(singular.clone()),
        jacobian.nrows().max(jacobian.ncols()),
    );
    let n = singular.len() as f64;
    let largest = singular.first().copied().unwrap_or(0.0);
    let smallest = singular.last().copied().unwrap_or(0.0);
    let log_mean = singular.iter().map(|s| s.ln()).sum::<f64>() / n;
    let inverse_sum: f64 = singular.iter().map(|s| 1.0 / s).sum();

    let qr = jacobian.clone().col_piv_qr();
    let mut order = DMatrix::from_fn(1, columns.len(), |_, c| c as f64);
    qr.p().permute_columns(&mut order);
    let r = qr.r();
    let pivot_order: Vec<usize> = order.iter().map(|&c| columns[c as usize]).collect();
    let pivot_magnitudes = (0..columns.len().min(r.nrows()))
        .map(|k| r[(k, k)].abs())
        .collect();
    Observability {
        configurations,
        columns: columns.to_vec(),
        singular_values: singular,
        rank,
        condition,
        pivot_order,
        pivot_magnitudes,
        o1: log_mean.exp() / (configurations as f64).sqrt(),
        o2: if largest > 0.0 {
            smallest / largest
        } else {
            0.0
        },
        o3: smallest,
        o4: if largest > 0.0 {
            smallest * smallest / largest
        } else {
            0.0
        },
        o5: if inverse_sum.is_finite() {
            1.0 / inverse_sum
        } else {
            0.0
        },
    }
}

impl Observability {
    /// The names of the directions beyond the rank (the weakest, or dependent, parameters).
    pub fn weakest(&self) -> Vec<String> {
        self.pivot_order[self.rank.min(self.pivot_order.len())..]
            .iter()
            .map(|&c| parameter_name(c))
            .collect()
    }
}

impl std::fmt::Display for Observability {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} configurations, {} parameters: rank {}, condition number {:.4e}",
            self.configurations,
            self.columns.len(),
            self.rank,
            self.condition
        )?;
        writeln!(
            f,
            "observability indices: O1 {:.4e}  O2 {:.4e}  O3 {:.4e}  O4 {:.4e}  O5 {:.4e}",
            self.o1, self.o2, self.o3, self.o4, self.o5
        )?;
        write!(f, "column-pivoted QR (weakest last):")?;
        for (column, magnitude) in self.pivot_order.iter().zip(&self.pivot_magnitudes) {
            write!(f, " {}={magnitude:.3e}", parameter_name(*column))?;
        }
        writeln!(f)
    }
}

/// A model whose TCP is the flange (no tool): the paper's Algorithm 1 setting, in which a
/// rotation about the last joint's own axis moves nothing and `theta7` is redundant.
pub fn flange_model(model: &RobotModel) -> RobotModel {
    let mut flange = model.clone();
    flange.tool = nalgebra::Vector3::zeros();
    flange
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_set_has_21_parameters() {
        assert_eq!(paper_candidates().len(), 24);
        assert_eq!(paper_parameters().len(), 21);
    }

    #[test]
    fn rank_counts_a_zero_column_out() {
        let mut m = DMatrix::from_fn(6, 3, |r, c| ((r * 3 + c) as f64).sin());
        m.column_mut(1).fill(0.0);
        let (rank, condition) = rank_and_condition(&m);
        assert_eq!(rank, 2);
        let kept = m.select_columns(&[0, 2]);
        let full_rank = kept.singular_values();
        assert!((condition - full_rank.max() / full_rank.min()).abs() < 1e-9 * condition);
    }

    #[test]
    fn observability_indices_of_known_singular_values() {
        // Orthogonal columns of norms 4, 2, 1: the singular values themselves.
        let mut m = DMatrix::zeros(6, 3);
        m[(0, 0)] = 4.0;
        m[(1, 1)] = 2.0;
        m[(2, 2)] = 1.0;
        let report = observability_of(&m, 2, &[10, 11, 12]);
        assert_eq!(report.singular_values, vec![4.0, 2.0, 1.0]);
        assert_eq!(report.rank, 3);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(report.condition, 4.0));
        assert!(close(report.o1, 2.0 / 2f64.sqrt()), "{}", report.o1);
        assert!(close(report.o2, 0.25));
        assert!(close(report.o3, 1.0));
        assert!(close(report.o4, 0.25));
        assert!(close(report.o5, 1.0 / 1.75));
        // Pivoted QR takes the strongest column first.
        assert_eq!(report.pivot_order, vec![10, 11, 12]);
    }

    #[test]
    fn too_few_configurations_is_an_error() {
        let model = RobotModel::iiwa7_nominal();
        let q = uniform_configurations(&model, 5, 1);
        assert!(matches!(
            redundant_parameters(&model, &q, &paper_candidates()),
            Err(CalibError::Degenerate(_))
        ));
    }
}
