//! The brake: for a start outside the limits, or one whose velocity will leave them whatever
//! the jerk does next, the phases at full jerk (and at an acceleration limit) after which the
//! limits hold. Every other step plans from the brake's end and prepends its phases.

use super::PositionLimits;
use crate::planner::profile::DofState;
use crate::planner::velocity;

/// Most phases of a [`brake`]: the acceleration back inside, the acceleration to zero where the
/// velocity must pass the opposite limit, and up to three to bring the velocity back.
pub const MAX_BRAKE_PHASES: usize = 5;

/// The brake before the profile, as `(jerk, duration)` phases, for a start outside the limits
/// or one that cannot avoid leaving them; empty otherwise. From its end the limits hold.
///
/// An acceleration outside its limits comes back at full jerk. A velocity above the maximum, or
/// one that will rise above it (its coast velocity, once the acceleration is jerked to zero, is
/// above), comes down at full jerk towards the minimum acceleration, then at that acceleration,
/// until it is back at the maximum; if that would end with so much deceleration that the
/// coast velocity falls past the minimum, the jerk turns back in time to arrive at the maximum
/// velocity with exactly the deceleration whose coast velocity is the minimum. The low side is
/// the mirror image.
pub fn brake(
    start: &DofState,
    limits: &PositionLimits,
) -> arrayvec::ArrayVec<(f64, f64), MAX_BRAKE_PHASES> {
    let acceleration = &limits.acceleration;
    let jerk = acceleration.jerk;
    let mut phases = arrayvec::ArrayVec::new();
    let mut state = *start;
    if let Some((j, t)) = velocity::brake(&state, acceleration) {
        let _ = phases.try_push((j, t));
        state = state.after(j, t);
        state.acceleration = state.acceleration.clamp(acceleration.min, acceleration.max);
    }
    // A velocity beyond one limit whose coast velocity lies beyond the other even with the jerk
    // turned towards zero acceleration at once (that coast velocity stays the same all along
    // such an arc) must pass the other limit, whatever the jerk does: the acceleration goes to
    // zero at full jerk at once, which passes it the least, and the other side's brake
    // follows from there.
    let (v, a) = (state.velocity, state.acceleration);
    let coast = state.coast_velocity(jerk);
    if (v > limits.max_velocity && coast < limits.min_velocity)
        || (v < limits.min_velocity && coast > limits.max_velocity)
    {
        let toward_zero = -a.signum() * jerk;
        let _ = phases.try_push((toward_zero, a.abs() / jerk));
        state = state.after(toward_zero, a.abs() / jerk);
        state.acceleration = 0.0;
    }
    let sides = [
        (
            1.0,
            limits.max_velocity,
            limits.min_velocity,
            acceleration.min,
        ),
        (
            -1.0,
            limits.min_velocity,
            limits.max_velocity,
            acceleration.max,
        ),
    ];
    for (sign, bound, opposite, floor) in sides {
        // In the frame where the violation is on the high side.
        let (v, a, v_limit, v_low, a_floor) = (
            sign * state.velocity,
            sign * state.acceleration,
            sign * bound,
            sign * opposite,
            sign * floor,
        );
        let coast = v + a * a.abs() / (2.0 * jerk);
        if v <= v_limit && coast <= v_limit {
            continue;
        }
        // The brake may end at the velocity limit with any acceleration down to -reach: from
        // there, jerking the acceleration back to zero ends exactly at the opposite limit.
        let reach = (2.0 * jerk * (v_limit - v_low)).sqrt();
        // At jerk -J the velocity is back at the limit at the later root of
        // v + a t - J t^2 / 2 = v_limit, if the acceleration has not reached its floor first.
        let to_floor = (a - a_floor) / jerk;
        let discriminant = a * a + 2.0 * jerk * (v - v_limit);
        let to_limit = (a + discriminant.max(0.0).sqrt()) / jerk;
        let end_acceleration = if to_limit <= to_floor {
            a - jerk * to_limit
        } else {
            a_floor
        };
        if end_acceleration >= -reach {
            if to_limit <= to_floor {
                let _ = phases.try_push((-sign * jerk, to_limit.max(0.0)));
            } else {
                let at_floor = DofState::new(0.0, v, a).after(-jerk, to_floor);
                let _ = phases.try_push((-sign * jerk, to_floor.max(0.0)));
                let _ = phases.try_push((0.0, ((at_floor.velocity - v_limit) / -a_floor).max(0.0)));
            }
        } else {
            // Jerking down all the way would overshoot past the opposite limit: jerk down to a
            // peak deceleration `a1` (at the floor, with a plateau, if needed), then back up to
            // -reach just as the velocity reaches the limit. Velocity change of the two ramps:
            // (a^2 - a1^2)/(2J) + (reach^2 - a1^2)/(2J).
            let needed = v_limit - v;
            let square = 0.5 * (a * a + reach * reach - 2.0 * jerk * needed);
            let peak = -square.max(0.0).sqrt();
            if peak >= a_floor {
                let _ = phases.try_push((-sign * jerk, ((a - peak) / jerk).max(0.0)));
                let _ = phases.try_push((sign * jerk, ((-reach - peak) / jerk).max(0.0)));
            } else {
                let ramps = (a * a - a_floor * a_floor) / (2.0 * jerk)
                    + (reach * reach - a_floor * a_floor) / (2.0 * jerk);
                let plateau = (needed - ramps) / a_floor;
                let _ = phases.try_push((-sign * jerk, ((a - a_floor) / jerk).max(0.0)));
                let _ = phases.try_push((0.0, plateau.max(0.0)));
                let _ = phases.try_push((sign * jerk, ((-reach - a_floor) / jerk).max(0.0)));
            }
        }
        break;
    }
    phases
}

/// The state at the end of `braking` from `start`, as the brake means it: integrated, then
/// within the limits. A brake from far outside them passes velocities thousands of times the
/// limit (a coast velocity of -1057 for a limit of 0.264), and the integration's rounding of
/// those can leave its end a hair beyond the limit it ends at, or with a coast velocity a hair
/// past the opposite one, where no profile keeps the limits. Only such rounding is taken off:
/// a deviation beyond it is left for the profile's own checks to refuse.
pub fn braked_state(start: &DofState, braking: &[(f64, f64)], limits: &PositionLimits) -> DofState {
    let mut state = start.after_all(braking);
    if braking.is_empty() {
        return state;
    }
    let acceleration = &limits.acceleration;
    let jerk = acceleration.jerk;
    // The size of the velocities the brake passed, for its rounding.
    let scale = start.velocity.abs()
        + start.acceleration * start.acceleration / jerk
        + limits.max_velocity.max(-limits.min_velocity);
    let rounding = 1e-9 * scale;
    let snapped = |value: f64, low: f64, high: f64, rounding: f64| {
        if value > high && value - high <= rounding {
            high
        } else if value < low && low - value <= rounding {
            low
        } else {
            value
        }
    };
    state.velocity = snapped(
        state.velocity,
        limits.min_velocity,
        limits.max_velocity,
        rounding,
    );
    state.acceleration = snapped(
        state.acceleration,
        acceleration.min,
        acceleration.max,
        1e-9 * (start.acceleration.abs() + acceleration.max.max(-acceleration.min)),
    );
    let coast = state.coast_velocity(jerk);
    let bound = snapped(coast, limits.min_velocity, limits.max_velocity, rounding);
    if bound != coast {
        // The acceleration whose coast velocity is the limit: a |a| / 2J = bound - v.
        let room = bound - state.velocity;
        state.acceleration = room.signum() * (2.0 * jerk * room.abs()).sqrt();
    }
    state
}
