//! The time-optimal profiles that begin with a jerk arc, in closed form: every arc length `t`
//! after which a time-optimal velocity-interface motion ends exactly at the target's position
//! (the roots of the family `position::First` without a prescribed duration; the family
//! `position::Last` is the same family of the problem reversed in time).
//!
//! In the frame where the arc's jerk is `+J` (the other sign is its mirror image), with
//! `u = J t` the acceleration the arc adds, the motion after it either joins the arc (then the
//! profile is the start's own time-optimal velocity motion, the arc's zero length) or turns
//! back: `-J` down to a peak `p`, `+J` up to the target's acceleration, with a plateau at the
//! lower limit where `p` would pass it. The target velocity ties `p^2 = R(u)`, and the position
//! reached is `E(u) + p O(u)`, so `E^2 - R O^2 = 0`, a quartic (the sixth and fifth powers
//! cancel); with the plateau the position is a quartic in `u` itself (both derived by
//! `scripts/derive_closed_forms.py`). The unit tests check both against the integrated phases
//! at random points.

use arrayvec::ArrayVec;

use super::profile::DofState;
use super::roots::{add_product, evaluate, roots_in};
use super::velocity::AccelerationLimits;

/// Most arc lengths returned.
pub const MAX_ARCS: usize = 12;

/// The arc lengths, ascending and within `(0, longest]`, at which an arc at `jerk` from
/// `start` followed by a time-optimal velocity motion turning back to `target` may end at the
/// target's position: the roots of both shapes of the turn. Candidates for the caller to build
/// and check (the zero length, the start's own motion, is the caller's to try once).
pub fn arc_lengths(
    start: &DofState,
    target: &DofState,
    acceleration: &AccelerationLimits,
    jerk: f64,
    longest: f64,
) -> ArrayVec<f64, MAX_ARCS> {
    let direction = jerk.signum();
    let frame = Frame {
        v0: direction * start.velocity,
        a0: direction * start.acceleration,
        vf: direction * target.velocity,
        af: direction * target.acceleration,
        distance: direction * (target.position - start.position),
        jerk: acceleration.jerk,
        down: if direction > 0.0 {
            -acceleration.min
        } else {
            acceleration.max
        },
    };
    let mut lengths = ArrayVec::new();
    let j = frame.jerk;
    let room = (longest * j) * (1.0 + 1e-9);
    let mut found = |u: f64| {
        if u > 0.0 {
            let _ = lengths.try_push((u / j).min(longest));
        }
    };
    let (even, odd, squared_peak) = frame.turning_back_error();
    let quartic = {
        // E^2 - R O^2: the degree-6 and -5 terms cancel exactly (leading coefficients 1).
        let mut product = [0.0; 7];
        add_product(&mut product, &even, &even, 1.0);
        let mut odd_squared = [0.0; 5];
        add_product(&mut odd_squared, &odd, &odd, 1.0);
        add_product(&mut product, &squared_peak, &odd_squared, -1.0);
        [product[0], product[1], product[2], product[3], product[4]]
    };
    // p^2 = R(u) = (u + a0)^2 + R(0) - a0^2: the arc lengths where the turn has a peak
    // (R >= 0) within reach (R <= down^2, or af^2 for a peak above zero, which must lie below
    // af), and those where it has a plateau (R >= down^2), as ranges of |u + a0|.
    let (a0, down) = (frame.a0, frame.down);
    let offset = squared_peak[0] - a0 * a0;
    let reach = down.max(frame.af).powi(2);
    let unlimited = (-offset, reach - offset);
    let plateau = (down * down - offset, f64::INFINITY);
    let margin = 1e-9 * (1.0 + reach);
    for (lo, hi) in ranges_of(unlimited, a0, room, margin) {
        for u in roots_in(&quartic, lo, hi) {
            // The peak's sign is the one that makes the position error vanish: p = -E / O.
            let peak = -evaluate(&even, u) / evaluate(&odd, u);
            let margin = 1e-9 * (1.0 + down);
            if peak <= (a0 + u).min(frame.af) + margin && peak >= -down - margin {
                found(u);
            }
        }
    }
    for (lo, hi) in ranges_of(plateau, a0, room, margin) {
        for u in roots_in(&frame.plateau_error(), lo, hi) {
            found(u);
        }
    }
    lengths.sort_unstable_by(f64::total_cmp);
    lengths
}

/// The arc lengths `u` in `[0, room]` where `(u + a0)^2` lies in `squares` (widened by
/// `margin`): at most two ranges, one each side of `u = -a0`.
fn ranges_of(
    (low, high): (f64, f64),
    a0: f64,
    room: f64,
    margin: f64,
) -> impl Iterator<Item = (f64, f64)> {
    let (low, high) = (low - margin, high + margin);
    let (inner, outer) = (low.max(0.0).sqrt(), high.max(0.0).sqrt());
    let exists = high >= 0.0;
    [(-outer, -inner), (inner, outer)]
        .into_iter()
        .filter(move |_| exists)
        .map(move |(w_lo, w_hi)| ((w_lo - a0).max(0.0), (w_hi - a0).min(room)))
        .filter(|(lo, hi)| lo <= hi)
}

/// A problem in the frame where the arc's jerk is `+J`.
#[derive(Clone, Copy, Debug)]
struct Frame {
    v0: f64,
    a0: f64,
    vf: f64,
    af: f64,
    distance: f64,
    jerk: f64,
    /// The magnitude of the acceleration limit below zero, where the turn back has its plateau.
    down: f64,
}

impl Frame {
    /// The motion turning back without a plateau, its position error times `J^2` as
    /// `E(u) + p O(u)` with `p^2 = R(u)`: `(E, O, R)`.
    fn turning_back_error(&self) -> ([f64; 4], [f64; 3], [f64; 3]) {
        let (j, a0, af, v0, vf) = (self.jerk, self.a0, self.af, self.v0, self.vf);
        let even0 = (-3.0 * self.distance * j * j + 3.0 * j * (a0 * v0 + af * vf) + a0 * a0 * a0
            - af * af * af)
            / 3.0;
        let even = [even0, 2.0 * (j * v0 + a0 * a0), 3.0 * a0, 1.0];
        let odd = [
            -(2.0 * j * (v0 + vf) + a0 * a0 - af * af) / 2.0,
            -2.0 * a0,
            -1.0,
        ];
        let squared_peak = [j * (v0 - vf) + 0.5 * (a0 * a0 + af * af), 2.0 * a0, 1.0];
        (even, odd, squared_peak)
    }

    /// The motion turning back with a plateau at `-down`: its position error times
    /// `J^2 down`, a quartic in `u`.
    fn plateau_error(&self) -> [f64; 5] {
        let (j, a0, v0, down) = (self.jerk, self.a0, self.v0, self.down);
        [
            j * j * down * self.error_with_plateau(0.0),
            (down + a0) * (down * a0 + 2.0 * j * v0 + a0 * a0),
            0.5 * (down * down + 6.0 * down * a0 + 2.0 * j * v0 + 5.0 * a0 * a0),
            down + 2.0 * a0,
            0.5,
        ]
    }

    /// The phases of the arc adding `u` and the motion turning back at `peak` (a plateau at
    /// the peak of `plateau` seconds), integrated formally: the position error.
    fn error_of(&self, u: f64, peak: f64, plateau: f64) -> f64 {
        let j = self.jerk;
        let phases = [
            (j, u / j),
            (-j, (self.a0 + u - peak) / j),
            (0.0, plateau),
            (j, (self.af - peak) / j),
        ];
        let end = DofState::new(0.0, self.v0, self.a0).after_all(&phases);
        end.position - self.distance
    }

    /// [`Self::error_of`] with the plateau at `-down` that reaches the target velocity.
    fn error_with_plateau(&self, u: f64) -> f64 {
        let (_, _, squared_peak) = self.turning_back_error();
        let plateau =
            (evaluate(&squared_peak, u) - self.down * self.down) / (self.down * self.jerk);
        self.error_of(u, -self.down, plateau)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng, rngs::SmallRng};

    #[test]
    fn both_shapes_polynomials_are_the_position_their_phases_reach() {
        let mut rng = SmallRng::seed_from_u64(0x0a4c_0001);
        for _ in 0..20_000 {
            let frame = Frame {
                v0: rng.random_range(-2.0..2.0),
                a0: rng.random_range(-3.0..3.0),
                vf: rng.random_range(-2.0..2.0),
                af: rng.random_range(-3.0..3.0),
                distance: rng.random_range(-3.0..3.0),
                jerk: rng.random_range(1.0..50.0),
                down: rng.random_range(0.5..5.0),
            };
            let u = rng.random_range(-4.0..4.0);
            let j2 = frame.jerk * frame.jerk;
            let (even, odd, squared_peak) = frame.turning_back_error();
            let squared = evaluate(&squared_peak, u);
            if squared >= 0.0 {
                for peak in [squared.sqrt(), -squared.sqrt()] {
                    let integrated = j2 * frame.error_of(u, peak, 0.0);
                    let polynomial = evaluate(&even, u) + peak * evaluate(&odd, u);
                    assert!(
                        (polynomial - integrated).abs() <= 1e-9 * (1.0 + integrated.abs()),
                        "{frame:?} u {u} peak {peak}: {polynomial} vs {integrated}"
                    );
                }
            }
            let integrated = j2 * frame.down * frame.error_with_plateau(u);
            let polynomial = evaluate(&frame.plateau_error(), u);
            assert!(
                (polynomial - integrated).abs() <= 1e-9 * (1.0 + integrated.abs()),
                "{frame:?} u {u}: {polynomial} vs {integrated}"
            );
        }
    }
}
