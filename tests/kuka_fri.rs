//! KUKA's FRI: the client-side impedance against the simulated robot's own, the wire format
//! against independent implementations, and whole campaigns over the protocol.

use nalgebra::{Rotation3, Translation3, Vector3};
use selfcal::config::Config;
use selfcal::hal::impedance::{ImpedanceController, ImpedanceSettings};
use selfcal::hal::{Command, CommandMode, Impedance};
use selfcal::model::Pose;
use selfcal::sim::{Cell, Scenario, Simulator};

fn simulator(config: &Config) -> Simulator {
    let scenario = Scenario::ideal();
    let cell = Cell::new(config, &scenario, 3);
    Simulator::new(cell, scenario, 3, config.process.home_joints).unwrap()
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

/// Runs `commands` on the simulated robot's own impedance and on the client-side one over the
/// torque drive; the joint difference after each command [rad].
fn differences(config: &Config, commands: &[Command]) -> Vec<f64> {
    let mut own = simulator(config);
    let mut driven = simulator(config);
    let model = config.robot_model();
    let mut controller =
        ImpedanceController::new(model.clone(), ImpedanceSettings::for_model(&model));
    let dt = config.backend.period_s();
    commands
        .iter()
        .map(|command| {
            own.step(command);
            let state = *driven.state();
            controller.observe(&state.measured_joints, state.time);
            let out = controller.step(&state.measured_joints, command, dt);
            driven.step_torque(&out.joints, &out.torque);
            (own.state().measured_joints - driven.state().measured_joints).amax()
        })
        .collect()
}

fn home(config: &Config) -> (Pose, f64) {
    let model = config.robot_model();
    let q0 = config.process.home_joints;
    let (psi, _) = model.arm_angle(&q0).unwrap();
    (model.tcp(&q0), psi)
}

#[test]
fn after_a_step_of_the_setpoint_both_impedances_settle_on_the_same_joints() {
    let config = Config::paper_default().unwrap();
    let (start, psi) = home(&config);
    let impedance = Impedance::uniform(500.0, 150.0, 0.7);
    let target = Translation3::new(20.0, -10.0, 5.0)
        * start
        * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.17);
    let mut commands = vec![cartesian(start, psi, impedance); 200];
    commands.extend(std::iter::repeat_n(cartesian(target, psi, impedance), 2000));
    commands.extend(std::iter::repeat_n(
        cartesian(target, psi + 0.2, impedance),
        2000,
    ));
    let d = differences(&config, &commands);
    // The transients differ (the client's torques are limited and ramped; the robot's own
    // impedance is not); the settled arm is the same to the encoders' noise.
    for end in [2200, 4200] {
        let settled = d[end - 200..end].iter().copied().fold(0.0, f64::max);
        assert!(settled < 2e-5, "{settled} rad before cycle {end}");
    }
    let transient = d.iter().copied().fold(0.0, f64::max);
    assert!(
        transient > settled_floor(),
        "the step is a real one: {transient}"
    );
}

/// Twice the encoders' noise: differences below it are noise.
fn settled_floor() -> f64 {
    4e-6
}

#[test]
fn along_planned_motions_both_impedances_keep_together() {
    let config = Config::paper_default().unwrap();
    let (start, psi) = home(&config);
    // A campaign's moves: the setpoint moving at 25 mm/s and turning at 0.1 rad/s, the arm
    // angle following, under the approach's and the move's stiffness.
    let mut commands = Vec::new();
    for (k, impedance) in [
        Impedance {
            translational: Vector3::new(50.0, 50.0, 100.0),
            rotational: 150.0,
            damping_ratio: 0.7,
        },
        Impedance::uniform(20.0, 50.0, 0.7),
    ]
    .into_iter()
    .enumerate()
    {
        for i in 0..3000 {
            let t = (i as f64) * 1e-3;
            let s = if k == 0 { t } else { 3.0 - t };
            let pose = Translation3::new(25.0 * s, -10.0 * s, 5.0 * s)
                * start
                * Rotation3::from_axis_angle(&Vector3::y_axis(), 0.1 * s);
            commands.push(cartesian(pose, psi + 0.05 * s, impedance));
        }
    }
    let d = differences(&config, &commands);
    let worst = d.iter().copied().fold(0.0, f64::max);
    println!("worst {worst}");
    assert!(worst < 1e-3, "{worst}");
}

// ---- The wire format against independent implementations -------------------------------

mod wire {
    use prost::Message;
    use rand::rngs::SmallRng;
    use rand::{RngExt, SeedableRng};
    use selfcal::hal::kuka_fri::FriVersion;
    use selfcal::hal::kuka_fri::generated as prost_fri;
    use selfcal::hal::kuka_fri::messages::{
        self, COMMAND_MESSAGE_ID, CommandMessage, Header, MONITORING_MESSAGE_ID,
    };
    use serde_json::{Value, json};
    use std::process::{Command, Stdio};

    /// Runs scripts/fri_interop.py (Google's protobuf for Python, the .proto compiled by
    /// grpcio-tools' protoc) on `requests`; `None` when it is not installed and CI does not
    /// require it (`SELFCAL_REQUIRE_PYTHON_PROTOBUF`, set by .ci/run after installing
    /// scripts/requirements.txt).
    fn python(requests: &Value) -> Option<Vec<Value>> {
        let required = std::env::var_os("SELFCAL_REQUIRE_PYTHON_PROTOBUF").is_some();
        let interpreter = std::env::var("SELFCAL_PYTHON").unwrap_or_else(|_| "python3".into());
        let available = Command::new(&interpreter)
            .args(["-c", "import google.protobuf, grpc_tools"])
            .status()
            .is_ok_and(|s| s.success());
        if !available {
            assert!(
                !required,
                "SELFCAL_REQUIRE_PYTHON_PROTOBUF is set and {interpreter} cannot import google.protobuf and grpc_tools"
            );
            println!("Python's protobuf or grpcio-tools is not installed: not checked against it");
            return None;
        }
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/fri_interop.py");
        let mut child = Command::new(&interpreter)
            .arg(script)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        serde_json::to_writer(child.stdin.take().unwrap(), requests).unwrap();
        let output = child.wait_with_output().unwrap();
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        Some(serde_json::from_slice(&output.stdout).unwrap())
    }

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    fn unhex(text: &str) -> Vec<u8> {
        (0..text.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap())
            .collect()
    }

    /// A double of any scale and sign, now and then an awkward one.
    fn double(rng: &mut SmallRng) -> f64 {
        match rng.random_range(0..10) {
            0 => 0.0,
            1 => -0.0,
            2 => f64::MIN_POSITIVE / 4.0,
            3 => f64::MAX,
            _ => rng.random_range(-1.0..1.0) * 10f64.powi(rng.random_range(-12..12)),
        }
    }

    fn doubles(rng: &mut SmallRng, n: usize) -> Vec<f64> {
        (0..n).map(|_| double(rng)).collect()
    }

    fn counter(rng: &mut SmallRng) -> u32 {
        match rng.random_range(0..4) {
            0 => u32::MAX,
            1 => rng.random_range(0..128),
            _ => rng.random(),
        }
    }

    /// `value` when `keep` (drawn first, so the draws for `value` follow it).
    fn maybe(keep: bool, value: Value) -> Option<Value> {
        keep.then_some(value)
    }

    /// An object of the fields that are present.
    fn object(fields: Vec<(&str, Option<Value>)>) -> Value {
        Value::Object(
            fields
                .into_iter()
                .filter_map(|(k, v)| v.map(|v| (k.to_owned(), v)))
                .collect(),
        )
    }

    fn transformation(rng: &mut SmallRng, n: usize) -> Value {
        object(vec![
            ("name", Some(json!("tool frame"))),
            ("matrix", Some(json!(doubles(rng, n)))),
            (
                "timestamp",
                maybe(
                    rng.random_bool(0.8),
                    json!({"sec": counter(rng), "nanosec": counter(rng)}),
                ),
            ),
        ])
    }

    /// A monitoring message with every field a controller may send, each present at random.
    fn monitoring(rng: &mut SmallRng) -> Value {
        let joints = |rng: &mut SmallRng| json!({"value": doubles(rng, 7)});
        let io = json!([
            {"name": "DigitalIn1", "type": 1, "direction": 0, "digitalValue": "18446744073709551615"},
            {"name": "AnalogOut", "type": 2, "direction": 1, "analogValue": 0.25},
            {"name": "Button", "type": 0, "direction": 0},
        ]);
        let redundancy = |rng: &mut SmallRng| json!({"strategy": 0, "value": double(rng)});
        object(vec![
            (
                "header",
                Some(json!({
                    "messageIdentifier": MONITORING_MESSAGE_ID,
                    "sequenceCounter": counter(rng),
                    "reflectedSequenceCounter": counter(rng),
                })),
            ),
            (
                "robotInfo",
                maybe(
                    rng.random_bool(0.8),
                    json!({"numberOfJoints": 7, "safetyState": rng.random_range(0..4),
                       "driveState": [2, 2, 2, 1, 2, 0, 2], "operationMode": 2, "controlMode": 2}),
                ),
            ),
            (
                "monitorData",
                maybe(
                    rng.random_bool(0.8),
                    object(vec![
                        ("measuredJointPosition", Some(joints(rng))),
                        ("measuredTorque", maybe(rng.random_bool(0.8), joints(rng))),
                        (
                            "commandedJointPosition",
                            maybe(rng.random_bool(0.8), joints(rng)),
                        ),
                        ("commandedTorque", maybe(rng.random_bool(0.8), joints(rng))),
                        ("externalTorque", maybe(rng.random_bool(0.8), joints(rng))),
                        (
                            "externalForce",
                            maybe(rng.random_bool(0.8), json!({"element": doubles(rng, 6)})),
                        ),
                        ("readIORequest", maybe(rng.random_bool(0.8), io.clone())),
                        (
                            "measuredCartesianPose",
                            maybe(rng.random_bool(0.8), transformation(rng, 7)),
                        ),
                        (
                            "measuredRedundancyInformation",
                            maybe(rng.random_bool(0.8), redundancy(rng)),
                        ),
                        (
                            "timestamp",
                            maybe(
                                rng.random_bool(0.8),
                                json!({"sec": counter(rng), "nanosec": counter(rng)}),
                            ),
                        ),
                    ]),
                ),
            ),
            (
                "connectionInfo",
                maybe(
                    rng.random_bool(0.8),
                    object(vec![
                        ("sessionState", Some(json!(rng.random_range(0..5)))),
                        ("quality", Some(json!(rng.random_range(0..4)))),
                        (
                            "sendPeriod",
                            maybe(rng.random_bool(0.8), json!(rng.random_range(1..6))),
                        ),
                        (
                            "receiveMultiplier",
                            maybe(rng.random_bool(0.8), json!(rng.random_range(1..4))),
                        ),
                    ]),
                ),
            ),
            (
                "ipoData",
                maybe(
                    rng.random_bool(0.8),
                    object(vec![
                        ("jointPosition", maybe(rng.random_bool(0.8), joints(rng))),
                        (
                            "cartesianPose",
                            maybe(rng.random_bool(0.8), transformation(rng, 7)),
                        ),
                        (
                            "redundancyInformation",
                            maybe(rng.random_bool(0.8), redundancy(rng)),
                        ),
                        (
                            "clientCommandMode",
                            maybe(rng.random_bool(0.8), json!(rng.random_range(0..5))),
                        ),
                        (
                            "overlayType",
                            maybe(rng.random_bool(0.8), json!(rng.random_range(0..3))),
                        ),
                        (
                            "trackingPerformance",
                            maybe(rng.random_bool(0.8), json!(double(rng))),
                        ),
                    ]),
                ),
            ),
            (
                "requestedTransformations",
                maybe(
                    rng.random_bool(0.8),
                    json!([transformation(rng, 12), transformation(rng, 12)]),
                ),
            ),
            (
                "endOfMessageData",
                maybe(
                    rng.random_bool(0.8),
                    json!({"messageLength": rng.random_range(-5..2000), "messageChecksum": {"crc32": -123456}}),
                ),
            ),
        ])
    }

    fn f64s(value: &Value) -> Vec<f64> {
        value
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    }

    fn same_doubles(ours: &[f64], theirs: &Value) {
        let theirs = f64s(theirs);
        assert_eq!(ours.len(), theirs.len());
        for (a, b) in ours.iter().zip(&theirs) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a} vs {b}");
        }
    }

    fn int(value: &Value) -> i64 {
        value.as_i64().unwrap()
    }

    fn same_joints(ours: &Option<messages::JointValues>, theirs: Option<&Value>) {
        match (ours, theirs) {
            (None, None) => {}
            (Some(ours), Some(theirs)) => same_doubles(ours.as_slice(), &theirs["value"]),
            _ => panic!("presence differs: {ours:?} vs {theirs:?}"),
        }
    }

    /// Every field of our decoding against the message the bytes were made from.
    fn check_monitoring(ours: &messages::Monitoring, theirs: &Value) {
        let header = &theirs["header"];
        assert_eq!(
            i64::from(ours.header.message_identifier),
            int(&header["messageIdentifier"])
        );
        assert_eq!(
            i64::from(ours.header.sequence_counter),
            int(&header["sequenceCounter"])
        );
        assert_eq!(
            i64::from(ours.header.reflected_sequence_counter),
            int(&header["reflectedSequenceCounter"])
        );
        match (ours.robot_info, theirs.get("robotInfo")) {
            (None, None) => {}
            (Some(r), Some(t)) => {
                assert_eq!(
                    r.number_of_joints.map(i64::from),
                    t.get("numberOfJoints").map(int)
                );
                assert_eq!(r.safety_state.map(i64::from), t.get("safetyState").map(int));
                assert_eq!(
                    r.drive_state[..r.drive_state_count]
                        .iter()
                        .map(|&d| i64::from(d))
                        .collect::<Vec<_>>(),
                    t["driveState"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(int)
                        .collect::<Vec<_>>()
                );
                assert_eq!(
                    r.operation_mode.map(i64::from),
                    t.get("operationMode").map(int)
                );
                assert_eq!(r.control_mode.map(i64::from), t.get("controlMode").map(int));
            }
            other => panic!("robotInfo presence differs: {other:?}"),
        }
        match (&ours.monitor_data, theirs.get("monitorData")) {
            (None, None) => {}
            (Some(d), Some(t)) => {
                same_joints(&d.measured_joint_position, t.get("measuredJointPosition"));
                same_joints(&d.measured_torque, t.get("measuredTorque"));
                same_joints(&d.commanded_joint_position, t.get("commandedJointPosition"));
                same_joints(&d.commanded_torque, t.get("commandedTorque"));
                same_joints(&d.external_torque, t.get("externalTorque"));
                match (&d.external_force, t.get("externalForce")) {
                    (None, None) => {}
                    (Some(f), Some(t)) => same_doubles(f.as_slice(), &t["element"]),
                    other => panic!("externalForce presence differs: {other:?}"),
                }
                assert_eq!(
                    d.read_io_requests as usize,
                    t.get("readIORequest")
                        .map_or(0, |v| v.as_array().unwrap().len())
                );
                match (&d.measured_cartesian_pose, t.get("measuredCartesianPose")) {
                    (None, None) => {}
                    (Some(p), Some(t)) => same_doubles(p.elements.as_slice(), &t["matrix"]),
                    other => panic!("measuredCartesianPose presence differs: {other:?}"),
                }
                match (
                    &d.measured_redundancy,
                    t.get("measuredRedundancyInformation"),
                ) {
                    (None, None) => {}
                    (Some(r), Some(t)) => {
                        assert_eq!(i64::from(r.strategy), int(&t["strategy"]));
                        assert_eq!(r.value.to_bits(), t["value"].as_f64().unwrap().to_bits());
                    }
                    other => panic!("redundancy presence differs: {other:?}"),
                }
                match (&d.timestamp, t.get("timestamp")) {
                    (None, None) => {}
                    (Some(s), Some(t)) => {
                        assert_eq!(i64::from(s.sec), int(&t["sec"]));
                        assert_eq!(i64::from(s.nanosec), int(&t["nanosec"]));
                    }
                    other => panic!("timestamp presence differs: {other:?}"),
                }
            }
            other => panic!("monitorData presence differs: {other:?}"),
        }
        match (&ours.connection_info, theirs.get("connectionInfo")) {
            (None, None) => {}
            (Some(c), Some(t)) => {
                assert_eq!(i64::from(c.session_state), int(&t["sessionState"]));
                assert_eq!(i64::from(c.quality), int(&t["quality"]));
                assert_eq!(c.send_period.map(i64::from), t.get("sendPeriod").map(int));
                assert_eq!(
                    c.receive_multiplier.map(i64::from),
                    t.get("receiveMultiplier").map(int)
                );
            }
            other => panic!("connectionInfo presence differs: {other:?}"),
        }
        match (&ours.ipo_data, theirs.get("ipoData")) {
            (None, None) => {}
            (Some(i), Some(t)) => {
                same_joints(&i.joint_position, t.get("jointPosition"));
                assert_eq!(i.cartesian_pose.is_some(), t.get("cartesianPose").is_some());
                if let (Some(p), Some(t)) = (&i.cartesian_pose, t.get("cartesianPose")) {
                    same_doubles(p.elements.as_slice(), &t["matrix"]);
                }
                assert_eq!(
                    i.redundancy.is_some(),
                    t.get("redundancyInformation").is_some()
                );
                assert_eq!(
                    i.client_command_mode.map(i64::from),
                    t.get("clientCommandMode").map(int)
                );
                assert_eq!(i.overlay_type.map(i64::from), t.get("overlayType").map(int));
                assert_eq!(
                    i.tracking_performance.map(f64::to_bits),
                    t.get("trackingPerformance")
                        .map(|v| v.as_f64().unwrap().to_bits())
                );
            }
            other => panic!("ipoData presence differs: {other:?}"),
        }
        assert_eq!(
            ours.requested_transformations as usize,
            theirs
                .get("requestedTransformations")
                .map_or(0, |v| v.as_array().unwrap().len())
        );
        match (&ours.end_of_message, theirs.get("endOfMessageData")) {
            (None, None) => {}
            (Some(e), Some(t)) => {
                assert_eq!(
                    e.message_length.map(i64::from),
                    t.get("messageLength").map(int)
                );
                assert_eq!(
                    e.checksum.flatten().map(i64::from),
                    t["messageChecksum"].get("crc32").map(int)
                );
            }
            other => panic!("endOfMessageData presence differs: {other:?}"),
        }
    }

    #[test]
    fn monitoring_messages_encoded_by_python_protobuf_decode_field_for_field() {
        let mut rng = SmallRng::seed_from_u64(26);
        let messages: Vec<Value> = (0..200).map(|_| monitoring(&mut rng)).collect();
        let requests: Vec<Value> = messages
            .iter()
            .map(|m| json!({"op": "encode", "type": "FRIMonitoringMessage", "message": m}))
            .collect();
        let Some(replies) = python(&Value::Array(requests)) else {
            return;
        };
        let mut fields = 0;
        for (message, reply) in messages.iter().zip(&replies) {
            let bytes = unhex(reply["hex"].as_str().unwrap());
            let ours = messages::decode_monitoring(&bytes).unwrap();
            check_monitoring(&ours, message);
            // prost's code (the simulated robot side's) reads them too and writes the same
            // bytes back: the robot side's messages are the controller's, byte for byte.
            let prost = prost_fri::FriMonitoringMessage::decode(bytes.as_slice()).unwrap();
            assert_eq!(prost.encode_to_vec(), bytes);
            fields += message.as_object().unwrap().len();
        }
        assert!(fields > 200 * 4, "most messages carry most parts: {fields}");
    }

    fn command(rng: &mut SmallRng) -> CommandMessage {
        let joints = |rng: &mut SmallRng| std::array::from_fn(|_| double(rng));
        CommandMessage {
            header: Header {
                message_identifier: COMMAND_MESSAGE_ID,
                sequence_counter: counter(rng),
                reflected_sequence_counter: counter(rng),
            },
            joint_position: rng.random_bool(0.7).then(|| joints(rng)),
            wrench: rng
                .random_bool(0.3)
                .then(|| std::array::from_fn(|_| double(rng))),
            joint_torque: rng.random_bool(0.7).then(|| joints(rng)),
        }
    }

    fn command_json(message: &CommandMessage) -> Value {
        let header = json!({
            "messageIdentifier": message.header.message_identifier,
            "sequenceCounter": message.header.sequence_counter,
            "reflectedSequenceCounter": message.header.reflected_sequence_counter,
        });
        let data = object(vec![
            (
                "jointPosition",
                message.joint_position.map(|q| json!({"value": q.to_vec()})),
            ),
            (
                "cartesianWrenchFeedForward",
                message.wrench.map(|w| json!({"element": w.to_vec()})),
            ),
            (
                "jointTorque",
                message.joint_torque.map(|t| json!({"value": t.to_vec()})),
            ),
        ]);
        let has_data = !data.as_object().unwrap().is_empty();
        object(vec![
            ("header", Some(header)),
            ("commandData", has_data.then_some(data)),
        ])
    }

    #[test]
    fn command_messages_are_python_protobufs_byte_for_byte_and_decode_there() {
        let mut rng = SmallRng::seed_from_u64(27);
        let commands: Vec<CommandMessage> = (0..200).map(|_| command(&mut rng)).collect();
        let mut requests = Vec::new();
        let mut ours = Vec::new();
        for message in &commands {
            let mut plain = [0u8; messages::MAX_DATAGRAM];
            let mut framed = [0u8; messages::MAX_DATAGRAM];
            let n = messages::encode_command(message, FriVersion::V1_15, &mut plain).unwrap();
            let m = messages::encode_command(message, FriVersion::V2_7, &mut framed).unwrap();
            requests.push(json!({"op": "encode", "type": "FRICommandMessage", "message": command_json(message)}));
            requests.push(
                json!({"op": "decode", "type": "FRICommandMessage", "hex": hex(&plain[..n])}),
            );
            requests.push(json!({"op": "frame", "hex": hex(&plain[..n])}));
            ours.push((plain[..n].to_vec(), framed[..m].to_vec()));
        }
        let Some(replies) = python(&Value::Array(requests)) else {
            return;
        };
        for (i, (message, (plain, framed))) in commands.iter().zip(&ours).enumerate() {
            let [encoded, decoded, frame] =
                [&replies[3 * i], &replies[3 * i + 1], &replies[3 * i + 2]];
            assert_eq!(
                &unhex(encoded["hex"].as_str().unwrap()),
                plain,
                "{message:?}"
            );
            assert_eq!(
                &unhex(frame["hex"].as_str().unwrap()),
                framed,
                "{message:?}"
            );
            let theirs = &decoded["message"];
            assert_eq!(
                int(&theirs["header"]["sequenceCounter"]),
                i64::from(message.header.sequence_counter)
            );
            let data = theirs.get("commandData");
            assert_eq!(
                data.is_some(),
                message.joint_position.is_some()
                    || message.wrench.is_some()
                    || message.joint_torque.is_some()
            );
            if let Some(q) = message.joint_position {
                same_doubles(&q, &data.unwrap()["jointPosition"]["value"]);
            }
            if let Some(t) = message.joint_torque {
                same_doubles(&t, &data.unwrap()["jointTorque"]["value"]);
            }
            if let Some(w) = message.wrench {
                same_doubles(&w, &data.unwrap()["cartesianWrenchFeedForward"]["element"]);
            }
            // And prost's decoder, the simulated robot side's, reads them.
            let prost = prost_fri::FriCommandMessage::decode(plain.as_slice()).unwrap();
            assert_eq!(
                prost.header.reflected_sequence_counter,
                message.header.reflected_sequence_counter
            );
        }
    }

    #[test]
    fn a_message_cut_anywhere_is_refused_and_never_panics() {
        let mut rng = SmallRng::seed_from_u64(28);
        for _ in 0..50 {
            let message = monitoring(&mut rng);
            let prost: prost_fri::FriMonitoringMessage = serde_json_to_prost(&message);
            let bytes = prost.encode_to_vec();
            assert!(messages::decode_monitoring(&bytes).is_ok());
            for cut in 0..bytes.len() {
                // A cut inside a field is an error; at a field's boundary it may be a
                // shorter valid message. Neither panics.
                let _ = messages::decode_monitoring(&bytes[..cut]);
            }
        }
    }

    /// The prost message of a JSON one (through Python when it is there, else skipped: the
    /// test then only checks prost's own encoding of an empty header).
    fn serde_json_to_prost(message: &Value) -> prost_fri::FriMonitoringMessage {
        match python(&json!([{"op": "encode", "type": "FRIMonitoringMessage", "message": message}]))
        {
            Some(replies) => prost_fri::FriMonitoringMessage::decode(
                unhex(replies[0]["hex"].as_str().unwrap()).as_slice(),
            )
            .unwrap(),
            None => prost_fri::FriMonitoringMessage::default(),
        }
    }
}

#[test]
fn the_client_impedance_defaults_are_the_simulated_arms_dynamics() {
    let settings = ImpedanceSettings::for_model(&selfcal::model::RobotModel::iiwa7_nominal());
    let dynamics = selfcal::sim::scenario::Dynamics::default();
    assert_eq!(settings.mass_kg, dynamics.mass_kg);
    assert_eq!(settings.inertia_kg_m2, dynamics.inertia_kg_m2);
    assert_eq!(settings.null_space_rad_s, dynamics.null_space_rad_s);
    assert_eq!(
        settings.null_space_inertia_kg_m2,
        selfcal::sim::NULL_SPACE_INERTIA_KG_M2
    );
}
