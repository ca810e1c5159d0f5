//! The built-in cell: a KUKA LBR iiwa 7 R800 under Cartesian impedance control, a plate of three
//! spheres, a trihedral magnetic coupling, noisy sensors, and injected faults.
//!
//! Why it is built this way:
//! - The controller sees the robot through the *nominal* model, as a real controller does; the
//!   arm physically is the hidden *true* model. Coupled on a sphere, the true TCP sits on the
//!   true centre while the nominal model, for the same joints, is off by the model error: the
//!   signal calibration lives on.
//! - The arm is more than its geometry, as a real one is ([`Scenario`] names each error and
//!   `sim/README.md` its source): the encoders read the motor side of joints that twist under
//!   the arm's weight and their load and whose gears have a transmission error ([`joint`],
//!   [`gravity`]); the links grow as the arm warms up; the true tool and base differ from the
//!   configured ones; the spheres sit off their Table 1 positions by the CMM's uncertainty,
//!   with diameter and form errors; each seating lands within the coupling's repeatability.
//!   [`Scenario::ideal`] turns all of that off.
//! - The impedance is simulated as what it is designed to be: the TCP behaves as a virtual mass
//!   and inertia on per-axis springs and dampers to the setpoint (stiffness axes are the
//!   setpoint frame's), mapped to joint velocities through the damped pseudo-inverse of the
//!   nominal Jacobian each cycle; the null space is pulled towards the joint vector of the
//!   commanded arm angle. Gravity is compensated by the controller, so the motion follows the
//!   impedance's and the environment's forces, while the joints carry gravity as well.
//! - A seated coupling is a ball joint: the TCP's velocity is constrained to keep the true TCP on
//!   the sphere centre (with a drift correction), the joint's force is what holds the other
//!   forces off, and the magnet lets go when that force pulls harder than it can.
//! - Everything random draws from seeded generators, in a fixed order, so one seed gives
//!   bit-identical output: the cell's hidden errors, the robot's noise, each seating, the
//!   delivery faults and the tracker each have their own stream, so one never shifts another.
//!
//! The laser tracker ([`Simulator::tracker_measurement`]) and [`Simulator::ground_truth`] read
//! the hidden truth. They exist for validation and tests; the daemon's backend never calls them.

pub mod backend;
pub mod coupling;
pub mod fri_server;
pub mod gravity;
pub mod joint;
pub mod scenario;
pub mod tracker;

use std::sync::Arc;

use nalgebra::{Cholesky, Matrix3, Matrix6, Rotation3, SMatrix, Vector3, Vector6};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use crate::config::Config;
use crate::hal::impedance::{TcpMotion, cartesian_wrench};
use crate::hal::{Command, CommandMode, ConnectionQuality, RobotState, SafetyState, SessionState};
use crate::model::{
    ArmConfig, IIWA7_PAPER_TABLE6, JOINTS, JointVector, MdhChain, MdhRow, Pose, RobotModel,
};

pub use backend::SimBackend;
pub use coupling::Cup;
pub use gravity::GravityModel;
pub use joint::Joints;
pub use scenario::{Fault, Scenario, ScenarioError, TrueModel};
pub use tracker::{SimulatedTracker, TruthTap};

/// How far the seat's drift correction moves the TCP per cycle, as a share of the error.
const SEAT_CORRECTION_GAIN: f64 = 0.5;
/// The fastest the drift correction moves the TCP [mm/s] (after seating from a compliant contact).
const SEAT_CORRECTION_SPEED_MM_S: f64 = 20.0;
/// Regularisation of the pseudo-inverse near singular configurations.
const PSEUDO_INVERSE_DAMPING: f64 = 1e-6;
/// Joint-position mode tracks its setpoint with this natural frequency [rad/s].
const JOINT_MODE_RAD_S: f64 = 60.0;
/// How often the links' thermal growth is brought up to date [s] (it changes over minutes).
const THERMAL_UPDATE_S: f64 = 1.0;
/// Fixed-point passes that settle the joints' twist under the arm's weight when the arm is
/// placed (the twist changes the weight's levers by micrometres: two passes are exact to
/// rounding).
const PLACEMENT_PASSES: usize = 3;
/// The arm's apparent inertia in the null space of the TCP [kg m^2] under a client's joint
/// torques (a joint-impedance overlay at zero stiffness, FRI's torque mode): what turns the
/// torque a client leaves outside the TCP's directions into joint acceleration.
pub const NULL_SPACE_INERTIA_KG_M2: f64 = 0.5;
/// After a slip the magnet cannot re-seat for this long [s].
const SLIP_RECAPTURE_DELAY_S: f64 = 0.5;
/// A slipping coupling leaves its seat sideways at this speed [mm/s].
const SLIP_SPEED_MM_S: f64 = 40.0;
/// A slip happens this long into its hold [s].
const SLIP_DELAY_S: f64 = 0.2;

/// Why a simulator could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the start joints are outside the robot's limits: {0}")]
    StartOutsideLimits(String),
    #[error("invalid simulator setting: {0}")]
    Invalid(String),
}

/// The coupling's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CouplingState {
    Free,
    /// Seated on sphere `sphere` (0-based).
    Seated {
        sphere: usize,
    },
}

/// The hidden truth, for validation and tests only.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundTruth {
    /// The links' true angles.
    pub joints: JointVector,
    /// The joint angles the robot reports, without the sensors' noise: what its controller
    /// regulates.
    pub reported_joints: JointVector,
    /// The true TCP in the world frame [mm].
    pub tcp: Pose,
    pub coupling: CouplingState,
    /// Where the spheres really are (world, mm); `None` for a missing one.
    pub spheres: [Option<Vector3<f64>>; 3],
}

/// Whether this cycle's state reaches the daemon.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Delivery {
    OnTime,
    Dropped,
    /// Delivered this many seconds late.
    Late(f64),
    /// Never delivered: the driver hangs (a [`Fault::Stall`]).
    Hang,
}

/// Counters of what the simulator did, for reports and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SimCounters {
    pub seatings: u32,
    pub pull_offs: u32,
    pub slips: u32,
    pub holds: u32,
    pub dropped_cycles: u64,
    pub late_cycles: u64,
    pub protective_stops: u32,
}

/// How a sphere seats the coupling beyond its centre: its diameter and form errors move the
/// seated cup along the cup's axis (a trihedral cup's three faces touch the sphere at 35.3 deg
/// from its axis, so a radius `dr` larger lifts the cup by `sqrt(3) dr`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeatGeometry {
    /// Radius less the nominal radius [mm].
    pub radius_error_mm: f64,
    /// Form deviation: the radius at surface direction `n` is off by
    /// `form_mm * ((n . form_axis)^2 - 1/3) * 3/2` (an ellipsoid of revolution, 0.64 um peak).
    pub form_mm: f64,
    pub form_axis: Vector3<f64>,
}

impl SeatGeometry {
    pub const PERFECT: Self = Self {
        radius_error_mm: 0.0,
        form_mm: 0.0,
        form_axis: Vector3::new(0.0, 0.0, 1.0),
    };

    /// How far the seated TCP sits from the sphere's centre along the cup's axis `axis`
    /// (towards the flange, a unit vector from the flange to the sphere) [mm].
    pub fn lift_mm(&self, axis: &Vector3<f64>) -> f64 {
        let form = 1.5 * self.form_mm * (axis.dot(&self.form_axis).powi(2) - 1.0 / 3.0);
        3f64.sqrt() * (self.radius_error_mm + form)
    }
}

/// Everything about the cell that does not change while it runs.
#[derive(Clone, Debug)]
pub struct Cell {
    /// The controller's model.
    pub nominal: RobotModel,
    /// The arm's physical model when cold: its chain, its true base and tool (which differ
    /// from the configuration's by [`scenario::Frames`]).
    pub true_robot: RobotModel,
    /// The true sphere centres (world, mm); `None` for a missing one.
    pub spheres: [Option<Vector3<f64>>; 3],
    /// How each sphere seats the coupling.
    pub seats: [SeatGeometry; 3],
    pub sphere_radius_mm: f64,
    pub magnet_pull_n: f64,
    pub step_s: f64,
    /// The joints between the encoders and the links.
    pub joints: Joints,
    /// The arm's and the tooling's weight.
    pub gravity: GravityModel,
    /// Gravity's direction in the true base frame (a unit vector).
    pub down_in_base: Vector3<f64>,
}

/// The simulated cell.
pub struct Simulator {
    cell: Cell,
    scenario: Scenario,
    cup: Cup,
    /// The joint angles the robot's controller knows and moves, and reports (before the
    /// sensors' noise): the motor-side encoders' or its link estimate from them ([`Joints`]).
    q: JointVector,
    /// The links' true angles: the motor's, less each joint's twist, plus its gear's error.
    link: JointVector,
    /// Motor-side joint velocities.
    qd: JointVector,
    /// The torque each joint carries (gravity, the impedance's, the load's) [Nm], noise-free.
    joint_torque: JointVector,
    /// The true chain as warm as the arm is now.
    true_chain: MdhChain,
    thermal_updated_at: f64,
    time: f64,
    sequence: u64,
    coupling: CouplingState,
    /// Where this seating holds the TCP relative to the sphere's centre (the coupling's
    /// repeatability, drawn when it seats; world frame) [mm].
    seat_offset: Vector3<f64>,
    /// The null-space target and the setpoint (pose, arm angle) it was solved for.
    reference: Option<(Pose, f64, JointVector)>,
    reference_config: Option<ArmConfig>,
    /// Joint setpoint while no command is active (where the robot was when it lost it).
    hold_joints: JointVector,
    last_mode: CommandMode,
    /// The last step was driven by a client's joint torques ([`Simulator::step_torque`]).
    last_torque_drive: bool,
    last_stiffness: f64,
    holds_since_seating: u32,
    slip_at: Option<f64>,
    slip_kick: Option<Vector3<f64>>,
    recapture_after: f64,
    stopped: bool,
    counters: SimCounters,
    state: RobotState,
    /// The last nominal Jacobian (base frame, linear rows in mm/rad): the transpose maps a
    /// wrench turned into the base frame, its force times 1e-3 (mm to m), to joint torques.
    torque_jacobian: SMatrix<f64, 6, JOINTS>,
    /// The true arm's base axes in the nominal base frame (a constant of the cell).
    true_base_in_nominal_base: Matrix3<f64>,
    /// Each cycle's link frames of the nominal and the true arm (scratch, kept to save their
    /// construction).
    nominal_frames: [Pose; JOINTS],
    true_frames: [Pose; JOINTS],
    rng: SmallRng,
    seat_rng: SmallRng,
    delivery_rng: SmallRng,
    tracker_rng: SmallRng,
    /// Where the true TCP is published every step, once a simulated tracker asked for it.
    truth_tap: Option<Arc<TruthTap>>,
}

/// The paper's Table 6, or the chain the scenario asks for.
fn true_chain(nominal: &MdhChain, model: &TrueModel) -> MdhChain {
    match model {
        TrueModel::Table6 => MdhChain::new(IIWA7_PAPER_TABLE6),
        TrueModel::Nominal => nominal.clone(),
        TrueModel::Perturbed {
            seed,
            length_mm,
            angle_rad,
        } => {
            let mut rng = SmallRng::seed_from_u64(*seed);
            let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
            let rows: [MdhRow; JOINTS] = std::array::from_fn(|i| {
                let row = nominal.rows()[i];
                if i == 0 {
                    // Joint 1's parameters only move the base: not identifiable, left alone.
                    return row;
                }
                MdhRow::new(
                    row.alpha + angle_rad * normal(),
                    row.a + length_mm * normal(),
                    row.theta + angle_rad * normal(),
                    row.d + length_mm * normal(),
                )
            });
            MdhChain::new(rows)
        }
    }
}

/// Seeds the stream of the cell's hidden errors (apart from the robot's noise).
const CELL_STREAM: u64 = 0x0ce1_1e44_0000_0003;

impl Cell {
    /// The cell of `config` with the truth, errors and faults of `scenario`; the cell's hidden
    /// errors (true frames, sphere positions and sizes, gear phases) are drawn from `seed`.
    pub fn new(config: &Config, scenario: &Scenario, seed: u64) -> Self {
        let nominal = config.nominal_model();
        let chain = true_chain(&nominal.chain, &scenario.true_model);
        let mut true_robot = nominal.with_chain(chain);
        // Every draw is made whatever its magnitude, in a fixed order, so that turning one
        // error off leaves the others as they were.
        let mut rng = SmallRng::seed_from_u64(seed ^ CELL_STREAM);
        let draw3 = |rng: &mut SmallRng| Vector3::from_fn(|_, _| normal(rng));
        let frames = &scenario.frames;
        let base_shift = draw3(&mut rng) * frames.base_sigma_mm;
        let base_turn = draw3(&mut rng) * frames.base_rotation_sigma_deg.to_radians();
        let tool_shift = draw3(&mut rng) * frames.tool_sigma_mm;
        true_robot.base = Pose::from_parts(
            (true_robot.base.translation.vector + base_shift).into(),
            Rotation3::new(base_turn) * true_robot.base.rotation,
        );
        true_robot.tool += tool_shift;
        let plate = &scenario.plate;
        // The world frame is the spheres' own (origin at sphere 1, x towards sphere 2, the xy
        // plane through all three): only the coordinates Table 1 measured can be off.
        let position_sigma = 0.5 * plate.position_uncertainty_mm;
        let mut spheres = config.cell.sphere_centres.map(Some);
        let measured = [(1, 0), (2, 0), (2, 1)];
        for (sphere, axis) in measured {
            let error = normal(&mut rng) * position_sigma;
            if let Some(centre) = &mut spheres[sphere] {
                centre[axis] += error;
            }
        }
        let seats = std::array::from_fn(|_| {
            let diameter_error = rng.random_range(-1.0..=1.0) * plate.diameter_tolerance_mm;
            let axis = draw3(&mut rng);
            SeatGeometry {
                radius_error_mm: 0.5 * diameter_error,
                form_mm: plate.form_mm,
                form_axis: axis.try_normalize(1e-12).unwrap_or_else(Vector3::z),
            }
        });
        let phases: [[f64; 2]; JOINTS] = std::array::from_fn(|_| {
            [
                rng.random_range(0.0..std::f64::consts::TAU),
                rng.random_range(0.0..std::f64::consts::TAU),
            ]
        });
        let joints = joints_of(scenario, &phases);
        for fault in &scenario.faults {
            match fault {
                Fault::SphereMissing { sphere } => spheres[sphere - 1] = None,
                Fault::SphereDisplaced { sphere, offset_mm } => {
                    if let Some(centre) = &mut spheres[sphere - 1] {
                        *centre += Vector3::from(*offset_mm);
                    }
                }
                Fault::JointLimit { joint, limit_deg } => {
                    let limit = limit_deg.to_radians();
                    let current = &mut true_robot.limits.position[joint - 1];
                    *current = current.min(limit);
                }
                _ => {}
            }
        }
        let step_s = config.backend.period_s();
        let elasticity = &scenario.elasticity;
        let gravity = GravityModel::iiwa7(
            &true_robot.chain,
            elasticity.tool_mass_kg,
            Vector3::from(elasticity.tool_com_mm),
        );
        let down_in_base = true_robot.base.rotation.inverse() * -Vector3::z();
        Self {
            nominal,
            true_robot,
            spheres,
            seats,
            sphere_radius_mm: 0.5 * config.cell.sphere_diameter_mm,
            magnet_pull_n: config.cell.magnet_pull_n,
            step_s,
            joints,
            gravity,
            down_in_base,
        }
    }

    /// The true chain of the arm warmed up to its steady state (the cold one without warm-up).
    pub fn warm_chain(&self, scenario: &Scenario) -> MdhChain {
        self.chain_after(scenario, f64::INFINITY)
    }

    /// The true chain `t` seconds after a cold start (as the simulator's clock runs).
    pub fn chain_after(&self, scenario: &Scenario, t: f64) -> MdhChain {
        self.chain_at(scenario, thermal_rise(scenario, t))
    }

    /// The true chain at temperature rise `rise_k` [K] above the cold arm: every length grows
    /// by the links' expansion.
    pub fn chain_at(&self, scenario: &Scenario, rise_k: f64) -> MdhChain {
        let scale = 1.0 + scenario.thermal.expansion_per_k * rise_k;
        MdhChain::new(
            self.true_robot
                .chain
                .rows()
                .map(|row| MdhRow::new(row.alpha, row.a * scale, row.theta, row.d * scale)),
        )
    }
}

/// The joints of `scenario`, with each gear's phases.
fn joints_of(scenario: &Scenario, phases: &[[f64; 2]; JOINTS]) -> Joints {
    let e = &scenario.elasticity;
    let stiffness = e.enabled.then(|| {
        std::array::from_fn(|i| joint::Stiffness {
            k1: e.k1_nm_per_rad[i],
            k2: e.k2_nm_per_rad[i],
            k3: e.k3_nm_per_rad[i],
            t1: e.t1_nm[i],
            t2: e.t2_nm[i],
        })
    });
    let t = &scenario.transmission;
    let error = t.enabled.then(|| {
        std::array::from_fn(|i| {
            // Peak to peak is the sum of the two amplitudes, twice over.
            let half = 0.5 * (t.accuracy_arcmin[i] / 60.0).to_radians();
            joint::TransmissionError {
                output_amplitude: half * (1.0 - t.wave_generator_share),
                output_phase: phases[i][0],
                wave_amplitude: half * t.wave_generator_share,
                wave_cycles: 2.0 * t.ratio[i],
                wave_phase: phases[i][1],
            }
        })
    });
    let estimate_stiffness = (e.enabled && e.reported == scenario::ReportedJoints::LinkEstimate)
        .then_some(e.model_stiffness_nm_per_rad);
    Joints {
        stiffness,
        error,
        estimate_stiffness,
    }
}

/// Temperature rise of the links after `t` seconds of a campaign begun cold [K].
fn thermal_rise(scenario: &Scenario, t: f64) -> f64 {
    let th = &scenario.thermal;
    if !th.enabled {
        return 0.0;
    }
    th.rise_k * (1.0 - (-t.max(0.0) / th.time_constant_s).exp())
}

/// A tracker of `spec` reading `tcp` (world, mm): the reading and its standard deviation per
/// axis [mm] (half the datasheet's maximum permissible error at that distance, in every
/// direction).
pub(crate) fn tracker_reading(
    spec: &scenario::Tracker,
    tcp: &Vector3<f64>,
    rng: &mut SmallRng,
) -> (Vector3<f64>, f64) {
    let line = tcp - Vector3::from(spec.position_mm);
    let distance_m = line.norm() * 1e-3;
    let sigma = 0.5 * (spec.mpe_mm + spec.mpe_per_m_mm * distance_m);
    let radial = line.try_normalize(1e-9).unwrap_or_else(Vector3::x);
    let across = radial
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(|| radial.cross(&Vector3::x()).normalize());
    let up = radial.cross(&across);
    let error = (radial * normal(rng) + across * normal(rng) + up * normal(rng)) * sigma;
    (tcp + error, sigma)
}

fn normal(rng: &mut SmallRng) -> f64 {
    StandardNormal.sample(rng)
}

impl Simulator {
    /// A simulator of `cell` starting at rest at `start` (the joints it reports), all noise from
    /// `seed`; the arm is cold.
    pub fn new(
        cell: Cell,
        scenario: Scenario,
        seed: u64,
        start: JointVector,
    ) -> Result<Self, SimError> {
        if let Some(violation) = cell.true_robot.limits.position_violation(&start) {
            return Err(SimError::StartOutsideLimits(format!("{violation:?}")));
        }
        if !(cell.step_s.is_finite() && cell.step_s > 0.0) {
            return Err(SimError::Invalid(format!(
                "step {} s must be positive",
                cell.step_s
            )));
        }
        let cup = Cup::new(
            scenario.coupling.capture_radius_mm,
            scenario.coupling.contact_stiffness_n_per_m,
            scenario.coupling.contact_damping_ratio,
            scenario.dynamics.mass_kg,
        );
        // In the nominal base frame, like every cycle's (see `impedance_step`).
        let torque_jacobian = rotate_jacobian(
            &cell.nominal.base.rotation.inverse(),
            &cell.nominal.joint_jacobian(&start),
        );
        let true_base_in_nominal_base =
            *(cell.nominal.base.rotation.inverse() * cell.true_robot.base.rotation).matrix();
        let true_chain = cell.chain_at(&scenario, thermal_rise(&scenario, 0.0));
        let mut simulator = Self {
            torque_jacobian,
            true_base_in_nominal_base,
            nominal_frames: [Pose::identity(); JOINTS],
            true_frames: [Pose::identity(); JOINTS],
            cup,
            q: start,
            link: start,
            qd: JointVector::zeros(),
            joint_torque: JointVector::zeros(),
            true_chain,
            thermal_updated_at: 0.0,
            time: 0.0,
            sequence: 0,
            coupling: CouplingState::Free,
            seat_offset: Vector3::zeros(),
            reference: None,
            reference_config: None,
            hold_joints: start,
            last_mode: CommandMode::None,
            last_torque_drive: false,
            last_stiffness: f64::INFINITY,
            holds_since_seating: 0,
            slip_at: None,
            slip_kick: None,
            recapture_after: 0.0,
            stopped: false,
            counters: SimCounters::default(),
            state: RobotState::default(),
            // Separate streams, so turning on the tracker or a delivery fault never changes the
            // robot's own noise.
            rng: SmallRng::seed_from_u64(seed),
            seat_rng: SmallRng::seed_from_u64(seed ^ 0x5ea7_0000_0000_0004),
            delivery_rng: SmallRng::seed_from_u64(seed ^ 0x5eed_de11_7e4e_0001),
            tracker_rng: SmallRng::seed_from_u64(seed ^ 0x7ac6_e400_0000_0002),
            truth_tap: None,
            cell,
            scenario,
        };
        simulator.settle_placed();
        simulator.measure(&Vector6::zeros());
        Ok(simulator)
    }

    pub fn cell(&self) -> &Cell {
        &self.cell
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The latest measured state (what the robot sends).
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    pub fn counters(&self) -> SimCounters {
        self.counters
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// The true arm as it is now: its warm chain in the true base and tool frames. Validation
    /// and tests only.
    pub fn true_model(&self) -> RobotModel {
        self.cell.true_robot.with_chain(self.true_chain.clone())
    }

    /// The torque each joint carries now, without sensor noise [Nm]. Tests only.
    pub fn joint_torque(&self) -> JointVector {
        self.joint_torque
    }

    /// The true TCP in the world frame [mm].
    fn true_tcp(&self) -> Pose {
        let base = self.cell.true_robot.base;
        base * self.true_chain.flange(&self.link)
            * nalgebra::Translation3::from(self.cell.true_robot.tool)
    }

    /// The hidden truth. Validation and tests only.
    pub fn ground_truth(&self) -> GroundTruth {
        GroundTruth {
            joints: self.link,
            reported_joints: self.q,
            tcp: self.true_tcp(),
            coupling: self.coupling,
            spheres: self.cell.spheres,
        }
    }

    /// A virtual laser tracker's reading of the true TCP (world frame, mm): its error is
    /// normal in the line of sight and across it, with the datasheet's maximum permissible
    /// error at the distance as two standard deviations. Validation only.
    pub fn tracker_measurement(&mut self) -> Vector3<f64> {
        let tcp = self.true_tcp().translation.vector;
        tracker_reading(&self.scenario.tracker, &tcp, &mut self.tracker_rng).0
    }

    /// A tap the simulator publishes its true TCP into every step, for a simulated tracker
    /// ([`tracker::SimulatedTracker`]) on another thread.
    pub fn truth_tap(&mut self) -> Arc<TruthTap> {
        let tap = Arc::clone(self.truth_tap.get_or_insert_with(Arc::default));
        self.publish_truth();
        tap
    }

    fn publish_truth(&self) {
        if let Some(tap) = &self.truth_tap {
            tap.publish(&self.true_tcp().translation.vector, self.time);
        }
    }

    /// Puts the arm at joints `q` (as it reports them), at rest, uncoupled, its joints settled under
    /// its weight (validation measurements, test set-ups).
    pub fn place(&mut self, q: JointVector) {
        self.q = q;
        self.qd = JointVector::zeros();
        self.coupling = CouplingState::Free;
        self.reference = None;
        self.reference_config = None;
        self.hold_joints = q;
        self.settle_placed();
        self.measure(&Vector6::zeros());
    }

    /// Brings the links to the warm-up they reach after `t` seconds from a cold start
    /// (validation measurements taken after a campaign, tests).
    pub fn warm_up_to(&mut self, t: f64) {
        self.true_chain = self
            .cell
            .chain_at(&self.scenario, thermal_rise(&self.scenario, t));
        self.settle_placed();
    }

    /// Settles the links of an arm at rest under its weight alone.
    fn settle_placed(&mut self) {
        self.link = self.q;
        for _ in 0..PLACEMENT_PASSES {
            self.true_frames = self.true_chain.frames(&self.link);
            self.joint_torque = self
                .cell
                .gravity
                .torques(&self.true_frames, &self.cell.down_in_base);
            self.link = self.cell.joints.link_angles(&self.q, &self.joint_torque);
        }
    }

    /// Whether the next state reaches the daemon (the dropped- and late-cycle faults).
    pub fn delivery(&mut self) -> Delivery {
        for fault in &self.scenario.faults {
            match *fault {
                Fault::Stall { at_s } if self.time >= at_s => return Delivery::Hang,
                // Each delivery fault draws once per cycle, in file order.
                Fault::DroppedCycles { probability }
                    if self.delivery_rng.random::<f64>() < probability =>
                {
                    self.counters.dropped_cycles += 1;
                    return Delivery::Dropped;
                }
                Fault::LateCycles {
                    probability,
                    delay_ms,
                } if self.delivery_rng.random::<f64>() < probability => {
                    self.counters.late_cycles += 1;
                    return Delivery::Late(delay_ms * 1e-3);
                }
                _ => {}
            }
        }
        Delivery::OnTime
    }

    /// Advances the cell by one step under `command` and measures the new state.
    pub fn step(&mut self, command: &Command) {
        self.advance(Drive::Command(command));
    }

    /// Advances the cell by one step with the drives delivering `torque` on top of the
    /// robot's gravity compensation (a joint-impedance overlay at zero stiffness: FRI's torque
    /// mode, the Cartesian impedance computed by the client), `joints` the client's joint
    /// setpoint (reported as commanded), and measures the new state.
    pub fn step_torque(&mut self, joints: &JointVector, torque: &JointVector) {
        self.advance(Drive::Torque { joints, torque });
    }

    fn advance(&mut self, drive: Drive<'_>) {
        let dt = self.cell.step_s;
        let (mode, torque_drive) = match drive {
            Drive::Command(command) => (command.mode, false),
            // The TCP's dynamics are the Cartesian impedance's, driven by the client's torques.
            Drive::Torque { .. } => (CommandMode::CartesianImpedance, true),
        };
        let stop_now = self.protective_stop_at(self.time);
        if stop_now && !self.stopped {
            self.counters.protective_stops += 1;
        }
        self.stopped = stop_now;
        if self.scenario.thermal.enabled && self.time - self.thermal_updated_at >= THERMAL_UPDATE_S
        {
            self.true_chain = self
                .cell
                .chain_at(&self.scenario, thermal_rise(&self.scenario, self.time));
            self.thermal_updated_at = self.time;
        }
        let external_wrench = if self.stopped {
            // The brakes hold the arm; commands are ignored.
            self.qd = JointVector::zeros();
            self.hold_joints = self.q;
            Vector6::zeros()
        } else {
            if mode != self.last_mode || torque_drive != self.last_torque_drive {
                if mode == CommandMode::None {
                    self.hold_joints = self.q;
                }
                self.reference = None;
                self.reference_config = None;
            }
            match drive {
                Drive::Command(command) => match command.mode {
                    CommandMode::CartesianImpedance => self.impedance_step(drive, dt),
                    CommandMode::JointPosition => self.joint_step(&command.joints, dt),
                    CommandMode::None => {
                        let hold = self.hold_joints;
                        self.joint_step(&hold, dt)
                    }
                },
                Drive::Torque { .. } => self.impedance_step(drive, dt),
            }
        };
        self.last_mode = mode;
        self.last_torque_drive = torque_drive;
        self.time += dt;
        self.sequence += 1;
        self.state.commanded_joints = match drive {
            Drive::Command(command) => match command.mode {
                CommandMode::JointPosition => command.joints,
                CommandMode::CartesianImpedance => {
                    self.reference.map_or(self.q, |(_, _, reference)| reference)
                }
                CommandMode::None => self.hold_joints,
            },
            Drive::Torque { joints, .. } => *joints,
        };
        self.state.mode = if self.stopped {
            CommandMode::None
        } else {
            mode
        };
        self.measure(&external_wrench);
    }

    fn protective_stop_at(&self, t: f64) -> bool {
        self.scenario.faults.iter().any(|fault| match *fault {
            Fault::ProtectiveStop { at_s, duration_s } => t >= at_s && t < at_s + duration_s,
            _ => false,
        })
    }

    fn spike_at(&self, t: f64) -> Vector3<f64> {
        let mut force = Vector3::zeros();
        for fault in &self.scenario.faults {
            if let Fault::ForceSpike {
                at_s,
                force_n,
                duration_ms,
            } = *fault
                && t >= at_s
                && t < at_s + duration_ms * 1e-3
            {
                force += Vector3::from(force_n);
            }
        }
        force
    }

    fn slip_scheduled_for(&self, hold: u32) -> bool {
        self.scenario
            .faults
            .iter()
            .any(|fault| matches!(*fault, Fault::CouplingSlip { at_hold } if at_hold == hold))
    }

    /// Counts recording holds (a stiffness drop while seated, the settle excluded) and fires a
    /// scheduled slip.
    fn track_holds(&mut self, stiffness: f64) {
        if let CouplingState::Seated { .. } = self.coupling {
            if stiffness < self.last_stiffness {
                if self.holds_since_seating > 0 {
                    self.counters.holds += 1;
                    if self.slip_scheduled_for(self.counters.holds) {
                        self.slip_at = Some(self.time + SLIP_DELAY_S);
                    }
                }
                self.holds_since_seating += 1;
            }
        }
        self.last_stiffness = stiffness;
    }

    /// Joint-position mode: a stiff, critically damped servo of the joints it reports, within
    /// the limits; the joints carry the arm's weight and hold off any push on the TCP.
    fn joint_step(&mut self, target: &JointVector, dt: f64) -> Vector6<f64> {
        let omega = JOINT_MODE_RAD_S;
        let acceleration = (target - self.q) * (omega * omega) - self.qd * (2.0 * omega);
        self.qd += acceleration * dt;
        self.integrate(dt);
        self.true_frames = self.true_chain.frames(&self.link);
        self.joint_torque = self
            .cell
            .gravity
            .torques(&self.true_frames, &self.cell.down_in_base);
        // A push on a position-controlled arm moves it only by what it twists the joints.
        let mut external = Vector6::zeros();
        external
            .fixed_rows_mut::<3>(0)
            .copy_from(&self.spike_at(self.time));
        if external != Vector6::zeros() {
            let tcp_in_base =
                self.true_frames[JOINTS - 1] * nalgebra::Point3::from(self.cell.true_robot.tool);
            let jacobian =
                crate::model::jacobian::geometric_jacobian(&self.true_frames, &tcp_in_base.coords);
            self.joint_torque -= jacobian.tr_mul(&wrench_in_base(
                &self.cell.true_robot.base.rotation,
                &external,
            ));
        }
        self.link = self.cell.joints.link_angles(&self.q, &self.joint_torque);
        if let CouplingState::Seated { sphere } = self.coupling
            && let Some(centre) = self.cell.spheres[sphere]
        {
            // A position-controlled arm is far stiffer than the magnet: moving off the centre
            // tears the coupling off.
            if (self.true_tcp().translation.vector - centre).norm() > 0.5 {
                self.coupling = CouplingState::Free;
                self.counters.pull_offs += 1;
            }
        }
        external
    }

    /// The null-space target: the nominal joints of the commanded pose and arm angle, in the
    /// arm's current configuration; kept while the setpoint does not change.
    fn null_space_reference(&mut self, command: &Command) -> JointVector {
        if let Some((pose, psi, q)) = self.reference
            && pose == command.pose
            && psi == command.arm_angle
        {
            return q;
        }
        // The configuration is fixed when Cartesian commanding starts, as a real controller
        // keeps its status bits: passing near a singularity must not switch the solution.
        let config = match self.reference_config {
            Some(config) => config,
            None => {
                let config = self
                    .cell
                    .nominal
                    .arm_angle(&self.q)
                    .map_or(ArmConfig::ALL[0], |(_, config)| config);
                self.reference_config = Some(config);
                config
            }
        };
        // A setpoint without a solution keeps the last reference (or the arm where it is).
        let fallback = self.reference.map_or(self.q, |(_, _, q)| q);
        let q = self
            .cell
            .nominal
            .inverse(&command.pose, command.arm_angle, config)
            .unwrap_or(fallback);
        self.reference = Some((command.pose, command.arm_angle, q));
        q
    }

    /// The TCP as a virtual mass and inertia under the impedance's wrench (the robot's own,
    /// from a Cartesian command, or the one a client's joint torques exert) and the
    /// environment's, mapped to joint velocities with the null space regulated.
    fn impedance_step(&mut self, drive: Drive<'_>, dt: f64) -> Vector6<f64> {
        let dynamics = &self.scenario.dynamics;
        let (mass, inertia) = (dynamics.mass_kg, dynamics.inertia_kg_m2);
        let null_omega = dynamics.null_space_rad_s;
        if let Drive::Command(command) = drive {
            // A client's torques carry no stiffness: the scheduled slips count Cartesian holds.
            self.track_holds(command.impedance.translational.max());
        }

        // Kinematics in the base frame, turned into the world frame once: cheaper than moving
        // every link frame into the world.
        let base = self.cell.nominal.base;
        let nominal_sin_cos = self.cell.nominal.chain.joint_sin_cos(&self.q);
        self.cell
            .nominal
            .chain
            .frames_into(&nominal_sin_cos, &mut self.nominal_frames);
        let frames = &self.nominal_frames;
        let tcp_in_base = frames[JOINTS - 1] * nalgebra::Point3::from(self.cell.nominal.tool);
        let flange = base * frames[JOINTS - 1];
        let tcp = base * tcp_in_base;
        // The Jacobian stays in the base frame: the damped least squares below is invariant
        // under rotating both of its 3-row blocks, so rotating the two 6-vectors in and out
        // costs less than rotating the 6x7 matrix into the world.
        let jacobian = crate::model::jacobian::geometric_jacobian(frames, &tcp_in_base.coords);
        let base_rotation = base.rotation;
        let velocity = jacobian * self.qd;
        let linear_velocity = base_rotation * velocity.fixed_rows::<3>(0).into_owned();
        let angular_velocity = base_rotation * velocity.fixed_rows::<3>(3).into_owned();

        // Impedance wrench, world frame [N], [Nm]; positions in mm, stiffness in N/m.
        let (force, moment, null_torque) = match drive {
            Drive::Command(command) => {
                let tcp = TcpMotion {
                    position: tcp.coords,
                    flange_rotation: flange.rotation,
                    linear_velocity,
                    angular_velocity,
                };
                let (force, moment) = cartesian_wrench(command, &tcp, mass, inertia);
                (force, moment, None)
            }
            Drive::Torque { torque, .. } => {
                // The wrench the torque exerts at the TCP, and the rest, which only moves the
                // null space.
                let wrench = crate::model::jacobian::wrench_for_torque(&jacobian, torque);
                let null_torque =
                    torque - crate::model::jacobian::in_metres(&jacobian).tr_mul(&wrench);
                let force = base_rotation * wrench.fixed_rows::<3>(0).into_owned();
                let moment = base_rotation * wrench.fixed_rows::<3>(3).into_owned();
                (force, moment, Some(null_torque))
            }
        };

        // The environment, on the true arm: its links where the joints put them.
        let true_base = self.cell.true_robot.base;
        let true_sin_cos = self.true_chain.joint_sin_cos(&self.link);
        self.true_chain
            .frames_into(&true_sin_cos, &mut self.true_frames);
        let true_frames = &self.true_frames;
        let true_tcp_in_base =
            true_frames[JOINTS - 1] * nalgebra::Point3::from(self.cell.true_robot.tool);
        let true_flange = true_base * true_frames[JOINTS - 1];
        let true_position = (true_base * true_tcp_in_base).coords;
        let true_rotation = true_flange.rotation;
        let mut external_force = self.spike_at(self.time);
        let mut external_moment = Vector3::zeros();
        if self.coupling == CouplingState::Free {
            for (index, sphere) in self.cell.spheres.iter().enumerate() {
                let Some(centre) = sphere else { continue };
                let Some(contact) = self.cup.contact(
                    &true_rotation,
                    &true_position,
                    &linear_velocity,
                    centre,
                    self.cell.sphere_radius_mm,
                ) else {
                    continue;
                };
                external_force += contact.force;
                external_moment += contact.moment;
                let seat = &self.scenario.coupling;
                if contact.all_faces
                    && contact.offset.xy().norm() < seat.seat_lateral_mm
                    && linear_velocity.norm() < seat.seat_speed_mm_s
                    && self.time >= self.recapture_after
                {
                    self.coupling = CouplingState::Seated { sphere: index };
                    let repeatability = seat.seat_repeatability_mm;
                    let rng = &mut self.seat_rng;
                    self.seat_offset = Vector3::from_fn(|_, _| repeatability * normal(rng));
                    self.counters.seatings += 1;
                    self.holds_since_seating = 0;
                    if let Drive::Command(command) = drive {
                        self.last_stiffness = command.impedance.translational.max();
                    }
                }
            }
        }

        // The TCP's next velocity: virtual mass and inertia under all forces.
        let mut target_velocity = Vector6::zeros();
        let linear_acceleration = (force + external_force) * (1e3 / mass);
        let angular_acceleration = (moment + external_moment) / inertia;
        target_velocity
            .fixed_rows_mut::<3>(0)
            .copy_from(&(linear_velocity + linear_acceleration * dt));
        target_velocity
            .fixed_rows_mut::<3>(3)
            .copy_from(&(angular_velocity + angular_acceleration * dt));

        if let CouplingState::Seated { sphere } = self.coupling
            && let Some(centre) = self.cell.spheres[sphere]
        {
            // The ball joint holds off every other force on the TCP.
            let seat_force = -(force + external_force);
            let axis = true_rotation * Vector3::z();
            let slip_now = self.slip_at.is_some_and(|t| self.time >= t);
            if slip_now || coupling::pulls_off(&seat_force, &axis, self.cell.magnet_pull_n) {
                self.coupling = CouplingState::Free;
                if slip_now {
                    self.slip_at = None;
                    self.counters.slips += 1;
                    self.recapture_after = self.time + SLIP_RECAPTURE_DELAY_S;
                    let sideways = true_rotation * Vector3::x();
                    self.slip_kick = Some(sideways * SLIP_SPEED_MM_S);
                } else {
                    self.counters.pull_offs += 1;
                }
            } else {
                external_force += seat_force;
                // Where this seating holds the TCP: the sphere's centre, off by the seat's
                // repeatability and by the sphere's own size and form along the cup's axis.
                let seat =
                    centre + self.seat_offset - axis * self.cell.seats[sphere].lift_mm(&axis);
                let drift = seat - true_position;
                let mut correction = drift * (SEAT_CORRECTION_GAIN / dt);
                let speed = correction.norm();
                if speed > SEAT_CORRECTION_SPEED_MM_S {
                    correction *= SEAT_CORRECTION_SPEED_MM_S / speed;
                }
                target_velocity
                    .fixed_rows_mut::<3>(0)
                    .copy_from(&correction);
            }
        }
        if let Some(kick) = self.slip_kick.take() {
            target_velocity.fixed_rows_mut::<3>(0).copy_from(&kick);
        }

        // Seated, the TCP's linear velocity is the true arm's: the ball joint holds the true
        // TCP, whatever the controller believes.
        let mut jacobian = jacobian;
        if let CouplingState::Seated { .. } = self.coupling {
            let true_jacobian =
                crate::model::jacobian::geometric_jacobian(true_frames, &true_tcp_in_base.coords);
            let linear = self.true_base_in_nominal_base * true_jacobian.fixed_rows::<3>(0);
            jacobian.fixed_rows_mut::<3>(0).copy_from(&linear);
        }
        // Null space: the robot's damped spring towards the arm angle's joint vector, or the
        // client's torque on the arm's null-space inertia.
        let null_acceleration = match (drive, null_torque) {
            (Drive::Command(command), _) => {
                let reference = self.null_space_reference(command);
                (reference - self.q) * (null_omega * null_omega) - self.qd * (2.0 * null_omega)
            }
            (Drive::Torque { .. }, Some(null_torque)) => null_torque / NULL_SPACE_INERTIA_KG_M2,
            (Drive::Torque { .. }, None) => JointVector::zeros(),
        };
        let null_velocity = self.qd + null_acceleration * dt;
        let mut target_in_base = Vector6::zeros();
        target_in_base.fixed_rows_mut::<3>(0).copy_from(
            &base_rotation
                .inverse_transform_vector(&target_velocity.fixed_rows::<3>(0).into_owned()),
        );
        target_in_base.fixed_rows_mut::<3>(3).copy_from(
            &base_rotation
                .inverse_transform_vector(&target_velocity.fixed_rows::<3>(3).into_owned()),
        );
        let task = target_in_base - jacobian * null_velocity;
        // J J^T + damping, its lower triangle only: all the Cholesky factorisation reads.
        let mut gram = Matrix6::identity() * PSEUDO_INVERSE_DAMPING;
        for column in jacobian.column_iter() {
            gram.syger(1.0, &column, &column, 1.0);
        }
        self.qd = match Cholesky::new(gram) {
            Some(cholesky) => null_velocity + jacobian.tr_mul(&cholesky.solve(&task)),
            None => JointVector::zeros(),
        };
        self.integrate(dt);

        // The joints carry the arm's weight and the impedance's torque (what the drives
        // deliver, and what holds the environment's push off when it balances it); they twist
        // under it. The weight is this cycle's: the arm moves micrometres a cycle.
        let mut impedance_wrench = Vector6::zeros();
        impedance_wrench.fixed_rows_mut::<3>(0).copy_from(&force);
        impedance_wrench.fixed_rows_mut::<3>(3).copy_from(&moment);
        self.torque_jacobian = jacobian;
        let drive_torque = match drive {
            Drive::Command(_) => self
                .torque_jacobian
                .tr_mul(&wrench_in_base(&base_rotation, &impedance_wrench)),
            Drive::Torque { torque, .. } => *torque,
        };
        self.joint_torque = self
            .cell
            .gravity
            .torques(&self.true_frames, &self.cell.down_in_base)
            + drive_torque;
        self.link = self.cell.joints.link_angles(&self.q, &self.joint_torque);
        let mut external_wrench = Vector6::zeros();
        external_wrench
            .fixed_rows_mut::<3>(0)
            .copy_from(&external_force);
        external_wrench
            .fixed_rows_mut::<3>(3)
            .copy_from(&external_moment);
        external_wrench
    }

    /// Integrates the joint velocities, keeping the joint velocity and position limits.
    fn integrate(&mut self, dt: f64) {
        let limits = &self.cell.true_robot.limits;
        let mut scale: f64 = 1.0;
        for i in 0..JOINTS {
            let ratio = self.qd[i].abs() / limits.velocity[i];
            if ratio > scale {
                scale = ratio;
            }
        }
        if scale > 1.0 {
            self.qd /= scale;
        }
        for i in 0..JOINTS {
            let next = self.q[i] + self.qd[i] * dt;
            let limit = limits.position[i];
            if next.abs() > limit {
                self.q[i] = limit.copysign(next);
                self.qd[i] = 0.0;
            } else {
                self.q[i] = next;
            }
        }
    }

    /// Fills the state the robot reports, drawing the sensor noise in a fixed order: the
    /// encoders' motor-side angles, the torque sensors' joint torques, and the estimated
    /// external wrench and its joint torques.
    fn measure(&mut self, external: &Vector6<f64>) {
        self.publish_truth();
        let noise = &self.scenario.noise;
        let external_torque = self
            .torque_jacobian
            .tr_mul(&wrench_in_base(&self.cell.nominal.base.rotation, external));
        let rng = &mut self.rng;
        let state = &mut self.state;
        state.time = self.time;
        state.sequence = self.sequence;
        state.session = SessionState::CommandingActive;
        state.quality = ConnectionQuality::Excellent;
        state.safety = if self.stopped {
            SafetyState::ProtectiveStop
        } else {
            SafetyState::Normal
        };
        for i in 0..JOINTS {
            state.measured_joints[i] = self.q[i] + noise.encoder_rad * normal(rng);
        }
        // The external torque is estimated as the measured torque less the model's, so it
        // carries the same sensor noise.
        for i in 0..JOINTS {
            let sensor = noise.torque_nm * normal(rng);
            state.measured_torque[i] = self.joint_torque[i] + sensor;
            state.external_torque[i] = external_torque[i] + sensor;
            // The reading the robot sends: its estimate from the encoder and the torque sensor,
            // each with its noise, when it makes one; else the encoder's.
            let encoder =
                self.cell
                    .joints
                    .reported(i, state.measured_joints[i], -self.joint_torque[i]);
            state.measured_joints[i] =
                self.cell
                    .joints
                    .reported(i, encoder, state.measured_torque[i]);
        }
        for i in 0..3 {
            state.external_force[i] = external[i] + noise.force_n * normal(rng);
        }
        for i in 0..3 {
            state.external_moment[i] = external[3 + i] + noise.moment_nm * normal(rng);
        }
    }
}

/// What drives a step: a command the robot's own controller executes, or a client's joint
/// torques.
#[derive(Clone, Copy)]
enum Drive<'a> {
    Command(&'a Command),
    Torque {
        joints: &'a JointVector,
        torque: &'a JointVector,
    },
}

/// A world-frame wrench in the base frame whose rotation is `base_rotation`, its force times
/// 1e-3 (mm to m): what the transpose of a base-frame Jacobian with linear rows in mm/rad maps
/// to joint torques in Nm.
fn wrench_in_base(base_rotation: &Rotation3<f64>, wrench: &Vector6<f64>) -> Vector6<f64> {
    let mut local = Vector6::zeros();
    local.fixed_rows_mut::<3>(0).copy_from(
        &(base_rotation.inverse_transform_vector(&wrench.fixed_rows::<3>(0).into_owned()) * 1e-3),
    );
    local.fixed_rows_mut::<3>(3).copy_from(
        &base_rotation.inverse_transform_vector(&wrench.fixed_rows::<3>(3).into_owned()),
    );
    local
}

/// A geometric Jacobian with both 3-row blocks turned by `rotation` (into another frame).
fn rotate_jacobian(
    rotation: &Rotation3<f64>,
    jacobian: &SMatrix<f64, 6, JOINTS>,
) -> SMatrix<f64, 6, JOINTS> {
    let rotation = rotation.matrix();
    let mut turned = SMatrix::<f64, 6, JOINTS>::zeros();
    turned
        .fixed_rows_mut::<3>(0)
        .copy_from(&(rotation * jacobian.fixed_rows::<3>(0)));
    turned
        .fixed_rows_mut::<3>(3)
        .copy_from(&(rotation * jacobian.fixed_rows::<3>(3)));
    turned
}

impl Simulator {
    /// Scripted seating for benchmarks and demos (not the daemon's way, which is the campaign):
    /// places the arm at `start` (the coupling on its axis before a sphere), moves along the
    /// cup axis at 25 mm/s with (50, 50, 100) N/m until the force against the motion exceeds
    /// 7.5 N, then settles 5 s at 5 N/m. Returns the coupled setpoint (the controller's TCP
    /// position, the approach orientation), or `None` when no coupling seated.
    pub fn seat_scripted(&mut self, start: Pose, arm: ArmConfig) -> Option<Pose> {
        let q = self.cell.nominal.inverse(&start, 0.0, arm).ok()?;
        self.place(q);
        let axis = start.rotation * Vector3::z();
        let contact = crate::hal::Impedance {
            translational: Vector3::new(50.0, 50.0, 100.0),
            rotational: 150.0,
            damping_ratio: 0.7,
        };
        let command = |pose: Pose, impedance| Command {
            mode: CommandMode::CartesianImpedance,
            pose,
            arm_angle: 0.0,
            impedance,
            ..Command::default()
        };
        let step_mm = 25.0 * self.cell.step_s;
        let mut setpoint = start;
        for cycle in 0..20_000 {
            setpoint = nalgebra::Translation3::from(axis * (step_mm * cycle as f64)) * start;
            self.step(&command(setpoint, contact));
            if -self.state.external_force.dot(&axis) > 7.5 {
                break;
            }
        }
        let settle = command(setpoint, crate::hal::Impedance::uniform(5.0, 150.0, 0.7));
        for _ in 0..5000 {
            self.step(&settle);
        }
        if self.coupling == CouplingState::Free {
            return None;
        }
        let tcp = self.cell.nominal.tcp(&self.q);
        Some(Pose::from_parts(tcp.translation, setpoint.rotation))
    }
}
