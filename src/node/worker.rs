//! The node's worker thread: owns the pipeline, takes work from the mailbox, runs it exactly as
//! `metapose replay` does and hands the output messages (then the overlay) to the output side.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::intake::Job;
use super::live_params::Change;
use super::mailbox::{Mailbox, Next};
use super::publish::SharedTf;
use crate::frontend::convert::{frame_outputs, FrameOutputs, OutputSettings};
use crate::frontend::frame::{axis_lengths_mm, OverlayJob};
use crate::frontend::tracking::TrackingStage;
use crate::pipeline::Pipeline;
use crate::ros::msgs::sensor_msgs::CompressedImage;

/// What the worker hands back.
pub(super) enum Done {
    Outputs {
        outputs: Box<FrameOutputs>,
        statuses: Vec<&'static str>,
        received: Option<Instant>,
        /// Time in the keypoint network (crop + inference + decode), ms; `None` when unscored.
        network_ms: Option<f64>,
        /// Why the frame was not tracked (`fixed_frame`): the TF lookup's reason and message.
        tracking_missing: Option<(&'static str, String)>,
    },
    Overlay(CompressedImage),
}

pub(super) fn spawn_worker(
    mut pipeline: Pipeline,
    mailbox: Arc<Mailbox<Job, Job>>,
    done: tokio::sync::mpsc::Sender<Done>,
    (mut settings, changes): (OutputSettings, Arc<Mutex<Vec<Change>>>),
    overlay: bool,
    mut tracking: Option<(TrackingStage, SharedTf)>,
) -> std::thread::JoinHandle<()> {
    std::thread::Builder::new()
        .name("metapose-worker".into())
        .spawn(move || {
            let card = pipeline.network().card().clone();
            let axis_mm = axis_lengths_mm(&card);
            while let Some(next) = mailbox.take() {
                let job = match next {
                    Next::Frame(j) | Next::Unscorable(j) => j,
                };
                // Live parameter changes take effect from this frame.
                for change in std::mem::take(&mut *changes.lock().expect("live changes lock")) {
                    match change {
                        Change::Tau(t) => {
                            pipeline.set_tau(t);
                            settings.tau_deg = t;
                        }
                        Change::Threshold(object, t) => pipeline.set_threshold(&object, t),
                        Change::Gate(g) => settings.gate = g,
                        Change::Cooldown(_) => {}
                    }
                }
                let ran = job.work.run(&mut pipeline).or_else(|failure| {
                    // The network failed on the whole frame: its detections leave unscored.
                    tracing::error!(error = %failure, "keypoint network failed on a frame");
                    failure.into_unscorable().run(&mut pipeline)
                });
                let Ok(mut ran) = ran else { continue };
                // The buffer is locked for the lookup only, not for the tracking.
                let tracking_missing = tracking.as_mut().and_then(|(stage, tf)| {
                    let found = stage.locate(&ran, &tf.lock().expect("tf lock"));
                    match found {
                        Ok(Some(world_from_camera)) => {
                            stage.track(&mut ran, &world_from_camera, pipeline.config().tau_deg);
                            None
                        }
                        Ok(None) => None,
                        Err(e) => Some((e.reason(), e.to_string())),
                    }
                });
                let network_ms = ran.scene.is_some().then(|| ran.network_us() * 1e-3);
                let latency_ms = job
                    .received
                    .map(|t| t.elapsed().as_secs_f64() * 1e3)
                    .unwrap_or(0.0);
                let outputs = frame_outputs(
                    &ran.header,
                    &ran.detections,
                    &ran.results,
                    &card,
                    &settings,
                    latency_ms,
                );
                let job_overlay = if overlay {
                    OverlayJob::new(&mut ran, &outputs, &axis_mm)
                } else {
                    None
                };
                let statuses = ran.results.iter().map(|r| r.status.name()).collect();
                let sent = done.blocking_send(Done::Outputs {
                    outputs: Box::new(outputs),
                    statuses,
                    received: job.received,
                    network_ms,
                    tracking_missing,
                });
                if sent.is_err() {
                    break;
                }
                if let Some(img) = job_overlay.and_then(OverlayJob::encode) {
                    let _ = done.blocking_send(Done::Overlay(img));
                }
            }
        })
        .expect("spawning a thread")
}
