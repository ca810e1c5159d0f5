//! Closed-form inverse kinematics of the iiwa as an ideal SRS arm (spherical shoulder, revolute
//! elbow, spherical wrist), parametrised by the arm angle and three configuration signs.
//!
//! The arm angle `psi` is the rotation of the shoulder-elbow-wrist plane about the
//! shoulder-wrist line, zero in the vertical reference plane: the plane of the virtual arm with
//! `q3 = 0` (Shimizu et al. 2008; Faria et al. 2018). KUKA's "E1" is joint 3's angle, a different
//! parameter. The configuration signs are those of `q2` (shoulder), `q4` (elbow) and `q6`
//! (wrist): with `psi` they pick one of the (up to) eight solutions of a pose.
//!
//! The method: the wrist centre fixes `q4` (law of cosines) and the virtual arm `q1°, q2°`
//! (with `q3 = 0`); the shoulder rotation is `R03 = Rot(u_sw, psi) R03°`, which is linear in
//! `sin psi` and `cos psi` (`R03 = As sin psi + Bs cos psi + Cs`), and so is the wrist rotation.
//! Both are ZYZ Euler rotations in this chain's frames, read off in closed form.
//! Linearity in `(sin psi, cos psi)` also gives the arm-angle intervals in closed form: every
//! joint meets its limit where `a sin psi + b cos psi = c`.

use std::f64::consts::{FRAC_PI_2, PI};

use arrayvec::ArrayVec;
use nalgebra::{Matrix3, Rotation3, Vector3};

use super::limits::LimitViolation;
use super::{JOINTS, JointLimits, JointVector, MdhChain, Pose};

/// Below this sine of `q2`, `q4` or `q6` (or ratio of the wrist's horizontal offset to its
/// distance from the shoulder) a target counts as singular: the joints are no longer determined
/// to the precision the control loop needs (the error grows as 1e-16 / sine).
pub const SINGULARITY_TOLERANCE: f64 = 1e-6;

/// How closely a chain must match the SRS structure for the closed form to be exact.
const STRUCTURE_TOLERANCE: f64 = 1e-12;

/// Twist pattern of the iiwa's MDH table.
pub(crate) const TWISTS: [f64; JOINTS] = [
    0.0, -FRAC_PI_2, FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2,
];

/// Sign of one of the configuration joints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Sign {
    Positive,
    Negative,
}

impl Sign {
    #[inline]
    pub fn value(self) -> f64 {
        match self {
            Sign::Positive => 1.0,
            Sign::Negative => -1.0,
        }
    }

    fn of(x: f64) -> Self {
        if x >= 0.0 {
            Sign::Positive
        } else {
            Sign::Negative
        }
    }
}

/// The three configuration signs: of `q2` (shoulder), `q4` (elbow), `q6` (wrist).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ArmConfig {
    pub shoulder: Sign,
    pub elbow: Sign,
    pub wrist: Sign,
}

impl ArmConfig {
    /// All eight configurations.
    pub const ALL: [ArmConfig; 8] = {
        use Sign::{Negative as N, Positive as P};
        [
            ArmConfig::new(P, P, P),
            ArmConfig::new(P, P, N),
            ArmConfig::new(P, N, P),
            ArmConfig::new(P, N, N),
            ArmConfig::new(N, P, P),
            ArmConfig::new(N, P, N),
            ArmConfig::new(N, N, P),
            ArmConfig::new(N, N, N),
        ]
    };

    pub const fn new(shoulder: Sign, elbow: Sign, wrist: Sign) -> Self {
        Self {
            shoulder,
            elbow,
            wrist,
        }
    }
}

/// Which singularity a target is near.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Singularity {
    /// `q2 = 0`: joints 1 and 3 align and only their sum is determined.
    Shoulder,
    /// `q4 = 0`: the arm is stretched and the elbow leaves the shoulder-wrist line undefined.
    Elbow,
    /// `q6 = 0`: joints 5 and 7 align and only their sum is determined.
    Wrist,
    /// The wrist centre is on joint 1's axis: the vertical reference plane, and so the arm
    /// angle, is undefined.
    ReferencePlane,
}

impl std::fmt::Display for Singularity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Singularity::Shoulder => "shoulder (q2 = 0)",
            Singularity::Elbow => "elbow (q4 = 0, arm stretched)",
            Singularity::Wrist => "wrist (q6 = 0)",
            Singularity::ReferencePlane => "reference-plane (wrist centre on joint 1's axis)",
        })
    }
}

/// Why inverse kinematics has no answer. Every variant says what to change.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error(
        "the target pose or arm angle is not finite (NaN or infinity); check the caller's input"
    )]
    NonFinite,
    #[error(
        "target out of reach: the wrist centre is {distance:.3} mm from the shoulder, the arm reaches {min:.3} to {max:.3} mm; bring the target closer to the robot"
    )]
    OutOfReach { distance: f64, min: f64, max: f64 },
    #[error(
        "target is at the {singularity} singularity (measure {measure:.2e} below {SINGULARITY_TOLERANCE:.0e}); choose another pose, arm angle or configuration"
    )]
    NearSingular {
        singularity: Singularity,
        measure: f64,
    },
    #[error(
        "joint {joint} would be at {:.3} deg, outside its limit of +/-{:.3} deg; choose another arm angle or configuration", value.to_degrees(), limit.to_degrees()
    )]
    OutsideLimits {
        joint: usize,
        value: f64,
        limit: f64,
    },
    #[error("the chain is not an ideal SRS arm ({0}); use the refined inverse kinematics")]
    NotSrs(&'static str),
    #[error(
        "refinement did not converge in {iterations} iterations (residual {position_mm:.3e} mm, {orientation_rad:.3e} rad); the model is too far from the nominal arm"
    )]
    NotConverged {
        iterations: usize,
        position_mm: f64,
        orientation_rad: f64,
    },
}

impl From<LimitViolation> for IkError {
    fn from(v: LimitViolation) -> Self {
        IkError::OutsideLimits {
            joint: v.joint,
            value: v.value,
            limit: v.limit,
        }
    }
}

/// The ideal SRS arm: link lengths of the iiwa and its joint limits.
#[derive(Clone, Debug, PartialEq)]
pub struct SrsArm {
    /// Base to shoulder (joint 2's axis) [mm].
    pub d_bs: f64,
    /// Shoulder to elbow [mm].
    pub d_se: f64,
    /// Elbow to wrist centre [mm].
    pub d_ew: f64,
    /// Wrist centre to flange [mm].
    pub d_wf: f64,
    pub limits: JointLimits,
}

/// What a target pose fixes before the arm angle is chosen, for one elbow sign.
struct ArmAngleForm {
    q4: f64,
    /// `R03 = shoulder[0] sin psi + shoulder[1] cos psi + shoulder[2]`.
    shoulder: [Matrix3<f64>; 3],
    /// `Rx(pi/2) R47 = wrist[0] sin psi + wrist[1] cos psi + wrist[2]`: a ZYZ rotation in q5, q6, q7.
    wrist: [Matrix3<f64>; 3],
}

impl ArmAngleForm {
    #[inline]
    fn at(&self, psi: f64) -> (Matrix3<f64>, Matrix3<f64>) {
        let (s, c) = psi.sin_cos();
        let [a, b, k] = &self.shoulder;
        let [aw, bw, kw] = &self.wrist;
        (a * s + b * c + k, aw * s + bw * c + kw)
    }
}

impl SrsArm {
    /// The nominal iiwa 7 R800.
    pub fn iiwa7(limits: JointLimits) -> Self {
        Self {
            d_bs: 340.0,
            d_se: 400.0,
            d_ew: 400.0,
            d_wf: 126.0,
            limits,
        }
    }

    /// The SRS arm of a chain that has the iiwa's ideal structure (twists of +/-90 deg, no link
    /// lengths, no joint offsets, `d2 = d4 = d6 = 0`); an error names the first mismatch.
    pub fn from_chain(chain: &MdhChain, limits: JointLimits) -> Result<Self, IkError> {
        let rows = chain.rows();
        for (row, twist) in rows.iter().zip(TWISTS) {
            if (row.alpha - twist).abs() > STRUCTURE_TOLERANCE {
                return Err(IkError::NotSrs("a twist differs from the iiwa's +/-90 deg"));
            }
            if row.a.abs() > STRUCTURE_TOLERANCE || row.theta.abs() > STRUCTURE_TOLERANCE {
                return Err(IkError::NotSrs("a link length or joint offset is not zero"));
            }
        }
        if [1, 3, 5]
            .iter()
            .any(|&i| rows[i].d.abs() > STRUCTURE_TOLERANCE)
        {
            return Err(IkError::NotSrs("d2, d4 or d6 is not zero"));
        }
        let arm = Self {
            d_bs: rows[0].d,
            d_se: rows[2].d,
            d_ew: rows[4].d,
            d_wf: rows[6].d,
            limits,
        };
        if !(arm.d_se > 0.0 && arm.d_ew > 0.0 && arm.d_bs.is_finite() && arm.d_wf.is_finite()) {
            return Err(IkError::NotSrs(
                "the upper arm and forearm must have positive length",
            ));
        }
        Ok(arm)
    }

    /// This arm with the link lengths of `chain` (its `d1, d3, d5, d7`): the ideal arm nearest a
    /// calibrated chain, whose workspace matches the chain's.
    pub fn with_lengths_of(&self, chain: &MdhChain) -> Self {
        let rows = chain.rows();
        let length = |i: usize, nominal: f64| {
            let d = rows[i].d;
            if d.is_finite() && d > 0.0 { d } else { nominal }
        };
        Self {
            d_bs: length(0, self.d_bs),
            d_se: length(2, self.d_se),
            d_ew: length(4, self.d_ew),
            d_wf: length(6, self.d_wf),
            limits: self.limits.clone(),
        }
    }

    /// Whether `chain` is exactly this arm (so the closed form solves it without refinement).
    pub fn is_geometry_of(&self, chain: &MdhChain) -> bool {
        SrsArm::from_chain(chain, self.limits.clone()).is_ok_and(|arm| {
            let same = |x: f64, y: f64| (x - y).abs() <= STRUCTURE_TOLERANCE;
            same(arm.d_bs, self.d_bs)
                && same(arm.d_se, self.d_se)
                && same(arm.d_ew, self.d_ew)
                && same(arm.d_wf, self.d_wf)
        })
    }

    /// Joints that put the flange at `flange` (in the base frame) with arm angle `psi` and
    /// configuration `config`, inside the joint limits.
    pub fn solve(
        &self,
        flange: &Pose,
        psi: f64,
        config: ArmConfig,
    ) -> Result<JointVector, IkError> {
        let q = self.solve_ignoring_limits(flange, psi, config)?;
        self.limits
            .position_violation(&q)
            .map_or(Ok(q), |v| Err(v.into()))
    }

    /// Every solution of `flange` at arm angle `psi` inside the joint limits, with its
    /// configuration. Configurations that are singular or leave the limits are left out.
    pub fn solve_all(
        &self,
        flange: &Pose,
        psi: f64,
    ) -> Result<ArrayVec<(ArmConfig, JointVector), 8>, IkError> {
        let mut solutions = ArrayVec::new();
        for elbow in [Sign::Positive, Sign::Negative] {
            let form = self.arm_angle_form(flange, elbow)?;
            for config in ArmConfig::ALL.iter().filter(|c| c.elbow == elbow) {
                if let Ok(q) = self.joints_at(&form, psi, *config)
                    && self.limits.contains(&q)
                {
                    solutions.push((*config, q));
                }
            }
        }
        Ok(solutions)
    }

    /// Like [`SrsArm::solve`], without the joint-limit check (for refinement and interval search).
    pub fn solve_ignoring_limits(
        &self,
        flange: &Pose,
        psi: f64,
        config: ArmConfig,
    ) -> Result<JointVector, IkError> {
        if !psi.is_finite() {
            return Err(IkError::NonFinite);
        }
        let form = self.arm_angle_form(flange, config.elbow)?;
        self.joints_at(&form, psi, config)
    }

    fn shoulder(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, self.d_bs)
    }

    /// Elbow angle from the shoulder-wrist distance, and the wrist centre relative to the shoulder.
    fn elbow_and_wrist(&self, flange: &Pose, elbow: Sign) -> Result<(f64, Vector3<f64>), IkError> {
        let rotation = flange.rotation.matrix();
        let origin = flange.translation.vector;
        if !(rotation.iter().all(|x| x.is_finite()) && origin.iter().all(|x| x.is_finite())) {
            return Err(IkError::NonFinite);
        }
        let wrist = origin - self.d_wf * rotation.column(2);
        let shoulder_to_wrist = wrist - self.shoulder();
        let distance = shoulder_to_wrist.norm();
        let (min, max) = ((self.d_se - self.d_ew).abs(), self.d_se + self.d_ew);
        if distance > max || distance < min {
            return Err(IkError::OutOfReach { distance, min, max });
        }
        let cos_q4 = ((distance * distance - self.d_se * self.d_se - self.d_ew * self.d_ew)
            / (2.0 * self.d_se * self.d_ew))
            .clamp(-1.0, 1.0);
        let sin_q4 = (1.0 - cos_q4 * cos_q4).sqrt();
        if sin_q4 < SINGULARITY_TOLERANCE {
            return Err(IkError::NearSingular {
                singularity: Singularity::Elbow,
                measure: sin_q4,
            });
        }
        Ok((elbow.value() * sin_q4.atan2(cos_q4), shoulder_to_wrist))
    }

    /// Shoulder rotation `R03` of the virtual arm (`q3 = 0`) that reaches the same wrist centre.
    fn reference_shoulder_rotation(
        &self,
        q4: f64,
        shoulder_to_wrist: &Vector3<f64>,
    ) -> Result<Matrix3<f64>, IkError> {
        let (x, y, z) = (
            shoulder_to_wrist.x,
            shoulder_to_wrist.y,
            shoulder_to_wrist.z,
        );
        let horizontal = x.hypot(y);
        let ratio = horizontal / shoulder_to_wrist.norm();
        if ratio < SINGULARITY_TOLERANCE {
            return Err(IkError::NearSingular {
                singularity: Singularity::ReferencePlane,
                measure: ratio,
            });
        }
        // With q3 = 0 the arm is planar: the wrist is R01(q1) Ry... applied to the in-plane vector
        // (-d_ew sin q4, -d_se - d_ew cos q4) rotated by q2; q1° faces the wrist.
        let (s4, c4) = q4.sin_cos();
        let in_plane = (-self.d_ew * s4, -self.d_se - self.d_ew * c4);
        let q1 = y.atan2(x);
        let q2 = (-z).atan2(horizontal) - in_plane.1.atan2(in_plane.0);
        Ok(zyz(q1, q2, 0.0))
    }

    fn arm_angle_form(&self, flange: &Pose, elbow: Sign) -> Result<ArmAngleForm, IkError> {
        let (q4, shoulder_to_wrist) = self.elbow_and_wrist(flange, elbow)?;
        let reference = self.reference_shoulder_rotation(q4, &shoulder_to_wrist)?;
        let axis = shoulder_to_wrist.normalize();
        let skew = axis.cross_matrix();
        let a = skew * reference;
        let b = -(skew * skew) * reference;
        let k = axis * axis.transpose() * reference;
        // Rx(pi/2) R47 = Rx(pi/2) R34^T R03^T R07, with R34 = Rx(pi/2) Rz(q4).
        let r34 = rot_x_half_pi() * rot_z(q4);
        let left = rot_x_half_pi() * r34.transpose();
        let r07 = flange.rotation.matrix();
        let wrist = [a, b, k].map(|m| left * m.transpose() * r07);
        Ok(ArmAngleForm {
            q4,
            shoulder: [a, b, k],
            wrist,
        })
    }

    fn joints_at(
        &self,
        form: &ArmAngleForm,
        psi: f64,
        config: ArmConfig,
    ) -> Result<JointVector, IkError> {
        let (r03, wrist) = form.at(psi);
        let (q1, q2, q3) = zyz_angles(&r03, config.shoulder, Singularity::Shoulder)?;
        let (q5, q6, q7) = zyz_angles(&wrist, config.wrist, Singularity::Wrist)?;
        Ok(JointVector::from([q1, q2, q3, form.q4, q5, q6, q7]))
    }

    /// The arm angle and configuration of `q`; an error if `q` is at a singularity, where
    /// either is undefined.
    pub fn arm_angle(&self, q: &JointVector) -> Result<(f64, ArmConfig), IkError> {
        if !q.iter().all(|x| x.is_finite()) {
            return Err(IkError::NonFinite);
        }
        for (joint, singularity) in [
            (1, Singularity::Shoulder),
            (3, Singularity::Elbow),
            (5, Singularity::Wrist),
        ] {
            let measure = q[joint].sin().abs();
            if measure < SINGULARITY_TOLERANCE {
                return Err(IkError::NearSingular {
                    singularity,
                    measure,
                });
            }
        }
        let config = ArmConfig::new(Sign::of(q[1]), Sign::of(q[3]), Sign::of(q[5]));
        Ok((self.arm_angle_of_shoulder(q)?, config))
    }

    /// The arm angle of `q` wherever the reference plane is defined, also at the shoulder, elbow
    /// and wrist singularities (where the arm angle is still a smooth function of the joints).
    pub fn arm_angle_of_shoulder(&self, q: &JointVector) -> Result<f64, IkError> {
        let r03 = zyz(q[0], q[1], q[2]);
        let (s4, c4) = q[3].sin_cos();
        let shoulder_to_wrist =
            r03 * Vector3::new(-self.d_ew * s4, 0.0, self.d_se + self.d_ew * c4);
        let reference = self.reference_shoulder_rotation(q[3], &shoulder_to_wrist)?;
        // R03 = Rot(u, psi) R03°: read psi off Rot(u, psi) = R03 R03°^T.
        let rotation = r03 * reference.transpose();
        let axis = shoulder_to_wrist.normalize();
        let skew_part = Vector3::new(
            rotation[(2, 1)] - rotation[(1, 2)],
            rotation[(0, 2)] - rotation[(2, 0)],
            rotation[(1, 0)] - rotation[(0, 1)],
        );
        let sin_psi = 0.5 * axis.dot(&skew_part);
        let cos_psi = 0.5 * (rotation.trace() - 1.0);
        Ok(sin_psi.atan2(cos_psi))
    }

    /// The arm angles in `[-pi, pi]` at which `flange` is reachable in configuration `config`
    /// with every joint inside its limits.
    ///
    /// Exact up to isolated singular arm angles (where `q2` or `q6` passes through zero), which
    /// lie inside a returned interval but have no solution.
    pub fn arm_angle_intervals(
        &self,
        flange: &Pose,
        config: ArmConfig,
    ) -> Result<ArmAngleIntervals, IkError> {
        let form = self.arm_angle_form(flange, config.elbow)?;
        let mut intervals = ArmAngleIntervals::default();
        if form.q4.abs() > self.limits.position[3] {
            return Ok(intervals);
        }
        let mut breaks: ArrayVec<f64, 40> = ArrayVec::new();
        breaks.push(-PI);
        breaks.push(PI);
        let [a, b, k] = &form.shoulder;
        let [aw, bw, kw] = &form.wrist;
        let shoulder = [a, b, k];
        let wrist = [aw, bw, kw];
        // Tangent-type joints: q = atan2(sign N(psi), sign D(psi)) meets +/-limit where
        // N cos(limit) - D sin(limit) = 0 (spurious roots on the opposite ray only add breaks).
        let tangent_joints = [
            (0, shoulder, (1, 2), (0, 2), 1.0),
            (2, shoulder, (2, 1), (2, 0), -1.0),
            (4, wrist, (1, 2), (0, 2), 1.0),
            (6, wrist, (2, 1), (2, 0), -1.0),
        ];
        for (joint, m, n, d, d_sign) in tangent_joints {
            for limit in [self.limits.position[joint], -self.limits.position[joint]] {
                let (sl, cl) = limit.sin_cos();
                let coef = |i: usize| m[i][n] * cl - d_sign * m[i][d] * sl;
                push_roots(&mut breaks, coef(0), coef(1), coef(2));
            }
        }
        // Cosine-type joints: |q| <= limit where the (2, 2) element >= cos(limit); their
        // extrema are where q passes through 0 and the neighbouring joints jump by pi.
        for (joint, m) in [(1, shoulder), (5, wrist)] {
            let c = self.limits.position[joint].cos();
            push_roots(&mut breaks, m[0][(2, 2)], m[1][(2, 2)], m[2][(2, 2)] - c);
            let extremum = m[0][(2, 2)].atan2(m[1][(2, 2)]);
            push_wrapped(&mut breaks, extremum);
            push_wrapped(&mut breaks, extremum + PI);
        }
        breaks.sort_unstable_by(f64::total_cmp);
        for pair in breaks.windows(2) {
            let (lo, hi) = (pair[0], pair[1]);
            if hi - lo < 1e-15 {
                continue;
            }
            let inside = self
                .joints_at(&form, 0.5 * (lo + hi), config)
                .is_ok_and(|q| self.limits.contains(&q));
            if inside {
                intervals.extend(lo, hi);
            }
        }
        Ok(intervals)
    }
}

/// Disjoint, sorted arm-angle intervals `[lo, hi]` within `[-pi, pi]`. An interval that wraps
/// through `+/-pi` appears as two, one ending at `pi` and one starting at `-pi`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ArmAngleIntervals {
    intervals: ArrayVec<(f64, f64), 24>,
}

impl ArmAngleIntervals {
    pub fn as_slice(&self) -> &[(f64, f64)] {
        &self.intervals
    }

    pub fn is_empty(&self) -> bool {
        self.intervals.is_empty()
    }

    pub fn contains(&self, psi: f64) -> bool {
        self.intervals
            .iter()
            .any(|&(lo, hi)| lo <= psi && psi <= hi)
    }

    /// Total width of the intervals [rad].
    pub fn measure(&self) -> f64 {
        self.intervals.iter().map(|(lo, hi)| hi - lo).sum()
    }

    fn extend(&mut self, lo: f64, hi: f64) {
        match self.intervals.last_mut() {
            Some(last) if (last.1 - lo).abs() < 1e-15 => last.1 = hi,
            // Capacity is more than the number of break points can produce.
            _ => {
                let _ = self.intervals.try_push((lo, hi));
            }
        }
    }
}

/// Roots of `a sin psi + b cos psi + c = 0` in `[-pi, pi]`.
fn push_roots(breaks: &mut ArrayVec<f64, 40>, a: f64, b: f64, c: f64) {
    let amplitude = a.hypot(b);
    if amplitude < 1e-300 || c.abs() > amplitude {
        return;
    }
    // a sin + b cos = amplitude sin(psi + phi), phi = atan2(b, a).
    let phi = b.atan2(a);
    let base = (-c / amplitude).asin();
    push_wrapped(breaks, base - phi);
    push_wrapped(breaks, PI - base - phi);
}

fn push_wrapped(breaks: &mut ArrayVec<f64, 40>, psi: f64) {
    let wrapped = (psi + PI).rem_euclid(2.0 * PI) - PI;
    let _ = breaks.try_push(wrapped);
}

/// `angle` in `[-pi, pi)`.
#[inline]
pub(crate) fn wrap_angle(angle: f64) -> f64 {
    (angle + PI).rem_euclid(2.0 * PI) - PI
}

#[inline]
fn rot_z(angle: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), angle).matrix()
}

#[inline]
fn rot_x_half_pi() -> Matrix3<f64> {
    #[rustfmt::skip]
    let m = Matrix3::new(
        1.0, 0.0, 0.0,
        0.0, 0.0, -1.0,
        0.0, 1.0, 0.0,
    );
    m
}

/// `Rz(a) Ry(b) Rz(c)`.
#[inline]
fn zyz(a: f64, b: f64, c: f64) -> Matrix3<f64> {
    let (sa, ca) = a.sin_cos();
    let (sb, cb) = b.sin_cos();
    let (sc, cc) = c.sin_cos();
    #[rustfmt::skip]
    let m = Matrix3::new(
        ca * cb * cc - sa * sc, -ca * cb * sc - sa * cc, ca * sb,
        sa * cb * cc + ca * sc, -sa * cb * sc + ca * cc, sa * sb,
        -sb * cc,               sb * sc,                 cb,
    );
    m
}

/// The ZYZ angles of `m` with the middle angle's sign given.
#[inline]
fn zyz_angles(
    m: &Matrix3<f64>,
    sign: Sign,
    singularity: Singularity,
) -> Result<(f64, f64, f64), IkError> {
    let s = sign.value();
    let sin_b = m[(0, 2)].hypot(m[(1, 2)]);
    if sin_b < SINGULARITY_TOLERANCE {
        return Err(IkError::NearSingular {
            singularity,
            measure: sin_b,
        });
    }
    let b = (s * sin_b).atan2(m[(2, 2)]);
    let a = (s * m[(1, 2)]).atan2(s * m[(0, 2)]);
    // Near b = 0, a and c are each ill-conditioned (their elements are of size sin b), but
    // their sum is not: R00 + R11 = cos(a + c)(1 + cos b), R10 - R01 = sin(a + c)(1 + cos b),
    // which is well conditioned away from b = pi (the iiwa's +/-120 deg keeps 1 + cos b >= 1/2).
    // Taking c from the sum makes the errors of a and c cancel, so the rotation (and the pose)
    // stays exact to rounding.
    let c = if 1.0 + m[(2, 2)] > 0.25 {
        let sum = (m[(1, 0)] - m[(0, 1)]).atan2(m[(0, 0)] + m[(1, 1)]);
        wrap_angle(sum - a)
    } else {
        (s * m[(2, 1)]).atan2(-s * m[(2, 0)])
    };
    Ok((a, b, c))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> SrsArm {
        SrsArm::iiwa7(JointLimits::iiwa7())
    }

    #[test]
    fn zyz_angles_invert_zyz() {
        let (a, b, c) =
            zyz_angles(&zyz(0.4, -1.1, 2.5), Sign::Negative, Singularity::Shoulder).unwrap();
        assert!((a - 0.4).abs() < 1e-14 && (b + 1.1).abs() < 1e-14 && (c - 2.5).abs() < 1e-14);
    }

    #[test]
    fn the_candle_is_singular_not_nan() {
        let chain = MdhChain::iiwa7_nominal();
        let flange = chain.flange(&JointVector::zeros());
        let error = arm().solve(&flange, 0.0, ArmConfig::ALL[0]).unwrap_err();
        assert!(matches!(error, IkError::NearSingular { .. }), "{error}");
    }

    #[test]
    fn virtual_arm_has_zero_arm_angle() {
        let q = JointVector::from([0.3, 0.7, 0.0, -1.2, 0.4, 0.9, -0.2]);
        let (psi, config) = arm().arm_angle(&q).unwrap();
        assert!(psi.abs() < 1e-14, "psi = {psi}");
        assert_eq!(
            config,
            ArmConfig::new(Sign::Positive, Sign::Negative, Sign::Positive)
        );
    }

    #[test]
    fn structure_check_rejects_a_calibrated_chain() {
        let chain = MdhChain::new(super::super::IIWA7_PAPER_TABLE6);
        assert!(matches!(
            SrsArm::from_chain(&chain, JointLimits::iiwa7()),
            Err(IkError::NotSrs(_))
        ));
        assert!(SrsArm::from_chain(&MdhChain::iiwa7_nominal(), JointLimits::iiwa7()).is_ok());
    }
}
