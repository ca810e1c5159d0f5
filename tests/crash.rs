//! Crash safety: a dry-run killed with SIGKILL at random instants, resumed each time, ends with
//! every pose in the store exactly once and each recorded pose complete.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use selfcal::store::{PoseStatus, Store};

const POSES_PER_SPHERE: &str = "9";

/// The dry-run's stderr goes to a file beside the campaign, read back when it fails.
fn stderr_file(folder: &std::path::Path) -> std::path::PathBuf {
    folder.with_extension("stderr.txt")
}

fn dry_run(folder: &std::path::Path, resume: bool) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_selfcal"));
    command
        .arg("dry-run")
        .arg("--no-calibrate")
        .arg("--poses-per-sphere")
        .arg(POSES_PER_SPHERE);
    if resume {
        command.arg("--resume").arg(folder);
    } else {
        command.arg("--out").arg(folder).arg("--seed").arg("5");
    }
    let stderr = std::fs::File::create(stderr_file(folder)).expect("create the stderr file");
    command.stdout(Stdio::null()).stderr(Stdio::from(stderr));
    command
}

/// Starts `command` and kills it with SIGKILL `delay` after `reached` first holds of its
/// campaign folder (a random point of the step in progress, whatever the machine's pace).
fn kill_after(
    mut command: Command,
    folder: &std::path::Path,
    trial: usize,
    delay: Duration,
    reached: impl Fn(&std::path::Path) -> bool,
) {
    let mut child = command.spawn().expect("start selfcal");
    let started = Instant::now();
    let mut reached_at = None;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let stderr = std::fs::read_to_string(stderr_file(folder)).unwrap_or_default();
            panic!("trial {trial}: the dry-run ended ({status}) before the kill: {stderr}");
        }
        if reached_at.is_none() && reached(folder) {
            reached_at = Some(Instant::now());
        }
        if reached_at.is_some_and(|t| t.elapsed() >= delay) {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the dry-run hangs"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

/// Recorded poses in the store, if it can be read yet.
fn recorded_count(folder: &std::path::Path) -> Option<usize> {
    let path = folder.join("campaign.sqlite");
    if !path.is_file() {
        return None;
    }
    let store = Store::open_read_only(&path).ok()?;
    let rows = store.poses().ok()?;
    Some(
        rows.iter()
            .filter(|r| r.status == PoseStatus::Recorded)
            .count(),
    )
}

/// Checks the store of a finished campaign: every planned pose once, finished, each recorded
/// one complete, no samples of anything else.
fn check_finished(folder: &std::path::Path) {
    let store = Store::open(&folder.join("campaign.sqlite")).unwrap();
    let rows = store.poses().unwrap();
    assert_eq!(
        rows.len(),
        27,
        "every planned pose once (the key is unique)"
    );
    assert!(
        rows.iter()
            .all(|r| r.status == PoseStatus::Recorded || r.status == PoseStatus::Skipped),
        "every pose finished"
    );
    let recorded: Vec<_> = rows
        .iter()
        .filter(|r| r.status == PoseStatus::Recorded)
        .collect();
    assert!(recorded.len() >= 25, "{} recorded", recorded.len());
    for row in &recorded {
        let samples = store
            .samples(row.planned.key)
            .unwrap()
            .expect("a recorded pose has its samples");
        assert_eq!(samples.len(), 1000, "{:?} complete", row.planned.key);
    }
    assert_eq!(
        store.sample_rows().unwrap() as usize,
        recorded.len(),
        "no samples of an unrecorded pose"
    );
}

#[test]
fn killed_at_random_instants_and_resumed_the_store_holds_every_pose_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(10);
    // Ten campaigns, each killed a random 0-60 ms after it has recorded a random number of
    // poses (so at a random point of the pose in progress, whatever the machine's pace), then
    // resumed to its end.
    for trial in 0..10 {
        let folder = dir.path().join(format!("campaign-{trial}"));
        let target = rng.random_range(1..20);
        let delay = Duration::from_millis(rng.random_range(0..60));
        kill_after(dry_run(&folder, false), &folder, trial, delay, |folder| {
            recorded_count(folder).is_some_and(|n| n >= target)
        });
        let store = Store::open(&folder.join("campaign.sqlite")).unwrap();
        let recorded = store
            .poses()
            .unwrap()
            .iter()
            .filter(|r| r.status == PoseStatus::Recorded)
            .count();
        assert!(recorded < 27, "trial {trial}: killed mid-campaign");
        assert_eq!(
            store.sample_rows().unwrap() as usize,
            recorded,
            "a half-written pose"
        );
        drop(store);
        let status = dry_run(&folder, true).status().unwrap();
        let stderr = std::fs::read_to_string(stderr_file(&folder)).unwrap_or_default();
        assert!(status.success(), "trial {trial}: --resume failed: {stderr}");
        check_finished(&folder);
        // The resume said how the killed run had ended.
        let store = Store::open_read_only(&folder.join("campaign.sqlite")).unwrap();
        let resumes = store.events(selfcal::store::EventKind::Resume).unwrap();
        assert!(
            resumes.iter().any(|r| r.contains("interrupted")),
            "trial {trial}: {resumes:?}"
        );
    }
}

/// A store file that `--resume` must refuse, saying `why`, without writing to it; a new
/// campaign with `--out` refuses `foreign` files the same way.
fn resume_is_refused(name: &str, make: impl Fn(&std::path::Path), why: &str, foreign: bool) {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join(name);
    std::fs::create_dir_all(&folder).unwrap();
    let store = folder.join("campaign.sqlite");
    make(&store);
    let before = std::fs::read(&store).unwrap();
    let listing = || {
        let mut names: Vec<_> = std::fs::read_dir(&folder)
            .unwrap()
            .map(|entry| entry.unwrap().file_name())
            .collect();
        names.sort();
        names
    };
    let files = listing();
    let mut attempts = vec![("--resume", dry_run(&folder, true))];
    if foreign {
        let mut new = Command::new(env!("CARGO_BIN_EXE_selfcal"));
        new.args([
            "dry-run",
            "--no-calibrate",
            "--poses-per-sphere",
            "2",
            "--out",
        ])
        .arg(&folder);
        attempts.push(("--out", new));
    }
    for (what, mut command) in attempts {
        let output = command.stderr(Stdio::piped()).output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{name}, {what}: must fail");
        assert!(stderr.contains(why), "{name}, {what}: {stderr}");
        assert_eq!(
            std::fs::read(&store).unwrap(),
            before,
            "{name}, {what}: file changed"
        );
        assert_eq!(listing(), files, "{name}, {what}: files added beside it");
    }
}

#[test]
fn resume_refuses_what_is_not_a_resumable_campaign_and_writes_nothing() {
    // A start killed after creating the tables and before the campaign row.
    resume_is_refused(
        "no-campaign",
        |path| {
            drop(Store::open(path).unwrap());
            // Open and close leave the WAL's files behind; fold them into the file.
            let connection = rusqlite::Connection::open(path).unwrap();
            connection
                .pragma_update(None, "journal_mode", "DELETE")
                .unwrap();
        },
        "no campaign was started in it",
        false,
    );
    resume_is_refused(
        "empty",
        |path| std::fs::write(path, b"").unwrap(),
        "no campaign was started in it",
        false,
    );
    resume_is_refused(
        "foreign",
        |path| {
            let connection = rusqlite::Connection::open(path).unwrap();
            connection
                .execute_batch("CREATE TABLE invoices (id INTEGER PRIMARY KEY, total REAL);")
                .unwrap();
        },
        "not a selfcal campaign store",
        true,
    );
    resume_is_refused(
        "not-sqlite",
        |path| std::fs::write(path, b"this is a text file, not a database\n".repeat(100)).unwrap(),
        "not a selfcal campaign store",
        true,
    );
}

/// Waits for `child` at most `bound`; kills it and fails if it is still running then.
fn exits_within(
    child: &mut std::process::Child,
    bound: Duration,
    what: &str,
) -> std::process::ExitStatus {
    let began = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if began.elapsed() > bound {
            let _ = child.kill();
            panic!("{what}: still running after {bound:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_stop_stops_even_when_the_robot_driver_hangs() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/sim/stall.toml");
    let mut child = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args([
            "dry-run",
            "--no-calibrate",
            "--poses-per-sphere",
            "2",
            "--scenario",
            scenario,
            "--out",
        ])
        .arg(dir.path().join("stalled"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    // The hang is found within the loop's stall limit, the stuck thread left behind.
    let status = exits_within(&mut child, Duration::from_secs(30), "a stalled dry-run");
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(
        !status.success(),
        "the safe stop could not complete: {stderr}"
    );
    assert!(stderr.contains("robot driver hangs"), "{stderr}");
}

#[test]
fn a_second_stop_signal_exits_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args([
            "dry-run",
            "--no-calibrate",
            "--realtime",
            "--poses-per-sphere",
            "2",
            "--out",
        ])
        .arg(dir.path().join("realtime"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: signals to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    std::thread::sleep(Duration::from_millis(200));
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = exits_within(&mut child, Duration::from_secs(5), "after a second SIGTERM");
    assert_eq!(status.code(), Some(128 + libc::SIGTERM), "{status:?}");
}

/// A finished small campaign's folder, copied for each kind of damage.
fn finished_campaign(dir: &std::path::Path) -> std::path::PathBuf {
    let folder = dir.join("pristine");
    let status = dry_run(&folder, false).status().unwrap();
    assert!(status.success());
    folder
}

/// `damage` applied to a copy of `pristine`; then calibrate, both exports and resume must
/// each fail saying `says`.
fn damage_is_found(
    pristine: &std::path::Path,
    name: &str,
    damage: impl Fn(&std::path::Path),
    says: &str,
) {
    let folder = pristine.with_file_name(name);
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::copy(
        pristine.join("campaign.sqlite"),
        folder.join("campaign.sqlite"),
    )
    .unwrap();
    damage(&folder.join("campaign.sqlite"));
    let path = folder.to_str().unwrap();
    for args in [
        vec!["calibrate", "--store", path],
        vec!["export", "--store", path, "--format", "csv"],
        vec!["export", "--store", path, "--format", "mcap"],
        vec!["dry-run", "--no-calibrate", "--resume", path],
    ] {
        let output = Command::new(env!("CARGO_BIN_EXE_selfcal"))
            .args(&args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{name}: {args:?} succeeded");
        assert!(stderr.contains(says), "{name}: {args:?}: {stderr}");
    }
}

#[test]
fn a_damaged_store_is_named_as_such_by_every_job_that_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let pristine = finished_campaign(dir.path());
    // The pristine store passes (the jobs run), so what follows is the damage's doing.
    let output = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args([
            "export",
            "--store",
            pristine.to_str().unwrap(),
            "--format",
            "csv",
        ])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    damage_is_found(
        &pristine,
        "random-bytes",
        |path| {
            let mut bytes = std::fs::read(path).unwrap();
            let middle = bytes.len() / 2;
            let mut rng = rand::rngs::StdRng::seed_from_u64(8);
            for byte in &mut bytes[middle..middle + 8192] {
                *byte = rng.random();
            }
            std::fs::write(path, bytes).unwrap();
        },
        "is damaged",
    );
    damage_is_found(
        &pristine,
        "truncated-blob",
        |path| {
            rusqlite::Connection::open(path)
                .unwrap()
                .execute_batch(
                    "UPDATE samples SET data = substr(data, 1, length(data) - 10)
                     WHERE sphere = 1 AND pose_index = (SELECT MIN(pose_index) FROM samples WHERE sphere = 1)",
                )
                .unwrap();
        },
        "the samples of sphere 2 pose",
    );
    damage_is_found(
        &pristine,
        "missing-from-log",
        |path| {
            rusqlite::Connection::open(path)
                .unwrap()
                .execute_batch("DELETE FROM pose_log WHERE sequence = 3")
                .unwrap();
        },
        "is finished but not in the pose log",
    );
}

fn tracker_dry_run(folder: &std::path::Path, resume: bool) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_selfcal"));
    command
        .arg("dry-run")
        .arg("--tracker")
        .arg("--no-calibrate");
    if resume {
        command.arg("--resume").arg(folder);
    } else {
        command.arg("--out").arg(folder).arg("--seed").arg("7");
    }
    let stderr = std::fs::File::create(stderr_file(folder)).expect("create the stderr file");
    command.stdout(Stdio::null()).stderr(Stdio::from(stderr));
    command
}

/// Finished tracker points: (group, point) -> (sequence, recorded position).
type FinishedPoints = std::collections::BTreeMap<(usize, usize), (u64, Option<[f64; 3]>)>;

/// The tracker points the store holds as finished, if the store can be read yet.
fn tracker_points(folder: &std::path::Path) -> Option<FinishedPoints> {
    let path = folder.join("campaign.sqlite");
    if !path.is_file() {
        return None;
    }
    let store = Store::open_read_only(&path).ok()?;
    let rows = store.tracker_rows().ok()?;
    Some(
        rows.iter()
            .filter_map(|r| {
                let sequence = r.sequence?;
                let position = r.measured.map(|m| m.position_mm.into());
                Some(((r.key.group, r.key.point), (sequence, position)))
            })
            .collect(),
    )
}

#[test]
fn a_tracker_campaign_killed_at_random_instants_loses_and_repeats_no_measurement() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for trial in 0..10 {
        let folder = dir.path().join(format!("tracker-{trial}"));
        let target = rng.random_range(1..550);
        let delay = Duration::from_millis(rng.random_range(0..20));
        kill_after(
            tracker_dry_run(&folder, false),
            &folder,
            trial,
            delay,
            |folder| tracker_points(folder).is_some_and(|points| points.len() >= target),
        );
        let before = tracker_points(&folder).expect("a store after the kill");
        assert!(before.len() < 587, "trial {trial}: killed mid-campaign");
        let status = tracker_dry_run(&folder, true).status().unwrap();
        let stderr = std::fs::read_to_string(stderr_file(&folder)).unwrap_or_default();
        assert!(status.success(), "trial {trial}: --resume failed: {stderr}");
        let after = tracker_points(&folder).unwrap();
        let store = Store::open_read_only(&folder.join("campaign.sqlite")).unwrap();
        assert_eq!(store.tracker_rows().unwrap().len(), 587, "every point once");
        assert_eq!(after.len(), 587, "trial {trial}: every point finished");
        // Nothing committed before the kill was lost or measured again.
        for (key, value) in &before {
            assert_eq!(after.get(key), Some(value), "trial {trial}: point {key:?}");
        }
        // One number each, in the order they finished, none twice.
        let mut sequences: Vec<u64> = after.values().map(|(s, _)| *s).collect();
        sequences.sort_unstable();
        assert_eq!(sequences, (1..=587).collect::<Vec<u64>>(), "trial {trial}");
        let recorded = after.values().filter(|(_, p)| p.is_some()).count();
        assert!(recorded >= 580, "trial {trial}: {recorded} recorded");
        let resumes = store.events(selfcal::store::EventKind::Resume).unwrap();
        assert!(
            resumes.iter().any(|r| r.contains("interrupted")),
            "trial {trial}: {resumes:?}"
        );
    }
}
