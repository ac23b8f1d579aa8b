//! One scene: which objects and clutter stand where on which table, its camera intrinsics,
//! background, light and gain, and the render list of a camera.

use std::collections::BTreeMap;
use std::sync::Arc;

use image::RgbImage;
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_pcg::Pcg64;

use super::assets::Assets;
use super::scene::{compose, look_at, normal, place_on_table, stable_rotation, Packer, SceneLight};
use super::{procedural, SynthConfig, HEIGHT, LMO_K, NEAR_MM, WIDTH};
use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::render::Instance;

/// Which asset list an item comes from.
#[derive(Clone, Copy)]
pub(super) enum Kind {
    Table(usize),
    Target(usize),
    Clutter(usize),
}

pub(super) struct Item {
    pub(super) kind: Kind,
    pub(super) world_from_model: Pose,
    pub(super) id: u16,
}

pub(super) struct SceneSetup {
    pub(super) intrinsics: Intrinsics,
    pub(super) background: Arc<RgbImage>,
    pub(super) light: SceneLight,
    pub(super) gain: [f32; 3],
    pub(super) items: Vec<Item>,
    pub(super) centre: Vector3<f64>,
    pub(super) radius: f64,
}

pub(super) fn setup_scene(cfg: &SynthConfig, assets: &Assets, rng: &mut Pcg64) -> SceneSetup {
    let shift = cfg.occlusion_shift.max(0.0);
    let k_count = match cfg.objects_per_scene {
        Some(n) => n.clamp(1, assets.targets.len()),
        None => rng.random_range(3..=8usize).min(assets.targets.len()),
    };
    let mut order: Vec<usize> = (0..assets.targets.len()).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    order.truncate(k_count);
    order.sort_unstable();

    let mut items = vec![Item {
        kind: Kind::Table(rng.random_range(0..assets.tables.len())),
        world_from_model: Pose::new(
            crate::geometry::axis_angle(Vector3::z(), rng.random_range(0.0..6.3)),
            Vector3::zeros(),
        ),
        id: 0,
    }];
    let mut packer = Packer::new();
    let gap_hi = 45.0 / (1.0 + shift);
    let mut placed = Vec::new();
    // Place targets in random order so the cluster centre is not always the same object.
    let mut place_order = order.clone();
    for i in (1..place_order.len()).rev() {
        place_order.swap(i, rng.random_range(0..=i));
    }
    let mut poses = BTreeMap::new();
    for &t in &place_order {
        let r = stable_rotation(rng, 0.55);
        let p = place_on_table(
            rng,
            &mut packer,
            &assets.targets[t].asset.vertices,
            r,
            (2.0, gap_hi),
            false,
        );
        placed.push(p);
        poses.insert(t, p.world_from_model);
    }
    for (i, &t) in order.iter().enumerate() {
        let id = (i + 1) as u16;
        items.push(Item {
            kind: Kind::Target(t),
            world_from_model: poses[&t],
            id,
        });
    }
    let n_clutter = rng.random_range(2..=6) + (2.0 * shift).round() as usize;
    for _ in 0..n_clutter {
        let c = rng.random_range(0..assets.clutter.len());
        let r = stable_rotation(rng, 0.7);
        let outer = rng.random_bool(0.5);
        let p = place_on_table(
            rng,
            &mut packer,
            &assets.clutter[c].vertices,
            r,
            (2.0, 60.0),
            outer,
        );
        items.push(Item {
            kind: Kind::Clutter(c),
            world_from_model: p.world_from_model,
            id: 0,
        });
    }
    let centre2 = placed.iter().map(|p| p.centre).sum::<Vector2<f64>>() / placed.len() as f64;
    let radius = placed
        .iter()
        .map(|p| (p.centre - centre2).norm() + p.radius)
        .fold(0.0, f64::max);

    let jitter = 1.0 + 0.01 * normal(rng);
    let intrinsics = Intrinsics {
        fx: LMO_K[0] * jitter,
        fy: LMO_K[4] * jitter * (1.0 + 0.002 * normal(rng)),
        cx: LMO_K[2] + 2.0 * normal(rng),
        cy: LMO_K[5] + 2.0 * normal(rng),
        skew: 0.0,
    };
    let light = SceneLight::sample(rng);
    let gain = [
        rng.random_range(0.9..1.1),
        rng.random_range(0.93..1.07),
        rng.random_range(0.9..1.1),
    ];
    SceneSetup {
        intrinsics,
        background: Arc::new(procedural::background(WIDTH, HEIGHT, rng)),
        light,
        gain,
        items,
        centre: Vector3::new(centre2.x, centre2.y, 0.0),
        radius,
    }
}

/// A camera looking at the scene: the transform `cam_from_world`.
pub(super) fn sample_camera(rng: &mut Pcg64, s: &SceneSetup) -> Pose {
    let distance = rng.random_range(400.0..1200.0);
    let elevation = rng.random_range(15.0..80.0);
    let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
    let roll = (normal(rng) * 6.0).clamp(-15.0, 15.0).to_radians();
    let spread = if rng.random_bool(0.2) { 0.7 } else { 0.25 } * s.radius;
    let target = s.centre
        + Vector3::new(
            normal(rng) * spread,
            normal(rng) * spread,
            rng.random_range(20.0..90.0),
        );
    look_at(target, distance, elevation, azimuth, roll)
}

/// The render list of a camera, in `s.items` order. With `cull`, items whose projected bounding
/// box lies entirely outside the image are swapped for an empty placeholder behind the camera
/// (indices stay aligned with `s.items`; lavapipe's cost is per triangle, so this matters at
/// close range).
pub(super) fn instances(
    s: &SceneSetup,
    assets: &Assets,
    cam_from_world: &Pose,
    probe: bool,
    cull: Option<(&Intrinsics, u32, u32)>,
) -> Vec<Instance> {
    s.items
        .iter()
        .map(|it| {
            let a = match it.kind {
                Kind::Table(i) => &assets.tables[i],
                Kind::Target(i) => &assets.targets[i].asset,
                Kind::Clutter(i) => &assets.clutter[i],
            };
            let pose = compose(cam_from_world, &it.world_from_model);
            if let Some((k, w, h)) = cull {
                if outside_image(&a.corners, &pose, k, w, h) {
                    return Instance {
                        mesh: assets.placeholder.0,
                        pose: Pose::new(
                            nalgebra::Matrix3::identity(),
                            Vector3::new(0.0, 0.0, -1e3),
                        ),
                        id: it.id,
                    };
                }
            }
            Instance {
                mesh: if probe { a.probe } else { a.main },
                pose,
                id: it.id,
            }
        })
        .collect()
}

/// True when every corner is in front of the camera and their projections lie beyond one
/// image border (with a pixel of slack): nothing of the box can be seen.
pub(super) fn outside_image(
    corners: &[Vector3<f64>; 8],
    pose: &Pose,
    k: &Intrinsics,
    w: u32,
    h: u32,
) -> bool {
    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
    for c in corners {
        let p = pose.transform(c);
        if p.z <= f64::from(NEAR_MM) {
            return false;
        }
        let Some(px) = k.project(&p) else {
            return false;
        };
        lo = (lo.0.min(px.x), lo.1.min(px.y));
        hi = (hi.0.max(px.x), hi.1.max(px.y));
    }
    hi.0 < -1.0 || hi.1 < -1.0 || lo.0 > f64::from(w) + 1.0 || lo.1 > f64::from(h) + 1.0
}
