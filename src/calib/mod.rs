//! Calibration: a campaign's recordings in, a calibrated kinematic model out, and the proof of
//! how good it is.
//!
//! The paper's Sections 2-3 and 5, in the order a calibration engineer meets them:
//! - [`identify`]: which parameters the poses can identify (Algorithm 1, observability indices).
//! - [`fit`]: the relative-distance fit of Eq. 9-11 over pose pairs, by Levenberg-Marquardt
//!   with analytic Jacobians (the default) or the paper's Nelder-Mead (the reference).
//! - [`frames`]: the world->base transform from the fitted sphere centres, so the calibrated
//!   model predicts absolute positions.
//! - [`validate`]: Table 5's statistics against laser-tracker measurements, and the simulated
//!   tracker campaign that produces them in a dry-run.
//! - [`model_file`]: the calibrated model as the TOML file the configuration loads.
//! - [`plot`]: SVG figures (error histograms, residuals, a contact event's force).
//!
//! Nothing here talks to a robot: it reads a [`crate::store::Store`] (or plain values) and
//! writes files, so it runs the same on a laptop as beside the cell.

pub mod absolute;
pub mod arcs;
pub mod fit;
pub mod frames;
pub mod holdout;
pub mod identify;
pub mod laser;
pub mod least_squares;
pub mod method;
pub mod model_file;
pub mod pipeline;
pub mod plan_file;
pub mod plot;
pub mod selection;
pub mod validate;

use nalgebra::Vector3;

use crate::model::JointVector;
use crate::store::{PoseKey, Store, StoreError};

/// What went wrong in a calibration or validation, and what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The recordings cannot support a fit (no poses, a sphere without poses, ...).
    #[error("{0}")]
    Data(String),
    /// The poses cannot determine the parameters (rank-deficient identification Jacobian).
    #[error("degenerate pose set: {0}")]
    Degenerate(String),
    /// A measurements file is malformed.
    #[error("{path}: {message}")]
    Measurements { path: String, message: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// The fit converged to something that cannot be this robot; the model was written
    /// beside the store as `calibrated.rejected.toml` for inspection, not as the model.
    #[error("the calibration is implausible and was not accepted:\n  - {}\ncheck that the spheres are where the configuration says (Table 1), that the coupling stayed seated, and that the campaign ran in this cell; the rejected model is {rejected}", problems.join("\n  - "))]
    Implausible {
        problems: Vec<String>,
        rejected: String,
    },
    /// A solver failed outright (not a poor fit: that is reported, not an error).
    #[error("the {solver} solver failed: {message}")]
    Solver {
        solver: &'static str,
        message: String,
    },
}

/// One recorded pose: the sphere it was coupled to, its mean measured joints and the mean
/// torques its joints carried (what a compliance fit corrects the joints by).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordedPose {
    pub key: PoseKey,
    pub joints: JointVector,
    /// Mean measured joint torques [Nm].
    pub torque: JointVector,
}

/// The poses a fit uses, and the sphere centres they were recorded on (world frame, mm).
#[derive(Clone, Debug)]
pub struct PoseSet {
    pub poses: Vec<RecordedPose>,
    pub spheres: [Vector3<f64>; 3],
}

impl PoseSet {
    /// Every recorded pose of the store's campaign.
    pub fn from_store(store: &Store, spheres: [Vector3<f64>; 3]) -> Result<Self, CalibError> {
        let poses: Vec<RecordedPose> = store
            .summaries()?
            .into_iter()
            .map(|(key, summary)| RecordedPose {
                key,
                joints: JointVector::from(summary.mean_joints),
                torque: JointVector::from(summary.mean_torque),
            })
            .collect();
        let set = Self { poses, spheres };
        set.check()?;
        Ok(set)
    }

    /// Recorded poses per sphere.
    pub fn per_sphere(&self) -> [usize; 3] {
        let mut counts = [0; 3];
        for pose in &self.poses {
            if let Some(count) = counts.get_mut(pose.key.sphere) {
                *count += 1;
            }
        }
        counts
    }

    /// Checks that the set can support the relative-distance fit.
    pub fn check(&self) -> Result<(), CalibError> {
        if self.poses.is_empty() {
            return Err(CalibError::Data(
                "no recorded poses: run a campaign first (selfcal dry-run, or selfcal run)".into(),
            ));
        }
        if let Some(pose) = self.poses.iter().find(|p| p.key.sphere >= 3) {
            return Err(CalibError::Data(format!(
                "pose {} names sphere {}, but the cell has three",
                pose.key.index,
                pose.key.sphere + 1
            )));
        }
        if let Some(pose) = self.poses.iter().find(|p| {
            p.joints
                .iter()
                .chain(p.torque.iter())
                .any(|v| !v.is_finite())
        }) {
            return Err(CalibError::Data(format!(
                "pose {} on sphere {} has non-finite joint angles or torques",
                pose.key.index,
                pose.key.sphere + 1
            )));
        }
        for (sphere, count) in self.per_sphere().iter().enumerate() {
            if *count < 2 {
                return Err(CalibError::Data(format!(
                    "sphere {} has {count} recorded pose{}: the relative-distance fit needs at least two on each of the three spheres (re-run the campaign for that sphere)",
                    sphere + 1,
                    if *count == 1 { "" } else { "s" }
                )));
            }
        }
        Ok(())
    }

    /// At most `per_sphere` poses of each sphere, spread evenly over its sweep (the paper's
    /// sample of 100 poses per sphere): every k-th pose, so the sample covers the whole grid.
    pub fn sample(&self, per_sphere: usize) -> Self {
        let counts = self.per_sphere();
        let mut seen = [0usize; 3];
        let mut taken = [0usize; 3];
        let mut poses = Vec::new();
        for pose in &self.poses {
            let s = pose.key.sphere;
            let (n, k) = (counts[s], seen[s]);
            seen[s] += 1;
            // Pose k is taken when it is the first to reach the next of per_sphere even steps.
            if taken[s] < per_sphere && k * per_sphere.min(n) / n.max(1) >= taken[s] {
                taken[s] += 1;
                poses.push(*pose);
            }
        }
        Self {
            poses,
            spheres: self.spheres,
        }
    }
}

/// The poses a perfect campaign in `config`'s cell would record on an arm whose kinematics are
/// `truth`: the sweep grid (at most `limit` poses per sphere, as the campaign reduces it) on
/// each sphere planned as the campaign plans it ([`crate::campaign::sweep::plan_sphere`]),
/// each pose's joints from `truth`'s inverse kinematics with the TCP exactly on the sphere's
/// centre.
///
/// For planning (the identifiability of a grid before a campaign is run) and benchmarks;
/// unreachable poses are left out, as the campaign skips them.
pub fn ideal_sweep(
    config: &crate::config::Config,
    truth: &crate::model::RobotModel,
    limit: Option<usize>,
) -> Result<PoseSet, CalibError> {
    use crate::campaign::sweep;
    let planner_model = config.robot_model();
    let (_, arm_config) = planner_model
        .arm_angle(&config.process.home_joints)
        .map_err(|e| CalibError::Data(format!("the home posture has no arm angle: {e}")))?;
    let full_grid = sweep::ordered(&config.process.sweep, None);
    let grid = sweep::ordered(&config.process.sweep, limit);
    let mut poses = Vec::new();
    for (sphere, centre) in config.cell.sphere_centres.iter().enumerate() {
        let (approach, reach) = sweep::plan_sphere(
            &planner_model,
            centre,
            config.process.approach_height_mm,
            &grid,
            &full_grid,
            arm_config,
        );
        for (pose, _) in reach.iter().filter(|(_, reach)| reach.is_ok()) {
            let target =
                crate::model::Pose::from_parts((*centre).into(), pose.orientation(&approach));
            if let Ok(joints) = truth.inverse(&target, pose.arm_angle, arm_config) {
                poses.push(RecordedPose {
                    key: PoseKey {
                        sphere,
                        index: pose.index,
                    },
                    joints,
                    torque: JointVector::zeros(),
                });
            }
        }
    }
    let set = PoseSet {
        poses,
        spheres: config.cell.sphere_centres,
    };
    set.check()?;
    Ok(set)
}
