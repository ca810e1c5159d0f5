//! Reduced campaigns against the simulator: the recordings, the trigger, the stiffness
//! schedule, and one test per fault of the simulator's list.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector3;
use selfcal::campaign::{Progress, Quiet};
use selfcal::config::Config;
use selfcal::model::JointVector;
use selfcal::run::dry_run::{self, DryRunOptions, DryRunReport};
use selfcal::store::{EventKind, PoseKey, PoseStatus, Store, StreamKind};

fn options(poses: usize, scenario: Option<&str>, folder: &std::path::Path) -> DryRunOptions {
    std::fs::create_dir_all(folder).unwrap();
    let scenario = scenario.map(|text| {
        let path = folder.join("scenario.toml");
        std::fs::write(&path, text).unwrap();
        path
    });
    DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: Some(poses),
        plan: None,
        realtime: false,
        seed: Some(3),
        scenario,
        folder: folder.join("campaign"),
        opening: selfcal::run::Opening::New,
        robot: dry_run::RobotSide::InProcess,
    }
}

fn run(poses: usize, scenario: Option<&str>, folder: &std::path::Path) -> DryRunReport {
    run_with(&options(poses, scenario, folder))
}

/// A dry-run of `options` to its end, never aborted.
fn run_with(options: &DryRunOptions) -> DryRunReport {
    dry_run::run(options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn mean_joints(samples: &[selfcal::control::Sample]) -> JointVector {
    JointVector::from_fn(|j, _| {
        samples.iter().map(|s| s.joints[j]).sum::<f64>() / samples.len() as f64
    })
}

fn mean_torque(samples: &[selfcal::control::Sample]) -> JointVector {
    JointVector::from_fn(|j, _| {
        samples.iter().map(|s| s.torque[j]).sum::<f64>() / samples.len() as f64
    })
}

/// Checks every recorded pose: 1000 samples 1 ms apart, at the record stiffness, and the true
/// TCP of the recording on the true centre of its sphere. Returns the recorded keys.
fn check_recordings(report: &DryRunReport) -> Vec<PoseKey> {
    check_recordings_of(report, 1000)
}

/// [`check_recordings`] of a campaign recording `samples_per_pose` a pose.
fn check_recordings_of(report: &DryRunReport, samples_per_pose: usize) -> Vec<PoseKey> {
    let store = Store::open(&report.store_path).unwrap();
    let cell = report
        .simulator
        .as_ref()
        .expect("in-process simulator")
        .cell();
    let mut recorded = Vec::new();
    for row in store.poses().unwrap() {
        if row.status != PoseStatus::Recorded {
            continue;
        }
        let key = row.planned.key;
        let samples = store
            .samples(key)
            .unwrap()
            .expect("a recorded pose has samples");
        // Up to 10% of a recording's cycles may be lost on the way; none is duplicated.
        assert!(
            (samples_per_pose * 9 / 10..=samples_per_pose).contains(&samples.len()),
            "{key:?}: {} samples",
            samples.len()
        );
        for pair in samples.windows(2) {
            let cycles = (pair[1].time - pair[0].time) / 1e-3;
            assert!(
                cycles > 0.999 && (cycles - cycles.round()).abs() < 1e-6,
                "{key:?}: samples on the 1 ms grid"
            );
        }
        assert!(
            samples.iter().all(|s| s.stiffness == [5.0; 3]),
            "{key:?}: recorded at 5 N/m"
        );
        // The recording mapped back through the arm's joints (the reported joints and the
        // torques they carried) and its chain as warm as it was then puts the TCP on the true
        // centre: what the robot recorded is where the coupling sat.
        let centre = cell.spheres[key.sphere].expect("recorded on a present sphere");
        let link = cell
            .joints
            .link_angles(&mean_joints(&samples), &mean_torque(&samples));
        let chain = cell.chain_after(&report.scenario, samples[samples.len() / 2].time);
        let true_arm = cell.true_robot.with_chain(chain);
        let error = (true_arm.tcp_position(&link) - centre).norm();
        assert!(
            error < 0.01,
            "{key:?}: true TCP {error} mm from the true centre"
        );
        recorded.push(key);
    }
    recorded
}

#[test]
fn a_reduced_campaign_records_every_reachable_pose_on_the_true_centres() {
    let dir = tempfile::tempdir().unwrap();
    let report = run(27, None, dir.path());
    let s = &report.summary;
    println!(
        "{s:?}; wall {:.2} s, {:.0}x real time",
        report.wall_time_s,
        report.speed_up()
    );
    assert_eq!(s.planned, 81);
    let recorded = check_recordings(&report);
    assert_eq!(recorded.len(), s.recorded);
    // The far sphere has a pose or two the impedance controller cannot settle on (see the
    // campaign's notes); everything else records.
    assert!(s.recorded >= 78, "{s:?}");
    assert!(!s.aborted);

    let store = Store::open(&report.store_path).unwrap();
    for sphere in 0..3 {
        // The contact move: at (50, 50, 100) N/m, ending on the first cycle whose averaged
        // force against the motion exceeds 7.5 N.
        let contact = store.streams(sphere, StreamKind::Contact).unwrap();
        let last = contact.last().expect("a contact move was recorded");
        assert!(last.iter().all(|s| s.stiffness == [50.0, 50.0, 100.0]));
        let push = |s: &selfcal::control::Sample| Vector3::from(s.filtered_force).norm();
        let n = last.len();
        assert!(
            push(&last[n - 1]) > 7.5,
            "the trigger fired on a force above 7.5 N"
        );
        assert!(push(&last[n - 2]) <= 7.5, "and on the first cycle above it");
        // The settle: 5 s at 5 N/m.
        let settle = store.streams(sphere, StreamKind::Settle).unwrap();
        let last = settle.last().expect("a settle was recorded");
        assert_eq!(last.len(), 5000);
        assert!(last.iter().all(|s| s.stiffness == [5.0; 3]));
    }
    // The schedule: every sweep move at 20 N/m, every hold at 5 N/m.
    let motions = store.events(EventKind::Motion).unwrap();
    assert!(
        motions
            .iter()
            .any(|m| m.starts_with("cartesian move: stiffness 20 20 20 N/m"))
    );
    assert!(
        motions
            .iter()
            .any(|m| m.starts_with("move until force: stiffness 50 50 100 N/m"))
    );
    assert!(
        motions
            .iter()
            .filter(|m| m.starts_with("hold: stiffness 5 5 5 N/m"))
            .count()
            >= 81
    );
}

#[test]
fn fault_sphere_missing_skips_the_sphere_with_its_reason_and_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    let report = run(
        4,
        Some("[[fault]]\nkind = \"sphere_missing\"\nsphere = 2\n"),
        dir.path(),
    );
    let s = &report.summary;
    assert_eq!(s.skipped_spheres.len(), 1, "{s:?}");
    assert_eq!(s.skipped_spheres[0].0, 1);
    assert!(s.skipped_spheres[0].1.contains("no contact"), "{s:?}");
    let recorded = check_recordings(&report);
    assert!(recorded.iter().all(|k| k.sphere != 1));
    assert_eq!(recorded.len(), 8, "spheres 1 and 3 recorded");
    let store = Store::open(&report.store_path).unwrap();
    for row in store
        .poses()
        .unwrap()
        .iter()
        .filter(|r| r.planned.key.sphere == 1)
    {
        assert_eq!(row.status, PoseStatus::Skipped);
        assert!(
            row.reason
                .as_deref()
                .unwrap_or("")
                .contains("no contact within the travel limit")
        );
    }
    // Retreat and retry, bounded by max_retries (3): four contact attempts.
    assert_eq!(store.streams(1, StreamKind::Contact).unwrap().len(), 4);
}

#[test]
fn fault_approach_five_millimetres_off_self_centres() {
    let dir = tempfile::tempdir().unwrap();
    let text = "[[fault]]\nkind = \"approach_offset\"\nsphere = 1\noffset_mm = [5.0, 0.0, 0.0]\n";
    let report = run(4, Some(text), dir.path());
    let store = Store::open(&report.store_path).unwrap();
    let faults = store.events(EventKind::Fault).unwrap();
    assert!(
        !faults.iter().any(|f| f.starts_with("sphere 1:")),
        "{faults:?}"
    );
    let recorded = check_recordings(&report);
    assert_eq!(recorded.iter().filter(|k| k.sphere == 0).count(), 4);
}

#[test]
fn fault_coupling_slip_is_detected_and_the_pose_resumed_once() {
    let dir = tempfile::tempdir().unwrap();
    let report = run(
        6,
        Some("[[fault]]\nkind = \"coupling_slip\"\nat_hold = 3\n"),
        dir.path(),
    );
    let s = &report.summary;
    assert_eq!(report.simulator.as_ref().unwrap().counters().slips, 1);
    assert!(s.faults >= 1 && s.recoveries >= 1, "{s:?}");
    let recorded = check_recordings(&report);
    let mut unique = recorded.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), recorded.len(), "no pose recorded twice");
    let store = Store::open(&report.store_path).unwrap();
    let rows = store.poses().unwrap();
    // The slipped pose was re-recorded after re-coupling (its second attempt).
    assert!(
        rows.iter()
            .any(|r| r.status == PoseStatus::Recorded && r.attempts == 2),
        "{rows:?}"
    );
    let faults = store.events(EventKind::Fault).unwrap();
    assert!(
        faults.iter().any(|f| f.contains("travel limit")),
        "the slip shows as the TCP leaving the centre: {faults:?}"
    );
    // Two seatings on sphere 1: the first and the re-coupling.
    assert!(report.simulator.as_ref().unwrap().counters().seatings >= 4);
    // Detected within a bounded number of cycles: the slip comes 200 ms into the third
    // recording hold (the fourth hold of the run, after the settle); the fault follows within
    // 250 cycles.
    let holds: Vec<f64> = store
        .timed_events(EventKind::Motion)
        .unwrap()
        .into_iter()
        .filter(|(_, d)| d.starts_with("hold: stiffness 5 5 5"))
        .map(|(t, _)| t)
        .collect();
    let slip_at = holds[3] + 0.2;
    let (detected_at, _) = store
        .timed_events(EventKind::Fault)
        .unwrap()
        .into_iter()
        .find(|(t, _)| *t >= slip_at)
        .expect("the slip was detected");
    let cycles = ((detected_at - slip_at) * 1e3).round();
    println!("slip detected after {cycles} cycles");
    assert!(
        (0.0..=250.0).contains(&cycles),
        "detected {cycles} cycles after the slip"
    );
}

#[test]
fn fault_force_spike_ends_the_motion_and_is_recovered() {
    let dir = tempfile::tempdir().unwrap();
    // During sphere 1's sweep.
    let text = "[[fault]]\nkind = \"force_spike\"\nat_s = 13.0\nforce_n = [0.0, 0.0, 80.0]\nduration_ms = 100.0\n";
    let report = run(6, Some(text), dir.path());
    let store = Store::open(&report.store_path).unwrap();
    let faults = store.events(EventKind::Fault).unwrap();
    assert!(
        faults.iter().any(|f| f.contains("force limit")),
        "{faults:?}"
    );
    let recorded = check_recordings(&report);
    assert!(recorded.len() >= 17, "{:?}", report.summary);
}

#[test]
fn fault_unreachable_pose_is_skipped_with_its_reason() {
    let dir = tempfile::tempdir().unwrap();
    let text = "[[fault]]\nkind = \"joint_limit\"\njoint = 7\nlimit_deg = 30.0\n";
    let report = run(6, Some(text), dir.path());
    let store = Store::open(&report.store_path).unwrap();
    let rows = store.poses().unwrap();
    let skipped: Vec<_> = rows
        .iter()
        .filter(|r| r.status == PoseStatus::Skipped)
        .collect();
    assert!(!skipped.is_empty(), "some pose needs joint 7 beyond 30 deg");
    for row in &skipped {
        let reason = row.reason.as_deref().unwrap_or("");
        assert!(
            reason.contains("failed")
                || reason.contains("unreachable")
                || reason.contains("sphere skipped"),
            "{reason}"
        );
    }
    check_recordings(&report);
}

#[test]
fn fault_protective_stop_is_waited_out_and_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let text = "[[fault]]\nkind = \"protective_stop\"\nat_s = 17.0\nduration_s = 2.0\n";
    let report = run(6, Some(text), dir.path());
    assert_eq!(
        report
            .simulator
            .as_ref()
            .unwrap()
            .counters()
            .protective_stops,
        1
    );
    let store = Store::open(&report.store_path).unwrap();
    let faults = store.events(EventKind::Fault).unwrap();
    assert!(
        faults.iter().any(|f| f.contains("protective stop")),
        "{faults:?}"
    );
    let recorded = check_recordings(&report);
    assert!(recorded.len() >= 17, "{:?}", report.summary);
}

#[test]
fn fault_dropped_cycles_cost_no_recording() {
    let dir = tempfile::tempdir().unwrap();
    let text = "[[fault]]\nkind = \"dropped_cycles\"\nprobability = 0.0001\n";
    let report = run(4, Some(text), dir.path());
    assert!(report.simulator.as_ref().unwrap().counters().dropped_cycles > 0);
    assert!(report.stats.timeouts > 0);
    // A recording that lost a cycle keeps the rest (on the 1 ms grid, nothing duplicated).
    let recorded = check_recordings(&report);
    assert!(recorded.len() >= 11, "{:?}", report.summary);
}

/// Raises the abort flag after the `after`-th recorded pose.
struct AbortAfter {
    flag: Arc<AtomicBool>,
    after: usize,
    seen: usize,
}

impl Progress for AbortAfter {
    fn pose_finished(&mut self, _key: PoseKey, recorded: bool) {
        if recorded {
            self.seen += 1;
            if self.seen == self.after {
                self.flag.store(true, Ordering::Relaxed);
            }
        }
    }
}

/// Runs `options`' campaign and aborts it after `after` recorded poses.
fn run_aborted_after(options: &DryRunOptions, after: usize) -> DryRunReport {
    let flag = Arc::new(AtomicBool::new(false));
    let mut progress = AbortAfter {
        flag: Arc::clone(&flag),
        after,
        seen: 0,
    };
    let report = dry_run::run(options, &mut progress, flag).unwrap();
    assert!(report.summary.aborted);
    report
}

/// The simulated coupling is free and the arm at home (the end of every abort).
fn assert_decoupled_at_home(report: &DryRunReport) {
    let truth = report.simulator.as_ref().unwrap().ground_truth();
    assert_eq!(truth.coupling, selfcal::sim::CouplingState::Free);
    let home = Config::paper_default().unwrap().process.home_joints;
    assert!(
        (truth.joints - home).amax() < 2e-3,
        "at home: {:?}",
        truth.joints
    );
}

/// Aborts when the contact move on sphere `sphere` (0-based) triggers: mid-settle, with the
/// contact move's setpoint still held deep in the sphere.
struct AbortOnContact {
    flag: Arc<AtomicBool>,
    sphere: usize,
}

impl Progress for AbortOnContact {
    fn contact(&mut self, sphere: usize) {
        if sphere == self.sphere {
            self.flag.store(true, Ordering::Relaxed);
        }
    }
}

#[test]
fn an_abort_during_the_settle_pulls_the_coupling_off_and_goes_home() {
    let dir = tempfile::tempdir().unwrap();
    let options = options(4, None, dir.path());
    let flag = Arc::new(AtomicBool::new(false));
    let mut progress = AbortOnContact {
        flag: Arc::clone(&flag),
        sphere: 1,
    };
    let report = dry_run::run(&options, &mut progress, flag).unwrap();
    assert!(report.summary.aborted);
    assert_eq!(report.summary.recorded, 4, "sphere 1 only");
    let store = Store::open_read_only(&report.store_path).unwrap();
    let faults = store.events(EventKind::Fault).unwrap();
    assert!(
        faults.is_empty(),
        "the pull-off and the way home run clean: {faults:?}"
    );
    assert_decoupled_at_home(&report);
}

#[test]
fn an_abort_request_decouples_and_goes_home() {
    let dir = tempfile::tempdir().unwrap();
    let options = options(6, None, dir.path());
    let report = run_aborted_after(&options, 2);
    assert_eq!(report.summary.recorded, 2);
    assert_decoupled_at_home(&report);
    // And a resumed run finishes the rest without repeating a pose.
    let report = run_with(&options);
    assert!(!report.summary.aborted);
    let recorded = check_recordings(&report);
    assert_eq!(recorded.len(), report.summary.recorded);
    assert!(report.summary.recorded >= 17);
}

/// When the robot's controller is out of its commanding session, asked at every cycle with
/// the robot's time and, when one is sent, the command.
trait Outages: Send + 'static {
    fn down(&mut self, time: f64, command: Option<&selfcal::hal::Command>) -> bool;
}

/// The simulated robot behind a controller with `outages`: while out of its session it
/// reports so and holds, whatever it is sent.
struct OutOfSession<O> {
    robot: selfcal::sim::backend::SimBackend,
    outages: O,
    time: f64,
}

impl<O: Outages> selfcal::hal::Backend for OutOfSession<O> {
    fn receive(
        &mut self,
        deadline: std::time::Duration,
    ) -> Result<selfcal::hal::RobotState, selfcal::hal::BackendError> {
        let mut state = self.robot.receive(deadline)?;
        self.time = state.time;
        if self.outages.down(state.time, None) {
            state.session = selfcal::hal::SessionState::CommandingWait;
        }
        Ok(state)
    }

    fn send(&mut self, command: &selfcal::hal::Command) -> Result<(), selfcal::hal::BackendError> {
        if self.outages.down(self.time, Some(command)) {
            return self.robot.send(&selfcal::hal::Command::default());
        }
        self.robot.send(command)
    }

    fn period(&self) -> f64 {
        self.robot.period()
    }
}

/// A 6-pose campaign (seed 3) of `config`'s cell in `scenario` behind `outages`, on the
/// virtual clock: its result, the outages as they ended, and its store's path.
fn campaign_with_outages<O: Outages>(
    dir: &std::path::Path,
    config: &Config,
    scenario: Option<&std::path::Path>,
    outages: O,
) -> (
    Result<selfcal::campaign::Summary, selfcal::campaign::CampaignError>,
    O,
    std::path::PathBuf,
) {
    use selfcal::campaign::{Campaign, shutdown};
    use selfcal::run::{Opening, loop_settings, open_campaign, simulator_of};
    let mut opened = open_campaign(
        &dir.join("campaign"),
        config,
        Opening::New,
        Some(6),
        None,
        Some(3),
        scenario,
    )
    .unwrap();
    let simulator = simulator_of(config, opened.scenario.clone(), opened.seed).unwrap();
    let robot = OutOfSession {
        robot: selfcal::run::backend::sim_backend(simulator, false, 1.0),
        outages,
        time: 0.0,
    };
    let mut control = selfcal::control::spawn(robot, loop_settings(config, true)).unwrap();
    let outcome = Campaign::new(
        opened.plan,
        &mut control,
        &mut opened.store,
        &mut Quiet,
        Arc::new(AtomicBool::new(false)),
    )
    .run();
    let (robot, _) = shutdown(control).unwrap();
    (outcome, robot.outages, opened.store_path)
}

/// Out of the session for `drop_s` of robot time, twice in the recovery after the first fault
/// (after `after_s`): when the recovery's decouple is commanded, and when, after that drop,
/// its move to the approach posture is.
struct DropsInTheRecovery {
    after_s: f64,
    drop_s: f64,
    until: Option<f64>,
    drops: u32,
}

impl Outages for DropsInTheRecovery {
    fn down(&mut self, time: f64, command: Option<&selfcal::hal::Command>) -> bool {
        use selfcal::hal::CommandMode;
        let dropped = self.until.is_some_and(|until| time < until);
        if let Some(command) = command
            && !dropped
            && time > self.after_s
        {
            let decouple = command.mode == CommandMode::CartesianImpedance
                && command.impedance.translational.x == 2000.0;
            let posture = command.mode == CommandMode::JointPosition;
            if (self.drops == 0 && decouple) || (self.drops == 1 && posture) {
                self.drops += 1;
                self.until = Some(time + self.drop_s);
            }
        }
        self.until.is_some_and(|until| time < until)
    }
}

#[test]
fn a_session_lost_twice_during_a_recovery_costs_no_coupling_attempt() {
    let dir = tempfile::tempdir().unwrap();
    // One retry only: each coupling attempt the link took would bring a sphere nearer to
    // being skipped, two of them past it.
    let config = common::paper_cell_with_retries(dir.path(), 1);
    let scenario = dir.path().join("spike.toml");
    // During sphere 1's sweep, as in the force-spike test: a pose fails and is recovered.
    std::fs::write(
        &scenario,
        "[[fault]]\nkind = \"force_spike\"\nat_s = 13.0\nforce_n = [0.0, 0.0, 80.0]\nduration_ms = 100.0\n",
    )
    .unwrap();
    let drops = DropsInTheRecovery {
        after_s: 13.0,
        drop_s: 2.5,
        until: None,
        drops: 0,
    };
    let (outcome, drops, store_path) =
        campaign_with_outages(dir.path(), &config, Some(&scenario), drops);
    let summary = outcome.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(drops.drops, 2, "both drops happened");
    assert!(summary.skipped_spheres.is_empty(), "{summary:?}");
    let store = Store::open(&store_path).unwrap();
    let links = store.events(EventKind::Link).unwrap();
    assert_eq!(links.len(), 4, "each drop waited for and logged: {links:?}");
    assert!(
        links[0].contains("lost") && links[1].contains("back"),
        "{links:?}"
    );
    let faults = store.events(EventKind::Fault).unwrap();
    assert!(
        faults.iter().any(|f| f.contains("force limit")),
        "the recovery came from the spike: {faults:?}"
    );
    // Each wait holds thousands of times; the log has one event for each run of holds.
    let holds = store
        .events(EventKind::Motion)
        .unwrap()
        .into_iter()
        .filter(|m| m.starts_with("hold"))
        .count();
    assert!(
        holds < 100,
        "{holds} hold events (one per hold: about 5,000)"
    );
    let sphere_1: Vec<_> = store
        .poses()
        .unwrap()
        .into_iter()
        .filter(|p| p.planned.key.sphere == 0)
        .collect();
    assert!(
        sphere_1.iter().all(|p| p.status == PoseStatus::Recorded),
        "sphere 1 completed: {sphere_1:?}"
    );
}

/// A session that flaps from `after_s` on: up for `up_s`, down for `down_s`, again and
/// again, so that every coupled step longer than `up_s` is cut off.
struct Flapping {
    after_s: f64,
    up_s: f64,
    down_s: f64,
}

impl Outages for Flapping {
    fn down(&mut self, time: f64, _command: Option<&selfcal::hal::Command>) -> bool {
        time > self.after_s && (time - self.after_s) % (self.up_s + self.down_s) >= self.up_s
    }
}

#[test]
fn a_link_that_keeps_failing_stops_the_campaign_resumable_instead_of_going_round() {
    use selfcal::campaign::CampaignError;
    let dir = tempfile::tempdir().unwrap();
    let config = Config::paper_default().unwrap();
    // From sphere 1's sweep on: 0.3 s up, 0.05 s down; no coupled step gets through.
    let flapping = Flapping {
        after_s: 13.0,
        up_s: 0.3,
        down_s: 0.05,
    };
    let (outcome, _, store_path) = campaign_with_outages(dir.path(), &config, None, flapping);
    match outcome {
        Err(CampaignError::LinkDown(why)) => {
            assert!(why.contains("cut off"), "{why}");
        }
        other => panic!("expected the campaign to stop on the link: {other:?}"),
    }
    // Nothing was spent: no sphere skipped, no pose skipped for the link.
    let store = Store::open(&store_path).unwrap();
    let skipped: Vec<_> = store
        .poses()
        .unwrap()
        .into_iter()
        .filter(|p| p.status == PoseStatus::Skipped)
        .collect();
    assert!(skipped.is_empty(), "{skipped:?}");
}

/// The poses of a plan as a file: sphere 1's third and fifth beyond a joint limit, sphere 3
/// before sphere 2.
const PLAN: &str = "[[sphere]]
sphere = 1
poses_deg = [[-20.0, -20.0, 0.0, 10.0], [10.0, 10.0, -10.0, -10.0], [0.0, 0.0, 0.0, 170.0], [-10.0, 0.0, 10.0, 0.0], [90.0, 0.0, 0.0, 0.0], [20.0, -10.0, 0.0, 20.0]]
[[sphere]]
sphere = 3
poses_deg = [[-20.0, -20.0, 0.0, 10.0], [0.0, -10.0, 0.0, 20.0], [10.0, 20.0, -20.0, 0.0], [20.0, 0.0, 10.0, -10.0], [-10.0, 10.0, 0.0, 0.0]]
[[sphere]]
sphere = 2
poses_deg = [[20.0, 20.0, 0.0, -10.0], [0.0, 10.0, 10.0, 20.0], [-20.0, -20.0, 0.0, 10.0], [-20.0, 0.0, -10.0, 10.0], [10.0, -10.0, 0.0, -20.0]]
";

fn plan_options(folder: &std::path::Path, text: &str) -> DryRunOptions {
    let mut options = options(5, None, folder);
    let path = folder.join("plan.toml");
    std::fs::write(&path, text).unwrap();
    options.poses_per_sphere = None;
    options.plan = Some(selfcal::campaign::plan_file::read_plan(&path).unwrap());
    options
}

#[test]
fn a_plan_file_records_exactly_its_poses_and_refuses_the_unreachable_before_the_robot_moves() {
    let dir = tempfile::tempdir().unwrap();
    let options = plan_options(dir.path(), &format!("record_hold_s = 0.4\n{PLAN}"));
    let plan = options.plan.clone().unwrap();
    assert_eq!(plan.record_hold_s, Some(0.4));
    options.check_calibratable().unwrap();
    // Aborted after two recordings, then resumed without the plan: it keeps its own poses
    // and its own recording length.
    let report = run_aborted_after(&options, 2);
    assert!(report.plan_origin.as_deref().unwrap().contains("plan.toml"));
    let mut resumed = options.clone();
    resumed.plan = None;
    resumed.opening = selfcal::run::Opening::Resume;
    let report = run_with(&resumed);
    assert!(!report.summary.aborted);
    assert!(report.plan_origin.as_deref().unwrap().contains("plan.toml"));
    assert_eq!(report.summary.planned, 16);
    assert_eq!(report.summary.recorded, 14, "{:?}", report.summary);
    assert_eq!(report.summary.skipped, 2);

    let store = Store::open_read_only(&report.store_path).unwrap();
    let rows = store.poses().unwrap();
    let submitted = plan.planned_poses();
    assert_eq!(rows.len(), submitted.len(), "exactly the submitted poses");
    for (row, pose) in rows.iter().zip(&submitted) {
        assert_eq!(row.planned, *pose);
    }
    let finished = store.finished_since(1, usize::MAX).unwrap();
    // The refused come first, before a pose was recorded, never tried, with their reasons.
    for (finished, (index, joint)) in finished.iter().zip([(2, "joint 2"), (4, "joint 6")]) {
        assert_eq!(finished.row.planned.key, PoseKey { sphere: 0, index });
        assert_eq!(finished.row.status, PoseStatus::Skipped);
        assert_eq!(finished.row.attempts, 0);
        let reason = finished.row.reason.as_deref().unwrap();
        assert!(
            reason.starts_with("unreachable: ") && reason.contains(joint),
            "{reason}"
        );
    }
    let order: Vec<PoseKey> = finished[2..].iter().map(|p| p.row.planned.key).collect();
    let in_plan_order: Vec<PoseKey> = [
        (0, 0),
        (0, 1),
        (0, 3),
        (0, 5),
        (1, 0),
        (1, 1),
        (1, 2),
        (1, 3),
        (1, 4),
        (2, 0),
        (2, 1),
        (2, 2),
        (2, 3),
        (2, 4),
    ]
    .iter()
    .map(|&(sphere, index)| PoseKey { sphere, index })
    .collect();
    assert_eq!(order, in_plan_order, "recorded in the plan's order");
    let recorded = check_recordings_of(&report, 400);
    assert_eq!(recorded.len(), 14);
    // The calibration runs on the plan's poses.
    let calibrated = selfcal::calib::pipeline::calibrate_store(
        &options.folder,
        None,
        &selfcal::calib::pipeline::MethodSpec::Ours,
        None,
    );
    assert!(calibrated.is_ok(), "{:?}", calibrated.err());
}

#[test]
fn a_campaign_resumed_with_another_sweep_than_its_own_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let options = plan_options(dir.path(), PLAN);
    run_aborted_after(&options, 1);
    let other = plan_options(
        dir.path(),
        &PLAN.replace("[-20.0, -20.0, 0.0, 10.0]", "[-20.0, -20.0, 0.0, 0.0]"),
    );
    let shorter = plan_options(dir.path(), &format!("record_hold_s = 0.5\n{PLAN}"));
    let mut grid = options.clone();
    grid.plan = None;
    grid.poses_per_sphere = Some(5);
    for (options, stored, requested) in [
        (
            other,
            "16 poses from the plan file",
            "16 poses from the plan file",
        ),
        (
            shorter,
            "16 poses from the plan file",
            "16 poses from the plan file",
        ),
        (grid, "16 poses from the plan file", "5 poses per sphere"),
    ] {
        let error = dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
            .err()
            .unwrap()
            .to_string();
        assert!(
            error.contains(&format!("holds a campaign of {stored}"))
                && error.contains(&format!("not {requested}")),
            "{error}"
        );
    }
    let shorter = plan_options(dir.path(), &format!("record_hold_s = 0.5\n{PLAN}"));
    let error = dry_run::run(&shorter, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .err()
        .unwrap()
        .to_string();
    assert!(error.contains("recorded 0.5 s each"), "{error}");
    // A campaign of the grid refuses a plan.
    let grid_dir = tempfile::tempdir().unwrap();
    let grid = self::options(5, None, grid_dir.path());
    run_aborted_after(&grid, 1);
    let mut planned = plan_options(grid_dir.path(), PLAN);
    planned.folder = grid.folder.clone();
    let error = dry_run::run(&planned, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .err()
        .unwrap()
        .to_string();
    assert!(
        error.contains("holds a campaign of 5 poses per sphere, not 16 poses from"),
        "{error}"
    );
}

#[test]
fn a_plan_with_a_sphere_too_small_to_calibrate_is_refused_before_the_robot_moves() {
    let dir = tempfile::tempdir().unwrap();
    let five = "[[0.0, 0.0, 0.0, 0.0], [0.0, 10.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0], [0.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 10.0]]";
    let two = "[[0.0, 0.0, 0.0, 0.0], [0.0, 10.0, 0.0, 0.0]]";
    for (spheres, refused) in [
        ([five, two, five], "sphere 2 of the plan has 2 poses"),
        ([five, five, ""], "sphere 3 of the plan has 0 poses"),
        ([five, five, five], ""),
    ] {
        let text: String = spheres
            .iter()
            .enumerate()
            .filter(|(_, poses)| !poses.is_empty())
            .map(|(s, poses)| format!("[[sphere]]\nsphere = {}\nposes_deg = {poses}\n", s + 1))
            .collect();
        let options = plan_options(dir.path(), &text);
        match options.check_calibratable() {
            Ok(()) => assert!(refused.is_empty(), "{text}: accepted"),
            Err(error) => {
                let error = error.to_string();
                assert!(
                    !refused.is_empty()
                        && error.contains(refused)
                        && error.contains("the fit needs at least 5 on each of the three spheres"),
                    "{error}"
                );
            }
        }
    }
}

#[test]
fn the_predicted_robot_time_of_a_plan_is_the_dry_runs_within_five_percent() {
    let config = Config::paper_default().unwrap();
    let columns = selfcal::calib::selection::design_columns(&config).unwrap();
    for (name, plan) in [
        (
            "8 a sphere spread over the grid",
            selfcal::campaign::plan_file::SweepPlan::from_grid(&config.process.sweep, Some(8)),
        ),
        (
            "a selection of 24",
            selfcal::calib::selection::select(&config, &columns, 24, 5)
                .unwrap()
                .plan,
        ),
        (
            "8 a sphere recorded 0.25 s each",
            selfcal::campaign::plan_file::SweepPlan::from_grid(&config.process.sweep, Some(8))
                .with_record_hold_s(Some(0.25))
                .unwrap(),
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut options = options(5, None, dir.path());
        options.poses_per_sphere = None;
        options.plan = Some(plan);
        let report = run_with(&options);
        assert_eq!(report.summary.faults, 0, "{name}: {:?}", report.summary);
        let (predicted, measured) = (report.predicted.total_s(), report.summary.robot_time_s);
        assert!(
            (predicted / measured - 1.0).abs() < 0.05,
            "{name}: predicted {predicted:.1} s, the robot's clock {measured:.1} s"
        );
    }
}

#[test]
fn a_pose_beyond_the_wrists_wrap_is_reached_by_seating_the_coupling_again_without_a_fault() {
    // On sphere 2, (0, -20, -20, -10) and (0, -20, -10, -10) have joint 5 at -147.0 and +167.3
    // deg: the coupled move between them would pass the joint's 170 deg limit.
    let text = "
[[sphere]]
sphere = 1
poses_deg = [[10.0, 10.0, -10.0, -10.0], [-10.0, 0.0, 10.0, 0.0]]
[[sphere]]
sphere = 2
poses_deg = [[0.0, -20.0, -20.0, -10.0], [0.0, -20.0, -10.0, -10.0], [0.0, -20.0, -10.0, -20.0]]
[[sphere]]
sphere = 3
poses_deg = [[0.0, -10.0, 0.0, 20.0], [10.0, 20.0, -20.0, 0.0]]
";
    let dir = tempfile::tempdir().unwrap();
    let options = plan_options(dir.path(), text);
    let report = run_with(&options);
    assert_eq!(report.summary.recorded, 7, "{:?}", report.summary);
    assert_eq!(report.summary.faults, 0, "{:?}", report.summary);
    assert_eq!(report.summary.recoveries, 0, "{:?}", report.summary);
    assert_eq!(report.summary.recouplings, 1, "{:?}", report.summary);
    let store = Store::open_read_only(&report.store_path).unwrap();
    let recoupled = store.events(EventKind::Recouple).unwrap();
    assert_eq!(recoupled.len(), 1, "{recoupled:?}");
    assert!(
        recoupled[0].starts_with("sphere 2: no coupled move reaches pose_index 1 "),
        "{}",
        recoupled[0]
    );
    // The estimate foresaw it.
    assert_eq!(report.predicted.recouplings, 1);
    let (predicted, measured) = (report.predicted.total_s(), report.summary.robot_time_s);
    assert!(
        (predicted / measured - 1.0).abs() < 0.05,
        "predicted {predicted:.1} s, the robot's clock {measured:.1} s"
    );
}

#[test]
fn a_coupled_move_is_reached_though_the_true_arm_cannot_take_the_nominal_arm_angle() {
    // Seed 2's true arm, held by the coupling, stays at an arm angle (as the nominal model
    // reads its joints) 0.14 deg from the target on a few poses: a reached check at the
    // orientation's 0.11 deg made four faults of one and skipped it.
    let dir = tempfile::tempdir().unwrap();
    let mut options = options(27, None, dir.path());
    options.seed = Some(2);
    let report = run_with(&options);
    assert_eq!(report.summary.faults, 0, "{:?}", report.summary);
    assert_eq!(report.summary.skipped, 0, "{:?}", report.summary);
    assert_eq!(report.summary.recorded, 81);
}

#[test]
fn a_store_of_one_kind_of_campaign_is_never_opened_as_the_other() {
    use selfcal::run::{CampaignKind, Opening, RunError, open_campaign, open_tracker_campaign};
    let config = Config::paper_default().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let spheres = dir.path().join("spheres");
    let tracker = dir.path().join("tracker");
    open_campaign(
        &spheres,
        &config,
        Opening::New,
        Some(6),
        None,
        Some(3),
        None,
    )
    .unwrap();
    let opened =
        open_tracker_campaign(&tracker, &config, Opening::New, None, Some(3), None).unwrap();
    assert_eq!(
        opened.groups.len(),
        8,
        "the paper's 7 arcs and its calibration set"
    );
    drop(opened);
    assert_eq!(
        CampaignKind::stored_in(&spheres).unwrap(),
        Some(CampaignKind::Spheres)
    );
    assert_eq!(
        CampaignKind::stored_in(&tracker).unwrap(),
        Some(CampaignKind::Tracker)
    );
    assert_eq!(
        CampaignKind::stored_in(&dir.path().join("none")).unwrap(),
        None
    );
    let other_kind = |refused: RunError, stored: &str, requested: &str| {
        assert!(
            matches!(&refused, RunError::OtherKind { stored: s, .. } if *s == stored),
            "{refused}"
        );
        let says = format!("holds a {stored} campaign, not a {requested} one");
        assert!(refused.to_string().contains(&says), "{refused}");
    };
    for opening in [Opening::Resume, Opening::New] {
        let refused = open_tracker_campaign(&spheres, &config, opening, None, None, None);
        other_kind(refused.err().unwrap(), "sphere", "tracker");
        let refused = open_campaign(&tracker, &config, opening, None, None, None, None);
        other_kind(refused.err().unwrap(), "tracker", "sphere");
    }
    // Refused before anything was written: no plan of the other kind, no resume.
    let store = Store::open_read_only(&spheres.join(selfcal::store::STORE_FILE)).unwrap();
    assert!(!store.has_tracker_plan().unwrap());
    assert_eq!(store.event_count(EventKind::Resume).unwrap(), 0);
    let store = Store::open_read_only(&tracker.join(selfcal::store::STORE_FILE)).unwrap();
    assert!(!store.has_planned_poses().unwrap());
    assert_eq!(store.event_count(EventKind::Resume).unwrap(), 0);
}
