//! `metapose synth`: a BOP-format testbed of cluttered, occluded tabletop scenes rendered with
//! [`crate::render`], standing in for LINEMOD-Occluded.
//!
//! Each scene puts 3–8 of the target objects (`models/`) and procedural clutter (boxes,
//! cylinders, blobs) on a textured table, resting in stable poses and packed into a cluster;
//! the camera (LM-O intrinsics, jittered per scene) then looks at the cluster from 0.4–1.2 m at
//! 15–80° elevation, `images_per_scene` times. Behind the table a procedural background; light
//! from a random direction and colour temperature, sometimes dim; sensor noise, per-channel gain
//! and, for a seeded fraction of images, motion blur.
//!
//! **Occlusion control.** For every image, `view_candidates` random cameras are probed at
//! quarter resolution (ids and unoccluded silhouettes, with a margin so truncation counts) and
//! the one that brings the scene's occlusion histogram closest (L1 on the bin shares) to the
//! target is rendered. The target is LM-O's histogram ([`histogram::LMO_FRACTIONS`]), reweighted
//! towards heavy occlusion by `occlusion_shift` ([`histogram::target_fractions`]).
//!
//! **Ground truth** follows bop_toolkit's `calc_gt_info.py`, computed exactly from the renderer
//! instead of estimated from depth: `mask` is the instance's unoccluded silhouette inside the
//! image, `mask_visib` where its id wins the z-test, `px_count_all` counts the whole silhouette
//! including the part outside the image (rendered in neighbouring tiles of a 3 × 3 canvas, as
//! bop_toolkit's 3× canvas does), so `visib_fract = px_count_visib / px_count_all` counts
//! truncation as occlusion, and equals `|mask_visib| / |mask|` for every untruncated instance.
//! Instances whose silhouette misses the image are left out of the image's GT.
//!
//! **Determinism.** Every scene draws from its own `Pcg64` seeded from (seed, scene id), and the
//! shared assets (tables, clutter) from the seed alone, so a scene's bytes do not depend on which
//! scenes were generated before it. JSON is written with sorted keys and Python-repr floats.
//! PNGs are encoded on writer threads while the next image renders.

pub mod contact;
pub mod histogram;
pub mod post;
pub mod procedural;
pub mod scene;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Instant;

use image::{GrayImage, RgbImage};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, RngCore, SeedableRng};
use rand_pcg::Pcg64;

use crate::bop::{
    self, json, scene_dir_name, BopError, CameraJson, CameraParams, GtInfo, GtPose, TestTarget,
};
use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::mesh::{Mesh, MeshError};
use crate::render::{Instance, MeshHandle, RenderError, Renderer, Silhouette, View};
use histogram::Histogram;
use procedural::TextureKind;
use scene::{compose, look_at, normal, place_on_table, stable_rotation, Packer, SceneLight};

/// LM-O's intrinsics (FIELD-NOTES.md), px.
pub const LMO_K: [f64; 9] = [
    572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
];
/// Image width, px.
pub const WIDTH: u32 = 640;
/// Image height, px.
pub const HEIGHT: u32 = 480;
/// Depth PNG units: 0.1 mm (value × 0.1 = mm; 6553.5 mm at most).
pub const DEPTH_SCALE: f64 = 0.1;
const NEAR_MM: f32 = 10.0;
const FAR_MM: f32 = 10_000.0;
/// Probe renderer: quarter resolution, with a margin of half the image on each side.
const PROBE_SCALE: f64 = 0.25;
const PROBE_W: u32 = 320;
const PROBE_H: u32 = 240;
const PROBE_OX: u32 = 80;
const PROBE_OY: u32 = 60;

/// What to generate.
#[derive(Debug, Clone)]
pub struct SynthConfig {
    /// Dataset root (`DIR`).
    pub out_dir: PathBuf,
    /// Folder with `models_info.json`, `obj_XXXXXX.ply` and optionally `objects.yaml`.
    pub models_dir: PathBuf,
    /// Split name (`test`, `train`).
    pub split: String,
    /// Number of scenes.
    pub scenes: u32,
    /// Images per scene.
    pub images_per_scene: u32,
    /// Seed of everything.
    pub seed: u64,
    /// 0 = LM-O's occlusion histogram; larger = harder (see [`histogram::target_fractions`]).
    pub occlusion_shift: f64,
    /// Id of the first scene.
    pub first_scene_id: u32,
    /// Cameras probed per image (1 = no occlusion control).
    pub view_candidates: u32,
    /// Fraction of images with motion blur.
    pub motion_blur_fraction: f64,
    /// PNG writer threads.
    pub writer_threads: usize,
    /// Exactly this many target objects per scene (else 3–8 at random).
    pub objects_per_scene: Option<usize>,
}

impl SynthConfig {
    /// Defaults: `test` split, 50 × 25 images, seed 0, LM-O histogram.
    pub fn new(out_dir: impl Into<PathBuf>) -> Self {
        Self {
            out_dir: out_dir.into(),
            models_dir: PathBuf::from("models"),
            split: "test".into(),
            scenes: 50,
            images_per_scene: 25,
            seed: 0,
            occlusion_shift: 0.0,
            first_scene_id: 0,
            view_candidates: 6,
            motion_blur_fraction: 0.15,
            writer_threads: 2,
            objects_per_scene: None,
        }
    }
}

/// What a run produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SynthReport {
    /// Split written.
    pub split: String,
    /// Seed used.
    pub seed: u64,
    /// `--occlusion-shift`.
    pub occlusion_shift: f64,
    /// Images written.
    pub images: u64,
    /// GT instances written (target objects in view).
    pub instances: u64,
    /// Instances cut by the image edge.
    pub truncated_instances: u64,
    /// Occlusion bin labels.
    pub bins: [&'static str; 5],
    /// Occlusion histogram of the instances.
    pub histogram: Histogram,
    /// Shares per bin.
    pub fractions: [f64; 5],
    /// What the run aimed at.
    pub target_fractions: [f64; 5],
    /// LM-O's shares.
    pub lmo_fractions: [f64; 5],
    /// Wall time, s.
    pub seconds: f64,
    /// Images per second.
    pub images_per_second: f64,
}

/// Why a synth run failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Reading models or writing the dataset failed.
    #[error(transparent)]
    Bop(#[from] BopError),
    /// The renderer failed (no adapter: install lavapipe, `launch-free-scripts/env-render.sh`).
    #[error("renderer: {0}")]
    Render(#[from] RenderError),
    /// A model could not be loaded.
    #[error("{}: {source}", .path.display())]
    Mesh {
        /// The PLY.
        path: PathBuf,
        /// Why.
        #[source]
        source: Box<MeshError>,
    },
    /// A file could not be copied or a folder made.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A configuration value is unusable.
    #[error("invalid {field}: {reason}")]
    Config {
        /// The option.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// splitmix64: decorrelates seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The RNG of one scene: a function of (seed, scene id) only.
pub fn scene_rng(seed: u64, scene_id: u32) -> Pcg64 {
    Pcg64::seed_from_u64(mix(mix(seed) ^ mix(0x5ce0_0000 + u64::from(scene_id))))
}

/// A mesh uploaded to both renderers, with what placement needs.
struct Asset {
    main: MeshHandle,
    probe: MeshHandle,
    vertices: Vec<Vector3<f64>>,
    corners: [Vector3<f64>; 8],
}

struct TargetModel {
    obj_id: u32,
    asset: Asset,
}

struct Assets {
    /// A one-triangle mesh for culled items (main, probe).
    placeholder: (MeshHandle, MeshHandle),
    targets: Vec<TargetModel>,
    tables: Vec<Asset>,
    clutter: Vec<Asset>,
}

fn upload(main: &mut Renderer, probe: &mut Renderer, mesh: &Mesh) -> Result<Asset, SynthError> {
    let all = mesh.vertices_mm();
    let step = (all.len() / 600).max(1);
    let vertices = all.iter().step_by(step).copied().collect();
    let bb = mesh.bounding_box_mm();
    let coarse = if mesh.triangles.len() > 600 {
        let size = bb.size_mm();
        let cell = (size.x.max(size.y).max(size.z) / 12.0) as f32;
        procedural::decimate(mesh, cell.max(1.0))
    } else {
        mesh.clone()
    };
    Ok(Asset {
        main: main.add_mesh(mesh)?,
        probe: probe.add_mesh(&coarse)?,
        vertices,
        corners: bb.corners_mm(),
    })
}

fn build_assets(
    cfg: &SynthConfig,
    main: &mut Renderer,
    probe: &mut Renderer,
) -> Result<(Assets, BTreeMap<u32, bop::ModelInfo>), SynthError> {
    let info = bop::read_models_info(&cfg.models_dir.join("models_info.json"))?;
    if info.is_empty() {
        return Err(SynthError::Config {
            field: "--models",
            reason: format!("{} lists no objects", cfg.models_dir.display()),
        });
    }
    let mut targets = Vec::new();
    for &obj_id in info.keys() {
        let path = cfg.models_dir.join(format!("obj_{obj_id:06}.ply"));
        let mesh = Mesh::load_ply(&path).map_err(|source| SynthError::Mesh {
            path: path.clone(),
            source: Box::new(source),
        })?;
        targets.push(TargetModel {
            obj_id,
            asset: upload(main, probe, &mesh)?,
        });
    }

    let mut rng = Pcg64::seed_from_u64(mix(cfg.seed ^ 0xa55e_7500));
    let mut tables = Vec::new();
    for i in 0..10 {
        let kind = TextureKind::ALL[i % TextureKind::ALL.len()];
        let side = rng.random_range(1300.0..2600.0f32);
        let mut m = Mesh::rectangle_mm(side, side, 4);
        let tile_mm = match kind {
            TextureKind::Wood => rng.random_range(500.0..900.0),
            TextureKind::Cloth => rng.random_range(150.0..300.0),
            TextureKind::Tile => rng.random_range(300.0..700.0),
            _ => rng.random_range(300.0..800.0),
        };
        procedural::tile_uvs(&mut m, side / tile_mm);
        m.texture = Some(procedural::texture(kind, 512, &mut rng));
        tables.push(upload(main, probe, &m)?);
    }
    let mut clutter = Vec::new();
    for i in 0..48 {
        let mut m = match i % 3 {
            0 => {
                let tall = rng.random_bool(0.35);
                let h = if tall {
                    rng.random_range(150.0..300.0)
                } else {
                    rng.random_range(30.0..120.0)
                };
                Mesh::cuboid_mm([
                    rng.random_range(30.0..200.0),
                    rng.random_range(25.0..140.0),
                    h,
                ])
            }
            1 => procedural::cylinder_mm(
                rng.random_range(15.0..60.0),
                rng.random_range(40.0..280.0),
                24,
            ),
            _ => {
                let r = rng.random_range(25.0..70.0);
                let s = [
                    rng.random_range(0.7..1.4),
                    rng.random_range(0.7..1.4),
                    rng.random_range(0.5..1.2),
                ];
                procedural::blob_mm(r, s, &mut rng)
            }
        };
        if rng.random_bool(0.65) {
            let kind = TextureKind::ALL[rng.random_range(0..TextureKind::ALL.len())];
            m.texture = Some(procedural::texture(kind, 128, &mut rng));
            if m.uvs.is_none() {
                let uv = m
                    .positions_mm
                    .iter()
                    .map(|p| [p[0] / 60.0, p[1] / 60.0 + p[2] / 90.0])
                    .collect();
                m.uvs = Some(uv);
            }
        } else {
            let c = [rng.random(), rng.random(), rng.random()];
            m.colors = vec![c; m.positions_mm.len()];
            m.texture = None;
        }
        clutter.push(upload(main, probe, &m)?);
    }
    let tiny = Mesh::from_triangles(
        vec![[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]],
        vec![[0, 1, 2]],
    )
    .map_err(|source| SynthError::Mesh {
        path: PathBuf::from("(placeholder)"),
        source: Box::new(source),
    })?;
    let placeholder = (main.add_mesh(&tiny)?, probe.add_mesh(&tiny)?);
    Ok((
        Assets {
            placeholder,
            targets,
            tables,
            clutter,
        },
        info,
    ))
}

/// Which asset list an item comes from.
#[derive(Clone, Copy)]
enum Kind {
    Table(usize),
    Target(usize),
    Clutter(usize),
}

struct Item {
    kind: Kind,
    world_from_model: Pose,
    id: u16,
}

struct SceneSetup {
    intrinsics: Intrinsics,
    background: Arc<RgbImage>,
    light: SceneLight,
    gain: [f32; 3],
    items: Vec<Item>,
    centre: Vector3<f64>,
    radius: f64,
}

fn setup_scene(cfg: &SynthConfig, assets: &Assets, rng: &mut Pcg64) -> SceneSetup {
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
fn sample_camera(rng: &mut Pcg64, s: &SceneSetup) -> Pose {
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
fn instances(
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
fn outside_image(corners: &[Vector3<f64>; 8], pose: &Pose, k: &Intrinsics, w: u32, h: u32) -> bool {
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

fn probe_intrinsics(k: &Intrinsics) -> Intrinsics {
    // Pixel centres: full-res u ↦ (u + 0.5)·s − 0.5, then the margin offset.
    Intrinsics {
        fx: k.fx * PROBE_SCALE,
        fy: k.fy * PROBE_SCALE,
        cx: (k.cx + 0.5) * PROBE_SCALE - 0.5 + f64::from(PROBE_OX),
        cy: (k.cy + 0.5) * PROBE_SCALE - 0.5 + f64::from(PROBE_OY),
        skew: 0.0,
    }
}

/// Estimated occlusion of every target in view for one camera, from the probe renderer.
fn probe_view(
    probe: &mut Renderer,
    s: &SceneSetup,
    assets: &Assets,
    cam_from_world: &Pose,
    light: crate::render::Light,
) -> Result<Histogram, SynthError> {
    let inst = instances(s, assets, cam_from_world, true, None);
    let view = View {
        intrinsics: probe_intrinsics(&s.intrinsics),
        width: PROBE_W,
        height: PROBE_H,
        instances: &inst,
        light,
        near_mm: NEAR_MM,
        far_mm: FAR_MM,
        background_rgb: [0, 0, 0],
        silhouette_margin_px: 0,
    };
    let (out, sils) = probe.render_with_silhouettes(&view)?;
    let (x0, y0, x1, y1) = (PROBE_OX, PROBE_OY, PROBE_W - PROBE_OX, PROBE_H - PROBE_OY);
    let mut h = Histogram::default();
    for sil in &sils {
        let all = sil.pixel_count();
        if all == 0 {
            continue;
        }
        let (mut inside, mut vis) = (0usize, 0usize);
        let r = ImageRect::of(sil.rect);
        for v in r.y.max(y0)..(r.y + r.height).min(y1) {
            for u in r.x.max(x0)..(r.x + r.width).min(x1) {
                if sil.depth_at(i64::from(u), i64::from(v)) > 0.0 {
                    inside += 1;
                    if out.ids[out.index(u, v)] == sil.id {
                        vis += 1;
                    }
                }
            }
        }
        if inside > 0 {
            h.add(1.0 - vis as f64 / all as f64);
        }
    }
    Ok(h)
}

/// One instance's ground truth for an image.
struct InstanceGt {
    obj_id: u32,
    pose: Pose,
    mask: GrayImage,
    mask_visib: GrayImage,
    info: GtInfo,
    truncated: bool,
}

/// Pixel extents accumulator (inclusive).
#[derive(Clone, Copy)]
struct Extent {
    min: (i64, i64),
    max: (i64, i64),
    count: u64,
}

impl Extent {
    fn new() -> Self {
        Self {
            min: (i64::MAX, i64::MAX),
            max: (i64::MIN, i64::MIN),
            count: 0,
        }
    }
    fn add(&mut self, u: i64, v: i64) {
        self.min = (self.min.0.min(u), self.min.1.min(v));
        self.max = (self.max.0.max(u), self.max.1.max(v));
        self.count += 1;
    }
    /// bop_toolkit's `calc_2d_bbox`: [x_min, y_min, x_max − x_min, y_max − y_min].
    fn bbox(&self) -> [i64; 4] {
        [
            self.min.0,
            self.min.1,
            self.max.0 - self.min.0,
            self.max.1 - self.min.1,
        ]
    }
}

/// Renders one image at full resolution and derives its GT.
#[allow(clippy::type_complexity)]
fn render_image(
    main: &mut Renderer,
    s: &SceneSetup,
    assets: &Assets,
    cam_from_world: &Pose,
    light: crate::render::Light,
) -> Result<(RgbImage, Vec<f32>, Vec<u16>, Vec<InstanceGt>), SynthError> {
    let inst = instances(
        s,
        assets,
        cam_from_world,
        false,
        Some((&s.intrinsics, WIDTH, HEIGHT)),
    );
    let view = View {
        intrinsics: s.intrinsics,
        width: WIDTH,
        height: HEIGHT,
        instances: &inst,
        light,
        near_mm: NEAR_MM,
        far_mm: FAR_MM,
        background_rgb: [0, 0, 0],
        silhouette_margin_px: 0,
    };
    let (out, sils) = main.render_with_silhouettes(&view)?;
    let depth_u16 = bop::depth_mm_to_u16(&out.depth_mm, DEPTH_SCALE);
    let (w, h) = (WIDTH, HEIGHT);

    struct Work<'a> {
        sil: &'a Silhouette,
        extent: Extent,
        truncated: bool,
    }
    let mut work: Vec<Work> = Vec::new();
    for sil in &sils {
        if sil.pixel_count() == 0 {
            continue;
        }
        let r = ImageRect::of(sil.rect);
        let truncated = r.x == 0 || r.y == 0 || r.x + r.width >= w || r.y + r.height >= h;
        let mut extent = Extent::new();
        for v in r.y..r.y + r.height {
            for u in r.x..r.x + r.width {
                if sil.depth_at(i64::from(u), i64::from(v)) > 0.0 {
                    extent.add(i64::from(u), i64::from(v));
                }
            }
        }
        work.push(Work {
            sil,
            extent,
            truncated,
        });
    }

    // The silhouette outside the image: the 8 neighbouring tiles of a 3 × 3 canvas.
    let trunc: Vec<usize> = (0..work.len()).filter(|&i| work[i].truncated).collect();
    if !trunc.is_empty() {
        for ty in -1i64..=1 {
            for tx in -1i64..=1 {
                if tx == 0 && ty == 0 {
                    continue;
                }
                let (u0, v0) = (tx * i64::from(w), ty * i64::from(h));
                let mut tile_inst = Vec::new();
                let mut owners = Vec::new();
                for &i in &trunc {
                    let instance = &inst[work[i].sil.instance];
                    let a = match s.items[work[i].sil.instance].kind {
                        Kind::Target(t) => &assets.targets[t].asset,
                        _ => continue,
                    };
                    // Projected box of the model's bounding box: does it reach this tile?
                    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
                    let mut behind = false;
                    for c in &a.corners {
                        let p = instance.pose.transform(c);
                        match s
                            .intrinsics
                            .project(&p)
                            .filter(|_| p.z > f64::from(NEAR_MM))
                        {
                            Some(px) => {
                                lo = (lo.0.min(px.x), lo.1.min(px.y));
                                hi = (hi.0.max(px.x), hi.1.max(px.y));
                            }
                            None => behind = true,
                        }
                    }
                    let reaches = behind
                        || (hi.0 >= u0 as f64 - 1.0
                            && lo.0 <= (u0 + i64::from(w)) as f64
                            && hi.1 >= v0 as f64 - 1.0
                            && lo.1 <= (v0 + i64::from(h)) as f64);
                    if reaches {
                        tile_inst.push(*instance);
                        owners.push(i);
                    }
                }
                if tile_inst.is_empty() {
                    continue;
                }
                let k = Intrinsics {
                    cx: s.intrinsics.cx - u0 as f64,
                    cy: s.intrinsics.cy - v0 as f64,
                    ..s.intrinsics
                };
                let tview = View {
                    intrinsics: k,
                    instances: &tile_inst,
                    ..view
                };
                let tsils = main.render_silhouettes(&tview)?;
                for ts in &tsils {
                    let owner = owners[ts.instance];
                    let r = ImageRect::of(ts.rect);
                    for v in r.y..r.y + r.height {
                        for u in r.x..r.x + r.width {
                            if ts.depth_at(i64::from(u), i64::from(v)) > 0.0 {
                                work[owner].extent.add(i64::from(u) + u0, i64::from(v) + v0);
                            }
                        }
                    }
                }
            }
        }
    }

    let mut gts = Vec::with_capacity(work.len());
    for wk in &work {
        let sil = wk.sil;
        let Kind::Target(t) = s.items[sil.instance].kind else {
            continue;
        };
        let mut mask = GrayImage::new(w, h);
        let mut mask_visib = GrayImage::new(w, h);
        let mut vis_extent = Extent::new();
        let (mut in_image, mut valid) = (0u64, 0u64);
        let r = ImageRect::of(sil.rect);
        for v in r.y..r.y + r.height {
            for u in r.x..r.x + r.width {
                if sil.depth_at(i64::from(u), i64::from(v)) <= 0.0 {
                    continue;
                }
                in_image += 1;
                mask.put_pixel(u, v, image::Luma([255]));
                let i = out.index(u, v);
                if depth_u16[i] > 0 {
                    valid += 1;
                }
                if out.ids[i] == sil.id {
                    mask_visib.put_pixel(u, v, image::Luma([255]));
                    vis_extent.add(i64::from(u), i64::from(v));
                }
            }
        }
        let all = wk.extent.count.max(in_image);
        let visib = vis_extent.count;
        let none = [-1, -1, -1, -1];
        let info = GtInfo {
            bbox_obj: if visib > 0 { wk.extent.bbox() } else { none },
            bbox_visib: if visib > 0 { vis_extent.bbox() } else { none },
            px_count_all: all,
            px_count_valid: valid,
            px_count_visib: visib,
            visib_fract: if all > 0 {
                visib as f64 / all as f64
            } else {
                0.0
            },
        };
        gts.push(InstanceGt {
            obj_id: assets.targets[t].obj_id,
            pose: inst[sil.instance].pose,
            mask,
            mask_visib,
            info,
            truncated: all > in_image,
        });
    }
    Ok((out.color, out.depth_mm, depth_u16, gts))
}

/// The camera effects of one image, drawn on the render thread and applied on a writer thread.
struct PostParams {
    background: Arc<RgbImage>,
    blur: Option<(f32, f32)>,
    gain: [f32; 3],
    sigma: f32,
    noise_seed: u64,
}

struct WriteJob {
    rgb_path: PathBuf,
    /// The rendered colour, before [`PostParams`].
    rgb: RgbImage,
    depth_mm: Vec<f32>,
    post: PostParams,
    depth_path: PathBuf,
    depth: Vec<u16>,
    masks: Vec<(PathBuf, GrayImage)>,
}

fn write_job(job: WriteJob) -> Result<(), BopError> {
    let mut color = job.rgb;
    let p = &job.post;
    post::composite_background(&mut color, &job.depth_mm, &p.background);
    if let Some((dx, dy)) = p.blur {
        color = post::motion_blur(&color, dx, dy);
    }
    post::gain_and_noise(
        &mut color,
        p.gain,
        p.sigma,
        &mut Pcg64::seed_from_u64(p.noise_seed),
    );
    bop::write_rgb_png(&job.rgb_path, &color)?;
    bop::write_u16_png(&job.depth_path, WIDTH, HEIGHT, &job.depth)?;
    for (p, m) in &job.masks {
        bop::write_gray_png(p, m)?;
    }
    Ok(())
}

fn mkdir(p: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(p).map_err(io_err(p))
}

fn copy_models(cfg: &SynthConfig, info: &BTreeMap<u32, bop::ModelInfo>) -> Result<(), SynthError> {
    let dst = cfg.out_dir.join("models");
    mkdir(&dst)?;
    for id in info.keys() {
        let name = format!("obj_{id:06}.ply");
        let from = cfg.models_dir.join(&name);
        std::fs::copy(&from, dst.join(&name)).map_err(io_err(&from))?;
    }
    let from = cfg.models_dir.join("models_info.json");
    std::fs::copy(&from, dst.join("models_info.json")).map_err(io_err(&from))?;
    let yaml = cfg.models_dir.join("objects.yaml");
    if yaml.exists() {
        std::fs::copy(&yaml, dst.join("keypoints.yaml")).map_err(io_err(&yaml))?;
    }
    Ok(())
}

/// Generates the dataset described by `cfg`.
///
/// # Errors
/// [`SynthError`] when the models cannot be read, the renderer cannot start (no adapter) or a
/// file cannot be written.
pub fn generate(cfg: &SynthConfig) -> Result<SynthReport, SynthError> {
    if cfg.scenes == 0 || cfg.images_per_scene == 0 {
        return Err(SynthError::Config {
            field: "--scenes/--images-per-scene",
            reason: "must be at least 1".into(),
        });
    }
    if !(0.0..=5.0).contains(&cfg.occlusion_shift) {
        return Err(SynthError::Config {
            field: "--occlusion-shift",
            reason: format!("{} is not in [0, 5]", cfg.occlusion_shift),
        });
    }
    let start = Instant::now();
    let mut main = Renderer::new(WIDTH, HEIGHT)?;
    let mut probe = Renderer::new(PROBE_W, PROBE_H)?;
    tracing::info!(adapter = %main.adapter_info(), "synth renderer");
    let (assets, info) = build_assets(cfg, &mut main, &mut probe)?;
    copy_models(cfg, &info)?;
    let split_dir = cfg.out_dir.join(&cfg.split);
    mkdir(&split_dir)?;
    json::write_bop_object(
        &cfg.out_dir.join("camera.json"),
        &CameraJson {
            cx: LMO_K[2],
            cy: LMO_K[5],
            depth_scale: DEPTH_SCALE,
            fx: LMO_K[0],
            fy: LMO_K[4],
            height: HEIGHT,
            width: WIDTH,
        },
    )?;

    let target = histogram::target_fractions(cfg.occlusion_shift);
    let mut hist = Histogram::default();
    let mut truncated = 0u64;
    let mut images = 0u64;
    let mut test_targets = Vec::new();
    // Seconds spent probing, rendering + GT, post-processing, packing, waiting for writers.
    let mut timing = [0.0f64; 5];

    let (tx, rx) = mpsc::sync_channel::<WriteJob>(4);
    let rx = Arc::new(Mutex::new(rx));
    let failure: Arc<Mutex<Option<BopError>>> = Arc::new(Mutex::new(None));
    let result = std::thread::scope(|scope| -> Result<(), SynthError> {
        for _ in 0..cfg.writer_threads.max(1) {
            let rx = Arc::clone(&rx);
            let failure = Arc::clone(&failure);
            scope.spawn(move || loop {
                let job = match rx.lock() {
                    Ok(r) => r.recv(),
                    Err(_) => return,
                };
                let Ok(job) = job else { return };
                if let Err(e) = write_job(job) {
                    if let Ok(mut f) = failure.lock() {
                        f.get_or_insert(e);
                    }
                }
            });
        }
        let mut run = || -> Result<(), SynthError> {
            for scene_id in cfg.first_scene_id..cfg.first_scene_id + cfg.scenes {
                let mut rng = scene_rng(cfg.seed, scene_id);
                let s = setup_scene(cfg, &assets, &mut rng);
                let dir = split_dir.join(scene_dir_name(scene_id));
                for sub in ["rgb", "depth", "mask", "mask_visib"] {
                    mkdir(&dir.join(sub))?;
                }
                let mut scene_hist = Histogram::default();
                let mut scene_gt = BTreeMap::new();
                let mut scene_info = BTreeMap::new();
                let mut scene_cam = BTreeMap::new();
                for im_id in 0..cfg.images_per_scene {
                    let t0 = Instant::now();
                    // Candidate cameras; the probe picks the one that suits the histogram.
                    let mut best: Option<(f64, Pose)> = None;
                    for _ in 0..cfg.view_candidates.max(1) {
                        let cam = sample_camera(&mut rng, &s);
                        if cfg.view_candidates <= 1 {
                            best = Some((0.0, cam));
                            break;
                        }
                        let est =
                            probe_view(&mut probe, &s, &assets, &cam, s.light.in_camera(&cam))?;
                        let score = if est.total() == 0 {
                            10.0
                        } else {
                            scene_hist.distance_with(&est, &target)
                        };
                        if best.as_ref().is_none_or(|(b, _)| score < *b) {
                            best = Some((score, cam));
                        }
                    }
                    let Some((_, cam)) = best else { continue };
                    let t1 = Instant::now();
                    let mut light = s.light.in_camera(&cam);
                    let flicker = rng.random_range(0.9..1.1f32);
                    light.ambient *= flicker;
                    light.diffuse *= flicker;
                    let (color, depth_mm, depth_u16, gts) =
                        render_image(&mut main, &s, &assets, &cam, light)?;
                    let t2 = Instant::now();

                    let blur = if rng.random_bool(cfg.motion_blur_fraction.clamp(0.0, 1.0)) {
                        let len = rng.random_range(2.0..10.0f32);
                        let a = rng.random_range(0.0..std::f32::consts::TAU);
                        Some((len * a.cos(), len * a.sin()))
                    } else {
                        None
                    };
                    let sigma = rng.random_range(1.0..5.0f32) * (1.0 + (1.0 - s.light.ambient));
                    let post = PostParams {
                        background: Arc::clone(&s.background),
                        blur,
                        gain: s.gain,
                        sigma,
                        noise_seed: rng.next_u64(),
                    };
                    let t3 = Instant::now();
                    let stem = scene_dir_name(im_id);
                    let mut masks = Vec::with_capacity(2 * gts.len());
                    let mut gt_list = Vec::with_capacity(gts.len());
                    let mut info_list = Vec::with_capacity(gts.len());
                    for (inst, g) in gts.into_iter().enumerate() {
                        let name = format!("{stem}_{inst:06}.png");
                        masks.push((dir.join("mask").join(&name), g.mask));
                        masks.push((dir.join("mask_visib").join(&name), g.mask_visib));
                        scene_hist.add(1.0 - g.info.visib_fract);
                        truncated += u64::from(g.truncated);
                        gt_list.push(GtPose::new(g.obj_id, &g.pose));
                        test_targets.push(TestTarget {
                            im_id,
                            inst_count: 1,
                            obj_id: g.obj_id,
                            scene_id,
                        });
                        info_list.push(g.info);
                    }
                    scene_gt.insert(im_id, gt_list);
                    scene_info.insert(im_id, info_list);
                    scene_cam.insert(
                        im_id,
                        CameraParams {
                            cam_k: s.intrinsics.to_k(),
                            cam_r_w2c: Some(cam.rotation_row_major()),
                            cam_t_w2c_mm: Some(cam.translation_list_mm()),
                            depth_scale: Some(DEPTH_SCALE),
                        },
                    );
                    let job = WriteJob {
                        rgb_path: dir.join("rgb").join(format!("{stem}.png")),
                        rgb: color,
                        depth_mm,
                        post,
                        depth_path: dir.join("depth").join(format!("{stem}.png")),
                        depth: depth_u16,
                        masks,
                    };
                    let t4 = Instant::now();
                    if tx.send(job).is_err() {
                        break;
                    }
                    let t5 = Instant::now();
                    for (acc, (a, b)) in
                        timing
                            .iter_mut()
                            .zip([(t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5)])
                    {
                        *acc += (b - a).as_secs_f64();
                    }
                    images += 1;
                    if let Some(e) = failure.lock().ok().and_then(|mut f| f.take()) {
                        return Err(e.into());
                    }
                }
                json::write_bop_map(&dir.join("scene_gt.json"), &scene_gt)?;
                json::write_bop_map(&dir.join("scene_gt_info.json"), &scene_info)?;
                json::write_bop_map(&dir.join("scene_camera.json"), &scene_cam)?;
                hist.merge(&scene_hist);
                tracing::info!(
                    scene_id,
                    images,
                    ips = images as f64 / start.elapsed().as_secs_f64(),
                    "scene done"
                );
            }
            Ok(())
        };
        let r = run();
        drop(tx);
        r
    });
    result?;
    if let Some(e) = failure.lock().ok().and_then(|mut f| f.take()) {
        return Err(e.into());
    }
    if cfg.split == "test" {
        test_targets.sort();
        json::write_bop_list(&cfg.out_dir.join("test_targets_bop19.json"), &test_targets)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    tracing::info!(
        probe_s = timing[0],
        render_gt_s = timing[1],
        post_s = timing[2],
        pack_s = timing[3],
        writer_wait_s = timing[4],
        "synth timing"
    );
    let report = SynthReport {
        split: cfg.split.clone(),
        seed: cfg.seed,
        occlusion_shift: cfg.occlusion_shift,
        images,
        instances: hist.total(),
        truncated_instances: truncated,
        bins: histogram::BIN_LABELS,
        histogram: hist,
        fractions: hist.fractions(),
        target_fractions: target,
        lmo_fractions: histogram::LMO_FRACTIONS,
        seconds,
        images_per_second: images as f64 / seconds,
    };
    let hist_path = split_dir.join("occlusion_histogram.json");
    let mut text =
        serde_json::to_string_pretty(&HistogramFile::from(&report)).unwrap_or_else(|_| "{}".into());
    text.push('\n');
    std::fs::write(&hist_path, text).map_err(io_err(&hist_path))?;
    Ok(report)
}

/// `occlusion_histogram.json`: only what depends on the seed (no timings), so that it is
/// byte-identical across runs.
#[derive(serde::Serialize)]
struct HistogramFile {
    split: String,
    seed: u64,
    occlusion_shift: f64,
    images: u64,
    instances: u64,
    truncated_instances: u64,
    bins: [&'static str; 5],
    counts: [u64; 5],
    fractions: [f64; 5],
    target_fractions: [f64; 5],
    lmo_fractions: [f64; 5],
}

impl From<&SynthReport> for HistogramFile {
    fn from(r: &SynthReport) -> Self {
        Self {
            split: r.split.clone(),
            seed: r.seed,
            occlusion_shift: r.occlusion_shift,
            images: r.images,
            instances: r.instances,
            truncated_instances: r.truncated_instances,
            bins: r.bins,
            counts: r.histogram.counts,
            fractions: r.fractions,
            target_fractions: r.target_fractions,
            lmo_fractions: r.lmo_fractions,
        }
    }
}

/// A silhouette rectangle inside the image (the renderer's silhouettes are clipped to the image
/// when `silhouette_margin_px` is 0, as synth renders them), in unsigned pixel coordinates.
#[derive(Debug, Clone, Copy)]
struct ImageRect {
    x: u32,
    y: u32,
    width: u32,
    height: u32,
}

impl ImageRect {
    fn of(r: crate::render::PixelRect) -> Self {
        let (x, y) = (r.x.max(0), r.y.max(0));
        Self {
            x: x as u32,
            y: y as u32,
            width: (i64::from(r.width) - i64::from(x - r.x)).max(0) as u32,
            height: (i64::from(r.height) - i64::from(y - r.y)).max(0) as u32,
        }
    }
}
