//! Self-consistency across time: a static object's pose, mapped into a fixed frame (the
//! world, known from TF), must agree from frame to frame; a failed estimate does not.
//!
//! [`Tracker`] associates each frame's estimates with tracks per object class in the fixed
//! frame (overlap of the box the track predicts in the current image, the track's centre
//! projected inside the detection's box, or 3-D distance), keeps
//! each track's recent poses and their [`consensus`](consensus::consensus), and gives every
//! estimate its [`TemporalFeatures`]: distance to the consensus of the track's earlier frames,
//! track length, agreement share, distance to the previous frame. A track unseen for
//! `max_age_s` is dropped. The tracker never sees labels or detectors: its features are the
//! same for a node, a replay and the evaluation protocol.
//!
//! Units: mm and degrees; poses map model → camera (`pose_camera`) or model → fixed frame;
//! `world_from_camera` maps the camera optical frame into the fixed frame.

pub mod consensus;
pub mod tracker;

pub use consensus::{
    consensus, geodesic_median, nearest_equivalent, symmetric_distance_deg, Consensus,
};
pub use tracker::{Observation, Tracker};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::geometry::{Pose, Symmetry};

/// The tracker's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TemporalConfig {
    /// Recent frames per track the consensus is taken over.
    pub window: usize,
    /// A track not updated for this long is dropped, s.
    pub max_age_s: f64,
    /// Two poses agree when their rotations are this close (up to symmetry), degrees.
    pub agree_deg: f64,
    /// … and their translations this close, as a share of the object's diameter.
    pub agree_share: f64,
    /// An estimate joins a track whose predicted box overlaps its box by at least this IoU,
    /// whose centre projects inside its box, …
    pub min_iou: f64,
    /// … or whose position is this close, as a share of the object's diameter.
    pub gate_share: f64,
    /// The distance gate when the frame has one estimate of the class and the class one live
    /// track (nothing to confuse them with), share of the diameter.
    pub gate_share_unambiguous: f64,
}

impl Default for TemporalConfig {
    fn default() -> Self {
        Self {
            window: 20,
            max_age_s: 1.0,
            agree_deg: 10.0,
            agree_share: 0.1,
            min_iou: 0.3,
            gate_share: 0.5,
            gate_share_unambiguous: 2.0,
        }
    }
}

/// What the tracker needs to know of an object.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectGeometry {
    /// Diameter, mm (BOP `models_info.json`).
    pub diameter_mm: f64,
    /// Symmetries, the identity excluded (continuous ones sampled).
    pub symmetries: Vec<Symmetry>,
    /// Corners of the model's bounding box, model frame, mm.
    pub corners_mm: [Vector3<f64>; 8],
}

impl ObjectGeometry {
    /// From a BOP bounding box (`min_x…`, `size_x…`, mm), diameter and symmetries.
    pub fn new(
        diameter_mm: f64,
        min_mm: [f64; 3],
        size_mm: [f64; 3],
        symmetries: Vec<Symmetry>,
    ) -> Self {
        let corner = |i: usize| {
            Vector3::from_fn(|a, _| min_mm[a] + if (i >> a) & 1 == 1 { size_mm[a] } else { 0.0 })
        };
        Self {
            diameter_mm,
            symmetries,
            corners_mm: std::array::from_fn(corner),
        }
    }

    /// True when the object has a symmetry besides the identity.
    pub fn is_symmetric(&self) -> bool {
        !self.symmetries.is_empty()
    }
}

/// One estimate's temporal features (all relative to the track's earlier frames).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TemporalFeatures {
    /// The track the estimate joined (ids start at 1, per tracker).
    pub track_id: u64,
    /// Frames of the track before this one (in its window).
    pub history: usize,
    /// Rotation from the consensus up to the object's symmetries, degrees (NaN without one).
    #[serde(with = "nan_as_null")]
    pub consensus_deg: f64,
    /// Rotation from the consensus without symmetries, degrees (NaN without one).
    #[serde(with = "nan_as_null")]
    pub consensus_plain_deg: f64,
    /// Translation from the consensus, mm (NaN without one).
    #[serde(with = "nan_as_null")]
    pub consensus_mm: f64,
    /// Share of the earlier frames in the consensus group (0 with fewer than two frames).
    pub agreement: f64,
    /// Translation from the consensus as a share of the object's diameter (NaN without one).
    #[serde(with = "nan_as_null")]
    pub consensus_share: f64,
    /// Rotation from the previous frame's estimate up to symmetry, degrees (NaN on a new
    /// track).
    #[serde(with = "nan_as_null")]
    pub previous_deg: f64,
    /// Rotation from the previous frame's estimate without symmetries, degrees (NaN on a new
    /// track): far above `previous_deg` when the estimate flipped by a symmetry.
    #[serde(with = "nan_as_null")]
    pub previous_plain_deg: f64,
}

impl TemporalFeatures {
    /// Feature column names of [`TemporalFeatures::row`].
    pub const NAMES: [&'static str; 7] = [
        "t_has_consensus",
        "t_consensus_deg",
        "t_consensus_plain_deg",
        "t_consensus_share",
        "t_agreement",
        "t_log_history",
        "t_previous_deg",
    ];

    /// The detector's feature row: missing distances become their worst value (180°, two
    /// diameters), a flag marks whether a consensus existed, and the history enters as
    /// ln(1 + frames).
    pub fn row(&self) -> [f64; 7] {
        let deg = |d: f64| if d.is_finite() { d.min(180.0) } else { 180.0 };
        let share = if self.consensus_share.is_finite() {
            self.consensus_share.min(2.0)
        } else {
            2.0
        };
        [
            f64::from(u8::from(self.consensus_deg.is_finite())),
            deg(self.consensus_deg),
            deg(self.consensus_plain_deg),
            share,
            self.agreement,
            (1.0 + self.history as f64).ln(),
            deg(self.previous_deg),
        ]
    }

    /// True when the track's consensus is trustworthy enough to stand in for a flagged frame:
    /// at least `min_history` earlier frames of which at least `min_agreement` agree.
    pub fn confident(&self, min_history: usize, min_agreement: f64) -> bool {
        self.consensus_deg.is_finite()
            && self.history >= min_history
            && self.agreement >= min_agreement
    }
}

/// What the tracker answers for one estimate: its features and the track's consensus.
#[derive(Debug, Clone, PartialEq)]
pub struct TemporalEstimate {
    /// The features.
    pub features: TemporalFeatures,
    /// The consensus of the track's earlier frames (model → fixed frame, mm), when any.
    pub consensus_world: Option<Pose>,
    /// The estimate re-expressed by the symmetry nearest the consensus (model → camera, mm);
    /// the estimate itself without a consensus or for an asymmetric object.
    pub canonical_camera: Pose,
}

/// The stability gate on `~/accepted`: an accepted pose passes only when its track accepted at
/// least `k` of its last `n` frames (this one included) and the pose is within `max_deg` (up to
/// symmetry) and `max_share` of the diameter of the track's consensus.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StabilityGate {
    /// Accepted frames needed among the last `n`.
    pub k: usize,
    /// Frames looked back (this one included).
    pub n: usize,
    /// Largest rotation from the consensus, degrees.
    pub max_deg: f64,
    /// Largest translation from the consensus, share of the diameter.
    pub max_share: f64,
}

impl Default for StabilityGate {
    fn default() -> Self {
        Self {
            k: 3,
            n: 5,
            max_deg: 10.0,
            max_share: 0.1,
        }
    }
}

impl StabilityGate {
    /// Whether a pose the single-frame gate `accepted` passes, given its features and its
    /// track's earlier verdicts (`true` = accepted, oldest first).
    pub fn passes(&self, accepted: bool, features: &TemporalFeatures, earlier: &[bool]) -> bool {
        let recent = earlier
            .iter()
            .rev()
            .take(self.n.saturating_sub(1))
            .filter(|&&a| a)
            .count()
            + usize::from(accepted);
        accepted
            && recent >= self.k
            && features.consensus_deg <= self.max_deg
            && features.consensus_share <= self.max_share
    }

    /// Appends a frame's single-frame verdict to its track's `history` (oldest first), keeping
    /// the last `n`: what [`StabilityGate::passes`] looks back on.
    pub fn remember(&self, history: &mut Vec<bool>, accepted: bool) {
        history.push(accepted);
        if history.len() > self.n {
            history.drain(..history.len() - self.n);
        }
    }
}

/// NaN (a feature without a value) as JSON `null`, and back.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_nan() {
            s.serialize_none()
        } else {
            s.serialize_f64(*v)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}
