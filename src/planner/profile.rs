//! One DoF's trajectory: a sequence of constant-jerk phases from a start state.
//!
//! Every profile the planner builds, whatever its shape, is stored this way, so sampling,
//! stepping and checking are written once. A state is integrated exactly (cubic in time) from
//! the start of its phase, never accumulated cycle by cycle, so sampling at any time is as
//! accurate as sampling at the phase boundaries.

use arrayvec::ArrayVec;

/// Position, velocity and acceleration of one DoF.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DofState {
    pub position: f64,
    pub velocity: f64,
    pub acceleration: f64,
}

impl DofState {
    pub const fn new(position: f64, velocity: f64, acceleration: f64) -> Self {
        Self {
            position,
            velocity,
            acceleration,
        }
    }

    /// The velocity reached when the acceleration is jerked to zero at full `jerk` from here:
    /// the nearest the velocity can stop changing, whatever the motion does next.
    #[inline]
    pub fn coast_velocity(&self, jerk: f64) -> f64 {
        self.velocity + self.acceleration * self.acceleration.abs() / (2.0 * jerk)
    }

    /// The velocity this state is reached from when its acceleration is jerked up from zero at
    /// full `jerk`: the nearest velocity a motion arriving here can have come from.
    #[inline]
    pub fn arrival_velocity(&self, jerk: f64) -> f64 {
        self.velocity - self.acceleration * self.acceleration.abs() / (2.0 * jerk)
    }

    /// The state after `phases` (`(jerk, duration)` each) one after another. The integration
    /// is the polynomial one of [`Self::after`], so a negative duration runs backwards: the
    /// closed forms integrate their shapes formally this way.
    pub fn after_all(&self, phases: &[(f64, f64)]) -> Self {
        phases.iter().fold(*self, |state, &(jerk, duration)| {
            state.after(jerk, duration)
        })
    }

    /// The state after `duration` at constant `jerk`.
    #[inline]
    pub fn after(&self, jerk: f64, duration: f64) -> Self {
        let t = duration;
        Self {
            position: self.position
                + t * (self.velocity + t * (self.acceleration / 2.0 + t * jerk / 6.0)),
            velocity: self.velocity + t * (self.acceleration + t * jerk / 2.0),
            acceleration: self.acceleration + t * jerk,
        }
    }
}

/// One constant-jerk phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phase {
    pub duration: f64,
    pub jerk: f64,
    /// State at the start of the phase.
    pub start: DofState,
}

/// Most phases a profile can have: up to five for a brake (`position::MAX_BRAKE_PHASES`), then
/// up to seven for the jerk-limited shapes.
pub const MAX_PHASES: usize = 12;

/// A DoF's trajectory: its phases in order; after the last one the DoF keeps its final
/// acceleration (zero jerk), as a robot does when its target is reached.
#[derive(Clone, Debug, PartialEq)]
pub struct Profile {
    phases: ArrayVec<Phase, MAX_PHASES>,
    end: DofState,
    duration: f64,
}

impl Profile {
    /// A profile starting at `start` with the `(jerk, duration)` phases given; phases of zero
    /// duration are dropped.
    pub fn new(start: DofState, phases: &[(f64, f64)]) -> Self {
        let mut profile = Self {
            phases: ArrayVec::new(),
            end: start,
            duration: 0.0,
        };
        for &(jerk, duration) in phases {
            profile.push(jerk, duration);
        }
        profile
    }

    /// Empties the profile and starts it again at `start`, in place (no copy of the phases).
    pub fn reset(&mut self, start: DofState) {
        self.phases.clear();
        self.end = start;
        self.duration = 0.0;
    }

    /// Appends a phase (ignored if it has no duration or the profile is full).
    pub fn push(&mut self, jerk: f64, duration: f64) {
        if duration <= 0.0 {
            return;
        }
        let phase = Phase {
            duration,
            jerk,
            start: self.end,
        };
        // Every shape the planner builds fits (see MAX_PHASES); a full profile is a planner bug,
        // and the end state, which every caller checks, would show it.
        debug_assert!(!self.phases.is_full(), "profile overflow");
        if self.phases.try_push(phase).is_ok() {
            self.end = self.end.after(jerk, duration);
            self.duration += duration;
        }
    }

    /// Sets the end's velocity and acceleration to `velocity` and `acceleration` where they
    /// differ from them by rounding only (1e-12, relative above 1), which is what the profile
    /// was built to reach: a peak velocity with zero acceleration, say. A long cruise after a
    /// phase that ends 1e-15 away from zero acceleration would otherwise drift its velocity by
    /// 1e-12 over a few hundred seconds.
    pub fn settle(&mut self, velocity: f64, acceleration: f64) {
        self.end = settled(self.end, velocity, acceleration);
    }

    /// Appends `other`'s phases, moved to start at this profile's end position. Velocities and
    /// accelerations are taken as they are (`other` starts at this profile's end velocity and
    /// acceleration, to the rounding), so the profile is the one its parts were built and
    /// checked as, [`settle`](Self::settle)d ends and all, not one integrated again from here.
    pub fn append(&mut self, other: &Profile) {
        let Some(first) = other.phases.first() else {
            return;
        };
        let offset = self.end.position - first.start.position;
        for phase in other.phases() {
            let mut phase = *phase;
            phase.start.position += offset;
            debug_assert!(!self.phases.is_full(), "profile overflow");
            if self.phases.try_push(phase).is_err() {
                return;
            }
            self.duration += phase.duration;
        }
        self.end = other.end;
        self.end.position += offset;
    }

    pub fn phases(&self) -> &[Phase] {
        &self.phases
    }

    pub fn duration(&self) -> f64 {
        self.duration
    }

    pub fn end(&self) -> DofState {
        self.end
    }

    pub fn start(&self) -> DofState {
        self.phases.first().map_or(self.end, |phase| phase.start)
    }

    /// State and jerk at time `t` (clamped below at 0; past the end, the end state continues
    /// with its acceleration and zero jerk).
    pub fn at(&self, t: f64) -> (DofState, f64) {
        let mut elapsed = 0.0;
        for phase in &self.phases {
            if t < elapsed + phase.duration {
                let local = (t - elapsed).max(0.0);
                return (phase.start.after(phase.jerk, local), phase.jerk);
            }
            elapsed += phase.duration;
        }
        (self.end.after(0.0, (t - self.duration).max(0.0)), 0.0)
    }
}

/// `state` with its velocity and acceleration set to `velocity` and `acceleration` if it is
/// within rounding (1e-12, relative above 1) of them, else unchanged.
pub(super) fn settled(mut state: DofState, velocity: f64, acceleration: f64) -> DofState {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * x.abs().max(1.0);
    if close(state.velocity, velocity) && close(state.acceleration, acceleration) {
        state.velocity = velocity;
        state.acceleration = acceleration;
    }
    state
}

/// What phases are pushed into: a whole [`Profile`], or only the end they reach ([`Reach`]),
/// which is all the many trial evaluations of a root search need, at a fraction of the cost.
pub trait PhaseSink {
    /// Starts again, empty, at `start`.
    fn reset(&mut self, start: DofState);
    /// Appends a phase; one without duration is ignored.
    fn push(&mut self, jerk: f64, duration: f64);
    /// As [`Profile::settle`].
    fn settle(&mut self, velocity: f64, acceleration: f64);
    fn end(&self) -> DofState;
    fn duration(&self) -> f64;
}

impl PhaseSink for Profile {
    fn reset(&mut self, start: DofState) {
        Profile::reset(self, start);
    }
    fn push(&mut self, jerk: f64, duration: f64) {
        Profile::push(self, jerk, duration);
    }
    fn settle(&mut self, velocity: f64, acceleration: f64) {
        Profile::settle(self, velocity, acceleration);
    }
    fn end(&self) -> DofState {
        self.end
    }
    fn duration(&self) -> f64 {
        self.duration
    }
}

/// The end state and duration of phases pushed one after another, integrated as a
/// [`Profile`] integrates them (so both reach the same end), without storing the phases.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reach {
    end: DofState,
    duration: f64,
}

impl PhaseSink for Reach {
    fn reset(&mut self, start: DofState) {
        self.end = start;
        self.duration = 0.0;
    }
    fn push(&mut self, jerk: f64, duration: f64) {
        if duration > 0.0 {
            self.end = self.end.after(jerk, duration);
            self.duration += duration;
        }
    }
    fn settle(&mut self, velocity: f64, acceleration: f64) {
        self.end = settled(self.end, velocity, acceleration);
    }
    fn end(&self) -> DofState {
        self.end
    }
    fn duration(&self) -> f64 {
        self.duration
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_run_one_after_another_and_a_negative_duration_runs_back() {
        let start = DofState::new(1.0, 2.0, 3.0);
        let phases = [(4.0, 0.5), (-4.0, 0.25), (0.0, 1.0)];
        let end = start.after_all(&phases);
        assert_eq!(end, start.after(4.0, 0.5).after(-4.0, 0.25).after(0.0, 1.0));
        let back = end.after_all(&[(0.0, -1.0), (-4.0, -0.25), (4.0, -0.5)]);
        assert!((back.position - start.position).abs() < 1e-12);
        assert!((back.velocity - start.velocity).abs() < 1e-12);
        assert!((back.acceleration - start.acceleration).abs() < 1e-12);
        assert_eq!(start.after_all(&[]), start);
    }

    #[test]
    fn integration_is_exact_for_a_cubic() {
        let start = DofState::new(1.0, 2.0, 3.0);
        let end = start.after(4.0, 0.5);
        assert!((end.acceleration - 5.0).abs() < 1e-15);
        assert!((end.velocity - (2.0 + 1.5 + 0.5)).abs() < 1e-15);
        assert!((end.position - (1.0 + 1.0 + 0.375 + 4.0 * 0.125 / 6.0)).abs() < 1e-15);
    }

    #[test]
    fn sampling_agrees_with_the_phase_boundaries_and_continues_past_the_end() {
        let profile = Profile::new(
            DofState::new(0.0, 0.0, 0.0),
            &[(2.0, 1.0), (0.0, 0.5), (-2.0, 1.0)],
        );
        assert_eq!(profile.phases().len(), 3);
        assert!((profile.duration() - 2.5).abs() < 1e-15);
        let (state, jerk) = profile.at(1.0);
        assert_eq!(jerk, 0.0);
        assert_eq!(state, profile.phases()[1].start);
        let end = profile.end();
        assert!(end.acceleration.abs() < 1e-15);
        let (later, jerk) = profile.at(3.5);
        assert_eq!(jerk, 0.0);
        assert!((later.position - (end.position + end.velocity)).abs() < 1e-12);
        assert_eq!(profile.at(-1.0).0, profile.start());
    }

    #[test]
    fn a_reach_ends_where_the_profile_of_the_same_phases_ends() {
        let start = DofState::new(0.5, -0.2, 0.7);
        // The third phase ends at zero acceleration to the rounding, and is settled there.
        let phases = [
            (3.0, 0.3),
            (0.0, 0.0),
            (-3.0, 1.6 / 3.0),
            (0.0, 1.5),
            (2.0, 0.25),
        ];
        let mut profile = Profile::new(start, &[]);
        let mut reach = Reach::default();
        reach.reset(start);
        for (i, &(jerk, duration)) in phases.iter().enumerate() {
            PhaseSink::push(&mut profile, jerk, duration);
            reach.push(jerk, duration);
            if i == 2 {
                let end = profile.end();
                PhaseSink::settle(&mut profile, end.velocity + 1e-14, 0.0);
                reach.settle(end.velocity + 1e-14, 0.0);
                assert_eq!(profile.end().acceleration, 0.0);
            }
        }
        // Bit for bit: a root found on the reach is the root of the profile built after it.
        assert_eq!(reach.end(), profile.end());
        assert_eq!(PhaseSink::duration(&reach), profile.duration());
        assert_eq!(profile.phases().len(), 4);
    }

    #[test]
    fn an_appended_profile_moves_to_the_end_position_and_keeps_its_settled_states() {
        let mut first = Profile::new(DofState::new(1.0, 0.0, 0.0), &[(3.0, 0.1), (-3.0, 0.1)]);
        // Rounding leaves the acceleration a few ulps from zero; settling makes it zero.
        first.settle(0.03, 0.0);
        assert_eq!(first.end().acceleration, 0.0);
        assert_eq!(first.end().velocity, 0.03);
        // Far from the values given, settle changes nothing.
        let before = first.end();
        first.settle(0.5, 0.0);
        assert_eq!(first.end(), before);
        let second = Profile::new(DofState::new(-7.0, 0.03, 0.0), &[(0.0, 2.0), (1.0, 0.5)]);
        let mut joined = first.clone();
        joined.append(&second);
        assert_eq!(joined.phases().len(), 4);
        assert!((joined.duration() - 2.7).abs() < 1e-15);
        let cruise = joined.phases()[2];
        assert!((cruise.start.position - first.end().position).abs() < 1e-15);
        assert_eq!(cruise.start.acceleration, 0.0);
        let moved = first.end().position - (-7.0);
        assert!((joined.end().position - (second.end().position + moved)).abs() < 1e-15);
        assert_eq!(joined.end().velocity, second.end().velocity);
    }
}
