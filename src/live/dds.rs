//! ROS 2 over DDS (ros2-client on RustDDS): the participant, ROS names, QoS profiles and typed
//! or raw publishers, shared by the live node and `metapose bag play|record`.
//!
//! ROS conventions kept here: `ROS_DOMAIN_ID` (default 0) picks the domain; names resolve as
//! rcl does (`~/x` → `<ns>/<node>/x`, `x` → `<ns>/x`, `/x` absolute) before remapping; inputs
//! use the sensor-data profile (best effort, keep last), results are reliable.

use std::net::Ipv4Addr;

use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};
use serde::{Serialize, Serializer};

use crate::ros::RosMessage;

/// Why DDS could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum DdsError {
    /// The participant, a topic, a reader or a writer could not be created.
    #[error("DDS: {0}")]
    Create(String),
    /// A name that is not a valid ROS name.
    #[error("ROS name {name:?}: {why}")]
    Name {
        /// The name.
        name: String,
        /// Why.
        why: String,
    },
    /// `ROS_DOMAIN_ID` is not a number in 0..=232.
    #[error("ROS_DOMAIN_ID={0:?} is not a domain id (0..=232)")]
    DomainId(String),
}

/// Where the participant talks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DdsOptions {
    /// DDS domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// Bind to 127.0.0.1 only: nothing leaves the machine (tests, single-host robots).
    pub loopback_only: bool,
}

impl DdsOptions {
    /// The domain from `ROS_DOMAIN_ID` (0 when unset), on every interface unless `loopback_only`.
    ///
    /// # Errors
    /// [`DdsError::DomainId`] for a value that is not a domain id.
    pub fn from_env(loopback_only: bool) -> Result<Self, DdsError> {
        let domain_id = match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.trim().is_empty() => v
                .trim()
                .parse::<u16>()
                .ok()
                .filter(|d| *d <= 232)
                .ok_or(DdsError::DomainId(v))?,
            _ => 0,
        };
        Ok(Self {
            domain_id,
            loopback_only,
        })
    }

    /// A ros2-client context on this domain.
    ///
    /// # Errors
    /// [`DdsError::Create`] when the participant cannot be created (ports in use, no network).
    pub fn context(&self) -> Result<Context, DdsError> {
        let mut builder = rustdds::DomainParticipantBuilder::new(self.domain_id);
        if self.loopback_only {
            builder = builder.with_only_networks([Ipv4Addr::LOCALHOST]);
        }
        let dp = builder
            .build()
            .map_err(|e| DdsError::Create(format!("participant: {e}")))?;
        Context::from_domain_participant(dp).map_err(|e| DdsError::Create(format!("context: {e}")))
    }
}

/// Creates a node named `name` in namespace `namespace` (`/` for the root).
///
/// # Errors
/// [`DdsError`] for an invalid name or when the node cannot be created.
pub fn new_node(context: &Context, namespace: &str, name: &str) -> Result<Node, DdsError> {
    new_node_with(
        context,
        namespace,
        name,
        NodeOptions::new().enable_rosout(false),
    )
}

/// A ROS 2 node `namespace/name` with `options` (declared parameters, validators).
///
/// # Errors
/// [`DdsError`] for an invalid name or when DDS refuses.
pub fn new_node_with(
    context: &Context,
    namespace: &str,
    name: &str,
    options: NodeOptions,
) -> Result<Node, DdsError> {
    let node_name = NodeName::new(namespace, name).map_err(|e| DdsError::Name {
        name: format!("{namespace}/{name}"),
        why: format!("{e:?}"),
    })?;
    context
        .new_node(node_name, options)
        .map_err(|e| DdsError::Create(format!("node: {e}")))
}

/// Resolves a topic name as rcl does: `~/x` under the node, relative names under the namespace,
/// absolute names unchanged. `namespace` is `/` or `/a/b`; the result is absolute.
pub fn resolve_name(name: &str, namespace: &str, node: &str) -> String {
    let ns = namespace.trim_end_matches('/');
    if let Some(private) = name.strip_prefix("~/") {
        format!("{ns}/{node}/{private}")
    } else if name == "~" {
        format!("{ns}/{node}")
    } else if name.starts_with('/') {
        name.to_string()
    } else {
        format!("{ns}/{name}")
    }
}

/// The ros2-client type name of a message (`pkg/msg/Type` → package `pkg`, type `Type`).
pub fn type_name<T: RosMessage>() -> MessageTypeName {
    type_name_of(T::TYPE_NAME)
}

/// The ros2-client type name of `pkg/msg/Type` (or `pkg/Type`).
pub fn type_name_of(full: &str) -> MessageTypeName {
    let package = full.split('/').next().unwrap_or_default();
    let ty = full.rsplit('/').next().unwrap_or_default();
    MessageTypeName::new(package, ty)
}

/// The ROS "sensor data" profile: best effort, keep last `depth`.
pub fn sensor_qos(depth: usize) -> QosProfile {
    QosProfile::subscription_default().history(ros2_client::qos::History::KeepLast {
        depth: depth.max(1),
    })
}

/// Reliable, volatile, keep last `depth`: results and requests.
pub fn reliable_qos(depth: usize) -> QosProfile {
    QosProfile::publisher_default().history(ros2_client::qos::History::KeepLast {
        depth: depth.max(1),
    })
}

/// Reliable, transient local, keep last `depth`: latched data (`/tf_static`, a camera info
/// published once); a late subscriber still receives the last `depth` samples.
pub fn latched_qos(depth: usize) -> QosProfile {
    reliable_qos(depth).durability(ros2_client::qos::Durability::TransientLocal)
}

fn topic_of(
    node: &mut Node,
    resolved: &str,
    ty: MessageTypeName,
    qos: &QosProfile,
) -> Result<rustdds::Topic, DdsError> {
    let name = Name::parse(resolved).map_err(|e| DdsError::Name {
        name: resolved.to_string(),
        why: format!("{e:?}"),
    })?;
    node.create_topic(&name, ty, qos)
        .map_err(|e| DdsError::Create(format!("topic {resolved}: {e}")))
}

/// A typed publisher on the absolute topic `resolved`.
///
/// # Errors
/// [`DdsError`] for an invalid name or when DDS refuses.
pub fn publisher<T: RosMessage>(
    node: &mut Node,
    resolved: &str,
    qos: QosProfile,
) -> Result<Publisher<T>, DdsError> {
    let topic = topic_of(node, resolved, type_name::<T>(), &qos)?;
    node.create_publisher::<T>(&topic, Some(qos))
        .map_err(|e| DdsError::Create(format!("publisher {resolved}: {e}")))
}

/// A typed subscription on the absolute topic `resolved`.
///
/// # Errors
/// [`DdsError`] for an invalid name or when DDS refuses.
pub fn subscription<T: RosMessage + 'static>(
    node: &mut Node,
    resolved: &str,
    qos: QosProfile,
) -> Result<Subscription<T>, DdsError> {
    let topic = topic_of(node, resolved, type_name::<T>(), &qos)?;
    node.create_subscription::<T>(&topic, Some(qos))
        .map_err(|e| DdsError::Create(format!("subscription {resolved}: {e}")))
}

/// A publisher of already-serialised messages of type `full_type` (`pkg/msg/Type`): what a bag
/// holds is published byte for byte, as `ros2 bag play` does.
///
/// # Errors
/// [`DdsError`] for an invalid name or when DDS refuses.
pub fn raw_publisher(
    node: &mut Node,
    resolved: &str,
    full_type: &str,
    qos: QosProfile,
) -> Result<Publisher<RawCdr>, DdsError> {
    let topic = topic_of(node, resolved, type_name_of(full_type), &qos)?;
    node.create_publisher::<RawCdr>(&topic, Some(qos))
        .map_err(|e| DdsError::Create(format!("publisher {resolved}: {e}")))
}

/// The CDR body of a little-endian payload (its 4-byte encapsulation header removed). DDS puts
/// its own header (CDR, little-endian) in front; the body's alignment is relative to its start,
/// so it travels unchanged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCdr(pub Vec<u8>);

impl RawCdr {
    /// The body of a bag payload; `None` unless it is plain little-endian CDR (`00 01 ..`).
    pub fn from_payload(payload: &[u8]) -> Option<Self> {
        match payload {
            [0x00, 0x01, _, _, body @ ..] => Some(Self(body.to_vec())),
            _ => None,
        }
    }
}

impl Serialize for RawCdr {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        // A tuple is written element by element with no length prefix, and a u8 has no
        // alignment: the bytes come out exactly as they are.
        let mut t = s.serialize_tuple(self.0.len())?;
        for b in &self.0 {
            t.serialize_element(b)?;
        }
        t.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::sensor_msgs::CameraInfo;

    #[test]
    fn names_resolve_like_rcl() {
        assert_eq!(
            resolve_name("~/pose_failures", "/", "metapose"),
            "/metapose/pose_failures"
        );
        assert_eq!(resolve_name("~/x", "/robot", "mp"), "/robot/mp/x");
        assert_eq!(resolve_name("image", "/robot", "mp"), "/robot/image");
        assert_eq!(resolve_name("image", "/", "mp"), "/image");
        assert_eq!(resolve_name("/diagnostics", "/robot", "mp"), "/diagnostics");
    }

    #[test]
    fn type_names_split_package_and_type() {
        let t = type_name::<CameraInfo>();
        assert_eq!(t.dds_msg_type(), "sensor_msgs::msg::dds_::CameraInfo_");
    }

    #[test]
    fn raw_body_serialises_to_itself() {
        let info = CameraInfo {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            ..Default::default()
        };
        let payload = crate::ros::encode(&info);
        let raw = RawCdr::from_payload(&payload).unwrap();
        let mut out = Vec::new();
        cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut out, &raw).unwrap();
        assert_eq!(out, payload[4..]);
        assert!(RawCdr::from_payload(&[0, 0, 0, 0, 1]).is_none());
    }
}
