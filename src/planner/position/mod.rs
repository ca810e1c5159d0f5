//! The position interface of one DoF: the time-optimal profile to a target state, and one of a
//! prescribed duration for synchronisation, each from a start inside the limits or after a
//! brake that brings it there.
//!
//! Every time-optimal candidate passes through a point where the acceleration is zero (the
//! velocity has an extremum there), or is a jerk arc and a velocity-interface motion
//! ([`velocity`]) whose acceleration never reaches zero in between:
//!
//! - **through a zero of the acceleration.** `(v0, a0) -> (vp, 0)`, an optional cruise at
//!   `vp`, `(vp, 0) -> (vf, af)`, each part two full-jerk ramps with or without a plateau at an
//!   acceleration limit. With a cruise, `vp` is a velocity limit and the cruise's length follows
//!   from the displacement; without one, `vp` (or a part's peak acceleration) is the unknown,
//!   found in closed form (`peak`: a polynomial for each shape of the two parts).
//! - **an arc and a motion that does not reach zero acceleration**: the same shapes with one
//!   part's peak formally negative (the merged ramps long enough); `peak` searches those peaks
//!   too, so the same polynomials have them.
//!
//! The fastest candidate that keeps the velocity inside its limits is the profile. The files
//! follow the steps of a plan:
//!
//! - [`brake`]: the phases that bring a start outside the limits (or one that cannot avoid
//!   leaving them) back inside; every other step plans from the brake's end.
//! - [`time_optimal`]: the candidates through a peak velocity (a cruise at a velocity limit, or
//!   the closed forms of `peak`), the fastest of them, and a cheap lower bound of its duration
//!   that orders the DoFs of a synchronised plan.
//! - [`prescribed`]: a profile of a prescribed duration (synchronisation): the closed form of
//!   a cruise at the peak velocity that takes up the spare time first, then the searched
//!   families (a first or last jerk arc and a motion of the rest; two motions of half the
//!   duration each; a hold at the start's or target's acceleration and a motion of the rest; an
//!   arc, a hold at the arc's acceleration and a time-optimal motion).
//! - [`search`]: the one-parameter families and the root search over them (bracketed on a
//!   coarse grid made safe at the family's kinks, dips and domain edges, narrowed by false
//!   position); the closed forms' tests compare against it.
//!
//! What is shared by the steps stays here: the profile through a peak velocity, the
//! velocity-interface part, the velocity-limit check, and the brake's phases prepended to a
//! profile planned from its end.

mod brake;
mod prescribed;
mod search;
#[cfg(test)]
mod tests;
mod time_optimal;

use std::ops::ControlFlow;

pub use super::limits::PositionLimits;
use super::profile::{DofState, PhaseSink, Profile};
use super::velocity;
pub use brake::{MAX_BRAKE_PHASES, brake, braked_state};
pub use prescribed::{Families, step_with_duration, step_with_duration_of};
pub use time_optimal::{
    MAX_CANDIDATES, candidates, candidates_into, duration_bound, step_time_optimal,
};

/// How the time between the two parts of a profile through a peak velocity is spent.
#[derive(Clone, Copy)]
pub(super) enum Cruise {
    /// No cruise.
    None,
    /// A cruise of this length [s] (the generic build `peak::cruise_profile` is tested
    /// against).
    #[cfg(test)]
    For(f64),
    /// A cruise that makes the whole profile last this long [s] (the search the closed
    /// form of `peak` is tested against).
    #[cfg(test)]
    Filling(f64),
}

/// The profile through peak velocity `peak`, where the acceleration is zero, into `profile`:
/// a velocity-interface motion to `(peak, 0)`, a cruise at `peak`, and one to the target, each
/// part time-optimal or lasting the duration given in `parts`. False if a part has no profile
/// or the cruise would be negative; the velocity limits are the caller's to check.
pub(super) fn through_peak<S: PhaseSink>(
    start: &DofState,
    target: &DofState,
    peak: f64,
    parts: (Option<f64>, Option<f64>),
    cruise: Cruise,
    limits: &PositionLimits,
    profile: &mut S,
) -> bool {
    let Some(first) = velocity_part(start, peak, 0.0, limits, parts.0) else {
        return false;
    };
    profile.reset(*start);
    velocity::push_all(profile, &first);
    profile.settle(peak, 0.0);
    // The second part's shape does not depend on its start position.
    let middle = DofState::new(0.0, peak, 0.0);
    let Some(second) = velocity_part(
        &middle,
        target.velocity,
        target.acceleration,
        limits,
        parts.1,
    ) else {
        return false;
    };
    let cruise: f64 = match cruise {
        Cruise::None => 0.0,
        #[cfg(test)]
        Cruise::For(duration) => duration,
        #[cfg(test)]
        Cruise::Filling(total) => {
            let second_duration = second.duration();
            total - profile.duration() - second_duration
        }
    };
    if cruise < -1e-12 {
        return false;
    }
    profile.push(0.0, cruise.max(0.0));
    velocity::push_all(profile, &second);
    true
}

/// The phases of a velocity-interface motion: time-optimal, or lasting `duration`.
pub(super) fn velocity_part(
    from: &DofState,
    velocity: f64,
    acceleration: f64,
    limits: &PositionLimits,
    duration: Option<f64>,
) -> Option<velocity::VelocityPhases> {
    match duration {
        None => velocity::time_optimal_phases(from, velocity, acceleration, &limits.acceleration),
        Some(duration) => velocity::with_duration_phases(
            from,
            velocity,
            acceleration,
            &limits.acceleration,
            duration,
        ),
    }
}

/// `profile`, planned from the end of the brake, after the brake's phases from `start`.
pub(super) fn after_brake(start: &DofState, braking: &[(f64, f64)], profile: &Profile) -> Profile {
    let mut whole = Profile::new(*start, braking);
    whole.append(profile);
    whole
}

/// Where a family's roots go: `Break` once the caller has all it wants.
pub(super) type Keep<'a> = dyn FnMut(&Profile) -> ControlFlow<()> + 'a;

/// Whether the velocity stays within its limits over the whole profile: its extrema lie at
/// the phase boundaries or where the acceleration crosses zero inside a phase.
pub(super) fn within_velocity_limits(profile: &Profile, limits: &PositionLimits) -> bool {
    let tolerance = super::limit_tolerance(limits.max_velocity.max(-limits.min_velocity));
    let check =
        |v: f64| v <= limits.max_velocity + tolerance && v >= limits.min_velocity - tolerance;
    profile.phases().iter().all(|phase| {
        let zero = if phase.jerk != 0.0 {
            -phase.start.acceleration / phase.jerk
        } else {
            -1.0
        };
        check(phase.start.velocity)
            && (zero <= 0.0
                || zero >= phase.duration
                || check(phase.start.after(phase.jerk, zero).velocity))
    }) && check(profile.end().velocity)
}
