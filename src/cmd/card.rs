//! `metapose card`: writes the model card of a user's own keypoint network from its ONNX graph
//! and an objects file (`card write`), and checks a card against its network (`card check`):
//! shapes, names, the file's SHA-256 and one batched inference.

use std::path::PathBuf;

use anyhow::{bail, Context};
use metapose::digest::file_sha256;
use metapose::keypoints::card_writer::{card_yaml, CardSettings, ObjectsFile};
use metapose::keypoints::network::graph_tensors;
use metapose::keypoints::{CropRequest, KeypointModel, KeypointNetwork, RgbView};

/// Arguments of `metapose card`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    action: Action,
}

#[derive(clap::Subcommand, Debug)]
enum Action {
    /// Write a model card (YAML) beside an ONNX keypoint network.
    Write(WriteArgs),
    /// Check a model card against its network: shapes, names, SHA-256, one inference.
    Check(CheckArgs),
}

#[derive(clap::Args, Debug)]
struct WriteArgs {
    /// The network (ONNX): one N×3×H×W float input (an RGB crop), one N×K×h×w heatmap output.
    #[arg(long)]
    onnx: PathBuf,
    /// The objects, in channel order: `objects: [{id, name, keypoints_mm: [[x, y, z], …]}]`
    /// (BOP ids, model frame, mm), as models/objects.yaml.
    #[arg(long)]
    objects: PathBuf,
    /// BOP models_info.json: each object's bounding box (for 3-D boxes and markers).
    #[arg(long)]
    models_info: Option<PathBuf>,
    /// The card to write (default: the ONNX path with .yaml); it must sit beside the ONNX file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The input tensor, when the graph has several.
    #[arg(long)]
    input: Option<String>,
    /// The heatmap output, when the graph has several N×C×H×W outputs.
    #[arg(long)]
    output: Option<String>,
    /// Crop side over the detection box's longer side.
    #[arg(long, default_value_t = 1.25)]
    crop_factor: f64,
    /// Normalisation mean of v / 255 per RGB channel (ImageNet's by default).
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.485, 0.456, 0.406])]
    mean: Vec<f64>,
    /// Normalisation std of v / 255 per RGB channel (ImageNet's by default).
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.229, 0.224, 0.225])]
    std: Vec<f64>,
    /// What the network is (free text for the card).
    #[arg(long, default_value = "a user's keypoint heatmap network")]
    architecture: String,
}

#[derive(clap::Args, Debug)]
struct CheckArgs {
    /// The model card.
    card: PathBuf,
}

/// Runs `card write` or `card check`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::Write(a) => write(a),
        Action::Check(a) => check(a),
    }
}

fn write(a: WriteArgs) -> anyhow::Result<()> {
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.onnx.with_extension("yaml"));
    let onnx_dir = a.onnx.parent().map(|p| p.canonicalize()).transpose()?;
    let out_dir = out
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                ".".as_ref()
            } else {
                p
            }
        })
        .map(|p| p.canonicalize())
        .transpose()?;
    if onnx_dir != out_dir {
        bail!(
            "--out {}: the card must sit beside {} (it names the network by file name)",
            out.display(),
            a.onnx.display()
        );
    }
    let text = std::fs::read_to_string(&a.objects)
        .with_context(|| format!("--objects {}", a.objects.display()))?;
    let objects: ObjectsFile = serde_yaml::from_str(&text)
        .with_context(|| format!("--objects {}", a.objects.display()))?;
    let info = a
        .models_info
        .as_ref()
        .map(|p| {
            metapose::bop::read_models_info(p)
                .with_context(|| format!("--models-info {}", p.display()))
        })
        .transpose()?;
    let (inputs, outputs) =
        graph_tensors(&a.onnx).with_context(|| format!("--onnx {}", a.onnx.display()))?;
    let settings = CardSettings {
        model_file: a
            .onnx
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        onnx_sha256: file_sha256(&a.onnx)?,
        architecture: a.architecture.clone(),
        input: a.input.clone(),
        output: a.output.clone(),
        crop_factor: a.crop_factor,
        mean: [a.mean[0], a.mean[1], a.mean[2]],
        std: [a.std[0], a.std[1], a.std[2]],
    };
    let yaml = card_yaml(
        &inputs,
        &outputs,
        &objects.objects,
        info.as_ref(),
        &settings,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", a.onnx.display()))?;
    std::fs::write(&out, yaml).with_context(|| format!("writing {}", out.display()))?;
    // What was written loads and runs.
    check(CheckArgs { card: out })
}

fn check(a: CheckArgs) -> anyhow::Result<()> {
    let mut net = KeypointNetwork::load(&a.card, 1)?;
    let card = net.card().clone();
    let onnx = a.card.parent().unwrap_or(".".as_ref()).join(&card.model);
    let actual = file_sha256(&onnx)?;
    if let Some(s) = &card.onnx_sha256 {
        if *s != actual {
            bail!(
                "{}: onnx_sha256 {s} but {} has {actual}: the card is not this network's",
                a.card.display(),
                onnx.display()
            );
        }
    }
    // One batched inference: every object once, on a grey image.
    let (w, h) = (640u32, 480u32);
    let image = image::RgbImage::from_pixel(w, h, image::Rgb([128, 128, 128]));
    let requests: Vec<CropRequest> = (0..card.objects.len())
        .map(|object| CropRequest {
            object,
            bbox_px: [200.0, 150.0, 120.0, 100.0],
        })
        .collect();
    let view = RgbView {
        width: w as usize,
        height: h as usize,
        stride: 3 * w as usize,
        data: image.as_raw(),
    };
    let predictions = net.predict(&view, &requests)?;
    for (p, o) in predictions.iter().zip(&card.objects) {
        if p.keypoints_px.len() != o.channel_count {
            bail!(
                "{}: object {} gave {} keypoints, the card says {}",
                a.card.display(),
                o.name,
                p.keypoints_px.len(),
                o.channel_count
            );
        }
    }
    let summary = serde_json::json!({
        "card": a.card.display().to_string(),
        "model": onnx.display().to_string(),
        "onnx_sha256": actual,
        "input": [card.input.name, 3, card.input.height, card.input.width],
        "output": [card.output.name, card.output.channels, card.output.height, card.output.width],
        "objects": card.objects.iter().map(|o| serde_json::json!({"id": o.id, "name": o.name, "keypoints": o.channel_count, "extent": o.extent_mm.is_some()})).collect::<Vec<_>>(),
        "inference": "ok",
    });
    println!("{summary}");
    Ok(())
}
