//! `metapose pnp`: robust PnP as a JSON-lines filter (the contract in DESIGN.md).
//!
//! Input, one problem per line: `{"id": …, "K": [9 row-major], "object_points": [[x, y, z], …],
//! "image_points": [[u, v], …], "weights": [..]?, "D": [k1, k2, p1, p2, k3]?}` (mm, px). Output,
//! one line per input line, in order: `{"id", "ok": true, "R", "t", "inliers", "rmse_px",
//! "iterations"}` or `{"id", "ok": false, "error"}`. Blank lines are skipped; a malformed line
//! answers `ok: false` and the stream goes on.

use std::io::{BufRead, Write};

use anyhow::Context;
use metapose::camera::{Camera, Intrinsics, PlumbBob};
use metapose::pnp::{solve_ransac, PnpParams, PnpProblem};
use nalgebra::{Point2, Vector3};
use serde::Deserialize;
use serde_json::{json, Value};

/// Arguments of `metapose pnp`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Maximum RANSAC iterations.
    #[arg(long, default_value_t = 100)]
    iterations: usize,
    /// Inlier threshold on the reprojection error, px.
    #[arg(long, default_value_t = 8.0)]
    reprojection_px: f64,
    /// RANSAC confidence for the adaptive iteration count.
    #[arg(long, default_value_t = 0.99)]
    confidence: f64,
    /// Sampler seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// A request; fields beyond these (ground truth a script carries along, say) are ignored.
#[derive(Deserialize)]
struct Request {
    #[serde(default)]
    #[allow(dead_code)]
    id: Value,
    #[serde(rename = "K")]
    k: [f64; 9],
    object_points: Vec<[f64; 3]>,
    image_points: Vec<[f64; 2]>,
    #[serde(default)]
    weights: Option<Vec<f64>>,
    #[serde(default, rename = "D")]
    d: Option<Vec<f64>>,
}

/// Solves one request line; `Err` carries the reason for an `ok: false` answer.
fn answer(line: &str, params: &PnpParams) -> (Value, Result<Value, String>) {
    let value: Value = match serde_json::from_str(line) {
        Ok(v) => v,
        Err(e) => return (Value::Null, Err(format!("malformed JSON: {e}"))),
    };
    let id = value.get("id").cloned().unwrap_or(Value::Null);
    let req: Request = match serde_json::from_value(value) {
        Ok(r) => r,
        Err(e) => return (id, Err(format!("invalid request: {e}"))),
    };
    let result = (|| {
        let intrinsics = Intrinsics::from_k(&req.k).map_err(|e| e.to_string())?;
        let distortion = PlumbBob::from_coefficients(req.d.as_deref().unwrap_or(&[]))
            .map_err(|e| e.to_string())?;
        let camera = Camera {
            intrinsics,
            distortion,
        };
        let object: Vec<Vector3<f64>> = req
            .object_points
            .iter()
            .map(|p| Vector3::from(*p))
            .collect();
        let image: Vec<Point2<f64>> = req
            .image_points
            .iter()
            .map(|p| camera.undistort_pixel(Point2::new(p[0], p[1])))
            .collect();
        let sol = solve_ransac(
            &PnpProblem {
                intrinsics: &intrinsics,
                object_points_mm: &object,
                image_points_px: &image,
                weights: req.weights.as_deref(),
            },
            params,
        )
        .map_err(|e| e.to_string())?;
        Ok(json!({
            "R": sol.pose.rotation_row_major(),
            "t": sol.pose.translation_list_mm(),
            "inliers": sol.inliers,
            "rmse_px": sol.inlier_rmse_px,
            "iterations": sol.iterations,
        }))
    })();
    (id, result)
}

/// Runs the filter from stdin to stdout.
pub fn run(args: Args) -> anyhow::Result<()> {
    let params = PnpParams {
        max_iterations: args.iterations,
        reprojection_px: args.reprojection_px,
        confidence: args.confidence,
        seed: args.seed,
        ..PnpParams::default()
    };
    anyhow::ensure!(
        args.reprojection_px > 0.0 && (0.0..1.0).contains(&args.confidence),
        "--reprojection-px must be > 0 and --confidence in [0, 1)"
    );
    let stdin = std::io::stdin().lock();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let (mut solved, mut failed) = (0usize, 0usize);
    for (lineno, line) in stdin.lines().enumerate() {
        let line = line.with_context(|| format!("reading stdin line {}", lineno + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        let (id, result) = answer(&line, &params);
        let mut reply = serde_json::Map::new();
        reply.insert("id".into(), id);
        match result {
            Ok(Value::Object(fields)) => {
                solved += 1;
                reply.insert("ok".into(), Value::Bool(true));
                reply.extend(fields);
            }
            Ok(_) => unreachable!("answer returns an object"),
            Err(reason) => {
                failed += 1;
                tracing::debug!(line = lineno + 1, %reason, "pnp problem not solved");
                reply.insert("ok".into(), Value::Bool(false));
                reply.insert("error".into(), Value::String(reason));
            }
        }
        serde_json::to_writer(&mut out, &reply).context("writing stdout")?;
        out.write_all(b"\n").context("writing stdout")?;
    }
    out.flush().context("writing stdout")?;
    tracing::info!(solved, failed, "pnp done");
    Ok(())
}
