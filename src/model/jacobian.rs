//! Analytic Jacobians: of the TCP twist in the joints, and of the TCP position in the kinematic
//! parameters that calibration identifies.
//!
//! Both come from the frames of one forward pass. Each parameter moves the TCP as a rigid motion
//! about a known axis: a twist `alpha_{i-1}` rotates about the parent frame's x axis through its
//! origin, `a_{i-1}` slides along that axis, `theta_i` rotates about joint `i`'s z axis, `d_i`
//! slides along it. So every column is an axis or an axis crossed with a lever arm.

use nalgebra::{Cholesky, Matrix6, SMatrix, Vector3, Vector6};

use super::correction::CorrectionTerm;
use super::{JOINTS, JointVector, MdhChain, Pose, RobotModel};

/// Geometric Jacobian of the TCP in the world frame: rows are linear velocity [mm/rad] then
/// angular velocity [rad/rad], columns the joints.
pub type JointJacobian = SMatrix<f64, 6, JOINTS>;

/// Regularisation of `J J^T` (linear rows in m/rad) in [`wrench_for_torque`]: far below its
/// eigenvalues anywhere but at a singularity, where it keeps the solve finite.
const STATICS_DAMPING: f64 = 1e-9;

/// `jacobian` with its linear rows in m/rad: the units in which its transpose maps a wrench in
/// N and Nm to joint torques in Nm, and in which `J J^T` is well scaled.
pub fn in_metres(jacobian: &JointJacobian) -> JointJacobian {
    let mut scaled = *jacobian;
    scaled.fixed_rows_mut::<3>(0).scale_mut(1e-3);
    scaled
}

/// The wrench at the TCP (the Jacobian's frame: force [N], then moment [Nm]) whose torques
/// through `jacobian` (linear rows in mm/rad) come closest to `torque` [Nm], least squares;
/// zero when `J J^T` cannot be factored. What a joint torque exerts at the TCP, and what an
/// external wrench is estimated from joint torques.
pub fn wrench_for_torque(jacobian: &JointJacobian, torque: &JointVector) -> Vector6<f64> {
    let metres = in_metres(jacobian);
    let mut gram = Matrix6::identity() * STATICS_DAMPING;
    for column in metres.column_iter() {
        gram.syger(1.0, &column, &column, 1.0);
    }
    Cholesky::new(gram).map_or(Vector6::zeros(), |cholesky| {
        cholesky.solve(&(metres * torque))
    })
}

/// `torque` less what it exerts at the TCP: the part that moves only the null space.
pub fn null_space_part(jacobian: &JointJacobian, torque: &JointVector) -> JointVector {
    torque - in_metres(jacobian).tr_mul(&wrench_for_torque(jacobian, torque))
}

/// Number of MDH parameters: four per joint.
pub const MDH_PARAMETERS: usize = 4 * JOINTS;
/// Columns of the parameter Jacobian: 28 MDH, 3 tool translation, 3 base translation,
/// 3 base rotation.
pub const PARAMETERS: usize = MDH_PARAMETERS + 9;
/// First column of the tool translation (x, y, z in the flange frame).
pub const TOOL_COLUMN: usize = MDH_PARAMETERS;
/// First column of the base translation (x, y, z in the world frame).
pub const BASE_TRANSLATION_COLUMN: usize = MDH_PARAMETERS + 3;
/// First column of the base rotation: a small rotation vector about the world x, y, z axes,
/// applied on the left of the base pose (`base' = Rot(omega) base`, about the base origin).
pub const BASE_ROTATION_COLUMN: usize = MDH_PARAMETERS + 6;

/// First of seven unknowns beyond the kinematic parameters (no column of
/// [`ParameterJacobian`]): the joints' compliances a calibration may fit [rad/Nm], the corrected
/// joint angle being the reported one plus compliance times the joint's measured torque.
pub const COMPLIANCE_COLUMN: usize = PARAMETERS;
/// First of seven more: the sine coefficient of each joint's gear error once per output turn
/// [rad], the corrected joint angle being the reported one plus `s sin q + c cos q`.
pub const GEAR_SINE_COLUMN: usize = PARAMETERS + JOINTS;
/// First of the seven cosine coefficients (after [`GEAR_SINE_COLUMN`]) [rad].
pub const GEAR_COSINE_COLUMN: usize = PARAMETERS + 2 * JOINTS;
/// Every unknown a calibration may fit: the parameters, the compliances and the gear errors.
pub const UNKNOWNS: usize = PARAMETERS + 3 * JOINTS;

/// The joint-correction term a calibration column stands for, and its joint (0-based); `None`
/// for the kinematic parameters.
pub fn correction_term(column: usize) -> Option<(CorrectionTerm, usize)> {
    match column {
        c if !(COMPLIANCE_COLUMN..UNKNOWNS).contains(&c) => None,
        c if c >= GEAR_COSINE_COLUMN => Some((CorrectionTerm::GearCosine, c - GEAR_COSINE_COLUMN)),
        c if c >= GEAR_SINE_COLUMN => Some((CorrectionTerm::GearSine, c - GEAR_SINE_COLUMN)),
        c => Some((CorrectionTerm::Compliance, c - COMPLIANCE_COLUMN)),
    }
}

/// TCP position Jacobian in the kinematic parameters, in the world frame [mm per mm or rad].
pub type ParameterJacobian = SMatrix<f64, 3, PARAMETERS>;

/// Column of MDH parameter `field` (0 alpha, 1 a, 2 theta, 3 d) of row `row` (0-based).
pub const fn mdh_column(row: usize, field: usize) -> usize {
    4 * row + field
}

/// The column a name of [`parameter_name`] stands for (the MDH parameters, the tool's
/// translation and the compliances; the base's columns are not calibration unknowns).
pub fn column_of_name(name: &str) -> Option<usize> {
    (0..MDH_PARAMETERS + 3)
        .chain(COMPLIANCE_COLUMN..UNKNOWNS)
        .find(|&c| parameter_name(c) == name)
}

/// Name of a parameter column, in the paper's notation: row `r` holds `alpha{r}`, `a{r}`,
/// `theta{r+1}`, `d{r+1}` (so "a6" is the length in the last row, "d6" the offset of joint 6).
pub fn parameter_name(column: usize) -> String {
    const TOOL: [&str; 3] = ["tool_x", "tool_y", "tool_z"];
    const BASE: [&str; 6] = [
        "base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz",
    ];
    match column {
        c if c < MDH_PARAMETERS => {
            let (row, field) = (c / 4, c % 4);
            match field {
                0 => format!("alpha{row}"),
                1 => format!("a{row}"),
                2 => format!("theta{}", row + 1),
                _ => format!("d{}", row + 1),
            }
        }
        c if c < BASE_TRANSLATION_COLUMN => TOOL[c - TOOL_COLUMN].to_owned(),
        c if c < PARAMETERS => BASE[c - BASE_TRANSLATION_COLUMN].to_owned(),
        c if c < GEAR_SINE_COLUMN => format!("compliance{}", c - COMPLIANCE_COLUMN + 1),
        c if c < GEAR_COSINE_COLUMN => format!("gear_sin{}", c - GEAR_SINE_COLUMN + 1),
        c if c < UNKNOWNS => format!("gear_cos{}", c - GEAR_COSINE_COLUMN + 1),
        _ => format!("parameter{column}"),
    }
}

/// Unit of a parameter column's value as a fit reports it: angles in rad, lengths in mm,
/// compliances in rad/Nm, gear errors in rad.
pub fn parameter_unit(column: usize) -> &'static str {
    match column {
        c if c < MDH_PARAMETERS && c % 2 == 0 => "rad",
        c if c < BASE_ROTATION_COLUMN => "mm",
        c if c < PARAMETERS => "rad",
        c if c < GEAR_SINE_COLUMN => "rad/Nm",
        _ => "rad",
    }
}

/// Geometric Jacobian of a point moving with the last of `frames`: column `j` is
/// `[z_j x (point - o_j); z_j]`, in whatever frame `frames` and `point` are given.
pub fn geometric_jacobian(frames: &[Pose; JOINTS], point: &Vector3<f64>) -> JointJacobian {
    let mut jacobian = JointJacobian::zeros();
    for (j, frame) in frames.iter().enumerate() {
        let axis = frame.rotation.matrix().column(2).into_owned();
        let lever = point - frame.translation.vector;
        jacobian
            .fixed_view_mut::<3, 1>(0, j)
            .copy_from(&axis.cross(&lever));
        jacobian.fixed_view_mut::<3, 1>(3, j).copy_from(&axis);
    }
    jacobian
}

impl MdhChain {
    /// Geometric Jacobian of the flange in the base frame.
    pub fn flange_jacobian(&self, q: &JointVector) -> JointJacobian {
        let frames = self.frames(q);
        geometric_jacobian(&frames, &frames[JOINTS - 1].translation.vector)
    }
}

impl RobotModel {
    /// Geometric Jacobian of the TCP in the world frame.
    pub fn joint_jacobian(&self, q: &JointVector) -> JointJacobian {
        let frames = self.world_frames(q);
        let tcp = frames[JOINTS - 1] * nalgebra::Point3::from(self.tool);
        geometric_jacobian(&frames, &tcp.coords)
    }

    /// Jacobian of the TCP position in the world frame in all [`PARAMETERS`] parameters.
    pub fn parameter_jacobian(&self, q: &JointVector) -> ParameterJacobian {
        let frames = self.world_frames(q);
        let flange = frames[JOINTS - 1];
        let tcp = (flange * nalgebra::Point3::from(self.tool)).coords;
        let mut jacobian = ParameterJacobian::zeros();
        let mut parent = self.base;
        for (row, frame) in frames.iter().enumerate() {
            let parent_x = parent.rotation.matrix().column(0).into_owned();
            let parent_origin = parent.translation.vector;
            let z = frame.rotation.matrix().column(2).into_owned();
            let origin = frame.translation.vector;
            let columns: [Vector3<f64>; 4] = [
                parent_x.cross(&(tcp - parent_origin)),
                parent_x,
                z.cross(&(tcp - origin)),
                z,
            ];
            for (field, column) in columns.iter().enumerate() {
                jacobian
                    .fixed_view_mut::<3, 1>(0, mdh_column(row, field))
                    .copy_from(column);
            }
            parent = *frame;
        }
        jacobian
            .fixed_view_mut::<3, 3>(0, TOOL_COLUMN)
            .copy_from(flange.rotation.matrix());
        jacobian
            .fixed_view_mut::<3, 3>(0, BASE_TRANSLATION_COLUMN)
            .fill_with_identity();
        let lever = tcp - self.base.translation.vector;
        // d(Rot(omega) v)/d omega = -[v]x.
        jacobian
            .fixed_view_mut::<3, 3>(0, BASE_ROTATION_COLUMN)
            .copy_from(&(-lever.cross_matrix()));
        jacobian
    }

    /// Frames `F1..F7` in the world frame.
    pub fn world_frames(&self, q: &JointVector) -> [Pose; JOINTS] {
        // In place: an array `map` of poses costs a copy of the whole array.
        let mut frames = self.chain.frames(q);
        for frame in &mut frames {
            *frame = self.base * *frame;
        }
        frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_names_follow_the_paper() {
        assert_eq!(parameter_name(mdh_column(0, 0)), "alpha0");
        assert_eq!(parameter_name(mdh_column(0, 3)), "d1");
        assert_eq!(parameter_name(mdh_column(5, 3)), "d6");
        assert_eq!(parameter_name(mdh_column(6, 1)), "a6");
        assert_eq!(parameter_name(mdh_column(6, 2)), "theta7");
        assert_eq!(parameter_name(TOOL_COLUMN + 2), "tool_z");
        assert_eq!(parameter_name(BASE_ROTATION_COLUMN), "base_rx");
        let units: Vec<&str> = [0, 1, 2, 3, TOOL_COLUMN, BASE_TRANSLATION_COLUMN]
            .into_iter()
            .chain([
                BASE_ROTATION_COLUMN + 2,
                COMPLIANCE_COLUMN + 6,
                GEAR_COSINE_COLUMN,
            ])
            .map(parameter_unit)
            .collect();
        assert_eq!(
            units,
            ["rad", "mm", "rad", "mm", "mm", "mm", "rad", "rad/Nm", "rad"]
        );
        assert_eq!(parameter_name(COMPLIANCE_COLUMN + 6), "compliance7");
        assert_eq!(parameter_name(GEAR_SINE_COLUMN), "gear_sin1");
        assert_eq!(parameter_name(UNKNOWNS - 1), "gear_cos7");
        assert_eq!(column_of_name("gear_cos7"), Some(UNKNOWNS - 1));
        assert_eq!(correction_term(PARAMETERS - 1), None);
        assert_eq!(
            correction_term(COMPLIANCE_COLUMN + 2),
            Some((CorrectionTerm::Compliance, 2))
        );
        assert_eq!(
            correction_term(GEAR_SINE_COLUMN + 6),
            Some((CorrectionTerm::GearSine, 6))
        );
        assert_eq!(
            correction_term(GEAR_COSINE_COLUMN),
            Some((CorrectionTerm::GearCosine, 0))
        );
        assert_eq!(correction_term(UNKNOWNS), None);
        assert_eq!(parameter_name(PARAMETERS - 1), "base_rz");
    }
}
