//! The report folder: `report.json`, `report.md`, `records.jsonl` and the plots, written from a
//! set of records. `metapose eval` and `metapose replay` both end here, so a dataset and a bag
//! of the same frames give reports in one format by one code path.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::accuracy::{accuracy_by_occlusion, accuracy_markdown};
use super::analysis::{
    by_visibility, sample_efficiency_all, visibility_markdown, EfficiencySettings,
};
use super::conformal::{conformal_markdown, ConformalSummary};
use super::plots::{plots_markdown, write_plots};
use super::records::{write_records, Record};
use super::repair::{repair_markdown, RepairSettings};
use super::report::{evaluate, markdown, Assessments, ProtocolSettings, Report};
use super::risk_gate::risk_gate_markdown;
use super::runtime::{runtime_markdown, RuntimeTable};
use super::translation::TranslationTruth;

/// A report folder could not be written.
#[derive(Debug, thiserror::Error)]
pub enum FolderError {
    /// A file could not be written.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Records or plots failed.
    #[error("{0}")]
    Other(String),
}

/// Median of the positive values (NaN when there are none).
fn median_positive(mut v: Vec<f64>) -> f64 {
    v.retain(|x| *x > 0.0);
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median per-stage timings of the records, µs (`keypoints_per_crop`, `pnp`, `features`,
/// `detector`).
pub fn median_timings(records: &[Record]) -> BTreeMap<String, f64> {
    ["keypoints_per_crop", "pnp", "features", "detector"]
        .into_iter()
        .map(|name| {
            let v = records
                .iter()
                .filter_map(|r| r.timing_us.get(name).copied())
                .collect();
            (name.to_string(), median_positive(v))
        })
        // A stage no record timed (merged fleet records carry no timings) is left out.
        .filter(|(_, v)| v.is_finite())
        .collect()
}

/// What a report holds beyond the protocol's tables, from steps that only some front ends run.
#[derive(Debug, Clone, Default)]
pub struct ReportExtras {
    /// The conformal baseline's calibration and coverage (its features are in the records).
    pub conformal: Option<ConformalSummary>,
    /// Per-image runtime of each method, measured in one run.
    pub runtime: Option<RuntimeTable>,
    /// Records of a calibration split apart from the evaluated one, and the confidence of the
    /// risk gate assessed on them (`Report::risk_gate`).
    pub risk_gate: Option<(Vec<Record>, f64)>,
    /// The objects' geometry for the translation-failure rows.
    pub translation: Option<TranslationTruth>,
    /// Repair flagged poses as the pipeline's PnP would.
    pub repair: Option<RepairSettings>,
    /// The tracker's run over the records and how to assess the gates along its tracks.
    pub temporal: Option<(super::temporal::Tracking, super::report::TemporalAssessment)>,
}

/// Runs the protocol on `records` (folds and predictions are written into them) and writes the
/// report folder; returns the report and its Markdown.
///
/// # Errors
/// [`FolderError`] when a file cannot be written.
pub fn write_report_folder(
    dir: &Path,
    dataset: &str,
    records: &mut [Record],
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    settings: &ProtocolSettings,
    extras: ReportExtras,
) -> Result<(Report, String), FolderError> {
    let io = |path: PathBuf| move |source| FolderError::Io { path, source };
    std::fs::create_dir_all(dir).map_err(io(dir.to_path_buf()))?;
    let timing = median_timings(records);
    let assessments = Assessments {
        risk_gate: extras
            .risk_gate
            .as_ref()
            .map(|(records, confidence)| (records.as_slice(), *confidence)),
        translation: extras.translation.as_ref(),
        repair: extras.repair,
        temporal: extras.temporal.as_ref().map(|(t, a)| (t, *a)),
    };
    let mut report = evaluate(
        dataset,
        records,
        model_keypoints,
        settings,
        timing,
        assessments,
    );
    report.conformal = extras.conformal;
    report.runtime = extras.runtime;
    report.visibility = settings
        .taus_deg
        .iter()
        .map(|&t| by_visibility(records, t))
        .collect();
    report.sample_efficiency = sample_efficiency_all(
        records,
        model_keypoints,
        settings,
        &EfficiencySettings::default(),
    );
    let files = write_plots(dir, records, &report, &report.sample_efficiency)
        .map_err(|e| FolderError::Other(format!("plots: {e}")))?;
    let accuracy = accuracy_by_occlusion(records, model_keypoints);
    let mut md = format!(
        "{}\n{}\n{}\n",
        markdown(&report),
        accuracy_markdown(&accuracy),
        visibility_markdown(&report.visibility),
    );
    if let Some(c) = &report.conformal {
        md.push_str(&conformal_markdown(c));
        md.push('\n');
    }
    md.push_str(&repair_markdown(&report.repair));
    md.push_str(&risk_gate_markdown(&report.risk_gate));
    if let Some(t) = &report.runtime {
        md.push_str(&runtime_markdown(t));
        md.push('\n');
    }
    md.push_str(&plots_markdown(dir, &files));
    report.accuracy = accuracy;
    let json = serde_json::to_string_pretty(&report)
        .map_err(|e| FolderError::Other(format!("report.json: {e}")))?;
    let path = dir.join("report.json");
    std::fs::write(&path, json).map_err(io(path.clone()))?;
    let path = dir.join("report.md");
    std::fs::write(&path, &md).map_err(io(path.clone()))?;
    write_records(&dir.join("records.jsonl"), records)
        .map_err(|e| FolderError::Other(format!("records.jsonl: {e}")))?;
    Ok((report, md))
}

/// Each card object's keypoints by BOP id, as the protocol wants them.
pub fn model_keypoints(
    objects: &[crate::keypoints::card::CardObject],
) -> BTreeMap<u32, (String, Vec<Vector3<f64>>)> {
    objects
        .iter()
        .map(|o| (o.id, (o.name.clone(), o.keypoints())))
        .collect()
}
