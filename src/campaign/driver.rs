//! Runs motions on the control loop for a campaign: one request down, the samples and the end
//! back up, the lost link waited out, the loop's heartbeat watched. Both campaigns (the
//! spheres' and the tracker's) move the robot only through it.

use std::time::Duration;

use super::{CampaignError, LINK_RETRIES, LINK_WAIT, link_lost};
use crate::control::{
    ControlHandle, Event, LOOP_STALL, Motion, MotionKind, MotionLimits, Outcome, Request, Sample,
    StallWatch,
};
use crate::hal::{Backend, RobotState};
use crate::store::{EventKind, Store};

/// How a motion ended, and the robot's state then.
pub struct MotionResult {
    pub outcome: Outcome,
    pub state: RobotState,
}

/// The campaign's end of the control loop.
pub struct Driver<'a, B: Backend> {
    control: &'a mut ControlHandle<B>,
    next_motion: u32,
    /// The last motion's recorded samples.
    pub samples: Vec<Sample>,
    /// The robot's state at the last motion's end.
    pub last_state: RobotState,
    /// The last motion event written, so that a run of identical waiting holds is one event.
    last_motion_detail: String,
    /// The loop's heartbeat, watched while waiting for it.
    stall_watch: std::cell::Cell<StallWatch>,
}

impl<'a, B: Backend> Driver<'a, B> {
    pub fn new(control: &'a mut ControlHandle<B>) -> Self {
        Self {
            control,
            next_motion: 1,
            samples: Vec::with_capacity(8192),
            last_state: RobotState::default(),
            last_motion_detail: String::new(),
            stall_watch: std::cell::Cell::new(StallWatch::default()),
        }
    }

    /// Whether any motion has been sent.
    pub fn moved(&self) -> bool {
        self.next_motion > 1
    }

    /// Holds until a motion gets through the link again (states arriving, the session
    /// commanding), for at most [`LINK_WAIT`] of wall time: while the link is down every
    /// motion ends on its first cycle, and moving then would fail every step at once. A wait
    /// is logged with its length; one that runs out stops the campaign, resumable.
    pub fn wait_for_the_link(
        &mut self,
        store: &mut Store,
        (kind, limits): (MotionKind, MotionLimits),
    ) -> Result<(), CampaignError> {
        let began = std::time::Instant::now();
        let robot_time = self.last_state.time;
        let mut waited = false;
        loop {
            let result = self.run_motion(store, kind, limits, false)?;
            if !link_lost(result.outcome) {
                if waited {
                    let detail = format!(
                        "back after {:.1} s of wall time ({:.3} s of robot time)",
                        began.elapsed().as_secs_f64(),
                        self.last_state.time - robot_time
                    );
                    store.event(self.last_state.time, EventKind::Link, None, &detail)?;
                }
                return Ok(());
            }
            if !waited {
                waited = true;
                let detail = format!("lost ({}): waiting for it", result.outcome);
                store.event(self.last_state.time, EventKind::Link, None, &detail)?;
            }
            if began.elapsed() > LINK_WAIT {
                return Err(CampaignError::LinkDown(format!(
                    "{} for {} s",
                    result.outcome,
                    LINK_WAIT.as_secs()
                )));
            }
            // The robot's clock is not running for us: wait on the wall clock.
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Runs a motion that needs no coupling (a decouple, a retreat, a joint move), waiting for
    /// the link and running it again whenever the link takes it away: a lost link is never a
    /// failed step.
    pub fn run_motion_through_link(
        &mut self,
        store: &mut Store,
        kind: MotionKind,
        limits: MotionLimits,
        what: &str,
        hold: (MotionKind, MotionLimits),
    ) -> Result<MotionResult, CampaignError> {
        for _ in 0..LINK_RETRIES {
            let result = self.run_motion(store, kind, limits, false)?;
            if !link_lost(result.outcome) {
                return Ok(result);
            }
            self.wait_for_the_link(store, hold)?;
        }
        Err(CampaignError::LinkDown(format!(
            "{what} was cut off {LINK_RETRIES} times"
        )))
    }

    /// Sends one motion and waits for its end, collecting its samples into `self.samples`; each motion (a run of one hold once) is an
    /// event in `store`.
    pub fn run_motion(
        &mut self,
        store: &mut Store,
        kind: MotionKind,
        limits: MotionLimits,
        record: bool,
    ) -> Result<MotionResult, CampaignError> {
        let id = self.next_motion;
        self.next_motion += 1;
        self.samples.clear();
        let motion = Motion {
            id,
            kind,
            limits,
            record,
        };
        // The stiffness schedule, for the record.
        let detail = match kind.impedance() {
            None => kind.name().to_owned(),
            Some(impedance) => {
                let k = impedance.translational;
                format!(
                    "{}: stiffness {} {} {} N/m, {} Nm/rad, damping {}",
                    kind.name(),
                    k.x,
                    k.y,
                    k.z,
                    impedance.rotational,
                    impedance.damping_ratio
                )
            }
        };
        // A wait repeats one short hold until the link or a stop clears: one event for the
        // run of them, not one per hold (a 3 s silence made 1,400).
        let repeated_hold =
            matches!(kind, MotionKind::Hold(_)) && detail == self.last_motion_detail;
        if !repeated_hold {
            store.event(self.last_state.time, EventKind::Motion, None, &detail)?;
            self.last_motion_detail = detail;
        }
        let mut request = Request::Start(motion);
        loop {
            match self.control.requests.push(request) {
                Ok(()) => break,
                Err(rtrb::PushError::Full(back)) => {
                    request = back;
                    self.idle()?;
                }
            }
        }
        loop {
            match self.control.events.pop() {
                Ok(Event::Sample { motion, sample }) if motion == id => self.samples.push(sample),
                Ok(Event::Sample { .. }) => {}
                Ok(Event::Ended {
                    motion,
                    outcome,
                    state,
                }) => {
                    self.last_state = state;
                    if motion == id {
                        return Ok(MotionResult { outcome, state });
                    }
                }
                Err(_) => self.idle()?,
            }
        }
    }

    pub fn idle(&self) -> Result<(), CampaignError> {
        if self.control.thread.is_finished() {
            return Err(CampaignError::ControlLost(
                "the control thread has exited".into(),
            ));
        }
        // A loop stuck inside its backend (a hung driver) is reached by no request.
        let mut watch = self.stall_watch.get();
        let stalled = watch.stalled(&self.control.telemetry);
        self.stall_watch.set(watch);
        if stalled {
            return Err(CampaignError::ControlLost(format!(
                "the control loop has not cycled for {} s: the robot driver hangs (restart the robot link, then resume)",
                LOOP_STALL.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_micros(50));
        Ok(())
    }
}
