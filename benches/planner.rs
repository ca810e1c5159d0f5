//! The planner against Ruckig in the same run: one 7-DoF velocity-interface plan, and one
//! time-synchronised 7-DoF position plan, on seeded random problems (for the position
//! interface three distributions: targets with velocity, at rest, and Ruckig's own
//! benchmark's inputs).
//! Run: `cargo bench --bench planner`.
//!
//! Ruckig's time includes its Rust wrapper copying the input into C++ on every call (a few
//! small vectors); the calculation itself is the larger part.

use std::hint::black_box;

#[path = "../examples/shared/planner_problems.rs"]
mod planner_problems;
use planner_problems::{moderate_problem, ruckig_benchmark, ruckig_position_input};

use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use ruckig::{ControlInterface, InputParameter, Ruckig, Trajectory as RuckigTrajectory};
use selfcal::planner::{
    AccelerationLimits, DofState, PositionInput, Synchronization, VelocityInput, plan_position,
    plan_position_into, plan_velocity, plan_velocity_into,
};

const N: usize = 7;
const PROBLEMS: usize = 256;

fn problems() -> Vec<VelocityInput<N>> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut uniform = move |lo: f64, hi: f64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    (0..PROBLEMS)
        .map(|_| {
            let limits: [AccelerationLimits; N] = std::array::from_fn(|_| {
                let max = uniform(0.1, 2.0);
                AccelerationLimits {
                    max,
                    min: -max,
                    jerk: uniform(0.5, 10.0),
                }
            });
            VelocityInput {
                current: std::array::from_fn(|i| {
                    DofState::new(
                        uniform(-1.0, 1.0),
                        uniform(-1.0, 1.0),
                        uniform(-1.0, 1.0) * limits[i].max,
                    )
                }),
                target_velocity: std::array::from_fn(|_| uniform(-1.0, 1.0)),
                target_acceleration: std::array::from_fn(|i| uniform(-1.0, 1.0) * limits[i].max),
                limits,
                synchronization: Synchronization::Time,
                cycle_time: None,
            }
        })
        .collect()
}

fn ruckig_input(problem: &VelocityInput<N>) -> InputParameter {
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
    input
}

fn planner(c: &mut Criterion) {
    let problems = problems();
    let mut i = 0;
    // Like Ruckig's `calculate`, ours writes into a trajectory the caller owns.
    let mut ours = plan_velocity(&problems[0]).expect("a valid problem");
    c.bench_function("velocity_7dof_ours", |b| {
        b.iter(|| {
            i = (i + 1) & (PROBLEMS - 1);
            black_box(plan_velocity_into(black_box(&problems[i]), &mut ours)).ok();
        })
    });
    let mut inputs: Vec<InputParameter> = problems.iter().map(ruckig_input).collect();
    let mut ruckig = Ruckig::new_offline(N, 0);
    let mut trajectory = RuckigTrajectory::new(N, 0);
    c.bench_function("velocity_7dof_ruckig", |b| {
        b.iter(|| {
            i = (i + 1) & (PROBLEMS - 1);
            black_box(ruckig.calculate(black_box(&mut inputs[i]), &mut trajectory))
        })
    });
    let trajectories: Vec<_> = problems
        .iter()
        .filter_map(|p| plan_velocity(p).ok())
        .collect();
    let mut t = 0.0;
    c.bench_function("velocity_7dof_sample_ours", |b| {
        b.iter(|| {
            i = (i + 1) & (PROBLEMS - 1);
            t += 1e-3;
            if t > 1.0 {
                t = 0.0;
            }
            black_box(trajectories[i % trajectories.len()].at(black_box(t)))
        })
    });
}

/// Time-synchronised 7-DoF position problems: starts whose velocity can stay within its
/// limits, targets with velocity (`target_velocity` 1) or at rest (0).
fn position_problems(target_velocity: f64) -> Vec<PositionInput<N>> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = move |lo: f64, hi: f64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    (0..POSITION_PROBLEMS)
        .map(|_| moderate_problem(&mut uniform, target_velocity))
        .collect()
}

const POSITION_PROBLEMS: usize = 64;

/// Ours and Ruckig's on the same position problems, each into a trajectory it owns (as the
/// velocity interface's are).
fn position_pair(c: &mut Criterion, name: &str, problems: &[PositionInput<N>]) {
    let mut i = 0;
    let mut ours = plan_position(&problems[0]).expect("a valid problem");
    c.bench_function(&format!("{name}_ours"), |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            black_box(plan_position_into(black_box(&problems[i]), &mut ours)).ok();
        })
    });
    let mut inputs: Vec<InputParameter> = problems.iter().map(ruckig_position_input).collect();
    let mut ruckig = Ruckig::new_offline(N, 0);
    let mut trajectory = RuckigTrajectory::new(N, 0);
    c.bench_function(&format!("{name}_ruckig"), |b| {
        b.iter(|| {
            i = (i + 1) % inputs.len();
            black_box(ruckig.calculate(black_box(&mut inputs[i]), &mut trajectory))
        })
    });
}

fn position(c: &mut Criterion) {
    // Targets with velocity (the first benchmark of this interface, kept under its name),
    // targets at rest, and the input distribution of Ruckig's own benchmark.
    position_pair(c, "position_7dof", &position_problems(1.0));
    position_pair(c, "position_at_rest_7dof", &position_problems(0.0));
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x5e1f_ca1e);
    let benchmark: Vec<PositionInput<N>> = (0..POSITION_PROBLEMS)
        .map(|_| ruckig_benchmark(&mut rng))
        .collect();
    position_pair(c, "position_ruckig_inputs_7dof", &benchmark);
}

criterion_group!(benches, planner, position);
criterion_main!(benches);
