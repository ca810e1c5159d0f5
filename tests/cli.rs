//! The binary's own behaviour: exit codes and messages a user sees.

use std::process::Command;

fn selfcal(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args(args)
        .output()
        .expect("run selfcal")
}

#[test]
fn config_check_accepts_the_default_and_prints_the_effective_configuration() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml");
    let output = selfcal(&["config", "check", path]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("is valid"));
    assert!(stdout.contains("contact_force_trigger_n = 7.5"));
    assert!(stdout.contains("poses per sphere: 625 (1875 in all)"));
    // What the file leaves to defaults, and what `run` does whatever the file says.
    assert!(
        stdout.contains("[service], defaults filled in: listen = \"127.0.0.1:50051\""),
        "{stdout}"
    );
    assert!(stdout.contains("[service.realtime], defaults filled in: priority = 80"));
    assert!(stdout.contains("`selfcal run` always runs the simulator in real time"));
}

#[test]
fn a_bad_log_filter_is_refused_and_a_good_one_is_taken() {
    let output = selfcal(&["--log", "selfcal=loud", "config", "default"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("is not a log filter"), "{stderr}");
    let output = selfcal(&[
        "config",
        "default",
        "--log",
        "debug",
        "--log-format",
        "journal",
    ]);
    assert!(output.status.success());
    // A RUST_LOG meant for another program does not stop a command: said, and the default used.
    let output = Command::new(env!("CARGO_BIN_EXE_selfcal"))
        .args(["config", "default"])
        .env("RUST_LOG", "selfcal=loud")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("RUST_LOG `selfcal=loud` is not a log filter"),
        "{stderr}"
    );
}

#[test]
fn config_check_rejects_a_bad_file_with_its_location() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cell.toml");
    let text = selfcal::config::DEFAULT_CONFIG_TOML.replacen(
        "damping_ratio = 0.7",
        "damping_ratio = 1.7",
        1,
    );
    std::fs::write(&path, &text).unwrap();
    let output = selfcal(&["config", "check", path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    let line = text[..text.find("damping_ratio = 1.7").unwrap()]
        .matches('\n')
        .count()
        + 1;
    let expected = format!(
        "{}:{line}:17: key `process.damping_ratio`: 1.7 is out of range",
        path.display()
    );
    assert!(stderr.contains(&expected), "{stderr}");
}

#[test]
fn run_and_export_refuse_what_is_not_there() {
    let output = selfcal(&["run", "--config", "no-such-cell.toml"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(stderr.contains("no-such-cell.toml"), "{stderr}");
    assert_eq!(stderr.matches("No such file").count(), 1, "{stderr}");
    let folder = tempfile::tempdir().unwrap();
    let output = selfcal(&[
        "export",
        "--store",
        folder.path().to_str().unwrap(),
        "--format",
        "csv",
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(stderr.contains("holds no campaign"), "{stderr}");
}

#[test]
fn model_fk_prints_the_golden_flange_position() {
    let output = selfcal(&["model", "fk", "--joints-deg", "10,20,30,40,50,60,70"]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    // The built-in cell places the base at (-350, 130, 150) in the world, unrotated.
    let expected = format!(
        "flange (world): x {:.6} y {:.6} z {:.6} mm",
        43.852231450803 - 350.0,
        -42.580811132798 + 130.0,
        1178.063874802971 + 150.0
    );
    assert!(stdout.contains(&expected), "{stdout}\nexpected {expected}");
}

#[test]
fn model_ik_reaches_sphere_two_and_rejects_bad_input() {
    let output = selfcal(&[
        "model",
        "ik",
        "--tcp",
        "300.009,0,0,180,0,0",
        "--arm-angle-deg",
        "10",
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    assert!(stdout.contains("q = ["), "{stdout}");
    let output = selfcal(&["model", "ik", "--tcp", "1,2,3"]);
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--tcp needs 6 values"));
}

#[test]
fn dry_run_prints_its_summary_and_resume_needs_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c");
    let output = selfcal(&[
        "dry-run",
        "--no-calibrate",
        "--poses-per-sphere",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("campaign complete"), "{stdout}");
    assert!(stdout.contains("recorded        6"), "{stdout}");
    assert!(stdout.contains("speed-up"), "{stdout}");
    assert!(out.join("campaign.sqlite").is_file());
    // A resumed campaign keeps its own sweep and scenario.
    let output = selfcal(&[
        "dry-run",
        "--resume",
        out.to_str().unwrap(),
        "--poses-per-sphere",
        "3",
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("holds a campaign of 2 poses per sphere, not 3"),
        "{stderr}"
    );
    let output = selfcal(&[
        "dry-run",
        "--no-calibrate",
        "--resume",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    assert!(
        stdout.contains("recorded        6"),
        "nothing repeated, nothing added: {stdout}"
    );
    // Two poses per sphere cannot determine 24 unknowns: the calibration says so, and the
    // recordings stay.
    let output = selfcal(&["calibrate", "--store", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("degenerate pose set"), "{stderr}");
    assert!(!out.join("calibrated.toml").exists());
    let output = selfcal(&[
        "dry-run",
        "--resume",
        out.to_str().unwrap(),
        "--scenario",
        "sim/ideal.toml",
    ]);
    assert!(
        !output.status.success(),
        "--scenario cannot change a resumed campaign's cell"
    );
    let missing = dir.path().join("nothing-here");
    let output = selfcal(&["dry-run", "--resume", missing.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("no campaign store"), "{stderr}");
}

#[test]
fn out_of_range_command_line_values_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("campaign");
    let out = out.to_str().unwrap();
    for (args, says) in [
        (
            vec!["dry-run", "--poses-per-sphere", "0", "--out", out],
            "0 poses per sphere: the sweep has 625",
        ),
        (
            vec!["dry-run", "--poses-per-sphere", "626", "--out", out],
            "626 poses per sphere: the sweep has 625",
        ),
        (
            vec!["dry-run", "--poses-per-sphere", "4", "--out", out],
            "4 poses per sphere cannot be calibrated: the fit needs at least 5",
        ),
        (
            vec!["model", "fk", "--joints-deg=nan,0,0,0,0,0,0"],
            "joint 1 is NaN",
        ),
        (
            vec!["model", "fk", "--joints-deg=0,0,0,1e9,0,0,0"],
            "joint 4 is 1000000000",
        ),
        (
            vec!["model", "ik", "--tcp=500,0,inf,180,0,0"],
            "must be finite numbers, got inf",
        ),
        (
            vec!["sim-robot", "--peer", "127.0.0.1:9", "--max-missed", "0"],
            "0 is not in 1..=10000",
        ),
    ] {
        let output = selfcal(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
    assert!(
        !dir.path().join("campaign").exists(),
        "a refused campaign creates no folder"
    );
}

#[test]
fn everything_a_campaign_writes_is_its_owners_alone_whatever_the_umask() {
    use std::os::unix::fs::PermissionsExt;
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("store/campaign");
    let wide_open = |args: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_selfcal"));
        command.args(args);
        // SAFETY: umask is async-signal-safe and touches only the child's own state.
        unsafe {
            command.pre_exec(|| {
                libc::umask(0);
                Ok(())
            });
        }
        let output = command.output().expect("run selfcal");
        assert!(
            output.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    };
    let path = folder.to_str().unwrap();
    wide_open(&["dry-run", "--poses-per-sphere", "27", "--out", path]);
    wide_open(&["export", "--store", path, "--format", "csv"]);
    wide_open(&["export", "--store", path, "--format", "mcap"]);
    let mut checked = 0;
    let mut folders = vec![dir.path().join("store")];
    while let Some(next) = folders.pop() {
        let mode = std::fs::metadata(&next).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700, "{}", next.display());
        for entry in std::fs::read_dir(&next).unwrap() {
            let entry = entry.unwrap().path();
            if entry.is_dir() {
                folders.push(entry);
            } else {
                let mode = std::fs::metadata(&entry).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{}", entry.display());
                checked += 1;
            }
        }
    }
    for written in [
        "campaign.sqlite",
        "calibrated.toml",
        "validation.csv",
        "campaign.mcap",
        "export-csv/poses.csv",
    ] {
        assert!(folder.join(written).is_file(), "{written} was written");
    }
    assert!(checked >= 8, "{checked} files checked");
}

#[test]
fn joint_lists_take_a_leading_minus_and_spaces_and_are_required() {
    let plain = selfcal(&["model", "fk", "--joints-deg", "-10,30,0,-60,0,45,0"]);
    assert!(
        plain.status.success(),
        "{}",
        String::from_utf8_lossy(&plain.stderr)
    );
    let spaced = selfcal(&["model", "fk", "--joints-deg", "-10, 30, 0, -60, 0, 45, 0"]);
    assert_eq!(spaced.stdout, plain.stdout);
    let missing = selfcal(&["model", "fk"]);
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success());
    assert!(
        stderr.contains("required") && stderr.contains("--joints-deg"),
        "{stderr}"
    );
    let bad = selfcal(&["model", "fk", "--joints-deg", "1,2,x,4,5,6,7"]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("`x` is not a number"), "{stderr}");
}

#[test]
fn plan_spheres_writes_a_plan_that_plan_check_and_dry_run_take() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.toml");
    let path_text = path.to_str().unwrap();
    let out = selfcal(&[
        "plan",
        "spheres",
        "--out",
        path_text,
        "--poses-per-sphere",
        "5",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("15 poses (spheres 1, 2, 3: 5, 5, 5); 0 the robot cannot reach"),
        "{text}"
    );
    let check = selfcal(&["plan", "check", path_text]);
    assert!(check.status.success());
    // One pose the robot cannot reach: listed with its reason, and the check fails.
    let plan = std::fs::read_to_string(&path).unwrap();
    let plan = plan.replacen("poses_deg = [[", "poses_deg = [[90.0, 0.0, 0.0, 0.0], [", 1);
    std::fs::write(&path, plan).unwrap();
    let check = selfcal(&["plan", "check", path_text]);
    let text = String::from_utf8_lossy(&check.stdout);
    assert_eq!(check.status.code(), Some(1), "{text}");
    assert!(
        text.contains("16 poses (spheres 1, 2, 3: 6, 5, 5); 1 the robot cannot reach")
            && text.contains("sphere 1 pose_index 0: unreachable: joint 6 would be at"),
        "{text}"
    );
    // A tracker plan is not a sphere plan.
    let tracker = dir.path().join("tracker.toml");
    let out = selfcal(&["plan", "tracker", "--out", tracker.to_str().unwrap()]);
    assert!(out.status.success());
    let check = selfcal(&["plan", "check", tracker.to_str().unwrap()]);
    let error = String::from_utf8_lossy(&check.stderr);
    assert!(!check.status.success());
    assert!(error.contains("it is a tracker plan"), "{error}");
    // The dry-run records the plan's poses, refusing the unreachable one before it moves.
    let folder = dir.path().join("run");
    let out = selfcal(&[
        "dry-run",
        "--plan",
        path_text,
        "--out",
        folder.to_str().unwrap(),
        "--no-calibrate",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("poses planned   16 from the plan file")
            && text.contains("recorded        15")
            && text.contains("skipped         1"),
        "{text}"
    );
    // A plan and a reduced sweep are one too many.
    let out = selfcal(&["dry-run", "--plan", path_text, "--poses-per-sphere", "5"]);
    assert!(!out.status.success());
}

/// `selfcal plan spheres ARGS --out PATH`, which must succeed: what it printed.
fn plan_spheres(args: &[&str], path: &std::path::Path) -> String {
    let mut all = vec!["plan", "spheres"];
    all.extend_from_slice(args);
    all.extend(["--out", path.to_str().unwrap()]);
    let out = selfcal(&all);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// `selfcal plan spheres ARGS --out PATH`, which must fail: what it said on stderr.
fn plan_spheres_refused(args: &[&str], path: &std::path::Path) -> String {
    let mut all = vec!["plan", "spheres"];
    all.extend_from_slice(args);
    all.extend(["--out", path.to_str().unwrap()]);
    let out = selfcal(&all);
    assert!(!out.status.success(), "{args:?} accepted");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The `predicted robot time N s` a plan's report gives [s].
fn predicted_robot_time(text: &str) -> f64 {
    text.split("predicted robot time ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{text}"))
}

#[test]
fn plan_spheres_for_a_robot_time_budget_predicts_within_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.toml");
    let out = selfcal(&[
        "plan",
        "spheres",
        "--minutes",
        "3",
        "--out",
        path.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let predicted = predicted_robot_time(&text);
    assert!(predicted <= 180.0 && predicted > 120.0, "{text}");
    for minutes in ["0.5", "0", "nan"] {
        let error = plan_spheres_refused(&["--minutes", minutes], &path);
        assert!(error.contains("--minutes"), "{error}");
    }
}

#[test]
fn plan_spheres_factorial_writes_the_balanced_fraction_and_refuses_another_budget() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.toml");
    let path_text = path.to_str().unwrap();
    let text = plan_spheres(&["--factorial", "two-thirds"], &path);
    // Sphere 2 reaches 52 of its 54 (joint 5 beyond its limit at two).
    assert!(
        text.contains("160 poses (spheres 1, 2, 3: 54, 52, 54); 0 the robot cannot reach"),
        "{text}"
    );
    let check = selfcal(&["plan", "check", path_text]);
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{text}");
    assert!(
        text.contains("predicted accuracy: validation mean 0.4")
            && text.contains("beside the cell's unmodelled 0.300 mm")
            && text.contains("the configured grid's whole, for comparison: 1875 poses"),
        "{text}"
    );
    let mean_of = |text: &str, after: &str| {
        text.split(after)
            .nth(1)
            .and_then(|rest| rest.split(" mm").next())
            .map(str::to_owned)
            .unwrap_or_else(|| panic!("{text}"))
    };
    let promised = mean_of(&text, "predicted accuracy: validation mean ");
    let check = selfcal(&["plan", "check", path_text, "--unmodelled-error-mm", "0"]);
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(
        text.contains("beside the cell's unmodelled 0.000 mm"),
        "{text}"
    );
    let check = selfcal(&["plan", "check", path_text, "--unmodelled-error-mm=-1"]);
    assert!(!check.status.success());
    let error = String::from_utf8_lossy(&check.stderr);
    assert!(
        error.contains("--unmodelled-error-mm") && error.contains("-1 mm: give 0 or more"),
        "{error}"
    );
    // Refused before anything is written.
    let elsewhere = dir.path().join("never.toml");
    let out = selfcal(&[
        "plan",
        "spheres",
        "--factorial",
        "third",
        "--unmodelled-error-mm",
        "nan",
        "--out",
        elsewhere.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(!elsewhere.exists());
    // The dry-run of the plan prints the same prediction before its calibration.
    let run = dir.path().join("run");
    let out = selfcal(&[
        "dry-run",
        "--plan",
        path_text,
        "--out",
        run.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert_eq!(
        mean_of(&text, "  predicted fit   validation mean "),
        promised
    );
    assert!(text.lines().any(|l| l.starts_with("ours ")), "{text}");
    // One budget at a time.
    let out = selfcal(&[
        "plan",
        "spheres",
        "--factorial",
        "third",
        "--minutes",
        "5",
        "--out",
        path_text,
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--factorial"));
}

#[test]
fn plan_spheres_writes_its_own_recording_length_and_the_whole_factorial_fits_ten_minutes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.toml");
    let path_text = path.to_str().unwrap();
    let text = plan_spheres(&["--factorial", "whole", "--record-hold-s", "0.25"], &path);
    assert!(
        text.contains("241 poses")
            && text.contains("recording 60.2 s")
            && text.contains(
                "each pose recorded 0.25 s (the plan's record_hold_s; the configuration's 1 s)"
            ),
        "{text}"
    );
    // Issue 24's ten-minute plan: the balanced design with the measured recording length.
    assert!(predicted_robot_time(&text) < 600.0, "{text}");
    let file = std::fs::read_to_string(&path).unwrap();
    assert!(file.contains("\nrecord_hold_s = 0.25\n"), "{file}");
    let check = selfcal(&["plan", "check", path_text]);
    let checked = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{checked}");
    assert_eq!(predicted_robot_time(&checked), predicted_robot_time(&text));
    assert!(checked.contains("each pose recorded 0.25 s"), "{checked}");
    // Without it, the paper's 1 s a pose: three minutes longer.
    let paper_text = plan_spheres(&["--factorial", "whole"], &dir.path().join("paper.toml"));
    assert!(!paper_text.contains("each pose recorded"), "{paper_text}");
    let saved = predicted_robot_time(&paper_text) - predicted_robot_time(&text);
    assert!((saved - 241.0 * 0.75).abs() < 0.2, "{saved}");
    for hold in ["0", "0.001", "-1", "nan", "601"] {
        let never = dir.path().join("never.toml");
        let error = plan_spheres_refused(&["--record-hold-s", hold], &never);
        assert!(
            error.contains("--record-hold-s") && error.contains("give 0.01 to 600 s"),
            "{hold}: {error}"
        );
        assert!(!never.exists());
    }
}
