//! Cost of one simulated cycle: coupled and holding, and moving (a slewing setpoint, so the
//! null-space target is re-solved every cycle).

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Translation3, Vector3};
use selfcal::config::Config;
use selfcal::hal::{Command, CommandMode, Impedance};
use selfcal::model::Pose;
use selfcal::sim::{Cell, CouplingState, Scenario, Simulator, rotation_xyz};

fn command(pose: Pose, arm_angle: f64, impedance: Impedance) -> Command {
    Command {
        mode: CommandMode::CartesianImpedance,
        pose,
        arm_angle,
        impedance,
        ..Command::default()
    }
}

/// A simulator seated on sphere 1 after the paper's approach, and its coupled setpoint.
fn seated() -> (Simulator, Pose) {
    let config = Config::paper_default().expect("built-in configuration");
    let scenario = Scenario::default();
    let cell = Cell::new(&config, &scenario);
    let home = config.process.home_joints;
    let mut sim = Simulator::new(cell, scenario, 1, home).expect("home is inside the limits");
    let above = config.cell.sphere_centres[0] + Vector3::new(0.0, 0.0, 40.0);
    let start = Pose::from_parts(
        Translation3::from(above),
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
    assert_eq!(
        sim.ground_truth().coupling,
        CouplingState::Seated { sphere: 0 }
    );
    let tcp = sim.cell().nominal.tcp(&sim.ground_truth().joints);
    (sim, Pose::from_parts(tcp.translation, setpoint.rotation))
}

fn bench(c: &mut Criterion) {
    let (mut sim, centre) = seated();
    let hold = command(centre, 0.0, Impedance::uniform(5.0, 150.0, 0.7));
    c.bench_function("sim cycle, coupled and holding", |b| {
        b.iter(|| {
            sim.step(std::hint::black_box(&hold));
        })
    });
    let (mut sim, centre) = seated();
    let mut cycle = 0u64;
    c.bench_function("sim cycle, coupled and moving", |b| {
        b.iter(|| {
            // A slow back-and-forth reorientation, never repeating a setpoint.
            cycle += 1;
            let angle = 0.3 * ((cycle as f64) * 1e-4).sin();
            let pose = Pose::from_parts(
                centre.translation,
                rotation_xyz(angle, 0.0, 0.0) * centre.rotation,
            );
            sim.step(std::hint::black_box(&command(
                pose,
                angle,
                Impedance::uniform(20.0, 150.0, 0.7),
            )));
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
