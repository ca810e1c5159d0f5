//! The real-time loop: one cycle per robot state, on its own thread.
//!
//! Per cycle: receive the state (the robot is the clock) -> take a pending request from the
//! supervisor (lock-free) -> advance the motion -> send the command -> push the sample into the
//! preallocated event ring if the motion records -> update the compute-time and wake-jitter
//! histograms. Nothing in the cycle allocates, locks, logs or blocks but the backend's own
//! receive; a motion's plan is computed once when it starts, into storage the loop owns, and a
//! joint move's (the one plan that can take long) on a worker thread beside the loop
//! ([`planning`]), the joints held until it comes back.
//!
//! Every motion carries a force limit, a time limit and a travel limit, and ends with one
//! [`Outcome`] the campaign acts on.

mod motion;
mod planning;
pub mod scheduling;
pub mod stats;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use crate::hal::{
    Backend, BackendError, Command, CommandMode, Impedance, RobotState, SafetyState, SessionState,
};
use crate::model::{JointVector, RobotModel};

use motion::Active;
pub use motion::{
    CartesianMove, Decouple, Hold, JointMove, Motion, MotionKind, MotionLimits, UntilForce,
    cartesian_path_duration, joint_move_duration,
};
use planning::{PlanReply, PlanRequest, Planner};
pub use stats::{Histogram, LoopStats};

/// How a motion ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// It did what it was asked.
    Done,
    /// A move-until-force motion felt its trigger force.
    Triggered,
    /// The external force exceeded the motion's force limit.
    ForceLimit,
    /// The motion did not finish within its time limit.
    TimeLimit,
    /// The TCP (or, for a move-until-force, the setpoint) travelled past the travel limit.
    TravelLimit,
    /// The robot did not reach the commanded pose (a joint limit, an obstacle).
    NotReached,
    /// The robot stopped itself (protective stop).
    ProtectiveStop,
    /// Too many cycles in a row were lost.
    CommunicationLost,
    /// The robot left its commanding session (the link's quality fell, too many answers were
    /// missed): it holds where it is until commanding resumes.
    SessionLost,
    /// The motion could not be planned.
    PlanFailed,
    /// The supervisor stopped it.
    Stopped,
}

/// In words, for the store's events and skip reasons, the log and the API.
impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Done => "done",
            Self::Triggered => "the trigger force was felt",
            Self::ForceLimit => "the force limit was exceeded",
            Self::TimeLimit => "the motion's time limit ran out",
            Self::TravelLimit => "the travel limit was passed",
            Self::NotReached => "the commanded pose was not reached",
            Self::ProtectiveStop => "the robot made a protective stop",
            Self::CommunicationLost => "the robot link was lost (too many cycles missed)",
            Self::SessionLost => "the robot left its commanding session",
            Self::PlanFailed => "the motion could not be planned",
            Self::Stopped => "stopped on request",
        })
    }
}

/// A request from the supervisor.
// Inline, not boxed: the queue between the threads is preallocated and the loop never frees.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub enum Request {
    Start(Motion),
    /// End the current motion with [`Outcome::Stopped`] and hold.
    Stop,
    /// Leave the loop (after holding for this cycle).
    Shutdown,
}

/// One recorded cycle. The store keeps it in a format of its own (`store::record`), so this
/// struct can change with the loop.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// The robot's clock [s].
    pub time: f64,
    pub joints: [f64; 7],
    pub torque: [f64; 7],
    pub external_torque: [f64; 7],
    pub force: [f64; 3],
    pub moment: [f64; 3],
    /// Translational stiffness commanded this cycle [N/m].
    pub stiffness: [f64; 3],
    /// The averaged force the trigger and the force limit look at [N].
    pub filtered_force: [f64; 3],
}

/// What the loop tells the supervisor.
#[derive(Clone, Copy, Debug)]
pub enum Event {
    /// A cycle of a recording motion.
    Sample { motion: u32, sample: Sample },
    /// The motion ended; `state` is the last state received.
    Ended {
        motion: u32,
        outcome: Outcome,
        state: RobotState,
    },
}

/// Settings of the loop.
#[derive(Clone, Debug)]
pub struct LoopSettings {
    /// The controller's model (the daemon's view of the robot).
    pub model: RobotModel,
    /// Consecutive lost cycles after which a motion ends with [`Outcome::CommunicationLost`].
    pub max_lost_cycles: u32,
    /// How long `receive` waits for a state [s], as a multiple of the period.
    pub receive_timeout_periods: f64,
    /// The impedance the loop holds the TCP with when no motion runs: from the first state,
    /// after a stop request.
    pub hold_impedance: Impedance,
    /// Virtual clock: the robot's time runs only while a motion does, so a run is the same
    /// whatever the machine's pace. With no motion the loop waits for the next request, and
    /// when the event ring is full it waits for the supervisor instead of dropping. In real
    /// time the robot never waits: idle cycles hold position, and a full ring drops the sample
    /// and counts it.
    pub virtual_clock: bool,
}

/// Capacity of the event ring: several seconds of samples at 1 kHz.
pub const EVENT_CAPACITY: usize = 16_384;
/// Capacity of the request queue.
pub const REQUEST_CAPACITY: usize = 64;
/// How long a joint move waits for its plan before it ends with [`Outcome::PlanFailed`]
/// (wall time: the worker answers in microseconds, this long means it has stopped).
pub const PLAN_WAIT: Duration = Duration::from_millis(500);
/// Samples the trigger's moving average spans.
pub const FORCE_WINDOW: usize = 20;

/// The supervisor's side of a running loop.
pub struct ControlHandle<B: Backend> {
    pub requests: rtrb::Producer<Request>,
    pub events: rtrb::Consumer<Event>,
    pub thread: JoinHandle<(B, LoopStats)>,
    /// What the loop shows of itself to other threads (a watchdog, a status API).
    pub telemetry: Arc<Telemetry>,
}

/// Published by the loop every cycle with relaxed atomic stores (no lock, no allocation);
/// read by anyone. Values are each consistent, not with each other.
#[derive(Debug, Default)]
pub struct Telemetry {
    /// Cycles run, waits for the supervisor included (a watchdog's proof of life): it stops
    /// when the loop stalls.
    heartbeat: AtomicU64,
    /// The robot's clock at the last state received [s], as `f64` bits.
    robot_time: AtomicU64,
    /// The averaged external force's magnitude [N], as `f64` bits.
    external_force: AtomicU64,
    /// The last state's session, as [`SessionState`]'s index.
    session: AtomicU8,
    /// More cycles lost in a row than the loop tolerates: the robot is not talking.
    link_lost: AtomicBool,
}

/// Wall time without a cycle after which a loop counts as hung: it cycles every period even
/// while the robot is silent (each receive ends at its deadline) and while it waits for the
/// supervisor, so only a loop stuck inside its backend (a hung driver) stops its heartbeat.
pub const LOOP_STALL: Duration = Duration::from_secs(3);

/// Watches a loop's heartbeat from another thread: [`StallWatch::stalled`] once it has stood
/// still for [`LOOP_STALL`].
#[derive(Clone, Copy, Debug)]
pub struct StallWatch {
    seen: u64,
    since: Instant,
}

impl Default for StallWatch {
    fn default() -> Self {
        Self {
            seen: u64::MAX,
            since: Instant::now(),
        }
    }
}

impl StallWatch {
    /// Whether `telemetry`'s heartbeat has not moved for [`LOOP_STALL`] since it was last seen
    /// moving by this watch.
    pub fn stalled(&mut self, telemetry: &Telemetry) -> bool {
        let heartbeat = telemetry.heartbeat();
        if heartbeat != self.seen {
            *self = Self {
                seen: heartbeat,
                since: Instant::now(),
            };
            return false;
        }
        self.since.elapsed() > LOOP_STALL
    }
}

impl Telemetry {
    pub fn heartbeat(&self) -> u64 {
        self.heartbeat.load(Ordering::Relaxed)
    }

    pub fn robot_time(&self) -> f64 {
        f64::from_bits(self.robot_time.load(Ordering::Relaxed))
    }

    pub fn external_force(&self) -> f64 {
        f64::from_bits(self.external_force.load(Ordering::Relaxed))
    }

    pub fn session(&self) -> SessionState {
        match self.session.load(Ordering::Relaxed) {
            1 => SessionState::MonitoringWait,
            2 => SessionState::MonitoringReady,
            3 => SessionState::CommandingWait,
            4 => SessionState::CommandingActive,
            _ => SessionState::Idle,
        }
    }

    /// The robot has not been heard for more cycles than the loop tolerates (the session is
    /// then the last one heard, not the robot's now).
    pub fn link_lost(&self) -> bool {
        self.link_lost.load(Ordering::Relaxed)
    }

    fn beat(&self, link_lost: bool) {
        self.heartbeat.fetch_add(1, Ordering::Relaxed);
        self.link_lost.store(link_lost, Ordering::Relaxed);
    }

    fn publish(&self, state: &RobotState, external_force: f64) {
        let session = match state.session {
            SessionState::Idle => 0,
            SessionState::MonitoringWait => 1,
            SessionState::MonitoringReady => 2,
            SessionState::CommandingWait => 3,
            SessionState::CommandingActive => 4,
        };
        self.robot_time
            .store(state.time.to_bits(), Ordering::Relaxed);
        self.external_force
            .store(external_force.to_bits(), Ordering::Relaxed);
        self.session.store(session, Ordering::Relaxed);
    }
}

/// Starts the loop on its own thread. It holds the robot where it is until the first motion.
pub fn spawn<B: Backend + 'static>(
    backend: B,
    settings: LoopSettings,
) -> std::io::Result<ControlHandle<B>> {
    let (requests, request_consumer) = rtrb::RingBuffer::new(REQUEST_CAPACITY);
    let (event_producer, events) = rtrb::RingBuffer::new(EVENT_CAPACITY);
    let telemetry = Arc::new(Telemetry::default());
    let loop_telemetry = Arc::clone(&telemetry);
    let mut control = ControlLoop::new(backend, settings, request_consumer, event_producer)?;
    control.telemetry = loop_telemetry;
    let thread = std::thread::Builder::new()
        .name("selfcal-control".into())
        .spawn(move || {
            control.run();
            let ControlLoop { backend, stats, .. } = control;
            (backend, stats)
        })?;
    Ok(ControlHandle {
        requests,
        events,
        thread,
        telemetry,
    })
}

/// The loop's state. Everything it needs is allocated when it is built.
pub struct ControlLoop<B: Backend> {
    backend: B,
    settings: LoopSettings,
    requests: rtrb::Consumer<Request>,
    events: rtrb::Producer<Event>,
    active: Option<Active>,
    /// The command held when no motion runs, and the last one sent.
    command: Command,
    state: RobotState,
    have_state: bool,
    lost_in_a_row: u32,
    force_window: [Vector3<f64>; FORCE_WINDOW],
    force_sum: Vector3<f64>,
    force_next: usize,
    stats: LoopStats,
    last_wake: Option<Instant>,
    shutdown: bool,
    telemetry: Arc<Telemetry>,
    planner: Planner,
    /// This cycle's waits on other threads under the virtual clock (for a plan, for room in
    /// the event ring): their time, not the loop's, so left out of the cycle's compute (the
    /// plan's own time is `stats.planning`).
    waited: Duration,
    /// The running joint move's plan: its ticket and when it was asked for (none once it came
    /// or when no plan is awaited).
    plan_asked: Option<(u64, Instant)>,
    /// The last plan ticket given: each request gets its own, so a stopped motion's late reply
    /// can never start another motion, whatever the supervisor's motion ids.
    plan_ticket: u64,
    /// The loop thread's scheduling, once [`ControlLoop::run`] watches it (none where the
    /// kernel does not allow it).
    scheduling: Option<scheduling::SchedulingWatch>,
    /// Its stamp when the current stretch of this cycle's own compute began.
    compute_stamp: u32,
    /// Whether the host took the core away during this cycle's own compute.
    interrupted: bool,
}

impl<B: Backend> ControlLoop<B> {
    pub fn new(
        backend: B,
        settings: LoopSettings,
        requests: rtrb::Consumer<Request>,
        events: rtrb::Producer<Event>,
    ) -> std::io::Result<Self> {
        Ok(Self {
            backend,
            settings,
            requests,
            events,
            active: None,
            command: Command::default(),
            state: RobotState::default(),
            have_state: false,
            lost_in_a_row: 0,
            force_window: [Vector3::zeros(); FORCE_WINDOW],
            force_sum: Vector3::zeros(),
            force_next: 0,
            stats: LoopStats::default(),
            last_wake: None,
            shutdown: false,
            telemetry: Arc::new(Telemetry::default()),
            planner: Planner::spawn()?,
            waited: Duration::ZERO,
            plan_asked: None,
            plan_ticket: 0,
            scheduling: None,
            compute_stamp: 0,
            interrupted: false,
        })
    }

    /// Watches the calling thread, the one that will cycle, for the host's interruptions
    /// ([`scheduling`]); whether the kernel allows it. [`ControlLoop::run`] does it first.
    pub fn watch_scheduling(&mut self) -> bool {
        self.scheduling = scheduling::SchedulingWatch::open();
        self.stats.scheduling_watched = self.scheduling.is_some();
        self.stats.scheduling_watched
    }

    /// Cycles until shut down, on the calling thread.
    pub fn run(&mut self) {
        self.watch_scheduling();
        while !self.shutdown {
            if self.settings.virtual_clock && self.have_state && self.active.is_none() {
                while self.requests.is_empty() {
                    // Waiting on the supervisor is being alive, too.
                    self.telemetry.beat(false);
                    std::thread::yield_now();
                }
            }
            self.cycle();
        }
    }

    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// One cycle. Allocation-free.
    pub fn cycle(&mut self) {
        let period = self.backend.period();
        let deadline = Duration::from_secs_f64(period * self.settings.receive_timeout_periods);
        let received = self.backend.receive(deadline);
        let wake = Instant::now();
        self.interrupted = false;
        self.compute_resumed();
        if let Some(last) = self.last_wake {
            let jitter = (wake - last).as_secs_f64() - period;
            self.stats.jitter.record(jitter.abs());
        }
        self.last_wake = Some(wake);
        self.stats.cycles += 1;
        match received {
            Ok(state) => {
                self.lost_in_a_row = 0;
                if self.have_state && state.sequence > self.state.sequence + 1 {
                    self.stats.lost_cycles += state.sequence - self.state.sequence - 1;
                }
                self.state = state;
                if !self.have_state {
                    self.have_state = true;
                    self.command =
                        hold_here(&self.settings.model, &state, self.settings.hold_impedance);
                }
                self.filter_force();
                self.telemetry
                    .publish(&self.state, self.filtered_force().norm());
            }
            Err(BackendError::Timeout(_)) => {
                self.lost_in_a_row += 1;
                self.stats.timeouts += 1;
            }
            Err(_) => {
                self.lost_in_a_row = self.settings.max_lost_cycles + 1;
            }
        }
        self.telemetry
            .beat(self.lost_in_a_row > self.settings.max_lost_cycles);
        self.take_request();
        self.take_plans();
        if self.have_state {
            self.advance();
        }
        // A lost answer costs the robot a cycle; there is nothing better to do than to try.
        let _ = self.backend.send(&self.command);
        let compute = wake.elapsed().saturating_sub(self.waited);
        self.compute_paused();
        self.waited = Duration::ZERO;
        self.stats.compute.record(compute.as_secs_f64());
        if self.scheduling.is_some() {
            if self.interrupted {
                self.stats.interrupted_cycles += 1;
            } else {
                self.stats
                    .compute_uninterrupted
                    .record(compute.as_secs_f64());
            }
        }
    }

    /// Ends a stretch of the cycle's own compute (at a wait on another thread, or at the
    /// cycle's end), noting whether the host took the core away during it.
    fn compute_paused(&mut self) {
        if let Some(watch) = &self.scheduling
            && watch.stamp() != self.compute_stamp
        {
            self.interrupted = true;
        }
    }

    /// Begins a stretch of the cycle's own compute (at the wake-up, or after a wait).
    fn compute_resumed(&mut self) {
        if let Some(watch) = &self.scheduling {
            self.compute_stamp = watch.stamp();
        }
    }

    fn filter_force(&mut self) {
        let force = self.state.external_force;
        self.force_sum += force - self.force_window[self.force_next];
        self.force_window[self.force_next] = force;
        self.force_next = (self.force_next + 1) % FORCE_WINDOW;
    }

    fn filtered_force(&self) -> Vector3<f64> {
        self.force_sum / FORCE_WINDOW as f64
    }

    fn take_request(&mut self) {
        while let Ok(request) = self.requests.pop() {
            match request {
                Request::Start(motion) => {
                    if let Some(active) = self.active.take() {
                        self.end(active.id, Outcome::Stopped);
                    }
                    if !self.have_state {
                        self.end(motion.id, Outcome::CommunicationLost);
                        continue;
                    }
                    match Active::start(motion, &self.settings.model, &self.state, &self.command) {
                        Ok(active) => self.begin(active),
                        Err(outcome) => self.end(motion.id, outcome),
                    }
                }
                Request::Stop => {
                    if let Some(active) = self.active.take() {
                        self.end(active.id, Outcome::Stopped);
                    }
                    self.command = hold_here(
                        &self.settings.model,
                        &self.state,
                        self.settings.hold_impedance,
                    );
                }
                Request::Shutdown => {
                    if let Some(active) = self.active.take() {
                        self.end(active.id, Outcome::Stopped);
                    }
                    self.shutdown = true;
                }
            }
        }
    }

    /// Makes `active` the running motion, asking the planner for its trajectory if it needs
    /// one; under the virtual clock the plan is waited for here, so the motion starts in this
    /// cycle as if it had been planned in it.
    fn begin(&mut self, active: Active) {
        let id = active.id;
        self.plan_ticket += 1;
        let ticket = self.plan_ticket;
        let request = active.plan_wanted().map(|input| PlanRequest {
            ticket,
            input: input.clone(),
        });
        self.active = Some(active);
        self.plan_asked = None;
        let Some(request) = request else {
            return;
        };
        if !self.planner.ask(request) {
            self.active = None;
            self.end(id, Outcome::PlanFailed);
            return;
        }
        self.plan_asked = Some((ticket, Instant::now()));
        if self.settings.virtual_clock {
            let began = Instant::now();
            self.compute_paused();
            // Replies come in the order asked: earlier ones are stopped motions'.
            while let Some(reply) = self.planner.wait() {
                let ours = reply.ticket == ticket;
                self.deliver(reply);
                if ours {
                    self.waited += began.elapsed();
                    self.compute_resumed();
                    return;
                }
            }
            self.compute_resumed();
            self.active = None;
            self.end(id, Outcome::PlanFailed);
        }
    }

    /// Hands the planner's replies to the motion that asked (a stopped motion's are dropped);
    /// ends a joint move whose plan has not come within [`PLAN_WAIT`].
    fn take_plans(&mut self) {
        while let Some(reply) = self.planner.answer() {
            self.deliver(reply);
        }
        if let Some((_, asked)) = self.plan_asked
            && asked.elapsed() > PLAN_WAIT
        {
            self.plan_asked = None;
            if let Some(id) = self
                .active
                .as_ref()
                .filter(|a| a.plan_wanted().is_some())
                .map(|a| a.id)
            {
                self.active = None;
                self.end(id, Outcome::PlanFailed);
            }
        }
    }

    /// A reply for the motion now running (its ticket the one asked for last) starts it; any
    /// other is a stopped motion's, dropped.
    fn deliver(&mut self, reply: PlanReply) {
        self.stats.planning.record(reply.compute_s);
        if self.plan_asked.map(|(ticket, _)| ticket) != Some(reply.ticket) {
            return;
        }
        self.plan_asked = None;
        let Some(active) = self.active.as_mut() else {
            return;
        };
        if let Err(outcome) = active.deliver_plan(reply.trajectory) {
            let id = active.id;
            self.active = None;
            self.end(id, outcome);
        }
    }

    fn advance(&mut self) {
        let Some(mut active) = self.active.take() else {
            return;
        };
        let outcome = if self.lost_in_a_row > self.settings.max_lost_cycles {
            Some(Outcome::CommunicationLost)
        } else if self.state.safety == SafetyState::ProtectiveStop {
            Some(Outcome::ProtectiveStop)
        } else if self.state.session != SessionState::CommandingActive {
            Some(Outcome::SessionLost)
        } else {
            let filtered = self.filtered_force();
            let outcome = active.step(
                &self.settings.model,
                &self.state,
                &filtered,
                self.backend.period(),
                &mut self.command,
            );
            if active.record && self.lost_in_a_row == 0 {
                let sample = sample_of(&self.state, &self.command.impedance, &filtered);
                self.push(Event::Sample {
                    motion: active.id,
                    sample,
                });
            }
            outcome
        };
        match outcome {
            Some(outcome) => {
                if matches!(
                    outcome,
                    Outcome::ProtectiveStop
                        | Outcome::CommunicationLost
                        | Outcome::SessionLost
                        | Outcome::ForceLimit
                ) {
                    // Hold where the robot is, at the motion's own impedance.
                    self.command =
                        hold_here(&self.settings.model, &self.state, self.command.impedance);
                }
                self.end(active.id, outcome);
            }
            None => self.active = Some(active),
        }
    }

    fn end(&mut self, motion: u32, outcome: Outcome) {
        let state = self.state;
        self.push(Event::Ended {
            motion,
            outcome,
            state,
        });
    }

    fn push(&mut self, event: Event) {
        let mut event = event;
        let mut waiting_since = None;
        loop {
            match self.events.push(event) {
                Ok(()) => break,
                Err(rtrb::PushError::Full(back)) => {
                    if !self.settings.virtual_clock {
                        self.stats.dropped_events += 1;
                        return;
                    }
                    if waiting_since.is_none() {
                        self.compute_paused();
                        waiting_since = Some(Instant::now());
                    }
                    event = back;
                    std::thread::yield_now();
                }
            }
        }
        if let Some(since) = waiting_since {
            self.waited += since.elapsed();
            self.compute_resumed();
        }
    }
}

/// A Cartesian command that holds the TCP where the controller sees it now, at `impedance`.
pub fn hold_here(model: &RobotModel, state: &RobotState, impedance: Impedance) -> Command {
    let q = state.measured_joints;
    let psi = model.arm_angle(&q).map_or(0.0, |(psi, _)| psi);
    Command {
        mode: CommandMode::CartesianImpedance,
        joints: q,
        pose: model.tcp(&q),
        arm_angle: psi,
        impedance,
    }
}

fn sample_of(state: &RobotState, impedance: &Impedance, filtered: &Vector3<f64>) -> Sample {
    let seven = |v: &JointVector| -> [f64; 7] { std::array::from_fn(|i| v[i]) };
    let three = |v: &Vector3<f64>| -> [f64; 3] { [v.x, v.y, v.z] };
    Sample {
        time: state.time,
        joints: seven(&state.measured_joints),
        torque: seven(&state.measured_torque),
        external_torque: seven(&state.external_torque),
        force: three(&state.external_force),
        moment: three(&state.external_moment),
        stiffness: three(&impedance.translational),
        filtered_force: three(filtered),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::ConnectionQuality;

    /// A robot that is where it was commanded to be, in session, one cycle per receive.
    struct Follower {
        state: RobotState,
    }

    impl Backend for Follower {
        fn receive(&mut self, _deadline: Duration) -> Result<RobotState, BackendError> {
            self.state.sequence += 1;
            self.state.time += 0.001;
            Ok(self.state)
        }

        fn send(&mut self, command: &Command) -> Result<(), BackendError> {
            if command.mode == CommandMode::JointPosition {
                self.state.measured_joints = command.joints;
            }
            Ok(())
        }

        fn period(&self) -> f64 {
            0.001
        }
    }

    /// A robot whose every tenth send leaves the core for 2 ms, as a host taking it would.
    struct Sleeper {
        state: RobotState,
    }

    impl Backend for Sleeper {
        fn receive(&mut self, _deadline: Duration) -> Result<RobotState, BackendError> {
            self.state.sequence += 1;
            Ok(self.state)
        }

        fn send(&mut self, _command: &Command) -> Result<(), BackendError> {
            if self.state.sequence % 10 == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
            Ok(())
        }

        fn period(&self) -> f64 {
            0.001
        }
    }

    #[test]
    fn cycles_the_host_interrupts_are_kept_apart_from_the_loops_own_compute() {
        let (_requests, request_consumer) = rtrb::RingBuffer::<Request>::new(REQUEST_CAPACITY);
        let (event_producer, _events) = rtrb::RingBuffer::new(EVENT_CAPACITY);
        let settings = LoopSettings {
            model: RobotModel::iiwa7_nominal(),
            max_lost_cycles: 20,
            receive_timeout_periods: 2.0,
            hold_impedance: Impedance::uniform(500.0, 50.0, 0.7),
            virtual_clock: true,
        };
        let robot = Sleeper {
            state: RobotState {
                session: SessionState::CommandingActive,
                quality: ConnectionQuality::Excellent,
                ..RobotState::default()
            },
        };
        let mut control =
            ControlLoop::new(robot, settings, request_consumer, event_producer).unwrap();
        if !control.watch_scheduling() {
            eprintln!("perf events not allowed here: interruptions are not watched");
            for _ in 0..100 {
                control.cycle();
            }
            assert_eq!(control.stats.interrupted_cycles, 0);
            assert_eq!(control.stats.compute_uninterrupted.count(), 0);
            return;
        }
        for _ in 0..200 {
            control.cycle();
        }
        let stats = &control.stats;
        assert_eq!(stats.compute.count(), 200);
        assert!(stats.compute.max() >= 2e-3, "the sleeps are in the compute");
        // Every sleeping cycle is interrupted; a few others may be too, on a busy host.
        assert!(
            (20..=60).contains(&stats.interrupted_cycles),
            "{} interrupted",
            stats.interrupted_cycles
        );
        assert_eq!(
            stats.compute_uninterrupted.count() + stats.interrupted_cycles,
            200
        );
        assert!(
            stats.compute_uninterrupted.max() < 1e-3,
            "no sleep among the uninterrupted: {}",
            stats.compute_uninterrupted.max()
        );
    }

    fn joint_move(id: u32, target: JointVector) -> Request {
        Request::Start(Motion {
            id,
            kind: MotionKind::Joint(JointMove {
                target,
                velocity_fraction: 0.5,
            }),
            limits: MotionLimits {
                force_n: 100.0,
                time_s: 30.0,
                travel_mm: f64::INFINITY,
                anchor: None,
            },
            record: false,
        })
    }

    /// In real time: the cycle that starts a joint move only holds the joints (its plan is the
    /// worker's), and a stopped move's plan arriving late never starts the next move, even
    /// one the supervisor gave the same id.
    #[test]
    fn a_stopped_moves_late_plan_never_starts_the_next_one() {
        let start = JointVector::from_column_slice(&[0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]);
        let first_target = JointVector::from_column_slice(&[0.6, 0.2, 0.3, -1.0, 0.2, 0.5, 0.4]);
        let second_target =
            JointVector::from_column_slice(&[-0.5, 0.7, -0.2, -1.5, -0.3, 1.0, -0.6]);
        let robot = Follower {
            state: RobotState {
                session: SessionState::CommandingActive,
                quality: ConnectionQuality::Excellent,
                measured_joints: start,
                ..RobotState::default()
            },
        };
        let (mut requests, request_consumer) = rtrb::RingBuffer::new(REQUEST_CAPACITY);
        let (event_producer, mut events) = rtrb::RingBuffer::new(EVENT_CAPACITY);
        let settings = LoopSettings {
            model: RobotModel::iiwa7_nominal(),
            max_lost_cycles: 20,
            receive_timeout_periods: 2.0,
            hold_impedance: Impedance::uniform(500.0, 50.0, 0.7),
            virtual_clock: false,
        };
        let mut control =
            ControlLoop::new(robot, settings, request_consumer, event_producer).unwrap();
        control.cycle();
        requests.push(joint_move(1, first_target)).unwrap();
        control.cycle();
        assert_eq!(control.command.mode, CommandMode::JointPosition);
        assert_eq!(control.command.joints, start, "held while the worker plans");
        requests.push(Request::Stop).unwrap();
        control.cycle();
        // The first move's plan is in the ring by now.
        std::thread::sleep(Duration::from_millis(100));
        requests.push(joint_move(1, second_target)).unwrap();
        let mut ended = Vec::new();
        for _ in 0..20_000 {
            control.cycle();
            while let Ok(event) = events.pop() {
                if let Event::Ended { outcome, state, .. } = event {
                    ended.push((outcome, state.measured_joints));
                }
            }
            if ended.len() == 2 {
                break;
            }
        }
        assert_eq!(ended.len(), 2, "{ended:?}");
        assert_eq!(ended[0].0, Outcome::Stopped);
        assert_eq!(ended[1].0, Outcome::Done);
        assert!(
            (ended[1].1 - second_target).amax() < 1e-9,
            "the second move went to its own target: {:?}",
            ended[1].1
        );
        assert_eq!(control.stats.planning.count(), 2);
    }
}
