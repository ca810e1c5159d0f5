//! Kinematics of the KUKA LBR iiwa 7 R800: the MDH chain, its placement in the cell, and the
//! maps between joints and poses.
//!
//! Everything here is pure math on plain values: no I/O, no allocation, no panics on any input
//! (bad input comes back as an error value). Units are millimetres and radians throughout.
//!
//! - [`mdh`]: the MDH chain and its forward kinematics.
//! - [`robot`]: the chain placed in the world (world->base transform, flange->TCP translation).
//! - [`jacobian`]: the geometric Jacobian in the joints and the TCP-position Jacobian in the
//!   kinematic parameters, both analytic.
//! - [`ik`]: closed-form inverse kinematics of the ideal SRS arm with the arm angle, and the
//!   arm-angle intervals that keep every joint inside its limits.
//! - [`ik_refine`]: inverse kinematics of a non-ideal (calibrated or "true") chain.
//! - [`limits`]: joint position, velocity and torque limits.

pub mod correction;
pub mod ik;
pub mod ik_refine;
pub mod jacobian;
pub mod limits;
pub mod mdh;
pub mod robot;

use nalgebra::{Matrix3, Rotation3, SVector, Translation3, Vector3};

pub use correction::{CorrectionTerm, JointCorrection};
pub use ik::{ArmConfig, IkError, Sign, SrsArm};
pub use limits::JointLimits;
pub use mdh::{IIWA7_NOMINAL, IIWA7_PAPER_TABLE6, MdhChain, MdhRow};
pub use robot::RobotModel;

/// Number of joints of the iiwa.
pub const JOINTS: usize = 7;

/// Joint angles `q1..q7` [rad].
pub type JointVector = SVector<f64, JOINTS>;

/// A rigid transform: rotation matrix and translation [mm].
pub type Pose = nalgebra::IsometryMatrix3<f64>;

/// Builds a pose from a rotation matrix that is known to be orthonormal.
#[inline]
pub(crate) fn pose_from_parts(rotation: Matrix3<f64>, origin: Vector3<f64>) -> Pose {
    Pose::from_parts(
        Translation3::from(origin),
        Rotation3::from_matrix_unchecked(rotation),
    )
}

/// The rotation vector (axis times angle) of `rotation`, accurate for tiny angles.
///
/// nalgebra's `scaled_axis` takes the angle from `acos((trace - 1) / 2)`, which cannot resolve
/// angles below about 1.5e-8 rad; refinement and tests need 1e-12. Here the angle comes from
/// `atan2(|vee(R - R^T)| / 2, (trace - 1) / 2)`, exact at every scale but near pi, where the
/// antisymmetric part vanishes and nalgebra's eigen-based axis is used instead.
pub fn rotation_vector(rotation: &Rotation3<f64>) -> Vector3<f64> {
    let m = rotation.matrix();
    let half_vee = 0.5
        * Vector3::new(
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        );
    let sine = half_vee.norm();
    let cosine = 0.5 * (m.trace() - 1.0);
    if cosine < -0.5 && sine < 1e-6 {
        return rotation.scaled_axis();
    }
    if sine == 0.0 {
        return Vector3::zeros();
    }
    half_vee * (sine.atan2(cosine) / sine)
}

/// The rotation by `x` about the world x axis, then `y` about y, then `z` about z [rad]: how
/// the sweep turns the coupling about a sphere's centre.
pub fn rotation_xyz(x: f64, y: f64, z: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), z)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), y)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), x)
}
