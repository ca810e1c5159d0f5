//! The position interface on random problems, one DoF time-optimal and seven time-synchronised:
//! every start is planned (those outside the limits, or unable to keep them, after a brake);
//! every plan starts exactly at the current state, ends at the target, keeps the jerk bound at
//! every phase, and keeps the velocity and acceleration limits from the first moment the state
//! is inside them (checked at phase boundaries and at the zero crossings of
//! the acceleration, where the velocity has its extrema).

mod common;
use common::runner;

use proptest::prelude::*;
use selfcal::planner::position::{PositionLimits, step_time_optimal};
use selfcal::planner::{
    AccelerationLimits, DofState, PositionInput, Profile, Synchronization, plan_position,
};

/// Starts up to 1.3 times their limits (some need a brake), targets within 0.7 of them and
/// reachable within them (the velocity before the target, with the acceleration jerked back
/// from zero, inside the limits too: else no motion could arrive there without leaving them).
fn problem() -> impl Strategy<Value = (DofState, DofState, PositionLimits)> {
    scaled_problem(1.3)
}

/// [`problem`] with the start's velocity and acceleration up to `scale` times their limits.
fn scaled_problem(scale: f64) -> impl Strategy<Value = (DofState, DofState, PositionLimits)> {
    (
        (0.2..4.0f64, 0.2..4.0f64, 0.5..20.0f64, 0.1..1.0f64),
        (-3.0..3.0f64, -scale..scale, -scale..scale),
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

/// How far past a limit a state may be: rounding, nothing more (the limits in these problems
/// are at most 4, so this is within a few 1e-12 relative too).
const LIMIT_TOLERANCE: f64 = 1e-12;

/// Within the limits: velocity and acceleration.
fn within(state: &DofState, limits: &PositionLimits) -> bool {
    let v_tolerance = LIMIT_TOLERANCE;
    let a = &limits.acceleration;
    state.velocity <= limits.max_velocity + v_tolerance
        && state.velocity >= limits.min_velocity - v_tolerance
        && state.acceleration <= a.max + LIMIT_TOLERANCE
        && state.acceleration >= a.min - LIMIT_TOLERANCE
}

/// Inside for good: within the limits, and so is the velocity reached by jerking the
/// acceleration to zero (a start that is not needs a brake).
fn inside(state: &DofState, limits: &PositionLimits) -> bool {
    let v_tolerance = LIMIT_TOLERANCE;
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
    assert_eq!(unsolved, 0, "braking starts unsolved");
}

/// Online use: re-planned from a state the plan passes through, to the same target, the
/// time-optimal profile takes the rest of the plan's time (what is left of a time-optimal
/// profile is time-optimal), though the state is the plan's own rounding and often sits on a
/// border between two shapes (a phase just ended, or a part with nothing left of it).
///
/// Except from a state that gets a brake: towards a target with acceleration, the plan can
/// pass states whose velocity would leave its limits if the acceleration were jerked to zero
/// (the target comes first), and from those a new plan brakes first, as Ruckig's does.
#[test]
fn replanning_from_the_plans_own_states_takes_the_rest_of_its_time() {
    use selfcal::planner::position::brake;
    let replans = std::cell::Cell::new(0u32);
    runner(50_000, 77)
        .run(&problem(), |(start, target, limits)| {
            let Some(profile) = step_time_optimal(&start, &target, &limits) else {
                return Ok(());
            };
            let total = profile.duration();
            let mut elapsed = 0.0;
            let phase_ends = profile.phases().iter().map(|phase| {
                elapsed += phase.duration;
                elapsed
            });
            let fractions = [0.3, 0.7].map(|f| f * total);
            for t in phase_ends.chain(fractions) {
                if t >= total * (1.0 - 1e-9) {
                    continue;
                }
                let (state, _) = profile.at(t);
                if !brake(&state, &limits).is_empty() {
                    continue;
                }
                let rest = step_time_optimal(&state, &target, &limits).ok_or_else(|| {
                    TestCaseError::fail(format!("no profile from {state:?} at {t} of {total}"))
                })?;
                prop_assert!(
                    (rest.duration() - (total - t)).abs() <= 1e-7 * total.max(1.0),
                    "from {state:?} at {t}: {} s, {} s left of {profile:?}",
                    rest.duration(),
                    total - t
                );
                replans.set(replans.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    assert!(replans.get() > 150_000, "only {} re-plans", replans.get());
}

const N: usize = 7;

/// Seven DoFs of [`scaled_problem`] each, time-synchronised.
fn synchronised_problem(scale: f64) -> impl Strategy<Value = PositionInput<N>> {
    proptest::array::uniform7(scaled_problem(scale)).prop_map(|dofs| PositionInput {
        current: dofs.map(|d| d.0),
        target: dofs.map(|d| d.1),
        limits: dofs.map(|d| d.2),
        synchronization: Synchronization::Time,
    })
}

/// Every DoF of a time-synchronised plan checked as in [`check`], and all of them ending at
/// the plan's duration, on `cases` problems with starts up to `scale` times the limits.
/// Returns how many plans had a DoF that needed a brake, and how many were not solved (which
/// must be among those).
fn synchronised(cases: u32, seed: u64, scale: f64) -> (u32, u32) {
    let tally = std::cell::Cell::new((0u32, 0u32));
    runner(cases, seed)
        .run(&synchronised_problem(scale), |input| {
            let (braking, unsolved) = tally.get();
            let needs_brake = (0..N).any(|dof| !inside(&input.current[dof], &input.limits[dof]));
            let trajectory = match plan_position(&input) {
                Ok(trajectory) => trajectory,
                Err(error) => {
                    prop_assert!(needs_brake, "{error} for {input:?}");
                    tally.set((braking + 1, unsolved + 1));
                    return Ok(());
                }
            };
            tally.set((braking + needs_brake as u32, unsolved));
            for dof in 0..N {
                let profile = &trajectory.profiles[dof];
                check(
                    &input.current[dof],
                    &input.target[dof],
                    &input.limits[dof],
                    profile,
                )?;
                prop_assert!(
                    (profile.duration() - trajectory.duration).abs()
                        <= 1e-9 * trajectory.duration.max(1.0),
                    "DoF {dof} ends at {} of {}",
                    profile.duration(),
                    trajectory.duration
                );
            }
            Ok(())
        })
        .unwrap();
    tally.get()
}

/// 100,000 plans in all: half with starts inside 0.7 of the limits (a brake is rare), half up to
/// 1.3 times them (almost every plan has a DoF that needs one).
#[test]
fn time_synchronised_7_dof_position_plans_on_100k_problems() {
    let (inside_braking, inside_unsolved) = synchronised(50_000, 72, 0.7);
    let (braking, unsolved) = synchronised(50_000, 75, 1.3);
    println!(
        "starts within 0.7 of the limits: {inside_braking} of 50000 plans with a brake, {inside_unsolved} unsolved; \
         up to 1.3 times: {braking} of 50000 with a brake, {unsolved} unsolved"
    );
    assert!(
        braking > 40_000,
        "only {braking} braking plans: the test is weak"
    );
    assert_eq!(inside_unsolved + unsolved, 0, "plans unsolved");
}

/// The long run: `cargo test --release --test planner_position -- --ignored --nocapture`.
#[test]
#[ignore = "10,000,000 synchronised 7-DoF plans (about 40 minutes on 2 cores): run by hand"]
fn time_synchronised_7_dof_position_plans_on_10m_problems() {
    // The two halves on two threads: one core each.
    let ((inside_braking, inside_unsolved), (braking, unsolved)) = std::thread::scope(|scope| {
        let inside = scope.spawn(|| synchronised(5_000_000, 73, 0.7));
        let outside = synchronised(5_000_000, 74, 1.3);
        (inside.join().expect("the other half panicked"), outside)
    });
    println!(
        "starts within 0.7 of the limits: {inside_braking} of 5000000 plans with a brake, {inside_unsolved} unsolved; \
         up to 1.3 times: {braking} of 5000000 with a brake, {unsolved} unsolved"
    );
    assert_eq!(inside_unsolved + unsolved, 0, "plans unsolved");
}

/// Planning into a trajectory the caller owns (reused from plan to plan, whatever it held)
/// gives the plan `plan_position` returns, to the bit.
#[test]
fn planning_in_place_is_planning_afresh() {
    let reused: std::cell::RefCell<Option<selfcal::planner::Trajectory<N>>> = Default::default();
    runner(2_000, 76)
        .run(&synchronised_problem(1.3), |input| {
            let fresh = plan_position(&input);
            let mut reused = reused.borrow_mut();
            if let Some(trajectory) = reused.as_mut() {
                let in_place = selfcal::planner::plan_position_into(&input, trajectory);
                match &fresh {
                    Ok(fresh) => {
                        prop_assert!(in_place.is_ok(), "{in_place:?}");
                        prop_assert_eq!(fresh, &*trajectory);
                    }
                    Err(error) => prop_assert_eq!(Err(*error), in_place),
                }
            }
            if reused.is_none() {
                *reused = fresh.ok();
            }
            Ok(())
        })
        .unwrap();
}

/// Bad input and unreachable targets are error values that name the DoF and the quantity.
#[test]
fn bad_input_and_unreachable_targets_are_errors_naming_the_dof() {
    use selfcal::planner::PlanError;
    let limits = PositionLimits {
        max_velocity: 1.0,
        min_velocity: -1.0,
        acceleration: AccelerationLimits {
            max: 2.0,
            min: -2.0,
            jerk: 4.0,
        },
    };
    let good = PositionInput::<3> {
        current: [DofState::new(0.0, 0.0, 0.0); 3],
        target: [DofState::new(1.0, 0.0, 0.0); 3],
        limits: [limits; 3],
        synchronization: Synchronization::Time,
    };
    assert!(plan_position(&good).is_ok());
    let with = |change: &dyn Fn(&mut PositionInput<3>)| {
        let mut input = good.clone();
        change(&mut input);
        plan_position(&input).expect_err("bad input must be refused")
    };
    let error = with(&|input| input.target[2].position = f64::NAN);
    assert!(
        matches!(error, PlanError::NonFinite { dof: 2, .. }),
        "{error:?}"
    );
    let error = with(&|input| input.limits[1].max_velocity = 0.0);
    assert!(
        matches!(error, PlanError::InvalidLimit { dof: 1, .. }),
        "{error:?}"
    );
    let error = with(&|input| input.limits[0].acceleration.jerk = -1.0);
    assert!(
        matches!(error, PlanError::InvalidLimit { dof: 0, .. }),
        "{error:?}"
    );
    let error = with(&|input| input.target[2].acceleration = 2.5);
    assert!(
        matches!(error, PlanError::TargetOutsideLimits { dof: 2, .. }),
        "{error:?}"
    );
    let error = with(&|input| input.target[1].velocity = 1.2);
    assert!(
        matches!(error, PlanError::TargetVelocityOutsideLimits { dof: 1, .. }),
        "{error:?}"
    );
    assert!(
        error
            .to_string()
            .starts_with("DoF 1: the target velocity 1.2"),
        "{error}"
    );
    // Within the limits itself, but arriving there with acceleration 2 at jerk 4 needs a
    // velocity of 0.9 - 0.5 = 0.4 before, fine; with -2 it needs 0.9 + 0.5 = 1.4: unreachable.
    let mut reachable = good.clone();
    reachable.target[0] = DofState::new(1.0, 0.9, 2.0);
    assert!(plan_position(&reachable).is_ok());
    let error = with(&|input| input.target[0] = DofState::new(1.0, 0.9, -2.0));
    assert!(
        matches!(error, PlanError::TargetVelocityOutsideLimits { dof: 0, arriving, .. } if (arriving - 1.4).abs() < 1e-12),
        "{error:?}"
    );
}

/// A velocity above its maximum while decelerating so hard that, whatever the jerk does, the
/// velocity passes below the minimum too (one of the starts the brake used to leave unsolved):
/// the brake turns the acceleration to zero at once, at full jerk, which passes the minimum
/// least, and comes back from there; the plan then keeps the limits and reaches the target.
#[test]
fn a_start_that_must_pass_both_velocity_limits_is_braked_and_planned() {
    use selfcal::planner::position::brake;
    let start = DofState::new(1.5057536803869256, 0.3863685588912859, -3.7851907029203744);
    let target = DofState::new(-1.0758587217871747, 0.2286701778046878, 1.792757464862749);
    let limits = PositionLimits {
        max_velocity: 0.33153816523961205,
        min_velocity: -0.4236239186519738,
        acceleration: AccelerationLimits {
            max: 3.779946655286707,
            min: -4.829838559463249,
            jerk: 4.408912811476052,
        },
    };
    let jerk = limits.acceleration.jerk;
    // Even with the jerk at +J from now on, the lowest velocity is the coast velocity.
    assert!(coast(&start, jerk) < limits.min_velocity);
    let phases = brake(&start, &limits);
    assert_eq!(phases[0], (jerk, -start.acceleration / jerk));
    let mut braked = start;
    for &(j, t) in &phases {
        braked = braked.after(j, t);
    }
    assert!(inside(&braked, &limits), "the brake ends at {braked:?}");
    let profile = step_time_optimal(&start, &target, &limits).expect("a plan after the brake");
    check(&start, &target, &limits, &profile).expect("limits and target held");
}

/// A brake that ends where jerking the acceleration to zero lands on the opposite velocity
/// limit, then a cruise there of six minutes: the phase into the cruise ends 3e-15 away from
/// zero acceleration, which over the cruise used to carry the velocity 1.2e-12 past its limit.
/// The cruise now starts at exactly zero acceleration and the velocity stays within 1e-12.
#[test]
fn a_long_cruise_at_a_velocity_limit_does_not_drift_past_it() {
    let start = DofState::new(-1.404400214220905, 0.1593316120127333, -6.5995431908475);
    let target = DofState::new(-2.162887400940809, -0.2973035432111836, -0.7805011767499084);
    let limits = PositionLimits {
        max_velocity: 0.34015635693515156,
        min_velocity: -0.4805538326785706,
        acceleration: AccelerationLimits {
            max: 3.6978486017616046,
            min: -5.2241132115029325,
            jerk: 1.2630763087366814,
        },
    };
    let profile = step_time_optimal(&start, &target, &limits).expect("a plan after the brake");
    let cruise = profile
        .phases()
        .iter()
        .find(|phase| phase.jerk == 0.0 && phase.duration > 300.0)
        .expect("the problem still has its long cruise");
    assert_eq!(cruise.start.acceleration, 0.0);
    check(&start, &target, &limits, &profile).expect("limits and target held");
}
