//! The node's input side: received messages are decoded, matched by stamp and handed to the
//! worker (newest frame wins); everything that cannot be scored is queued as unscorable work
//! with its reason, and every problem is counted.

use std::collections::BTreeMap;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use futures::stream::Stream;

use super::mailbox::Mailbox;
use super::stats::Stats;
use image::RgbImage;

use crate::frontend::convert::{
    camera_from_info, compressed_to_rgb, image_to_rgb, labels_from_image, InputError, InputSettings,
};
use crate::frontend::frame::{push_paired, FrameWork, InputEvent, InputSync};
use crate::mask::LabelImage;
use crate::pipeline::{InputReason, Status};
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::std_msgs::Header;
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::Detection2DArray;
use crate::sync::MaskPairing;

/// Work the input side hands to the worker: what to run and when its image arrived.
pub(super) struct Job {
    pub(super) work: FrameWork,
    pub(super) received: Option<Instant>,
}

/// One received message (boxed: images are large), or why a sample did not deserialise.
pub(super) enum Input {
    Image(Box<Image>),
    Compressed(Box<CompressedImage>),
    Info(Box<CameraInfo>),
    Detections(Box<Detection2DArray>),
    Masks(Box<Image>),
    /// `/tf` (false) or `/tf_static` (true), for `target_frame`.
    Tf(Box<TFMessage>, bool),
    Bad(&'static str, String),
}

/// The merged stream of every input subscription.
pub(super) type InputStream<'a> = Pin<Box<dyn Stream<Item = Input> + 'a>>;

/// The input side: state it owns while the node runs.
pub(super) struct Intake {
    pub(super) sync: InputSync,
    /// How camera inputs are read.
    pub(super) input: InputSettings,
    /// Pairs detections with the segmenter's masks (parameter `masks`).
    pub(super) masks: Option<MaskPairing<Detection2DArray, LabelImage>>,
    pub(super) mailbox: Arc<Mailbox<Job, Job>>,
    pub(super) received_at: BTreeMap<u64, Instant>,
    pub(super) stats: Stats,
}

impl Intake {
    pub(super) fn submit(&mut self, events: Vec<InputEvent>) {
        for ev in events {
            let work = match FrameWork::from_event(ev, &self.input) {
                Ok(w) => w,
                Err(reason) => {
                    self.stats.problem(
                        reason.name(),
                        "an image found no detections within the slop",
                    );
                    continue;
                }
            };
            let stamp = work.header().stamp.to_nanos();
            let job = Job {
                received: self.received_at.get(&stamp).copied(),
                work,
            };
            match job.work {
                FrameWork::Scorable { .. } => {
                    if let Some(stale) = self.mailbox.put_frame(job) {
                        self.stats.problem(
                            "stale_frame",
                            "a newer frame arrived before the network was free; the older one is reported unscored",
                        );
                        self.unscorable(Job {
                            work: stale.work.into_unscorable(Status::bad_input(
                                InputReason::StaleFrame,
                                "dropped for a newer frame while the network was busy",
                            )),
                            received: stale.received,
                        });
                    }
                }
                FrameWork::Unscorable { ref status, .. } => {
                    // Bad images and camera infos were counted when they arrived.
                    let reason = status.input_reason();
                    if !matches!(
                        reason,
                        Some(InputReason::BadImage | InputReason::BadCameraInfo)
                    ) {
                        let name = reason.map_or(status.name(), InputReason::name);
                        let detail = format!("detections not scored: {status}");
                        self.stats.problem(name, &detail);
                    }
                    self.unscorable(job);
                }
            }
        }
        while self.received_at.len() > 256 {
            self.received_at.pop_first();
        }
    }

    pub(super) fn unscorable(&mut self, job: Job) {
        if self.mailbox.put_unscorable(job).is_err() {
            self.stats.problem(
                "worker_backlog",
                "unscorable work queue full; these detections are not reported",
            );
        }
    }

    /// A received image, decoded or not: counted, timed, into the matcher.
    fn image(&mut self, header: Header, rgb: Result<RgbImage, InputError>) -> Vec<InputEvent> {
        self.stats.received("image");
        let frame = if header.frame_id.is_empty() {
            &self.input.frame_id
        } else {
            &header.frame_id
        };
        self.stats.camera_frame(frame);
        let stamp = header.stamp.to_nanos();
        self.received_at.insert(stamp, Instant::now());
        let rgb = rgb.map_err(|e| {
            self.stats.problem(e.name(), &e.to_string());
            e.to_string()
        });
        self.sync.push_image(stamp, (header, rgb))
    }

    pub(super) fn on_input(&mut self, input: Input) {
        let events = match input {
            Input::Bad(topic, why) => {
                self.stats.problem(
                    &format!("bad_message:{topic}"),
                    &format!("a message on {topic} does not deserialise: {why}"),
                );
                return;
            }
            Input::Image(img) => {
                let rgb = image_to_rgb(&img);
                self.image(img.header, rgb)
            }
            Input::Compressed(img) => {
                let rgb = compressed_to_rgb(&img);
                self.image(img.header, rgb)
            }
            Input::Info(info) => {
                self.stats.received("camera_info");
                if let Err(e) = camera_from_info(&info, self.input.rectified) {
                    self.stats.problem(e.name(), &e.to_string());
                }
                self.sync.push_info(info.header.stamp.to_nanos(), *info)
            }
            Input::Detections(d) => {
                self.stats.received("detections");
                let stamp = d.header.stamp.to_nanos();
                match self.masks.as_mut() {
                    Some(p) => {
                        let ready = p.push_detections(stamp, *d);
                        self.paired(ready)
                    }
                    None => self
                        .sync
                        .push_detections(stamp, (d.header.clone(), *d, None)),
                }
            }
            // TF feeds the output side's transform buffer; the node's loop routes it there.
            Input::Tf(..) => return,
            Input::Masks(m) => {
                self.stats.received("masks");
                let stamp = m.header.stamp.to_nanos();
                match (labels_from_image(&m), self.masks.as_mut()) {
                    (Ok(labels), Some(p)) => {
                        let ready = p.push_mask(stamp, labels);
                        self.paired(ready)
                    }
                    (Err(e), _) => {
                        self.stats
                            .problem("bad_mask", &format!("mask not used: {e}"));
                        Vec::new()
                    }
                    (Ok(_), None) => Vec::new(),
                }
            }
        };
        self.submit(events);
    }

    /// Detections the mask pairing released, into the matcher; a missing mask is counted (the
    /// mask head stands in).
    fn paired(
        &mut self,
        ready: Vec<(u64, Detection2DArray, Option<LabelImage>)>,
    ) -> Vec<InputEvent> {
        let stats = &mut self.stats;
        push_paired(&mut self.sync, ready, || {
            stats.problem(
                "no_mask",
                "no segmenter mask arrived for these detections; the mask head stands in",
            );
        })
    }

    /// At shutdown: detections still waiting for a mask go on without one.
    pub(super) fn flush_masks(&mut self) {
        if let Some(p) = self.masks.as_mut() {
            let ready = p.flush();
            let events = self.paired(ready);
            self.submit(events);
        }
    }
}
