//! Phase synchronisation on random 7-DoF problems: proportional inputs move on a straight line
//! (every DoF's displacement and velocity a fixed multiple of the limiting DoF's at every
//! instant) in the time-synchronised duration, which equals Ruckig's phase-synchronised one;
//! the limits hold; other inputs get the time-synchronised trajectory unchanged.

mod common;
use common::runner;

use proptest::prelude::*;
use selfcal::planner::position::PositionLimits;
use selfcal::planner::{
    AccelerationLimits, DofState, PositionInput, Synchronization, Trajectory, VelocityInput,
    plan_position, plan_velocity,
};

const N: usize = 7;

/// A proportional 7-DoF position problem: a direction, a scalar motion along it, and per-DoF
/// limits loose enough that the start and the target lie inside them: drawn independently, or
/// (`scaled_limits`) one set scaled by each DoF's share of the direction, as a task-space line
/// through joints of like ranges would have.
fn proportional(scaled_limits: bool) -> impl Strategy<Value = PositionInput<N>> {
    (
        proptest::array::uniform7(-1.0..1.0f64),
        proptest::array::uniform7((0.5..3.0f64, 0.5..3.0f64, 1.0..10.0f64)),
        (
            -2.0..2.0f64,
            -1.0..1.0f64,
            -1.0..1.0f64,
            -1.0..1.0f64,
            -1.0..1.0f64,
        ),
        any::<bool>(),
    )
        .prop_map(
            move |(direction, limits, (distance, v0, a0, vf, af), moving_target)| {
                let limits = if scaled_limits {
                    let (v, a, j) = limits[0];
                    std::array::from_fn(|i| {
                        let share = direction[i].abs().max(1e-3);
                        (v * share, a * share, j * share)
                    })
                } else {
                    limits
                };
                // The scalar motion's limits: the tightest DoF's along the direction.
                let along = |i: usize, limit: f64| limit / direction[i].abs().max(1e-9);
                let v_room = (0..N)
                    .map(|i| along(i, limits[i].0))
                    .fold(f64::INFINITY, f64::min);
                let a_room = (0..N)
                    .map(|i| along(i, limits[i].1))
                    .fold(f64::INFINITY, f64::min);
                let target_scale = if moving_target { 1.0 } else { 0.0 };
                let scalar = (
                    distance,
                    0.3 * v0 * v_room,
                    0.3 * a0 * a_room,
                    0.3 * vf * v_room * target_scale,
                    0.3 * af * a_room * target_scale,
                );
                PositionInput {
                    current: std::array::from_fn(|i| {
                        DofState::new(
                            0.5 * i as f64,
                            direction[i] * scalar.1,
                            direction[i] * scalar.2,
                        )
                    }),
                    target: std::array::from_fn(|i| {
                        DofState::new(
                            0.5 * i as f64 + direction[i] * scalar.0,
                            direction[i] * scalar.3,
                            direction[i] * scalar.4,
                        )
                    }),
                    limits: limits.map(|(v, a, j)| PositionLimits::symmetric(v, a, j)),
                    synchronization: Synchronization::Phase,
                }
            },
        )
        .prop_filter("a start that needs no brake", |input| {
            (0..N).all(|i| {
                let (start, limits) = (&input.current[i], &input.limits[i]);
                let jerk = limits.acceleration.jerk;
                let coast =
                    start.velocity + start.acceleration * start.acceleration.abs() / (2.0 * jerk);
                let target = &input.target[i];
                let arrive = target.velocity
                    - target.acceleration * target.acceleration.abs() / (2.0 * jerk);
                coast.abs() < limits.max_velocity && arrive.abs() < limits.max_velocity
            })
        })
}

/// The times to check at: every phase boundary of every DoF, where the acceleration of any
/// DoF crosses zero, and a fine grid.
fn check_times<const M: usize>(trajectory: &Trajectory<M>) -> Vec<f64> {
    let mut times: Vec<f64> = (0..=200)
        .map(|k| trajectory.duration * k as f64 / 200.0)
        .collect();
    for profile in &trajectory.profiles {
        let mut t = 0.0;
        for phase in profile.phases() {
            times.push(t);
            if phase.jerk != 0.0 {
                let zero = -phase.start.acceleration / phase.jerk;
                if zero > 0.0 && zero < phase.duration {
                    times.push(t + zero);
                }
            }
            t += phase.duration;
        }
        times.push(t);
    }
    times
}

/// Whether every DoF's motion from its start is `k_i` times the reference's at every check
/// time (position and velocity), with `k_i` from the displacements.
fn on_a_straight_line<const M: usize>(
    trajectory: &Trajectory<M>,
    reference: usize,
    motion: impl Fn(usize) -> f64,
) -> bool {
    let start = trajectory.at(0.0);
    check_times(trajectory).into_iter().all(|t| {
        let now = trajectory.at(t);
        let r = &now[reference].0;
        let (dr, vr) = (r.position - start[reference].0.position, r.velocity);
        (0..M).all(|i| {
            let k = motion(i) / motion(reference);
            let s = &now[i].0;
            let tolerance = 1e-9 * (1.0 + dr.abs() + vr.abs());
            ((s.position - start[i].0.position) - k * dr).abs() <= tolerance
                && (s.velocity - k * vr).abs() <= tolerance
        })
    })
}

/// Start exact, end at the target, every limit held at every check time.
fn keeps_everything(input: &PositionInput<N>, trajectory: &Trajectory<N>) {
    let start = trajectory.at(0.0);
    let end = trajectory.at(trajectory.duration);
    for i in 0..N {
        assert_eq!(start[i].0, input.current[i], "DoF {i} starts where it is");
        let (reached, target) = (&end[i].0, &input.target[i]);
        assert!(
            (reached.position - target.position).abs() < 1e-8,
            "DoF {i}: {reached:?}"
        );
        assert!(
            (reached.velocity - target.velocity).abs() < 1e-8,
            "DoF {i}: {reached:?}"
        );
        assert!(
            (reached.acceleration - target.acceleration).abs() < 1e-10,
            "DoF {i}"
        );
    }
    for t in check_times(trajectory) {
        for (i, (state, jerk)) in trajectory.at(t).iter().enumerate() {
            let limits = &input.limits[i];
            assert!(
                jerk.abs() <= limits.acceleration.jerk * (1.0 + 1e-12),
                "DoF {i} jerk"
            );
            assert!(
                state.velocity.abs() <= limits.max_velocity + 1e-12,
                "DoF {i} velocity {} of {}",
                state.velocity,
                limits.max_velocity
            );
            assert!(
                state.acceleration.abs() <= limits.acceleration.max + 1e-12,
                "DoF {i} acceleration {} of {}",
                state.acceleration,
                limits.acceleration.max
            );
        }
    }
}

fn limiting(input: &PositionInput<N>) -> usize {
    let untimed = plan_position(&PositionInput {
        synchronization: Synchronization::None,
        ..input.clone()
    })
    .unwrap();
    (0..N)
        .max_by(|&a, &b| {
            untimed.profiles[a]
                .duration()
                .total_cmp(&untimed.profiles[b].duration())
        })
        .unwrap()
}

/// Plans `input` with phase and with time synchronisation: the same duration, every limit
/// kept; a straight line, or else (a scaled profile would have broken a limit) exactly the
/// time-synchronised trajectory. Returns whether it was a straight line.
fn phase_or_time(input: &PositionInput<N>) -> bool {
    let phase = plan_position(input).unwrap();
    let time = plan_position(&PositionInput {
        synchronization: Synchronization::Time,
        ..input.clone()
    })
    .unwrap();
    assert_eq!(phase.duration, time.duration);
    keeps_everything(input, &phase);
    let displacement = |i: usize| input.target[i].position - input.current[i].position;
    if on_a_straight_line(&phase, limiting(input), displacement) {
        return true;
    }
    assert_eq!(phase, time);
    false
}

#[test]
fn proportional_position_motions_move_on_a_straight_line_in_the_time_synchronised_duration() {
    // Limits in proportion: every DoF can follow the limiting one's profile.
    runner(300, 71)
        .run(&proportional(true), |input| {
            assert!(phase_or_time(&input), "not a straight line: {input:?}");
            Ok(())
        })
        .unwrap();
    // Limits drawn per DoF: where a scaled profile would break one, time synchronisation.
    let straight = std::cell::Cell::new(0u32);
    runner(300, 75)
        .run(&proportional(false), |input| {
            straight.set(straight.get() + u32::from(phase_or_time(&input)));
            Ok(())
        })
        .unwrap();
    println!(
        "independent limits: {} of 300 proportional problems on a straight line",
        straight.get()
    );
    assert!(straight.get() >= 60, "{}", straight.get());
}

#[test]
fn other_position_motions_are_time_synchronised() {
    // Start velocities that are no multiple of the displacements (rest to rest would be: every
    // rest-to-rest motion is a straight line).
    let problem = proptest::array::uniform7((
        (0.5..3.0f64, 0.5..3.0f64, 1.0..10.0f64),
        (-2.0..2.0f64, -0.3..0.3f64, -2.0..2.0f64),
    ))
    .prop_map(|dofs| PositionInput::<N> {
        current: dofs.map(|((v, _, _), (p0, v0, _))| DofState::new(p0, v0 * v, 0.0)),
        target: dofs.map(|(_, (_, _, pf))| DofState::new(pf, 0.0, 0.0)),
        limits: dofs.map(|((v, a, j), _)| PositionLimits::symmetric(v, a, j)),
        synchronization: Synchronization::Phase,
    });
    runner(100, 72)
        .run(&problem, |input| {
            let time = plan_position(&PositionInput {
                synchronization: Synchronization::Time,
                ..input.clone()
            })
            .unwrap();
            // Compared field by field: a failure prints one number, not seven profiles.
            let phase = plan_position(&input).unwrap();
            assert_eq!(phase.duration, time.duration);
            for (ours, timed) in phase.profiles.iter().zip(&time.profiles) {
                assert_eq!(ours.phases().len(), timed.phases().len());
                assert!(
                    ours.phases()
                        .iter()
                        .zip(timed.phases())
                        .all(|(a, b)| a == b)
                );
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn proportional_velocity_motions_move_on_a_straight_line() {
    let problem = (
        proptest::array::uniform7(-1.0..1.0f64),
        proptest::array::uniform7((0.5..3.0f64, 1.0..10.0f64)),
        (-2.0..2.0f64, -1.0..1.0f64, -2.0..2.0f64),
    )
        .prop_map(|(direction, limits, (v0, a0, vf))| {
            // Limits in proportion to each DoF's share of the direction.
            let (a, j) = limits[0];
            let limits: [(f64, f64); N] = std::array::from_fn(|i| {
                let share = direction[i].abs().max(1e-3);
                (a * share, j * share)
            });
            let a_room = (0..N)
                .map(|i| limits[i].0 / direction[i].abs().max(1e-9))
                .fold(f64::INFINITY, f64::min);
            VelocityInput::<N> {
                current: std::array::from_fn(|i| {
                    DofState::new(0.0, direction[i] * v0, direction[i] * 0.5 * a0 * a_room)
                }),
                target_velocity: std::array::from_fn(|i| direction[i] * vf),
                target_acceleration: [0.0; N],
                limits: limits.map(|(a, j)| AccelerationLimits {
                    max: a,
                    min: -a,
                    jerk: j,
                }),
                synchronization: Synchronization::Phase,
                cycle_time: None,
            }
        });
    let straight = std::cell::Cell::new(0u32);
    runner(2_000, 73)
        .run(&problem, |input| {
            let phase = plan_velocity(&input).unwrap();
            let time = plan_velocity(&VelocityInput {
                synchronization: Synchronization::Time,
                ..input.clone()
            })
            .unwrap();
            assert_eq!(phase.duration, time.duration);
            let untimed = plan_velocity(&VelocityInput {
                synchronization: Synchronization::None,
                ..input.clone()
            })
            .unwrap();
            let reference = (0..N)
                .max_by(|&a, &b| {
                    untimed.profiles[a]
                        .duration()
                        .total_cmp(&untimed.profiles[b].duration())
                })
                .unwrap();
            let change = |i: usize| input.target_velocity[i] - input.current[i].velocity;
            // In velocity space: each DoF's velocity change a fixed multiple of the reference's.
            let start = phase.at(0.0);
            let proportional = check_times(&phase).into_iter().all(|t| {
                let now = phase.at(t);
                let dr = now[reference].0.velocity - start[reference].0.velocity;
                (0..N).all(|i| {
                    let k = change(i) / change(reference);
                    let di = now[i].0.velocity - start[i].0.velocity;
                    (di - k * dr).abs() <= 1e-9 * (1.0 + dr.abs())
                })
            });
            if proportional {
                straight.set(straight.get() + 1);
            } else {
                assert_eq!(phase, time);
            }
            for (i, (state, _)) in phase.at(phase.duration).iter().enumerate() {
                assert!((state.velocity - input.target_velocity[i]).abs() < 1e-8);
                assert!(state.acceleration.abs() < 1e-10);
            }
            Ok(())
        })
        .unwrap();
    assert_eq!(
        straight.get(),
        2_000,
        "every proportional problem on a straight line"
    );
}

#[test]
fn phase_synchronised_durations_equal_ruckigs() {
    let compared = std::cell::Cell::new(0u32);
    runner(200, 74)
        .run(&proportional(false), |input| {
            let ours = plan_position(&input).unwrap().duration;
            if let Some(theirs) =
                common::ruckig_position_duration(&input, ruckig::Synchronization::Phase)
            {
                compared.set(compared.get() + 1);
                assert!(
                    (ours - theirs).abs() <= 1e-9 * theirs.max(1e-9),
                    "{ours} vs Ruckig's {theirs}"
                );
            }
            Ok(())
        })
        .unwrap();
    let compared = compared.get();
    assert!(compared >= 190, "{compared} of 200 solved by Ruckig");
}
