//! The simulator's must-shows: impedance response, contact and self-centring, the coupled
//! sweep, the magnet, the model error, determinism, and one test per fault.

use nalgebra::{Translation3, Vector3};
use selfcal::config::Config;
use selfcal::hal::{Command, CommandMode, Impedance};
use selfcal::model::{JointVector, Pose};
use selfcal::sim::{Cell, CouplingState, Scenario, Simulator, rotation_xyz};

fn config() -> Config {
    Config::paper_default().expect("the built-in configuration is valid")
}

fn simulator(scenario: Scenario) -> Simulator {
    let config = config();
    let cell = Cell::new(&config, &scenario);
    Simulator::new(cell, scenario, 7, config.process.home_joints)
        .expect("home is inside the limits")
}

fn cartesian(pose: Pose, arm_angle: f64, impedance: Impedance) -> Command {
    Command {
        mode: CommandMode::CartesianImpedance,
        pose,
        arm_angle,
        impedance,
        ..Command::default()
    }
}

/// The nominal TCP of the true joints: what the controller regulates.
fn nominal_tcp(sim: &Simulator) -> Pose {
    sim.cell().nominal.tcp(&sim.ground_truth().joints)
}

fn arm_angle(sim: &Simulator) -> f64 {
    sim.cell()
        .nominal
        .arm_angle(&sim.ground_truth().joints)
        .unwrap()
        .0
}

#[test]
fn a_setpoint_step_gives_the_damped_spring_response() {
    let mut sim = simulator(Scenario::default());
    let start = nominal_tcp(&sim);
    let psi = arm_angle(&sim);
    let step = 10.0;
    let target = Translation3::new(step, 0.0, 0.0) * start;
    let command = cartesian(target, psi, Impedance::uniform(500.0, 150.0, 0.7));
    let mut peak = 0.0f64;
    for _ in 0..3000 {
        sim.step(&command);
        let moved = nominal_tcp(&sim).translation.vector - start.translation.vector;
        peak = peak.max(moved.x);
    }
    let zeta: f64 = 0.7;
    let predicted = (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
    let overshoot = peak / step - 1.0;
    println!("overshoot {overshoot} predicted {predicted}");
    assert!(
        (overshoot - predicted).abs() <= 0.1 * predicted,
        "overshoot {overshoot}, zeta = 0.7 predicts {predicted}"
    );
    let end = nominal_tcp(&sim).translation.vector - target.translation.vector;
    assert!(end.norm() < 0.01, "settled {end:?} from the setpoint");
}

/// The campaign's approach orientation for sphere `sphere` (the cup's axis tilted so that the
/// whole sweep stays clear of singularities).
fn approach_orientation(sim: &Simulator, sphere: usize) -> nalgebra::Rotation3<f64> {
    let config = config();
    let model = &sim.cell().nominal;
    let (_, arm) = model.arm_angle(&config.process.home_joints).unwrap();
    let grid = selfcal::campaign::sweep::ordered(&config.process.sweep, None);
    let centre = config.cell.sphere_centres[sphere];
    selfcal::campaign::sweep::approach_orientation(model, &centre, 40.0, &grid, arm)
        .expect("sphere 1 has an approach")
}

/// Joints with the coupling `height` mm back along its axis from sphere `sphere`'s configured
/// centre, `lateral` mm off the axis along the tool x axis (nominal view), arm angle 0, in the
/// home posture's configuration.
fn above_sphere(sim: &Simulator, sphere: usize, lateral: f64, height: f64) -> (JointVector, Pose) {
    let config = config();
    let rotation = approach_orientation(sim, sphere);
    let centre =
        config.cell.sphere_centres[sphere] + rotation * Vector3::new(lateral, 0.0, -height);
    let pose = Pose::from_parts(Translation3::from(centre), rotation);
    let model = &sim.cell().nominal;
    let (_, arm) = model.arm_angle(&config.process.home_joints).unwrap();
    (
        model
            .inverse(&pose, 0.0, arm)
            .expect("the approach pose is reachable"),
        pose,
    )
}

/// Moving-average window of the force the trigger looks at [cycles].
const FORCE_WINDOW: usize = 20;

struct Approach {
    /// Setpoint travel past the TCP's position at the first touch when the averaged force
    /// crossed the trigger [mm].
    setpoint_penetration: f64,
    /// Setpoint at the crossing.
    setpoint: Pose,
}

/// Moves along the cup's axis at `speed` mm/s with stiffness (50, 50, 100) until the averaged
/// force against the motion exceeds `trigger` N.
fn approach(sim: &mut Simulator, start: Pose, psi: f64, speed: f64, trigger: f64) -> Approach {
    let impedance = Impedance {
        translational: Vector3::new(50.0, 50.0, 100.0),
        rotational: 150.0,
        damping_ratio: 0.7,
    };
    let axis = start.rotation * Vector3::z();
    let mut window = std::collections::VecDeque::new();
    let mut touch: Option<f64> = None;
    let dt = sim.cell().step_s;
    for cycle in 0..20_000 {
        let setpoint = Translation3::from(axis * (speed * dt * cycle as f64)) * start;
        sim.step(&cartesian(setpoint, psi, impedance));
        let truth = sim.ground_truth();
        let centre = truth.spheres[0].unwrap();
        if touch.is_none() && sim.state().external_force.norm() > 0.0 {
            let ahead = (centre - truth.tcp.translation.vector).dot(&axis);
            if ahead <= 0.0 || truth.coupling != CouplingState::Free {
                // Where the controller sees its TCP when the cup meets the sphere.
                touch = Some(nominal_tcp(sim).translation.vector.dot(&axis));
            }
        }
        window.push_back(-sim.state().external_force.dot(&axis));
        if window.len() > FORCE_WINDOW {
            window.pop_front();
        }
        let mean = window.iter().sum::<f64>() / window.len() as f64;
        if mean > trigger {
            let touch = touch.expect("the force rose before any contact");
            return Approach {
                setpoint_penetration: setpoint.translation.vector.dot(&axis) - touch,
                setpoint,
            };
        }
    }
    panic!("no contact");
}

#[test]
fn the_contact_force_crosses_the_trigger_when_the_spring_predicts() {
    let mut sim = simulator(Scenario::default());
    let (q, start) = above_sphere(&sim, 0, 0.0, 40.0);
    sim.place(q);
    let result = approach(&mut sim, start, 0.0, 25.0, 7.5);
    let predicted = 100.0 * result.setpoint_penetration * 1e-3;
    println!(
        "penetration {} predicted force {predicted}",
        result.setpoint_penetration
    );
    assert!(
        (predicted / 7.5 - 1.0).abs() <= 0.1,
        "stiffness x penetration = {predicted} N at the crossing"
    );
}

#[test]
fn a_five_millimetre_approach_error_self_centres() {
    let mut sim = simulator(Scenario::default());
    let (q, start) = above_sphere(&sim, 0, 5.0, 40.0);
    sim.place(q);
    let result = approach(&mut sim, start, 0.0, 25.0, 7.5);
    let settle = cartesian(result.setpoint, 0.0, Impedance::uniform(5.0, 150.0, 0.7));
    for _ in 0..5000 {
        sim.step(&settle);
    }
    let truth = sim.ground_truth();
    let error = (truth.tcp.translation.vector - truth.spheres[0].unwrap()).norm();
    println!("centring error {error} mm, {:?}", truth.coupling);
    assert_eq!(truth.coupling, CouplingState::Seated { sphere: 0 });
    assert!(error < 0.01, "true TCP {error} mm from the true centre");
}

/// Seats the coupling on sphere 1 (approach, trigger, 5 s settle) and returns the setpoint.
fn seated(sim: &mut Simulator) -> Pose {
    let (q, start) = above_sphere(sim, 0, 0.0, 40.0);
    sim.place(q);
    let result = approach(sim, start, 0.0, 25.0, 7.5);
    let settle = cartesian(result.setpoint, 0.0, Impedance::uniform(5.0, 150.0, 0.7));
    for _ in 0..5000 {
        sim.step(&settle);
    }
    assert_eq!(
        sim.ground_truth().coupling,
        CouplingState::Seated { sphere: 0 }
    );
    // Algorithm 2 sweeps about the point where the controller sees the coupled TCP.
    Pose::from_parts(nominal_tcp(sim).translation, result.setpoint.rotation)
}

fn true_centre_error(sim: &Simulator) -> f64 {
    let truth = sim.ground_truth();
    (truth.tcp.translation.vector - truth.spheres[0].unwrap()).norm()
}

/// One sweep pose: 2 s slewing the setpoint at 20 N/m, 1 s holding at 5 N/m. Returns the worst
/// true-TCP distance from the true centre over the hold and the nominal TCP's at its end.
fn sweep_pose(
    sim: &mut Simulator,
    centre: &Pose,
    from: (Vector3<f64>, f64),
    to: (Vector3<f64>, f64),
) -> (f64, f64) {
    let slew = 2000;
    for cycle in 1..=slew {
        let s = cycle as f64 / slew as f64;
        let angles = from.0 + (to.0 - from.0) * s;
        let psi = from.1 + (to.1 - from.1) * s;
        let rotation = rotation_xyz(angles.x, angles.y, angles.z) * centre.rotation;
        let setpoint = Pose::from_parts(centre.translation, rotation);
        sim.step(&cartesian(
            setpoint,
            psi,
            Impedance::uniform(20.0, 150.0, 0.7),
        ));
    }
    let rotation = rotation_xyz(to.0.x, to.0.y, to.0.z) * centre.rotation;
    let hold = cartesian(
        Pose::from_parts(centre.translation, rotation),
        to.1,
        Impedance::uniform(5.0, 150.0, 0.7),
    );
    let mut worst = 0.0f64;
    for _ in 0..1000 {
        sim.step(&hold);
        worst = worst.max(true_centre_error(sim));
    }
    let truth = sim.ground_truth();
    let nominal_error =
        (sim.cell().nominal.tcp_position(&truth.joints) - truth.spheres[0].unwrap()).norm();
    (worst, nominal_error)
}

#[test]
fn coupled_rotations_keep_the_true_tcp_on_the_true_centre() {
    let mut sim = simulator(Scenario::default());
    let centre = seated(&mut sim);
    let twenty = 20f64.to_radians();
    let mut previous = (Vector3::zeros(), 0.0);
    let mut nominal_errors = Vec::new();
    for axis in 0..4 {
        for sign in [1.0, -1.0] {
            let mut angles = Vector3::zeros();
            let mut psi = 0.0;
            if axis < 3 {
                angles[axis] = sign * twenty;
            } else {
                psi = sign * twenty;
            }
            let (worst, nominal) = sweep_pose(&mut sim, &centre, previous, (angles, psi));
            previous = (angles, psi);
            assert!(
                worst < 0.01,
                "axis {axis} sign {sign}: true TCP {worst} mm off the true centre"
            );
            let reached = arm_angle(&sim);
            assert!(
                (reached - psi).abs() < 0.5f64.to_radians(),
                "arm angle {reached}, commanded {psi}"
            );
            nominal_errors.push(nominal);
        }
    }
    assert_eq!(
        sim.ground_truth().coupling,
        CouplingState::Seated { sphere: 0 },
        "the magnet held"
    );
    // The nominal model, for the same joints, is off by the model error, and by a different
    // amount at each pose: the signal calibration fits.
    let (low, high) = nominal_errors
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), e| (l.min(*e), h.max(*e)));
    println!("nominal TCP error at the poses: {low:.3} .. {high:.3} mm");
    assert!(
        low > 0.1 && high - low > 0.05,
        "nominal errors {nominal_errors:?}"
    );
}

#[test]
fn the_magnet_holds_below_its_pull_and_a_harder_pull_decouples() {
    let mut sim = simulator(Scenario::default());
    let centre = seated(&mut sim);
    let up = |mm: f64| {
        Pose::from_parts(
            Translation3::new(0.0, 0.0, mm) * centre.translation,
            centre.rotation,
        )
    };
    // 500 N/m x 40 mm = 20 N, below the 26.5 N magnet.
    let gentle = cartesian(up(40.0), 0.0, Impedance::uniform(500.0, 150.0, 0.7));
    for _ in 0..2000 {
        sim.step(&gentle);
    }
    assert_eq!(
        sim.ground_truth().coupling,
        CouplingState::Seated { sphere: 0 }
    );
    let pull = sim.state().external_force.z;
    assert!(
        (pull + 20.0).abs() < 1.5,
        "the seat holds the 20 N pull: measured {pull} N"
    );
    // 1000 N/m x 40 mm = 40 N: off it comes.
    let hard = cartesian(up(40.0), 0.0, Impedance::uniform(1000.0, 150.0, 0.7));
    for _ in 0..2000 {
        sim.step(&hard);
    }
    assert_eq!(sim.ground_truth().coupling, CouplingState::Free);
    assert_eq!(sim.counters().pull_offs, 1);
    assert!(
        true_centre_error(&sim) > 10.0,
        "the coupling left the sphere"
    );
}

#[test]
fn the_nominal_model_error_over_125_configurations() {
    use rand::{RngExt, SeedableRng};
    let sim = simulator(Scenario::default());
    let mut rng = rand::rngs::StdRng::seed_from_u64(125);
    let limits = &sim.cell().nominal.limits;
    let mut errors = Vec::new();
    while errors.len() < 125 {
        let q = JointVector::from_fn(|i, _| rng.random_range(-0.8..0.8) * limits.position[i]);
        let nominal = sim.cell().nominal.tcp_position(&q);
        let truth = sim.cell().true_robot.tcp_position(&q);
        errors.push((nominal - truth).norm());
    }
    let mean = errors.iter().sum::<f64>() / 125.0;
    let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / 124.0).sqrt();
    let min = errors.iter().cloned().fold(f64::MAX, f64::min);
    let max = errors.iter().cloned().fold(0.0, f64::max);
    println!(
        "nominal vs true (Table 6), 125 configurations: mean {mean:.3} std {std:.3} min {min:.3} max {max:.3} mm"
    );
    println!("paper Table 5, nominal row:                     mean 1.403 max 2.381 mm");
    // The Table 6 model differs from the nominal one by about a millimetre: the same order as
    // the paper's nominal error (which also holds its frames' errors).
    assert!(mean > 0.3 && mean < 3.0 && max < 6.0);
}

fn scenario(text: &str) -> Scenario {
    Scenario::parse(text, std::path::Path::new("test.toml")).expect("valid scenario")
}

/// A scripted run (approach, seat, a few sweep poses, pull-off) hashed over every state field.
fn run_digest(seed: u64) -> u64 {
    use std::hash::{Hash, Hasher};
    let config = config();
    let scenario = Scenario::default();
    let cell = Cell::new(&config, &scenario);
    let mut sim = Simulator::new(cell, scenario, seed, config.process.home_joints).unwrap();
    let centre = seated(&mut sim);
    sweep_pose(
        &mut sim,
        &centre,
        (Vector3::zeros(), 0.0),
        (Vector3::new(0.2, -0.1, 0.3), 0.2),
    );
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    let mut feed = |sim: &Simulator| {
        let s = sim.state();
        for v in s
            .measured_joints
            .iter()
            .chain(s.measured_torque.iter())
            .chain(s.external_torque.iter())
        {
            v.to_bits().hash(&mut hasher);
        }
        for v in s.external_force.iter().chain(s.external_moment.iter()) {
            v.to_bits().hash(&mut hasher);
        }
        s.time.to_bits().hash(&mut hasher);
        s.sequence.hash(&mut hasher);
    };
    let pull = cartesian(
        Translation3::new(0.0, 0.0, 50.0) * centre,
        0.0,
        Impedance::uniform(1000.0, 150.0, 0.7),
    );
    for _ in 0..3000 {
        sim.step(&pull);
        feed(&sim);
    }
    hasher.finish()
}

#[test]
fn the_same_seed_gives_bit_identical_streams() {
    assert_eq!(run_digest(11), run_digest(11));
    assert_ne!(run_digest(11), run_digest(12));
}

#[test]
fn fault_sphere_missing_gives_no_contact() {
    let mut sim = simulator(scenario(
        "[[fault]]\nkind = \"sphere_missing\"\nsphere = 1\n",
    ));
    let (q, start) = above_sphere(&sim, 0, 0.0, 40.0);
    sim.place(q);
    let impedance = Impedance {
        translational: Vector3::new(50.0, 50.0, 100.0),
        rotational: 150.0,
        damping_ratio: 0.7,
    };
    // 60 mm of travel at 25 mm/s, well past where the sphere would be.
    for cycle in 0..2400 {
        let setpoint = Translation3::new(0.0, 0.0, -0.025 * cycle as f64) * start;
        sim.step(&cartesian(setpoint, 0.0, impedance));
        assert!(
            sim.state().external_force.norm() < 2.0,
            "a force with no sphere"
        );
    }
    assert!(sim.ground_truth().spheres[0].is_none());
    assert_eq!(sim.counters().seatings, 0);
}

#[test]
fn fault_sphere_displaced_moves_the_contact() {
    let mut sim = simulator(scenario(
        "[[fault]]\nkind = \"sphere_displaced\"\nsphere = 1\noffset_mm = [2.0, 0.0, -3.0]\n",
    ));
    seated(&mut sim);
    let truth = sim.ground_truth();
    let centre = truth.spheres[0].unwrap();
    assert!(
        (centre - config().cell.sphere_centres[0] - Vector3::new(2.0, 0.0, -3.0)).norm() < 1e-12
    );
    assert!(
        (truth.tcp.translation.vector - centre).norm() < 0.01,
        "seated on the displaced sphere"
    );
}

#[test]
fn fault_approach_offset_is_the_campaigns_to_apply() {
    let s = scenario(
        "[[fault]]\nkind = \"approach_offset\"\nsphere = 2\noffset_mm = [5.0, 0.0, 0.0]\n",
    );
    assert_eq!(s.approach_offset(1), Some([5.0, 0.0, 0.0]));
    assert_eq!(s.approach_offset(0), None);
    // The spheres stay where Table 1 puts them.
    let sim = simulator(s);
    assert_eq!(
        sim.ground_truth().spheres,
        config().cell.sphere_centres.map(Some)
    );
}

#[test]
fn fault_coupling_slip_at_a_hold_unseats_the_coupling() {
    let mut sim = simulator(scenario(
        "[[fault]]\nkind = \"coupling_slip\"\nat_hold = 2\n",
    ));
    let centre = seated(&mut sim);
    let a = (Vector3::new(0.1, 0.0, 0.0), 0.0);
    let b = (Vector3::new(-0.1, 0.0, 0.0), 0.0);
    let (first, _) = sweep_pose(&mut sim, &centre, (Vector3::zeros(), 0.0), a);
    assert!(first < 0.01, "hold 1 is clean");
    assert_eq!(sim.counters().holds, 1);
    let (second, _) = sweep_pose(&mut sim, &centre, a, b);
    assert_eq!(sim.counters().slips, 1);
    assert_eq!(sim.counters().holds, 2);
    assert!(
        second > 1.0,
        "the slip moved the TCP {second} mm off the centre"
    );
}

#[test]
fn fault_force_spike_shows_in_the_measured_force_at_its_time() {
    let mut sim = simulator(scenario(
        "[[fault]]\nkind = \"force_spike\"\nat_s = 0.5\nforce_n = [0.0, 0.0, 30.0]\nduration_ms = 10.0\n",
    ));
    let hold = cartesian(
        nominal_tcp(&sim),
        arm_angle(&sim),
        Impedance::uniform(500.0, 150.0, 0.7),
    );
    let mut spike_cycles = Vec::new();
    for _ in 0..1000 {
        sim.step(&hold);
        if sim.state().external_force.z > 20.0 {
            spike_cycles.push(sim.state().time);
        }
    }
    assert_eq!(spike_cycles.len(), 10, "{spike_cycles:?}");
    assert!((spike_cycles[0] - 0.501).abs() < 1e-9);
}

#[test]
fn fault_joint_limit_stops_the_arm_short_of_the_pose() {
    let mut sim = simulator(scenario(
        "[[fault]]\nkind = \"joint_limit\"\njoint = 1\nlimit_deg = 10.0\n",
    ));
    let mut target = config().process.home_joints;
    target[0] = 30f64.to_radians();
    let command = Command {
        mode: CommandMode::JointPosition,
        joints: target,
        ..Command::default()
    };
    for _ in 0..3000 {
        sim.step(&command);
    }
    let q1 = sim.state().measured_joints[0];
    assert!(
        (q1 - 10f64.to_radians()).abs() < 1e-4,
        "joint 1 at {} deg",
        q1.to_degrees()
    );
}

#[test]
fn fault_protective_stop_freezes_the_arm_and_reports_it() {
    use selfcal::hal::SafetyState;
    let mut sim = simulator(scenario(
        "[[fault]]\nkind = \"protective_stop\"\nat_s = 0.2\nduration_s = 0.3\n",
    ));
    let mut target = config().process.home_joints;
    target[0] = 0.5;
    let command = Command {
        mode: CommandMode::JointPosition,
        joints: target,
        ..Command::default()
    };
    let mut frozen_at = None;
    for _ in 0..1000 {
        sim.step(&command);
        let state = sim.state();
        let t = state.time;
        if (0.2..0.5).contains(&(t - 1e-9)) {
            assert_eq!(state.safety, SafetyState::ProtectiveStop, "at {t}");
            let q = sim.ground_truth().joints;
            assert_eq!(
                *frozen_at.get_or_insert(q),
                q,
                "the arm moved during the stop"
            );
        } else {
            assert_eq!(state.safety, SafetyState::Normal, "at {t}");
        }
    }
    assert_eq!(sim.counters().protective_stops, 1);
    assert!(
        (sim.ground_truth().joints[0] - 0.5).abs() < 1e-3,
        "it resumes after the stop"
    );
}

#[test]
fn fault_dropped_and_late_cycles_reach_the_backend() {
    use selfcal::hal::{Backend, BackendError, sim::SimBackend};
    use std::time::Duration;
    let sim = simulator(scenario(
        "[[fault]]\nkind = \"dropped_cycles\"\nprobability = 0.1\n[[fault]]\nkind = \"late_cycles\"\nprobability = 0.1\ndelay_ms = 5.0\n",
    ));
    let mut backend = SimBackend::new(sim, false);
    let (mut timeouts, mut delivered) = (0, 0);
    let mut last_sequence = 0;
    let mut gaps = 0;
    for _ in 0..10_000 {
        match backend.receive(Duration::from_millis(2)) {
            Ok(state) => {
                delivered += 1;
                if state.sequence != last_sequence + 1 {
                    gaps += 1;
                }
                last_sequence = state.sequence;
            }
            Err(BackendError::Timeout(_)) => timeouts += 1,
            Err(other) => panic!("{other}"),
        }
        backend.send(&Command::default()).unwrap();
    }
    let counters = backend.simulator().counters();
    // Dropped cycles, and late ones beyond the 2 ms deadline, are timeouts; the sequence shows
    // the gap after each.
    assert_eq!(
        timeouts as u64,
        counters.dropped_cycles + counters.late_cycles
    );
    assert!(
        (800..1200).contains(&counters.dropped_cycles),
        "{counters:?}"
    );
    assert!((700..1100).contains(&counters.late_cycles), "{counters:?}");
    assert_eq!(delivered + timeouts, 10_000);
    assert!(gaps > 0);
}

#[test]
fn every_scenario_file_in_sim_parses() {
    let mut count = 0;
    for entry in std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/sim")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let scenario = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                !scenario.description.is_empty(),
                "{} says what it does",
                path.display()
            );
            count += 1;
        }
    }
    assert!(count >= 10);
    let paper = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sim/paper.toml"
    )))
    .unwrap();
    assert_eq!(
        Scenario {
            description: String::new(),
            ..paper
        },
        Scenario::default(),
        "paper.toml is the defaults"
    );
}
