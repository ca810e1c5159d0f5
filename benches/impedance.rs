//! Cost of the client-side impedance over KUKA's FRI, per control cycle: the Cartesian law
//! holding a setpoint, the same with the setpoint moving (its null-space target re-solved by
//! the inverse kinematics every cycle, a coupled move's case), a joint move, and the codec:
//! decoding a controller's monitoring message and encoding the answer.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Translation3;
use prost::Message as _;
use selfcal::hal::impedance::{ImpedanceController, ImpedanceSettings};
use selfcal::hal::kuka_fri::generated as fri;
use selfcal::hal::kuka_fri::{FriVersion, messages};
use selfcal::hal::{Command, CommandMode, Impedance};
use selfcal::model::{JointVector, RobotModel};

fn impedance(c: &mut Criterion) {
    let model = RobotModel::iiwa7_nominal();
    let q = JointVector::from([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.2]);
    let (psi, _) = model.arm_angle(&q).expect("a regular posture");
    let pose = model.tcp(&q);
    let cartesian = Command {
        mode: CommandMode::CartesianImpedance,
        pose,
        arm_angle: psi,
        impedance: Impedance::uniform(5.0, 50.0, 0.7),
        ..Command::default()
    };
    let settings = ImpedanceSettings::for_model(&model);
    let mut group = c.benchmark_group("impedance");
    let mut controller = ImpedanceController::new(model.clone(), settings);
    group.bench_function("cartesian hold", |b| {
        b.iter(|| controller.step(std::hint::black_box(&q), &cartesian, 1e-3))
    });
    let mut controller = ImpedanceController::new(model.clone(), settings);
    let mut k = 0u32;
    group.bench_function("cartesian move (IK every cycle)", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let mut moving = cartesian;
            moving.pose = Translation3::new(1e-3 * f64::from(k % 1000), 0.0, 0.0) * pose;
            controller.step(std::hint::black_box(&q), &moving, 1e-3)
        })
    });
    let mut controller = ImpedanceController::new(model.clone(), settings);
    let joint = Command {
        mode: CommandMode::JointPosition,
        joints: q,
        ..Command::default()
    };
    group.bench_function("joint move", |b| {
        b.iter(|| controller.step(std::hint::black_box(&q), &joint, 1e-3))
    });
    group.finish();

    let values = |q: &JointVector| {
        Some(fri::JointValues {
            value: q.as_slice().to_vec(),
        })
    };
    let monitoring = fri::FriMonitoringMessage {
        header: fri::MessageHeader {
            message_identifier: messages::MONITORING_MESSAGE_ID,
            sequence_counter: 1234,
            reflected_sequence_counter: 1233,
        },
        robot_info: Some(fri::RobotInfo {
            number_of_joints: Some(7),
            safety_state: Some(0),
            drive_state: vec![2; 7],
            operation_mode: Some(2),
            control_mode: Some(2),
        }),
        monitor_data: Some(fri::MessageMonitorData {
            measured_joint_position: values(&q),
            measured_torque: values(&q),
            commanded_joint_position: values(&q),
            commanded_torque: values(&q),
            external_torque: values(&q),
            timestamp: Some(fri::TimeStamp {
                sec: 12,
                nanosec: 345_000_000,
            }),
            ..Default::default()
        }),
        connection_info: Some(fri::ConnectionInfo {
            session_state: 4,
            quality: 3,
            send_period: Some(1),
            receive_multiplier: Some(1),
        }),
        ipo_data: Some(fri::MessageIpoData {
            joint_position: values(&q),
            client_command_mode: Some(3),
            overlay_type: Some(1),
            tracking_performance: Some(1.0),
            ..Default::default()
        }),
        ..Default::default()
    }
    .encode_to_vec();
    let command = messages::CommandMessage {
        header: messages::Header {
            message_identifier: messages::COMMAND_MESSAGE_ID,
            sequence_counter: 1234,
            reflected_sequence_counter: 1234,
        },
        joint_position: Some(q.into()),
        wrench: None,
        joint_torque: Some(q.into()),
    };
    let mut buffer = [0u8; messages::MAX_DATAGRAM];
    let mut group = c.benchmark_group("kuka-fri codec");
    group.bench_function("decode monitoring", |b| {
        b.iter(|| messages::decode_monitoring(std::hint::black_box(&monitoring)))
    });
    group.bench_function("encode command (2.7, framed)", |b| {
        b.iter(|| {
            messages::encode_command(
                std::hint::black_box(&command),
                FriVersion::V2_7,
                &mut buffer,
            )
        })
    });
    group.finish();
}

criterion_group!(benches, impedance);
criterion_main!(benches);
