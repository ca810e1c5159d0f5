//! The velocity interface for one DoF: reach a target velocity and acceleration, position
//! free, with bounded acceleration and jerk.
//!
//! Every profile here has at most three phases after an optional brake: a jerk phase from the
//! current acceleration to a plateau `a_p`, the plateau, and a jerk phase from `a_p` to the
//! target acceleration. The two jerk phases each have the full jerk, of either sign, so a shape
//! is a pair of signs:
//!
//! - `UpDown` (`+J`, `-J`) and `DownUp` (`-J`, `+J`): the time-optimal shapes, with the plateau at
//!   an acceleration limit when the velocity change needs it;
//! - `UpUp` and `DownDown`: only for a prescribed, longer duration, where the plateau lies
//!   between the current and the target acceleration.
//!
//! For a prescribed duration `T` the plateau level solves one quadratic (linear for the
//! same-sign shapes); `step_time_optimal` and `step_with_duration` try the shapes explicitly and
//! keep the valid one.

use arrayvec::ArrayVec;

use super::profile::{DofState, PhaseSink, Profile};

/// Acceleration and jerk limits of one DoF (the velocity interface ignores velocity limits:
/// the target velocity is the limit it is asked to respect).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AccelerationLimits {
    /// Largest acceleration, > 0.
    pub max: f64,
    /// Smallest acceleration, < 0.
    pub min: f64,
    /// Largest jerk magnitude, > 0.
    pub jerk: f64,
}

/// Timing slack below which a negative phase duration from rounding counts as zero [s].
const TIME_EPSILON: f64 = 1e-12;

/// The brake that brings an acceleration outside the limits back to the nearest limit at full
/// jerk, as `(jerk, duration)`; `None` if the acceleration is inside.
pub fn brake(start: &DofState, limits: &AccelerationLimits) -> Option<(f64, f64)> {
    if start.acceleration > limits.max {
        Some((
            -limits.jerk,
            (start.acceleration - limits.max) / limits.jerk,
        ))
    } else if start.acceleration < limits.min {
        Some((limits.jerk, (limits.min - start.acceleration) / limits.jerk))
    } else {
        None
    }
}

/// The three phases of one shape: `(jerk, duration)` each.
type Phases = [(f64, f64); 3];

/// The time-optimal profile from `start` to the target velocity and acceleration.
/// `target_acceleration` must lie within the limits (checked by the caller).
pub fn step_time_optimal(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
) -> Option<Profile> {
    let mut profile = Profile::new(*start, &[]);
    time_optimal_into(
        start,
        target_velocity,
        target_acceleration,
        limits,
        &mut profile,
    )
    .then_some(profile)
}

/// [`step_time_optimal`] written into `profile` in place; false if no shape fits.
pub fn time_optimal_into(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
    profile: &mut Profile,
) -> bool {
    profile.reset(*start);
    time_optimal_phases(start, target_velocity, target_acceleration, limits)
        .map(|phases| push_all(profile, &phases))
        .is_some()
}

/// The phases of a velocity-interface profile, as `(jerk, duration)`: the brake (if any) and
/// the three of its shape. The position interface builds its profiles from these without a
/// [`Profile`] of their own, many times a plan: a plain copyable value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityPhases {
    brake: Option<(f64, f64)>,
    shape: Phases,
}

impl VelocityPhases {
    /// The brake back inside the acceleration limits, if the start needed one.
    pub fn brake(&self) -> Option<(f64, f64)> {
        self.brake
    }

    /// The three phases of the shape after the brake (some may last zero).
    pub fn shape(&self) -> [(f64, f64); 3] {
        self.shape
    }

    /// The total duration.
    pub fn duration(&self) -> f64 {
        let brake = self.brake.map_or(0.0, |(_, duration)| duration);
        self.shape.iter().fold(brake, |sum, phase| sum + phase.1)
    }
}

/// Appends `phases` to `sink` (a profile, or only its end).
pub fn push_all<S: PhaseSink>(sink: &mut S, phases: &VelocityPhases) {
    if let Some((jerk, duration)) = phases.brake {
        sink.push(jerk, duration);
    }
    for &(jerk, duration) in &phases.shape {
        sink.push(jerk, duration);
    }
}

/// The phases of [`step_time_optimal`]; `None` if no shape fits.
pub fn time_optimal_phases(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
) -> Option<VelocityPhases> {
    let (brake, inside) = braked(start, limits);
    let dv = target_velocity - inside.velocity;
    let shape = fastest_shape(inside.acceleration, target_acceleration, dv, limits)?;
    Some(VelocityPhases { brake, shape })
}

/// The time-optimal shape from acceleration `a0` to `af` with velocity change `dv`. The
/// direction follows from comparing `dv` with the velocity change of the direct ramp from `a0`
/// to `af`: more needs the acceleration raised first (`+J`, then `-J`), less lowered first;
/// the peak is where the two ramps meet, or the limit with a plateau. Where rounding leaves
/// that shape invalid (a ramp of length -1e-16, a peak a hair past a limit), every shape is
/// tried ([`fastest_shape_of_all`]); on a million random problems both give the same duration
/// (`the_direct_shape_is_the_fastest_of_all`).
fn fastest_shape(a0: f64, af: f64, dv: f64, limits: &AccelerationLimits) -> Option<Phases> {
    let j = limits.jerk;
    let ramp = (a0 + af) * (af - a0).abs() / (2.0 * j);
    let first_jerk = if dv >= ramp { j } else { -j };
    let square = first_jerk * dv + 0.5 * (a0 * a0 + af * af);
    let root = first_jerk.signum() * square.max(0.0).sqrt();
    // The nearer root works where the ramps barely part (on the direct ramp itself, one of
    // them has no length); else the farther one, at a limit with a plateau if it lies beyond.
    let with_peak = |peak: f64| shape(a0, af, dv, peak, first_jerk, -first_jerk, None, limits);
    with_peak(-root)
        .or_else(|| with_peak(root.clamp(limits.min, limits.max)))
        .or_else(|| fastest_shape_of_all(a0, af, dv, limits))
}

/// The fastest valid shape of all: both first jerks, each with the two peaks where its ramps
/// meet and the plateau at the limit it heads for.
fn fastest_shape_of_all(a0: f64, af: f64, dv: f64, limits: &AccelerationLimits) -> Option<Phases> {
    let j = limits.jerk;
    let mut best: Option<(f64, Phases)> = None;
    let mut consider = |phases: Option<Phases>| {
        if let Some(phases) = phases {
            let duration: f64 = phases.iter().map(|p| p.1).sum();
            if best.is_none_or(|(d, _)| duration < d) {
                best = Some((duration, phases));
            }
        }
    };
    for first_jerk in [j, -j] {
        // No plateau: (a_p^2 - a0^2)/(2 j1) + (af^2 - a_p^2)/(2 j3) = dv with j3 = -j1, so
        // a_p^2 = j1 dv + (a0^2 + af^2)/2. Or a plateau at the limit the first jerk heads for.
        let square = first_jerk * dv + 0.5 * (a0 * a0 + af * af);
        let root = (square >= -1e-12).then(|| square.max(0.0).sqrt());
        let limit = if first_jerk > 0.0 {
            limits.max
        } else {
            limits.min
        };
        let peaks = [root, root.map(|r| -r), Some(limit)];
        for peak in peaks.into_iter().flatten() {
            consider(shape(
                a0,
                af,
                dv,
                peak,
                first_jerk,
                -first_jerk,
                None,
                limits,
            ));
        }
    }
    best.map(|(_, phases)| phases)
}

/// A profile from `start` to the target that lasts exactly `duration` (which must be at least
/// the time-optimal one), or `None` if no three-phase shape fits.
pub fn step_with_duration(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
    duration: f64,
) -> Option<Profile> {
    let mut profile = Profile::new(*start, &[]);
    with_duration_into(
        start,
        target_velocity,
        target_acceleration,
        limits,
        duration,
        &mut profile,
    )
    .then_some(profile)
}

/// [`step_with_duration`] written into `profile` in place; false if no shape fits.
pub fn with_duration_into(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
    duration: f64,
    profile: &mut Profile,
) -> bool {
    profile.reset(*start);
    with_duration_phases(
        start,
        target_velocity,
        target_acceleration,
        limits,
        duration,
    )
    .map(|phases| push_all(profile, &phases))
    .is_some()
}

/// The phases of [`step_with_duration`]; `None` if no shape fits.
pub fn with_duration_phases(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
    duration: f64,
) -> Option<VelocityPhases> {
    let (brake, inside) = braked(start, limits);
    let remaining = duration - brake.map_or(0.0, |(_, t)| t);
    let (v0, a0) = (inside.velocity, inside.acceleration);
    let dv = target_velocity - v0;
    let af = target_acceleration;
    let j = limits.jerk;
    for (j1, j3) in [(j, -j), (-j, j), (j, j), (-j, -j)] {
        // With t1 = (a_p - a0)/j1, t3 = (af - a_p)/j3 and t2 = T - t1 - t3, the velocity change
        // is quadratic in a_p: A a_p^2 + B a_p + C = 0.
        let a = 0.5 * (1.0 / j3 - 1.0 / j1);
        let b = remaining + a0 / j1 - af / j3;
        let c = af * af / (2.0 * j3) - a0 * a0 / (2.0 * j1) - dv;
        for peak in quadratic_roots(a, b, c).into_iter().flatten() {
            if let Some(shape) = shape(a0, af, dv, peak, j1, j3, Some(remaining), limits) {
                return Some(VelocityPhases { brake, shape });
            }
        }
    }
    None
}

/// Durations at which the set of durations this DoF can meet (with [`step_with_duration`])
/// may begin or end: the time-optimal one, and for each shape the durations where a phase
/// vanishes, the plateau reaches a limit, or the two plateau levels merge.
///
/// A DoF cannot always meet every duration above its minimum: with a large acceleration and a
/// small velocity change, the fast profiles stop working well before the slow ones (a long
/// plateau at the opposite limit) begin. Synchronisation picks the earliest duration every DoF
/// can meet, which is either the slowest minimum or one of these.
pub fn duration_candidates(
    start: &DofState,
    target_velocity: f64,
    target_acceleration: f64,
    limits: &AccelerationLimits,
) -> ArrayVec<f64, 48> {
    let (brake, inside) = braked(start, limits);
    let offset = brake.map_or(0.0, |(_, t)| t);
    let (v0, a0) = (inside.velocity, inside.acceleration);
    let dv = target_velocity - v0;
    let af = target_acceleration;
    let j = limits.jerk;
    let mut candidates = ArrayVec::new();
    let mut add = |duration: f64| {
        if duration.is_finite() && duration >= 0.0 {
            let _ = candidates.try_push(duration + offset);
        }
    };
    for (j1, j3) in [(j, -j), (-j, j), (j, j), (-j, -j)] {
        // The plateau at a limit, or at the current or the target acceleration (a phase of
        // zero length): its length follows from the velocity change.
        for peak in [limits.max, limits.min, a0, af] {
            let t1 = (peak - a0) / j1;
            let t3 = (af - peak) / j3;
            let ramps = (peak * peak - a0 * a0) / (2.0 * j1) + (af * af - peak * peak) / (2.0 * j3);
            if peak.abs() > 1e-300 {
                add(t1 + t3 + (dv - ramps) / peak);
            }
        }
        // The two roots of the plateau's quadratic merge where B^2 = 4 A C, B = T + a0/j1 - af/j3.
        let a = 0.5 * (1.0 / j3 - 1.0 / j1);
        let c = af * af / (2.0 * j3) - a0 * a0 / (2.0 * j1) - dv;
        if a * c >= 0.0 {
            let root = 2.0 * (a * c).sqrt();
            for b in [root, -root] {
                add(b - a0 / j1 + af / j3);
            }
        }
    }
    candidates
}

/// The brake phase (if any) and the state after it, its acceleration exactly at the limit.
fn braked(start: &DofState, limits: &AccelerationLimits) -> (Option<(f64, f64)>, DofState) {
    let brake = brake(start, limits);
    let mut inside = brake.map_or(*start, |(jerk, duration)| start.after(jerk, duration));
    inside.acceleration = inside.acceleration.clamp(limits.min, limits.max);
    (brake, inside)
}

/// The phases of the shape with jerks `j1`, `j3` and plateau `peak`, if they are valid: no
/// negative duration, the plateau inside the limits, and (for a free duration) the velocity
/// change met by the plateau's length.
#[allow(clippy::too_many_arguments)]
fn shape(
    a0: f64,
    af: f64,
    dv: f64,
    peak: f64,
    j1: f64,
    j3: f64,
    duration: Option<f64>,
    limits: &AccelerationLimits,
) -> Option<Phases> {
    if !peak.is_finite() || peak > limits.max + 1e-12 || peak < limits.min - 1e-12 {
        return None;
    }
    let peak = peak.clamp(limits.min, limits.max);
    let t1 = (peak - a0) / j1;
    let t3 = (af - peak) / j3;
    let ramps = (peak * peak - a0 * a0) / (2.0 * j1) + (af * af - peak * peak) / (2.0 * j3);
    let t2 = match duration {
        Some(total) => total - t1 - t3,
        None if peak.abs() > 1e-300 => (dv - ramps) / peak,
        None if (dv - ramps).abs() < 1e-12 => 0.0,
        None => return None,
    };
    if t1 < -TIME_EPSILON || t2 < -TIME_EPSILON || t3 < -TIME_EPSILON {
        return None;
    }
    Some([(j1, t1.max(0.0)), (0.0, t2.max(0.0)), (j3, t3.max(0.0))])
}

/// Real roots of `a x^2 + b x + c` (the linear root when `a` is zero), in a stable form.
fn quadratic_roots(a: f64, b: f64, c: f64) -> [Option<f64>; 2] {
    if a.abs() < 1e-300 {
        return [(b.abs() > 1e-300).then(|| -c / b), None];
    }
    let discriminant = b * b - 4.0 * a * c;
    if discriminant < 0.0 {
        // A double root lost to rounding still counts.
        if discriminant > -1e-12 * b * b {
            return [Some(-b / (2.0 * a)), None];
        }
        return [None, None];
    }
    let q = -0.5 * (b + b.signum() * discriminant.sqrt());
    let first = q / a;
    let second = if q.abs() > 1e-300 { c / q } else { first };
    [Some(first), Some(second)]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct shape against every shape, on random accelerations, velocity changes and
    /// limits (seeded): the same validity and the same duration.
    #[test]
    fn the_direct_shape_is_the_fastest_of_all() {
        use rand::{RngExt, SeedableRng, rngs::SmallRng};
        let mut rng = SmallRng::seed_from_u64(0x2545_f491_4f6c_dd1d);
        let mut uniform = |lo: f64, hi: f64| rng.random_range(lo..hi);
        let duration = |phases: &Phases| phases.iter().map(|p| p.1).sum::<f64>();
        let mut plateaus = 0;
        for case in 0..1_000_000 {
            let limits = AccelerationLimits {
                max: uniform(0.1, 5.0),
                min: -uniform(0.1, 5.0),
                jerk: uniform(0.1, 20.0),
            };
            // Some accelerations exactly at a limit or zero, some velocity changes zero.
            let pick = |x: f64, u: f64| match (u * 8.0) as u32 {
                0 => limits.max,
                1 => limits.min,
                2 => 0.0,
                _ => x,
            };
            let a0 = pick(uniform(limits.min, limits.max), uniform(0.0, 1.0));
            let af = pick(uniform(limits.min, limits.max), uniform(0.0, 1.0));
            let dv = if uniform(0.0, 1.0) < 0.05 {
                0.0
            } else {
                uniform(-6.0, 6.0)
            };
            let direct = fastest_shape(a0, af, dv, &limits);
            let all = fastest_shape_of_all(a0, af, dv, &limits);
            match (direct, all) {
                (Some(direct), Some(all)) => {
                    let (d, a) = (duration(&direct), duration(&all));
                    assert!(
                        (d - a).abs() <= 1e-12 * a.max(1.0),
                        "case {case}: {d} against {a} for a0 {a0}, af {af}, dv {dv}, {limits:?}"
                    );
                    plateaus += (direct[1].1 > 0.0) as u32;
                }
                (None, None) => {}
                other => panic!("case {case}: {other:?} for a0 {a0}, af {af}, dv {dv}, {limits:?}"),
            }
        }
        assert!(plateaus > 100_000, "only {plateaus} shapes with a plateau");
    }
}
