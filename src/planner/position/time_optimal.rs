//! The time-optimal step: every candidate profile through a peak velocity (a cruise at a
//! velocity limit whose length follows from the displacement, or the closed forms of `peak`
//! with the peak as the unknown) that ends at the target and keeps the velocity limits. The
//! fastest is the profile; the durations of the others are where a DoF's feasible durations
//! begin again after a blocked interval, which synchronisation needs.

use std::ops::ControlFlow;

use super::{Keep, PositionLimits, after_brake, brake, within_velocity_limits};
use crate::planner::peak;
use crate::planner::profile::{DofState, Profile};
use crate::planner::velocity;

/// A lower bound of the time-optimal duration from `start` to `target`, cheap to compute: that
/// of the motion without a jerk limit (acceleration and velocity limited, bang-bang), and that
/// of the velocity-interface motion to the target's velocity and acceleration (any profile to
/// the target is one), after the [`brake`] where the start needs one (the profile begins with
/// it).
pub fn duration_bound(
    original_start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
) -> f64 {
    let braking = brake(original_start, limits);
    let start = &super::braked_state(original_start, &braking, limits);
    let brake_duration: f64 = braking.iter().map(|phase| phase.1).sum();
    let acceleration = limits.acceleration.max.max(-limits.acceleration.min);
    let velocity = limits.max_velocity.max(-limits.min_velocity);
    let distance = target.position - start.position;
    // Up to a peak velocity and down again, or the mirror image; the peak at the limit with a
    // cruise where it would pass it.
    let mut unjerked = f64::INFINITY;
    for direction in [1.0, -1.0] {
        let (d, v0, vf) = (
            direction * distance,
            direction * start.velocity,
            direction * target.velocity,
        );
        let squared = acceleration * d + 0.5 * (v0 * v0 + vf * vf);
        if squared < 0.0 {
            continue;
        }
        let peak = squared.sqrt();
        if peak < v0.max(vf) {
            continue;
        }
        unjerked = unjerked.min(if peak <= velocity {
            (2.0 * peak - v0 - vf) / acceleration
        } else {
            let ramps = (2.0 * velocity * velocity - v0 * v0 - vf * vf) / (2.0 * acceleration);
            (2.0 * velocity - v0 - vf) / acceleration + (d - ramps) / velocity
        });
    }
    let velocity_motion = velocity::time_optimal_phases(
        start,
        target.velocity,
        target.acceleration,
        &limits.acceleration,
    )
    .map_or(0.0, |phases| phases.duration());
    let bound = if unjerked.is_finite() { unjerked } else { 0.0 };
    // Rounding must not lift the bound over the duration it bounds.
    (brake_duration + bound.max(velocity_motion)) * (1.0 - 1e-9)
}

/// Most candidate profiles kept for one DoF.
pub const MAX_CANDIDATES: usize = 16;

/// Every profile the families find from `start` to `target` (after a [`brake`] where the start
/// needs one): the fastest is the time-optimal one, and the durations of the others are where
/// the DoF's set of feasible durations may begin again after a blocked interval.
pub fn candidates(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
) -> arrayvec::ArrayVec<Profile, MAX_CANDIDATES> {
    let mut found = arrayvec::ArrayVec::new();
    candidates_into(start, target, limits, &mut found);
    found
}

/// [`candidates`] written into `found` (emptied first), in place.
pub fn candidates_into(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    found: &mut arrayvec::ArrayVec<Profile, MAX_CANDIDATES>,
) {
    found.clear();
    let braking = brake(start, limits);
    let braked = super::braked_state(start, &braking, limits);
    candidates_from_inside(&braked, target, limits, &mut |candidate: &Profile| {
        if found.is_full() {
            return ControlFlow::Continue(());
        }
        found.push(if braking.is_empty() {
            candidate.clone()
        } else {
            after_brake(start, &braking, candidate)
        });
        ControlFlow::Continue(())
    });
}

/// The time-optimal profile from `start` to `target` within `limits` (after a [`brake`] where
/// the start needs one), or `None` if no candidate fits.
pub fn step_time_optimal(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
) -> Option<Profile> {
    candidates(start, target, limits)
        .into_iter()
        .min_by(|a, b| a.duration().total_cmp(&b.duration()))
}

/// Offers every candidate from a state that can keep its limits to `keep`.
pub(super) fn candidates_from_inside(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    keep: &mut Keep,
) {
    let mut scratch = Profile::new(*start, &[]);
    // With a cruise at a velocity limit, its length from the displacement.
    for peak in [limits.max_velocity, limits.min_velocity] {
        if let Some(found) = peak::cruise_profile(start, target, limits, peak) {
            build(&found, start, &mut scratch);
            if within_velocity_limits(&scratch, limits) {
                let _ = keep(&scratch);
            }
        }
    }
    // Without a cruise: the peak velocity is the unknown, in closed form.
    let _ = through_peak_roots(start, target, limits, None, &mut scratch, keep);
}

/// The profiles through a peak velocity with time-optimal parts (and, given `duration`, a
/// cruise at the peak that makes them last it) that end at the target and keep the velocity
/// limits, from the closed forms of `peak`, each offered to `keep` once (two shapes meet at
/// their borders with the same profile).
pub(super) fn through_peak_roots(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    duration: Option<f64>,
    scratch: &mut Profile,
    keep: &mut Keep,
) -> ControlFlow<()> {
    let tolerance = root_tolerance(start, target, limits);
    let mut kept: arrayvec::ArrayVec<f64, MAX_CANDIDATES> = arrayvec::ArrayVec::new();
    peak::peak_profiles(start, target, limits, duration, tolerance, &mut |found| {
        build(found, start, scratch);
        let length = scratch.duration();
        let seen = |other: &f64| (length - other).abs() <= 1e-12 * length.max(1.0);
        if (scratch.end().position - target.position).abs() > tolerance
            || !within_velocity_limits(scratch, limits)
            || kept.iter().any(seen)
        {
            return ControlFlow::Continue(());
        }
        let _ = kept.try_push(length);
        keep(scratch)
    })
}

/// Builds `found`'s phases from `start` into `profile`.
pub(super) fn build(found: &peak::PeakProfile, start: &DofState, profile: &mut Profile) {
    profile.reset(*start);
    for (index, &(jerk, length)) in found.phases.iter().enumerate() {
        if index == 3 && length > 0.0 {
            // A cruise holds the peak velocity exactly, not the rounding before it.
            profile.settle(found.peak, 0.0);
        }
        profile.push(jerk, length);
    }
}

/// How near the target's position a root of a closed form, polished on its family, must end:
/// within the rounding of the positions the profile passes through (one that cannot get there
/// is a near miss, a dip of the error that stops short of zero). Those are the start's and
/// the target's, the displacement, and the excursions the velocities and accelerations need
/// to change: a profile from 92 to -321 m/s at 1.8 m/s^2 swings 29 km out and back, and ends
/// to 1e-12 of that, not of its 3 mm displacement. Relative throughout, so the same motion in
/// metres or in micrometres is solved alike (no absolute floor).
pub(super) fn root_tolerance(start: &DofState, target: &DofState, limits: &PositionLimits) -> f64 {
    let acceleration = limits.acceleration.max.max(-limits.acceleration.min);
    let jerk = limits.acceleration.jerk;
    let speeds = start.velocity.abs() + target.velocity.abs();
    let excursion = (start.velocity * start.velocity + target.velocity * target.velocity)
        / (2.0 * acceleration)
        + speeds * acceleration / jerk
        + (start.acceleration.abs().powi(3) + target.acceleration.abs().powi(3)) / (jerk * jerk);
    let scale = target.position.abs()
        + start.position.abs()
        + (target.position - start.position).abs()
        + excursion;
    // A motion from rest to rest at the same place has nothing to scale by.
    (1e-12 * scale).max(f64::MIN_POSITIVE)
}
