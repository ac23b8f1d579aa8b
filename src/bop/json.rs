//! JSON as bop_toolkit writes it, and field extraction with errors that name the file and field.
//!
//! bop_toolkit's `inout.save_json` writes a dict as `{\n  "key": value,\n  ...\n}` (one entry per
//! line, keys sorted), a list as `[\n  elem,\n  ...\n]`, and each entry with Python's
//! `json.dumps(v, sort_keys=True)`: `", "` and `": "` separators and floats in Python's `repr`
//! (`0.1`, `1e-05`, `1e+16`, `3.0`). [`write_bop_map`] and [`write_bop_list`] produce the same
//! bytes (entry types must declare their fields in alphabetical order, as `sort_keys` would).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use serde::Serialize;
use serde_json::{Map, Value};

use super::BopError;

/// A `serde_json` formatter that matches Python's `json.dumps` defaults.
struct PyFormatter;

impl serde_json::ser::Formatter for PyFormatter {
    fn begin_array_value<W: ?Sized + Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            writer.write_all(b", ")
        }
    }

    fn begin_object_key<W: ?Sized + Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            writer.write_all(b", ")
        }
    }

    fn begin_object_value<W: ?Sized + Write>(&mut self, writer: &mut W) -> std::io::Result<()> {
        writer.write_all(b": ")
    }

    fn write_f64<W: ?Sized + Write>(&mut self, writer: &mut W, value: f64) -> std::io::Result<()> {
        writer.write_all(python_float_repr(value).as_bytes())
    }

    fn write_f32<W: ?Sized + Write>(&mut self, writer: &mut W, value: f32) -> std::io::Result<()> {
        writer.write_all(python_float_repr(f64::from(value)).as_bytes())
    }
}

/// Python's `repr(float)`: the shortest digits that round-trip, fixed notation when the decimal
/// point position `decpt` satisfies −4 < decpt ≤ 16, scientific (`1e-05`, `1.5e+16`) otherwise.
/// Non-finite values are written as Python would (`NaN`, `Infinity`), which strict JSON readers
/// reject; writers in this crate validate before writing.
pub fn python_float_repr(x: f64) -> String {
    if x.is_nan() {
        return "NaN".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "Infinity" } else { "-Infinity" }.into();
    }
    if x == 0.0 {
        return if x.is_sign_negative() { "-0.0" } else { "0.0" }.into();
    }
    // Rust's `{:e}` gives the shortest round-trip digits: "d.ddddde<exp>".
    let sci = format!("{:e}", x.abs());
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp10: i32 = exp.parse().unwrap_or(0);
    let digits: String = mantissa.chars().filter(|c| *c != '.').collect();
    let n = digits.len() as i32;
    let decpt = exp10 + 1;
    let sign = if x < 0.0 { "-" } else { "" };
    if -4 < decpt && decpt <= 16 {
        if decpt <= 0 {
            format!("{sign}0.{}{digits}", "0".repeat((-decpt) as usize))
        } else if decpt >= n {
            format!("{sign}{digits}{}.0", "0".repeat((decpt - n) as usize))
        } else {
            let (a, b) = digits.split_at(decpt as usize);
            format!("{sign}{a}.{b}")
        }
    } else {
        let (first, rest) = digits.split_at(1);
        let frac = if rest.is_empty() {
            String::new()
        } else {
            format!(".{rest}")
        };
        let esign = if exp10 < 0 { '-' } else { '+' };
        format!("{sign}{first}{frac}e{esign}{:02}", exp10.abs())
    }
}

/// One value as Python's `json.dumps(v, sort_keys=True)` writes it (keys in field order).
pub fn to_python_json<T: Serialize + ?Sized>(value: &T) -> String {
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, PyFormatter);
    // Serialising plain data structs into a Vec cannot fail.
    if value.serialize(&mut ser).is_err() {
        return "null".into();
    }
    String::from_utf8(out).unwrap_or_default()
}

/// The bytes of `inout.save_json` for a dict with integer keys (sorted numerically, as Python
/// sorts int keys).
pub fn bop_map_string<T: Serialize>(map: &BTreeMap<u32, T>) -> String {
    let mut s = String::from("{\n");
    let len = map.len();
    for (i, (k, v)) in map.iter().enumerate() {
        s.push_str(&format!("  \"{k}\": {}", to_python_json(v)));
        if i + 1 != len {
            s.push(',');
        }
        s.push('\n');
    }
    s.push('}');
    s
}

/// The bytes of `inout.save_json` for a list.
pub fn bop_list_string<T: Serialize>(list: &[T]) -> String {
    let mut s = String::from("[\n");
    for (i, v) in list.iter().enumerate() {
        s.push_str("  ");
        s.push_str(&to_python_json(v));
        if i + 1 != list.len() {
            s.push(',');
        }
        s.push('\n');
    }
    s.push(']');
    s
}

/// Writes a dict with integer keys as bop_toolkit does.
///
/// # Errors
/// [`BopError::Io`] when the file cannot be written.
pub fn write_bop_map<T: Serialize>(path: &Path, map: &BTreeMap<u32, T>) -> Result<(), BopError> {
    write_text(path, &bop_map_string(map))
}

/// Writes a list as bop_toolkit does.
///
/// # Errors
/// [`BopError::Io`] when the file cannot be written.
pub fn write_bop_list<T: Serialize>(path: &Path, list: &[T]) -> Result<(), BopError> {
    write_text(path, &bop_list_string(list))
}

/// Writes a single object with `json.dumps(sort_keys=True)` formatting (`camera.json`).
///
/// # Errors
/// [`BopError::Io`] when the file cannot be written.
pub fn write_bop_object<T: Serialize>(path: &Path, value: &T) -> Result<(), BopError> {
    write_text(path, &to_python_json(value))
}

fn write_text(path: &Path, text: &str) -> Result<(), BopError> {
    std::fs::write(path, text).map_err(|source| BopError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads and parses a JSON file.
pub(crate) fn read_json(path: &Path) -> Result<Value, BopError> {
    let text = std::fs::read_to_string(path).map_err(|source| BopError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| BopError::Json {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })
}

/// Where in a file a value sits, for error messages: the file and a phrase such as
/// `image 3, instance 0`.
#[derive(Clone)]
pub(crate) struct Loc<'a> {
    pub path: &'a Path,
    pub entry: String,
}

impl Loc<'_> {
    pub fn missing(&self, field: &str) -> BopError {
        BopError::MissingField {
            path: self.path.to_path_buf(),
            entry: self.entry.clone(),
            field: field.to_string(),
        }
    }

    pub fn wrong_type(&self, field: &str, expected: &str, found: &Value) -> BopError {
        BopError::WrongType {
            path: self.path.to_path_buf(),
            entry: self.entry.clone(),
            field: field.to_string(),
            expected: expected.to_string(),
            found: describe(found),
        }
    }

    pub fn invalid(&self, field: &str, reason: impl Into<String>) -> BopError {
        BopError::InvalidValue {
            path: self.path.to_path_buf(),
            entry: self.entry.clone(),
            field: field.to_string(),
            reason: reason.into(),
        }
    }

    /// The value itself must be an object.
    pub fn object<'v>(&self, v: &'v Value) -> Result<&'v Map<String, Value>, BopError> {
        v.as_object().ok_or_else(|| BopError::WrongType {
            path: self.path.to_path_buf(),
            entry: self.entry.clone(),
            field: "(entry)".into(),
            expected: "an object".into(),
            found: describe(v),
        })
    }

    pub fn field<'v>(
        &self,
        obj: &'v Map<String, Value>,
        name: &str,
    ) -> Result<&'v Value, BopError> {
        obj.get(name).ok_or_else(|| self.missing(name))
    }

    pub fn f64(&self, obj: &Map<String, Value>, name: &str) -> Result<f64, BopError> {
        let v = self.field(obj, name)?;
        let x = v
            .as_f64()
            .ok_or_else(|| self.wrong_type(name, "a number", v))?;
        if !x.is_finite() {
            return Err(self.invalid(name, "not finite"));
        }
        Ok(x)
    }

    pub fn opt_f64(&self, obj: &Map<String, Value>, name: &str) -> Result<Option<f64>, BopError> {
        if obj.contains_key(name) {
            self.f64(obj, name).map(Some)
        } else {
            Ok(None)
        }
    }

    pub fn u32(&self, obj: &Map<String, Value>, name: &str) -> Result<u32, BopError> {
        let v = self.field(obj, name)?;
        let x = v
            .as_u64()
            .ok_or_else(|| self.wrong_type(name, "a non-negative integer", v))?;
        u32::try_from(x).map_err(|_| self.invalid(name, format!("{x} does not fit in 32 bits")))
    }

    pub fn u64(&self, obj: &Map<String, Value>, name: &str) -> Result<u64, BopError> {
        let v = self.field(obj, name)?;
        v.as_u64()
            .ok_or_else(|| self.wrong_type(name, "a non-negative integer", v))
    }

    pub fn f64_array<const N: usize>(
        &self,
        obj: &Map<String, Value>,
        name: &str,
    ) -> Result<[f64; N], BopError> {
        let v = self.field(obj, name)?;
        self.f64_array_value(name, v)
    }

    pub fn opt_f64_array<const N: usize>(
        &self,
        obj: &Map<String, Value>,
        name: &str,
    ) -> Result<Option<[f64; N]>, BopError> {
        match obj.get(name) {
            None => Ok(None),
            Some(v) => self.f64_array_value(name, v).map(Some),
        }
    }

    pub fn f64_array_value<const N: usize>(
        &self,
        name: &str,
        v: &Value,
    ) -> Result<[f64; N], BopError> {
        let expected = format!("an array of {N} numbers");
        let arr = v
            .as_array()
            .ok_or_else(|| self.wrong_type(name, &expected, v))?;
        if arr.len() != N {
            return Err(self.wrong_type(name, &expected, v));
        }
        let mut out = [0.0; N];
        for (o, e) in out.iter_mut().zip(arr) {
            *o = e
                .as_f64()
                .ok_or_else(|| self.wrong_type(name, &expected, v))?;
            if !o.is_finite() {
                return Err(self.invalid(name, "has a non-finite entry"));
            }
        }
        Ok(out)
    }

    pub fn i64_array<const N: usize>(
        &self,
        obj: &Map<String, Value>,
        name: &str,
    ) -> Result<[i64; N], BopError> {
        let v = self.field(obj, name)?;
        let expected = format!("an array of {N} integers");
        let arr = v
            .as_array()
            .ok_or_else(|| self.wrong_type(name, &expected, v))?;
        if arr.len() != N {
            return Err(self.wrong_type(name, &expected, v));
        }
        let mut out = [0; N];
        for (o, e) in out.iter_mut().zip(arr) {
            *o = e
                .as_i64()
                .ok_or_else(|| self.wrong_type(name, &expected, v))?;
        }
        Ok(out)
    }
}

/// A short description of a JSON value for error messages: its type and, when short, itself.
fn describe(v: &Value) -> String {
    let kind = match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(a) => {
            return format!("an array of {} element(s)", a.len());
        }
        Value::Object(_) => "an object",
    };
    let text = v.to_string();
    if text.len() <= 40 {
        format!("{kind} {text}")
    } else {
        kind.to_string()
    }
}

/// The top-level dict of a scene file: integer keys (image or object ids) → values.
pub(crate) fn int_keyed<'v>(
    path: &Path,
    root: &'v Value,
) -> Result<BTreeMap<u32, &'v Value>, BopError> {
    let obj = root.as_object().ok_or_else(|| BopError::WrongType {
        path: path.to_path_buf(),
        entry: "top level".into(),
        field: "(file)".into(),
        expected: "an object keyed by integer ids".into(),
        found: describe(root),
    })?;
    let mut out = BTreeMap::new();
    for (k, v) in obj {
        let id: u32 = k.parse().map_err(|_| BopError::BadKey {
            path: path.to_path_buf(),
            key: k.clone(),
        })?;
        out.insert(id, v);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_like_python_repr() {
        // Expected strings are Python 3's repr of the same doubles.
        let cases: &[(f64, &str)] = &[
            (0.1, "0.1"),
            (1.0, "1.0"),
            (-2.5, "-2.5"),
            (1e-5, "1e-05"),
            (0.0001, "0.0001"),
            (1.5e-7, "1.5e-07"),
            (1e16, "1e+16"),
            (1e15, "1000000000000000.0"),
            (123456.789, "123456.789"),
            (572.4114, "572.4114"),
            (0.0, "0.0"),
            (-1.2345e-17, "-1.2345e-17"),
            (1.0 / 3.0, "0.3333333333333333"),
            (2.0f64.powi(60), "1.152921504606847e+18"),
        ];
        for (x, want) in cases {
            assert_eq!(python_float_repr(*x), *want, "{x:e}");
            assert_eq!(want.parse::<f64>().unwrap(), *x);
        }
    }

    #[test]
    fn dict_layout_matches_save_json() {
        #[derive(Serialize)]
        struct E {
            a: f64,
            b: Vec<u32>,
        }
        let mut m = BTreeMap::new();
        m.insert(
            10,
            vec![E {
                a: 1.0,
                b: vec![1, 2],
            }],
        );
        m.insert(2, vec![]);
        assert_eq!(
            bop_map_string(&m),
            "{\n  \"2\": [],\n  \"10\": [{\"a\": 1.0, \"b\": [1, 2]}]\n}"
        );
        assert_eq!(bop_list_string(&[1u32, 2]), "[\n  1,\n  2\n]");
    }
}
