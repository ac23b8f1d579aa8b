//! The BOP file types, field for field as bop_toolkit writes them. Fields are declared in
//! alphabetical order of their JSON names so that serialising matches `json.dumps(sort_keys=True)`.

use serde::Serialize;
use serde_json::Value;

use super::json::Loc;
use super::BopError;
use crate::camera::Intrinsics;
use crate::geometry::{ContinuousSymmetry, Pose, Symmetry};

/// One ground-truth instance of `scene_gt.json`: the pose of object `obj_id`, model → camera.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GtPose {
    /// `cam_R_m2c`: rotation model → camera, 9 values row-major.
    #[serde(rename = "cam_R_m2c")]
    pub cam_r_m2c: [f64; 9],
    /// `cam_t_m2c`: translation model → camera, mm.
    #[serde(rename = "cam_t_m2c")]
    pub cam_t_m2c_mm: [f64; 3],
    /// BOP object id (1-based).
    pub obj_id: u32,
}

impl GtPose {
    /// From a pose (model → camera, mm).
    pub fn new(obj_id: u32, pose: &Pose) -> Self {
        Self {
            cam_r_m2c: pose.rotation_row_major(),
            cam_t_m2c_mm: pose.translation_list_mm(),
            obj_id,
        }
    }

    /// The pose, model → camera (mm).
    pub fn pose(&self) -> Pose {
        Pose::from_row_major(&self.cam_r_m2c, &self.cam_t_m2c_mm)
    }

    pub(crate) fn from_json(v: &Value, loc: &Loc) -> Result<Self, BopError> {
        let o = loc.object(v)?;
        Ok(Self {
            cam_r_m2c: loc.f64_array(o, "cam_R_m2c")?,
            cam_t_m2c_mm: loc.f64_array(o, "cam_t_m2c")?,
            obj_id: loc.u32(o, "obj_id")?,
        })
    }
}

/// One image of `scene_camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraParams {
    /// `cam_K`: camera matrix, row-major, px.
    #[serde(rename = "cam_K")]
    pub cam_k: [f64; 9],
    /// `cam_R_w2c` (optional): rotation world → camera, row-major.
    #[serde(rename = "cam_R_w2c", skip_serializing_if = "Option::is_none")]
    pub cam_r_w2c: Option<[f64; 9]>,
    /// `cam_t_w2c` (optional): translation world → camera, mm.
    #[serde(rename = "cam_t_w2c", skip_serializing_if = "Option::is_none")]
    pub cam_t_w2c_mm: Option<[f64; 3]>,
    /// `depth_scale`: multiply a depth PNG value by this to get mm (optional in some datasets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<f64>,
}

impl CameraParams {
    /// The intrinsics of `cam_K`.
    ///
    /// # Errors
    /// [`BopError::InvalidValue`] naming `cam_K` when the matrix is unusable.
    pub(crate) fn intrinsics(&self, loc: &Loc) -> Result<Intrinsics, BopError> {
        Intrinsics::from_k(&self.cam_k).map_err(|e| loc.invalid("cam_K", e.to_string()))
    }

    /// World → camera pose (`cam_R_w2c`, `cam_t_w2c`) when both are present.
    pub fn world_to_camera(&self) -> Option<Pose> {
        match (&self.cam_r_w2c, &self.cam_t_w2c_mm) {
            (Some(r), Some(t)) => Some(Pose::from_row_major(r, t)),
            _ => None,
        }
    }

    pub(crate) fn from_json(v: &Value, loc: &Loc) -> Result<Self, BopError> {
        let o = loc.object(v)?;
        let p = Self {
            cam_k: loc.f64_array(o, "cam_K")?,
            cam_r_w2c: loc.opt_f64_array(o, "cam_R_w2c")?,
            cam_t_w2c_mm: loc.opt_f64_array(o, "cam_t_w2c")?,
            depth_scale: loc.opt_f64(o, "depth_scale")?,
        };
        if let Some(s) = p.depth_scale {
            if s <= 0.0 {
                return Err(loc.invalid("depth_scale", format!("{s} is not > 0")));
            }
        }
        p.intrinsics(loc)?;
        Ok(p)
    }
}

/// One instance of `scene_gt_info.json` (as `scripts/calc_gt_info.py` computes it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GtInfo {
    /// Box of the whole silhouette, truncated part included (so it may extend past the image
    /// edge), as bop_toolkit's `calc_2d_bbox` computes it: `[x_min, y_min, x_max − x_min,
    /// y_max − y_min]` px over the pixel coordinates (note: width and height are one less than
    /// the pixel span); `[-1, -1, -1, -1]` when nothing is visible.
    pub bbox_obj: [i64; 4],
    /// Box of the visible part, same convention as `bbox_obj`.
    pub bbox_visib: [i64; 4],
    /// Pixels of the whole silhouette, including the part outside the image (truncation).
    pub px_count_all: u64,
    /// Pixels of the in-image silhouette with a valid (non-zero) depth measurement.
    pub px_count_valid: u64,
    /// Pixels where the object is visible (not occluded, inside the image).
    pub px_count_visib: u64,
    /// `px_count_visib / px_count_all` (0 when `px_count_all` is 0).
    pub visib_fract: f64,
}

impl GtInfo {
    pub(crate) fn from_json(v: &Value, loc: &Loc) -> Result<Self, BopError> {
        let o = loc.object(v)?;
        let info = Self {
            bbox_obj: loc.i64_array(o, "bbox_obj")?,
            bbox_visib: loc.i64_array(o, "bbox_visib")?,
            px_count_all: loc.u64(o, "px_count_all")?,
            px_count_valid: loc.u64(o, "px_count_valid")?,
            px_count_visib: loc.u64(o, "px_count_visib")?,
            visib_fract: loc.f64(o, "visib_fract")?,
        };
        if !(0.0..=1.0 + 1e-9).contains(&info.visib_fract) {
            return Err(loc.invalid(
                "visib_fract",
                format!("{} is not in [0, 1]", info.visib_fract),
            ));
        }
        Ok(info)
    }
}

/// A continuous symmetry entry of `models_info.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContinuousSymmetryEntry {
    /// Rotation axis, model frame.
    pub axis: [f64; 3],
    /// A point on the axis, mm.
    pub offset: [f64; 3],
}

/// One object of `models_info.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelInfo {
    /// Largest distance between two model vertices, mm.
    pub diameter: f64,
    /// Bounding box minimum x, mm.
    pub min_x: f64,
    /// Bounding box minimum y, mm.
    pub min_y: f64,
    /// Bounding box minimum z, mm.
    pub min_z: f64,
    /// Bounding box extent along x, mm.
    pub size_x: f64,
    /// Bounding box extent along y, mm.
    pub size_y: f64,
    /// Bounding box extent along z, mm.
    pub size_z: f64,
    /// Continuous symmetries (absent when none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub symmetries_continuous: Vec<ContinuousSymmetryEntry>,
    /// Discrete symmetries as 4×4 row-major transforms, translation mm (absent when none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub symmetries_discrete: Vec<[f64; 16]>,
}

impl ModelInfo {
    /// The discrete symmetries as [`Symmetry`] transforms (the identity not included).
    pub fn discrete_symmetries(&self) -> Vec<Symmetry> {
        self.symmetries_discrete
            .iter()
            .map(Symmetry::from_bop_4x4)
            .collect()
    }

    /// The continuous symmetries.
    pub fn continuous_symmetries(&self) -> Vec<ContinuousSymmetry> {
        self.symmetries_continuous
            .iter()
            .map(|c| ContinuousSymmetry {
                axis: nalgebra::Vector3::from_column_slice(&c.axis),
                offset_mm: nalgebra::Vector3::from_column_slice(&c.offset),
            })
            .collect()
    }

    pub(crate) fn from_json(v: &Value, loc: &Loc) -> Result<Self, BopError> {
        let o = loc.object(v)?;
        let mut info = Self {
            diameter: loc.f64(o, "diameter")?,
            min_x: loc.f64(o, "min_x")?,
            min_y: loc.f64(o, "min_y")?,
            min_z: loc.f64(o, "min_z")?,
            size_x: loc.f64(o, "size_x")?,
            size_y: loc.f64(o, "size_y")?,
            size_z: loc.f64(o, "size_z")?,
            symmetries_continuous: Vec::new(),
            symmetries_discrete: Vec::new(),
        };
        if let Some(v) = o.get("symmetries_discrete") {
            let arr = v
                .as_array()
                .ok_or_else(|| loc.wrong_type("symmetries_discrete", "an array", v))?;
            for e in arr {
                info.symmetries_discrete
                    .push(loc.f64_array_value("symmetries_discrete", e)?);
            }
        }
        if let Some(v) = o.get("symmetries_continuous") {
            let arr = v
                .as_array()
                .ok_or_else(|| loc.wrong_type("symmetries_continuous", "an array", v))?;
            for e in arr {
                let eo = e.as_object().ok_or_else(|| {
                    loc.wrong_type("symmetries_continuous", "an array of objects", e)
                })?;
                info.symmetries_continuous.push(ContinuousSymmetryEntry {
                    axis: loc.f64_array(eo, "axis")?,
                    offset: loc.f64_array(eo, "offset")?,
                });
            }
        }
        Ok(info)
    }
}

/// One entry of `test_targets_bop19.json`: how many instances of `obj_id` to localise in an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct TestTarget {
    /// Image id within the scene.
    pub im_id: u32,
    /// Number of instances of the object to localise.
    pub inst_count: u32,
    /// BOP object id.
    pub obj_id: u32,
    /// Scene id.
    pub scene_id: u32,
}

impl TestTarget {
    pub(crate) fn from_json(v: &Value, loc: &Loc) -> Result<Self, BopError> {
        let o = loc.object(v)?;
        Ok(Self {
            im_id: loc.u32(o, "im_id")?,
            inst_count: loc.u32(o, "inst_count")?,
            obj_id: loc.u32(o, "obj_id")?,
            scene_id: loc.u32(o, "scene_id")?,
        })
    }
}

/// The dataset-level `camera.json` (sensor description for simulation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraJson {
    /// Principal point u, px.
    pub cx: f64,
    /// Principal point v, px.
    pub cy: f64,
    /// Depth PNG value × depth_scale = mm.
    pub depth_scale: f64,
    /// Focal length u, px.
    pub fx: f64,
    /// Focal length v, px.
    pub fy: f64,
    /// Image height, px.
    pub height: u32,
    /// Image width, px.
    pub width: u32,
}

impl CameraJson {
    pub(crate) fn from_json(v: &Value, loc: &Loc) -> Result<Self, BopError> {
        let o = loc.object(v)?;
        Ok(Self {
            cx: loc.f64(o, "cx")?,
            cy: loc.f64(o, "cy")?,
            depth_scale: loc.opt_f64(o, "depth_scale")?.unwrap_or(1.0),
            fx: loc.f64(o, "fx")?,
            fy: loc.f64(o, "fy")?,
            height: loc.u32(o, "height")?,
            width: loc.u32(o, "width")?,
        })
    }
}
