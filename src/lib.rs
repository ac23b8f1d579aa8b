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
// `!(x > 0.0)` is this crate's NaN-rejecting idiom (true for NaN, unlike `x <= 0.0`).
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bag;
pub mod bop;
pub mod camera;
pub mod conformal;
pub mod detector;
pub mod digest;
pub mod eval;
pub mod features;
pub mod frontend;
pub mod fuzzing;
pub mod geometry;
pub mod keypoints;
#[cfg(feature = "ros2")]
pub mod live;
pub mod mask;
pub mod mesh;
pub mod metrics;
#[cfg(feature = "ros2")]
pub mod node;
pub mod overlay;
#[cfg(feature = "onnx")]
pub mod pipeline;
pub mod pnp;
pub mod process_stats;
#[cfg(feature = "render")]
pub mod render;
#[cfg(all(feature = "render", feature = "onnx"))]
pub mod render_check;
pub mod repair;
#[cfg(feature = "onnx")]
pub mod replay;
pub mod ros;
pub mod sync;
#[cfg(feature = "render")]
pub mod synth;
pub mod temporal;
pub mod tf;
