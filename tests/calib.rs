//! Calibration: Algorithm 1, the relative-distance fit on recorded campaigns, validation, and
//! the errors bad input gets.

use selfcal::calib::identify::{
    flange_model, halton_configurations, paper_candidates, redundant_parameters,
    uniform_configurations,
};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};

use selfcal::calib::fit::{FitOptions, Loss, Solver, fit};
use selfcal::calib::pipeline::{
    self, CALIBRATED_OWN, CALIBRATED_SHARED, MethodSpec, NOMINAL, OURS, OURS_OWN, TRUE_MODEL,
    calibrate_store,
};
use selfcal::calib::validate::{ErrorStats, errors, read_measurements};
use selfcal::calib::{CalibError, PoseSet, RecordedPose};
use selfcal::campaign::Quiet;
use selfcal::config::{CalibratedModel, Config};
use selfcal::model::jacobian::{COMPLIANCE_COLUMN, MDH_PARAMETERS, TOOL_COLUMN, parameter_name};
use selfcal::model::{IIWA7_PAPER_TABLE6, MdhRow, RobotModel};
use selfcal::run::dry_run::{self, DryRunOptions};
use selfcal::sim::Scenario;
use selfcal::store::{PoseKey, Store};

#[test]
fn algorithm_1_finds_the_papers_redundant_parameters() {
    let model = flange_model(&RobotModel::iiwa7_nominal());
    let configurations = halton_configurations(&model, 29);
    let result = redundant_parameters(&model, &configurations, &paper_candidates()).unwrap();
    let mut names = result.redundant_names();
    names.sort();
    assert_eq!(result.rank, 21);
    assert_eq!(result.identifiable.len(), 21);
    assert_eq!(names, ["a6", "d6", "theta7"]);
    assert!(result.condition.is_finite());
    println!(
        "Algorithm 1 on 29 Halton configurations: rank {}, condition {:.4e}, removed {:?}",
        result.rank,
        result.condition,
        result.redundant_names()
    );
}

/// On random draws the answer is structural up to the two exactly parallel pairs.
#[test]
fn algorithm_1_on_random_draws_removes_theta7_and_one_of_each_parallel_pair() {
    let model = flange_model(&RobotModel::iiwa7_nominal());
    let mut paper_choice = 0;
    for seed in 0..20 {
        let configurations = uniform_configurations(&model, 29, seed);
        let result = redundant_parameters(&model, &configurations, &paper_candidates()).unwrap();
        let names = result.redundant_names();
        assert_eq!(result.rank, 21, "seed {seed}");
        assert!(
            names.contains(&"theta7".to_owned()),
            "seed {seed}: {names:?}"
        );
        let one_of = |a: &str, b: &str| names.iter().filter(|n| *n == a || *n == b).count() == 1;
        assert!(
            one_of("alpha6", "d6") && one_of("theta6", "a6"),
            "seed {seed}: {names:?}"
        );
        paper_choice += usize::from(names.contains(&"d6".into()) && names.contains(&"a6".into()));
    }
    println!("{paper_choice} of 20 random draws remove exactly the paper's d6, a6, theta7");
}

/// A campaign in the paper's cell (seed 11), `poses` per sphere or the whole grid, in a folder
/// that lives as long as the test binary.
fn campaign(poses: Option<usize>, scenario: Option<&str>, name: &str) -> PathBuf {
    static ROOT: OnceLock<tempfile::TempDir> = OnceLock::new();
    let root = ROOT.get_or_init(|| tempfile::tempdir().expect("a temporary folder"));
    let folder = root.path().join(name);
    std::fs::create_dir_all(&folder).unwrap();
    let scenario = scenario.map(|text| {
        let path = folder.join("scenario.toml");
        std::fs::write(&path, text).unwrap();
        path
    });
    let options = DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: poses,
        plan: None,
        realtime: false,
        seed: Some(11),
        scenario,
        folder: folder.join("campaign"),
        opening: selfcal::run::Opening::New,
        robot: dry_run::RobotSide::InProcess,
    };
    let report = dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!report.summary.aborted);
    options.folder
}

/// The paper's full campaign (3 x 625 poses) in the ideal cell (the geometry and the sensor
/// noise only: the noise floor's cell), run once for the tests that need it.
fn full_campaign() -> &'static Path {
    static FOLDER: OnceLock<PathBuf> = OnceLock::new();
    FOLDER.get_or_init(|| campaign(None, Some(selfcal::sim::scenario::IDEAL_CELL_TOML), "full"))
}

#[test]
fn a_full_dry_run_in_the_ideal_cell_recovers_table_6_and_validates_at_the_noise_floor() {
    let folder = full_campaign();
    let calibration = calibrate_store(folder, None, &MethodSpec::Ours, None).unwrap();
    let fit = &calibration.fit;
    assert!(fit.poses > 1800, "{} poses", fit.poses);
    assert!(fit.outliers.is_empty(), "{:?}", fit.outliers);
    assert!(fit.converged, "{}", fit.termination);
    // Table 6 and the configured tool are the ideal cell's hidden truth, and its joints are
    // rigid: every fitted parameter within three of its reported standard deviations, and
    // most within one (the deviations are honest, not inflated).
    let truth = IIWA7_PAPER_TABLE6.map(MdhRow::to_array);
    let configured_tool = Config::paper_default().unwrap().tool.translation;
    let mut within_one = 0;
    let std_devs = fit
        .std_devs
        .as_ref()
        .expect("a converged fit has deviations");
    for ((&column, &value), &std) in fit.columns.iter().zip(&fit.values).zip(std_devs) {
        let expected = if column < MDH_PARAMETERS {
            truth[column / 4][column % 4]
        } else if column >= COMPLIANCE_COLUMN {
            0.0
        } else {
            configured_tool[column - TOOL_COLUMN]
        };
        let sigmas = (value - expected).abs() / std;
        println!(
            "{:<8} fitted {value:>14.9} true {expected:>14.9} std {std:.2e} ({sigmas:.2} sigma)",
            parameter_name(column)
        );
        assert!(
            sigmas <= 3.0,
            "{}: {sigmas:.2} sigma",
            parameter_name(column)
        );
        within_one += usize::from(sigmas <= 1.0);
    }
    assert!(
        within_one * 2 >= fit.columns.len(),
        "{within_one} within one sigma"
    );
    // The sweep's conditioning (2e4 for the kinematic unknowns); a compliance column, in
    // rad/Nm, scales it up by its units alone.
    assert!(
        (1e3..1e6).contains(&fit.condition),
        "condition number {:.3e}",
        fit.condition
    );

    let scenario = Scenario::ideal();
    let (validation, plots) =
        pipeline::validate_in_simulator(&calibration, None, &scenario, 11, 125).unwrap();
    println!("{}", validation.table);
    let table = &validation.table;
    let stats = |name: &str| *table.get(name).unwrap_or_else(|| panic!("row {name}"));
    let truth = stats(TRUE_MODEL);
    for name in [OURS, OURS_OWN] {
        let calibrated = stats(name);
        assert!(
            calibrated.mean <= 1.5 * truth.mean,
            "{name}: {calibrated:?} vs {truth:?}"
        );
        assert!(
            calibrated.max <= 1.5 * truth.max,
            "{name}: {calibrated:?} vs {truth:?}"
        );
    }
    let nominal = stats(NOMINAL);
    assert!(nominal.mean > 10.0 * truth.mean, "{nominal:?}");
    assert_eq!(nominal.count, 125);
    // Figure 11; Figure 12 needs the paper's method beside ours.
    assert_eq!(plots.len(), 1);
    for plot in calibration.plots.iter().chain(&plots) {
        let svg = std::fs::read_to_string(plot).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("</svg>"),
            "{}",
            plot.display()
        );
    }
    // The model file loads as a cell's calibrated model and predicts what the fit does.
    let loaded = CalibratedModel::load(&calibration.model_path).unwrap();
    assert_eq!(loaded.chain, fit.chain);
    let placed = loaded.base.unwrap();
    let registered = calibration.registration.base_pose;
    assert!((placed.translation.vector - registered.translation.vector).norm() < 1e-9);
}

#[test]
fn nelder_mead_and_levenberg_marquardt_on_the_same_300_poses() {
    let folder = full_campaign();
    let store = Store::open_read_only(&folder.join(selfcal::store::STORE_FILE)).unwrap();
    let config = Config::paper_default().unwrap();
    let set = PoseSet::from_store(&store, config.cell.sphere_centres)
        .unwrap()
        .sample(100);
    assert_eq!(set.per_sphere(), [100, 100, 100]);
    // Measurements the fits never saw: the simulated tracker's, over the workspace.
    let scenario = Scenario::ideal();
    let cell = selfcal::sim::Cell::new(&config, &scenario, 11);
    let measurements =
        selfcal::calib::validate::simulated_measurements(cell, scenario, 125, 11).unwrap();
    let nominal = config.nominal_model();
    let mut results = Vec::new();
    // The paper's setup: Table 2's 21 parameters, Eq. 11 as it is (squared), from nominal.
    for solver in [Solver::NelderMead, Solver::LevenbergMarquardt] {
        let options = FitOptions {
            solver,
            loss: Loss::Squared,
            ..FitOptions::default()
        };
        let fit = fit(&nominal, &set, &options).unwrap();
        let validation = ErrorStats::of(&errors(&fit.model(&nominal), &measurements));
        println!(
            "{:<20} {:>8.3} s  fitness {:.4e} mm^2 (from {:.4e})  {} evaluations  validation mean {:.4} max {:.4} mm  ({})",
            solver.name(),
            fit.wall_time_s,
            fit.fitness,
            fit.initial_fitness,
            fit.evaluations,
            validation.mean,
            validation.max,
            fit.termination
        );
        assert!(fit.converged, "{}: {}", solver.name(), fit.termination);
        assert!(fit.std_devs.is_some());
        results.push((fit, validation));
    }
    let (nelder_mead, levenberg_marquardt) = (&results[0], &results[1]);
    // A converged Nelder-Mead reaches Levenberg-Marquardt's minimum.
    assert!(
        nelder_mead.0.fitness <= 1.01 * levenberg_marquardt.0.fitness,
        "{} against {}",
        nelder_mead.0.fitness,
        levenberg_marquardt.0.fitness
    );
    assert!(
        levenberg_marquardt.1.mean <= nelder_mead.1.mean * 1.01,
        "the default solver validates no worse than the paper's"
    );
    // One that runs out of its budget says so and reports no deviations.
    let starved = fit(
        &nominal,
        &set,
        &FitOptions {
            solver: Solver::NelderMead,
            loss: Loss::Squared,
            nelder_mead_evaluations: Some(2000),
            ..FitOptions::default()
        },
    )
    .unwrap();
    assert!(!starved.converged);
    assert!(starved.std_devs.is_none());
    assert!(
        starved.termination.contains("not converged"),
        "{}",
        starved.termination
    );
}

#[test]
fn bad_input_gets_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::paper_default().unwrap();

    // An empty store: no campaign at all.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    drop(Store::open(&empty.join(selfcal::store::STORE_FILE)).unwrap());
    let error = calibrate_store(&empty, None, &MethodSpec::Ours, None).unwrap_err();
    assert!(error.to_string().contains("holds no campaign"), "{error}");
    let error = calibrate_store(&empty, Some(config.clone()), &MethodSpec::Ours, None).unwrap_err();
    assert!(error.to_string().contains("no recorded poses"), "{error}");
    // Not a store at all.
    let error =
        calibrate_store(&dir.path().join("missing"), None, &MethodSpec::Ours, None).unwrap_err();
    assert!(
        error.to_string().contains("is not a campaign store"),
        "{error}"
    );

    // A degenerate pose set: every pose of a sphere the same configuration.
    let poses = (0..3)
        .flat_map(|sphere| {
            let q = selfcal::model::JointVector::from([
                0.3 * sphere as f64,
                0.5,
                0.0,
                -1.2 + 0.2 * sphere as f64,
                0.0,
                0.9,
                0.0,
            ]);
            (0..10).map(move |index| RecordedPose {
                key: PoseKey { sphere, index },
                joints: q,
                torque: selfcal::model::JointVector::zeros(),
            })
        })
        .collect();
    let set = PoseSet {
        poses,
        spheres: config.cell.sphere_centres,
    };
    let error = fit(&config.nominal_model(), &set, &FitOptions::default()).unwrap_err();
    assert!(matches!(error, CalibError::Degenerate(_)), "{error}");
    assert!(error.to_string().contains("cannot tell apart"), "{error}");

    // Measurements: NaN, a missing column, text, an empty file.
    let header = "q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,q7_rad,x_mm,y_mm,z_mm";
    for (body, expected) in [
        (
            format!("{header}\n0,0,0,0,0,0,0,1,2,NaN\n"),
            "line 2: `z_mm` is NaN",
        ),
        (
            "q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,x_mm,y_mm,z_mm\n0,0,0,0,0,0,1,2,3\n"
                .to_owned(),
            "missing column `q7_rad`",
        ),
        (
            format!("{header}\n0,0,zero,0,0,0,0,1,2,3\n"),
            "`q3_rad` is `zero`, not a number",
        ),
        (format!("{header}\n"), "no measurements"),
        (format!("{header}\n0,0,0\n"), "2"),
    ] {
        let path = dir.path().join("m.csv");
        std::fs::write(&path, body).unwrap();
        let error = read_measurements(&path).unwrap_err();
        assert!(matches!(error, CalibError::Measurements { .. }), "{error}");
        assert!(
            error.to_string().contains(expected),
            "{error} (expected {expected})"
        );
    }

    // A model file with six rows.
    let path = dir.path().join("short.toml");
    std::fs::write(
        &path,
        "mdh = [\n  [0.0, 0.0, 0.0, 340.0],\n  [-1.5707963267948966, 0.0, 0.0, 0.0],\n  [1.5707963267948966, 0.0, 0.0, 400.0],\n  [1.5707963267948966, 0.0, 0.0, 0.0],\n  [-1.5707963267948966, 0.0, 0.0, 400.0],\n  [-1.5707963267948966, 0.0, 0.0, 0.0],\n]\n",
    )
    .unwrap();
    let error = CalibratedModel::load(&path).unwrap_err().to_string();
    assert!(
        error.contains("short.toml:1:") && error.contains("mdh"),
        "{error}"
    );

    // A model file's joint corrections load as written; a gear error no gear has is refused
    // at its line.
    let rows = "mdh = [\n  [0.0, 0.0, 0.0, 340.0],\n  [-1.5707963267948966, 0.0, 0.0, 0.0],\n  [1.5707963267948966, 0.0, 0.0, 400.0],\n  [1.5707963267948966, 0.0, 0.0, 0.0],\n  [-1.5707963267948966, 0.0, 0.0, 400.0],\n  [-1.5707963267948966, 0.0, 0.0, 0.0],\n  [1.5707963267948966, 0.0, 0.0, 126.0],\n]\n";
    let path = dir.path().join("gears.toml");
    std::fs::write(
        &path,
        format!("{rows}gear_sine_rad = [1e-5, 0.0, 0.0, 0.0, 0.0, 0.0, -2e-5]\ngear_cosine_rad = [0.0, 3e-5, 0.0, 0.0, 0.0, 0.0, 0.0]\n"),
    )
    .unwrap();
    let correction = CalibratedModel::load(&path).unwrap().correction.unwrap();
    assert_eq!(correction.gear_sine[6], -2e-5);
    assert_eq!(correction.gear_cosine[1], 3e-5);
    assert!(correction.compliance.iter().all(|&c| c == 0.0));
    std::fs::write(
        &path,
        format!("{rows}gear_cosine_rad = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]\n"),
    )
    .unwrap();
    let error = CalibratedModel::load(&path).unwrap_err().to_string();
    assert!(
        error.contains("gears.toml:10:") && error.contains("no harmonic drive"),
        "{error}"
    );
    // The estimated wave-generator errors and soft zones load with their cycles and knees,
    // and are refused without them.
    std::fs::write(
        &path,
        format!(
            "{rows}wave_cycles = [200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 240.0]
wave_sine_rad = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4e-5]
wave_cosine_rad = [1e-5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
soft_zone_knee_nm = [14.0, 14.0, 7.0, 7.0, 7.0, 2.0, 2.0]
soft_zone_compliance_rad_per_nm = [0.0, 5e-6, 0.0, 0.0, 0.0, 0.0, 0.0]
"
        ),
    )
    .unwrap();
    let correction = CalibratedModel::load(&path).unwrap().correction.unwrap();
    assert_eq!(correction.wave_cycles[6], 240.0);
    assert_eq!(correction.wave_sine[6], 4e-5);
    assert_eq!(correction.wave_cosine[0], 1e-5);
    assert_eq!(correction.soft_zone_knee_nm[1], 14.0);
    assert_eq!(correction.soft_zone_compliance[1], 5e-6);
    for (body, says) in [
        (
            "wave_sine_rad = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4e-5]\n",
            "needs its wave_cycles",
        ),
        (
            "soft_zone_compliance_rad_per_nm = [0.0, 5e-6, 0.0, 0.0, 0.0, 0.0, 0.0]\n",
            "needs its soft_zone_knee_nm",
        ),
        (
            "wave_cycles = [200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 1e6]\n",
            "no harmonic drive",
        ),
    ] {
        std::fs::write(&path, format!("{rows}{body}")).unwrap();
        let error = CalibratedModel::load(&path).unwrap_err().to_string();
        assert!(
            error.contains("gears.toml:10:") && error.contains(says),
            "{error}"
        );
    }
}

#[test]
fn a_missing_sphere_and_a_displaced_one_are_refused() {
    let missing = campaign(
        Some(12),
        Some("[[fault]]\nkind = \"sphere_missing\"\nsphere = 2\n"),
        "missing",
    );
    let error = calibrate_store(&missing, None, &MethodSpec::Ours, None).unwrap_err();
    assert!(
        error.to_string().contains("sphere 2 has 0 recorded poses"),
        "{error}"
    );

    let displaced = campaign(
        Some(40),
        Some("[[fault]]\nkind = \"sphere_displaced\"\nsphere = 3\noffset_mm = [3.0, -2.0, 0.0]\n"),
        "displaced",
    );
    let error = calibrate_store(&displaced, None, &MethodSpec::Ours, None).unwrap_err();
    let CalibError::Implausible { problems, rejected } = &error else {
        panic!("{error}");
    };
    assert!(
        problems.iter().any(|p| p.contains("um off Table 1")),
        "{problems:?}"
    );
    assert!(Path::new(rejected).is_file());
    assert!(!displaced.join(pipeline::MODEL_FILE).exists());
}

/// Runs the binary; its stdout, after checking that it succeeded.
fn selfcal_ok(args: &[&std::ffi::OsStr]) -> String {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "{args:?}: {stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

#[test]
fn a_reduced_campaign_calibrates_from_the_command_line() {
    let folder = campaign(
        Some(60),
        Some(selfcal::sim::scenario::IDEAL_CELL_TOML),
        "cli",
    );
    let stdout = selfcal_ok(&[
        "calibrate".as_ref(),
        "--store".as_ref(),
        folder.as_os_str(),
        "--solver".as_ref(),
        "both".as_ref(),
    ]);
    assert!(
        stdout.contains("calibration: ours (Levenberg-Marquardt"),
        "{stdout}"
    );
    assert!(
        stdout.contains("calibration: ours (Nelder-Mead"),
        "{stdout}"
    );
    assert!(stdout.contains("d7 "), "{stdout}");
    assert!(stdout.contains("held out"), "{stdout}");
    // Every number with its unit, every stop in words (no Rust debug text).
    assert!(stdout.contains("parameter              value  unit     std dev"));
    assert!(
        stdout.contains(" rad ") && stdout.contains(" mm "),
        "{stdout}"
    );
    for debug in [
        "Converged {",
        "ftol:",
        "Some(",
        "NotReached",
        "LostPatience",
    ] {
        assert!(!stdout.contains(debug), "{debug} in {stdout}");
    }
    let model = folder.join(pipeline::MODEL_FILE);
    assert!(model.is_file());
    // One model file per solver, and the cell's is the first's (Levenberg-Marquardt's).
    let lm = folder.join("calibrated.ours.levenberg-marquardt.toml");
    let nm = folder.join("calibrated.ours.nelder-mead.toml");
    assert!(lm.is_file() && nm.is_file());
    assert_eq!(
        std::fs::read_to_string(&lm).unwrap(),
        std::fs::read_to_string(&model).unwrap()
    );
    assert_ne!(
        std::fs::read_to_string(&nm).unwrap(),
        std::fs::read_to_string(&model).unwrap()
    );
    // Measurements from the simulated tracker, then `selfcal validate` on them.
    let config = Config::paper_default().unwrap();
    let scenario = Scenario::default();
    let cell = selfcal::sim::Cell::new(&config, &scenario, 11);
    let measurements =
        selfcal::calib::validate::simulated_measurements(cell, scenario, 30, 4).unwrap();
    let csv = folder.join("tracker.csv");
    selfcal::calib::validate::write_measurements(&csv, &measurements).unwrap();
    let stdout = selfcal_ok(&[
        "validate".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--measurements".as_ref(),
        csv.as_os_str(),
    ]);
    for row in [
        NOMINAL,
        CALIBRATED_SHARED,
        CALIBRATED_OWN,
        "paper:",
        "laser (paper)",
    ] {
        assert!(stdout.contains(row), "{row}: {stdout}");
    }
    let stdout = selfcal_ok(&["identify".as_ref(), "--store".as_ref(), folder.as_os_str()]);
    assert!(stdout.contains("redundant: d6, a6, theta7"), "{stdout}");
    // With the configured tool nothing is redundant: said, not left empty.
    assert!(
        stdout.contains("the configured tool: rank 24 of 24"),
        "{stdout}"
    );
    assert!(stdout.contains("redundant: none"), "{stdout}");
    assert!(!stdout.contains("redundant: \n"), "{stdout}");
    assert!(stdout.contains("observability indices: O1"), "{stdout}");
}
