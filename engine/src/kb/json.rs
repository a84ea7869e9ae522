//! JSON parsing that notices a field given twice in one object.
//!
//! `serde_json` keeps the last of two equal names in an object and says
//! nothing, so a manifest entry with `"key"` twice silently becomes the entry
//! of its second key — reported, if at all, as colliding with some other
//! entry. [`parse`] builds the same [`Value`] (the last value kept) and lists
//! every repeated field with where it is, so that loaders can name it.

use std::fmt;

use serde::de::{DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Value};

/// One step of a path from a document's root.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Step {
    /// A field of an object.
    Field(String),
    /// An element of a list.
    Index(usize),
}

/// A field given more than once in one object.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct DuplicateField {
    /// Where the object is, from the root (empty for the root object).
    pub at: Vec<Step>,
    /// The repeated name.
    pub name: String,
    /// Every value given, in order, as compact JSON (shortened); the last
    /// is the one [`parse`]'s value holds.
    pub values: Vec<String>,
}

impl DuplicateField {
    /// The problem message: how often, which values, and which one a JSON
    /// reader keeps.
    pub(crate) fn message(&self) -> String {
        format!(
            "field \"{}\" is given {} times in this object ({}); JSON readers keep only the last, \
             so remove all but one",
            self.name,
            self.values.len(),
            self.values.join(", then ")
        )
    }
}

/// `steps` as a field path: `.name` per field, `[i]` per element.
fn steps_text(steps: &[Step]) -> String {
    steps
        .iter()
        .map(|s| match s {
            Step::Field(n) => format!(".{n}"),
            Step::Index(i) => format!("[{i}]"),
        })
        .collect()
}

/// The repeated fields inside element `i` of the root's list `list`, each
/// with its path from that element (`.key`, `.affordances.grasp`).
pub(crate) fn within<'a>(
    dups: &'a [DuplicateField],
    list: &'a str,
    i: usize,
) -> impl Iterator<Item = (String, &'a DuplicateField)> + 'a {
    dups.iter().filter_map(move |d| match d.at.as_slice() {
        [Step::Field(l), Step::Index(j), rest @ ..] if l == list && *j == i => {
            Some((format!("{}.{}", steps_text(rest), d.name), d))
        }
        _ => None,
    })
}

/// The repeated fields not inside an element of the root's list `list`
/// (all of them for an empty `list`), each with its full path (`format`,
/// `tasks[0].rule`).
pub(crate) fn outside<'a>(
    dups: &'a [DuplicateField],
    list: &'a str,
) -> impl Iterator<Item = (String, &'a DuplicateField)> + 'a {
    dups.iter().filter_map(move |d| match d.at.as_slice() {
        [Step::Field(l), Step::Index(_), ..] if l == list => None,
        at => {
            let full = format!("{}.{}", steps_text(at), d.name);
            Some((full.trim_start_matches('.').to_string(), d))
        }
    })
}

/// Records each of an element's `repeated` fields as a malformed-field
/// problem of `path` under `field` (the element's own name in messages).
pub(crate) fn report_repeated(
    problems: &mut super::Problems,
    path: &std::path::Path,
    field: &str,
    repeated: &[(String, &DuplicateField)],
) {
    for (rest, d) in repeated {
        problems.push(
            path,
            format!("{field}{rest}"),
            super::ProblemKind::Malformed,
            d.message(),
        );
    }
}

/// Longest value text quoted in a [`DuplicateField`].
const QUOTE_MAX: usize = 40;

/// Parses `text` as JSON; also returns every field repeated in an object
/// (inner objects before the objects that hold them).
pub(crate) fn parse(text: &str) -> serde_json::Result<(Value, Vec<DuplicateField>)> {
    let mut dups = Vec::new();
    let mut de = serde_json::Deserializer::from_str(text);
    let value = Node {
        at: Vec::new(),
        dups: &mut dups,
    }
    .deserialize(&mut de)?;
    de.end()?;
    Ok((value, dups))
}

/// Shortened compact JSON of `v`.
fn quote(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() <= QUOTE_MAX {
        s
    } else {
        let head: String = s.chars().take(QUOTE_MAX).collect();
        format!("{head}…")
    }
}

/// A value being read at `at`, recording repeated fields into `dups`.
struct Node<'a> {
    at: Vec<Step>,
    dups: &'a mut Vec<DuplicateField>,
}

impl Node<'_> {
    fn child(&mut self, step: Step) -> Node<'_> {
        let mut at = self.at.clone();
        at.push(step);
        Node {
            at,
            dups: self.dups,
        }
    }
}

impl<'de> DeserializeSeed<'de> for Node<'_> {
    type Value = Value;

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Node<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::from(v))
    }

    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::from(v))
    }

    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        Ok(Value::from(v))
    }

    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_string()))
    }

    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }

    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_seq<A: SeqAccess<'de>>(mut self, mut seq: A) -> Result<Value, A::Error> {
        let mut out = Vec::new();
        while let Some(v) = seq.next_element_seed(self.child(Step::Index(out.len())))? {
            out.push(v);
        }
        Ok(Value::Array(out))
    }

    fn visit_map<A: MapAccess<'de>>(mut self, mut map: A) -> Result<Value, A::Error> {
        let mut out = Map::new();
        // Repeated fields of this object, in the order first repeated.
        let mut repeated: Vec<DuplicateField> = Vec::new();
        while let Some(name) = map.next_key::<String>()? {
            let v = map.next_value_seed(self.child(Step::Field(name.clone())))?;
            let shown = quote(&v);
            if let Some(old) = out.insert(name.clone(), v) {
                match repeated.iter_mut().find(|d| d.name == name) {
                    Some(d) => d.values.push(shown),
                    None => repeated.push(DuplicateField {
                        at: self.at.clone(),
                        name,
                        values: vec![quote(&old), shown],
                    }),
                }
            }
        }
        self.dups.extend(repeated);
        Ok(Value::Object(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_value_as_serde_json_and_every_repeat_named() {
        let text =
            r#"{"a": 1, "l": [{"k": "x", "k": "y", "k": "z"}, {"k": 2}], "a": [true, null]}"#;
        let (v, dups) = parse(text).unwrap();
        let plain: Value = serde_json::from_str(text).unwrap();
        assert_eq!(v, plain);
        assert_eq!(dups.len(), 2);
        assert_eq!(dups[0].at, vec![Step::Field("l".into()), Step::Index(0)]);
        assert_eq!(dups[0].name, "k");
        assert_eq!(dups[0].values, ["\"x\"", "\"y\"", "\"z\""]);
        assert!(dups[1].at.is_empty());
        assert_eq!(dups[1].values, ["1", "[true,null]"]);
        assert!(dups[0].message().contains("3 times"));
    }

    #[test]
    fn repeats_are_split_by_list_element() {
        let text = r#"{"v": 1, "v": 2, "entries": [{"key": "a"}, {"key": "b", "m": {"g": 1, "g": 2}, "key": "c"}],
                       "tasks": [{"r": 1, "r": 2}]}"#;
        let (_, dups) = parse(text).unwrap();
        let inner: Vec<String> = within(&dups, "entries", 1).map(|(f, _)| f).collect();
        assert_eq!(inner, [".m.g", ".key"]);
        assert_eq!(within(&dups, "entries", 0).count(), 0);
        let rest: Vec<String> = outside(&dups, "entries").map(|(f, _)| f).collect();
        assert_eq!(rest, ["tasks[0].r", "v"]);
        assert_eq!(outside(&dups, "").count(), 4);
    }

    #[test]
    fn no_repeats_and_errors_as_serde_json() {
        let (v, dups) = parse(r#"{"a": {"b": [1, 2.5, -3]}}"#).unwrap();
        assert!(dups.is_empty());
        assert_eq!(v["a"]["b"][1], serde_json::json!(2.5));
        assert!(parse("{ not json").is_err());
        assert!(parse("{} {}").is_err());
    }
}
