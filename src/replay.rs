//! Replays a ROS 2 bag through the pipeline, as the live node would have run it: inputs matched
//! by stamp ([`crate::sync`]), converted by [`crate::frontend::convert`], the node's output topics
//! written to a results bag with overlay images, and, when the bag carries ground truth, one
//! evaluation record per detection.
//!
//! Three threads overlap the work: one reads and decodes the bag (CDR, JPEG/PNG), one runs the
//! pipeline, one draws overlays and writes the results bag. Channels between them are bounded,
//! so memory does not grow with the bag's length. Every detection leaves as exactly one
//! `PoseFailure` (scored, or with the reason it could not be), and a damaged bag keeps every
//! result up to the damage.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::time::Instant;

use crate::bag::{BagError, BagOptions, BagReader, BagWriter, Topics};
use crate::eval::folder::{model_keypoints, write_report_folder, FolderError, ReportExtras};
use crate::eval::records::Record;
use crate::eval::report::ProtocolSettings;
use crate::eval::runtime::runtime_table;
use crate::frontend::config::FrontendConfig;
use crate::frontend::convert::{
    compressed_to_rgb, frame_outputs, image_to_rgb, labels_from_image, FrameOutputs, GatePolicy,
    InputDetection, InputSettings, OutputSettings,
};
use crate::frontend::cooldown::Cooldown;
use crate::frontend::dataset::{record_for, InstanceTruth, Sighting, Symmetries};
use crate::frontend::frame::{
    axis_lengths_mm, push_paired, FrameWork, InputEvent, InputSync, OverlayJob, RanFrame,
};
use crate::frontend::target::accepted_in_target;
use crate::frontend::tracking::TrackingStage;
use crate::keypoints::ModelCard;
use crate::mask::LabelImage;
use crate::pipeline::{ObjectResult, Pipeline};
use crate::ros::msgs::diagnostic_msgs::DiagnosticArray;
use crate::ros::msgs::metapose_msgs::{GroundTruthArray, PoseFailureArray, ReestimationRequest};
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::{Detection2DArray, Detection3DArray};
use crate::ros::msgs::visualization_msgs::MarkerArray;
use crate::sync::{FrameSync, MaskPairing, SyncConfig};
use crate::temporal::StabilityGate;
use crate::tf::TransformBuffer;

/// Output topic names (the node's, under its namespace `/metapose`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputTopics {
    /// `metapose_msgs/PoseFailureArray`.
    pub pose_failures: String,
    /// `vision_msgs/Detection3DArray`, every detection.
    pub detections_3d: String,
    /// `vision_msgs/Detection3DArray`, accepted only.
    pub accepted: String,
    /// `metapose_msgs/ReestimationRequest`.
    pub reestimate: String,
    /// `sensor_msgs/CompressedImage` (JPEG) overlays.
    pub overlay: String,
    /// `tf2_msgs/TFMessage`: the accepted objects' frames.
    pub tf: String,
    /// `visualization_msgs/MarkerArray`.
    pub markers: String,
    /// `vision_msgs/Detection3DArray`, accepted only, in the target frame.
    pub accepted_in_target: String,
}

impl Default for OutputTopics {
    fn default() -> Self {
        Self {
            pose_failures: "/metapose/pose_failures".into(),
            detections_3d: "/metapose/detections_3d".into(),
            accepted: "/metapose/accepted".into(),
            reestimate: "/metapose/reestimate".into(),
            overlay: "/metapose/overlay/compressed".into(),
            tf: "/tf".into(),
            markers: "/metapose/markers".into(),
            accepted_in_target: "/metapose/accepted_in_target".into(),
        }
    }
}

/// Replay settings.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Input topics.
    pub topics: Topics,
    /// Output topics.
    pub outputs: OutputTopics,
    /// Stamp matching.
    pub sync: SyncConfig,
    /// Draw and write overlay images.
    pub overlays: bool,
    /// Symmetries for the symmetry-aware error of the records.
    pub symmetries: Symmetries,
    /// Build evaluation records from the bag's ground truth (memory grows with the number of
    /// detections; off when no report is wanted).
    pub records: bool,
    /// Which objects reach the accepted topic (as the node's `gate_policy`).
    pub gate: GatePolicy,
    /// Accepted objects' TF frames prefix (as the node's `publish_tf`, `tf_prefix`); `None`:
    /// no `/tf`.
    pub tf_prefix: Option<String>,
    /// Least stamp time between two re-estimation requests for one object, s (as the node's
    /// `reestimate_cooldown_s`).
    pub reestimate_cooldown_s: f64,
    /// Read an external segmenter's masks from `topics.masks` and pair them with the detections
    /// of the same stamp (as the node's `masks`).
    pub masks: bool,
    /// How camera inputs are read (as the node's `input_is_rectified`, `frame_id`).
    pub input: InputSettings,
    /// Write `~/markers` (as the node's `publish_markers`).
    pub markers: bool,
    /// Also write the accepted objects in this frame, through the bag's `/tf` and `/tf_static`
    /// (as the node's `target_frame`).
    pub target_frame: Option<String>,
    /// Track the objects in this fixed frame through the bag's `/tf` and `/tf_static`, with
    /// the stability gate when set (as the node's `fixed_frame`, `stability_gate`).
    pub fixed_frame: Option<(String, Option<StabilityGate>)>,
}

impl ReplayOptions {
    /// The output settings for detectors of threshold `tau_deg`.
    pub fn output_settings(&self, tau_deg: f64) -> OutputSettings {
        OutputSettings {
            tau_deg,
            gate: self.gate,
            tf_prefix: self.tf_prefix.clone(),
            markers: self.markers,
        }
    }
}

impl ReplayOptions {
    /// The front end's settings that the replay itself applies (stamp matching, gate,
    /// re-estimation cooldown, external masks); the default topics, overlays on, records on.
    /// The pipeline's settings travel with the [`Pipeline`] given to [`replay`].
    pub fn from_config(config: &FrontendConfig) -> Self {
        Self {
            topics: Topics::default(),
            outputs: OutputTopics::default(),
            sync: config.sync_config(),
            overlays: true,
            masks: config.masks,
            symmetries: Symmetries::default(),
            records: true,
            gate: config.gate_policy,
            tf_prefix: config.output_settings().tf_prefix,
            reestimate_cooldown_s: config.reestimate_cooldown_s,
            input: config.input_settings(),
            markers: config.publish_markers,
            target_frame: config.target_frame().map(str::to_string),
            fixed_frame: config
                .fixed_frame()
                .map(|f| (f.to_string(), config.stability())),
        }
    }
}

impl Default for ReplayOptions {
    /// [`ReplayOptions::from_config`] of the default [`FrontendConfig`].
    fn default() -> Self {
        Self::from_config(&FrontendConfig::default())
    }
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ReplaySummary {
    /// Messages read from the input bag.
    pub messages_read: u64,
    /// Frames run through the pipeline.
    pub frames: u64,
    /// Detections that left with a result (every one that entered).
    pub detections: u64,
    /// Detections per status (`ok`, `no_detector`, `no_image`, …).
    pub statuses: BTreeMap<String, u64>,
    /// Input messages that could not be used, by reason (`bad_message:/topic`, …).
    pub skipped: BTreeMap<String, u64>,
    /// Images without detections, by reason.
    pub dropped_images: BTreeMap<String, u64>,
    /// Frames whose accepted objects could not be put in the target frame, by TF lookup
    /// failure (`tf_unknown_frame`, `tf_not_connected`, `tf_extrapolation`).
    pub tf_missing: BTreeMap<String, u64>,
    /// Frames scored without tracking because the fixed frame ← image frame transform was
    /// missing at their stamp, by TF lookup failure (with `fixed_frame`).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub tracking_tf_missing: BTreeMap<String, u64>,
    /// Tracks created in the fixed frame (with `fixed_frame`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracks: Option<u64>,
    /// Where and why reading stopped early, when the bag is damaged.
    pub damage: Option<String>,
    /// Wall time of the whole replay (bag open to results bag closed; the model was loaded
    /// before), s.
    pub wall_s: f64,
    /// CPU time of the process over the same span (every thread: reader, pipeline, writer), s;
    /// `None` where the platform does not say (`/proc/self/stat`).
    pub cpu_s: Option<f64>,
    /// Time inside the keypoint network (crop + inference + decode), s.
    pub network_s: f64,
}

/// The replay's results.
#[derive(Debug, Clone, Default)]
pub struct ReplayOutput {
    /// Counters.
    pub summary: ReplaySummary,
    /// One record per detection that has ground truth in the bag.
    pub records: Vec<Record>,
}

impl ReplayOutput {
    /// Runs the paper's protocol on the records and writes the report folder `dir` (as
    /// `metapose eval` does, without the conformal baseline, which needs a calibration split);
    /// returns the report's short summary ([`crate::eval::report::Report::headline`]), or
    /// `None` when the bag had no ground truth for its detections (no records, no report).
    ///
    /// # Errors
    /// [`FolderError`] when the folder cannot be written.
    pub fn write_report(
        &mut self,
        dir: &Path,
        bag_name: &str,
        card: &ModelCard,
        settings: &ProtocolSettings,
    ) -> Result<Option<String>, FolderError> {
        if self.records.is_empty() {
            return Ok(None);
        }
        let runtime = runtime_table(&self.records);
        let (report, _) = write_report_folder(
            dir,
            bag_name,
            &mut self.records,
            &model_keypoints(&card.objects),
            settings,
            ReportExtras {
                runtime,
                ..Default::default()
            },
        )?;
        Ok(Some(report.headline()))
    }
}

/// Why a replay could not run at all (damage inside the bag is not one: see
/// [`ReplaySummary::damage`]).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The input could not be opened or the results bag written.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// The network failed on a whole frame.
    #[error("frame at {stamp_ns} ns: {source}")]
    Network {
        /// Stamp of the frame.
        stamp_ns: u64,
        /// The cause.
        source: crate::keypoints::NetworkError,
    },
}

/// A unit of work from the reader to the pipeline.
enum Work {
    Frame(FrameWork),
    Truth(GroundTruthArray),
    Progress(u64),
    End {
        messages: u64,
        skipped: BTreeMap<String, u64>,
        dropped_images: BTreeMap<String, u64>,
        damage: Option<String>,
    },
}

/// A unit of work from the pipeline to the writer.
struct Written {
    stamp_ns: u64,
    outputs: FrameOutputs,
    in_target: Option<Detection3DArray>,
    overlay: Option<OverlayJob>,
}

struct ReaderState {
    sync: InputSync,
    input: InputSettings,
    masks: Option<MaskPairing<Detection2DArray, LabelImage>>,
    skipped: BTreeMap<String, u64>,
    dropped_images: BTreeMap<String, u64>,
}

impl ReaderState {
    /// Detections the mask pairing released, into the matcher; a missing mask is counted.
    fn paired(
        &mut self,
        ready: Vec<(u64, Detection2DArray, Option<LabelImage>)>,
    ) -> Vec<InputEvent> {
        let skipped = &mut self.skipped;
        push_paired(&mut self.sync, ready, || bump(skipped, "no_mask"))
    }
}

fn bump(map: &mut BTreeMap<String, u64>, key: &str) {
    *map.entry(key.to_string()).or_default() += 1;
}

/// Reads the bag and feeds the pipeline thread; returns when the bag ends or is damaged.
fn read_bag(
    path: &Path,
    topics: &Topics,
    (sync, masks, input): (SyncConfig, bool, InputSettings),
    tx: &SyncSender<Work>,
) {
    let reader = match BagReader::open(path) {
        Ok(r) => r,
        Err(e) => {
            let _ = tx.send(Work::End {
                messages: 0,
                skipped: BTreeMap::new(),
                dropped_images: BTreeMap::new(),
                damage: Some(e.to_string()),
            });
            return;
        }
    };
    let mut st = ReaderState {
        sync: FrameSync::new(sync),
        input,
        masks: masks.then(|| MaskPairing::new(sync.slop_ns, sync.queue)),
        skipped: BTreeMap::new(),
        dropped_images: BTreeMap::new(),
    };
    let mut damage = None;
    let mut messages = 0;
    for (n, m) in reader.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                tracing::error!(error = %e, "input bag damaged; results up to here are kept");
                damage = Some(e.to_string());
                break;
            }
        };
        messages += 1;
        if n % 64 == 0 && tx.send(Work::Progress(messages)).is_err() {
            return;
        }
        let topic = &*m.topic;
        let events = if topic == topics.image {
            decode_or_skip::<Image>(&m, &mut st.skipped).map(|img| {
                let stamp = img.header.stamp.to_nanos();
                let rgb = image_to_rgb(&img).map_err(|e| e.to_string());
                st.sync.push_image(stamp, (img.header, rgb))
            })
        } else if topic == topics.image_compressed {
            decode_or_skip::<CompressedImage>(&m, &mut st.skipped).map(|img| {
                let stamp = img.header.stamp.to_nanos();
                let rgb = compressed_to_rgb(&img).map_err(|e| e.to_string());
                st.sync.push_image(stamp, (img.header, rgb))
            })
        } else if topic == topics.camera_info {
            decode_or_skip::<CameraInfo>(&m, &mut st.skipped)
                .map(|info| st.sync.push_info(info.header.stamp.to_nanos(), info))
        } else if topic == topics.detections {
            decode_or_skip::<Detection2DArray>(&m, &mut st.skipped).map(|d| {
                let stamp = d.header.stamp.to_nanos();
                match st.masks.as_mut() {
                    Some(p) => {
                        let ready = p.push_detections(stamp, d);
                        st.paired(ready)
                    }
                    None => st.sync.push_detections(stamp, (d.header.clone(), d, None)),
                }
            })
        } else if masks && topic == topics.masks {
            decode_or_skip::<Image>(&m, &mut st.skipped).map(|img| {
                let stamp = img.header.stamp.to_nanos();
                match labels_from_image(&img) {
                    Ok(labels) => {
                        let ready = st
                            .masks
                            .as_mut()
                            .map_or_else(Vec::new, |p| p.push_mask(stamp, labels));
                        st.paired(ready)
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "segmenter mask not used");
                        bump(&mut st.skipped, "bad_mask");
                        Vec::new()
                    }
                }
            })
        } else if topic == topics.ground_truth {
            if let Some(gt) = decode_or_skip::<GroundTruthArray>(&m, &mut st.skipped) {
                if tx.send(Work::Truth(gt)).is_err() {
                    return;
                }
            }
            None
        } else {
            None
        };
        for ev in events.unwrap_or_default() {
            if !forward(ev, &mut st, tx) {
                return;
            }
        }
    }
    let waiting = st.masks.as_mut().map_or_else(Vec::new, MaskPairing::flush);
    let mut tail = st.paired(waiting);
    tail.extend(st.sync.flush());
    for ev in tail {
        if !forward(ev, &mut st, tx) {
            return;
        }
    }
    let _ = tx.send(Work::End {
        messages,
        skipped: st.skipped,
        dropped_images: st.dropped_images,
        damage,
    });
}

fn decode_or_skip<T: crate::ros::RosMessage>(
    m: &crate::bag::BagMessage,
    skipped: &mut BTreeMap<String, u64>,
) -> Option<T> {
    match m.decode::<T>() {
        Ok(v) => Some(v),
        Err(e) => {
            tracing::warn!(topic = %m.topic, error = %e, "skipping a message that does not decode");
            bump(skipped, &format!("bad_message:{}", m.topic));
            None
        }
    }
}

/// Every transform of the bag's `/tf` and `/tf_static`, for `target_frame` (read before the
/// replay, so that a frame's lookup sees the transforms around its stamp as a live node would
/// once they have arrived); refused transforms are counted in `skipped` as `bad_transform`.
fn read_transforms(
    path: &Path,
    topics: &Topics,
    skipped: &mut BTreeMap<String, u64>,
) -> TransformBuffer {
    let mut tf = TransformBuffer::new(u64::MAX);
    let Ok(reader) = BagReader::open(path) else {
        return tf;
    };
    for m in reader {
        let Ok(m) = m else { break };
        let is_static = *m.topic == *topics.tf_static;
        if !is_static && *m.topic != *topics.tf {
            continue;
        }
        if let Some(msg) = decode_or_skip::<TFMessage>(&m, skipped) {
            for e in tf.insert_message(&msg, is_static) {
                tracing::warn!(error = %e, "transform not used");
                bump(skipped, "bad_transform");
            }
        }
    }
    tf
}

/// Turns a sync event into work; false when the pipeline thread has gone.
fn forward(ev: InputEvent, st: &mut ReaderState, tx: &SyncSender<Work>) -> bool {
    match FrameWork::from_event(ev, &st.input) {
        Ok(work) => tx.send(Work::Frame(work)).is_ok(),
        Err(reason) => {
            bump(&mut st.dropped_images, reason.name());
            true
        }
    }
}

/// Draws overlays and writes the results bag.
fn write_results(out: &Path, topics: &OutputTopics, rx: Receiver<Written>) -> Result<(), BagError> {
    let mut bag = BagWriter::create(out, BagOptions::default())?;
    let failures = bag.channel::<PoseFailureArray>(&topics.pose_failures)?;
    let det3 = bag.channel::<Detection3DArray>(&topics.detections_3d)?;
    let accepted = bag.channel::<Detection3DArray>(&topics.accepted)?;
    let reestimate = bag.channel::<ReestimationRequest>(&topics.reestimate)?;
    let overlay_ch = bag.channel::<CompressedImage>(&topics.overlay)?;
    let tf = bag.channel::<TFMessage>(&topics.tf)?;
    let markers = bag.channel::<MarkerArray>(&topics.markers)?;
    let in_target = bag.channel::<Detection3DArray>(&topics.accepted_in_target)?;
    let _ = bag.channel::<DiagnosticArray>("/diagnostics")?;
    for w in rx {
        let t = w.stamp_ns;
        bag.write(failures, t, &w.outputs.failures)?;
        bag.write(det3, t, &w.outputs.detections_3d)?;
        bag.write(accepted, t, &w.outputs.accepted)?;
        for r in &w.outputs.reestimate {
            bag.write(reestimate, t, r)?;
        }
        if !w.outputs.tf.transforms.is_empty() {
            bag.write(tf, t, &w.outputs.tf)?;
        }
        if !w.outputs.markers.markers.is_empty() {
            bag.write(markers, t, &w.outputs.markers)?;
        }
        if let Some(m) = &w.in_target {
            bag.write(in_target, t, m)?;
        }
        if let Some(img) = w.overlay.and_then(OverlayJob::encode) {
            bag.write(overlay_ch, t, &img)?;
        }
    }
    bag.finish()
}

/// Replays `input` into the results bag `output`; `progress` gets the input messages read.
///
/// # Errors
/// [`ReplayError`] when the results bag cannot be written or the network fails on a frame.
pub fn replay(
    input: &Path,
    output: &Path,
    pipeline: &mut Pipeline,
    options: &ReplayOptions,
    mut progress: impl FnMut(u64),
) -> Result<ReplayOutput, ReplayError> {
    let start = Instant::now();
    let cpu_start = crate::process_stats::cpu_seconds();
    let (work_tx, work_rx) = sync_channel::<Work>(4);
    let (out_tx, out_rx) = sync_channel::<Written>(4);
    let mut result = ReplayOutput::default();
    let card = pipeline.network().card().clone();
    let settings = options.output_settings(pipeline.config().tau_deg);
    let axis_mm = axis_lengths_mm(&card);
    let mut cooldown = Cooldown::new(options.reestimate_cooldown_s);
    let mut truths: BTreeMap<u64, GroundTruthArray> = BTreeMap::new();
    let mut pending: BTreeMap<u64, Vec<(Sighting, InputDetection, ObjectResult)>> = BTreeMap::new();
    let mut tf_skipped = BTreeMap::new();
    let transforms = (options.target_frame.is_some() || options.fixed_frame.is_some())
        .then(|| read_transforms(input, &options.topics, &mut tf_skipped));
    let mut tracking = options
        .fixed_frame
        .as_ref()
        .map(|(frame, gate)| TrackingStage::new(frame, pipeline, *gate));
    let written = std::thread::scope(|s| -> Result<(), ReplayError> {
        let topics = options.topics.clone();
        let reading = (options.sync, options.masks, options.input.clone());
        s.spawn(move || read_bag(input, &topics, reading, &work_tx));
        let writer = s.spawn(|| write_results(output, &options.outputs, out_rx));
        let run = || -> Result<(), ReplayError> {
            for work in work_rx {
                let work = match work {
                    Work::Progress(n) => {
                        progress(n);
                        continue;
                    }
                    Work::Truth(_) if !options.records => continue,
                    Work::Truth(gt) => {
                        let stamp = gt.header.stamp.to_nanos();
                        if let Some(list) = pending.remove(&stamp) {
                            score(&mut result.records, list, &gt, &options.symmetries);
                        }
                        truths.insert(stamp, gt);
                        // Keep a bounded window of ground truth (it arrives beside its frame).
                        while truths.len() > 64 {
                            truths.pop_first();
                        }
                        continue;
                    }
                    Work::End {
                        messages,
                        skipped,
                        dropped_images,
                        damage,
                    } => {
                        result.summary.messages_read = messages;
                        result.summary.skipped = skipped;
                        for (k, v) in std::mem::take(&mut tf_skipped) {
                            *result.summary.skipped.entry(k).or_default() += v;
                        }
                        result.summary.dropped_images = dropped_images;
                        result.summary.damage = damage;
                        break;
                    }
                    Work::Frame(work) => work,
                };
                let stamp = work.header().stamp.to_nanos();
                let mut ran = work.run(pipeline).map_err(|f| ReplayError::Network {
                    stamp_ns: stamp,
                    source: f.source,
                })?;
                if let (Some(stage), Some(tf)) = (tracking.as_mut(), &transforms) {
                    if let Err(e) = stage.apply(&mut ran, tf, pipeline.config().tau_deg) {
                        bump(&mut result.summary.tracking_tf_missing, e.reason());
                    }
                }
                let k = match &ran.scene {
                    Some((_, camera)) => {
                        result.summary.frames += 1;
                        result.summary.network_s += ran.network_us() * 1e-6;
                        camera.intrinsics.to_k()
                    }
                    None => [0.0; 9],
                };
                let mut outputs = frame_outputs(
                    &ran.header,
                    &ran.detections,
                    &ran.results,
                    &card,
                    &settings,
                    0.0,
                );
                outputs.reestimate = cooldown.filter(std::mem::take(&mut outputs.reestimate)).0;
                let in_target = match (&options.target_frame, &transforms) {
                    (Some(frame), Some(tf)) => {
                        match accepted_in_target(&outputs.accepted, frame, tf) {
                            Ok(m) => Some(m),
                            Err(e) => {
                                bump(&mut result.summary.tf_missing, e.reason());
                                None
                            }
                        }
                    }
                    _ => None,
                };
                for r in &ran.results {
                    result.summary.detections += 1;
                    bump(&mut result.summary.statuses, r.status.name());
                }
                let overlay = if options.overlays {
                    OverlayJob::new(&mut ran, &outputs, &axis_mm)
                } else {
                    None
                };
                let RanFrame {
                    detections,
                    results,
                    ..
                } = ran;
                let list: Vec<_> = detections
                    .into_iter()
                    .zip(results)
                    .map(|(d, r)| {
                        (
                            Sighting {
                                scene_id: 0,
                                im_id: 0,
                                k,
                                bbox: d.detection.bbox_px,
                            },
                            d,
                            r,
                        )
                    })
                    .collect();
                if options.records {
                    match truths.get(&stamp) {
                        Some(gt) => score(&mut result.records, list, gt, &options.symmetries),
                        None => {
                            pending.insert(stamp, list);
                        }
                    }
                }
                if out_tx
                    .send(Written {
                        stamp_ns: stamp,
                        outputs,
                        in_target,
                        overlay,
                    })
                    .is_err()
                {
                    break;
                }
            }
            Ok(())
        };
        let ran = run();
        drop(out_tx);
        let wrote = writer.join().expect("writer thread does not panic");
        ran?;
        wrote?;
        Ok(())
    });
    written?;
    result.summary.tracks = tracking.map(|t| t.tracks_created());
    result.summary.wall_s = start.elapsed().as_secs_f64();
    result.summary.cpu_s = cpu_start
        .zip(crate::process_stats::cpu_seconds())
        .map(|(a, b)| b - a);
    Ok(result)
}

/// Records for one frame's results against its ground truth (matched by detection id =
/// instance index), stamped with the frame's stamp; detections without a matching instance
/// get no record.
fn score(
    records: &mut Vec<Record>,
    list: Vec<(Sighting, InputDetection, ObjectResult)>,
    gt: &GroundTruthArray,
    symmetries: &Symmetries,
) {
    for (mut at, d, r) in list {
        let Some(truth) =
            d.id.parse::<u32>()
                .ok()
                .and_then(|inst| gt.objects.iter().find(|o| o.instance == inst))
        else {
            tracing::warn!(id = %d.id, "detection has no ground-truth instance; not evaluated");
            continue;
        };
        let Some(pose) = truth.pose.to_pose_mm() else {
            continue;
        };
        at.scene_id = gt.scene_id;
        at.im_id = gt.im_id;
        let mut record = record_for(
            &at,
            &r,
            &InstanceTruth {
                obj_id: truth.object_id,
                inst: truth.instance as usize,
                pose,
                visib_fract: Some(truth.visib_fract),
            },
            symmetries,
        );
        record.stamp_ns = Some(gt.header.stamp.to_nanos());
        records.push(record);
    }
}
