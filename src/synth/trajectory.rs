//! Camera trajectories for `synth --sequence`: the images of a scene become consecutive frames
//! of one smooth camera motion around its static objects, so that a correct pose estimate maps
//! to the same world pose from frame to frame.
//!
//! Three kinds, one per scene at random: an **orbit** (constant elevation and distance, the
//! azimuth turning at 10–30°/s), an **approach** (from 1.1–1.3 m towards the target at
//! 150–300 mm/s, stopping at 0.45 m, the azimuth drifting slowly) and a **hand-held** view (a fixed
//! viewpoint with a smooth random walk of azimuth, elevation, distance and roll). Frames are
//! [`FRAME_RATE_HZ`] apart.

use std::f64::consts::TAU;

use rand::Rng;
use rand_pcg::Pcg64;

use super::scene::{look_at, normal};
use super::setup::SceneSetup;
use crate::geometry::Pose;

/// Frames per second of the sequences' motion.
pub const FRAME_RATE_HZ: f64 = 15.0;
/// Where an approach stops, mm from its target.
const APPROACH_STOP_MM: f64 = 450.0;

/// How the camera moves through one scene.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Around the target at a constant elevation and distance.
    Orbit {
        /// Azimuth rate, rad/s (sign = direction).
        rate_rad_s: f64,
    },
    /// Towards the target.
    Approach {
        /// Distance at the first frame, mm.
        from_mm: f64,
        /// Closing speed, mm/s.
        speed_mm_s: f64,
        /// Azimuth drift, rad/s.
        drift_rad_s: f64,
    },
    /// A fixed viewpoint held by hand: smooth random walks.
    HandHeld,
}

/// One scene's camera path: where it starts and how it moves.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// The motion.
    pub motion: Motion,
    target: nalgebra::Vector3<f64>,
    distance_mm: f64,
    elevation_deg: f64,
    azimuth_rad: f64,
    roll_rad: f64,
    /// The hand-held walk's state: (azimuth, elevation, distance, roll) offsets and rates.
    walk: [f64; 8],
}

impl Trajectory {
    /// A random trajectory around scene `s`.
    pub(super) fn sample(rng: &mut Pcg64, s: &SceneSetup) -> Self {
        let motion = match rng.random_range(0..3) {
            0 => Motion::Orbit {
                rate_rad_s: rng.random_range(10.0f64..30.0).to_radians()
                    * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
            },
            1 => Motion::Approach {
                from_mm: rng.random_range(1100.0..1300.0),
                speed_mm_s: rng.random_range(150.0..300.0),
                drift_rad_s: rng.random_range(-5.0f64..5.0).to_radians(),
            },
            _ => Motion::HandHeld,
        };
        let spread = 0.25 * s.radius;
        Self {
            motion,
            target: s.centre
                + nalgebra::Vector3::new(
                    normal(rng) * spread,
                    normal(rng) * spread,
                    rng.random_range(20.0..90.0),
                ),
            distance_mm: rng.random_range(500.0..1000.0),
            elevation_deg: rng.random_range(25.0..65.0),
            azimuth_rad: rng.random_range(0.0..TAU),
            roll_rad: (normal(rng) * 4.0).clamp(-10.0, 10.0).to_radians(),
            walk: [0.0; 8],
        }
    }

    /// The camera of frame `k` (world → camera). Frames must be asked for in order `0, 1, …`
    /// (the hand-held walk advances with each call).
    pub(super) fn camera(&mut self, k: u32, rng: &mut Pcg64) -> Pose {
        let t = f64::from(k) / FRAME_RATE_HZ;
        match self.motion {
            Motion::Orbit { rate_rad_s } => look_at(
                self.target,
                self.distance_mm,
                self.elevation_deg,
                self.azimuth_rad + rate_rad_s * t,
                self.roll_rad,
            ),
            Motion::Approach {
                from_mm,
                speed_mm_s,
                drift_rad_s,
            } => look_at(
                self.target,
                (from_mm - speed_mm_s * t).max(APPROACH_STOP_MM),
                self.elevation_deg,
                self.azimuth_rad + drift_rad_s * t,
                self.roll_rad,
            ),
            Motion::HandHeld => {
                // Rates follow a damped random walk; offsets integrate them (smooth paths).
                let dt = 1.0 / FRAME_RATE_HZ;
                let scale = [0.5f64.to_radians(), 0.5, 15.0, 0.3f64.to_radians()];
                if k > 0 {
                    for (i, s) in scale.iter().enumerate() {
                        let rate = &mut self.walk[4 + i];
                        *rate = 0.9 * *rate + normal(rng) * s;
                        self.walk[i] += *rate * dt;
                    }
                }
                let w = &self.walk;
                look_at(
                    self.target,
                    (self.distance_mm + w[2]).max(350.0),
                    (self.elevation_deg + w[1]).clamp(10.0, 85.0),
                    self.azimuth_rad + w[0],
                    self.roll_rad + w[3],
                )
            }
        }
    }
}
