//! Runs the pipeline over a BOP dataset and records every detection against the ground truth:
//! the offline front end of the one pipeline (DESIGN.md), streaming one image at a time.
//!
//! Detections come from the ground truth as a 2D detector would give them: one per instance
//! with a visible box (`bbox_visib` of `scene_gt_info.json`), optionally with seeded box noise.

use std::collections::BTreeMap;

use crate::bop::boxes::simulated_boxes;
pub use crate::bop::boxes::BoxNoise;
use crate::bop::{BopDataset, BopError, BopFrame, ModelInfo, ReadOptions};
use crate::camera::Camera;
use crate::eval::records::Record;
use crate::geometry::Pose;
use crate::geometry::{
    rotation_error_deg, rotation_error_sym_deg, symmetry_transforms, translation_error_mm,
    ContinuousSymmetry, Symmetry, CONTINUOUS_SYMMETRY_STEP_RAD,
};
use crate::keypoints::RgbView;
use crate::pipeline::{Detection2D, Frame, ObjectResult, Pipeline, Status};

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
    let symmetries = Symmetries::from_models_info(&dataset.models_info()?);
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

/// Each object's symmetry transforms (BOP `models_info.json`), for the symmetry-aware error.
#[derive(Debug, Clone, Default)]
pub struct Symmetries(BTreeMap<u32, Vec<Symmetry>>);

impl Symmetries {
    /// From BOP model infos (discrete symmetries, continuous ones sampled).
    pub fn from_models_info(infos: &BTreeMap<u32, ModelInfo>) -> Self {
        Self(
            infos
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
                .collect(),
        )
    }

    /// The transforms of one object (empty when it has none or is unknown).
    pub fn of(&self, obj_id: u32) -> &[Symmetry] {
        self.0.get(&obj_id).map_or(&[][..], Vec::as_slice)
    }
}

/// The ground truth a record is scored against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InstanceTruth {
    /// BOP object id.
    pub obj_id: u32,
    /// Index of the instance in the image's `scene_gt` list.
    pub inst: usize,
    /// Ground-truth pose, model → camera, mm.
    pub pose: Pose,
    /// Visible fraction, when known.
    pub visib_fract: Option<f64>,
}

/// Where a detection was seen: image ids, camera matrix and the box given to the pipeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sighting {
    /// BOP scene id.
    pub scene_id: u32,
    /// BOP image id.
    pub im_id: u32,
    /// Camera matrix, row-major.
    pub k: [f64; 9],
    /// Box `[x, y, w, h]`, px.
    pub bbox: [f64; 4],
}

/// The record of one pipeline result against its ground truth: errors, status, keypoints,
/// timings. The dataset evaluation and the bag replay both build records here.
pub fn record_for(
    at: &Sighting,
    r: &ObjectResult,
    gt: &InstanceTruth,
    symmetries: &Symmetries,
) -> Record {
    let (rot, rot_sym, trans) = match &r.pose {
        Some(p) => (
            Some(rotation_error_deg(&p.rotation, &gt.pose.rotation)),
            Some(rotation_error_sym_deg(
                &p.rotation,
                &gt.pose.rotation,
                symmetries.of(gt.obj_id),
            )),
            Some(translation_error_mm(
                &p.translation_mm,
                &gt.pose.translation_mm,
            )),
        ),
        None => (None, None, None),
    };
    let reason = r.status.reason();
    Record {
        bag: None,
        stamp_ns: None,
        scene_id: at.scene_id,
        im_id: at.im_id,
        obj_id: gt.obj_id,
        inst: gt.inst,
        // Without detectors the pipeline reports `no_detector`; for evaluation the pose is what
        // matters (the protocol trains its own detectors), so that counts as scored.
        status: match r.status {
            Status::Ok | Status::NoDetector => "ok".to_string(),
            ref s => s.name().to_string(),
        },
        reason,
        visib_fract: gt.visib_fract,
        bbox: at.bbox,
        k: at.k,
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
        conformal: None,
        render: r.render.clone(),
        temporal: r.temporal.as_ref().map(|t| t.features),
        consensus_err_deg: r.temporal.as_ref().and_then(|t| {
            let c = t.consensus_camera?;
            Some(crate::geometry::rotation_error_deg(
                &c.rotation,
                &gt.pose.rotation,
            ))
        }),
        timing_us: [
            ("keypoints_per_crop", r.timings.keypoints_us),
            ("pnp", r.timings.pnp_us),
            ("features", r.timings.features_us),
            ("detector", r.timings.detector_us),
        ]
        .into_iter()
        .chain(r.render.as_ref().map_or(Vec::new(), |_| {
            vec![
                ("render", r.timings.render_us),
                ("render_keypoints", r.timings.render_keypoints_us),
                ("mask", r.timings.mask_us),
            ]
        }))
        .map(|(k, v)| (k.to_string(), v))
        .collect(),
    }
}

fn run_frame(
    frame: &BopFrame,
    pipeline: &mut Pipeline,
    run: &DatasetRun,
    symmetries: &Symmetries,
) -> Result<Vec<Record>, DatasetError> {
    let (owners, detections): (Vec<usize>, Vec<Detection2D>) =
        simulated_boxes(frame, run.noise.as_ref())
            .into_iter()
            .map(|b| {
                (
                    b.instance,
                    Detection2D {
                        class_id: b.obj_id.to_string(),
                        bbox_px: b.bbox_px,
                    },
                )
            })
            .unzip();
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
            labels: None,
        })
        .map_err(|source| DatasetError::Network {
            scene_id: frame.scene_id,
            im_id: frame.im_id,
            source,
        })?;
    let k = frame.intrinsics.to_k();
    Ok(results
        .iter()
        .zip(&owners)
        .zip(&detections)
        .map(|((r, &i), det)| {
            let gt = &frame.instances[i];
            record_for(
                &Sighting {
                    scene_id: frame.scene_id,
                    im_id: frame.im_id,
                    k,
                    bbox: det.bbox_px,
                },
                r,
                &InstanceTruth {
                    obj_id: gt.obj_id,
                    inst: gt.inst,
                    pose: gt.pose,
                    visib_fract: gt.info.as_ref().map(|i| i.visib_fract),
                },
                symmetries,
            )
        })
        .collect())
}
