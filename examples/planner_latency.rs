//! Calculation time per time-synchronised 7-DoF position plan, ours and Ruckig's (the `ruckig`
//! crate, offline calculation) alternating problem by problem, on three seeded distributions:
//! mean, median, p99 and max over every call, the problems either side fails, and how many
//! durations agree (1e-9 relative).
//!
//! ```text
//! cargo run --release --example planner_latency [problems per distribution, default 2000]
//! ```
//!
//! The distributions: targets at rest; targets with velocity; and the input distribution of
//! Ruckig's own benchmark (positions normal with sigma 4, current and target velocities and
//! accelerations normal with sigma 0.8, every limit uniform in [0.1, 12]; targets that no motion
//! within the limits can reach are drawn again, starts are left as drawn, brakes included).
//! Limits are symmetric: the `ruckig` crate's minimum limits default to the negated maximum.

use std::hint::black_box;

use std::time::{Duration, Instant};

use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use ruckig::{InputParameter, Ruckig, Trajectory};
use selfcal::planner::{PositionInput, plan_position, plan_position_into};

#[path = "shared/planner_problems.rs"]
mod planner_problems;
use planner_problems::{N, moderate_problem, ruckig_benchmark, ruckig_position_input};

const ROUNDS: usize = 3;

/// Mean, median, p99 and max of the calls, in microseconds.
fn summary(times: &mut [Duration]) -> String {
    times.sort_unstable();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let mean = times.iter().map(|&d| us(d)).sum::<f64>() / times.len() as f64;
    let at = |q: f64| us(times[((times.len() - 1) as f64 * q).round() as usize]);
    format!(
        "mean {mean:8.2} us  p50 {:8.2} us  p99 {:8.2} us  max {:8.2} us",
        at(0.5),
        at(0.99),
        at(1.0)
    )
}

fn main() {
    let problems: usize = std::env::args()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or(2000);
    let mut rng = SmallRng::seed_from_u64(0x5e1f_ca1e);
    let distributions: [(&str, Vec<PositionInput<N>>); 3] = [
        (
            "targets at rest",
            (0..problems)
                .map(|_| moderate_problem(&mut |lo, hi| rng.random_range(lo..hi), 0.0))
                .collect(),
        ),
        (
            "targets with velocity",
            (0..problems)
                .map(|_| moderate_problem(&mut |lo, hi| rng.random_range(lo..hi), 1.0))
                .collect(),
        ),
        (
            "Ruckig's benchmark distribution",
            (0..problems).map(|_| ruckig_benchmark(&mut rng)).collect(),
        ),
    ];
    let mut ruckig = Ruckig::new_offline(N, 0);
    let mut trajectory = Trajectory::new(N, 0);
    // Ours, like Ruckig's, into a trajectory the caller owns.
    let mut plan = plan_position(&distributions[0].1[0]).expect("a valid problem");
    for (name, inputs) in &distributions {
        let mut ruckig_inputs: Vec<InputParameter> =
            inputs.iter().map(ruckig_position_input).collect();
        let (mut ours, mut theirs) = (Vec::new(), Vec::new());
        let (mut ours_failed, mut theirs_failed, mut equal, mut differ) = (0, 0, 0, 0);
        for round in 0..ROUNDS {
            for (problem, ruckig_problem) in inputs.iter().zip(&mut ruckig_inputs) {
                let start = Instant::now();
                let planned = black_box(plan_position_into(black_box(problem), &mut plan));
                ours.push(start.elapsed());
                let start = Instant::now();
                let result =
                    black_box(ruckig.calculate(black_box(ruckig_problem), &mut trajectory));
                theirs.push(start.elapsed());
                if round > 0 {
                    continue;
                }
                let their_duration =
                    matches!(result, ruckig::Result::Working | ruckig::Result::Finished)
                        .then(|| trajectory.get_duration());
                match (&planned, their_duration) {
                    (Err(_), _) => ours_failed += 1,
                    (_, None) => theirs_failed += 1,
                    (Ok(()), Some(duration)) => {
                        if (plan.duration - duration).abs() <= 1e-9 * duration.max(1e-9) {
                            equal += 1;
                        } else {
                            differ += 1;
                            if differ <= 10 {
                                println!(
                                    "  differ: ours {} s, Ruckig's {duration} s ({:+.3e} relative): {problem:?}",
                                    plan.duration,
                                    (plan.duration - duration) / duration
                                );
                            }
                        }
                    }
                }
            }
        }
        println!("{name}, {problems} problems x {ROUNDS} rounds:");
        println!("  selfcal plan_position    {}", summary(&mut ours));
        println!("  ruckig  calculate        {}", summary(&mut theirs));
        println!(
            "  durations equal on {equal}, differ on {differ}; unsolved: ours {ours_failed}, Ruckig's {theirs_failed}"
        );
    }
}
