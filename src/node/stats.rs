//! The node's counters and latencies, and their `/diagnostics` report: input and output rates,
//! image-in → results-out latency p50/p99, drops and bad inputs by reason. Every problem the
//! node meets is counted here under a short reason name, and logged once per reason per period
//! (throttled) so a persistent fault does not flood the log.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crate::ros::msgs::builtin_interfaces::Time;
use crate::ros::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::ros::msgs::std_msgs::Header;

/// Counters since start, and the latencies of the current period.
#[derive(Debug)]
pub struct Stats {
    started: Instant,
    period_start: Instant,
    /// Messages received per input (`image`, `camera_info`, `detections`).
    pub received: BTreeMap<&'static str, u64>,
    /// Frames the pipeline ran.
    pub frames_scored: u64,
    /// Frames published (scored or not).
    pub frames_published: u64,
    /// Detections published, by status.
    pub statuses: BTreeMap<String, u64>,
    /// Inputs that were dropped or could not be used, by reason.
    pub problems: BTreeMap<String, u64>,
    /// Re-estimation requests sent / held back by the cooldown.
    pub reestimate_sent: u64,
    /// Re-estimation requests held back by the cooldown.
    pub reestimate_suppressed: u64,
    received_at_period_start: BTreeMap<&'static str, u64>,
    published_at_period_start: u64,
    problems_at_period_start: u64,
    /// The camera's frame id (the diagnostics' `hardware_id`), once an image has named it.
    camera_frame: String,
    latencies_ms: Vec<f64>,
    network_ms: Vec<f64>,
    logged: BTreeMap<String, Instant>,
}

impl Default for Stats {
    fn default() -> Self {
        Self::new()
    }
}

/// Median and 99th percentile of `v` (nearest rank), ms; `None` when empty.
pub fn percentiles(v: &mut [f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Some((rank(0.5), rank(0.99)))
}

impl Stats {
    /// Empty counters, period starting now.
    pub fn new() -> Self {
        let now = Instant::now();
        Self {
            started: now,
            period_start: now,
            received: BTreeMap::new(),
            frames_scored: 0,
            frames_published: 0,
            statuses: BTreeMap::new(),
            problems: BTreeMap::new(),
            reestimate_sent: 0,
            reestimate_suppressed: 0,
            received_at_period_start: BTreeMap::new(),
            published_at_period_start: 0,
            problems_at_period_start: 0,
            camera_frame: String::new(),
            latencies_ms: Vec::new(),
            network_ms: Vec::new(),
            logged: BTreeMap::new(),
        }
    }

    /// The camera frame of the images received (the diagnostics' `hardware_id`).
    pub fn camera_frame(&mut self, frame_id: &str) {
        if self.camera_frame != frame_id {
            self.camera_frame = frame_id.to_string();
        }
    }

    /// Counts one received message on `input`.
    pub fn received(&mut self, input: &'static str) {
        *self.received.entry(input).or_default() += 1;
    }

    /// Counts a problem under `reason` (its name, e.g. `bad_image_size`, `stale_frame`) and
    /// logs `detail` at warn level, at most once a second per reason.
    pub fn problem(&mut self, reason: &str, detail: &str) {
        *self.problems.entry(reason.to_string()).or_default() += 1;
        let now = Instant::now();
        let due = self
            .logged
            .get(reason)
            .is_none_or(|t| now.duration_since(*t) >= Duration::from_secs(1));
        if due {
            let n = self.problems[reason];
            tracing::warn!(reason, count = n, "{detail}");
            self.logged.insert(reason.to_string(), now);
        }
    }

    /// Counts a published frame with its latency (image received → results published) and
    /// its keypoint-network time, ms.
    pub fn published<'a>(
        &mut self,
        latency_ms: Option<f64>,
        network_ms: Option<f64>,
        statuses: impl Iterator<Item = &'a str>,
    ) {
        self.frames_published += 1;
        for s in statuses {
            *self.statuses.entry(s.to_string()).or_default() += 1;
        }
        if let Some(l) = latency_ms {
            self.latencies_ms.push(l);
        }
        if let Some(n) = network_ms {
            self.network_ms.push(n);
        }
    }

    /// The `/diagnostics` message for the period that ends now (stamped `now`), and starts the
    /// next period.
    pub fn report(&mut self, node: &str, now: Time) -> DiagnosticArray {
        let elapsed = self.period_start.elapsed().as_secs_f64().max(1e-6);
        let mut values = Vec::new();
        let mut kv = |k: &str, v: String| {
            values.push(KeyValue {
                key: k.to_string(),
                value: v,
            })
        };
        for (input, n) in &self.received {
            let before = self
                .received_at_period_start
                .get(input)
                .copied()
                .unwrap_or(0);
            kv(
                &format!("{input}_hz"),
                format!("{:.2}", (n - before) as f64 / elapsed),
            );
            kv(&format!("{input}_received"), n.to_string());
        }
        kv(
            "output_hz",
            format!(
                "{:.2}",
                (self.frames_published - self.published_at_period_start) as f64 / elapsed
            ),
        );
        kv("frames_scored", self.frames_scored.to_string());
        kv("frames_published", self.frames_published.to_string());
        let lat = percentiles(&mut self.latencies_ms);
        if let Some((p50, p99)) = lat {
            kv("latency_p50_ms", format!("{p50:.2}"));
            kv("latency_p99_ms", format!("{p99:.2}"));
        }
        if let Some((p50, p99)) = percentiles(&mut self.network_ms) {
            kv("network_p50_ms", format!("{p50:.2}"));
            kv("network_p99_ms", format!("{p99:.2}"));
        }
        for (s, n) in &self.statuses {
            kv(&format!("status.{s}"), n.to_string());
        }
        for (r, n) in &self.problems {
            kv(&format!("dropped.{r}"), n.to_string());
        }
        kv("reestimate_sent", self.reestimate_sent.to_string());
        kv(
            "reestimate_suppressed",
            self.reestimate_suppressed.to_string(),
        );
        kv(
            "uptime_s",
            format!("{:.1}", self.started.elapsed().as_secs_f64()),
        );
        let total_problems: u64 = self.problems.values().sum();
        let (level, message) = if self.frames_published == self.published_at_period_start
            && self.received.values().sum::<u64>()
                == self.received_at_period_start.values().sum::<u64>()
        {
            (DiagnosticStatus::STALE, "no input this period".to_string())
        } else if total_problems == self.problems_at_period_start {
            // Judged per period: a warning clears once the problem stops.
            (DiagnosticStatus::OK, "running".to_string())
        } else {
            (
                DiagnosticStatus::WARN,
                format!(
                    "running; {} inputs dropped or unusable this period ({total_problems} since start)",
                    total_problems - self.problems_at_period_start
                ),
            )
        };
        self.problems_at_period_start = total_problems;
        self.period_start = Instant::now();
        self.received_at_period_start = self.received.clone();
        self.published_at_period_start = self.frames_published;
        self.latencies_ms.clear();
        self.network_ms.clear();
        DiagnosticArray {
            header: Header {
                stamp: now,
                frame_id: String::new(),
            },
            status: vec![DiagnosticStatus {
                level,
                name: format!("{node}: pose failure detection"),
                message,
                hardware_id: if self.camera_frame.is_empty() {
                    "metapose".into()
                } else {
                    self.camera_frame.clone()
                },
                values,
            }],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentiles(&mut v), Some((50.0, 99.0)));
        assert_eq!(percentiles(&mut [3.0]), Some((3.0, 3.0)));
        assert_eq!(percentiles(&mut []), None);
    }

    #[test]
    fn report_counts_problems_and_rates() {
        let mut s = Stats::new();
        s.received("image");
        s.camera_frame("camera_color_optical_frame");
        s.problem("bad_image_size", "test");
        s.problem("bad_image_size", "test");
        s.published(Some(4.0), Some(3.0), ["ok", "no_detector"].into_iter());
        let d = s.report("/metapose", Time::default());
        let st = &d.status[0];
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert_eq!(st.hardware_id, "camera_color_optical_frame");
        let get = |k: &str| {
            st.values
                .iter()
                .find(|v| v.key == k)
                .map(|v| v.value.clone())
        };
        assert_eq!(get("dropped.bad_image_size").as_deref(), Some("2"));
        assert_eq!(get("latency_p50_ms").as_deref(), Some("4.00"));
        assert_eq!(get("status.ok").as_deref(), Some("1"));
        // Next period: nothing came in.
        let d = s.report("/metapose", Time::default());
        assert_eq!(d.status[0].level, DiagnosticStatus::STALE);
        // Then frames without problems: the warning has cleared; the counts stay.
        s.received("image");
        s.published(Some(4.0), Some(3.0), ["ok"].into_iter());
        let st = s.report("/metapose", Time::default()).status.remove(0);
        assert_eq!(
            (st.level, st.message.as_str()),
            (DiagnosticStatus::OK, "running")
        );
        assert!(st
            .values
            .iter()
            .any(|v| v.key == "dropped.bad_image_size" && v.value == "2"));
        // A new problem warns again, for this period.
        s.received("image");
        s.problem("stale_frame", "test");
        let st = s.report("/metapose", Time::default()).status.remove(0);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(
            st.message
                .contains("1 inputs dropped or unusable this period (3 since start)"),
            "{}",
            st.message
        );
    }
}
