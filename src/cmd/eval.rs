//! `metapose eval`: the pipeline over a BOP dataset (records cached), the paper's protocol for
//! every method, and the report (`report.json`, `report.md`, `records.jsonl`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use metapose::bop::BopDataset;
use metapose::conformal::Sampling;
use metapose::eval::cache::{CacheKey, Lookup, Miss, RecordsCache};
use metapose::eval::conformal::{annotate, calibrate, CropScale};
use metapose::eval::folder::{model_keypoints, write_report_folder, ReportExtras};
use metapose::eval::records::Record;
use metapose::eval::report::ProtocolSettings;
use metapose::eval::runtime::runtime_table;
use metapose::frontend::dataset::{run_dataset_with, BoxNoise, DatasetRun};
use metapose::keypoints::{KeypointModel, KeypointNetwork};
use metapose::pipeline::{Pipeline, PipelineConfig, PnpWeights};
use metapose::pnp::PnpParams;
use metapose::render_check::RenderChecker;

/// Arguments of `metapose eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// BOP dataset root (holding `<split>/` and `models/`).
    #[arg(long)]
    dataset: PathBuf,
    /// Split to evaluate.
    #[arg(long, default_value = "test")]
    split: String,
    /// Folder for report.json, report.md and records.jsonl.
    #[arg(long)]
    report: PathBuf,
    /// Thresholds τ on the rotation error, degrees, comma-separated.
    #[arg(long, default_value = "5,10", value_delimiter = ',')]
    tau: Vec<f64>,
    /// Cross-validation folds k.
    #[arg(long, default_value_t = 5)]
    folds: usize,
    /// Seed of the fold assignment and of the box noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Model card of the keypoint network.
    #[arg(long, default_value = "models/keypoints.yaml")]
    model: PathBuf,
    /// onnxruntime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Centre noise of the simulated 2D detector, fraction of the box size (0 = GT boxes).
    #[arg(long, default_value_t = 0.05)]
    box_centre_noise: f64,
    /// Log-scale noise of the simulated 2D detector (0 = GT boxes).
    #[arg(long, default_value_t = 0.05)]
    box_scale_noise: f64,
    /// Evaluate only the first N images.
    #[arg(long)]
    max_images: Option<usize>,
    /// Re-run the pipeline even if cached records match.
    #[arg(long)]
    fresh: bool,
    /// Split of the same dataset that calibrates the conformal baseline (held apart from the
    /// protocol's training and test data); the baseline is left out when it does not exist.
    #[arg(long, default_value = "val")]
    calibration_split: String,
    /// Miscoverage α of the conformal keypoint sets (coverage 1 − α).
    #[arg(long, default_value_t = 0.1)]
    conformal_alpha: f64,
    /// Poses sampled from the conformal sets per detection.
    #[arg(long, default_value_t = 50)]
    conformal_poses: usize,
    /// Keypoints with confidence above this take part in PnP.
    #[arg(long, default_value_t = 0.3)]
    min_confidence: f64,
    /// PnP RANSAC inlier threshold, px.
    #[arg(long, default_value_t = 8.0)]
    reprojection_px: f64,
    /// Weights of the keypoints in PnP: `binary` (1 each, the paper) or `confidence`.
    #[arg(long, default_value = "binary", value_parser = ["binary", "confidence"])]
    pnp_weights: String,
    /// Also run Meta Pose-Full (render at the pose, network on the render, mask consistency;
    /// needs a model with a mask output and the dataset's meshes in `<dataset>/models`).
    #[arg(long)]
    full: bool,
}

/// The records of one split: from the cache in `report/<name>.jsonl` when its key matches,
/// else from running the pipeline (and then cached).
fn split_records(
    args: &Args,
    split: &str,
    name: &str,
    pipeline: &mut Pipeline,
) -> anyhow::Result<Vec<Record>> {
    let dataset = BopDataset::open(&args.dataset, split)?;
    let mut files = pipeline.network().card().files(&args.model);
    if pipeline.full_enabled() {
        // Meta Pose-Full renders the dataset's meshes.
        let models = args.dataset.join("models");
        let mut meshes: Vec<PathBuf> = std::fs::read_dir(&models)
            .with_context(|| format!("listing {}", models.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        meshes.sort();
        files.extend(meshes);
    }
    let mut run = BTreeMap::from([
        (
            "box_centre_noise".to_string(),
            format!("{:?}", args.box_centre_noise),
        ),
        (
            "box_scale_noise".to_string(),
            format!("{:?}", args.box_scale_noise),
        ),
        ("seed".to_string(), args.seed.to_string()),
        ("max_images".to_string(), format!("{:?}", args.max_images)),
        ("full".to_string(), pipeline.full_enabled().to_string()),
    ]);
    for (object, digest) in pipeline.detector_digests() {
        run.insert(format!("detector.{object}"), digest);
    }
    let key = CacheKey::new(
        &args.dataset,
        split,
        &files,
        pipeline.config().fingerprint(),
        run,
    )?;
    let cache = RecordsCache::new(&args.report);
    let lookup = if args.fresh {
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
    let noise = (args.box_centre_noise > 0.0 || args.box_scale_noise > 0.0).then_some(BoxNoise {
        centre_sigma: args.box_centre_noise,
        scale_sigma: args.box_scale_noise,
        seed: args.seed,
    });
    let mut total = 0usize;
    for &id in dataset.scene_ids() {
        total += dataset.scene(id)?.camera.len();
    }
    let total = total.min(args.max_images.unwrap_or(usize::MAX));
    let bar = indicatif::ProgressBar::new(total as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} images {per_sec} eta {eta} {msg}",
        )
        .expect("valid template"),
    );
    bar.set_message(split.to_string());
    let mut out = Vec::new();
    run_dataset_with(
        &dataset,
        pipeline,
        &DatasetRun {
            noise,
            max_images: args.max_images,
        },
        |recs, images| {
            out.extend(recs);
            bar.set_position(images as u64);
            bar.set_message(format!("{split}: {} detections", out.len()));
        },
    )?;
    bar.finish();
    cache.store(name, &key, &out)?;
    Ok(out)
}

/// Runs the evaluation.
pub fn run(args: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.report)
        .with_context(|| format!("creating {}", args.report.display()))?;
    let network = KeypointNetwork::load(&args.model, args.threads)?;
    let card = network.card().clone();
    let defaults = PipelineConfig::default();
    let config = PipelineConfig {
        min_confidence: args.min_confidence,
        pnp_weights: if args.pnp_weights == "confidence" {
            PnpWeights::Confidence
        } else {
            PnpWeights::Binary
        },
        pnp: PnpParams {
            reprojection_px: args.reprojection_px,
            ..defaults.pnp
        },
        ..defaults
    };
    let mut pipeline = Pipeline::new(network, config);
    let model_kp = model_keypoints(&card.objects);
    let crop = CropScale {
        factor: card.crop.factor,
        grid: card.output.width,
    };
    if args.calibration_split == args.split {
        anyhow::bail!(
            "--calibration-split must differ from --split (the calibration is held apart)"
        );
    }
    // The calibration split needs keypoints only: it runs before Meta Pose-Full is switched on.
    let calibration = if args.dataset.join(&args.calibration_split).is_dir() {
        let recs = split_records(&args, &args.calibration_split, "calibration", &mut pipeline)?;
        Some(calibrate(&recs, &model_kp, crop, args.conformal_alpha)?)
    } else {
        tracing::warn!(
            split = %args.calibration_split,
            "no calibration split: the conformal baseline is left out"
        );
        None
    };
    if args.full {
        let checker = RenderChecker::new(&args.dataset.join("models"), &card)
            .context("Meta Pose-Full needs a renderer (launch-free-scripts/env-render.sh)")?;
        pipeline.enable_full(checker)?;
    }
    let mut records = split_records(&args, &args.split, "records", &mut pipeline)?;
    let mut extras = ReportExtras::default();
    if let Some(calibrations) = calibration {
        let sampling = Sampling {
            poses: args.conformal_poses,
            min_confidence: pipeline.config().min_confidence,
            pnp: pipeline.config().pnp,
            seed: args.seed,
        };
        let summary = annotate(
            &mut records,
            &model_kp,
            &calibrations,
            crop,
            &sampling,
            &format!("{} ({})", args.dataset.display(), args.calibration_split),
        );
        tracing::info!(
            coverage = summary.coverage,
            alpha = args.conformal_alpha,
            "conformal sets"
        );
        extras.conformal = Some(summary);
    }
    extras.runtime = runtime_table(&records);
    let settings = ProtocolSettings {
        taus_deg: args.tau.clone(),
        folds: args.folds,
        seed: args.seed,
    };
    let (_, md) = write_report_folder(
        &args.report,
        &format!("{} ({})", args.dataset.display(), args.split),
        &mut records,
        &model_kp,
        &settings,
        extras,
    )?;
    print!("{md}");
    Ok(())
}
