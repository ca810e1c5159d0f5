//! The searched families: one-parameter families of profiles (the peak velocity of a profile
//! through a peak, the length of a first or last jerk arc) and the search for the parameters
//! at which a family ends at the target's position.
//!
//! The error is bracketed on a coarse grid made safe where a coarse grid fails: the peak
//! velocities where a family's shape changes join the grid (two roots can sit on either side
//! of such a kink, closer than any grid would show), every dip of the error towards zero
//! between grid points is searched for a sign change around its lowest point (until the
//! bottom's value is bounded above zero: most dips are no root pair at all), and the edges of
//! a family's domain (where a part has no profile) are bisected to the float resolution. Each
//! bracket is narrowed by false position. The velocity limits are checked at each root, not
//! while bracketing: the error is smooth across the durations where a profile starts to leave
//! them. A trial point needs only the end position (a [`Reach`]), so a root's profile is built
//! once.

use std::cell::Cell;
use std::ops::ControlFlow;

use super::{Cruise, Keep, PositionLimits, through_peak, velocity_part, within_velocity_limits};
use crate::planner::profile::{DofState, PhaseSink, Profile, Reach};
use crate::planner::roots::roots_in;
use crate::planner::velocity;

/// Smallest width, relative to the family's domain, to which a dip is searched for a sign change.
pub(super) const DIP_RESOLUTION: f64 = 1e-9;

/// How narrow, relative to the dip's width, a dip search's bracket must have become before its
/// bottom's value is judged from the points in it (where the error is near enough convex).
pub(super) const DIP_CLOSE: f64 = 1e-1;

/// How far, relative to the best point's value, the bottom of a dip may lie below it and the
/// search end (a bottom above zero).
pub(super) const DIP_SETTLED: f64 = 1e-3;

/// The golden-section step, `2 - phi`.
pub(super) const GOLDEN: f64 = 0.381_966_011_250_105_1;

/// How many times the last halving's change of the error, towards the edge of a family's
/// domain, its value must exceed for the search for the edge to end there: the error is no
/// steeper near an edge than a square root of the distance to it (a part's duration ending at
/// its minimum), so what remains to the edge is at most about 2.4 times the last change, and
/// cannot reach zero.
pub(super) const EDGE_MARGIN: f64 = 16.0;

/// Grid on which a family's position error is bracketed before narrowing (kinks join it).
pub(super) const GRID: usize = 6;

/// Most kinks of a family added to its grid.
pub(super) const MAX_KINKS: usize = 8;

/// A one-parameter family of profiles, as [`solve_family`] searches it.
pub(super) trait Family {
    /// The family's profile at `x` into `sink`; false where `x` has none.
    fn build<S: PhaseSink>(&self, x: f64, sink: &mut S) -> bool;
}

/// The profiles of [`through_peak`] with the peak velocity as the unknown.
pub(super) struct ThroughPeak<'a> {
    pub(super) start: &'a DofState,
    pub(super) target: &'a DofState,
    pub(super) limits: &'a PositionLimits,
    pub(super) parts: (Option<f64>, Option<f64>),
    pub(super) cruise: Cruise,
}

impl Family for ThroughPeak<'_> {
    fn build<S: PhaseSink>(&self, peak: f64, sink: &mut S) -> bool {
        let (start, target, limits) = (self.start, self.target, self.limits);
        through_peak(start, target, peak, self.parts, self.cruise, limits, sink)
    }
}

/// A jerk arc at `jerk` and a velocity-interface motion (time-optimal, or taking what the arc
/// leaves of `duration`), the arc's length the unknown: the arc first ([`First`]) or last
/// ([`Last`], integrated backwards from the target).
#[derive(Clone, Copy)]
pub(super) struct Arc<'a> {
    pub(super) start: &'a DofState,
    pub(super) target: &'a DofState,
    pub(super) limits: &'a PositionLimits,
    pub(super) jerk: f64,
    pub(super) duration: Option<f64>,
}

pub(super) struct First<'a>(pub(super) Arc<'a>);

pub(super) struct Last<'a>(pub(super) Arc<'a>);

impl Family for First<'_> {
    fn build<S: PhaseSink>(&self, t: f64, sink: &mut S) -> bool {
        let arc = &self.0;
        let middle = arc.start.after(arc.jerk, t);
        let rest = arc.duration.map(|d| d - t);
        let Some(rest) = velocity_part(
            &middle,
            arc.target.velocity,
            arc.target.acceleration,
            arc.limits,
            rest,
        ) else {
            return false;
        };
        sink.reset(*arc.start);
        sink.push(arc.jerk, t);
        velocity::push_all(sink, &rest);
        true
    }
}

impl Family for Last<'_> {
    fn build<S: PhaseSink>(&self, t: f64, sink: &mut S) -> bool {
        let arc = &self.0;
        let arc_start = arc.target.after(arc.jerk, -t);
        let rest = arc.duration.map(|d| d - t);
        let Some(first) = velocity_part(
            arc.start,
            arc_start.velocity,
            arc_start.acceleration,
            arc.limits,
            rest,
        ) else {
            return false;
        };
        sink.reset(*arc.start);
        velocity::push_all(sink, &first);
        sink.push(arc.jerk, t);
        true
    }
}

/// A jerk arc, a hold at the acceleration the arc ends (or begins) at, and a time-optimal
/// velocity-interface motion, lasting `duration` together: the hold's length is what makes
/// them last it, the arc's length the unknown. [`FirstHeld`]: the arc, the hold, the motion to
/// the target; [`LastHeld`]: the motion from the start, the hold, the arc into the target.
/// The velocity is monotonic over the hold, at an acceleration that is neither zero nor a
/// limit: Ruckig's seven-phase profile whose middle phase keeps a constant acceleration
/// between two ramps of the same jerk, which no arc-and-motion or peak family has.
pub(super) struct FirstHeld<'a>(pub(super) Arc<'a>);

pub(super) struct LastHeld<'a>(pub(super) Arc<'a>);

/// The hold `h` in `[0, total]` at which a hold at acceleration `held` and the time-optimal
/// velocity-interface motion it leaves last `total` together, and that motion; the smallest
/// such `h`. The motion goes from acceleration `from` to `to` through a velocity change of
/// `change - held * h` (the hold moves the velocity the motion starts or ends at), and
/// `motion(h)` builds it.
///
/// In closed form: the motion's duration is one of the time-optimal shapes' (two ramps meeting
/// at a peak, or at a limit with a plateau; either first jerk), so `duration(h) + h = total` is
/// a quadratic (a peak: its square is linear in the velocity change) or linear (a plateau) in
/// `h` for each. Every root of every shape in the range is built and the smallest whose motion
/// really lasts what the root says is kept: squaring admits roots of the wrong sign, and a
/// root of one shape's equation where the motion takes another shape is no root. A failing
/// search (a duration in a blocked interval) tries the held families at every point of its
/// grid, so the hold must cost a handful of motions, not a search of its own.
pub(super) fn held_motion(
    total: f64,
    held: f64,
    (from, to, change): (f64, f64, f64),
    limits: &velocity::AccelerationLimits,
    motion: impl Fn(f64) -> Option<velocity::VelocityPhases>,
) -> Option<(f64, velocity::VelocityPhases)> {
    // A NaN duration is none, as a non-positive one.
    if total.is_nan() || total <= 0.0 {
        return None;
    }
    let jerk = limits.jerk;
    // A root a rounding outside the range is its edge.
    let slack = 1e-12 * total.max(1.0);
    let mut roots = arrayvec::ArrayVec::<f64, 6>::new();
    for (first_jerk, limit) in [(jerk, limits.max), (-jerk, limits.min)] {
        // Two ramps meeting at a peak p: p^2 = j1 dv + (from^2 + to^2) / 2 and the duration
        // (2 p - from - to) / j1. With u = total - h and dv = change - held (total - u):
        // (j1 u + from + to)^2 = 4 (j1 dv + (from^2 + to^2) / 2), a quadratic in u.
        let sum = from + to;
        let squares = 0.5 * (from * from + to * to);
        let quadratic = jerk * jerk;
        let linear = 2.0 * first_jerk * sum - 4.0 * first_jerk * held;
        let constant = sum * sum - 4.0 * first_jerk * (change - held * total) - 4.0 * squares;
        let peaks = roots_in(&[constant, linear, quadratic], -slack, total + slack);
        for u in peaks {
            let _ = roots.try_push(total - u);
        }
        // A plateau at the limit: (2 L - from - to) / j1 + (dv - ramps) / L + h = total, with
        // ramps the velocity change of the two ramps to and from L; linear in h.
        let ramps = (2.0 * limit * limit - from * from - to * to) / (2.0 * first_jerk);
        let ramp_time = (2.0 * limit - sum) / first_jerk;
        let slope = 1.0 - held / limit;
        if slope != 0.0 {
            let _ = roots.try_push((total - ramp_time - (change - ramps) / limit) / slope);
        }
    }
    roots.sort_unstable_by(f64::total_cmp);
    roots
        .iter()
        .filter(|&&h| h >= -slack && h <= total + slack)
        .map(|&h| h.clamp(0.0, total))
        .find_map(|h| {
            let rest = motion(h)?;
            let error = rest.duration() + h - total;
            (error.abs() <= 1e-10 * total.max(1.0)).then_some((h, rest))
        })
}

impl Family for FirstHeld<'_> {
    fn build<S: PhaseSink>(&self, t: f64, sink: &mut S) -> bool {
        let arc = &self.0;
        let Some(duration) = arc.duration else {
            return false;
        };
        let middle = arc.start.after(arc.jerk, t);
        let held = middle.acceleration;
        let rest = |h: f64| {
            let from = DofState::new(0.0, middle.velocity + held * h, held);
            velocity::time_optimal_phases(
                &from,
                arc.target.velocity,
                arc.target.acceleration,
                &arc.limits.acceleration,
            )
        };
        let change = arc.target.velocity - middle.velocity;
        let shape = (held, arc.target.acceleration, change);
        let limits = &arc.limits.acceleration;
        let Some((hold, rest)) = held_motion(duration - t, held, shape, limits, rest) else {
            return false;
        };
        sink.reset(*arc.start);
        sink.push(arc.jerk, t);
        sink.push(0.0, hold);
        velocity::push_all(sink, &rest);
        true
    }
}

impl Family for LastHeld<'_> {
    fn build<S: PhaseSink>(&self, t: f64, sink: &mut S) -> bool {
        let arc = &self.0;
        let Some(duration) = arc.duration else {
            return false;
        };
        let arc_start = arc.target.after(arc.jerk, -t);
        let held = arc_start.acceleration;
        let first = |h: f64| {
            velocity::time_optimal_phases(
                arc.start,
                arc_start.velocity - held * h,
                held,
                &arc.limits.acceleration,
            )
        };
        let change = arc_start.velocity - arc.start.velocity;
        let shape = (arc.start.acceleration, held, change);
        let limits = &arc.limits.acceleration;
        let Some((hold, first)) = held_motion(duration - t, held, shape, limits, first) else {
            return false;
        };
        sink.reset(*arc.start);
        velocity::push_all(sink, &first);
        sink.push(0.0, hold);
        sink.push(arc.jerk, t);
        true
    }
}

/// The peak velocities at which the shape of a profile through a peak changes: where the first
/// part turns from rising to falling (the start's coast velocity, its acceleration jerked to
/// zero), where the last part does (the velocity the target's acceleration arrives from), and
/// where either part's acceleration first reaches a limit.
pub(super) fn peak_kinks(start: &DofState, target: &DofState, limits: &PositionLimits) -> [f64; 6] {
    let a = &limits.acceleration;
    let jerk = a.jerk;
    let from_start = start.coast_velocity(jerk);
    let into_target = target.arrival_velocity(jerk);
    // A rise of dv from acceleration a0 to zero peaks at sqrt(J dv + a0^2 / 2).
    let plateau = |limit: f64, a0: f64| (limit * limit - 0.5 * a0 * a0).max(0.0) / jerk;
    [
        from_start,
        into_target,
        start.velocity + plateau(a.max, start.acceleration),
        start.velocity - plateau(a.min, start.acceleration),
        target.velocity + plateau(a.min, target.acceleration),
        target.velocity - plateau(a.max, target.acceleration),
    ]
}

/// The profiles of a one-parameter family (for `x` in `[lo, hi]`) that end at the target's
/// position and keep the velocity limits: the sign changes of the position error are
/// bracketed on a grid (and in its dips) and narrowed to the float resolution, and each root's
/// profile is offered to `keep`; `Break` once `keep` asks for no more. `kinks` join the grid:
/// points where the family's shape changes, around which a pair of roots can sit closer
/// together than any grid would show.
pub(super) fn solve_family<F: Family>(
    lo: f64,
    hi: f64,
    kinks: &[f64],
    target: &DofState,
    limits: &PositionLimits,
    family: &F,
    keep: &mut Keep,
) -> ControlFlow<()> {
    // Trial points need only the end position; a root's whole profile is built once.
    let error = |x: f64| {
        let mut reach = Reach::default();
        family
            .build(x, &mut reach)
            .then(|| reach.end().position - target.position)
    };
    let mut scratch = Profile::new(*target, &[]);
    // Set once `keep` has all it wants: every search ends there.
    let done = Cell::new(false);
    let tolerance = 1e-8 * (1.0 + target.position.abs());
    // The sign change between two defined points, narrowed by false position with the
    // Illinois correction (the end kept twice in a row has its value halved, so both ends
    // close in) and bisection whenever an interpolated point would not fall strictly inside:
    // a handful of evaluations where bisection to the float resolution takes some sixty.
    // The root's profile, if its error is within the tolerance, is offered to `keep`.
    let mut narrow = |(mut a, mut error_a): (f64, f64), (mut b, mut error_b): (f64, f64)| {
        let resolution = 4.0 * f64::EPSILON * (a.abs().max(b.abs()) + f64::MIN_POSITIVE);
        // The values interpolated on: the errors, the one at an end kept twice halved.
        let (mut fa, mut fb) = (error_a, error_b);
        let mut kept_side = 0i8;
        for _ in 0..200 {
            if fa == 0.0 || fb == 0.0 || b - a <= resolution {
                break;
            }
            let midpoint = 0.5 * (a + b);
            if midpoint <= a || midpoint >= b {
                break;
            }
            let interpolated = a - fa * (b - a) / (fb - fa);
            let mut m = if interpolated > a && interpolated < b {
                interpolated
            } else {
                midpoint
            };
            let mut value = error(m);
            // An interpolated point in a gap of the family's domain: bisect instead.
            if value.is_none() && m != midpoint {
                m = midpoint;
                value = error(m);
            }
            match value {
                Some(fm) if fm.signum() == fa.signum() && fm != 0.0 => {
                    (a, error_a, fa) = (m, fm, fm);
                    if kept_side == 1 {
                        fb *= 0.5;
                    }
                    kept_side = 1;
                }
                Some(fm) => {
                    (b, error_b, fb) = (m, fm, fm);
                    if kept_side == -1 {
                        fa *= 0.5;
                    }
                    kept_side = -1;
                }
                None => break,
            }
        }
        // The end nearer the target is the root (the other can be a whole step away when an
        // evaluation lands exactly on it).
        let root = if error_a.abs() <= error_b.abs() { a } else { b };
        if family.build(root, &mut scratch)
            && (scratch.end().position - target.position).abs() <= tolerance
            && within_velocity_limits(&scratch, limits)
            && keep(&scratch).is_break()
        {
            done.set(true);
        }
    };
    // The edge of the family's domain between a defined and an undefined point, to the float
    // resolution (a root can hide in a sliver of the domain narrower than a grid cell), unless
    // the error on the way there changes sign (a root before the edge) or is so far from zero
    // that what remains to the edge cannot reach it (`EDGE_MARGIN`).
    let edge = |defined: f64, undefined: f64| {
        let (mut inside, mut outside) = (defined, undefined);
        let mut value = error(inside)?;
        let start_sign = value.signum();
        for _ in 0..200 {
            let m = 0.5 * (inside + outside);
            if m == inside || m == outside {
                break;
            }
            match error(m) {
                Some(fm) => {
                    let change = (fm - value).abs();
                    inside = m;
                    value = fm;
                    if fm == 0.0 || fm.signum() != start_sign || fm.abs() > EDGE_MARGIN * change {
                        break;
                    }
                }
                None => outside = m,
            }
        }
        Some((inside, value))
    };
    let sign_change = |f0: f64, f1: f64| f0 == 0.0 || f0.signum() != f1.signum();
    // A dip of the error towards zero between three grid points of one sign can hide two
    // roots closer together than the grid: the dip's bottom is searched for a point of the
    // other sign (parabolic steps through the three best points, golden-section steps where a
    // parabola would not land inside), and both roots narrowed from there. A bottom found
    // above zero (the parabola's vertex back at the best point) ends the search, as do 100 steps.
    let span = hi - lo;
    let dip =
        |(x0, f0): (f64, f64), (x1, f1): (f64, f64), (x2, f2): (f64, f64), narrow: &mut Narrow| {
            let sign = f1.signum();
            // The bracket's ends and the best point between them, as (x, sign * error).
            let (mut a, mut b) = ((x0, sign * f0), (x2, sign * f2));
            let mut best = (x1, sign * f1);
            let mut others = [a, b];
            for _ in 0..100 {
                if b.0 - a.0 <= DIP_RESOLUTION * span {
                    return;
                }
                // A family whose profile does not change over the dip (an arc that is the
                // first phase of the motion after it anyway) is flat to the rounding: no root.
                let highest = others[0].1.max(others[1].1);
                if highest - best.1 <= 1e-12 * highest {
                    return;
                }
                let vertex = parabola_vertex(best, others[0], others[1]);
                // Once the bracket closes in on the bottom, its value is known long before
                // its place: a bottom above zero, below the best point by little (the
                // parabola through the three best points) or bounded above zero (the
                // secants, where the error is convex in the bracket), ends the search.
                if (b.0 - a.0) <= DIP_CLOSE * (x2 - x0) {
                    let settled = vertex.is_some_and(|(_, bottom)| {
                        bottom > 0.0 && best.1 - bottom <= DIP_SETTLED * best.1
                    });
                    if settled || convex_bound(a, best, b) > 0.0 {
                        return;
                    }
                }
                let probe = match vertex {
                    Some((u, _)) if u > a.0 && u < b.0 => u,
                    _ if b.0 - best.0 > best.0 - a.0 => best.0 + GOLDEN * (b.0 - best.0),
                    _ => best.0 - GOLDEN * (best.0 - a.0),
                };
                if (probe - best.0).abs() <= DIP_RESOLUTION * span {
                    return;
                }
                let Some(value) = error(probe) else {
                    return;
                };
                if sign * value <= 0.0 {
                    narrow((x0, f0), (probe, value));
                    if value != 0.0 && !done.get() {
                        narrow((probe, value), (x2, f2));
                    }
                    return;
                }
                // The bracket shrinks to the side of the better of the probe and the best point;
                // the worse one of them may displace the worst of the other two.
                let point = (probe, sign * value);
                let loser = if point.1 < best.1 {
                    if probe > best.0 {
                        a = best;
                    } else {
                        b = best;
                    }
                    std::mem::replace(&mut best, point)
                } else {
                    if probe > best.0 {
                        b = point;
                    } else {
                        a = point;
                    }
                    point
                };
                let worst = if others[0].1 > others[1].1 { 0 } else { 1 };
                if loser.1 < others[worst].1 {
                    others[worst] = loser;
                }
            }
        };
    let mut before: Option<(f64, Option<f64>)> = None;
    let mut previous: Option<(f64, Option<f64>)> = None;
    let mut points: arrayvec::ArrayVec<f64, { GRID + 1 + MAX_KINKS }> = (0..=GRID)
        .map(|i| lo + (hi - lo) * i as f64 / GRID as f64)
        .collect();
    for &kink in kinks.iter().take(MAX_KINKS) {
        if kink > lo && kink < hi {
            points.push(kink);
        }
    }
    points.sort_unstable_by(f64::total_cmp);
    let last = points.len() - 1;
    for (i, &x) in points.iter().enumerate() {
        if done.get() {
            return ControlFlow::Break(());
        }
        let value = error(x);
        match (previous, value) {
            (Some((x0, Some(f0))), Some(f1)) if sign_change(f0, f1) => narrow((x0, f0), (x, f1)),
            (Some((x0, Some(f0))), None) => {
                if let Some((xe, fe)) = edge(x0, x)
                    && sign_change(f0, fe)
                {
                    narrow((x0, f0), (xe, fe));
                }
            }
            (Some((x0, None)), Some(f1)) => {
                if let Some((xe, fe)) = edge(x, x0)
                    && sign_change(fe, f1)
                {
                    narrow((xe, fe), (x, f1));
                }
            }
            _ => {}
        }
        if done.get() {
            return ControlFlow::Break(());
        }
        if let (Some((x0, Some(f0))), Some((x1, Some(f1))), Some(f2)) = (before, previous, value)
            && f0.signum() == f1.signum()
            && f1.signum() == f2.signum()
            && f1 != 0.0
            && f1.abs() < f0.abs()
            && f1.abs() < f2.abs()
        {
            dip((x0, f0), (x1, f1), (x, f2), &mut narrow);
            if done.get() {
                return ControlFlow::Break(());
            }
        }
        // The first and the last cell of a run of defined points have no third point beyond
        // them to show a dip: where the error falls towards the run's end, the cell's
        // midpoint is probed, and searched from if it shows one.
        let same_sign = |f0: f64, f1: f64| f0 != 0.0 && f1 != 0.0 && f0.signum() == f1.signum();
        let run_starts = matches!(before, None | Some((_, None)));
        let end_cell = match (before, previous, value) {
            (_, Some((x1, Some(f1))), Some(f2))
                if same_sign(f1, f2)
                    && ((run_starts && f1.abs() < f2.abs())
                        || (i == last && f2.abs() < f1.abs())) =>
            {
                Some(((x1, f1), (x, f2)))
            }
            (Some((x0, Some(f0))), Some((x1, Some(f1))), None)
                if same_sign(f0, f1) && f1.abs() < f0.abs() =>
            {
                Some(((x0, f0), (x1, f1)))
            }
            _ => None,
        };
        if let Some(((xl, fl), (xr, fr))) = end_cell {
            let middle = 0.5 * (xl + xr);
            if let Some(fm) = error(middle) {
                if !same_sign(fm, fl) {
                    narrow((xl, fl), (middle, fm));
                    if fm != 0.0 && !done.get() {
                        narrow((middle, fm), (xr, fr));
                    }
                } else if fm.abs() < fl.abs().min(fr.abs()) {
                    dip((xl, fl), (middle, fm), (xr, fr), &mut narrow);
                }
            }
        }
        before = previous;
        previous = Some((x, value));
    }
    if done.get() {
        ControlFlow::Break(())
    } else {
        ControlFlow::Continue(())
    }
}

/// A root narrowed between two points `(x, error)` of opposite signs, into the scratch profile.
pub(super) type Narrow<'a> = dyn FnMut((f64, f64), (f64, f64)) + 'a;

/// The vertex `(x, value)` of the parabola through three points, if they are not collinear
/// and the parabola opens upwards.
pub(super) fn parabola_vertex(
    (x0, f0): (f64, f64),
    (x1, f1): (f64, f64),
    (x2, f2): (f64, f64),
) -> Option<(f64, f64)> {
    let (d1, d2) = (x1 - x0, x2 - x0);
    let (s1, s2) = ((f1 - f0) / d1, (f2 - f0) / d2);
    let curvature = (s2 - s1) / (x2 - x1);
    (curvature > 0.0 && curvature.is_finite())
        .then(|| 0.5 * (x0 + x1) - s1 / (2.0 * curvature))
        .filter(|u| u.is_finite())
        .map(|u| (u, f0 + (u - x0) * (s1 + curvature * (u - x1))))
}

/// A lower bound of the error between `left` and `right`, valid where it is convex there:
/// each secant through `best`, extended past it, lies below a convex function, so left of
/// `best` the error lies above the right secant at `left`, and right of it above the left
/// secant at `right`.
pub(super) fn convex_bound(left: (f64, f64), best: (f64, f64), right: (f64, f64)) -> f64 {
    let rising = (right.1 - best.1) / (right.0 - best.0);
    let falling = (best.1 - left.1) / (best.0 - left.0);
    (best.1 - rising * (best.0 - left.0)).min(best.1 + falling * (right.0 - best.0))
}
