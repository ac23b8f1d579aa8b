//! The runtime table: per-image time of each method, from the stage timings that one run
//! recorded for every detection (`Record::timing_us`), beside the paper's figures.
//!
//! A method's time per image is the sum over the image's detections of the stages it needs:
//! - `max-confidence`: network (its share of the batched run) + PnP;
//! - `metapose`: + features + detector;
//! - `conformal`: network + PnP + the sampled poses (`conformal`) + detector;
//! - `metapose-full`: `metapose` + render + network on the render (`render_keypoints`) + mask
//!   consistency (`mask`).
//!
//! Image decoding and I/O are left out of every method alike.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::records::Record;

/// The stages each method needs, by `Record::timing_us` key.
const STAGES: [(&str, &[&str], f64); 4] = [
    ("max-confidence", &["keypoints_per_crop", "pnp"], 330.0),
    (
        "metapose",
        &["keypoints_per_crop", "pnp", "features", "detector"],
        374.0,
    ),
    (
        "conformal",
        &["keypoints_per_crop", "pnp", "conformal", "detector"],
        2030.0,
    ),
    (
        "metapose-full",
        &[
            "keypoints_per_crop",
            "pnp",
            "features",
            "detector",
            "render",
            "render_keypoints",
            "mask",
        ],
        1220.0,
    ),
];

/// One method's row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuntimeRow {
    /// Method name.
    pub method: String,
    /// Median over images, ms per image.
    pub median_ms: f64,
    /// Mean over images, ms per image.
    pub mean_ms: f64,
    /// Median ratio to the keypoint network's own time on the same image.
    pub ratio_to_network: f64,
    /// The paper's figure on LM-O (its hardware), ms per image.
    pub paper_ms: f64,
}

/// The runtime table of `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuntimeTable {
    /// Images timed.
    pub images: usize,
    /// Mean detections per image.
    pub detections_per_image: f64,
    /// The network alone: median ms per image.
    pub network_median_ms: f64,
    /// One row per method that every timed image has all stages of.
    pub methods: Vec<RuntimeRow>,
}

/// Median of `v` (the mean of the two middle values for an even count; NaN when empty).
pub(super) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Builds the table from records with a pose (the detections every method scores); a method is
/// listed when every one of them has all of its stages timed. `None` when nothing was timed.
pub fn runtime_table(records: &[Record]) -> Option<RuntimeTable> {
    let scored: Vec<&Record> = records
        .iter()
        .filter(|r| {
            r.has_pose()
                && r.timing_us
                    .get("keypoints_per_crop")
                    .is_some_and(|t| *t > 0.0)
        })
        .collect();
    if scored.is_empty() {
        return None;
    }
    let mut images: BTreeMap<(u32, u32), Vec<&Record>> = BTreeMap::new();
    for r in &scored {
        images.entry((r.scene_id, r.im_id)).or_default().push(r);
    }
    let per_image = |stages: &[&str]| -> Vec<f64> {
        images
            .values()
            .map(|rs| {
                rs.iter()
                    .map(|r| stages.iter().map(|s| r.timing_us[*s]).sum::<f64>())
                    .sum::<f64>()
                    * 1e-3
            })
            .collect()
    };
    let network = per_image(&["keypoints_per_crop"]);
    let mut methods = Vec::new();
    for (name, stages, paper_ms) in STAGES {
        if !scored
            .iter()
            .all(|r| stages.iter().all(|s| r.timing_us.contains_key(*s)))
        {
            continue;
        }
        let t = per_image(stages);
        let ratios = t.iter().zip(&network).map(|(a, b)| a / b).collect();
        methods.push(RuntimeRow {
            method: name.to_string(),
            median_ms: median(t.clone()),
            mean_ms: t.iter().sum::<f64>() / t.len() as f64,
            ratio_to_network: median(ratios),
            paper_ms,
        });
    }
    Some(RuntimeTable {
        images: images.len(),
        detections_per_image: scored.len() as f64 / images.len() as f64,
        network_median_ms: median(network),
        methods,
    })
}

/// The runtime section of `report.md`.
pub fn runtime_markdown(t: &RuntimeTable) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "## Runtime per image ({} images, {:.1} scored detections per image, one run)\n",
        t.images, t.detections_per_image
    );
    let _ = writeln!(
        md,
        "| method | median ms | mean ms | × network | paper ms (LM-O) | paper × max-confidence |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for r in &t.methods {
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.3} | {:.0} | {:.2} |",
            r.method,
            r.median_ms,
            r.mean_ms,
            r.ratio_to_network,
            r.paper_ms,
            r.paper_ms / 330.0
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(im_id: u32, t: &[(&str, f64)]) -> Record {
        let mut r = crate::eval::analysis::tests::rec(1, 0.9, 3.0, &[]);
        r.im_id = im_id;
        r.r = Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        r.t = Some([0.0, 0.0, 500.0]);
        r.timing_us = t.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        r
    }

    #[test]
    fn per_image_sums_of_each_methods_stages() {
        let base = [
            ("keypoints_per_crop", 4000.0),
            ("pnp", 100.0),
            ("features", 1.0),
            ("detector", 1.0),
            ("conformal", 5000.0),
        ];
        // Image 1: two detections; image 2: one.
        let records = vec![rec(1, &base), rec(1, &base), rec(2, &base)];
        let t = runtime_table(&records).unwrap();
        assert_eq!(t.images, 2);
        assert_eq!(t.detections_per_image, 1.5);
        let names: Vec<&str> = t.methods.iter().map(|r| r.method.as_str()).collect();
        // No render stages recorded: Full is not listed.
        assert_eq!(names, ["max-confidence", "metapose", "conformal"]);
        let m = &t.methods[0];
        // Per image: 8.2 ms and 4.1 ms → median 6.15.
        assert!((m.median_ms - 6.15).abs() < 1e-12, "{m:?}");
        assert!((m.ratio_to_network - 4100.0 / 4000.0).abs() < 1e-12);
        assert!((t.methods[2].ratio_to_network - 9101.0 / 4000.0).abs() < 1e-12);
        assert_eq!(t.network_median_ms, 6.0);
        assert!(runtime_markdown(&t).contains("| conformal | "));
    }

    #[test]
    fn nothing_timed_gives_no_table() {
        assert!(runtime_table(&[rec(1, &[])]).is_none());
    }
}
