//! The Cartesian impedance of Algorithm 2 computed on the client's side, for a robot whose own
//! impedance cannot follow it.
//!
//! FRI fixes the robot controller's stiffness when the session starts, while Algorithm 2
//! changes it between its phases (50/50/100 N/m approaching, 5 N/m settling and recording,
//! 20 N/m moving). So over FRI the robot runs a joint-impedance overlay at zero stiffness, which
//! compensates gravity and adds the client's joint torques, and this controller computes those
//! torques every cycle from the measured joints and the nominal model:
//!
//! - the TCP's spring and damper, per axis of the setpoint frame, `F = K e - D v` with
//!   `D = 2 zeta sqrt(K m)` for an apparent mass `m` (and the same about the axes with an
//!   apparent inertia), mapped to the joints by the Jacobian's transpose;
//! - the null space (the arm angle): a damped spring towards the joints of the commanded pose
//!   and arm angle, projected off the TCP's directions so it never pushes the TCP;
//! - joint moves and holds: a joint-space spring and damper to the setpoint, its velocity
//!   taken from the setpoint's own change;
//! - every torque within the joints' limits and a rate limit, so a jump of the setpoint (or a
//!   new session) ramps rather than kicks.
//!
//! It is the same law the simulated robot's own Cartesian impedance follows, so a campaign
//! over FRI and one in-process record the same poses. The joint velocities are estimated from
//! the measured joints (FRI sends none), filtered. Nothing here allocates: it runs in the
//! control cycle.

use nalgebra::{Point3, Rotation3, Vector3, Vector6};

use super::{Command, CommandMode};
use crate::model::jacobian::{geometric_jacobian, in_metres, null_space_part, wrench_for_torque};
use crate::model::{ArmConfig, JOINTS, JointVector, Pose, RobotModel, rotation_vector};

/// The controller's gains and limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImpedanceSettings {
    /// The TCP's apparent mass [kg], for the translational damping.
    pub mass_kg: f64,
    /// The TCP's apparent rotational inertia [kg m^2], for the rotational damping.
    pub inertia_kg_m2: f64,
    /// The arm's apparent inertia in the null space [kg m^2].
    pub null_space_inertia_kg_m2: f64,
    /// Natural frequency of the null-space (arm angle) regulation [rad/s], critically damped.
    pub null_space_rad_s: f64,
    /// Each joint's apparent inertia for joint moves and holds [kg m^2].
    pub joint_inertia_kg_m2: [f64; JOINTS],
    /// Natural frequency of joint moves and holds [rad/s].
    pub joint_rad_s: f64,
    /// Damping ratio of joint moves and holds.
    pub joint_damping_ratio: f64,
    /// Largest torque each joint is sent [Nm] (the iiwa 7's rated torques by default); a
    /// torque beyond it scales the whole vector down.
    pub max_torque_nm: [f64; JOINTS],
    /// Fastest a joint's torque may change [Nm/s] (the whole vector is slowed to it).
    pub max_torque_rate_nm_s: f64,
    /// Cut-off of the first-order filter on the joint velocities [Hz].
    pub velocity_filter_hz: f64,
}

impl ImpedanceSettings {
    /// The gains matching the simulated cell's virtual dynamics, within `model`'s torque limits.
    pub fn for_model(model: &RobotModel) -> Self {
        Self {
            mass_kg: 3.0,
            inertia_kg_m2: 0.05,
            // The simulated arm's `sim::NULL_SPACE_INERTIA_KG_M2` (a test keeps them equal).
            null_space_inertia_kg_m2: 0.5,
            null_space_rad_s: 30.0,
            joint_inertia_kg_m2: [1.0, 1.0, 0.3, 0.5, 0.1, 0.1, 0.05],
            joint_rad_s: 25.0,
            joint_damping_ratio: 1.0,
            max_torque_nm: model.limits.torque,
            max_torque_rate_nm_s: 2000.0,
            velocity_filter_hz: 100.0,
        }
    }
}

/// One cycle's output: what to send the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointCommand {
    /// The joint setpoint (the measured joints, or a joint move's setpoint) [rad].
    pub joints: JointVector,
    /// The torque to add on top of the robot's gravity compensation [Nm].
    pub torque: JointVector,
}

/// The client-side Cartesian and joint impedance, stepped once per cycle.
pub struct ImpedanceController {
    model: RobotModel,
    settings: ImpedanceSettings,
    frames: [Pose; JOINTS],
    /// The last measured joints and their robot time.
    last: Option<(JointVector, f64)>,
    velocity: JointVector,
    torque: JointVector,
    /// Joints held while there is no command (where the arm was when it lost it).
    hold: Option<JointVector>,
    /// A joint move's last setpoint, for its velocity.
    last_setpoint: Option<JointVector>,
    /// The null-space target and the setpoint it was solved for.
    reference: Option<(Pose, f64, JointVector)>,
    /// The arm's configuration when Cartesian commanding started (kept through singularities).
    reference_config: Option<ArmConfig>,
    last_mode: CommandMode,
}

impl ImpedanceController {
    pub fn new(model: RobotModel, settings: ImpedanceSettings) -> Self {
        Self {
            model,
            settings,
            frames: [Pose::identity(); JOINTS],
            last: None,
            velocity: JointVector::zeros(),
            torque: JointVector::zeros(),
            hold: None,
            last_setpoint: None,
            reference: None,
            reference_config: None,
            last_mode: CommandMode::None,
        }
    }

    pub fn settings(&self) -> &ImpedanceSettings {
        &self.settings
    }

    /// The joint velocities the controller estimates [rad/s].
    pub fn velocity(&self) -> &JointVector {
        &self.velocity
    }

    /// Forgets the arm's motion and ramps the torque from zero: a new session, or the robot
    /// having held on its own meanwhile.
    pub fn restart(&mut self) {
        self.last = None;
        self.velocity = JointVector::zeros();
        self.torque = JointVector::zeros();
        self.hold = None;
        self.last_setpoint = None;
        self.reference = None;
        self.reference_config = None;
        self.last_mode = CommandMode::None;
    }

    /// Takes the cycle's measured joints at robot time `time` [s] (the velocity estimate).
    pub fn observe(&mut self, q: &JointVector, time: f64) {
        if let Some((last_q, last_time)) = self.last {
            let dt = time - last_time;
            if dt > 0.0 && dt < 0.1 {
                let raw = (q - last_q) / dt;
                let tau = 1.0 / (2.0 * std::f64::consts::PI * self.settings.velocity_filter_hz);
                let alpha = dt / (tau + dt);
                self.velocity += (raw - self.velocity) * alpha;
            } else {
                self.velocity = JointVector::zeros();
            }
        }
        self.last = Some((*q, time));
    }

    /// The torque for `command` at the measured joints `q`, each cycle's period `dt` [s].
    pub fn step(&mut self, q: &JointVector, command: &Command, dt: f64) -> JointCommand {
        if command.mode != self.last_mode {
            self.reference = None;
            self.reference_config = None;
            self.last_setpoint = None;
            self.hold = None;
        }
        self.last_mode = command.mode;
        let (joints, wanted) = match command.mode {
            CommandMode::CartesianImpedance => (*q, self.cartesian(q, command)),
            CommandMode::JointPosition => {
                let setpoint_velocity = match self.last_setpoint {
                    Some(last) if dt > 0.0 => (command.joints - last) / dt,
                    _ => JointVector::zeros(),
                };
                self.last_setpoint = Some(command.joints);
                (
                    command.joints,
                    self.joint_spring(q, &command.joints, &setpoint_velocity),
                )
            }
            CommandMode::None => {
                let hold = *self.hold.get_or_insert(*q);
                (hold, self.joint_spring(q, &hold, &JointVector::zeros()))
            }
        };
        // Both limits scale the whole vector, never one joint: clipping a joint would turn a
        // null-space torque into a push on the TCP.
        let wanted = if wanted.iter().all(|t| t.is_finite()) {
            wanted
        } else {
            JointVector::zeros()
        };
        let over_limit = (0..JOINTS)
            .map(|i| wanted[i].abs() / self.settings.max_torque_nm[i])
            .fold(1.0, f64::max);
        let target = wanted / over_limit;
        let step = self.settings.max_torque_rate_nm_s * dt.max(0.0);
        let change = target - self.torque;
        let over_rate = change.amax() / step;
        self.torque += if over_rate > 1.0 {
            change / over_rate
        } else {
            change
        };
        JointCommand {
            joints,
            torque: self.torque,
        }
    }

    fn joint_spring(
        &self,
        q: &JointVector,
        setpoint: &JointVector,
        setpoint_velocity: &JointVector,
    ) -> JointVector {
        let omega = self.settings.joint_rad_s;
        let zeta = self.settings.joint_damping_ratio;
        JointVector::from_fn(|i, _| {
            let inertia = self.settings.joint_inertia_kg_m2[i];
            inertia
                * (omega * omega * (setpoint[i] - q[i])
                    + 2.0 * zeta * omega * (setpoint_velocity[i] - self.velocity[i]))
        })
    }

    /// The null-space target: the nominal joints of the commanded pose and arm angle in the
    /// configuration commanding started in; kept while the setpoint does not change, and the
    /// last one kept when a setpoint has no solution.
    fn null_space_reference(&mut self, q: &JointVector, command: &Command) -> JointVector {
        if let Some((pose, psi, reference)) = self.reference
            && pose == command.pose
            && psi == command.arm_angle
        {
            return reference;
        }
        let config = *self.reference_config.get_or_insert_with(|| {
            self.model
                .arm_angle(q)
                .map_or(ArmConfig::ALL[0], |(_, config)| config)
        });
        let fallback = self.reference.map_or(*q, |(_, _, reference)| reference);
        let reference = self
            .model
            .inverse(&command.pose, command.arm_angle, config)
            .unwrap_or(fallback);
        self.reference = Some((command.pose, command.arm_angle, reference));
        reference
    }

    fn cartesian(&mut self, q: &JointVector, command: &Command) -> JointVector {
        let settings = self.settings;
        let sin_cos = self.model.chain.joint_sin_cos(q);
        self.model.chain.frames_into(&sin_cos, &mut self.frames);
        let base = self.model.base;
        let tcp_in_base = self.frames[JOINTS - 1] * Point3::from(self.model.tool);
        let flange_rotation = base.rotation * self.frames[JOINTS - 1].rotation;
        let tcp = base * tcp_in_base;
        let jacobian = geometric_jacobian(&self.frames, &tcp_in_base.coords);
        let velocity = jacobian * self.velocity;
        let linear_velocity = base.rotation * velocity.fixed_rows::<3>(0).into_owned();
        let angular_velocity = base.rotation * velocity.fixed_rows::<3>(3).into_owned();

        let (force, moment) = cartesian_wrench(
            command,
            &TcpMotion {
                position: tcp.coords,
                flange_rotation,
                linear_velocity,
                angular_velocity,
            },
            settings.mass_kg,
            settings.inertia_kg_m2,
        );

        // In the base frame, through the Jacobian in m/rad: N and Nm to Nm.
        let mut wrench = Vector6::zeros();
        wrench
            .fixed_rows_mut::<3>(0)
            .copy_from(&base.rotation.inverse_transform_vector(&force));
        wrench
            .fixed_rows_mut::<3>(3)
            .copy_from(&base.rotation.inverse_transform_vector(&moment));
        let task = in_metres(&jacobian).tr_mul(&wrench);

        let reference = self.null_space_reference(q, command);
        let omega = settings.null_space_rad_s;
        let null = ((reference - q) * (omega * omega) - self.velocity * (2.0 * omega))
            * settings.null_space_inertia_kg_m2;
        task + null_space_part(&jacobian, &null)
    }
}

/// Where the TCP is and how it moves, world frame: position [mm], the flange's rotation (the
/// TCP's: the tool is a translation), velocity [mm/s] and angular velocity [rad/s].
pub struct TcpMotion {
    pub position: Vector3<f64>,
    pub flange_rotation: Rotation3<f64>,
    pub linear_velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
}

/// The Cartesian impedance's wrench on the TCP towards `command`'s setpoint (world frame:
/// force [N], moment [Nm]): per axis of the setpoint frame a spring of the commanded stiffness
/// [N/m] and a damper `2 zeta sqrt(k m)` for the apparent mass `mass_kg`, and about the axes the
/// rotational stiffness [Nm/rad] and its damper for `inertia_kg_m2`. The one law of both the
/// simulated robot's own impedance and the client-side one.
pub fn cartesian_wrench(
    command: &Command,
    tcp: &TcpMotion,
    mass_kg: f64,
    inertia_kg_m2: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let impedance = command.impedance;
    let setpoint_rotation = command.pose.rotation;
    let error = setpoint_rotation
        .inverse_transform_vector(&(command.pose.translation.vector - tcp.position));
    let rate = setpoint_rotation.inverse_transform_vector(&tcp.linear_velocity);
    // Positions in mm, stiffness in N/m.
    let local_force = Vector3::from_fn(|i, _| {
        let k = impedance.translational[i];
        let d = 2.0 * impedance.damping_ratio * (k * mass_kg).sqrt();
        (k * error[i] - d * rate[i]) * 1e-3
    });
    let force = setpoint_rotation * local_force;
    let rotation_error = rotation_vector(&(setpoint_rotation * tcp.flange_rotation.inverse()));
    let rotational_damping =
        2.0 * impedance.damping_ratio * (impedance.rotational * inertia_kg_m2).sqrt();
    let moment = impedance.rotational * rotation_error - rotational_damping * tcp.angular_velocity;
    (force, moment)
}

/// The wrench at the TCP (world frame: force [N], moment [Nm]) whose Jacobian transpose comes
/// closest to the external joint torques `torque` at joints `q`: the external force a robot
/// that reports only joint torques (FRI 1.x) is pushed with.
pub fn external_wrench(
    model: &RobotModel,
    q: &JointVector,
    torque: &JointVector,
) -> (Vector3<f64>, Vector3<f64>) {
    let frames = model.chain.frames(q);
    let tcp_in_base = frames[JOINTS - 1] * Point3::from(model.tool);
    let jacobian = geometric_jacobian(&frames, &tcp_in_base.coords);
    let wrench = wrench_for_torque(&jacobian, torque);
    let rotation = model.base.rotation;
    (
        rotation * wrench.fixed_rows::<3>(0).into_owned(),
        rotation * wrench.fixed_rows::<3>(3).into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::Impedance;

    fn model() -> RobotModel {
        RobotModel::iiwa7_nominal()
    }

    fn q0() -> JointVector {
        JointVector::from([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.2])
    }

    fn cartesian(pose: Pose, arm_angle: f64, stiffness: f64) -> Command {
        Command {
            mode: CommandMode::CartesianImpedance,
            pose,
            arm_angle,
            impedance: Impedance::uniform(stiffness, 10.0, 0.7),
            ..Command::default()
        }
    }

    /// Steps until the rate limit no longer binds: the torque the law wants.
    fn settled_torque(
        controller: &mut ImpedanceController,
        q: &JointVector,
        c: &Command,
    ) -> JointVector {
        let mut out = controller.step(q, c, 1e-3);
        for _ in 0..2000 {
            out = controller.step(q, c, 1e-3);
        }
        out.torque
    }

    #[test]
    fn at_its_setpoint_at_rest_the_arm_gets_no_torque() {
        let model = model();
        let q = q0();
        let (psi, _) = model.arm_angle(&q).unwrap();
        let mut controller =
            ImpedanceController::new(model.clone(), ImpedanceSettings::for_model(&model));
        let torque = settled_torque(&mut controller, &q, &cartesian(model.tcp(&q), psi, 500.0));
        assert!(torque.amax() < 1e-6, "{torque}");
    }

    #[test]
    fn an_offset_setpoint_pulls_the_tcp_with_the_spring_force() {
        let model = model();
        let q = q0();
        let (psi, _) = model.arm_angle(&q).unwrap();
        let mut setpoint = model.tcp(&q);
        setpoint.translation.vector += Vector3::new(10.0, -4.0, 2.0);
        let stiffness = 100.0;
        let mut controller =
            ImpedanceController::new(model.clone(), ImpedanceSettings::for_model(&model));
        let torque = settled_torque(&mut controller, &q, &cartesian(setpoint, psi, stiffness));
        // The torque is the Jacobian transpose of the spring's force, and the estimate of the
        // wrench from joint torques inverts it.
        let (force, moment) = external_wrench(&model, &q, &torque);
        let expected = Vector3::new(10.0, -4.0, 2.0) * stiffness * 1e-3;
        // To the null space's leak through the regularisation (micronewtons).
        assert!((force - expected).norm() < 1e-5, "{force} vs {expected}");
        assert!(moment.norm() < 1e-5, "{moment}");
    }

    #[test]
    fn the_null_space_torque_never_pushes_the_tcp() {
        let model = model();
        let q = q0();
        let (psi, _) = model.arm_angle(&q).unwrap();
        let mut controller =
            ImpedanceController::new(model.clone(), ImpedanceSettings::for_model(&model));
        // The setpoint where the TCP is, the arm angle 0.3 rad away.
        let torque = settled_torque(
            &mut controller,
            &q,
            &cartesian(model.tcp(&q), psi + 0.3, 500.0),
        );
        assert!(torque.amax() > 0.1, "the arm angle is regulated: {torque}");
        let (force, moment) = external_wrench(&model, &q, &torque);
        assert!(
            force.norm() < 1e-5 && moment.norm() < 1e-5,
            "{force} {moment}"
        );
    }

    #[test]
    fn torques_ramp_and_stay_within_the_limits() {
        let model = model();
        let q = q0();
        let settings = ImpedanceSettings::for_model(&model);
        let mut controller = ImpedanceController::new(model.clone(), settings);
        let far = JointVector::from([1.5, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0]);
        let joint = Command {
            mode: CommandMode::JointPosition,
            joints: far,
            ..Command::default()
        };
        let first = controller.step(&q, &joint, 1e-3);
        assert!(first.torque.amax() <= settings.max_torque_rate_nm_s * 1e-3 + 1e-12);
        let mut last = first.torque;
        for _ in 0..5000 {
            let out = controller.step(&q, &joint, 1e-3);
            assert!((out.torque - last).amax() <= settings.max_torque_rate_nm_s * 1e-3 + 1e-9);
            for i in 0..JOINTS {
                assert!(out.torque[i].abs() <= settings.max_torque_nm[i] + 1e-12);
            }
            last = out.torque;
        }
        // Far away, at least one joint saturates.
        assert!((0..JOINTS).any(|i| (last[i].abs() - settings.max_torque_nm[i]).abs() < 1e-9));
    }

    #[test]
    fn without_a_command_the_arm_is_held_where_it_was() {
        let model = model();
        let q = q0();
        let mut controller =
            ImpedanceController::new(model.clone(), ImpedanceSettings::for_model(&model));
        let none = Command::default();
        let out = controller.step(&q, &none, 1e-3);
        assert_eq!(out.joints, q);
        // Pushed away, it pulls back towards where it was held.
        let pushed = q + JointVector::repeat(0.01);
        let torque = settled_torque(&mut controller, &pushed, &none);
        for i in 0..JOINTS {
            assert!(torque[i] < 0.0, "{torque}");
        }
    }

    #[test]
    fn the_velocity_estimate_follows_a_steady_motion() {
        let model = model();
        let mut controller =
            ImpedanceController::new(model.clone(), ImpedanceSettings::for_model(&model));
        let rate = JointVector::from([0.1, -0.2, 0.3, 0.0, 0.5, -0.1, 1.0]);
        for k in 0..200 {
            let t = k as f64 * 1e-3;
            controller.observe(&(q0() + rate * t), t);
        }
        assert!((controller.velocity() - rate).amax() < 1e-9);
        // A gap in time (a lost session) restarts it.
        controller.observe(&q0(), 10.0);
        assert_eq!(*controller.velocity(), JointVector::zeros());
    }
}
