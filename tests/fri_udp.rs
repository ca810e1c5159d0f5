//! The FRI-style UDP backend end to end.
//!
//! In CI: the link alone for a few seconds (the robot side in a thread, the fault proxy between
//! it and the client): commanding reached and followed, bad datagrams rejected and counted, a
//! silence ending the session and commanding earned back.
//!
//! `#[ignore]`d, run by hand and reported in docs/PERFORMANCE.md (`cargo test --release --test
//! fri_udp -- --ignored --test-threads 1`, about 5 minutes): reduced campaigns against
//! `selfcal sim-robot` in its own process, in real time, directly and through the proxy. They
//! are real-time runs on whatever machine runs them, one at a time (two robot sides and two
//! control loops on a 2-core machine would be testing the scheduler), which is why they are
//! not in the CI suite: a shared CI host that stalls a process for 50 ms fails a campaign's
//! sphere, not the code.

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use selfcal::campaign::Quiet;
use selfcal::config::Config;
use selfcal::hal::fault_proxy::Faults;
use selfcal::hal::kuka_fri::FriVersion;
use selfcal::run::dry_run::{self, DryRunOptions, DryRunReport, RobotSide};
use selfcal::sim::fri_server::Protocol;
use selfcal::store::{EventKind, PoseKey, PoseStatus, Store};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
const SEED: u64 = 21;

fn campaign(folder: &Path, poses: usize, robot: RobotSide) -> DryRunReport {
    let options = DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: Some(poses),
        plan: None,
        realtime: false,
        seed: Some(SEED),
        scenario: None,
        folder: folder.to_owned(),
        opening: selfcal::run::Opening::New,
        robot,
    };
    dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn over_udp(faults: Option<Faults>) -> RobotSide {
    over(Protocol::Selfcal, faults)
}

fn over(protocol: Protocol, faults: Option<Faults>) -> RobotSide {
    RobotSide::Udp {
        executable: env!("CARGO_BIN_EXE_selfcal").into(),
        relay: faults,
        protocol,
    }
}

/// Every planned pose recorded once, its samples on the 1 ms grid with none duplicated; the
/// mean joints of each.
fn recordings(report: &DryRunReport) -> Vec<(PoseKey, [f64; 7])> {
    let store = Store::open_read_only(&report.store_path).unwrap();
    let poses = store.poses().unwrap();
    assert!(
        poses.iter().all(|p| p.status == PoseStatus::Recorded),
        "{:?}",
        poses
            .iter()
            .filter(|p| p.status != PoseStatus::Recorded)
            .collect::<Vec<_>>()
    );
    let mut out = Vec::new();
    for (key, summary) in store.summaries().unwrap() {
        let samples = store.samples(key).unwrap().unwrap();
        assert!(samples.len() >= 900, "{key:?}: {} samples", samples.len());
        for pair in samples.windows(2) {
            let cycles = (pair[1].time - pair[0].time) / 1e-3;
            assert!(
                cycles > 0.999 && (cycles - cycles.round()).abs() < 1e-6,
                "{key:?}"
            );
        }
        out.push((key, summary.mean_joints));
    }
    assert_eq!(out.len(), poses.len());
    out
}

/// The number after `name ` in the robot side's statistics line.
fn robot_counter(report: &DryRunReport, name: &str) -> u64 {
    let line = &report.link.as_ref().expect("a UDP link").robot_side;
    let mut words = line.split_whitespace();
    while let Some(word) = words.next() {
        if word == name {
            return words
                .next()
                .and_then(|w| w.trim_end_matches(';').parse().ok())
                .unwrap_or_else(|| panic!("{name} in {line}"));
        }
    }
    panic!("no {name} in {line}")
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn a_campaign_over_udp_records_what_the_in_process_one_does() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let local = campaign(&dir.path().join("local"), 2, RobotSide::InProcess);
    let remote = campaign(&dir.path().join("udp"), 2, over_udp(None));
    let (local, remote_poses) = (recordings(&local), recordings(&remote));
    assert_eq!(
        local.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
        remote_poses.iter().map(|(k, _)| *k).collect::<Vec<_>>()
    );
    let mut worst: f64 = 0.0;
    for ((key, a), (_, b)) in local.iter().zip(&remote_poses) {
        for j in 0..7 {
            worst = worst.max((a[j] - b[j]).abs());
        }
        assert!(
            a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4),
            "{key:?}: {a:?} vs {b:?}"
        );
    }
    let link = remote.link.as_ref().unwrap();
    println!(
        "in-process vs UDP: {} poses, mean joints within {worst:.2e} rad; client {:?}; robot side {}",
        local.len(),
        link.client,
        link.robot_side
    );
    assert_eq!(
        link.client.foreign + link.client.corrupt + link.client.malformed,
        0
    );
}

/// `loss` each way, 1% duplicates, 1% reorderings, 0.5% corrupted and 1% delayed (3 ms)
/// datagrams, and a stranger's every 500.
fn chaos(loss: f64, seed: u64) -> Faults {
    Faults {
        loss,
        duplicate: 0.01,
        reorder: 0.01,
        corrupt: 0.005,
        delay: 0.01,
        delay_ms: 3.0,
        foreign_every: Some(500),
        seed,
        ..Faults::default()
    }
}

fn lossy_campaign(loss: f64) -> DryRunReport {
    lossy_campaign_over(Protocol::Selfcal, loss)
}

fn lossy_campaign_over(protocol: Protocol, loss: f64) -> DryRunReport {
    let dir = tempfile::tempdir().unwrap();
    let report = campaign(dir.path(), 1, over(protocol, Some(chaos(loss, 9))));
    recordings(&report);
    let link = report.link.as_ref().unwrap();
    let proxy = link.proxy.expect("the proxy ran");
    println!(
        "{:.0}% loss each way: {:?}; proxy {proxy:?}; client {:?}; robot side {}",
        loss * 100.0,
        report.summary,
        link.client,
        link.robot_side
    );
    assert!(proxy.dropped > 0 && proxy.duplicated > 0 && proxy.reordered > 0);
    assert!(proxy.corrupted > 0 && proxy.delayed > 0);
    // Corruption is caught by the checksum at both ends, strangers are dropped and counted.
    assert!(link.client.corrupt + robot_counter(&report, "corrupt") > 0);
    assert!(link.client.foreign > 0 && link.client.foreign <= proxy.foreign_sent);
    assert!(
        link.client.stale > 0,
        "duplicates and reorderings are dropped as stale"
    );
    report
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn one_percent_loss_each_way_with_duplicates_reordering_corruption_and_strangers() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    lossy_campaign(0.01);
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn over_kuka_fri_2_7_one_percent_loss_each_way_with_duplicates_reordering_corruption_and_strangers()
{
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    lossy_campaign_over(Protocol::KukaFri(FriVersion::V2_7), 0.01);
}

#[test]
#[ignore = "a real-time campaign of about five minutes; run by hand"]
fn a_kuka_fri_campaign_of_3_by_27_poses_records_what_the_in_process_one_does() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let local = campaign(&dir.path().join("local"), 27, RobotSide::InProcess);
    let remote = campaign(
        &dir.path().join("fri"),
        27,
        over(Protocol::KukaFri(FriVersion::V1_15), None),
    );
    let (local_poses, remote_poses) = (recordings(&local), recordings(&remote));
    assert_eq!(local_poses.len(), 81);
    assert_eq!(
        local_poses.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
        remote_poses.iter().map(|(k, _)| *k).collect::<Vec<_>>()
    );
    let mut differences: Vec<f64> = local_poses
        .iter()
        .zip(&remote_poses)
        .map(|((_, a), (_, b))| (0..7).map(|j| (a[j] - b[j]).abs()).fold(0.0, f64::max))
        .collect();
    differences.sort_by(f64::total_cmp);
    let median = differences[differences.len() / 2];
    let worst = differences[differences.len() - 1];
    // Each contact ended at the configured force.
    let config = Config::paper_default().unwrap();
    assert_eq!(config.process.contact_force_trigger_n, 7.5);
    let triggers = |report: &DryRunReport| {
        let store = Store::open_read_only(&report.store_path).unwrap();
        store.events(EventKind::Trigger).unwrap().len()
    };
    let link = remote.link.as_ref().unwrap();
    println!(
        "in-process vs KUKA FRI 1.15: {} poses, mean joints differ by median {median:.2e} rad, \
         worst {worst:.2e} rad; contacts {} / {}; client {:?}; robot side {}",
        local_poses.len(),
        triggers(&local),
        triggers(&remote),
        link.client,
        link.robot_side
    );
    // A contact for each coupling: the same ones unless the link dropped (the host did not
    // schedule a side in time) and a sphere was coupled again.
    assert!(triggers(&remote) >= triggers(&local) && triggers(&local) >= 3);
    if robot_counter(&remote, "dropouts") == 0 {
        assert_eq!(triggers(&local), triggers(&remote));
    }
    // Most poses agree to the encoders' noise; the wrist's rotation about the cup's axis,
    // nearly free at the recording's 5 N/m, settles where its transient left it.
    assert!(median < 1e-5, "{median}");
    assert!(worst < 5e-4, "{worst}");
    assert_eq!(
        link.client.foreign + link.client.corrupt + link.client.malformed,
        0
    );
}

/// The resident set of this process [kB], from /proc (Linux).
fn resident_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Campaigns back to back for `SELFCAL_SOAK_SECONDS` (default an hour; `SELFCAL_SOAK_EXE`: the
/// `selfcal` binary to run as the robot side), each through the
/// proxy at 1% loss each way: every one must complete, and the resident set of the process
/// running the control loops, the campaigns, the stores and the proxy must stay flat once
/// warm (the first three campaigns are warm-up: allocator pools, SQLite's page cache).
/// A failed campaign is counted and reported, not a panic, so one stall of the host does
/// not end the hour; any failure fails the test at its end.
#[test]
#[ignore = "a real-time soak of an hour; run by hand"]
fn soak_an_hour_of_campaigns_at_one_percent_loss_with_flat_memory() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let seconds: f64 = std::env::var("SELFCAL_SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3600.0);
    // A copy of the binary may be named, so the hour does not pick up a rebuild.
    let executable: std::path::PathBuf = std::env::var_os("SELFCAL_SOAK_EXE")
        .map_or_else(|| env!("CARGO_BIN_EXE_selfcal").into(), Into::into);
    let started = std::time::Instant::now();
    let mut resident = Vec::new();
    let mut failures = Vec::new();
    let mut campaigns = 0u64;
    while started.elapsed().as_secs_f64() < seconds {
        campaigns += 1;
        let dir = tempfile::tempdir().unwrap();
        let faults = chaos(0.01, campaigns);
        let options = DryRunOptions {
            config: Config::paper_default().unwrap(),
            poses_per_sphere: Some(1),
            plan: None,
            realtime: false,
            seed: Some(SEED + campaigns),
            scenario: None,
            folder: dir.path().join("campaign"),
            opening: selfcal::run::Opening::New,
            robot: RobotSide::Udp {
                executable: executable.clone(),
                relay: Some(faults),
                protocol: Protocol::Selfcal,
            },
        };
        match dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false))) {
            Ok(report) => {
                let s = &report.summary;
                if s.recorded != s.planned || s.aborted || !s.skipped_spheres.is_empty() {
                    failures.push(format!("campaign {campaigns}: {s:?}"));
                }
                let proxy = report.link.as_ref().and_then(|l| l.proxy);
                println!(
                    "campaign {campaigns} at {:.0} s: {}/{} recorded, {} faults, {} recoveries, \
                     {:.1} s wall; proxy dropped {}; rss {} kB",
                    started.elapsed().as_secs_f64(),
                    s.recorded,
                    s.planned,
                    s.faults,
                    s.recoveries,
                    report.wall_time_s,
                    proxy.map_or(0, |p| p.dropped),
                    resident_kb().unwrap_or(0)
                );
            }
            Err(error) => failures.push(format!("campaign {campaigns}: {error}")),
        }
        if let Some(kb) = resident_kb() {
            resident.push(kb);
        }
    }
    let warm = &resident[resident.len().min(3)..];
    let (low, high) = warm
        .iter()
        .fold((u64::MAX, 0), |(lo, hi), &kb| (lo.min(kb), hi.max(kb)));
    println!(
        "soak: {campaigns} campaigns in {:.0} s, {} failed; rss after warm-up {low}..{high} kB \
         (first {:?}, last {:?})",
        started.elapsed().as_secs_f64(),
        failures.len(),
        resident.first(),
        resident.last()
    );
    assert!(failures.is_empty(), "{failures:#?}");
    // Flat: the warm range within 4 MB (a leak of one pose's samples per campaign, about
    // 100 kB, would pass 4 MB after 40 campaigns).
    assert!(
        warm.is_empty() || high - low < 4096,
        "rss grew from {low} to {high} kB"
    );
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn five_percent_loss_each_way_with_duplicates_reordering_corruption_and_strangers() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    lossy_campaign(0.05);
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn a_200_ms_silence_makes_the_robot_hold_and_the_campaign_recover() {
    silence_makes_the_robot_hold_and_the_campaign_recover(Protocol::Selfcal);
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn over_kuka_fri_a_200_ms_silence_makes_the_robot_hold_and_the_campaign_recover() {
    silence_makes_the_robot_hold_and_the_campaign_recover(Protocol::KukaFri(FriVersion::V1_15));
}

fn silence_makes_the_robot_hold_and_the_campaign_recover(protocol: Protocol) {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let silence_at = 12.0;
    let faults = Faults {
        silences: vec![(silence_at, 0.2)],
        seed: 3,
        ..Faults::default()
    };
    let report = campaign(dir.path(), 1, over(protocol, Some(faults)));
    let link = report.link.as_ref().unwrap();
    println!(
        "silence: {:?}; proxy {:?}; client {:?}; robot side {}",
        report.summary, link.proxy, link.client, link.robot_side
    );
    let store = Store::open_read_only(&report.store_path).unwrap();
    println!("{:?}", &store.timed_events(EventKind::Fault).unwrap()[..]);
    recordings(&report);
    assert!(link.proxy.unwrap().silenced > 100);
    // The robot side left commanding and held; the daemon saw the link go within its
    // timeout (20 lost cycles of 2 ms) and recovered.
    assert!(robot_counter(&report, "dropouts") >= 1);
    assert!(report.summary.recoveries >= 1, "{:?}", report.summary);
    let store = Store::open_read_only(&report.store_path).unwrap();
    let faults = store.timed_events(EventKind::Fault).unwrap();
    let detected = faults
        .iter()
        .find(|(t, detail)| {
            *t >= silence_at - 0.5
                && (detail.contains("robot link was lost") || detail.contains("commanding session"))
        })
        .unwrap_or_else(|| panic!("no link fault after the silence: {faults:?}"));
    println!("detected at robot time {:.3} s: {}", detected.0, detected.1);
    assert!(
        detected.0 <= silence_at + 0.2 + 0.1,
        "detected {:.3} s after the silence began",
        detected.0 - silence_at
    );
}

#[test]
#[ignore = "a real-time campaign of about a minute; run by hand"]
fn a_link_cut_twice_for_seconds_through_a_recovery_costs_no_coupling_attempt() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    // One retry only: each coupling attempt the link took would bring a sphere nearer to
    // being skipped, two of them past it.
    let config = common::paper_cell_with_retries(dir.path(), 1);
    // The first cut ends the robot side's session during sphere 1's coupling; the second
    // falls into the recovery and re-coupling that follow it (measured: the settle, then the
    // contact cut off). Counted as attempts, the two would skip the sphere.
    let faults = Faults {
        silences: vec![(12.0, 3.0), (17.0, 3.0)],
        seed: 4,
        ..Faults::default()
    };
    let options = DryRunOptions {
        config,
        poses_per_sphere: Some(1),
        plan: None,
        realtime: false,
        seed: Some(SEED),
        scenario: None,
        folder: dir.path().join("campaign"),
        opening: selfcal::run::Opening::New,
        robot: over_udp(Some(faults)),
    };
    let report = dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"));
    let link = report.link.as_ref().unwrap();
    println!(
        "two cuts: {:?}; proxy {:?}; client {:?}; robot side {}",
        report.summary, link.proxy, link.client, link.robot_side
    );
    let store = Store::open_read_only(&report.store_path).unwrap();
    let links = store.timed_events(EventKind::Link).unwrap();
    println!("link events: {links:?}");
    println!(
        "faults: {:?}",
        store.timed_events(EventKind::Fault).unwrap()
    );
    assert!(
        robot_counter(&report, "dropouts") >= 2,
        "both cuts ended the session"
    );
    assert!(
        report.summary.skipped_spheres.is_empty(),
        "{:?}",
        report.summary
    );
    recordings(&report);
    assert!(
        links
            .iter()
            .filter(|(_, detail)| detail.starts_with("lost"))
            .count()
            >= 2,
        "{links:?}"
    );
}

/// A client that answers every state with a joint-position command towards `target`, through
/// `faults`, for at least `at_least` seconds and then until `done` says so (the sessions seen
/// and the last state), at most `at_most`: a slow host takes longer to rate the link GOOD, not
/// forever. Returns the client's counters, the sessions it saw, the last state, and the robot
/// side's statistics.
fn drive_link(
    protocol: Protocol,
    faults: Faults,
    (at_least, at_most): (f64, f64),
    target: selfcal::model::JointVector,
    done: impl Fn(&[selfcal::hal::SessionState], &selfcal::hal::RobotState) -> bool,
) -> (
    selfcal::hal::fri_udp::LinkStats,
    Vec<selfcal::hal::SessionState>,
    selfcal::hal::RobotState,
    selfcal::sim::fri_server::ServerStats,
) {
    use selfcal::hal::fault_proxy::FaultProxy;
    use selfcal::hal::fri_udp::FriUdpBackend;
    use selfcal::hal::kuka_fri::KukaFriBackend;
    use selfcal::hal::{Backend, Command, CommandMode};
    use selfcal::run::backend::AnyBackend;
    use selfcal::sim::fri_server::{FriServer, ServerSettings};
    use selfcal::sim::{Cell, Scenario, Simulator};
    use std::net::{SocketAddr, UdpSocket};
    use std::sync::atomic::Ordering;
    use std::time::{Duration, Instant};

    let config = Config::paper_default().unwrap();
    let scenario = Scenario::default();
    let cell = Cell::new(&config, &scenario, SEED);
    let simulator = Simulator::new(cell, scenario, SEED, config.process.home_joints).unwrap();
    let loopback: SocketAddr = ([127, 0, 0, 1], 0).into();
    let client_socket = UdpSocket::bind(loopback).unwrap();
    let client_address = client_socket.local_addr().unwrap();
    let proxy_socket = UdpSocket::bind(loopback).unwrap();
    let proxy_address = proxy_socket.local_addr().unwrap();
    let settings = ServerSettings::new(loopback, proxy_address).with_protocol(protocol);
    let mut server = FriServer::bind(settings, simulator).unwrap();
    let robot_address = server.local_addr().unwrap();
    let proxy = FaultProxy::start(proxy_socket, client_address, robot_address, faults).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let robot = std::thread::spawn(move || {
        server.serve(&flag).unwrap();
        server.stats().clone()
    });
    let mut client = match protocol {
        Protocol::Selfcal => AnyBackend::FriUdp(Box::new(
            FriUdpBackend::from_socket(client_socket, proxy_address, 1e-3).unwrap(),
        )),
        Protocol::KukaFri(version) => AnyBackend::KukaFri(Box::new(
            KukaFriBackend::from_socket(
                client_socket,
                proxy_address,
                version,
                1e-3,
                config.robot_model(),
            )
            .unwrap(),
        )),
    };
    let mut sessions = Vec::new();
    let mut last = selfcal::hal::RobotState::default();
    let started = Instant::now();
    loop {
        let elapsed = started.elapsed().as_secs_f64();
        if elapsed >= at_most || (elapsed >= at_least && done(&sessions, &last)) {
            break;
        }
        if let Ok(state) = client.receive(Duration::from_millis(2)) {
            if sessions.last() != Some(&state.session) {
                sessions.push(state.session);
            }
            last = state;
        }
        client
            .send(&Command {
                mode: CommandMode::JointPosition,
                joints: target,
                ..Command::default()
            })
            .unwrap();
    }
    stop.store(true, Ordering::Relaxed);
    let stats = robot.join().unwrap();
    proxy.stop();
    (client.link_stats().unwrap(), sessions, last, stats)
}

#[test]
fn the_link_commands_the_arm_and_rejects_bad_datagrams_under_loss() {
    commands_the_arm_and_rejects_bad_datagrams_under_loss(Protocol::Selfcal);
}

#[test]
fn kuka_fri_2_7_commands_the_arm_and_rejects_bad_datagrams_under_loss() {
    commands_the_arm_and_rejects_bad_datagrams_under_loss(Protocol::KukaFri(FriVersion::V2_7));
}

fn commands_the_arm_and_rejects_bad_datagrams_under_loss(protocol: Protocol) {
    use selfcal::hal::SessionState;
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let home = Config::paper_default().unwrap().process.home_joints;
    let mut target = home;
    target[0] += 0.05;
    // About 8% of answers missed in all: well inside GOOD's 15%, so commanding starts on a
    // slow host too (at 5% loss each way the link sat on GOOD's edge and a host with twice
    // the usual loopback latency never got there).
    let faults = Faults {
        loss: 0.02,
        duplicate: 0.02,
        reorder: 0.02,
        corrupt: 0.01,
        delay: 0.01,
        delay_ms: 3.0,
        foreign_every: Some(100),
        seed: 5,
        ..Faults::default()
    };
    let (client, sessions, last, robot) =
        drive_link(protocol, faults, (3.0, 15.0), target, |sessions, last| {
            sessions.contains(&SessionState::CommandingActive)
                && (last.measured_joints[0] - target[0]).abs() < 1e-3
        });
    println!("client {client:?}\nsessions {sessions:?}\nrobot side {robot}");
    assert!(
        sessions.contains(&SessionState::CommandingActive),
        "{sessions:?}"
    );
    // The arm followed the joint command: joint 1 reached its target.
    assert!(
        (last.measured_joints[0] - target[0]).abs() < 1e-3,
        "{last:?}"
    );
    // Corrupted datagrams fail the checksum at both ends; strangers and stale ones are
    // dropped; every drop is counted.
    assert!(
        client.corrupt > 0 && robot.corrupt > 0,
        "{client:?} {robot}"
    );
    assert!(client.foreign > 0);
    assert!(client.stale > 0 && robot.stale > 0);
    assert_eq!(client.malformed, 0);
    // About 2% + 2% lost, 1% corrupted, 1% delayed past the period, 2% held back: most
    // cycles are still answered (on a quiet host about 90%; on a host whose loopback latency
    // has doubled, answers past half a period are late and count as missed too: 70%).
    assert!(
        robot.missed > 0 && robot.answered > robot.missed * 3 / 2,
        "{robot}"
    );
}

#[test]
fn a_silence_ends_the_session_and_commanding_is_earned_back() {
    silence_ends_the_session_and_commanding_is_earned_back(Protocol::Selfcal);
}

#[test]
fn over_kuka_fri_1_15_a_silence_ends_the_session_and_commanding_is_earned_back() {
    silence_ends_the_session_and_commanding_is_earned_back(Protocol::KukaFri(FriVersion::V1_15));
}

fn silence_ends_the_session_and_commanding_is_earned_back(protocol: Protocol) {
    use selfcal::hal::SessionState;
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let home = Config::paper_default().unwrap().process.home_joints;
    // The silence 3 s in: time for a slow host to reach commanding first.
    let faults = Faults {
        silences: vec![(3.0, 0.2)],
        seed: 6,
        ..Faults::default()
    };
    // Commanding, then (the silence) holding outside it, then commanding again.
    let earned_back = |sessions: &[SessionState]| {
        let Some(first) = sessions
            .iter()
            .position(|s| *s == SessionState::CommandingActive)
        else {
            return false;
        };
        sessions[first..]
            .iter()
            .position(|s| *s != SessionState::CommandingActive)
            .is_some_and(|left| sessions[first + left..].contains(&SessionState::CommandingActive))
    };
    let (client, sessions, _, robot) =
        drive_link(protocol, faults, (1.5, 15.0), home, |sessions, _| {
            earned_back(sessions)
        });
    println!("client {client:?}\nsessions {sessions:?}\nrobot side {robot}");
    // 200 ms of 2 ms receives: 100 timeouts, fewer when the host oversleeps each wait.
    assert!(
        client.timeouts >= 20,
        "the client saw the silence: {client:?}"
    );
    assert!(
        robot.dropouts >= 1,
        "the robot side left commanding: {robot}"
    );
    // Commanding, then holding outside it, then commanding again.
    let first = sessions
        .iter()
        .position(|s| *s == SessionState::CommandingActive)
        .expect("commanding reached");
    let left = sessions[first..]
        .iter()
        .position(|s| *s != SessionState::CommandingActive)
        .map(|i| i + first)
        .expect("commanding left after the silence");
    assert!(
        sessions[left..].contains(&SessionState::CommandingActive),
        "commanding resumed: {sessions:?}"
    );
}

#[test]
fn a_restarted_robot_side_is_followed_although_it_counts_from_one_again() {
    use selfcal::hal::fri_udp::FriUdpBackend;
    use selfcal::hal::{Backend, Command, CommandMode, SessionState};
    use selfcal::sim::fri_server::{FriServer, ServerSettings};
    use selfcal::sim::{Cell, Scenario, Simulator};
    use std::net::{SocketAddr, UdpSocket};
    use std::sync::atomic::Ordering;
    use std::time::{Duration, Instant};

    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let config = Config::paper_default().unwrap();
    let home = config.process.home_joints;
    let loopback: SocketAddr = ([127, 0, 0, 1], 0).into();
    let client_socket = UdpSocket::bind(loopback).unwrap();
    let client_address = client_socket.local_addr().unwrap();
    // The robot side's port, taken by the first robot side and then by its successor.
    let robot_address = UdpSocket::bind(loopback).unwrap().local_addr().unwrap();
    let robot_side = || {
        let scenario = Scenario::default();
        let cell = Cell::new(&config, &scenario, SEED);
        let simulator = Simulator::new(cell, scenario, SEED, home).unwrap();
        let mut server = FriServer::bind(
            ServerSettings::new(robot_address, client_address),
            simulator,
        )
        .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || server.serve(&flag).unwrap());
        (stop, thread)
    };
    let mut client = FriUdpBackend::from_socket(client_socket, robot_address, 1e-3).unwrap();
    let hold = Command {
        mode: CommandMode::JointPosition,
        joints: home,
        ..Command::default()
    };
    // Runs the client until it has been commanding for `commanding_for` seconds (0: until
    // the first commanding state), or for `at_most`; the sessions it saw.
    let mut drive = |commanding_for: Option<f64>, at_most: f64| {
        let mut sessions = Vec::new();
        let started = Instant::now();
        let mut commanding_since: Option<Instant> = None;
        while started.elapsed().as_secs_f64() < at_most {
            if let Ok(state) = client.receive(Duration::from_millis(2)) {
                if sessions.last() != Some(&state.session) {
                    sessions.push(state.session);
                }
                if state.session == SessionState::CommandingActive && commanding_since.is_none() {
                    commanding_since = Some(Instant::now());
                }
            }
            client.send(&hold).unwrap();
            if let (Some(hold_for), Some(since)) = (commanding_for, commanding_since)
                && since.elapsed().as_secs_f64() >= hold_for
            {
                break;
            }
        }
        sessions
    };
    let (stop, first) = robot_side();
    // A first session of some seconds: its counter far ahead of where a successor's will be
    // when that one is first heard.
    let before = drive(Some(3.0), 15.0);
    stop.store(true, Ordering::Relaxed);
    first.join().unwrap();
    assert!(
        before.contains(&SessionState::CommandingActive),
        "{before:?}"
    );
    // The robot side is gone for a moment (what it had queued still arrives), then a new one
    // starts counting from 1.
    drive(None, 0.3);
    let (stop, second) = robot_side();
    let after = drive(Some(0.0), 2.5);
    stop.store(true, Ordering::Relaxed);
    second.join().unwrap();
    let stats = client.stats();
    println!("before {before:?}, after {after:?}; {stats:?}");
    assert!(
        after.contains(&SessionState::CommandingActive),
        "commanding again with the new robot side, before its counter passed the old one's: \
         {after:?}; {stats:?}"
    );
    assert_eq!(stats.new_sessions, 1, "{stats:?}");
}
