//! The frames that turn a calibrated chain into absolute positions: the world->base transform
//! from the fitted sphere centres.
//!
//! The relative-distance fit knows each sphere's centre in the base frame (the centroid of its
//! poses' TCP positions); Table 1 knows them in the world frame. The rigid transform that maps
//! the first onto the second, in the least-squares sense (Kabsch/Horn, by SVD), is the robot's
//! placement in the cell. Three non-collinear points determine it.

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};

use crate::model::Pose;

/// What a registration achieved: the pose and how far each point stays from its partner.
#[derive(Clone, Copy, Debug)]
pub struct Registration {
    /// `world = base_pose * base`.
    pub base_pose: Pose,
    pub rotation: Rotation3<f64>,
    /// Per point: distance between the mapped base point and the world point [mm].
    pub residuals_mm: [f64; 3],
}

/// The rigid transform that maps `base_points` onto `world_points` in the least-squares sense.
///
/// Errors when the points are (nearly) collinear: the rotation about their line is then free.
pub fn register(
    base_points: &[Vector3<f64>; 3],
    world_points: &[Vector3<f64>; 3],
) -> Result<Registration, String> {
    let mean = |points: &[Vector3<f64>; 3]| points.iter().sum::<Vector3<f64>>() / 3.0;
    let (base_mean, world_mean) = (mean(base_points), mean(world_points));
    for (name, points, centre) in [
        ("fitted", base_points, base_mean),
        ("world", world_points, world_mean),
    ] {
        let spread = (points[1] - points[0])
            .cross(&(points[2] - points[0]))
            .norm();
        let scale = points
            .iter()
            .map(|p| (p - centre).norm_squared())
            .sum::<f64>();
        if !(spread.is_finite() && spread > 1e-9 * scale.max(1e-300)) {
            return Err(format!("the {name} sphere centres are collinear"));
        }
    }
    let mut covariance = Matrix3::zeros();
    for (b, w) in base_points.iter().zip(world_points) {
        covariance += (w - world_mean) * (b - base_mean).transpose();
    }
    let svd = covariance.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err("the registration's SVD did not converge".into());
    };
    // A reflection is never a robot placement: flip the weakest axis if the SVD gives one.
    let sign = (u * v_t).determinant().signum();
    let correction = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign));
    let rotation = Rotation3::from_matrix_unchecked(u * correction * v_t);
    let translation = world_mean - rotation * base_mean;
    let base_pose = Pose::from_parts(Translation3::from(translation), rotation);
    let residuals_mm = std::array::from_fn(|i| {
        (base_pose * nalgebra::Point3::from(base_points[i])
            - nalgebra::Point3::from(world_points[i]))
        .norm()
    });
    Ok(Registration {
        base_pose,
        rotation,
        residuals_mm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_placement_is_recovered() {
        let world = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(300.009, 0.0, 0.0),
            Vector3::new(150.049, 260.051, 0.0),
        ];
        let truth = Pose::from_parts(
            Translation3::new(-350.0, 130.0, 150.0),
            Rotation3::from_euler_angles(0.01, -0.02, 0.3),
        );
        let base = world.map(|w| (truth.inverse() * nalgebra::Point3::from(w)).coords);
        let registration = register(&base, &world).unwrap();
        let error = registration.base_pose.inverse() * truth;
        assert!(error.translation.vector.norm() < 1e-9);
        assert!(error.rotation.angle() < 1e-12);
        assert!(registration.residuals_mm.iter().all(|r| *r < 1e-9));
    }

    #[test]
    fn collinear_centres_are_an_error() {
        let line = [Vector3::zeros(), Vector3::x() * 100.0, Vector3::x() * 200.0];
        assert!(register(&line, &line).is_err());
    }
}
