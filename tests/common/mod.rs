//! Helpers shared by the integration tests.

use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

#[path = "../../examples/shared/planner_problems.rs"]
#[allow(dead_code)] // The tests take only the Ruckig input from it.
pub mod planner_problems;

/// A proptest runner for `cases` cases from a fixed seed (ChaCha), with no failure files:
/// every run checks the same cases, and a failure prints its shrunk input.
#[allow(dead_code)] // The simulator tests use the scenario helper only.
pub fn runner(cases: u32, seed: u64) -> TestRunner {
    let config = Config {
        cases,
        failure_persistence: None,
        // A filtered strategy rejects a share of its draws; over millions of cases the count
        // would pass proptest's default bound, which is meant for strategies that reject most.
        max_local_rejects: u32::MAX,
        ..Config::default()
    };
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &key))
}

/// The duration of Ruckig's plan of a position-interface problem (the `ruckig` crate, an
/// offline calculation), `None` when Ruckig fails. Only the planner tests use it.
#[allow(dead_code)]
pub fn ruckig_position_duration<const M: usize>(
    input: &selfcal::planner::PositionInput<M>,
    synchronization: ruckig::Synchronization,
) -> Option<f64> {
    use ruckig::{Ruckig, Trajectory};
    let mut ruckig = Ruckig::new_offline(M, 0);
    let mut parameters = planner_problems::ruckig_position_input(input);
    parameters.synchronization = synchronization;
    let mut trajectory = Trajectory::new(M, 0);
    match ruckig.calculate(&mut parameters, &mut trajectory) {
        ruckig::Result::Working | ruckig::Result::Finished => Some(trajectory.get_duration()),
        _ => None,
    }
}

/// The ideal cell's scenario file (`sim/ideal.toml`) with the keys of `keys` (TOML) set over
/// it: a table's keys are merged into the ideal file's table, anything else (the `[[fault]]`
/// array) is added. The simulator tests turn one error source on at a time with it.
#[allow(dead_code)]
pub fn ideal_cell_with(keys: &str) -> String {
    let mut cell: toml::Table = toml::from_str(selfcal::sim::scenario::IDEAL_CELL_TOML).unwrap();
    for (name, value) in toml::from_str::<toml::Table>(keys).unwrap() {
        match (cell.get_mut(&name), value) {
            (Some(toml::Value::Table(target)), toml::Value::Table(table)) => target.extend(table),
            (_, value) => {
                cell.insert(name, value);
            }
        }
    }
    toml::to_string(&cell).unwrap()
}

/// The paper's cell allowing `retries` retries of a pose or a coupling, written into `dir` and
/// loaded: the link tests set it to 1, so that an attempt the link took would show.
#[allow(dead_code)]
pub fn paper_cell_with_retries(dir: &std::path::Path, retries: u32) -> selfcal::config::Config {
    let text = selfcal::config::Config::paper_default()
        .unwrap()
        .text
        .replacen("max_retries = 3", &format!("max_retries = {retries}"), 1);
    let path = dir.join("cell.toml");
    std::fs::write(&path, text).unwrap();
    selfcal::config::Config::load(&path).unwrap()
}
