//! Joint moves are planned beside the loop, not in it.
//!
//! A time-optimal 7-DoF plan takes microseconds on average but, on the rare problem whose
//! families are all searched, up to a few hundred (docs/PERFORMANCE.md, planner latency): a
//! cycle that plans can miss a 1 kHz deadline on a loaded host. So the loop hands the problem to
//! a worker thread through a preallocated ring, holds the joints where they are, and starts the
//! move in the cycle its trajectory comes back. The loop's side only pushes, pops and wakes the
//! worker (`Thread::unpark`: a futex wake that never blocks); it never waits, except under the
//! virtual clock, where the robot's time stands still and waiting for the plan makes a run the
//! same whatever the machine's pace.
//!
//! The worker plans with the same allocation-free planner into the reply it pushes; it ends when
//! the loop is dropped (its ring abandoned).

use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use crate::model::JOINTS;
use crate::planner::{PositionInput, Trajectory, plan_position};

/// Plans in flight at once: one per motion, and a stopped motion's reply may still be on its
/// way while the next one's is asked for.
const PLAN_CAPACITY: usize = 4;
/// How long the worker sleeps between looks when nobody wakes it (it is woken for every
/// request; this only bounds a lost wake-up).
const IDLE_WAIT: Duration = Duration::from_millis(20);

/// A joint move's problem, named by the loop's ticket for it.
#[derive(Clone, Debug)]
pub struct PlanRequest {
    pub ticket: u64,
    pub input: PositionInput<JOINTS>,
}

/// The worker's answer: the trajectory (`None`: no plan exists) and the time it took.
#[derive(Clone, Debug)]
pub struct PlanReply {
    pub ticket: u64,
    pub trajectory: Option<Trajectory<JOINTS>>,
    pub compute_s: f64,
}

/// The loop's end of the planning worker.
pub struct Planner {
    requests: rtrb::Producer<PlanRequest>,
    replies: rtrb::Consumer<PlanReply>,
    worker: Thread,
    handle: Option<JoinHandle<()>>,
}

impl Planner {
    /// Starts the worker thread.
    pub fn spawn() -> std::io::Result<Self> {
        let (requests, mut incoming) = rtrb::RingBuffer::<PlanRequest>::new(PLAN_CAPACITY);
        let (mut outgoing, replies) = rtrb::RingBuffer::<PlanReply>::new(PLAN_CAPACITY);
        let handle = std::thread::Builder::new()
            .name("selfcal-planner".into())
            .spawn(move || {
                loop {
                    while let Ok(request) = incoming.pop() {
                        let began = Instant::now();
                        let trajectory = plan_position(&request.input).ok();
                        let mut reply = PlanReply {
                            ticket: request.ticket,
                            trajectory,
                            compute_s: began.elapsed().as_secs_f64(),
                        };
                        // The loop takes every reply in its next cycle; a full ring means it
                        // is gone or stalled, and the reply waits for room.
                        loop {
                            match outgoing.push(reply) {
                                Ok(()) => break,
                                Err(rtrb::PushError::Full(back)) if !outgoing.is_abandoned() => {
                                    reply = back;
                                    std::thread::park_timeout(Duration::from_micros(100));
                                }
                                Err(_) => return,
                            }
                        }
                    }
                    if incoming.is_abandoned() {
                        return;
                    }
                    std::thread::park_timeout(IDLE_WAIT);
                }
            })?;
        Ok(Self {
            requests,
            replies,
            worker: handle.thread().clone(),
            handle: Some(handle),
        })
    }

    /// Hands `request` to the worker; `false` when the ring is full (the worker has stopped
    /// answering). Allocation-free and non-blocking.
    pub fn ask(&mut self, request: PlanRequest) -> bool {
        let asked = self.requests.push(request).is_ok();
        self.worker.unpark();
        asked
    }

    /// The next reply, if one has come.
    pub fn answer(&mut self) -> Option<PlanReply> {
        self.replies.pop().ok()
    }

    /// Waits for the next reply (the virtual clock's way; never in real time). `None` if the
    /// worker is gone.
    pub fn wait(&mut self) -> Option<PlanReply> {
        loop {
            if let Ok(reply) = self.replies.pop() {
                return Some(reply);
            }
            if self.replies.is_abandoned() {
                return None;
            }
            std::thread::yield_now();
        }
    }
}

impl Drop for Planner {
    fn drop(&mut self) {
        // Abandon the ring so the worker ends, then wake it to see that.
        let (dummy, _) = rtrb::RingBuffer::<PlanRequest>::new(1);
        drop(std::mem::replace(&mut self.requests, dummy));
        self.worker.unpark();
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::DofState;
    use crate::planner::Synchronization;
    use crate::planner::position::PositionLimits;

    fn request(ticket: u64, to: f64) -> PlanRequest {
        PlanRequest {
            ticket,
            input: PositionInput {
                current: [DofState::new(0.0, 0.0, 0.0); JOINTS],
                target: [DofState::new(to, 0.0, 0.0); JOINTS],
                limits: [PositionLimits::symmetric(1.0, 2.0, 10.0); JOINTS],
                synchronization: Synchronization::Time,
            },
        }
    }

    #[test]
    fn the_worker_answers_each_request_with_its_own_plan() {
        let mut planner = Planner::spawn().unwrap();
        assert!(planner.ask(request(7, 0.5)));
        assert!(planner.ask(request(8, 1.0)));
        let first = planner.wait().unwrap();
        let second = planner.wait().unwrap();
        assert_eq!((first.ticket, second.ticket), (7, 8));
        let duration = |reply: &PlanReply| reply.trajectory.as_ref().unwrap().duration;
        assert!(
            duration(&second) > duration(&first),
            "a longer move takes longer"
        );
        assert!(first.compute_s >= 0.0 && first.compute_s.is_finite());
    }

    #[test]
    fn an_impossible_problem_is_answered_with_no_plan() {
        let mut planner = Planner::spawn().unwrap();
        let mut bad = request(3, 1.0);
        bad.input.limits[2] = PositionLimits::symmetric(0.0, 0.0, 0.0);
        assert!(planner.ask(bad));
        let reply = planner.wait().unwrap();
        assert_eq!(reply.ticket, 3);
        assert!(reply.trajectory.is_none());
    }

    #[test]
    fn dropping_the_planner_ends_its_worker() {
        let planner = Planner::spawn().unwrap();
        // Joins the worker: the test would hang if it did not end.
        drop(planner);
    }
}
