//! `metapose eval` as a library call: the pipeline over a BOP split (records cached, keyed on
//! what made them), the conformal baseline calibrated on a held-apart split, the paper's
//! protocol for every method and the report folder.
//!
//! It lives in the front-end layer, not in [`crate::eval`]: it runs the pipeline, and `eval`
//! (metrics, protocol, report) sits below the pipeline in ARCHITECTURE.md's layer table.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::dataset::{run_dataset_with, BoxNoise, DatasetError, DatasetRun};
use crate::bop::{read_models_info, BopDataset, BopError};
use crate::conformal::{ConformalError, Sampling};
use crate::eval::cache::{CacheKey, Lookup, Miss, RecordsCache};
use crate::eval::conformal::{annotate, calibrate, CropScale};
use crate::eval::folder::{model_keypoints, write_report_folder, FolderError, ReportExtras};
use crate::eval::records::{merge_records, Record, RecordsError};
use crate::eval::repair::RepairSettings;
use crate::eval::report::TemporalAssessment;
use crate::eval::report::{ProtocolSettings, Report};
use crate::eval::runtime::runtime_table;
use crate::eval::temporal::{self, objects_from_models_info, Tracking, CONFIDENT_TRACK};
use crate::eval::translation::TranslationTruth;
use crate::keypoints::{ModelCard, NetworkError};
use crate::mesh::Mesh;
use crate::pipeline::Pipeline;
use crate::temporal::{StabilityGate, TemporalConfig};

/// What to evaluate and how (the pipeline's own settings are the pipeline's).
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// BOP dataset root (holding `<split>/` and `models/`).
    pub dataset: PathBuf,
    /// Split to evaluate.
    pub split: String,
    /// Report folder: report.json, report.md, records.jsonl, plots, and the records cache in
    /// `cache/`.
    pub report: PathBuf,
    /// The network's model card (its files key the records cache).
    pub model: PathBuf,
    /// Thresholds τ on the rotation error, degrees.
    pub taus_deg: Vec<f64>,
    /// Cross-validation folds k.
    pub folds: usize,
    /// Seed of the fold assignment, the box noise and the conformal pose sampling.
    pub seed: u64,
    /// The simulated 2D detector's box noise; `None` = ground-truth boxes.
    pub noise: Option<BoxNoise>,
    /// Evaluate only the first N images of each split.
    pub max_images: Option<usize>,
    /// Re-run the pipeline even if cached records match.
    pub fresh: bool,
    /// Split of the same dataset that calibrates the conformal baseline (held apart from the
    /// protocol's data); the baseline is left out when it does not exist.
    pub calibration_split: String,
    /// Miscoverage α of the conformal keypoint sets.
    pub conformal_alpha: f64,
    /// Poses sampled from the conformal sets per detection.
    pub conformal_poses: usize,
    /// Also run Meta Pose-Full on the evaluated split (meshes from `<dataset>/models`).
    pub full: bool,
    /// Report translation failures (a translation error above this share of the object's
    /// diameter, and ADD(-S) above 0.1·d; meshes from `<dataset>/models`); `None`: leave them
    /// out.
    pub translation_share: Option<f64>,
    /// Repair Meta Pose's flagged poses in the report (`Report::repair`).
    pub repair: bool,
    /// Assess the risk gate on the calibration split with this confidence
    /// (`Report::risk_gate`; `None`: leave it out).
    pub risk_gate: Option<f64>,
    /// Track the detections in the world frame when the split has camera poses
    /// (`metapose-temporal`, `Report::temporal`).
    pub temporal: bool,
}

/// Why an evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The calibration split is the evaluated one.
    #[error("the calibration split must differ from the evaluated split {split} (the calibration is held apart)")]
    CalibrationIsEvaluated {
        /// The split.
        split: String,
    },
    /// A folder could not be created or listed.
    #[error("{path}: {source}")]
    Io {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file that made the records could not be read for the cache key.
    #[error("hashing the records' source files: {0}")]
    CacheKey(#[source] std::io::Error),
    /// The dataset could not be opened or read.
    #[error(transparent)]
    Bop(#[from] BopError),
    /// The pipeline run over the split failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The records cache could not be keyed or written.
    #[error(transparent)]
    Records(#[from] RecordsError),
    /// The conformal calibration failed.
    #[error(transparent)]
    Conformal(#[from] ConformalError),
    /// Meta Pose-Full could not be switched on (no renderer, no mask head).
    #[error("Meta Pose-Full: {0}")]
    Full(String),
    /// The network refused Meta Pose-Full.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// The report folder could not be written.
    #[error(transparent)]
    Folder(#[from] FolderError),
}

/// Progress of one split's pipeline run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress<'a> {
    /// The split.
    pub split: &'a str,
    /// Images done.
    pub images: usize,
    /// Images to do.
    pub total: usize,
    /// Records made so far.
    pub detections: usize,
}

/// The evaluation's result (also written to the report folder).
#[derive(Debug)]
pub struct EvalOutput {
    /// The report (report.json).
    pub report: Report,
    /// Its Markdown (report.md).
    pub markdown: String,
}

/// Frames of a BOP split, s apart (`bag from-bop`'s default rate), for the tracker's aging.
const FRAME_PERIOD_NS: u64 = 100_000_000;

/// Runs the tracker over the evaluated split's records when its `scene_camera.json` has camera
/// poses (`None` otherwise, logged).
fn track_split(
    config: &EvalConfig,
    records: &mut [Record],
    card: &ModelCard,
) -> Result<Option<(Tracking, TemporalAssessment)>, EvalError> {
    let dataset = BopDataset::open(&config.dataset, &config.split)?;
    let mut world_to_camera = BTreeMap::new();
    for &scene in dataset.scene_ids() {
        for (im, camera) in dataset.scene(scene)?.camera {
            if let Some(w2c) = camera.world_to_camera() {
                world_to_camera.insert((scene, im), w2c);
            }
        }
    }
    if world_to_camera.is_empty() {
        tracing::info!(split = %config.split, "no camera poses: no temporal rows");
        return Ok(None);
    }
    let info = read_models_info(&config.dataset.join("models").join("models_info.json"))?;
    let objects = objects_from_models_info(&info);
    let names = card
        .objects
        .iter()
        .map(|o| (o.id, o.name.clone()))
        .collect();
    let tracker = TemporalConfig::default();
    let tracking = temporal::annotate(
        records,
        &world_to_camera,
        &objects,
        &names,
        tracker,
        FRAME_PERIOD_NS,
    );
    tracing::info!(
        frames = tracking.frames,
        tracks = tracking.tracks,
        tf_missing = tracking.tf_missing,
        "tracked in the world frame"
    );
    Ok(Some((
        tracking,
        TemporalAssessment {
            gate: StabilityGate::default(),
            tracker,
            confident: CONFIDENT_TRACK,
        },
    )))
}

/// Runs the evaluation: calibration split (keypoints only), then Meta Pose-Full when asked,
/// the evaluated split, the conformal baseline's features, and the report folder.
/// `progress` sees each split's pipeline run (never called for a cache hit).
///
/// # Errors
/// [`EvalError`]; bad detections are records with their status, never errors.
pub fn run(
    config: &EvalConfig,
    pipeline: &mut Pipeline,
    mut progress: impl FnMut(Progress<'_>),
) -> Result<EvalOutput, EvalError> {
    std::fs::create_dir_all(&config.report).map_err(|source| EvalError::Io {
        path: config.report.clone(),
        source,
    })?;
    if config.calibration_split == config.split {
        return Err(EvalError::CalibrationIsEvaluated {
            split: config.split.clone(),
        });
    }
    let card = pipeline.network().card().clone();
    let model_kp = model_keypoints(&card.objects);
    let crop = CropScale {
        factor: card.crop.factor,
        grid: card.output.width,
    };
    // The calibration split needs keypoints only: it runs before Meta Pose-Full is switched on.
    let calibration = if config.dataset.join(&config.calibration_split).is_dir() {
        let recs = split_records(
            config,
            &config.calibration_split,
            "calibration",
            pipeline,
            &mut progress,
        )?;
        Some((
            calibrate(&recs, &model_kp, crop, config.conformal_alpha)?,
            recs,
        ))
    } else {
        tracing::warn!(
            split = %config.calibration_split,
            "no calibration split: the conformal baseline is left out"
        );
        None
    };
    if config.full {
        enable_full(config, pipeline, &card)?;
    }
    let mut records = split_records(config, &config.split, "records", pipeline, &mut progress)?;
    let mut extras = ReportExtras::default();
    if let Some((calibrations, calibration_records)) = calibration {
        let sampling = Sampling {
            poses: config.conformal_poses,
            min_confidence: pipeline.config().min_confidence,
            pnp: pipeline.config().pnp,
            seed: config.seed,
        };
        let summary = annotate(
            &mut records,
            &model_kp,
            &calibrations,
            crop,
            &sampling,
            &format!(
                "{} ({})",
                config.dataset.display(),
                config.calibration_split
            ),
        );
        tracing::info!(
            coverage = summary.coverage,
            alpha = config.conformal_alpha,
            "conformal sets"
        );
        extras.conformal = Some(summary);
        extras.risk_gate = config.risk_gate.map(|c| (calibration_records, c));
    }
    if let Some(share) = config.translation_share {
        extras.translation = Some(translation_truth(&config.dataset.join("models"), share)?);
    }
    if config.repair {
        let c = pipeline.config();
        extras.repair = Some(RepairSettings {
            min_confidence: c.min_confidence,
            pnp_weights: c.pnp_weights,
            pnp: c.pnp,
            max_ratio: c.repair_max_ratio,
        });
    }
    if config.temporal {
        extras.temporal = track_split(config, &mut records, &card)?;
    }
    extras.runtime = runtime_table(&records);
    let settings = ProtocolSettings {
        taus_deg: config.taus_deg.clone(),
        folds: config.folds,
        seed: config.seed,
    };
    let (report, markdown) = write_report_folder(
        &config.report,
        &format!("{} ({})", config.dataset.display(), config.split),
        &mut records,
        &model_kp,
        &settings,
        extras,
    )?;
    Ok(EvalOutput { report, markdown })
}

/// `metapose eval --records`: the protocol and report over records files, no dataset.
#[derive(Debug, Clone)]
pub struct MergedConfig {
    /// The records files (one per replayed bag, `metapose replay --records`).
    pub files: Vec<PathBuf>,
    /// Report folder.
    pub report: PathBuf,
    /// Thresholds τ, degrees.
    pub taus_deg: Vec<f64>,
    /// Folds k.
    pub folds: usize,
    /// Seed of the fold assignment.
    pub seed: u64,
    /// BOP models folder (`models_info.json`, `obj_<id:06>.ply`) and the share of the diameter
    /// for the translation rows; `None`: left out.
    pub translation: Option<(PathBuf, f64)>,
}

/// Runs the protocol and writes the report folder over the union of `config.files`
/// ([`merge_records`]): the same files in any order give the same report.json, byte for
/// byte. Left out, since they need what the records do not hold or are measurements of one
/// run: the conformal baseline and the risk gate (a calibration split), the runtime table and
/// stage timings, and repair (its cost per flagged pose is a timing).
///
/// # Errors
/// [`EvalError`].
pub fn run_merged(config: &MergedConfig, card: &ModelCard) -> Result<EvalOutput, EvalError> {
    let mut records = merge_records(&config.files)?;
    let bags: BTreeSet<&str> = records.iter().filter_map(|r| r.bag.as_deref()).collect();
    let dataset = format!(
        "{} records of {} bags: {}",
        records.len(),
        bags.len(),
        bags.iter().copied().collect::<Vec<_>>().join(", ")
    );
    let mut extras = ReportExtras::default();
    if let Some((models, share)) = &config.translation {
        extras.translation = Some(translation_truth(models, *share)?);
    }
    let settings = ProtocolSettings {
        taus_deg: config.taus_deg.clone(),
        folds: config.folds,
        seed: config.seed,
    };
    let (report, markdown) = write_report_folder(
        &config.report,
        &dataset,
        &mut records,
        &model_keypoints(&card.objects),
        &settings,
        extras,
    )?;
    Ok(EvalOutput { report, markdown })
}

/// Diameters and symmetries from `<models>/models_info.json`, ADD points from each object's
/// `obj_<id:06>.ply` (an object whose mesh cannot be read gets no translation rows, logged).
fn translation_truth(models: &Path, share: f64) -> Result<TranslationTruth, EvalError> {
    let infos = read_models_info(&models.join("models_info.json"))?;
    let mut vertices = BTreeMap::new();
    for id in infos.keys() {
        let path = models.join(format!("obj_{id:06}.ply"));
        match Mesh::load_ply(&path) {
            Ok(mesh) => {
                vertices.insert(*id, mesh.vertices_mm());
            }
            Err(e) => {
                tracing::warn!(obj_id = id, error = %e, "no mesh: no translation rows for this object")
            }
        }
    }
    Ok(TranslationTruth::from_models(&infos, &vertices, share))
}

#[cfg(feature = "render")]
fn enable_full(
    config: &EvalConfig,
    pipeline: &mut Pipeline,
    card: &crate::keypoints::ModelCard,
) -> Result<(), EvalError> {
    let checker = crate::render_check::RenderChecker::new(&config.dataset.join("models"), card)
        .map_err(|e| {
            EvalError::Full(format!(
                "{e} (a renderer needs a GPU or lavapipe: launch-free-scripts/env-render.sh)"
            ))
        })?;
    pipeline.enable_full(checker)?;
    Ok(())
}

#[cfg(not(feature = "render"))]
fn enable_full(
    _: &EvalConfig,
    _: &mut Pipeline,
    _: &crate::keypoints::ModelCard,
) -> Result<(), EvalError> {
    Err(EvalError::Full(
        "this build has no renderer (cargo feature render)".into(),
    ))
}

/// The files whose contents made the records: the card and its graphs, and with Meta
/// Pose-Full the dataset's meshes.
fn source_files(config: &EvalConfig, pipeline: &Pipeline) -> Result<Vec<PathBuf>, EvalError> {
    let mut files = pipeline.network().card().files(&config.model);
    if pipeline.full_enabled() {
        let models = config.dataset.join("models");
        let listing = std::fs::read_dir(&models).map_err(|source| EvalError::Io {
            path: models.clone(),
            source,
        })?;
        let mut meshes: Vec<PathBuf> = listing
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        meshes.sort();
        files.extend(meshes);
    }
    Ok(files)
}

/// The records cache of a report folder.
pub fn records_cache(report: &Path) -> RecordsCache {
    RecordsCache::new(&report.join("cache"))
}

/// The records of one split: from the cache when its key matches, else from running the
/// pipeline (and then cached).
fn split_records(
    config: &EvalConfig,
    split: &str,
    name: &str,
    pipeline: &mut Pipeline,
    progress: &mut impl FnMut(Progress<'_>),
) -> Result<Vec<Record>, EvalError> {
    let dataset = BopDataset::open(&config.dataset, split)?;
    let files = source_files(config, pipeline)?;
    let (centre, scale) = config
        .noise
        .map_or((0.0, 0.0), |n| (n.centre_sigma, n.scale_sigma));
    let mut run = BTreeMap::from([
        ("box_centre_noise".to_string(), format!("{centre:?}")),
        ("box_scale_noise".to_string(), format!("{scale:?}")),
        ("seed".to_string(), config.seed.to_string()),
        ("max_images".to_string(), format!("{:?}", config.max_images)),
        ("full".to_string(), pipeline.full_enabled().to_string()),
    ]);
    for (object, digest) in pipeline.detector_digests() {
        run.insert(format!("detector.{object}"), digest);
    }
    let key = CacheKey::new(
        &config.dataset,
        split,
        &files,
        pipeline.config().fingerprint(),
        run,
    )
    .map_err(EvalError::CacheKey)?;
    let cache = records_cache(&config.report);
    let lookup = if config.fresh {
        Lookup::Miss(Miss::Fresh)
    } else {
        cache.lookup(name, &key)
    };
    match lookup {
        Lookup::Hit(records) => {
            tracing::info!(name, split, n = records.len(), "records cache hit");
            return Ok(records);
        }
        Lookup::Miss(why) => {
            tracing::info!(name, split, %why, "records cache miss: running the pipeline")
        }
    }
    let mut total = 0usize;
    for &id in dataset.scene_ids() {
        total += dataset.scene(id)?.camera.len();
    }
    let total = total.min(config.max_images.unwrap_or(usize::MAX));
    let mut out = Vec::new();
    run_dataset_with(
        &dataset,
        pipeline,
        &DatasetRun {
            noise: config.noise,
            max_images: config.max_images,
        },
        |recs, images| {
            out.extend(recs);
            progress(Progress {
                split,
                images,
                total,
                detections: out.len(),
            });
        },
    )?;
    cache.store(name, &key, &out)?;
    Ok(out)
}
