//! Scene layout on the table, camera and light sampling.
//!
//! World frame: the table top is the plane z = 0, z up, origin at the table centre, mm.
//! Objects rest on the table in a stable pose (one face of their bounding box down, upright
//! most often) with a random yaw, packed in a cluster so that they hide each other from most
//! viewpoints.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::Rng;
use rand_pcg::Pcg64;

use crate::geometry::{axis_angle, Pose};
use crate::render::Light;

/// A standard normal sample (Box–Muller; used for scalars, not for pixels).
pub fn normal(rng: &mut Pcg64) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A rotation that puts one face of the model's bounding box on the table: model −z down
/// (upright, the BOP convention) with probability `upright`, otherwise one of the other five
/// faces; then a uniform yaw about the world z axis.
pub fn stable_rotation(rng: &mut Pcg64, upright: f64) -> Matrix3<f64> {
    let face = if rng.random_bool(upright) {
        Matrix3::identity()
    } else {
        let h = std::f64::consts::FRAC_PI_2;
        match rng.random_range(0..5) {
            0 => axis_angle(Vector3::x(), 2.0 * h), // upside down
            1 => axis_angle(Vector3::x(), h),
            2 => axis_angle(Vector3::x(), -h),
            3 => axis_angle(Vector3::y(), h),
            _ => axis_angle(Vector3::y(), -h),
        }
    };
    let yaw = rng.random_range(0.0..std::f64::consts::TAU);
    axis_angle(Vector3::z(), yaw) * face
}

/// The footprint of a rotated model: the centre of its xy extent, the radius of a circle
/// around it that holds every vertex, and the lowest z (all model frame rotated, mm).
pub fn footprint(vertices: &[Vector3<f64>], r: &Matrix3<f64>) -> (Vector2<f64>, f64, f64) {
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    let rotated: Vec<Vector3<f64>> = vertices.iter().map(|v| r * v).collect();
    for p in &rotated {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let c = Vector2::new((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0);
    let radius = rotated
        .iter()
        .map(|p| (Vector2::new(p.x, p.y) - c).norm())
        .fold(0.0, f64::max);
    (c, radius, lo.z)
}

/// One thing placed on the table.
#[derive(Debug, Clone, Copy)]
pub struct Placed {
    /// Model → world pose, mm.
    pub world_from_model: Pose,
    /// Footprint centre on the table, mm.
    pub centre: Vector2<f64>,
    /// Footprint radius, mm.
    pub radius: f64,
    /// Height of the top above the table, mm.
    pub height: f64,
}

/// Packs footprints without overlap: each new one touches (with a gap) a random earlier one.
pub struct Packer {
    circles: Vec<(Vector2<f64>, f64)>,
}

impl Packer {
    /// An empty table.
    pub fn new() -> Self {
        Self {
            circles: Vec::new(),
        }
    }

    /// Finds a free spot for a footprint of `radius` at `gap_mm` (sampled in the range) from a
    /// neighbour; the first footprint goes to the origin. When `outer` is set the neighbour is
    /// one of the outermost, pushing the item to the rim of the cluster.
    pub fn place(
        &mut self,
        rng: &mut Pcg64,
        radius: f64,
        gap_mm: (f64, f64),
        outer: bool,
    ) -> Vector2<f64> {
        if self.circles.is_empty() {
            self.circles.push((Vector2::zeros(), radius));
            return Vector2::zeros();
        }
        for attempt in 0..400 {
            let j = if outer {
                let far = self
                    .circles
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1 .0.norm().total_cmp(&b.1 .0.norm()))
                    .map_or(0, |(i, _)| i);
                if rng.random_bool(0.5) {
                    far
                } else {
                    rng.random_range(0..self.circles.len())
                }
            } else {
                rng.random_range(0..self.circles.len())
            };
            let (cj, rj) = self.circles[j];
            let widen = 1.0 + attempt as f64 / 50.0;
            let gap = rng.random_range(gap_mm.0..gap_mm.1.max(gap_mm.0 + 1e-3)) * widen;
            let a = rng.random_range(0.0..std::f64::consts::TAU);
            let p = cj + (rj + radius + gap) * Vector2::new(a.cos(), a.sin());
            if self
                .circles
                .iter()
                .all(|(c, r)| (p - c).norm() >= r + radius + 0.5)
            {
                self.circles.push((p, radius));
                return p;
            }
        }
        // Crowded: a ring outside everything.
        let far = self
            .circles
            .iter()
            .map(|(c, r)| c.norm() + r)
            .fold(0.0, f64::max);
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let p = (far + radius + 5.0) * Vector2::new(a.cos(), a.sin());
        self.circles.push((p, radius));
        p
    }
}

impl Default for Packer {
    fn default() -> Self {
        Self::new()
    }
}

/// Puts a model (given by its vertices) on the table at a packed spot.
pub fn place_on_table(
    rng: &mut Pcg64,
    packer: &mut Packer,
    vertices: &[Vector3<f64>],
    rotation: Matrix3<f64>,
    gap_mm: (f64, f64),
    outer: bool,
) -> Placed {
    let (c, radius, min_z) = footprint(vertices, &rotation);
    let max_z = vertices
        .iter()
        .map(|v| (rotation * v).z)
        .fold(f64::NEG_INFINITY, f64::max);
    let p = packer.place(rng, radius, gap_mm, outer);
    let t = Vector3::new(p.x - c.x, p.y - c.y, -min_z);
    Placed {
        world_from_model: Pose::new(rotation, t),
        centre: p,
        radius,
        height: max_z - min_z,
    }
}

/// A camera looking at `target` (world, mm) from `distance_mm` at `elevation_deg` above the
/// table and `azimuth_rad`, rolled by `roll_rad` about its optical axis. Returns world → camera
/// (OpenCV camera: x right, y down, z forward).
pub fn look_at(
    target: Vector3<f64>,
    distance_mm: f64,
    elevation_deg: f64,
    azimuth_rad: f64,
    roll_rad: f64,
) -> Pose {
    let el = elevation_deg.to_radians();
    let eye = target
        + distance_mm
            * Vector3::new(
                el.cos() * azimuth_rad.cos(),
                el.cos() * azimuth_rad.sin(),
                el.sin(),
            );
    let f = (target - eye).normalize();
    let right = f.cross(&Vector3::z()).normalize();
    let down = f.cross(&right);
    let r0 = Matrix3::from_rows(&[right.transpose(), down.transpose(), f.transpose()]);
    let r = axis_angle(Vector3::z(), roll_rad) * r0;
    Pose::new(r, -(r * eye))
}

/// Composes `a ∘ b` (apply b, then a).
pub fn compose(a: &Pose, b: &Pose) -> Pose {
    Pose::new(
        a.rotation * b.rotation,
        a.rotation * b.translation_mm + a.translation_mm,
    )
}

/// Scene-wide light: a directional light from above at a colour temperature, sometimes dim.
#[derive(Debug, Clone, Copy)]
pub struct SceneLight {
    /// Direction towards the light, world frame (unit).
    pub direction_world: Vector3<f64>,
    /// Ambient factor.
    pub ambient: f32,
    /// Diffuse factor.
    pub diffuse: f32,
    /// Colour (white balance of the light).
    pub color: [f32; 3],
}

/// Approximate RGB of a black body at `kelvin` relative to 6500 K, normalised to max 1.
pub fn color_temperature(kelvin: f64) -> [f32; 3] {
    // Tanner Helland's fit of the CIE black-body locus, in 0..255.
    let t = kelvin / 100.0;
    let r = if t <= 66.0 {
        255.0
    } else {
        329.698_727_446 * (t - 60.0).powf(-0.133_204_759_2)
    };
    let g = if t <= 66.0 {
        99.470_802_586_1 * t.ln() - 161.119_568_166_1
    } else {
        288.122_169_528_3 * (t - 60.0).powf(-0.075_514_849_2)
    };
    let b = if t >= 66.0 {
        255.0
    } else if t <= 19.0 {
        0.0
    } else {
        138.517_731_223_1 * (t - 10.0).ln() - 305.044_792_730_7
    };
    let c = [r, g, b].map(|v: f64| v.clamp(0.0, 255.0));
    let m = c.iter().copied().fold(1.0, f64::max);
    // Soften: a camera's white balance undoes most of the tint.
    c.map(|v| (0.55 + 0.45 * v / m) as f32)
}

impl SceneLight {
    /// A random scene light: 20 % of scenes dim.
    pub fn sample(rng: &mut Pcg64) -> Self {
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        let el = rng.random_range(25.0f64..88.0).to_radians();
        let dim = rng.random_bool(0.2);
        let k = if dim { rng.random_range(0.3..0.6) } else { 1.0 };
        Self {
            direction_world: Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
            ambient: rng.random_range(0.2..0.55) * k,
            diffuse: rng.random_range(0.45..0.9) * k,
            color: color_temperature(rng.random_range(2800.0..8000.0)),
        }
    }

    /// The light as the renderer wants it, in the frame of a camera (`cam_from_world`).
    pub fn in_camera(&self, cam_from_world: &Pose) -> Light {
        let d = cam_from_world.rotation * self.direction_world;
        Light {
            ambient: self.ambient,
            diffuse: self.diffuse,
            direction_cam: [d.x as f32, d.y as f32, d.z as f32],
            color: self.color,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn look_at_puts_target_on_the_optical_axis() {
        let target = Vector3::new(10.0, -20.0, 30.0);
        let pose = look_at(target, 800.0, 40.0, 1.0, 0.0);
        let p = pose.transform(&target);
        assert!(p.x.abs() < 1e-9 && p.y.abs() < 1e-9 && (p.z - 800.0).abs() < 1e-9);
        // World up points to image up (−y camera) when there is no roll.
        let up = pose.rotation * Vector3::z();
        assert!(up.y < 0.0);
        assert!((pose.rotation.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn packed_footprints_do_not_overlap() {
        let mut rng = Pcg64::seed_from_u64(5);
        let mut packer = Packer::new();
        let mut placed = Vec::new();
        for i in 0..12 {
            let r = 20.0 + 5.0 * i as f64;
            placed.push((packer.place(&mut rng, r, (2.0, 30.0), i % 3 == 0), r));
        }
        for (i, (a, ra)) in placed.iter().enumerate() {
            for (b, rb) in &placed[i + 1..] {
                assert!((a - b).norm() >= ra + rb);
            }
        }
    }

    #[test]
    fn resting_objects_touch_the_table() {
        let mut rng = Pcg64::seed_from_u64(1);
        let verts: Vec<_> = (0..8)
            .map(|i| {
                Vector3::new(
                    if i & 1 == 0 { -10.0 } else { 30.0 },
                    if i & 2 == 0 { -5.0 } else { 5.0 },
                    if i & 4 == 0 { -40.0 } else { 20.0 },
                )
            })
            .collect();
        let mut packer = Packer::new();
        for _ in 0..20 {
            let r = stable_rotation(&mut rng, 0.5);
            let p = place_on_table(&mut rng, &mut packer, &verts, r, (0.0, 10.0), false);
            let min_z = verts
                .iter()
                .map(|v| p.world_from_model.transform(v).z)
                .fold(f64::INFINITY, f64::min);
            assert!(min_z.abs() < 1e-9);
        }
    }
}
