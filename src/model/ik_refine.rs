//! Inverse kinematics of a non-ideal chain (a calibrated model, or the simulator's "true" arm).
//!
//! A calibrated chain has small offsets everywhere, so the closed form no longer applies. The
//! arm angle of a joint vector stays defined by the nominal arm whatever chain the robot has, so
//! a pose and an arm angle name the same joints on every model. The problem is square: seven
//! equations (the flange pose, six, and the nominal arm angle, one) in seven joints.
//!
//! The start is the closed form of the ideal arm with the chain's own link lengths (so the
//! chain's whole workspace, which can reach past the nominal one, is covered). Newton's method
//! then solves the square system with the chain's analytic geometric Jacobian and the gradient
//! of the arm angle. The arm angle depends on `q1..q4` only and is a smooth function of them
//! away from the reference-plane singularity; its four partial derivatives are taken by central
//! differences of the closed-form function, which is exact to 1e-16 and so leaves Newton's
//! convergence quadratic to well below the tolerances. From the closed-form start (a few tenths
//! of a millimetre off for the paper's Table 6), three or four steps reach the float floor, also
//! next to singularities where a fixed-point iteration stalls.

use nalgebra::{SMatrix, SVector};

use super::ik::{ArmConfig, IkError, SINGULARITY_TOLERANCE, Singularity, SrsArm, wrap_angle};
use super::{JOINTS, JointVector, MdhChain, Pose};

/// Position tolerance of the refinement [mm]; FK itself is exact to about 1e-13 mm.
pub const POSITION_TOLERANCE_MM: f64 = 1e-10;
/// Orientation and arm-angle tolerance of the refinement [rad].
pub const ORIENTATION_TOLERANCE_RAD: f64 = 1e-12;
/// Newton steps before giving up. Convergence is quadratic, so needing more means the model is
/// not a small deviation of the nominal arm, or the target sits on a singularity.
pub const MAX_ITERATIONS: usize = 20;

/// Chord steps before Newton: enough to land on the requested branch.
const CHORD_ITERATIONS: usize = 6;

/// Step of the central differences of the arm angle [rad].
const ARM_ANGLE_STEP: f64 = 1e-6;

/// Joints that put `chain`'s flange at `flange` (base frame) with `nominal`'s arm angle `psi`
/// and configuration `config`, inside `nominal`'s joint limits.
///
/// `seed` is the ideal arm with the chain's own link lengths ([`SrsArm::with_lengths_of`]);
/// `singularity_tolerance` is the sine of `q2`, `q4` or `q6` below which a solution counts as
/// singular ([`singularity_tolerance`]).
/// Next to a shoulder or wrist singularity the model error can exceed the distance to it, and
/// the seed of the requested configuration then lands on the far side (its spherical joint
/// flipped by pi); the seeds of the other shoulder and wrist signs are tried too, and the result
/// is accepted only if it has the requested configuration.
pub fn solve(
    chain: &MdhChain,
    nominal: &SrsArm,
    seed: &SrsArm,
    flange: &Pose,
    psi: f64,
    config: ArmConfig,
    singularity_tolerance: f64,
) -> Result<JointVector, IkError> {
    let first = chord(chain, nominal, seed, flange, psi, config)?;
    let mut outcome = newton(chain, nominal, flange, psi, first);
    if !matches!(&outcome, Ok(q) if nominal.arm_angle(q).is_ok_and(|(_, c)| c == config)) {
        let others = ArmConfig::ALL
            .into_iter()
            .filter(|c| c.elbow == config.elbow && *c != config);
        for other in others {
            let Ok(start) = seed.solve_ignoring_limits(flange, psi, other) else {
                continue;
            };
            let candidate = newton(chain, nominal, flange, psi, start);
            if let Ok(q) = &candidate
                && nominal.arm_angle(q).is_ok_and(|(_, c)| c == config)
            {
                outcome = candidate;
                break;
            }
        }
    }
    let nearest_singularity = |q: &JointVector| {
        [
            (1, Singularity::Shoulder),
            (3, Singularity::Elbow),
            (5, Singularity::Wrist),
        ]
        .map(|(joint, singularity)| (q[joint].sin().abs(), singularity))
        .into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((1.0, Singularity::Shoulder))
    };
    let q = match outcome {
        Ok(q) => q,
        Err(IkError::NotConverged { .. })
            if nearest_singularity(&first).0 < 2.0 * singularity_tolerance =>
        {
            let (measure, singularity) = nearest_singularity(&first);
            return Err(IkError::NearSingular {
                singularity,
                measure,
            });
        }
        Err(error) => return Err(error),
    };
    // Within the chain's own singularity band the solution of a configuration is not unique
    // (a non-spherical joint group folds): refuse rather than return an arbitrary one.
    let (measure, singularity) = nearest_singularity(&q);
    // Only a start next to a singularity can reach another branch.
    if measure < singularity_tolerance || nominal.arm_angle(&q)?.1 != config {
        return Err(IkError::NearSingular {
            singularity,
            measure,
        });
    }
    nominal
        .limits
        .position_violation(&q)
        .map_or(Ok(q), |v| Err(v.into()))
}

/// The singularity band of `chain`: twice its largest angular deviation from the ideal arm
/// (twist errors, joint offsets, and link offsets over the arm's length), and never less than
/// the closed form's own tolerance. Inside the band a non-spherical joint group folds and the
/// solution of a configuration is no longer unique. For the paper's Table 6 the deviation is
/// 9.5e-4 rad (the twist of row 4), so the band is 0.11 deg around each singularity; 100,000
/// random joint vectors converge everywhere outside it (`tests/kinematics.rs`).
pub fn singularity_tolerance(chain: &MdhChain, arm: &SrsArm) -> f64 {
    let length = arm.d_se.min(arm.d_ew);
    let rows = chain.rows();
    let mut deviation = 0.0f64;
    for (i, (row, twist)) in rows.iter().zip(super::ik::TWISTS).enumerate() {
        deviation = deviation
            .max((row.alpha - twist).abs())
            .max(row.theta.abs())
            .max(row.a.abs() / length);
        if i % 2 == 1 {
            deviation = deviation.max(row.d.abs() / length);
        }
    }
    (2.0 * deviation).max(SINGULARITY_TOLERANCE)
}

/// Start of Newton's method: a few steps of the chord iteration that corrects the seed's
/// target pose and arm angle by the chain's residual. Every iterate is a closed-form solution
/// of the requested configuration, so this stays on the requested branch even next to a
/// singularity, where it converges slowly (its rate is the model error over the distance to
/// the singularity) and Newton takes over.
fn chord(
    chain: &MdhChain,
    nominal: &SrsArm,
    seed: &SrsArm,
    flange: &Pose,
    psi: f64,
    config: ArmConfig,
) -> Result<JointVector, IkError> {
    let mut corrected = *flange;
    let mut corrected_psi = psi;
    let mut q = seed.solve_ignoring_limits(&corrected, corrected_psi, config)?;
    for _ in 0..CHORD_ITERATIONS {
        let reached = chain.flange(&q);
        let position_error = flange.translation.vector - reached.translation.vector;
        let angle_error = super::rotation_vector(&(flange.rotation * reached.rotation.inverse()));
        let Ok(reached_psi) = nominal.arm_angle_of_shoulder(&q) else {
            break;
        };
        corrected = Pose::from_parts(
            nalgebra::Translation3::from(corrected.translation.vector + position_error),
            nalgebra::Rotation3::from_scaled_axis(angle_error) * corrected.rotation,
        );
        corrected_psi += wrap_angle(psi - reached_psi);
        match seed.solve_ignoring_limits(&corrected, corrected_psi, config) {
            Ok(next) => q = next,
            Err(_) => break,
        }
    }
    Ok(q)
}

/// Newton's method on the seven equations from `q`.
fn newton(
    chain: &MdhChain,
    nominal: &SrsArm,
    flange: &Pose,
    psi: f64,
    mut q: JointVector,
) -> Result<JointVector, IkError> {
    let mut residual = (f64::INFINITY, f64::INFINITY);
    for _ in 0..MAX_ITERATIONS {
        let reached = chain.flange(&q);
        let position_error = flange.translation.vector - reached.translation.vector;
        let angle_error = super::rotation_vector(&(flange.rotation * reached.rotation.inverse()));
        let psi_error = wrap_angle(psi - nominal.arm_angle_of_shoulder(&q)?);
        residual = (
            position_error.norm(),
            angle_error.norm().max(psi_error.abs()),
        );
        if !(residual.0.is_finite() && residual.1.is_finite()) {
            break;
        }
        if residual.0 <= POSITION_TOLERANCE_MM && residual.1 <= ORIENTATION_TOLERANCE_RAD {
            return Ok(q);
        }
        let mut system = SMatrix::<f64, JOINTS, JOINTS>::zeros();
        system
            .fixed_view_mut::<6, JOINTS>(0, 0)
            .copy_from(&chain.flange_jacobian(&q));
        let gradient = arm_angle_gradient(nominal, &q)?;
        system
            .fixed_view_mut::<1, JOINTS>(6, 0)
            .copy_from(&gradient.transpose());
        let mut rhs = SVector::<f64, JOINTS>::zeros();
        rhs.fixed_rows_mut::<3>(0).copy_from(&position_error);
        rhs.fixed_rows_mut::<3>(3).copy_from(&angle_error);
        rhs[6] = psi_error;
        let Some(step) = system.lu().solve(&rhs) else {
            break;
        };
        // Revolute joints with limits inside +/-pi: the representative in [-pi, pi) is the one
        // the limits judge, and the one the closed form returns.
        q = (q + step).map(wrap_angle);
    }
    Err(IkError::NotConverged {
        iterations: MAX_ITERATIONS,
        position_mm: residual.0,
        orientation_rad: residual.1,
    })
}

/// Gradient of the nominal arm angle in the joints; zero in `q5..q7`, on which it does not depend.
fn arm_angle_gradient(nominal: &SrsArm, q: &JointVector) -> Result<JointVector, IkError> {
    let mut gradient = JointVector::zeros();
    for j in 0..4 {
        let (mut plus, mut minus) = (*q, *q);
        plus[j] += ARM_ANGLE_STEP;
        minus[j] -= ARM_ANGLE_STEP;
        let difference = wrap_angle(
            nominal.arm_angle_of_shoulder(&plus)? - nominal.arm_angle_of_shoulder(&minus)?,
        );
        gradient[j] = difference / (2.0 * ARM_ANGLE_STEP);
    }
    Ok(gradient)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{IIWA7_PAPER_TABLE6, JointLimits};

    #[test]
    fn the_singularity_band_of_table6_is_twice_its_largest_twist_error() {
        let arm = SrsArm::iiwa7(JointLimits::iiwa7());
        let band = singularity_tolerance(&MdhChain::new(IIWA7_PAPER_TABLE6), &arm);
        let row4_twist_error = (1.569842 - std::f64::consts::FRAC_PI_2).abs();
        assert!((band - 2.0 * row4_twist_error).abs() < 1e-12, "{band}");
        assert_eq!(
            singularity_tolerance(&MdhChain::iiwa7_nominal(), &arm),
            SINGULARITY_TOLERANCE
        );
    }
}
