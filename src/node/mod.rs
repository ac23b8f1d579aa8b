//! The live ROS 2 node: image, camera_info and detections in; `~/pose_failures`,
//! `~/detections_3d`, `~/accepted`, `~/reestimate`, `/diagnostics`, `/tf`, `~/markers`, and
//! optionally `~/accepted_in_target` (with `target_frame`, fed by `/tf` and `/tf_static`) and
//! an overlay out.
//!
//! Two threads, data flowing one way. The input side (`intake`, on a tokio task with
//! ros2-client) receives and decodes messages, matches them by stamp ([`crate::sync`]) and hands
//! frames to the worker through a [`mailbox::Mailbox`] where the newest frame wins (or the
//! `frame_queue_depth` newest wait in order). The worker
//! (`worker`) owns the [`Pipeline`] and runs exactly what `metapose replay` runs
//! ([`crate::frontend::frame`], [`crate::frontend::convert`]); the node adds no pipeline code. The output
//! side (`publish`) publishes what the worker returns, back on the tokio task. Every
//! detection that comes in leaves as one `PoseFailure`, scored or with the reason it was not
//! (including frames dropped as stale). SIGINT/SIGTERM stop intake, flush what is pending and in
//! flight, publish it, and exit.

mod intake;
pub mod live_params;
pub mod mailbox;
pub mod params;
mod publish;
pub mod stats;
mod worker;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

use futures::stream::{select_all, StreamExt};

use crate::frontend::config::LoadError;
use crate::frontend::cooldown::Cooldown;
use crate::live::dds::{self, resolve_name, DdsError, DdsOptions};
use crate::pipeline::Pipeline;
use crate::ros::msgs::builtin_interfaces::Time;
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::Detection2DArray;
use crate::sync::{FrameSync, MaskPairing};
use crate::tf::TransformBuffer;
use intake::{Input, InputStream, Intake};
use live_params::{Change, LiveRules};
use mailbox::Mailbox;
use params::{ImageTransport, NodeParams, RosArgs};
use publish::{Outputs, Publishing, SharedTf, TargetOutput};
use stats::{percentiles, Stats};
use worker::{spawn_worker, Done};

/// The node's identity and settings after `--ros-args`.
#[derive(Debug, Clone)]
pub struct NodeSetup {
    /// Namespace, `/` or `/a/b`.
    pub namespace: String,
    /// Node name.
    pub name: String,
    /// Parameters.
    pub params: NodeParams,
    /// Remappings, both sides resolved (absolute names).
    pub remaps: Vec<(String, String)>,
}

impl NodeSetup {
    /// From the node's command-line arguments (`--ros-args …`).
    ///
    /// # Errors
    /// A bad argument, params file or parameter.
    pub fn from_args<S: AsRef<str>>(args: &[S]) -> Result<Self, params::ParamError> {
        let ros = RosArgs::parse(args)?;
        let namespace = ros.namespace.clone().unwrap_or_else(|| "/".into());
        let name = ros.node_name.clone().unwrap_or_else(|| "metapose".into());
        let params = NodeParams::resolve(&ros, &namespace, &name)?;
        let remaps = ros
            .remaps
            .iter()
            .map(|(f, t)| {
                (
                    resolve_name(f, &namespace, &name),
                    resolve_name(t, &namespace, &name),
                )
            })
            .collect();
        Ok(Self {
            namespace,
            name,
            params,
            remaps,
        })
    }

    /// The absolute topic a node-relative name (`image`, `~/accepted`, `/diagnostics`) maps to.
    pub fn topic(&self, name: &str) -> String {
        let resolved = resolve_name(name, &self.namespace, &self.name);
        self.remaps
            .iter()
            .find(|(from, _)| *from == resolved)
            .map(|(_, to)| to.clone())
            .unwrap_or(resolved)
    }

    /// The compressed image topic: `<image>/compressed` after `image` is remapped (as
    /// image_transport does), unless `image/compressed` itself is remapped.
    pub fn compressed_image_topic(&self) -> String {
        let own = resolve_name("image/compressed", &self.namespace, &self.name);
        let mapped = self.topic("image/compressed");
        if mapped != own {
            mapped
        } else {
            format!("{}/compressed", self.topic("image"))
        }
    }

    /// Fully qualified node name.
    pub fn fqn(&self) -> String {
        resolve_name("~", &self.namespace, &self.name)
    }
}

/// What the node did, printed as JSON when it stops.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NodeSummary {
    /// Messages received per input.
    pub received: BTreeMap<String, u64>,
    /// Frames the pipeline ran.
    pub frames_scored: u64,
    /// Frames published (scored or not).
    pub frames_published: u64,
    /// Detections published, by status.
    pub statuses: BTreeMap<String, u64>,
    /// Inputs dropped or unusable, by reason.
    pub problems: BTreeMap<String, u64>,
    /// Image-in → results-out latency, median over the run, ms.
    pub latency_p50_ms: Option<f64>,
    /// Same, 99th percentile, ms.
    pub latency_p99_ms: Option<f64>,
    /// Keypoint network time per scored frame (all its crops, one batch), median, ms.
    pub network_p50_ms: Option<f64>,
    /// Same, 99th percentile, ms.
    pub network_p99_ms: Option<f64>,
}

fn now_time() -> Time {
    let ns = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    Time::from_nanos(ns)
}

/// One of the node's own log lines on `/rosout`.
fn publish_rosout(node: &ros2_client::Node, line: crate::live::rosout::LogLine) {
    use ros2_client::log::LogLevel;
    use ros2_client::RosoutRaw;
    let level = match line.level {
        tracing::Level::ERROR => LogLevel::Error,
        tracing::Level::WARN => LogLevel::Warn,
        tracing::Level::INFO => LogLevel::Info,
        _ => LogLevel::Debug,
    };
    node.rosout_raw(
        ros2_client::builtin_interfaces::Time::now(),
        level,
        node.base_name(),
        &line.message,
        &line.file,
        &line.target,
        line.line,
    );
}

/// Why the node could not start (bad input while running is never an error).
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The pipeline could not be loaded (model, onnxruntime, detectors, thresholds, renderer).
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The async runtime could not be built.
    #[error("tokio runtime: {0}")]
    Runtime(#[source] std::io::Error),
    /// DDS could not be set up (domain id, participant, topics).
    #[error(transparent)]
    Dds(#[from] DdsError),
    /// ros2-client's spinner could not be made.
    #[error("ros2-client spinner: {0}")]
    Spinner(String),
}

/// Runs the node until SIGINT or SIGTERM; returns what it did.
///
/// # Errors
/// The pipeline cannot be loaded or DDS cannot be set up. Bad input is never an error.
pub fn run(setup: NodeSetup) -> Result<NodeSummary, NodeError> {
    let pipeline = setup.params.frontend.load_pipeline()?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(NodeError::Runtime)?;
    runtime.block_on(serve(setup, pipeline))
}

/// Shutdown on SIGINT or SIGTERM.
async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = tokio::signal::ctrl_c().await;
}

async fn serve(setup: NodeSetup, pipeline: Pipeline) -> Result<NodeSummary, NodeError> {
    let p = &setup.params;
    let context = DdsOptions::from_env(p.loopback_only)?.context()?;
    let rules = LiveRules::new(&p.frontend, &pipeline);
    let declared = rules.declared(&pipeline);
    let (param_tx, mut param_rx) = tokio::sync::mpsc::unbounded_channel::<Change>();
    let live_changes: Arc<std::sync::Mutex<Vec<Change>>> = Arc::default();
    let (options, armed) = rules.node_options(declared, live_changes.clone(), param_tx);
    let mut node = dds::new_node_with(&context, &setup.namespace, &setup.name, options)?;
    armed.store(true, std::sync::atomic::Ordering::SeqCst);
    let mut rosout = crate::live::rosout::attach();
    let input_qos = dds::sensor_qos(p.input_depth);
    let output_qos = dds::reliable_qos(p.output_depth);
    let (image_sub, compressed_sub) = match p.image_transport {
        ImageTransport::Raw => (
            Some(dds::subscription::<Image>(
                &mut node,
                &setup.topic("image"),
                input_qos.clone(),
            )?),
            None,
        ),
        ImageTransport::Compressed => (
            None,
            Some(dds::subscription::<CompressedImage>(
                &mut node,
                &setup.compressed_image_topic(),
                input_qos.clone(),
            )?),
        ),
    };
    let info_qos = if p.camera_info_transient_local {
        dds::latched_qos(p.input_depth)
    } else {
        input_qos.clone()
    };
    let info_sub =
        dds::subscription::<CameraInfo>(&mut node, &setup.topic("camera_info"), info_qos)?;
    // TF's listener QoS: /tf reliable, volatile, keep last 100; /tf_static transient local.
    let looks_up = p.frontend.target_frame().is_some() || p.frontend.fixed_frame().is_some();
    let shared_tf: Option<SharedTf> =
        looks_up.then(|| Arc::new(Mutex::new(TransformBuffer::default())));
    let tf_subs = match looks_up {
        true => Some((
            dds::subscription::<TFMessage>(&mut node, "/tf", dds::reliable_qos(100))?,
            dds::subscription::<TFMessage>(&mut node, "/tf_static", dds::latched_qos(100))?,
        )),
        false => None,
    };
    let det_sub = dds::subscription::<Detection2DArray>(
        &mut node,
        &setup.topic("detections"),
        input_qos.clone(),
    )?;
    let mask_sub = if p.frontend.masks {
        Some(dds::subscription::<Image>(
            &mut node,
            &setup.topic("masks"),
            input_qos.clone(),
        )?)
    } else {
        None
    };
    let out = Outputs {
        failures: dds::publisher(
            &mut node,
            &setup.topic("~/pose_failures"),
            output_qos.clone(),
        )?,
        detections_3d: dds::publisher(
            &mut node,
            &setup.topic("~/detections_3d"),
            output_qos.clone(),
        )?,
        accepted: dds::publisher(&mut node, &setup.topic("~/accepted"), output_qos.clone())?,
        reestimate: dds::publisher(&mut node, &setup.topic("~/reestimate"), output_qos.clone())?,
        diagnostics: dds::publisher(&mut node, &setup.topic("/diagnostics"), output_qos.clone())?,
        overlay: if p.overlay {
            Some(dds::publisher(
                &mut node,
                &setup.topic("~/overlay/compressed"),
                dds::sensor_qos(2),
            )?)
        } else {
            None
        },
        // TF's own QoS for /tf: reliable, volatile, keep last 100.
        tf: if p.frontend.publish_tf {
            Some(dds::publisher(&mut node, "/tf", dds::reliable_qos(100))?)
        } else {
            None
        },
        markers: if p.frontend.publish_markers {
            Some(dds::publisher(
                &mut node,
                &setup.topic("~/markers"),
                output_qos.clone(),
            )?)
        } else {
            None
        },
        target: match p.frontend.target_frame() {
            Some(frame) => Some(TargetOutput {
                frame: frame.to_string(),
                publisher: dds::publisher(
                    &mut node,
                    &setup.topic("~/accepted_in_target"),
                    output_qos.clone(),
                )?,
            }),
            None => None,
        },
    };
    let spinner = node
        .spinner()
        .map_err(|e| NodeError::Spinner(format!("{e:?}")))?;
    tokio::spawn(spinner.spin());

    let mut streams: Vec<InputStream<'_>> = vec![
        Box::pin(info_sub.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Info(Box::new(m)),
            Err(e) => Input::Bad("camera_info", e.to_string()),
        })),
        Box::pin(det_sub.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Detections(Box::new(m)),
            Err(e) => Input::Bad("detections", e.to_string()),
        })),
    ];
    if let Some(s) = &image_sub {
        streams.push(Box::pin(s.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Image(Box::new(m)),
            Err(e) => Input::Bad("image", e.to_string()),
        })));
    }
    if let Some(s) = &compressed_sub {
        streams.push(Box::pin(s.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Compressed(Box::new(m)),
            Err(e) => Input::Bad("image", e.to_string()),
        })));
    }
    if let Some((tf, tf_static)) = &tf_subs {
        streams.push(Box::pin(tf.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Tf(Box::new(m), false),
            Err(e) => Input::Bad("/tf", e.to_string()),
        })));
        streams.push(Box::pin(tf_static.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Tf(Box::new(m), true),
            Err(e) => Input::Bad("/tf_static", e.to_string()),
        })));
    }
    if let Some(s) = &mask_sub {
        streams.push(Box::pin(s.async_stream().map(|r| match r {
            Ok((m, _)) => Input::Masks(Box::new(m)),
            Err(e) => Input::Bad("masks", e.to_string()),
        })));
    }
    let mut inputs = select_all(streams);

    let mailbox = Arc::new(Mailbox::new(p.frame_queue_depth, 256));
    let (done_tx, mut done_rx) = tokio::sync::mpsc::channel::<Done>(16);
    let f = &p.frontend;
    let tracking = f.tracking(&pipeline).zip(shared_tf.clone());
    let worker = spawn_worker(
        pipeline,
        mailbox.clone(),
        done_tx,
        (f.output_settings(), live_changes.clone()),
        p.overlay,
        tracking,
    );
    let mut sync = f.sync_config();
    if p.camera_info_transient_local {
        // A latched camera info is published once: it serves every later image, whatever its age.
        sync.max_info_age_ns = u64::MAX;
    }
    let mut intake = Intake {
        input: f.input_settings(),
        masks: f.masks.then(|| MaskPairing::new(sync.slop_ns, sync.queue)),
        sync: FrameSync::new(sync),
        mailbox: mailbox.clone(),
        received_at: BTreeMap::new(),
        stats: Stats::new(),
    };
    let mut tick = tokio::time::interval(Duration::from_secs_f64(p.diagnostics_period_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let fqn = setup.fqn();
    tracing::info!(
        node = %fqn,
        image = %match p.image_transport {
            ImageTransport::Raw => setup.topic("image"),
            ImageTransport::Compressed => setup.compressed_image_topic(),
        },
        camera_info = %setup.topic("camera_info"),
        detections = %setup.topic("detections"),
        masks = %if f.masks { setup.topic("masks") } else { "off".into() },
        outputs = %setup.topic("~/pose_failures"),
        "metapose node running"
    );
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    let mut publishing = Publishing {
        out,
        cooldown: Cooldown::new(f.reestimate_cooldown_s),
        latencies: Vec::new(),
        network: Vec::new(),
        tf: shared_tf,
    };
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            Some(input) = inputs.next() => match input {
                Input::Tf(m, is_static) => publishing.on_tf(&m, is_static, &mut intake.stats),
                other => intake.on_input(other),
            },
            Some(done) = done_rx.recv() => publishing.publish(done, &mut intake.stats),
            Some(line) = rosout.recv() => publish_rosout(&node, line),
            Some(change) = param_rx.recv() => {
                if let Change::Cooldown(s) = change {
                    publishing.cooldown.set_period_s(s);
                }
            }
            _ = tick.tick() => {
                let d = intake.stats.report(&fqn, now_time());
                if let Err(e) = publishing.out.diagnostics.publish(d) {
                    tracing::warn!(error = ?e, "diagnostics not published");
                }
            }
        }
    }
    tracing::info!("stopping: flushing pending inputs and the frame in flight");
    intake.flush_masks();
    let pending = intake.sync.flush();
    intake.submit(pending);
    mailbox.close();
    while let Some(done) = done_rx.recv().await {
        publishing.publish(done, &mut intake.stats);
    }
    let _ = worker.join();
    crate::live::rosout::detach();
    let d = intake.stats.report(&fqn, now_time());
    let _ = publishing.out.diagnostics.publish(d);
    // Give reliable writers a moment to deliver the last samples before the participant goes.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let s = &intake.stats;
    let lat = percentiles(&mut publishing.latencies);
    let net = percentiles(&mut publishing.network);
    Ok(NodeSummary {
        received: s
            .received
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect(),
        frames_scored: s.frames_scored,
        frames_published: s.frames_published,
        statuses: s.statuses.clone(),
        problems: s.problems.clone(),
        latency_p50_ms: lat.map(|l| l.0),
        latency_p99_ms: lat.map(|l| l.1),
        network_p50_ms: net.map(|l| l.0),
        network_p99_ms: net.map(|l| l.1),
    })
}
