//! Steps the simulator N cycles coupled on sphere 1, holding or moving, for counting
//! instructions with callgrind (stable on a shared machine, unlike wall time):
//!
//! ```text
//! cargo build --release --example sim_calls
//! valgrind --tool=callgrind --callgrind-out-file=/tmp/sim.out target/release/examples/sim_calls hold 20000
//! callgrind_annotate /tmp/sim.out | head -40
//! ```
//! Run it with N = 0 too: the difference of the two totals, over N, is the cost of one cycle.

use nalgebra::{Translation3, Vector3};
use selfcal::config::Config;
use selfcal::hal::{Command, CommandMode, Impedance};
use selfcal::model::Pose;
use selfcal::sim::{Cell, Scenario, Simulator, rotation_xyz};

fn command(pose: Pose, arm_angle: f64, impedance: Impedance) -> Command {
    Command {
        mode: CommandMode::CartesianImpedance,
        pose,
        arm_angle,
        impedance,
        ..Command::default()
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let which = args.next().unwrap_or_else(|| "hold".to_owned());
    let cycles: usize = args.next().and_then(|n| n.parse().ok()).unwrap_or(20_000);
    let config = Config::paper_default().expect("built-in configuration");
    let scenario = Scenario::default();
    let cell = Cell::new(&config, &scenario);
    let home = config.process.home_joints;
    let mut sim = Simulator::new(cell, scenario, 1, home).expect("home is inside the limits");
    let start = Pose::from_parts(
        Translation3::from(config.cell.sphere_centres[0] + Vector3::new(0.0, 0.0, 40.0)),
        rotation_xyz(0.0, std::f64::consts::PI, 0.0),
    );
    let (_, arm) = sim
        .cell()
        .nominal
        .arm_angle(&home)
        .expect("home is regular");
    let q = sim
        .cell()
        .nominal
        .inverse(&start, 0.0, arm)
        .expect("reachable");
    sim.place(q);
    let contact = Impedance {
        translational: Vector3::new(50.0, 50.0, 100.0),
        rotational: 150.0,
        damping_ratio: 0.7,
    };
    let mut setpoint = start;
    for cycle in 0..10_000 {
        setpoint = Translation3::new(0.0, 0.0, -0.025 * cycle as f64) * start;
        sim.step(&command(setpoint, 0.0, contact));
        if sim.state().external_force.z > 7.5 {
            break;
        }
    }
    let settle = command(setpoint, 0.0, Impedance::uniform(5.0, 150.0, 0.7));
    for _ in 0..5000 {
        sim.step(&settle);
    }
    let tcp = sim.cell().nominal.tcp(&sim.ground_truth().joints);
    for cycle in 0..cycles {
        let command = if which == "move" {
            let angle = 0.3 * ((cycle as f64) * 1e-4).sin();
            let pose = Pose::from_parts(
                tcp.translation,
                rotation_xyz(angle, 0.0, 0.0) * setpoint.rotation,
            );
            command(pose, angle, Impedance::uniform(20.0, 150.0, 0.7))
        } else {
            command(
                Pose::from_parts(tcp.translation, setpoint.rotation),
                0.0,
                Impedance::uniform(5.0, 150.0, 0.7),
            )
        };
        sim.step(std::hint::black_box(&command));
    }
    println!("{:?}", sim.ground_truth().coupling);
}
