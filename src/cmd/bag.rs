//! `metapose bag from-bop`: a BOP dataset as a ROS 2 bag (images, camera info, simulated
//! detections, ground truth), the input `metapose replay` and Foxglove read; `metapose bag
//! play|record`: bags to and from live DDS traffic.

use std::path::PathBuf;

use metapose::bag::from_bop::{write_bag, FromBopOptions};
use metapose::bop::boxes::BoxNoise;
use metapose::bop::BopDataset;
use metapose::live::dds::DdsOptions;
use metapose::live::play::PlayOptions;
use metapose::live::record::{node_output_topics, RecordOptions};

/// Arguments of `metapose bag`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: BagCommand,
}

#[derive(clap::Subcommand, Debug)]
enum BagCommand {
    /// Write a BOP dataset as an MCAP bag.
    FromBop(FromBopArgs),
    /// Publish a bag's messages over DDS at the recorded rate (like `ros2 bag play`).
    Play(PlayArgs),
    /// Record topics from DDS into an MCAP bag (like `ros2 bag record`).
    Record(RecordArgs),
}

#[derive(clap::Args, Debug)]
struct PlayArgs {
    /// The bag to play.
    bag: PathBuf,
    /// Speed factor on the recorded timing.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Only these topics (repeat or comma-separate; default: all).
    #[arg(long, value_delimiter = ',')]
    topics: Vec<String>,
    /// Wait up to this long for subscribers on every topic before the first message, s.
    #[arg(long, default_value_t = 0.0)]
    wait_for_subscribers: f64,
    /// Talk on 127.0.0.1 only.
    #[arg(long)]
    loopback_only: bool,
}

#[derive(clap::Args, Debug)]
struct RecordArgs {
    /// The bag to write.
    #[arg(long, short)]
    out: PathBuf,
    /// `TOPIC=pkg/msg/Type` to record (repeatable).
    #[arg(long = "topic")]
    topics: Vec<String>,
    /// Also record the output topics of the node with this fully qualified name.
    #[arg(long, default_value = "/metapose")]
    node: Option<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Stop once this many seconds pass without a message (after the first).
    #[arg(long)]
    idle_exit: Option<f64>,
    /// Talk on 127.0.0.1 only.
    #[arg(long)]
    loopback_only: bool,
}

#[derive(clap::Args, Debug)]
struct FromBopArgs {
    /// BOP dataset root (holding `<split>/` and `models/`).
    #[arg(long)]
    dataset: PathBuf,
    /// Split to convert.
    #[arg(long, default_value = "test")]
    split: String,
    /// The bag to write.
    #[arg(long)]
    out: PathBuf,
    /// JPEG images (sensor_msgs/CompressedImage) instead of raw rgb8.
    #[arg(long)]
    compressed: bool,
    /// Also write the detections' visible masks as an external segmenter's label images
    /// (mono16 on /segmentation; label i+1 = detection i).
    #[arg(long)]
    masks: bool,
    /// Centre noise of the simulated 2D detector, fraction of the box size (0 = GT boxes).
    #[arg(long, default_value_t = 0.05)]
    box_centre_noise: f64,
    /// Log-scale noise of the simulated 2D detector (0 = GT boxes).
    #[arg(long, default_value_t = 0.05)]
    box_scale_noise: f64,
    /// Seed of the box noise (the same boxes as `metapose eval --seed`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Convert only the first N images.
    #[arg(long)]
    max_images: Option<usize>,
    /// Convert only these scenes (BOP scene ids, comma-separated; all by default).
    #[arg(long, value_delimiter = ',')]
    scenes: Vec<u32>,
    /// Frame rate of the stamps, Hz.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        BagCommand::FromBop(a) => from_bop(a),
        BagCommand::Play(a) => play(a),
        BagCommand::Record(a) => record(a),
    }
}

fn play(a: PlayArgs) -> anyhow::Result<()> {
    let options = PlayOptions {
        rate: a.rate,
        topics: a.topics,
        wait_for_subscribers_s: a.wait_for_subscribers,
        dds: DdsOptions::from_env(a.loopback_only)?,
    };
    let summary = metapose::live::play::play(&a.bag, &options)?;
    println!("{}", serde_json::to_string(&summary)?);
    if let Some(damage) = &summary.damage {
        anyhow::bail!("bag damaged: {damage}; played what came before it");
    }
    Ok(())
}

fn record(a: RecordArgs) -> anyhow::Result<()> {
    let mut topics = Vec::new();
    for t in &a.topics {
        let (topic, ty) = t
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--topic {t:?}: expected TOPIC=pkg/msg/Type"))?;
        topics.push((topic.to_string(), ty.to_string()));
    }
    if let Some(node) = a.node.as_deref().filter(|n| !n.is_empty()) {
        topics.extend(node_output_topics(node));
    }
    anyhow::ensure!(
        !topics.is_empty(),
        "nothing to record: give --topic or --node"
    );
    let options = RecordOptions {
        topics,
        duration_s: a.duration,
        idle_exit_s: a.idle_exit,
        dds: DdsOptions::from_env(a.loopback_only)?,
    };
    let summary = metapose::live::record::record(&a.out, &options)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn from_bop(a: FromBopArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.rate_hz > 0.0, "--rate-hz must be positive");
    let dataset = BopDataset::open(&a.dataset, &a.split)?;
    let options = FromBopOptions {
        compressed: a.compressed,
        noise: (a.box_centre_noise > 0.0 || a.box_scale_noise > 0.0).then_some(BoxNoise {
            centre_sigma: a.box_centre_noise,
            scale_sigma: a.box_scale_noise,
            seed: a.seed,
        }),
        period_ns: (1e9 / a.rate_hz).round() as u64,
        max_images: a.max_images,
        scenes: (!a.scenes.is_empty()).then(|| a.scenes.clone()),
        masks: a.masks,
        ..Default::default()
    };
    let bar = indicatif::ProgressBar::new_spinner().with_style(
        indicatif::ProgressStyle::with_template("{spinner} {pos} images {per_sec} {elapsed}")
            .expect("valid template"),
    );
    let summary = write_bag(&dataset, &a.out, &options, |n| bar.set_position(n as u64))?;
    bar.finish_and_clear();
    println!(
        "{}",
        serde_json::json!({
            "bag": a.out.display().to_string(),
            "images": summary.images,
            "detections": summary.detections,
            "instances": summary.instances,
            "bytes": std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0),
        })
    );
    Ok(())
}
