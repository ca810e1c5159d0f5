//! The position interface of one DoF, first part: the time-optimal profile to a target state
//! (work in progress for issue 3).
//!
//! Every candidate is built from velocity-interface motions ([`velocity`]), which already
//! are time-optimal in their own right, and one unknown found by bracketing on a grid and
//! bisection on the displacement:
//!
//! - **through a zero of the acceleration.** A profile whose velocity has an extremum passes
//!   through zero acceleration there: `(v0, a0) -> (vp, 0)`, an optional cruise at `vp`,
//!   `(vp, 0) -> (vf, af)`. With a cruise, `vp` is a velocity limit and the cruise's length
//!   follows from the displacement; without one, `vp` is the unknown.
//! - **a first jerk arc, then a velocity-interface motion**: profiles whose velocity is monotonic
//!   while the acceleration dips or peaks without reaching zero; the arc's length is the unknown.
//! - **a velocity-interface motion, then a last jerk arc** into the target (its mirror image in
//!   time); the arc's length is the unknown.
//!
//! The fastest candidate that keeps the velocity inside its limits is the profile. On 300,000
//! random single-DoF problems (targets at rest, with velocity, with velocity and acceleration)
//! the durations equal Ruckig's to 1e-12 relative (`tests/planner_vs_ruckig.rs`).
//!
//! A start outside the limits, or one that cannot avoid leaving them, gets a [`brake`] first.
//! On 5,000 such starts this still leaves 0.8% unsolved (a brake that ends at the velocity
//! limit with a large deceleration can leave a state whose coast velocity is past the other
//! limit), and one duration differs from Ruckig's (`position_interface_after_a_brake`).
//!
//! Not here yet: a prescribed duration (step 2) with its blocked intervals, the multi-DoF
//! synchronisation, and speed: the grid search costs tens of microseconds a DoF where Ruckig's
//! closed forms cost about one.

use super::profile::{DofState, Profile};
use super::velocity::{self, AccelerationLimits};

/// Limits of one DoF for the position interface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionLimits {
    /// Largest velocity, > 0.
    pub max_velocity: f64,
    /// Smallest velocity, < 0.
    pub min_velocity: f64,
    pub acceleration: AccelerationLimits,
}

/// Grid on which `P(vp) - dp` is bracketed before bisection.
const GRID: usize = 96;

/// The candidate profile through peak velocity `peak`: its duration and, in `profile`, its
/// phases; `None` if a part has no profile or the velocity leaves its limits.
fn through_peak(
    start: &DofState,
    target: &DofState,
    peak: f64,
    cruise: Option<f64>,
    limits: &PositionLimits,
    profile: &mut Profile,
) -> Option<f64> {
    let acceleration = &limits.acceleration;
    let mut second = Profile::new(DofState::default(), &[]);
    if !velocity::time_optimal_into(start, peak, 0.0, acceleration, profile) {
        return None;
    }
    if let Some(duration) = cruise {
        profile.push(0.0, duration);
    }
    let before_second = DofState::new(profile.end().position, peak, 0.0);
    if !velocity::time_optimal_into(
        &before_second,
        target.velocity,
        target.acceleration,
        acceleration,
        &mut second,
    ) {
        return None;
    }
    for phase in second.phases() {
        profile.push(phase.jerk, phase.duration);
    }
    if !within_velocity_limits(profile, limits) {
        return None;
    }
    Some(profile.duration())
}

/// The brake before the profile, as `(jerk, duration)` phases, for a start outside the limits
/// or one that cannot avoid leaving them; empty otherwise. From its end the limits hold.
///
/// An acceleration outside its limits comes back at full jerk. A velocity above the maximum, or
/// one that will rise above it (its coast velocity, once the acceleration is jerked to zero, is
/// above), comes down at full jerk towards the minimum acceleration, then at that acceleration,
/// until it is back at the maximum. The low side is the mirror image.
pub fn brake(start: &DofState, limits: &PositionLimits) -> arrayvec::ArrayVec<(f64, f64), 3> {
    let acceleration = &limits.acceleration;
    let jerk = acceleration.jerk;
    let mut phases = arrayvec::ArrayVec::new();
    let mut state = *start;
    if let Some((j, t)) = velocity::brake(&state, acceleration) {
        let _ = phases.try_push((j, t));
        state = state.after(j, t);
        state.acceleration = state.acceleration.clamp(acceleration.min, acceleration.max);
    }
    let sides = [
        (1.0, limits.max_velocity, acceleration.min),
        (-1.0, limits.min_velocity, acceleration.max),
    ];
    for (sign, bound, floor) in sides {
        // In the frame where the violation is on the high side.
        let (v, a, v_limit, a_floor) = (
            sign * state.velocity,
            sign * state.acceleration,
            sign * bound,
            sign * floor,
        );
        let coast = v + a * a.abs() / (2.0 * jerk);
        if v <= v_limit && coast <= v_limit {
            continue;
        }
        // At jerk -J the velocity is back at the limit at the later root of
        // v + a t - J t^2 / 2 = v_limit, if the acceleration has not reached its floor first.
        let to_floor = (a - a_floor) / jerk;
        let discriminant = a * a + 2.0 * jerk * (v - v_limit);
        let to_limit = (a + discriminant.max(0.0).sqrt()) / jerk;
        if to_limit <= to_floor {
            let _ = phases.try_push((-sign * jerk, to_limit.max(0.0)));
        } else {
            let at_floor = DofState::new(0.0, v, a).after(-jerk, to_floor);
            let _ = phases.try_push((-sign * jerk, to_floor.max(0.0)));
            let _ = phases.try_push((0.0, ((at_floor.velocity - v_limit) / -a_floor).max(0.0)));
        }
        break;
    }
    phases
}

/// The time-optimal profile from `start` to `target` within `limits` (after a [`brake`] where
/// the start needs one), or `None` if no candidate fits.
pub fn step_time_optimal(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
) -> Option<Profile> {
    let braking = brake(start, limits);
    if braking.is_empty() {
        return step_from_inside(start, target, limits);
    }
    let mut braked = *start;
    for &(jerk, duration) in &braking {
        braked = braked.after(jerk, duration);
    }
    let main = step_from_inside(&braked, target, limits)?;
    let mut profile = Profile::new(*start, &[]);
    for &(jerk, duration) in &braking {
        profile.push(jerk, duration);
    }
    for phase in main.phases() {
        profile.push(phase.jerk, phase.duration);
    }
    Some(profile)
}

/// [`step_time_optimal`] from a state that can keep its limits.
fn step_from_inside(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
) -> Option<Profile> {
    let dp = target.position - start.position;
    let mut best: Option<Profile> = None;
    let mut scratch = Profile::new(*start, &[]);
    let keep = |candidate: &Profile, best: &mut Option<Profile>| {
        let end = candidate.end();
        let reaches = (end.position - target.position).abs() <= 1e-8 * (1.0 + dp.abs());
        if reaches
            && best
                .as_ref()
                .is_none_or(|b| candidate.duration() < b.duration())
        {
            *best = Some(candidate.clone());
        }
    };
    // With a cruise at a velocity limit.
    for peak in [limits.max_velocity, limits.min_velocity] {
        if through_peak(start, target, peak, None, limits, &mut scratch).is_some() {
            let cruise = (target.position - scratch.end().position) / peak;
            if cruise >= 0.0
                && through_peak(start, target, peak, Some(cruise), limits, &mut scratch).is_some()
            {
                keep(&scratch, &mut best);
            }
        }
    }
    // Without a cruise: the roots of P(vp) = dp.
    let displacement = |peak: f64, scratch: &mut Profile| {
        through_peak(start, target, peak, None, limits, scratch)
            .map(|_| scratch.end().position - target.position)
    };
    let (lo, hi) = (limits.min_velocity, limits.max_velocity);
    let at = |i: usize| lo + (hi - lo) * i as f64 / GRID as f64;
    let mut previous: Option<(f64, f64)> = None;
    for i in 0..=GRID {
        let peak = at(i);
        let value = displacement(peak, &mut scratch);
        if let (Some((p0, f0)), Some(f1)) = (previous, value) {
            if f0 == 0.0 || f0.signum() != f1.signum() {
                let (mut a, mut b, mut fa) = (p0, peak, f0);
                for _ in 0..200 {
                    let m = 0.5 * (a + b);
                    if m <= a || m >= b {
                        break;
                    }
                    match displacement(m, &mut scratch) {
                        Some(fm) if fm.signum() == fa.signum() && fm != 0.0 => {
                            a = m;
                            fa = fm;
                        }
                        Some(_) => b = m,
                        None => break,
                    }
                }
                for root in [a, b] {
                    if through_peak(start, target, root, None, limits, &mut scratch).is_some() {
                        keep(&scratch, &mut best);
                    }
                }
            }
        }
        previous = value.map(|f| (peak, f));
    }
    // A first jerk arc, then a velocity-interface motion to the target velocity and
    // acceleration: the profiles whose velocity is monotonic while the acceleration dips (or
    // peaks) without reaching zero. The arc's length solves the displacement.
    let acceleration = &limits.acceleration;
    for jerk in [acceleration.jerk, -acceleration.jerk] {
        let room = if jerk > 0.0 {
            acceleration.max - start.acceleration
        } else {
            start.acceleration - acceleration.min
        };
        if room <= 0.0 {
            continue;
        }
        let longest = room / acceleration.jerk;
        let after_arc = |t: f64, scratch: &mut Profile| -> Option<f64> {
            let middle = start.after(jerk, t);
            let mut rest = Profile::new(middle, &[]);
            if !velocity::time_optimal_into(
                &middle,
                target.velocity,
                target.acceleration,
                acceleration,
                &mut rest,
            ) {
                return None;
            }
            scratch.reset(*start);
            scratch.push(jerk, t);
            for phase in rest.phases() {
                scratch.push(phase.jerk, phase.duration);
            }
            within_velocity_limits(scratch, limits)
                .then(|| scratch.end().position - target.position)
        };
        let mut previous: Option<(f64, f64)> = None;
        for i in 0..=GRID {
            let t = longest * i as f64 / GRID as f64;
            let value = after_arc(t, &mut scratch);
            if let (Some((t0, f0)), Some(f1)) = (previous, value)
                && (f0 == 0.0 || f0.signum() != f1.signum())
            {
                let (mut a, mut b, mut fa) = (t0, t, f0);
                for _ in 0..200 {
                    let m = 0.5 * (a + b);
                    if m <= a || m >= b {
                        break;
                    }
                    match after_arc(m, &mut scratch) {
                        Some(fm) if fm.signum() == fa.signum() && fm != 0.0 => {
                            a = m;
                            fa = fm;
                        }
                        Some(_) => b = m,
                        None => break,
                    }
                }
                for root in [a, b] {
                    if after_arc(root, &mut scratch).is_some() {
                        keep(&scratch, &mut best);
                    }
                }
            }
            previous = value.map(|f| (t, f));
        }
    }
    // The mirror image: a velocity-interface motion to the state a last jerk arc starts from,
    // then that arc into the target (integrated backwards from the target).
    for jerk in [acceleration.jerk, -acceleration.jerk] {
        let room = if jerk > 0.0 {
            target.acceleration - acceleration.min
        } else {
            acceleration.max - target.acceleration
        };
        if room <= 0.0 {
            continue;
        }
        let longest = room / acceleration.jerk;
        let before_arc = |t: f64, scratch: &mut Profile| -> Option<f64> {
            let arc_start = target.after(jerk, -t);
            if !velocity::time_optimal_into(
                start,
                arc_start.velocity,
                arc_start.acceleration,
                acceleration,
                scratch,
            ) {
                return None;
            }
            scratch.push(jerk, t);
            within_velocity_limits(scratch, limits)
                .then(|| scratch.end().position - target.position)
        };
        let mut previous: Option<(f64, f64)> = None;
        for i in 0..=GRID {
            let t = longest * i as f64 / GRID as f64;
            let value = before_arc(t, &mut scratch);
            if let (Some((t0, f0)), Some(f1)) = (previous, value)
                && (f0 == 0.0 || f0.signum() != f1.signum())
            {
                let (mut a, mut b, mut fa) = (t0, t, f0);
                for _ in 0..200 {
                    let m = 0.5 * (a + b);
                    if m <= a || m >= b {
                        break;
                    }
                    match before_arc(m, &mut scratch) {
                        Some(fm) if fm.signum() == fa.signum() && fm != 0.0 => {
                            a = m;
                            fa = fm;
                        }
                        Some(_) => b = m,
                        None => break,
                    }
                }
                for root in [a, b] {
                    if before_arc(root, &mut scratch).is_some() {
                        keep(&scratch, &mut best);
                    }
                }
            }
            previous = value.map(|f| (t, f));
        }
    }
    best
}

/// Whether the velocity stays within its limits over the whole profile: its extrema lie at
/// the phase boundaries or where the acceleration crosses zero inside a phase.
fn within_velocity_limits(profile: &Profile, limits: &PositionLimits) -> bool {
    let tolerance = 1e-9 * limits.max_velocity.max(-limits.min_velocity);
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
