//! Crash safety: a dry-run killed with SIGKILL at random instants, resumed each time, ends with
//! every pose in the store exactly once and each recorded pose complete.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use selfcal::store::Store;

const POSES_PER_SPHERE: &str = "9";

fn dry_run(folder: &std::path::Path, resume: bool) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_selfcal"));
    command
        .arg("dry-run")
        .arg("--poses-per-sphere")
        .arg(POSES_PER_SPHERE);
    if resume {
        command.arg("--resume").arg(folder);
    } else {
        command.arg("--out").arg(folder).arg("--seed").arg("5");
    }
    command.stdout(Stdio::null()).stderr(Stdio::null());
    command
}

#[test]
fn killed_at_random_instants_and_resumed_the_store_holds_every_pose_once() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("campaign");
    let mut rng = rand::rngs::StdRng::seed_from_u64(10);
    let mut kills = 0;
    let mut finished = false;
    let mut first = true;
    let mut mid_campaign = 0;
    // Kill at least ten times; the run is a second or two, so the instants are drawn from
    // its first part, where there is always something in progress to lose.
    while kills < 10 {
        let started = Instant::now();
        let mut child = dry_run(&folder, !first).spawn().expect("start selfcal");
        first = false;
        let delay = Duration::from_millis(rng.random_range(20..400));
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                assert!(status.success(), "the dry-run failed on its own: {status}");
                finished = true;
                break;
            }
            if started.elapsed() >= delay {
                child.kill().unwrap();
                child.wait().unwrap();
                kills += 1;
                // What survived the kill: whole poses only.
                if let Ok(store) = Store::open(&folder.join("campaign.sqlite")) {
                    let rows = store.poses().unwrap_or_default();
                    let recorded = rows.iter().filter(|r| r.status == "recorded").count();
                    if recorded > 0 && recorded < rows.len() {
                        mid_campaign += 1;
                    }
                    assert_eq!(
                        store.sample_rows().unwrap() as usize,
                        recorded,
                        "a half-written pose"
                    );
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if finished {
            // It finished before the kill: start over in a new folder so every kill counts.
            finished = false;
            std::fs::remove_dir_all(&folder).unwrap();
            first = true;
        }
    }
    assert!(
        mid_campaign >= 5,
        "only {mid_campaign} kills landed mid-campaign"
    );
    // Let the last resume run to its end.
    if folder.join("campaign.sqlite").is_file() {
        let status = dry_run(&folder, true).status().unwrap();
        assert!(status.success());
    } else {
        let status = dry_run(&folder, false).status().unwrap();
        assert!(status.success());
    }
    let store = Store::open(&folder.join("campaign.sqlite")).unwrap();
    let rows = store.poses().unwrap();
    assert_eq!(
        rows.len(),
        27,
        "every planned pose once (the key is unique)"
    );
    let recorded: Vec<_> = rows.iter().filter(|r| r.status == "recorded").collect();
    assert!(
        rows.iter()
            .all(|r| r.status == "recorded" || r.status == "skipped"),
        "every pose finished"
    );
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
