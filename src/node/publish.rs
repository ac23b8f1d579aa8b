//! The node's output side: publishes each frame's messages (reliable), applies the
//! re-estimation cooldown, counts statuses and keeps the run's latency samples.

use ros2_client::Publisher;

use super::stats::Stats;
use super::worker::Done;
use crate::frontend::cooldown::Cooldown;
use crate::ros::msgs::diagnostic_msgs::DiagnosticArray;
use crate::ros::msgs::metapose_msgs::{PoseFailureArray, ReestimationRequest};
use crate::ros::msgs::sensor_msgs::CompressedImage;
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::Detection3DArray;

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
}

/// The output side: publishers, the re-estimation cooldown and the run's latency samples.
pub(super) struct Publishing {
    pub(super) out: Outputs,
    pub(super) cooldown: Cooldown,
    pub(super) latencies: Vec<f64>,
    pub(super) network: Vec<f64>,
}

impl Publishing {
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
            } => {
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
