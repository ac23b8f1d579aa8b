//! `metapose replay`: a bag through the pipeline the node runs; writes the results bag and,
//! when the bag carries ground truth, the same report folder as `metapose eval`.

use std::path::PathBuf;

use anyhow::Context;
use metapose::bop::read_models_info;
use metapose::eval::report::ProtocolSettings;
use metapose::frontend::convert::GatePolicy;
use metapose::frontend::dataset::Symmetries;
use metapose::keypoints::{KeypointModel, KeypointNetwork};
use metapose::pipeline::{Pipeline, PipelineConfig};
use metapose::process_stats::{cpu_seconds, peak_rss_mb};
use metapose::render_check::RenderChecker;
use metapose::replay::{replay, ReplayOptions};

/// Arguments of `metapose replay`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The input bag (MCAP).
    bag: PathBuf,
    /// The results bag to write.
    #[arg(long)]
    out: PathBuf,
    /// BOP dataset root of the bag's frames: its `models/models_info.json` gives the object
    /// symmetries (default: the shipped `models/models_info.json`).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Write report.json / report.md / records.jsonl / plots here (needs ground truth in the bag).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Model card of the keypoint network.
    #[arg(long, default_value = "models/keypoints.yaml")]
    model: PathBuf,
    /// Folder of the failure detectors (`<object>.yaml`).
    #[arg(long, default_value = "config/detectors")]
    detectors: PathBuf,
    /// τ of the live verdicts, degrees (the node's `tau_deg`; `--tau-deg` works too).
    #[arg(long, visible_alias = "tau-deg", default_value_t = 5.0)]
    verdict_tau: f64,
    /// Thresholds τ of the report, degrees.
    #[arg(long, default_value = "5,10", value_delimiter = ',')]
    tau: Vec<f64>,
    /// Cross-validation folds of the report.
    #[arg(long, default_value_t = 5)]
    folds: usize,
    /// Seed of the report's folds.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// onnxruntime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Input topics.
    #[arg(long, default_value = "/camera/image_raw")]
    image_topic: String,
    /// Compressed image topic.
    #[arg(long, default_value = "/camera/image_raw/compressed")]
    compressed_topic: String,
    /// Camera info topic.
    #[arg(long, default_value = "/camera/camera_info")]
    camera_info_topic: String,
    /// Detections topic.
    #[arg(long, default_value = "/detections")]
    detections_topic: String,
    /// Ground-truth topic.
    #[arg(long, default_value = "/ground_truth")]
    ground_truth_topic: String,
    /// Largest stamp difference between an image and its detections, ms.
    #[arg(long, default_value_t = 5.0)]
    slop_ms: f64,
    /// Do not write overlay images.
    #[arg(long)]
    no_overlays: bool,
    /// Least stamp time between two re-estimation requests for one object, s (the node's
    /// `reestimate_cooldown_s`).
    #[arg(long, visible_alias = "reestimate-cooldown-s", default_value_t = 1.0)]
    reestimate_cooldown: f64,
    /// Who reaches the accepted topic: accepted_only or allow_no_detector (the node's
    /// `gate_policy`).
    #[arg(long, default_value = "accepted_only")]
    gate_policy: GatePolicy,
    /// Run Meta Pose-Full (the node's `full`): render at the pose, network on the render, mask
    /// consistency; point `--detectors` at detectors trained with `--method metapose-full`.
    #[arg(long)]
    full: bool,
    /// Folder of the objects' meshes `obj_<id:06>.ply` (the node's `meshes`).
    #[arg(long, default_value = "models")]
    meshes: PathBuf,
    /// Read an external segmenter's label images from --masks-topic for `--full` (the node's
    /// `masks`).
    #[arg(long)]
    masks: bool,
    /// Topic of the segmenter's label images (sensor_msgs/Image mono8/mono16).
    #[arg(long, default_value = "/segmentation")]
    masks_topic: String,
}

/// Runs the replay.
pub fn run(args: Args) -> anyhow::Result<()> {
    let network = KeypointNetwork::load(&args.model, args.threads)?;
    let card = network.card().clone();
    let mut pipeline = Pipeline::new(
        network,
        PipelineConfig {
            tau_deg: args.verdict_tau,
            ..Default::default()
        },
    );
    if args.full {
        let checker = RenderChecker::new(&args.meshes, &card)
            .context("--full needs a renderer (launch-free-scripts/env-render.sh)")?;
        pipeline.enable_full(checker)?;
    }
    if args.detectors.is_dir() {
        let n = pipeline.load_detectors(&args.detectors)?;
        tracing::info!(detectors = n, dir = %args.detectors.display(), "failure detectors loaded");
    } else {
        tracing::warn!(dir = %args.detectors.display(), "no detectors: every object is unscored (no_detector)");
    }
    let info = match &args.dataset {
        Some(d) => d.join("models/models_info.json"),
        None => PathBuf::from("models/models_info.json"),
    };
    let symmetries = if info.exists() {
        Symmetries::from_models_info(&read_models_info(&info)?)
    } else {
        tracing::warn!(path = %info.display(), "no models_info.json: symmetry-aware errors equal plain ones");
        Symmetries::default()
    };
    let mut options = ReplayOptions {
        overlays: !args.no_overlays,
        symmetries,
        records: args.report.is_some(),
        gate: args.gate_policy,
        reestimate_cooldown_s: args.reestimate_cooldown,
        masks: args.masks,
        ..Default::default()
    };
    options.topics.masks = args.masks_topic.clone();
    options.topics.image = args.image_topic.clone();
    options.topics.image_compressed = args.compressed_topic.clone();
    options.topics.camera_info = args.camera_info_topic.clone();
    options.topics.detections = args.detections_topic.clone();
    options.topics.ground_truth = args.ground_truth_topic.clone();
    options.sync.slop_ns = (args.slop_ms * 1e6).round() as u64;
    let total = std::fs::metadata(&args.bag)
        .with_context(|| format!("input bag {}", args.bag.display()))?
        .len();
    let bar = indicatif::ProgressBar::new_spinner().with_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} {pos} messages {per_sec} {elapsed} {msg}",
        )
        .expect("valid template"),
    );
    bar.set_message(format!("{} MB", total >> 20));
    let mut out = replay(&args.bag, &args.out, &mut pipeline, &options, |n| {
        bar.set_position(n)
    })?;
    bar.finish_and_clear();
    let s = &out.summary;
    eprintln!(
        "replayed {} messages: {} frames, {} detections {:?}; {:.1} s ({:.2} frames/s), network {:.1} s",
        s.messages_read,
        s.frames,
        s.detections,
        s.statuses,
        s.wall_s,
        s.frames as f64 / s.wall_s.max(1e-9),
        s.network_s
    );
    let mut line = serde_json::to_value(s)?;
    if let Some(mb) = peak_rss_mb() {
        line["peak_rss_mb"] = serde_json::json!(mb);
    }
    if let Some(cpu) = cpu_seconds() {
        // The whole process, model loading included (the summary's cpu_s is the replay's).
        line["process_cpu_s"] = serde_json::json!(cpu);
    }
    println!("{line}");
    if let Some(dir) = &args.report {
        let settings = ProtocolSettings {
            taus_deg: args.tau.clone(),
            folds: args.folds,
            seed: args.seed,
        };
        match out.write_report(dir, &args.bag.display().to_string(), &card, &settings)? {
            Some(md) => eprint!("{md}"),
            None => tracing::warn!("the bag has no ground truth for its detections: no report"),
        }
    }
    if let Some(damage) = &out.summary.damage {
        anyhow::bail!(
            "input bag damaged: {damage}; the results of the {} frames before it are in {}",
            out.summary.frames,
            args.out.display()
        );
    }
    Ok(())
}
