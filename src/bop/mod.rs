//! The BOP dataset format (Hodaň et al., bop_toolkit): typed files, writers that produce the bytes
//! bop_toolkit writes, and a streaming reader for any dataset in LM-O layout.
//!
//! Layout read and written (`DIR` is the dataset root):
//! ```text
//! DIR/camera.json                      (optional: sensor width, height, K, depth_scale)
//! DIR/test_targets_bop19.json          (optional)
//! DIR/models/models_info.json, obj_000001.ply, ...
//! DIR/<split>/<scene:06>/scene_camera.json     cam_K (row-major, px), depth_scale, [cam_R_w2c, cam_t_w2c]
//! DIR/<split>/<scene:06>/scene_gt.json         cam_R_m2c (row-major), cam_t_m2c (mm), obj_id
//! DIR/<split>/<scene:06>/scene_gt_info.json    bbox_obj, bbox_visib ([x, y, w, h] px), px_count_*, visib_fract
//! DIR/<split>/<scene:06>/{rgb|gray}/<im:06>.png|jpg
//! DIR/<split>/<scene:06>/depth/<im:06>.png     uint16; value × depth_scale = mm
//! DIR/<split>/<scene:06>/mask/<im:06>_<inst:06>.png, mask_visib/<im:06>_<inst:06>.png
//! ```
//! `scene_camera.json` is required in a scene; `scene_gt.json`, `scene_gt_info.json`, depth and
//! masks are optional, and the reader reports each one it did not find
//! ([`Frames::missing_optional`]).
//!
//! Poses are model → camera (`x_cam = R · x_model + t`, mm); pixels follow the OpenCV/BOP
//! convention (centre of the top-left pixel is (0, 0)).

pub mod boxes;
mod image_io;
pub mod json;
mod reader;
mod types;

use std::path::PathBuf;

pub use image_io::{
    depth_mm_to_u16, read_depth_mm, read_mask, read_rgb, write_gray_png, write_rgb_png,
    write_u16_png, DepthMap,
};
pub use reader::{
    read_models_info, scene_dir_name, BopDataset, BopFrame, Frames, GtInstance, MissingOptional,
    ReadOptions, SceneAnnotations,
};
pub use types::{
    CameraJson, CameraParams, ContinuousSymmetryEntry, GtInfo, GtPose, ModelInfo, TestTarget,
};

/// Why reading or writing a BOP dataset failed. Every variant names the file; JSON variants also
/// name the entry (`image 3, instance 0`) and the field.
#[derive(Debug, thiserror::Error)]
pub enum BopError {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A required file is absent.
    #[error("{}: missing {what}", .path.display())]
    MissingFile {
        /// Where it was looked for.
        path: PathBuf,
        /// What it is (`scene_camera.json`, `rgb image 3`, ...).
        what: String,
    },
    /// The file is not valid JSON.
    #[error("{}: invalid JSON at line {line}, column {column}: {message}", .path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A top-level key is not an integer id.
    #[error("{}: key {key:?} is not an integer id", .path.display())]
    BadKey {
        /// The file.
        path: PathBuf,
        /// The key as written.
        key: String,
    },
    /// A required field is absent.
    #[error("{}: {entry}: missing field `{field}`", .path.display())]
    MissingField {
        /// The file.
        path: PathBuf,
        /// Which entry (`image 3, instance 0`).
        entry: String,
        /// The field name as in BOP.
        field: String,
    },
    /// A field has the wrong JSON type or length.
    #[error("{}: {entry}: field `{field}` should be {expected}, found {found}", .path.display())]
    WrongType {
        /// The file.
        path: PathBuf,
        /// Which entry.
        entry: String,
        /// The field name.
        field: String,
        /// What BOP specifies.
        expected: String,
        /// What the file holds.
        found: String,
    },
    /// A field has the right type but an unusable value (a singular K, visib_fract > 1, ...).
    #[error("{}: {entry}: field `{field}`: {reason}", .path.display())]
    InvalidValue {
        /// The file.
        path: PathBuf,
        /// Which entry.
        entry: String,
        /// The field name.
        field: String,
        /// Why it is unusable.
        reason: String,
    },
    /// Two files disagree (an image in `scene_gt.json` but not in `scene_camera.json`, ...).
    #[error("{}: {entry}: {reason}", .path.display())]
    Inconsistent {
        /// The file holding the dangling entry.
        path: PathBuf,
        /// Which entry.
        entry: String,
        /// What does not match.
        reason: String,
    },
    /// The image could not be decoded (corrupt or truncated file, unknown format).
    #[error("{}: cannot decode image: {reason}", .path.display())]
    ImageDecode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// The image has a different size from the one the dataset declares.
    #[error("{}: image is {actual_width}×{actual_height} px, expected {expected_width}×{expected_height} px", .path.display())]
    ImageSize {
        /// The file.
        path: PathBuf,
        /// Expected width, px.
        expected_width: u32,
        /// Expected height, px.
        expected_height: u32,
        /// Width of the file, px.
        actual_width: u32,
        /// Height of the file, px.
        actual_height: u32,
    },
    /// The image has the wrong pixel format (colour where grey is needed, ...).
    #[error("{}: {found} image, expected {expected}", .path.display())]
    ImageFormat {
        /// The file.
        path: PathBuf,
        /// What was expected.
        expected: String,
        /// The colour type found.
        found: String,
    },
    /// An image could not be encoded.
    #[error("{}: cannot encode image: {reason}", .path.display())]
    ImageEncode {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        reason: String,
    },
}
