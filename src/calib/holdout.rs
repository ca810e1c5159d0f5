//! Held-out checks on the sphere data itself: what a cell can expect without a tracker.
//!
//! The poses are split into folds (every k-th pose of the campaign's order, so each fold spans
//! every sphere and the whole sweep); each fold is left out once, the rest fitted, and the
//! left-out poses predicted: their TCPs by the fitted model against the centres the fitted
//! poses put each sphere at. The RMS of those distances is the accuracy the model has on poses
//! it did not see, at the spheres; the same for the nominal model says whether the
//! calibration helps there at all. It does not see the rest of the workspace: only a tracker
//! (`selfcal validate`) measures that.

use nalgebra::Vector3;

use super::fit::{FitOptions, fit};
use super::{CalibError, PoseSet};
use crate::model::RobotModel;

/// What the held-out check found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Holdout {
    pub folds: usize,
    /// RMS distance of the held-out poses' TCPs from their spheres' fitted centres [mm].
    pub calibrated_rms_mm: f64,
    /// The same for the nominal model (its centres from the same fitted poses) [mm].
    pub nominal_rms_mm: f64,
}

/// Leaves each of `folds` folds out in turn, fits `options` to the rest from `start`, and
/// predicts the left-out poses.
pub fn cross_validate(
    start: &RobotModel,
    set: &PoseSet,
    options: &FitOptions,
    folds: usize,
) -> Result<Holdout, CalibError> {
    let (mut calibrated, mut nominal, mut count) = (0.0, 0.0, 0usize);
    for fold in 0..folds {
        let (held, kept): (Vec<_>, Vec<_>) = set
            .poses
            .iter()
            .enumerate()
            .partition(|(k, _)| k % folds == fold);
        let training = PoseSet {
            poses: kept.into_iter().map(|(_, p)| *p).collect(),
            spheres: set.spheres,
        };
        let trained = fit(start, &training, options)?;
        let estimate = super::fit::Estimate {
            chain: trained.chain.clone(),
            tool: trained.tool,
            correction: trained.correction,
        };
        // The nominal model's own centres of the same training poses.
        let mut nominal_centres = [Vector3::zeros(); 3];
        let mut per_sphere = [0usize; 3];
        for pose in &training.poses {
            let s = pose.key.sphere;
            nominal_centres[s] += start_tcp(start, pose);
            per_sphere[s] += 1;
        }
        for (centre, &n) in nominal_centres.iter_mut().zip(&per_sphere) {
            *centre /= n.max(1) as f64;
        }
        for (_, pose) in held {
            let s = pose.key.sphere;
            let predicted = estimate.tcp_in_base(&pose.joints, &pose.torque);
            calibrated += (predicted - trained.centres_base[s]).norm_squared();
            nominal += (start_tcp(start, pose) - nominal_centres[s]).norm_squared();
            count += 1;
        }
    }
    let n = count.max(1) as f64;
    Ok(Holdout {
        folds,
        calibrated_rms_mm: (calibrated / n).sqrt(),
        nominal_rms_mm: (nominal / n).sqrt(),
    })
}

/// The starting model's TCP of a pose in its base frame.
fn start_tcp(start: &RobotModel, pose: &super::RecordedPose) -> Vector3<f64> {
    (start.chain.flange(&pose.joints) * nalgebra::Point3::from(start.tool)).coords
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::RecordedPose;
    use crate::model::{ArmConfig, IIWA7_PAPER_TABLE6, JointVector, MdhChain, Pose};
    use crate::store::PoseKey;
    use nalgebra::Rotation3;

    #[test]
    fn held_out_poses_of_a_calibrated_model_sit_on_their_spheres_and_the_nominals_do_not() {
        let mut start = RobotModel::iiwa7_nominal();
        start.tool = Vector3::new(35.0, 0.0, 95.0);
        start.base = Pose::translation(-350.0, 130.0, 150.0);
        let truth = start.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
        let spheres = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(300.0, 0.0, 0.0),
            Vector3::new(150.0, 260.0, 0.0),
        ];
        let mut poses = Vec::new();
        for (sphere, centre) in spheres.iter().enumerate() {
            for index in 0..30 {
                let f = index as f64 / 30.0;
                let rotation =
                    Rotation3::from_euler_angles(
                        0.3 * (6.0 * f).sin(),
                        0.3 * (5.0 * f + 1.0).cos(),
                        0.3 * (7.0 * f).sin(),
                    ) * Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
                let pose = Pose::from_parts((*centre).into(), rotation);
                let psi = 0.3 * (3.0 * f).cos();
                if let Some(q) = ArmConfig::ALL
                    .iter()
                    .find_map(|&config| truth.inverse(&pose, psi, config).ok())
                {
                    poses.push(RecordedPose {
                        key: PoseKey { sphere, index },
                        joints: q,
                        torque: JointVector::zeros(),
                    });
                }
            }
        }
        let set = PoseSet { poses, spheres };
        let holdout = cross_validate(&start, &set, &FitOptions::default(), 5).unwrap();
        assert_eq!(holdout.folds, 5);
        assert!(holdout.calibrated_rms_mm < 1e-4, "{holdout:?}");
        assert!(holdout.nominal_rms_mm > 0.1, "{holdout:?}");
    }
}
