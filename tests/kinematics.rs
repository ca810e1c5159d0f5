//! Kinematics against golden values, round trips and finite differences.
//!
//! Golden values are copied from the reference cell file (`reference/iiwa7_cell.toml`,
//! computed independently with Pybotics): the nominal flange position in the base frame.

// The golden poses keep every digit the 50-digit generator printed.
#![allow(clippy::excessive_precision)]

mod common;
use common::runner;

use std::cell::Cell;
use std::f64::consts::PI;

use nalgebra::{Rotation3, Translation3, Vector3};
use proptest::prelude::*;
use selfcal::model::ik::{ArmConfig, IkError, SINGULARITY_TOLERANCE, Singularity};
use selfcal::model::jacobian::{PARAMETERS, mdh_column};
use selfcal::model::{
    IIWA7_NOMINAL, IIWA7_PAPER_TABLE6, JOINTS, JointLimits, JointVector, MdhChain, Pose,
    RobotModel, rotation_vector,
};

const GOLDEN_ZERO: [f64; 3] = [0.0, 0.0, 1266.0];
const GOLDEN_DEG: [f64; JOINTS] = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0];
const GOLDEN_DEG_FLANGE: [f64; 3] = [43.85223145, -42.58081113, 1178.0638748];

/// Joint vectors inside the iiwa's limits.
fn joints_inside_limits() -> impl Strategy<Value = JointVector> {
    let limits = JointLimits::iiwa7().position;
    limits.map(|l| -l..=l).prop_map(JointVector::from)
}

/// Flange poses of the nominal chain at 50 digits (`scripts/golden_fk.py`, mpmath): rows of
/// `[R | p]`.
const GOLDEN_POSES: [([f64; JOINTS], [[f64; 4]; 3]); 2] = [
    (
        [
            10.0 * PI / 180.0,
            20.0 * PI / 180.0,
            30.0 * PI / 180.0,
            40.0 * PI / 180.0,
            50.0 * PI / 180.0,
            60.0 * PI / 180.0,
            70.0 * PI / 180.0,
        ],
        [
            [
                -0.85694498917058001655,
                -0.50882098423559777364,
                -0.082137029024381324287,
                43.852231450802891088,
            ],
            [
                0.35471361731578279946,
                -0.69784724543155774374,
                0.62224390051999674277,
                -42.580811132798086634,
            ],
            [
                -0.37392985334977854786,
                0.50409366991175833617,
                0.77850243206345112691,
                1178.0638748029707463,
            ],
        ],
    ),
    (
        [0.5, -1.2, 2.1, -1.9, 0.3, 1.7, -2.9],
        [
            [
                -0.079969992275099932148,
                0.34374310235321148077,
                0.9356524354268042159,
                -320.92780994988317958,
            ],
            [
                0.90227768492875412548,
                0.42392566468003708236,
                -0.07862575980680034491,
                122.68525657221902147,
            ],
            [
                -0.42367414319867144522,
                0.83793061193047383255,
                -0.34405306273116259887,
                216.62640579509134695,
            ],
        ],
    ),
];

#[test]
fn golden_flange_positions_from_the_reference_file() {
    let chain = MdhChain::iiwa7_nominal();
    let check = |q: JointVector, expected: [f64; 3], printed_precision: f64| {
        let p = chain.flange(&q).translation.vector;
        for i in 0..3 {
            assert!(
                (p[i] - expected[i]).abs() <= printed_precision,
                "axis {i}: {} against {}",
                p[i],
                expected[i]
            );
        }
    };
    check(JointVector::zeros(), GOLDEN_ZERO, 1e-9);
    // The reference prints 8 decimals (7 for z): agreement to half a unit of the last digit.
    check(
        JointVector::from(GOLDEN_DEG.map(f64::to_radians)),
        GOLDEN_DEG_FLANGE,
        5e-8,
    );
}

#[test]
fn golden_flange_poses_to_1e9_mm() {
    let chain = MdhChain::iiwa7_nominal();
    for (q, expected) in GOLDEN_POSES {
        let pose = chain.flange(&JointVector::from(q)).to_homogeneous();
        for r in 0..3 {
            assert!(
                (pose[(r, 3)] - expected[r][3]).abs() < 1e-9,
                "position row {r}"
            );
            for c in 0..3 {
                assert!(
                    (pose[(r, c)] - expected[r][c]).abs() < 1e-12,
                    "rotation ({r}, {c})"
                );
            }
        }
    }
}

#[test]
fn golden_tcp_with_base_and_tool() {
    // World->base is a pure translation and rotation: the TCP must move with it exactly.
    let mut model = RobotModel::iiwa7_nominal();
    model.base = Pose::from_parts(
        Translation3::new(-450.0, 130.0, -150.0),
        Rotation3::from_euler_angles(0.0, 0.0, 0.5),
    );
    model.tool = Vector3::new(35.0, 0.0, 95.0);
    let q = JointVector::from(GOLDEN_POSES[1].0);
    let [row0, row1, row2] = GOLDEN_POSES[1].1;
    let rotation = nalgebra::Matrix3::new(
        row0[0], row0[1], row0[2], row1[0], row1[1], row1[2], row2[0], row2[1], row2[2],
    );
    let flange_position = Vector3::new(row0[3], row1[3], row2[3]);
    let expected = model.base * nalgebra::Point3::from(flange_position + rotation * model.tool);
    assert!((model.tcp_position(&q) - expected.coords).norm() < 1e-9);
}

fn max_abs_difference(a: &JointVector, b: &JointVector) -> f64 {
    (a - b).abs().max()
}

#[test]
fn closed_form_round_trip_on_100k_joint_vectors() {
    closed_form_round_trip(100_000, 0x05e1_fca1);
}

/// The long run: `cargo test --release --test kinematics -- --ignored`.
#[test]
#[ignore = "5,000,000 samples: run by hand, figures in the issue notes"]
fn closed_form_round_trip_on_5m_joint_vectors() {
    closed_form_round_trip(5_000_000, 0x0bad_5eed);
}

fn closed_form_round_trip(cases: u32, seed: u64) {
    let model = RobotModel::iiwa7_nominal();
    let arm = &model.arm;
    let singular = Cell::new(0u32);
    let ill_conditioned = Cell::new(0u32);
    let worst = Cell::new(0.0f64);
    runner(cases, seed)
        .run(&joints_inside_limits(), |q| {
            let flange = model.chain.flange(&q);
            match arm.arm_angle(&q) {
                Ok((psi, config)) => {
                    let solved = arm
                        .solve(&flange, psi, config)
                        .map_err(|e| TestCaseError::fail(format!("{e} for {q:?}")))?;
                    let error = max_abs_difference(&solved, &q);
                    // Within 1e-4 of a singularity the joints are determined by the pose only
                    // to about 1e-16 over the product of the small sines (two near
                    // singularities compound); there the pose itself must be reproduced.
                    let smallest_sine = [1, 3, 5]
                        .map(|j| q[j].sin().abs())
                        .into_iter()
                        .fold(1.0, f64::min);
                    if smallest_sine > 1e-4 {
                        worst.set(worst.get().max(error));
                        prop_assert!(error < 1e-9, "joints off by {error} for {q:?}");
                    } else {
                        ill_conditioned.set(ill_conditioned.get() + 1);
                        let reached = model.chain.flange(&solved);
                        prop_assert!(
                            (reached.translation.vector - flange.translation.vector).norm() < 1e-9
                        );
                        prop_assert!(
                            rotation_vector(&(reached.rotation * flange.rotation.inverse())).norm()
                                < 1e-9
                        );
                    }
                    let all = arm.solve_all(&flange, psi).expect("reachable");
                    prop_assert!(
                        all.iter()
                            .any(|(c, s)| *c == config && max_abs_difference(s, &solved) < 1e-12),
                        "solve_all misses the solution"
                    );
                    for (_, other) in &all {
                        let reached = model.chain.flange(other);
                        prop_assert!(
                            (reached.translation.vector - flange.translation.vector).norm() < 1e-9
                        );
                        prop_assert!(model.limits.contains(other));
                    }
                }
                Err(IkError::NearSingular { singularity, .. }) => {
                    singular.set(singular.get() + 1);
                    let sine = match singularity {
                        Singularity::Shoulder => q[1].sin().abs(),
                        Singularity::Elbow => q[3].sin().abs(),
                        Singularity::Wrist => q[5].sin().abs(),
                        Singularity::ReferencePlane => 0.0,
                    };
                    prop_assert!(
                        sine < SINGULARITY_TOLERANCE,
                        "{singularity:?} flagged for {q:?}"
                    );
                }
                Err(other) => return Err(TestCaseError::fail(format!("{other} for {q:?}"))),
            }
            Ok(())
        })
        .unwrap();
    let (worst, singular, ill_conditioned) = (worst.get(), singular.get(), ill_conditioned.get());
    println!(
        "worst joint error {worst:.3e} rad; {singular} singular, {ill_conditioned} within 1e-4 of a singularity"
    );
    assert!(
        ill_conditioned <= cases / 500,
        "{ill_conditioned} samples near singularities: the test is weak"
    );
    assert!(
        singular <= cases / 10_000,
        "{singular} singular samples out of {cases}"
    );
}

#[test]
fn refined_ik_reaches_table6_targets_on_100k_joint_vectors() {
    refined_round_trip(100_000, 0x7ab1e6);
}

#[test]
#[ignore = "5,000,000 samples: run by hand, figures in the issue notes"]
fn refined_ik_reaches_table6_targets_on_5m_joint_vectors() {
    refined_round_trip(5_000_000, 0x0dd_ba11);
}

fn refined_round_trip(cases: u32, seed: u64) {
    let nominal = RobotModel::iiwa7_nominal();
    let truth = nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    let worst = Cell::new((0.0f64, 0.0f64));
    let singular = Cell::new(0u32);
    runner(cases, seed)
        .run(&joints_inside_limits(), |q| {
            let Ok((psi, config)) = truth.arm_angle(&q) else {
                return Ok(());
            };
            let target = truth.tcp(&q);
            let band = truth.singularity_tolerance();
            let solved = match truth.inverse(&target, psi, config) {
                Ok(solved) => solved,
                Err(IkError::NearSingular { .. }) => {
                    // Only inside (or at the edge of) the chain's singularity band.
                    let nearest = q[1].sin().abs().min(q[3].sin().abs()).min(q[5].sin().abs());
                    prop_assert!(nearest < 2.0 * band, "singular at {nearest} for {q:?}");
                    singular.set(singular.get() + 1);
                    return Ok(());
                }
                Err(e) => return Err(TestCaseError::fail(format!("{e} for {q:?}"))),
            };
            let reached = truth.tcp(&solved);
            let position = (reached.translation.vector - target.translation.vector).norm();
            let orientation =
                rotation_vector(&(reached.rotation * target.rotation.inverse())).norm();
            let w = worst.get();
            worst.set((w.0.max(position), w.1.max(orientation)));
            prop_assert!(position < 1e-9, "{position} mm for {q:?}");
            prop_assert!(orientation < 1e-9, "{orientation} rad for {q:?}");
            let (psi_solved, config_solved) = truth.arm_angle(&solved).expect("not singular");
            prop_assert_eq!(config_solved, config);
            // +pi and -pi are the same arm angle.
            let difference = (psi_solved - psi + PI).rem_euclid(2.0 * PI) - PI;
            prop_assert!(
                difference.abs() < 1e-9,
                "arm angle {psi_solved} against {psi}"
            );
            // Away from the shoulder and wrist singularities the solution is unique; next to
            // them a non-spherical (calibrated) joint group has several, all valid.
            if q[1].sin().abs() > 2.0 * band && q[5].sin().abs() > 2.0 * band {
                prop_assert!(max_abs_difference(&solved, &q) < 1e-8, "joints {solved:?}");
            }
            Ok(())
        })
        .unwrap();
    let worst = worst.get();
    let singular = singular.get();
    println!(
        "worst refined error {:.3e} mm, {:.3e} rad; {singular} in the singularity band",
        worst.0, worst.1
    );
    // The band is 0.11 deg around three singularities of joints spanning 240 deg: about 0.3%.
    assert!(
        singular <= cases / 200,
        "{singular} singular samples out of {cases}"
    );
}

/// Central-difference check of one Jacobian column: `relative` to the column's size, with an
/// absolute floor for columns that are (near) zero.
fn assert_column_close(analytic: &[f64], numeric: &[f64], what: &str) {
    let scale = analytic.iter().map(|x| x * x).sum::<f64>().sqrt();
    let error = analytic
        .iter()
        .zip(numeric)
        .map(|(a, n)| (a - n) * (a - n))
        .sum::<f64>()
        .sqrt();
    assert!(
        error <= 1e-6 * scale.max(1e-3),
        "{what}: analytic {analytic:?} numeric {numeric:?} (error {error:.3e}, scale {scale:.3e})"
    );
}

fn model_in_a_cell() -> RobotModel {
    let mut model = RobotModel::iiwa7_nominal().with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    model.base = Pose::from_parts(
        Translation3::new(-450.0, 130.0, -150.0),
        Rotation3::from_euler_angles(0.01, -0.02, 0.7),
    );
    model.tool = Vector3::new(35.0, -10.0, 95.0);
    model
}

#[test]
fn joint_jacobian_matches_central_differences() {
    let model = model_in_a_cell();
    runner(300, 11)
        .run(&joints_inside_limits(), |q| {
            let jacobian = model.joint_jacobian(&q);
            let h = 1e-6;
            for j in 0..JOINTS {
                let (mut plus, mut minus) = (q, q);
                plus[j] += h;
                minus[j] -= h;
                let (tp, tm) = (model.tcp(&plus), model.tcp(&minus));
                let linear = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                let angular = rotation_vector(&(tp.rotation * tm.rotation.inverse())) / (2.0 * h);
                let column = jacobian.column(j);
                assert_column_close(
                    &[column[0], column[1], column[2]],
                    linear.as_slice(),
                    &format!("linear, joint {}", j + 1),
                );
                assert_column_close(
                    &[column[3], column[4], column[5]],
                    angular.as_slice(),
                    &format!("angular, joint {}", j + 1),
                );
            }
            Ok(())
        })
        .unwrap();
}

/// The model with parameter `column` moved by `delta`.
fn perturbed(model: &RobotModel, column: usize, delta: f64) -> RobotModel {
    use selfcal::model::jacobian::{BASE_ROTATION_COLUMN, BASE_TRANSLATION_COLUMN, TOOL_COLUMN};
    let mut model = model.clone();
    if column < TOOL_COLUMN {
        let mut rows = *model.chain.rows();
        let mut row = rows[column / 4].to_array();
        row[column % 4] += delta;
        rows[column / 4] = selfcal::model::MdhRow::from_array(row);
        model = model.with_chain(MdhChain::new(rows));
    } else if column < BASE_TRANSLATION_COLUMN {
        model.tool[column - TOOL_COLUMN] += delta;
    } else if column < BASE_ROTATION_COLUMN {
        model.base.translation.vector[column - BASE_TRANSLATION_COLUMN] += delta;
    } else {
        let mut omega = Vector3::zeros();
        omega[column - BASE_ROTATION_COLUMN] = delta;
        let rotation = Rotation3::from_scaled_axis(omega);
        model.base = Pose::from_parts(
            Translation3::from(model.base.translation.vector),
            rotation * model.base.rotation,
        );
    }
    model
}

#[test]
fn parameter_jacobian_matches_central_differences() {
    let model = model_in_a_cell();
    runner(200, 12)
        .run(&joints_inside_limits(), |q| {
            let jacobian = model.parameter_jacobian(&q);
            let h = 1e-6;
            for column in 0..PARAMETERS {
                let plus = perturbed(&model, column, h).tcp_position(&q);
                let minus = perturbed(&model, column, -h).tcp_position(&q);
                let numeric = (plus - minus) / (2.0 * h);
                let analytic = jacobian.column(column);
                assert_column_close(
                    &[analytic[0], analytic[1], analytic[2]],
                    numeric.as_slice(),
                    &selfcal::model::jacobian::parameter_name(column),
                );
            }
            Ok(())
        })
        .unwrap();
    // Sanity: the MDH block is not trivially zero.
    let jacobian = model.parameter_jacobian(&JointVector::from(GOLDEN_POSES[1].0));
    assert!(jacobian.column(mdh_column(2, 3)).norm() > 0.5);
}

#[test]
fn unreachable_and_singular_targets_are_errors() {
    let model = RobotModel::iiwa7_nominal();
    let arm = &model.arm;
    let config = ArmConfig::ALL[0];
    let far = Pose::translation(2000.0, 0.0, 500.0);
    assert!(matches!(
        arm.solve(&far, 0.0, config),
        Err(IkError::OutOfReach { .. })
    ));
    let stretched = model
        .chain
        .flange(&JointVector::from([0.3, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0]));
    assert!(matches!(
        arm.solve(&stretched, 0.0, config),
        Err(IkError::NearSingular {
            singularity: Singularity::Elbow,
            ..
        })
    ));
    // Flange pointing up with its wrist centre 600 mm straight above the shoulder.
    let wrist_above_shoulder = Pose::translation(0.0, 0.0, 340.0 + 600.0 + 126.0);
    assert!(matches!(
        arm.solve(&wrist_above_shoulder, 0.0, config),
        Err(IkError::NearSingular {
            singularity: Singularity::ReferencePlane,
            ..
        })
    ));
    let q = JointVector::from([0.3, 0.5, 0.2, 1.0, 0.4, 1e-9, 0.1]);
    assert!(matches!(
        arm.arm_angle(&q),
        Err(IkError::NearSingular {
            singularity: Singularity::Wrist,
            ..
        })
    ));
    let mut nan = model
        .chain
        .flange(&JointVector::from([0.3, 0.5, 0.2, 1.0, 0.4, 0.6, 0.1]));
    assert!(matches!(
        arm.solve(&nan, f64::NAN, config),
        Err(IkError::NonFinite)
    ));
    nan.translation.vector.x = f64::NAN;
    assert!(matches!(
        arm.solve(&nan, 0.0, config),
        Err(IkError::NonFinite)
    ));
    assert!(matches!(
        arm.arm_angle(&JointVector::repeat(f64::NAN)),
        Err(IkError::NonFinite)
    ));
    let truth = model.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    assert!(matches!(
        truth.inverse(&Pose::translation(2000.0, 0.0, 500.0), 0.0, config),
        Err(IkError::OutOfReach { .. })
    ));
    let beyond_limits = truth.tcp(&JointVector::from([0.3, 0.5, 0.2, 1.0, 0.4, 0.6, 0.1]));
    // The same pose with joint 1 pushed past its limit by the arm angle: some psi must fail
    // on the limits, and the error names the joint.
    let failures = (0..72)
        .map(|i| -PI + i as f64 * PI / 36.0)
        .filter_map(|psi| truth.inverse(&beyond_limits, psi, ArmConfig::ALL[0]).err())
        .collect::<Vec<_>>();
    assert!(
        failures
            .iter()
            .any(|e| matches!(e, IkError::OutsideLimits { .. }))
    );
}

fn any_pose() -> impl Strategy<Value = (Pose, f64)> {
    (
        prop::array::uniform3(-1500.0..1500.0f64),
        prop::array::uniform3(-PI..PI),
        -PI..PI,
    )
        .prop_map(|(p, r, psi)| {
            (
                Pose::from_parts(
                    Translation3::new(p[0], p[1], p[2]),
                    Rotation3::from_euler_angles(r[0], r[1], r[2]),
                ),
                psi,
            )
        })
}

#[test]
fn arbitrary_targets_give_a_valid_answer_or_an_error_never_nan() {
    let nominal = RobotModel::iiwa7_nominal();
    let truth = nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    let solved = Cell::new(0u32);
    runner(20_000, 13)
        .run(&any_pose(), |(target, psi)| {
            for model in [&nominal, &truth] {
                for config in ArmConfig::ALL {
                    if let Ok(q) = model.inverse(&target, psi, config) {
                        solved.set(solved.get() + 1);
                        prop_assert!(q.iter().all(|x| x.is_finite()));
                        prop_assert!(model.limits.contains(&q));
                        let reached = model.tcp(&q);
                        prop_assert!(
                            (reached.translation.vector - target.translation.vector).norm() < 1e-8
                        );
                    }
                }
            }
            Ok(())
        })
        .unwrap();
    let solved = solved.get();
    assert!(
        solved > 1000,
        "only {solved} reachable samples: the strategy is off"
    );
}

#[test]
fn arm_angle_intervals_are_exactly_where_the_limits_hold() {
    let model = RobotModel::iiwa7_nominal();
    let arm = &model.arm;
    let partial = Cell::new(0u32);
    runner(500, 14)
        .run(&joints_inside_limits(), |q| {
            let Ok((psi, config)) = arm.arm_angle(&q) else {
                return Ok(());
            };
            let flange = model.chain.flange(&q);
            let intervals = arm.arm_angle_intervals(&flange, config).expect("reachable");
            prop_assert!(
                intervals.contains(psi),
                "own arm angle {psi} not in {intervals:?}"
            );
            if intervals.measure() < 2.0 * PI - 1e-9 {
                partial.set(partial.get() + 1);
            }
            for i in 0..2000 {
                let candidate = -PI + (i as f64 + 0.5) * PI / 1000.0;
                let near_boundary = intervals.as_slice().iter().any(|&(lo, hi)| {
                    (candidate - lo).abs() < 1e-7 || (candidate - hi).abs() < 1e-7
                });
                if near_boundary {
                    continue;
                }
                match arm.solve(&flange, candidate, config) {
                    Ok(_) => prop_assert!(
                        intervals.contains(candidate),
                        "{candidate} solvable, not in {intervals:?}"
                    ),
                    Err(IkError::OutsideLimits { .. }) => {
                        prop_assert!(
                            !intervals.contains(candidate),
                            "{candidate} outside limits, in {intervals:?}"
                        )
                    }
                    Err(IkError::NearSingular { .. }) => {}
                    Err(e) => return Err(TestCaseError::fail(format!("{e}"))),
                }
            }
            Ok(())
        })
        .unwrap();
    let partial = partial.get();
    assert!(
        partial > 50,
        "only {partial} poses with limited arm-angle ranges: the test is weak"
    );
}

#[test]
fn the_reference_table_is_the_nominal_chain() {
    assert_eq!(MdhChain::new(IIWA7_NOMINAL), MdhChain::iiwa7_nominal());
}
