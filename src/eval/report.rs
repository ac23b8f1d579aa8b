//! The evaluation report: the protocol over records for every method and τ, written as
//! `report.json` (schema in DESIGN.md), `report.md` (the paper's table layout) and
//! `records.jsonl` (with folds and test predictions filled in).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nalgebra::Vector3;
use serde::Serialize;

use super::protocol::{assign_folds, reverse_kfold, ObjectSamples, ResultRow};
use super::records::Record;
use super::repair::{assess as assess_repair, RepairRow, RepairSettings};
use super::risk_gate::{assess, RiskGateRow, RISK_TARGETS};
use super::temporal::{
    assess as assess_gates, consensus_failure_rates, verdicts, ConsensusRate, TemporalBlock,
    Tracking,
};
use super::translation::{TranslationLabels, TranslationTruth};
use crate::conformal::PoseSpread;
use crate::detector::Regularisation;
use crate::features::{
    feature_names, full_feature_names, max_uncertainty, TRANSLATION_FEATURE_NAMES,
};
use crate::temporal::{StabilityGate, TemporalFeatures};

/// A failure-detection method of the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Render-free Meta Pose: d_rel, d_repr, u through the detector.
    MetaPose,
    /// Maximum keypoint uncertainty u* = max(1 − s) through the same detector protocol.
    MaxConfidence,
    /// Conformal keypoint prediction: mean, variance and maximum rotation distance of poses
    /// sampled from the conformal sets (`Record::conformal`).
    Conformal,
    /// Meta Pose-Full: render-free features plus render and mask consistency
    /// (`Record::render`).
    MetaPoseFull,
    /// Render-free Meta Pose with C chosen per object and fold by inner 3-fold cross-validation
    /// on the training fold (not in the paper: an extra row beside its C = 1).
    MetaPoseCv,
    /// Render-free Meta Pose plus the detection's temporal features against its track in the
    /// world frame (not in the paper; [`crate::temporal`], `Record::temporal`).
    MetaPoseTemporal,
    /// Translation failures (not in the paper): render-free features plus
    /// [`crate::features::translation_features`], labelled by the translation error or ADD(-S)
    /// against a share of the object's diameter ([`super::translation`]).
    MetaPoseTranslation,
}

impl Method {
    /// Every rotation-failure method, in the report's order (the paper's table rows).
    pub const ALL: [Method; 6] = [
        Method::MaxConfidence,
        Method::Conformal,
        Method::MetaPose,
        Method::MetaPoseFull,
        Method::MetaPoseCv,
        Method::MetaPoseTemporal,
    ];

    /// The method of a name ([`Method::name`]).
    pub fn from_name(name: &str) -> Option<Method> {
        Method::ALL
            .into_iter()
            .chain([Method::MetaPoseTranslation])
            .find(|m| m.name() == name)
    }

    /// The name used in `report.json` and `records.jsonl`.
    pub fn name(&self) -> &'static str {
        match self {
            Method::MetaPose => "metapose",
            Method::MaxConfidence => "max-confidence",
            Method::Conformal => "conformal",
            Method::MetaPoseFull => "metapose-full",
            Method::MetaPoseCv => "metapose-cv",
            Method::MetaPoseTemporal => "metapose-temporal",
            Method::MetaPoseTranslation => "metapose-translation",
        }
    }

    /// How this method's logistic regression sets C.
    pub fn regularisation(&self) -> Regularisation {
        match self {
            Method::MetaPoseCv => Regularisation::InnerCv { folds: 3 },
            _ => Regularisation::Fixed(1.0),
        }
    }

    /// The feature column names of this method for an object with `k` keypoints.
    pub fn columns(&self, k: usize) -> Vec<String> {
        match self {
            Method::MetaPose | Method::MetaPoseCv => feature_names(k),
            Method::MaxConfidence => vec!["u_max".to_string()],
            Method::Conformal => PoseSpread::NAMES.iter().map(|s| s.to_string()).collect(),
            Method::MetaPoseFull => full_feature_names(k),
            Method::MetaPoseTemporal => {
                let mut names = feature_names(k);
                names.extend(TemporalFeatures::NAMES.iter().map(|s| s.to_string()));
                names
            }
            Method::MetaPoseTranslation => {
                let mut names = feature_names(k);
                names.extend(TRANSLATION_FEATURE_NAMES.iter().map(|s| s.to_string()));
                names
            }
        }
    }

    /// This method's feature row of a record, given the object's model keypoints (mm); `None`
    /// when the record has no pose or its features cannot be computed.
    pub fn row(&self, r: &Record, model: &[Vector3<f64>]) -> Option<Vec<f64>> {
        match self {
            Method::MetaPose | Method::MetaPoseCv => r.features(model),
            Method::MaxConfidence => Some(vec![max_uncertainty(
                &r.keypoints.iter().map(|k| k[2]).collect::<Vec<_>>(),
            )]),
            Method::Conformal => r.conformal.map(|c| c.features().to_vec()),
            Method::MetaPoseFull => r.full_features(model),
            Method::MetaPoseTemporal => {
                let mut row = r.features(model)?;
                row.extend(r.temporal?.row());
                Some(row)
            }
            Method::MetaPoseTranslation => r.translation_features(model),
        }
    }
}

/// Protocol settings.
#[derive(Debug, Clone)]
pub struct ProtocolSettings {
    /// Thresholds τ on the rotation error, degrees.
    pub taus_deg: Vec<f64>,
    /// Number of folds k.
    pub folds: usize,
    /// Seed of the fold assignment.
    pub seed: u64,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Dataset path or name.
    pub dataset: String,
    /// Detections that entered the pipeline.
    pub detections: usize,
    /// Detections with a pose and errors.
    pub scored: usize,
    /// Unscored detections by reason.
    pub unscored: BTreeMap<String, usize>,
    /// The protocol.
    pub protocol: ProtocolInfo,
    /// One row per τ, method, label variant and object (`all`, `mean`, names).
    pub results: Vec<ReportRow>,
    /// Conformal keypoint sets: calibration and coverage (when the baseline ran).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub conformal: Option<super::conformal::ConformalSummary>,
    /// Per-image runtime of each method (when measured).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub runtime: Option<super::runtime::RuntimeTable>,
    /// Median stage timings, µs.
    pub timing_us: BTreeMap<String, f64>,
    /// Failure rate and detector AUROC per occlusion bin, per τ (the paper's occlusion table).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub visibility: Vec<super::analysis::VisibilityTable>,
    /// Keypoint and pose accuracy per occlusion bin (five bins, then all).
    pub accuracy: Vec<super::accuracy::AccuracyBin>,
    /// AUROC against the number of training samples per object.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub sample_efficiency: Vec<super::analysis::SampleEfficiency>,
    /// The risk gate of Meta Pose per τ, object (and `all`) and target risk: thresholds
    /// chosen on the calibration split, achieved risk and coverage on the test folds.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub risk_gate: Vec<RiskGateRow>,
    /// Repair of Meta Pose's flagged poses per τ (all objects).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub repair: Vec<RepairRow>,
    /// Self-consistency across time (datasets with camera poses): tracking, the consensus
    /// pose's failure rate, the gates along the tracks.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temporal: Option<TemporalBlock>,
}

/// The protocol block of `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ProtocolInfo {
    /// Always `reverse-k-fold`.
    pub name: String,
    /// k.
    pub folds: usize,
    /// Fold seed.
    pub seed: u64,
}

/// A result row with the label variant it was computed on.
#[derive(Debug, Clone, Serialize)]
pub struct ReportRow {
    /// The protocol's metrics.
    #[serde(flatten)]
    pub row: ResultRow,
    /// `geodesic` (plain rotation error) or `symmetry-aware`; `translation` (translation
    /// error) or `add` (ADD(-S)) for the translation rows, whose `tau_deg` is null.
    pub labels: String,
    /// The translation rows' failure threshold, a share of the object's diameter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub share_of_diameter: Option<f64>,
}

/// Per object: the samples, the record index of each, the feature names.
struct MethodSamples {
    samples: BTreeMap<String, ObjectSamples>,
    owner: BTreeMap<String, Vec<usize>>,
    columns: BTreeMap<String, Vec<String>>,
}

/// The samples of `method` from the records `(index, fold)` that it can score and `label`
/// labels (`true` = failure).
fn method_samples(
    method: Method,
    records: &[Record],
    indexed: impl Iterator<Item = (usize, usize)>,
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    label: &dyn Fn(&Record) -> Option<bool>,
) -> MethodSamples {
    let mut out = MethodSamples {
        samples: BTreeMap::new(),
        owner: BTreeMap::new(),
        columns: BTreeMap::new(),
    };
    for (i, f) in indexed {
        let r = &records[i];
        let Some((name, model)) = model_keypoints.get(&r.obj_id) else {
            continue;
        };
        let (Some(row), Some(failed)) = (method.row(r, model), label(r)) else {
            continue;
        };
        let s = out.samples.entry(name.clone()).or_default();
        s.rows.push(row);
        s.labels.push(failed);
        s.folds.push(f);
        out.owner.entry(name.clone()).or_default().push(i);
        out.columns
            .entry(name.clone())
            .or_insert_with(|| method.columns(model.len()));
    }
    out
}

/// Rotation labels at τ: the geodesic or symmetry-aware error above τ (a missing error counts
/// as a failure).
fn rotation_label(tau_deg: f64, symmetry_aware: bool) -> impl Fn(&Record) -> Option<bool> {
    move |r| {
        let err = if symmetry_aware {
            r.rot_err_sym_deg
        } else {
            r.rot_err_deg
        };
        Some(err.unwrap_or(f64::INFINITY) > tau_deg)
    }
}

/// Parts of the report that need more than the evaluated records.
#[derive(Debug, Clone, Copy, Default)]
pub struct Assessments<'a> {
    /// Records of a calibration split apart from the evaluated one, and the confidence of the
    /// risk gate assessed on them (`Report::risk_gate`).
    pub risk_gate: Option<(&'a [Record], f64)>,
    /// The objects' geometry for the translation-failure rows.
    pub translation: Option<&'a TranslationTruth>,
    /// Repair flagged poses as the pipeline's PnP would (`Report::repair`).
    pub repair: Option<RepairSettings>,
    /// What `eval::temporal::annotate` saw, and the stability gate to assess
    /// (`Report::temporal`).
    pub temporal: Option<(&'a Tracking, TemporalAssessment)>,
}

/// How the temporal block assesses the gates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TemporalAssessment {
    /// The stability gate.
    pub gate: StabilityGate,
    /// The tracker's settings (reported).
    pub tracker: crate::temporal::TemporalConfig,
    /// A track is confident enough to stand in for a flagged frame with this many earlier
    /// frames and this agreement share.
    pub confident: (usize, f64),
}

impl Report {
    /// A few lines for a terminal: detections scored, then per τ each method's pooled AUROC /
    /// AUPRC (geodesic labels, %, mean ± std over folds); report.md has everything.
    pub fn headline(&self) -> String {
        let mut out = format!(
            "{} detections, {} scored. AUROC / AUPRC, all objects (%, mean ± std over {} folds):\n",
            self.detections, self.scored, self.protocol.folds
        );
        let mut taus: Vec<f64> = self
            .results
            .iter()
            .filter(|r| r.row.tau_deg.is_finite())
            .map(|r| r.row.tau_deg)
            .collect();
        taus.sort_by(f64::total_cmp);
        taus.dedup();
        for tau in taus {
            let rows: Vec<String> = self
                .results
                .iter()
                .filter(|r| r.row.tau_deg == tau && r.labels == "geodesic" && r.row.object == "all")
                .map(|r| {
                    format!(
                        "{} {:.1} ± {:.1} / {:.1} ± {:.1}",
                        r.row.method,
                        100.0 * r.row.auroc.mean,
                        100.0 * r.row.auroc.std,
                        100.0 * r.row.auprc.mean,
                        100.0 * r.row.auprc.std
                    )
                })
                .collect();
            let rate = self
                .results
                .iter()
                .find(|r| r.row.tau_deg == tau && r.labels == "geodesic" && r.row.object == "all")
                .map_or(f64::NAN, |r| r.row.failure_rate);
            out.push_str(&format!(
                "  τ = {tau}° ({:.1} % fail): {}\n",
                100.0 * rate,
                rows.join("; ")
            ));
        }
        out
    }
}

/// The object folds left without a detector over a whole evaluation, for one log line.
#[derive(Default)]
struct Untrained {
    folds: usize,
    of: usize,
    runs: usize,
    worst: Option<(usize, usize, String)>,
}

impl Untrained {
    fn add(&mut self, out: &super::protocol::ProtocolOutcome, run: &str) {
        let n = out.untrained.len();
        self.folds += n;
        self.of += out.object_folds;
        self.runs += usize::from(n > 0);
        if n > 0 && self.worst.as_ref().is_none_or(|w| n > w.0) {
            self.worst = Some((n, out.object_folds, run.to_string()));
        }
    }

    fn warn(&self) {
        if let Some((n, of, run)) = &self.worst {
            tracing::warn!(
                "{} of {} object folds in {} method runs had a training fold of one class and no detector; their test samples are left out of those folds' metrics (most: {n} of {of}, {run})",
                self.folds,
                self.of,
                self.runs
            );
        }
    }
}

/// Runs the protocol over the records for every method, τ and label variant; fills each
/// record's `fold` and `p_fail` (the mean over the k − 1 detectors that tested it, geodesic
/// labels) and returns the report. With `assessments`, also the risk gate of Meta Pose at
/// [`RISK_TARGETS`] (`Report::risk_gate`), the repair (`Report::repair`) and the
/// translation-failure rows (method `metapose-translation`, and `metapose` on the same labels
/// for comparison; labels `translation` and `add`, `tau_deg` null).
pub fn evaluate(
    dataset: &str,
    records: &mut [Record],
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    settings: &ProtocolSettings,
    timing_us: BTreeMap<String, f64>,
    assessments: Assessments<'_>,
) -> Report {
    let mut unscored: BTreeMap<String, usize> = BTreeMap::new();
    let scored: Vec<usize> = (0..records.len())
        .filter(|&i| {
            let ok = records[i].has_pose() && model_keypoints.contains_key(&records[i].obj_id);
            if !ok {
                let reason = if records[i].status == "ok" {
                    "no_pose".to_string()
                } else {
                    records[i].status.clone()
                };
                *unscored.entry(reason).or_default() += 1;
            }
            ok
        })
        .collect();
    let folds = assign_folds(scored.len(), settings.folds, settings.seed);
    for (&i, &f) in scored.iter().zip(&folds) {
        records[i].fold = Some(f);
    }
    let mut results = Vec::new();
    let mut risk_gate = Vec::new();
    let mut repair = Vec::new();
    let mut untrained = Untrained::default();
    // Per-fold test verdicts of the methods the temporal block compares, by (method, τ bits).
    let mut tested = BTreeMap::new();
    for &tau in &settings.taus_deg {
        for method in Method::ALL {
            for (variant, sym) in [("geodesic", false), ("symmetry-aware", true)] {
                let label = rotation_label(tau, sym);
                let MethodSamples {
                    samples,
                    owner,
                    columns,
                } = method_samples(
                    method,
                    records,
                    scored.iter().copied().zip(folds.iter().copied()),
                    model_keypoints,
                    &label,
                );
                if samples.is_empty() {
                    // The records carry nothing for this method (no calibration, no render).
                    continue;
                }
                let names = |o: &str| columns.get(o).cloned().unwrap_or_default();
                let out = reverse_kfold(
                    &samples,
                    &names,
                    settings.folds,
                    tau,
                    method.name(),
                    method.regularisation(),
                );
                if !sym {
                    let key = format!("{}@{}", method.name(), tau);
                    for (object, preds) in &out.predictions {
                        let mut sum: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
                        for fp in preds {
                            for (&j, &p) in fp.index.iter().zip(&fp.p_fail) {
                                let e = sum.entry(owner[object][j]).or_default();
                                e.0 += p;
                                e.1 += 1;
                            }
                        }
                        for (i, (s, n)) in sum {
                            records[i].p_fail.insert(key.clone(), s / n as f64);
                        }
                    }
                }
                if !sym && matches!(method, Method::MetaPose | Method::MetaPoseTemporal) {
                    tested.insert((method.name(), tau.to_bits()), verdicts(&out, &owner));
                }
                if let (Some(settings), Method::MetaPose, false) =
                    (&assessments.repair, method, sym)
                {
                    repair.push(assess_repair(
                        records,
                        &samples,
                        &owner,
                        &out,
                        model_keypoints,
                        tau,
                        settings,
                    ));
                }
                if let (Some((cal, confidence)), Method::MetaPose, false) =
                    (assessments.risk_gate, method, sym)
                {
                    let held_out = method_samples(
                        method,
                        cal,
                        (0..cal.len()).map(|i| (i, 0)),
                        model_keypoints,
                        &label,
                    )
                    .samples;
                    risk_gate.extend(assess(&out, &held_out, tau, &RISK_TARGETS, confidence));
                }
                untrained.add(&out, &format!("{} at {tau}° ({variant})", method.name()));
                results.extend(out.rows.into_iter().map(|row| ReportRow {
                    row,
                    labels: variant.to_string(),
                    share_of_diameter: None,
                }));
            }
        }
    }
    if let Some(truth) = assessments.translation {
        // Meta Pose's rotation features on the same labels show what the translation
        // features add.
        for (method, labels) in [Method::MetaPoseTranslation, Method::MetaPose]
            .into_iter()
            .flat_map(|m| TranslationLabels::ALL.map(|l| (m, l)))
        {
            let s = method_samples(
                method,
                records,
                scored.iter().copied().zip(folds.iter().copied()),
                model_keypoints,
                &|r| truth.label(r, labels),
            );
            if s.samples.is_empty() {
                continue;
            }
            let names = |o: &str| s.columns.get(o).cloned().unwrap_or_default();
            let out = reverse_kfold(
                &s.samples,
                &names,
                settings.folds,
                f64::NAN,
                method.name(),
                method.regularisation(),
            );
            let share = match labels {
                TranslationLabels::Translation => truth.share,
                TranslationLabels::Add => 0.1,
            };
            untrained.add(&out, &format!("{} ({})", method.name(), labels.name()));
            results.extend(out.rows.into_iter().map(|row| ReportRow {
                row,
                labels: labels.name().to_string(),
                share_of_diameter: Some(share),
            }));
        }
    }
    untrained.warn();
    let temporal = assessments.temporal.map(|(tracking, how)| {
        let names: BTreeMap<u32, String> = model_keypoints
            .iter()
            .map(|(&id, (name, _))| (id, name.clone()))
            .collect();
        let mut gates = Vec::new();
        for &tau in &settings.taus_deg {
            let Some(single) = tested.get(&(Method::MetaPose.name(), tau.to_bits())) else {
                continue;
            };
            let temporal = tested.get(&(Method::MetaPoseTemporal.name(), tau.to_bits()));
            gates.extend(assess_gates(
                records,
                &names,
                single,
                temporal,
                tau,
                &how.gate,
                how.confident,
            ));
        }
        let (eps_consensus, eps_single, consensus_detections) =
            consensus_failure_rates(records, 5.0);
        TemporalBlock {
            frames: tracking.frames,
            tracks: tracking.tracks,
            tf_missing: tracking.tf_missing,
            eps_consensus,
            eps_single,
            consensus_detections,
            consensus_rates: settings
                .taus_deg
                .iter()
                .map(|&tau| {
                    let (consensus, single, _) = consensus_failure_rates(records, tau);
                    ConsensusRate {
                        tau_deg: tau,
                        consensus,
                        single,
                    }
                })
                .collect(),
            stability_gate: how.gate,
            tracker: how.tracker,
            gates,
            symmetric: tracking.symmetric.clone(),
        }
    });
    Report {
        dataset: dataset.to_string(),
        detections: records.len(),
        scored: scored.len(),
        unscored,
        protocol: ProtocolInfo {
            name: "reverse-k-fold".into(),
            folds: settings.folds,
            seed: settings.seed,
        },
        results,
        conformal: None,
        runtime: None,
        timing_us,
        visibility: Vec::new(),
        accuracy: Vec::new(),
        sample_efficiency: Vec::new(),
        risk_gate,
        repair,
        temporal,
    }
}

fn pct(mean: f64, std: f64) -> String {
    if mean.is_nan() {
        "–".into()
    } else {
        format!("{:.1} ± {:.1}", 100.0 * mean, 100.0 * std)
    }
}

/// A row's failure rate, Acc, F1, AUROC, AUPRC and ECE cells (%, mean ± std over folds).
fn metric_cells(row: &ResultRow) -> String {
    format!(
        "{:.1} | {} | {} | {} | {} | {}",
        100.0 * row.failure_rate,
        pct(row.accuracy.mean, row.accuracy.std),
        pct(row.f1.mean, row.f1.std),
        pct(row.auroc.mean, row.auroc.std),
        pct(row.auprc.mean, row.auprc.std),
        pct(row.ece.mean, row.ece.std),
    )
}

/// `report.md`: the paper's table layout (Acc / F1 / AUROC / AUPRC, mean ± std in %, per
/// method and τ), pooled and averaged over objects, then per object, then ECE.
pub fn markdown(report: &Report) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Failure detection on {}\n", report.dataset);
    let _ = writeln!(
        md,
        "{} detections, {} scored; unscored: {:?}. Protocol: reverse {}-fold cross-validation (train on one fold, test on the other {}), seed {}. Values in %, mean ± std over folds.\n",
        report.detections,
        report.scored,
        report.unscored,
        report.protocol.folds,
        report.protocol.folds.saturating_sub(1),
        report.protocol.seed
    );
    for labels in ["geodesic", "symmetry-aware"] {
        let _ = writeln!(md, "## Labels: {labels} rotation error\n");
        let _ = writeln!(
            md,
            "| τ | method | objects | failure rate | Acc | F1 | AUROC | AUPRC | ECE |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
        for r in report.results.iter().filter(|r| r.labels == labels) {
            let row = &r.row;
            if row.object != "all" && row.object != "mean" {
                continue;
            }
            let _ = writeln!(
                md,
                "| {}° | {} | {} | {} |",
                row.tau_deg,
                row.method,
                row.object,
                metric_cells(row)
            );
        }
        let _ = writeln!(md, "\n### Per object (AUROC / AUPRC)\n");
        let _ = writeln!(md, "| τ | method | object | failure rate | AUROC | AUPRC |");
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        for r in report.results.iter().filter(|r| r.labels == labels) {
            let row = &r.row;
            if row.object == "all" || row.object == "mean" {
                continue;
            }
            let _ = writeln!(
                md,
                "| {}° | {} | {} | {:.1} | {} | {} |",
                row.tau_deg,
                row.method,
                row.object,
                100.0 * row.failure_rate,
                pct(row.auroc.mean, row.auroc.std),
                pct(row.auprc.mean, row.auprc.std),
            );
        }
        let _ = writeln!(md);
    }
    md.push_str(&translation_markdown(report));
    if let Some(t) = &report.temporal {
        md.push_str(&temporal_markdown(t));
    }
    if !report.timing_us.is_empty() {
        let _ = writeln!(md, "## Timing (median µs per detection)\n");
        for (k, v) in &report.timing_us {
            let _ = writeln!(md, "- {k}: {v:.1}");
        }
    }
    md
}

/// The temporal block: tracking, consensus against single frames, the gates along the tracks.
fn temporal_markdown(t: &TemporalBlock) -> String {
    let mut md = String::from("## Self-consistency across time\n\n");
    let _ = writeln!(
        md,
        "{} images tracked in the world frame ({} without a camera pose), {} tracks; {} detections had a consensus of their track's earlier frames.\n",
        t.frames, t.tf_missing, t.tracks, t.consensus_detections
    );
    let _ = writeln!(
        md,
        "| τ | failure rate, consensus pose | failure rate, single frame |"
    );
    let _ = writeln!(md, "|---|---|---|");
    for c in &t.consensus_rates {
        let _ = writeln!(
            md,
            "| {}° | {:.1} | {:.1} |",
            c.tau_deg,
            100.0 * c.consensus,
            100.0 * c.single
        );
    }
    let g = &t.stability_gate;
    let _ = writeln!(
        md,
        "\nGates along the tracks (all objects; flips = verdict changes per 100 frames; stability gate: accepted in {} of the last {} frames and within {}° / {}·d of the consensus):\n",
        g.k, g.n, g.max_deg, g.max_share
    );
    let _ = writeln!(
        md,
        "| τ | gate | flips / 100 frames | accepted % | failure rate of accepted % |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|");
    for row in t.gates.iter().filter(|r| r.object == "all") {
        let gates = [
            ("metapose", Some(row.single)),
            ("stability", Some(row.stability)),
            ("metapose-temporal", row.temporal),
        ];
        for (name, b) in gates {
            let Some(b) = b else { continue };
            let _ = writeln!(
                md,
                "| {}° | {name} | {:.1} | {:.1} | {:.1} |",
                row.tau_deg,
                b.flips_per_100,
                100.0 * b.accepted,
                100.0 * b.accepted_failure_rate
            );
        }
    }
    let _ = writeln!(
        md,
        "\n| τ | flagged frames replaced by the consensus | repaired | harmed | failure rate before % | after % |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for row in t.gates.iter().filter(|r| r.object == "all") {
        let c = row.consensus_repair;
        let _ = writeln!(
            md,
            "| {}° | {} | {} | {} | {:.1} | {:.1} |",
            row.tau_deg,
            c.replaced,
            c.repaired,
            c.harmed,
            100.0 * c.eps_before,
            100.0 * c.eps_after
        );
    }
    if !t.symmetric.is_empty() {
        let _ = writeln!(
            md,
            "\n| symmetric object | consecutive pairs | symmetry flips of the estimates | after re-expressing by the consensus |"
        );
        let _ = writeln!(md, "|---|---|---|---|");
        for s in &t.symmetric {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} |",
                s.object, s.pairs, s.flips, s.flips_canonical
            );
        }
    }
    md.push('\n');
    md
}

/// The translation rows beside Meta Pose's rotation rows (geodesic labels, all objects).
fn translation_markdown(report: &Report) -> String {
    let translation: Vec<&ReportRow> = report
        .results
        .iter()
        .filter(|r| r.share_of_diameter.is_some())
        .collect();
    if translation.is_empty() {
        return String::new();
    }
    let mut md = String::from(
        "## Translation failures beside rotation failures\n\n\
         | failure | method | objects | failure rate | Acc | F1 | AUROC | AUPRC | ECE |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let rotation = report
        .results
        .iter()
        .filter(|r| r.labels == "geodesic" && r.row.method == Method::MetaPose.name());
    for r in rotation.chain(translation) {
        let row = &r.row;
        if row.object != "all" && row.object != "mean" {
            continue;
        }
        let failure = match r.share_of_diameter {
            Some(share) if r.labels == "add" => format!("ADD(-S) > {share}·d"),
            Some(share) => format!("‖t̂ − t‖ > {share}·d"),
            None => format!("θ > {}°", row.tau_deg),
        };
        let _ = writeln!(
            md,
            "| {failure} | {} | {} | {} |",
            row.method,
            row.object,
            metric_cells(row)
        );
    }
    md.push('\n');
    md
}
