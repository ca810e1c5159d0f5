//! The trihedral coupling against a sphere: unilateral contact, self-centring, the magnet.
//!
//! The cup is a cube corner: three faces whose normals make 54.74 deg with the cup's axis (the
//! tool z axis, pointing from the flange towards the sphere), 120 deg apart about it. A sphere
//! seated in it touches all three faces with its centre exactly on the TCP. With that angle the
//! three faces together are equally stiff in every direction (`3 cos^2 = 1`, `3/2 sin^2 = 1`),
//! and a sphere pressed in off-axis meets one face first, whose slope pushes the cup sideways
//! onto the sphere: the self-centring. Beyond the capture radius the sphere meets the flat rim
//! instead, which only pushes back along the axis.
//!
//! An unseated contact is compliant (per-face stiffness and damping), standing in for the
//! robot's structure and the coupling's travel, so an approach at 25 mm/s does not produce an
//! impact spike that a rigid contact at 1 kHz would. Once the sphere is centred and slow, the
//! magnet seats it and the pair becomes a rigid ball joint (handled by the simulator as a
//! constraint), which only a pull beyond the magnet's force can open.

use nalgebra::{Rotation3, Vector3};

/// `tan` of the angle between a face normal and the cup axis (54.7356 deg).
const FACE_SLOPE: f64 = std::f64::consts::SQRT_2;

/// Unit normals of the three faces in the tool frame, pointing from each face into the cup.
fn face_normals() -> [Vector3<f64>; 3] {
    let sin_beta = (2.0f64 / 3.0).sqrt();
    let cos_beta = (1.0f64 / 3.0).sqrt();
    std::array::from_fn(|i| {
        let azimuth = i as f64 * 2.0 * std::f64::consts::PI / 3.0;
        Vector3::new(
            -sin_beta * azimuth.cos(),
            -sin_beta * azimuth.sin(),
            cos_beta,
        )
    })
}

/// The cup's geometry and contact compliance.
#[derive(Clone, Debug)]
pub struct Cup {
    normals: [Vector3<f64>; 3],
    capture_radius_mm: f64,
    /// [N/mm]
    stiffness: f64,
    /// [N s/mm]
    damping: f64,
}

/// What an unseated contact does this cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contact {
    /// Force on the tool, world frame [N].
    pub force: Vector3<f64>,
    /// Moment of that force about the TCP, world frame [Nm].
    pub moment: Vector3<f64>,
    /// The sphere centre relative to the TCP, tool frame [mm].
    pub offset: Vector3<f64>,
    /// Whether all three faces touch (the sphere is inside the cup, pressed in).
    pub all_faces: bool,
}

impl Cup {
    /// `stiffness_n_per_m` per face; `damping_ratio` against `mass_kg`.
    pub fn new(
        capture_radius_mm: f64,
        stiffness_n_per_m: f64,
        damping_ratio: f64,
        mass_kg: f64,
    ) -> Self {
        let stiffness = stiffness_n_per_m * 1e-3;
        // c = 2 zeta sqrt(k m), with k in N/m; per mm of travel.
        let damping = 2.0 * damping_ratio * (stiffness_n_per_m * mass_kg).sqrt() * 1e-3;
        Self {
            normals: face_normals(),
            capture_radius_mm,
            stiffness,
            damping,
        }
    }

    /// Contact of a cup at `tcp` (orientation `rotation`, world frame, moving at `velocity`
    /// mm/s) with a sphere centred at `centre`; `None` when they do not touch.
    pub fn contact(
        &self,
        rotation: &Rotation3<f64>,
        tcp: &Vector3<f64>,
        velocity: &Vector3<f64>,
        centre: &Vector3<f64>,
        radius_mm: f64,
    ) -> Option<Contact> {
        let world_offset = centre - tcp;
        if world_offset.norm_squared() > (2.0 * radius_mm).powi(2) {
            return None;
        }
        let offset = rotation.inverse_transform_vector(&world_offset);
        // The sphere moves relative to the cup opposite to the cup's own motion.
        let offset_rate = rotation.inverse_transform_vector(&(-velocity));
        let lateral = offset.xy().norm();
        let mut force_tool = Vector3::zeros();
        let mut touching = 0;
        if lateral <= self.capture_radius_mm {
            for normal in &self.normals {
                let penetration = -normal.dot(&offset);
                if penetration > 0.0 {
                    touching += 1;
                    let rate = -normal.dot(&offset_rate);
                    // A face pushes, never pulls.
                    let push = (self.stiffness * penetration + self.damping * rate).max(0.0);
                    force_tool -= push * normal;
                }
            }
        } else if lateral <= radius_mm + self.capture_radius_mm {
            let rim = self.capture_radius_mm * FACE_SLOPE;
            let penetration = rim - offset.z;
            if penetration > 0.0 {
                touching = 1;
                let push = (self.stiffness * penetration - self.damping * offset_rate.z).max(0.0);
                force_tool.z -= push;
            }
        }
        if touching == 0 {
            return None;
        }
        let force = rotation * force_tool;
        // Every face's force acts along its normal through the sphere centre.
        let moment = world_offset.cross(&force) * 1e-3;
        Some(Contact {
            force,
            moment,
            offset,
            all_faces: touching == 3,
        })
    }
}

/// Whether a seated coupling pulled with `force` (the force the seat must exert on the tool to
/// hold it, world frame) comes off a magnet of `pull_n`, with the cup axis `axis` (world,
/// flange to sphere). Pulling straight off needs more than the magnet's force; a sideways push
/// is held by the faces' slope against what the magnet and any push into the seat preload.
pub fn pulls_off(force: &Vector3<f64>, axis: &Vector3<f64>, pull_n: f64) -> bool {
    // The seat pulls the tool towards the sphere (along `axis`) when the controller pulls away.
    let separation = force.dot(axis);
    let lateral = (force - axis * separation).norm();
    separation > pull_n || lateral > FACE_SLOPE * (pull_n - separation)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cup() -> Cup {
        Cup::new(8.0, 5000.0, 0.5, 3.0)
    }

    #[test]
    fn a_centred_sphere_pressed_in_pushes_straight_back() {
        let rotation = Rotation3::identity();
        let tcp = Vector3::new(0.0, 0.0, 1.0);
        let c = cup()
            .contact(&rotation, &tcp, &Vector3::zeros(), &Vector3::zeros(), 25.4)
            .unwrap();
        assert!(c.all_faces);
        // 1 mm into a 5 N/mm corner that is equally stiff along its axis: 5 N back along -z.
        assert!(
            (c.force - Vector3::new(0.0, 0.0, -5.0)).norm() < 1e-12,
            "{c:?}"
        );
    }

    #[test]
    fn an_off_axis_sphere_pulls_the_cup_towards_it() {
        let rotation = Rotation3::identity();
        // Sphere 4 mm along +x of the cup axis, pressed in: the cup is pushed towards +x.
        let centre = Vector3::new(4.0, 0.0, 4.0);
        let c = cup()
            .contact(
                &rotation,
                &Vector3::zeros(),
                &Vector3::zeros(),
                &centre,
                25.4,
            )
            .unwrap();
        assert!(!c.all_faces);
        assert!(c.force.x > 0.0 && c.force.z < 0.0, "{c:?}");
    }

    #[test]
    fn outside_the_capture_radius_only_the_rim_pushes() {
        let rotation = Rotation3::identity();
        let centre = Vector3::new(12.0, 0.0, 10.0);
        let c = cup()
            .contact(
                &rotation,
                &Vector3::zeros(),
                &Vector3::zeros(),
                &centre,
                25.4,
            )
            .unwrap();
        assert_eq!(c.force.x, 0.0);
        assert!(c.force.z < 0.0);
        let far = Vector3::new(12.0, 0.0, 12.0);
        assert!(
            cup()
                .contact(&rotation, &Vector3::zeros(), &Vector3::zeros(), &far, 25.4)
                .is_none()
        );
    }

    #[test]
    fn the_magnet_holds_below_its_pull_and_lets_go_above() {
        let axis = Vector3::new(0.0, 0.0, 1.0);
        assert!(!pulls_off(&Vector3::new(0.0, 0.0, 26.0), &axis, 26.5));
        assert!(pulls_off(&Vector3::new(0.0, 0.0, 27.0), &axis, 26.5));
        // Pushing into the seat never pulls it off, and raises the sideways capacity.
        assert!(!pulls_off(&Vector3::new(30.0, 0.0, -10.0), &axis, 26.5));
        assert!(pulls_off(&Vector3::new(40.0, 0.0, 0.0), &axis, 26.5));
    }
}
