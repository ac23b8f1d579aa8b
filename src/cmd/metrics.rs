//! `metapose metrics`: AUROC and AUPRC of scored labels (the contract in DESIGN.md).
//!
//! Input: CSV on stdin with header `label,score` (label 1 = failure, 0 = success; higher score =
//! more likely failure). Output: `{"n", "positives", "auroc", "auprc"}` as fractions, exactly as
//! scikit-learn's `roc_auc_score` and `average_precision_score` (AUROC is `null` when only one
//! class is present).

use std::io::BufRead;

use anyhow::{bail, Context};
use metapose::metrics::{auprc, auroc};
use serde_json::json;

/// Arguments of `metapose metrics` (none besides stdin).
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Reads the CSV, prints the JSON.
pub fn run(_args: Args) -> anyhow::Result<()> {
    let mut labels = Vec::new();
    let mut scores = Vec::new();
    let stdin = std::io::stdin().lock();
    let mut lines = stdin.lines().enumerate();
    let header = match lines.next() {
        Some((_, line)) => line.context("reading stdin")?,
        None => bail!("empty input: expected a CSV header `label,score`"),
    };
    let cols: Vec<&str> = header.trim().split(',').map(str::trim).collect();
    let (li, si) = match (
        cols.iter().position(|c| *c == "label"),
        cols.iter().position(|c| *c == "score"),
    ) {
        (Some(l), Some(s)) => (l, s),
        _ => bail!("CSV header {header:?} lacks the columns `label` and `score`"),
    };
    for (i, line) in lines {
        let line = line.context("reading stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |c: usize| {
            fields
                .get(c)
                .copied()
                .with_context(|| format!("line {}: missing column {c}", i + 1))
        };
        let label = match get(li)? {
            "1" | "1.0" | "true" => true,
            "0" | "0.0" | "false" => false,
            other => bail!("line {}: label {other:?} is not 0 or 1", i + 1),
        };
        let score: f64 = get(si)?
            .parse()
            .with_context(|| format!("line {}: score {:?} is not a number", i + 1, fields[si]))?;
        labels.push(label);
        scores.push(score);
    }
    let positives = labels.iter().filter(|&&l| l).count();
    let roc = auroc(&labels, &scores)?;
    let pr = auprc(&labels, &scores)?;
    let out = json!({
        "n": labels.len(),
        "positives": positives,
        "auroc": if roc.is_nan() { serde_json::Value::Null } else { json!(roc) },
        "auprc": pr,
    });
    println!("{out}");
    Ok(())
}
