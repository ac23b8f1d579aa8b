//! `metapose bag record`: subscribes to topics of known types over DDS and writes what arrives
//! into an MCAP bag (rosbag2 conventions), stamped with the arrival time: what
//! `ros2 bag record` does, for the scripts and tests that drive the node without ROS.

use std::collections::BTreeMap;
use std::path::Path;
use std::pin::Pin;

use futures::{Stream, StreamExt};
use std::time::{Duration, Instant, SystemTime};

use super::dds::{self, DdsOptions};
use crate::bag::{BagError, BagOptions, BagWriter, ChannelId};
use crate::ros::msgs::diagnostic_msgs::DiagnosticArray;
use crate::ros::msgs::metapose_msgs::{GroundTruthArray, PoseFailureArray, ReestimationRequest};
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::tf2_msgs::TFMessage;
use crate::ros::msgs::vision_msgs::{Detection2DArray, Detection3DArray};
use crate::ros::msgs::visualization_msgs::MarkerArray;
use crate::ros::RosMessage;

/// Recording settings.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// `(topic, type)` pairs, type as `pkg/msg/Type`.
    pub topics: Vec<(String, String)>,
    /// Stop after this long in total, s.
    pub duration_s: Option<f64>,
    /// Stop once this long has passed without a message, after the first one, s.
    pub idle_exit_s: Option<f64>,
    /// Where to listen.
    pub dds: DdsOptions,
}

/// The node's output topics under its fully qualified name `node` (e.g. `/metapose`).
pub fn node_output_topics(node: &str) -> Vec<(String, String)> {
    let n = node.trim_end_matches('/');
    vec![
        (
            format!("{n}/pose_failures"),
            PoseFailureArray::TYPE_NAME.into(),
        ),
        (
            format!("{n}/detections_3d"),
            Detection3DArray::TYPE_NAME.into(),
        ),
        (format!("{n}/accepted"), Detection3DArray::TYPE_NAME.into()),
        (
            format!("{n}/reestimate"),
            ReestimationRequest::TYPE_NAME.into(),
        ),
        (
            format!("{n}/overlay/compressed"),
            CompressedImage::TYPE_NAME.into(),
        ),
        ("/diagnostics".into(), DiagnosticArray::TYPE_NAME.into()),
        ("/tf".into(), TFMessage::TYPE_NAME.into()),
        (format!("{n}/markers"), MarkerArray::TYPE_NAME.into()),
    ]
}

/// What a recording did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RecordSummary {
    /// Messages written, by topic.
    pub written: BTreeMap<String, u64>,
    /// Wall time, s.
    pub wall_s: f64,
}

/// Why recording could not run.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The bag could not be written.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// DDS could not be set up.
    #[error(transparent)]
    Dds(#[from] dds::DdsError),
    /// A type metapose has no definition for.
    #[error("topic {topic}: type {type_name} is not one metapose knows ({known})")]
    UnknownType {
        /// Topic.
        topic: String,
        /// Type asked for.
        type_name: String,
        /// Types that can be recorded.
        known: String,
    },
    /// Runtime set-up.
    #[error("{0}")]
    Runtime(String),
}

type Arrival = (ChannelId, u64, Vec<u8>);

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

type ArrivalStream = Pin<Box<dyn Stream<Item = Arrival>>>;

/// What subscribing needs.
struct Ctx<'a> {
    node: &'a mut ros2_client::Node,
    bag: &'a mut BagWriter,
    topic: &'a str,
}

/// Subscribes to `topic` as `T`: its channel in the bag and the stream of its samples,
/// re-serialised.
fn subscribe<T: RosMessage + 'static>(
    ctx: &mut Ctx<'_>,
) -> Result<(ChannelId, ArrivalStream), RecordError> {
    let channel = ctx.bag.channel::<T>(ctx.topic)?;
    let qos = if T::TYPE_NAME.starts_with("sensor_msgs/msg/") && T::TYPE_NAME.contains("Image") {
        dds::sensor_qos(10)
    } else {
        dds::reliable_qos(100)
    };
    let sub = dds::subscription::<T>(ctx.node, ctx.topic, qos)?;
    let topic = ctx.topic.to_string();
    let stream = futures::stream::unfold(sub, move |sub| {
        let topic = topic.clone();
        async move {
            loop {
                match sub.async_take().await {
                    Ok((msg, _)) => {
                        return Some(((channel, now_ns(), crate::ros::encode(&msg)), sub))
                    }
                    Err(e) => tracing::warn!(%topic, error = ?e, "sample does not deserialise"),
                }
            }
        }
    });
    Ok((channel, Box::pin(stream)))
}

macro_rules! dispatch {
    ($ty:expr, $f:ident ( $ctx:expr ); $($t:ty),*) => {
        match $ty {
            $(<$t>::TYPE_NAME => $f::<$t>($ctx),)*
            _ => Err(RecordError::UnknownType {
                topic: $ctx.topic.to_string(),
                type_name: $ty.to_string(),
                known: [$(<$t>::TYPE_NAME),*].join(", "),
            }),
        }
    };
}

/// Records until the duration or idle limit passes, or SIGINT/SIGTERM; the bag is finished
/// (indexed, readable) in every case.
///
/// # Errors
/// [`RecordError`] for an unknown type, a bag that cannot be written or DDS set-up.
pub fn record(out: &Path, options: &RecordOptions) -> Result<RecordSummary, RecordError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| RecordError::Runtime(format!("tokio runtime: {e}")))?;
    runtime.block_on(async {
        let mut bag = BagWriter::create(out, BagOptions::default())?;
        let context = options.dds.context()?;
        let mut node = dds::new_node(
            &context,
            "/",
            &format!("metapose_record_{}", std::process::id()),
        )?;
        let mut topic_of: BTreeMap<ChannelId, String> = BTreeMap::new();
        let mut streams = Vec::new();
        for (topic, ty) in &options.topics {
            let ctx = &mut Ctx {
                node: &mut node,
                bag: &mut bag,
                topic,
            };
            let (id, stream) = dispatch!(ty.as_str(), subscribe(ctx);
                Image, CompressedImage, CameraInfo, Detection2DArray, Detection3DArray,
                DiagnosticArray, PoseFailureArray, ReestimationRequest, GroundTruthArray, TFMessage,
                MarkerArray)?;
            topic_of.insert(id, topic.clone());
            streams.push(stream);
        }
        let mut rx = futures::stream::select_all(streams);
        let spinner = node
            .spinner()
            .map_err(|e| RecordError::Runtime(format!("ros2-client spinner: {e:?}")))?;
        tokio::spawn(spinner.spin());
        let start = Instant::now();
        let mut last: Option<Instant> = None;
        let mut summary = RecordSummary::default();
        let mut term = signal_term();
        // Say once per topic when a publisher is discovered, so scripts can start the data
        // only when it will be recorded.
        let mut waiting: Vec<String> = options.topics.iter().map(|(t, _)| t.clone()).collect();
        let mut discovery = tokio::time::interval(Duration::from_millis(100));
        loop {
            let limit = options
                .duration_s
                .map(|d| start + Duration::from_secs_f64(d));
            let idle = match (options.idle_exit_s, last) {
                (Some(s), Some(t)) => Some(t + Duration::from_secs_f64(s)),
                _ => None,
            };
            let wake = [limit, idle].into_iter().flatten().min();
            let timer = async {
                match wake {
                    Some(t) => tokio::time::sleep_until(t.into()).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                _ = tokio::signal::ctrl_c() => break,
                _ = term.recv() => break,
                _ = timer => break,
                _ = discovery.tick(), if !waiting.is_empty() => {
                    waiting.retain(|t| {
                        let found = node.publisher_count(t) > 0;
                        if found {
                            tracing::info!("recording: publisher found on {t}");
                        }
                        !found
                    });
                }
                got = rx.next() => match got {
                    Some((ch, t, payload)) => {
                        bag.write_payload(ch, t, &payload)?;
                        last = Some(Instant::now());
                        if let Some(topic) = topic_of.get(&ch) {
                            *summary.written.entry(topic.clone()).or_default() += 1;
                        }
                    }
                    None => break,
                },
            }
        }
        bag.finish()?;
        summary.wall_s = start.elapsed().as_secs_f64();
        Ok(summary)
    })
}

fn signal_term() -> tokio::signal::unix::Signal {
    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("SIGTERM handler")
}
