//! Tracker plans as files: the configurations a tracker campaign measures, written by
//! `selfcal plan tracker` and run by `selfcal dry-run --tracker --plan FILE`, checked before
//! the robot moves.
//!
//! ```toml
//! # Groups are measured in order; each is an arc (one joint turning, `arc_joint` 1, 2, 5, 6
//! # or 7) or, without `arc_joint`, configurations for the laser calibration.
//! [[group]]
//! arc_joint = 1
//! q_deg = [[-153.0, 45.0, 0.0, -60.0, 0.0, 45.0, 0.0], [-148.8, 45.0, 0.0, -60.0, 0.0, 45.0, 0.0]]
//!
//! [[group]]
//! q_deg = [[12.5, 40.1, -3.0, -71.2, 8.4, 55.0, 1.0]]
//! ```
//!
//! A file that is not a plan (an unknown key, a configuration that is not seven finite
//! numbers, an arc that turns more than its joint) is refused whole. A configuration the
//! robot cannot take (beyond a joint limit) is refused on its own, with its reason, and stored
//! as skipped before the robot moves; the rest run.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::CalibError;
use super::arcs::PlannedArc;
use super::laser::TrackerPlan;
use crate::model::{JOINTS, JointVector};
use crate::store::{PointKey, TrackerGroup};

/// How far inside a joint limit a configuration must stay [deg]: the controller stops a
/// joint short of its limit.
pub const LIMIT_MARGIN_DEG: f64 = 0.5;

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct RawPlan {
    #[serde(default)]
    group: Vec<RawGroup>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct RawGroup {
    #[serde(skip_serializing_if = "Option::is_none")]
    arc_joint: Option<usize>,
    q_deg: Vec<Vec<f64>>,
}

/// The joints an arc may turn (1-based, as the file names them).
const ARC_JOINTS: [usize; 5] = [1, 2, 5, 6, 7];

/// Writes `plan` to `path` (whole, through a temporary file).
pub fn write_plan(path: &Path, plan: &TrackerPlan) -> Result<(), CalibError> {
    let degrees = |q: &JointVector| q.iter().map(|v| v.to_degrees()).collect::<Vec<f64>>();
    let raw = RawPlan {
        group: plan
            .arcs
            .iter()
            .map(|arc| RawGroup {
                arc_joint: Some(arc.joint + 1),
                q_deg: arc.configurations.iter().map(degrees).collect(),
            })
            .chain([RawGroup {
                arc_joint: None,
                q_deg: plan.calibration.iter().map(degrees).collect(),
            }])
            .collect(),
    };
    let text = toml::to_string(&raw).map_err(|e| CalibError::Data(e.to_string()))?;
    let header = "# A tracker plan (docs/TRACKER.md): groups measured in order, each an arc of one joint\n# (arc_joint 1, 2, 5, 6 or 7) or, without arc_joint, configurations for the laser\n# calibration; joint angles in degrees.\n";
    let io = |source| CalibError::Io {
        path: path.display().to_string(),
        source,
    };
    let temporary = path.with_extension("toml.partial");
    crate::files::write(&temporary, format!("{header}{text}")).map_err(io)?;
    std::fs::rename(&temporary, path).map_err(io)
}

/// Reads a plan file; the arcs in the file's order, the calibration groups joined in theirs.
pub fn read_plan(path: &Path) -> Result<TrackerPlan, CalibError> {
    let name = path.display().to_string();
    let refused = |message: String| CalibError::Measurements {
        path: name.clone(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|source| CalibError::Io {
        path: name.clone(),
        source,
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| refused(e.to_string()))?;
    if table.contains_key("sphere") {
        return Err(refused(
            "it is a sphere plan ([[sphere]] of coupled poses): run it with dry-run --plan, without --tracker".into(),
        ));
    }
    let raw: RawPlan = toml::from_str(&text).map_err(|e| refused(e.to_string()))?;
    let groups: Vec<PlanGroup> = raw
        .group
        .into_iter()
        .map(|group| PlanGroup {
            arc_joint: group.arc_joint,
            configurations_rad: group
                .q_deg
                .iter()
                .map(|q| q.iter().map(|v| v.to_radians()).collect())
                .collect(),
        })
        .collect();
    plan_from_groups(&groups).map_err(refused)
}

/// Most configurations a tracker plan may hold: the paper's campaign has 587 (303 on arcs,
/// 284 for the calibration); a hundred times that is a mistake, not a campaign.
pub const MAX_TRACKER_POINTS: usize = 60_000;

/// One group of a tracker plan as a file or a client gives it: an arc of `arc_joint`
/// (1-based) or, `None`, configurations for the laser calibration; joint angles in rad.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanGroup {
    pub arc_joint: Option<usize>,
    pub configurations_rad: Vec<Vec<f64>>,
}

/// The plan of `groups`, checked whole: the arcs in the given order, the calibration groups
/// joined in theirs; `Err` names the group and configuration that is not one.
pub fn plan_from_groups(groups: &[PlanGroup]) -> Result<TrackerPlan, String> {
    if groups.is_empty() {
        return Err("the plan has no [[group]]".into());
    }
    let points: usize = groups.iter().map(|g| g.configurations_rad.len()).sum();
    if points > MAX_TRACKER_POINTS {
        return Err(format!(
            "the plan has {points} configurations, more than {MAX_TRACKER_POINTS}"
        ));
    }
    let mut plan = TrackerPlan {
        arcs: Vec::new(),
        calibration: Vec::new(),
    };
    for (g, group) in groups.iter().enumerate() {
        let at = |k: usize| format!("group {} configuration {}", g + 1, k + 1);
        let mut configurations = Vec::with_capacity(group.configurations_rad.len());
        for (k, q) in group.configurations_rad.iter().enumerate() {
            if q.len() != JOINTS {
                return Err(format!("{}: {} joint angles, not {JOINTS}", at(k), q.len()));
            }
            if let Some(j) = q.iter().position(|v| !v.is_finite()) {
                return Err(format!("{}: joint {} is not a number", at(k), j + 1));
            }
            configurations.push(JointVector::from_column_slice(q));
        }
        if configurations.is_empty() {
            return Err(format!("group {} has no configuration", g + 1));
        }
        match group.arc_joint {
            None => plan.calibration.extend(configurations),
            Some(joint) if ARC_JOINTS.contains(&joint) => {
                let first = configurations[0];
                for (k, q) in configurations.iter().enumerate() {
                    if let Some(other) =
                        (0..JOINTS).find(|&j| j != joint - 1 && (q[j] - first[j]).abs() > 1e-9)
                    {
                        return Err(format!(
                            "{}: joint {} moves in joint {joint}'s arc (an arc turns one joint, the others held)",
                            at(k),
                            other + 1
                        ));
                    }
                }
                plan.arcs.push(PlannedArc {
                    joint: joint - 1,
                    configurations,
                });
            }
            Some(joint) => {
                return Err(format!(
                    "group {}: arc_joint {joint} tells neither frame anything: arcs turn joints 1, 2, 5, 6 or 7",
                    g + 1
                ));
            }
        }
    }
    Ok(plan)
}

/// The configurations of `groups` the robot cannot take within `limits` (rad, symmetric), by
/// their key, with the reason.
pub fn refusals(groups: &[TrackerGroup], limits: &[f64; JOINTS]) -> Vec<(PointKey, String)> {
    let mut refused = Vec::new();
    for (group, g) in groups.iter().enumerate() {
        for (point, q) in g.configurations.iter().enumerate() {
            for j in 0..JOINTS {
                let allowed = limits[j] - LIMIT_MARGIN_DEG.to_radians();
                if q[j].abs() > allowed {
                    refused.push((
                        PointKey { group, point },
                        format!(
                            "refused before the robot moved: joint {} at {:.2} deg is beyond its limit of {:.2} deg less {LIMIT_MARGIN_DEG} deg",
                            j + 1,
                            q[j].to_degrees(),
                            limits[j].to_degrees()
                        ),
                    ));
                    break;
                }
            }
        }
    }
    refused
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::RobotModel;

    #[test]
    fn a_plan_round_trips_through_its_file() {
        let model = RobotModel::iiwa7_nominal();
        let plan = TrackerPlan::paper(&model, 3);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plan.toml");
        write_plan(&path, &plan).unwrap();
        let back = read_plan(&path).unwrap();
        assert_eq!(back.arcs.len(), plan.arcs.len());
        assert_eq!(back.groups().concat().len(), plan.groups().concat().len());
        for (a, b) in back
            .groups()
            .concat()
            .iter()
            .zip(plan.groups().concat().iter())
        {
            assert!((a - b).amax() < 1e-12);
        }
        assert!(refusals(&back.store_groups(), &model.limits.position).is_empty());
    }

    fn refused(text: &str) -> String {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plan.toml");
        std::fs::write(&path, text).unwrap();
        match read_plan(&path) {
            Ok(plan) => panic!("{text}: accepted as {plan:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_file_that_is_not_a_plan_is_refused_saying_where() {
        let q = "[0.0, 10.0, 0.0, -60.0, 0.0, 45.0, 0.0]";
        for (text, why) in [
            ("", "no [[group]]"),
            (
                "[[group]]\nq_deg = [[1.0, 2.0]]\n",
                "group 1 configuration 1: 2 joint angles",
            ),
            (
                &format!("[[group]]\nq_deg = [{q}, [0.0, 10.0, 0.0, -60.0, nan, 45.0, 0.0]]\n"),
                "group 1 configuration 2: joint 5 is not a number",
            ),
            (
                &format!(
                    "[[group]]\narc_joint = 2\nq_deg = [{q}, [1.0, 20.0, 0.0, -60.0, 0.0, 45.0, 0.0]]\n"
                ),
                "configuration 2: joint 1 moves in joint 2's arc",
            ),
            (
                &format!("[[group]]\narc_joint = 3\nq_deg = [{q}]\n"),
                "arc_joint 3 tells neither",
            ),
            (&format!("[[group]]\nq = [{q}]\n"), "unknown field `q`"),
            ("[[group]]\nq_deg = []\n", "group 1 has no configuration"),
            (
                "[[sphere]]\nsphere = 1\nposes_deg = [[0.0, 0.0, 0.0, 0.0]]\n",
                "it is a sphere plan",
            ),
        ] {
            let message = refused(text);
            assert!(message.contains(why), "{text}: {message}");
        }
    }

    #[test]
    fn a_pushed_plan_is_checked_as_a_file_is_and_bounded_in_size() {
        let q = vec![0.0, 0.2, 0.0, -1.0, 0.0, 0.8, 0.0];
        let group = |arc_joint, n: usize| PlanGroup {
            arc_joint,
            configurations_rad: vec![q.clone(); n],
        };
        let plan = plan_from_groups(&[group(Some(7), 3), group(None, 2)]).unwrap();
        assert_eq!((plan.arcs.len(), plan.arcs[0].joint), (1, 6));
        assert_eq!(plan.calibration.len(), 2);
        assert!(
            (plan.calibration[0][5] - 0.8).abs() < 1e-15,
            "radians as given"
        );
        let too_many = plan_from_groups(&[group(None, MAX_TRACKER_POINTS + 1)]).unwrap_err();
        assert!(too_many.contains("more than 60000"), "{too_many}");
        assert!(plan_from_groups(&[group(None, MAX_TRACKER_POINTS)]).is_ok());
        assert!(plan_from_groups(&[]).unwrap_err().contains("no [[group]]"));
    }

    #[test]
    fn a_configuration_beyond_a_limit_is_refused_alone_with_its_reason() {
        let model = RobotModel::iiwa7_nominal();
        let mut plan = TrackerPlan::paper(&model, 3);
        plan.calibration[7][3] = 119.8f64.to_radians();
        let refused = refusals(&plan.store_groups(), &model.limits.position);
        assert_eq!(refused.len(), 1, "{refused:?}");
        let (key, reason) = &refused[0];
        assert_eq!(
            *key,
            PointKey {
                group: plan.arcs.len(),
                point: 7
            }
        );
        assert!(
            reason.contains("joint 4 at 119.80 deg is beyond its limit of 120.00 deg"),
            "{reason}"
        );
    }
}
