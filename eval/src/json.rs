//! Field accessors over `serde_json::Value` that turn every type or range
//! problem into an error naming the record and the field.

use serde_json::{Map, Value};

/// Where a value came from: enough to build a precise error.
pub(crate) trait Origin {
    /// An error about `field` of this record.
    fn err(&self, field: &str, message: String) -> crate::EvalError;
}

/// An annotation-file record.
pub(crate) struct AnnRecord<'a> {
    pub path: &'a std::path::Path,
    pub record: String,
}

impl Origin for AnnRecord<'_> {
    fn err(&self, field: &str, message: String) -> crate::EvalError {
        crate::EvalError::Annotation {
            path: self.path.to_path_buf(),
            record: self.record.clone(),
            field: field.to_string(),
            message,
        }
    }
}

/// A predictions-file line.
pub(crate) struct PredRecord<'a> {
    pub path: &'a std::path::Path,
    pub line: usize,
    pub record: String,
}

impl Origin for PredRecord<'_> {
    fn err(&self, field: &str, message: String) -> crate::EvalError {
        crate::EvalError::Prediction {
            path: self.path.to_path_buf(),
            line: self.line,
            record: self.record.clone(),
            field: field.to_string(),
            message,
        }
    }
}

/// A short description of a JSON value's type, for messages.
pub(crate) fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// `v` as an object.
pub(crate) fn object<'v>(
    o: &dyn Origin,
    field: &str,
    v: &'v Value,
) -> crate::Result<&'v Map<String, Value>> {
    v.as_object()
        .ok_or_else(|| o.err(field, format!("expected an object, found {}", kind(v))))
}

/// `v` as an array.
pub(crate) fn array<'v>(
    o: &dyn Origin,
    field: &str,
    v: &'v Value,
) -> crate::Result<&'v Vec<Value>> {
    v.as_array()
        .ok_or_else(|| o.err(field, format!("expected an array, found {}", kind(v))))
}

/// The required member `name` of `m`.
pub(crate) fn req<'v>(
    o: &dyn Origin,
    m: &'v Map<String, Value>,
    name: &str,
) -> crate::Result<&'v Value> {
    m.get(name)
        .ok_or_else(|| o.err(name, "missing".to_string()))
}

/// The required member `name` of `m` as an integer (see [`int`]).
pub(crate) fn req_int(o: &dyn Origin, m: &Map<String, Value>, name: &str) -> crate::Result<i64> {
    int(o, name, req(o, m, name)?)
}

/// The required member `name` of `m` as a non-negative integer (see [`uint`]).
pub(crate) fn req_uint(o: &dyn Origin, m: &Map<String, Value>, name: &str) -> crate::Result<usize> {
    uint(o, name, req(o, m, name)?)
}

/// The required member `name` of `m` as a string.
pub(crate) fn req_string<'v>(
    o: &dyn Origin,
    m: &'v Map<String, Value>,
    name: &str,
) -> crate::Result<&'v str> {
    string(o, name, req(o, m, name)?)
}

/// `v` as an integer (a JSON integer, or a float with no fractional part).
pub(crate) fn int(o: &dyn Origin, field: &str, v: &Value) -> crate::Result<i64> {
    if let Some(i) = v.as_i64() {
        return Ok(i);
    }
    match v.as_f64() {
        Some(f) if f.fract() == 0.0 && f.abs() < 9.0e15 => Ok(f as i64),
        _ => Err(o.err(field, format!("expected an integer, found {}", show(v)))),
    }
}

/// `v` as a non-negative integer.
pub(crate) fn uint(o: &dyn Origin, field: &str, v: &Value) -> crate::Result<usize> {
    let i = int(o, field, v)?;
    usize::try_from(i)
        .map_err(|_| o.err(field, format!("expected a non-negative integer, found {i}")))
}

/// `v` as a finite number.
pub(crate) fn num(o: &dyn Origin, field: &str, v: &Value) -> crate::Result<f64> {
    match v.as_f64() {
        Some(f) if f.is_finite() => Ok(f),
        _ => Err(o.err(
            field,
            format!("expected a finite number, found {}", show(v)),
        )),
    }
}

/// `v` as a string.
pub(crate) fn string<'v>(o: &dyn Origin, field: &str, v: &'v Value) -> crate::Result<&'v str> {
    v.as_str()
        .ok_or_else(|| o.err(field, format!("expected a string, found {}", kind(v))))
}

/// A value shortened for an error message.
pub(crate) fn show(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 40 {
        format!(
            "{}…",
            &s[..s.char_indices().nth(40).map_or(s.len(), |(i, _)| i)]
        )
    } else {
        s
    }
}
