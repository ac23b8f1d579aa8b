//! Entry points of the fuzz targets (`fuzz/`, `cargo +nightly fuzz run <target>`), shared with
//! `tests/fuzz_corpus.rs`, which replays the saved corpora as an ordinary test. Each takes
//! arbitrary bytes and must return without panicking, whatever they hold.

use crate::bag::BagReader;
use crate::ros::msgs::diagnostic_msgs::DiagnosticArray;
use crate::ros::msgs::metapose_msgs::{GroundTruthArray, PoseFailureArray, ReestimationRequest};
use crate::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use crate::ros::msgs::vision_msgs::{Detection2DArray, Detection3DArray};
use crate::ros::schema::{decode_json, Registry};
use crate::ros::{decode, RosMessage};

fn try_types(payload: &[u8], registry: &Registry, selector: u8) {
    fn one<T: RosMessage>(p: &[u8], reg: &Registry) {
        let _ = decode::<T>(p);
        let _ = decode_json(reg, T::TYPE_NAME, p);
    }
    match selector % 10 {
        0 => one::<Image>(payload, registry),
        1 => one::<CompressedImage>(payload, registry),
        2 => one::<CameraInfo>(payload, registry),
        3 => one::<Detection2DArray>(payload, registry),
        4 => one::<Detection3DArray>(payload, registry),
        5 => one::<DiagnosticArray>(payload, registry),
        6 => one::<PoseFailureArray>(payload, registry),
        7 => one::<ReestimationRequest>(payload, registry),
        8 => one::<GroundTruthArray>(payload, registry),
        _ => {
            // The bytes as a schema text, then as a payload of the type it defines.
            let text = String::from_utf8_lossy(payload);
            if let Ok(reg) = Registry::from_schema_text("fuzz_msgs/msg/Any", &text) {
                let _ = decode_json(&reg, "fuzz_msgs/Any", payload);
            }
        }
    }
}

/// CDR decoding: the first byte picks a message type, the rest is the payload, decoded by the
/// serde struct and by the definition-driven decoder.
pub fn cdr(data: &[u8]) {
    let Some((&selector, payload)) = data.split_first() else {
        return;
    };
    try_types(payload, Registry::known(), selector);
}

/// Bag reading: the bytes as an MCAP file, every message decoded by its schema name.
pub fn bag(data: &[u8]) {
    let reader = BagReader::from_reader(
        std::path::Path::new("fuzz.mcap"),
        std::io::Cursor::new(data),
    );
    let registry = Registry::known();
    for m in reader.take(10_000) {
        let Ok(m) = m else { break };
        if let Ok(own) =
            Registry::from_schema_text(&m.type_name, &String::from_utf8_lossy(&m.schema))
        {
            let _ = decode_json(&own, &m.type_name, &m.data);
        }
        let _ = decode_json(registry, &m.type_name, &m.data);
        let _ = m.decode::<Image>();
        let _ = m.decode::<Detection2DArray>();
        let _ = m.decode::<CameraInfo>();
    }
}
