//! The keypoint network's model card, `models/keypoints.yaml` (written by `train/export.py`):
//! what inference needs (input size, normalisation, heatmap size, channels) and the objects with
//! their keypoints in mm, in channel order.

use std::path::Path;

use nalgebra::Vector3;
use serde::Deserialize;

/// Why a model card could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CardError {
    /// The card file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The card file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The card is not valid YAML of the expected shape.
    #[error("{path}: {message}")]
    Format {
        /// The card file.
        path: String,
        /// serde_yaml's message, with the location.
        message: String,
    },
    /// The card contradicts itself.
    #[error("{path}: {message}")]
    Inconsistent {
        /// The card file.
        path: String,
        /// What disagrees.
        message: String,
    },
}

/// The network input as the card describes it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct InputSpec {
    /// ONNX input name.
    pub name: String,
    /// Input height, px.
    pub height: usize,
    /// Input width, px.
    pub width: usize,
    /// Channel order (`RGB`).
    pub channel_order: String,
    /// Per-channel mean of `v / 255`.
    pub mean: [f32; 3],
    /// Per-channel standard deviation of `v / 255`.
    pub std: [f32; 3],
}

/// The network output as the card describes it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct OutputSpec {
    /// ONNX output name.
    pub name: String,
    /// Heatmap channels (all objects' keypoints).
    pub channels: usize,
    /// Heatmap height, cells.
    pub height: usize,
    /// Heatmap width, cells.
    pub width: usize,
    /// How a heatmap channel becomes a keypoint (absent in a card: the per-axis log-parabola).
    #[serde(default)]
    pub decoding: Decoding,
    /// The offset head's output, when the graph has one (needed by [`Decoding::Offsets`]).
    #[serde(default)]
    pub offsets: Option<OffsetOutputSpec>,
}

/// The offset head's output: N × 2C × M × M on the heatmap grid, channels `2c, 2c + 1` the
/// vector (dx, dy) from each cell centre to keypoint `c`, heatmap cells.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffsetOutputSpec {
    /// ONNX output name.
    pub name: String,
}

/// The rule that turns one heatmap channel into a position and a confidence
/// (`train/geometry.py` defines each; [`crate::keypoints::Decoder`] runs them).
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(tag = "rule", rename_all = "snake_case", deny_unknown_fields)]
pub enum Decoding {
    /// Argmax, then per axis a parabola through the log of the peak and its two neighbours.
    #[default]
    LogParabola,
    /// DARK's distribution modulation first (a Gaussian blur of `sigma_cells`, zero border,
    /// rescaled to the channel's maximum), then the log-parabola on the blurred map; the
    /// confidence stays the raw channel's maximum.
    ModulatedLogParabola {
        /// Standard deviation of the blur, heatmap cells.
        sigma_cells: f64,
    },
    /// The argmax cell plus the offset head's (dx, dy) at that cell, each clamped to
    /// ±`radius_cells` (the radius it was trained on); the confidence is the channel's maximum.
    /// Needs `output.offsets`.
    Offsets {
        /// Largest offset per axis, heatmap cells.
        radius_cells: f64,
    },
}

impl Decoding {
    /// Whether the rule reads the offset head's output.
    pub fn needs_offsets(&self) -> bool {
        matches!(self, Self::Offsets { .. })
    }
}

/// The optional visible-mask head (`train/export_mask.py`): a second ONNX model on the
/// features the heatmap head reads (an extra output of the keypoint graph), giving one
/// probability map per object on the heatmap grid (same cell geometry).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct MaskOutputSpec {
    /// The head's ONNX file, relative to the card.
    pub model: String,
    /// The keypoint graph's output holding the features (N × F × M × M).
    pub features: String,
    /// The head's input name.
    pub features_input: String,
    /// The head's output name.
    pub name: String,
    /// Channels: one per object, in `objects` order.
    pub channels: usize,
    /// Grid height (= the heatmaps').
    pub height: usize,
    /// Grid width (= the heatmaps').
    pub width: usize,
}

/// The crop rule: side = `factor · max(w, h)` of the box, centred on it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CropSpec {
    /// Crop side over the box's longer side (1.25 in the paper).
    pub factor: f64,
}

/// One object the network knows.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CardObject {
    /// BOP object id.
    pub id: u32,
    /// Object name.
    pub name: String,
    /// First heatmap channel of this object.
    pub channel_start: usize,
    /// Number of keypoints (channels) of this object.
    pub channel_count: usize,
    /// Keypoints in the model frame, mm, in channel order.
    pub keypoints_mm: Vec<[f64; 3]>,
    /// The model's axis-aligned bounding box in its own frame (BOP `models_info`), when the
    /// card carries it (cards written before it existed do not).
    #[serde(default)]
    pub extent_mm: Option<ModelExtent>,
}

/// An axis-aligned box in the model frame, mm (BOP `min_x, min_y, min_z, size_x, …`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct ModelExtent {
    /// Least corner, mm.
    pub min: [f64; 3],
    /// Side lengths, mm.
    pub size: [f64; 3],
}

impl ModelExtent {
    /// The box's centre in the model frame, mm.
    pub fn centre(&self) -> Vector3<f64> {
        Vector3::from(self.min) + Vector3::from(self.size) / 2.0
    }
}

impl CardObject {
    /// The keypoints as vectors, mm.
    pub fn keypoints(&self) -> Vec<Vector3<f64>> {
        self.keypoints_mm
            .iter()
            .map(|p| Vector3::from(*p))
            .collect()
    }
}

/// The parts of the model card inference uses.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ModelCard {
    /// The ONNX file name, relative to the card's folder.
    pub model: String,
    /// The ONNX file's SHA-256 (hex), when the card states it.
    #[serde(default)]
    pub onnx_sha256: Option<String>,
    /// Input tensor.
    pub input: InputSpec,
    /// Output tensor.
    pub output: OutputSpec,
    /// Crop rule.
    pub crop: CropSpec,
    /// Objects, with their channel ranges.
    pub objects: Vec<CardObject>,
    /// The visible-mask output, when the model has one (Meta Pose-Full's observed mask).
    #[serde(default)]
    pub mask_output: Option<MaskOutputSpec>,
}

impl ModelCard {
    /// The files inference reads, given the card's own path: the card, its ONNX graph and the
    /// mask head's graph when the card has one (the graphs relative to the card's folder).
    pub fn files(&self, card_path: &Path) -> Vec<std::path::PathBuf> {
        let dir = card_path.parent().unwrap_or_else(|| Path::new("."));
        let mut files = vec![card_path.to_path_buf(), dir.join(&self.model)];
        if let Some(m) = &self.mask_output {
            files.push(dir.join(&m.model));
        }
        files
    }

    /// Reads and checks a card.
    ///
    /// # Errors
    /// [`CardError`] naming the file: unreadable, malformed, or inconsistent (channel ranges that
    /// overlap or leave the output, keypoint counts that differ from channel counts, …).
    pub fn load(path: &Path) -> Result<Self, CardError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CardError::Io {
            path: p.clone(),
            source,
        })?;
        let card: Self = serde_yaml::from_str(&text).map_err(|e| CardError::Format {
            path: p.clone(),
            message: e.to_string(),
        })?;
        card.check()
            .map_err(|message| CardError::Inconsistent { path: p, message })?;
        Ok(card)
    }

    fn check(&self) -> Result<(), String> {
        if self.input.channel_order != "RGB" {
            return Err(format!(
                "channel_order {:?} (only RGB is supported)",
                self.input.channel_order
            ));
        }
        if self.input.height == 0
            || self.input.width == 0
            || self.output.height == 0
            || self.output.width == 0
        {
            return Err("zero input or heatmap size".into());
        }
        if let Decoding::ModulatedLogParabola { sigma_cells } = self.output.decoding {
            if !(sigma_cells.is_finite() && sigma_cells > 0.0 && sigma_cells <= 8.0) {
                return Err(format!(
                    "output.decoding.sigma_cells {sigma_cells} (must be in (0, 8] cells)"
                ));
            }
        }
        if let Decoding::Offsets { radius_cells } = self.output.decoding {
            if !(radius_cells.is_finite() && radius_cells > 0.0 && radius_cells <= 8.0) {
                return Err(format!(
                    "output.decoding.radius_cells {radius_cells} (must be in (0, 8] cells)"
                ));
            }
            if self.output.offsets.is_none() {
                return Err("output.decoding rule offsets needs output.offsets".into());
            }
        }
        if self.input.std.iter().any(|s| !(*s > 0.0)) {
            return Err("normalisation std must be > 0".into());
        }
        if !(self.crop.factor > 0.0) {
            return Err(format!("crop factor {} must be > 0", self.crop.factor));
        }
        if let Some(m) = &self.mask_output {
            if m.channels != self.objects.len()
                || m.height != self.output.height
                || m.width != self.output.width
            {
                return Err(format!(
                    "mask_output is {}x{}x{}, expected {}x{}x{} (one channel per object on the heatmap grid)",
                    m.channels,
                    m.height,
                    m.width,
                    self.objects.len(),
                    self.output.height,
                    self.output.width
                ));
            }
        }
        let mut used = vec![false; self.output.channels];
        for o in &self.objects {
            if o.keypoints_mm.len() != o.channel_count {
                return Err(format!(
                    "object {} has {} keypoints but {} channels",
                    o.name,
                    o.keypoints_mm.len(),
                    o.channel_count
                ));
            }
            for c in o.channel_start..o.channel_start + o.channel_count {
                match used.get_mut(c) {
                    None => {
                        return Err(format!(
                            "object {} uses channel {c}, the output has {}",
                            o.name, self.output.channels
                        ))
                    }
                    Some(true) => return Err(format!("channel {c} is claimed twice")),
                    Some(u) => *u = true,
                }
            }
        }
        Ok(())
    }

    /// The object with this name or BOP id (as a string, as ROS `class_id`s carry it).
    pub fn object(&self, name_or_id: &str) -> Option<&CardObject> {
        self.objects
            .iter()
            .find(|o| o.name == name_or_id || o.id.to_string() == name_or_id)
    }

    /// The object with this BOP id.
    pub fn object_by_id(&self, id: u32) -> Option<&CardObject> {
        self.objects.iter().find(|o| o.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tiny fixture card with its `output:` line replaced, loaded from a temporary file.
    fn load_with_output(output: &str) -> Result<ModelCard, CardError> {
        let fixture =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/keypoints/tiny.yaml");
        let text = std::fs::read_to_string(fixture).unwrap();
        let line = text.lines().find(|l| l.starts_with("output:")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("card.yaml");
        std::fs::write(&path, text.replace(line, output)).unwrap();
        ModelCard::load(&path)
    }

    #[test]
    fn decoding_rule_is_read_and_checked() {
        let base = "output: {name: heatmaps, layout: NCHW, dtype: float32, channels: 76, height: 32, width: 32";
        let plain = load_with_output(&format!("{base}}}")).unwrap();
        assert_eq!(
            plain.output.decoding,
            Decoding::LogParabola,
            "absent = log-parabola"
        );
        let dark = load_with_output(&format!(
            "{base}, decoding: {{rule: modulated_log_parabola, sigma_cells: 1.25}}}}"
        ))
        .unwrap();
        assert_eq!(
            dark.output.decoding,
            Decoding::ModulatedLogParabola { sigma_cells: 1.25 }
        );
        let off = load_with_output(&format!(
            "{base}, decoding: {{rule: offsets, radius_cells: 2}}, offsets: {{name: offsets}}}}"
        ))
        .unwrap();
        assert_eq!(off.output.decoding, Decoding::Offsets { radius_cells: 2.0 });
        assert_eq!(off.output.offsets.as_ref().unwrap().name, "offsets");
        assert!(off.output.decoding.needs_offsets() && !Decoding::LogParabola.needs_offsets());
        for bad in [
            "decoding: {rule: modulated_log_parabola, sigma_cells: 0}",
            "decoding: {rule: modulated_log_parabola}",
            "decoding: {rule: soft_argmax}",
            "decoding: {rule: offsets, radius_cells: 2}",
            "decoding: {rule: offsets, radius_cells: -1}, offsets: {name: offsets}",
            "decoding: {rule: offsets}, offsets: {name: offsets}",
        ] {
            let e = load_with_output(&format!("{base}, {bad}}}")).unwrap_err();
            assert!(e.to_string().contains("card.yaml"), "{e}");
        }
    }
}
