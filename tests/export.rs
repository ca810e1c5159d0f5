//! `selfcal export`: CSV and MCAP, read back by independent readers (the csv crate's reader,
//! the mcap crate's reader, the Python mcap package's) and compared with the store pose for
//! pose.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use prost::Message;
use selfcal::campaign::Quiet;
use selfcal::config::Config;
use selfcal::emit::{METADATA_NAME, POSE_COLUMNS, SAMPLE_COLUMNS, TOPICS, messages};
use selfcal::run::dry_run::{self, DryRunOptions};
use selfcal::store::{FinishedPose, PoseStatus, Store};

/// A small campaign with a skipped pose among the recorded ones (a joint limit the robot has
/// and the daemon does not know).
fn campaign(dir: &Path) -> (std::path::PathBuf, Vec<FinishedPose>) {
    let scenario = dir.join("scenario.toml");
    std::fs::write(
        &scenario,
        "[[fault]]\nkind = \"joint_limit\"\njoint = 7\nlimit_deg = 30.0\n",
    )
    .unwrap();
    let folder = dir.join("campaign-1");
    let options = DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: Some(4),
        plan: None,
        realtime: false,
        seed: Some(5),
        scenario: Some(scenario),
        folder: folder.clone(),
        opening: selfcal::run::Opening::New,
        robot: dry_run::RobotSide::InProcess,
    };
    dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false))).unwrap();
    let store = Store::open_read_only(&folder.join(selfcal::store::STORE_FILE)).unwrap();
    let finished = store.finished_since(1, usize::MAX).unwrap();
    assert_eq!(finished.len(), 12);
    (folder, finished)
}

fn export(folder: &Path, format: &str, out: &Path) {
    let output = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args(["export", "--format", format, "--store"])
        .arg(folder)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
fn csv_and_mcap_exports_match_the_store_pose_for_pose() {
    let dir = tempfile::tempdir().unwrap();
    let (folder, finished) = campaign(dir.path());
    let store = Store::open_read_only(&folder.join(selfcal::store::STORE_FILE)).unwrap();
    let samples: HashMap<_, _> = finished
        .iter()
        .filter(|p| p.summary.is_some())
        .map(|p| {
            let key = p.row.planned.key;
            (key, store.samples(key).unwrap().unwrap())
        })
        .collect();
    let total_samples: usize = samples.values().map(Vec::len).sum();
    let skipped = finished
        .iter()
        .filter(|p| p.row.status == PoseStatus::Skipped)
        .count();
    assert!(
        skipped > 0 && skipped < finished.len(),
        "recorded and skipped poses"
    );

    // CSV.
    let csv_folder = dir.path().join("csv");
    export(&folder, "csv", &csv_folder);
    let mut reader = csv::Reader::from_path(csv_folder.join("poses.csv")).unwrap();
    assert_eq!(reader.headers().unwrap(), POSE_COLUMNS);
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), finished.len());
    for (row, pose) in rows.iter().zip(&finished) {
        let key = pose.row.planned.key;
        assert_eq!(&row[0], "campaign-1");
        assert_eq!(row[1].parse::<u64>().unwrap(), pose.sequence);
        assert_eq!(row[2].parse::<usize>().unwrap(), key.sphere + 1);
        assert_eq!(row[3].parse::<usize>().unwrap(), key.index);
        for axis in 0..3 {
            assert_eq!(
                row[4 + axis].parse::<f64>().unwrap(),
                pose.row.planned.rotation[axis]
            );
        }
        assert_eq!(row[7].parse::<f64>().unwrap(), pose.row.planned.arm_angle);
        assert_eq!(&row[22], pose.row.status.as_str());
        match &pose.summary {
            Some(summary) => {
                for joint in 0..7 {
                    // Rust prints the shortest text that reads back to the same f64.
                    assert_eq!(
                        row[8 + joint].parse::<f64>().unwrap(),
                        summary.mean_joints[joint]
                    );
                    assert_eq!(
                        row[15 + joint].parse::<f64>().unwrap(),
                        summary.std_joints[joint]
                    );
                }
                assert_eq!(&row[24], "");
            }
            None => {
                assert!((8..22).all(|i| row[i].is_empty()));
                assert!(!row[24].is_empty(), "a skipped pose says why");
            }
        }
    }
    let mut reader = csv::Reader::from_path(csv_folder.join("samples.csv")).unwrap();
    assert_eq!(reader.headers().unwrap(), SAMPLE_COLUMNS);
    let mut per_pose: HashMap<(usize, usize), Vec<csv::StringRecord>> = HashMap::new();
    for row in reader.records().map(Result::unwrap) {
        let key = (
            row[2].parse::<usize>().unwrap() - 1,
            row[3].parse().unwrap(),
        );
        per_pose.entry(key).or_default().push(row);
    }
    assert_eq!(
        per_pose.values().map(Vec::len).sum::<usize>(),
        total_samples
    );
    for (key, recorded) in &samples {
        let rows = &per_pose[&(key.sphere, key.index)];
        assert_eq!(rows.len(), recorded.len());
        for (row, sample) in rows.iter().zip(recorded) {
            assert_eq!(row[4].parse::<f64>().unwrap(), sample.time);
            for joint in 0..7 {
                assert_eq!(row[5 + joint].parse::<f64>().unwrap(), sample.joints[joint]);
                assert_eq!(
                    row[19 + joint].parse::<f64>().unwrap(),
                    sample.external_torque[joint]
                );
            }
            assert_eq!(row[28].parse::<f64>().unwrap(), sample.force[2]);
        }
    }

    // MCAP.
    let mcap_path = dir.path().join("campaign.mcap");
    export(&folder, "mcap", &mcap_path);
    let bytes = std::fs::read(&mcap_path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    for (topic, _) in TOPICS {
        assert!(topics.contains(&topic), "{topic} in {topics:?}");
    }
    // The metadata record: the campaign, its start and its configuration.
    let metadata = summary
        .metadata_indexes
        .iter()
        .map(|index| mcap::read::metadata(&bytes, index).unwrap())
        .find(|m| m.name == METADATA_NAME)
        .expect("a selfcal metadata record");
    let created = metadata.metadata["created"].clone();
    let start = selfcal::text::parse_utc_timestamp(&created)
        .unwrap()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    assert!(metadata.metadata["config"].contains("[process]"));
    assert_eq!(metadata.metadata["seed"], "5");
    assert_eq!(metadata.metadata["poses_per_sphere"], "4");
    let mut samples_out = Vec::new();
    let mut events = Vec::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        assert_eq!(message.channel.message_encoding, "protobuf");
        let schema = message
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "protobuf");
        match message.channel.topic.as_str() {
            "/samples" => {
                assert_eq!(schema.name, "selfcal.export.v1.Sample");
                let sample = messages::Sample::decode(&message.data[..]).unwrap();
                // The wall clock: the campaign's start plus the robot clock.
                let robot_ns = (sample.robot_time * 1e9).round() as u64;
                assert_eq!(message.log_time, start + robot_ns);
                samples_out.push(sample);
            }
            "/pose_events" => {
                events.push(messages::PoseEvent::decode(&message.data[..]).unwrap());
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(samples_out.len(), total_samples);
    assert_eq!(events.len(), finished.len());
    for (event, pose) in events.iter().zip(&finished) {
        let key = pose.row.planned.key;
        assert_eq!(event.sequence, pose.sequence);
        assert_eq!(event.sphere as usize, key.sphere + 1);
        assert_eq!(event.pose_index as usize, key.index);
        assert_eq!(event.status, pose.row.status.as_str());
        assert_eq!(event.target_rotation, pose.row.planned.rotation);
        match &pose.summary {
            Some(summary) => {
                assert_eq!(event.mean_q, summary.mean_joints);
                assert_eq!(event.std_q, summary.std_joints);
            }
            None => assert!(event.mean_q.is_empty() && !event.reason.is_empty()),
        }
    }
    // Every sample, pose by pose, in the store's order: the joints exact, the torques and the
    // wrench to f32.
    let mut out = samples_out.iter();
    let close = |a: &[f32], b: &[f64]| {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (f64::from(*x) - y).abs() <= 1e-6 * y.abs().max(1e-3))
    };
    for pose in finished.iter().filter(|p| p.summary.is_some()) {
        for sample in &samples[&pose.row.planned.key] {
            let written = out.next().unwrap();
            assert_eq!(written.pose_index as usize, pose.row.planned.key.index);
            assert_eq!(written.robot_time, sample.time);
            assert_eq!(written.q, sample.joints);
            assert!(close(&written.tau, &sample.torque));
            assert!(close(&written.tau_ext, &sample.external_torque));
            assert!(close(&written.force, &sample.force));
            assert!(close(&written.moment, &sample.moment));
        }
    }
    python_reads(&mcap_path, total_samples, finished.len());
}

/// The export read by a reader that shares no code with selfcal: the `mcap` Python package
/// with its protobuf decoder, from the schemas in the file (`scripts/read_mcap.py`). Without
/// the package (`python3 -m pip install -r scripts/requirements.txt`) this says so and passes,
/// unless `SELFCAL_REQUIRE_PYTHON_MCAP` is set, as CI sets it after installing the package
/// (`SELFCAL_PYTHON` names an interpreter other than `python3`).
fn python_reads(path: &Path, samples: usize, poses: usize) {
    let required = std::env::var_os("SELFCAL_REQUIRE_PYTHON_MCAP").is_some();
    let python = std::env::var("SELFCAL_PYTHON").unwrap_or_else(|_| "python3".into());
    let available = Command::new(&python)
        .args(["-c", "import mcap, mcap_protobuf"])
        .status()
        .is_ok_and(|s| s.success());
    if !available {
        assert!(
            !required,
            "SELFCAL_REQUIRE_PYTHON_MCAP is set and python3 cannot import mcap, mcap_protobuf"
        );
        println!("the Python mcap reader is not installed: not checked by it");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/read_mcap.py");
    let output = Command::new(&python)
        .arg(script)
        .arg(path)
        .arg("--all")
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["decoded"]["/samples"], samples as u64, "{report}");
    assert_eq!(report["decoded"]["/pose_events"], poses as u64, "{report}");
    assert_eq!(
        report["first"]["/samples"]["q"].as_array().unwrap().len(),
        7
    );
    assert!(
        report["metadata_keys"]["selfcal"]
            .as_array()
            .unwrap()
            .contains(&"config".into())
    );
}

#[test]
fn a_store_from_before_the_pose_log_is_numbered_in_pose_order() {
    use selfcal::control::Sample;
    use selfcal::store::{PlannedPose, PoseKey};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("campaign.sqlite");
    let key = |sphere, index| PoseKey { sphere, index };
    {
        let mut store = Store::open(&path).unwrap();
        store
            .begin_campaign(1, Some(2), None, "", "", &[[0.0; 3]; 3])
            .unwrap();
        let planned: Vec<PlannedPose> = [key(0, 7), key(0, 3), key(1, 5)]
            .into_iter()
            .map(|key| PlannedPose {
                key,
                rotation: [0.0; 3],
                arm_angle: 0.0,
            })
            .collect();
        store.plan(&planned).unwrap();
        let samples = vec![Sample::default(); 10];
        // Recorded out of pose order, as a campaign's serpentine does.
        store.record_pose(key(0, 7), 1, &samples).unwrap();
        store.skip_pose(key(1, 5), 1, "unreachable").unwrap();
    }
    // The file as an older selfcal wrote it: no pose log.
    rusqlite::Connection::open(&path)
        .unwrap()
        .execute_batch("DROP TABLE pose_log")
        .unwrap();
    let order = |store: &Store| -> Vec<(u64, PoseKey)> {
        store
            .finished_since(1, 100)
            .unwrap()
            .into_iter()
            .map(|p| (p.sequence, p.row.planned.key))
            .collect()
    };
    // Read-only: a view numbers them, the file stays as it was.
    let reader = Store::open_read_only(&path).unwrap();
    assert_eq!(order(&reader), vec![(1, key(0, 7)), (2, key(1, 5))]);
    drop(reader);
    // A writer backfills the log; what finishes next continues the numbers.
    let mut store = Store::open(&path).unwrap();
    assert_eq!(store.last_sequence().unwrap(), 2);
    store
        .record_pose(key(0, 3), 1, &vec![Sample::default(); 10])
        .unwrap();
    assert_eq!(
        order(&store),
        vec![(1, key(0, 7)), (2, key(1, 5)), (3, key(0, 3))]
    );
}

#[test]
fn a_store_names_its_sample_format_and_one_from_a_newer_build_is_refused() {
    use selfcal::control::Sample;
    use selfcal::store::{PlannedPose, PoseKey, record};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("campaign.sqlite");
    let key = PoseKey {
        sphere: 0,
        index: 0,
    };
    let sample = Sample {
        time: 2.5,
        joints: [0.5; 7],
        ..Sample::default()
    };
    let set_version = |path: &Path, version: i64| {
        rusqlite::Connection::open(path)
            .unwrap()
            .pragma_update(None, "user_version", version)
            .unwrap();
    };
    let user_version = |path: &Path| -> i64 {
        rusqlite::Connection::open(path)
            .unwrap()
            .query_row("PRAGMA user_version", [], |row| row.get(0))
            .unwrap()
    };
    // A new store is written in this build's format; a store from before the checksum
    // (format 1, or 0: before the version was written) goes on in its own.
    for (name, version_then, written) in [
        ("new.sqlite", None, record::SAMPLE_FORMAT),
        ("v1.sqlite", Some(1), record::UNCHECKED_FORMAT),
        ("v0.sqlite", Some(0), record::UNCHECKED_FORMAT),
    ] {
        let path = dir.path().join(name);
        {
            let mut store = Store::open(&path).unwrap();
            store
                .begin_campaign(1, Some(1), None, "", "", &[[0.0; 3]; 3])
                .unwrap();
            store
                .plan(&[PlannedPose {
                    key,
                    rotation: [0.0; 3],
                    arm_angle: 0.0,
                }])
                .unwrap();
        }
        if let Some(version) = version_then {
            set_version(&path, version);
        }
        Store::open(&path)
            .unwrap()
            .record_pose(key, 1, &[sample; 3])
            .unwrap();
        assert_eq!(user_version(&path), written, "{name}");
        let reader = Store::open_read_only(&path).unwrap();
        assert_eq!(
            reader.samples(key).unwrap().unwrap(),
            vec![sample; 3],
            "{name}"
        );
        reader.verify_samples().unwrap();
    }
    std::fs::copy(dir.path().join("new.sqlite"), &path).unwrap();
    let reader = Store::open_read_only(&path).unwrap();
    // Sequence numbers beyond SQLite's signed integers hold nothing (they used to wrap to
    // negative numbers and return every pose).
    assert_eq!(reader.finished_since(1, usize::MAX).unwrap().len(), 1);
    for from in [1u64 << 63, u64::MAX] {
        assert!(
            reader.finished_since(from, 10).unwrap().is_empty(),
            "{from}"
        );
    }
    drop(reader);
    // One from a newer build is refused by a reader and a writer alike, and left as it was.
    set_version(&path, record::SAMPLE_FORMAT + 1);
    for opened in [Store::open_read_only(&path), Store::open(&path)] {
        let message = opened
            .err()
            .expect("a newer format must be refused")
            .to_string();
        assert!(
            message.contains("campaign.sqlite") && message.contains("newer than this build"),
            "{message}"
        );
    }
    assert_eq!(user_version(&path), record::SAMPLE_FORMAT + 1);
}

#[test]
fn a_plans_recording_length_is_kept_and_a_store_from_before_it_reads_as_configured() {
    use selfcal::store::{CampaignPlan, PlannedPose, PoseKey};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("campaign.sqlite");
    let poses = [PlannedPose {
        key: PoseKey {
            sphere: 0,
            index: 0,
        },
        rotation: [0.0; 3],
        arm_angle: 0.0,
    }];
    {
        let mut store = Store::open(&path).unwrap();
        let plan = CampaignPlan {
            origin: "the plan file p.toml",
            record_hold_s: Some(0.25),
            poses: &poses,
        };
        store
            .begin_campaign(1, None, Some(plan), "", "", &[[0.0; 3]; 3])
            .unwrap();
    }
    let read_only = || {
        Store::open_read_only(&path)
            .unwrap()
            .campaign_plan()
            .unwrap()
            .unwrap()
    };
    let stored = read_only();
    assert_eq!(stored.origin, "the plan file p.toml");
    assert_eq!(stored.record_hold_s, Some(0.25));
    // The file as an older selfcal wrote it, read by a monitor: the plan, recorded as
    // configured.
    rusqlite::Connection::open(&path)
        .unwrap()
        .execute_batch("DROP TABLE campaign_plan_recording")
        .unwrap();
    let stored = read_only();
    assert_eq!(stored.origin, "the plan file p.toml");
    assert_eq!(stored.record_hold_s, None);
    // Opened to resume, it gains the table, empty.
    let store = Store::open(&path).unwrap();
    assert_eq!(store.campaign_plan().unwrap().unwrap().record_hold_s, None);
}
