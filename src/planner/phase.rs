//! Phase synchronisation: a straight line through the DoFs' space when the inputs allow one.
//!
//! When every DoF's motion (its displacement, start velocity and acceleration, target velocity
//! and acceleration) is one multiple `k` of a reference DoF's, the reference's profile with
//! every jerk multiplied by `k` takes the DoF from its start to its target in the same phases:
//! all DoFs then stay proportional at every instant, which is a straight line (a task-space
//! motion keeps its path; a joint move does not wander). The reference is the DoF that set the
//! time-synchronised duration, so the duration is the time-synchronised one; a scaled profile
//! that would break its DoF's limits leaves the time-synchronised profiles in place.

use super::profile::{DofState, MAX_PHASES, Profile};
use super::velocity::AccelerationLimits;

/// What a DoF must do, as the components that must all be one multiple of the reference's:
/// displacement (0 for the velocity interface), start velocity and acceleration, target
/// velocity and acceleration.
pub(crate) type Motion = [f64; 5];

/// The limits a scaled profile must keep.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bounds {
    pub max_velocity: f64,
    pub min_velocity: f64,
    pub acceleration: AccelerationLimits,
}

/// Relative tolerance of the proportionality test (Ruckig's is an absolute 1e-12 per value).
const COLLINEAR: f64 = 1e-12;

/// `motion`'s multiple of `reference`, if it is one.
fn multiple(motion: &Motion, reference: &Motion) -> Option<f64> {
    let norm2: f64 = reference.iter().map(|x| x * x).sum();
    if norm2 == 0.0 {
        return None;
    }
    let k = motion
        .iter()
        .zip(reference)
        .map(|(m, r)| m * r)
        .sum::<f64>()
        / norm2;
    let scale = 1.0
        + motion
            .iter()
            .chain(reference)
            .fold(0.0_f64, |s, x| s.max(x.abs()));
    motion
        .iter()
        .zip(reference)
        .all(|(m, r)| (m - k * r).abs() <= COLLINEAR * scale)
        .then_some(k)
}

/// Whether `profile` keeps `bounds`: jerk at every phase, acceleration at every boundary (it is
/// linear in between), velocity at every boundary and where the acceleration crosses zero.
fn within(profile: &Profile, bounds: &Bounds) -> bool {
    let limits = &bounds.acceleration;
    let velocity_tolerance =
        super::limit_tolerance(bounds.max_velocity.max(-bounds.min_velocity).min(1e300));
    let acceleration_tolerance = super::limit_tolerance(limits.max.max(-limits.min));
    let velocity_ok = |v: f64| {
        v <= bounds.max_velocity + velocity_tolerance
            && v >= bounds.min_velocity - velocity_tolerance
    };
    let acceleration_ok = |a: f64| {
        a <= limits.max + acceleration_tolerance && a >= limits.min - acceleration_tolerance
    };
    let end = profile.end();
    profile.phases().iter().all(|phase| {
        let zero = if phase.jerk != 0.0 {
            -phase.start.acceleration / phase.jerk
        } else {
            -1.0
        };
        phase.jerk.abs() <= limits.jerk * (1.0 + 1e-12)
            && acceleration_ok(phase.start.acceleration)
            && velocity_ok(phase.start.velocity)
            && (zero <= 0.0
                || zero >= phase.duration
                || velocity_ok(phase.start.after(phase.jerk, zero).velocity))
    }) && acceleration_ok(end.acceleration)
        && velocity_ok(end.velocity)
}

/// Replaces `profiles` (time-synchronised, all of one duration) by the reference's profile
/// scaled for every DoF, when the motions are proportional and every scaled profile keeps its
/// limits; returns whether it did. Allocation-free.
pub(crate) fn synchronise<const N: usize>(
    reference: usize,
    motions: &[Motion; N],
    current: &[DofState; N],
    bounds: &[Bounds; N],
    profiles: &mut [Profile; N],
) -> bool {
    let mut multiples = [0.0; N];
    for dof in 0..N {
        match multiple(&motions[dof], &motions[reference]) {
            Some(k) => multiples[dof] = k,
            None => return false,
        }
    }
    // (jerk, duration, whether the phase starts at zero acceleration: settled there, so a
    // scaled cruise does not drift either).
    let mut phases: arrayvec::ArrayVec<(f64, f64, bool), MAX_PHASES> = arrayvec::ArrayVec::new();
    for phase in profiles[reference].phases() {
        let _ = phases.try_push((phase.jerk, phase.duration, phase.start.acceleration == 0.0));
    }
    let mut scaled: [Profile; N] = std::array::from_fn(|_| Profile::new(DofState::default(), &[]));
    for dof in 0..N {
        if dof == reference {
            scaled[dof] = profiles[dof].clone();
            continue;
        }
        scaled[dof].reset(current[dof]);
        for &(jerk, duration, from_zero) in &phases {
            if from_zero {
                let velocity = scaled[dof].end().velocity;
                scaled[dof].settle(velocity, 0.0);
            }
            scaled[dof].push(jerk * multiples[dof], duration);
        }
        if !within(&scaled[dof], &bounds[dof]) {
            return false;
        }
    }
    *profiles = scaled;
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proportional_motions_have_a_multiple_and_others_none() {
        let reference = [2.0, 1.0, 0.0, -0.5, 0.0];
        assert_eq!(
            multiple(&[-1.0, -0.5, 0.0, 0.25, 0.0], &reference),
            Some(-0.5)
        );
        assert_eq!(multiple(&[0.0; 5], &reference), Some(0.0));
        assert_eq!(multiple(&[-1.0, -0.5, 1e-6, 0.25, 0.0], &reference), None);
        assert_eq!(multiple(&reference, &[0.0; 5]), None);
    }

    #[test]
    fn a_scaled_profile_past_its_jerk_limit_is_refused() {
        let limits = Bounds {
            max_velocity: 1.0,
            min_velocity: -1.0,
            acceleration: AccelerationLimits {
                max: 1.0,
                min: -1.0,
                jerk: 1.0,
            },
        };
        let gentle = Profile::new(DofState::default(), &[(1.0, 0.5), (-1.0, 0.5)]);
        assert!(within(&gentle, &limits));
        let harsh = Profile::new(DofState::default(), &[(1.5, 0.5), (-1.5, 0.5)]);
        assert!(!within(&harsh, &limits));
    }
}
