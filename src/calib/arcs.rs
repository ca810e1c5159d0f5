//! The base and tool frames from a tracker's arcs (the paper's Section 4.3): rotate one joint
//! at a time and the TCP draws a circle about that joint's axis.
//!
//! - **Base**: joint 1's circle gives the base's z (its axis) and joint 2's a second axis; the
//!   two meet at the shoulder, `d1` above the base's origin, and joint 2's direction at the
//!   known `q1` fixes the rotation about z.
//! - **Tool**: joints 5, 6 and 7 meet at the wrist; joint 7's axis is the flange's z, the
//!   common normal of joints 6 and 7 its x at `q7 = -theta7`, the flange `d7` beyond the wrist
//!   along z, and joint 7's circle holds the TCP at the arcs' `q7`.
//!
//! Why axes and not a fit of the whole model: an axis is a line in the world whatever the
//! links beyond it are, so the frames come out free of the chain's own errors (a fit of the
//! nominal model to the arcs would take the chain's tenths of a millimetre into the frames).
//! What the arcs measure is geometry (lines, a point), so the frames are given for any chain
//! ([`ArcFrames::base_for`], [`ArcFrames::tool_for`]): a calibrated chain with its own `d7` or
//! `theta7` gets the tool that puts its TCP where the tracker saw it.
//!
//! The circles are fitted by Levenberg-Marquardt on each point's distance from the circle (in
//! the plane and out of it), started from the plane of least scatter and the algebraic circle
//! in it; the joint angles only orient each axis (the right-hand rule) and place the TCP on
//! joint 7's circle, so an encoder's error does not enter the frames. The uncertainties are
//! a parametric bootstrap: each arc's points redrawn about its fitted circle with the scatter
//! its fit left, the whole construction repeated.

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use rand::SeedableRng;
use rand::rngs::SmallRng;
use rand_distr::{Distribution, StandardNormal};

use super::CalibError;
use super::least_squares::{Residuals, minimize};
use super::validate::Measurement;
use crate::model::{JOINTS, JointVector, MdhChain, Pose};

/// The fewest points an arc may have: a circle has six unknowns, and a few more show its
/// scatter.
pub const MIN_ARC_POINTS: usize = 8;

/// The smallest angle an arc may span [rad]: over less, a circle's centre and radius trade
/// against each other (20 degrees).
pub const MIN_ARC_SPAN_RAD: f64 = 0.35;

/// The smallest radius an arc may have [mm]: nearer its axis than this, the TCP's circle
/// cannot locate the axis within a tracker's tens of micrometres.
pub const MIN_ARC_RADIUS_MM: f64 = 20.0;

/// A fitted circle in space, oriented by its joint's rotation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    pub centre: Vector3<f64>,
    /// Unit normal, pointing along the joint's axis (a growing angle turns the TCP about it
    /// by the right-hand rule).
    pub normal: Vector3<f64>,
    pub radius: f64,
    /// Unit vector from the centre towards the TCP at joint angle 0 (the phase).
    pub zero: Vector3<f64>,
    /// Root mean square of the points' distances from the circle [mm].
    pub rms_mm: f64,
    /// Each axis's scatter estimated from the fit's residuals [mm].
    pub sigma_mm: f64,
    pub points: usize,
}

impl Circle {
    /// The point of the circle at joint angle `angle`.
    pub fn point_at(&self, angle: f64) -> Vector3<f64> {
        let (sin, cos) = angle.sin_cos();
        let quarter = self.normal.cross(&self.zero);
        self.centre + self.radius * (cos * self.zero + sin * quarter)
    }

    /// The point of the circle nearest `p`.
    fn nearest(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let d = p - self.centre;
        let in_plane = d - self.normal * self.normal.dot(&d);
        match in_plane.try_normalize(1e-12) {
            Some(direction) => self.centre + self.radius * direction,
            None => self.centre + self.radius * self.zero,
        }
    }
}

/// Levenberg-Marquardt's view of a circle fit: unknowns the centre (3), the radius, and two
/// tilts of the normal about the start's in-plane axes.
struct CircleProblem<'a> {
    points: &'a [Vector3<f64>],
    normal0: Vector3<f64>,
    in_plane: [Vector3<f64>; 2],
}

impl CircleProblem<'_> {
    fn normal(&self, x: &DVector<f64>) -> (Vector3<f64>, f64) {
        let m = self.normal0 + x[4] * self.in_plane[0] + x[5] * self.in_plane[1];
        let length = m.norm();
        (m / length, length)
    }

    fn centre(x: &DVector<f64>) -> Vector3<f64> {
        Vector3::new(x[0], x[1], x[2])
    }
}

impl Residuals for CircleProblem<'_> {
    /// Per point: its height above the plane and its distance from the axis less the radius.
    fn residuals_at(&self, x: &DVector<f64>) -> Option<DVector<f64>> {
        let (n, _) = self.normal(x);
        let c = Self::centre(x);
        let mut r = DVector::zeros(2 * self.points.len());
        for (i, p) in self.points.iter().enumerate() {
            let d = p - c;
            let height = n.dot(&d);
            r[2 * i] = height;
            r[2 * i + 1] = (d - height * n).norm() - x[3];
        }
        Some(r)
    }

    fn jacobian_at(&self, x: &DVector<f64>) -> Option<DMatrix<f64>> {
        let (n, length) = self.normal(x);
        let c = Self::centre(x);
        // d n / d tilt_k for the normalised sum.
        let tilts = self.in_plane.map(|t| (t - n * n.dot(&t)) / length);
        let mut j = DMatrix::zeros(2 * self.points.len(), 6);
        for (i, p) in self.points.iter().enumerate() {
            let d = p - c;
            let height = n.dot(&d);
            let radial = d - height * n;
            let rho = radial.norm();
            if rho < 1e-12 {
                return None;
            }
            let unit = radial / rho;
            for axis in 0..3 {
                j[(2 * i, axis)] = -n[axis];
                // The radial part is orthogonal to the normal, so only its own direction moves.
                j[(2 * i + 1, axis)] = -unit[axis];
            }
            j[(2 * i + 1, 3)] = -1.0;
            for (k, tilt) in tilts.iter().enumerate() {
                j[(2 * i, 4 + k)] = d.dot(tilt);
                j[(2 * i + 1, 4 + k)] = -height * unit.dot(tilt);
            }
        }
        Some(j)
    }
}

/// An orthonormal pair spanning the plane normal to `n`.
fn plane_basis(n: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = n.cross(&helper).normalize();
    [e1, n.cross(&e1)]
}

/// Fits the circle through `points`, measured at joint angles `angles` (one each, the joint
/// that turned): the normal along the joint's axis, the phase from the angles.
pub fn fit_circle(points: &[Vector3<f64>], angles: &[f64]) -> Result<Circle, CalibError> {
    if points.len() != angles.len() {
        return Err(CalibError::Data(format!(
            "an arc has {} positions and {} joint angles",
            points.len(),
            angles.len()
        )));
    }
    if points.len() < MIN_ARC_POINTS {
        return Err(CalibError::Data(format!(
            "an arc has {} points: at least {MIN_ARC_POINTS} are needed",
            points.len()
        )));
    }
    if let Some(k) = points
        .iter()
        .zip(angles)
        .position(|(p, a)| !(p.iter().all(|v| v.is_finite()) && a.is_finite()))
    {
        return Err(CalibError::Data(format!(
            "an arc's point {} is not a finite number",
            k + 1
        )));
    }
    let (low, high) = angles
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &a| {
            (l.min(a), h.max(a))
        });
    if high - low < MIN_ARC_SPAN_RAD {
        return Err(CalibError::Degenerate(format!(
            "an arc spans {:.1} degrees of its joint: at least {:.0} are needed",
            (high - low).to_degrees(),
            MIN_ARC_SPAN_RAD.to_degrees()
        )));
    }
    let count = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / count;
    let scatter = points.iter().fold(Matrix3::zeros(), |s, p| {
        let d = p - mean;
        s + d * d.transpose()
    });
    let eigen = scatter.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let normal0 = eigen.eigenvectors.column(order[0]).into_owned();
    let in_plane = plane_basis(&normal0);
    // Kasa's algebraic circle in the plane: x^2 + y^2 = 2 a x + 2 b y + c, linear in a, b, c.
    let mut design = DMatrix::zeros(points.len(), 3);
    let mut rhs = DVector::zeros(points.len());
    for (i, p) in points.iter().enumerate() {
        let d = p - mean;
        let (u, v) = (d.dot(&in_plane[0]), d.dot(&in_plane[1]));
        design[(i, 0)] = 2.0 * u;
        design[(i, 1)] = 2.0 * v;
        design[(i, 2)] = 1.0;
        rhs[i] = u * u + v * v;
    }
    let solution = design
        .svd(true, true)
        .solve(&rhs, 1e-12)
        .map_err(|e| CalibError::Degenerate(format!("an arc's circle cannot be fitted: {e}")))?;
    let (a, b) = (solution[0], solution[1]);
    let radius0 = (solution[2] + a * a + b * b).max(0.0).sqrt();
    let centre0 = mean + a * in_plane[0] + b * in_plane[1];
    let x0 = DVector::from_vec(vec![centre0.x, centre0.y, centre0.z, radius0, 0.0, 0.0]);
    let problem = CircleProblem {
        points,
        normal0,
        in_plane,
    };
    let (x, report) = minimize(&problem, x0);
    if !report.termination.was_successful() {
        return Err(CalibError::Solver {
            solver: "circle",
            message: format!("{:?}", report.termination),
        });
    }
    let residuals = problem
        .residuals_at(&x)
        .ok_or_else(|| CalibError::Degenerate("an arc passes through its own axis".into()))?;
    let (mut normal, _) = problem.normal(&x);
    let centre = CircleProblem::centre(&x);
    let radius = x[3];
    if radius.is_nan() || radius < MIN_ARC_RADIUS_MM {
        return Err(CalibError::Degenerate(format!(
            "an arc's radius is {radius:.1} mm: the TCP must be at least {MIN_ARC_RADIUS_MM} mm from the turning joint's axis"
        )));
    }
    // Orient the normal by the right-hand rule: consecutive points turn about it as the angle
    // grows.
    let turning: f64 = points
        .windows(2)
        .zip(angles.windows(2))
        .map(|(p, a)| (p[0] - centre).cross(&(p[1] - centre)).dot(&normal) * (a[1] - a[0]).signum())
        .sum();
    if turning < 0.0 {
        normal = -normal;
    }
    // The phase: the direction at angle zero, the mean over the points of each one's
    // direction turned back by its angle.
    let quarter = |n: &Vector3<f64>, e: &Vector3<f64>| n.cross(e);
    let [e1, _] = plane_basis(&normal);
    let e2 = quarter(&normal, &e1);
    let (mut sum_cos, mut sum_sin) = (0.0, 0.0);
    for (p, &angle) in points.iter().zip(angles) {
        let d = p - centre;
        let seen = d.dot(&e2).atan2(d.dot(&e1)) - angle;
        sum_cos += seen.cos();
        sum_sin += seen.sin();
    }
    let phase = sum_sin.atan2(sum_cos);
    let zero = phase.cos() * e1 + phase.sin() * e2;
    let freedom = (residuals.len() as f64 - 6.0).max(1.0);
    Ok(Circle {
        centre,
        normal,
        radius,
        zero,
        rms_mm: (residuals.norm_squared() / points.len() as f64).sqrt(),
        sigma_mm: (residuals.norm_squared() / freedom).sqrt(),
        points: points.len(),
    })
}

/// One arc of a tracker campaign: the tracker's positions while `joint` (0-based) turned, the
/// others held.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Arc {
    pub joint: usize,
    pub measurements: Vec<Measurement>,
}

/// The joints the arcs turn (0-based): joint 1 once and joint 2 at one or more `q1` for the
/// base; joints 5, 6 and 7 once each for the tool, all three from the same configuration.
pub const BASE_ARC_JOINTS: [usize; 2] = [0, 1];
pub const TOOL_ARC_JOINTS: [usize; 3] = [4, 5, 6];

/// A harmonic drive's transmission accuracy, the catalogue's 1 arcmin peak to peak, as the
/// standard deviation of a sinusoid of that range [rad]: what one reading of a joint's angle
/// is off by, and what the base's heading takes from the `q1` of each joint-2 arc.
pub const JOINT_READING_SIGMA_RAD: f64 =
    2.908_882_086_657_216e-4 / (2.0 * std::f64::consts::SQRT_2);

/// A line in the world: a point on it and its unit direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Line {
    pub point: Vector3<f64>,
    pub direction: Vector3<f64>,
}

/// The point nearest all `lines` in the least-squares sense, and its largest distance from
/// one of them (how far the axes miss a common point).
fn nearest_point(lines: &[Line]) -> Result<(Vector3<f64>, f64), CalibError> {
    let mut normal = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for line in lines {
        let projector = Matrix3::identity() - line.direction * line.direction.transpose();
        normal += projector;
        rhs += projector * line.point;
    }
    let point = normal
        .try_inverse()
        .map(|inverse| inverse * rhs)
        .ok_or_else(|| CalibError::Degenerate("the arcs' axes are parallel".into()))?;
    let miss = lines
        .iter()
        .map(|line| {
            let d = point - line.point;
            (d - line.direction * line.direction.dot(&d)).norm()
        })
        .fold(0.0, f64::max);
    Ok((point, miss))
}

/// What the arcs measured: the axes and the points they meet at, in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ArcFrames {
    /// Joint 1's axis, its direction the base's z.
    pub axis1: Line,
    /// Where joints 1 and 2 meet.
    pub shoulder: Vector3<f64>,
    /// Joint 2's direction in each of its arcs, and `q1` while it turned.
    pub axis2: Vec<(Vector3<f64>, f64)>,
    /// Where joints 5, 6 and 7 meet.
    pub wrist: Vector3<f64>,
    /// Joints 6 and 7's directions at the tool arcs' configuration, and its `q7`.
    pub axis6: Vector3<f64>,
    pub axis7: Vector3<f64>,
    pub tool_at_q7: f64,
    /// The TCP at the tool arcs' configuration (joint 7's circle at that `q7`).
    pub tcp: Vector3<f64>,
    /// Each arc's circle, in the arcs' order, with its joint.
    pub circles: Vec<(usize, Circle)>,
    /// How far joints 1 and 2 miss a common point, and 5, 6, 7 [mm].
    pub shoulder_miss_mm: f64,
    pub wrist_miss_mm: f64,
}

/// The mean of `joint` over an arc that should hold it still, refused if it moved.
fn held(arc: &Arc, joint: usize) -> Result<f64, CalibError> {
    let values: Vec<f64> = arc.measurements.iter().map(|m| m.joints[joint]).collect();
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    // Joint noise and a few microradians of settling are not motion; a hundredth of a degree is.
    const HELD_RAD: f64 = 2e-4;
    if values.iter().any(|v| (v - mean).abs() > HELD_RAD) {
        return Err(CalibError::Data(format!(
            "joint {} moved during joint {}'s arc: an arc turns one joint, the others held",
            joint + 1,
            arc.joint + 1
        )));
    }
    Ok(mean)
}

/// The circle of `arc`, its errors naming the arc's joint.
fn fit_arc(arc: &Arc) -> Result<Circle, CalibError> {
    let points: Vec<Vector3<f64>> = arc.measurements.iter().map(|m| m.position).collect();
    let angles: Vec<f64> = arc
        .measurements
        .iter()
        .map(|m| m.joints[arc.joint])
        .collect();
    let name = |m: String| format!("joint {}'s arc: {m}", arc.joint + 1);
    fit_circle(&points, &angles).map_err(|e| match e {
        CalibError::Data(m) => CalibError::Data(name(m)),
        CalibError::Degenerate(m) => CalibError::Degenerate(name(m)),
        other => other,
    })
}

impl ArcFrames {
    /// The frames from `arcs`: joint 1's arc once, joint 2's at least once, joints 5, 6, 7's
    /// once each.
    pub fn measure(arcs: &[Arc]) -> Result<Self, CalibError> {
        let of = |joint: usize| arcs.iter().filter(move |a| a.joint == joint);
        for joint in [0, 4, 5, 6] {
            let count = of(joint).count();
            if count != 1 {
                return Err(CalibError::Data(format!(
                    "the frames need one arc of joint {}; the campaign has {count}",
                    joint + 1
                )));
            }
        }
        if of(1).next().is_none() {
            return Err(CalibError::Data(
                "the base needs at least one arc of joint 2; the campaign has none".into(),
            ));
        }
        if let Some(arc) = arcs.iter().find(|a| ![0, 1, 4, 5, 6].contains(&a.joint)) {
            return Err(CalibError::Data(format!(
                "an arc of joint {} tells neither frame anything: arcs turn joints 1, 2, 5, 6 or 7",
                arc.joint + 1
            )));
        }
        let circles = arcs
            .iter()
            .map(|arc| Ok((arc.joint, fit_arc(arc)?)))
            .collect::<Result<Vec<_>, CalibError>>()?;
        let line = |c: &Circle| Line {
            point: c.centre,
            direction: c.normal,
        };
        let circle_of = |joint: usize| {
            circles
                .iter()
                .find(|(j, _)| *j == joint)
                .map(|(_, c)| *c)
                .ok_or_else(|| CalibError::Data(format!("no arc of joint {}", joint + 1)))
        };
        let c1 = circle_of(0)?;
        let shoulder_lines: Vec<Line> = circles
            .iter()
            .filter(|(j, _)| *j <= 1)
            .map(|(_, c)| line(c))
            .collect();
        let (shoulder, shoulder_miss_mm) = nearest_point(&shoulder_lines)?;
        let [c5, c6, c7] = TOOL_ARC_JOINTS.map(circle_of);
        let (c5, c6, c7) = (c5?, c6?, c7?);
        let (wrist, wrist_miss_mm) = nearest_point(&[line(&c5), line(&c6), line(&c7)])?;
        let mut axis2 = Vec::new();
        for (arc, (_, circle)) in arcs.iter().zip(&circles) {
            if arc.joint == 1 {
                axis2.push((circle.normal, held(arc, 0)?));
            }
        }
        // The tool arcs share one configuration: each joint held in the others' arcs.
        let mut tool_at_q7 = 0.0;
        for arc in arcs.iter().filter(|a| TOOL_ARC_JOINTS.contains(&a.joint)) {
            for &joint in TOOL_ARC_JOINTS.iter().filter(|&&j| j != arc.joint) {
                let value = held(arc, joint)?;
                if joint == 6 {
                    tool_at_q7 = value;
                }
            }
        }
        Ok(Self {
            axis1: line(&c1),
            shoulder,
            axis2,
            wrist,
            axis6: c6.normal,
            axis7: c7.normal,
            tool_at_q7,
            tcp: c7.point_at(tool_at_q7),
            circles,
            shoulder_miss_mm,
            wrist_miss_mm,
        })
    }

    /// The world->base pose that puts `chain`'s joint 1 on the measured axis and its joint 2
    /// where it was measured (the heading the mean over joint 2's arcs, so that their `q1`
    /// readings' errors average). The chain's first row must have no twist and no length
    /// (`alpha0 = a0 = 0`, as every iiwa table): the base's z is then joint 1's axis.
    pub fn base_for(&self, chain: &MdhChain) -> Pose {
        let [first, second, ..] = chain.rows();
        let z = self.axis1.direction;
        let [e1, e2] = plane_basis(&z);
        let (mut sum_cos, mut sum_sin) = (0.0, 0.0);
        for (direction, q1) in &self.axis2 {
            // Joint 2's direction in the base frame at this q1, by the chain.
            let turn = first.theta + q1;
            let local = Rotation3::from_axis_angle(&Vector3::z_axis(), turn)
                * Vector3::new(0.0, -second.alpha.sin(), second.alpha.cos());
            let predicted = local.y.atan2(local.x);
            let seen = direction.dot(&e2).atan2(direction.dot(&e1));
            let (sin, cos) = (seen - predicted).sin_cos();
            sum_cos += cos;
            sum_sin += sin;
        }
        let heading = sum_sin.atan2(sum_cos);
        let x = heading.cos() * e1 + heading.sin() * e2;
        let y = z.cross(&x);
        let rotation = Rotation3::from_basis_unchecked(&[x, y, z]);
        Pose::from_parts((self.shoulder - first.d * z).into(), rotation)
    }

    /// The flange->TCP translation that puts `chain`'s TCP where the tracker saw it relative
    /// to the measured wrist.
    pub fn tool_for(&self, chain: &MdhChain) -> Vector3<f64> {
        let last = chain.rows()[6];
        let z = self.axis7;
        // Joint 6's x is the common normal of joints 6 and 7 (z6 x z7 / sin alpha6).
        let x6 = (self.axis6.cross(&z) * last.alpha.sin().signum()).normalize();
        let x6 = (x6 - z * z.dot(&x6)).normalize();
        let turn = last.theta + self.tool_at_q7;
        let x = turn.cos() * x6 + turn.sin() * z.cross(&x6);
        let y = z.cross(&x);
        let flange = self.wrist + last.a * x6 + last.d * z;
        let d = self.tcp - flange;
        Vector3::new(d.dot(&x), d.dot(&y), d.dot(&z))
    }
}

/// The frames' standard deviations, from [`frame_uncertainty`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameUncertainty {
    /// The base's origin, per world axis [mm].
    pub base_translation_mm: Vector3<f64>,
    /// The base's rotation, as a rotation vector in the world frame [rad].
    pub base_rotation_rad: Vector3<f64>,
    /// The tool's translation in the flange frame [mm].
    pub tool_mm: Vector3<f64>,
    pub replicates: usize,
}

/// The standard deviations of the base and tool `chain` gets from `arcs`, by a parametric
/// bootstrap of `replicates` redraws (seeded): each arc's points put on its fitted circle and
/// scattered by the deviation its fit left (the tracker's and the arm's), the frames measured
/// again. The heading about joint 1 also carries the error of each joint-2 arc's `q1` reading
/// ([`JOINT_READING_SIGMA_RAD`], averaged over the arcs), which no redraw of the positions
/// shows.
pub fn frame_uncertainty(
    arcs: &[Arc],
    frames: &ArcFrames,
    chain: &MdhChain,
    replicates: usize,
    seed: u64,
) -> Result<FrameUncertainty, CalibError> {
    let base = frames.base_for(chain);
    let tool = frames.tool_for(chain);
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut sums = [Vector3::zeros(); 3];
    let mut count = 0usize;
    for _ in 0..replicates {
        let replicate: Vec<Arc> = arcs
            .iter()
            .zip(&frames.circles)
            .map(|(arc, (_, circle))| Arc {
                joint: arc.joint,
                measurements: arc
                    .measurements
                    .iter()
                    .map(|m| {
                        let noise = Vector3::from_fn(|_, _| {
                            let z: f64 = StandardNormal.sample(&mut rng);
                            z * circle.sigma_mm
                        });
                        Measurement {
                            position: circle.nearest(&m.position) + noise,
                            ..*m
                        }
                    })
                    .collect(),
            })
            .collect();
        // A redraw a fit refuses is not an uncertainty; the others measure it.
        let Ok(again) = ArcFrames::measure(&replicate) else {
            continue;
        };
        let other = again.base_for(chain);
        let turn = (other.rotation * base.rotation.inverse()).scaled_axis();
        let shift = other.translation.vector - base.translation.vector;
        let tool_shift = again.tool_for(chain) - tool;
        for (sum, d) in sums.iter_mut().zip([shift, turn, tool_shift]) {
            *sum += d.component_mul(&d);
        }
        count += 1;
    }
    if count < 2 {
        return Err(CalibError::Degenerate(
            "the arcs' bootstrap found no usable redraw".into(),
        ));
    }
    let [t, r, u] = sums.map(|s| s / count as f64);
    let heading_variance = JOINT_READING_SIGMA_RAD.powi(2) / frames.axis2.len() as f64;
    let axis = frames.axis1.direction;
    let r = r + axis.component_mul(&axis) * heading_variance;
    Ok(FrameUncertainty {
        base_translation_mm: t.map(f64::sqrt),
        base_rotation_rad: r.map(f64::sqrt),
        tool_mm: u.map(f64::sqrt),
        replicates: count,
    })
}

/// One planned arc: the joint it turns (0-based) and its configurations in order.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedArc {
    pub joint: usize,
    pub configurations: Vec<JointVector>,
}

/// The paper's arc counts: 150 measurements for the base, 153 for the tool (three arcs of 51).
pub const PAPER_BASE_ARC_POINTS: usize = 150;
pub const PAPER_TOOL_ARC_POINTS: usize = 51;

/// The `q1` of joint 2's arcs [deg]: a third of a turn apart, so that the readings' error once
/// per output turn cancels in the mean heading.
pub const JOINT2_ARC_Q1_DEG: [f64; 3] = [-120.0, 0.0, 120.0];

/// The arcs of the frames' measurement within `limits` (radians, symmetric): the base's
/// `base_points` half on joint 1's arc, half over joint 2's three; `tool_points` on each of
/// joints 5, 6 and 7.
///
/// Joint 1 turns the arm reaching out (its circle about 1.5 m across; the load on every joint
/// stays the same as it turns, so the arm's give does not bend the circle). Joint 2 tilts the
/// straight arm through the vertical: the joints that give under the changing load (2, 4, 6)
/// are then parallel to joint 2 and in line with the TCP, so their twist moves the TCP along
/// its circle, not off it. The tool's arcs start from a bent wrist, so that joints 5 and 7
/// are apart and joint 6's circle sweeps the tool round the wrist.
pub fn arc_plan(limits: &[f64; JOINTS], base_points: usize, tool_points: usize) -> Vec<PlannedArc> {
    let deg = f64::to_radians;
    let reach =
        JointVector::from_column_slice(&[0.0, deg(45.0), 0.0, deg(-60.0), 0.0, deg(45.0), 0.0]);
    let wrist =
        JointVector::from_column_slice(&[0.0, deg(30.0), 0.0, deg(-90.0), 0.0, deg(45.0), 0.0]);
    let sweep = |start: &JointVector, joint: usize, points: usize, span: f64| {
        let half = span * limits[joint];
        let configurations = (0..points)
            .map(|k| {
                let mut q = *start;
                let share = if points > 1 {
                    k as f64 / (points - 1) as f64
                } else {
                    0.5
                };
                q[joint] = start[joint] - half + 2.0 * half * share;
                q
            })
            .collect();
        PlannedArc {
            joint,
            configurations,
        }
    };
    let joint1_points = base_points.div_ceil(2);
    let joint2_points = (base_points - joint1_points) / JOINT2_ARC_Q1_DEG.len();
    let mut arcs = vec![sweep(&reach, 0, joint1_points, 0.9)];
    for q1 in JOINT2_ARC_Q1_DEG {
        let mut straight = JointVector::zeros();
        straight[0] = deg(q1);
        arcs.push(sweep(&straight, 1, joint2_points, 0.5));
    }
    arcs.extend([
        sweep(&wrist, 4, tool_points, 0.9),
        sweep(&wrist, 5, tool_points, 0.3),
        sweep(&wrist, 6, tool_points, 0.9),
    ]);
    arcs
}

/// The paper's arcs: 150 measurements for the base, 153 for the tool.
pub fn paper_arc_plan(limits: &[f64; JOINTS]) -> Vec<PlannedArc> {
    arc_plan(limits, PAPER_BASE_ARC_POINTS, PAPER_TOOL_ARC_POINTS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::RobotModel;

    fn circle_points(
        centre: Vector3<f64>,
        normal: Vector3<f64>,
        radius: f64,
        angles: &[f64],
    ) -> Vec<Vector3<f64>> {
        let [e1, e2] = plane_basis(&normal);
        angles
            .iter()
            .map(|a| centre + radius * (a.cos() * e1 + a.sin() * e2))
            .collect()
    }

    #[test]
    fn a_circle_is_recovered_exactly_with_its_orientation_and_phase() {
        let centre = Vector3::new(120.0, -40.0, 700.0);
        let normal = Vector3::new(0.3, -0.2, 0.9).normalize();
        for (span, sign) in [(6.0, 1.0), (0.5, 1.0), (3.0, -1.0)] {
            let angles: Vec<f64> = (0..30).map(|k| -1.0 + span * k as f64 / 29.0).collect();
            let points = circle_points(centre, normal, 250.0, &angles);
            let joint: Vec<f64> = angles.iter().map(|a| sign * a + 0.25).collect();
            let circle = fit_circle(&points, &joint).unwrap();
            assert!((circle.centre - centre).norm() < 1e-8, "{circle:?}");
            assert!((circle.radius - 250.0).abs() < 1e-8);
            assert!((circle.normal - sign * normal).norm() < 1e-10, "{circle:?}");
            for (p, q) in points.iter().zip(&joint) {
                assert!((circle.point_at(*q) - p).norm() < 1e-7);
            }
            assert!(circle.rms_mm < 1e-9);
        }
    }

    #[test]
    fn a_noisy_circle_is_within_its_scatter_and_the_scatter_is_estimated() {
        let mut rng = SmallRng::seed_from_u64(3);
        let centre = Vector3::new(0.0, 0.0, 340.0);
        let angles: Vec<f64> = (0..75).map(|k| -2.5 + 5.0 * k as f64 / 74.0).collect();
        let sigma = 0.02;
        let points: Vec<Vector3<f64>> = circle_points(centre, Vector3::z(), 600.0, &angles)
            .into_iter()
            .map(|p| {
                p + Vector3::from_fn(|_, _| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    sigma * z
                })
            })
            .collect();
        let circle = fit_circle(&points, &angles).unwrap();
        assert!((circle.centre - centre).norm() < 5.0 * sigma, "{circle:?}");
        assert!((circle.normal - Vector3::z()).norm() < 1e-4);
        assert!((circle.sigma_mm / sigma - 1.0).abs() < 0.25, "{circle:?}");
    }

    #[test]
    fn arcs_that_cannot_locate_an_axis_are_refused_with_the_reason() {
        let angles: Vec<f64> = (0..20).map(|k| 0.01 * k as f64).collect();
        let points = circle_points(Vector3::zeros(), Vector3::z(), 300.0, &angles);
        let error = fit_circle(&points, &angles).unwrap_err().to_string();
        assert!(error.contains("spans 10.9 degrees"), "{error}");
        let angles: Vec<f64> = (0..20).map(|k| 0.2 * k as f64).collect();
        let points = circle_points(Vector3::zeros(), Vector3::z(), 5.0, &angles);
        let error = fit_circle(&points, &angles).unwrap_err().to_string();
        assert!(error.contains("radius is 5.0 mm"), "{error}");
        let error = fit_circle(&points[..4], &angles[..4])
            .unwrap_err()
            .to_string();
        assert!(error.contains("4 points"), "{error}");
        let mut bad = points.clone();
        bad[3].y = f64::NAN;
        let error = fit_circle(&bad, &angles).unwrap_err().to_string();
        assert!(error.contains("point 4"), "{error}");
    }

    /// The arcs of `plan` measured exactly on `model` (its chain, base and tool).
    fn exact_arcs(model: &RobotModel, plan: &[PlannedArc]) -> Vec<Arc> {
        plan.iter()
            .map(|arc| Arc {
                joint: arc.joint,
                measurements: arc
                    .configurations
                    .iter()
                    .map(|q| Measurement {
                        joints: *q,
                        position: model.tcp_position(q),
                        torque: None,
                    })
                    .collect(),
            })
            .collect()
    }

    /// A model away from the configuration: base turned and shifted, tool eccentric, and a
    /// chain whose tool-side row is not the nominal.
    fn displaced_model(chain: MdhChain) -> RobotModel {
        let mut model = RobotModel::iiwa7_nominal().with_chain(chain);
        model.base = Pose::from_parts(
            Vector3::new(412.0, -93.5, 17.25).into(),
            Rotation3::from_scaled_axis(Vector3::new(0.004, -0.003, 0.7)),
        );
        model.tool = Vector3::new(35.2, -0.4, 95.3);
        model
    }

    #[test]
    fn exact_arcs_give_the_true_frames_of_any_chain() {
        let table6 = MdhChain::new(crate::model::IIWA7_PAPER_TABLE6);
        let mut rows = *MdhChain::iiwa7_nominal().rows();
        rows[6].theta = 0.02;
        rows[6].d = 125.0;
        rows[0].theta = -0.01;
        rows[0].d = 341.0;
        for chain in [MdhChain::iiwa7_nominal(), table6, MdhChain::new(rows)] {
            let model = displaced_model(chain.clone());
            let plan = paper_arc_plan(&model.limits.position);
            let frames = ArcFrames::measure(&exact_arcs(&model, &plan)).unwrap();
            let base = frames.base_for(&chain);
            let shift = (base.translation.vector - model.base.translation.vector).norm();
            let turn = (base.rotation * model.base.rotation.inverse()).angle();
            assert!(shift < 1e-3 && turn < 1e-6, "{shift} mm, {turn} rad");
            let tool = frames.tool_for(&chain);
            assert!(
                (tool - model.tool).norm() < 2e-3,
                "{tool} against {}",
                model.tool
            );
        }
    }

    #[test]
    fn the_bootstrap_deviations_cover_the_errors_of_noisy_arcs() {
        let chain = MdhChain::new(crate::model::IIWA7_PAPER_TABLE6);
        let model = displaced_model(chain.clone());
        let plan = paper_arc_plan(&model.limits.position);
        let mut rng = SmallRng::seed_from_u64(17);
        let mut arcs = exact_arcs(&model, &plan);
        for m in arcs.iter_mut().flat_map(|a| a.measurements.iter_mut()) {
            m.position += Vector3::from_fn(|_, _| {
                let z: f64 = StandardNormal.sample(&mut rng);
                0.016 * z
            });
        }
        let frames = ArcFrames::measure(&arcs).unwrap();
        let sigma = frame_uncertainty(&arcs, &frames, &chain, 200, 5).unwrap();
        println!("{sigma:?}");
        let base = frames.base_for(&chain);
        let shift = base.translation.vector - model.base.translation.vector;
        let turn = (base.rotation * model.base.rotation.inverse()).scaled_axis();
        let tool = frames.tool_for(&chain) - model.tool;
        for (error, sigma) in [
            (shift, sigma.base_translation_mm),
            (turn, sigma.base_rotation_rad),
            (tool, sigma.tool_mm),
        ] {
            for axis in 0..3 {
                assert!(sigma[axis] > 0.0 && sigma[axis] < 0.2, "{sigma:?}");
                assert!(
                    error[axis].abs() < 4.0 * sigma[axis],
                    "{error} against {sigma}"
                );
            }
        }
    }
}
