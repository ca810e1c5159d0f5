//! Problems an independent comparison against Ruckig 0.19.4 found ours unsolved or longer on
//! (issue 25), each as `p0 v0 a0 pf vf af vMax vMin aMax aMin jMax` per DoF, against Ruckig
//! on the same problem.

mod common;

use selfcal::planner::position::PositionLimits;
use selfcal::planner::{
    AccelerationLimits, DofState, PositionInput, Synchronization, plan_position,
};

fn dof(row: [f64; 11]) -> (DofState, DofState, PositionLimits) {
    let [p0, v0, a0, pf, vf, af, v_max, v_min, a_max, a_min, jerk] = row;
    (
        DofState::new(p0, v0, a0),
        DofState::new(pf, vf, af),
        PositionLimits {
            max_velocity: v_max,
            min_velocity: v_min,
            acceleration: AccelerationLimits {
                max: a_max,
                min: a_min,
                jerk,
            },
        },
    )
}

fn input<const N: usize>(rows: [[f64; 11]; N]) -> PositionInput<N> {
    let dofs = rows.map(dof);
    PositionInput {
        current: dofs.map(|d| d.0),
        target: dofs.map(|d| d.1),
        limits: dofs.map(|d| d.2),
        synchronization: Synchronization::Time,
    }
}

/// Ours solves it, reaches the target, and lasts as long as Ruckig's (1e-9 relative).
fn as_ruckig<const N: usize>(rows: [[f64; 11]; N]) {
    let problem = input(rows);
    let theirs = common::ruckig_position_duration(&problem, ruckig::Synchronization::Time)
        .expect("Ruckig solves it");
    let ours = plan_position(&problem).unwrap_or_else(|e| panic!("{e} (Ruckig: {theirs} s)"));
    let duration = ours.duration;
    let relative = (duration - theirs).abs() / theirs;
    assert!(relative < 1e-9, "ours {duration} s, Ruckig {theirs} s");
    for (i, target) in problem.target.iter().enumerate() {
        let end = ours.at(duration)[i].0;
        let scale = target.position.abs().max(1.0);
        assert!(
            (end.position - target.position).abs() < 1e-8 * scale,
            "{i}: {end:?}"
        );
        assert!((end.velocity - target.velocity).abs() < 1e-8 * target.velocity.abs().max(1.0));
    }
}

/// Was 1.1773 s, Ruckig 1.0123 s. The second DoF (a brake, then to -vMax) is feasible at
/// 1.0123 s through a profile none of the prescribed-duration families had: jerk -J to the
/// minimum acceleration, a plateau there, +J to -10.56, a hold at that (non-zero, non-limit)
/// acceleration, +J to zero at -vMax (Ruckig's 7-phase shape with a constant-acceleration
/// middle phase; `search::LastHeld` now). Without it, its candidates 0.94028 s and 1.1773 s
/// read as a blocked interval.
#[test]
fn a_brake_towards_a_target_at_the_velocity_limit_is_time_optimal() {
    as_ruckig([
        [
            0.8206229487386176,
            1.3918565443665334,
            -4.277917092551991,
            -0.4484322175876474,
            -0.8156623896214557,
            5.408914215634285,
            2.3491185295210477,
            -2.3491185295210477,
            7.418225002079446,
            -7.418225002079446,
            412.6885171578624,
        ],
        [
            -1.8436276379195593,
            3.702458283436465,
            9.226272586877663,
            -1.1527179236630898,
            -3.911323916399679,
            0.0,
            3.911323916399679,
            -3.911323916399679,
            16.72507086803376,
            -16.72507086803376,
            62.297746514061295,
        ],
    ]);
}

/// No candidate: the closed form's root ended 2e-11 from the target, where the tolerance was
/// 1e-12 of the start's and target's positions (3 mm) while the profile swings 29 km out and
/// back (`time_optimal::root_tolerance` scales with the excursions now).
#[test]
fn a_long_motion_at_small_limits_is_solved() {
    as_ruckig([[
        0.00039773013655742943,
        92.32266914193917,
        1.3100598056601667,
        -0.0025194289366471346,
        -321.34078468408654,
        1.2978373591310761,
        646.2174081479728,
        -646.2174081479728,
        1.755719059977061,
        -1.755719059977061,
        5.99290532173124,
    ]]);
}

/// No candidate: the limits lie far beyond the motion, so the peak's polynomial was searched
/// over [0, 1e9] for a root at 0.25, and the root finder's Newton steps leapt between the
/// bracket's ends until its budget ran out (`roots::bracketed_of` bisects now when two steps
/// do not halve the bracket).
#[test]
fn a_tiny_displacement_at_a_tiny_jerk_is_solved() {
    as_ruckig([[
        -510.48691282133063,
        -8.973474654009843e-10,
        -3.418168426025929e-8,
        -510.48691292093287,
        4.256588126531449e-9,
        4.108790640678591e-8,
        1.271059505817711,
        -1.271059505817711,
        0.759728734685957,
        -0.759728734685957,
        0.003589113611907436,
    ]]);
}

/// Whether every DoF of a plan ends at its target (to 1e-8 of the positions and speeds
/// involved) and keeps its velocity and acceleration limits (to 1e-9 of them) after its
/// brake, at 10,000 points and every phase boundary.
fn valid<const N: usize>(
    plan: &selfcal::planner::Trajectory<N>,
    problem: &PositionInput<N>,
) -> bool {
    (0..N).all(|i| {
        let (start, target, limits) = (&problem.current[i], &problem.target[i], &problem.limits[i]);
        let end = plan.at(plan.duration)[i].0;
        let scale =
            start.position.abs() + target.position.abs() + limits.max_velocity * plan.duration;
        let reached = (end.position - target.position).abs() <= 1e-8 * scale
            && (end.velocity - target.velocity).abs() <= 1e-8 * limits.max_velocity
            && (end.acceleration - target.acceleration).abs() <= 1e-8 * limits.acceleration.max;
        let braking = selfcal::planner::position::brake(start, limits);
        let brake_end: f64 = braking.iter().map(|phase| phase.1).sum();
        let within = |t: f64| {
            let state = plan.at(t)[i].0;
            // Until the brake ends the start may be outside its limits.
            t <= brake_end
                || (state.velocity.abs() <= limits.max_velocity * (1.0 + 1e-9)
                    && state.acceleration.abs() <= limits.acceleration.max * (1.0 + 1e-9))
        };
        let mut boundary = 0.0;
        let boundaries = plan.profiles[i].phases().iter().all(|phase| {
            boundary += phase.duration;
            within(boundary)
        });
        reached && boundaries && (0..=10_000).all(|k| within(plan.duration * f64::from(k) / 1e4))
    })
}

/// 1-DoF problems at every scale Ruckig accepts: limits log-uniform over 1e-3..1e3 (each on
/// its own), displacements over 1e-9..1e6, start and target velocities and accelerations up
/// to the limits (a brake first where the start needs one), targets within them, against
/// Ruckig: a plan of another duration counts unless it is shorter and valid (Ruckig's miss).
fn at_every_scale(cases: u32, seed: u64) -> Tally {
    use proptest::prelude::*;
    let log = |lo: f64, hi: f64| (lo.log10()..hi.log10()).prop_map(|e: f64| 10f64.powf(e));
    let tally = std::cell::Cell::new(Tally::default());
    let strategy = (
        (log(1e-3, 1e3), log(1e-3, 1e3), log(1e-3, 1e3)),
        (log(1e-9, 1e6), prop::bool::ANY, -1e3..1e3f64),
        (-1.0..1.0f64, -1.0..1.0f64, -0.9..0.9f64, -0.9..0.9f64),
    );
    common::runner(cases, seed)
        .run(
            &strategy,
            |((v_max, a_max, jerk), (distance, backwards, p0), (v0, a0, vf, af))| {
                let pf = p0 + if backwards { -distance } else { distance };
                let (vf, af) = (vf * v_max, af * a_max);
                // A target the velocity must leave its limits to reach is no problem at all.
                if (vf - af * af.abs() / (2.0 * jerk)).abs() > v_max {
                    return Ok(());
                }
                let row = symmetric_row(
                    (p0, v0 * v_max, a0 * a_max),
                    (pf, vf, af),
                    (v_max, a_max, jerk),
                );
                compare_with_ruckig([row], Compare::AnyDifferenceButValidShorter, &tally);
                Ok(())
            },
        )
        .unwrap();
    tally.get()
}

#[test]
fn one_dof_problems_at_every_scale_are_solved_as_ruckig_solves_them() {
    let tally = at_every_scale(3_000, 25);
    println!("{tally:?}");
    assert_eq!((tally.unsolved, tally.worse), (0, 0));
}

/// Problems Ruckig solves, those ours leaves unsolved, and those ours plans longer than
/// Ruckig's (or, for [`Compare::AnyDifference`], of another duration), by more than 1e-9.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Tally {
    solved: u32,
    unsolved: u32,
    worse: u32,
}

#[derive(Clone, Copy, PartialEq)]
enum Compare {
    Longer,
    AnyDifference,
    /// Another duration, unless ours is shorter and [`valid`]: then Ruckig's plan is the
    /// longer one, and counted for no one.
    AnyDifferenceButValidShorter,
}

/// A DoF's row with symmetric limits.
fn symmetric_row(
    (p0, v0, a0): (f64, f64, f64),
    (pf, vf, af): (f64, f64, f64),
    (v_max, a_max, jerk): (f64, f64, f64),
) -> [f64; 11] {
    [p0, v0, a0, pf, vf, af, v_max, -v_max, a_max, -a_max, jerk]
}

/// Plans `rows` time-synchronised, ours and Ruckig's, into `tally` (each failure printed).
fn compare_with_ruckig<const N: usize>(
    rows: [[f64; 11]; N],
    compare: Compare,
    tally: &std::cell::Cell<Tally>,
) {
    let problem = input(rows);
    let Some(theirs) = common::ruckig_position_duration(&problem, ruckig::Synchronization::Time)
    else {
        return;
    };
    let mut count = tally.get();
    count.solved += 1;
    match plan_position(&problem) {
        Err(e) => {
            count.unsolved += 1;
            println!("unsolved ({e}): {rows:?}; Ruckig {theirs} s");
        }
        Ok(ours) => {
            let excess = (ours.duration - theirs) / theirs;
            let worse = match compare {
                Compare::Longer => excess > 1e-9,
                Compare::AnyDifference => excess.abs() > 1e-9,
                Compare::AnyDifferenceButValidShorter => {
                    excess > 1e-9 || (excess < -1e-9 && !valid(&ours, &problem))
                }
            };
            if worse {
                count.worse += 1;
                println!("ours {} s, Ruckig {theirs} s: {rows:?}", ours.duration);
            } else if excess.abs() > 1e-9 {
                println!(
                    "ours {} s, shorter and valid; Ruckig {theirs} s: {rows:?}",
                    ours.duration
                );
            }
        }
    }
    tally.set(count);
}

/// `N`-DoF time-synchronised problems over many scales (each DoF drawn as in
/// [`at_every_scale`], its limits over 0.1..100 and its displacement up to 100, mixed across
/// the DoFs; Ruckig refuses plans longer than its numerical limits, and the slowest DoF of
/// several at every scale would almost always be one), against Ruckig.
fn synchronised_at_every_scale<const N: usize>(cases: u32, seed: u64) -> Tally {
    use proptest::prelude::*;
    let log = |lo: f64, hi: f64| (lo.log10()..hi.log10()).prop_map(|e: f64| 10f64.powf(e));
    let tally = std::cell::Cell::new(Tally::default());
    let one = (
        (log(1e-1, 1e2), log(1e-1, 1e2), log(1e-1, 1e3)),
        (log(1e-9, 1e2), prop::bool::ANY, -1e3..1e3f64),
        (-1.0..1.0f64, -1.0..1.0f64, -0.9..0.9f64, -0.9..0.9f64),
    );
    common::runner(cases, seed)
        .run(&proptest::collection::vec(one, N), |dofs| {
            let mut rows = [[0.0; 11]; N];
            for (row, ((v_max, a_max, jerk), (distance, backwards, p0), (v0, a0, vf, af))) in
                rows.iter_mut().zip(dofs)
            {
                let pf = p0 + if backwards { -distance } else { distance };
                let (vf, af) = (vf * v_max, af * a_max);
                if (vf - af * af.abs() / (2.0 * jerk)).abs() > v_max {
                    return Ok(());
                }
                *row = symmetric_row(
                    (p0, v0 * v_max, a0 * a_max),
                    (pf, vf, af),
                    (v_max, a_max, jerk),
                );
            }
            compare_with_ruckig(rows, Compare::AnyDifference, &tally);
            Ok(())
        })
        .unwrap();
    tally.get()
}

#[test]
fn synchronised_problems_at_every_scale() {
    let three = synchronised_at_every_scale::<3>(2_000, 26);
    let seven = synchronised_at_every_scale::<7>(500, 27);
    println!("3 DoFs {three:?}, 7 DoFs {seven:?}");
    for tally in [three, seven] {
        assert_eq!((tally.unsolved, tally.worse), (0, 0));
    }
}

/// Brakes towards targets at the velocity limits, the class of the first example: each DoF
/// with iiwa-like limits, a start outside them (velocity up to 1.2 times its limit,
/// acceleration up to 1.5 times) and a target velocity at -vMax, +vMax or inside, zero
/// target acceleration where at a limit; 2 and 3 DoFs, time-synchronised, against Ruckig.
#[test]
fn brakes_towards_targets_at_the_velocity_limits_are_as_fast_as_ruckigs() {
    fn tally<const N: usize>(cases: u32, seed: u64) -> Tally {
        let tally = std::cell::Cell::new(Tally::default());
        let one = (
            (1.0..4.0f64, 5.0..20.0f64, 50.0..500.0f64),
            (-2.0..2.0f64, -1.2..1.2f64, -1.5..1.5f64),
            (-2.0..2.0f64, 0usize..3, -0.9..0.9f64),
        );
        common::runner(cases, seed)
            .run(&proptest::collection::vec(one, N), |dofs| {
                let mut rows = [[0.0; 11]; N];
                for (row, ((v_max, a_max, jerk), (p0, v0, a0), (pf, kind, inside))) in
                    rows.iter_mut().zip(dofs)
                {
                    let vf = match kind {
                        0 => -v_max,
                        1 => v_max,
                        _ => inside * v_max,
                    };
                    *row = symmetric_row(
                        (p0, v0 * v_max, a0 * a_max),
                        (pf, vf, 0.0),
                        (v_max, a_max, jerk),
                    );
                }
                compare_with_ruckig(rows, Compare::Longer, &tally);
                Ok(())
            })
            .unwrap();
        tally.get()
    }
    let two = tally::<2>(3_000, 28);
    let three = tally::<3>(2_000, 29);
    println!("2 DoFs {two:?}, 3 DoFs {three:?}");
    for tally in [two, three] {
        assert_eq!((tally.unsolved, tally.worse), (0, 0));
    }
}

#[test]
#[ignore = "a million problems: run by hand, figures in docs/PERFORMANCE.md"]
fn a_million_one_dof_problems_at_every_scale() {
    let tally = at_every_scale(1_000_000, 30);
    println!("{tally:?}");
    assert_eq!((tally.unsolved, tally.worse), (0, 0));
}

/// No candidate: the start's coast velocity lies 4,000 times past the velocity limit, so its
/// brake passes -1,057 m/s on the way to a limit of 0.264, and the rounding of those left the
/// brake's end a hair past the limit, where no profile keeps it (`brake::braked_state` takes
/// such rounding off now). Ruckig: 52,179 s.
#[test]
fn a_brake_from_far_past_the_limits_is_solved() {
    as_ruckig([[
        -322.8086879513433,
        0.11816860715913845,
        -393.19777175419233,
        5623.135802105283,
        -0.13851772722675498,
        -5.9081616935269645,
        0.264039883052547,
        -0.264039883052547,
        516.3546230242512,
        -516.3546230242512,
        73.0273158423746,
    ]]);
}
