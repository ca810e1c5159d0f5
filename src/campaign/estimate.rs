//! The robot time a campaign's plan will take, before the robot moves: what `selfcal plan`
//! prints and the status's first estimate.
//!
//! The motions are the campaign's own, timed as the control loop plans them: each sphere's
//! joint moves from home to its approach frame and back ([`joint_move_duration`]), each pose's
//! coupled legs (the straight move or the staircase [`sweep::Coupled::route`] gives, each its
//! path's [`cartesian_path_duration`] and the arm's settling on the target, measured:
//! [`LEG_TIME_FACTOR`], [`LEG_TIME_OFFSET_S`]) and its recording hold. What the plan cannot
//! time exactly (the contact's travel until the trigger, the settle, the pull-off and the
//! retreat, the settling after a joint move) is [`SPHERE_OVERHEAD_S`] a sphere, measured, and
//! as much again for each pose the sweep reaches only after seating the coupling again.
//! Faults and their recoveries are not foreseen: a campaign with faults takes longer.
//!
//! The three measured constants are a least-squares fit (relative) to the dry-run's robot
//! clock on the simulated real cell, fault-free runs of seed 1: the full grid, 10, 27, 40 and
//! 54 poses a sphere spread over it, an 81-pose D-optimal selection and the three factorial
//! plans, each within 1% of the fit; docs/PERFORMANCE.md, "Plans", has the check on plans and
//! seeds the fit did not see. (An earlier fit took in runs with faults, whose recoveries the
//! constants then absorbed: 3-5% long on fault-free plans.)

use super::sweep::{self, Route, SweepPoint};
use super::{JOINT_MOVE_VELOCITY_FRACTION, Plan};
use crate::control::{cartesian_path_duration, joint_move_duration};

/// A sphere's time beyond its joint moves and its poses [s]: the contact move until the
/// trigger, the settle hold, the pull-off, the retreat to the approach frame (a re-coupling's
/// 12.8 s on the robot's clock is the same sequence). Measured.
pub const SPHERE_OVERHEAD_S: f64 = 12.4;

/// A coupled move's time over its path's planned duration, and beyond it [s]: the impedance-
/// controlled arm lags its setpoint a little, and must then stay on the target 0.1 s (the
/// control loop's 100 settled cycles). Measured.
pub const LEG_TIME_FACTOR: f64 = 1.029;
pub const LEG_TIME_OFFSET_S: f64 = 0.078;

/// A plan's robot time, part by part [s].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotTime {
    /// The joint moves between home and the spheres.
    pub joint_moves_s: f64,
    /// The coupled moves between poses.
    pub coupled_moves_s: f64,
    /// How many coupled moves (a staircase is several).
    pub coupled_moves: usize,
    /// The recording holds.
    pub recording_s: f64,
    /// [`SPHERE_OVERHEAD_S`] for each sphere visited.
    pub overhead_s: f64,
    /// Poses reached only from the coupled start ([`Route::FromCoupledStart`]), and their
    /// re-couplings' time ([`SPHERE_OVERHEAD_S`] each).
    pub recouplings: usize,
    pub recoupling_s: f64,
    /// The reachable poses, and the spheres that have any.
    pub poses: usize,
    pub spheres: usize,
}

impl RobotTime {
    pub fn total_s(&self) -> f64 {
        self.joint_moves_s
            + self.coupled_moves_s
            + self.recording_s
            + self.overhead_s
            + self.recoupling_s
    }

    /// A pose's share: its coupled moves, its recording and the re-couplings, on average
    /// (`None` without poses).
    pub fn per_pose_s(&self) -> Option<f64> {
        (self.poses > 0).then(|| {
            (self.coupled_moves_s + self.recording_s + self.recoupling_s) / self.poses as f64
        })
    }

    /// A sphere's share beyond its poses: its joint moves, contact, settle and pull-off.
    pub fn per_sphere_s(&self) -> Option<f64> {
        (self.spheres > 0).then(|| (self.joint_moves_s + self.overhead_s) / self.spheres as f64)
    }
}

impl Plan {
    /// The robot time this plan takes without faults (its reachable poses only: the others
    /// are skipped before the robot moves).
    pub fn robot_time(&self) -> RobotTime {
        let settings = &self.settings;
        let process = &settings.process;
        let model = &settings.model;
        let home = process.home_joints;
        let mut time = RobotTime::default();
        for (sphere, plan) in self.spheres.iter().enumerate() {
            let reachable: Vec<_> = plan
                .poses
                .iter()
                .filter(|(_, reach)| reach.is_ok())
                .map(|(pose, _)| SweepPoint::from(pose))
                .collect();
            if reachable.is_empty() {
                continue;
            }
            let centre = settings.spheres[sphere] + settings.approach_offsets[sphere];
            let above = sweep::approach_frame(&centre, &plan.approach, process.approach_height_mm);
            if let Ok(q) = model.inverse(&above, 0.0, plan.config) {
                let there = joint_move_duration(model, &home, &q, JOINT_MOVE_VELOCITY_FRACTION);
                let back = joint_move_duration(model, &q, &home, JOINT_MOVE_VELOCITY_FRACTION);
                time.joint_moves_s += there.unwrap_or(0.0) + back.unwrap_or(0.0);
            }
            time.overhead_s += SPHERE_OVERHEAD_S;
            time.spheres += 1;
            time.poses += reachable.len();
            let coupled = sweep::Coupled {
                model,
                centre: &centre,
                approach: &plan.approach,
                config: plan.config,
            };
            let mut at = SweepPoint::COUPLED;
            for point in reachable {
                let route = coupled.route(at, point);
                if let Route::FromCoupledStart(_) = route {
                    // Pulled off, back to the approach frame, seated again: a sphere's start.
                    time.recoupling_s += SPHERE_OVERHEAD_S;
                    time.recouplings += 1;
                    at = SweepPoint::COUPLED;
                }
                for &waypoint in route.waypoints() {
                    time.coupled_moves_s += leg_duration(&plan.approach, at, waypoint, process);
                    time.coupled_moves += 1;
                    at = waypoint;
                }
                time.recording_s += process.record_hold_s;
            }
        }
        time
    }
}

/// One coupled leg's time: the turn of the orientation or of the arm angle, the larger.
fn leg_duration(
    approach: &nalgebra::Rotation3<f64>,
    from: SweepPoint,
    to: SweepPoint,
    process: &crate::config::ProcessConfig,
) -> f64 {
    let turn = crate::model::rotation_vector(
        &(to.orientation(approach) * from.orientation(approach).inverse()),
    )
    .norm()
    .max((to.arm_angle - from.arm_angle).abs());
    let path = cartesian_path_duration(
        0.0,
        turn,
        process.free_velocity_mm_s,
        process.sweep_angular_velocity,
    )
    .unwrap_or(0.0);
    (LEG_TIME_FACTOR * path + LEG_TIME_OFFSET_S).max(0.0)
}

/// The configured grid's largest spread (the same count on every sphere, at least `minimum`)
/// whose plan takes at most `budget_s` of robot time, each pose recorded `record_hold_s`
/// (`None`: as configured), and its time; `None` when even `minimum` a sphere takes longer.
/// The time grows with the count (more poses, each as far from the last or nearer), so a
/// bisection finds it.
pub fn largest_spread_within(
    config: &crate::config::Config,
    budget_s: f64,
    minimum: usize,
    record_hold_s: Option<f64>,
) -> Result<Option<(super::plan_file::SweepPlan, RobotTime)>, super::CampaignError> {
    let timed = |per_sphere: usize| -> Result<_, super::CampaignError> {
        let plan = super::plan_file::SweepPlan {
            record_hold_s,
            ..super::plan_file::SweepPlan::from_grid(&config.process.sweep, Some(per_sphere))
        };
        let mut settings = super::CampaignSettings::from_config(config);
        settings.plan = Some(plan.clone());
        let (planned, _) = Plan::compute(settings)?;
        Ok((plan, planned.robot_time()))
    };
    let grid = config.process.sweep.len();
    let smallest = timed(minimum.min(grid))?;
    if smallest.1.total_s() > budget_s {
        return Ok(None);
    }
    let (mut fits, mut fails) = (minimum.min(grid), grid + 1);
    let mut best = smallest;
    while fails - fits > 1 {
        let middle = (fits + fails) / 2;
        let candidate = timed(middle)?;
        if candidate.1.total_s() <= budget_s {
            fits = middle;
            best = candidate;
        } else {
            fails = middle;
        }
    }
    Ok(Some(best))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::CampaignSettings;
    use crate::campaign::plan_file::SweepPlan;
    use crate::config::Config;

    fn predicted(config: &Config, plan: Option<SweepPlan>) -> RobotTime {
        let mut settings = CampaignSettings::from_config(config);
        settings.plan = plan;
        Plan::compute(settings).unwrap().0.robot_time()
    }

    #[test]
    fn a_plan_is_timed_by_its_parts_and_more_poses_take_longer() {
        let config = Config::paper_default().unwrap();
        let small = predicted(
            &config,
            Some(SweepPlan::from_grid(&config.process.sweep, Some(5))),
        );
        let large = predicted(
            &config,
            Some(SweepPlan::from_grid(&config.process.sweep, Some(20))),
        );
        assert_eq!((small.poses, small.spheres), (15, 3));
        assert_eq!(small.recording_s, 15.0 * config.process.record_hold_s);
        assert_eq!(small.overhead_s, 3.0 * SPHERE_OVERHEAD_S);
        assert!(small.joint_moves_s > 0.0 && small.coupled_moves >= 15);
        assert!(large.total_s() > small.total_s());
        assert_eq!(small.joint_moves_s, large.joint_moves_s, "the same spheres");
        let per_pose = large.per_pose_s().unwrap();
        assert!(per_pose > config.process.record_hold_s, "{per_pose}");
        let total = large.per_pose_s().unwrap() * 60.0 + large.per_sphere_s().unwrap() * 3.0;
        assert!((total - large.total_s()).abs() < 1e-9);
        // A sphere with no pose is not visited, and a plan of none takes nothing.
        let mut one = SweepPlan::from_grid(&config.process.sweep, Some(5));
        one.spheres[1].clear();
        one.spheres[2].clear();
        let one = predicted(&config, Some(one));
        assert_eq!((one.poses, one.spheres), (5, 1));
        assert_eq!(RobotTime::default().per_pose_s(), None);
        assert_eq!(RobotTime::default().per_sphere_s(), None);
    }

    #[test]
    fn a_plans_own_recording_length_is_what_it_is_timed_with() {
        let config = Config::paper_default().unwrap();
        let grid = SweepPlan::from_grid(&config.process.sweep, Some(5));
        let paper = predicted(&config, Some(grid.clone()));
        let short = predicted(&config, Some(grid.with_record_hold_s(Some(0.25)).unwrap()));
        assert_eq!(config.process.record_hold_s, 1.0);
        assert_eq!(short.recording_s, 15.0 * 0.25);
        let saved = paper.total_s() - short.total_s();
        assert!((saved - 15.0 * 0.75).abs() < 1e-9, "{saved}");
        // A budget buys more poses with shorter recordings.
        let within = |hold| {
            largest_spread_within(&config, 150.0, 5, hold)
                .unwrap()
                .unwrap()
        };
        let (paper, paper_time) = within(None);
        let (short, short_time) = within(Some(0.25));
        assert_eq!(short.record_hold_s, Some(0.25));
        assert!(short.len() > paper.len(), "{} {}", short.len(), paper.len());
        assert!(paper_time.total_s() <= 150.0 && short_time.total_s() <= 150.0);
    }
}
