//! The position interface (work in progress) on random problems: every start that needs no
//! brake is planned; every plan starts exactly at the current state, ends at the target, keeps
//! the jerk bound at every phase, and keeps the velocity and acceleration limits from the first
//! moment the state is inside them (checked at phase boundaries and at the zero crossings of
//! the acceleration, where the velocity has its extrema).

mod common;
use common::runner;

use proptest::prelude::*;
use selfcal::planner::position::{PositionLimits, step_time_optimal};
use selfcal::planner::{AccelerationLimits, DofState, Profile};

/// Starts up to 1.3 times their limits (some need a brake), targets within 0.7 of them and
/// reachable within them (the velocity before the target, with the acceleration jerked back
/// from zero, inside the limits too: else no motion could arrive there without leaving them).
fn problem() -> impl Strategy<Value = (DofState, DofState, PositionLimits)> {
    (
        (0.2..4.0f64, 0.2..4.0f64, 0.5..20.0f64, 0.1..1.0f64),
        (-3.0..3.0f64, -1.3..1.3f64, -1.3..1.3f64),
        (-3.0..3.0f64, -0.7..0.7f64, -0.7..0.7f64),
    )
        .prop_map(
            |((v_max, a_max, jerk, asymmetry), (p0, v0, a0), (pf, vf, af))| {
                let limits = PositionLimits {
                    max_velocity: v_max,
                    min_velocity: -v_max * (0.5 + asymmetry),
                    acceleration: AccelerationLimits {
                        max: a_max,
                        min: -a_max * (0.5 + asymmetry),
                        jerk,
                    },
                };
                let target_velocity = if vf >= 0.0 {
                    vf * v_max
                } else {
                    -vf * limits.min_velocity
                };
                let target_acceleration = if af >= 0.0 {
                    af * a_max
                } else {
                    -af * limits.acceleration.min
                };
                let start_velocity = if v0 >= 0.0 {
                    v0 * v_max
                } else {
                    -v0 * limits.min_velocity
                };
                let start_acceleration = if a0 >= 0.0 {
                    a0 * a_max
                } else {
                    -a0 * limits.acceleration.min
                };
                (
                    DofState::new(p0, start_velocity, start_acceleration),
                    DofState::new(pf, target_velocity, target_acceleration),
                    limits,
                )
            },
        )
        .prop_filter(
            "a target no motion can reach within the limits",
            |(_, target, limits)| {
                let jerk = limits.acceleration.jerk;
                let arrive = target.velocity
                    - target.acceleration * target.acceleration.abs() / (2.0 * jerk);
                arrive <= limits.max_velocity && arrive >= limits.min_velocity
            },
        )
}

fn coast(state: &DofState, jerk: f64) -> f64 {
    state.velocity + state.acceleration * state.acceleration.abs() / (2.0 * jerk)
}

/// Within the limits: velocity and acceleration.
fn within(state: &DofState, limits: &PositionLimits) -> bool {
    let v_tolerance = 1e-9 * limits.max_velocity;
    let a = &limits.acceleration;
    state.velocity <= limits.max_velocity + v_tolerance
        && state.velocity >= limits.min_velocity - v_tolerance
        && state.acceleration <= a.max + 1e-12
        && state.acceleration >= a.min - 1e-12
}

/// Inside for good: within the limits, and so is the velocity reached by jerking the
/// acceleration to zero (a start that is not needs a brake).
fn inside(state: &DofState, limits: &PositionLimits) -> bool {
    let v_tolerance = 1e-9 * limits.max_velocity;
    let c = coast(state, limits.acceleration.jerk);
    within(state, limits)
        && c <= limits.max_velocity + v_tolerance
        && c >= limits.min_velocity - v_tolerance
}

fn check(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    profile: &Profile,
) -> Result<(), TestCaseError> {
    prop_assert_eq!(profile.start(), *start);
    let end = profile.end();
    prop_assert!(
        (end.position - target.position).abs() < 1e-8,
        "ends at p {}",
        end.position
    );
    prop_assert!(
        (end.velocity - target.velocity).abs() < 1e-8,
        "ends at v {}",
        end.velocity
    );
    prop_assert!(
        (end.acceleration - target.acceleration).abs() < 1e-10,
        "ends at a {}",
        end.acceleration
    );
    let mut entered = inside(start, limits);
    for phase in profile.phases() {
        prop_assert!(
            phase.jerk.abs() <= limits.acceleration.jerk * (1.0 + 1e-12),
            "jerk {}",
            phase.jerk
        );
        entered = entered || inside(&phase.start, limits);
        if entered {
            prop_assert!(
                within(&phase.start, limits),
                "left the limits at {:?}",
                phase.start
            );
            if phase.jerk != 0.0 {
                let zero = -phase.start.acceleration / phase.jerk;
                if zero > 0.0 && zero < phase.duration {
                    let extremum = phase.start.after(phase.jerk, zero);
                    prop_assert!(within(&extremum, limits), "left the limits at {extremum:?}");
                }
            }
        }
    }
    prop_assert!(
        entered || within(&end, limits),
        "never got inside the limits"
    );
    Ok(())
}

#[test]
fn time_optimal_position_profiles_on_100k_problems() {
    let tally = std::cell::Cell::new((0u32, 0u32));
    runner(100_000, 71)
        .run(&problem(), |(start, target, limits)| {
            let (braking, unsolved) = tally.get();
            let needs_brake = !inside(&start, &limits);
            let Some(profile) = step_time_optimal(&start, &target, &limits) else {
                prop_assert!(
                    needs_brake,
                    "no profile for {start:?} -> {target:?}, {limits:?}"
                );
                tally.set((braking + 1, unsolved + 1));
                return Ok(());
            };
            tally.set((braking + needs_brake as u32, unsolved));
            check(&start, &target, &limits, &profile)
        })
        .unwrap();
    let (braking, unsolved) = tally.get();
    println!("{braking} of 100000 starts needed a brake; {unsolved} of those unsolved");
    assert!(
        braking > 10_000,
        "only {braking} braking starts: the test is weak"
    );
    assert!(
        unsolved * 500 <= braking,
        "{unsolved} of {braking} braking starts unsolved"
    );
}
