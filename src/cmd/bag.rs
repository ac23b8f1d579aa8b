//! `metapose bag from-bop`: a BOP dataset as a ROS 2 bag (images, camera info, simulated
//! detections, ground truth), the input `metapose replay` and Foxglove read.

use std::path::PathBuf;

use metapose::bag::from_bop::{write_bag, FromBopOptions};
use metapose::bop::boxes::BoxNoise;
use metapose::bop::BopDataset;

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
    /// Frame rate of the stamps, Hz.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        BagCommand::FromBop(a) => from_bop(a),
    }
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
