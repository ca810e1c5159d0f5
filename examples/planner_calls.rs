//! Plans N seeded 7-DoF velocity-interface motions (or, with `position` after N, time-
//! synchronised position-interface motions), for counting instructions with callgrind:
//! `valgrind --tool=callgrind target/release/examples/planner_calls 10000 [position|ruckig
//! [benchmark]]`; `ruckig` plans the position problems with the `ruckig` crate, for the bar to
//! compare with, and `benchmark` draws them from Ruckig's own benchmark distribution.

use std::hint::black_box;

use rand::SeedableRng;

#[path = "shared/planner_problems.rs"]
#[allow(dead_code)] // Each user takes what it needs.
mod planner_problems;

use selfcal::planner::{
    AccelerationLimits, DofState, PositionInput, Synchronization, VelocityInput, plan_position,
    plan_velocity, plan_velocity_into,
};

fn main() {
    let calls: usize = std::env::args()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or(10_000);
    let mode = std::env::args().nth(2);
    let position = mode.as_deref() == Some("position");
    let ruckig = mode.as_deref() == Some("ruckig");
    // The position problems: the benchmark's (targets with velocity), or Ruckig's own
    // benchmark distribution.
    let ruckig_distribution = std::env::args().nth(3).as_deref() == Some("benchmark");
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x5e1f_ca1e);
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut uniform = move |lo: f64, hi: f64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    let problems: Vec<VelocityInput<7>> = (0..256)
        .map(|_| {
            let limits: [AccelerationLimits; 7] = std::array::from_fn(|_| {
                let max = uniform(0.1, 2.0);
                AccelerationLimits {
                    max,
                    min: -max,
                    jerk: uniform(0.5, 10.0),
                }
            });
            VelocityInput {
                current: std::array::from_fn(|i| {
                    DofState::new(0.0, uniform(-1.0, 1.0), uniform(-1.0, 1.0) * limits[i].max)
                }),
                target_velocity: std::array::from_fn(|_| uniform(-1.0, 1.0)),
                target_acceleration: std::array::from_fn(|i| uniform(-1.0, 1.0) * limits[i].max),
                limits,
                synchronization: Synchronization::Time,
                cycle_time: None,
            }
        })
        .collect();
    let mut total = 0.0;
    let mut position_problem = || {
        if ruckig_distribution {
            planner_problems::ruckig_benchmark(&mut rng)
        } else {
            planner_problems::moderate_problem(&mut uniform, 1.0)
        }
    };
    if ruckig {
        // The same position problems, planned by Ruckig: its instruction count is the bar.
        let mut inputs: Vec<ruckig::InputParameter> = (0..64)
            .map(|_| planner_problems::ruckig_position_input(&position_problem()))
            .collect();
        let mut planner = ruckig::Ruckig::new_offline(7, 0);
        let mut trajectory = ruckig::Trajectory::new(7, 0);
        for i in 0..calls {
            if let ruckig::Result::Working | ruckig::Result::Finished =
                black_box(planner.calculate(black_box(&mut inputs[i & 63]), &mut trajectory))
            {
                total += trajectory.get_duration();
            }
        }
        println!("{calls} Ruckig position plans, total duration {total}");
        return;
    }
    if position {
        let problems: Vec<PositionInput<7>> = (0..64).map(|_| position_problem()).collect();
        for i in 0..calls {
            if let Ok(trajectory) = black_box(plan_position(black_box(&problems[i & 63]))) {
                total += trajectory.duration;
            }
        }
        println!("{calls} position plans, total duration {total}");
        return;
    }
    let mut trajectory = plan_velocity(&problems[0]).expect("a valid problem");
    for i in 0..calls {
        if black_box(plan_velocity_into(
            black_box(&problems[i & 255]),
            &mut trajectory,
        ))
        .is_ok()
        {
            total += trajectory.duration;
        }
    }
    println!("{calls} plans, total duration {total}");
}
