//! The paper's traditional calibration (Section 4.3) from a tracker's measurements: the base
//! and tool frames from the arcs ([`super::arcs`]), then the kinematics fitted to absolute
//! positions ([`super::absolute`]) in those frames. The tracker's campaign itself (the arcs
//! and Table 3's 284 configurations) is [`TrackerPlan`]; in a dry-run the simulator measures
//! it ([`super::pipeline::laser_in_simulator`]).

use nalgebra::Vector3;

use super::CalibError;
use super::absolute::{AbsoluteFit, absolute_columns, fit_absolute};
use super::arcs::{
    Arc, ArcFrames, FrameUncertainty, PlannedArc, frame_uncertainty, paper_arc_plan,
};
use super::identify::paper_parameters;
use super::validate::{Measurement, Spread, TABLE3, spread_configurations};
use crate::model::{JointVector, RobotModel};
use crate::store::{TrackerGroup, TrackerRow};

/// The paper's laser calibration set: 284 configurations spread like Table 3.
pub const PAPER_LASER_CONFIGURATIONS: usize = 284;

/// Redraws of the arcs' bootstrap.
pub const FRAME_REPLICATES: usize = 200;

/// A tracker campaign's configurations: the frames' arcs, then the calibration set.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerPlan {
    pub arcs: Vec<PlannedArc>,
    pub calibration: Vec<JointVector>,
}

impl TrackerPlan {
    /// The paper's campaign on `model` (the nominal one: what a user plans with): 150 + 153
    /// arc measurements and `count` configurations spread like `spread`, drawn with `seed`.
    pub fn new(model: &RobotModel, spread: &Spread, count: usize, seed: u64) -> Self {
        Self {
            arcs: paper_arc_plan(&model.limits.position),
            calibration: spread_configurations(model, spread, count, seed),
        }
    }

    /// The paper's: Table 3's 284 configurations.
    pub fn paper(model: &RobotModel, seed: u64) -> Self {
        Self::new(model, &TABLE3, PAPER_LASER_CONFIGURATIONS, seed)
    }

    /// The configurations in the order they are measured: each arc, then the calibration set.
    pub fn groups(&self) -> Vec<&[JointVector]> {
        self.arcs
            .iter()
            .map(|a| a.configurations.as_slice())
            .chain([self.calibration.as_slice()])
            .collect()
    }

    /// A file name for each group, in [`TrackerPlan::groups`]' order.
    pub fn group_names(&self) -> Vec<String> {
        self.arcs
            .iter()
            .enumerate()
            .map(|(k, a)| format!("arc{}-joint{}.csv", k + 1, a.joint + 1))
            .chain(["calibration.csv".to_owned()])
            .collect()
    }
}

/// A tracker campaign's measurements.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerMeasurements {
    pub arcs: Vec<Arc>,
    pub calibration: Vec<Measurement>,
}

impl TrackerMeasurements {
    /// From `plan`'s groups of measurements, in [`TrackerPlan::groups`]' order.
    pub fn from_groups(
        plan: &TrackerPlan,
        mut groups: Vec<Vec<Measurement>>,
    ) -> Result<Self, CalibError> {
        if groups.len() != plan.arcs.len() + 1 {
            return Err(CalibError::Data(format!(
                "the tracker campaign has {} groups of measurements, its plan {} arcs and the calibration set",
                groups.len(),
                plan.arcs.len()
            )));
        }
        let calibration = groups.pop().unwrap_or_default();
        Ok(Self {
            arcs: plan
                .arcs
                .iter()
                .zip(groups)
                .map(|(planned, measurements)| Arc {
                    joint: planned.joint,
                    measurements,
                })
                .collect(),
            calibration,
        })
    }
}

impl TrackerPlan {
    /// The plan's groups as the store keeps them.
    pub fn store_groups(&self) -> Vec<TrackerGroup> {
        self.arcs
            .iter()
            .map(|a| TrackerGroup {
                joint: Some(a.joint),
                configurations: a.configurations.clone(),
            })
            .chain([TrackerGroup {
                joint: None,
                configurations: self.calibration.clone(),
            }])
            .collect()
    }
}

impl TrackerMeasurements {
    /// A tracker campaign's store rows: each arc's recorded points and the calibration set's
    /// (skipped points left out).
    pub fn from_rows(rows: &[TrackerRow]) -> Self {
        let mut arcs: Vec<(usize, Arc)> = Vec::new();
        let mut calibration = Vec::new();
        for row in rows {
            let Some(measured) = &row.measured else {
                continue;
            };
            let measurement = Measurement {
                joints: measured.joints,
                position: measured.position_mm,
                torque: Some(measured.torque),
            };
            match row.joint {
                None => calibration.push(measurement),
                Some(joint) => match arcs.iter_mut().find(|(g, _)| *g == row.key.group) {
                    Some((_, arc)) => arc.measurements.push(measurement),
                    None => arcs.push((
                        row.key.group,
                        Arc {
                            joint,
                            measurements: vec![measurement],
                        },
                    )),
                },
            }
        }
        Self {
            arcs: arcs.into_iter().map(|(_, arc)| arc).collect(),
            calibration,
        }
    }
}

/// The laser calibration's result.
#[derive(Clone, Debug)]
pub struct LaserCalibration {
    pub frames: ArcFrames,
    /// The nominal chain's frames' standard deviations.
    pub uncertainty: FrameUncertainty,
    /// The nominal model placed in the frames from the arcs: the fit's start.
    pub placement: RobotModel,
    pub fit: AbsoluteFit,
    /// What the fit took, and why.
    pub reasons: Vec<String>,
    /// The paper's laser calibration for comparison: Table 2's 21 kinematic parameters, no
    /// compliance, in the same frames.
    pub paper_fit: AbsoluteFit,
}

impl LaserCalibration {
    /// The calibrated model, in the frames from the arcs.
    pub fn model(&self) -> RobotModel {
        self.fit.model(&self.placement)
    }

    /// The paper's laser calibration's model, in the frames from the arcs.
    pub fn paper_model(&self) -> RobotModel {
        self.paper_fit.model(&self.placement)
    }
}

/// The laser calibration of `measured`: frames from the arcs for `nominal`'s chain, then the
/// identifiable kinematics and the compliances of the joints whose torques change sign over
/// `compliance_torque_span_nm` (0: none), by Levenberg-Marquardt; and beside it the paper's
/// (Table 2's parameters alone).
pub fn laser_calibration(
    nominal: &RobotModel,
    measured: &TrackerMeasurements,
    compliance_torque_span_nm: f64,
    seed: u64,
) -> Result<LaserCalibration, CalibError> {
    let frames = ArcFrames::measure(&measured.arcs)?;
    let uncertainty = frame_uncertainty(
        &measured.arcs,
        &frames,
        &nominal.chain,
        FRAME_REPLICATES,
        seed,
    )?;
    let mut placement = nominal.clone();
    placement.base = frames.base_for(&nominal.chain);
    placement.tool = frames.tool_for(&nominal.chain);
    let (columns, reasons) =
        absolute_columns(&placement, &measured.calibration, compliance_torque_span_nm)?;
    let mut fit = fit_absolute(&placement, &measured.calibration, &columns)?;
    fit.reasons = reasons.clone();
    let paper_fit = fit_absolute(&placement, &measured.calibration, &paper_parameters())?;
    Ok(LaserCalibration {
        frames,
        uncertainty,
        placement,
        fit,
        reasons,
        paper_fit,
    })
}

/// How far frames are from the truth: the base's origin [mm] and rotation [rad] and the tool
/// [mm], each per axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameErrors {
    pub base_translation_mm: Vector3<f64>,
    pub base_rotation_rad: Vector3<f64>,
    pub tool_mm: Vector3<f64>,
}

impl FrameErrors {
    /// The frames the arcs give `truth`'s chain against `truth`'s own base and tool.
    pub fn of(frames: &ArcFrames, truth: &RobotModel) -> Self {
        let base = frames.base_for(&truth.chain);
        Self {
            base_translation_mm: base.translation.vector - truth.base.translation.vector,
            base_rotation_rad: (base.rotation * truth.base.rotation.inverse()).scaled_axis(),
            tool_mm: frames.tool_for(&truth.chain) - truth.tool,
        }
    }

    /// The largest error in standard deviations of `uncertainty`.
    pub fn worst_sigmas(&self, uncertainty: &FrameUncertainty) -> f64 {
        [
            (self.base_translation_mm, uncertainty.base_translation_mm),
            (self.base_rotation_rad, uncertainty.base_rotation_rad),
            (self.tool_mm, uncertainty.tool_mm),
        ]
        .iter()
        .flat_map(|(e, s)| (0..3).map(move |k| (e[k] / s[k]).abs()))
        .fold(0.0, f64::max)
    }
}
