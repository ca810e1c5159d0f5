//! Side by side with Ruckig (the `ruckig` crate 0.19.4, the official C++ library; a
//! dev-dependency only) on the same seeded problems: durations must agree within 1e-9
//! relative on every problem both solve, and failures on either side are counted.
//!
//! Ruckig's Rust wrapper has symmetric acceleration limits only, so the problems here do too.

mod common;
use common::runner;

use proptest::prelude::*;
use ruckig::{ControlInterface, InputParameter, Ruckig, Trajectory as RuckigTrajectory};
use selfcal::planner::{
    AccelerationLimits, DofState, Synchronization, VelocityInput, plan_velocity,
};

const N: usize = 7;

/// Velocity-interface problems; `a0_scale` above 1 puts some current accelerations outside the
/// limits (a brake first).
fn velocity_problem(a0_scale: f64) -> impl Strategy<Value = VelocityInput<N>> {
    proptest::array::uniform7((
        -1.0..1.0f64,
        -1.0..1.0f64,
        -1.0..1.0f64,
        -1.0..1.0f64,
        0.1..2.0f64,
        0.5..10.0f64,
        -1.0..1.0f64,
    ))
    .prop_map(move |dofs| {
        let limits = dofs.map(|d| AccelerationLimits {
            max: d.4,
            min: -d.4,
            jerk: d.5,
        });
        VelocityInput {
            current: std::array::from_fn(|i| {
                DofState::new(dofs[i].0, dofs[i].1, a0_scale * dofs[i].2 * limits[i].max)
            }),
            target_velocity: dofs.map(|d| d.3),
            target_acceleration: std::array::from_fn(|i| dofs[i].6 * limits[i].max),
            limits,
            synchronization: Synchronization::Time,
            cycle_time: None,
        }
    })
}

fn ruckig_velocity_duration(problem: &VelocityInput<N>) -> Option<f64> {
    let mut ruckig = Ruckig::new_offline(N, 0);
    let mut input = InputParameter::new(N);
    input.control_interface = ControlInterface::Velocity;
    input.current_position = problem.current.iter().map(|s| s.position).collect();
    input.current_velocity = problem.current.iter().map(|s| s.velocity).collect();
    input.current_acceleration = problem.current.iter().map(|s| s.acceleration).collect();
    input.target_velocity = problem.target_velocity.to_vec();
    input.target_acceleration = problem.target_acceleration.to_vec();
    input.max_velocity = vec![1e3; N];
    input.max_acceleration = problem.limits.iter().map(|l| l.max).collect();
    input.max_jerk = problem.limits.iter().map(|l| l.jerk).collect();
    let mut trajectory = RuckigTrajectory::new(N, 0);
    match ruckig.calculate(&mut input, &mut trajectory) {
        ruckig::Result::Working | ruckig::Result::Finished => Some(trajectory.get_duration()),
        _ => None,
    }
}

struct Tally {
    both: u32,
    only_ours: u32,
    only_ruckig: u32,
    worst_relative: f64,
}

fn compare(cases: u32, seed: u64, a0_scale: f64) -> Tally {
    let tally = std::cell::RefCell::new(Tally {
        both: 0,
        only_ours: 0,
        only_ruckig: 0,
        worst_relative: 0.0,
    });
    runner(cases, seed)
        .run(&velocity_problem(a0_scale), |problem| {
            let ours = plan_velocity(&problem).ok().map(|t| t.duration);
            let theirs = ruckig_velocity_duration(&problem);
            let mut tally = tally.borrow_mut();
            match (ours, theirs) {
                (Some(ours), Some(theirs)) => {
                    tally.both += 1;
                    let relative = (ours - theirs).abs() / theirs.max(1e-12);
                    tally.worst_relative = tally.worst_relative.max(relative);
                    prop_assert!(
                        relative < 1e-9,
                        "ours {ours} s, Ruckig {theirs} s for {problem:?}"
                    );
                }
                (Some(_), None) => tally.only_ours += 1,
                (None, Some(_)) => tally.only_ruckig += 1,
                (None, None) => {}
            }
            Ok(())
        })
        .unwrap();
    tally.into_inner()
}

#[test]
fn velocity_interface_durations_match_ruckig() {
    let tally = compare(20_000, 41, 1.0);
    println!(
        "velocity interface, inside the limits: {} solved by both, worst relative difference {:.2e}; only ours {}, only Ruckig {}",
        tally.both, tally.worst_relative, tally.only_ours, tally.only_ruckig
    );
    assert_eq!(tally.only_ruckig, 0, "problems Ruckig solves and we do not");
    assert!(tally.both > 19_000);
}

#[test]
fn velocity_interface_with_a_brake_matches_ruckig() {
    let tally = compare(10_000, 42, 1.5);
    println!(
        "velocity interface, some accelerations outside the limits: {} solved by both, worst relative difference {:.2e}; only ours {}, only Ruckig {}",
        tally.both, tally.worst_relative, tally.only_ours, tally.only_ruckig
    );
    assert_eq!(tally.only_ruckig, 0, "problems Ruckig solves and we do not");
}

/// The long run: `cargo test --release --test planner_vs_ruckig -- --ignored --nocapture`.
#[test]
#[ignore = "1,000,000 problems each: run by hand, figures in the issue notes"]
fn velocity_interface_matches_ruckig_on_a_million_problems() {
    for (seed, a0_scale) in [(43, 1.0), (44, 1.5)] {
        let tally = compare(1_000_000, seed, a0_scale);
        println!(
            "a0 scale {a0_scale}: {} solved by both, worst relative difference {:.2e}; only ours {}, only Ruckig {}",
            tally.both, tally.worst_relative, tally.only_ours, tally.only_ruckig
        );
        assert_eq!(tally.only_ruckig, 0);
    }
}

/// A single-DoF position problem whose states can stay within their limits (no brake
/// needed): |v| within 70% of the limit and the velocity after bringing the acceleration to
/// zero at full jerk still inside, at the start and (backwards) at the target. `target_scale`
/// sets how far the target velocity and acceleration reach (0: a target at rest).
fn position_problem(
    target_velocity_scale: f64,
    target_acceleration_scale: f64,
) -> impl Strategy<
    Value = (
        DofState,
        DofState,
        selfcal::planner::position::PositionLimits,
    ),
> {
    (
        (0.5..3.0f64, 0.5..3.0f64, 1.0..10.0f64),
        (-2.0..2.0f64, -1.0..1.0f64, -1.0..1.0f64),
        (-2.0..2.0f64, -1.0..1.0f64, -1.0..1.0f64),
    )
        .prop_map(move |((v_max, a_max, jerk), (p0, v0, a0), (pf, vf, af))| {
            let limits = selfcal::planner::position::PositionLimits::symmetric(v_max, a_max, jerk);
            let start = DofState::new(p0, 0.7 * v0 * v_max, 0.7 * a0 * a_max);
            let target = DofState::new(
                pf,
                target_velocity_scale * 0.7 * vf * v_max,
                target_acceleration_scale * 0.7 * af * a_max,
            );
            (start, target, limits)
        })
        .prop_filter(
            "a state that must leave its velocity limits needs a brake",
            |(start, target, limits)| {
                let jerk = limits.acceleration.jerk;
                let coast =
                    start.velocity + start.acceleration * start.acceleration.abs() / (2.0 * jerk);
                let arrive = target.velocity
                    - target.acceleration * target.acceleration.abs() / (2.0 * jerk);
                coast.abs() < limits.max_velocity && arrive.abs() < limits.max_velocity
            },
        )
}

/// Ruckig's duration for one DoF's position-interface problem.
fn ruckig_position_duration(
    start: &DofState,
    target: &DofState,
    limits: &selfcal::planner::position::PositionLimits,
) -> Option<f64> {
    let input = selfcal::planner::PositionInput {
        current: [*start],
        target: [*target],
        limits: [*limits],
        synchronization: Synchronization::Time,
    };
    common::ruckig_position_duration(&input, ruckig::Synchronization::Time)
}

/// The position interface: the time-optimal profile of one DoF, against
/// Ruckig's, where no brake is needed.
fn compare_position(cases: u32, seed: u64, velocity_scale: f64, acceleration_scale: f64) -> f64 {
    let worst = std::cell::Cell::new(0.0f64);
    runner(cases, seed)
        .run(
            &position_problem(velocity_scale, acceleration_scale),
            |(start, target, limits)| {
                let ours = selfcal::planner::position::step_time_optimal(&start, &target, &limits)
                    .ok_or_else(|| {
                        TestCaseError::fail(format!(
                            "no profile for {start:?} -> {target:?}, {limits:?}"
                        ))
                    })?;
                let end = ours.end();
                prop_assert!((end.position - target.position).abs() < 1e-8);
                prop_assert!((end.velocity - target.velocity).abs() < 1e-8);
                prop_assert!((end.acceleration - target.acceleration).abs() < 1e-10);
                let theirs = ruckig_position_duration(&start, &target, &limits)
                    .ok_or_else(|| TestCaseError::fail("Ruckig found no profile".to_owned()))?;
                let relative = (ours.duration() - theirs).abs() / theirs.max(1e-12);
                worst.set(worst.get().max(relative));
                prop_assert!(
                    relative < 1e-9,
                    "ours {} s, Ruckig {theirs} s for {start:?} -> {target:?}, {limits:?}",
                    ours.duration()
                );
                Ok(())
            },
        )
        .unwrap();
    worst.get()
}

#[test]
fn position_interface_time_optimal_matches_ruckig() {
    for (label, velocity_scale, acceleration_scale, seed) in [
        ("target at rest", 0.0, 0.0, 45),
        ("non-zero target velocity", 1.0, 0.0, 46),
        ("non-zero target velocity and acceleration", 1.0, 1.0, 47),
    ] {
        let worst = compare_position(3_000, seed, velocity_scale, acceleration_scale);
        println!("position interface, {label}: worst relative difference {worst:.2e}");
    }
}

/// Starts that need a brake (a velocity or acceleration outside its limits, or a velocity that
/// cannot avoid leaving them): every one is planned, reaches the target exactly, keeps the
/// limits from the first moment back inside, and takes as long as Ruckig's.
#[test]
fn position_interface_after_a_brake() {
    after_a_brake(200_000, 48);
}

fn after_a_brake(cases: u32, seed: u64) {
    use selfcal::planner::position::{PositionLimits, step_time_optimal};
    let tally = std::cell::RefCell::new((0u32, 0u32, 0u32, 0u32));
    let problem = (
        (0.5..3.0f64, 0.5..3.0f64, 1.0..10.0f64),
        (-2.0..2.0f64, -1.3..1.3f64, -1.3..1.3f64),
        -2.0..2.0f64,
    )
        .prop_map(|((v_max, a_max, jerk), (p0, v0, a0), pf)| {
            let limits = PositionLimits::symmetric(v_max, a_max, jerk);
            (
                DofState::new(p0, v0 * v_max, a0 * a_max),
                DofState::new(pf, 0.0, 0.0),
                limits,
            )
        })
        .prop_filter("only starts that need a brake", |(start, _, limits)| {
            let coast = start.velocity
                + start.acceleration * start.acceleration.abs() / (2.0 * limits.acceleration.jerk);
            coast.abs() >= limits.max_velocity
                || start.velocity.abs() > limits.max_velocity
                || start.acceleration.abs() > limits.acceleration.max
        });
    runner(cases, seed)
        .run(&problem, |(start, target, limits)| {
            let mut tally = tally.borrow_mut();
            tally.0 += 1;
            let Some(ours) = step_time_optimal(&start, &target, &limits) else {
                tally.1 += 1;
                return Ok(());
            };
            let end = ours.end();
            prop_assert!((end.position - target.position).abs() < 1e-8);
            prop_assert!(end.velocity.abs() < 1e-8 && end.acceleration.abs() < 1e-10);
            // From the first phase boundary at which the state is inside, it stays inside.
            let tolerance = 1e-12;
            // Inside: velocity and acceleration within their limits, and the velocity reached
            // by jerking the acceleration to zero too (else it cannot avoid leaving them).
            let within = |state: &DofState| {
                let coast = state.velocity
                    + state.acceleration * state.acceleration.abs()
                        / (2.0 * limits.acceleration.jerk);
                state.velocity.abs() <= limits.max_velocity + tolerance
                    && state.acceleration.abs() <= limits.acceleration.max + 1e-12
                    && coast.abs() <= limits.max_velocity + tolerance
            };
            let mut inside = false;
            for phase in ours.phases() {
                inside = inside || within(&phase.start);
                if inside {
                    prop_assert!(within(&phase.start), "left the limits at {:?}", phase.start);
                }
            }
            if let Some(theirs) = ruckig_position_duration(&start, &target, &limits) {
                if (ours.duration() - theirs).abs() > 1e-9 * theirs {
                    tally.2 += 1;
                }
            } else {
                tally.3 += 1;
            }
            Ok(())
        })
        .unwrap();
    let (tried, unsolved, differ, ruckig_unsolved) = tally.into_inner();
    println!(
        "position interface after a brake: {tried} problems, {unsolved} unsolved by us, {differ} durations differ from Ruckig's, {ruckig_unsolved} unsolved by Ruckig"
    );
    assert_eq!(unsolved, 0, "braking starts unsolved");
    assert_eq!(ruckig_unsolved, 0, "braking starts Ruckig did not solve");
    assert_eq!(differ, 0, "durations that differ from Ruckig's");
}

/// Time-synchronised 7-DoF position motions (no brakes). Every problem is
/// planned, every DoF reaches its target exactly at the common duration, which is never
/// shorter than Ruckig's (the time-optimal one); how often it is longer (a duration our
/// prescribed-duration families miss) is reported and may not grow.
#[test]
fn time_synchronised_position_motions_against_ruckig() {
    assert_none_longer_than_ruckig(200, [51, 52, 53]);
}

/// 30,000 synchronised 7-DoF plans, every duration Ruckig's (about a second in a release
/// build, so in CI since the closed forms).
#[test]
fn time_synchronised_position_motions_against_ruckig_long() {
    assert_none_longer_than_ruckig(10_000, [61, 62, 63]);
}

/// 300,000 synchronised 7-DoF plans, by hand (`-- --ignored`): every duration Ruckig's.
#[test]
#[ignore]
fn time_synchronised_position_motions_against_ruckig_300k() {
    assert_none_longer_than_ruckig(100_000, [71, 72, 73]);
}

/// [`synchronised_against_ruckig`] on `cases` problems of each distribution (targets at rest,
/// with velocity, with velocity and acceleration; one seed each): none longer than Ruckig's.
fn assert_none_longer_than_ruckig(cases: u32, seeds: [u64; 3]) {
    let distributions = [
        ("targets at rest", 0.0, 0.0),
        ("non-zero target velocity", 1.0, 0.0),
        ("non-zero target velocity and acceleration", 1.0, 1.0),
    ];
    for ((label, velocity_scale, acceleration_scale), seed) in distributions.into_iter().zip(seeds)
    {
        let longer = synchronised_against_ruckig(cases, seed, velocity_scale, acceleration_scale);
        println!(
            "time-synchronised position motions, {label}: {longer} of {cases} longer than Ruckig's"
        );
        assert_eq!(longer, 0, "{label}: {longer} of {cases} longer");
    }
}

/// Time-synchronised 7-DoF position motions (starts that need no brake). Every problem is
/// planned, every DoF reaches its target exactly at the common duration, which is never
/// shorter than Ruckig's; returns how often it is longer (a duration our prescribed-duration
/// families miss).
fn synchronised_against_ruckig(
    cases: u32,
    seed: u64,
    velocity_scale: f64,
    acceleration_scale: f64,
) -> u32 {
    use selfcal::planner::{PositionInput, plan_position};
    let longer = std::cell::Cell::new(0u32);
    let problem = proptest::array::uniform7(position_problem(velocity_scale, acceleration_scale))
        .prop_map(|dofs| PositionInput::<N> {
            current: dofs.map(|d| d.0),
            target: dofs.map(|d| d.1),
            limits: dofs.map(|d| d.2),
            synchronization: Synchronization::Time,
        });
    runner(cases, seed)
        .run(&problem, |input| {
            let ours = plan_position(&input)
                .map_err(|e| TestCaseError::fail(format!("{e} for {input:?}")))?;
            for (dof, profile) in ours.profiles.iter().enumerate() {
                let end = profile.end();
                prop_assert!(
                    (end.position - input.target[dof].position).abs() < 1e-8,
                    "DoF {dof}"
                );
                prop_assert!(
                    (end.velocity - input.target[dof].velocity).abs() < 1e-8,
                    "DoF {dof}"
                );
                prop_assert!(
                    (end.acceleration - input.target[dof].acceleration).abs() < 1e-10,
                    "DoF {dof}"
                );
                prop_assert!(
                    (profile.duration() - ours.duration).abs() <= 1e-9 * ours.duration.max(1.0),
                    "DoF {dof}"
                );
            }
            let theirs = common::ruckig_position_duration(&input, ruckig::Synchronization::Time)
                .ok_or_else(|| TestCaseError::fail("Ruckig failed".to_owned()))?;
            prop_assert!(
                ours.duration >= theirs * (1.0 - 1e-9),
                "ours {} shorter than Ruckig's {theirs}",
                ours.duration
            );
            if ours.duration > theirs * (1.0 + 1e-9) {
                longer.set(longer.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    longer.get()
}

/// `plans` time-synchronised 7-DoF plans of each of the planner's three seeded distributions
/// (`examples/shared/planner_problems.rs`, the latency comparison's: targets at rest, targets
/// with velocity, Ruckig's own benchmark inputs, brakes included), against Ruckig: every plan
/// ours makes lasts Ruckig's duration (1e-9 relative) where Ruckig solves it, none is unsolved
/// where Ruckig solves it, and each DoF keeps its jerk, acceleration and velocity limits (to
/// 1e-12 relative; a braking start from its brake's end) at every phase boundary and on the
/// 1 ms grid, and ends at its target. By hand: `cargo test --release --test planner_vs_ruckig
/// -- --ignored --nocapture a_million` (1,000,000 plans each, about 6 minutes on 2 cores).
#[test]
#[ignore]
fn a_million_plans_of_each_distribution_against_ruckig() {
    each_distribution_against_ruckig(1_000_000);
}

/// [`a_million_plans_of_each_distribution_against_ruckig`] with `plans` per distribution, each
/// distribution on a thread of its own (its own seed).
fn each_distribution_against_ruckig(plans: usize) {
    use common::planner_problems::{moderate_problem, ruckig_benchmark};
    use rand::RngExt;
    use selfcal::planner::PositionInput;
    type Draw = fn(&mut rand::rngs::SmallRng) -> PositionInput<N>;
    let distributions: [(&str, Draw); 3] = [
        ("targets at rest", |rng| {
            moderate_problem(&mut |lo, hi| rng.random_range(lo..hi), 0.0)
        }),
        ("targets with velocity", |rng| {
            moderate_problem(&mut |lo, hi| rng.random_range(lo..hi), 1.0)
        }),
        ("Ruckig's benchmark inputs", ruckig_benchmark),
    ];
    std::thread::scope(|scope| {
        let runs: Vec<_> = distributions
            .into_iter()
            .enumerate()
            .map(|(seed, (name, draw))| {
                scope.spawn(move || against_ruckig(name, draw, plans, 0x1e6_c4ec + seed as u64))
            })
            .collect();
        for run in runs {
            if let Err(panic) = run.join() {
                std::panic::resume_unwind(panic);
            }
        }
    });
}

/// `plans` problems drawn by `draw` from `seed`, planned by ours and Ruckig's and checked as
/// [`a_million_plans_of_each_distribution_against_ruckig`] says.
fn against_ruckig(
    name: &str,
    draw: fn(&mut rand::rngs::SmallRng) -> selfcal::planner::PositionInput<N>,
    plans: usize,
    seed: u64,
) {
    use rand::SeedableRng;
    use selfcal::planner::plan_position_into;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut plan = None;
    let (mut both, mut unsolved, mut differ, mut samples) = (0u64, 0u64, 0u64, 0u64);
    for _ in 0..plans {
        let problem = draw(&mut rng);
        let Some(theirs) =
            common::ruckig_position_duration(&problem, ruckig::Synchronization::Time)
        else {
            continue;
        };
        both += 1;
        let planned = match &mut plan {
            Some(plan) => plan_position_into(&problem, plan).map(|()| &*plan),
            None => selfcal::planner::plan_position(&problem).map(|p| &*plan.insert(p)),
        };
        let Ok(ours) = planned else {
            unsolved += 1;
            println!("{name}: unsolved, Ruckig {theirs} s: {problem:?}");
            continue;
        };
        if (ours.duration - theirs).abs() > 1e-9 * theirs.max(1e-9) {
            differ += 1;
            println!(
                "{name}: ours {} s, Ruckig {theirs} s: {problem:?}",
                ours.duration
            );
        }
        for dof in 0..N {
            samples += keeps_its_limits(&problem, dof, &ours.profiles[dof])
                .unwrap_or_else(|e| panic!("{name}, DoF {dof}: {e}: {problem:?}"));
        }
    }
    println!(
        "{name}: {both} of {plans} solved by Ruckig; ours unsolved {unsolved}, another duration {differ}; {samples} states checked"
    );
    assert_eq!((unsolved, differ), (0, 0), "{name}");
}

/// Checks DoF `dof`'s profile of `problem`: the jerk within its limit, the velocity and the
/// acceleration within theirs at every phase boundary and every multiple of 1 ms (from the
/// brake's end, for a start outside them), the target reached. The number of states checked.
fn keeps_its_limits(
    problem: &selfcal::planner::PositionInput<N>,
    dof: usize,
    profile: &selfcal::planner::Profile,
) -> Result<u64, String> {
    let (start, target, limits) = (
        &problem.current[dof],
        &problem.target[dof],
        &problem.limits[dof],
    );
    let a = &limits.acceleration;
    let tolerance = |limit: f64| 1e-12 * limit.abs().max(1.0);
    let within = |s: &DofState| {
        s.velocity <= limits.max_velocity + tolerance(limits.max_velocity)
            && s.velocity >= limits.min_velocity - tolerance(limits.min_velocity)
            && s.acceleration <= a.max + tolerance(a.max)
            && s.acceleration >= a.min - tolerance(a.min)
    };
    let braking = selfcal::planner::position::brake(start, limits);
    let brake_end: f64 = braking.iter().map(|phase| phase.1).sum();
    let (mut t, mut checked) = (0.0, 0u64);
    let mut next_sample = 0.0;
    for phase in profile.phases() {
        if phase.jerk.abs() > a.jerk * (1.0 + 1e-12) {
            return Err(format!("jerk {} beyond {}", phase.jerk, a.jerk));
        }
        let end = t + phase.duration;
        if t >= brake_end - 1e-12 && !within(&phase.start) {
            return Err(format!(
                "left the limits at the boundary {t}: {:?}",
                phase.start
            ));
        }
        checked += 1;
        while next_sample < end {
            if next_sample >= brake_end {
                let state = phase.start.after(phase.jerk, next_sample - t);
                if !within(&state) {
                    return Err(format!("left the limits at {next_sample} s: {state:?}"));
                }
                checked += 1;
            }
            next_sample += 1e-3;
        }
        t = end;
    }
    let end = profile.end();
    let scale = target.position.abs().max(1.0);
    if (end.position - target.position).abs() > 1e-8 * scale
        || (end.velocity - target.velocity).abs() > 1e-8
        || (end.acceleration - target.acceleration).abs() > 1e-10
        || !within(&end)
    {
        return Err(format!("ends at {end:?}, target {target:?}"));
    }
    Ok(checked + 1)
}

/// [`each_distribution_against_ruckig`] on a few thousand plans each, in CI.
#[test]
fn a_few_thousand_plans_of_each_distribution_against_ruckig() {
    each_distribution_against_ruckig(3_000);
}
