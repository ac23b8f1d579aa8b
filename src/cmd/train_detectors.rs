//! `metapose train-detectors`: trains the Meta Pose failure detector of every object at every τ
//! on the records of an evaluation (`records.jsonl` of `metapose eval`) and writes
//! `<out>/<object>.yaml`, the files the node and the replay load.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use metapose::detector::{Detector, DetectorFile, TrainingInfo};
use metapose::eval::records::read_records;
use metapose::eval::report::Method;
use metapose::keypoints::ModelCard;

/// Arguments of `metapose train-detectors`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// `records.jsonl` written by `metapose eval`.
    #[arg(long)]
    records: PathBuf,
    /// Model card (object names and keypoints).
    #[arg(long, default_value = "models/keypoints.yaml")]
    model: PathBuf,
    /// Thresholds τ on the rotation error, degrees, comma-separated.
    #[arg(long, default_value = "5,10", value_delimiter = ',')]
    tau: Vec<f64>,
    /// Output folder.
    #[arg(long, default_value = "config/detectors")]
    out: PathBuf,
    /// Label with the symmetry-aware rotation error.
    #[arg(long)]
    symmetry_aware: bool,
    /// Features the detectors read: `metapose` (render-free, the default) or `metapose-full`
    /// (render and mask consistency too: the records must come from `metapose eval --full`;
    /// the node loads these with `full: true`).
    #[arg(long, default_value = "metapose")]
    method: String,
}

/// Trains and writes the detectors.
pub fn run(args: Args) -> anyhow::Result<()> {
    let method = match Method::from_name(&args.method) {
        Some(m @ (Method::MetaPose | Method::MetaPoseFull)) => m,
        _ => anyhow::bail!(
            "--method {:?}: the node runs detectors of `metapose` or `metapose-full`",
            args.method
        ),
    };
    let card = ModelCard::load(&args.model)?;
    let records = read_records(&args.records)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut by_object: BTreeMap<u32, Vec<&metapose::eval::records::Record>> = BTreeMap::new();
    for r in records.iter().filter(|r| r.has_pose()) {
        by_object.entry(r.obj_id).or_default().push(r);
    }
    for obj in &card.objects {
        let Some(recs) = by_object.get(&obj.id) else {
            tracing::warn!(object = obj.name, "no scored records: no detector written");
            continue;
        };
        let model = obj.keypoints();
        let rows: Vec<(Vec<f64>, f64)> = recs
            .iter()
            .filter_map(|r| {
                let err = if args.symmetry_aware {
                    r.rot_err_sym_deg
                } else {
                    r.rot_err_deg
                }?;
                Some((method.row(r, &model)?, err))
            })
            .collect();
        let mut file = DetectorFile {
            object: obj.name.clone(),
            detectors: Vec::new(),
        };
        for &tau in &args.tau {
            let x: Vec<Vec<f64>> = rows.iter().map(|(f, _)| f.clone()).collect();
            let y: Vec<bool> = rows.iter().map(|(_, e)| *e > tau).collect();
            let info = TrainingInfo {
                dataset: args.records.display().to_string(),
                split: if args.symmetry_aware {
                    "all records, symmetry-aware labels"
                } else {
                    "all records"
                }
                .into(),
                samples: y.len(),
                failures: y.iter().filter(|&&l| l).count(),
            };
            match Detector::train(&obj.name, tau, method.columns(model.len()), &x, &y, info) {
                Ok(d) => file.detectors.push(d),
                Err(e) => {
                    tracing::warn!(object = obj.name, tau, error = %e, "detector not trained")
                }
            }
        }
        let path = args.out.join(format!("{}.yaml", obj.name));
        file.save(&path)?;
        println!(
            "{}: {} samples, τ = {:?} → {}",
            obj.name,
            rows.len(),
            args.tau,
            path.display()
        );
    }
    Ok(())
}
