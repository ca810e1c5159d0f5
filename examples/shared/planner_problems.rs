//! Seeded 7-DoF position problems and their Ruckig inputs, shared by the planner benchmark
//! (`benches/planner.rs`), the planner examples and the planner tests (`tests/common`) through
//! `#[path]`, so all of them measure the same distribution and ask Ruckig the same way.

use rand::RngExt;
use rand::rngs::SmallRng;
use rand_distr::{Distribution, Normal};
use ruckig::InputParameter;
use selfcal::planner::position::PositionLimits;
use selfcal::planner::{DofState, PositionInput, Synchronization};

pub const N: usize = 7;

/// A time-synchronised problem whose starts can keep their velocity within its limits and
/// whose targets have velocity up to `target_velocity` times 0.7 of the limit (0: at rest),
/// from `uniform(lo, hi)` draws.
pub fn moderate_problem(
    uniform: &mut impl FnMut(f64, f64) -> f64,
    target_velocity: f64,
) -> PositionInput<N> {
    let dofs: [(DofState, DofState, PositionLimits); N] = std::array::from_fn(|_| {
        loop {
            // Symmetric: the `ruckig` crate's minimum limits default to the negated maximum.
            let limits =
                PositionLimits::symmetric(uniform(0.5, 3.0), uniform(0.5, 3.0), uniform(1.0, 10.0));
            let (v_max, a_max) = (limits.max_velocity, limits.acceleration.max);
            let start = DofState::new(
                uniform(-2.0, 2.0),
                0.7 * v_max * uniform(-1.0, 1.0),
                0.7 * a_max * uniform(-1.0, 1.0),
            );
            let target = DofState::new(
                uniform(-2.0, 2.0),
                target_velocity * 0.7 * v_max * uniform(-1.0, 1.0),
                0.0,
            );
            if start.coast_velocity(limits.acceleration.jerk).abs() < v_max {
                break (start, target, limits);
            }
        }
    });
    PositionInput {
        current: dofs.map(|d| d.0),
        target: dofs.map(|d| d.1),
        limits: dofs.map(|d| d.2),
        synchronization: Synchronization::Time,
    }
}

/// The same problem as Ruckig's input (Ruckig's default synchronisation, time; its minimum
/// limits the negated maximum ones). The planner tests use it too (`tests/common`).
pub fn ruckig_position_input<const M: usize>(problem: &PositionInput<M>) -> InputParameter {
    let mut input = InputParameter::new(M);
    input.current_position = problem.current.iter().map(|s| s.position).collect();
    input.current_velocity = problem.current.iter().map(|s| s.velocity).collect();
    input.current_acceleration = problem.current.iter().map(|s| s.acceleration).collect();
    input.target_position = problem.target.iter().map(|s| s.position).collect();
    input.target_velocity = problem.target.iter().map(|s| s.velocity).collect();
    input.target_acceleration = problem.target.iter().map(|s| s.acceleration).collect();
    input.max_velocity = problem.limits.iter().map(|l| l.max_velocity).collect();
    input.max_acceleration = problem.limits.iter().map(|l| l.acceleration.max).collect();
    input.max_jerk = problem.limits.iter().map(|l| l.acceleration.jerk).collect();
    input
}

/// The input distribution of Ruckig's benchmark: positions normal with sigma 4, current and
/// target velocities and accelerations normal with sigma 0.8, every limit uniform in
/// [0.1, 12]; targets that no motion within the limits can reach are drawn again, starts are
/// left as drawn (brakes included).
pub fn ruckig_benchmark(rng: &mut SmallRng) -> PositionInput<N> {
    let position = Normal::new(0.0, 4.0).expect("a valid normal distribution");
    let dynamic = Normal::new(0.0, 0.8).expect("a valid normal distribution");
    let dofs: [(DofState, DofState, PositionLimits); N] = std::array::from_fn(|_| {
        loop {
            let limits = PositionLimits::symmetric(
                rng.random_range(0.1..12.0),
                rng.random_range(0.1..12.0),
                rng.random_range(0.1..12.0),
            );
            let start = DofState::new(
                position.sample(rng),
                dynamic.sample(rng),
                dynamic.sample(rng),
            );
            let target = DofState::new(
                position.sample(rng),
                dynamic.sample(rng),
                dynamic.sample(rng),
            );
            let arriving = target.arrival_velocity(limits.acceleration.jerk);
            let reachable = target.velocity.abs() <= limits.max_velocity
                && arriving.abs() <= limits.max_velocity
                && target.acceleration.abs() <= limits.acceleration.max;
            if reachable {
                break (start, target, limits);
            }
        }
    });
    input(dofs)
}

fn input(dofs: [(DofState, DofState, PositionLimits); N]) -> PositionInput<N> {
    PositionInput {
        current: dofs.map(|d| d.0),
        target: dofs.map(|d| d.1),
        limits: dofs.map(|d| d.2),
        synchronization: Synchronization::Time,
    }
}
