//! What a calibration adds to the joint angles a robot reports before its kinematics see them:
//! each joint's compliance (the gear's twist under the torque it carries, beyond what the
//! controller's own stiffness model takes off), its gear's kinematic error once per output
//! turn (a harmonic drive's transmission error has a component at the output's own period,
//! smooth in the joint angle, so neighbouring poses share it and no noise model covers it)
//! and twice per wave-generator turn (the teeth's engagement), and its soft zone (softer
//! below its first knee than the controller's linear stiffness).

use super::JointVector;

/// One kind of correction term, a coefficient per joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CorrectionTerm {
    /// The compliance [rad/Nm], times the joint's measured torque.
    Compliance,
    /// The gear error's sine coefficient [rad], times the sine of the reported angle.
    GearSine,
    /// The gear error's cosine coefficient [rad], times its cosine.
    GearCosine,
}

impl CorrectionTerm {
    /// What the term's coefficient is multiplied by in the corrected angle of a joint at
    /// reported angle `q` carrying `torque` [Nm]: the derivative of that angle by the
    /// coefficient.
    pub fn basis(self, q: f64, torque: f64) -> f64 {
        match self {
            Self::Compliance => torque,
            Self::GearSine => q.sin(),
            Self::GearCosine => q.cos(),
        }
    }
}

/// The corrections of the reported joint angles; all zero for a rigid, perfect arm.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointCorrection {
    /// Per joint [rad/Nm]: the corrected angle gains compliance times the measured torque.
    pub compliance: JointVector,
    /// Per joint, the sine and cosine coefficients of the gear error once per output turn
    /// [rad]: the corrected angle gains `sine sin q + cosine cos q`, `q` the reported angle.
    pub gear_sine: JointVector,
    pub gear_cosine: JointVector,
    /// Per joint, the gear error twice per wave-generator turn: the corrected angle gains
    /// `wave_sine sin(wave_cycles q) + wave_cosine cos(wave_cycles q)` [rad], `wave_cycles`
    /// being twice the gear's ratio (cycles per radian of the output).
    pub wave_cycles: JointVector,
    pub wave_sine: JointVector,
    pub wave_cosine: JointVector,
    /// Per joint, the gear's soft zone: the corrected angle gains `soft_zone_compliance
    /// clamp(torque, -soft_zone_knee_nm, soft_zone_knee_nm)` [rad/Nm, Nm].
    pub soft_zone_knee_nm: JointVector,
    pub soft_zone_compliance: JointVector,
}

impl JointCorrection {
    /// The coefficients of `term`, one per joint.
    pub fn coefficients(&self, term: CorrectionTerm) -> &JointVector {
        match term {
            CorrectionTerm::Compliance => &self.compliance,
            CorrectionTerm::GearSine => &self.gear_sine,
            CorrectionTerm::GearCosine => &self.gear_cosine,
        }
    }

    /// [`JointCorrection::coefficients`], to change.
    pub fn coefficients_mut(&mut self, term: CorrectionTerm) -> &mut JointVector {
        match term {
            CorrectionTerm::Compliance => &mut self.compliance,
            CorrectionTerm::GearSine => &mut self.gear_sine,
            CorrectionTerm::GearCosine => &mut self.gear_cosine,
        }
    }

    /// Whether it changes nothing.
    pub fn is_zero(&self) -> bool {
        self == &Self::default()
    }

    /// Whether any gear error is set.
    pub fn has_gear_error(&self) -> bool {
        self.gear_sine
            .iter()
            .chain(self.gear_cosine.iter())
            .any(|&c| c != 0.0)
    }

    /// Whether any wave-generator error is set.
    pub fn has_wave_error(&self) -> bool {
        self.wave_sine
            .iter()
            .chain(self.wave_cosine.iter())
            .any(|&c| c != 0.0)
    }

    /// The corrected joint angles at reported angles `q` carrying `torque` [Nm]; without
    /// torques (a measurement that has none) the compliances and soft zones are left out.
    pub fn corrected(&self, q: &JointVector, torque: Option<&JointVector>) -> JointVector {
        let mut corrected = *q;
        if let Some(torque) = torque {
            corrected += self.compliance.component_mul(torque);
            for i in 0..q.len() {
                if self.soft_zone_compliance[i] != 0.0 {
                    let knee = self.soft_zone_knee_nm[i].abs();
                    corrected[i] += self.soft_zone_compliance[i] * torque[i].clamp(-knee, knee);
                }
            }
        }
        if self.has_gear_error() {
            for i in 0..q.len() {
                let (sine, cosine) = q[i].sin_cos();
                corrected[i] += self.gear_sine[i] * sine + self.gear_cosine[i] * cosine;
            }
        }
        if self.has_wave_error() {
            for i in 0..q.len() {
                let (sine, cosine) = (self.wave_cycles[i] * q[i]).sin_cos();
                corrected[i] += self.wave_sine[i] * sine + self.wave_cosine[i] * cosine;
            }
        }
        corrected
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_term_adds_its_own_part() {
        let q = JointVector::from_fn(|i, _| 0.3 * i as f64 - 0.9);
        let torque = JointVector::from_fn(|i, _| 10.0 - 3.0 * i as f64);
        let mut correction = JointCorrection::default();
        assert!(correction.is_zero());
        assert_eq!(correction.corrected(&q, Some(&torque)), q);
        correction.compliance[2] = 1e-5;
        correction.gear_sine[4] = 2e-4;
        correction.gear_cosine[4] = -1e-4;
        let corrected = correction.corrected(&q, Some(&torque));
        assert!((corrected[2] - q[2] - 1e-5 * torque[2]).abs() < 1e-15);
        let gear = 2e-4 * q[4].sin() - 1e-4 * q[4].cos();
        assert!((corrected[4] - q[4] - gear).abs() < 1e-15);
        // Without torques, the gear error stays and the compliance goes.
        let untorqued = correction.corrected(&q, None);
        assert_eq!(untorqued[2], q[2]);
        assert!((untorqued[4] - q[4] - gear).abs() < 1e-15);
        for i in [0, 1, 3, 5, 6] {
            assert_eq!(corrected[i], q[i]);
        }
        // The soft zone clamps the torque at its knee; the wave error runs at its own cycles.
        correction.soft_zone_knee_nm[0] = 4.0;
        correction.soft_zone_compliance[0] = 3e-5;
        correction.wave_cycles[6] = 200.0;
        correction.wave_sine[6] = 5e-5;
        correction.wave_cosine[6] = -2e-5;
        let corrected = correction.corrected(&q, Some(&torque));
        assert!(
            (corrected[0] - q[0] - 3e-5 * 4.0).abs() < 1e-15,
            "torque 10 Nm, knee 4"
        );
        let wave = 5e-5 * (200.0 * q[6]).sin() - 2e-5 * (200.0 * q[6]).cos();
        assert!((corrected[6] - q[6] - wave).abs() < 1e-15);
        let untorqued = correction.corrected(&q, None);
        assert_eq!(untorqued[0], q[0]);
        assert!((untorqued[6] - q[6] - wave).abs() < 1e-15);
    }
}
