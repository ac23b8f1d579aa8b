//! `metapose replay`: a bag through the pipeline the node runs; writes the results bag and,
//! when the bag carries ground truth, the same report folder as `metapose eval`.

use std::path::PathBuf;

use anyhow::Context;
use metapose::bop::read_models_info;
use metapose::eval::records::write_records;
use metapose::eval::report::ProtocolSettings;
use metapose::frontend::dataset::Symmetries;
use metapose::process_stats::{cpu_seconds, peak_rss_mb};
use metapose::replay::{replay, ReplayOptions};

use super::config::{Override, PipelineArgs};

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
    /// Write the bag's evaluation records here (JSON lines, each with the bag's file name and
    /// the detection's stamp; needs ground truth in the bag): `metapose eval --records` merges
    /// those of many bags. Written also when the bag is damaged (the records before the damage).
    #[arg(long)]
    records: Option<PathBuf>,
    /// Network, PnP and the params file.
    #[command(flatten)]
    pipeline: PipelineArgs,
    /// Folder of the failure detectors, `<object>.yaml` (the node's `detectors`; default
    /// config/detectors).
    #[arg(long)]
    detectors: Option<PathBuf>,
    /// τ of the live verdicts, degrees (the node's `tau_deg`; default 5).
    #[arg(long, visible_alias = "tau-deg")]
    verdict_tau: Option<f64>,
    /// A threshold on one object's failure probability replacing its trained t*, `OBJECT=P`
    /// (the node's `thresholds.<object>`); repeat for more objects.
    #[arg(long, value_parser = parse_threshold)]
    threshold: Vec<(String, f64)>,
    /// Thresholds τ of the report, degrees.
    #[arg(long, default_value = "5,10", value_delimiter = ',')]
    tau: Vec<f64>,
    /// Cross-validation folds of the report.
    #[arg(long, default_value_t = 5)]
    folds: usize,
    /// Seed of the report's folds.
    #[arg(long, default_value_t = 0)]
    seed: u64,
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
    /// Largest stamp difference between an image and its detections, ms (the node's
    /// `slop_ms`; default 5).
    #[arg(long)]
    slop_ms: Option<f64>,
    /// Do not write overlay images.
    #[arg(long)]
    no_overlays: bool,
    /// Least stamp time between two re-estimation requests for one object, s (the node's
    /// `reestimate_cooldown_s`; default 1).
    #[arg(long, visible_alias = "reestimate-cooldown-s")]
    reestimate_cooldown: Option<f64>,
    /// Who reaches the accepted topic: accepted_only or allow_no_detector (the node's
    /// `gate_policy`; default accepted_only).
    #[arg(long)]
    gate_policy: Option<String>,
    /// The risk gate: largest failure rate among accepted poses (the node's `gate_risk`;
    /// default 0 = off).
    #[arg(long)]
    gate_risk: Option<f64>,
    /// Probability with which the risk gate's bound holds (the node's `gate_confidence`;
    /// default 0.95).
    #[arg(long)]
    gate_confidence: Option<f64>,
    /// Repair of flagged poses: off or geometric (the node's `repair`; default off).
    #[arg(long)]
    repair: Option<String>,
    /// A repair hypothesis must score at most this multiple of the flagged pose's failure
    /// probability (the node's `repair_max_ratio`; default 0.5).
    #[arg(long)]
    repair_max_ratio: Option<f64>,
    /// Verdicts on the rotation detector alone, even where a translation detector exists
    /// (the node's `gate_translation: false`).
    #[arg(long)]
    no_gate_translation: bool,
    /// Folder of the objects' meshes `obj_<id:06>.ply` for `--full` (the node's `meshes`;
    /// default models).
    #[arg(long)]
    meshes: Option<PathBuf>,
    /// Read an external segmenter's label images from --masks-topic for `--full` (the node's
    /// `masks`).
    #[arg(long)]
    masks: bool,
    /// Topic of the segmenter's label images (sensor_msgs/Image mono8/mono16).
    #[arg(long, default_value = "/segmentation")]
    masks_topic: String,
}

fn parse_threshold(s: &str) -> Result<(String, f64), String> {
    let (object, p) = s
        .split_once('=')
        .filter(|(o, _)| !o.is_empty())
        .ok_or_else(|| format!("{s:?} is not OBJECT=P"))?;
    let p = p.parse().map_err(|e| format!("{s:?}: {e}"))?;
    Ok((object.to_string(), p))
}

/// Runs the replay.
pub fn run(args: Args) -> anyhow::Result<()> {
    let thresholds = args.threshold.iter().map(|(object, p)| {
        Some(Override {
            name: format!("thresholds.{object}"),
            flag: "--threshold",
            value: (*p).into(),
        })
    });
    let config = args.pipeline.config(
        [
            Override::path("detectors", "--detectors", &args.detectors),
            Override::of("tau_deg", "--verdict-tau", args.verdict_tau),
            Override::of("slop_ms", "--slop-ms", args.slop_ms),
            Override::of(
                "reestimate_cooldown_s",
                "--reestimate-cooldown",
                args.reestimate_cooldown,
            ),
            Override::of("gate_policy", "--gate-policy", args.gate_policy.clone()),
            Override::of("gate_risk", "--gate-risk", args.gate_risk),
            Override::of("gate_confidence", "--gate-confidence", args.gate_confidence),
            Override::of("repair", "--repair", args.repair.clone()),
            Override::of(
                "repair_max_ratio",
                "--repair-max-ratio",
                args.repair_max_ratio,
            ),
            Override::of(
                "gate_translation",
                "--no-gate-translation",
                args.no_gate_translation.then_some(false),
            ),
            Override::path("meshes", "--meshes", &args.meshes),
            Override::of("masks", "--masks", args.masks.then_some(true)),
        ]
        .into_iter()
        .chain(thresholds),
    )?;
    let mut pipeline = config.load_pipeline()?;
    let card = pipeline.network().card().clone();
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
        records: args.report.is_some() || args.records.is_some(),
        ..ReplayOptions::from_config(&config)
    };
    options.topics.masks = args.masks_topic.clone();
    options.topics.image = args.image_topic.clone();
    options.topics.image_compressed = args.compressed_topic.clone();
    options.topics.camera_info = args.camera_info_topic.clone();
    options.topics.detections = args.detections_topic.clone();
    options.topics.ground_truth = args.ground_truth_topic.clone();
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
    if let Some(path) = &args.records {
        let name = args
            .bag
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| args.bag.display().to_string());
        for r in &mut out.records {
            r.bag = Some(name.clone());
        }
        write_records(path, &out.records)
            .with_context(|| format!("--records {}", path.display()))?;
        if out.records.is_empty() {
            tracing::warn!(path = %path.display(), "the bag has no ground truth for its detections: no records");
        }
    }
    if let Some(dir) = &args.report {
        let settings = ProtocolSettings {
            taus_deg: args.tau.clone(),
            folds: args.folds,
            seed: args.seed,
        };
        match out.write_report(dir, &args.bag.display().to_string(), &card, &settings)? {
            Some(headline) => eprint!("{headline}"),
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
