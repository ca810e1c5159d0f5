//! The simulated real cell against the paper: the full campaign in the default cell (every
//! error a real cell has beyond its geometry) reproduces Table 5's nominal and sphere rows, and
//! the ablation of each error source (an ignored test that prints docs/CELL_ERRORS.md's
//! table).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use selfcal::calib::pipeline::{
    self, Candidate, LASER, LASER_PAPER, MethodSpec, NOMINAL, OURS, PAPER_METHOD, TRUE_MODEL,
    calibrate_store, laser_in_simulator, validate_in_arc_frames,
};
use selfcal::calib::validate::{ErrorStats, PAPER_TABLE5, read_measurements};
use selfcal::campaign::Quiet;
use selfcal::config::{CalibratedModel, Config};
use selfcal::model::MdhRow;
use selfcal::model::jacobian::{
    COMPLIANCE_COLUMN, MDH_PARAMETERS, TOOL_COLUMN, mdh_column, parameter_name,
};
use selfcal::run::dry_run::{self, DryRunOptions};
use selfcal::sim::Scenario;

mod common;

/// What one full campaign in a cell gave.
struct Outcome {
    nominal: ErrorStats,
    /// The paper's method: Table 2's 21 parameters by Nelder-Mead on 100 poses a sphere.
    paper: ErrorStats,
    ours: ErrorStats,
    floor: ErrorStats,
    /// The paper's method's fit residual and whether its Nelder-Mead converged.
    rms_um: f64,
    paper_converged: bool,
    /// Ours' fitted values and deviations against the truth: (name, value, truth, sigma).
    ours_parameters: Vec<(String, f64, f64, f64)>,
    /// In the frames from the tracker's arcs: the laser calibration (ours, and the paper's
    /// parameters alone) and ours from the spheres.
    laser: ErrorStats,
    laser_paper: ErrorStats,
    sphere_in_arc_frames: ErrorStats,
}

impl Outcome {
    /// The table cells: nominal, the paper's method and ours (mean, max), the floor's mean.
    fn cells(&self) -> String {
        format!(
            "{:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3}",
            self.nominal.mean,
            self.nominal.max,
            self.paper.mean,
            self.paper.max,
            self.ours.mean,
            self.ours.max,
            self.floor.mean
        )
    }
}

/// The dry-run of `plan` (the full grid when `None`) into `folder`, to its end.
fn dry_run_into(
    folder: &Path,
    seed: u64,
    scenario: Option<std::path::PathBuf>,
    plan: Option<&selfcal::campaign::plan_file::SweepPlan>,
) -> dry_run::DryRunReport {
    let options = DryRunOptions {
        config: Config::paper_default().unwrap(),
        poses_per_sphere: None,
        plan: plan.cloned(),
        realtime: false,
        seed: Some(seed),
        scenario,
        folder: folder.to_owned(),
        opening: selfcal::run::Opening::New,
        robot: dry_run::RobotSide::InProcess,
    };
    let report = dry_run::run(&options, &mut Quiet, Arc::new(AtomicBool::new(false)))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!report.summary.aborted);
    report
}

/// The full campaign in the cell of `scenario_text` (the built-in real cell when `None`) with
/// `seed`, calibrated by ours and by the paper's method and validated by the simulated tracker.
fn full_campaign(root: &Path, scenario_text: Option<&str>, seed: u64) -> Outcome {
    let folder = root.join(format!("campaign-{seed}"));
    let scenario = scenario_text.map(|text| {
        let path = root.join(format!("scenario-{seed}.toml"));
        std::fs::write(&path, text).unwrap();
        path
    });
    let report = dry_run_into(&folder, seed, scenario, None);
    let ours = calibrate_store(&folder, None, &MethodSpec::Ours, None)
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    let paper = calibrate_store(
        &folder,
        None,
        &MethodSpec::Paper,
        Some("calibrated.paper.nelder-mead.toml"),
    )
    .unwrap_or_else(|e| panic!("seed {seed}, the paper's method: {e}"));
    let (validation, _) =
        pipeline::validate_in_simulator(&ours, Some(&paper), &report.scenario, seed, 125).unwrap();
    println!("seed {seed}:\n{}", validation.table);
    let row = |name: &str| *validation.table.get(name).unwrap();
    let cell = selfcal::sim::Cell::new(&ours.config, &report.scenario, seed);
    let truth = cell
        .warm_chain(&report.scenario)
        .rows()
        .map(MdhRow::to_array);
    let fit = &ours.fit;
    let ours_parameters = fit
        .columns
        .iter()
        .zip(&fit.values)
        .zip(fit.std_devs.as_deref().unwrap_or(&[]))
        .filter(|&((&c, _), _)| c < COMPLIANCE_COLUMN)
        .map(|((&c, &value), &sigma)| {
            // d7 and the tool's z move the TCP along the same axis: the poses identify their
            // sum, so d7 is compared with the truth's sum (the configured tool z kept).
            let true_value = if c == mdh_column(6, 3) {
                truth[6][3] + cell.true_robot.tool.z - ours.config.tool.translation.z
            } else if c < MDH_PARAMETERS {
                truth[c / 4][c % 4]
            } else {
                cell.true_robot.tool[c - TOOL_COLUMN]
            };
            (parameter_name(c), value, true_value, sigma)
        })
        .collect();
    let laser = laser_in_simulator(&ours.config, &report.scenario, seed, &folder).unwrap();
    let measurements = read_measurements(&folder.join(pipeline::MEASUREMENTS_FILE)).unwrap();
    let ours_model = CalibratedModel::load(&ours.model_path).unwrap();
    let (in_arc_frames, _) = validate_in_arc_frames(
        &ours.config,
        &laser.calibration,
        &[Candidate {
            name: OURS,
            model: &ours_model,
            paper: None,
            own_frames: None,
        }],
        &measurements,
        OURS,
        &folder.join("plots"),
    )
    .unwrap();
    println!(
        "seed {seed}, in the frames from the arcs:\n{}",
        in_arc_frames.table
    );
    let arc_row = |name: &str| *in_arc_frames.table.get(name).unwrap();
    Outcome {
        laser: arc_row(LASER),
        laser_paper: arc_row(LASER_PAPER),
        sphere_in_arc_frames: arc_row(OURS),
        nominal: row(NOMINAL),
        paper: row(PAPER_METHOD),
        ours: row(OURS),
        floor: row(TRUE_MODEL),
        rms_um: paper.fit.rms_deviation() * 1e3,
        paper_converged: paper.fit.converged,
        ours_parameters,
    }
}

/// Relative difference from the paper's figure.
fn off(value: f64, paper: f64) -> f64 {
    value / paper - 1.0
}

const PAPER_SPHERE: [f64; 4] = PAPER_TABLE5[1].1;
const PAPER_NOMINAL: [f64; 4] = PAPER_TABLE5[2].1;

#[test]
fn the_real_cell_reproduces_the_papers_rows_and_ours_beats_them() {
    let root = tempfile::tempdir().unwrap();
    let outcome = full_campaign(root.path(), None, 11);
    // One robot and one validation: the seeds' robots differ (seeds 1 to 5 give the paper's
    // method 0.57 to 0.82 mm mean), so one seed's means are held to 35% of the paper's and its
    // maxima, one measurement each, to 40%; the ignored five-seed test holds their averages
    // to 25%.
    for (name, stats, paper) in [
        ("nominal", outcome.nominal, PAPER_NOMINAL),
        ("the paper's method", outcome.paper, PAPER_SPHERE),
    ] {
        assert!(
            off(stats.mean, paper[0]).abs() <= 0.35,
            "{name} mean {:.3} against the paper's {}",
            stats.mean,
            paper[0]
        );
        assert!(
            off(stats.max, paper[3]).abs() <= 0.40,
            "{name} max {:.3} against the paper's {}",
            stats.max,
            paper[3]
        );
    }
    assert!(outcome.paper_converged);
    // Ours is better than the paper's method on the same recordings.
    assert!(
        outcome.ours.mean < 0.8 * outcome.paper.mean,
        "ours {:?} against {:?}",
        outcome.ours,
        outcome.paper
    );
    // No kinematic calibration removes the errors beyond the geometry: the true chain as a
    // rigid model is itself a tenth of a millimetre off, and the fit leaves tens of
    // micrometres on the spheres (the ideal cell: 0.08 um).
    assert!(outcome.floor.mean > 0.05, "{:?}", outcome.floor);
    assert!(outcome.rms_um > 20.0, "{} um", outcome.rms_um);
    // The tracker sees the whole workspace, the spheres three points of it: on this cell the
    // laser calibration is the better one (the paper's real cell had them within 5%).
    assert!(
        outcome.laser.mean < outcome.sphere_in_arc_frames.mean,
        "laser {:?} against the spheres' {:?}",
        outcome.laser,
        outcome.sphere_in_arc_frames
    );
    assert!(outcome.laser.mean < 0.2 * outcome.nominal.mean);
}

/// Five seeds (five robots of the same make, five validations): the averages of the nominal
/// row and of the paper's method within 25% of the paper's rows, and ours. About three
/// minutes: `cargo test --release --test real_cell five_seeds -- --ignored --nocapture`.
#[test]
#[ignore]
fn five_seeds_reproduce_the_papers_rows_and_compare_ours() {
    let root = tempfile::tempdir().unwrap();
    let outcomes: Vec<(u64, Outcome)> = (1..=5)
        .map(|seed| (seed, full_campaign(root.path(), None, seed)))
        .collect();
    println!(
        "| seed | nominal mean | nominal max | paper's method mean | paper's method max | ours mean | ours max | rigid true model mean |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (seed, o) in &outcomes {
        println!("| {seed} | {} |", o.cells());
    }
    let average = |f: &dyn Fn(&Outcome) -> f64| {
        outcomes.iter().map(|(_, o)| f(o)).sum::<f64>() / outcomes.len() as f64
    };
    println!(
        "| average | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
        average(&|o| o.nominal.mean),
        average(&|o| o.nominal.max),
        average(&|o| o.paper.mean),
        average(&|o| o.paper.max),
        average(&|o| o.ours.mean),
        average(&|o| o.ours.max),
        average(&|o| o.floor.mean)
    );
    let rows = [
        (
            "nominal mean",
            average(&|o| o.nominal.mean),
            PAPER_NOMINAL[0],
        ),
        ("nominal max", average(&|o| o.nominal.max), PAPER_NOMINAL[3]),
        (
            "the paper's method, mean",
            average(&|o| o.paper.mean),
            PAPER_SPHERE[0],
        ),
        (
            "the paper's method, max",
            average(&|o| o.paper.max),
            PAPER_SPHERE[3],
        ),
    ];
    for (name, value, paper) in rows {
        println!(
            "{name}: {value:.3} against {paper} ({:+.0}%)",
            100.0 * off(value, paper)
        );
        assert!(off(value, paper).abs() <= 0.25, "{name}");
    }
    println!(
        "ours: mean {:.3} (half the paper's: {:.3}), max {:.3}",
        average(&|o| o.ours.mean),
        PAPER_SPHERE[0] / 2.0,
        average(&|o| o.ours.max)
    );
    assert!(outcomes.iter().all(|(_, o)| o.paper_converged));
    // Issue 22's figures: ours at most half the paper's mean (0.677) and at most 0.5 mm max,
    // on average over the seeds, and on each (0.142 and 0.269 on average on 2026-12-25, every
    // seed at most 0.237 / 0.401).
    assert!(average(&|o| o.ours.mean) <= 0.34);
    assert!(average(&|o| o.ours.max) <= 0.5);
    assert!(outcomes.iter().all(|(_, o)| o.ours.max <= 0.5));
    println!("\nIn the frames from the tracker's arcs:");
    println!(
        "| seed | laser mean | laser max | laser, the paper's parameters, mean | max | ours (spheres) mean | max |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (seed, o) in &outcomes {
        println!(
            "| {seed} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            o.laser.mean,
            o.laser.max,
            o.laser_paper.mean,
            o.laser_paper.max,
            o.sphere_in_arc_frames.mean,
            o.sphere_in_arc_frames.max
        );
    }
    println!(
        "| average | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
        average(&|o| o.laser.mean),
        average(&|o| o.laser.max),
        average(&|o| o.laser_paper.mean),
        average(&|o| o.laser_paper.max),
        average(&|o| o.sphere_in_arc_frames.mean),
        average(&|o| o.sphere_in_arc_frames.max)
    );
}

/// Eight seeds: how often ours' reported standard deviations cover the true parameters (the
/// true chain warm, the true tool). Prints the share within two sigma and the worst cases,
/// and fails under 95%; about two minutes: `cargo test --release --test real_cell coverage_of
/// -- --ignored --nocapture`.
#[test]
#[ignore]
fn coverage_of_the_reported_deviations_over_eight_seeds() {
    let root = tempfile::tempdir().unwrap();
    let mut all = Vec::new();
    for seed in 1..=8 {
        let o = full_campaign(root.path(), None, seed);
        all.extend(o.ours_parameters.into_iter().map(|p| (seed, p)));
    }
    let within = all
        .iter()
        .filter(|(_, (_, v, t, s))| (v - t).abs() <= 2.0 * s)
        .count();
    println!(
        "{within} of {} identified parameters within 2 sigma of the truth ({:.0}%)",
        all.len(),
        100.0 * within as f64 / all.len() as f64
    );
    let mut worst: Vec<_> = all
        .iter()
        .map(|(seed, (name, v, t, s))| ((v - t).abs() / s, *seed, name.clone()))
        .collect();
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (sigmas, seed, name) in worst.iter().take(10) {
        println!("  seed {seed} {name}: {sigmas:.1} sigma");
    }
    // By parameter: which ones the deviations fail to cover, and by how much (the signed
    // error in sigmas on each seed: a bias shows as one sign throughout).
    let mut names: Vec<&String> = all.iter().map(|(_, (name, ..))| name).collect();
    names.dedup();
    names.sort();
    names.dedup();
    for name in names {
        let z: Vec<String> = all
            .iter()
            .filter(|(_, (n, ..))| n == name)
            .map(|(_, (_, v, t, s))| format!("{:+.1}", (v - t) / s))
            .collect();
        println!("  {name:>8}: {}", z.join(" "));
    }
    // Issue 22's bar: at least 95% within two deviations.
    assert!(
        20 * within >= 19 * all.len(),
        "{within} of {} within 2 sigma: under 95%",
        all.len()
    );
}

/// Coverage with one error source at a time (three seeds each): which source leaves the
/// parameters further from the truth than their deviations say. About four minutes:
/// `cargo test --release --test real_cell coverage_by -- --ignored --nocapture`.
#[test]
#[ignore]
fn coverage_by_error_source() {
    let root = tempfile::tempdir().unwrap();
    let sources: [(&str, &str); 4] = [
        ("joint elasticity", "[elasticity]\nenabled = true\n"),
        ("transmission error", "[transmission]\nenabled = true\n"),
        ("thermal drift", "[thermal]\nenabled = true\n"),
        (
            "tool and base as configured",
            "[frames]\ntool_sigma_mm = 0.075\nbase_sigma_mm = 0.5\nbase_rotation_sigma_deg = 0.1\n",
        ),
    ];
    for (k, (source, keys)) in sources.iter().enumerate() {
        let text = ideal_with(keys);
        let mut all = Vec::new();
        for seed in 1..=3 {
            let folder = root.path().join(format!("source-{k}-{seed}"));
            std::fs::create_dir_all(&folder).unwrap();
            let o = full_campaign(&folder, Some(&text), seed);
            all.extend(o.ours_parameters);
        }
        let within = all
            .iter()
            .filter(|(_, v, t, s)| (v - t).abs() <= 2.0 * s)
            .count();
        let mut worst: Vec<_> = all
            .iter()
            .map(|(name, v, t, s)| ((v - t) / s, name.clone()))
            .collect();
        worst.sort_by(|a, b| b.0.abs().total_cmp(&a.0.abs()));
        let worst: Vec<String> = worst
            .iter()
            .take(6)
            .map(|(z, name)| format!("{name} {z:+.1}"))
            .collect();
        println!(
            "{source}: {within} of {} within 2 sigma; worst {}",
            all.len(),
            worst.join(", ")
        );
    }
}

/// One error source at a time, then all: what each costs the nominal and the calibrated model
/// and how far it leaves the poses from their spheres. Prints docs/CELL_ERRORS.md's
/// ablation table (about three minutes).
#[test]
#[ignore]
fn ablation_of_the_error_sources() {
    let root = tempfile::tempdir().unwrap();
    // Each source on its own in the ideal cell: the keys that turn it on, at the real cell's
    // defaults.
    let sources: [(&str, &str); 8] = [
        ("none (the ideal cell)", ""),
        ("joint elasticity", "[elasticity]\nenabled = true\n"),
        ("transmission error", "[transmission]\nenabled = true\n"),
        (
            "coupling and plate",
            "[coupling]\nseat_repeatability_mm = 0.001\n[plate]\nposition_uncertainty_mm = 0.0027\ndiameter_tolerance_mm = 0.0025\nform_mm = 0.00064\n",
        ),
        ("thermal drift", "[thermal]\nenabled = true\n"),
        ("tracker (datasheet)", "[tracker]\nmpe_mm = 0.049\n"),
        (
            "tool and base as configured",
            "[frames]\ntool_sigma_mm = 0.075\nbase_sigma_mm = 0.5\nbase_rotation_sigma_deg = 0.1\n",
        ),
        ("all (the real cell)", "ALL"),
    ];
    println!(
        "| source | nominal mean | nominal max | paper's method mean | paper's method max | ours mean | ours max | rigid true model mean | fit RMS (um) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (k, (name, keys)) in sources.iter().enumerate() {
        let text = if *keys == "ALL" {
            selfcal::sim::scenario::REAL_CELL_TOML.to_owned()
        } else {
            ideal_with(keys)
        };
        let folder = root.path().join(format!("source-{k}"));
        std::fs::create_dir_all(&folder).unwrap();
        let o = full_campaign(&folder, Some(&text), 11);
        println!("| {name} | {} | {:.1} |", o.cells(), o.rms_um);
    }
}

/// The ideal cell's file with `keys` set over it, checked to be a valid scenario.
fn ideal_with(keys: &str) -> String {
    let text = common::ideal_cell_with(keys);
    Scenario::parse(&text, Path::new("ablation.toml")).unwrap();
    text
}

/// One campaign of `plan` (the full grid when `None`) with `seed`, calibrated by ours and
/// validated by the simulated tracker: (validation mean, max, robot time, predicted time).
fn ours_of_plan(
    root: &Path,
    seed: u64,
    plan: Option<&selfcal::campaign::plan_file::SweepPlan>,
) -> (f64, f64, f64, f64) {
    let name = if plan.is_some() { "plan" } else { "full" };
    let folder = root.join(format!("{name}-{seed}"));
    let report = dry_run_into(&folder, seed, None, plan);
    let ours = calibrate_store(&folder, None, &MethodSpec::Ours, None)
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    let (validation, _) =
        pipeline::validate_in_simulator(&ours, None, &report.scenario, seed, 125).unwrap();
    let row = *validation.table.get(OURS).unwrap();
    (
        row.mean,
        row.max,
        report.summary.robot_time_s,
        report.predicted.total_s(),
    )
}

/// Issue 24's must-show, measured: `selfcal plan spheres --factorial whole --record-hold-s
/// 0.25` (the whole three-level factorial, each pose recorded 0.25 s) takes at most 10 minutes
/// of robot time and calibrates to within 1.1x the full campaign's validation mean, seeds 1-5;
/// its predicted time within 5% and its predicted accuracy within 30% (100 s on 2 cores:
/// `cargo test --release --test real_cell ten_minute -- --ignored --nocapture`).
#[test]
#[ignore]
fn the_ten_minute_plan_calibrates_as_the_full_campaign_does() {
    let config = Config::paper_default().unwrap();
    let plan =
        selfcal::calib::selection::factorial(&config, selfcal::calib::selection::Fraction::Whole)
            .unwrap()
            .with_record_hold_s(Some(0.25))
            .unwrap();
    let columns = selfcal::calib::selection::design_columns(&config).unwrap();
    let design = selfcal::calib::selection::Design::new(&config, &columns).unwrap();
    let predicted_mean = design
        .predicted_accuracy(&plan, selfcal::calib::selection::UNMODELLED_ERROR_MM)
        .unwrap()
        .mean_mm;
    let root = tempfile::tempdir().unwrap();
    let (mut plan_sum, mut full_sum) = (0.0, 0.0);
    println!("| seed | plan mean | plan max | robot time | full mean | full max |");
    for seed in 1..=5 {
        let (mean, max, robot, predicted) = ours_of_plan(root.path(), seed, Some(&plan));
        let (full_mean, full_max, _, _) = ours_of_plan(root.path(), seed, None);
        println!(
            "| {seed} | {mean:.3} | {max:.3} | {robot:.1} s | {full_mean:.3} | {full_max:.3} |"
        );
        assert!(robot <= 600.0, "seed {seed}: {robot} s of robot time");
        assert!(
            (predicted / robot - 1.0).abs() <= 0.05,
            "{predicted} {robot}"
        );
        plan_sum += mean;
        full_sum += full_mean;
    }
    let ratio = plan_sum / full_sum;
    let measured = plan_sum / 5.0;
    println!(
        "plan mean {measured:.3} mm, {ratio:.3}x the full campaign's; predicted {predicted_mean:.3} mm ({:+.0}%)",
        100.0 * (predicted_mean / measured - 1.0)
    );
    assert!(ratio <= 1.1, "{ratio}");
    assert!((predicted_mean / measured - 1.0).abs() <= 0.3);
}
