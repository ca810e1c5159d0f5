//! Our own jerk-limited, time-optimal, multi-DoF online trajectory generator: the role Ruckig
//! plays in other robot stacks.
//!
//! The planner knows nothing of robots: a DoF is a number with limits. `control` uses it for
//! joint-space and task-space motions. Everything is fixed-size (`N` is a const generic, a
//! profile has at most twelve phases), so planning and sampling allocate nothing and are
//! deterministic; bad input is an error value, never a panic.
//!
//! - [`profile`]: a DoF's trajectory as constant-jerk phases, sampled exactly at any time.
//! - [`velocity`]: the velocity interface of one DoF (reach a velocity and acceleration).
//! - [`position`]: the position interface of one DoF (reach a full state), in files by step
//!   (brake, time-optimal, prescribed duration, searched families), with the closed forms of
//!   its families in `peak` and their polynomials' roots in `roots`.
//! - `phase`: phase synchronisation (a straight line through the DoFs' space).
//!
//! Online use: plan once, sample at any time with [`Trajectory::at`] (every cycle, without
//! re-planning), and re-plan from the sampled state whenever the target changes.
//!
//! Limits hold to [`LIMIT_TOLERANCE`] (rounding) from the first moment a state is inside them.
//! Durations are meant to equal Ruckig's to rounding and no valid problem to be left unsolved;
//! `tests/planner_vs_ruckig.rs` checks both against the official library, and
//! `docs/PERFORMANCE.md` holds the speed figures. The position interface's slowest plans are
//! those where a DoF cannot meet the slowest minimum (a blocked interval), which Ruckig knows
//! from its profiles and we learn by a failing search.
//!
//! Time synchronisation of the position interface needs the slowest DoF's time-optimal
//! profile only: every other DoF that has a profile of that duration is proved no slower by
//! it. So the DoFs are searched (every candidate, [`position::candidates_into`]) in the order
//! of a cheap lower bound of their durations ([`position::duration_bound`]), while a bound
//! exceeds the slowest minimum found; each other DoF gets a prescribed-duration profile from
//! the closed forms alone ([`position::Families::ClosedForm`]). A DoF without one is
//! searched: slower, it becomes the reference and the round starts again; not slower (a
//! blocked interval, or a profile only the searched families have), the plan goes on with
//! every DoF's candidates and every family, as it did before.

mod limits;
mod peak;
mod phase;
pub mod position;
pub mod profile;
mod roots;
pub mod velocity;

pub use profile::{DofState, Profile};
pub use velocity::AccelerationLimits;

/// How far past a velocity or acceleration limit a plan may go: rounding, nothing more. Absolute
/// for limits up to 1, relative to the limit above.
pub const LIMIT_TOLERANCE: f64 = 1e-12;

/// [`LIMIT_TOLERANCE`] for a limit of magnitude `limit`.
pub(crate) fn limit_tolerance(limit: f64) -> f64 {
    LIMIT_TOLERANCE * limit.abs().max(1.0)
}

/// How the DoFs of one motion share their timing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Synchronization {
    /// Every DoF ends at the same time, the earliest at which all can.
    Time,
    /// Each DoF ends as early as it can.
    None,
    /// Time synchronisation with every DoF's profile a multiple of the limiting one's (a
    /// straight line through the DoFs' space) when the motions are proportional and the
    /// scaled profiles keep their limits; else time synchronisation.
    Phase,
}

/// A velocity-interface motion of `N` DoFs.
#[derive(Clone, Debug, PartialEq)]
pub struct VelocityInput<const N: usize> {
    pub current: [DofState; N],
    pub target_velocity: [f64; N],
    pub target_acceleration: [f64; N],
    pub limits: [AccelerationLimits; N],
    pub synchronization: Synchronization,
    /// With time synchronisation: round the duration up to a multiple of this cycle time [s],
    /// so the motion ends exactly on a control cycle, still reaching the targets exactly.
    pub cycle_time: Option<f64>,
}

/// Why a motion could not be planned. Set-up errors name the DoF, the quantity and the value.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("DoF {dof}: {quantity} is not a finite number")]
    NonFinite { dof: usize, quantity: &'static str },
    #[error("DoF {dof}: {quantity} is {value}, it must be {requirement}")]
    InvalidLimit {
        dof: usize,
        quantity: &'static str,
        value: f64,
        requirement: &'static str,
    },
    #[error("DoF {dof}: the target acceleration {value} lies outside the limits [{min}, {max}]")]
    TargetOutsideLimits {
        dof: usize,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error(
        "DoF {dof}: the target velocity {velocity}, or the velocity {arriving} it is reached from \
         when the target acceleration is jerked up from zero, lies outside the velocity limits \
         [{min}, {max}]; lower the target velocity or acceleration"
    )]
    TargetVelocityOutsideLimits {
        dof: usize,
        velocity: f64,
        arriving: f64,
        min: f64,
        max: f64,
    },
    #[error(
        "DoF {dof}: no profile reaches the target in {duration} s (a planner bug: report the input)"
    )]
    NoProfile { dof: usize, duration: f64 },
}

/// A planned motion: one profile per DoF, sampled at any time.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory<const N: usize> {
    pub profiles: [Profile; N],
    /// When the last DoF reaches its target [s].
    pub duration: f64,
}

impl<const N: usize> Trajectory<N> {
    /// A trajectory to plan into: every DoF at rest at zero, no duration.
    fn empty() -> Self {
        Self {
            profiles: std::array::from_fn(|_| Profile::new(DofState::default(), &[])),
            duration: 0.0,
        }
    }

    /// State and jerk of every DoF at time `t` from the start.
    pub fn at(&self, t: f64) -> [(DofState, f64); N] {
        std::array::from_fn(|i| self.profiles[i].at(t))
    }
}

fn check_input<const N: usize>(input: &VelocityInput<N>) -> Result<(), PlanError> {
    if let Some(cycle) = input.cycle_time
        && !(cycle.is_finite() && cycle > 0.0)
    {
        return Err(PlanError::InvalidLimit {
            dof: 0,
            quantity: "cycle time",
            value: cycle,
            requirement: "positive and finite",
        });
    }
    for dof in 0..N {
        let state = &input.current[dof];
        let limits = &input.limits[dof];
        let finite = [
            (state.position, "current position"),
            (state.velocity, "current velocity"),
            (state.acceleration, "current acceleration"),
            (input.target_velocity[dof], "target velocity"),
            (input.target_acceleration[dof], "target acceleration"),
            (limits.max, "maximum acceleration"),
            (limits.min, "minimum acceleration"),
            (limits.jerk, "maximum jerk"),
        ];
        if let Some((_, quantity)) = finite.iter().find(|(x, _)| !x.is_finite()) {
            return Err(PlanError::NonFinite { dof, quantity });
        }
        let checks = [
            (
                limits.max,
                "maximum acceleration",
                limits.max > 0.0,
                "positive",
            ),
            (
                limits.min,
                "minimum acceleration",
                limits.min < 0.0,
                "negative",
            ),
            (limits.jerk, "maximum jerk", limits.jerk > 0.0, "positive"),
        ];
        if let Some(&(value, quantity, _, requirement)) = checks.iter().find(|c| !c.2) {
            return Err(PlanError::InvalidLimit {
                dof,
                quantity,
                value,
                requirement,
            });
        }
        let target = input.target_acceleration[dof];
        if target > limits.max || target < limits.min {
            return Err(PlanError::TargetOutsideLimits {
                dof,
                value: target,
                min: limits.min,
                max: limits.max,
            });
        }
    }
    Ok(())
}

/// Writes a profile of exactly `duration` for every DoF into `profiles`; false if one cannot.
/// A DoF whose minimum is `duration` gets its time-optimal profile: at its own minimum the
/// plateau's quadratic has a double root, which rounding can push out of reach.
fn synchronise<const N: usize>(
    input: &VelocityInput<N>,
    minimum: &[f64; N],
    duration: f64,
    profiles: &mut [Profile; N],
) -> bool {
    profiles.iter_mut().enumerate().all(|(dof, profile)| {
        let (start, velocity, acceleration, limits) = (
            &input.current[dof],
            input.target_velocity[dof],
            input.target_acceleration[dof],
            &input.limits[dof],
        );
        if (minimum[dof] - duration).abs() <= 1e-12 * duration.max(1.0) {
            velocity::time_optimal_into(start, velocity, acceleration, limits, profile)
        } else {
            velocity::with_duration_into(start, velocity, acceleration, limits, duration, profile)
        }
    })
}

/// Plans a velocity-interface motion: each DoF reaches its target velocity and acceleration,
/// time-optimally (unsynchronised) or all at the earliest common time.
pub fn plan_velocity<const N: usize>(input: &VelocityInput<N>) -> Result<Trajectory<N>, PlanError> {
    let mut trajectory = Trajectory::empty();
    plan_velocity_into(input, &mut trajectory)?;
    Ok(trajectory)
}

/// [`plan_velocity`] into a trajectory the caller owns, in place: the form for the control
/// cycle, where a trajectory of `N` profiles is too large to move around on every plan.
pub fn plan_velocity_into<const N: usize>(
    input: &VelocityInput<N>,
    trajectory: &mut Trajectory<N>,
) -> Result<(), PlanError> {
    check_input(input)?;
    let mut minimum = [0.0; N];
    for (dof, profile) in trajectory.profiles.iter_mut().enumerate() {
        let found = velocity::time_optimal_into(
            &input.current[dof],
            input.target_velocity[dof],
            input.target_acceleration[dof],
            &input.limits[dof],
            profile,
        );
        if !found {
            return Err(PlanError::NoProfile {
                dof,
                duration: f64::NAN,
            });
        }
        minimum[dof] = profile.duration();
    }
    let slowest_minimum = minimum.iter().copied().fold(0.0, f64::max);
    trajectory.duration = slowest_minimum;
    if input.synchronization == Synchronization::None {
        return Ok(());
    }
    // Time sync: the slowest minimum (rounded up to the cycle), unless a DoF cannot meet it
    // (a blocked interval); then the earliest later duration where some DoF's feasible set
    // begins (rounded up likewise) and all can meet it.
    let round = |duration: f64| match input.cycle_time {
        // A duration within rounding of a multiple is that multiple.
        Some(cycle) => (duration / cycle - 1e-9).ceil().max(0.0) * cycle,
        None => duration,
    };
    let first = round(slowest_minimum);
    if synchronise(input, &minimum, first, &mut trajectory.profiles) {
        trajectory.duration = first;
        phase_synchronise_velocity(input, &minimum, trajectory);
        return Ok(());
    }
    let mut candidates: arrayvec::ArrayVec<f64, { 48 * 8 }> = arrayvec::ArrayVec::new();
    for dof in 0..N {
        let dof_candidates = velocity::duration_candidates(
            &input.current[dof],
            input.target_velocity[dof],
            input.target_acceleration[dof],
            &input.limits[dof],
        );
        for candidate in dof_candidates {
            let candidate = round(candidate);
            if candidate > first {
                let _ = candidates.try_push(candidate);
            }
        }
    }
    candidates.sort_unstable_by(f64::total_cmp);
    for &candidate in &candidates {
        // A candidate is the exact edge of a feasible set, where rounding can put the
        // prescribed-duration profile a hair outside: the next few representable durations
        // (a relative 1e-15, far inside any tolerance on the duration) are tried too.
        for duration in edge_and_next(candidate) {
            if synchronise(input, &minimum, duration, &mut trajectory.profiles) {
                trajectory.duration = duration;
                phase_synchronise_velocity(input, &minimum, trajectory);
                return Ok(());
            }
        }
    }
    Err(PlanError::NoProfile {
        dof: 0,
        duration: slowest_minimum,
    })
}

/// The DoF with the longest minimum duration: the one phase synchronisation scales.
fn limiting<const N: usize>(minimum: &[f64; N]) -> usize {
    (0..N)
        .max_by(|&a, &b| minimum[a].total_cmp(&minimum[b]))
        .unwrap_or(0)
}

/// With [`Synchronization::Phase`], the time-synchronised velocity motion as a straight line
/// when it can be one.
fn phase_synchronise_velocity<const N: usize>(
    input: &VelocityInput<N>,
    minimum: &[f64; N],
    trajectory: &mut Trajectory<N>,
) {
    if input.synchronization != Synchronization::Phase {
        return;
    }
    let motions = std::array::from_fn(|dof| {
        let start = &input.current[dof];
        [
            0.0,
            start.velocity,
            start.acceleration,
            input.target_velocity[dof],
            input.target_acceleration[dof],
        ]
    });
    let bounds = input.limits.map(|acceleration| phase::Bounds {
        max_velocity: f64::INFINITY,
        min_velocity: f64::NEG_INFINITY,
        acceleration,
    });
    phase::synchronise(
        limiting(minimum),
        &motions,
        &input.current,
        &bounds,
        &mut trajectory.profiles,
    );
}

/// A position-interface motion of `N` DoFs (see [`position`]).
#[derive(Clone, Debug, PartialEq)]
pub struct PositionInput<const N: usize> {
    pub current: [DofState; N],
    pub target: [DofState; N],
    pub limits: [position::PositionLimits; N],
    pub synchronization: Synchronization,
}

/// A candidate duration and the next ones a few ulps above it.
fn edge_and_next(duration: f64) -> [f64; 3] {
    [
        duration,
        duration * (1.0 + 4.0 * f64::EPSILON),
        duration * (1.0 + 64.0 * f64::EPSILON),
    ]
}

/// Every candidate of `dof` into `candidates`, its fastest into `profile`; the fastest's
/// duration.
fn fastest_candidate<const N: usize>(
    input: &PositionInput<N>,
    dof: usize,
    candidates: &mut arrayvec::ArrayVec<Profile, { position::MAX_CANDIDATES }>,
    profile: &mut Profile,
) -> Result<f64, PlanError> {
    position::candidates_into(
        &input.current[dof],
        &input.target[dof],
        &input.limits[dof],
        candidates,
    );
    let fastest = candidates
        .iter()
        .min_by(|a, b| a.duration().total_cmp(&b.duration()))
        .ok_or(PlanError::NoProfile {
            dof,
            duration: f64::NAN,
        })?;
    profile.clone_from(fastest);
    Ok(fastest.duration())
}

/// The DoF's candidate that lasts `duration` (to the rounding), if one does.
fn own_candidate(candidates: &[Profile], duration: f64) -> Option<&Profile> {
    candidates
        .iter()
        .find(|c| (c.duration() - duration).abs() <= 1e-12 * duration.max(1.0))
}

/// Relative resolution of the search for the end of a blocked interval.
const BLOCKED_RESOLUTION: f64 = 1e-13;

/// Plans a position-interface motion: each DoF time-optimally, then, with
/// time synchronisation, every DoF at the earliest duration all can meet. A DoF that cannot
/// meet the slowest minimum (a blocked interval) moves the common duration to where some DoF's
/// feasible durations begin again: one of its candidates' durations, or else the edge found by
/// a geometric scan and bisection.
pub fn plan_position<const N: usize>(input: &PositionInput<N>) -> Result<Trajectory<N>, PlanError> {
    let mut trajectory = Trajectory::empty();
    plan_position_into(input, &mut trajectory)?;
    Ok(trajectory)
}

/// [`plan_position`] into a trajectory the caller owns, in place (as [`plan_velocity_into`]).
/// On an error the trajectory holds no plan.
pub fn plan_position_into<const N: usize>(
    input: &PositionInput<N>,
    trajectory: &mut Trajectory<N>,
) -> Result<(), PlanError> {
    let reference = plan_position_timed(input, trajectory)?;
    if input.synchronization == Synchronization::Phase {
        let motions = std::array::from_fn(|dof| {
            let (start, target) = (&input.current[dof], &input.target[dof]);
            [
                target.position - start.position,
                start.velocity,
                start.acceleration,
                target.velocity,
                target.acceleration,
            ]
        });
        let bounds = input.limits.map(|limits| phase::Bounds {
            max_velocity: limits.max_velocity,
            min_velocity: limits.min_velocity,
            acceleration: limits.acceleration,
        });
        phase::synchronise(
            reference,
            &motions,
            &input.current,
            &bounds,
            &mut trajectory.profiles,
        );
    }
    Ok(())
}

/// [`plan_position_into`] without phase synchronisation (which it treats as time
/// synchronisation); returns a DoF whose minimum duration is the slowest (the reference of
/// phase synchronisation).
fn plan_position_timed<const N: usize>(
    input: &PositionInput<N>,
    trajectory: &mut Trajectory<N>,
) -> Result<usize, PlanError> {
    for dof in 0..N {
        let values = [
            input.current[dof].position,
            input.current[dof].velocity,
            input.current[dof].acceleration,
            input.target[dof].position,
            input.target[dof].velocity,
            input.target[dof].acceleration,
            input.limits[dof].max_velocity,
            input.limits[dof].min_velocity,
        ];
        if values.iter().any(|x| !x.is_finite()) {
            return Err(PlanError::NonFinite {
                dof,
                quantity: "state or velocity limit",
            });
        }
        if !(input.limits[dof].max_velocity > 0.0 && input.limits[dof].min_velocity < 0.0) {
            return Err(PlanError::InvalidLimit {
                dof,
                quantity: "velocity limits",
                value: input.limits[dof].max_velocity,
                requirement: "a positive maximum and a negative minimum",
            });
        }
    }
    let velocity_check = VelocityInput {
        current: input.current,
        target_velocity: input.target.map(|t| t.velocity),
        target_acceleration: input.target.map(|t| t.acceleration),
        limits: input.limits.map(|l| l.acceleration),
        synchronization: input.synchronization,
        cycle_time: None,
    };
    check_input(&velocity_check)?;
    for dof in 0..N {
        // The target is reached with its acceleration jerked up from zero at best: the velocity
        // it arrives from must lie within the limits too.
        let (target, limits) = (&input.target[dof], &input.limits[dof]);
        let arriving = target.arrival_velocity(limits.acceleration.jerk);
        let tolerance = limit_tolerance(limits.max_velocity.max(-limits.min_velocity));
        let outside =
            |v: f64| v > limits.max_velocity + tolerance || v < limits.min_velocity - tolerance;
        if outside(target.velocity) || outside(arriving) {
            return Err(PlanError::TargetVelocityOutsideLimits {
                dof,
                velocity: target.velocity,
                arriving,
                min: limits.min_velocity,
                max: limits.max_velocity,
            });
        }
    }
    // Filled in place: N arrays of MAX_CANDIDATES profiles are tens of kilobytes to move (and
    // made empty with `from_fn`: `[const { ArrayVec::new_const() }; N]` zero-fills all of them,
    // a memset of 59 KB a plan, a quarter of the instructions in callgrind).
    let mut candidates: [arrayvec::ArrayVec<Profile, { position::MAX_CANDIDATES }>; N] =
        std::array::from_fn(|_| arrayvec::ArrayVec::new());
    // NaN until the DoF is searched.
    let mut minimum = [f64::NAN; N];
    let profiles = &mut trajectory.profiles;
    if input.synchronization == Synchronization::None {
        for dof in 0..N {
            minimum[dof] = fastest_candidate(input, dof, &mut candidates[dof], &mut profiles[dof])?;
        }
        trajectory.duration = minimum.iter().copied().fold(0.0, f64::max);
        return Ok(limiting(&minimum));
    }
    // Time sync needs only the slowest DoF's time-optimal profile: a profile of its duration
    // for each of the others proves theirs no longer. So the DoFs are searched in turn, from
    // the largest lower bound of the duration down, as long as a bound exceeds the slowest
    // minimum so far; the rest get prescribed-duration profiles from the closed forms. A DoF
    // that has none there is searched: a slower one restarts the round, any other (a blocked
    // interval, or one of the searched families) sends the plan to the full search below.
    let mut order: [usize; N] = std::array::from_fn(|dof| dof);
    let bounds: [f64; N] = std::array::from_fn(|dof| {
        position::duration_bound(&input.current[dof], &input.target[dof], &input.limits[dof])
    });
    order.sort_unstable_by(|&a, &b| bounds[b].total_cmp(&bounds[a]));
    let mut slowest = 0.0;
    let mut reference = order[0];
    for &dof in &order {
        if dof == order[0] || bounds[dof] > slowest {
            let duration = fastest_candidate(input, dof, &mut candidates[dof], &mut profiles[dof])?;
            minimum[dof] = duration;
            if duration > slowest {
                (slowest, reference) = (duration, dof);
            }
        }
    }
    // The DoF that refused the slowest minimum, once the round ends without a plan.
    let refused;
    'round: loop {
        for &dof in &order {
            if dof == reference {
                continue;
            }
            if !minimum[dof].is_nan()
                && let Some(own) = own_candidate(&candidates[dof], slowest)
            {
                profiles[dof] = own.clone();
                continue;
            }
            if let Some(profile) = position::step_with_duration_of(
                &input.current[dof],
                &input.target[dof],
                &input.limits[dof],
                slowest,
                position::Families::ClosedForm,
            ) {
                profiles[dof] = profile;
                continue;
            }
            if minimum[dof].is_nan() {
                let duration =
                    fastest_candidate(input, dof, &mut candidates[dof], &mut profiles[dof])?;
                minimum[dof] = duration;
                if duration > slowest {
                    (slowest, reference) = (duration, dof);
                    continue 'round;
                }
            }
            refused = dof;
            break 'round;
        }
        // Every DoF has a profile of the slowest minimum: the reference its fastest, written
        // when it was searched and never since, the others one of that duration.
        trajectory.duration = slowest;
        return Ok(reference);
    }
    for dof in 0..N {
        if minimum[dof].is_nan() {
            minimum[dof] = fastest_candidate(input, dof, &mut candidates[dof], &mut profiles[dof])?;
        }
    }
    let slowest = minimum.iter().copied().fold(0.0, f64::max);
    // A DoF meets a duration with one of its own candidates (exactly at the start of one of its
    // feasible intervals, where the prescribed-duration families can miss by rounding) or with
    // a prescribed-duration profile; a duration all DoFs meet has every profile written (a
    // trial that fails leaves some written, which the next trial overwrites).
    // The DoF that failed last is asked first: a duration inside one DoF's blocked interval is
    // most often inside it for the next trial too, and a failing prescribed-duration search is
    // the costly one (every family tried).
    let failed_last = std::cell::Cell::new(refused);
    let meets = |duration: f64, profiles: &mut [Profile; N]| {
        let first = failed_last.get();
        (first..N).chain(0..first).all(|dof| {
            if let Some(own) = own_candidate(&candidates[dof], duration) {
                profiles[dof] = own.clone();
                return true;
            }
            match position::step_with_duration(
                &input.current[dof],
                &input.target[dof],
                &input.limits[dof],
                duration,
            ) {
                Some(profile) => {
                    profiles[dof] = profile;
                    true
                }
                None => {
                    failed_last.set(dof);
                    false
                }
            }
        })
    };
    if meets(slowest, profiles) {
        trajectory.duration = slowest;
        return Ok(limiting(&minimum));
    }
    // Where some DoF's feasible durations begin again: first the durations of its other
    // candidates, then a geometric scan up to 50 times the slowest minimum, bisected.
    let mut starts: arrayvec::ArrayVec<f64, { position::MAX_CANDIDATES * 8 }> =
        arrayvec::ArrayVec::new();
    for candidate in candidates.iter().flatten() {
        if candidate.duration() > slowest {
            let _ = starts.try_push(candidate.duration());
        }
    }
    starts.sort_unstable_by(f64::total_cmp);
    // A start within the own-candidate tolerance of a duration already tried adds nothing (its
    // DoF's candidate matched there): most are the slowest DoF's own profile, found again by
    // another family, and each failing trial costs a whole prescribed-duration search.
    let mut tried = slowest;
    for &start in &starts {
        if start - tried <= 1e-12 * start.max(1.0) {
            continue;
        }
        tried = start;
        for (retry, duration) in edge_and_next(start).into_iter().enumerate() {
            if meets(duration, profiles) {
                trajectory.duration = duration;
                return Ok(limiting(&minimum));
            }
            // The retries a few ulps up are for a DoF whose feasible durations begin right at
            // `start` (one of its own candidates) and which missed it by rounding; a DoF with
            // no candidate near `start` is inside a blocked interval there and fails them too.
            let failed = failed_last.get();
            let near = |c: &Profile| (c.duration() - start).abs() <= 1e-9 * start.max(1.0);
            if retry == 0 && !candidates[failed].iter().any(near) {
                break;
            }
        }
    }
    let mut failing = slowest;
    let mut step = 1e-6 * slowest.max(1e-3);
    while failing < 50.0 * slowest.max(1e-3) {
        let candidate = failing + step;
        if meets(candidate, profiles) {
            let (mut lo, mut hi) = (failing, candidate);
            while hi - lo > BLOCKED_RESOLUTION * hi {
                let mid = 0.5 * (lo + hi);
                if meets(mid, profiles) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            // The bisection's last trial may have failed: the edge, or else the scan's point
            // again (each DoF's profile of a duration is the same every time it is asked).
            trajectory.duration = if meets(hi, profiles) {
                hi
            } else if meets(candidate, profiles) {
                candidate
            } else {
                break;
            };
            return Ok(limiting(&minimum));
        }
        failing = candidate;
        step *= 1.5;
    }
    Err(PlanError::NoProfile {
        dof: 0,
        duration: slowest,
    })
}
