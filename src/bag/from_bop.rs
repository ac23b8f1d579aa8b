//! A BOP dataset as a ROS 2 bag: per image a `sensor_msgs/Image` (rgb8) or
//! `CompressedImage` (JPEG), its `CameraInfo`, the boxes of the simulated 2D detector as a
//! `vision_msgs/Detection2DArray`, and the ground truth as `metapose_msgs/GroundTruthArray`,
//! all with the same stamp, so that the bag alone is enough to replay and evaluate. Images with
//! a camera pose (`cam_R_w2c`, `cam_t_w2c`) also put the camera in the world on `/tf`.

use std::io::Cursor;
use std::path::Path;

use super::{BagError, BagOptions, BagWriter};
use crate::bop::boxes::{simulated_boxes, BoxNoise, SimulatedBox};
use crate::bop::{BopDataset, BopError, BopFrame, ReadOptions};
use crate::mask::LabelImage;
use crate::ros::msgs::builtin_interfaces::Time;
use crate::ros::msgs::geometry_msgs::{Pose, Transform, TransformStamped};
use crate::ros::msgs::metapose_msgs::{GroundTruthArray, ObjectGroundTruth};
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::std_msgs::Header;
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::{
    BoundingBox2D, Detection2D, Detection2DArray, ObjectHypothesis, ObjectHypothesisWithPose,
};

/// Topic names of a bag (the node's input remappings use the same defaults).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    /// Raw images (`sensor_msgs/Image`).
    pub image: String,
    /// Compressed images (`sensor_msgs/CompressedImage`).
    pub image_compressed: String,
    /// `sensor_msgs/CameraInfo`.
    pub camera_info: String,
    /// `vision_msgs/Detection2DArray`.
    pub detections: String,
    /// `metapose_msgs/GroundTruthArray`.
    pub ground_truth: String,
    /// An external segmenter's instance labels (`sensor_msgs/Image`, mono16; label `i + 1` =
    /// detection `i` of the same stamp).
    pub masks: String,
    /// `tf2_msgs/TFMessage`: dynamic transforms (the camera in the world).
    pub tf: String,
    /// `tf2_msgs/TFMessage`: static transforms.
    pub tf_static: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            image: "/camera/image_raw".into(),
            image_compressed: "/camera/image_raw/compressed".into(),
            camera_info: "/camera/camera_info".into(),
            detections: "/detections".into(),
            ground_truth: "/ground_truth".into(),
            masks: "/segmentation".into(),
            tf: "/tf".into(),
            tf_static: "/tf_static".into(),
        }
    }
}

/// How to convert.
#[derive(Debug, Clone)]
pub struct FromBopOptions {
    /// Topic names.
    pub topics: Topics,
    /// JPEG-compress the images (quality 90) instead of raw rgb8.
    pub compressed: bool,
    /// Box noise of the simulated detector (`None` = exact `bbox_visib`).
    pub noise: Option<BoxNoise>,
    /// Stamp of the first image, ns since the epoch.
    pub start_ns: u64,
    /// Time between images, ns.
    pub period_ns: u64,
    /// The camera's optical frame id.
    pub frame_id: String,
    /// Parent frame of the camera on `/tf`, for images with a camera pose (`cam_R_w2c`,
    /// `cam_t_w2c`).
    pub world_frame: String,
    /// Stop after this many images.
    pub max_images: Option<usize>,
    /// Only these scenes (all when `None`).
    pub scenes: Option<Vec<u32>>,
    /// Also write each image's detections' visible masks (`mask_visib`) as a label image on
    /// `topics.masks`, as an external segmenter would publish them.
    pub masks: bool,
}

impl Default for FromBopOptions {
    fn default() -> Self {
        Self {
            topics: Topics::default(),
            compressed: false,
            noise: None,
            start_ns: 1_765_000_000_000_000_000,
            period_ns: 100_000_000,
            frame_id: "camera_color_optical_frame".into(),
            world_frame: "world".into(),
            max_images: None,
            scenes: None,
            masks: false,
        }
    }
}

/// Why a conversion stopped.
#[derive(Debug, thiserror::Error)]
pub enum FromBopError {
    /// The dataset is broken.
    #[error(transparent)]
    Bop(#[from] BopError),
    /// The bag could not be written.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// JPEG encoding failed.
    #[error("encoding image {scene_id}/{im_id}: {why}")]
    Encode {
        /// Scene.
        scene_id: u32,
        /// Image.
        im_id: u32,
        /// The encoder's message.
        why: String,
    },
}

/// What was written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FromBopSummary {
    /// Images.
    pub images: usize,
    /// Detections.
    pub detections: usize,
    /// Ground-truth instances.
    pub instances: usize,
}

/// Writes `dataset` as a bag at `out`; `progress` is called after each image.
///
/// # Errors
/// [`FromBopError`].
pub fn write_bag(
    dataset: &BopDataset,
    out: &Path,
    options: &FromBopOptions,
    mut progress: impl FnMut(usize),
) -> Result<FromBopSummary, FromBopError> {
    let mut bag = BagWriter::create(out, BagOptions::default())?;
    let t = &options.topics;
    let image_ch = if options.compressed {
        bag.channel::<CompressedImage>(&t.image_compressed)?
    } else {
        bag.channel::<Image>(&t.image)?
    };
    let info_ch = bag.channel::<CameraInfo>(&t.camera_info)?;
    let det_ch = bag.channel::<Detection2DArray>(&t.detections)?;
    let gt_ch = bag.channel::<GroundTruthArray>(&t.ground_truth)?;
    let tf_ch = bag.channel::<TFMessage>(&t.tf)?;
    let mask_ch = if options.masks {
        Some(bag.channel::<Image>(&t.masks)?)
    } else {
        None
    };
    let mut summary = FromBopSummary::default();
    let read = ReadOptions {
        depth: false,
        masks: options.masks,
        scenes: options.scenes.clone(),
    };
    for (n, frame) in dataset.frames(read).enumerate() {
        if options.max_images.is_some_and(|m| n >= m) {
            break;
        }
        let frame = frame?;
        let stamp_ns = options.start_ns + n as u64 * options.period_ns;
        let header = Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: options.frame_id.clone(),
        };
        // The camera in the world first, so that a subscriber has it when the image comes.
        if let Some(w2c) = &frame.world_to_camera {
            let tf = TFMessage {
                transforms: vec![TransformStamped {
                    header: Header {
                        stamp: header.stamp,
                        frame_id: options.world_frame.clone(),
                    },
                    child_frame_id: options.frame_id.clone(),
                    transform: Transform::from_pose_mm(&w2c.inverse()),
                }],
            };
            bag.write(tf_ch, stamp_ns, &tf)?;
        }
        if options.compressed {
            bag.write(image_ch, stamp_ns, &jpeg_message(&frame, &header)?)?;
        } else {
            bag.write(
                image_ch,
                stamp_ns,
                &Image::rgb8(header.clone(), frame.image.clone()),
            )?;
        }
        bag.write(info_ch, stamp_ns, &camera_info(&frame, &header))?;
        let boxes = simulated_boxes(&frame, options.noise.as_ref());
        let dets = detections(&frame, &header, &boxes);
        summary.detections += dets.detections.len();
        bag.write(det_ch, stamp_ns, &dets)?;
        if let Some(ch) = mask_ch {
            bag.write(ch, stamp_ns, &label_image(&frame, &header, &boxes))?;
        }
        let gt = ground_truth(&frame, &header);
        summary.instances += gt.objects.len();
        bag.write(gt_ch, stamp_ns, &gt)?;
        summary.images += 1;
        progress(summary.images);
    }
    bag.finish()?;
    Ok(summary)
}

fn jpeg_message(frame: &BopFrame, header: &Header) -> Result<CompressedImage, FromBopError> {
    let mut data = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(Cursor::new(&mut data), 90)
        .encode_image(&frame.image)
        .map_err(|e| FromBopError::Encode {
            scene_id: frame.scene_id,
            im_id: frame.im_id,
            why: e.to_string(),
        })?;
    Ok(CompressedImage {
        header: header.clone(),
        format: "jpeg".into(),
        data,
    })
}

fn camera_info(frame: &BopFrame, header: &Header) -> CameraInfo {
    let k = frame.intrinsics.to_k();
    CameraInfo {
        header: header.clone(),
        height: frame.image.height(),
        width: frame.image.width(),
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k,
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0,
        ],
        ..Default::default()
    }
}

/// The visible masks of the detections as one mono16 label image: label `i + 1` on the pixels
/// of detection `i`'s `mask_visib` (masks do not overlap: they are the visible parts).
fn label_image(frame: &BopFrame, header: &Header, boxes: &[SimulatedBox]) -> Image {
    let (w, h) = (frame.image.width() as usize, frame.image.height() as usize);
    let mut labels = vec![0u16; w * h];
    for (i, b) in boxes.iter().enumerate() {
        let Some(m) = frame.instances[b.instance].mask_visib.as_ref() else {
            continue;
        };
        let label = LabelImage::label_of(i);
        for (j, px) in m.as_raw().iter().enumerate().take(w * h) {
            if *px > 0 {
                labels[j] = label;
            }
        }
    }
    Image {
        header: header.clone(),
        height: h as u32,
        width: w as u32,
        encoding: "mono16".into(),
        is_bigendian: 0,
        step: 2 * w as u32,
        data: labels.iter().flat_map(|l| l.to_le_bytes()).collect(),
    }
}

fn detections(frame: &BopFrame, header: &Header, boxes: &[SimulatedBox]) -> Detection2DArray {
    Detection2DArray {
        header: header.clone(),
        detections: boxes
            .iter()
            .map(|b| Detection2D {
                header: header.clone(),
                results: vec![ObjectHypothesisWithPose {
                    hypothesis: ObjectHypothesis {
                        class_id: b.obj_id.to_string(),
                        score: 1.0,
                    },
                    ..Default::default()
                }],
                bbox: BoundingBox2D::from_xywh(b.bbox_px),
                id: frame.instances[b.instance].inst.to_string(),
            })
            .collect(),
    }
}

fn ground_truth(frame: &BopFrame, header: &Header) -> GroundTruthArray {
    GroundTruthArray {
        header: header.clone(),
        scene_id: frame.scene_id,
        im_id: frame.im_id,
        objects: frame
            .instances
            .iter()
            .map(|gt| {
                let (visib, bbox) = gt.info.as_ref().map_or((0.0, [0.0; 4]), |i| {
                    let b = i.bbox_visib;
                    (
                        i.visib_fract,
                        [b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64],
                    )
                });
                ObjectGroundTruth {
                    object_id: gt.obj_id,
                    instance: gt.inst as u32,
                    pose: Pose::from_pose_mm(&gt.pose),
                    visib_fract: visib,
                    bbox_visib: BoundingBox2D::from_xywh(bbox),
                }
            })
            .collect(),
    }
}
