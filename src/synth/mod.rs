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
//! **Sequences** (`sequence`): a scene's images are consecutive frames of one smooth camera
//! motion ([`trajectory`]: orbit, approach or hand-held, 15 frames/s) around its static objects,
//! with no occlusion control; occluders come and go as the view changes. The camera pose of
//! every image is in `scene_camera.json` (`cam_R_w2c`, `cam_t_w2c`) either way.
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

mod assets;
mod config;
mod probe;
mod setup;
pub mod trajectory;
mod truth;
mod writer;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Instant;

use rand::{Rng, RngCore, SeedableRng};
use rand_pcg::Pcg64;

use crate::bop::{
    json, scene_dir_name, BopError, CameraJson, CameraParams, GtInfo, GtPose, TestTarget,
};
use crate::geometry::Pose;
use crate::render::Renderer;
use assets::{build_assets, Assets};
use config::io_err;
pub use config::{SynthConfig, SynthError, SynthReport};
use histogram::Histogram;
use image::GrayImage;
use probe::probe_view;
use setup::{sample_camera, setup_scene, SceneSetup};
use trajectory::Trajectory;
use truth::{render_image, InstanceGt};
use writer::{copy_models, mkdir, write_job, HistogramFile, PostParams, WriteJob};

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

/// Generates the dataset described by `cfg`.
///
/// # Errors
/// [`SynthError`] when the models cannot be read, the renderer cannot start (no adapter) or a
/// file cannot be written.
pub fn generate(cfg: &SynthConfig) -> Result<SynthReport, SynthError> {
    check(cfg)?;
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
    let mut run = Run {
        cfg,
        assets: &assets,
        main: &mut main,
        probe: &mut probe,
        target: histogram::target_fractions(cfg.occlusion_shift),
        tally: Tally::default(),
        start,
    };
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
        let mut all = || -> Result<(), SynthError> {
            for scene_id in cfg.first_scene_id..cfg.first_scene_id + cfg.scenes {
                run.scene(scene_id, &split_dir, &tx, &failure)?;
            }
            Ok(())
        };
        let r = all();
        drop(tx);
        r
    });
    result?;
    if let Some(e) = failure.lock().ok().and_then(|mut f| f.take()) {
        return Err(e.into());
    }
    let (target, tally) = (run.target, run.tally);
    finish(cfg, &split_dir, target, tally, start)
}

fn check(cfg: &SynthConfig) -> Result<(), SynthError> {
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
    Ok(())
}

/// What a run accumulates over its scenes.
#[derive(Default)]
struct Tally {
    hist: Histogram,
    truncated: u64,
    images: u64,
    test_targets: Vec<TestTarget>,
    /// Seconds spent probing, rendering + GT, post-processing, packing, waiting for writers.
    timing: [f64; 5],
}

/// One scene's GT files, filled image by image.
#[derive(Default)]
struct SceneFiles {
    hist: Histogram,
    gt: BTreeMap<u32, Vec<GtPose>>,
    info: BTreeMap<u32, Vec<GtInfo>>,
    camera: BTreeMap<u32, CameraParams>,
}

/// A run in progress: its settings, assets and renderers, and what it has made so far.
struct Run<'a> {
    cfg: &'a SynthConfig,
    assets: &'a Assets,
    main: &'a mut Renderer,
    probe: &'a mut Renderer,
    target: [f64; 5],
    tally: Tally,
    start: Instant,
}

impl Run<'_> {
    /// Renders scene `scene_id`: its images go to the writers, its GT files are written here.
    fn scene(
        &mut self,
        scene_id: u32,
        split_dir: &Path,
        tx: &mpsc::SyncSender<WriteJob>,
        failure: &Mutex<Option<BopError>>,
    ) -> Result<(), SynthError> {
        let mut rng = scene_rng(self.cfg.seed, scene_id);
        let s = setup_scene(self.cfg, self.assets, &mut rng);
        let dir = split_dir.join(scene_dir_name(scene_id));
        for sub in ["rgb", "depth", "mask", "mask_visib"] {
            mkdir(&dir.join(sub))?;
        }
        let mut files = SceneFiles::default();
        let mut path = self.cfg.sequence.then(|| Trajectory::sample(&mut rng, &s));
        for im_id in 0..self.cfg.images_per_scene {
            let t0 = Instant::now();
            let cam = match path.as_mut() {
                Some(p) => p.camera(im_id, &mut rng),
                None => match self.choose_camera(&s, &mut rng, &files.hist)? {
                    Some(cam) => cam,
                    None => continue,
                },
            };
            let t1 = Instant::now();
            let mut light = s.light.in_camera(&cam);
            let flicker = rng.random_range(0.9..1.1f32);
            light.ambient *= flicker;
            light.diffuse *= flicker;
            let (color, depth_mm, depth_u16, gts) =
                render_image(self.main, &s, self.assets, &cam, light)?;
            let t2 = Instant::now();
            let post = self.camera_effects(&s, &mut rng);
            let t3 = Instant::now();
            let stem = scene_dir_name(im_id);
            let masks = self.record_truth(scene_id, im_id, &dir, &stem, gts, &mut files);
            files.camera.insert(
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
                self.tally
                    .timing
                    .iter_mut()
                    .zip([(t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5)])
            {
                *acc += (b - a).as_secs_f64();
            }
            self.tally.images += 1;
            if let Some(e) = failure.lock().ok().and_then(|mut f| f.take()) {
                return Err(e.into());
            }
        }
        json::write_bop_map(&dir.join("scene_gt.json"), &files.gt)?;
        json::write_bop_map(&dir.join("scene_gt_info.json"), &files.info)?;
        json::write_bop_map(&dir.join("scene_camera.json"), &files.camera)?;
        self.tally.hist.merge(&files.hist);
        tracing::info!(
            scene_id,
            images = self.tally.images,
            ips = self.tally.images as f64 / self.start.elapsed().as_secs_f64(),
            "scene done"
        );
        Ok(())
    }

    /// Of `view_candidates` random cameras, the one whose probed occlusions bring the scene's
    /// histogram closest to the target (the first without probing when there is one).
    fn choose_camera(
        &mut self,
        s: &SceneSetup,
        rng: &mut Pcg64,
        scene_hist: &Histogram,
    ) -> Result<Option<Pose>, SynthError> {
        let mut best: Option<(f64, Pose)> = None;
        for _ in 0..self.cfg.view_candidates.max(1) {
            let cam = sample_camera(rng, s);
            if self.cfg.view_candidates <= 1 {
                best = Some((0.0, cam));
                break;
            }
            let est = probe_view(self.probe, s, self.assets, &cam, s.light.in_camera(&cam))?;
            let score = if est.total() == 0 {
                10.0
            } else {
                scene_hist.distance_with(&est, &self.target)
            };
            if best.as_ref().is_none_or(|(b, _)| score < *b) {
                best = Some((score, cam));
            }
        }
        Ok(best.map(|(_, cam)| cam))
    }

    /// The camera effects of one image: motion blur for a seeded share, noise, gain.
    fn camera_effects(&self, s: &SceneSetup, rng: &mut Pcg64) -> PostParams {
        let blur = if rng.random_bool(self.cfg.motion_blur_fraction.clamp(0.0, 1.0)) {
            let len = rng.random_range(2.0..10.0f32);
            let a = rng.random_range(0.0..std::f32::consts::TAU);
            Some((len * a.cos(), len * a.sin()))
        } else {
            None
        };
        let sigma = rng.random_range(1.0..5.0f32) * (1.0 + (1.0 - s.light.ambient));
        PostParams {
            background: Arc::clone(&s.background),
            blur,
            gain: s.gain,
            sigma,
            noise_seed: rng.next_u64(),
        }
    }

    /// Books one image's GT into the scene's files and the run's tally; returns its mask
    /// PNGs (path, image) for the writers.
    fn record_truth(
        &mut self,
        scene_id: u32,
        im_id: u32,
        dir: &Path,
        stem: &str,
        gts: Vec<InstanceGt>,
        files: &mut SceneFiles,
    ) -> Vec<(PathBuf, GrayImage)> {
        let mut masks = Vec::with_capacity(2 * gts.len());
        let mut gt_list = Vec::with_capacity(gts.len());
        let mut info_list = Vec::with_capacity(gts.len());
        for (inst, g) in gts.into_iter().enumerate() {
            let name = format!("{stem}_{inst:06}.png");
            masks.push((dir.join("mask").join(&name), g.mask));
            masks.push((dir.join("mask_visib").join(&name), g.mask_visib));
            files.hist.add(1.0 - g.info.visib_fract);
            self.tally.truncated += u64::from(g.truncated);
            gt_list.push(GtPose::new(g.obj_id, &g.pose));
            self.tally.test_targets.push(TestTarget {
                im_id,
                inst_count: 1,
                obj_id: g.obj_id,
                scene_id,
            });
            info_list.push(g.info);
        }
        files.gt.insert(im_id, gt_list);
        files.info.insert(im_id, info_list);
        masks
    }
}

/// The test targets, the timing log, the report and `occlusion_histogram.json`.
fn finish(
    cfg: &SynthConfig,
    split_dir: &Path,
    target: [f64; 5],
    mut tally: Tally,
    start: Instant,
) -> Result<SynthReport, SynthError> {
    if cfg.split == "test" {
        tally.test_targets.sort();
        json::write_bop_list(
            &cfg.out_dir.join("test_targets_bop19.json"),
            &tally.test_targets,
        )?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let timing = tally.timing;
    tracing::info!(
        probe_s = timing[0],
        render_gt_s = timing[1],
        post_s = timing[2],
        pack_s = timing[3],
        writer_wait_s = timing[4],
        "synth timing"
    );
    let (hist, images) = (tally.hist, tally.images);
    let report = SynthReport {
        split: cfg.split.clone(),
        seed: cfg.seed,
        occlusion_shift: cfg.occlusion_shift,
        images,
        instances: hist.total(),
        truncated_instances: tally.truncated,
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
