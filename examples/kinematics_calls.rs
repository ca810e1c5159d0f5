//! Calls one kinematics function N times on seeded joint vectors, for counting instructions
//! with callgrind (stable on a shared machine, unlike wall time):
//!
//! ```text
//! cargo build --release --example kinematics_calls
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/kinematics_calls fk 0
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/kinematics_calls fk 100000
//! ```
//! The difference of the two totals ("Collected"), over N, is the cost of one call.

use std::hint::black_box;

use selfcal::model::{JOINTS, JointLimits, JointVector, RobotModel};

fn main() {
    let mut args = std::env::args().skip(1);
    let which = args.next().unwrap_or_else(|| "fk".to_owned());
    let calls: usize = args.next().and_then(|n| n.parse().ok()).unwrap_or(100_000);
    let model = RobotModel::iiwa7_nominal();
    let limits = JointLimits::iiwa7().position;
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let pool: Vec<JointVector> = (0..1024)
        .map(|_| JointVector::from_fn(|i, _| (2.0 * uniform() - 1.0) * limits[i % JOINTS]))
        .collect();
    let targets: Vec<_> = pool
        .iter()
        .filter_map(|q| {
            model
                .arm_angle(q)
                .ok()
                .map(|(psi, c)| (model.chain.flange(q), psi, c))
        })
        .collect();
    let mut checksum = 0.0;
    for i in 0..calls {
        match which.as_str() {
            "fk" => {
                checksum += black_box(model.chain.flange(black_box(&pool[i % pool.len()])))
                    .translation
                    .x
            }
            "ik" => {
                let (flange, psi, config) = &targets[i % targets.len()];
                if let Ok(q) = black_box(model.arm.solve(black_box(flange), *psi, *config)) {
                    checksum += q[0];
                }
            }
            "jacobian" => {
                checksum +=
                    black_box(model.joint_jacobian(black_box(&pool[i % pool.len()])))[(0, 0)]
            }
            other => {
                eprintln!("unknown function {other:?}: fk, ik or jacobian");
                std::process::exit(2);
            }
        }
    }
    println!("{which} x {calls}: checksum {checksum}");
}
