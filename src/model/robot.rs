//! The chain placed in the cell: world->base transform, flange->TCP translation, limits, and the
//! ideal SRS arm whose arm angle names the robot's redundancy.

use nalgebra::{Translation3, Vector3};

use super::ik::{ArmConfig, IkError, SrsArm};
use super::ik_refine;
use super::{JointLimits, JointVector, MdhChain, Pose};

/// A robot as the cell sees it: `world -> base -> (MDH chain) -> flange -> TCP`.
#[derive(Clone, Debug)]
pub struct RobotModel {
    pub chain: MdhChain,
    /// Pose of the robot base `F0` in the world frame `Fw`.
    pub base: Pose,
    /// TCP position in the flange frame `F7` [mm] (the centre of a coupled sphere).
    pub tool: Vector3<f64>,
    pub limits: JointLimits,
    /// The ideal arm that defines the arm angle and seeds the inverse kinematics.
    /// For the nominal chain it is the chain itself; for a calibrated or "true" chain it is the
    /// nominal geometry, so an arm angle means the same joint vectors whichever model is used.
    pub arm: SrsArm,
    /// The ideal arm with the chain's own link lengths: the closed form that seeds refinement.
    seed: SrsArm,
    /// Sine of `q2`, `q4`, `q6` below which the refined solution is not unique.
    singularity_tolerance: f64,
    /// Whether `chain` is exactly `arm`'s geometry, so the closed form needs no refinement.
    chain_is_ideal: bool,
}

impl RobotModel {
    /// A robot with the given chain; `arm` is the nominal geometry that defines the arm angle.
    pub fn new(
        chain: MdhChain,
        base: Pose,
        tool: Vector3<f64>,
        limits: JointLimits,
        arm: SrsArm,
    ) -> Self {
        let chain_is_ideal = arm.is_geometry_of(&chain);
        let seed = arm.with_lengths_of(&chain);
        let singularity_tolerance = ik_refine::singularity_tolerance(&chain, &arm);
        Self {
            singularity_tolerance,
            seed,
            chain,
            base,
            tool,
            limits,
            arm,
            chain_is_ideal,
        }
    }

    /// The nominal iiwa 7 R800 with its base at the world origin and no tool.
    pub fn iiwa7_nominal() -> Self {
        let chain = MdhChain::iiwa7_nominal();
        let limits = JointLimits::iiwa7();
        // The nominal table is an ideal SRS arm by construction.
        let arm = SrsArm::iiwa7(limits.clone());
        Self::new(chain, Pose::identity(), Vector3::zeros(), limits, arm)
    }

    /// The same placement and tool with another chain (a calibrated or "true" one).
    pub fn with_chain(&self, chain: MdhChain) -> Self {
        Self::new(
            chain,
            self.base,
            self.tool,
            self.limits.clone(),
            self.arm.clone(),
        )
    }

    /// Flange pose in the world frame.
    #[inline]
    pub fn flange(&self, q: &JointVector) -> Pose {
        self.base * self.chain.flange(q)
    }

    /// TCP pose in the world frame (orientation of the flange, position of the tool point).
    #[inline]
    pub fn tcp(&self, q: &JointVector) -> Pose {
        self.flange(q) * Translation3::from(self.tool)
    }

    /// TCP position in the world frame [mm].
    #[inline]
    pub fn tcp_position(&self, q: &JointVector) -> Vector3<f64> {
        self.tcp(q).translation.vector
    }

    /// Flange pose in the base frame that puts the TCP at `tcp_world`.
    #[inline]
    pub fn flange_in_base_for_tcp(&self, tcp_world: &Pose) -> Pose {
        self.base.inverse() * tcp_world * Translation3::from(-self.tool)
    }

    /// Joints that put the TCP at `tcp_world` with arm angle `psi` and configuration `config`,
    /// inside the joint limits: the closed form for an ideal chain, refined for any other.
    pub fn inverse(
        &self,
        tcp_world: &Pose,
        psi: f64,
        config: ArmConfig,
    ) -> Result<JointVector, IkError> {
        let flange = self.flange_in_base_for_tcp(tcp_world);
        if self.chain_is_ideal {
            self.arm.solve(&flange, psi, config)
        } else {
            ik_refine::solve(
                &self.chain,
                &self.arm,
                &self.seed,
                &flange,
                psi,
                config,
                self.singularity_tolerance,
            )
        }
    }

    /// Sine of `q2`, `q4` or `q6` below which [`RobotModel::inverse`] reports a singularity.
    pub fn singularity_tolerance(&self) -> f64 {
        if self.chain_is_ideal {
            super::ik::SINGULARITY_TOLERANCE
        } else {
            self.singularity_tolerance
        }
    }

    /// The arm angle and configuration of a joint vector (as `arm` defines them).
    pub fn arm_angle(&self, q: &JointVector) -> Result<(f64, ArmConfig), IkError> {
        self.arm.arm_angle(q)
    }
}
