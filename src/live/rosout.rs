//! `/rosout`: metapose's own log lines (its `tracing` events at info and above) also go to ROS
//! 2's log topic while a node runs, so `ros2 topic echo /rosout` and rqt_console show them
//! beside stderr. [`RosoutLayer`] sits in the process's tracing subscriber and forwards to
//! whichever node has [`attach`]ed (none: nothing is sent); the node publishes what arrives.

use std::sync::Mutex;

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};

/// One log line on its way to `/rosout`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    /// Level.
    pub level: Level,
    /// The message, then `key=value` for each other field.
    pub message: String,
    /// Module path of the event (`metapose::node::stats`).
    pub target: String,
    /// Source file.
    pub file: String,
    /// Source line.
    pub line: u32,
}

static SINK: Mutex<Option<tokio::sync::mpsc::UnboundedSender<LogLine>>> = Mutex::new(None);

/// Starts forwarding: every later metapose event at info and above arrives on the returned
/// receiver (until [`detach`]).
pub fn attach() -> tokio::sync::mpsc::UnboundedReceiver<LogLine> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    if let Ok(mut s) = SINK.lock() {
        *s = Some(tx);
    }
    rx
}

/// Stops forwarding.
pub fn detach() {
    if let Ok(mut s) = SINK.lock() {
        *s = None;
    }
}

/// The `tracing` layer that forwards metapose's events at info and above to an attached node.
#[derive(Debug, Clone, Copy, Default)]
pub struct RosoutLayer;

#[derive(Default)]
struct Text {
    message: String,
    fields: Vec<String>,
}

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.message = format!("{value:?}");
        } else {
            self.fields.push(format!("{}={value:?}", field.name()));
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message = value.to_string();
        } else {
            self.fields.push(format!("{}={value}", field.name()));
        }
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        // Only metapose's own lines: ros2-client echoes what it publishes to rosout.
        if *meta.level() > Level::INFO || !meta.target().starts_with("metapose") {
            return;
        }
        let Ok(sink) = SINK.lock() else { return };
        let Some(tx) = sink.as_ref() else { return };
        let mut text = Text::default();
        event.record(&mut text);
        let mut message = text.message;
        for f in text.fields {
            message.push(' ');
            message.push_str(&f);
        }
        let _ = tx.send(LogLine {
            level: *meta.level(),
            message,
            target: meta.target().to_string(),
            file: meta.file().unwrap_or_default().to_string(),
            line: meta.line().unwrap_or(0),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    #[test]
    fn metapose_lines_at_info_and_above_reach_the_attached_node() {
        let subscriber = tracing_subscriber::registry().with(RosoutLayer);
        let mut rx = attach();
        tracing::subscriber::with_default(subscriber, || {
            tracing::info!(target: "metapose::node", frames = 3, "node running");
            tracing::debug!(target: "metapose::node", "too fine for rosout");
            tracing::warn!(target: "rustdds::discovery", "not ours");
            tracing::warn!(target: "metapose::node::stats", reason = "stale_frame", "dropping");
        });
        detach();
        let a = rx.try_recv().unwrap();
        assert_eq!(a.level, Level::INFO);
        assert_eq!(a.message, "node running frames=3");
        assert_eq!(a.target, "metapose::node");
        let b = rx.try_recv().unwrap();
        assert_eq!(
            (b.level, b.message.as_str()),
            (Level::WARN, "dropping reason=stale_frame")
        );
        assert!(rx.try_recv().is_err());
    }
}
