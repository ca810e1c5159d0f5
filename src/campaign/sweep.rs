//! The sweep of one sphere: the grid of coupled poses, its order, and which poses the robot can
//! reach.
//!
//! Every pose rotates the coupling about the sphere centre (the TCP stays put) by rotations
//! about the base axes, times the arm angle. The order is a serpentine through the grid (each
//! inner loop runs backwards every other pass), so consecutive poses differ by one grid step in
//! one coordinate: the shortest tour a grid allows.
//!
//! The approach orientation (the cup's axis and its roll) is chosen per sphere: the one that
//! keeps the most poses reachable inside the joint limits and clear of the shoulder, elbow and
//! wrist singularities, searched over tilts of the axis from vertical towards and away from the
//! robot and rolls about it.

use nalgebra::{Rotation3, Translation3, Unit, Vector3};

use crate::config::SweepGrid;
use crate::model::rotation_xyz;
use crate::model::{ArmConfig, IkError, JointVector, Pose, RobotModel};

/// Smallest |q2|, |q4|, |q6| a sweep pose may have: closer, small rotations need large joint
/// motions [rad].
pub const SINGULARITY_MARGIN: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// One pose of a sweep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepPose {
    /// Index in the full grid (x slowest, then y, z, arm angle): stable across reduced runs.
    pub index: usize,
    /// Rotations about the base x, y, z axes [rad].
    pub rotation: [f64; 3],
    pub arm_angle: f64,
}

impl SweepPose {
    /// The coupled setpoint orientation for the approach orientation `approach`.
    pub fn orientation(&self, approach: &Rotation3<f64>) -> Rotation3<f64> {
        SweepPoint::from(self).orientation(approach)
    }
}

/// The radical inverse of `index` in `base` (van der Corput): the Halton sequence's
/// coordinate.
fn radical_inverse(mut index: usize, base: usize) -> f64 {
    let (mut fraction, mut value) = (1.0, 0.0);
    while index > 0 {
        fraction /= base as f64;
        value += fraction * (index % base) as f64;
        index /= base;
    }
    value
}

/// `limit` cells of a grid of `full` values per axis, spread over all four axes (the rotations
/// and the arm angle alike): the cells of the four-dimensional Halton sequence (bases 2, 3, 5,
/// 7), the first `limit` distinct ones: every axis sees each of its values in a share near
/// `1 / full`, and the poses fill the grid without clusters.
fn spread_cells(full: [usize; 4], limit: usize) -> Vec<[usize; 4]> {
    const BASES: [usize; 4] = [2, 3, 5, 7];
    let total: usize = full.iter().product();
    let mut seen = vec![false; total];
    let mut cells = Vec::with_capacity(limit);
    let mut k = 0;
    // Every cell is reached within a bounded stretch of the sequence; the bound is a guard.
    while cells.len() < limit.min(total) && k < 1000 * total {
        k += 1;
        let cell: [usize; 4] = std::array::from_fn(|a| {
            ((radical_inverse(k, BASES[a]) * full[a] as f64) as usize).min(full[a] - 1)
        });
        let flat = ((cell[0] * full[1] + cell[1]) * full[2] + cell[2]) * full[3] + cell[3];
        if !seen[flat] {
            seen[flat] = true;
            cells.push(cell);
        }
    }
    cells
}

/// The grid in serpentine order (consecutive poses one step apart). With `limit`, `limit` poses
/// spread over all four axes ([`spread_cells`]: the arm angle varies as much as the
/// rotations, which keeps a reduced sweep as well conditioned as it can be), visited in the
/// full serpentine's order so that consecutive poses stay close.
pub fn ordered(grid: &SweepGrid, limit: Option<usize>) -> Vec<SweepPose> {
    let axes = grid.axes();
    let full = axes.map(<[f64]>::len);
    let mut poses = Vec::with_capacity(grid.len());
    let mut forward = [true; 4];
    let pick = |axis: usize, step: usize, forward: bool| {
        if forward { step } else { full[axis] - 1 - step }
    };
    for a_step in 0..full[0] {
        let a = pick(0, a_step, true);
        for b_step in 0..full[1] {
            let b = pick(1, b_step, forward[1]);
            for c_step in 0..full[2] {
                let c = pick(2, c_step, forward[2]);
                for d_step in 0..full[3] {
                    let d = pick(3, d_step, forward[3]);
                    poses.push(SweepPose {
                        index: ((a * full[1] + b) * full[2] + c) * full[3] + d,
                        rotation: [axes[0][a], axes[1][b], axes[2][c]],
                        arm_angle: axes[3][d],
                    });
                }
                forward[3] = !forward[3];
            }
            forward[2] = !forward[2];
        }
        forward[1] = !forward[1];
    }
    match limit {
        Some(n) if n > 0 && n < poses.len() => {
            let mut chosen = vec![false; poses.len()];
            for cell in spread_cells(full, n) {
                chosen[((cell[0] * full[1] + cell[1]) * full[2] + cell[2]) * full[3] + cell[3]] =
                    true;
            }
            poses.retain(|pose| chosen[pose.index]);
            poses
        }
        _ => poses,
    }
}

/// Why a pose cannot be swept.
pub fn unreachable_reason(
    model: &RobotModel,
    centre: &Vector3<f64>,
    orientation: &Rotation3<f64>,
    arm_angle: f64,
    config: ArmConfig,
) -> Result<JointVector, String> {
    let pose = Pose::from_parts(Translation3::from(*centre), *orientation);
    match model.inverse(&pose, arm_angle, config) {
        Ok(q) => {
            for (joint, index) in [(2, 1), (4, 3), (6, 5)] {
                if q[index].abs() < SINGULARITY_MARGIN {
                    return Err(format!(
                        "joint {joint} at {:.1} deg, within {:.0} deg of a singularity",
                        q[index].to_degrees(),
                        SINGULARITY_MARGIN.to_degrees()
                    ));
                }
            }
            Ok(q)
        }
        Err(IkError::OutsideLimits {
            joint,
            value,
            limit,
        }) => Err(beyond_limit(joint, value, limit)),
        Err(other) => Err(other.to_string()),
    }
}

/// Why a pose is skipped for a joint past its limit [rad in, degrees out], with as many
/// decimals as it takes to show the two differ.
fn beyond_limit(joint: usize, value: f64, limit: f64) -> String {
    let (value, limit) = crate::text::distinct(value.to_degrees(), limit.to_degrees());
    format!("joint {joint} would be at {value} deg, beyond its {limit} deg limit")
}

/// The approach frame of a sphere at `centre` coupled at `orientation`: `height` mm back from
/// the centre along the cup's axis.
pub fn approach_frame(centre: &Vector3<f64>, orientation: &Rotation3<f64>, height: f64) -> Pose {
    Pose::from_parts(
        Translation3::from(centre - orientation * Vector3::z() * height),
        *orientation,
    )
}

/// The approach orientation for a sphere at `centre`: the cup's axis tilted from straight down
/// and rolled about itself so that the most of `poses` are reachable in `config`, among the
/// orientations whose approach frame (`height` mm back along the axis, arm angle 0) is
/// reachable too. `None` when no orientation reaches its approach frame.
pub fn approach_orientation(
    model: &RobotModel,
    centre: &Vector3<f64>,
    height: f64,
    poses: &[SweepPose],
    config: ArmConfig,
) -> Option<Rotation3<f64>> {
    let down = rotation_xyz(0.0, std::f64::consts::PI, 0.0);
    let outwards = centre - model.base.translation.vector;
    let horizontal = Vector3::new(outwards.x, outwards.y, 0.0);
    let tilt_axis = if horizontal.norm() > 1e-9 {
        Unit::new_normalize(Vector3::z().cross(&horizontal))
    } else {
        Vector3::x_axis()
    };
    let mut best: Option<(usize, Rotation3<f64>)> = None;
    for tilt_deg in (-50..=50).step_by(5) {
        for roll_deg in (0..360).step_by(30) {
            let orientation =
                Rotation3::from_axis_angle(&tilt_axis, f64::from(tilt_deg).to_radians())
                    * down
                    * rotation_xyz(0.0, 0.0, f64::from(roll_deg).to_radians());
            let approach = approach_frame(centre, &orientation, height);
            if model.inverse(&approach, 0.0, config).is_err() {
                continue;
            }
            let reachable = poses
                .iter()
                .filter(|pose| {
                    unreachable_reason(
                        model,
                        centre,
                        &pose.orientation(&orientation),
                        pose.arm_angle,
                        config,
                    )
                    .is_ok()
                })
                .count();
            if best.is_none_or(|(count, _)| reachable > count) {
                best = Some((reachable, orientation));
            }
        }
    }
    best.map(|(_, orientation)| orientation)
}

/// A pose of a sweep and the joints that sweep it, or why it cannot be swept.
pub type PoseReach = (SweepPose, Result<JointVector, String>);

/// One sphere's sweep as the campaign plans it: the approach orientation, chosen on
/// `full_grid` so a reduced campaign couples the way the full one does (straight down when no
/// orientation reaches its approach frame), and for each pose of `grid` the joints that sweep
/// it or why it cannot be swept.
pub fn plan_sphere(
    model: &RobotModel,
    centre: &Vector3<f64>,
    height: f64,
    grid: &[SweepPose],
    full_grid: &[SweepPose],
    config: ArmConfig,
) -> (Rotation3<f64>, Vec<PoseReach>) {
    let approach = approach_orientation(model, centre, height, full_grid, config)
        .unwrap_or_else(|| rotation_xyz(0.0, std::f64::consts::PI, 0.0));
    let poses = grid
        .iter()
        .map(|pose| {
            let reach = unreachable_reason(
                model,
                centre,
                &pose.orientation(&approach),
                pose.arm_angle,
                config,
            );
            (*pose, reach)
        })
        .collect();
    (approach, poses)
}

/// A point of a sweep path: rotations about the base axes and arm angle [rad].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepPoint {
    pub rotation: [f64; 3],
    pub arm_angle: f64,
}

impl SweepPoint {
    /// Where a sphere's sweep begins: coupled at the approach orientation, arm angle 0.
    pub const COUPLED: SweepPoint = SweepPoint {
        rotation: [0.0; 3],
        arm_angle: 0.0,
    };

    /// The coupled setpoint orientation for the approach orientation `approach`.
    pub fn orientation(&self, approach: &Rotation3<f64>) -> Rotation3<f64> {
        rotation_xyz(self.rotation[0], self.rotation[1], self.rotation[2]) * approach
    }
}

impl From<&SweepPose> for SweepPoint {
    fn from(pose: &SweepPose) -> Self {
        SweepPoint {
            rotation: pose.rotation,
            arm_angle: pose.arm_angle,
        }
    }
}

/// What a coupled move on one sphere is checked against: the daemon's model, the coupled
/// centre, the approach orientation and the arm's configuration.
#[derive(Clone, Copy)]
pub struct Coupled<'a> {
    pub model: &'a RobotModel,
    pub centre: &'a Vector3<f64>,
    pub approach: &'a Rotation3<f64>,
    pub config: ArmConfig,
}

impl Coupled<'_> {
    /// The inverse kinematics in `config` at 17 evenly spaced points of the straight move the
    /// control loop makes from `from` to `to` (the shortest rotation, the arm angle linear),
    /// both ends included.
    fn along_leg(
        &self,
        from: SweepPoint,
        to: SweepPoint,
    ) -> impl Iterator<Item = Result<JointVector, IkError>> + '_ {
        const POINTS: usize = 16;
        let start = from.orientation(self.approach);
        let turn =
            crate::model::rotation_vector(&(to.orientation(self.approach) * start.inverse()));
        (0..=POINTS).map(move |i| {
            let s = i as f64 / POINTS as f64;
            let rotation = Rotation3::new(turn * s) * start;
            let psi = from.arm_angle + (to.arm_angle - from.arm_angle) * s;
            let pose = Pose::from_parts(Translation3::from(*self.centre), rotation);
            self.model.inverse(&pose, psi, self.config)
        })
    }

    /// Whether the straight move from `from` to `to` stays clear of singularities and joint
    /// limits: every point of [`Self::along_leg`] reachable with |q2|, |q4|, |q6| at least the
    /// margin and no joint moving more than 15 deg between two of them (a jump means a branch
    /// switch).
    pub fn leg_is_safe(&self, from: SweepPoint, to: SweepPoint) -> bool {
        const MAX_STEP: f64 = 15.0 * std::f64::consts::PI / 180.0;
        let mut previous: Option<JointVector> = None;
        for q in self.along_leg(from, to) {
            let Ok(q) = q else {
                return false;
            };
            if [1, 3, 5].iter().any(|&j| q[j].abs() < SINGULARITY_MARGIN) {
                return false;
            }
            if previous.is_some_and(|p| (q - p).amax() > MAX_STEP) {
                return false;
            }
            previous = Some(q);
        }
        true
    }

    /// How the sweep gets from `from` to `to`: by a safe path from here if there is one, else
    /// by a safe path from the coupled start (the coupling released and seated again first),
    /// else straight.
    ///
    /// Where a sphere's poses have a wrist joint near +-180 deg, neighbouring poses can sit on
    /// either side of it (q5 at -163.6 and +167.3 deg one grid step apart on the paper's far
    /// sphere): no motion of the seated coupling joins them without passing the joint's limit,
    /// and a move tried anyway ends on another arm-angle branch, a fault. From the coupled
    /// start the same pose is often a safe path away.
    pub fn route(&self, from: SweepPoint, to: SweepPoint) -> Route {
        if let Some(path) = self.safe_path(from, to) {
            return Route::Safe(path);
        }
        if from != SweepPoint::COUPLED
            && self.leg_passes_a_limit(from, to)
            && let Some(path) = self.safe_path(SweepPoint::COUPLED, to)
        {
            return Route::FromCoupledStart(path);
        }
        Route::Straight(vec![to])
    }

    /// Whether the straight move from `from` to `to` needs a joint past its limit: a point of
    /// [`Self::along_leg`] beyond one, or a joint whose angle jumps by more than half a turn
    /// between two of them (it would have to go round through +-180 deg, beyond every limit).
    /// A leg unsafe only for passing near a singularity usually succeeds, and is tried.
    fn leg_passes_a_limit(&self, from: SweepPoint, to: SweepPoint) -> bool {
        let mut previous: Option<JointVector> = None;
        for q in self.along_leg(from, to) {
            match q {
                Err(IkError::OutsideLimits { .. }) => return true,
                Err(_) => return false,
                Ok(q) => {
                    if previous.is_some_and(|p| (q - p).amax() > std::f64::consts::PI) {
                        return true;
                    }
                    previous = Some(q);
                }
            }
        }
        false
    }

    /// Waypoints from `from` to `to` (ending with `to`), each leg safe: the straight move when
    /// it is, else a staircase that changes one coordinate at a time, in the first order of the
    /// coordinates whose every leg is safe; `None` when no order is.
    fn safe_path(&self, from: SweepPoint, to: SweepPoint) -> Option<Vec<SweepPoint>> {
        if self.leg_is_safe(from, to) {
            return Some(vec![to]);
        }
        for order in orders_of_four() {
            let mut waypoints = Vec::with_capacity(4);
            let mut point = from;
            let mut safe = true;
            for &coordinate in &order {
                let mut next = point;
                if coordinate < 3 {
                    next.rotation[coordinate] = to.rotation[coordinate];
                } else {
                    next.arm_angle = to.arm_angle;
                }
                if next == point {
                    continue;
                }
                if !self.leg_is_safe(point, next) {
                    safe = false;
                    break;
                }
                waypoints.push(next);
                point = next;
            }
            if safe {
                return Some(waypoints);
            }
        }
        None
    }
}

/// How a coupled move reaches its pose ([`Coupled::route`]): the waypoints to move through,
/// ending with the pose.
#[derive(Clone, Debug, PartialEq)]
pub enum Route {
    /// From where the sweep is, every leg clear of the singularities and the joint limits.
    Safe(Vec<SweepPoint>),
    /// No safe path from where the sweep is, but from the coupled start: the coupling is
    /// released and seated again, then these.
    FromCoupledStart(Vec<SweepPoint>),
    /// No safe path from where the sweep is, and the straight move passes no joint limit (it
    /// only nears a singularity, and usually succeeds) or the coupled start has no safe path
    /// either: the straight move, which may fault.
    Straight(Vec<SweepPoint>),
}

impl Route {
    /// The waypoints, from wherever the route starts.
    pub fn waypoints(&self) -> &[SweepPoint] {
        match self {
            Route::Safe(path) | Route::FromCoupledStart(path) | Route::Straight(path) => path,
        }
    }
}

/// The 24 orders of the four sweep coordinates.
fn orders_of_four() -> Vec<[usize; 4]> {
    let mut orders = Vec::with_capacity(24);
    for a in 0..4 {
        for b in (0..4).filter(|&b| b != a) {
            for c in (0..4).filter(|&c| c != a && c != b) {
                let d = 6 - a - b - c;
                orders.push([a, b, c, d]);
            }
        }
    }
    orders
}

/// A grid of five values a step of 0.1 rad apart on every axis, for tests.
#[cfg(test)]
pub(crate) fn test_grid() -> SweepGrid {
    let five = vec![-0.2, -0.1, 0.0, 0.1, 0.2];
    SweepGrid {
        rotation_x: five.clone(),
        rotation_y: five.clone(),
        rotation_z: five.clone(),
        arm_angle: five,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> SweepGrid {
        test_grid()
    }

    #[test]
    fn a_joint_just_past_its_limit_is_not_said_to_be_at_it() {
        let reason = beyond_limit(5, 170.0001_f64.to_radians(), 170.0_f64.to_radians());
        assert_eq!(
            reason,
            "joint 5 would be at 170.0001 deg, beyond its 170.0000 deg limit"
        );
        let reason = beyond_limit(5, 172.5_f64.to_radians(), 170.0_f64.to_radians());
        assert!(
            reason.contains("172.5 deg, beyond its 170.0 deg"),
            "{reason}"
        );
    }

    #[test]
    fn the_serpentine_visits_every_pose_once_one_step_at_a_time() {
        let poses = ordered(&grid(), None);
        assert_eq!(poses.len(), 625);
        let mut seen: Vec<usize> = poses.iter().map(|p| p.index).collect();
        seen.sort_unstable();
        assert_eq!(seen, (0..625).collect::<Vec<_>>());
        for pair in poses.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let steps = (0..3)
                .map(|i| ((a.rotation[i] - b.rotation[i]).abs() / 0.1).round() as u32)
                .sum::<u32>()
                + ((a.arm_angle - b.arm_angle).abs() / 0.1).round() as u32;
            assert_eq!(steps, 1, "{a:?} -> {b:?}");
        }
    }

    #[test]
    fn there_are_24_orders_of_the_four_coordinates() {
        let mut orders = orders_of_four();
        assert_eq!(orders.len(), 24);
        for order in &orders {
            let mut sorted = *order;
            sorted.sort_unstable();
            assert_eq!(sorted, [0, 1, 2, 3]);
        }
        orders.sort_unstable();
        orders.dedup();
        assert_eq!(orders.len(), 24);
    }

    #[test]
    fn a_reduced_sweep_spreads_over_every_axis_the_arm_angle_too() {
        for n in [27, 64, 100, 125] {
            let poses = ordered(&grid(), Some(n));
            assert_eq!(poses.len(), n);
            let mut indices: Vec<usize> = poses.iter().map(|p| p.index).collect();
            indices.sort_unstable();
            indices.dedup();
            assert_eq!(indices.len(), n, "distinct poses");
            // Each axis's five values, the arm angle's too, in shares near n/5.
            let value = |p: &SweepPose, axis: usize| {
                let v = if axis < 3 {
                    p.rotation[axis]
                } else {
                    p.arm_angle
                };
                (v * 10.0).round() as i64
            };
            for axis in 0..4 {
                for level in [-2, -1, 0, 1, 2] {
                    let count = poses.iter().filter(|p| value(p, axis) == level).count();
                    assert!(
                        (count as f64 - n as f64 / 5.0).abs() <= 0.4 * n as f64 / 5.0,
                        "n {n} axis {axis} value {level}: {count}"
                    );
                }
            }
            // Visited in the full serpentine's order.
            let full = ordered(&grid(), None);
            let rank = |index: usize| full.iter().position(|p| p.index == index);
            let ranks: Vec<_> = poses.iter().map(|p| rank(p.index)).collect();
            assert!(ranks.windows(2).all(|w| w[0] < w[1]));
        }
        assert_eq!(ordered(&grid(), Some(4)).len(), 4);
        assert_eq!(ordered(&grid(), Some(625)).len(), 625);
    }
}

#[cfg(test)]
mod route_tests {
    use super::*;
    use crate::campaign::CampaignSettings;
    use crate::config::Config;

    fn point(degrees: [f64; 4]) -> SweepPoint {
        let [x, y, z, psi] = degrees.map(f64::to_radians);
        SweepPoint {
            rotation: [x, y, z],
            arm_angle: psi,
        }
    }

    #[test]
    fn a_move_whose_wrist_would_pass_its_limit_is_routed_from_the_coupled_start() {
        let config = Config::paper_default().unwrap();
        let settings = CampaignSettings::from_config(&config);
        let (_, arm_config) = settings
            .model
            .arm_angle(&settings.process.home_joints)
            .unwrap();
        let full = ordered(&settings.process.sweep, None);
        // The far sphere, where joint 5 sits near +-165 deg at ry = -20 deg.
        let centre = settings.spheres[1];
        let (approach, _) = plan_sphere(
            &settings.model,
            &centre,
            settings.process.approach_height_mm,
            &full,
            &full,
            arm_config,
        );
        let coupled = Coupled {
            model: &settings.model,
            centre: &centre,
            approach: &approach,
            config: arm_config,
        };
        let inverse = |p: SweepPoint| {
            let pose = Pose::from_parts(Translation3::from(centre), p.orientation(&approach));
            settings
                .model
                .inverse(&pose, p.arm_angle, arm_config)
                .unwrap()
        };
        // One grid step apart, joint 5 on either side of +-180 deg (-147.0 and +167.3).
        let (from, to) = (
            point([0.0, -20.0, -20.0, -10.0]),
            point([0.0, -20.0, -10.0, -10.0]),
        );
        let (q_from, q_to) = (inverse(from), inverse(to));
        assert!(
            q_from[4] < 0.0 && q_to[4] > 0.0 && q_to[4] - q_from[4] > std::f64::consts::PI,
            "{:.1} {:.1}",
            q_from[4].to_degrees(),
            q_to[4].to_degrees()
        );
        assert!(coupled.leg_passes_a_limit(from, to));
        match coupled.route(from, to) {
            Route::FromCoupledStart(path) => assert_eq!(path.last(), Some(&to)),
            other => panic!("{other:?}"),
        }
        // Back the other way, too; from the coupled start itself there is nothing to redo.
        assert!(matches!(
            coupled.route(to, from),
            Route::FromCoupledStart(_)
        ));
        assert!(matches!(
            coupled.route(SweepPoint::COUPLED, to),
            Route::Safe(_)
        ));
        // A neighbour on the same side of the wrap: the plain move.
        let beside = point([0.0, -20.0, -20.0, 0.0]);
        assert!(!coupled.leg_passes_a_limit(from, beside));
        assert!(matches!(coupled.route(from, beside), Route::Safe(_)));
    }
}
