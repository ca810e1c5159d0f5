//! The modified Denavit–Hartenberg chain (Craig's convention) and its forward kinematics.
//!
//! Link `i` (joint `i`, 1-based) is `RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i + q_i) TransZ(d_i)`.
//! The row of link `i` is stored as `[alpha_{i-1}, a_{i-1}, theta_i, d_i]`, the layout of the paper's
//! Table 6, in radians and millimetres.
//! The sines and cosines of the fixed twists are computed once, when the chain is built, so one
//! forward-kinematics call costs seven `sin_cos` of the joints and seven 3x3 products.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::{JOINTS, JointVector, Pose};

/// One row of the MDH table: the link that joint `i` moves.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MdhRow {
    /// Twist `alpha_{i-1}` about the previous x axis [rad].
    pub alpha: f64,
    /// Length `a_{i-1}` along the previous x axis [mm].
    pub a: f64,
    /// Joint angle offset `theta_i` about the new z axis [rad].
    pub theta: f64,
    /// Offset `d_i` along the new z axis [mm].
    pub d: f64,
}

impl MdhRow {
    pub const fn new(alpha: f64, a: f64, theta: f64, d: f64) -> Self {
        Self { alpha, a, theta, d }
    }

    pub const fn to_array(self) -> [f64; 4] {
        [self.alpha, self.a, self.theta, self.d]
    }

    pub const fn from_array(row: [f64; 4]) -> Self {
        Self::new(row[0], row[1], row[2], row[3])
    }
}

/// The nominal MDH table of the KUKA LBR iiwa 7 R800.
pub const IIWA7_NOMINAL: [MdhRow; JOINTS] = {
    use std::f64::consts::FRAC_PI_2;
    [
        MdhRow::new(0.0, 0.0, 0.0, 340.0),
        MdhRow::new(-FRAC_PI_2, 0.0, 0.0, 0.0),
        MdhRow::new(FRAC_PI_2, 0.0, 0.0, 400.0),
        MdhRow::new(FRAC_PI_2, 0.0, 0.0, 0.0),
        MdhRow::new(-FRAC_PI_2, 0.0, 0.0, 400.0),
        MdhRow::new(-FRAC_PI_2, 0.0, 0.0, 0.0),
        MdhRow::new(FRAC_PI_2, 0.0, 0.0, 126.0),
    ]
};

/// The paper's Table 6: the model it identified for its robot.
/// The simulator's default hidden "true" robot.
pub const IIWA7_PAPER_TABLE6: [MdhRow; JOINTS] = [
    MdhRow::new(0.000000, 0.000000, 0.000000, 340.000000),
    MdhRow::new(-1.570759, 0.000061, 0.000062, 0.000062),
    MdhRow::new(1.571575, 0.000056, -0.000490, 400.574635),
    MdhRow::new(1.569842, 0.000061, 0.000061, 0.000063),
    MdhRow::new(-1.570623, 0.000062, 0.000059, 400.629881),
    MdhRow::new(-1.571451, 0.000062, 0.000061, 0.000000),
    MdhRow::new(1.571136, 0.000000, 0.000000, 125.505736),
];

/// A 7-joint MDH chain from the base frame `F0` to the flange `F7`.
#[derive(Clone, Debug, PartialEq)]
pub struct MdhChain {
    rows: [MdhRow; JOINTS],
    /// `(sin alpha, cos alpha)` of each row, so FK never recomputes them.
    twist_sin_cos: [(f64, f64); JOINTS],
}

impl MdhChain {
    pub fn new(rows: [MdhRow; JOINTS]) -> Self {
        let twist_sin_cos = rows.map(|row| row.alpha.sin_cos());
        Self {
            rows,
            twist_sin_cos,
        }
    }

    pub fn iiwa7_nominal() -> Self {
        Self::new(IIWA7_NOMINAL)
    }

    pub fn rows(&self) -> &[MdhRow; JOINTS] {
        &self.rows
    }

    /// Transform of link `index` (0-based) from its parent frame, at joint angle `q`.
    #[inline]
    pub fn link(&self, index: usize, q: f64) -> Pose {
        let row = &self.rows[index];
        let (sa, ca) = self.twist_sin_cos[index];
        let (st, ct) = (row.theta + q).sin_cos();
        link_transform(sa, ca, st, ct, row.a, row.d)
    }

    /// `(sin, cos)` of every joint's angle `theta_i + q_i`, four lanes at a time (`wide`'s
    /// SIMD `sin_cos`, within 2.2e-16 of the standard library's): the sines are two thirds of a
    /// forward-kinematics call when taken one by one.
    #[inline]
    pub fn joint_sin_cos(&self, q: &JointVector) -> [(f64, f64); JOINTS] {
        let angle = |i: usize| self.rows[i].theta + q[i];
        let (low_sin, low_cos) =
            wide::f64x4::from([angle(0), angle(1), angle(2), angle(3)]).sin_cos();
        let (high_sin, high_cos) = wide::f64x4::from([angle(4), angle(5), angle(6), 0.0]).sin_cos();
        let (low_sin, low_cos) = (low_sin.to_array(), low_cos.to_array());
        let (high_sin, high_cos) = (high_sin.to_array(), high_cos.to_array());
        std::array::from_fn(|i| {
            if i < 4 {
                (low_sin[i], low_cos[i])
            } else {
                (high_sin[i - 4], high_cos[i - 4])
            }
        })
    }

    /// Pose of the flange `F7` in the base frame `F0`.
    ///
    /// Each link is applied as its two elementary rotations on the columns of the running
    /// rotation (24 products, not a full 3x3 product), on four-lane vectors, and all joint sines
    /// are taken first, four at a time.
    #[inline]
    pub fn flange(&self, q: &JointVector) -> Pose {
        let joint_sin_cos = self.joint_sin_cos(q);
        let mut frame = RunningFrame::BASE;
        let links = self
            .rows
            .iter()
            .zip(&self.twist_sin_cos)
            .zip(&joint_sin_cos);
        for ((row, &twist), &joint) in links {
            frame.advance(row, twist, joint);
        }
        frame.pose()
    }

    /// Poses of the frames `F1..F7` in the base frame: `frames[i]` is the frame of joint `i + 1`.
    ///
    /// The same column updates as [`MdhChain::flange`], each intermediate frame kept.
    pub fn frames(&self, q: &JointVector) -> [Pose; JOINTS] {
        self.frames_from_sin_cos(&self.joint_sin_cos(q))
    }

    /// [`MdhChain::frames`] from the joints' `(sin, cos)` of [`MdhChain::joint_sin_cos`] (or of
    /// another chain's, turned by the difference of the offsets: two arms at the same joints
    /// then share one set of sines).
    pub fn frames_from_sin_cos(&self, joint_sin_cos: &[(f64, f64); JOINTS]) -> [Pose; JOINTS] {
        let mut frames = [Pose::identity(); JOINTS];
        self.frames_into(joint_sin_cos, &mut frames);
        frames
    }

    /// [`MdhChain::frames_from_sin_cos`] into the caller's array (a loop that keeps its frames
    /// between cycles saves building and copying 672 bytes twice a cycle).
    pub fn frames_into(&self, joint_sin_cos: &[(f64, f64); JOINTS], frames: &mut [Pose; JOINTS]) {
        let mut frame = RunningFrame::BASE;
        for (index, pose) in frames.iter_mut().enumerate() {
            frame.advance(
                &self.rows[index],
                self.twist_sin_cos[index],
                joint_sin_cos[index],
            );
            *pose = frame.pose();
        }
    }
}

/// The running frame of the forward kinematics: its axes and origin as four-lane vectors (the
/// fourth lane idle), so each update is two SIMD products and a sum instead of three scalar ones.
struct RunningFrame {
    x: wide::f64x4,
    y: wide::f64x4,
    z: wide::f64x4,
    origin: wide::f64x4,
}

impl RunningFrame {
    const BASE: Self = Self {
        x: wide::f64x4::new([1.0, 0.0, 0.0, 0.0]),
        y: wide::f64x4::new([0.0, 1.0, 0.0, 0.0]),
        z: wide::f64x4::new([0.0, 0.0, 1.0, 0.0]),
        origin: wide::f64x4::ZERO,
    };

    /// Moves on through one link, given `(sin, cos)` of its twist and of its joint angle.
    #[inline(always)]
    fn advance(&mut self, row: &MdhRow, (sa, ca): (f64, f64), (st, ct): (f64, f64)) {
        use wide::f64x4;
        // RotX(alpha): x stays; TransX(a) moves along it.
        self.origin += f64x4::splat(row.a) * self.x;
        let (sa, ca) = (f64x4::splat(sa), f64x4::splat(ca));
        let y_twisted = ca * self.y + sa * self.z;
        self.z = ca * self.z - sa * self.y;
        // RotZ(theta + q): z stays; TransZ(d) moves along it.
        let (st, ct) = (f64x4::splat(st), f64x4::splat(ct));
        let x_turned = ct * self.x + st * y_twisted;
        self.y = ct * y_twisted - st * self.x;
        self.x = x_turned;
        self.origin += f64x4::splat(row.d) * self.z;
    }

    #[inline(always)]
    fn pose(&self) -> Pose {
        let three = |v: wide::f64x4| {
            let [a, b, c, _] = v.to_array();
            Vector3::new(a, b, c)
        };
        super::pose_from_parts(
            Matrix3::from_columns(&[three(self.x), three(self.y), three(self.z)]),
            three(self.origin),
        )
    }
}

#[inline]
fn link_transform(sa: f64, ca: f64, st: f64, ct: f64, a: f64, d: f64) -> Pose {
    // RotX(alpha) * RotZ(theta), and the origin RotX(alpha) * (a, 0, 0) + RotX(alpha) * RotZ * (0, 0, d).
    #[rustfmt::skip]
    let rotation = Matrix3::new(
        ct,      -st,      0.0,
        st * ca, ct * ca,  -sa,
        st * sa, ct * sa,  ca,
    );
    super::pose_from_parts(rotation, Vector3::new(a, -sa * d, ca * d))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn link_transform_matches_the_product_of_elementary_motions() {
        let row = MdhRow::new(0.3, 12.0, -0.2, 45.0);
        let chain = MdhChain::new([row; JOINTS]);
        let q = 0.7;
        let expected = nalgebra::IsometryMatrix3::from_parts(
            nalgebra::Translation3::identity(),
            Rotation3::from_axis_angle(&Vector3::x_axis(), row.alpha),
        ) * nalgebra::IsometryMatrix3::translation(row.a, 0.0, 0.0)
            * nalgebra::IsometryMatrix3::from_parts(
                nalgebra::Translation3::identity(),
                Rotation3::from_axis_angle(&Vector3::z_axis(), row.theta + q),
            )
            * nalgebra::IsometryMatrix3::translation(0.0, 0.0, row.d);
        let got = chain.link(0, q);
        assert!(
            (got.to_homogeneous() - expected.to_homogeneous())
                .abs()
                .max()
                < 1e-14
        );
    }

    #[test]
    fn flange_agrees_with_the_product_of_links_using_the_standard_sine() {
        let chain = MdhChain::new(IIWA7_PAPER_TABLE6);
        let mut state = 0x1234_5678_9abc_def1u64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..10_000 {
            let q = JointVector::from_fn(|_, _| (2.0 * uniform() - 1.0) * 3.0);
            let reference =
                (0..JOINTS).fold(Pose::identity(), |pose, i| pose * chain.link(i, q[i]));
            let difference = (chain.flange(&q).to_homogeneous() - reference.to_homogeneous()).abs();
            assert!(difference.max() < 1e-12, "{difference}");
        }
    }

    #[test]
    fn frames_end_at_the_flange() {
        let chain = MdhChain::new(IIWA7_PAPER_TABLE6);
        let q = JointVector::from([0.1, -0.5, 0.9, 1.2, -0.4, 0.8, 2.0]);
        let frames = chain.frames(&q);
        let flange = chain.flange(&q);
        assert!(
            (frames[6].to_homogeneous() - flange.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
    }
}
