//! The sweep of one sphere: the grid of coupled poses, its order, and which poses the robot can
//! reach.
//!
//! Every pose rotates the coupling about the sphere centre (the TCP stays put) by rotations
//! about the base axes, times the arm angle. The order is a serpentine through the grid (each
//! inner loop runs backwards every other pass), so consecutive poses differ by one grid step in
//! one coordinate: the shortest tour a grid allows.
//!
//! The approach orientation (the cup's axis and its roll) is chosen per sphere: the one that
//! keeps the most poses reachable inside the joint limits and clear of the shoulder, elbow and
//! wrist singularities, searched over tilts of the axis from vertical towards and away from the
//! robot and rolls about it.

use nalgebra::{Rotation3, Translation3, Unit, Vector3};

use crate::config::SweepGrid;
use crate::model::{ArmConfig, IkError, JointVector, Pose, RobotModel};
use crate::sim::rotation_xyz;

/// Smallest |q2|, |q4|, |q6| a sweep pose may have: closer, small rotations need large joint
/// motions [rad].
pub const SINGULARITY_MARGIN: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// One pose of a sweep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepPose {
    /// Index in the full grid (x slowest, then y, z, arm angle): stable across reduced runs.
    pub index: usize,
    /// Rotations about the base x, y, z axes [rad].
    pub rotation: [f64; 3],
    pub arm_angle: f64,
}

impl SweepPose {
    /// The coupled setpoint orientation for the approach orientation `approach`.
    pub fn orientation(&self, approach: &Rotation3<f64>) -> Rotation3<f64> {
        rotation_xyz(self.rotation[0], self.rotation[1], self.rotation[2]) * approach
    }
}

/// The grid in serpentine order; with `limit`, that many poses spread evenly along it.
pub fn ordered(grid: &SweepGrid, limit: Option<usize>) -> Vec<SweepPose> {
    let sizes = [
        grid.rotation_x.len(),
        grid.rotation_y.len(),
        grid.rotation_z.len(),
        grid.arm_angle.len(),
    ];
    let mut poses = Vec::with_capacity(grid.len());
    let mut forward = [true; 4];
    for a in 0..sizes[0] {
        for b_step in 0..sizes[1] {
            let b = if forward[1] {
                b_step
            } else {
                sizes[1] - 1 - b_step
            };
            for c_step in 0..sizes[2] {
                let c = if forward[2] {
                    c_step
                } else {
                    sizes[2] - 1 - c_step
                };
                for d_step in 0..sizes[3] {
                    let d = if forward[3] {
                        d_step
                    } else {
                        sizes[3] - 1 - d_step
                    };
                    poses.push(SweepPose {
                        index: ((a * sizes[1] + b) * sizes[2] + c) * sizes[3] + d,
                        rotation: [grid.rotation_x[a], grid.rotation_y[b], grid.rotation_z[c]],
                        arm_angle: grid.arm_angle[d],
                    });
                }
                forward[3] = !forward[3];
            }
            forward[2] = !forward[2];
        }
        forward[1] = !forward[1];
    }
    match limit {
        Some(n) if n < poses.len() && n > 0 => {
            let total = poses.len();
            (0..n).map(|i| poses[i * total / n]).collect()
        }
        _ => poses,
    }
}

/// Why a pose cannot be swept.
pub fn unreachable_reason(
    model: &RobotModel,
    centre: &Vector3<f64>,
    orientation: &Rotation3<f64>,
    arm_angle: f64,
    config: ArmConfig,
) -> Result<JointVector, String> {
    let pose = Pose::from_parts(Translation3::from(*centre), *orientation);
    match model.inverse(&pose, arm_angle, config) {
        Ok(q) => {
            for (joint, index) in [(2, 1), (4, 3), (6, 5)] {
                if q[index].abs() < SINGULARITY_MARGIN {
                    return Err(format!(
                        "joint {joint} at {:.1} deg, within {:.0} deg of a singularity",
                        q[index].to_degrees(),
                        SINGULARITY_MARGIN.to_degrees()
                    ));
                }
            }
            Ok(q)
        }
        Err(IkError::OutsideLimits {
            joint,
            value,
            limit,
        }) => Err(format!(
            "joint {joint} would be at {:.1} deg, beyond its {:.1} deg limit",
            value.to_degrees(),
            limit.to_degrees()
        )),
        Err(other) => Err(other.to_string()),
    }
}

/// The approach orientation for a sphere at `centre`: the cup's axis tilted from straight down
/// and rolled about itself so that the most of `poses` are reachable in `config`, among the
/// orientations whose approach frame (`height` mm back along the axis, arm angle 0) is
/// reachable too. `None` when no orientation reaches its approach frame.
pub fn approach_orientation(
    model: &RobotModel,
    centre: &Vector3<f64>,
    height: f64,
    poses: &[SweepPose],
    config: ArmConfig,
) -> Option<Rotation3<f64>> {
    let down = rotation_xyz(0.0, std::f64::consts::PI, 0.0);
    let outwards = centre - model.base.translation.vector;
    let horizontal = Vector3::new(outwards.x, outwards.y, 0.0);
    let tilt_axis = if horizontal.norm() > 1e-9 {
        Unit::new_normalize(Vector3::z().cross(&horizontal))
    } else {
        Vector3::x_axis()
    };
    let mut best: Option<(usize, Rotation3<f64>)> = None;
    for tilt_deg in (-50..=50).step_by(5) {
        for roll_deg in (0..360).step_by(30) {
            let orientation =
                Rotation3::from_axis_angle(&tilt_axis, f64::from(tilt_deg).to_radians())
                    * down
                    * rotation_xyz(0.0, 0.0, f64::from(roll_deg).to_radians());
            let above = centre - orientation * Vector3::z() * height;
            let approach = Pose::from_parts(Translation3::from(above), orientation);
            if model.inverse(&approach, 0.0, config).is_err() {
                continue;
            }
            let reachable = poses
                .iter()
                .filter(|pose| {
                    unreachable_reason(
                        model,
                        centre,
                        &pose.orientation(&orientation),
                        pose.arm_angle,
                        config,
                    )
                    .is_ok()
                })
                .count();
            if best.is_none_or(|(count, _)| reachable > count) {
                best = Some((reachable, orientation));
            }
        }
    }
    best.map(|(_, orientation)| orientation)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> SweepGrid {
        let five = vec![-0.2, -0.1, 0.0, 0.1, 0.2];
        SweepGrid {
            rotation_x: five.clone(),
            rotation_y: five.clone(),
            rotation_z: five.clone(),
            arm_angle: five,
        }
    }

    #[test]
    fn the_serpentine_visits_every_pose_once_one_step_at_a_time() {
        let poses = ordered(&grid(), None);
        assert_eq!(poses.len(), 625);
        let mut seen: Vec<usize> = poses.iter().map(|p| p.index).collect();
        seen.sort_unstable();
        assert_eq!(seen, (0..625).collect::<Vec<_>>());
        for pair in poses.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let steps = (0..3)
                .map(|i| ((a.rotation[i] - b.rotation[i]).abs() / 0.1).round() as u32)
                .sum::<u32>()
                + ((a.arm_angle - b.arm_angle).abs() / 0.1).round() as u32;
            assert_eq!(steps, 1, "{a:?} -> {b:?}");
        }
    }

    #[test]
    fn a_reduced_sweep_spreads_over_the_grid() {
        let poses = ordered(&grid(), Some(27));
        assert_eq!(poses.len(), 27);
        let xs: std::collections::BTreeSet<i64> = poses
            .iter()
            .map(|p| (p.rotation[0] * 10.0).round() as i64)
            .collect();
        assert_eq!(xs.len(), 5, "every x rotation appears");
    }
}
