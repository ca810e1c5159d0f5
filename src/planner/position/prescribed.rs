//! The prescribed-duration step (synchronisation): a profile that lasts exactly the common
//! duration. The families are tried in turn until one has it: a cruise at the peak velocity
//! that takes up the spare time (closed form, which has the profile in almost every plan); a
//! first or last jerk arc and a velocity-interface motion of the rest, the arc's length
//! searched; two velocity-interface motions of half the duration each, the peak velocity
//! searched; a hold at the start's (or target's) acceleration and a motion of
//! the rest; an arc, a hold and a time-optimal motion (early where a velocity limit is
//! involved, last elsewhere). A duration no family reaches lies in a blocked interval.

use std::ops::ControlFlow;

use super::search::{Arc, First, FirstHeld, Last, LastHeld, ThroughPeak, peak_kinks, solve_family};
use super::time_optimal::through_peak_roots;
use super::{Cruise, Keep, PositionLimits, after_brake, brake};
use crate::planner::profile::{DofState, Profile};
use crate::planner::velocity::AccelerationLimits;

/// A profile from `start` to `target` that lasts exactly `duration`, or `None` if none of the
/// families below has one (then `duration` lies in a blocked interval, or below the minimum).
///
/// In turn, until one has a profile: a time-optimal velocity-interface motion to a peak
/// velocity `vp` (zero acceleration), a cruise at `vp` that takes up the spare time, and one to
/// the target, `vp` in closed form; a first or last jerk arc and a motion of the rest of the
/// duration, the arc's length searched; two velocity-interface motions of prescribed durations
/// of half the total each, `vp` searched; a hold and a motion of the rest; an
/// arc, a hold and a time-optimal motion ([`ArcKind`]).
pub fn step_with_duration(
    original_start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    duration: f64,
) -> Option<Profile> {
    step_with_duration_of(original_start, target, limits, duration, Families::All)
}

/// Which families a prescribed-duration search ([`step_with_duration_of`]) tries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Families {
    /// The closed forms only (a cruise at the peak velocity takes up the spare time): they have
    /// the profile in all but a few plans in a thousand, and refuse a duration cheaply.
    ClosedForm,
    /// Every family, the searched ones too.
    All,
}

/// [`step_with_duration`] with only the `families` given.
pub fn step_with_duration_of(
    original_start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    duration: f64,
    families: Families,
) -> Option<Profile> {
    let braking = brake(original_start, limits);
    let braked = super::braked_state(original_start, &braking, limits);
    let brake_duration: f64 = braking.iter().map(|phase| phase.1).sum();
    let remaining = duration - brake_duration;
    if remaining < -1e-12 {
        return None;
    }
    let remaining = remaining.max(0.0);
    let found: std::cell::RefCell<Option<Profile>> = std::cell::RefCell::new(None);
    // The first profile of the duration ends the search.
    let mut keep = |candidate: &Profile| {
        let mut found = found.borrow_mut();
        if found.is_none() && (candidate.duration() - remaining).abs() <= 1e-9 * remaining.max(1.0)
        {
            *found = Some(candidate.clone());
        }
        if found.is_some() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let start = &braked;
    let mut scratch = Profile::new(*start, &[]);
    let _ = through_peak_roots(
        start,
        target,
        limits,
        Some(remaining),
        &mut scratch,
        &mut keep,
    );
    if families == Families::ClosedForm && found.borrow().is_none() {
        return None;
    }
    let kinks = peak_kinks(start, target, limits);
    // A first (or last) jerk arc and a velocity-interface motion of the remaining duration.
    if found.borrow().is_none() {
        let _ = arc_families(start, target, limits, remaining, ArcKind::Plain, &mut keep);
    }
    // An arc, a hold at a constant acceleration, and a motion (or the mirror image): where
    // the target's velocity (or the start's, or its coast velocity) lies at a velocity limit,
    // no profile may pass it, and spare time can only be spent approaching it at a constant
    // acceleration, so they come early there; elsewhere a cruise at a peak takes the spare
    // time up in almost every plan, and they come last.
    let velocity_limited = at_a_velocity_limit(start, target, limits);
    if found.borrow().is_none() && velocity_limited {
        let _ = arc_families(start, target, limits, remaining, ArcKind::Held, &mut keep);
    }
    // Two motions of half the duration each through a peak velocity, the peak searched. The
    // splits at 0.25, 0.75, 0.1, 0.9, 0.02 and 0.98 tried here before found no profile in
    // 5.7 million plans that another family did not (this one found 3), and cost two thirds of
    // every failing search, the tail of the plan times.
    if found.borrow().is_none() {
        let half = 0.5 * remaining;
        let split = ThroughPeak {
            start,
            target,
            limits,
            parts: (Some(half), Some(remaining - half)),
            cruise: Cruise::None,
        };
        let _ = solve_family(
            limits.min_velocity,
            limits.max_velocity,
            &kinks,
            target,
            limits,
            &split,
            &mut keep,
        );
    }
    // A hold at the start's acceleration, then a motion of the rest of the duration (or a
    // motion, then a hold at the target's): where the start is at an acceleration limit (a
    // brake's end, above all) the jerk arcs have room on one side only, and the spare time
    // may have to be spent on the plateau it starts on, the motion's own plateau at an
    // acceleration between the limits (Ruckig's profiles whose first jerk phase is empty).
    if found.borrow().is_none() {
        let _ = arc_families(start, target, limits, remaining, ArcKind::Hold, &mut keep);
    }
    // Away from the velocity limits the held families are the last resort: a profile whose
    // velocity rises (or falls) all along a hold between two ramps of the same jerk, where the
    // cruise at a peak cannot take the spare time up without leaving the velocity limits or
    // missing the position. A duration in a blocked interval tries them all in vain; the
    // closed-form hold keeps that to a few motions a trial point.
    if found.borrow().is_none() && !velocity_limited {
        let _ = arc_families(start, target, limits, remaining, ArcKind::Held, &mut keep);
    }
    let main = found.into_inner()?;
    Some(if braking.is_empty() {
        main
    } else {
        after_brake(original_start, &braking, &main)
    })
}

/// Which arc families [`arc_families`] searches.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum ArcKind {
    /// The arc right before or after the velocity-interface motion ([`First`], [`Last`]).
    Plain,
    /// A hold at a constant acceleration between them ([`FirstHeld`], [`LastHeld`]).
    Held,
    /// No arc, a hold at the start's (or the target's) acceleration instead: [`First`] and
    /// [`Last`] at zero jerk.
    Hold,
}

/// The profiles of a prescribed `duration` whose velocity is monotonic while the acceleration
/// dips or peaks without reaching zero: a first jerk arc, then a velocity-interface motion of
/// whatever the arc leaves of the duration, and its mirror image in time, a velocity-interface
/// motion, then a last jerk arc into the target (integrated backwards from it); with
/// [`ArcKind::Held`], a hold at a constant acceleration between the arc and a time-optimal
/// motion. The arc's length is the unknown, searched. (Without a duration, `peak`'s shapes
/// with merged middle ramps have the plain ones in closed form.)
pub(super) fn arc_families(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    duration: f64,
    kind: ArcKind,
    keep: &mut Keep,
) -> ControlFlow<()> {
    let acceleration = &limits.acceleration;
    let longest = |room: f64| (room / acceleration.jerk).min(duration);
    let jerks: &[f64] = match kind {
        ArcKind::Plain | ArcKind::Held => &[acceleration.jerk, -acceleration.jerk],
        ArcKind::Hold => &[0.0],
    };
    for &jerk in jerks {
        let arc = Arc {
            start,
            target,
            limits,
            jerk,
            duration: Some(duration),
        };
        let (room, last_room) = arc_rooms(start, target, acceleration, jerk);
        let search = |hi: f64, first: bool, keep: &mut Keep| match (kind, first) {
            (ArcKind::Plain | ArcKind::Hold, true) => {
                solve_family(0.0, hi, &[], target, limits, &First(arc), keep)
            }
            (ArcKind::Plain | ArcKind::Hold, false) => {
                solve_family(0.0, hi, &[], target, limits, &Last(arc), keep)
            }
            (ArcKind::Held, true) => {
                solve_family(0.0, hi, &[], target, limits, &FirstHeld(arc), keep)
            }
            (ArcKind::Held, false) => {
                solve_family(0.0, hi, &[], target, limits, &LastHeld(arc), keep)
            }
        };
        if room > 0.0 {
            search(longest(room), true, keep)?;
        }
        if last_room > 0.0 {
            search(longest(last_room), false, keep)?;
        }
    }
    ControlFlow::Continue(())
}

/// Whether the start's velocity, its coast velocity (the acceleration jerked to zero), or the
/// target's velocity lies at a velocity limit (to 1e-9 of it).
fn at_a_velocity_limit(start: &DofState, target: &DofState, limits: &PositionLimits) -> bool {
    let jerk = limits.acceleration.jerk;
    let near = |v: f64| {
        let margin = 1e-9 * limits.max_velocity.max(-limits.min_velocity);
        (v - limits.max_velocity).abs() <= margin || (v - limits.min_velocity).abs() <= margin
    };
    near(target.velocity) || near(start.velocity) || near(start.coast_velocity(jerk))
}

/// How much acceleration an arc at `jerk` has before it reaches a limit: a first arc from the
/// start's acceleration, and a last arc (backwards in time) from the target's.
pub(super) fn arc_rooms(
    start: &DofState,
    target: &DofState,
    acceleration: &AccelerationLimits,
    jerk: f64,
) -> (f64, f64) {
    if jerk == 0.0 {
        // A hold never leaves the acceleration it starts (or ends) at.
        (f64::INFINITY, f64::INFINITY)
    } else if jerk > 0.0 {
        (
            acceleration.max - start.acceleration,
            target.acceleration - acceleration.min,
        )
    } else {
        (
            start.acceleration - acceleration.min,
            acceleration.max - target.acceleration,
        )
    }
}
