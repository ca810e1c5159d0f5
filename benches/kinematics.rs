//! Forward and inverse kinematics and the Jacobians, on seeded random joint vectors inside the
//! limits. Run: `cargo bench --bench kinematics`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use selfcal::model::{IIWA7_PAPER_TABLE6, JOINTS, JointVector, MdhChain, Pose, RobotModel};

/// A fixed pool of joint vectors inside the limits, from a small xorshift generator (the bench
/// needs no cryptographic randomness, only the same inputs every run).
fn joint_pool(count: usize) -> Vec<JointVector> {
    let limits = selfcal::model::JointLimits::iiwa7().position;
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..count)
        .map(|_| JointVector::from_fn(|i, _| (2.0 * next() - 1.0) * limits[i % JOINTS]))
        .collect()
}

/// A power of two, so the next index is a mask, not a division (which alone costs about as
/// much as a tenth of an FK call).
const POOL: usize = 1024;
/// Solvable targets taken from the pool (a few of its vectors are singular).
const CASES: usize = 512;

fn kinematics(c: &mut Criterion) {
    let nominal = RobotModel::iiwa7_nominal();
    let truth = nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    let pool = joint_pool(POOL);
    let mut cases: Vec<(Pose, Pose, f64, selfcal::model::ArmConfig)> = pool
        .iter()
        .filter_map(|q| {
            let (psi, config) = nominal.arm_angle(q).ok()?;
            Some((nominal.chain.flange(q), truth.tcp(q), psi, config))
        })
        .collect();
    assert!(
        cases.len() >= CASES,
        "only {} solvable targets in the pool",
        cases.len()
    );
    cases.truncate(CASES);

    let mut i = 0;
    c.bench_function("fk_flange_nominal", |b| {
        b.iter(|| {
            i = (i + 1) & (POOL - 1);
            black_box(nominal.chain.flange(black_box(&pool[i])))
        })
    });
    c.bench_function("fk_tcp_world_table6", |b| {
        b.iter(|| {
            i = (i + 1) & (POOL - 1);
            black_box(truth.tcp(black_box(&pool[i])))
        })
    });
    c.bench_function("ik_closed_form", |b| {
        b.iter(|| {
            i = (i + 1) & (CASES - 1);
            let (flange, _, psi, config) = &cases[i];
            black_box(nominal.arm.solve(black_box(flange), *psi, *config))
        })
    });
    c.bench_function("ik_closed_form_all_8", |b| {
        b.iter(|| {
            i = (i + 1) & (CASES - 1);
            let (flange, _, psi, _) = &cases[i];
            black_box(nominal.arm.solve_all(black_box(flange), *psi))
        })
    });
    c.bench_function("arm_angle", |b| {
        b.iter(|| {
            i = (i + 1) & (POOL - 1);
            black_box(nominal.arm_angle(black_box(&pool[i])))
        })
    });
    c.bench_function("arm_angle_intervals", |b| {
        b.iter(|| {
            i = (i + 1) & (CASES - 1);
            let (flange, _, _, config) = &cases[i];
            black_box(nominal.arm.arm_angle_intervals(black_box(flange), *config))
        })
    });
    c.bench_function("ik_refined_table6", |b| {
        b.iter(|| {
            i = (i + 1) & (CASES - 1);
            let (_, tcp, psi, config) = &cases[i];
            black_box(truth.inverse(black_box(tcp), *psi, *config))
        })
    });
    c.bench_function("jacobian_joints", |b| {
        b.iter(|| {
            i = (i + 1) & (POOL - 1);
            black_box(truth.joint_jacobian(black_box(&pool[i])))
        })
    });
    c.bench_function("jacobian_parameters", |b| {
        b.iter(|| {
            i = (i + 1) & (POOL - 1);
            black_box(truth.parameter_jacobian(black_box(&pool[i])))
        })
    });
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
