//! The FRI-style UDP backend end to end: reduced campaigns against `selfcal sim-robot` in its
//! own process, in real time over loopback, directly and through the fault proxy.
//!
//! Each campaign takes about 80 s of robot time, so they run one at a time (two robot sides
//! and two control loops on a 2-core machine would be testing the scheduler).

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use selfcal::campaign::Quiet;
use selfcal::campaign::dry_run::{self, DryRunOptions, DryRunReport, RobotSide};
use selfcal::config::Config;
use selfcal::hal::fault_proxy::Faults;
use selfcal::store::{PoseKey, Store};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
const SEED: u64 = 21;

fn campaign(folder: &Path, poses: usize, robot: RobotSide) -> DryRunReport {
    let options = DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: Some(poses),
        realtime: false,
        seed: Some(SEED),
        scenario: None,
        folder: folder.to_owned(),
        robot,
    };
    dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn over_udp(faults: Option<Faults>) -> RobotSide {
    RobotSide::Udp {
        executable: env!("CARGO_BIN_EXE_selfcal").into(),
        relay: faults,
    }
}

/// Every planned pose recorded once, its samples on the 1 ms grid with none duplicated; the
/// mean joints of each.
fn recordings(report: &DryRunReport) -> Vec<(PoseKey, [f64; 7])> {
    let store = Store::open_read_only(&report.store_path).unwrap();
    let poses = store.poses().unwrap();
    assert!(
        poses.iter().all(|p| p.status == "recorded"),
        "{:?}",
        poses
            .iter()
            .filter(|p| p.status != "recorded")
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

fn lossy_campaign(loss: f64) -> DryRunReport {
    let dir = tempfile::tempdir().unwrap();
    let faults = Faults {
        loss,
        duplicate: 0.01,
        reorder: 0.01,
        corrupt: 0.005,
        foreign_every: Some(500),
        seed: 9,
        ..Faults::default()
    };
    let report = campaign(dir.path(), 1, over_udp(Some(faults)));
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
    assert!(proxy.corrupted > 0);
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
fn one_percent_loss_each_way_with_duplicates_reordering_corruption_and_strangers() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    lossy_campaign(0.01);
}

#[test]
fn five_percent_loss_each_way_with_duplicates_reordering_corruption_and_strangers() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    lossy_campaign(0.05);
}

#[test]
fn a_200_ms_silence_makes_the_robot_hold_and_the_campaign_recover() {
    let _guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let silence_at = 12.0;
    let faults = Faults {
        silence: Some((silence_at, 0.2)),
        seed: 3,
        ..Faults::default()
    };
    let report = campaign(dir.path(), 1, over_udp(Some(faults)));
    let link = report.link.as_ref().unwrap();
    println!(
        "silence: {:?}; proxy {:?}; client {:?}; robot side {}",
        report.summary, link.proxy, link.client, link.robot_side
    );
    let store = Store::open_read_only(&report.store_path).unwrap();
    println!("{:?}", &store.timed_events("fault").unwrap()[..]);
    recordings(&report);
    assert!(link.proxy.unwrap().silenced > 100);
    // The robot side left commanding and held; the daemon saw the link go within its
    // timeout (20 lost cycles of 2 ms) and recovered.
    assert!(robot_counter(&report, "dropouts") >= 1);
    assert!(report.summary.recoveries >= 1, "{:?}", report.summary);
    let store = Store::open_read_only(&report.store_path).unwrap();
    let faults = store.timed_events("fault").unwrap();
    let detected = faults
        .iter()
        .find(|(t, detail)| {
            *t >= silence_at - 0.5
                && (detail.contains("CommunicationLost") || detail.contains("SessionLost"))
        })
        .unwrap_or_else(|| panic!("no link fault after the silence: {faults:?}"));
    println!("detected at robot time {:.3} s: {}", detected.0, detected.1);
    assert!(
        detected.0 <= silence_at + 0.2 + 0.1,
        "detected {:.3} s after the silence began",
        detected.0 - silence_at
    );
}
