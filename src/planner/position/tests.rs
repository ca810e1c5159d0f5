//! The position interface's unit tests: the search against curves of known roots, and the
//! closed forms against the search.

use super::brake::*;
use super::prescribed::*;
use super::search::*;
use super::time_optimal::*;
use super::*;
use crate::planner::peak;
use crate::planner::velocity::AccelerationLimits;
use std::cell::Cell;

/// A family of profiles that stand still at position `error(x)` with velocity `x`, so a
/// kept profile tells where its root lies; it counts its evaluations.
struct Curve<E: Fn(f64) -> f64> {
    error: E,
    evaluations: Cell<usize>,
}

impl<E: Fn(f64) -> f64> Family for Curve<E> {
    fn build<S: PhaseSink>(&self, x: f64, sink: &mut S) -> bool {
        self.evaluations.set(self.evaluations.get() + 1);
        sink.reset(DofState::new((self.error)(x), x, 0.0));
        true
    }
}

/// The roots `solve_family` finds of `error` on [0, 1], and the evaluations it took.
fn roots(error: impl Fn(f64) -> f64) -> (Vec<f64>, usize) {
    roots_until(error, usize::MAX)
}

/// As [`roots`], `keep` asking for no more after `wanted` roots.
fn roots_until(error: impl Fn(f64) -> f64, wanted: usize) -> (Vec<f64>, usize) {
    let curve = Curve {
        error,
        evaluations: Cell::new(0),
    };
    let limits = PositionLimits::symmetric(10.0, 1.0, 1.0);
    let mut found = Vec::new();
    let target = DofState::default();
    let mut keep = |profile: &Profile| {
        found.push(profile.end().velocity);
        if found.len() >= wanted {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let flow = solve_family(0.0, 1.0, &[], &target, &limits, &curve, &mut keep);
    assert_eq!(flow.is_break(), found.len() >= wanted);
    (found, curve.evaluations.get())
}

#[test]
fn the_search_ends_at_the_root_that_gives_the_caller_all_it_wants() {
    // Three roots, well apart: a prescribed-duration search needs only the first.
    let error = |x: f64| (x - 0.1) * (x - 0.45) * (x - 0.9);
    let (all, every_evaluation) = roots(error);
    assert_eq!(all.len(), 3, "{all:?}");
    let (first, evaluations) = roots_until(error, 1);
    assert_eq!(first, all[..1]);
    assert!(
        evaluations < every_evaluation / 2,
        "{evaluations} of {every_evaluation}"
    );
}

#[test]
fn two_roots_closer_together_than_a_grid_cell_are_found_in_the_dip_between_them() {
    // No grid point sees the error change sign: the dip around 1/3 shows the pair.
    let (found, _) = roots(|x| (x - 0.4) * (x - 0.4001) * (1.0 + 2.0 * x * x));
    assert_eq!(found.len(), 2, "{found:?}");
    assert!((found[0] - 0.4).abs() < 1e-9 && (found[1] - 0.4001).abs() < 1e-9);
}

#[test]
fn a_dip_that_stays_above_zero_is_left_once_its_bottom_is_bounded() {
    // Smooth (convex) and V-shaped bottoms well above zero, away from the grid points:
    // the search ends on the bottom's value, not after narrowing its place to 1e-9.
    for (name, error) in [
        (
            "smooth",
            Box::new(|x: f64| (3.0 * (x - 0.41)).cosh() - 0.99) as Box<dyn Fn(f64) -> f64>,
        ),
        ("V-shaped", Box::new(|x: f64| (x - 0.41).abs() + 0.05)),
    ] {
        let (found, evaluations) = roots(error);
        assert!(found.is_empty(), "{name}: {found:?}");
        // 11 and 32 with the search narrowed to 1e-9 in place.
        assert!(evaluations <= 16, "{name}: {evaluations} evaluations");
    }
}

/// A random single-DoF problem inside the limits (asymmetric ones), its target near the
/// start (`near`) or anywhere within 3.
fn random_problem(
    rng: &mut rand::rngs::SmallRng,
    near: bool,
) -> (DofState, DofState, PositionLimits) {
    use rand::RngExt;
    let limits = PositionLimits {
        max_velocity: rng.random_range(0.5..4.0),
        min_velocity: -rng.random_range(0.5..4.0),
        acceleration: AccelerationLimits {
            max: rng.random_range(0.2..3.0),
            min: -rng.random_range(0.2..3.0),
            jerk: rng.random_range(0.5..8.0),
        },
    };
    let a = limits.acceleration;
    let mut state = |spread: f64| {
        let velocity = rng.random_range(limits.min_velocity..limits.max_velocity);
        let acceleration = rng.random_range(a.min..a.max);
        DofState::new(rng.random_range(-spread..spread), velocity, acceleration)
    };
    let start = state(1.0);
    let target = state(if near { 0.05 } else { 3.0 });
    (start, target, limits)
}

/// A profile told apart from the others by its duration and two of its velocities.
fn fingerprint(profile: &Profile) -> [f64; 3] {
    let t = profile.duration();
    [
        t,
        profile.at(t / 3.0).0.velocity,
        profile.at(2.0 * t / 3.0).0.velocity,
    ]
}

fn same(x: &[f64; 3], y: &[f64; 3]) -> bool {
    x.iter()
        .zip(y)
        .all(|(x, y)| (x - y).abs() <= 1e-7 * (1.0 + y.abs()))
}

/// The fingerprints of the profiles the closed forms find.
fn closed_forms(
    start: &DofState,
    target: &DofState,
    limits: &PositionLimits,
    duration: Option<f64>,
) -> Vec<[f64; 3]> {
    let mut closed = Vec::new();
    let mut scratch = Profile::new(*start, &[]);
    let _ = through_peak_roots(start, target, limits, duration, &mut scratch, &mut |p| {
        closed.push(fingerprint(p));
        ControlFlow::Continue(())
    });
    closed
}

/// Asserts that the closed forms found every profile the search found; the number of
/// those they found beyond it.
fn closed_beyond_search(by_search: &[[f64; 3]], closed: &[[f64; 3]], context: &str) -> usize {
    for found in by_search {
        assert!(
            closed.iter().any(|c| same(c, found)),
            "{context}: the search found {found:?}, the closed forms {closed:?}"
        );
    }
    closed
        .iter()
        .filter(|c| !by_search.iter().any(|found| same(c, found)))
        .count()
}

#[test]
fn the_closed_forms_find_every_profile_through_a_peak_the_search_finds() {
    use rand::{RngExt, SeedableRng, rngs::SmallRng};
    let mut rng = SmallRng::seed_from_u64(0x005e_ed0f_9ea6);
    // Without a cruise, and with one that fills a prescribed duration.
    let mut searched = [0; 2];
    let mut extra = [0; 2];
    for case in 0..100_000 {
        let (start, target, limits) = random_problem(&mut rng, case % 4 < 2);
        let duration = (case % 2 == 1).then(|| rng.random_range(0.1..8.0));
        let through = ThroughPeak {
            start: &start,
            target: &target,
            limits: &limits,
            parts: (None, None),
            cruise: duration.map_or(Cruise::None, Cruise::Filling),
        };
        let mut by_search = Vec::new();
        let _ = solve_family(
            limits.min_velocity,
            limits.max_velocity,
            &peak_kinks(&start, &target, &limits),
            &target,
            &limits,
            &through,
            &mut |profile: &Profile| {
                by_search.push(fingerprint(profile));
                ControlFlow::Continue(())
            },
        );
        let closed = closed_forms(&start, &target, &limits, duration);
        let context = format!("case {case}: {start:?} -> {target:?}, {limits:?}, {duration:?}");
        let kind = usize::from(duration.is_some());
        searched[kind] += by_search.len();
        extra[kind] += closed_beyond_search(&by_search, &closed, &context);
    }
    assert!(searched[0] > 25_000 && searched[1] > 10_000, "{searched:?}");
    println!(
        "profiles by the search (without, with a cruise): {searched:?}; {extra:?} more in \
         closed form"
    );
}

#[test]
fn the_closed_forms_find_every_profile_with_an_arc_the_search_finds() {
    use rand::{SeedableRng, rngs::SmallRng};
    let mut rng = SmallRng::seed_from_u64(0x00a4_c5ea_4c11);
    let (mut searched, mut extra) = (0, 0);
    for case in 0..100_000 {
        let (start, target, limits) = random_problem(&mut rng, case % 2 == 0);
        let a = limits.acceleration;
        let mut by_search = Vec::new();
        let mut record = |profile: &Profile| {
            by_search.push(fingerprint(profile));
            ControlFlow::Continue(())
        };
        for jerk in [a.jerk, -a.jerk] {
            let arc = Arc {
                start: &start,
                target: &target,
                limits: &limits,
                jerk,
                duration: None,
            };
            let (room, last_room) = arc_rooms(&start, &target, &a, jerk);
            if room > 0.0 {
                let longest = room / a.jerk;
                let family = First(arc);
                let _ = solve_family(0.0, longest, &[], &target, &limits, &family, &mut record);
            }
            if last_room > 0.0 {
                let longest = last_room / a.jerk;
                let family = Last(arc);
                let _ = solve_family(0.0, longest, &[], &target, &limits, &family, &mut record);
            }
        }
        let closed = closed_forms(&start, &target, &limits, None);
        let context = format!("case {case}: {start:?} -> {target:?}, {limits:?}");
        searched += by_search.len();
        extra += closed_beyond_search(&by_search, &closed, &context);
    }
    assert!(searched > 10_000, "{searched}");
    println!("profiles with an arc by the search: {searched}; {extra} more in closed form");
}

#[test]
fn the_duration_bound_never_exceeds_the_time_optimal_duration() {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x00b0_0d5e);
    let (mut checked, mut braking, mut ratios) = (0, 0, 0.0);
    for case in 0..100_000 {
        let (mut start, target, limits) = random_problem(&mut rng, case % 4 == 0);
        // A third of the starts outside the limits, or unable to stay inside: a brake.
        if case % 3 == 0 {
            start.velocity *= rng.random_range(1.0..1.6);
            start.acceleration *= rng.random_range(1.0..1.6);
        }
        let Some(optimal) = step_time_optimal(&start, &target, &limits) else {
            continue;
        };
        let bound = duration_bound(&start, &target, &limits);
        assert!(
            bound <= optimal.duration(),
            "case {case}: bound {bound} above the time-optimal {} ({start:?} -> {target:?}, {limits:?})",
            optimal.duration()
        );
        checked += 1;
        braking += usize::from(!brake(&start, &limits).is_empty());
        ratios += bound / optimal.duration().max(1e-12);
    }
    // A bound of zero would pass: it must be near enough to order the DoFs.
    let mean = ratios / checked as f64;
    assert!(checked > 90_000 && braking > 10_000, "{checked}, {braking}");
    assert!(mean > 0.5, "mean bound / duration {mean}");
    println!("{checked} problems ({braking} with a brake): bound / duration {mean:.3} on average");
}

#[test]
fn a_cruise_at_a_velocity_limit_is_the_one_the_velocity_interface_builds() {
    use rand::SeedableRng;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x00c2_0153);
    let mut found = 0;
    for case in 0..100_000 {
        let (start, target, limits) = random_problem(&mut rng, case % 2 == 0);
        for peak in [limits.max_velocity, limits.min_velocity] {
            // The generic build: both parts from the velocity interface, then the cruise.
            let mut generic = Profile::new(start, &[]);
            let parts = (None, None);
            let by_parts = through_peak(
                &start,
                &target,
                peak,
                parts,
                Cruise::None,
                &limits,
                &mut generic,
            ) && within_velocity_limits(&generic, &limits)
                && {
                    let cruise = (target.position - generic.end().position) / peak;
                    cruise >= 0.0
                        && through_peak(
                            &start,
                            &target,
                            peak,
                            parts,
                            Cruise::For(cruise),
                            &limits,
                            &mut generic,
                        )
                        && within_velocity_limits(&generic, &limits)
                };
            let mut closed = Profile::new(start, &[]);
            let in_closed_form =
                peak::cruise_profile(&start, &target, &limits, peak).is_some_and(|profile| {
                    build(&profile, &start, &mut closed);
                    within_velocity_limits(&closed, &limits)
                });
            assert_eq!(
                by_parts, in_closed_form,
                "case {case}, peak {peak}: {start:?} -> {target:?}, {limits:?}"
            );
            if by_parts {
                found += 1;
                assert!(
                    same(&fingerprint(&generic), &fingerprint(&closed)),
                    "case {case}, peak {peak}: {generic:?} vs {closed:?}"
                );
                assert!((closed.end().position - target.position).abs() < 1e-10);
            }
        }
    }
    assert!(found > 10_000, "{found}");
}

#[test]
fn a_root_whose_second_peak_is_nearly_zero_is_polished_in_that_peak() {
    // From the 10-million-plan run: the second part's peak acceleration is 3.5e-5, where
    // the peak as a function of the first part's is a square root at its zero, and
    // polishing in the first part's peak could not reach the target.
    let start = DofState::new(-1.8952705184806562, 0.6900651284744369, -1.6617328260721311);
    let target = DofState::new(
        -2.1628406647886305,
        -0.5984666580442963,
        -0.6664130009979548,
    );
    let limits = PositionLimits {
        max_velocity: 2.912049937228064,
        min_velocity: -4.243994690987309,
        acceleration: AccelerationLimits {
            max: 2.550878380519189,
            min: -3.717626599007696,
            jerk: 1.9996987938260276,
        },
    };
    let profile = step_time_optimal(&start, &target, &limits).expect("a profile");
    let end = profile.end();
    assert!((end.position - target.position).abs() < 1e-10, "{end:?}");
    assert!((end.velocity - target.velocity).abs() < 1e-10, "{end:?}");
    assert!(
        (end.acceleration - target.acceleration).abs() < 1e-10,
        "{end:?}"
    );
    assert!(
        (profile.duration() - 1.435_283_631).abs() < 1e-8,
        "{profile:?}"
    );
}

#[test]
fn a_long_cruise_is_checked_as_the_profile_integrates_it() {
    // From the 10-million-plan run: a 206 s cruise at 0.02 m/s after a first part whose
    // end acceleration is 1e-16 from zero. The profile holds the peak exactly; the root's
    // check must too, or it sees 2e-12 m of drift the profile does not have.
    let start = DofState::new(
        -1.2167010829411744,
        -1.2829433086125528,
        -0.5839319819612941,
    );
    let target = DofState::new(
        -0.041866770061174695,
        -1.1118431633034696,
        -0.08632537283381835,
    );
    let limits = PositionLimits {
        max_velocity: 1.1082507312281038,
        min_velocity: -1.654074133867393,
        acceleration: AccelerationLimits {
            max: 0.41058186865160895,
            min: -0.6127971131758129,
            jerk: 13.858457637212352,
        },
    };
    let duration = 211.3143133298901;
    let profile = step_with_duration(&start, &target, &limits, duration).expect("a profile");
    let end = profile.end();
    assert!((end.position - target.position).abs() < 1e-10, "{end:?}");
    assert!((end.velocity - target.velocity).abs() < 1e-10, "{end:?}");
    assert!(
        (profile.duration() - duration).abs() < 1e-9 * duration,
        "{profile:?}"
    );
}

#[test]
fn a_flat_bottom_ends_the_dip_search() {
    // As an arc family whose arc is the first phase of the motion after it anyway.
    let (found, evaluations) = roots(|x| 0.3 + 2.0 * ((x - 0.45).abs() - 0.05).max(0.0));
    assert!(found.is_empty(), "{found:?}");
    // 45 without the flat rule.
    assert!(evaluations <= 15, "{evaluations} evaluations");
}

/// The closed-form hold of the held families against a dense scan of its equation: wherever
/// `duration(h) + h - total` has a root by a grid of 4,000 points (a sign change bisected to
/// zero), the closed form has one no later (the smallest, maybe one touching zero before it),
/// and every root it gives solves the equation. Asymmetric limits, holds at the motion's start
/// (the first-arc family) and at its end (the last-arc family).
#[test]
fn the_closed_form_hold_finds_the_first_root_a_dense_scan_finds() {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x401d);
    let (mut scanned, mut agreed) = (0, 0);
    for case in 0..3_000 {
        let limits = AccelerationLimits {
            max: rng.random_range(0.1..10.0),
            min: -rng.random_range(0.1..10.0),
            jerk: rng.random_range(0.1..100.0),
        };
        let (other, held) = (
            rng.random_range(limits.min..limits.max),
            rng.random_range(limits.min..limits.max),
        );
        let change: f64 = rng.random_range(-10.0..10.0);
        let total = rng.random_range(0.01..20.0);
        let at_start = case % 2 == 0;
        let (from, to) = if at_start {
            (held, other)
        } else {
            (other, held)
        };
        let motion = |h: f64| {
            let start = DofState::new(0.0, 0.0, from);
            velocity::time_optimal_phases(&start, change - held * h, to, &limits)
        };
        let error = |h: f64| motion(h).map(|m| m.duration() + h - total);
        let closed = held_motion(total, held, (from, to, change), &limits, motion);
        if let Some((h, rest)) = closed {
            assert!(
                (rest.duration() + h - total).abs() <= 1e-9 * total.max(1.0),
                "case {case}: {h}"
            );
        }
        // The first sign change that is a root: the motion's duration jumps where its first
        // jerk turns (both accelerations of one sign, a velocity change just past the direct
        // ramp's), and a jump across zero is none.
        let grid = 4_000;
        let at = |k: usize| total * k as f64 / grid as f64;
        let first_root = (1..=grid).find_map(|k| {
            let (Some(a), Some(b)) = (error(at(k - 1)), error(at(k))) else {
                return None;
            };
            if a == 0.0 {
                return Some(at(k - 1));
            }
            if (a < 0.0) == (b < 0.0) {
                return None;
            }
            let (mut lo, mut hi) = (at(k - 1), at(k));
            for _ in 0..100 {
                let middle = 0.5 * (lo + hi);
                match error(middle) {
                    Some(e) if (e < 0.0) == (a < 0.0) => lo = middle,
                    _ => hi = middle,
                }
            }
            error(hi).filter(|e| e.abs() < 1e-6).map(|_| hi)
        });
        if let Some(root) = first_root {
            scanned += 1;
            let (h, _) = closed.unwrap_or_else(|| panic!("case {case}: none, a root at {root}"));
            assert!(h <= root + 1e-9 * total, "case {case}: {h} after {root}");
            agreed += 1;
        }
    }
    assert_eq!(agreed, scanned);
    assert!(scanned > 300, "{scanned} cases with a root");
}
