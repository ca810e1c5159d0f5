//! Our own jerk-limited, time-optimal, multi-DoF online trajectory generator: the role Ruckig
//! plays in other robot stacks.
//!
//! The planner knows nothing of robots: a DoF is a number with limits. `control` uses it for
//! joint-space and task-space motions. Everything is fixed-size (`N` is a const generic, a
//! profile has at most nine phases), so planning and sampling allocate nothing and are
//! deterministic; bad input is an error value, never a panic.
//!
//! - [`profile`]: a DoF's trajectory as constant-jerk phases, sampled exactly at any time.
//! - [`velocity`]: the velocity interface of one DoF (reach a velocity and acceleration).
//! - [`position`]: the position interface of one DoF (reach a full state), in progress.
//!
//! Online use: plan once, sample at any time with [`Trajectory::at`] (every cycle, without
//! re-planning), and re-plan from the sampled state whenever the target changes.
//!
//! Status (issue 3): the velocity interface (time-optimal per DoF, time-synchronised across
//! blocked intervals, durations rounded up to the cycle, the brake for an acceleration outside
//! the limits; durations equal to Ruckig's) is complete. Of the position interface, the
//! time-optimal profile of one DoF is here ([`position`], durations equal to Ruckig's where no
//! brake is needed); its brake, prescribed durations, synchronisation and speed, and phase
//! synchronisation, are still to come.

pub mod position;
pub mod profile;
pub mod velocity;

pub use profile::{DofState, Profile};
pub use velocity::AccelerationLimits;

/// How the DoFs of one motion share their timing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Synchronization {
    /// Every DoF ends at the same time, the earliest at which all can.
    Time,
    /// Each DoF ends as early as it can.
    None,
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
    let mut trajectory = Trajectory {
        profiles: std::array::from_fn(|_| Profile::new(DofState::default(), &[])),
        duration: 0.0,
    };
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
        if synchronise(input, &minimum, candidate, &mut trajectory.profiles) {
            trajectory.duration = candidate;
            return Ok(());
        }
    }
    Err(PlanError::NoProfile {
        dof: 0,
        duration: slowest_minimum,
    })
}
