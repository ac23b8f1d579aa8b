//! The node's output side: publishes each frame's messages (reliable), applies the
//! re-estimation cooldown, counts statuses and keeps the run's latency samples.

use ros2_client::Publisher;

use super::stats::Stats;
use super::worker::Done;
use crate::frontend::cooldown::Cooldown;
use crate::frontend::target::accepted_in_target;
use crate::ros::msgs::diagnostic_msgs::DiagnosticArray;
use crate::ros::msgs::metapose_msgs::{PoseFailureArray, ReestimationRequest};
use crate::ros::msgs::sensor_msgs::CompressedImage;
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::Detection3DArray;
use crate::ros::msgs::visualization_msgs::MarkerArray;
use std::sync::{Arc, Mutex};

use crate::tf::TransformBuffer;

/// Per-detection statuses that mean bad input (counted as problems, not only as statuses).
pub(super) const INPUT_STATUSES: [&str; 2] = ["unknown_object", "bad_box"];

pub(super) struct Outputs {
    pub(super) failures: Publisher<PoseFailureArray>,
    pub(super) detections_3d: Publisher<Detection3DArray>,
    pub(super) accepted: Publisher<Detection3DArray>,
    pub(super) reestimate: Publisher<ReestimationRequest>,
    pub(super) diagnostics: Publisher<DiagnosticArray>,
    pub(super) overlay: Option<Publisher<CompressedImage>>,
    /// `/tf`, when `publish_tf`.
    pub(super) tf: Option<Publisher<TFMessage>>,
    /// `~/markers`, when `publish_markers`.
    pub(super) markers: Option<Publisher<MarkerArray>>,
    /// `~/accepted_in_target` and what it needs, when `target_frame` is set.
    pub(super) target: Option<TargetOutput>,
}

/// The accepted objects in `target_frame`: the frame and the publisher of
/// `~/accepted_in_target` (the transforms are [`Publishing::tf`]).
pub(super) struct TargetOutput {
    pub(super) frame: String,
    pub(super) publisher: Publisher<Detection3DArray>,
}

/// The transforms heard on `/tf` and `/tf_static` (with `target_frame` or `fixed_frame`),
/// shared by the output side and the worker's tracking.
pub(super) type SharedTf = Arc<Mutex<TransformBuffer>>;

/// The output side: publishers, the re-estimation cooldown and the run's latency samples.
pub(super) struct Publishing {
    pub(super) out: Outputs,
    pub(super) cooldown: Cooldown,
    pub(super) latencies: Vec<f64>,
    pub(super) network: Vec<f64>,
    /// The transform buffer, when anything looks transforms up.
    pub(super) tf: Option<SharedTf>,
}

impl Publishing {
    /// Stores the transforms of a `/tf` or `/tf_static` message (with `target_frame` or
    /// `fixed_frame`); a transform that is not rigid or names bad frames is counted as
    /// `bad_transform`.
    pub(super) fn on_tf(&mut self, msg: &TFMessage, is_static: bool, stats: &mut Stats) {
        let Some(tf) = self.tf.as_ref() else {
            return;
        };
        stats.received(if is_static { "tf_static" } else { "tf" });
        let errors = tf.lock().expect("tf lock").insert_message(msg, is_static);
        for e in errors {
            stats.problem("bad_transform", &e.to_string());
        }
    }

    /// Publishes what the worker returned and counts it.
    pub(super) fn publish(&mut self, done: Done, stats: &mut Stats) {
        match done {
            Done::Overlay(img) => {
                if let Some(p) = &self.out.overlay {
                    if let Err(e) = p.publish(img) {
                        stats.problem("publish_failed", &format!("overlay: {e:?}"));
                    }
                }
            }
            Done::Outputs {
                outputs,
                statuses,
                received,
                network_ms,
                tracking_missing,
            } => {
                let outputs = *outputs;
                if let Some(why) = tracking_missing {
                    stats.problem(why.0, &format!("fixed_frame: {}", why.1));
                }
                if let Some(tf) = self
                    .out
                    .tf
                    .as_ref()
                    .filter(|_| !outputs.tf.transforms.is_empty())
                {
                    if let Err(e) = tf.publish(outputs.tf) {
                        stats.problem("publish_failed", &format!("tf: {e:?}"));
                    }
                }
                if let Some(m) = self.out.markers.as_ref() {
                    if let Err(e) = m.publish(outputs.markers) {
                        stats.problem("publish_failed", &format!("markers: {e:?}"));
                    }
                }
                if let (Some(t), Some(tf)) = (self.out.target.as_ref(), self.tf.as_ref()) {
                    let found = accepted_in_target(
                        &outputs.accepted,
                        &t.frame,
                        &tf.lock().expect("tf lock"),
                    );
                    match found {
                        Ok(msg) => {
                            if let Err(e) = t.publisher.publish(msg) {
                                stats.problem(
                                    "publish_failed",
                                    &format!("accepted_in_target: {e:?}"),
                                );
                            }
                        }
                        Err(e) => stats.problem(e.reason(), &format!("accepted_in_target: {e}")),
                    }
                }
                let results = [
                    self.out
                        .detections_3d
                        .publish(outputs.detections_3d)
                        .err()
                        .map(|e| format!("{e:?}")),
                    self.out
                        .accepted
                        .publish(outputs.accepted)
                        .err()
                        .map(|e| format!("{e:?}")),
                    self.out
                        .failures
                        .publish(outputs.failures)
                        .err()
                        .map(|e| format!("{e:?}")),
                ];
                for e in results.into_iter().flatten() {
                    stats.problem("publish_failed", &e);
                }
                let (requests, held) = self.cooldown.filter(outputs.reestimate);
                stats.reestimate_suppressed += held;
                for r in requests {
                    stats.reestimate_sent += 1;
                    if let Err(e) = self.out.reestimate.publish(r) {
                        stats.problem("publish_failed", &format!("reestimate: {e:?}"));
                    }
                }
                for s in statuses.iter().filter(|s| INPUT_STATUSES.contains(s)) {
                    stats.problem(
                        s,
                        "a detection could not be scored (unknown class or bad box)",
                    );
                }
                let latency = received.map(|t| t.elapsed().as_secs_f64() * 1e3);
                if let Some(net) = network_ms {
                    stats.frames_scored += 1;
                    if let Some(l) = latency {
                        if self.latencies.len() < 1 << 20 {
                            self.latencies.push(l);
                            self.network.push(net);
                        }
                    }
                }
                stats.published(
                    latency.filter(|_| network_ms.is_some()),
                    network_ms,
                    statuses.into_iter(),
                );
            }
        }
    }
}
