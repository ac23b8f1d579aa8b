//! From matched ROS inputs to published outputs, the steps the live node and the bag replay
//! share: a [`SyncEvent`] becomes a [`FrameWork`] (a frame to score, or detections that cannot
//! be scored and why), the pipeline runs it into a [`RanFrame`], and [`OverlayJob`] draws the
//! overlay image. Whatever transport feeds it (DDS or a bag), a frame is treated identically.

use std::collections::BTreeMap;

use image::RgbImage;
use nalgebra::Point2;

use super::convert::{
    camera_from_info, detections_from_msg, FrameOutputs, InputDetection, InputSettings,
};
use crate::camera::Camera;
use crate::geometry::Pose;
use crate::keypoints::{ModelCard, NetworkError, RgbView};
use crate::mask::LabelImage;
use crate::overlay::{self, OverlayObject};
use crate::pipeline::{Frame, InputReason, ObjectResult, Pipeline, Status};
use crate::ros::msgs::metapose_msgs::PoseFailure;
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage};
use crate::ros::msgs::std_msgs::Header;
use crate::ros::msgs::vision_msgs::Detection2DArray;
use crate::sync::{DropReason, FrameSync, SyncEvent};

/// A decoded image (or why it could not be decoded) with its header.
pub type ImageIn = (Header, Result<RgbImage, String>);
/// A detection array with its header and, when an external segmenter runs, its instance
/// labels (`mask::LabelImage`: label `i + 1` = detection `i`).
pub type DetectionsIn = (Header, Detection2DArray, Option<LabelImage>);
/// The stamp matcher over ROS inputs.
pub type InputSync = FrameSync<ImageIn, CameraInfo, DetectionsIn>;
/// A matcher event over ROS inputs.
pub type InputEvent = SyncEvent<ImageIn, CameraInfo, DetectionsIn>;

/// Detections released by a [`crate::sync::MaskPairing`], with or without their segmenter
/// labels, into the matcher (node and replay alike); `missing` is called for each array that
/// goes on without labels.
pub fn push_paired(
    sync: &mut InputSync,
    ready: Vec<(u64, Detection2DArray, Option<LabelImage>)>,
    mut missing: impl FnMut(),
) -> Vec<InputEvent> {
    let mut events = Vec::new();
    for (stamp, d, labels) in ready {
        if labels.is_none() {
            missing();
        }
        events.extend(sync.push_detections(stamp, (d.header.clone(), d, labels)));
    }
    events
}

/// What one matcher event asks for.
#[derive(Debug)]
pub enum FrameWork {
    /// A complete frame to run through the pipeline.
    Scorable {
        /// The image's header (outputs copy it).
        header: Header,
        /// The image, 8-bit RGB.
        image: RgbImage,
        /// Intrinsics of the frame.
        camera: Camera,
        /// The detections, input order.
        detections: Vec<InputDetection>,
        /// The segmenter's labels for the detections, when given.
        labels: Option<LabelImage>,
    },
    /// Detections that cannot be scored (no image, bad image, no or bad camera info, dropped).
    Unscorable {
        /// The header of the image, or of the detections when there is no image.
        header: Header,
        /// The detections, input order.
        detections: Vec<InputDetection>,
        /// Why (a [`Status::BadInput`]).
        status: Status,
    },
}

impl FrameWork {
    /// The work a matcher event asks for, its camera read and an empty frame id filled in as
    /// `input` says; `Err(reason)` for an image that found no detections (nothing to report,
    /// only to count).
    pub fn from_event(ev: InputEvent, input: &InputSettings) -> Result<Self, DropReason> {
        let mut work = Self::from_matched(ev, input.rectified)?;
        let header = match &mut work {
            FrameWork::Scorable { header, .. } | FrameWork::Unscorable { header, .. } => header,
        };
        if header.frame_id.is_empty() {
            header.frame_id.clone_from(&input.frame_id);
        }
        Ok(work)
    }

    fn from_matched(ev: InputEvent, rectified: bool) -> Result<Self, DropReason> {
        match ev {
            SyncEvent::Frame {
                image: (header, rgb),
                info,
                detections: (_, dets, labels),
                ..
            } => {
                let detections = detections_from_msg(&dets);
                Ok(match (rgb, camera_from_info(&info, rectified)) {
                    (Ok(image), Ok(camera)) => FrameWork::Scorable {
                        header,
                        image,
                        camera,
                        detections,
                        labels,
                    },
                    (Err(why), _) => {
                        tracing::warn!(%why, "image could not be used");
                        FrameWork::Unscorable {
                            header,
                            detections,
                            status: Status::bad_input(InputReason::BadImage, why.to_string()),
                        }
                    }
                    (_, Err(e)) => {
                        tracing::warn!(error = %e, "camera_info could not be used");
                        FrameWork::Unscorable {
                            header,
                            detections,
                            status: Status::bad_input(InputReason::BadCameraInfo, e.to_string()),
                        }
                    }
                })
            }
            SyncEvent::NoCameraInfo {
                detections: (header, dets, _),
                ..
            } => Ok(FrameWork::Unscorable {
                header,
                detections: detections_from_msg(&dets),
                status: Status::bad_input(
                    InputReason::NoCameraInfo,
                    "no camera info near this stamp",
                ),
            }),
            SyncEvent::Dropped {
                detections: Some((header, dets, _)),
                reason,
                ..
            } => Ok(FrameWork::unscorable(
                header,
                &dets,
                Status::bad_input(
                    InputReason::Dropped(reason),
                    "no image matched these detections",
                ),
            )),
            SyncEvent::Dropped {
                detections: None,
                reason,
                ..
            } => Err(reason),
        }
    }

    /// Detections reported unscored with `status` (a [`Status::BadInput`]).
    pub fn unscorable(header: Header, dets: &Detection2DArray, status: Status) -> Self {
        FrameWork::Unscorable {
            header,
            detections: detections_from_msg(dets),
            status,
        }
    }

    /// The header outputs will copy.
    pub fn header(&self) -> &Header {
        match self {
            FrameWork::Scorable { header, .. } | FrameWork::Unscorable { header, .. } => header,
        }
    }

    /// The same detections, unscored with `status` (a [`Status::BadInput`]): a frame dropped
    /// or failed after matching. Work already unscorable keeps its own status.
    pub fn into_unscorable(self, status: Status) -> Self {
        match self {
            FrameWork::Scorable {
                header, detections, ..
            } => FrameWork::Unscorable {
                header,
                detections,
                status,
            },
            unscorable => unscorable,
        }
    }

    /// Runs the pipeline (scorable work) or fills in unscored results (the rest).
    ///
    /// # Errors
    /// [`FrameFailure`] when the network fails on the whole frame; it hands the frame's header
    /// and detections back so that they can still be reported.
    pub fn run(self, pipeline: &mut Pipeline) -> Result<RanFrame, FrameFailure> {
        match self {
            FrameWork::Unscorable {
                header,
                detections,
                status,
            } => {
                let card = pipeline.network().card();
                let results = detections
                    .iter()
                    .enumerate()
                    .map(|(i, d)| ObjectResult::empty(i, &d.detection, card, status.clone()))
                    .collect();
                Ok(RanFrame {
                    header,
                    detections,
                    results,
                    scene: None,
                })
            }
            FrameWork::Scorable {
                header,
                image,
                camera,
                detections,
                labels,
            } => {
                let boxes: Vec<_> = detections.iter().map(|d| d.detection.clone()).collect();
                let (w, h) = (image.width() as usize, image.height() as usize);
                let results = pipeline.process(&Frame {
                    image: RgbView {
                        width: w,
                        height: h,
                        stride: 3 * w,
                        data: image.as_raw(),
                    },
                    camera: &camera,
                    detections: &boxes,
                    labels: labels.as_ref(),
                });
                let results = match results {
                    Ok(r) => r,
                    Err(source) => {
                        return Err(FrameFailure {
                            source,
                            header,
                            detections,
                        })
                    }
                };
                Ok(RanFrame {
                    header,
                    detections,
                    results,
                    scene: Some((image, camera)),
                })
            }
        }
    }
}

/// The network failed on a whole frame; the frame's inputs come back with the error.
#[derive(Debug, thiserror::Error)]
#[error("{source}")]
pub struct FrameFailure {
    /// The network's error.
    pub source: NetworkError,
    /// The frame's header.
    pub header: Header,
    /// Its detections, input order.
    pub detections: Vec<InputDetection>,
}

impl FrameFailure {
    /// The frame's detections as unscored work (reason `network_failed`).
    pub fn into_unscorable(self) -> FrameWork {
        FrameWork::Unscorable {
            header: self.header,
            detections: self.detections,
            status: Status::bad_input(InputReason::NetworkFailed, self.source.to_string()),
        }
    }
}

/// A frame after the pipeline: one result per detection, input order.
#[derive(Debug)]
pub struct RanFrame {
    /// The image's header.
    pub header: Header,
    /// The detections.
    pub detections: Vec<InputDetection>,
    /// One result per detection.
    pub results: Vec<ObjectResult>,
    /// Image and camera, when the frame was scorable.
    pub scene: Option<(RgbImage, Camera)>,
}

impl RanFrame {
    /// Time inside the keypoint network for this frame, µs.
    pub fn network_us(&self) -> f64 {
        self.results.iter().map(|r| r.timings.keypoints_us).sum()
    }
}

/// Everything needed to draw one frame's overlay, detached from the pipeline so that another
/// thread can draw and encode it.
#[derive(Debug)]
pub struct OverlayJob {
    header: Header,
    image: RgbImage,
    camera: Camera,
    items: Vec<OverlayItem>,
}

#[derive(Debug)]
struct OverlayItem {
    bbox_px: [f64; 4],
    colour: image::Rgb<u8>,
    keypoints: Vec<(Point2<f64>, f64)>,
    pose: Option<Pose>,
    axis_mm: f64,
}

/// Length of the drawn pose axes per object id, mm (0.6 × the farthest keypoint's radius).
pub fn axis_lengths_mm(card: &ModelCard) -> BTreeMap<u32, f64> {
    card.objects
        .iter()
        .map(|o| {
            let r = o.keypoints().iter().map(|k| k.norm()).fold(0.0, f64::max);
            (o.id, 0.6 * r)
        })
        .collect()
}

impl OverlayJob {
    /// The overlay of a scored frame (`None` for unscorable work); takes the frame's image.
    pub fn new(
        frame: &mut RanFrame,
        outputs: &FrameOutputs,
        axis_mm: &BTreeMap<u32, f64>,
    ) -> Option<Self> {
        let (image, camera) = frame.scene.take()?;
        let items = frame
            .results
            .iter()
            .zip(&outputs.failures.objects)
            .map(|(r, f)| OverlayItem {
                bbox_px: f.bbox.to_xywh(),
                colour: match f.verdict {
                    PoseFailure::ACCEPTED => overlay::ACCEPTED,
                    PoseFailure::REJECTED => overlay::REJECTED,
                    _ => overlay::UNSCORED,
                },
                keypoints: r.keypoints.clone(),
                pose: r.pose,
                axis_mm: r
                    .obj_id
                    .and_then(|id| axis_mm.get(&id).copied())
                    .unwrap_or(50.0),
            })
            .collect();
        Some(Self {
            header: frame.header.clone(),
            image,
            camera,
            items,
        })
    }

    /// Draws the overlay and encodes it as a JPEG (quality 85) CompressedImage with the
    /// frame's header; `None` (logged) when encoding fails.
    pub fn encode(mut self) -> Option<CompressedImage> {
        let objects: Vec<OverlayObject<'_>> = self
            .items
            .iter()
            .map(|o| OverlayObject {
                bbox_px: o.bbox_px,
                colour: o.colour,
                keypoints: &o.keypoints,
                min_confidence: 0.3,
                pose: o.pose.as_ref(),
                axis_mm: o.axis_mm,
            })
            .collect();
        overlay::draw(&mut self.image, &self.camera, &objects);
        let encoded = overlay::encode_jpeg(&self.image);
        match encoded {
            Ok(data) => Some(CompressedImage {
                header: self.header,
                format: "jpeg".into(),
                data,
            }),
            Err(e) => {
                tracing::warn!(error = %e, "overlay not encoded");
                None
            }
        }
    }
}
