//! ROS 2 `.msg` definitions: the embedded texts (upstream interfaces under
//! `src/ros/interfaces/`, metapose's own under `msg/`), a parser, the schema text rosbag2 writes
//! into bags (a type's definition followed by its dependencies), and a reader that decodes any
//! CDR payload by its definition into JSON.
//!
//! The definitions are the one source of truth: bags carry this text, and the tests decode the
//! serde structs' CDR with [`decode_json`] to check that both agree field by field.

use std::collections::BTreeMap;

/// Every message definition metapose knows, by canonical name `pkg/Type`.
const DEFINITIONS: &[(&str, &str)] = &[
    (
        "builtin_interfaces/Time",
        include_str!("interfaces/builtin_interfaces/Time.msg"),
    ),
    (
        "std_msgs/Header",
        include_str!("interfaces/std_msgs/Header.msg"),
    ),
    (
        "builtin_interfaces/Duration",
        include_str!("interfaces/builtin_interfaces/Duration.msg"),
    ),
    (
        "std_msgs/ColorRGBA",
        include_str!("interfaces/std_msgs/ColorRGBA.msg"),
    ),
    (
        "sensor_msgs/Image",
        include_str!("interfaces/sensor_msgs/Image.msg"),
    ),
    (
        "sensor_msgs/CompressedImage",
        include_str!("interfaces/sensor_msgs/CompressedImage.msg"),
    ),
    (
        "sensor_msgs/RegionOfInterest",
        include_str!("interfaces/sensor_msgs/RegionOfInterest.msg"),
    ),
    (
        "sensor_msgs/CameraInfo",
        include_str!("interfaces/sensor_msgs/CameraInfo.msg"),
    ),
    (
        "geometry_msgs/Point",
        include_str!("interfaces/geometry_msgs/Point.msg"),
    ),
    (
        "geometry_msgs/Vector3",
        include_str!("interfaces/geometry_msgs/Vector3.msg"),
    ),
    (
        "geometry_msgs/Quaternion",
        include_str!("interfaces/geometry_msgs/Quaternion.msg"),
    ),
    (
        "geometry_msgs/Pose",
        include_str!("interfaces/geometry_msgs/Pose.msg"),
    ),
    (
        "geometry_msgs/PoseWithCovariance",
        include_str!("interfaces/geometry_msgs/PoseWithCovariance.msg"),
    ),
    (
        "geometry_msgs/Transform",
        include_str!("interfaces/geometry_msgs/Transform.msg"),
    ),
    (
        "geometry_msgs/TransformStamped",
        include_str!("interfaces/geometry_msgs/TransformStamped.msg"),
    ),
    (
        "tf2_msgs/TFMessage",
        include_str!("interfaces/tf2_msgs/TFMessage.msg"),
    ),
    (
        "vision_msgs/Point2D",
        include_str!("interfaces/vision_msgs/Point2D.msg"),
    ),
    (
        "vision_msgs/Pose2D",
        include_str!("interfaces/vision_msgs/Pose2D.msg"),
    ),
    (
        "vision_msgs/BoundingBox2D",
        include_str!("interfaces/vision_msgs/BoundingBox2D.msg"),
    ),
    (
        "vision_msgs/BoundingBox3D",
        include_str!("interfaces/vision_msgs/BoundingBox3D.msg"),
    ),
    (
        "vision_msgs/ObjectHypothesis",
        include_str!("interfaces/vision_msgs/ObjectHypothesis.msg"),
    ),
    (
        "vision_msgs/ObjectHypothesisWithPose",
        include_str!("interfaces/vision_msgs/ObjectHypothesisWithPose.msg"),
    ),
    (
        "vision_msgs/Detection2D",
        include_str!("interfaces/vision_msgs/Detection2D.msg"),
    ),
    (
        "vision_msgs/Detection2DArray",
        include_str!("interfaces/vision_msgs/Detection2DArray.msg"),
    ),
    (
        "vision_msgs/Detection3D",
        include_str!("interfaces/vision_msgs/Detection3D.msg"),
    ),
    (
        "vision_msgs/Detection3DArray",
        include_str!("interfaces/vision_msgs/Detection3DArray.msg"),
    ),
    (
        "visualization_msgs/UVCoordinate",
        include_str!("interfaces/visualization_msgs/UVCoordinate.msg"),
    ),
    (
        "visualization_msgs/MeshFile",
        include_str!("interfaces/visualization_msgs/MeshFile.msg"),
    ),
    (
        "visualization_msgs/Marker",
        include_str!("interfaces/visualization_msgs/Marker.msg"),
    ),
    (
        "visualization_msgs/MarkerArray",
        include_str!("interfaces/visualization_msgs/MarkerArray.msg"),
    ),
    (
        "diagnostic_msgs/KeyValue",
        include_str!("interfaces/diagnostic_msgs/KeyValue.msg"),
    ),
    (
        "diagnostic_msgs/DiagnosticStatus",
        include_str!("interfaces/diagnostic_msgs/DiagnosticStatus.msg"),
    ),
    (
        "diagnostic_msgs/DiagnosticArray",
        include_str!("interfaces/diagnostic_msgs/DiagnosticArray.msg"),
    ),
    (
        "metapose_msgs/PoseFailure",
        include_str!("../../msg/PoseFailure.msg"),
    ),
    (
        "metapose_msgs/PoseFailureArray",
        include_str!("../../msg/PoseFailureArray.msg"),
    ),
    (
        "metapose_msgs/ReestimationRequest",
        include_str!("../../msg/ReestimationRequest.msg"),
    ),
    (
        "metapose_msgs/ObjectGroundTruth",
        include_str!("../../msg/ObjectGroundTruth.msg"),
    ),
    (
        "metapose_msgs/GroundTruthArray",
        include_str!("../../msg/GroundTruthArray.msg"),
    ),
];

/// The line rosbag2 writes between a definition and each of its dependencies.
const SEPARATOR: &str =
    "================================================================================";

/// A problem with a message definition or with a payload read by one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SchemaError {
    /// The type is not among the known definitions (nor in the bag's schema text).
    #[error("unknown message type {name}")]
    UnknownType {
        /// The type name as asked for.
        name: String,
    },
    /// A line of a definition could not be parsed.
    #[error("{msg}: line {line}: {why}")]
    BadLine {
        /// The message type.
        msg: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// The payload ended before the definition did.
    #[error("payload ends at byte {at} inside field {field}")]
    Truncated {
        /// Offset in the CDR body (after the 4-byte encapsulation header).
        at: usize,
        /// Dotted path of the field being read.
        field: String,
    },
    /// The payload contradicts the definition (bad string, impossible length, recursion).
    #[error("invalid payload at byte {at} in field {field}: {why}")]
    Invalid {
        /// Offset in the CDR body.
        at: usize,
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        why: String,
    },
}

/// A primitive or nested field type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BaseType {
    /// `bool`.
    Bool,
    /// `byte`, `char`, `uint8`.
    U8,
    /// `int8`.
    I8,
    /// `int16`.
    I16,
    /// `uint16`.
    U16,
    /// `int32`.
    I32,
    /// `uint32`.
    U32,
    /// `int64`.
    I64,
    /// `uint64`.
    U64,
    /// `float32`.
    F32,
    /// `float64`.
    F64,
    /// `string` (bounded or not).
    String,
    /// A nested message, canonical `pkg/Type`.
    Message(String),
}

/// Single value, fixed array `T[N]`, or sequence `T[]` / `T[<=N]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arity {
    /// One value.
    Single,
    /// Fixed-size array: no length on the wire.
    Fixed(usize),
    /// Sequence: a `uint32` count, then the elements.
    Sequence,
}

/// One field of a definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: String,
    /// Element type.
    pub base: BaseType,
    /// Single, array or sequence.
    pub arity: Arity,
}

/// A parsed definition: its fields in wire order (constants are kept as text only).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgDef {
    /// Canonical name `pkg/Type`.
    pub name: String,
    /// Fields in order.
    pub fields: Vec<Field>,
    /// Constants `(type, NAME, value)`.
    pub constants: Vec<(String, String, String)>,
}

/// `pkg/msg/Type` or `pkg/Type` → `pkg/Type`.
pub fn canonical(name: &str) -> String {
    match name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", ty] => format!("{pkg}/{ty}"),
        _ => name.to_string(),
    }
}

/// The embedded definition text of a known type (`pkg/Type` or `pkg/msg/Type`).
pub fn definition(name: &str) -> Option<&'static str> {
    let name = canonical(name);
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

/// Every known type name, `pkg/Type`.
pub fn known_types() -> impl Iterator<Item = &'static str> {
    DEFINITIONS.iter().map(|(n, _)| *n)
}

fn parse_base(token: &str, package: &str) -> BaseType {
    let token = token.split("<=").next().unwrap_or(token);
    match token {
        "bool" => BaseType::Bool,
        "byte" | "char" | "uint8" => BaseType::U8,
        "int8" => BaseType::I8,
        "int16" => BaseType::I16,
        "uint16" => BaseType::U16,
        "int32" => BaseType::I32,
        "uint32" => BaseType::U32,
        "int64" => BaseType::I64,
        "uint64" => BaseType::U64,
        "float32" => BaseType::F32,
        "float64" => BaseType::F64,
        "string" | "wstring" => BaseType::String,
        "Header" => BaseType::Message("std_msgs/Header".into()),
        t if t.contains('/') => BaseType::Message(canonical(t)),
        t => BaseType::Message(format!("{package}/{t}")),
    }
}

/// Parses one definition text (comments, blank lines, constants and default values allowed).
///
/// # Errors
/// [`SchemaError::BadLine`] for a line that is neither a field nor a constant.
pub fn parse(name: &str, text: &str) -> Result<MsgDef, SchemaError> {
    let name = canonical(name);
    let package = name.split('/').next().unwrap_or("").to_string();
    let mut def = MsgDef {
        name: name.clone(),
        fields: Vec::new(),
        constants: Vec::new(),
    };
    for (i, raw) in text.lines().enumerate() {
        let bad = |why: &str| SchemaError::BadLine {
            msg: name.clone(),
            line: i + 1,
            why: why.to_string(),
        };
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (ty, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| bad("expected `type name`"))?;
        let rest = rest.trim();
        if let Some((cname, value)) = rest.split_once('=') {
            def.constants.push((
                ty.to_string(),
                cname.trim().to_string(),
                value.trim().to_string(),
            ));
            continue;
        }
        let fname = rest.split_whitespace().next().unwrap_or("");
        if fname.is_empty() || !fname.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(bad("bad field name"));
        }
        let (base_tok, arity) = match ty.split_once('[') {
            None => (ty, Arity::Single),
            Some((b, dims)) => {
                let dims = dims.strip_suffix(']').ok_or_else(|| bad("unclosed `[`"))?;
                if dims.is_empty() || dims.starts_with("<=") {
                    (b, Arity::Sequence)
                } else {
                    let n = dims.parse().map_err(|_| bad("bad array size"))?;
                    (b, Arity::Fixed(n))
                }
            }
        };
        def.fields.push(Field {
            name: fname.to_string(),
            base: parse_base(base_tok, &package),
            arity,
        });
    }
    Ok(def)
}

/// Definitions by name, enough to decode payloads (known types, or a bag's schema text).
#[derive(Debug, Clone, Default)]
pub struct Registry {
    defs: BTreeMap<String, MsgDef>,
}

impl Registry {
    /// Every known definition (parsed once, on first use).
    pub fn known() -> &'static Self {
        static KNOWN: std::sync::OnceLock<Registry> = std::sync::OnceLock::new();
        KNOWN.get_or_init(|| {
            let mut r = Registry::default();
            for (name, text) in DEFINITIONS {
                r.defs.insert(
                    name.to_string(),
                    parse(name, text).expect("embedded definitions parse"),
                );
            }
            r
        })
    }

    /// The definitions in a rosbag2 schema text: `name`'s own, then each `MSG: pkg/Type` part.
    ///
    /// # Errors
    /// [`SchemaError::BadLine`] for an unparsable part.
    pub fn from_schema_text(name: &str, text: &str) -> Result<Self, SchemaError> {
        let mut r = Self::default();
        let mut current = canonical(name);
        let mut body = String::new();
        let flush = |cur: &str, body: &mut String, r: &mut Self| -> Result<(), SchemaError> {
            let def = parse(cur, body)?;
            r.defs.insert(def.name.clone(), def);
            body.clear();
            Ok(())
        };
        let mut lines = text.lines().peekable();
        while let Some(line) = lines.next() {
            if line.trim_start().starts_with("==========") {
                if let Some(next) = lines.peek() {
                    if let Some(dep) = next.trim().strip_prefix("MSG:") {
                        flush(&current, &mut body, &mut r)?;
                        current = canonical(dep.trim());
                        lines.next();
                        continue;
                    }
                }
            }
            body.push_str(line);
            body.push('\n');
        }
        flush(&current, &mut body, &mut r)?;
        Ok(r)
    }

    /// A definition by name.
    pub fn get(&self, name: &str) -> Option<&MsgDef> {
        self.defs.get(&canonical(name))
    }
}

/// The schema text rosbag2 writes for a known type: its definition, then every dependency
/// (depth first, each once) after a line of 80 `=` and a `MSG: pkg/Type` line.
///
/// # Errors
/// [`SchemaError::UnknownType`] when the type or a dependency is not known.
pub fn schema_text(name: &str) -> Result<String, SchemaError> {
    let name = canonical(name);
    let registry = Registry::known();
    let mut order = Vec::new();
    collect_dependencies(registry, &name, &mut order)?;
    let own = definition(&name).ok_or_else(|| SchemaError::UnknownType { name: name.clone() })?;
    let mut text = own.trim_end().to_string();
    text.push('\n');
    for dep in order.iter().filter(|d| **d != name) {
        let body = definition(dep).ok_or_else(|| SchemaError::UnknownType { name: dep.clone() })?;
        text.push_str(SEPARATOR);
        text.push('\n');
        text.push_str(&format!("MSG: {dep}\n"));
        text.push_str(body.trim_end());
        text.push('\n');
    }
    Ok(text)
}

fn collect_dependencies(
    registry: &Registry,
    name: &str,
    order: &mut Vec<String>,
) -> Result<(), SchemaError> {
    if order.iter().any(|n| n == name) {
        return Ok(());
    }
    let def = registry.get(name).ok_or_else(|| SchemaError::UnknownType {
        name: name.to_string(),
    })?;
    order.push(name.to_string());
    for f in &def.fields {
        if let BaseType::Message(dep) = &f.base {
            collect_dependencies(registry, dep, order)?;
        }
    }
    Ok(())
}

/// Deepest nesting [`decode_json`] follows (guards against recursive schema texts).
const MAX_DEPTH: usize = 32;

struct Cursor<'a> {
    body: &'a [u8],
    at: usize,
    big_endian: bool,
}

impl Cursor<'_> {
    fn take(&mut self, n: usize, align: usize, field: &str) -> Result<&[u8], SchemaError> {
        let start = self.at.div_ceil(align) * align;
        let end = start.checked_add(n).filter(|e| *e <= self.body.len());
        let Some(end) = end else {
            return Err(SchemaError::Truncated {
                at: self.body.len().min(start),
                field: field.to_string(),
            });
        };
        self.at = end;
        Ok(&self.body[start..end])
    }

    fn uint(&mut self, n: usize, field: &str) -> Result<u64, SchemaError> {
        let big = self.big_endian;
        let b = self.take(n, n, field)?;
        let mut v = 0u64;
        for i in 0..n {
            let byte = if big { b[i] } else { b[n - 1 - i] };
            v = (v << 8) | u64::from(byte);
        }
        Ok(v)
    }
}

/// Decodes a CDR payload (with its 4-byte encapsulation header) of type `name` into JSON:
/// objects with the definition's field names in order, numbers, strings, arrays (`uint8[]` as an
/// array of numbers). Every field must be present; trailing alignment padding is allowed.
///
/// # Errors
/// [`SchemaError`] when the type is unknown to `registry` or the payload does not fit it.
pub fn decode_json(
    registry: &Registry,
    name: &str,
    payload: &[u8],
) -> Result<serde_json::Value, SchemaError> {
    let invalid = |why: &str| SchemaError::Invalid {
        at: 0,
        field: String::new(),
        why: why.to_string(),
    };
    let header = payload
        .get(..4)
        .ok_or_else(|| invalid("shorter than the encapsulation header"))?;
    let big_endian = match header[..2] {
        [0, 0] => true,
        [0, 1] => false,
        _ => return Err(invalid("not plain CDR (encapsulation kind is not 0 or 1)")),
    };
    let mut c = Cursor {
        body: &payload[4..],
        at: 0,
        big_endian,
    };
    let v = decode_message(registry, &canonical(name), &mut c, "", 0)?;
    if c.body.len() - c.at > 7 {
        return Err(SchemaError::Invalid {
            at: c.at,
            field: String::new(),
            why: format!(
                "{} bytes left over after the last field",
                c.body.len() - c.at
            ),
        });
    }
    Ok(v)
}

fn decode_message(
    registry: &Registry,
    name: &str,
    c: &mut Cursor<'_>,
    path: &str,
    depth: usize,
) -> Result<serde_json::Value, SchemaError> {
    if depth > MAX_DEPTH {
        return Err(SchemaError::Invalid {
            at: c.at,
            field: path.to_string(),
            why: "message nesting too deep".into(),
        });
    }
    let def = registry.get(name).ok_or_else(|| SchemaError::UnknownType {
        name: name.to_string(),
    })?;
    let mut obj = serde_json::Map::new();
    for f in &def.fields {
        let fpath = if path.is_empty() {
            f.name.clone()
        } else {
            format!("{path}.{}", f.name)
        };
        let count = match f.arity {
            Arity::Single => None,
            Arity::Fixed(n) => Some(n),
            Arity::Sequence => {
                let n = c.uint(4, &fpath)? as usize;
                if n > c.body.len() - c.at {
                    return Err(SchemaError::Invalid {
                        at: c.at,
                        field: fpath,
                        why: format!("sequence of {n} elements in fewer bytes"),
                    });
                }
                Some(n)
            }
        };
        let v = match count {
            None => decode_value(registry, &f.base, c, &fpath, depth)?,
            Some(n) => {
                let mut items = Vec::with_capacity(n.min(4096));
                for _ in 0..n {
                    items.push(decode_value(registry, &f.base, c, &fpath, depth)?);
                }
                serde_json::Value::Array(items)
            }
        };
        obj.insert(f.name.clone(), v);
    }
    Ok(serde_json::Value::Object(obj))
}

fn decode_value(
    registry: &Registry,
    base: &BaseType,
    c: &mut Cursor<'_>,
    path: &str,
    depth: usize,
) -> Result<serde_json::Value, SchemaError> {
    use serde_json::Value;
    let sign = |v: u64, bits: u32| -> i64 { ((v << (64 - bits)) as i64) >> (64 - bits) };
    Ok(match base {
        BaseType::Bool => Value::Bool(c.uint(1, path)? != 0),
        BaseType::U8 => Value::from(c.uint(1, path)?),
        BaseType::I8 => Value::from(sign(c.uint(1, path)?, 8)),
        BaseType::I16 => Value::from(sign(c.uint(2, path)?, 16)),
        BaseType::U16 => Value::from(c.uint(2, path)?),
        BaseType::I32 => Value::from(sign(c.uint(4, path)?, 32)),
        BaseType::U32 => Value::from(c.uint(4, path)?),
        BaseType::I64 => Value::from(c.uint(8, path)? as i64),
        BaseType::U64 => Value::from(c.uint(8, path)?),
        BaseType::F32 => Value::from(f64::from(f32::from_bits(c.uint(4, path)? as u32))),
        BaseType::F64 => Value::from(f64::from_bits(c.uint(8, path)?)),
        BaseType::String => {
            let n = c.uint(4, path)? as usize;
            let at = c.at;
            let bytes = c.take(n, 1, path)?;
            // CDR strings carry their NUL terminator in the length.
            let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
            let s = std::str::from_utf8(text).map_err(|_| SchemaError::Invalid {
                at,
                field: path.to_string(),
                why: "string is not UTF-8".into(),
            })?;
            Value::String(s.to_string())
        }
        BaseType::Message(name) => decode_message(registry, name, c, path, depth + 1)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_embedded_definition_parses_and_resolves() {
        for name in known_types() {
            let text = schema_text(name).unwrap();
            let reg = Registry::from_schema_text(name, &text).unwrap();
            assert!(reg.get(name).is_some(), "{name}");
        }
    }

    #[test]
    fn camera_info_fields_and_arities() {
        let def = parse(
            "sensor_msgs/msg/CameraInfo",
            definition("sensor_msgs/CameraInfo").unwrap(),
        )
        .unwrap();
        let names: Vec<&str> = def.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "header",
                "height",
                "width",
                "distortion_model",
                "d",
                "k",
                "r",
                "p",
                "binning_x",
                "binning_y",
                "roi"
            ]
        );
        assert_eq!(def.fields[4].arity, Arity::Sequence);
        assert_eq!(def.fields[7].arity, Arity::Fixed(12));
        assert_eq!(
            def.fields[10].base,
            BaseType::Message("sensor_msgs/RegionOfInterest".into())
        );
        assert_eq!(
            def.fields[0].base,
            BaseType::Message("std_msgs/Header".into())
        );
    }

    #[test]
    fn constants_and_defaults_are_not_fields() {
        let s = parse(
            "diagnostic_msgs/DiagnosticStatus",
            definition("diagnostic_msgs/DiagnosticStatus").unwrap(),
        )
        .unwrap();
        assert_eq!(s.constants.len(), 4);
        assert_eq!(s.fields[0].name, "level");
        let q = parse(
            "geometry_msgs/Quaternion",
            definition("geometry_msgs/Quaternion").unwrap(),
        )
        .unwrap();
        assert_eq!(q.fields.len(), 4);
        assert_eq!(q.fields[3].name, "w");
    }

    #[test]
    fn schema_text_lists_each_dependency_once_in_rosbag2_form() {
        let text = schema_text("vision_msgs/msg/Detection2DArray").unwrap();
        assert!(text.starts_with("std_msgs/Header header\nDetection2D[] detections\n"));
        assert_eq!(text.matches("MSG: std_msgs/Header\n").count(), 1);
        assert_eq!(text.matches("MSG: builtin_interfaces/Time\n").count(), 1);
        assert!(text.contains(&format!("{SEPARATOR}\nMSG: vision_msgs/Detection2D\n")));
        assert_eq!(SEPARATOR.len(), 80);
    }

    #[test]
    fn decodes_a_hand_made_header_and_rejects_truncation() {
        // Header { stamp: { sec: -2, nanosec: 7 }, frame_id: "cam" }, little-endian CDR.
        let mut p = vec![0, 1, 0, 0];
        p.extend((-2i32).to_le_bytes());
        p.extend(7u32.to_le_bytes());
        p.extend(4u32.to_le_bytes());
        p.extend(b"cam\0");
        let reg = Registry::known();
        let v = decode_json(reg, "std_msgs/msg/Header", &p).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"stamp": {"sec": -2, "nanosec": 7}, "frame_id": "cam"})
        );
        for cut in 4..p.len() {
            assert!(
                decode_json(reg, "std_msgs/Header", &p[..cut]).is_err(),
                "cut {cut}"
            );
        }
    }

    #[test]
    fn impossible_sequence_lengths_are_rejected_without_allocating() {
        let mut p = vec![0, 1, 0, 0];
        p.extend([0u8; 8]);
        p.extend(1u32.to_le_bytes());
        p.push(0);
        p.extend([0u8; 3]);
        p.extend(u32::MAX.to_le_bytes());
        let err =
            decode_json(Registry::known(), "diagnostic_msgs/DiagnosticArray", &p).unwrap_err();
        assert!(matches!(err, SchemaError::Invalid { .. }), "{err}");
    }
}
