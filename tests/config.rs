//! Bad configurations: each kind of mistake gives an error that names the file, the line and
//! column, and the key, and says what is expected.

use std::path::{Path, PathBuf};

use selfcal::config::{BackendConfig, Config, ConfigError, DEFAULT_CONFIG_TOML, TrackerConfig};

/// A configuration loaded from a file: the result, the file, its text, and the folder that holds it.
type Loaded = (
    Result<Config, ConfigError>,
    PathBuf,
    String,
    tempfile::TempDir,
);

/// Writes the default configuration with `from` replaced by `to` (which must occur) into a fresh
/// folder, and loads it.
fn load_with(from: &str, to: &str) -> Loaded {
    assert!(
        DEFAULT_CONFIG_TOML.contains(from),
        "the default config has no {from:?}"
    );
    load_text(DEFAULT_CONFIG_TOML.replacen(from, to, 1))
}

/// `text` written to a file of its own and loaded.
fn load_text(text: String) -> Loaded {
    let dir = tempfile::tempdir().expect("temporary folder");
    let path = dir.path().join("cell.toml");
    std::fs::write(&path, &text).expect("write the config");
    (Config::load(&path), path, text, dir)
}

/// Line and column (1-based) where `needle` starts in `text`.
fn position_of(text: &str, needle: &str) -> (usize, usize) {
    let offset = text
        .find(needle)
        .unwrap_or_else(|| panic!("{needle:?} not in the text"));
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let column = offset - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

/// The error is `Invalid`, at the line and column where `at` is in the file, for `key`; its
/// message contains `says`; and the printed form names all of them.
fn check(
    result: Result<Config, ConfigError>,
    path: &Path,
    text: &str,
    at: &str,
    key: &str,
    says: &str,
) {
    let error = result.expect_err("the configuration must be rejected");
    let printed = error.to_string();
    let ConfigError::Invalid {
        file,
        line,
        column,
        key: got_key,
        message,
    } = error
    else {
        panic!("expected an Invalid error, got {printed}");
    };
    let (expected_line, expected_column) = position_of(text, at);
    assert_eq!(file, path, "{printed}");
    assert_eq!(
        (line, column),
        (expected_line, expected_column),
        "{printed}"
    );
    assert_eq!(got_key, key, "{printed}");
    assert!(message.contains(says), "{printed}");
    let location = format!("{}:{line}:{column}: key `{key}`", path.display());
    assert!(
        printed.starts_with(&location),
        "{printed} does not start with {location}"
    );
}

#[test]
fn the_default_file_on_disk_loads() {
    let config = Config::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/default.toml"
    )))
    .unwrap();
    assert_eq!(config.process.sweep.len(), 625);
    assert!(config.store.path.ends_with("config/campaigns"));
}

#[test]
fn unknown_key() {
    let (result, path, text, _dir) = load_with(
        "approach_height_mm = 40.0",
        "approach_height_mm = 40.0\napproach_hieght_mm = 41.0",
    );
    check(
        result,
        &path,
        &text,
        "approach_hieght_mm = 41.0",
        "process.approach_hieght_mm",
        "unknown key `approach_hieght_mm`: did you mean `approach_height_mm`?",
    );
}

#[test]
fn a_key_far_from_every_expected_one_lists_them() {
    let (result, path, text, _dir) = load_with(
        "approach_height_mm = 40.0",
        "approach_height_mm = 40.0
wobble = 1",
    );
    check(
        result,
        &path,
        &text,
        "wobble = 1",
        "process.wobble",
        "unknown key `wobble`: expected one of `home_joints_deg`, `approach_height_mm`",
    );
}

#[test]
fn a_misspelt_value_gets_a_suggestion() {
    let (result, path, text, _dir) = load_with("kind = \"sim\"", "kind = \"simm\"");
    check(
        result,
        &path,
        &text,
        "\"simm\"",
        "backend.kind",
        "unknown value `simm`: did you mean `sim`?",
    );
}

#[test]
fn a_missing_section_is_named() {
    let start = DEFAULT_CONFIG_TOML.find("[tool]").unwrap();
    let end = DEFAULT_CONFIG_TOML.find("[cell]").unwrap();
    let from = &DEFAULT_CONFIG_TOML[start..end];
    let (result, _path, _text, _dir) = load_with(from, "");
    let error = result.unwrap_err();
    let printed = error.to_string();
    assert!(printed.contains("`[tool]` is missing"), "{printed}");
    assert!(!printed.contains("(top level)"), "{printed}");
}

#[test]
fn implausible_magnitudes_are_refused_with_the_range() {
    for (from, to, key, says) in [
        (
            "contact_velocity_mm_s = 25.0",
            "contact_velocity_mm_s = 0.025",
            "process.contact_velocity_mm_s",
            "0.025 mm/s is not plausible: expected 0.5 to 250 mm/s",
        ),
        (
            "sphere_diameter_mm = 50.8",
            "sphere_diameter_mm = 2.0",
            "cell.sphere_diameter_mm",
            "2 mm is not plausible: expected 5 to 200 mm",
        ),
        (
            "contact_force_trigger_n = 7.5",
            "contact_force_trigger_n = 0.01",
            "process.contact_force_trigger_n",
            "not plausible",
        ),
        (
            "record_hold_s = 1.0",
            "record_hold_s = 0.001",
            "process.record_hold_s",
            "not plausible",
        ),
    ] {
        let (result, path, text, _dir) = load_with(from, to);
        let value = to.split(" = ").nth(1).unwrap();
        check(result, &path, &text, value, key, says);
    }
}

#[test]
fn unknown_table() {
    let (result, path, text, _dir) = load_with("[store]", "[stroe]\npath = \"x\"\n\n[store]");
    check(
        result,
        &path,
        &text,
        "stroe",
        "stroe",
        "unknown key `stroe`: did you mean `store`?",
    );
}

#[test]
fn wrong_type() {
    let (result, path, text, _dir) = load_with("settle_hold_s = 5.0", "settle_hold_s = \"5 s\"");
    check(
        result,
        &path,
        &text,
        "\"5 s\"",
        "process.settle_hold_s",
        "invalid type: string",
    );
}

#[test]
fn wrong_array_length() {
    let (result, path, text, _dir) = load_with(
        "translation_mm = [35.0, 0.0, 95.0]",
        "translation_mm = [35.0, 0.0]",
    );
    check(
        result,
        &path,
        &text,
        "[35.0, 0.0]",
        "tool.translation_mm",
        "",
    );
}

#[test]
fn missing_key() {
    let (result, path, text, _dir) = load_with("record_hold_s = 1.0\n", "");
    check(
        result,
        &path,
        &text,
        "[process]",
        "process",
        "`process.record_hold_s` is missing",
    );
}

#[test]
fn out_of_range_stiffness() {
    let (result, path, text, _dir) = load_with(
        "move_stiffness_n_per_m = 20.0",
        "move_stiffness_n_per_m = -20.0",
    );
    check(
        result,
        &path,
        &text,
        "-20.0",
        "process.move_stiffness_n_per_m",
        "out of range: expected a stiffness above 0",
    );
}

#[test]
fn out_of_range_hold_time() {
    let (result, path, text, _dir) = load_with("record_hold_s = 1.0", "record_hold_s = 0.0");
    check(
        result,
        &path,
        &text,
        "0.0\nrecord_rate_hz",
        "process.record_hold_s",
        "0 s is not plausible: expected 0.01 to 600 s",
    );
}

#[test]
fn out_of_range_element() {
    let (result, path, text, _dir) = load_with(
        "contact_stiffness_n_per_m = [50.0, 50.0, 100.0]",
        "contact_stiffness_n_per_m = [50.0, 0.0, 100.0]",
    );
    check(
        result,
        &path,
        &text,
        "[50.0, 0.0, 100.0]",
        "process.contact_stiffness_n_per_m",
        "element 2 (0) is out of range",
    );
}

#[test]
fn home_outside_the_joint_limits() {
    let (result, path, text, _dir) = load_with(
        "home_joints_deg = [0.0, 30.0",
        "home_joints_deg = [0.0, 130.0",
    );
    check(
        result,
        &path,
        &text,
        "[0.0, 130.0",
        "process.home_joints_deg",
        "joint 2 at 130.000 deg is outside",
    );
}

#[test]
fn force_limit_below_the_trigger() {
    let (result, path, text, _dir) = load_with("force_limit_n = 40.0", "force_limit_n = 5.0");
    check(
        result,
        &path,
        &text,
        "5.0\n# Pull-off",
        "process.force_limit_n",
        "must exceed process.contact_force_trigger_n",
    );
}

#[test]
fn collinear_spheres() {
    let (result, path, text, _dir) = load_with("[150.049, 260.051, 0.0]", "[600.0, 0.5, 0.0]");
    check(
        result,
        &path,
        &text,
        "[\n  [  0.000",
        "cell.sphere_centres_mm",
        "collinear",
    );
}

#[test]
fn unknown_backend() {
    let (result, path, text, _dir) = load_with("kind = \"sim\"", "kind = \"ethercat\"");
    check(
        result,
        &path,
        &text,
        "\"ethercat\"",
        "backend.kind",
        "unknown value `ethercat`: expected one of `sim`, `fri-udp`",
    );
}

#[test]
fn bad_network_address() {
    let (result, path, text, _dir) = load_with("kind = \"sim\"", "kind = \"fri-udp\"");
    assert!(matches!(result.unwrap().backend, BackendConfig::FriUdp(_)));
    drop((path, text));
    let (result, path, text, _dir) = load_with(
        "robot_address = \"127.0.0.1:30200\"",
        "robot_address = \"robot.local\"",
    );
    // The sim backend is chosen, but the fri_udp table is validated only when chosen: switch.
    let text = text.replacen("kind = \"sim\"", "kind = \"fri-udp\"", 1);
    std::fs::write(&path, &text).unwrap();
    drop(result);
    check(
        Config::load(&path),
        &path,
        &text,
        "\"robot.local\"",
        "backend.fri_udp.robot_address",
        "is not an IP address and port",
    );
}

#[test]
fn nominal_table_that_is_not_an_iiwa() {
    let (result, path, text, _dir) = load_with(
        "[ 1.5707963267948966,  0.0, 0.0, 126.0]",
        "[ 1.5707963267948966,  3.0, 0.0, 126.0]",
    );
    check(
        result,
        &path,
        &text,
        "[\n  [ 0.0,",
        "robot.mdh",
        "must be an ideal iiwa",
    );
}

#[test]
fn missing_configuration_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absent.toml");
    let error = Config::load(&path).unwrap_err();
    let printed = error.to_string();
    assert!(matches!(error, ConfigError::Read { .. }));
    assert!(
        printed.contains(&path.display().to_string()) && printed.contains("No such file"),
        "{printed}"
    );
    // Printed as a chain (anyhow's `{:#}`), the OS error is said once.
    let chained = format!("{:#}", anyhow::Error::from(error));
    assert_eq!(chained.matches("No such file").count(), 1, "{chained}");
}

#[test]
fn missing_calibrated_model_file() {
    let (result, path, text, _dir) = load_with(
        "# calibrated_model = \"calibrated.toml\"",
        "calibrated_model = \"calibrated.toml\"",
    );
    check(
        result,
        &path,
        &text,
        "\"calibrated.toml\"",
        "robot.calibrated_model",
        "cannot read the calibrated model",
    );
}

#[test]
fn calibrated_model_errors_name_the_model_file() {
    let (_, path, text, dir) = load_with(
        "# calibrated_model = \"calibrated.toml\"",
        "calibrated_model = \"calibrated.toml\"",
    );
    let model_path = dir.path().join("calibrated.toml");
    let model_text = "# Table 6\nmdh = [\n  [0.0, 0.0, 0.0, 340.0],\n  [-1.570759, 0.000061, 0.000062, 0.000062],\n  [1.571575, 0.000056, -0.000490, 400.574635],\n  [1.569842, 0.000061, 0.000061, 0.000063],\n  [-1.570623, 0.000062, 0.000059, 400.629881],\n  [-1.571451, 0.000062, 0.000061, 0.0],\n  [1.571136, 0.0, 0.0, 125.505736],\n]\ntool_translation_mm = [35.1, 0.2, 94.9]\n";
    std::fs::write(&model_path, model_text).unwrap();
    let config = Config::load(&path).unwrap();
    let model = config.robot_model();
    assert_eq!(model.chain.rows()[2].d, 400.574635);
    assert_eq!(model.tool.x, 35.1);
    assert_eq!(config.nominal_model().chain.rows()[2].d, 400.0);
    // A typo in the model file is reported against the model file.
    let bad = model_text.replace("tool_translation_mm", "tool_translaton_mm");
    std::fs::write(&model_path, &bad).unwrap();
    check(
        Config::load(&path),
        &model_path,
        &bad,
        "tool_translaton_mm",
        "tool_translaton_mm",
        "did you mean `tool_translation_mm`?",
    );
    drop(text);
}

#[test]
fn invalid_toml_syntax() {
    let (result, path, text, _dir) = load_with("seed = 1", "seed = = 1");
    let error = result.unwrap_err();
    let ConfigError::Invalid { file, line, .. } = &error else {
        panic!("{error}")
    };
    assert_eq!(file, &path);
    assert_eq!(*line, position_of(&text, "seed = = 1").0, "{error}");
    // A syntax error belongs to no key: the position and what is wrong, nothing else.
    let printed = error.to_string();
    assert!(!printed.contains("key `"), "{printed}");
}

#[test]
fn a_public_api_address_without_a_token() {
    let (result, path, text, _dir) =
        load_with("# [service]\n", "[service]\nlisten = \"0.0.0.0:50051\"\n");
    check(
        result,
        &path,
        &text,
        "\"0.0.0.0:50051\"",
        "service.listen",
        "set service.token_file",
    );
    // With a token file it is fine; the defaults are the documented ones.
    let (result, ..) = load_with(
        "# [service]\n",
        "[service]\nlisten = \"0.0.0.0:50051\"\ntoken_file = \"api-token\"\n",
    );
    let service = result.unwrap().service;
    assert!(service.token_file.unwrap().ends_with("api-token"));
    assert_eq!(service.realtime.priority, 80);
    assert!(service.calibrate);
}

#[test]
fn out_of_range_service_settings() {
    let (result, path, text, _dir) = load_with(
        "# [service.realtime]\n",
        "[service.realtime]\npriority = 321\n",
    );
    check(
        result,
        &path,
        &text,
        "321",
        "service.realtime.priority",
        "expected 1 to 99",
    );
    let (result, path, text, _dir) = load_with("# speed = 1.0", "speed = -2.5");
    check(
        result,
        &path,
        &text,
        "-2.5",
        "backend.sim.speed",
        "out of range",
    );
    let (result, path, text, _dir) =
        load_with("# [service]\n", "[service]\nautostart = \"sometimes\"\n");
    check(
        result,
        &path,
        &text,
        "\"sometimes\"",
        "service.autostart",
        "unknown value `sometimes`: expected one of `never`, `resume`, `always`",
    );
}

#[test]
fn calibration_settings_default_and_are_checked() {
    use selfcal::config::ParameterChoice;
    let config = Config::paper_default().unwrap();
    assert_eq!(config.calibration.parameters, ParameterChoice::Paper);
    assert!(config.calibration.fit_tool && config.calibration.prior.is_some());
    assert_eq!(
        config.calibration.gear_error_rad,
        selfcal::config::GEAR_ERROR_CATALOGUE_RAD
    );
    let section = "# [calibration]\n";
    let (result, ..) = load_with(
        section,
        "[calibration]\nparameters = [\"alpha1\", \"d3\", \"theta7\"]\nprior = false\nholdout_folds = 0\ngear_error_rad = 0.0\n",
    );
    let loaded = result.unwrap();
    assert_eq!(loaded.calibration.gear_error_rad, 0.0);
    assert_eq!(
        loaded.calibration.soft_zone_compliance_rad_per_nm,
        selfcal::config::SOFT_ZONE_CATALOGUE_RAD_PER_NM,
        "the catalogue's by default"
    );
    let (result, ..) = load_with(
        section,
        "[calibration]\nsoft_zone_torque_nm = [10.0, 10.0, 5.0, 5.0, 5.0, 1.5, 1.5]\nsoft_zone_compliance_rad_per_nm = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n",
    );
    let zone = result.unwrap().calibration;
    assert_eq!(zone.soft_zone_torque_nm[6], 1.5);
    assert_eq!(zone.soft_zone_compliance_rad_per_nm, [0.0; 7]);
    assert_eq!(zone.gear_ratio, selfcal::config::GEAR_RATIO);
    assert_eq!(zone.gear_wave_rad, selfcal::config::GEAR_WAVE_CATALOGUE_RAD);
    assert!(zone.estimate_considered, "estimated by default");
    assert_eq!(zone.white_scatter_mm, selfcal::config::WHITE_SCATTER_MM);
    let (result, ..) = load_with(
        section,
        "[calibration]\nestimate_considered = false\nwhite_scatter_mm = 0.02\n",
    );
    let plain = result.unwrap().calibration;
    assert!(!plain.estimate_considered);
    assert_eq!(plain.white_scatter_mm, 0.02);
    assert_eq!(
        loaded.calibration.parameters,
        ParameterChoice::Listed(vec![4, 11, 26])
    );
    assert!(loaded.calibration.prior.is_none());
    assert_eq!(loaded.calibration.holdout_folds, 0);
    for (body, at, says) in [
        ("parameters = \"best\"\n", "\"best\"", "not a parameter set"),
        (
            "parameters = [\"alpha0\"]\n",
            "[\"alpha0\"]",
            "not a fittable MDH parameter",
        ),
        (
            "parameters = [\"d3\", \"d3\"]\n",
            "[\"d3\", \"d3\"]",
            "listed twice",
        ),
        ("holdout_folds = 1\n", "1\n", "expected 0"),
        ("prior_angle_deg = 5.0\n", "5.0", "at most 1 deg"),
        ("compliance_torque_span_nm = -1.0\n", "-1.0", "torque span"),
        ("prior_gear_rad = 0.5\n", "0.5", "at most 0.01 rad"),
        (
            "gear_error_rad = -1e-5\n",
            "-1e-5",
            "expected 0 to 0.01 rad",
        ),
        ("gear_error_rad = 0.02\n", "0.02", "expected 0 to 0.01 rad"),
        (
            "soft_zone_torque_nm = [14.0, 14.0, 0.0, 7.0, 7.0, 2.0, 2.0]\n",
            "[14.0, 14.0, 0.0, 7.0, 7.0, 2.0, 2.0]",
            "element 3 (0) is out of range: expected above 0 and at most 200 Nm",
        ),
        (
            "soft_zone_compliance_rad_per_nm = [0.0, 0.0, 0.0, -1e-5, 0.0, 0.0, 0.0]\n",
            "[0.0, 0.0, 0.0, -1e-5, 0.0, 0.0, 0.0]",
            "element 4 (-0.00001) is out of range: expected 0 (not considered) to 1e-3 rad/Nm",
        ),
        (
            "gear_ratio = [100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 0.5]\n",
            "[100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 0.5]",
            "element 7 (0.5) is out of range: expected above 1 and at most 1000",
        ),
        ("white_scatter_mm = 0.0\n", "0.0", "expected 0.0001 to 1 mm"),
        (
            "gear_wave_rad = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]\n",
            "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]",
            "element 7 (0.5) is out of range: expected 0 (not considered) to 0.01 rad",
        ),
    ] {
        let (result, path, text, _dir) = load_with(section, &format!("[calibration]\n{body}"));
        let key = format!("calibration.{}", body.split(' ').next().unwrap_or_default());
        let needle = format!("{} = {at}", body.split(' ').next().unwrap());
        let needle = needle.trim_end_matches('\n');
        // The error points at the value.
        let (line, column) = position_of(&text, needle);
        let column = column + needle.find(at.trim_end_matches('\n')).unwrap();
        let error = result.expect_err("rejected");
        let printed = error.to_string();
        assert!(printed.contains(&key), "{printed}");
        assert!(printed.contains(says), "{printed}");
        assert!(
            printed.contains(&format!("{}:{line}:{column}", path.display())),
            "{printed} at {line}:{column}"
        );
    }
}

#[test]
fn retries_and_sweeps_beyond_any_campaign_are_refused() {
    let (result, path, text, _dir) = load_with("max_retries = 3", "max_retries = 4000000000");
    check(
        result,
        &path,
        &text,
        "4000000000",
        "process.max_retries",
        "is more than 100",
    );
    // 2000 values in one list: 2000 x 5 x 5 x 5 = 250,000 poses a sphere.
    let many: Vec<String> = (0..2000)
        .map(|k| format!("{:.3}", -20.0 + k as f64 * 0.02))
        .collect();
    let (result, path, text, _dir) = load_with(
        "rotation_x_deg = [-20.0, -10.0, 0.0, 10.0, 20.0]",
        &format!("rotation_x_deg = [{}]", many.join(", ")),
    );
    check(
        result,
        &path,
        &text,
        "[-20.000",
        "process.sweep",
        "250000 poses a sphere",
    );
}

#[test]
fn a_huge_value_is_quoted_in_an_error_only_as_an_excerpt() {
    let huge = "x".repeat(5_000_000);
    let (result, _path, _text, _dir) =
        load_with("max_retries = 3", &format!("max_retries = \"{huge}\""));
    let printed = result.expect_err("a string is no count").to_string();
    assert!(
        printed.contains("process.max_retries"),
        "{}",
        &printed[..200.min(printed.len())]
    );
    assert!(
        printed.len() < 1000,
        "{} bytes: {}",
        printed.len(),
        &printed[..300]
    );
}

/// [`load_with`], the backend switched to kuka-fri (whose table is validated only then).
fn load_kuka_fri_with(from: &str, to: &str) -> Loaded {
    let (_, path, text, dir) = load_with(from, to);
    let text = text.replacen("kind = \"sim\"", "kind = \"kuka-fri\"", 1);
    std::fs::write(&path, &text).unwrap();
    (Config::load(&path), path, text, dir)
}

#[test]
fn a_kuka_fri_backend_names_its_version_and_a_bad_one_is_refused() {
    let (result, path, text, _dir) = load_with("kind = \"sim\"", "kind = \"kuka-fri\"");
    let BackendConfig::KukaFri(fri) = result.unwrap().backend else {
        panic!("not the kuka-fri backend");
    };
    assert_eq!(fri.version, selfcal::hal::kuka_fri::FriVersion::V1_15);
    assert_eq!(fri.send_period_ms, 1);
    drop((path, text));
    let (result, path, text, _dir) = load_kuka_fri_with("version = \"1.15\"", "version = \"3.0\"");
    check(
        result,
        &path,
        &text,
        "\"3.0\"",
        "backend.kuka_fri.version",
        "not one selfcal speaks: 1.14, 1.15, 1.16, 2.5 or 2.7",
    );
    let (result, path, text, _dir) = load_kuka_fri_with(
        "send_period_ms = 1\n# The controller's",
        "send_period_ms = 7\n# The controller's",
    );
    check(
        result,
        &path,
        &text,
        "7\n# The controller's",
        "backend.kuka_fri.send_period_ms",
        "outside the FRI send periods",
    );
}

#[test]
fn a_kuka_fri_backend_without_its_table_is_refused() {
    let start = DEFAULT_CONFIG_TOML
        .find("# Optional unless kind = \"kuka-fri\"")
        .unwrap();
    let end = DEFAULT_CONFIG_TOML[start..].find("[store]").unwrap() + start;
    let text = format!(
        "{}{}",
        &DEFAULT_CONFIG_TOML[..start],
        &DEFAULT_CONFIG_TOML[end..]
    )
    .replacen("kind = \"sim\"", "kind = \"kuka-fri\"", 1);
    let (result, path, text, _dir) = load_text(text);
    check(
        result,
        &path,
        &text,
        "\"kuka-fri\"\n",
        "backend.kind",
        "no [backend.kuka_fri] table",
    );
}

#[test]
fn the_tracker_defaults_to_the_simulated_one_beside_the_simulator_and_none_beside_a_robot() {
    let (config, ..) = load_with("[store]", "[store]");
    assert_eq!(config.unwrap().tracker, TrackerConfig::Simulated);
    let (config, ..) = load_with("kind = \"sim\"", "kind = \"kuka-fri\"");
    assert_eq!(config.unwrap().tracker, TrackerConfig::None);
    // An address alone is a bridge's; host:port without a scheme is taken as http.
    let (config, ..) = load_with(
        "[store]",
        "[tracker]\naddress = \"10.0.0.5:50061\"\ntimeout_s = 2.5\n\n[store]",
    );
    assert_eq!(
        config.unwrap().tracker,
        TrackerConfig::Grpc {
            address: "10.0.0.5:50061".into(),
            timeout: std::time::Duration::from_secs_f64(2.5),
        }
    );
    let (config, ..) = load_with("[store]", "[tracker]\nkind = \"none\"\n\n[store]");
    assert_eq!(config.unwrap().tracker, TrackerConfig::None);
}

#[test]
fn a_tracker_that_cannot_be_is_refused_where_it_is_written() {
    for (tracker, at, key, says) in [
        (
            "kind = \"laser\"",
            "\"laser\"\n",
            "tracker.kind",
            "is not a tracker: expected \"none\", \"simulated\" or \"grpc\"",
        ),
        (
            "kind = \"grpc\"",
            "\"grpc\"\n",
            "tracker.kind",
            "needs tracker.address",
        ),
        (
            "kind = \"grpc\"\naddress = \"ftp://tracker:21\"",
            "\"ftp://tracker:21\"\n",
            "tracker.address",
            "is not a bridge's address",
        ),
        (
            "address = \"tracker\"",
            "\"tracker\"\n",
            "tracker.address",
            "is not a bridge's address",
        ),
        (
            "address = \"tracker:50061\"\ntimeout_s = 0.0",
            "0.0\n\n[store]",
            "tracker.timeout_s",
            "above 0 and at most 600 s",
        ),
        (
            "kind = \"none\"\naddress = \"tracker:50061\"",
            "\"tracker:50061\"\n",
            "tracker.address",
            "a tracker of kind \"none\" has no address",
        ),
        (
            "kind = \"simulated\"\ntimeout_s = 3.0",
            "3.0\n\n[store]",
            "tracker.timeout_s",
            "has no timeout_s",
        ),
    ] {
        let (result, path, text, _dir) =
            load_with("[store]", &format!("[tracker]\n{tracker}\n\n[store]"));
        check(result, &path, &text, at, key, says);
    }
    // The simulated tracker measures the simulated cell only.
    let (result, path, text, _dir) = load_text(
        DEFAULT_CONFIG_TOML
            .replacen("kind = \"sim\"", "kind = \"kuka-fri\"", 1)
            .replacen("[store]", "[tracker]\nkind = \"simulated\"\n\n[store]", 1),
    );
    check(
        result,
        &path,
        &text,
        "\"simulated\"\n\n[store]",
        "tracker.kind",
        "needs backend.kind = \"sim\"",
    );
}
