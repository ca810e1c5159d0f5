//! A simulated cell and its faults, as a TOML file in `sim/`.
//!
//! Everything is optional: an empty file is the paper's cell (Table 6 as the hidden true robot,
//! the noise levels and coupling below). Unknown keys and wrong types are errors, like the cell
//! configuration, so a typo in a fault never silently runs a clean campaign.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Which chain the simulated arm physically has.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrueModel {
    /// The paper's identified model (Table 6).
    #[default]
    Table6,
    /// The nominal chain itself: a perfect robot.
    Nominal,
    /// The nominal chain with every link length (except joint 1's) moved by a normal draw of
    /// `length_mm` and every angle by one of `angle_rad`, from `seed`.
    Perturbed {
        seed: u64,
        length_mm: f64,
        angle_rad: f64,
    },
}

/// Standard deviations of the robot's sensors, and of the validation-only laser tracker.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Noise {
    pub encoder_rad: f64,
    pub torque_nm: f64,
    pub force_n: f64,
    pub moment_nm: f64,
    /// The tracker's +/-49 um is read as a 3-sigma bound per axis.
    pub tracker_mm: f64,
}

impl Default for Noise {
    fn default() -> Self {
        Self {
            encoder_rad: 2e-6,
            torque_nm: 0.05,
            force_n: 0.2,
            moment_nm: 0.02,
            tracker_mm: 0.049 / 3.0,
        }
    }
}

/// The impedance controller's virtual dynamics.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Dynamics {
    /// Virtual mass of the TCP [kg].
    pub mass_kg: f64,
    /// Virtual rotational inertia about the TCP [kg m^2].
    pub inertia_kg_m2: f64,
    /// Natural frequency of the null-space (arm angle) regulation [rad/s].
    pub null_space_rad_s: f64,
}

impl Default for Dynamics {
    fn default() -> Self {
        Self {
            mass_kg: 3.0,
            inertia_kg_m2: 0.05,
            null_space_rad_s: 30.0,
        }
    }
}

/// The trihedral coupling and its contact with a sphere.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Coupling {
    /// Lateral offset of the sphere from the cup's axis within which the cup's three faces
    /// catch it and centre it [mm].
    pub capture_radius_mm: f64,
    /// Compliance of an unseated contact, per face [N/m] (robot structure and coupling travel).
    pub contact_stiffness_n_per_m: f64,
    /// Damping ratio of an unseated contact.
    pub contact_damping_ratio: f64,
    /// The magnet seats the coupling once the sphere is this close to the cup's axis [mm]...
    pub seat_lateral_mm: f64,
    /// ...and moves slower than this relative to the cup [mm/s].
    pub seat_speed_mm_s: f64,
}

impl Default for Coupling {
    fn default() -> Self {
        Self {
            capture_radius_mm: 8.0,
            contact_stiffness_n_per_m: 5000.0,
            contact_damping_ratio: 0.5,
            seat_lateral_mm: 0.3,
            seat_speed_mm_s: 5.0,
        }
    }
}

/// One injected fault.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Fault {
    /// Sphere `sphere` (1-based) is not on the plate.
    SphereMissing { sphere: usize },
    /// Sphere `sphere` sits `offset_mm` (world frame) from its Table 1 position.
    SphereDisplaced { sphere: usize, offset_mm: [f64; 3] },
    /// The daemon's taught approach frame above sphere `sphere` is off by `offset_mm` (world);
    /// the sphere is where it should be. Applied by the campaign, not the robot.
    ApproachOffset { sphere: usize, offset_mm: [f64; 3] },
    /// The seated coupling slips off its sphere 200 ms into the `at_hold`-th recording hold
    /// (1-based, counted over the run; a hold is a drop of the commanded stiffness while seated,
    /// the settle after each seating not counted).
    CouplingSlip { at_hold: u32 },
    /// A push of `force_n` (world frame) on the TCP from `at_s` for `duration_ms`.
    ForceSpike {
        at_s: f64,
        force_n: [f64; 3],
        duration_ms: f64,
    },
    /// The robot's own software limit on joint `joint` (1-based) is +/-`limit_deg`, narrower
    /// than the daemon's configuration: poses beyond it cannot be reached.
    JointLimit { joint: usize, limit_deg: f64 },
    /// The robot's safety controller stops it at `at_s` for `duration_s`.
    ProtectiveStop { at_s: f64, duration_s: f64 },
    /// Each cycle's state is lost with this probability.
    DroppedCycles { probability: f64 },
    /// Each cycle's state arrives `delay_ms` late with this probability.
    LateCycles { probability: f64, delay_ms: f64 },
    /// From `at_s` on the robot's driver hangs: the backend's receive never returns, so the
    /// control loop stalls (what a service's watchdog must notice).
    Stall { at_s: f64 },
}

/// A simulated cell: its hidden truth, its sensors, its faults.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// What the scenario exercises, for people.
    pub description: String,
    pub true_model: TrueModel,
    pub noise: Noise,
    pub dynamics: Dynamics,
    pub coupling: Coupling,
    #[serde(rename = "fault")]
    pub faults: Vec<Fault>,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let invalid = |message: String| ScenarioError::Invalid {
            path: path.to_owned(),
            message,
        };
        let scenario: Scenario = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        scenario.validate().map_err(invalid)?;
        Ok(scenario)
    }

    fn validate(&self) -> Result<(), String> {
        let positive = |value: f64, key: &str| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(format!("{key} is {value}, it must be a positive number"))
            }
        };
        let non_negative = |value: f64, key: &str| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(format!("{key} is {value}, it must be zero or positive"))
            }
        };
        let probability = |value: f64, key: &str| {
            if (0.0..=1.0).contains(&value) {
                Ok(())
            } else {
                Err(format!("{key} is {value}, it must lie in [0, 1]"))
            }
        };
        let finite3 = |value: &[f64; 3], key: &str| {
            if value.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(format!("{key} must be three finite numbers"))
            }
        };
        let sphere = |index: usize| {
            if (1..=3).contains(&index) {
                Ok(())
            } else {
                Err(format!("fault.sphere is {index}, it must be 1, 2 or 3"))
            }
        };
        if let TrueModel::Perturbed {
            length_mm,
            angle_rad,
            ..
        } = self.true_model
        {
            non_negative(length_mm, "true_model.length_mm")?;
            non_negative(angle_rad, "true_model.angle_rad")?;
        }
        let n = &self.noise;
        non_negative(n.encoder_rad, "noise.encoder_rad")?;
        non_negative(n.torque_nm, "noise.torque_nm")?;
        non_negative(n.force_n, "noise.force_n")?;
        non_negative(n.moment_nm, "noise.moment_nm")?;
        non_negative(n.tracker_mm, "noise.tracker_mm")?;
        let d = &self.dynamics;
        positive(d.mass_kg, "dynamics.mass_kg")?;
        positive(d.inertia_kg_m2, "dynamics.inertia_kg_m2")?;
        positive(d.null_space_rad_s, "dynamics.null_space_rad_s")?;
        let c = &self.coupling;
        if !(c.capture_radius_mm.is_finite() && c.capture_radius_mm >= 5.0) {
            return Err(format!(
                "coupling.capture_radius_mm is {}, it must be at least 5",
                c.capture_radius_mm
            ));
        }
        positive(
            c.contact_stiffness_n_per_m,
            "coupling.contact_stiffness_n_per_m",
        )?;
        positive(c.contact_damping_ratio, "coupling.contact_damping_ratio")?;
        positive(c.seat_lateral_mm, "coupling.seat_lateral_mm")?;
        positive(c.seat_speed_mm_s, "coupling.seat_speed_mm_s")?;
        for fault in &self.faults {
            match fault {
                Fault::SphereMissing { sphere: s } => sphere(*s)?,
                Fault::SphereDisplaced {
                    sphere: s,
                    offset_mm,
                }
                | Fault::ApproachOffset {
                    sphere: s,
                    offset_mm,
                } => {
                    sphere(*s)?;
                    finite3(offset_mm, "fault.offset_mm")?;
                }
                Fault::CouplingSlip { at_hold } => {
                    if *at_hold == 0 {
                        return Err("fault.at_hold is 0, holds count from 1".into());
                    }
                }
                Fault::ForceSpike {
                    at_s,
                    force_n,
                    duration_ms,
                } => {
                    non_negative(*at_s, "fault.at_s")?;
                    finite3(force_n, "fault.force_n")?;
                    positive(*duration_ms, "fault.duration_ms")?;
                }
                Fault::JointLimit { joint, limit_deg } => {
                    if !(1..=7).contains(joint) {
                        return Err(format!("fault.joint is {joint}, it must be 1 to 7"));
                    }
                    positive(*limit_deg, "fault.limit_deg")?;
                }
                Fault::Stall { at_s } => non_negative(*at_s, "fault.at_s")?,
                Fault::ProtectiveStop { at_s, duration_s } => {
                    non_negative(*at_s, "fault.at_s")?;
                    positive(*duration_s, "fault.duration_s")?;
                }
                Fault::DroppedCycles { probability: p } => probability(*p, "fault.probability")?,
                Fault::LateCycles {
                    probability: p,
                    delay_ms,
                } => {
                    probability(*p, "fault.probability")?;
                    positive(*delay_ms, "fault.delay_ms")?;
                }
            }
        }
        Ok(())
    }

    /// The daemon-side approach error for sphere `index` (0-based), if the scenario sets one.
    pub fn approach_offset(&self, index: usize) -> Option<[f64; 3]> {
        self.faults.iter().find_map(|fault| match fault {
            Fault::ApproachOffset { sphere, offset_mm } if *sphere == index + 1 => Some(*offset_mm),
            _ => None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_the_paper_cell() {
        let scenario = Scenario::parse("", Path::new("empty.toml")).unwrap();
        assert_eq!(scenario, Scenario::default());
        assert_eq!(scenario.true_model, TrueModel::Table6);
    }

    #[test]
    fn faults_parse_and_bad_ones_are_named() {
        let text = r#"
            [[fault]]
            kind = "sphere_displaced"
            sphere = 2
            offset_mm = [3.0, 0.0, 0.0]
            [[fault]]
            kind = "coupling_slip"
            at_hold = 4
        "#;
        let scenario = Scenario::parse(text, Path::new("s.toml")).unwrap();
        assert_eq!(scenario.faults.len(), 2);
        let bad = "[[fault]]\nkind = \"sphere_missing\"\nsphere = 4\n";
        let error = Scenario::parse(bad, Path::new("s.toml")).unwrap_err();
        assert!(error.to_string().contains("must be 1, 2 or 3"), "{error}");
        let typo = "[[fault]]\nkind = \"sphere_missing\"\nsphere = 1\nspeed = 3\n";
        let error = Scenario::parse(typo, Path::new("s.toml")).unwrap_err();
        assert!(error.to_string().contains("speed"), "{error}");
        let unknown = "[[fault]]\nkind = \"earthquake\"\n";
        assert!(Scenario::parse(unknown, Path::new("s.toml")).is_err());
    }
}
