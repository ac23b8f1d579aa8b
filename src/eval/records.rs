//! Per-detection records (`records.jsonl` beside `report.json`): everything needed to re-run the
//! protocol elsewhere, one JSON object per detection, scored or not (DESIGN.md).

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::Path;

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::conformal::PoseSpread;
use crate::features::{
    full_features, render_free, translation_features, FeatureInput, RenderCheck,
};
use crate::geometry::Pose;

/// One detection's record. Unscored detections carry what is known and `null` elsewhere.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// The bag the detection was replayed from (its file name; `metapose replay --records`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bag: Option<String>,
    /// The detection's stamp in that bag, ns.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp_ns: Option<u64>,
    /// BOP scene id.
    pub scene_id: u32,
    /// BOP image id.
    pub im_id: u32,
    /// BOP object id.
    pub obj_id: u32,
    /// Index of the instance in the image's `scene_gt.json` list.
    pub inst: usize,
    /// `ok`, or the reason the detection was not scored.
    pub status: String,
    /// Human-readable detail of a non-ok status.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Visible fraction of the instance (BOP `visib_fract`).
    pub visib_fract: Option<f64>,
    /// The box given to the pipeline `[x, y, w, h]`, px.
    pub bbox: [f64; 4],
    /// Camera matrix, row-major.
    #[serde(rename = "K")]
    pub k: [f64; 9],
    /// PnP rotation, row-major (model → camera).
    #[serde(rename = "R")]
    pub r: Option<[f64; 9]>,
    /// PnP translation, mm.
    pub t: Option<[f64; 3]>,
    /// Ground-truth rotation, row-major.
    #[serde(rename = "R_gt")]
    pub r_gt: [f64; 9],
    /// Ground-truth translation, mm.
    pub t_gt: [f64; 3],
    /// Predicted keypoints `[u, v, s]` (px, confidence), model-card order; empty if none.
    pub keypoints: Vec<[f64; 3]>,
    /// Geodesic rotation error, degrees.
    pub rot_err_deg: Option<f64>,
    /// Symmetry-aware rotation error, degrees.
    pub rot_err_sym_deg: Option<f64>,
    /// Translation error, mm.
    pub trans_err_mm: Option<f64>,
    /// Cross-validation fold.
    pub fold: Option<usize>,
    /// Test predictions of the protocol, `"<method>@<τ>"` → mean over the k − 1 detectors that
    /// tested this detection.
    #[serde(default)]
    pub p_fail: BTreeMap<String, f64>,
    /// The conformal baseline's pose spread (filled by `eval::conformal::annotate`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conformal: Option<PoseSpread>,
    /// Render and mask consistency at the PnP pose (Meta Pose-Full), when it was run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render: Option<RenderCheck>,
    /// Temporal features against the detection's track in the world frame (filled by
    /// `eval::temporal::annotate` when the dataset has camera poses).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temporal: Option<crate::temporal::TemporalFeatures>,
    /// Geodesic rotation error of the track's consensus (of the earlier frames) at this
    /// frame, degrees, when the track had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consensus_err_deg: Option<f64>,
    /// Stage timings of this detection, µs (`keypoints`, `pnp`, `features`, `detector`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub timing_us: BTreeMap<String, f64>,
}

impl Record {
    /// The PnP pose, when solved.
    pub fn pose(&self) -> Option<Pose> {
        Some(Pose::from_row_major(self.r.as_ref()?, self.t.as_ref()?))
    }

    /// True when the detection has a pose and errors (could enter the protocol).
    pub fn has_pose(&self) -> bool {
        self.r.is_some() && self.t.is_some() && self.rot_err_deg.is_some()
    }

    /// The render-free features of this record, given the object's model keypoints (mm).
    pub fn features(&self, model_keypoints_mm: &[Vector3<f64>]) -> Option<Vec<f64>> {
        let parts = self.feature_parts()?;
        render_free(&parts.input(model_keypoints_mm)).ok()
    }

    /// The Meta Pose-Full features (render-free, then render and mask consistency), when the
    /// record has a render check.
    pub fn full_features(&self, model_keypoints_mm: &[Vector3<f64>]) -> Option<Vec<f64>> {
        let parts = self.feature_parts()?;
        full_features(&parts.input(model_keypoints_mm), self.render.as_ref()?).ok()
    }

    /// The render-free features with `pose` in place of the record's own (a repair
    /// hypothesis), when the record has keypoints.
    pub fn features_at(
        &self,
        model_keypoints_mm: &[Vector3<f64>],
        pose: &Pose,
    ) -> Option<Vec<f64>> {
        let mut parts = self.feature_parts()?;
        parts.pose = *pose;
        render_free(&parts.input(model_keypoints_mm)).ok()
    }

    /// The translation detector's features: render-free, then
    /// [`crate::features::translation_features`] (box and keypoint spread against the model's
    /// projection at the pose), when the record has a pose.
    pub fn translation_features(&self, model_keypoints_mm: &[Vector3<f64>]) -> Option<Vec<f64>> {
        let parts = self.feature_parts()?;
        let input = parts.input(model_keypoints_mm);
        let mut row = render_free(&input).ok()?;
        row.extend(translation_features(&input, self.bbox)?);
        Some(row)
    }

    /// Pose, intrinsics, keypoints (px) and confidences, when the record has a pose.
    fn feature_parts(&self) -> Option<FeatureParts> {
        Some(FeatureParts {
            pose: self.pose()?,
            intrinsics: Intrinsics::from_k(&self.k).ok()?,
            keypoints_px: self
                .keypoints
                .iter()
                .map(|p| Point2::new(p[0], p[1]))
                .collect(),
            confidences: self.keypoints.iter().map(|p| p[2]).collect(),
        })
    }
}

/// A record's pose, intrinsics and keypoints, owned, for the feature functions.
struct FeatureParts {
    pose: Pose,
    intrinsics: Intrinsics,
    keypoints_px: Vec<Point2<f64>>,
    confidences: Vec<f64>,
}

impl FeatureParts {
    fn input<'a>(&'a self, model_keypoints_mm: &'a [Vector3<f64>]) -> FeatureInput<'a> {
        FeatureInput {
            intrinsics: &self.intrinsics,
            pose: &self.pose,
            model_keypoints_mm,
            keypoints_px: &self.keypoints_px,
            confidences: &self.confidences,
        }
    }
}

/// Why records could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RecordsError {
    /// File I/O failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A line is not a record.
    #[error("{path}:{line}: {message}")]
    Format {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// Writes records as JSON lines.
///
/// # Errors
/// [`RecordsError::Io`].
pub fn write_records(path: &Path, records: &[Record]) -> Result<(), RecordsError> {
    let io = |source| RecordsError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    for r in records {
        serde_json::to_writer(&mut w, r).map_err(|e| io(e.into()))?;
        w.write_all(b"\n").map_err(io)?;
    }
    w.flush().map_err(io)
}

/// The union of several records files (one per replayed bag) in one canonical order, so that
/// the same files in any order give the same records: sorted by bag, stamp, scene, image,
/// instance and object, then by their JSON text. What a protocol run or a machine added is
/// dropped: folds, test predictions and stage timings (a measurement of one run, not of the
/// bag).
///
/// # Errors
/// [`RecordsError`] naming the file and line.
pub fn merge_records(paths: &[impl AsRef<Path>]) -> Result<Vec<Record>, RecordsError> {
    let mut all = Vec::new();
    for path in paths {
        all.extend(read_records(path.as_ref())?);
    }
    for r in &mut all {
        r.fold = None;
        r.p_fail.clear();
        r.timing_us.clear();
    }
    all.sort_by_cached_key(|r| {
        (
            r.bag.clone(),
            r.stamp_ns,
            r.scene_id,
            r.im_id,
            r.inst,
            r.obj_id,
            serde_json::to_string(r).unwrap_or_default(),
        )
    });
    Ok(all)
}

/// Reads records written by [`write_records`].
///
/// # Errors
/// [`RecordsError`] naming the file and line.
pub fn read_records(path: &Path) -> Result<Vec<Record>, RecordsError> {
    let p = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|source| RecordsError::Io {
        path: p.clone(),
        source,
    })?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|source| RecordsError::Io {
            path: p.clone(),
            source,
        })?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(
            serde_json::from_str(&line).map_err(|e| RecordsError::Format {
                path: p.clone(),
                line: i + 1,
                message: e.to_string(),
            })?,
        );
    }
    Ok(out)
}
