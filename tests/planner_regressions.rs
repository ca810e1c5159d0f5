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
    let one = (
        (1.0..4.0f64, 5.0..20.0f64, 50.0..500.0f64),
        (-2.0..2.0f64, -1.2..1.2f64, -1.5..1.5f64),
        (-2.0..2.0f64, 0usize..3, -0.9..0.9f64),
    );
    type Drawn = ((f64, f64, f64), (f64, f64, f64), (f64, usize, f64));
    let row = |((v_max, a_max, jerk), (p0, v0, a0), (pf, kind, inside)): Drawn| {
        let vf = match kind {
            0 => -v_max,
            1 => v_max,
            _ => inside * v_max,
        };
        let start = (p0, v0 * v_max, a0 * a_max);
        Some(symmetric_row(start, (pf, vf, 0.0), (v_max, a_max, jerk)))
    };
    let two = none_longer_on::<2, _>(3_000, 28, one.clone(), row);
    let three = none_longer_on::<3, _>(2_000, 29, one, row);
    println!("2 DoFs {two:?}, 3 DoFs {three:?}");
    for tally in [two, three] {
        assert_eq!((tally.unsolved, tally.worse), (0, 0));
    }
}

/// `cases` time-synchronised `N`-DoF problems against Ruckig, each DoF's row drawn from `one`
/// by `row` (`None`: a DoF no motion can bring to its target, and the problem is skipped),
/// tallied as [`Compare::Longer`].
fn none_longer_on<const N: usize, S: proptest::strategy::Strategy>(
    cases: u32,
    seed: u64,
    one: S,
    row: impl Fn(S::Value) -> Option<[f64; 11]>,
) -> Tally
where
    S::Value: Clone + std::fmt::Debug,
{
    let tally = std::cell::Cell::new(Tally::default());
    common::runner(cases, seed)
        .run(&proptest::collection::vec(one, N), |dofs| {
            let mut rows = [[0.0; 11]; N];
            for (slot, dof) in rows.iter_mut().zip(dofs) {
                let Some(drawn) = row(dof) else {
                    return Ok(());
                };
                *slot = drawn;
            }
            compare_with_ruckig(rows, Compare::Longer, &tally);
            Ok(())
        })
        .unwrap();
    tally.get()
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

/// Seven of 1,200,000 problems of Ruckig's benchmark distribution (`cargo run --release
/// --example planner_latency 1200000`, 2026-12-22) on which ours is longer than Ruckig's, by
/// 0.17% to 18.7%; the earlier runs of 2,000 and 20,000 problems never drew one. Each is
/// `p0 v0 a0 pf vf af vMax vMin aMax aMin jMax` per DoF.
const SEVEN_LONGER: [[[f64; 11]; 7]; 7] = [
    // ours 7.5867486197590335 s, Ruckig 7.305277292676678 s
    [
        [
            -0.800062647350299,
            2.8486076590846126,
            0.7139808570911073,
            12.225112644976527,
            -0.28762776380024474,
            0.05186461113100064,
            7.663900283552613,
            -7.663900283552613,
            7.965645056666157,
            -7.965645056666157,
            11.501806482199486,
        ],
        [
            -2.174107093028023,
            -0.018536133363007933,
            -1.830307558467575,
            -0.46162318237127103,
            1.3796754979411743,
            1.8570229759875465,
            4.117373997646604,
            -4.117373997646604,
            4.420333439257174,
            -4.420333439257174,
            6.474944256508327,
        ],
        [
            1.9264217529360528,
            -0.6867994832662755,
            0.325594222437683,
            -0.7156306100449025,
            -0.04098517499123124,
            0.5211404210555461,
            11.454467468923573,
            -11.454467468923573,
            11.810968490872481,
            -11.810968490872481,
            7.241181637210634,
        ],
        [
            -0.5507809866347493,
            0.9539361759851593,
            0.2802344945571647,
            -5.269757921759541,
            1.0106627877730576,
            0.4470878605143558,
            2.407123993601696,
            -2.407123993601696,
            8.327535798340817,
            -8.327535798340817,
            0.9475123733254576,
        ],
        [
            -5.073530453272968,
            -0.7002297827374292,
            -0.23975868053851646,
            -3.5023493222439734,
            -0.5600201914855102,
            -0.14005555488705637,
            9.838589983671762,
            -9.838589983671762,
            10.285068365124552,
            -10.285068365124552,
            10.313279793661128,
        ],
        [
            0.29795727885338563,
            1.0696966971534658,
            0.5523959174673783,
            2.027234721010454,
            -0.9786290691748711,
            0.23535574908180182,
            6.339412953913281,
            -6.339412953913281,
            0.43805414665575426,
            -0.43805414665575426,
            0.7129959560424395,
        ],
        [
            3.5787178772630788,
            -0.07603720234827964,
            0.03709527283532474,
            -2.6795914419372355,
            0.8764713945600401,
            1.6128842226278541,
            2.3583130523671705,
            -2.3583130523671705,
            3.934829426292256,
            -3.934829426292256,
            10.474727208939886,
        ],
    ],
    // ours 6.320934061200243 s, Ruckig 5.675545080447199 s
    [
        [
            -0.5674401308789538,
            -0.09619528027697316,
            -1.6599188829430607,
            -3.4552868282746223,
            1.5959072386963582,
            0.5026699709228565,
            3.3245937936035954,
            -3.3245937936035954,
            1.5768573277485534,
            -1.5768573277485534,
            0.9623466677178265,
        ],
        [
            6.158693850645274,
            1.0448815791855688,
            0.623775165885382,
            -2.9094353000358586,
            -1.1899366602892416,
            0.2536358988341162,
            8.320451612704035,
            -8.320451612704035,
            7.966771096235539,
            -7.966771096235539,
            11.510327895005469,
        ],
        [
            6.677125542852826,
            -0.6773183526093947,
            0.0119373942671448,
            5.679270918606345,
            -0.36665590240601803,
            -0.7644581633511324,
            6.713051553766251,
            -6.713051553766251,
            11.474663482175368,
            -11.474663482175368,
            1.075651540174708,
        ],
        [
            0.43404410656353903,
            0.9261775033039541,
            0.9873364214660856,
            -2.9642585106289605,
            -0.03447134216211506,
            -1.4132746733964456,
            4.680745371746398,
            -4.680745371746398,
            11.419648634154246,
            -11.419648634154246,
            8.079779166851734,
        ],
        [
            2.326635556697388,
            0.6299994437413392,
            -0.4556343434887846,
            -0.6127696122382135,
            -0.4655607890412813,
            0.19028035586491698,
            7.980433623478404,
            -7.980433623478404,
            0.9938597272985932,
            -0.9938597272985932,
            9.51150002291376,
        ],
        [
            5.041868095154616,
            0.38972536641127115,
            1.1131933937638914,
            -4.602613875755732,
            -0.9499692258529726,
            1.1956040246711999,
            8.189094350447174,
            -8.189094350447174,
            6.057266320454056,
            -6.057266320454056,
            1.8747116073971604,
        ],
        [
            2.4549336510380897,
            0.1478068324219957,
            0.9434385308352312,
            3.459688722732165,
            -0.296297150284404,
            -0.032609343756945165,
            10.908983269387218,
            -10.908983269387218,
            2.642706399720453,
            -2.642706399720453,
            2.968858233016953,
        ],
    ],
    // ours 8.027710994797618 s, Ruckig 7.753696271473276 s
    [
        [
            -2.7711577154392892,
            -1.5773109508169814,
            1.913088062223388,
            -2.8962583252528016,
            -1.4152703217247766,
            -0.4651383319020117,
            4.964446702810905,
            -4.964446702810905,
            0.5950401324507271,
            -0.5950401324507271,
            0.7102590522156262,
        ],
        [
            -1.4564622525756328,
            1.3267254522183967,
            0.2772482702568179,
            -8.281397281977869,
            0.46088645665914996,
            0.47822512559957553,
            5.782069080486881,
            -5.782069080486881,
            8.898385264513383,
            -8.898385264513383,
            3.7652214534011805,
        ],
        [
            6.888505219182603,
            -0.20140352963233368,
            0.8344991145479457,
            2.204531230836047,
            -0.1998067521542385,
            -0.267034054959391,
            3.7087550974027663,
            -3.7087550974027663,
            8.7596680641084,
            -8.7596680641084,
            11.400811351577198,
        ],
        [
            6.091189796371301,
            -0.4351156560276745,
            0.6673285876478838,
            2.6162324732433966,
            -0.19216673667522968,
            -0.5789663433086092,
            4.55880505849659,
            -4.55880505849659,
            5.044546342505116,
            -5.044546342505116,
            8.47377442973491,
        ],
        [
            -0.663370996836517,
            0.5964672357146319,
            0.4693395415200848,
            5.211132030857515,
            0.49592624243085714,
            0.05670545886962783,
            4.37714355927123,
            -4.37714355927123,
            8.743065725475635,
            -8.743065725475635,
            5.057715044011175,
        ],
        [
            0.5659625873544644,
            -0.22360323887568262,
            0.26327003441382846,
            -1.9827875165239675,
            0.07351407049792906,
            -0.6675511734446878,
            9.411838658294325,
            -9.411838658294325,
            0.695056727962394,
            -0.695056727962394,
            0.5703231914524615,
        ],
        [
            5.938208747180844,
            -0.5545492113061063,
            -1.0732720148517714,
            3.399603013529857,
            1.3759038340808116,
            0.3784362566364663,
            2.458209953432319,
            -2.458209953432319,
            11.670665973893449,
            -11.670665973893449,
            3.594205581828246,
        ],
    ],
    // ours 6.93294925311797 s, Ruckig 6.27278785893526 s
    [
        [
            -4.066290724448759,
            0.5340152434915554,
            0.8132582921432162,
            -0.2807973019507219,
            -0.8681797800584117,
            -0.09990056294088617,
            8.158510551498553,
            -8.158510551498553,
            6.463746842388173,
            -6.463746842388173,
            8.650639786097335,
        ],
        [
            3.8595307483302426,
            -1.478385003638437,
            -1.5727498859874571,
            -1.8033705240936098,
            0.8385672705421678,
            -0.7227686418842002,
            9.089141412612058,
            -9.089141412612058,
            1.1301995335942818,
            -1.1301995335942818,
            1.2044698885876284,
        ],
        [
            4.413329426440832,
            0.06585508943299999,
            -1.3791726940513307,
            2.6140787388558064,
            1.397880725837358,
            -1.258661409766047,
            8.239601171532316,
            -8.239601171532316,
            10.933525004593218,
            -10.933525004593218,
            1.4293164967477359,
        ],
        [
            -4.861307989602566,
            0.535759963212416,
            0.7184754646963384,
            3.7750565263295495,
            -0.27437602096634084,
            0.7903201529612048,
            7.828061240792804,
            -7.828061240792804,
            6.920925616281145,
            -6.920925616281145,
            10.021312545806635,
        ],
        [
            2.223822672294056,
            0.5074206824486005,
            -0.5163973790496603,
            -7.53542715038843,
            0.37938266531475495,
            0.2036862100848044,
            8.33729099011111,
            -8.33729099011111,
            11.200877077034116,
            -11.200877077034116,
            10.225834505467628,
        ],
        [
            -0.684519682717942,
            -1.3567081143868762,
            0.23027430384700778,
            2.315292155930876,
            -0.38710894356591796,
            0.07636225088948191,
            10.662824863980978,
            -10.662824863980978,
            7.365494578156831,
            -7.365494578156831,
            8.651734736463247,
        ],
        [
            3.4637359709714475,
            -1.5871579972308534,
            -0.8979848225190801,
            3.4196464183981425,
            -0.6842884982918209,
            0.6661288726129366,
            0.9875381989285116,
            -0.9875381989285116,
            9.205998596664456,
            -9.205998596664456,
            9.214108489753977,
        ],
    ],
    // ours 6.123999743156236 s, Ruckig 6.089902293886579 s
    [
        [
            -5.291751575038487,
            0.09384347329864431,
            0.15028400529796943,
            -2.4678094481690898,
            0.38494435108613073,
            -0.012377502306082701,
            11.575860713800001,
            -11.575860713800001,
            2.690859070074667,
            -2.690859070074667,
            8.060255454559318,
        ],
        [
            -0.6995176421244342,
            1.3203381658908802,
            0.7745537675181369,
            4.783793822518918,
            -0.5865843321960609,
            1.0880857898425524,
            1.2686046926768975,
            -1.2686046926768975,
            4.708972538171165,
            -4.708972538171165,
            3.318689820530722,
        ],
        [
            -5.081823790149823,
            0.9266305402737913,
            1.5429348996549703,
            -2.0831469808483902,
            0.7892857019862218,
            0.4867348084160179,
            8.913341099101654,
            -8.913341099101654,
            4.319232200496785,
            -4.319232200496785,
            3.4189269582285533,
        ],
        [
            0.9104064987393022,
            -0.3869207399811547,
            1.0375032227211172,
            0.6837935380445668,
            -0.7352628724277995,
            0.15054766757906837,
            2.802550802762061,
            -2.802550802762061,
            0.5104562462370754,
            -0.5104562462370754,
            0.6037811438022298,
        ],
        [
            -2.9582096657452195,
            1.5714275546430794,
            -0.7500978859776487,
            -1.3769157596907051,
            -0.8425200195212842,
            -0.5572385755693474,
            6.025594315086374,
            -6.025594315086374,
            8.097297017248636,
            -8.097297017248636,
            4.097682273863132,
        ],
        [
            -4.9297685551134025,
            -0.6782500121529611,
            -0.0029468098104746716,
            -5.864329936003174,
            0.29494699604756375,
            -0.35296081346450314,
            5.477588568906446,
            -5.477588568906446,
            3.5231533584070163,
            -3.5231533584070163,
            5.05891677538602,
        ],
        [
            -2.9811669870827107,
            -0.6425902735541076,
            -0.6460182967808765,
            1.068198751216459,
            -0.19519109748408134,
            -0.01936729554994296,
            6.064938637264625,
            -6.064938637264625,
            6.372573369296919,
            -6.372573369296919,
            3.625878892953232,
        ],
    ],
    // ours 9.00376945670647 s, Ruckig 7.583044961452975 s
    [
        [
            0.9830618207176478,
            -0.4701278737448785,
            0.16968947876212645,
            2.4601360126059775,
            0.5587882435701396,
            -0.1405818111394478,
            10.997593565310964,
            -10.997593565310964,
            11.617743177145158,
            -11.617743177145158,
            0.371664544323728,
        ],
        [
            -0.6265431437715171,
            0.05157344189650728,
            -1.2147712930785286,
            9.526271145712098,
            -0.19156746082385695,
            -0.2158270490134776,
            3.0161195145364554,
            -3.0161195145364554,
            3.5645805745615813,
            -3.5645805745615813,
            1.4107041720142501,
        ],
        [
            1.4026858215338065,
            -0.30378447474323556,
            -0.030568137238390428,
            -2.836137803992466,
            0.14816627436276955,
            -0.014728910013625113,
            11.350639379115622,
            -11.350639379115622,
            9.656051456092952,
            -9.656051456092952,
            11.3329717510289,
        ],
        [
            -0.11910941953851646,
            0.7521123472604948,
            -1.403167622483472,
            -3.5252828058777124,
            1.466761355156663,
            0.7190068132109353,
            8.378916238706822,
            -8.378916238706822,
            1.0665650992513984,
            -1.0665650992513984,
            0.46449846333084144,
        ],
        [
            0.8826057616866428,
            1.839635929923167,
            -0.5324456806101946,
            5.936752726478123,
            -0.8094501649097844,
            0.6983569281704332,
            4.62309462586963,
            -4.62309462586963,
            11.540703659579258,
            -11.540703659579258,
            11.563675066245983,
        ],
        [
            0.2901051530089813,
            0.14829872593891058,
            0.9242698004341485,
            8.10542508449791,
            -0.48144048741640555,
            0.556935308558182,
            11.79144427750779,
            -11.79144427750779,
            7.130117614984518,
            -7.130117614984518,
            2.474072544932335,
        ],
        [
            -2.8670076944323513,
            -0.073560933063211,
            0.18986648917617555,
            -3.7579583268589736,
            -0.058825289122554025,
            -0.3187387155771734,
            0.710485872003621,
            -0.710485872003621,
            11.999040140122602,
            -11.999040140122602,
            9.06364561338165,
        ],
    ],
    // ours 2.775224658220684 s, Ruckig 2.77049622100113 s
    [
        [
            -2.2059946454186328,
            0.5058720355779959,
            -0.9087842823976985,
            1.9544341755121355,
            0.36167417826776976,
            -0.32372253669677753,
            7.43403309621035,
            -7.43403309621035,
            8.849279469847268,
            -8.849279469847268,
            5.952234748671883,
        ],
        [
            -3.1996921631916337,
            0.010359459354683975,
            0.16392827810080998,
            -2.96090918388174,
            0.6988552848272773,
            -1.1701798877903278,
            0.942922274541993,
            -0.942922274541993,
            3.133676330469046,
            -3.133676330469046,
            10.204293829235148,
        ],
        [
            -3.7522262529414623,
            1.1693636758902202,
            0.5602583386731345,
            -2.6836946330284577,
            0.055921378584242,
            -0.04877328760149967,
            7.6907234879864435,
            -7.6907234879864435,
            7.319941712703385,
            -7.319941712703385,
            3.7478477396810095,
        ],
        [
            7.31975055122017,
            -1.439853047052331,
            0.885175328834116,
            1.3033723281740586,
            -1.2772740665965614,
            -0.7947537156220544,
            5.906662297010467,
            -5.906662297010467,
            3.2136704897515713,
            -3.2136704897515713,
            8.872884359980345,
        ],
        [
            -2.292591366279826,
            0.08212193947955987,
            0.42382128465903257,
            3.153054243059181,
            1.3236309620624085,
            0.3786521277390667,
            8.767360538561555,
            -8.767360538561555,
            6.642765274867418,
            -6.642765274867418,
            5.216283168342846,
        ],
        [
            2.901683623643642,
            -0.9567483849497137,
            -0.11814710022098406,
            0.5659447823416794,
            0.1745303904010863,
            1.7165156571460056,
            5.54501377875766,
            -5.54501377875766,
            7.780591811135054,
            -7.780591811135054,
            9.362029517317563,
        ],
        [
            4.720790165263761,
            -0.5182154532647097,
            -1.6246734193270187,
            4.563177139382961,
            0.9949830291399135,
            -0.28806442202560956,
            8.157387245944655,
            -8.157387245944655,
            1.2218139619981205,
            -1.2218139619981205,
            3.559813705402429,
        ],
    ],
];

/// Each of [`SEVEN_LONGER`] as the pair of DoFs that makes it longer (1-based: the slowest
/// DoF, then the one ours cannot plan at its duration).
const SEVEN_LONGER_PAIRS: [(usize, usize); 7] =
    [(4, 6), (6, 1), (6, 1), (3, 2), (2, 4), (2, 4), (5, 7)];

/// Ruckig solves every one of `problems`, and ours leaves none unsolved or longer (1e-9
/// relative).
fn none_longer_than_ruckigs<const N: usize>(problems: impl IntoIterator<Item = [[f64; 11]; N]>) {
    let tally = std::cell::Cell::new(Tally::default());
    let mut count = 0;
    for rows in problems {
        compare_with_ruckig(rows, Compare::Longer, &tally);
        count += 1;
    }
    let tally = tally.get();
    assert_eq!(tally.solved, count, "Ruckig solves all");
    assert_eq!((tally.unsolved, tally.worse), (0, 0), "{tally:?}");
}

/// [`SEVEN_LONGER`]: they were 0.17% to 18.7% longer than Ruckig's.
#[test]
fn seven_benchmark_problems_ours_planned_longer() {
    none_longer_than_ruckigs(SEVEN_LONGER);
}

/// The seven above, each reduced to the pair of DoFs that makes it longer: the slowest DoF
/// (whose own minimum is Ruckig's synchronised duration, and equal in ours) and one that ours
/// cannot plan at that duration. In every pair the second DoF starts with its acceleration
/// beyond its limit (|a0| above aMax: an acceleration brake first) and ends moving (non-zero
/// target velocity and acceleration). From the brake's end, at the acceleration limit, the
/// profile of the duration holds that limit for a while, then makes a motion whose plateau lies
/// between the limits: no arc family has it (an arc has room on one side only there), so its
/// candidates read as a blocked interval that is not one. `ArcKind::Hold` has it now.
#[test]
fn the_seven_reduce_to_pairs_with_a_start_beyond_the_acceleration_limit() {
    let pairs = SEVEN_LONGER
        .iter()
        .zip(SEVEN_LONGER_PAIRS)
        .map(|(rows, (slowest, other))| [rows[slowest - 1], rows[other - 1]]);
    // The second DoF of each starts beyond its acceleration limit: the class named above.
    for [_, other] in pairs.clone() {
        assert!(other[2].abs() > other[8], "{other:?}");
    }
    none_longer_than_ruckigs(pairs);
}

/// Starts at or beyond an acceleration limit towards moving targets, the class of
/// [`SEVEN_LONGER`]: each DoF with iiwa-like limits, its start's acceleration beyond the limit
/// (up to 2.5 times), at it, or inside, its velocity inside; a target with a velocity and an
/// acceleration inside the limits; 2 and 3 DoFs, time-synchronised, against Ruckig.
#[test]
fn starts_at_or_beyond_the_acceleration_limit_towards_moving_targets() {
    use proptest::prelude::*;
    let one = (
        (0.1..12.0f64, 0.1..12.0f64, 0.1..12.0f64),
        (
            -8.0..8.0f64,
            -0.9..0.9f64,
            0usize..3,
            1.0..2.5f64,
            prop::bool::ANY,
        ),
        (-8.0..8.0f64, -0.9..0.9f64, -0.9..0.9f64),
    );
    type Drawn = (
        (f64, f64, f64),
        (f64, f64, usize, f64, bool),
        (f64, f64, f64),
    );
    let row = |((v_max, a_max, jerk), (p0, v0, kind, beyond, negative), (pf, vf, af)): Drawn| {
        let sign = if negative { -1.0 } else { 1.0 };
        let a0 = match kind {
            0 => sign * beyond,
            1 => sign,
            _ => sign * (beyond - 1.0) / 1.5,
        };
        let (vf, af) = (vf * v_max, af * a_max);
        // A target the velocity must leave its limits to reach is no problem at all.
        if (vf - af * af.abs() / (2.0 * jerk)).abs() > v_max {
            return None;
        }
        let start = (p0, v0 * v_max, a0 * a_max);
        Some(symmetric_row(start, (pf, vf, af), (v_max, a_max, jerk)))
    };
    let two = none_longer_on::<2, _>(20_000, 31, one.clone(), row);
    let three = none_longer_on::<3, _>(5_000, 32, one, row);
    println!("2 DoFs {two:?}, 3 DoFs {three:?}");
    for tally in [two, three] {
        assert_eq!((tally.unsolved, tally.worse), (0, 0));
    }
}

/// Found by the test above: was 5.4835 s, Ruckig 5.1798 s. The second DoF's candidates (1.94,
/// 2.76 and 5.1798 s) leave the first only 5.1798 s, and the first has a profile of it whose
/// acceleration holds at 3.37 (neither zero nor a limit) between two ramps of jerk +J, far
/// from its velocity limits: the held families were tried only at a velocity limit then.
#[test]
fn a_hold_between_two_ramps_of_one_jerk_away_from_the_velocity_limits() {
    as_ruckig([
        [
            6.3832099488415635,
            -7.41794794543737,
            -5.106541878411763,
            -7.769685351442061,
            8.196405803637242,
            1.3548708774520475,
            9.895134806888574,
            -9.895134806888574,
            5.672735211184289,
            -5.672735211184289,
            6.428890823707107,
        ],
        [
            7.478277102636339,
            -4.828743953012624,
            -3.9440188684478854,
            -5.871126988342825,
            -6.9736105553782854,
            -2.1022745881594895,
            8.373480607358633,
            -8.373480607358633,
            3.9440188684478854,
            -3.9440188684478854,
            8.504700573057425,
        ],
    ]);
}
