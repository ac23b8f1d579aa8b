//! What `metapose synth` is asked for (config), what it reports, and why it fails.

use std::path::{Path, PathBuf};

use super::histogram::Histogram;
use crate::bop::BopError;
use crate::mesh::MeshError;
use crate::render::RenderError;

/// What to generate.
#[derive(Debug, Clone)]
pub struct SynthConfig {
    /// Dataset root (`DIR`).
    pub out_dir: PathBuf,
    /// Folder with `models_info.json`, `obj_XXXXXX.ply` and optionally `objects.yaml`.
    pub models_dir: PathBuf,
    /// Split name (`test`, `train`).
    pub split: String,
    /// Number of scenes.
    pub scenes: u32,
    /// Images per scene.
    pub images_per_scene: u32,
    /// Seed of everything.
    pub seed: u64,
    /// 0 = LM-O's occlusion histogram; larger = harder (see [`histogram::target_fractions`]).
    pub occlusion_shift: f64,
    /// Id of the first scene.
    pub first_scene_id: u32,
    /// Cameras probed per image (1 = no occlusion control).
    pub view_candidates: u32,
    /// Fraction of images with motion blur.
    pub motion_blur_fraction: f64,
    /// PNG writer threads.
    pub writer_threads: usize,
    /// Exactly this many target objects per scene (else 3–8 at random).
    pub objects_per_scene: Option<usize>,
    /// Each scene's images are consecutive frames of one smooth camera motion
    /// ([`super::trajectory`]) instead of independent views (no occlusion control then).
    pub sequence: bool,
}

impl SynthConfig {
    /// Defaults: `test` split, 50 × 25 images, seed 0, LM-O histogram.
    pub fn new(out_dir: impl Into<PathBuf>) -> Self {
        Self {
            out_dir: out_dir.into(),
            models_dir: PathBuf::from("models"),
            split: "test".into(),
            scenes: 50,
            images_per_scene: 25,
            seed: 0,
            occlusion_shift: 0.0,
            first_scene_id: 0,
            view_candidates: 6,
            motion_blur_fraction: 0.15,
            writer_threads: 2,
            objects_per_scene: None,
            sequence: false,
        }
    }
}

/// What a run produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SynthReport {
    /// Split written.
    pub split: String,
    /// Seed used.
    pub seed: u64,
    /// `--occlusion-shift`.
    pub occlusion_shift: f64,
    /// Images written.
    pub images: u64,
    /// GT instances written (target objects in view).
    pub instances: u64,
    /// Instances cut by the image edge.
    pub truncated_instances: u64,
    /// Occlusion bin labels.
    pub bins: [&'static str; 5],
    /// Occlusion histogram of the instances.
    pub histogram: Histogram,
    /// Shares per bin.
    pub fractions: [f64; 5],
    /// What the run aimed at.
    pub target_fractions: [f64; 5],
    /// LM-O's shares.
    pub lmo_fractions: [f64; 5],
    /// Wall time, s.
    pub seconds: f64,
    /// Images per second.
    pub images_per_second: f64,
}

/// Why a synth run failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Reading models or writing the dataset failed.
    #[error(transparent)]
    Bop(#[from] BopError),
    /// The renderer failed (no adapter: install lavapipe, `launch-free-scripts/env-render.sh`).
    #[error("renderer: {0}")]
    Render(#[from] RenderError),
    /// A model could not be loaded.
    #[error("{}: {source}", .path.display())]
    Mesh {
        /// The PLY.
        path: PathBuf,
        /// Why.
        #[source]
        source: Box<MeshError>,
    },
    /// A file could not be copied or a folder made.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A configuration value is unusable.
    #[error("invalid {field}: {reason}")]
    Config {
        /// The option.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

pub(super) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}
