//! A simulated 2D detector over BOP ground truth: the boxes a real detector would give, with
//! seeded centre and scale noise. The dataset evaluation and `metapose bag from-bop` share it, so
//! a bag made from a dataset carries the same boxes the evaluation used.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::BopFrame;

/// Box noise of a simulated 2D detector (fractions of the box size, seeded per image).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxNoise {
    /// Standard deviation of the centre shift, fraction of the box size.
    pub centre_sigma: f64,
    /// Standard deviation of the log scale.
    pub scale_sigma: f64,
    /// Seed; image (scene, im) is perturbed with seed ^ hash(scene, im).
    pub seed: u64,
}

impl BoxNoise {
    /// The generator for image (scene, im): the same boxes whichever front end asks.
    pub fn rng_for(&self, scene_id: u32, im_id: u32) -> Pcg64Mcg {
        Pcg64Mcg::seed_from_u64(self.seed ^ (u64::from(scene_id) << 32 | u64::from(im_id)))
    }

    /// Shifts and scales box `[x, y, w, h]` (px) as a 2D detector's error would.
    pub fn apply(&self, b: [f64; 4], rng: &mut Pcg64Mcg) -> [f64; 4] {
        let [x, y, w, h] = b;
        let size = w.max(h);
        let normal = |rng: &mut Pcg64Mcg| {
            // Box–Muller.
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let cx = x + 0.5 * w + normal(rng) * self.centre_sigma * size;
        let cy = y + 0.5 * h + normal(rng) * self.centre_sigma * size;
        let s = (normal(rng) * self.scale_sigma).exp();
        [cx - 0.5 * w * s, cy - 0.5 * h * s, w * s, h * s]
    }
}

/// One box of the simulated detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulatedBox {
    /// Index of the instance in `frame.instances`.
    pub instance: usize,
    /// BOP object id (the detector's class).
    pub obj_id: u32,
    /// Box `[x, y, w, h]`, px.
    pub bbox_px: [f64; 4],
}

/// The boxes a 2D detector would give for `frame`: one per instance with a visible box
/// (`bbox_visib` with positive size), optionally with `noise`, in instance order.
pub fn simulated_boxes(frame: &BopFrame, noise: Option<&BoxNoise>) -> Vec<SimulatedBox> {
    let mut rng = noise.map(|n| n.rng_for(frame.scene_id, frame.im_id));
    let mut out = Vec::new();
    for (i, gt) in frame.instances.iter().enumerate() {
        let Some(info) = gt.info.as_ref() else {
            continue;
        };
        let [x, y, w, h] = info.bbox_visib;
        if w <= 0 || h <= 0 {
            continue; // Nothing visible: no detector would fire.
        }
        let mut b = [x as f64, y as f64, w as f64, h as f64];
        if let (Some(noise), Some(rng)) = (noise, rng.as_mut()) {
            b = noise.apply(b, rng);
        }
        out.push(SimulatedBox {
            instance: i,
            obj_id: gt.obj_id,
            bbox_px: b,
        });
    }
    out
}
