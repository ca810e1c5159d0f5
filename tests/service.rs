//! `selfcal run` as a process: a campaign driven over gRPC with a subscriber that drops and
//! reconnects, a SIGTERM mid-sweep, a restart that resumes; the token rules; the watchdog.

use std::fs::Permissions;
use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use selfcal::calib::laser::TrackerPlan;
use selfcal::config::DEFAULT_CONFIG_TOML;
use selfcal::service::client::{self, BearerToken, Client};
use selfcal::service::proto::{
    AbortCampaignRequest, CampaignKind, GetStatusRequest, PlanPose, PoseRecord,
    StartCampaignRequest, StreamPosesRequest,
};
use selfcal::store::{EventKind, PoseStatus, Store};

/// Robot seconds per wall second of the simulated cell in these tests.
const SPEED: f64 = 20.0;
/// The safe stop's bound in these tests [s] (configured as `service.stop_timeout_s`).
const STOP_BOUND_S: f64 = 30.0;

/// The paper's cell with the simulator in (accelerated) real time, the store in `dir`, the API
/// on an ephemeral port, and no real-time privileges asked for.
fn cell_config(dir: &Path, service: &str, sim_extra: &str) -> PathBuf {
    // The store path ("campaigns") is relative to the file: inside `dir`.
    let text = DEFAULT_CONFIG_TOML.replace(
        "realtime = false",
        &format!("realtime = true\nspeed = {SPEED}\n{sim_extra}"),
    );
    // An ephemeral port unless the test says otherwise: tests run side by side.
    let listen = if service.contains("listen") {
        ""
    } else {
        "listen = \"127.0.0.1:0\"\n"
    };
    let text = format!(
        "{text}\n[service]\nstop_timeout_s = {STOP_BOUND_S}\n{listen}{service}\n\
         [service.realtime]\npriority = 0\nlock_memory = false\n"
    );
    let path = dir.join("cell.toml");
    std::fs::write(&path, text).unwrap();
    path
}

struct Daemon {
    child: Child,
    address: String,
    /// Each stderr line with when it arrived.
    lines: mpsc::Receiver<(Instant, String)>,
    /// Lines that came before the API's (a warning may), then when the API's came.
    early: std::cell::RefCell<Vec<(Instant, String)>>,
    api_up: Instant,
}

impl Daemon {
    fn start(config: &Path, env: &[(&str, &str)]) -> Self {
        Self::start_with(config, env, &[])
    }

    fn start_with(config: &Path, env: &[(&str, &str)], args: &[&str]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_selfcal"));
        command
            .args(["run", "--config"])
            .arg(config)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (key, value) in env {
            command.env(key, value);
        }
        let mut child = command.spawn().unwrap();
        let stderr = child.stderr.take().unwrap();
        let (sender, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                eprintln!("  daemon: {line}");
                if sender.send((Instant::now(), line)).is_err() {
                    return;
                }
            }
        });
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut early = Vec::new();
        let (address, api_up) = loop {
            let (at, line) = lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .expect("the daemon announces its API within 30 s");
            if let Some((_, address)) = line.split_once("API listening on ") {
                break (format!("http://{address}"), at);
            }
            early.push((at, line));
        };
        Self {
            child,
            address,
            lines,
            early: std::cell::RefCell::new(early),
            api_up,
        }
    }

    fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, signal) }, 0);
    }

    /// Waits for the exit, at most `bound`.
    fn wait(&mut self, bound: Duration) -> (ExitStatus, Duration) {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return (status, start.elapsed());
            }
            assert!(
                start.elapsed() < bound,
                "the daemon did not exit within {bound:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for a stderr line containing `text`.
    fn expect_line(&self, text: &str, within: Duration) -> String {
        self.expect_timed_line(text, within).1
    }

    /// The first stderr line containing `text` not yet looked at (those before the API's
    /// first), and when it arrived; waits at most `within`.
    fn expect_timed_line(&self, text: &str, within: Duration) -> (Instant, String) {
        let mut early = self.early.borrow_mut();
        if let Some(found) = early.iter().position(|(_, line)| line.contains(text)) {
            return early.remove(found);
        }
        early.clear();
        let deadline = Instant::now() + within;
        loop {
            let (at, line) = self
                .lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .unwrap_or_else(|_| panic!("no line with {text:?} within {within:?}"));
            if line.contains(text) {
                return (at, line);
            }
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

async fn connect(address: &str, token: Option<&str>) -> Client {
    client::connect(address, BearerToken::new(token).unwrap())
        .await
        .unwrap()
}

async fn get_status(client: &mut Client) -> selfcal::service::proto::Status {
    client
        .get_status(GetStatusRequest {})
        .await
        .unwrap()
        .into_inner()
}

/// The pose stream of `campaign` (empty: the current one) from `from` on.
async fn poses_from(
    client: &mut Client,
    campaign: &str,
    from: u64,
    include_samples: bool,
) -> tonic::Streaming<PoseRecord> {
    client
        .stream_poses(StreamPosesRequest {
            campaign: campaign.to_owned(),
            from_sequence: from,
            include_samples,
        })
        .await
        .unwrap()
        .into_inner()
}

/// Where a subscriber that has `received` these poses continues: after the last one.
fn next_sequence(received: &[PoseRecord]) -> u64 {
    received.last().map_or(1, |pose| pose.sequence + 1)
}

/// Reads up to `count` poses of a stream (all of it when `None`), with a deadline.
async fn read_poses(
    stream: &mut tonic::Streaming<PoseRecord>,
    count: Option<usize>,
) -> Vec<PoseRecord> {
    let mut poses = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(120);
    while count.is_none_or(|n| poses.len() < n) {
        match tokio::time::timeout_at(deadline, stream.message()).await {
            Ok(Ok(Some(pose))) => poses.push(pose),
            Ok(Ok(None)) => break,
            // The daemon went away mid-stream (the SIGTERM case).
            Ok(Err(_)) => break,
            Err(_) => panic!("the pose stream stalled: {} poses so far", poses.len()),
        }
    }
    poses
}

#[test]
fn a_campaign_over_grpc_streams_every_pose_once_through_a_reconnect_a_stop_and_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_config(dir.path(), "", "");
    let runtime = runtime();
    let mut daemon = Daemon::start(&config, &[]);
    let mut received: Vec<PoseRecord> = Vec::new();
    let campaign = runtime.block_on(async {
        let mut client = connect(&daemon.address, None).await;
        let started = client
            .start_campaign(StartCampaignRequest {
                new_campaign: false,
                poses_per_sphere: 6,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert!(!started.resumed);
        // A subscriber that goes away after three poses...
        let mut stream = poses_from(&mut client, "", 1, true).await;
        received.extend(read_poses(&mut stream, Some(3)).await);
        drop(stream);
        tokio::time::sleep(Duration::from_millis(300)).await;
        // ... and comes back with its last sequence + 1.
        let next = next_sequence(&received);
        let mut stream = poses_from(&mut client, &started.campaign, next, false).await;
        received.extend(read_poses(&mut stream, Some(5)).await);
        // Mid-sweep of sphere 2: stop the daemon; the stream ends with what was committed.
        daemon.signal(libc::SIGTERM);
        received.extend(read_poses(&mut stream, None).await);
        started.campaign
    });
    let (status, took) = daemon.wait(Duration::from_secs_f64(STOP_BOUND_S + 5.0));
    assert!(status.success(), "exit 0 after a safe stop: {status:?}");
    assert!(took.as_secs_f64() < STOP_BOUND_S, "stopped in {took:?}");
    assert!(received[0].samples.len() >= 900, "samples on request");
    assert!(received[3].samples.is_empty(), "no samples unasked");

    // The store after the stop: consistent, the coupling free.
    let store_path = dir
        .path()
        .join("campaigns")
        .join(&campaign)
        .join("campaign.sqlite");
    {
        let store = Store::open_read_only(&store_path).unwrap();
        assert_eq!(
            store.campaign_status().unwrap(),
            Some(selfcal::store::CampaignStatus::Aborted)
        );
        let finished = store.finished_since(1, usize::MAX).unwrap();
        let recorded = finished.iter().filter(|p| p.summary.is_some()).count() as u64;
        assert_eq!(
            store.sample_rows().unwrap(),
            recorded,
            "a recording per pose"
        );
        assert!(
            finished.len() >= 8 && finished.len() < 18,
            "{}",
            finished.len()
        );
        let sequences: Vec<u64> = finished.iter().map(|p| p.sequence).collect();
        assert_eq!(sequences, (1..=finished.len() as u64).collect::<Vec<_>>());
        let got: Vec<u64> = received.iter().map(|p| p.sequence).collect();
        assert_eq!(got, sequences, "the subscriber got what the store holds");
        let stop = store.events(EventKind::ServiceStop).unwrap();
        assert_eq!(stop.len(), 1, "{stop:?}");
        assert!(stop[0].contains("coupling is free"), "{}", stop[0]);
        assert!(store.events(EventKind::Fault).unwrap().is_empty());
    }

    // A restart resumes the campaign on request; the subscriber continues from where it was;
    // an AbortCampaign stops it again.
    let mut daemon = Daemon::start(&config, &[]);
    runtime.block_on(async {
        let mut client = connect(&daemon.address, None).await;
        // Restarted, the daemon shows the last campaign as its store left it.
        let status = get_status(&mut client).await;
        assert_eq!(status.campaign, campaign);
        assert_eq!(status.planned, 18, "{status:?}");
        assert_eq!(
            u64::from(status.recorded + status.skipped),
            next_sequence(&received) - 1
        );
        assert_eq!(status.outcome, "aborted", "{status:?}");
        let resumed = client
            .start_campaign(StartCampaignRequest {
                new_campaign: false,
                poses_per_sphere: 0,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert!(resumed.resumed);
        assert_eq!(resumed.campaign, campaign);
        let next = next_sequence(&received);
        let mut stream = poses_from(&mut client, &campaign, next, false).await;
        received.extend(read_poses(&mut stream, Some(2)).await);
        // Progress: the run's robot time, and an estimate of what is left.
        let status = get_status(&mut client).await;
        assert!(status.campaign_robot_time > 0.0, "{status:?}");
        assert!(status.remaining_robot_time > 0.0, "{status:?}");
        assert!(status.remaining_wall_time > 0.0, "{status:?}");
        let abort = client
            .abort_campaign(AbortCampaignRequest {})
            .await
            .unwrap()
            .into_inner();
        assert!(abort.aborting);
        // The stream ends once the aborted campaign has stopped.
        received.extend(read_poses(&mut stream, None).await);
        let status = get_status(&mut client).await;
        assert_eq!(status.outcome, "aborted", "{status:?}");
    });
    daemon.signal(libc::SIGTERM);
    let (status, _) = daemon.wait(Duration::from_secs_f64(STOP_BOUND_S + 5.0));
    assert!(status.success(), "{status:?}");

    // A restart with autostart resumes by itself; a StartCampaign meanwhile is refused.
    let text = std::fs::read_to_string(&config).unwrap().replacen(
        "\n[service]\nstop_timeout_s",
        "\n[service]\nautostart = \"resume\"\nstop_timeout_s",
        1,
    );
    std::fs::write(&config, text).unwrap();
    let mut daemon = Daemon::start(&config, &[]);
    runtime.block_on(async {
        let mut client = connect(&daemon.address, None).await;
        let refused = client
            .start_campaign(StartCampaignRequest::default())
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::FailedPrecondition, "{refused}");
        // Followed once the refusal shows the campaign running: a stream opened before the
        // autostart has claimed it would find nothing running, and end with what was stored.
        let next = next_sequence(&received);
        let mut stream = poses_from(&mut client, &campaign, next, false).await;
        received.extend(read_poses(&mut stream, None).await);
        let status = get_status(&mut client).await;
        assert_eq!(status.outcome, "complete", "{status:?}");
        assert_eq!(status.recorded + status.skipped, 18);
        // No sequence lies beyond 2^63 - 1 (SQLite's integers): asking for one is an error,
        // never the whole campaign from the start.
        for from in [1u64 << 63, u64::MAX] {
            let refused = client
                .stream_poses(StreamPosesRequest {
                    campaign: campaign.clone(),
                    from_sequence: from,
                    include_samples: false,
                })
                .await
                .err()
                .unwrap_or_else(|| panic!("from_sequence {from} must be refused"));
            assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused}");
        }
        // A 3 MB campaign name is no campaign, and comes back only as an excerpt.
        let refused = client
            .stream_poses(StreamPosesRequest {
                campaign: "c".repeat(3_000_000),
                from_sequence: 1,
                include_samples: false,
            })
            .await
            .err()
            .unwrap_or_else(|| panic!("a 3 MB name is no campaign"));
        assert_eq!(refused.code(), tonic::Code::NotFound, "{}", refused.code());
        assert!(
            refused.message().len() < 300,
            "{} bytes",
            refused.message().len()
        );
    });
    let sequences: Vec<u64> = received.iter().map(|p| p.sequence).collect();
    assert_eq!(
        sequences,
        (1..=18).collect::<Vec<_>>(),
        "every pose exactly once, in order"
    );
    let mut keys: Vec<(u32, u32)> = received.iter().map(|p| (p.sphere, p.pose_index)).collect();
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), 18, "18 different poses");
    assert!(
        received
            .iter()
            .all(|p| p.status == PoseStatus::Recorded.as_str())
    );
    daemon.expect_line("calibrated", Duration::from_secs(60));
    daemon.signal(libc::SIGTERM);
    let (status, _) = daemon.wait(Duration::from_secs_f64(STOP_BOUND_S + 5.0));
    assert!(status.success(), "{status:?}");
}

/// A token file as an operator makes one: the owner's alone.
/// A pose of a pushed plan, its angles in degrees.
fn plan_pose(sphere: u32, [x, y, z, arm]: [f64; 4]) -> PlanPose {
    PlanPose {
        sphere,
        rotation_x: x.to_radians(),
        rotation_y: y.to_radians(),
        rotation_z: z.to_radians(),
        arm_angle: arm.to_radians(),
    }
}

/// Asks the daemon to start a campaign of `plan`.
async fn start_plan(
    client: &mut Client,
    new_campaign: bool,
    plan: &[PlanPose],
) -> Result<selfcal::service::proto::StartCampaignReply, tonic::Status> {
    client
        .start_campaign(StartCampaignRequest {
            new_campaign,
            plan: plan.to_vec(),
            ..Default::default()
        })
        .await
        .map(tonic::Response::into_inner)
}

/// Waits until the daemon is idle with the last campaign's outcome `outcome`.
async fn idle_with(client: &mut Client, outcome: &str, within: Duration) {
    let deadline = Instant::now() + within;
    loop {
        let status = get_status(client).await;
        if status.outcome == outcome
            && status.state == selfcal::service::proto::DaemonState::Idle as i32
        {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "not {outcome} in time: {status:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[test]
fn a_plan_pushed_over_the_api_records_exactly_its_poses_and_refuses_the_unreachable_first() {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_config(dir.path(), "calibrate = false", "");
    let runtime = runtime();
    let daemon = Daemon::start(&config, &[]);
    let address = daemon.address.clone();
    // Sphere 3 first in the request: each sphere keeps its own order, spheres run 1, 2, 3.
    let plan = vec![
        plan_pose(3, [-20.0, -20.0, 0.0, 10.0]),
        plan_pose(1, [-20.0, -20.0, 0.0, 10.0]),
        plan_pose(1, [90.0, 0.0, 0.0, 0.0]),
        plan_pose(3, [0.0, -10.0, 0.0, 20.0]),
        plan_pose(1, [10.0, 10.0, -10.0, -10.0]),
    ];
    let (campaign, refused) = runtime.block_on(async {
        let mut client = connect(&address, None).await;
        // Plans that are not plans: refused whole, naming the pose, before anything starts.
        for (poses, poses_per_sphere, record_hold_s, why) in [
            (
                vec![plan_pose(4, [0.0; 4])],
                0,
                None,
                "pose 1: sphere 4, but the cell's spheres are 1, 2 and 3",
            ),
            (
                vec![
                    plan_pose(1, [0.0; 4]),
                    plan_pose(2, [0.0, f64::NAN, 0.0, 0.0]),
                ],
                0,
                None,
                "pose 2 (sphere 2): its rotation about y is not a number",
            ),
            (
                vec![plan_pose(1, [0.0, 0.0, 0.0, 200.0])],
                0,
                None,
                "beyond +-180 deg",
            ),
            (plan.clone(), 5, None, "a plan and poses_per_sphere"),
            (
                plan.clone(),
                0,
                Some(0.001),
                "a recording of 0.001 s a pose: give 0.01 to 600 s",
            ),
            (Vec::new(), 5, Some(0.5), "record_hold_s without a plan"),
        ] {
            let refused = client
                .start_campaign(StartCampaignRequest {
                    new_campaign: true,
                    poses_per_sphere,
                    plan: poses,
                    record_hold_s,
                    ..Default::default()
                })
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused}");
            assert!(refused.message().contains(why), "{}", refused.message());
        }
        assert_eq!(
            get_status(&mut client).await.campaign,
            "",
            "nothing started"
        );
        // A campaign left unfinished: a plan does not resume it.
        let first = start_plan(&mut client, true, &plan).await.unwrap();
        client
            .abort_campaign(AbortCampaignRequest {})
            .await
            .unwrap();
        idle_with(&mut client, "aborted", Duration::from_secs(60)).await;
        let refused = start_plan(&mut client, false, &plan).await.unwrap_err();
        assert_eq!(refused.code(), tonic::Code::FailedPrecondition, "{refused}");
        assert!(
            refused.message().contains(&format!(
                "campaign {} is unfinished and would be resumed with its own poses",
                first.campaign
            )),
            "{}",
            refused.message()
        );
        let started = start_plan(&mut client, true, &plan).await.unwrap();
        assert_ne!(started.campaign, first.campaign);
        assert_eq!(started.planned, 5);
        let mut stream = poses_from(&mut client, &started.campaign, 1, false).await;
        let streamed = read_poses(&mut stream, None).await;
        idle_with(&mut client, "complete", Duration::from_secs(120)).await;
        assert_eq!(streamed.len(), 5);
        assert_eq!(
            streamed[0].status, "skipped",
            "the refused first: {:?}",
            streamed[0]
        );
        (started.campaign, started.refused)
    });
    // The reply named the unreachable pose and why.
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert_eq!((refused[0].sphere, refused[0].pose_index), (1, 1));
    assert!(
        refused[0]
            .reason
            .contains("joint 6 would be at 128.6 deg, beyond its 120.0 deg limit"),
        "{}",
        refused[0].reason
    );
    let store_path = dir
        .path()
        .join("campaigns")
        .join(&campaign)
        .join("campaign.sqlite");
    let store = Store::open_read_only(&store_path).unwrap();
    assert_eq!(
        store
            .campaign_plan()
            .unwrap()
            .map(|plan| plan.origin)
            .as_deref(),
        Some("the plan pushed over the API")
    );
    let rows = store.poses().unwrap();
    let expected = [
        (0, 0, [-20.0, -20.0, 0.0, 10.0]),
        (0, 1, [90.0, 0.0, 0.0, 0.0]),
        (0, 2, [10.0, 10.0, -10.0, -10.0]),
        (2, 0, [-20.0, -20.0, 0.0, 10.0]),
        (2, 1, [0.0, -10.0, 0.0, 20.0]),
    ];
    assert_eq!(rows.len(), expected.len(), "exactly the pushed poses");
    for (row, (sphere, index, degrees)) in rows.iter().zip(expected) {
        assert_eq!(
            (row.planned.key.sphere, row.planned.key.index),
            (sphere, index)
        );
        let got = [
            row.planned.rotation[0],
            row.planned.rotation[1],
            row.planned.rotation[2],
            row.planned.arm_angle,
        ];
        for (got, want) in got.iter().zip(degrees) {
            assert!((got - f64::to_radians(want)).abs() < 1e-12, "{row:?}");
        }
        let reached = (sphere, index) != (0, 1);
        assert_eq!(
            row.status,
            if reached {
                PoseStatus::Recorded
            } else {
                PoseStatus::Skipped
            },
            "{row:?}"
        );
        if !reached {
            assert_eq!(row.attempts, 0, "never tried");
            assert_eq!(row.reason.as_deref(), Some(refused[0].reason.as_str()));
        }
    }
    // Every recording as long as the configured 1 s.
    let recorded = rows[0].planned.key;
    assert_eq!(store.samples(recorded).unwrap().unwrap().len(), 1000);
    // `selfcal ctl start --plan FILE` reads a plan file and pushes it the same way, its
    // recording length too.
    let file = dir.path().join("plan.toml");
    std::fs::write(
        &file,
        "record_hold_s = 0.3\n[[sphere]]\nsphere = 2\nposes_deg = [[0.0, -10.0, 0.0, 20.0], [0.0, 0.0, 0.0, 170.0]]\n",
    )
    .unwrap();
    let ctl = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_selfcal"))
            .args(["ctl", "--address", &address])
            .args(args)
            .output()
            .unwrap()
    };
    let out = ctl(&["start", "--new", "--plan", file.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("started: 2 poses planned")
            && text.contains("1 refused before the robot moves (stored as skipped):")
            && text.contains("sphere 2 pose_index 1: unreachable: joint 2 would be at"),
        "{text}"
    );
    let campaign = text
        .strip_prefix("campaign ")
        .and_then(|rest| rest.split_once(' '))
        .map(|(name, _)| name.to_owned())
        .unwrap();
    runtime.block_on(async {
        let mut client = connect(&address, None).await;
        idle_with(&mut client, "complete", Duration::from_secs(120)).await;
    });
    let store = campaign_store(dir.path(), &campaign);
    assert_eq!(
        store.campaign_plan().unwrap().unwrap().record_hold_s,
        Some(0.3)
    );
    let recorded = selfcal::store::PoseKey {
        sphere: 1,
        index: 0,
    };
    assert_eq!(store.poses().unwrap()[0].status, PoseStatus::Recorded);
    assert_eq!(store.samples(recorded).unwrap().unwrap().len(), 300);
    // A file that is not a plan never reaches the daemon.
    std::fs::write(&file, "[[sphere]]\nsphere = 2\nposes_deg = [[0.0, 0.0]]\n").unwrap();
    let out = ctl(&["start", "--new", "--plan", file.to_str().unwrap()]);
    let error = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        error.contains("sphere 2 pose 1: 2 angles, not 4"),
        "{error}"
    );
    drop(daemon);
}

/// The first `arc_points` of the paper's first arc and `calibration` of its calibration set,
/// on the default cell's nominal model.
fn small_tracker_plan(arc_points: usize, calibration: usize) -> TrackerPlan {
    let config = selfcal::config::Config::paper_default().unwrap();
    let mut plan = TrackerPlan::paper(&config.nominal_model(), 7);
    plan.arcs.truncate(1);
    plan.arcs[0].configurations.truncate(arc_points);
    plan.calibration.truncate(calibration);
    plan
}

async fn start_tracker(
    client: &mut Client,
    new_campaign: bool,
    plan: Option<&TrackerPlan>,
) -> Result<selfcal::service::proto::StartCampaignReply, tonic::Status> {
    client
        .start_campaign(StartCampaignRequest {
            new_campaign,
            kind: CampaignKind::Tracker as i32,
            tracker_plan: plan.map(client::tracker_plan_groups).unwrap_or_default(),
            ..Default::default()
        })
        .await
        .map(tonic::Response::into_inner)
}

#[test]
fn a_tracker_campaign_over_the_api_measures_exactly_its_plan_and_resumes_as_one() {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_config(dir.path(), "calibrate = false", "");
    let runtime = runtime();
    let daemon = Daemon::start(&config, &[]);
    let address = daemon.address.clone();
    let mut plan = small_tracker_plan(3, 24);
    // Joint 4 beyond its limit less the margin: refused before the robot moves.
    plan.calibration[2][3] = 119.8f64.to_radians();
    let (campaign, refused) = runtime.block_on(async {
        let mut client = connect(&address, None).await;
        // Plans that are not plans, and sphere fields with a tracker campaign: refused whole.
        let mut bad_angles = client::tracker_plan_groups(&plan);
        bad_angles[1].configurations[4].q.pop();
        let mut not_a_number = client::tracker_plan_groups(&plan);
        not_a_number[0].configurations[1].q[4] = f64::NAN;
        let mut other_joint = client::tracker_plan_groups(&plan);
        other_joint[0].configurations[2].q[1] += 0.1;
        for (request, why) in [
            (
                StartCampaignRequest {
                    tracker_plan: bad_angles,
                    ..Default::default()
                },
                "set kind TRACKER",
            ),
            (
                StartCampaignRequest {
                    kind: CampaignKind::Tracker as i32,
                    tracker_plan: client::tracker_plan_groups(&plan)
                        .into_iter()
                        .map(|mut group| {
                            if group.arc_joint == 0 {
                                group.configurations[4].q.pop();
                            }
                            group
                        })
                        .collect(),
                    ..Default::default()
                },
                "group 2 configuration 5: 6 joint angles, not 7",
            ),
            (
                StartCampaignRequest {
                    kind: CampaignKind::Tracker as i32,
                    tracker_plan: not_a_number,
                    ..Default::default()
                },
                "group 1 configuration 2: joint 5 is not a number",
            ),
            (
                StartCampaignRequest {
                    kind: CampaignKind::Tracker as i32,
                    tracker_plan: other_joint,
                    ..Default::default()
                },
                "group 1 configuration 3: joint 2 moves in joint 1's arc",
            ),
            (
                StartCampaignRequest {
                    kind: CampaignKind::Tracker as i32,
                    poses_per_sphere: 5,
                    ..Default::default()
                },
                "a tracker campaign takes no poses_per_sphere",
            ),
            (
                StartCampaignRequest {
                    kind: 9,
                    ..Default::default()
                },
                "kind 9 is not a campaign kind",
            ),
        ] {
            let refused = client
                .start_campaign(StartCampaignRequest {
                    new_campaign: true,
                    ..request
                })
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused}");
            assert!(refused.message().contains(why), "{}", refused.message());
        }
        assert_eq!(
            get_status(&mut client).await.campaign,
            "",
            "nothing started"
        );

        let first = start_tracker(&mut client, true, Some(&plan)).await.unwrap();
        assert_eq!(first.planned, 27);
        assert!(!first.resumed);
        // Aborted part-way: it resumes only as a tracker campaign, and only without a plan.
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let status = get_status(&mut client).await;
            assert_eq!(status.kind, CampaignKind::Tracker as i32);
            if status.recorded >= 6 {
                break;
            }
            assert!(Instant::now() < deadline, "no progress: {status:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        client
            .abort_campaign(AbortCampaignRequest {})
            .await
            .unwrap();
        idle_with(&mut client, "aborted", Duration::from_secs(60)).await;
        let aborted = get_status(&mut client).await;
        assert!(aborted.recorded + aborted.skipped < 27, "{aborted:?}");
        let refused = client
            .start_campaign(StartCampaignRequest::default())
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::FailedPrecondition);
        assert!(
            refused.message().contains(&format!(
                "campaign {} is an unfinished tracker campaign: resume it as one",
                first.campaign
            )),
            "{}",
            refused.message()
        );
        let refused = start_tracker(&mut client, false, Some(&plan))
            .await
            .unwrap_err();
        assert!(
            refused
                .message()
                .contains("would be resumed with its own poses"),
            "{}",
            refused.message()
        );
        let resumed = start_tracker(&mut client, false, None).await.unwrap();
        assert!(resumed.resumed);
        assert_eq!(resumed.campaign, first.campaign);
        idle_with(&mut client, "complete", Duration::from_secs(120)).await;
        let status = get_status(&mut client).await;
        assert_eq!(
            (status.recorded, status.skipped, status.planned),
            (26, 1, 27)
        );
        (first.campaign, first.refused_points)
    });
    // The reply named the refused configuration and why.
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert_eq!((refused[0].group, refused[0].point), (1, 2));
    assert!(
        refused[0]
            .reason
            .contains("joint 4 at 119.80 deg is beyond its limit of 120.00 deg"),
        "{}",
        refused[0].reason
    );
    let store = campaign_store(dir.path(), &campaign);
    let rows = store.tracker_rows().unwrap();
    let planned: Vec<_> = plan.arcs[0]
        .configurations
        .iter()
        .map(|q| (0, Some(0), *q))
        .chain(plan.calibration.iter().map(|q| (1, None, *q)))
        .collect();
    assert_eq!(
        rows.len(),
        planned.len(),
        "exactly the pushed configurations"
    );
    let mut sequences = Vec::new();
    for (row, (group, joint, q)) in rows.iter().zip(&planned) {
        assert_eq!(
            (row.key.group, row.joint, row.planned),
            (*group, *joint, *q)
        );
        if row.key == (selfcal::store::PointKey { group: 1, point: 2 }) {
            assert_eq!(row.status, PoseStatus::Skipped);
            assert_eq!(row.attempts, 0, "never tried");
        } else {
            assert_eq!(row.status, PoseStatus::Recorded, "{row:?}");
            let measured = row.measured.as_ref().unwrap();
            assert!((measured.joints - q).amax() < 1e-2, "{row:?}");
        }
        sequences.extend(row.sequence);
    }
    // Each point measured once, over the abort and the resume.
    sequences.sort_unstable();
    assert_eq!(sequences, (1..=27).collect::<Vec<u64>>());

    // `selfcal ctl start --tracker --plan FILE` reads a tracker plan file and pushes it.
    let file = dir.path().join("tracker-plan.toml");
    selfcal::calib::plan_file::write_plan(&file, &small_tracker_plan(2, 2)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args([
            "ctl",
            "--address",
            &address,
            "start",
            "--new",
            "--tracker",
            "--plan",
        ])
        .arg(&file)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("started: 4 configurations planned"),
        "{text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    runtime.block_on(async {
        let mut client = connect(&address, None).await;
        idle_with(&mut client, "complete", Duration::from_secs(60)).await;
        let status = get_status(&mut client).await;
        assert_eq!((status.recorded, status.planned), (4, 4), "{status:?}");
    });
    let out = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args(["ctl", "--address", &address, "status"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("tracker:        4 measured, 0 skipped of 4 configurations planned"),
        "{text}"
    );
    drop(daemon);
}

#[test]
fn a_completed_tracker_campaign_is_calibrated_from_its_store_and_served_as_its_model() {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_config(dir.path(), "calibrate = true", "");
    let runtime = runtime();
    let daemon = Daemon::start(&config, &[]);
    let address = daemon.address.clone();
    // Every arc at a third of its points (its whole sweep kept), and 40 configurations for
    // the fit: enough for the frames and the 33 unknowns, in about 20 s.
    let full = small_tracker_plan(usize::MAX, 40);
    let config = selfcal::config::Config::paper_default().unwrap();
    let mut plan = TrackerPlan::paper(&config.nominal_model(), 7);
    for arc in &mut plan.arcs {
        arc.configurations = arc.configurations.iter().step_by(3).copied().collect();
    }
    plan.calibration = full.calibration;
    let model = runtime.block_on(async {
        let mut client = connect(&address, None).await;
        let started = start_tracker(&mut client, true, Some(&plan)).await.unwrap();
        idle_with(&mut client, "complete", Duration::from_secs(240)).await;
        let status = get_status(&mut client).await;
        assert!(status.calibrated, "{status:?}");
        assert_eq!(status.last_error, "", "{status:?}");
        client
            .get_calibration(selfcal::service::proto::GetCalibrationRequest {
                campaign: started.campaign,
            })
            .await
            .unwrap()
            .into_inner()
            .model_toml
    });
    assert!(
        model.contains("absolute positions from a laser tracker")
            && model.contains("from the tracker's arcs"),
        "{model}"
    );
    drop(daemon);
}

#[test]
fn a_daemon_measures_through_its_bridge_and_refuses_tracker_campaigns_without_one() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    // A port nothing listens on.
    let closed = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    for (tracker, why) in [
        ("kind = \"none\"", "no tracker is configured"),
        (
            &*format!("kind = \"grpc\"\naddress = \"http://{closed}\"\ntimeout_s = 1.0"),
            "the tracker cannot be reached",
        ),
    ] {
        let config = cell_config(dir.path(), "calibrate = false", "");
        let mut text = std::fs::read_to_string(&config).unwrap();
        text.push_str(&format!("\n[tracker]\n{tracker}\n"));
        std::fs::write(&config, text).unwrap();
        let daemon = Daemon::start(&config, &[]);
        let address = daemon.address.clone();
        runtime.block_on(async {
            let mut client = connect(&address, None).await;
            let refused = start_tracker(&mut client, true, None).await.unwrap_err();
            assert_eq!(refused.code(), tonic::Code::FailedPrecondition, "{refused}");
            assert!(refused.message().contains(why), "{}", refused.message());
            // Refused before a folder exists, and the slot is free again.
            let status = get_status(&mut client).await;
            assert_eq!(
                status.state,
                selfcal::service::proto::DaemonState::Idle as i32
            );
            assert_eq!(status.campaign, "", "{status:?}");
        });
        drop(daemon);
    }
    // A bridge that is there: the daemon measures through it, each reading stored as sent.
    let bridge = selfcal::tracker::grpc::serve(
        FixedTracker(0),
        "a test bridge",
        "127.0.0.1:0".parse().unwrap(),
    )
    .unwrap();
    let config = cell_config(dir.path(), "calibrate = false", "");
    let mut text = std::fs::read_to_string(&config).unwrap();
    text.push_str(&format!(
        "\n[tracker]\nkind = \"grpc\"\naddress = \"http://{}\"\n",
        bridge.address
    ));
    std::fs::write(&config, text).unwrap();
    let daemon = Daemon::start(&config, &[]);
    let address = daemon.address.clone();
    let plan = small_tracker_plan(2, 1);
    let campaign = runtime.block_on(async {
        let mut client = connect(&address, None).await;
        let started = start_tracker(&mut client, true, Some(&plan)).await.unwrap();
        idle_with(&mut client, "complete", Duration::from_secs(60)).await;
        started.campaign
    });
    daemon.expect_line(
        "measured by the tracker bridge at http://",
        Duration::from_secs(5),
    );
    let store = campaign_store(dir.path(), &campaign);
    let positions: Vec<f64> = store
        .tracker_rows()
        .unwrap()
        .iter()
        .map(|row| row.measured.as_ref().unwrap().position_mm.x)
        .collect();
    assert_eq!(positions, [1.0, 2.0, 3.0]);
    drop(daemon);
}

/// A tracker bridge's tracker whose n-th reading is at (n, 0, 0) mm.
struct FixedTracker(u32);

impl selfcal::tracker::Tracker for FixedTracker {
    fn measure(
        &mut self,
        robot_time_s: f64,
    ) -> Result<selfcal::tracker::TrackerReading, selfcal::tracker::TrackerError> {
        self.0 += 1;
        Ok(selfcal::tracker::TrackerReading {
            position_mm: nalgebra::Vector3::new(f64::from(self.0), 0.0, 0.0),
            time_s: robot_time_s,
            sigma_mm: 0.01,
        })
    }
}

/// The store of campaign `name` of a daemon whose configuration is in `dir`, read-only.
fn campaign_store(dir: &Path, name: &str) -> Store {
    Store::open_read_only(&dir.join("campaigns").join(name).join("campaign.sqlite")).unwrap()
}

fn write_token(path: &Path, token: &str) {
    std::fs::write(path, token).unwrap();
    std::fs::set_permissions(path, Permissions::from_mode(0o600)).unwrap();
}

#[test]
fn a_public_address_needs_a_token_and_calls_without_it_are_unauthenticated() {
    let dir = tempfile::tempdir().unwrap();
    // No token: refused before anything starts.
    // `selfcal run` on `config` must refuse to start: its stderr.
    let refused = |config: &Path| {
        let output = Command::new(env!("CARGO_BIN_EXE_selfcal"))
            .args(["run", "--config"])
            .arg(config)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        assert!(!output.status.success(), "{stderr}");
        stderr
    };
    let config = cell_config(dir.path(), "listen = \"0.0.0.0:0\"", "");
    let stderr = refused(&config);
    assert!(stderr.contains("service.listen"), "{stderr}");
    assert!(stderr.contains("token_file"), "{stderr}");

    // A token file others can read is refused, saying how to mend it.
    write_token(&dir.path().join("token"), "s3cret-token\n");
    std::fs::set_permissions(dir.path().join("token"), Permissions::from_mode(0o644)).unwrap();
    let config = cell_config(
        dir.path(),
        "listen = \"0.0.0.0:0\"\ntoken_file = \"token\"",
        "",
    );
    let stderr = refused(&config);
    assert!(
        stderr.contains("mode 0644") && stderr.contains("chmod 600"),
        "{stderr}"
    );

    // With one of its owner's alone: every call must carry it.
    write_token(&dir.path().join("token"), "s3cret-token\n");
    let mut daemon = Daemon::start(&config, &[]);
    let port = daemon.address.rsplit(':').next().unwrap().to_owned();
    let address = format!("http://127.0.0.1:{port}");
    runtime().block_on(async {
        for token in [None, Some("wrong-token")] {
            let mut client = connect(&address, token).await;
            let error = client.get_status(GetStatusRequest {}).await.unwrap_err();
            assert_eq!(
                error.code(),
                tonic::Code::Unauthenticated,
                "{token:?}: {error}"
            );
            let error = client
                .start_campaign(StartCampaignRequest::default())
                .await
                .unwrap_err();
            assert_eq!(error.code(), tonic::Code::Unauthenticated);
        }
        let mut client = connect(&address, Some("s3cret-token")).await;
        let status = get_status(&mut client).await;
        assert!(status.heartbeat > 0, "{status:?}");
    });
    // The command-line client, with the token from its file.
    let ctl = |token_file: &Path| {
        Command::new(env!("CARGO_BIN_EXE_selfcal"))
            .args(["ctl", "--address", &address, "--token-file"])
            .arg(token_file)
            .arg("status")
            .output()
            .unwrap()
    };
    let output = ctl(&dir.path().join("token"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    assert!(stdout.contains("state:          idle"), "{stdout}");
    // `host:port` as a user types it, without the scheme.
    let output = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args([
            "ctl",
            "--address",
            address.trim_start_matches("http://"),
            "--token-file",
        ])
        .arg(dir.path().join("token"))
        .arg("status")
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );

    // SIGHUP: a new token takes effect; the old one is refused from then on.
    write_token(&dir.path().join("token"), "the-next-token\n");
    write_token(&dir.path().join("old-token"), "s3cret-token\n");
    daemon.signal(libc::SIGHUP);
    daemon.expect_line("SIGHUP: token", Duration::from_secs(10));
    assert!(ctl(&dir.path().join("token")).status.success());
    let output = ctl(&dir.path().join("old-token"));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("not this daemon's"), "{stderr}");
    // Said once, with the code's protocol name.
    assert_eq!(stderr.matches("not this daemon's").count(), 1, "{stderr}");
    assert!(stderr.contains("(UNAUTHENTICATED)"), "{stderr}");
    // A reload that would change the tool is refused whole.
    let changed =
        std::fs::read_to_string(&config)
            .unwrap()
            .replacen("mass_kg = 1.5", "mass_kg = 0.5", 1);
    std::fs::write(&config, changed).unwrap();
    daemon.signal(libc::SIGHUP);
    let refused = daemon.expect_line("SIGHUP", Duration::from_secs(10));
    assert!(
        refused.contains("nothing reloaded") && refused.contains("tool"),
        "{refused}"
    );
    assert!(ctl(&dir.path().join("token")).status.success());

    // A watcher left connected does not hold the stop up.
    let runtime = runtime();
    let (_client, mut watch) = runtime.block_on(async {
        let mut client = connect(&address, Some("the-next-token")).await;
        let mut watch = client
            .watch_status(GetStatusRequest {})
            .await
            .unwrap()
            .into_inner();
        assert!(watch.message().await.unwrap().is_some());
        (client, watch)
    });
    // And `ctl watch`, which ends cleanly when the daemon it watches stops.
    let ctl_watch = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args(["ctl", "--address", &address, "--token-file"])
        .arg(dir.path().join("token"))
        .arg("watch")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    daemon.signal(libc::SIGTERM);
    let (status, took) = daemon.wait(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
    assert!(took < Duration::from_secs(10), "{took:?}");
    let watched = ctl_watch.wait_with_output().unwrap();
    assert!(
        watched.status.success(),
        "ctl watch: {}",
        String::from_utf8_lossy(&watched.stderr)
    );
    runtime.block_on(async {
        // The watch saw the stop, then ended.
        let mut states = Vec::new();
        while let Ok(Some(status)) = watch.message().await {
            states.push(status.state);
        }
        assert!(
            states.contains(&(selfcal::service::proto::DaemonState::Stopping as i32)),
            "{states:?}"
        );
    });
}

#[test]
fn a_stalled_control_loop_stops_the_watchdog_pings() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("stall.toml");
    // 3 s of robot time at the test's speed: well after READY and the first pings.
    std::fs::write(
        &scenario,
        format!("[[fault]]\nkind = \"stall\"\nat_s = {}\n", 3.0 * SPEED),
    )
    .unwrap();
    let config = cell_config(dir.path(), "", "scenario = \"stall.toml\"");
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let started = Instant::now();
    let daemon = Daemon::start(
        &config,
        &[
            ("NOTIFY_SOCKET", socket_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "200000"),
        ],
    );
    let mut ready = None;
    let mut pings = Vec::new();
    let mut buffer = [0u8; 4096];
    while started.elapsed() < Duration::from_secs(8) {
        if let Ok(n) = socket.recv(&mut buffer) {
            let message = String::from_utf8_lossy(&buffer[..n]).into_owned();
            if message.contains("READY=1") {
                ready = Some(started.elapsed());
            }
            if message.contains("WATCHDOG=1") {
                pings.push(started.elapsed());
            }
        }
    }
    let ready = ready.expect("READY=1 once the backend and the API are up");
    let stall = Duration::from_secs(3);
    let before: Vec<_> = pings.iter().filter(|t| **t < stall).collect();
    let late: Vec<_> = pings
        .iter()
        .filter(|t| **t > stall + Duration::from_secs(2))
        .collect();
    assert!(
        before.len() >= 5,
        "pings every 100 ms while the loop runs: {pings:?} (ready at {ready:?})"
    );
    assert!(late.is_empty(), "pings after the loop stalled: {late:?}");
    daemon.expect_line("watchdog pings stopped", Duration::from_secs(1));
    // The status says so: the session is not "commanding" any more but "stalled".
    runtime().block_on(async {
        let mut client = connect(&daemon.address, None).await;
        let status = get_status(&mut client).await;
        assert_eq!(status.session, "stalled", "{status:?}");
        assert!(
            status.last_error.contains("robot driver hangs"),
            "{status:?}"
        );
    });
    // A stop signal cannot finish the safe stop with the loop hung; a second one exits at once.
    let mut daemon = daemon;
    daemon.signal(libc::SIGTERM);
    daemon.expect_line("stopping safely", Duration::from_secs(2));
    std::thread::sleep(Duration::from_millis(500));
    assert!(daemon.child.try_wait().unwrap().is_none(), "still stopping");
    daemon.signal(libc::SIGTERM);
    let (status, took) = daemon.wait(Duration::from_secs(5));
    assert_eq!(status.code(), Some(128 + libc::SIGTERM), "{status:?}");
    assert!(took < Duration::from_secs(2), "{took:?}");
}

#[test]
fn a_sighup_is_announced_as_a_reload_and_the_status_line_follows_the_campaign() {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_config(dir.path(), "", "");
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut daemon = Daemon::start(&config, &[("NOTIFY_SOCKET", socket_path.to_str().unwrap())]);
    let mut messages = Vec::new();
    let receive_for = |seconds: f64, messages: &mut Vec<String>| {
        let mut buffer = [0u8; 4096];
        let until = Instant::now() + Duration::from_secs_f64(seconds);
        while Instant::now() < until {
            if let Ok(n) = socket.recv(&mut buffer) {
                messages.push(String::from_utf8_lossy(&buffer[..n]).into_owned());
            }
        }
    };
    receive_for(0.5, &mut messages);
    assert!(
        messages.iter().any(|m| m.contains("READY=1")),
        "{messages:?}"
    );
    messages.clear();
    daemon.signal(libc::SIGHUP);
    daemon.expect_line("SIGHUP", Duration::from_secs(5));
    receive_for(0.5, &mut messages);
    let reloading = messages
        .iter()
        .position(|m| m.contains("RELOADING=1") && m.contains("MONOTONIC_USEC="))
        .unwrap_or_else(|| panic!("no RELOADING=1: {messages:?}"));
    assert!(
        messages[reloading..].iter().any(|m| m.contains("READY=1")),
        "READY=1 after the reload: {messages:?}"
    );
    // A campaign: STATUS= says how far it is.
    runtime().block_on(async {
        let mut client = connect(&daemon.address, None).await;
        client
            .start_campaign(StartCampaignRequest {
                new_campaign: true,
                poses_per_sphere: 5,
                ..Default::default()
            })
            .await
            .unwrap();
        // Fewer than a calibration needs, or more than the sweep has: refused as such.
        for asked in [1, 100_000] {
            let refused = client
                .start_campaign(StartCampaignRequest {
                    new_campaign: true,
                    poses_per_sphere: asked,
                    ..Default::default()
                })
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused}");
        }
    });
    messages.clear();
    receive_for(3.0, &mut messages);
    assert!(
        messages.iter().any(
            |m| m.contains("STATUS=running campaign campaign-000001: sphere")
                && m.contains("poses recorded")
        ),
        "{messages:?}"
    );
    daemon.signal(libc::SIGTERM);
    let (status, _) = daemon.wait(Duration::from_secs_f64(STOP_BOUND_S + 5.0));
    assert!(status.success(), "{status:?}");
}

#[test]
fn the_unit_file_is_a_notify_service_with_a_watchdog_real_time_limits_and_hardening() {
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/systemd/selfcal.service"
    ))
    .unwrap();
    let directives: Vec<&str> = unit
        .lines()
        .map(str::trim)
        .filter(|line| !line.starts_with('#') && line.contains('='))
        .collect();
    for wanted in [
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "LimitRTPRIO=",
        "LimitMEMLOCK=infinity",
        "ProtectSystem=strict",
        "StateDirectory=selfcal",
        "NoNewPrivileges=yes",
        "RestrictAddressFamilies=",
        "ExecStart=/usr/local/bin/selfcal run --config",
    ] {
        assert!(
            directives.iter().any(|d| d.starts_with(wanted)),
            "{wanted} missing"
        );
    }
    assert!(
        !directives.iter().any(|d| d.starts_with("RestrictRealtime")),
        "RestrictRealtime would forbid SCHED_FIFO"
    );
}

/// A free UDP port on loopback (released again: the process that needs it binds it).
fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed when dropped (a failing test must not leave a robot side running).
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn sim_robot(listen: u16, peer: u16) -> Killed {
    Killed(
        Command::new(env!("CARGO_BIN_EXE_selfcal"))
            .args([
                "sim-robot",
                "--listen",
                &format!("127.0.0.1:{listen}"),
                "--peer",
                &format!("127.0.0.1:{peer}"),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// Polls the daemon's status until its robot session is `wanted`; the time it took.
async fn session_becomes(client: &mut Client, wanted: &str, within: Duration) -> Duration {
    let start = Instant::now();
    loop {
        let status = get_status(client).await;
        if status.session == wanted {
            return start.elapsed();
        }
        assert!(
            start.elapsed() < within,
            "session {:?}, not {wanted:?}, after {within:?}",
            status.session
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The cell with the FRI-style UDP backend: the robot side at `robot`, the daemon at
/// `daemon_port`, both on loopback.
fn udp_cell_config(dir: &Path, robot: u16, daemon_port: u16) -> PathBuf {
    let text = std::fs::read_to_string(cell_config(dir, "", ""))
        .unwrap()
        .replacen("kind = \"sim\"", "kind = \"fri-udp\"", 1)
        .replacen(
            "robot_address = \"127.0.0.1:30200\"",
            &format!("robot_address = \"127.0.0.1:{robot}\""),
            1,
        )
        .replacen(
            "local_address = \"127.0.0.1:30201\"",
            &format!("local_address = \"127.0.0.1:{daemon_port}\""),
            1,
        );
    let config = dir.join("cell.toml");
    std::fs::write(&config, text).unwrap();
    config
}

async fn channel(address: &str) -> tonic::transport::Channel {
    tonic::transport::Channel::from_shared(address.to_owned())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

/// The standard health protocol's answer for `service`, asked with tonic-health's own client.
async fn health_of(address: &str, service: &str) -> tonic_health::ServingStatus {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_client::HealthClient;
    let mut health = HealthClient::new(channel(address).await);
    let reply = health
        .check(HealthCheckRequest {
            service: service.to_owned(),
        })
        .await
        .unwrap()
        .into_inner();
    match reply.status() {
        tonic_health::pb::health_check_response::ServingStatus::Serving => {
            tonic_health::ServingStatus::Serving
        }
        _ => tonic_health::ServingStatus::NotServing,
    }
}

#[test]
fn with_no_robot_the_journal_gets_a_warning_within_a_second_and_health_says_not_serving() {
    let dir = tempfile::tempdir().unwrap();
    // Nothing listens at the robot's address.
    let (robot, daemon_port) = (free_udp_port(), free_udp_port());
    let config = udp_cell_config(dir.path(), robot, daemon_port);
    let mut daemon = Daemon::start_with(&config, &[], &["--log-format", "journal"]);
    let (at, line) = daemon.expect_timed_line("robot link lost", Duration::from_secs(1));
    let after_api = at.saturating_duration_since(daemon.api_up);
    println!("{after_api:?} after the API was up: {line}");
    assert!(after_api < Duration::from_secs(1));
    assert!(line.starts_with("<4>"), "a warning, priority 4: {line}");
    runtime().block_on(async {
        // The health service follows the loop within its period (100 ms).
        tokio::time::sleep(Duration::from_millis(300)).await;
        for service in ["", "selfcal.v1.Cell"] {
            assert_eq!(
                health_of(&daemon.address, service).await,
                tonic_health::ServingStatus::NotServing,
                "{service:?}"
            );
        }
    });
    daemon.signal(libc::SIGTERM);
    let (status, _) = daemon.wait(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
}

#[test]
fn reflection_lists_the_services_and_describes_the_cell_api() {
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = Daemon::start(&cell_config(dir.path(), "", ""), &[]);
    runtime().block_on(async {
        assert_eq!(
            health_of(&daemon.address, "selfcal.v1.Cell").await,
            tonic_health::ServingStatus::Serving
        );
        let mut reflection = ServerReflectionClient::new(channel(&daemon.address).await);
        let ask = |request| ServerReflectionRequest {
            host: String::new(),
            message_request: Some(request),
        };
        let requests = vec![
            ask(MessageRequest::ListServices(String::new())),
            ask(MessageRequest::FileContainingSymbol(
                "selfcal.v1.Cell".into(),
            )),
        ];
        let mut replies = reflection
            .server_reflection_info(tokio_stream::iter(requests))
            .await
            .unwrap()
            .into_inner();
        let listed = replies.message().await.unwrap().unwrap().message_response;
        let Some(MessageResponse::ListServicesResponse(list)) = listed else {
            panic!("{listed:?}")
        };
        let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
        for wanted in ["selfcal.v1.Cell", "grpc.health.v1.Health"] {
            assert!(names.contains(&wanted), "{names:?}");
        }
        let file = replies.message().await.unwrap().unwrap().message_response;
        let Some(MessageResponse::FileDescriptorResponse(file)) = file else {
            panic!("{file:?}")
        };
        // The encoded FileDescriptorProto of selfcal.proto, methods named in it.
        let bytes = file.file_descriptor_proto.concat();
        let text = String::from_utf8_lossy(&bytes);
        for method in [
            "StartCampaign",
            "StreamPoses",
            "WatchStatus",
            "GetCalibration",
        ] {
            assert!(text.contains(method), "{method} not described");
        }
    });
    daemon.signal(libc::SIGTERM);
    let (status, _) = daemon.wait(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
}

#[test]
fn over_the_udp_link_the_daemon_rides_out_a_robot_side_that_goes_away_and_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    let (robot, daemon_port) = (free_udp_port(), free_udp_port());
    let config = udp_cell_config(dir.path(), robot, daemon_port);
    let robot_side = sim_robot(robot, daemon_port);
    let mut daemon = Daemon::start(&config, &[]);
    let successor = runtime().block_on(async {
        let mut client = connect(&daemon.address, None).await;
        session_becomes(&mut client, "commanding", Duration::from_secs(20)).await;
        // A session long enough that its successor's message counter stays below it for
        // longer than the reconnect below may take.
        tokio::time::sleep(Duration::from_secs(5)).await;
        assert_eq!(
            health_of(&daemon.address, "").await,
            tonic_health::ServingStatus::Serving
        );
        // The robot side goes away: the loop runs on, the status, the log and the health
        // service say so.
        drop(robot_side);
        session_becomes(&mut client, "lost", Duration::from_secs(5)).await;
        daemon.expect_line("robot link lost", Duration::from_secs(1));
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(
            health_of(&daemon.address, "").await,
            tonic_health::ServingStatus::NotServing
        );
        let status = get_status(&mut client).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let later = get_status(&mut client).await;
        assert!(later.heartbeat > status.heartbeat, "the loop cycles on");
        // No campaign starts on a robot that is not there.
        let refused = client
            .start_campaign(StartCampaignRequest::default())
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::Unavailable, "{refused}");
        assert!(
            refused.message().contains("robot link is lost"),
            "{refused}"
        );
        // A new robot side (counting from 1 again) is commanded again, long before its counter
        // passes its predecessor's.
        let successor = sim_robot(robot, daemon_port);
        session_becomes(&mut client, "commanding", Duration::from_secs(4)).await;
        daemon.expect_line("robot link back", Duration::from_secs(1));
        successor
    });
    daemon.signal(libc::SIGTERM);
    let (status, _) = daemon.wait(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
    drop(successor);
}
