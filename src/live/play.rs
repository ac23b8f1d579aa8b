//! `metapose bag play`: publishes a bag's messages over DDS at the recorded rate (or a multiple
//! of it), byte for byte as recorded, the way `ros2 bag play` does, so the node can be driven
//! with real traffic on a machine without ROS.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use ros2_client::Publisher;

use super::dds::{self, DdsOptions, RawCdr};
use crate::bag::{BagError, BagReader};

/// Playback settings.
#[derive(Debug, Clone)]
pub struct PlayOptions {
    /// Speed factor on the recorded timing (1 = as recorded, 2 = twice as fast).
    pub rate: f64,
    /// Only these topics (all when empty).
    pub topics: Vec<String>,
    /// Before the first message, wait up to this long for every publisher to be matched by at
    /// least one subscriber (so nothing is sent before anyone listens), s.
    pub wait_for_subscribers_s: f64,
    /// Where to publish.
    pub dds: DdsOptions,
}

/// What a playback did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct PlaySummary {
    /// Messages published, by topic.
    pub published: BTreeMap<String, u64>,
    /// Messages not published, by reason.
    pub skipped: BTreeMap<String, u64>,
    /// Topics nobody had subscribed to when playback began.
    pub unmatched_topics: Vec<String>,
    /// Wall time of the playback (after waiting for subscribers), s.
    pub wall_s: f64,
    /// Where reading stopped early, for a damaged bag.
    pub damage: Option<String>,
}

/// Why playback could not run.
#[derive(Debug, thiserror::Error)]
pub enum PlayError {
    /// The bag could not be read.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// DDS could not be set up.
    #[error(transparent)]
    Dds(#[from] dds::DdsError),
    /// Bad options.
    #[error("{0}")]
    Options(String),
}

fn is_image(type_name: &str) -> bool {
    matches!(
        type_name,
        "sensor_msgs/msg/Image" | "sensor_msgs/msg/CompressedImage"
    )
}

/// Plays `path`; returns when the bag ends.
///
/// # Errors
/// [`PlayError`] when the bag cannot be opened or DDS cannot be set up; damage inside the bag
/// ends playback early and is reported in [`PlaySummary::damage`].
pub fn play(path: &Path, options: &PlayOptions) -> Result<PlaySummary, PlayError> {
    if !(options.rate > 0.0 && options.rate.is_finite()) {
        return Err(PlayError::Options(format!(
            "--rate must be a positive number, got {}",
            options.rate
        )));
    }
    // First pass: the topics and their types, so every publisher exists (and is matched)
    // before the first message goes out.
    let mut channels: BTreeMap<String, String> = BTreeMap::new();
    for m in BagReader::open(path)? {
        let Ok(m) = m else { break };
        let wanted = options.topics.is_empty() || options.topics.iter().any(|t| **t == *m.topic);
        if wanted && !m.type_name.is_empty() {
            channels
                .entry(m.topic.to_string())
                .or_insert_with(|| m.type_name.to_string());
        }
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| PlayError::Options(format!("tokio runtime: {e}")))?;
    runtime.block_on(async {
        let context = options.dds.context()?;
        let mut node = dds::new_node(
            &context,
            "/",
            &format!("metapose_play_{}", std::process::id()),
        )?;
        let mut publishers: BTreeMap<String, Publisher<RawCdr>> = BTreeMap::new();
        for (topic, ty) in &channels {
            let qos = if is_image(ty) {
                dds::sensor_qos(10)
            } else {
                dds::reliable_qos(10)
            };
            publishers.insert(
                topic.clone(),
                dds::raw_publisher(&mut node, topic, ty, qos)?,
            );
        }
        let spinner = node
            .spinner()
            .map_err(|e| PlayError::Options(format!("ros2-client spinner: {e:?}")))?;
        tokio::spawn(spinner.spin());
        // The node learns of its own writers through the spinner; let it catch up.
        tokio::time::sleep(Duration::from_millis(200)).await;
        let mut summary = PlaySummary::default();
        let deadline = Instant::now() + Duration::from_secs_f64(options.wait_for_subscribers_s);
        loop {
            let unmatched: Vec<String> = publishers
                .iter()
                .filter(|(_, p)| p.get_subscription_count(&node) == 0)
                .map(|(t, _)| t.clone())
                .collect();
            if unmatched.is_empty() || Instant::now() >= deadline {
                summary.unmatched_topics = unmatched;
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        if options.wait_for_subscribers_s > 0.0 {
            // Matching is seen from this side first; give the readers a moment to match back.
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
        let start = Instant::now();
        let mut first_ns: Option<u64> = None;
        for m in BagReader::open(path)? {
            let m = match m {
                Ok(m) => m,
                Err(e) => {
                    tracing::error!(error = %e, "bag damaged; playback stops here");
                    summary.damage = Some(e.to_string());
                    break;
                }
            };
            let Some(publisher) = publishers.get(&*m.topic) else {
                continue;
            };
            let t0 = *first_ns.get_or_insert(m.log_time_ns);
            let offset = m.log_time_ns.saturating_sub(t0) as f64 * 1e-9 / options.rate;
            let due = start + Duration::from_secs_f64(offset);
            let now = Instant::now();
            if due > now {
                tokio::time::sleep(due - now).await;
            }
            let Some(body) = RawCdr::from_payload(&m.data) else {
                tracing::warn!(topic = %m.topic, "not little-endian plain CDR; not published");
                *summary
                    .skipped
                    .entry(format!("not_cdr_le:{}", m.topic))
                    .or_default() += 1;
                continue;
            };
            match publisher.publish(body) {
                Ok(()) => *summary.published.entry(m.topic.to_string()).or_default() += 1,
                Err(e) => {
                    tracing::warn!(topic = %m.topic, error = ?e, "publish failed");
                    *summary
                        .skipped
                        .entry(format!("publish_failed:{}", m.topic))
                        .or_default() += 1;
                }
            }
        }
        summary.wall_s = start.elapsed().as_secs_f64();
        // Let reliable writers deliver their last samples before the participant goes.
        tokio::time::sleep(Duration::from_millis(500)).await;
        Ok(summary)
    })
}
