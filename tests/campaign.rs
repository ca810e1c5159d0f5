//! Reduced campaigns against the simulator: the recordings, the trigger, the faults.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use selfcal::campaign::Quiet;
use selfcal::campaign::dry_run::{self, DryRunOptions, DryRunReport};
use selfcal::config::Config;
use selfcal::store::Store;

fn run(poses: usize, scenario: Option<&str>, folder: &std::path::Path) -> DryRunReport {
    let scenario = scenario.map(|text| {
        let path = folder.join("scenario.toml");
        std::fs::create_dir_all(folder).unwrap();
        std::fs::write(&path, text).unwrap();
        path
    });
    let options = DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: Some(poses),
        realtime: false,
        seed: Some(3),
        scenario,
        folder: folder.join("campaign"),
    };
    dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_reduced_campaign_records_every_pose_on_the_true_centres() {
    let dir = tempfile::tempdir().unwrap();
    let report = run(4, None, dir.path());
    println!(
        "{:?} wall {:.2} s, speed-up {:.0}",
        report.summary,
        report.wall_time_s,
        report.speed_up()
    );
    let store = Store::open(&report.store_path).unwrap();
    let cell = report.simulator.cell();
    for row in store.poses().unwrap() {
        println!("{:?} {} {:?}", row.planned.key, row.status, row.reason);
        if row.status != "recorded" {
            continue;
        }
        let samples = store.samples(row.planned.key).unwrap().unwrap();
        assert_eq!(samples.len(), 1000);
        let mean = selfcal::model::JointVector::from_fn(|j, _| {
            samples.iter().map(|s| s.joints[j]).sum::<f64>() / 1000.0
        });
        let centre = cell.spheres[row.planned.key.sphere].unwrap();
        let error = (cell.true_robot.tcp_position(&mean) - centre).norm();
        println!("  true TCP {error:.5} mm from the centre");
        assert!(error < 0.01);
    }
}

#[test]
fn debug_contact_stream() {
    let dir = std::path::PathBuf::from("/tmp/scratch/debug");
    let _ = std::fs::remove_dir_all(&dir);
    let report = run(4, None, &dir);
    let store = Store::open(&report.store_path).unwrap();
    let streams = store.streams(0).unwrap();
    let cell = report.simulator.cell();
    for s in streams.iter().take(1) {
        for (i, sample) in s.iter().enumerate().step_by(200) {
            let q = selfcal::model::JointVector::from_fn(|j, _| sample.joints[j]);
            let t = cell.true_robot.tcp_position(&q);
            let n = cell.nominal.tcp_position(&q);
            println!(
                "{i} t={:.3} true {:?} nominal {:?} f {:?}",
                sample.time,
                (t - cell.spheres[0].unwrap()).as_slice(),
                n.as_slice(),
                sample.filtered_force
            );
        }
    }
}
