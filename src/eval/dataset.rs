//! Runs the pipeline over a BOP dataset and records every detection against the ground truth:
//! the offline front end of the one pipeline (DESIGN.md), streaming one image at a time.
//!
//! Detections come from the ground truth as a 2D detector would give them: one per instance
//! with a visible box (`bbox_visib` of `scene_gt_info.json`), optionally with seeded box noise.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::records::Record;
use crate::bop::{BopDataset, BopError, BopFrame, ReadOptions};
use crate::camera::Camera;
use crate::geometry::{
    rotation_error_deg, rotation_error_sym_deg, symmetry_transforms, translation_error_mm,
    ContinuousSymmetry, Symmetry, CONTINUOUS_SYMMETRY_STEP_RAD,
};
use crate::keypoints::RgbView;
use crate::pipeline::{Detection2D, Frame, Pipeline, Status};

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

/// What [`run_dataset`] needs besides the pipeline.
#[derive(Debug, Clone)]
pub struct DatasetRun {
    /// Box noise, or exact GT boxes.
    pub noise: Option<BoxNoise>,
    /// Stop after this many images (all when `None`).
    pub max_images: Option<usize>,
}

/// Why a dataset run stopped.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The dataset could not be opened or a file of it is broken.
    #[error(transparent)]
    Bop(#[from] BopError),
    /// The network failed on a whole frame.
    #[error("image {scene_id}/{im_id}: {source}")]
    Network {
        /// Scene id.
        scene_id: u32,
        /// Image id.
        im_id: u32,
        /// The cause.
        source: crate::keypoints::NetworkError,
    },
}

fn jitter(b: [f64; 4], noise: &BoxNoise, rng: &mut Pcg64Mcg) -> [f64; 4] {
    let [x, y, w, h] = b;
    let size = w.max(h);
    let normal = |rng: &mut Pcg64Mcg| {
        // Box–Muller.
        let u1: f64 = rng.random::<f64>().max(1e-300);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let cx = x + 0.5 * w + normal(rng) * noise.centre_sigma * size;
    let cy = y + 0.5 * h + normal(rng) * noise.centre_sigma * size;
    let s = (normal(rng) * noise.scale_sigma).exp();
    [cx - 0.5 * w * s, cy - 0.5 * h * s, w * s, h * s]
}

/// Runs the pipeline over every image of `dataset` and returns one record per detection, in
/// dataset order; `progress` is called after each image with (images done, detections so far).
///
/// # Errors
/// [`DatasetError`] when a dataset file is broken or the network fails on a whole frame; the
/// records up to that image are lost only to the caller that does not keep `progress`' view —
/// use [`run_dataset_with`] to stream records out as they come.
pub fn run_dataset(
    dataset: &BopDataset,
    pipeline: &mut Pipeline,
    run: &DatasetRun,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<Record>, DatasetError> {
    let mut out = Vec::new();
    run_dataset_with(dataset, pipeline, run, |recs, images| {
        out.extend(recs);
        progress(images, out.len());
    })?;
    Ok(out)
}

/// As [`run_dataset`], handing each image's records to `sink` as soon as they exist.
///
/// # Errors
/// As [`run_dataset`].
pub fn run_dataset_with(
    dataset: &BopDataset,
    pipeline: &mut Pipeline,
    run: &DatasetRun,
    mut sink: impl FnMut(Vec<Record>, usize),
) -> Result<(), DatasetError> {
    let infos = dataset.models_info()?;
    let symmetries: BTreeMap<u32, Vec<Symmetry>> = infos
        .iter()
        .map(|(id, info)| {
            let discrete: Vec<Symmetry> = info
                .symmetries_discrete
                .iter()
                .map(Symmetry::from_bop_4x4)
                .collect();
            let continuous: Vec<ContinuousSymmetry> = info
                .symmetries_continuous
                .iter()
                .map(|c| ContinuousSymmetry {
                    axis: c.axis.into(),
                    offset_mm: c.offset.into(),
                })
                .collect();
            (
                *id,
                symmetry_transforms(&discrete, &continuous, CONTINUOUS_SYMMETRY_STEP_RAD),
            )
        })
        .collect();
    let options = ReadOptions {
        depth: false,
        masks: false,
        scenes: None,
    };
    for (n, frame) in dataset.frames(options).enumerate() {
        if run.max_images.is_some_and(|m| n >= m) {
            break;
        }
        let frame = frame?;
        let records = run_frame(&frame, pipeline, run, &symmetries)?;
        sink(records, n + 1);
    }
    Ok(())
}

fn run_frame(
    frame: &BopFrame,
    pipeline: &mut Pipeline,
    run: &DatasetRun,
    symmetries: &BTreeMap<u32, Vec<Symmetry>>,
) -> Result<Vec<Record>, DatasetError> {
    let mut rng = run.noise.map(|n| {
        Pcg64Mcg::seed_from_u64(n.seed ^ (u64::from(frame.scene_id) << 32 | u64::from(frame.im_id)))
    });
    let mut detections = Vec::new();
    let mut gts = Vec::new();
    for gt in &frame.instances {
        let Some(info) = gt.info.as_ref() else {
            continue;
        };
        let [x, y, w, h] = info.bbox_visib;
        if w <= 0 || h <= 0 {
            continue; // Nothing visible: no detector would fire.
        }
        let mut b = [x as f64, y as f64, w as f64, h as f64];
        if let (Some(noise), Some(rng)) = (run.noise.as_ref(), rng.as_mut()) {
            b = jitter(b, noise, rng);
        }
        detections.push(Detection2D {
            class_id: gt.obj_id.to_string(),
            bbox_px: b,
        });
        gts.push(gt);
    }
    let camera = Camera::pinhole(frame.intrinsics);
    let (width, height) = (frame.image.width() as usize, frame.image.height() as usize);
    let results = pipeline
        .process(&Frame {
            image: RgbView {
                width,
                height,
                stride: 3 * width,
                data: frame.image.as_raw(),
            },
            camera: &camera,
            detections: &detections,
        })
        .map_err(|source| DatasetError::Network {
            scene_id: frame.scene_id,
            im_id: frame.im_id,
            source,
        })?;
    let k = frame.intrinsics.to_k();
    Ok(results
        .into_iter()
        .zip(gts)
        .zip(&detections)
        .map(|((r, gt), det)| {
            let (rot, rot_sym, trans) = match &r.pose {
                Some(p) => (
                    Some(rotation_error_deg(&p.rotation, &gt.pose.rotation)),
                    Some(rotation_error_sym_deg(
                        &p.rotation,
                        &gt.pose.rotation,
                        symmetries.get(&gt.obj_id).map_or(&[][..], Vec::as_slice),
                    )),
                    Some(translation_error_mm(
                        &p.translation_mm,
                        &gt.pose.translation_mm,
                    )),
                ),
                None => (None, None, None),
            };
            let reason = match &r.status {
                Status::BadBox(s) | Status::PnpFailed(s) | Status::FeatureFailed(s) => {
                    Some(s.clone())
                }
                _ => None,
            };
            Record {
                scene_id: frame.scene_id,
                im_id: frame.im_id,
                obj_id: gt.obj_id,
                inst: gt.inst,
                // Without detectors the pipeline reports `no_detector`; for the dataset run the
                // pose is what matters, so that counts as scored.
                status: match r.status {
                    Status::Ok | Status::NoDetector => "ok".to_string(),
                    ref s => s.name().to_string(),
                },
                reason,
                visib_fract: gt.info.as_ref().map(|i| i.visib_fract),
                bbox: det.bbox_px,
                k,
                r: r.pose.map(|p| p.rotation_row_major()),
                t: r.pose.map(|p| p.translation_list_mm()),
                r_gt: gt.pose.rotation_row_major(),
                t_gt: gt.pose.translation_list_mm(),
                keypoints: r.keypoints.iter().map(|(p, s)| [p.x, p.y, *s]).collect(),
                rot_err_deg: rot,
                rot_err_sym_deg: rot_sym,
                trans_err_mm: trans,
                fold: None,
                p_fail: BTreeMap::new(),
                timing_us: [
                    ("keypoints_per_crop", r.timings.keypoints_us),
                    ("pnp", r.timings.pnp_us),
                    ("features", r.timings.features_us),
                    ("detector", r.timings.detector_us),
                ]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
            }
        })
        .collect())
}
