//! The front end shared by the node, the bag replay and the dataset evaluation: inputs (ROS
//! messages matched by stamp, or BOP frames) become pipeline work, and pipeline results become
//! outputs (ROS messages, overlays, evaluation records). Only the transport differs between
//! the node and the replay; this module is everything else.
//!
//! - [`config`]: the settings of all three, by the node's parameter names, with their defaults,
//! - [`convert`]: ROS messages ↔ pipeline types (metres ↔ millimetres, quaternions, boxes),
//! - [`frame`]: a matched frame → pipeline work → results and outputs,
//! - [`cooldown`]: per-object cooldown of re-estimation requests,
//! - [`markers`]: `~/markers` for RViz and Foxglove,
//! - [`target`]: the accepted objects in `target_frame` through TF,
//! - [`tracking`]: tracks in `fixed_frame` through TF, temporal detector, stability gate,
//! - [`dataset`]: the pipeline over a BOP split, one evaluation record per ground-truth object,
//! - [`evaluation`]: `metapose eval` (records cached, conformal calibration, protocol, report).

#[cfg(feature = "onnx")]
pub mod config;
#[cfg(feature = "onnx")]
pub mod convert;
pub mod cooldown;
#[cfg(feature = "onnx")]
pub mod dataset;
#[cfg(feature = "onnx")]
pub mod evaluation;
#[cfg(feature = "onnx")]
pub mod frame;
pub mod markers;
pub mod target;
#[cfg(feature = "onnx")]
pub mod tracking;
