//! metapose: detects 6D pose-estimation failures from the self-consistency of predicted
//! keypoints (Meta Pose), live as a ROS 2 node and offline on bags and BOP datasets.
//!
//! Data flows one way: a frame (image, intrinsics, boxes) → crops → keypoint network → PnP →
//! features → detector → one `ObjectResult` per detection. See `ARCHITECTURE.md` for the layers
//! and what may depend on what.
//!
//! Conventions everywhere: pixels in the OpenCV/BOP convention (centre of the top-left pixel is
//! (0, 0)); model points and translations in millimetres; poses map model → camera
//! (`x_cam = R · x_model + t`); matrices serialised row-major.
#![deny(missing_docs)]

pub mod bop;
pub mod camera;
pub mod geometry;
