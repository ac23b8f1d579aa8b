//! Between ROS messages and the pipeline: images, camera info and 2D detections in; verdicts,
//! 3D detections and re-estimation requests out. The node and the bag replay both call these,
//! so a bag replays exactly as the live node would have answered.
//!
//! Units: boxes and images in pixels (OpenCV convention), poses in metres in messages and in
//! millimetres in the pipeline.

use image::RgbImage;

use crate::camera::{Camera, CameraError, CameraInfoModel};
use crate::frontend::markers::{frame_markers, MarkedObject};
use crate::geometry::Pose;
use crate::keypoints::{ModelCard, ModelExtent};
use crate::mask::LabelImage;
use crate::ros::msgs::geometry_msgs::{
    self, PoseWithCovariance, Transform, TransformStamped, Vector3,
};
use crate::ros::msgs::metapose_msgs::{PoseFailure, PoseFailureArray, ReestimationRequest};
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::std_msgs::Header;
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::{
    BoundingBox2D, BoundingBox3D, Detection2DArray, Detection3D, Detection3DArray,
    ObjectHypothesis, ObjectHypothesisWithPose,
};
use crate::ros::msgs::visualization_msgs::MarkerArray;

/// Why an input message could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    /// An image encoding metapose does not read.
    #[error("unsupported image encoding {encoding:?} (rgb8, bgr8, mono8, rgba8, bgra8)")]
    Encoding {
        /// The message's encoding.
        encoding: String,
    },
    /// Width, height, step and data length disagree.
    #[error("image {width}x{height} with step {step} needs {needed} bytes, has {len}")]
    Size {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes per row.
        step: u32,
        /// Bytes needed.
        needed: u64,
        /// Bytes present.
        len: usize,
    },
    /// A compressed image that does not decode.
    #[error("compressed image ({format:?}) does not decode: {why}")]
    Compressed {
        /// The message's format field.
        format: String,
        /// The decoder's message.
        why: String,
    },
    /// Camera info without a usable camera model.
    #[error("camera_info: {0}")]
    Camera(#[from] CameraError),
}

impl InputError {
    /// A short machine-readable name for counters.
    pub fn name(&self) -> &'static str {
        match self {
            InputError::Encoding { .. } => "bad_encoding",
            InputError::Size { .. } => "bad_image_size",
            InputError::Compressed { .. } => "bad_compressed_image",
            InputError::Camera(_) => "bad_camera_info",
        }
    }
}

/// Width, height, step and used bytes per row of an image with `bytes_per_px` bytes per
/// pixel, checked against its data.
///
/// # Errors
/// [`InputError::Size`] for a zero size, a step shorter than a row, or data shorter than
/// `step × (height − 1) + row`.
fn checked_rows(
    msg: &Image,
    bytes_per_px: usize,
) -> Result<(usize, usize, usize, usize), InputError> {
    let (w, h, step) = (msg.width as usize, msg.height as usize, msg.step as usize);
    let row = w * bytes_per_px;
    let needed = if h == 0 {
        0
    } else {
        (h - 1) as u64 * step as u64 + row as u64
    };
    if w == 0 || h == 0 || step < row || (msg.data.len() as u64) < needed {
        return Err(InputError::Size {
            width: msg.width,
            height: msg.height,
            step: msg.step,
            needed: needed.max(row as u64 * h as u64),
            len: msg.data.len(),
        });
    }
    Ok((w, h, step, row))
}

/// An external segmenter's instance label image (`mono8`/`8UC1` or `mono16`/`16UC1`, either
/// endianness as `is_bigendian` says): pixel value `v > 0` = detection `v − 1` of the detection
/// array with the same stamp.
///
/// # Errors
/// [`InputError::Encoding`] or [`InputError::Size`].
pub fn labels_from_image(msg: &Image) -> Result<LabelImage, InputError> {
    let bytes: usize = match msg.encoding.as_str() {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        _ => {
            return Err(InputError::Encoding {
                encoding: msg.encoding.clone(),
            })
        }
    };
    let (w, h, step, row) = checked_rows(msg, bytes)?;
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let src = &msg.data[y * step..y * step + row];
        match bytes {
            1 => data.extend(src.iter().map(|&b| u16::from(b))),
            _ => data.extend(src.chunks_exact(2).map(|b| {
                if msg.is_bigendian != 0 {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                }
            })),
        }
    }
    Ok(LabelImage {
        width: w,
        height: h,
        data,
    })
}

/// An image message as 8-bit RGB (rgb8, bgr8, mono8, rgba8, bgra8; rows may be padded).
///
/// # Errors
/// [`InputError::Encoding`] or [`InputError::Size`].
pub fn image_to_rgb(msg: &Image) -> Result<RgbImage, InputError> {
    let channels: usize = match msg.encoding.as_str() {
        "rgb8" | "bgr8" => 3,
        "mono8" | "8UC1" => 1,
        "rgba8" | "bgra8" => 4,
        _ => {
            return Err(InputError::Encoding {
                encoding: msg.encoding.clone(),
            })
        }
    };
    let (w, h, step, row) = checked_rows(msg, channels)?;
    let swap = msg.encoding.starts_with("bgr");
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let src = &msg.data[y * step..y * step + row];
        for px in src.chunks_exact(channels) {
            match (channels, swap) {
                (1, _) => out.extend([px[0]; 3]),
                (_, false) => out.extend(&px[..3]),
                (_, true) => out.extend([px[2], px[1], px[0]]),
            }
        }
    }
    Ok(RgbImage::from_raw(w as u32, h as u32, out).expect("buffer sized above"))
}

/// A compressed image (JPEG or PNG, told by its bytes) as 8-bit RGB.
///
/// # Errors
/// [`InputError::Compressed`] when it does not decode.
pub fn compressed_to_rgb(msg: &CompressedImage) -> Result<RgbImage, InputError> {
    image::load_from_memory(&msg.data)
        .map(image::DynamicImage::into_rgb8)
        .map_err(|e| InputError::Compressed {
            format: msg.format.clone(),
            why: e.to_string(),
        })
}

/// How camera inputs are read (node parameters `input_is_rectified`, `frame_id`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InputSettings {
    /// The images are rectified: the camera is P's left 3×3 with no distortion (as DOPE
    /// reads it), not K and D.
    pub rectified: bool,
    /// Frame id for inputs whose header has none ("" = keep the empty one).
    pub frame_id: String,
}

/// The camera model of a CameraInfo: K and plumb_bob distortion, or with `rectified` P's
/// intrinsics and none.
///
/// # Errors
/// [`InputError::Camera`] for a singular K (or P) or an unsupported distortion model.
pub fn camera_from_info(msg: &CameraInfo, rectified: bool) -> Result<Camera, InputError> {
    let p = &msg.p;
    let (k, distortion_model, d) = if rectified {
        let k = [p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]];
        (k, String::new(), Vec::new())
    } else {
        (msg.k, msg.distortion_model.clone(), msg.d.clone())
    };
    Ok(Camera::from_camera_info(&CameraInfoModel {
        width: msg.width,
        height: msg.height,
        distortion_model,
        d,
        k,
    })?)
}

/// One detection as the pipeline takes it, with the input's id.
#[derive(Debug, Clone, PartialEq)]
pub struct InputDetection {
    /// `Detection2D.id`.
    pub id: String,
    /// Class (the best-scoring hypothesis; "" when there is none) and box.
    pub detection: crate::pipeline::Detection2D,
}

/// The detections of a Detection2DArray, in input order. The class is the hypothesis with the
/// highest score; a detection without hypotheses keeps an empty class (scored as unknown).
pub fn detections_from_msg(msg: &Detection2DArray) -> Vec<InputDetection> {
    msg.detections
        .iter()
        .map(|d| {
            let class = d
                .results
                .iter()
                .max_by(|a, b| a.hypothesis.score.total_cmp(&b.hypothesis.score))
                .map(|r| r.hypothesis.class_id.clone())
                .unwrap_or_default();
            InputDetection {
                id: d.id.clone(),
                detection: crate::pipeline::Detection2D {
                    class_id: class,
                    bbox_px: d.bbox.to_xywh(),
                },
            }
        })
        .collect()
}

/// What the node publishes for one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameOutputs {
    /// `~/pose_failures`: every detection, in input order.
    pub failures: PoseFailureArray,
    /// `~/detections_3d`: every detection, score = 1 − failure probability (0 when unscored).
    pub detections_3d: Detection3DArray,
    /// `~/accepted`: only the objects whose verdict is ACCEPTED (the grasp planner's feed).
    pub accepted: Detection3DArray,
    /// `~/reestimate`: one request per rejected or unscored object.
    pub reestimate: Vec<ReestimationRequest>,
    /// `/tf`: one frame per accepted object (empty without `OutputSettings::tf_prefix`).
    pub tf: TFMessage,
    /// `~/markers`: DELETEALL, then a box and a label per posed object (empty without
    /// `OutputSettings::markers`).
    pub markers: MarkerArray,
}

/// Which objects pass the gate to `~/accepted` (the grasp planner's feed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GatePolicy {
    /// Only objects whose detector accepted the pose.
    #[default]
    AcceptedOnly,
    /// Also objects with a pose but no detector for their class (status `no_detector`),
    /// for objects the detectors were not trained on; every other unscored object stays out.
    AllowNoDetector,
}

impl std::str::FromStr for GatePolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "accepted_only" => Ok(GatePolicy::AcceptedOnly),
            "allow_no_detector" => Ok(GatePolicy::AllowNoDetector),
            _ => Err(format!(
                "gate policy {s:?}: expected accepted_only or allow_no_detector"
            )),
        }
    }
}

/// How results become output messages.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputSettings {
    /// τ of the detectors, degrees (copied into every PoseFailure).
    pub tau_deg: f64,
    /// Who reaches `~/accepted`.
    pub gate: GatePolicy,
    /// Each object that reaches `~/accepted` also becomes a TF frame
    /// `<prefix><object>_<detection index>` under the image's frame (`publish_tf`,
    /// `tf_prefix`); `None`: no TF.
    pub tf_prefix: Option<String>,
    /// Build `~/markers` (`publish_markers`).
    pub markers: bool,
}

/// The model's bounding box `extent` at `pose` (model → camera), camera frame, m.
pub fn object_box(pose: &Pose, extent: &ModelExtent) -> BoundingBox3D {
    let centre_mm = pose.rotation * extent.centre() + pose.translation_mm;
    BoundingBox3D {
        center: geometry_msgs::Pose::from_pose_mm(&Pose::new(pose.rotation, centre_mm)),
        size: Vector3 {
            x: extent.size[0] / 1000.0,
            y: extent.size[1] / 1000.0,
            z: extent.size[2] / 1000.0,
        },
    }
}

/// Builds the output messages of one frame from the pipeline's results (same order as
/// `inputs`). `card` names the objects and gives their extents (each Detection3D's box: the
/// model's bounding box at the estimated pose, zero-sized when the card has no extent);
/// `latency_ms` is image-in to out.
pub fn frame_outputs(
    header: &Header,
    inputs: &[InputDetection],
    results: &[crate::pipeline::ObjectResult],
    card: &ModelCard,
    settings: &OutputSettings,
    latency_ms: f64,
) -> FrameOutputs {
    use crate::pipeline::Status;
    let tau_deg = settings.tau_deg;
    let mut out = FrameOutputs {
        failures: PoseFailureArray {
            header: header.clone(),
            objects: Vec::with_capacity(results.len()),
            latency_ms,
        },
        detections_3d: Detection3DArray {
            header: header.clone(),
            detections: Vec::with_capacity(results.len()),
        },
        accepted: Detection3DArray {
            header: header.clone(),
            detections: Vec::new(),
        },
        reestimate: Vec::new(),
        tf: TFMessage::default(),
        markers: MarkerArray::default(),
    };
    let mut marked = Vec::with_capacity(if settings.markers { results.len() } else { 0 });
    for (index, (input, r)) in inputs.iter().zip(results).enumerate() {
        let verdict = match (&r.status, r.failed) {
            (Status::Ok, Some(false)) => PoseFailure::ACCEPTED,
            (Status::Ok, Some(true)) => PoseFailure::REJECTED,
            _ => PoseFailure::UNSCORED,
        };
        let object = r.obj_id.and_then(|id| card.object_by_id(id));
        let name = object.map(|o| o.name.clone()).unwrap_or_default();
        let pose = r
            .pose
            .as_ref()
            .map(geometry_msgs::Pose::from_pose_mm)
            .unwrap_or_default();
        let extent = object.and_then(|o| o.extent_mm);
        let bbox = BoundingBox2D::from_xywh(input.detection.bbox_px);
        let reason = r.status.reason().unwrap_or_default();
        let p = r.p_fail.unwrap_or(f64::NAN);
        let consensus = r
            .temporal
            .as_ref()
            .and_then(|t| t.consensus_camera.as_ref())
            .map(geometry_msgs::Pose::from_pose_mm);
        let single = r.temporal.as_ref().and_then(|t| t.single_p_fail);
        out.failures.objects.push(PoseFailure {
            id: input.id.clone(),
            class_id: name.clone(),
            object_id: r.obj_id.unwrap_or(0),
            bbox,
            pose_valid: r.pose.is_some(),
            pose,
            failure_probability: p,
            threshold: r.threshold.unwrap_or(f64::NAN),
            tau_deg,
            verdict,
            status: r.status.name().to_string(),
            reason,
            keypoints_used: r.keypoints_used as u32,
            inliers: r.inliers.len() as u32,
            translation_failure_probability: r.translation.map_or(f64::NAN, |t| t.p_fail),
            translation_threshold: r.translation.map_or(f64::NAN, |t| t.threshold),
            repaired: r.repair.is_some(),
            original_pose: r.repair.as_ref().map_or(pose, |x| {
                geometry_msgs::Pose::from_pose_mm(&x.original_pose)
            }),
            original_failure_probability: r.repair.as_ref().map_or(p, |x| x.original_p_fail),
            track_id: r
                .temporal
                .as_ref()
                .map_or(0, |t| t.features.track_id as u32),
            consensus_valid: consensus.is_some(),
            consensus_pose: consensus.unwrap_or_default(),
            consensus_rotation_deg: r
                .temporal
                .as_ref()
                .map_or(f64::NAN, |t| t.features.consensus_deg),
            consensus_translation_m: r
                .temporal
                .as_ref()
                .map_or(f64::NAN, |t| t.features.consensus_mm * 1e-3),
            track_agreement: r.temporal.as_ref().map_or(0.0, |t| t.features.agreement),
            temporal_detector: single.is_some(),
            single_frame_failure_probability: single.unwrap_or(p),
            held_by_stability_gate: r.temporal.as_ref().is_some_and(|t| t.held),
        });
        let det3 = Detection3D {
            header: header.clone(),
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis {
                    class_id: name.clone(),
                    score: if verdict == PoseFailure::UNSCORED {
                        0.0
                    } else {
                        1.0 - p
                    },
                },
                pose: PoseWithCovariance {
                    pose,
                    ..Default::default()
                },
            }],
            bbox: match (r.pose.as_ref(), extent) {
                (Some(p), Some(e)) => object_box(p, &e),
                _ => BoundingBox3D {
                    center: pose,
                    ..Default::default()
                },
            },
            id: input.id.clone(),
        };
        if settings.markers {
            marked.push((
                verdict,
                p,
                r.status.name(),
                r.pose.is_some().then_some(det3.bbox),
            ));
        }
        let passes = verdict == PoseFailure::ACCEPTED
            || (settings.gate == GatePolicy::AllowNoDetector
                && r.status == Status::NoDetector
                && r.pose.is_some());
        if passes {
            if let Some(prefix) = &settings.tf_prefix {
                out.tf.transforms.push(TransformStamped {
                    header: header.clone(),
                    child_frame_id: format!("{prefix}{name}_{index}"),
                    transform: Transform::from(&pose),
                });
            }
            out.accepted.detections.push(det3.clone());
        } else {
            out.reestimate.push(ReestimationRequest {
                header: header.clone(),
                id: input.id.clone(),
                class_id: name,
                object_id: r.obj_id.unwrap_or(0),
                bbox,
                pose_valid: r.pose.is_some(),
                rejected_pose: pose,
                failure_probability: p,
                reason: match (verdict, r.p_fail.zip(r.threshold)) {
                    (PoseFailure::REJECTED, _) if r.temporal.as_ref().is_some_and(|t| t.held) => {
                        "unstable_track".into()
                    }
                    (PoseFailure::REJECTED, Some((p, t))) if p < t => {
                        "predicted_translation_failure".into()
                    }
                    (PoseFailure::REJECTED, _) => "predicted_failure".into(),
                    _ => r.status.name().to_string(),
                },
            });
        }
        out.detections_3d.detections.push(det3);
    }
    if settings.markers {
        let objects: Vec<MarkedObject<'_>> = marked
            .iter()
            .zip(&out.failures.objects)
            .map(|((verdict, p_fail, status, bbox), f)| MarkedObject {
                name: &f.class_id,
                verdict: *verdict,
                p_fail: *p_fail,
                status,
                bbox: bbox.as_ref(),
            })
            .collect();
        out.markers = frame_markers(header, &objects);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            encoding: encoding.into(),
            width: w,
            height: h,
            step,
            data,
            ..Default::default()
        }
    }

    #[test]
    fn a_rectified_input_reads_p_and_no_distortion() {
        let info = CameraInfo {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            d: vec![-0.25, 0.08, 0.001, -0.0005, 0.0],
            k: [600.0, 0.0, 320.0, 0.0, 601.0, 240.0, 0.0, 0.0, 1.0],
            p: [
                590.0, 0.0, 318.0, 0.0, 0.0, 592.0, 236.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            ..Default::default()
        };
        let raw = camera_from_info(&info, false).unwrap();
        assert_eq!((raw.intrinsics.fx, raw.intrinsics.cy), (600.0, 240.0));
        assert_ne!(raw.distortion, crate::camera::PlumbBob::default());
        let rect = camera_from_info(&info, true).unwrap();
        let i = rect.intrinsics;
        assert_eq!((i.fx, i.fy, i.cx, i.cy), (590.0, 592.0, 318.0, 236.0));
        assert_eq!(rect.distortion, crate::camera::PlumbBob::default());
        // An empty P (a driver that fills only K) cannot be read as rectified.
        let empty = CameraInfo {
            p: [0.0; 12],
            ..info
        };
        assert!(camera_from_info(&empty, true).is_err());
    }

    #[test]
    fn label_images_decode_in_both_depths_and_byte_orders() {
        // 2x2 mono16 little endian with 2 bytes of row padding: labels 1, 258 / 0, 3.
        let le = img("mono16", 2, 2, 6, vec![1, 0, 2, 1, 0, 0, 0, 0, 3, 0, 0, 0]);
        assert_eq!(labels_from_image(&le).unwrap().data, [1, 258, 0, 3]);
        let mut be = img("16UC1", 1, 2, 2, vec![1, 2, 0, 3]);
        be.is_bigendian = 1;
        assert_eq!(labels_from_image(&be).unwrap().data, [258, 3]);
        let m8 = img("mono8", 3, 1, 3, vec![0, 7, 255]);
        let l = labels_from_image(&m8).unwrap();
        assert_eq!((l.width, l.height, l.data), (3, 1, vec![0, 7, 255]));
        assert!(matches!(
            labels_from_image(&img("rgb8", 1, 1, 3, vec![0; 3])),
            Err(InputError::Encoding { .. })
        ));
        assert!(matches!(
            labels_from_image(&img("mono16", 2, 2, 4, vec![0; 6])),
            Err(InputError::Size { .. })
        ));
    }

    #[test]
    fn encodings_map_to_rgb_with_padded_rows() {
        // 2x2 bgr8 with 2 bytes of row padding.
        let bgr = img(
            "bgr8",
            2,
            2,
            8,
            vec![1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0],
        );
        assert_eq!(
            image_to_rgb(&bgr).unwrap().as_raw(),
            &[3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]
        );
        let mono = img("mono8", 2, 1, 2, vec![5, 9]);
        assert_eq!(image_to_rgb(&mono).unwrap().as_raw(), &[5, 5, 5, 9, 9, 9]);
        let rgba = img("rgba8", 1, 1, 4, vec![1, 2, 3, 255]);
        assert_eq!(image_to_rgb(&rgba).unwrap().as_raw(), &[1, 2, 3]);
    }

    #[test]
    fn bad_images_are_errors_not_panics() {
        assert!(matches!(
            image_to_rgb(&img("yuv422", 2, 2, 4, vec![0; 8])),
            Err(InputError::Encoding { .. })
        ));
        assert!(matches!(
            image_to_rgb(&img("rgb8", 2, 2, 6, vec![0; 11])),
            Err(InputError::Size { .. })
        ));
        assert!(matches!(
            image_to_rgb(&img("rgb8", 2, 2, 5, vec![0; 12])),
            Err(InputError::Size { .. })
        ));
        assert!(matches!(
            image_to_rgb(&img("rgb8", 0, 0, 0, vec![])),
            Err(InputError::Size { .. })
        ));
        let junk = CompressedImage {
            format: "jpeg".into(),
            data: vec![0xff, 0xd8, 1, 2],
            ..Default::default()
        };
        assert!(matches!(
            compressed_to_rgb(&junk),
            Err(InputError::Compressed { .. })
        ));
    }

    #[test]
    fn boxes_round_trip_through_centre_and_size() {
        let b = [10.5, 20.0, 30.0, 41.0];
        assert_eq!(BoundingBox2D::from_xywh(b).to_xywh(), b);
    }

    #[test]
    fn detection_box_is_the_model_box_at_the_pose() {
        // A 90° turn about z (model x → camera y), model origin 1 m ahead; the model box spans
        // x 0..40, y −10..10, z −5..25 mm, so its centre (20, 0, 10) mm lands at (0, 20, 1010).
        let rotation = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let pose = Pose::new(rotation, nalgebra::Vector3::new(0.0, 0.0, 1000.0));
        let extent = ModelExtent {
            min: [0.0, -10.0, -5.0],
            size: [40.0, 20.0, 30.0],
        };
        let b = object_box(&pose, &extent);
        let c = &b.center.position;
        assert!((c.x - 0.0).abs() < 1e-12 && (c.y - 0.020).abs() < 1e-12);
        assert!((c.z - 1.010).abs() < 1e-12);
        let (w, z) = (b.center.orientation.w, b.center.orientation.z);
        let half = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (w - half).abs() < 1e-12 && (z - half).abs() < 1e-12,
            "{w} {z}"
        );
        assert_eq!((b.size.x, b.size.y, b.size.z), (0.040, 0.020, 0.030));
    }
}
