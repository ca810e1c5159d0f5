//! The velocity interface on random problems: every valid input is planned, the start is exact,
//! the target is reached, and the limits hold from the first moment the state is inside them.

mod common;
use common::runner;

use proptest::prelude::*;
use selfcal::planner::{
    AccelerationLimits, DofState, PlanError, Synchronization, Trajectory, VelocityInput,
    plan_velocity,
};

const N: usize = 7;

fn dof() -> impl Strategy<Value = (DofState, f64, f64, AccelerationLimits)> {
    (
        -2.0..2.0f64,
        -2.0..2.0f64,
        -4.0..4.0f64,
        -2.0..2.0f64,
        0.2..3.0f64,
        0.2..3.0f64,
        0.5..20.0f64,
        0.0..1.0f64,
    )
        .prop_map(|(p, v, a, vf, max, min, jerk, af_fraction)| {
            let limits = AccelerationLimits {
                max,
                min: -min,
                jerk,
            };
            let af = -min + af_fraction * (max + min);
            (DofState::new(p, v, a), vf, af, limits)
        })
}

fn problem(synchronization: Synchronization) -> impl Strategy<Value = VelocityInput<N>> {
    proptest::array::uniform7(dof()).prop_map(move |dofs| VelocityInput {
        current: dofs.map(|d| d.0),
        target_velocity: dofs.map(|d| d.1),
        target_acceleration: dofs.map(|d| d.2),
        limits: dofs.map(|d| d.3),
        synchronization,
        cycle_time: None,
    })
}

fn check(input: &VelocityInput<N>, trajectory: &Trajectory<N>) -> Result<(), TestCaseError> {
    for dof in 0..N {
        let profile = &trajectory.profiles[dof];
        let limits = &input.limits[dof];
        prop_assert_eq!(profile.start(), input.current[dof], "start of DoF {}", dof);
        let end = profile.end();
        prop_assert!(
            (end.velocity - input.target_velocity[dof]).abs() < 1e-8,
            "DoF {dof} ends at v {}",
            end.velocity
        );
        prop_assert!(
            (end.acceleration - input.target_acceleration[dof]).abs() < 1e-10,
            "DoF {dof} ends at a {}",
            end.acceleration
        );
        // Acceleration is piecewise linear: the phase boundaries are its extrema.
        let mut inside = limits.min <= input.current[dof].acceleration
            && input.current[dof].acceleration <= limits.max;
        for phase in profile.phases() {
            prop_assert!(
                phase.jerk.abs() <= limits.jerk * (1.0 + 1e-12),
                "DoF {dof} jerk {}",
                phase.jerk
            );
            let a = phase.start.acceleration;
            if inside {
                prop_assert!(
                    a <= limits.max + 1e-12 && a >= limits.min - 1e-12,
                    "DoF {dof} at a {a}"
                );
            }
            inside = inside || (limits.min - 1e-12 <= a && a <= limits.max + 1e-12);
        }
        prop_assert!(inside, "DoF {dof} never gets back inside its limits");
        prop_assert!(
            end.acceleration <= limits.max + 1e-12 && end.acceleration >= limits.min - 1e-12
        );
        if input.synchronization == Synchronization::Time {
            prop_assert!(
                (profile.duration() - trajectory.duration).abs()
                    <= 1e-9 * trajectory.duration.max(1.0),
                "DoF {dof} lasts {} of {}",
                profile.duration(),
                trajectory.duration
            );
        }
    }
    Ok(())
}

#[test]
fn time_synchronised_velocity_motions_on_100k_problems() {
    time_synchronised(100_000, 31);
}

/// The long run: `cargo test --release --test planner_velocity -- --ignored`.
#[test]
#[ignore = "10,000,000 problems (a few minutes): run by hand"]
fn time_synchronised_velocity_motions_on_10m_problems() {
    time_synchronised(10_000_000, 34);
}

fn time_synchronised(cases: u32, seed: u64) {
    runner(cases, seed)
        .run(&problem(Synchronization::Time), |input| {
            let trajectory = plan_velocity(&input)
                .map_err(|e| TestCaseError::fail(format!("{e} for {input:?}")))?;
            check(&input, &trajectory)
        })
        .unwrap();
}

#[test]
fn unsynchronised_velocity_motions_are_each_as_fast_as_alone() {
    runner(20_000, 32)
        .run(&problem(Synchronization::None), |input| {
            let trajectory =
                plan_velocity(&input).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            check(&input, &trajectory)?;
            let longest = trajectory
                .profiles
                .iter()
                .map(|p| p.duration())
                .fold(0.0, f64::max);
            prop_assert!((longest - trajectory.duration).abs() < 1e-12);
            Ok(())
        })
        .unwrap();
}

/// One DoF from rest to 1 m/s with a_max 1, j 1: ramp up 1 s, plateau 0 s (the triangle just
/// touches the limit), ramp down 1 s.
#[test]
fn the_textbook_case() {
    let limits = AccelerationLimits {
        max: 1.0,
        min: -1.0,
        jerk: 1.0,
    };
    let input = VelocityInput::<1> {
        current: [DofState::default()],
        target_velocity: [1.0],
        target_acceleration: [0.0],
        limits: [limits],
        synchronization: Synchronization::Time,
        cycle_time: None,
    };
    let trajectory = plan_velocity(&input).unwrap();
    assert!(
        (trajectory.duration - 2.0).abs() < 1e-12,
        "{}",
        trajectory.duration
    );
    // Twice the velocity change: a plateau of 1 s at the limit.
    let input = VelocityInput {
        target_velocity: [2.0],
        ..input
    };
    let trajectory = plan_velocity(&input).unwrap();
    assert!(
        (trajectory.duration - 3.0).abs() < 1e-12,
        "{}",
        trajectory.duration
    );
    let (state, jerk) = trajectory.at(1.5)[0];
    assert_eq!(jerk, 0.0);
    assert!((state.acceleration - 1.0).abs() < 1e-12 && (state.velocity - 1.0).abs() < 1e-12);
}

#[test]
fn bad_input_is_an_error_naming_the_dof() {
    let limits = AccelerationLimits {
        max: 1.0,
        min: -1.0,
        jerk: 1.0,
    };
    let good = VelocityInput::<2> {
        current: [DofState::default(); 2],
        target_velocity: [1.0, 0.0],
        target_acceleration: [0.0, 0.0],
        limits: [limits; 2],
        synchronization: Synchronization::Time,
        cycle_time: None,
    };
    assert!(plan_velocity(&good).is_ok());
    let mut nan = good.clone();
    nan.target_velocity[1] = f64::NAN;
    assert_eq!(
        plan_velocity(&nan),
        Err(PlanError::NonFinite {
            dof: 1,
            quantity: "target velocity"
        })
    );
    let mut zero_jerk = good.clone();
    zero_jerk.limits[0].jerk = 0.0;
    assert!(matches!(
        plan_velocity(&zero_jerk),
        Err(PlanError::InvalidLimit {
            dof: 0,
            quantity: "maximum jerk",
            ..
        })
    ));
    let mut outside = good.clone();
    outside.target_acceleration[1] = 2.0;
    let error = plan_velocity(&outside).unwrap_err();
    assert!(matches!(
        error,
        PlanError::TargetOutsideLimits { dof: 1, .. }
    ));
    assert!(error.to_string().contains("DoF 1"), "{error}");
}

/// A DoF with a large acceleration and a small velocity change meets short durations and very
/// long ones, not those in between: synchronising it with a slower DoF must skip that blocked
/// interval (found by the random sweep above; kept as a regression case).
#[test]
fn synchronisation_skips_a_blocked_interval() {
    use selfcal::planner::velocity::step_with_duration;
    let fast = AccelerationLimits {
        max: 2.5137473063165183,
        min: -0.2,
        jerk: 3.1256897966062653,
    };
    let slow = AccelerationLimits {
        max: 0.2,
        min: -0.2,
        jerk: 0.5,
    };
    let input = VelocityInput::<2> {
        current: [
            DofState::new(0.0, 0.0, 2.4935770875324725),
            DofState::default(),
        ],
        target_velocity: [0.0942355642465464, 0.0],
        target_acceleration: [2.4108645760654186, -0.2],
        limits: [fast, slow],
        synchronization: Synchronization::Time,
        cycle_time: None,
    };
    let unsynchronised = plan_velocity(&VelocityInput {
        synchronization: Synchronization::None,
        ..input.clone()
    })
    .unwrap();
    let slowest_minimum = unsynchronised.profiles[1].duration();
    assert!(unsynchronised.profiles[0].duration() < slowest_minimum);
    // DoF 0 cannot last as long as DoF 1 needs.
    assert!(
        step_with_duration(
            &input.current[0],
            0.0942355642465464,
            2.4108645760654186,
            &fast,
            slowest_minimum
        )
        .is_none()
    );
    let trajectory = plan_velocity(&input).unwrap();
    assert!(
        trajectory.duration > slowest_minimum + 1.0,
        "{}",
        trajectory.duration
    );
    for profile in &trajectory.profiles {
        assert!((profile.duration() - trajectory.duration).abs() < 1e-9);
    }
    let end = trajectory.profiles[0].end();
    assert!((end.velocity - 0.0942355642465464).abs() < 1e-8);
    assert!((end.acceleration - 2.4108645760654186).abs() < 1e-10);
    // Just before the chosen duration, DoF 0 still cannot meet it.
    let earlier = trajectory.duration - 1e-3;
    assert!(
        step_with_duration(
            &input.current[0],
            0.0942355642465464,
            2.4108645760654186,
            &fast,
            earlier
        )
        .is_none()
    );
}

/// With a cycle time, the synchronised duration is the first multiple of it at which every DoF
/// can end, and the targets are still met exactly.
#[test]
fn durations_rounded_up_to_the_cycle_still_reach_the_targets() {
    runner(20_000, 33)
        .run(
            &(
                problem(Synchronization::Time),
                prop_oneof![Just(1e-3), Just(4e-3)],
            ),
            |(input, cycle)| {
                let exact =
                    plan_velocity(&input).map_err(|e| TestCaseError::fail(format!("{e}")))?;
                let rounded_input = VelocityInput {
                    cycle_time: Some(cycle),
                    ..input.clone()
                };
                let rounded = plan_velocity(&rounded_input)
                    .map_err(|e| TestCaseError::fail(format!("{e} for {rounded_input:?}")))?;
                check(&rounded_input, &rounded)?;
                let cycles = rounded.duration / cycle;
                prop_assert!(
                    (cycles - cycles.round()).abs() < 1e-6,
                    "{} s is not a multiple of {cycle}",
                    rounded.duration
                );
                prop_assert!(rounded.duration >= exact.duration - 1e-9 * exact.duration.max(1.0));
                // The cycle before is too early: before the exact duration, or blocked for a DoF.
                let earlier = rounded.duration - cycle;
                if earlier > exact.duration + 1e-9 {
                    let blocked = (0..N).any(|dof| {
                        selfcal::planner::velocity::step_with_duration(
                            &input.current[dof],
                            input.target_velocity[dof],
                            input.target_acceleration[dof],
                            &input.limits[dof],
                            earlier,
                        )
                        .is_none()
                    });
                    prop_assert!(blocked, "{earlier} s would have done for {rounded_input:?}");
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn a_bad_cycle_time_is_an_error() {
    let limits = AccelerationLimits {
        max: 1.0,
        min: -1.0,
        jerk: 1.0,
    };
    for cycle in [0.0, -1e-3, f64::NAN] {
        let input = VelocityInput::<1> {
            current: [DofState::default()],
            target_velocity: [1.0],
            target_acceleration: [0.0],
            limits: [limits],
            synchronization: Synchronization::Time,
            cycle_time: Some(cycle),
        };
        assert!(matches!(
            plan_velocity(&input),
            Err(PlanError::InvalidLimit {
                quantity: "cycle time",
                ..
            })
        ));
    }
}

/// Found by the 10,000,000-problem run: the earliest common duration is the exact edge of DoF
/// 2's feasible set, where rounding puts its prescribed-duration profile an ulp outside.
#[test]
fn synchronisation_at_the_exact_edge_of_a_feasible_set() {
    let slow = AccelerationLimits {
        max: 0.2,
        min: -0.2,
        jerk: 0.5,
    };
    let input = VelocityInput::<4> {
        current: [
            DofState::new(0.0, 0.0, -3.7314452583620685),
            DofState::default(),
            DofState::new(0.0, 0.5403699953615473, -3.2278410968150877),
            DofState::default(),
        ],
        target_velocity: [0.0, 0.0, -1.0060356785885947, 0.0],
        target_acceleration: [-0.2, -0.2, -1.9394292229923793, -0.2],
        limits: [
            AccelerationLimits {
                max: 0.2,
                min: -0.2,
                jerk: 16.529655109005212,
            },
            slow,
            AccelerationLimits {
                max: 1.573589965713264,
                min: -2.195434468989015,
                jerk: 2.9834903874747765,
            },
            AccelerationLimits {
                max: 0.7579053670352363,
                min: -0.2,
                jerk: 0.5,
            },
        ],
        synchronization: Synchronization::Time,
        cycle_time: None,
    };
    let trajectory = plan_velocity(&input).expect("a common duration exists");
    assert!(
        (trajectory.duration - 2.786883774480492).abs() < 1e-12,
        "{}",
        trajectory.duration
    );
    for (dof, profile) in trajectory.profiles.iter().enumerate() {
        let end = profile.end();
        assert!((end.velocity - input.target_velocity[dof]).abs() < 1e-8);
        assert!((end.acceleration - input.target_acceleration[dof]).abs() < 1e-10);
    }
}
