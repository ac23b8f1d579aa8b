//! What a run writes: the camera effects applied on writer threads and the PNGs, the copied
//! models, and the seed-only occlusion histogram.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::{GrayImage, RgbImage};
use rand::SeedableRng;
use rand_pcg::Pcg64;

use super::config::io_err;
use super::{post, SynthConfig, SynthError, SynthReport, HEIGHT, WIDTH};
use crate::bop::{self, BopError};

/// The camera effects of one image, drawn on the render thread and applied on a writer thread.
pub(super) struct PostParams {
    pub(super) background: Arc<RgbImage>,
    pub(super) blur: Option<(f32, f32)>,
    pub(super) gain: [f32; 3],
    pub(super) sigma: f32,
    pub(super) noise_seed: u64,
}

pub(super) struct WriteJob {
    pub(super) rgb_path: PathBuf,
    /// The rendered colour, before [`PostParams`].
    pub(super) rgb: RgbImage,
    pub(super) depth_mm: Vec<f32>,
    pub(super) post: PostParams,
    pub(super) depth_path: PathBuf,
    pub(super) depth: Vec<u16>,
    pub(super) masks: Vec<(PathBuf, GrayImage)>,
}

pub(super) fn write_job(job: WriteJob) -> Result<(), BopError> {
    let mut color = job.rgb;
    let p = &job.post;
    post::composite_background(&mut color, &job.depth_mm, &p.background);
    if let Some((dx, dy)) = p.blur {
        color = post::motion_blur(&color, dx, dy);
    }
    post::gain_and_noise(
        &mut color,
        p.gain,
        p.sigma,
        &mut Pcg64::seed_from_u64(p.noise_seed),
    );
    bop::write_rgb_png(&job.rgb_path, &color)?;
    bop::write_u16_png(&job.depth_path, WIDTH, HEIGHT, &job.depth)?;
    for (p, m) in &job.masks {
        bop::write_gray_png(p, m)?;
    }
    Ok(())
}

pub(super) fn mkdir(p: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(p).map_err(io_err(p))
}

pub(super) fn copy_models(
    cfg: &SynthConfig,
    info: &BTreeMap<u32, bop::ModelInfo>,
) -> Result<(), SynthError> {
    let dst = cfg.out_dir.join("models");
    mkdir(&dst)?;
    let mut files: Vec<(String, String)> = info
        .keys()
        .map(|id| (format!("obj_{id:06}.ply"), format!("obj_{id:06}.ply")))
        .collect();
    files.push(("models_info.json".into(), "models_info.json".into()));
    if cfg.models_dir.join("objects.yaml").exists() {
        files.push(("objects.yaml".into(), "keypoints.yaml".into()));
    }
    for (name, as_name) in files {
        copy_unless_same(&cfg.models_dir.join(name), &dst.join(as_name))?;
    }
    Ok(())
}

/// Copies `from` to `to`, unless both name the same file (`--models DIR/models` when writing
/// to DIR: a copy onto itself would truncate it).
fn copy_unless_same(from: &Path, to: &Path) -> Result<(), SynthError> {
    if let (Ok(a), Ok(b)) = (from.canonicalize(), to.canonicalize()) {
        if a == b {
            return Ok(());
        }
    }
    std::fs::copy(from, to).map_err(io_err(from))?;
    Ok(())
}

/// `occlusion_histogram.json`: only what depends on the seed (no timings), so that it is
/// byte-identical across runs.
#[derive(serde::Serialize)]
pub(super) struct HistogramFile {
    pub(super) split: String,
    pub(super) seed: u64,
    pub(super) occlusion_shift: f64,
    pub(super) images: u64,
    pub(super) instances: u64,
    pub(super) truncated_instances: u64,
    pub(super) bins: [&'static str; 5],
    pub(super) counts: [u64; 5],
    pub(super) fractions: [f64; 5],
    pub(super) target_fractions: [f64; 5],
    pub(super) lmo_fractions: [f64; 5],
}

impl From<&SynthReport> for HistogramFile {
    fn from(r: &SynthReport) -> Self {
        Self {
            split: r.split.clone(),
            seed: r.seed,
            occlusion_shift: r.occlusion_shift,
            images: r.images,
            instances: r.instances,
            truncated_instances: r.truncated_instances,
            bins: r.bins,
            counts: r.histogram.counts,
            fractions: r.fractions,
            target_fractions: r.target_fractions,
            lmo_fractions: r.lmo_fractions,
        }
    }
}
