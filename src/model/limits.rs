//! Joint limits of the KUKA LBR iiwa 7 R800 (data sheet figures, as quoted by open-source drivers).

use super::{JOINTS, JointVector};

/// Symmetric joint limits: each joint may move in `[-position[i], position[i]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct JointLimits {
    /// Position limit of each joint [rad].
    pub position: [f64; JOINTS],
    /// Velocity limit of each joint [rad/s].
    pub velocity: [f64; JOINTS],
    /// Torque limit of each joint [Nm].
    pub torque: [f64; JOINTS],
}

/// Position limits of the iiwa 7 R800 [deg].
pub const IIWA7_POSITION_DEG: [f64; JOINTS] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0];
/// Velocity limits of the iiwa 7 R800 [deg/s].
pub const IIWA7_VELOCITY_DEG_S: [f64; JOINTS] = [98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0];
/// Torque limits of the iiwa 7 R800 [Nm].
pub const IIWA7_TORQUE_NM: [f64; JOINTS] = [176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0];

/// The joint that leaves its limit first, and by how much.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitViolation {
    /// 1-based joint number, as on the robot's own display.
    pub joint: usize,
    pub value: f64,
    pub limit: f64,
}

impl JointLimits {
    pub fn iiwa7() -> Self {
        Self::from_degrees(IIWA7_POSITION_DEG, IIWA7_VELOCITY_DEG_S, IIWA7_TORQUE_NM)
    }

    pub fn from_degrees(
        position_deg: [f64; JOINTS],
        velocity_deg_s: [f64; JOINTS],
        torque_nm: [f64; JOINTS],
    ) -> Self {
        Self {
            position: position_deg.map(f64::to_radians),
            velocity: velocity_deg_s.map(f64::to_radians),
            torque: torque_nm,
        }
    }

    /// The first joint outside its position limit, if any (a NaN is outside).
    pub fn position_violation(&self, q: &JointVector) -> Option<LimitViolation> {
        (0..JOINTS).find_map(|i| {
            let inside = q[i].abs() <= self.position[i];
            (!inside).then(|| LimitViolation {
                joint: i + 1,
                value: q[i],
                limit: self.position[i],
            })
        })
    }

    pub fn contains(&self, q: &JointVector) -> bool {
        self.position_violation(q).is_none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_the_first_joint_out_of_range_and_treats_nan_as_outside() {
        let limits = JointLimits::iiwa7();
        let mut q = JointVector::zeros();
        assert!(limits.contains(&q));
        q[3] = 2.2;
        q[5] = 3.0;
        let violation = limits.position_violation(&q).unwrap();
        assert_eq!(violation.joint, 4);
        q[3] = f64::NAN;
        assert_eq!(limits.position_violation(&q).unwrap().joint, 4);
    }
}
