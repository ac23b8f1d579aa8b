//! `metapose train-detectors`: trains the Meta Pose failure detector of every object at every τ
//! on the records of an evaluation (`records.jsonl` of `metapose eval`) and writes
//! `<out>/<object>.yaml`, the files the node and the replay load; with `--models-info`, also
//! each object's translation detector, and its tracking geometry with `metapose-temporal`
//! detectors when the records carry temporal features (for `fixed_frame`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use metapose::bop::{read_models_info, ModelInfo};
use metapose::detector::{
    Detector, DetectorFile, TemporalDetectors, TrainingInfo, TranslationDetector,
};
use metapose::eval::records::{read_records, Record};
use metapose::eval::report::Method;
use metapose::eval::temporal::objects_from_models_info;
use metapose::geometry::Symmetry;
use metapose::keypoints::card::CardObject;
use metapose::keypoints::ModelCard;
use nalgebra::Vector3;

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
    /// `records.jsonl` of a split that is neither the training records' nor a test split
    /// (`metapose eval --split calib …`): each detector keeps its probabilities on these poses,
    /// from which the risk gate (`gate_risk`) picks its threshold.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Features the detectors read: `metapose` (render-free, the default) or `metapose-full`
    /// (render and mask consistency too: the records must come from `metapose eval --full`;
    /// the node loads these with `full: true`).
    #[arg(long, default_value = "metapose")]
    method: String,
    /// BOP `models_info.json` of the objects (their diameters): also train each object's
    /// translation detector, labelled by the translation error against
    /// `--translation-share` · diameter (the node's verdict then needs it to pass as well).
    #[arg(long)]
    models_info: Option<PathBuf>,
    /// The translation detector's label: translation error above this share of the diameter.
    #[arg(long, default_value_t = 0.1)]
    translation_share: f64,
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
    let calibration = match &args.calibration {
        Some(path) => read_records(path)?,
        None => Vec::new(),
    };
    if !(args.translation_share > 0.0 && args.translation_share.is_finite()) {
        anyhow::bail!(
            "--translation-share must be > 0, got {}",
            args.translation_share
        );
    }
    let infos = match &args.models_info {
        Some(path) => Some(read_models_info(path)?),
        None => None,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    for obj in &card.objects {
        let model = obj.keypoints();
        let rows = labelled_rows(&records, obj.id, method, &model, args.symmetry_aware);
        if rows.is_empty() {
            tracing::warn!(object = obj.name, "no scored records: no detector written");
            continue;
        }
        let held_out = labelled_rows(&calibration, obj.id, method, &model, args.symmetry_aware);
        let mut file = DetectorFile {
            object: obj.name.clone(),
            detectors: per_tau(&args, obj, method, &rows, &held_out),
            translation: None,
            temporal: None,
        };
        if let Some(infos) = &infos {
            match infos.get(&obj.id) {
                Some(info) => {
                    file.translation =
                        translation_detector(&args, &records, &calibration, obj, info.diameter);
                }
                None => tracing::warn!(
                    object = obj.name,
                    "not in models_info: no translation detector"
                ),
            }
        }
        if let (Some(info), Method::MetaPose) =
            (infos.as_ref().and_then(|i| i.get(&obj.id)), method)
        {
            file.temporal = Some(temporal_detectors(&args, &records, &calibration, obj, info));
        }
        let path = args.out.join(format!("{}.yaml", obj.name));
        file.save(&path)?;
        println!(
            "{}: {} samples, {} calibration, τ = {:?} → {}",
            obj.name,
            rows.len(),
            held_out.len(),
            args.tau,
            path.display()
        );
    }
    Ok(())
}

/// The translation detector of one object (`None`, logged, when it cannot be trained).
fn translation_detector(
    args: &Args,
    records: &[Record],
    calibration: &[Record],
    obj: &metapose::keypoints::CardObject,
    diameter_mm: f64,
) -> Option<TranslationDetector> {
    let model = obj.keypoints();
    let limit_mm = args.translation_share * diameter_mm;
    let rows = |records: &[Record]| -> (Vec<Vec<f64>>, Vec<bool>) {
        records
            .iter()
            .filter(|r| r.obj_id == obj.id)
            .filter_map(|r| Some((r.translation_features(&model)?, r.trans_err_mm? > limit_mm)))
            .unzip()
    };
    let (x, y) = rows(records);
    let info = TrainingInfo {
        dataset: args.records.display().to_string(),
        split: format!(
            "all records, translation error > {} · diameter",
            args.translation_share
        ),
        samples: y.len(),
        failures: y.iter().filter(|&&l| l).count(),
    };
    let columns = Method::MetaPoseTranslation.columns(model.len());
    let mut detector = match Detector::train(&obj.name, 0.0, columns, &x, &y, info) {
        Ok(d) => d,
        Err(e) => {
            tracing::warn!(object = obj.name, error = %e, "translation detector not trained");
            return None;
        }
    };
    if let Some(path) = &args.calibration {
        let (x, y) = rows(calibration);
        detector.calibrate(&path.display().to_string(), &x, &y);
    }
    Some(TranslationDetector {
        share_of_diameter: args.translation_share,
        diameter_mm,
        detector,
    })
}

/// One detector of `method` per τ of `args` on `rows` (feature row, rotation error), calibrated
/// on `held_out` when `--calibration` is given; a τ that cannot be trained is logged.
fn per_tau(
    args: &Args,
    obj: &CardObject,
    method: Method,
    rows: &[(Vec<f64>, f64)],
    held_out: &[(Vec<f64>, f64)],
) -> Vec<Detector> {
    let mut out = Vec::new();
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
        let columns = method.columns(obj.keypoints().len());
        match Detector::train(&obj.name, tau, columns, &x, &y, info) {
            Ok(mut d) => {
                if let Some(path) = &args.calibration {
                    let x: Vec<Vec<f64>> = held_out.iter().map(|(f, _)| f.clone()).collect();
                    let y: Vec<bool> = held_out.iter().map(|(_, e)| *e > tau).collect();
                    d.calibrate(&path.display().to_string(), &x, &y);
                }
                out.push(d)
            }
            Err(e) => {
                tracing::warn!(object = obj.name, method = method.name(), tau, error = %e, "detector not trained")
            }
        }
    }
    out
}

/// The object's tracking geometry (from `models_info.json`) and its `metapose-temporal`
/// detectors, trained on the records' temporal features (none, logged, when the records have
/// none: their split had no camera poses or `eval --no-temporal` made them).
fn temporal_detectors(
    args: &Args,
    records: &[Record],
    calibration: &[Record],
    obj: &CardObject,
    info: &ModelInfo,
) -> TemporalDetectors {
    let model = obj.keypoints();
    let method = Method::MetaPoseTemporal;
    let rows = labelled_rows(records, obj.id, method, &model, args.symmetry_aware);
    let held_out = labelled_rows(calibration, obj.id, method, &model, args.symmetry_aware);
    if rows.is_empty() {
        tracing::warn!(
            object = obj.name,
            "records without temporal features: tracking geometry only"
        );
    }
    let geometry = objects_from_models_info(&BTreeMap::from([(obj.id, info.clone())]))
        .remove(&obj.id)
        .expect("the object just given");
    TemporalDetectors {
        diameter_mm: info.diameter,
        bbox_min_mm: [info.min_x, info.min_y, info.min_z],
        bbox_size_mm: [info.size_x, info.size_y, info.size_z],
        symmetries: geometry
            .symmetries
            .iter()
            .map(Symmetry::to_bop_4x4)
            .collect(),
        detectors: if rows.is_empty() {
            Vec::new()
        } else {
            per_tau(args, obj, method, &rows, &held_out)
        },
    }
}

/// The feature rows of one object's posed records, with the rotation error each is labelled
/// by (degrees; symmetry-aware when asked).
fn labelled_rows(
    records: &[Record],
    obj_id: u32,
    method: Method,
    model: &[Vector3<f64>],
    symmetry_aware: bool,
) -> Vec<(Vec<f64>, f64)> {
    records
        .iter()
        .filter(|r| r.obj_id == obj_id && r.has_pose())
        .filter_map(|r| {
            let err = if symmetry_aware {
                r.rot_err_sym_deg
            } else {
                r.rot_err_deg
            }?;
            Some((method.row(r, model)?, err))
        })
        .collect()
}
