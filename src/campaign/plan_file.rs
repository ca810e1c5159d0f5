//! Sphere plans: the poses a sphere campaign records, as data rather than the configured
//! grid. `selfcal plan spheres` writes one, `dry-run --plan FILE` and `ctl start --plan FILE`
//! run one, and an external controller pushes one over the API (StartCampaign's `plan`: the
//! paper's `getPose()`).
//!
//! ```toml
//! # Optional: how long each pose is held and recorded [s] (default: the configuration's
//! # process.record_hold_s).
//! record_hold_s = 0.25
//! # Each pose: rotations of the coupling about the base x, y, z axes and the arm angle [deg],
//! # applied to the sphere's approach orientation; recorded in the order given.
//! [[sphere]]
//! sphere = 1
//! poses_deg = [[-20.0, 0.0, 10.0, 0.0], [-20.0, 0.0, 10.0, 15.0]]
//! ```
//!
//! The approach orientation of each sphere is the campaign's own, chosen on the configured
//! grid (so a plan drawn from the grid couples as the full campaign does). A plan that is not
//! one (an unknown key, a pose that is not four finite angles within +-180 deg, a sphere the
//! cell does not have) is refused whole, naming the pose; a pose the robot cannot reach (a
//! joint limit, a singularity margin) is refused on its own, stored as skipped with its reason
//! before the robot moves.
//!
//! A plan may set its own recording length: the pose's mean joints are what the fit uses, and
//! a seated coupling holds the TCP on the sphere's centre from the recording's first sample,
//! so its length only averages the encoders' noise (docs/PERFORMANCE.md, "Dwell times"). A
//! plan for a robot-time budget spends that time on poses rather than on the paper's 1 s.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::sweep::{self, SweepPose};
use crate::config::{RECORD_HOLD_RANGE_S, SweepGrid};
use crate::store::{PlannedPose, PoseKey, PoseRow};

/// The most poses a sphere's plan may have: 16 times the paper's grid, hours of robot time.
pub const MAX_POSES_PER_SPHERE: usize = 10_000;

/// The largest rotation or arm angle a plan may ask for [deg]: beyond, an angle names the
/// same pose as one within.
pub const MAX_ANGLE_DEG: f64 = 180.0;

/// Why a plan was refused.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("cannot read or write the plan {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin} is not a sphere plan: {message}")]
    Invalid { origin: String, message: String },
}

/// The poses of each of the three spheres, in the order they are recorded; a pose's
/// [`SweepPose::index`] is its place in its sphere's list.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepPlan {
    /// Where it came from ("the plan file x.toml", "a plan pushed over the API"): the store
    /// keeps it with the campaign.
    pub origin: String,
    pub spheres: [Vec<SweepPose>; 3],
    /// How long each pose is held and recorded [s]; `None`: the configured
    /// `process.record_hold_s`.
    pub record_hold_s: Option<f64>,
}

/// One pose as a plan gives it: 1-based sphere, rotations about the base axes and arm angle
/// [rad].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanPose {
    pub sphere: usize,
    pub rotation: [f64; 3],
    pub arm_angle: f64,
}

impl SweepPlan {
    /// Checks and groups `poses` by sphere, keeping their order within each; `origin` names
    /// the plan in errors ("the plan file x.toml", "the pushed plan").
    pub fn from_poses(
        origin: &str,
        poses: impl IntoIterator<Item = PlanPose>,
    ) -> Result<Self, PlanError> {
        let refused = |message: String| PlanError::Invalid {
            origin: origin.to_owned(),
            message,
        };
        let mut spheres: [Vec<SweepPose>; 3] = Default::default();
        for (k, pose) in poses.into_iter().enumerate() {
            let at = |k: usize| format!("pose {} (sphere {})", k + 1, pose.sphere);
            if !(1..=3).contains(&pose.sphere) {
                return Err(refused(format!(
                    "pose {}: sphere {}, but the cell's spheres are 1, 2 and 3",
                    k + 1,
                    pose.sphere
                )));
            }
            let angles = [
                ("rotation about x", pose.rotation[0]),
                ("rotation about y", pose.rotation[1]),
                ("rotation about z", pose.rotation[2]),
                ("arm angle", pose.arm_angle),
            ];
            for (name, value) in angles {
                if !value.is_finite() {
                    return Err(refused(format!("{}: its {name} is not a number", at(k))));
                }
                if value.to_degrees().abs() > MAX_ANGLE_DEG {
                    return Err(refused(format!(
                        "{}: its {name} of {:.3} deg is beyond +-{MAX_ANGLE_DEG} deg",
                        at(k),
                        value.to_degrees()
                    )));
                }
            }
            let list = &mut spheres[pose.sphere - 1];
            if list.len() == MAX_POSES_PER_SPHERE {
                return Err(refused(format!(
                    "sphere {} has more than {MAX_POSES_PER_SPHERE} poses",
                    pose.sphere
                )));
            }
            list.push(SweepPose {
                index: list.len(),
                rotation: pose.rotation,
                arm_angle: pose.arm_angle,
            });
        }
        if spheres.iter().all(Vec::is_empty) {
            return Err(refused("it has no pose".into()));
        }
        Ok(Self {
            origin: origin.to_owned(),
            spheres,
            record_hold_s: None,
        })
    }

    /// The plan with each pose held and recorded for `record_hold_s` (`None`: as configured);
    /// refused outside [`RECORD_HOLD_RANGE_S`].
    pub fn with_record_hold_s(self, record_hold_s: Option<f64>) -> Result<Self, PlanError> {
        if let Some(hold) = record_hold_s {
            let (lo, hi) = RECORD_HOLD_RANGE_S;
            if !(lo..=hi).contains(&hold) {
                return Err(PlanError::Invalid {
                    origin: self.origin,
                    message: format!(
                        "a recording of {hold} s a pose: give {lo} to {hi} s (at least 10 samples at 1 kHz)"
                    ),
                });
            }
        }
        Ok(Self {
            record_hold_s,
            ..self
        })
    }

    /// The configured grid's campaign as a plan: the serpentine of the whole grid, or
    /// `limit` poses a sphere spread over it, the same on every sphere.
    pub fn from_grid(grid: &SweepGrid, limit: Option<usize>) -> Self {
        let poses: Vec<SweepPose> = sweep::ordered(grid, limit)
            .into_iter()
            .enumerate()
            .map(|(index, pose)| SweepPose { index, ..pose })
            .collect();
        Self {
            origin: "the configured grid".to_owned(),
            spheres: [poses.clone(), poses.clone(), poses],
            record_hold_s: None,
        }
    }

    /// The plan a store holds, from its pose rows (in sphere and index order) and the origin
    /// and recording length it keeps.
    pub fn from_rows(origin: &str, record_hold_s: Option<f64>, rows: &[PoseRow]) -> Self {
        let mut spheres: [Vec<SweepPose>; 3] = Default::default();
        for row in rows.iter().filter(|row| row.planned.key.sphere < 3) {
            spheres[row.planned.key.sphere].push(SweepPose {
                index: row.planned.key.index,
                rotation: row.planned.rotation,
                arm_angle: row.planned.arm_angle,
            });
        }
        for list in &mut spheres {
            list.sort_by_key(|pose| pose.index);
        }
        Self {
            origin: origin.to_owned(),
            spheres,
            record_hold_s,
        }
    }

    /// The poses as they are listed (1-based spheres).
    pub fn poses(&self) -> impl Iterator<Item = PlanPose> + '_ {
        self.spheres.iter().enumerate().flat_map(|(s, list)| {
            list.iter().map(move |pose| PlanPose {
                sphere: s + 1,
                rotation: pose.rotation,
                arm_angle: pose.arm_angle,
            })
        })
    }

    /// The plan's rows for the store.
    pub fn planned_poses(&self) -> Vec<PlannedPose> {
        self.spheres
            .iter()
            .enumerate()
            .flat_map(|(sphere, list)| {
                list.iter().map(move |pose| PlannedPose {
                    key: PoseKey {
                        sphere,
                        index: pose.index,
                    },
                    rotation: pose.rotation,
                    arm_angle: pose.arm_angle,
                })
            })
            .collect()
    }

    /// Poses over all spheres.
    pub fn len(&self) -> usize {
        self.spheres.iter().map(Vec::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct RawPlan {
    // Before the [[sphere]] tables: TOML writes a table's plain values first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    record_hold_s: Option<f64>,
    #[serde(default)]
    sphere: Vec<RawSphere>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct RawSphere {
    sphere: usize,
    poses_deg: Vec<Vec<f64>>,
}

const HEADER: &str = "# A sphere plan (docs/CALIBRATION.md, \"Plans\"): per sphere, the poses in the order they are\n# recorded, each [rotation about the base x, y, z, arm angle] in degrees, applied to the\n# sphere's approach orientation; record_hold_s, when given, is each pose's recording [s].\n";

/// Writes `plan` to `path` (whole, through a temporary file).
pub fn write_plan(path: &Path, plan: &SweepPlan) -> Result<(), PlanError> {
    let raw = RawPlan {
        record_hold_s: plan.record_hold_s,
        sphere: plan
            .spheres
            .iter()
            .enumerate()
            .filter(|(_, list)| !list.is_empty())
            .map(|(s, list)| RawSphere {
                sphere: s + 1,
                poses_deg: list
                    .iter()
                    .map(|pose| {
                        let [x, y, z] = pose.rotation.map(f64::to_degrees);
                        vec![x, y, z, pose.arm_angle.to_degrees()]
                    })
                    .collect(),
            })
            .collect(),
    };
    let io = |source| PlanError::Io {
        path: path.display().to_string(),
        source,
    };
    let text = toml::to_string(&raw).map_err(|e| io(std::io::Error::other(e)))?;
    let temporary = path.with_extension("toml.partial");
    crate::files::write(&temporary, format!("{HEADER}{text}")).map_err(io)?;
    std::fs::rename(&temporary, path).map_err(io)
}

/// Reads a sphere plan file.
pub fn read_plan(path: &Path) -> Result<SweepPlan, PlanError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlanError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_plan(&format!("the plan file {}", path.display()), &text)
}

/// Parses a sphere plan's text; `origin` names it in errors.
pub fn parse_plan(origin: &str, text: &str) -> Result<SweepPlan, PlanError> {
    let refused = |message: String| PlanError::Invalid {
        origin: origin.to_owned(),
        message,
    };
    let table: toml::Table = toml::from_str(text).map_err(|e| refused(e.to_string()))?;
    if table.contains_key("group") {
        return Err(refused(
            "it is a tracker plan ([[group]] of joint configurations): run it with dry-run --tracker --plan".into(),
        ));
    }
    let raw: RawPlan = toml::from_str(text).map_err(|e| refused(e.to_string()))?;
    let mut seen = [false; 3];
    let mut poses = Vec::new();
    for entry in &raw.sphere {
        if (1..=3).contains(&entry.sphere) && std::mem::replace(&mut seen[entry.sphere - 1], true) {
            return Err(refused(format!(
                "sphere {} is listed twice: give each sphere's poses in one [[sphere]]",
                entry.sphere
            )));
        }
        for (k, pose) in entry.poses_deg.iter().enumerate() {
            let &[x, y, z, arm] = pose.as_slice() else {
                return Err(refused(format!(
                    "sphere {} pose {}: {} angles, not 4 (rotations about x, y, z and the arm angle)",
                    entry.sphere,
                    k + 1,
                    pose.len()
                )));
            };
            poses.push(PlanPose {
                sphere: entry.sphere,
                rotation: [x, y, z].map(f64::to_radians),
                arm_angle: arm.to_radians(),
            });
        }
    }
    SweepPlan::from_poses(origin, poses)?.with_record_hold_s(raw.record_hold_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::campaign::sweep::test_grid as grid;

    #[test]
    fn a_plan_round_trips_through_its_file_in_its_order() {
        let plan = SweepPlan::from_grid(&grid(), Some(27));
        assert_eq!(plan.len(), 81);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plan.toml");
        write_plan(&path, &plan).unwrap();
        let back = read_plan(&path).unwrap();
        assert_eq!(back.record_hold_s, None);
        assert!(
            !std::fs::read_to_string(&path)
                .unwrap()
                .contains("record_hold_s =")
        );
        assert_eq!(back.spheres.each_ref().map(Vec::len), [27; 3]);
        for (a, b) in back.poses().zip(plan.poses()) {
            assert_eq!(a.sphere, b.sphere);
            for (u, v) in a.rotation.iter().zip(&b.rotation) {
                assert!((u - v).abs() < 1e-12, "{a:?} {b:?}");
            }
            assert!((a.arm_angle - b.arm_angle).abs() < 1e-12);
        }
        assert!(
            back.spheres[1]
                .iter()
                .enumerate()
                .all(|(k, p)| p.index == k)
        );
    }

    #[test]
    fn a_plans_recording_length_round_trips_through_its_file() {
        let plan = SweepPlan::from_grid(&grid(), Some(5))
            .with_record_hold_s(Some(0.25))
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plan.toml");
        write_plan(&path, &plan).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\nrecord_hold_s = 0.25\n"), "{text}");
        let back = read_plan(&path).unwrap();
        assert_eq!(back.record_hold_s, Some(0.25));
        assert_eq!(back.len(), 15);
        let text =
            "record_hold_s = 2.0\n[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n";
        assert_eq!(
            parse_plan("the plan", text).unwrap().record_hold_s,
            Some(2.0)
        );
    }

    #[test]
    fn a_plan_keeps_each_spheres_order_when_the_spheres_interleave() {
        let pose = |sphere, x: f64| PlanPose {
            sphere,
            rotation: [x.to_radians(), 0.0, 0.0],
            arm_angle: 0.0,
        };
        let plan = SweepPlan::from_poses(
            "test",
            [pose(2, 5.0), pose(1, 1.0), pose(2, -5.0), pose(2, 7.0)],
        )
        .unwrap();
        assert_eq!(plan.spheres[0].len(), 1);
        assert!(plan.spheres[2].is_empty());
        let xs: Vec<f64> = plan.spheres[1]
            .iter()
            .map(|p| p.rotation[0].to_degrees().round())
            .collect();
        assert_eq!(xs, [5.0, -5.0, 7.0]);
        assert_eq!(
            plan.planned_poses()[3].key,
            PoseKey {
                sphere: 1,
                index: 2
            }
        );
    }

    #[test]
    fn the_store_gives_back_the_plan_it_was_given() {
        let plan = SweepPlan::from_grid(&grid(), Some(9))
            .with_record_hold_s(Some(0.5))
            .unwrap();
        let rows: Vec<PoseRow> = plan
            .planned_poses()
            .into_iter()
            .rev()
            .map(|planned| PoseRow {
                planned,
                status: crate::store::PoseStatus::Pending,
                attempts: 0,
                reason: None,
            })
            .collect();
        assert_eq!(SweepPlan::from_rows(&plan.origin, Some(0.5), &rows), plan);
    }

    fn refused(text: &str) -> String {
        match parse_plan("the plan", text) {
            Ok(plan) => panic!("{text}: accepted as {plan:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_text_that_is_not_a_plan_is_refused_saying_where() {
        for (text, why) in [
            ("", "it has no pose"),
            ("[[sphere]]\nsphere = 1\nposes_deg = []\n", "it has no pose"),
            (
                "[[sphere]]\nsphere = 1\nposes_deg = [[1.0, 2.0, 3.0]]\n",
                "sphere 1 pose 1: 3 angles, not 4",
            ),
            (
                "[[sphere]]\nsphere = 2\nposes_deg = [[0.0, 0.0, 0.0, 0.0], [0.0, nan, 0.0, 0.0]]\n",
                "pose 2 (sphere 2): its rotation about y is not a number",
            ),
            (
                "[[sphere]]\nsphere = 3\nposes_deg = [[0.0, 0.0, 0.0, 190.0]]\n",
                "pose 1 (sphere 3): its arm angle of 190.000 deg is beyond +-180 deg",
            ),
            (
                "[[sphere]]\nsphere = 4\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "sphere 4, but the cell's spheres are 1, 2 and 3",
            ),
            (
                "[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "sphere 1 is listed twice",
            ),
            (
                "[[sphere]]\nsphere = 1\nposes = [[0.0, 0.0, 0.0, 0.0]]\n",
                "unknown field `poses`",
            ),
            (
                "[[group]]\nq_deg = [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]\n",
                "it is a tracker plan",
            ),
            (
                "record_hold_s = 0.001\n[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "a recording of 0.001 s a pose: give 0.01 to 600 s",
            ),
            (
                "record_hold_s = nan\n[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "a recording of NaN s a pose",
            ),
            (
                "record_hold_s = -1.0\n[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "a recording of -1 s a pose",
            ),
            (
                "record_hold_s = 1000.0\n[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "a recording of 1000 s a pose",
            ),
        ] {
            let message = refused(text);
            assert!(message.contains(why), "{text}: {message}");
            assert!(
                message.starts_with("the plan is not a sphere plan"),
                "{message}"
            );
        }
    }

    #[test]
    fn a_sphere_of_more_poses_than_the_limit_is_refused() {
        let poses = (0..=MAX_POSES_PER_SPHERE).map(|_| PlanPose {
            sphere: 1,
            rotation: [0.0; 3],
            arm_angle: 0.0,
        });
        let message = SweepPlan::from_poses("the pushed plan", poses)
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("sphere 1 has more than 10000 poses"),
            "{message}"
        );
    }
}
