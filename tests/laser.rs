//! The paper's other half in the simulator: the tracker's arcs give the base and tool frames
//! within their printed uncertainty of the truth, and the laser calibration from Table 3's
//! configurations validates far below the nominal model.

use std::path::Path;

use selfcal::calib::arcs::ArcFrames;
use selfcal::calib::laser::FrameErrors;
use selfcal::calib::pipeline::{SimulatedLaser, laser_in_simulator};
use selfcal::calib::validate::{ErrorStats, errors_with_correction, simulated_measurements};
use selfcal::config::Config;
use selfcal::sim::{Cell, Scenario};

mod common;

/// The tracker campaign and calibration in `scenario` with `seed`, written under `folder`.
fn laser(scenario: &Scenario, seed: u64, folder: &Path) -> SimulatedLaser {
    let config = Config::paper_default().unwrap();
    laser_in_simulator(&config, scenario, seed, folder).unwrap()
}

/// Per frame component (base x y z, base rotation x y z, tool x y z): error over sigma.
fn sigmas(errors: &FrameErrors, laser: &SimulatedLaser) -> [f64; 9] {
    let u = &laser.calibration.uncertainty;
    let pairs = [
        (errors.base_translation_mm, u.base_translation_mm),
        (errors.base_rotation_rad, u.base_rotation_rad),
        (errors.tool_mm, u.tool_mm),
    ];
    let mut out = [0.0; 9];
    for (k, (e, s)) in pairs.iter().enumerate() {
        for axis in 0..3 {
            out[3 * k + axis] = e[axis] / s[axis];
        }
    }
    out
}

/// The validation of the laser model against the dry-run's 125 tracker measurements.
fn validation(scenario: &Scenario, seed: u64, laser: &SimulatedLaser) -> (ErrorStats, ErrorStats) {
    let config = Config::paper_default().unwrap();
    let cell = Cell::new(&config, scenario, seed);
    let measurements = simulated_measurements(cell, scenario.clone(), 125, seed).unwrap();
    let calibration = &laser.calibration;
    let fitted = errors_with_correction(
        &calibration.model(),
        Some(&calibration.fit.correction),
        &measurements,
    );
    let nominal = errors_with_correction(&calibration.placement, None, &measurements);
    (ErrorStats::of(&fitted), ErrorStats::of(&nominal))
}

#[test]
#[ignore = "a diagnostic: prints the frames' errors in sigmas per error source and seed"]
fn frame_errors_by_error_source() {
    let root = tempfile::tempdir().unwrap();
    let sources: [(&str, &str); 6] = [
        ("ideal", ""),
        ("elasticity", "[elasticity]\nenabled = true\n"),
        ("transmission", "[transmission]\nenabled = true\n"),
        ("thermal", "[thermal]\nenabled = true\n"),
        ("tracker", "[tracker]\nmpe_mm = 0.049\n"),
        ("real cell", "ALL"),
    ];
    for (name, keys) in sources {
        let text = if keys == "ALL" {
            selfcal::sim::scenario::REAL_CELL_TOML.to_owned()
        } else {
            common::ideal_cell_with(keys)
        };
        let scenario = Scenario::parse(&text, Path::new("source.toml")).unwrap();
        for seed in 1..=3 {
            let l = laser(&scenario, seed, root.path());
            let s = sigmas(&l.frame_errors, &l);
            let e = &l.frame_errors;
            println!(
                "{name:12} seed {seed}: sigmas {:?}\n    base {:?} um tool {:?} um; circles rms {:?} um",
                s.map(|v| (v * 10.0).round() / 10.0),
                (e.base_translation_mm * 1e3).map(|v| v.round()).as_slice(),
                (e.tool_mm * 1e3).map(|v| v.round()).as_slice(),
                l.calibration
                    .frames
                    .circles
                    .iter()
                    .map(|(_, c)| (c.rms_mm * 1e3).round())
                    .collect::<Vec<_>>()
            );
        }
    }
}

/// The seeds the coverage is checked over.
const SEEDS: std::ops::RangeInclusive<u64> = 1..=16;

#[test]
fn the_frames_from_the_arcs_are_within_their_uncertainty_of_the_truth() {
    let root = tempfile::tempdir().unwrap();
    let scenario = Scenario::default();
    let mut all = Vec::new();
    for seed in SEEDS {
        let l = laser(&scenario, seed, root.path());
        let s = sigmas(&l.frame_errors, &l);
        // The deviations are of micrometres: a frame off by a tracker's whole error is not
        // covered by them.
        let u = &l.calibration.uncertainty;
        assert!(
            u.base_translation_mm.max() < 0.03 && u.tool_mm.max() < 0.06,
            "{u:?}"
        );
        assert!(u.base_rotation_rad.max() < 1e-4, "{u:?}");
        all.extend(s);
    }
    let within = all.iter().filter(|s| s.abs() <= 2.0).count();
    let worst = all.iter().fold(0.0f64, |w, s| w.max(s.abs()));
    println!(
        "{within} of {} within 2 sigma, worst {worst:.2} sigma",
        all.len()
    );
    assert!(
        within as f64 >= 0.9 * all.len() as f64,
        "{within} of {}",
        all.len()
    );
    assert!(worst < 4.0, "{worst}");
}

#[test]
fn the_laser_calibration_validates_far_below_the_nominal_model() {
    let root = tempfile::tempdir().unwrap();
    let scenario = Scenario::default();
    for seed in 1..=3 {
        let l = laser(&scenario, seed, root.path());
        let (fitted, nominal) = validation(&scenario, seed, &l);
        println!("seed {seed}: laser {fitted:?}, nominal {nominal:?}");
        assert!(nominal.mean > 0.8, "{nominal:?}");
        assert!(
            fitted.mean < 0.15 * nominal.mean,
            "{fitted:?} against {nominal:?}"
        );
        assert!(fitted.max < 0.4, "{fitted:?}");
        let fit = &l.calibration.fit;
        assert!(fit.converged && fit.rms_mm < 0.15, "{fit:?}");
        // The paper's parameters alone explain less: the compliances are worth fitting.
        assert!(l.calibration.paper_fit.rms_mm > fit.rms_mm);
    }
}

#[test]
fn arcs_that_break_the_procedure_are_refused_naming_the_joint() {
    let root = tempfile::tempdir().unwrap();
    let l = laser(&Scenario::default(), 1, root.path());
    let mut arcs = l.measurements.arcs.clone();
    // Joint 1 drifting during the first joint-2 arc.
    let arc = arcs.iter_mut().find(|a| a.joint == 1).unwrap();
    for (k, m) in arc.measurements.iter_mut().enumerate() {
        m.joints[0] += 1e-4 * k as f64;
    }
    let error = ArcFrames::measure(&arcs).unwrap_err().to_string();
    assert!(
        error.contains("joint 1 moved during joint 2's arc"),
        "{error}"
    );
    let mut arcs = l.measurements.arcs.clone();
    arcs.retain(|a| a.joint != 6);
    let error = ArcFrames::measure(&arcs).unwrap_err().to_string();
    assert!(
        error.contains("one arc of joint 7; the campaign has 0"),
        "{error}"
    );
    let mut arcs = l.measurements.arcs.clone();
    arcs[0].measurements.truncate(5);
    let error = ArcFrames::measure(&arcs).unwrap_err().to_string();
    assert!(
        error.contains("joint 1's arc: an arc has 5 points"),
        "{error}"
    );
}

/// `dry-run --tracker` in-process: the tracker campaign through the simulated robot into
/// `folder`, in the cell of `scenario_text` (the real cell when `None`).
fn tracker_campaign(
    folder: &Path,
    scenario_text: Option<&str>,
    seed: u64,
    over_grpc: bool,
) -> selfcal::run::dry_run::TrackerDryRunReport {
    tracker_campaign_of(folder, scenario_text, seed, over_grpc, None)
}

/// [`tracker_campaign`] with a plan file.
fn tracker_campaign_of(
    folder: &Path,
    scenario_text: Option<&str>,
    seed: u64,
    over_grpc: bool,
    plan: Option<std::path::PathBuf>,
) -> selfcal::run::dry_run::TrackerDryRunReport {
    let scenario = scenario_text.map(|text| {
        let path = folder.with_extension("toml");
        std::fs::write(&path, text).unwrap();
        path
    });
    let options = selfcal::run::dry_run::DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: None,
        plan: None,
        realtime: false,
        seed: Some(seed),
        scenario,
        folder: folder.to_owned(),
        opening: selfcal::run::Opening::New,
        robot: selfcal::run::dry_run::RobotSide::InProcess,
    };
    selfcal::run::dry_run::run_tracker(
        &options,
        &selfcal::run::dry_run::TrackerOptions { over_grpc, plan },
        &mut selfcal::campaign::Quiet,
        std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
    )
    .unwrap()
}

#[test]
fn the_tracker_campaign_through_the_robot_calibrates_from_its_store() {
    let root = tempfile::tempdir().unwrap();
    // Over the tracker service: the campaign measures through the network client.
    let report = tracker_campaign(&root.path().join("tracker"), None, 3, true);
    let s = &report.summary;
    assert_eq!((s.planned, s.recorded, s.skipped), (587, 587, 0), "{s:?}");
    let config = Config::paper_default().unwrap();
    let (calibration, errors, measured) =
        selfcal::run::dry_run::laser_from_tracker_store(&report, &config).unwrap();
    assert_eq!(measured.arcs.len(), 7);
    assert_eq!(measured.calibration.len(), 284);
    let worst = errors.worst_sigmas(&calibration.uncertainty);
    assert!(
        worst < 4.0,
        "{errors:?} against {:?}",
        calibration.uncertainty
    );
    let cell = Cell::new(&config, &report.scenario, 3);
    let validation = simulated_measurements(cell, report.scenario.clone(), 125, 3).unwrap();
    let laser = ErrorStats::of(&errors_with_correction(
        &calibration.model(),
        Some(&calibration.fit.correction),
        &validation,
    ));
    let nominal = ErrorStats::of(&errors_with_correction(
        &calibration.placement,
        None,
        &validation,
    ));
    assert!(
        laser.mean < 0.15 * nominal.mean,
        "{laser:?} against {nominal:?}"
    );
    // Its model file loads as a cell's calibrated model and is the calibration, frames and all.
    let path = root.path().join("calibrated.laser.toml");
    selfcal::calib::model_file::write_laser(&path, &calibration).unwrap();
    let loaded = selfcal::config::CalibratedModel::load(&path).unwrap();
    let model = calibration.model();
    let mut placed = model.with_chain(loaded.chain.clone());
    placed.tool = loaded.tool.unwrap();
    placed.base = loaded.base.unwrap();
    for q in measured.calibration.iter().map(|m| m.joints).take(20) {
        let (a, b) = (
            model.tcp(&q).translation.vector,
            placed.tcp(&q).translation.vector,
        );
        assert!((a - b).norm() < 1e-6, "{a} against {b}");
    }
    let correction = loaded.correction.unwrap();
    assert_eq!(correction.compliance, calibration.fit.correction.compliance);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("[report.frames]") && text.contains("from the tracker's arcs"));
}

#[test]
fn a_tracker_that_cannot_measure_leaves_every_point_skipped_with_its_reason() {
    let root = tempfile::tempdir().unwrap();
    let text = selfcal::sim::scenario::REAL_CELL_TOML.replace(
        "position_mm = [2500.0, -1500.0, 0.0]",
        "position_mm = [40000.0, 0.0, 0.0]",
    );
    assert_ne!(text, selfcal::sim::scenario::REAL_CELL_TOML);
    let folder = root.path().join("far");
    let report = tracker_campaign(&folder, Some(&text), 3, false);
    assert_eq!(report.summary.recorded, 0);
    assert_eq!(report.summary.skipped, 587);
    let store = selfcal::store::Store::open_read_only(&report.store_path).unwrap();
    let rows = store.tracker_rows().unwrap();
    assert!(
        rows.iter().all(|r| r.reason.as_deref().is_some_and(
            |reason| reason.contains("m from the tracker, outside its range of 0.2 to 35 m")
        ))
    );
    let error =
        selfcal::run::dry_run::laser_from_tracker_store(&report, &Config::paper_default().unwrap())
            .unwrap_err()
            .to_string();
    assert!(
        error.contains("one arc of joint 1; the campaign has 0"),
        "{error}"
    );
}

#[test]
fn a_plan_file_runs_exactly_its_configurations_and_refuses_the_unreachable_first() {
    let root = tempfile::tempdir().unwrap();
    let path = root.path().join("plan.toml");
    let q: [[f64; 7]; 5] = [
        [10.0, 30.0, 0.0, -60.0, 0.0, 45.0, 0.0],
        [-20.0, 45.0, 10.0, -80.0, 5.0, 30.0, 20.0],
        [35.0, 20.0, -15.0, -100.0, 0.0, 60.0, -40.0],
        // Joint 4 beyond 120 deg less the margin: refused before the robot moves.
        [0.0, 30.0, 0.0, -119.8, 0.0, 45.0, 0.0],
        [60.0, 50.0, 5.0, -45.0, -10.0, 70.0, 90.0],
    ];
    let rows: Vec<String> = q.iter().map(|q| format!("{q:?}")).collect();
    std::fs::write(&path, format!("[[group]]\nq_deg = [{}]\n", rows.join(", "))).unwrap();
    let report = tracker_campaign_of(&root.path().join("planned"), None, 2, false, Some(path));
    assert_eq!(report.summary.planned, 5);
    assert_eq!(report.summary.recorded, 4, "{:?}", report.summary);
    let store = selfcal::store::Store::open_read_only(&report.store_path).unwrap();
    let stored = store.tracker_rows().unwrap();
    assert_eq!(
        stored.len(),
        q.len(),
        "exactly the submitted configurations"
    );
    for (row, q) in stored.iter().zip(&q) {
        for (planned, q) in row.planned.iter().zip(q) {
            assert!((planned - q.to_radians()).abs() < 1e-12, "{row:?}");
        }
    }
    let refused = &stored[3];
    assert_eq!(refused.status, selfcal::store::PoseStatus::Skipped);
    assert_eq!(refused.attempts, 0, "never tried");
    let reason = refused.reason.as_deref().unwrap();
    assert!(
        reason.contains("refused before the robot moved: joint 4 at -119.80 deg"),
        "{reason}"
    );
    // Refused first: it took the first number, before any measurement.
    assert_eq!(refused.sequence, Some(1));
    for row in stored.iter().filter(|r| r.key.point != 3) {
        let measured = row.measured.unwrap();
        for j in 0..7 {
            // The robot's mean joints are the planned ones, to its settling and noise.
            assert!(
                (measured.joints[j] - row.planned[j]).abs() < 1e-3,
                "{row:?}"
            );
        }
    }
}
