//! `metapose eval`: the pipeline over a BOP dataset (records cached), the paper's protocol for
//! every method, and the report (`report.json`, `report.md`, `records.jsonl`); or, with
//! `--records`, the protocol and report over the merged records of replayed bags.

use std::path::{Path, PathBuf};

use anyhow::Context;
use metapose::frontend::config::FrontendConfig;
use metapose::frontend::dataset::BoxNoise;
use metapose::frontend::evaluation::{self, EvalConfig, MergedConfig};
use metapose::keypoints::{KeypointNetwork, ModelCard};
use metapose::pipeline::Pipeline;

use super::config::{Override, PipelineArgs};

/// Arguments of `metapose eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// BOP dataset root (holding `<split>/` and `models/`).
    #[arg(long, required_unless_present = "records", conflicts_with = "records")]
    dataset: Option<PathBuf>,
    /// Instead of a dataset: records files of replayed bags (`metapose replay --records`), or
    /// glob patterns of them (`'fleet/*.jsonl'`); the report covers their union, the same in
    /// any order. Translation rows take the objects' diameters and meshes from `--models`.
    #[arg(long, num_args = 1..)]
    records: Vec<String>,
    /// With `--records`: the BOP models folder (models_info.json, obj_<id:06>.ply) for the
    /// translation rows.
    #[arg(long, default_value = "models", requires = "records")]
    models: PathBuf,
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
    /// Confidence of the risk gate assessed on the calibration split (the node's
    /// `gate_confidence`; default 0.95).
    #[arg(long)]
    gate_confidence: Option<f64>,
    /// Leave the risk gate out of the report.
    #[arg(long)]
    no_risk_gate: bool,
    /// A translation error above this share of the object's diameter is a translation failure
    /// (the `metapose-translation` rows; ADD(-S) > 0.1·d is the second label set).
    #[arg(long, default_value_t = 0.1)]
    translation_share: f64,
    /// Leave the translation-failure rows out of the report.
    #[arg(long)]
    no_translation: bool,
    /// Leave the repair of flagged poses out of the report.
    #[arg(long)]
    no_repair: bool,
    /// Leave self-consistency across time out of the report (`metapose-temporal` rows and
    /// the `temporal` block, made by default when the split has camera poses).
    #[arg(long)]
    no_temporal: bool,
    /// Network, PnP and the params file (Meta Pose-Full's meshes are the dataset's
    /// `models/`).
    #[command(flatten)]
    pipeline: PipelineArgs,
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
}

/// Runs the evaluation.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = args.pipeline.config([Override::of(
        "gate_confidence",
        "--gate-confidence",
        args.gate_confidence,
    )])?;
    let Some(dataset) = args.dataset else {
        return merged(&args.records, args.report, &args.models, &config, {
            let share = (!args.no_translation).then_some(args.translation_share);
            (args.tau, args.folds, args.seed, share)
        });
    };
    let network = KeypointNetwork::load(&config.model, config.threads)?;
    let mut pipeline = Pipeline::new(network, config.pipeline_config());
    let eval = EvalConfig {
        dataset,
        split: args.split,
        report: args.report,
        model: config.model.clone(),
        taus_deg: args.tau,
        folds: args.folds,
        seed: args.seed,
        noise: (args.box_centre_noise > 0.0 || args.box_scale_noise > 0.0).then_some(BoxNoise {
            centre_sigma: args.box_centre_noise,
            scale_sigma: args.box_scale_noise,
            seed: args.seed,
        }),
        max_images: args.max_images,
        fresh: args.fresh,
        calibration_split: args.calibration_split,
        conformal_alpha: args.conformal_alpha,
        conformal_poses: args.conformal_poses,
        full: config.full,
        risk_gate: (!args.no_risk_gate).then_some(config.gate_confidence),
        translation_share: (!args.no_translation).then_some(args.translation_share),
        repair: !args.no_repair,
        temporal: !args.no_temporal,
    };
    // One bar per split the pipeline runs on (none for a cache hit).
    let mut bar: Option<(String, indicatif::ProgressBar)> = None;
    let out = evaluation::run(&eval, &mut pipeline, |p| {
        if bar.as_ref().is_none_or(|(split, _)| split != p.split) {
            if let Some((_, done)) = bar.take() {
                done.finish();
            }
            let b = indicatif::ProgressBar::new(p.total as u64).with_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} images {per_sec} eta {eta} {msg}",
                )
                .expect("valid template"),
            );
            bar = Some((p.split.to_string(), b));
        }
        if let Some((_, b)) = &bar {
            b.set_position(p.images as u64);
            b.set_message(format!("{}: {} detections", p.split, p.detections));
        }
    })?;
    if let Some((_, b)) = bar {
        b.finish();
    }
    print!("{}", out.markdown);
    Ok(())
}

/// `eval --records`: expands the patterns, merges the files and writes the report.
fn merged(
    patterns: &[String],
    report: PathBuf,
    models: &Path,
    config: &FrontendConfig,
    (taus_deg, folds, seed, share): (Vec<f64>, usize, u64, Option<f64>),
) -> anyhow::Result<()> {
    let mut files = Vec::new();
    for pattern in patterns {
        let matched: Vec<PathBuf> = glob::glob(pattern)
            .with_context(|| format!("--records {pattern}"))?
            .collect::<Result<_, _>>()?;
        anyhow::ensure!(!matched.is_empty(), "--records {pattern}: no such file");
        files.extend(matched);
    }
    let card = ModelCard::load(&config.model)?;
    let translation = share.and_then(|share| {
        let found = models.join("models_info.json").is_file();
        if !found {
            tracing::warn!(models = %models.display(), "no models_info.json: no translation rows");
        }
        found.then(|| (models.to_path_buf(), share))
    });
    let out = evaluation::run_merged(
        &MergedConfig {
            files,
            report,
            taus_deg,
            folds,
            seed,
            translation,
        },
        &card,
    )?;
    print!("{}", out.markdown);
    Ok(())
}
