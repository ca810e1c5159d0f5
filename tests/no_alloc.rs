//! What the control cycle calls allocates nothing: the kinematics (FK, the Jacobians, the arm
//! angle, the closed-form and the refined IK, also when they fail) and the planner (planning
//! into a trajectory the caller owns, and sampling it).
//!
//! A counting global allocator (this test binary's alone) counts allocations made on the
//! measuring thread while the flag is up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use selfcal::model::{
    ArmConfig, IIWA7_PAPER_TABLE6, JOINTS, JointVector, MdhChain, Pose, RobotModel,
};
use selfcal::planner::{
    AccelerationLimits, DofState, Synchronization, VelocityInput, plan_velocity, plan_velocity_into,
};

struct Counting;

thread_local! {
    // Per thread, so tests measuring in parallel do not see each other's allocations.
    static MEASURING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if MEASURING.with(Cell::get) {
            ALLOCATIONS.with(|count| count.set(count.get() + 1));
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn count_allocations(work: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    MEASURING.with(|m| m.set(true));
    work();
    MEASURING.with(|m| m.set(false));
    ALLOCATIONS.with(Cell::get) - before
}

#[test]
fn kinematics_allocate_nothing() {
    // The counter sees an allocation when there is one.
    assert_eq!(
        count_allocations(|| drop(std::hint::black_box(vec![1u8; 4]))),
        1
    );

    let nominal = RobotModel::iiwa7_nominal();
    let truth = nominal.with_chain(MdhChain::new(IIWA7_PAPER_TABLE6));
    let limits = nominal.limits.position;
    // Joint vectors on a deterministic lattice inside the limits, built before measuring.
    let joints: Vec<JointVector> = (0..2000)
        .map(|n| {
            JointVector::from_fn(|i, _| {
                limits[i % JOINTS] * (((n * (2 * i + 3)) % 199) as f64 / 99.0 - 1.0)
            })
        })
        .collect();
    let far = Pose::translation(5000.0, 0.0, 0.0);
    let mut checksum = 0.0;
    let mut solved = 0usize;
    let allocations = count_allocations(|| {
        for q in &joints {
            checksum += truth.tcp(q).translation.x + nominal.chain.flange(q).translation.y;
            checksum += truth.joint_jacobian(q)[(0, 0)] + truth.parameter_jacobian(q)[(1, 5)];
            if let Ok((psi, config)) = truth.arm_angle(q) {
                let tcp = truth.tcp(q);
                if let Ok(solution) = truth.inverse(&tcp, psi, config) {
                    solved += 1;
                    checksum += solution[0];
                }
                if let Ok(solutions) = nominal.arm.solve_all(&nominal.chain.flange(q), psi) {
                    checksum += solutions.len() as f64;
                }
                if let Ok(intervals) = nominal
                    .arm
                    .arm_angle_intervals(&nominal.chain.flange(q), config)
                {
                    checksum += intervals.measure();
                }
            }
            // Failures are values too, and building them allocates nothing.
            checksum += truth.inverse(&far, 0.0, ArmConfig::ALL[0]).is_err() as u8 as f64;
        }
    });
    assert!(checksum.is_finite());
    assert!(solved > 1000, "only {solved} solved: the lattice is off");
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in the kinematics"
    );
}

#[test]
fn planning_and_sampling_allocate_nothing() {
    let limits = [AccelerationLimits {
        max: 1.0,
        min: -0.8,
        jerk: 4.0,
    }; 7];
    let problems: Vec<VelocityInput<7>> = (0..500)
        .map(|n| {
            let x = |k: usize| (((n * (2 * k + 5)) % 97) as f64 / 48.0) - 1.0;
            VelocityInput {
                current: std::array::from_fn(|k| DofState::new(x(k), x(k + 7), 1.5 * x(k + 14))),
                target_velocity: std::array::from_fn(|k| x(k + 21)),
                target_acceleration: std::array::from_fn(|k| 0.8 * x(k + 28)),
                limits,
                synchronization: match n % 3 {
                    0 => Synchronization::Time,
                    1 => Synchronization::Phase,
                    _ => Synchronization::None,
                },
                cycle_time: (n % 3 == 0).then_some(1e-3),
            }
        })
        .collect();
    let mut trajectory = plan_velocity(&problems[0]).expect("a valid problem");
    let mut planned = 0;
    let mut checksum = 0.0;
    let allocations = count_allocations(|| {
        for problem in &problems {
            if plan_velocity_into(problem, &mut trajectory).is_ok() {
                planned += 1;
                for step in 0..50 {
                    let states = trajectory.at(step as f64 * 0.02 * trajectory.duration);
                    checksum += states[3].0.velocity;
                }
            }
        }
    });
    assert!(checksum.is_finite());
    assert_eq!(planned, problems.len());
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in planning and sampling"
    );
}

#[test]
fn position_planning_allocates_nothing() {
    use selfcal::planner::position::PositionLimits;
    use selfcal::planner::{PositionInput, plan_position};
    let limits = PositionLimits {
        max_velocity: 1.0,
        min_velocity: -1.0,
        acceleration: AccelerationLimits {
            max: 1.0,
            min: -1.0,
            jerk: 4.0,
        },
    };
    let problems: Vec<PositionInput<7>> = (0..40)
        .map(|n| {
            let x = |k: usize| (((n * (2 * k + 5)) % 97) as f64 / 48.0) - 1.0;
            // Every other one rest to rest and phase-synchronised: proportional, so scaled.
            let (rest, synchronization) = if n % 2 == 0 {
                (0.0, Synchronization::Phase)
            } else {
                (1.0, Synchronization::Time)
            };
            PositionInput {
                current: std::array::from_fn(|k| {
                    DofState::new(x(k), 0.5 * rest * x(k + 7), 0.5 * rest * x(k + 14))
                }),
                target: std::array::from_fn(|k| {
                    DofState::new(x(k + 21), 0.3 * rest * x(k + 28), 0.0)
                }),
                limits: [limits; 7],
                synchronization,
            }
        })
        .collect();
    let mut planned = 0;
    let mut in_place = plan_position(&problems[1]).expect("a valid problem");
    let allocations = count_allocations(|| {
        for problem in &problems {
            if plan_position(problem).is_ok() {
                planned += 1;
            }
            if selfcal::planner::plan_position_into(problem, &mut in_place).is_ok() {
                planned += 1;
            }
        }
    });
    assert!(planned > 60, "only {planned} planned");
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in position planning"
    );
}

/// Runs the control loop on this thread through every motion kind against the simulator,
/// counting allocations inside `cycle()` only, over at least 100,000 cycles; under the virtual
/// clock (the loop waits for a joint move's plan) and in real time (it holds until the plan
/// comes back from the worker).
#[test]
fn the_control_cycle_allocates_nothing_in_any_motion() {
    for virtual_clock in [true, false] {
        cycle_allocates_nothing_in_any_motion(virtual_clock);
    }
}

fn cycle_allocates_nothing_in_any_motion(virtual_clock: bool) {
    use nalgebra::{Translation3, Vector3};
    use selfcal::config::Config;
    use selfcal::control::{
        CartesianMove, ControlLoop, Decouple, EVENT_CAPACITY, Event, Hold, JointMove, LoopSettings,
        Motion, MotionKind, MotionLimits, Outcome, REQUEST_CAPACITY, Request, UntilForce,
    };
    use selfcal::hal::Impedance;
    use selfcal::model::rotation_xyz;
    use selfcal::sim::SimBackend;
    use selfcal::sim::{Cell as SimCell, Scenario, Simulator};

    let config = Config::paper_default().unwrap();
    let scenario = Scenario::default();
    let cell = SimCell::new(&config, &scenario, 11);
    let home = config.process.home_joints;
    let simulator = Simulator::new(cell, scenario, 2, home).unwrap();
    let model = config.robot_model();
    let (_, arm) = model.arm_angle(&home).unwrap();
    let down = rotation_xyz(0.0, std::f64::consts::PI, 0.0);
    let centre = config.cell.sphere_centres[0];
    let above = Pose::from_parts(
        Translation3::from(centre + Vector3::new(0.0, 0.0, 40.0)),
        down,
    );
    let approach_joints = model.inverse(&above, 0.0, arm).unwrap();

    let (mut requests, request_consumer) = rtrb::RingBuffer::new(REQUEST_CAPACITY);
    let (event_producer, mut events) = rtrb::RingBuffer::new(EVENT_CAPACITY);
    let settings = LoopSettings {
        model: model.clone(),
        max_lost_cycles: 20,
        receive_timeout_periods: 2.0,
        hold_impedance: Impedance::uniform(500.0, 50.0, 0.7),
        virtual_clock,
    };
    let mut control = ControlLoop::new(
        SimBackend::new(simulator, false),
        settings,
        request_consumer,
        event_producer,
    )
    .expect("the planner's thread starts");
    // The scheduling watch's reads are in the cycle too, where the kernel allows them.
    control.watch_scheduling();
    let limits = MotionLimits {
        force_n: 40.0,
        time_s: 60.0,
        travel_mm: 60.0,
        anchor: None,
    };
    let soft = Impedance::uniform(5.0, 50.0, 0.7);
    let kinds = [
        MotionKind::Joint(JointMove {
            target: approach_joints,
            velocity_fraction: 0.3,
        }),
        MotionKind::UntilForce(UntilForce {
            direction: -Vector3::z(),
            speed_mm_s: 25.0,
            impedance: Impedance {
                translational: Vector3::new(50.0, 50.0, 100.0),
                rotational: 50.0,
                damping_ratio: 0.7,
            },
            trigger_n: 7.5,
        }),
        MotionKind::SetImpedance(soft),
        MotionKind::Hold(Hold {
            duration_s: 5.0,
            impedance: soft,
        }),
        MotionKind::Cartesian(CartesianMove {
            pose: Pose::from_parts(
                Translation3::from(centre),
                rotation_xyz(0.2, 0.0, 0.0) * down,
            ),
            arm_angle: Some(0.2),
            impedance: Impedance::uniform(20.0, 50.0, 0.7),
            linear_mm_s: 150.0,
            angular_rad_s: 0.26,
        }),
        MotionKind::Hold(Hold {
            duration_s: 1.0,
            impedance: soft,
        }),
        MotionKind::Decouple(Decouple {
            distance_mm: 30.0,
            speed_mm_s: 50.0,
            impedance: Impedance::uniform(2000.0, 50.0, 0.7),
        }),
        MotionKind::Joint(JointMove {
            target: home,
            velocity_fraction: 0.3,
        }),
    ];
    let mut allocations = 0;
    let mut outcomes = Vec::new();
    let mut cycles = 0u64;
    let mut round = 0;
    while cycles < 100_000 || round == 0 {
        for (id, kind) in kinds.iter().enumerate() {
            let limits = MotionLimits {
                travel_mm: if matches!(kind, MotionKind::UntilForce(_)) {
                    60.0
                } else {
                    5.0
                },
                ..limits
            };
            let limits = if matches!(kind, MotionKind::Decouple(_) | MotionKind::Joint(_)) {
                MotionLimits {
                    travel_mm: f64::INFINITY,
                    ..limits
                }
            } else {
                limits
            };
            let motion = Motion {
                id: id as u32,
                kind: *kind,
                limits,
                record: true,
            };
            assert!(requests.push(Request::Start(motion)).is_ok());
            let outcome = loop {
                allocations += count_allocations(|| control.cycle());
                cycles += 1;
                let mut ended = None;
                while let Ok(event) = events.pop() {
                    if let Event::Ended {
                        motion, outcome, ..
                    } = event
                        && motion == id as u32
                    {
                        ended = Some(outcome);
                    }
                }
                if let Some(outcome) = ended {
                    break outcome;
                }
            };
            if round == 0 {
                outcomes.push(outcome);
            }
        }
        round += 1;
    }
    assert_eq!(allocations, 0, "the cycle allocated over {cycles} cycles");
    assert!(cycles >= 100_000);
    // Every kind ran to its own end in the first round: the test exercised what it says.
    assert_eq!(
        outcomes,
        [
            Outcome::Done,
            Outcome::Triggered,
            Outcome::Done,
            Outcome::Done,
            Outcome::Done,
            Outcome::Done,
            Outcome::Done,
            Outcome::Done
        ],
        "{outcomes:?}"
    );
    assert!(control.stats().cycles >= 100_000);
    // Both joint moves of every round were planned beside the loop.
    assert_eq!(control.stats().planning.count(), 2 * round as u64);
}

#[test]
fn the_udp_backend_and_the_wire_allocate_nothing() {
    use selfcal::hal::fri_udp::FriUdpBackend;
    use selfcal::hal::{Backend, Command, RobotState};
    use selfcal::wire::{self, Header, MAX_DATAGRAM, Message, Monitoring, Payload};
    use std::net::UdpSocket;
    use std::time::Duration;

    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut client = FriUdpBackend::bind(
        "127.0.0.1:0".parse().unwrap(),
        robot.local_addr().unwrap(),
        1e-3,
    )
    .unwrap();
    let client_address = client.local_addr().unwrap();
    let mut buffer = [0u8; MAX_DATAGRAM];
    let mut answer = [0u8; MAX_DATAGRAM];
    for sequence in 1..200u32 {
        let message = Message {
            header: Header::new(sequence, 0, Duration::from_millis(u64::from(sequence))),
            payload: Payload::Monitoring(Monitoring::of(&RobotState::default())),
        };
        let length = wire::encode(&message, &mut buffer).unwrap();
        robot.send_to(&buffer[..length], client_address).unwrap();
        // Receiving the state, decoding it, and answering with a command: all without the heap.
        let allocations = count_allocations(|| {
            let state = client.receive(Duration::from_millis(50)).unwrap();
            assert_eq!(state.sequence, u64::from(sequence));
            client.send(&Command::default()).unwrap();
        });
        assert_eq!(allocations, 0, "cycle {sequence}");
        let (length, _) = robot.recv_from(&mut answer).unwrap();
        let allocations = count_allocations(|| {
            assert!(wire::decode(&answer[..length]).is_ok());
        });
        assert_eq!(allocations, 0);
    }
    // A timeout allocates nothing either.
    assert_eq!(
        count_allocations(|| assert!(client.receive(Duration::from_millis(2)).is_err())),
        0
    );
}

#[test]
fn the_kuka_fri_backend_and_its_impedance_allocate_nothing() {
    use prost::Message as _;
    use selfcal::hal::kuka_fri::generated as fri;
    use selfcal::hal::kuka_fri::{FriVersion, KukaFriBackend, messages};
    use selfcal::hal::{Backend, Command, CommandMode, Impedance};
    use std::net::UdpSocket;
    use std::time::Duration;

    let model = RobotModel::iiwa7_nominal();
    let q0 = JointVector::from([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.2]);
    let (psi, _) = model.arm_angle(&q0).unwrap();
    for version in FriVersion::ALL {
        let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut client = KukaFriBackend::bind(
            "127.0.0.1:0".parse().unwrap(),
            robot.local_addr().unwrap(),
            version,
            1e-3,
            model.clone(),
        )
        .unwrap();
        let client_address = client.local_addr().unwrap();
        let mut answer = [0u8; messages::MAX_DATAGRAM];
        let joints = |q: &JointVector| {
            Some(fri::JointValues {
                value: q.as_slice().to_vec(),
            })
        };
        let mut target = model.tcp(&q0);
        target.translation.vector.x += 5.0;
        let commands = [
            Command {
                mode: CommandMode::CartesianImpedance,
                pose: target,
                arm_angle: psi + 0.05,
                impedance: Impedance::uniform(500.0, 150.0, 0.7),
                ..Command::default()
            },
            Command {
                mode: CommandMode::JointPosition,
                joints: q0,
                ..Command::default()
            },
            Command::default(),
        ];
        for sequence in 1..300u32 {
            let q = q0 + JointVector::repeat(1e-5 * f64::from(sequence % 7));
            // Monitoring, then commanding: every answer the client gives.
            let session = if sequence < 50 { 2 } else { 4 };
            let message = fri::FriMonitoringMessage {
                header: fri::MessageHeader {
                    message_identifier: messages::MONITORING_MESSAGE_ID,
                    sequence_counter: sequence,
                    reflected_sequence_counter: sequence,
                },
                monitor_data: Some(fri::MessageMonitorData {
                    measured_joint_position: joints(&q),
                    measured_torque: joints(&q),
                    external_torque: joints(&JointVector::repeat(0.1)),
                    timestamp: Some(fri::TimeStamp {
                        sec: sequence / 1000,
                        nanosec: (sequence % 1000) * 1_000_000,
                    }),
                    ..Default::default()
                }),
                connection_info: Some(fri::ConnectionInfo {
                    session_state: session,
                    quality: 3,
                    send_period: Some(1),
                    receive_multiplier: Some(1),
                }),
                ipo_data: (session == 4).then(|| fri::MessageIpoData {
                    joint_position: joints(&q),
                    client_command_mode: Some(3),
                    ..Default::default()
                }),
                ..Default::default()
            };
            let body = message.encode_to_vec();
            let datagram = if version.is_framed() {
                let mut framed = (body.len() as u32).to_le_bytes().to_vec();
                framed.extend_from_slice(&body);
                framed.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
                framed
            } else {
                body
            };
            robot.send_to(&datagram, client_address).unwrap();
            // A corrupted copy too: refused without the heap.
            let mut corrupt = datagram.clone();
            corrupt[datagram.len() / 2] ^= 0x5a;
            robot.send_to(&corrupt, client_address).unwrap();
            let command = &commands[(sequence as usize / 40) % commands.len()];
            let allocations = count_allocations(|| {
                let state = client.receive(Duration::from_millis(50)).unwrap();
                assert_eq!(state.sequence, u64::from(sequence));
                client.send(command).unwrap();
            });
            assert_eq!(allocations, 0, "FRI {} cycle {sequence}", version.name());
            let (length, _) = robot.recv_from(&mut answer).unwrap();
            let unframed = messages::unframe(&answer[..length], version).unwrap();
            let decoded = fri::FriCommandMessage::decode(unframed).unwrap();
            assert_eq!(decoded.header.reflected_sequence_counter, sequence);
            assert_eq!(decoded.command_data.is_some(), session == 4);
        }
        assert!(client.stats().sent > 290);
    }
}
