//! Reading a TOML file into the scenario types while collecting every problem, not only the first: after a
//! wrong key the reader takes that key out and tries again, then checks the rules on what it could read.
//! Each problem carries its key's line, and messages speak of TOML types ("a whole number", "a list").

use crate::error::Problem;
use crate::validate::Broken;
use serde::de::DeserializeOwned;
use std::fmt::Write as _;
use std::ops::Range;
use toml::de::{DeTable, DeValue, Deserializer};
use toml::Spanned;

/// Most problems looked for in one file (each costs one more read of the document).
const MAX_PROBLEMS: usize = 50;

/// One step of a key path: a table key or a list index.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Segment {
    Key(String),
    Index(usize),
}

/// A key path as the rules name it: `participants[0].traits.hunger`.
fn dotted(path: &[Segment]) -> String {
    let mut text = String::new();
    for segment in path {
        match segment {
            Segment::Key(k) if text.is_empty() => text.push_str(k),
            Segment::Key(k) => {
                let _ = write!(text, ".{k}");
            }
            Segment::Index(i) => {
                let _ = write!(text, "[{i}]");
            }
        }
    }
    text
}

/// Parses `dotted` back (dimension names hold spaces, never dots or brackets).
fn parse_dotted(dotted: &str) -> Vec<Segment> {
    let mut path = Vec::new();
    for part in dotted.split('.') {
        let (key, mut rest) = part.split_once('[').map_or((part, ""), |(k, r)| (k, r));
        path.push(Segment::Key(key.to_owned()));
        while let Some((index, after)) = rest.split_once(']') {
            if let Ok(i) = index.parse() {
                path.push(Segment::Index(i));
            }
            rest = after.trim_start_matches('[');
        }
    }
    path
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// Reads `text` as `T`, then checks `rules` on it; returns the value or every problem found, in file order.
pub(crate) fn read<T: DeserializeOwned>(text: &str, rules: impl Fn(&T) -> Broken) -> Result<T, Vec<Problem>> {
    let (root, syntax) = DeTable::parse_recoverable(text);
    if !syntax.is_empty() {
        return Err(syntax
            .iter()
            .map(|e| Problem {
                line: e.span().map(|s| line_of(text, s.start)),
                key: String::new(),
                message: e.message().to_owned(),
            })
            .collect());
    }
    let mut table = root.clone();
    let mut problems = Vec::new();
    let mut removed: Vec<String> = Vec::new();
    let value = loop {
        let error = match T::deserialize(Deserializer::from(table.clone())) {
            Ok(value) => break Some(value),
            Err(e) => e,
        };
        let span = error.span();
        if let Some(field) = missing_field(error.message()) {
            let at = span.as_ref().and_then(|s| find(&table, s, true));
            let mut path = at.clone().unwrap_or_default();
            path.push(Segment::Key(field.to_owned()));
            let key = dotted(&path);
            // A key taken out for being wrong is said already; without it nothing further can be read.
            if !removed.contains(&key) {
                // The line of the table that lacks it; a key missing at the top level has no line of its own.
                let line = at.filter(|p| !p.is_empty()).and(span).map(|s| line_of(text, s.start));
                let message =
                    if line.is_some() { "is missing from this table" } else { "is missing (a top-level key)" };
                problems.push(Problem { line, key, message: message.to_owned() });
            }
            break None;
        }
        let found = span.as_ref().and_then(|s| find(&table, s, false));
        let line = span.as_ref().map(|s| line_of(text, s.start));
        let message = in_toml_terms(error.message());
        match found {
            Some(path) if matches!(path.last(), Some(Segment::Key(_))) && problems.len() < MAX_PROBLEMS => {
                // A value of the wrong type is replaced by one of the right type, so that a required key
                // does not turn into a "missing key"; anything else (an unknown key) is taken out.
                match (placeholder(error.message()), value_at_mut(table.get_mut(), &path)) {
                    (Some(stand_in), Some(value)) if !is_unknown_field(error.message()) => *value.get_mut() = stand_in,
                    _ => remove(&mut table, &path),
                }
                problems.push(Problem { line, key: dotted(&path), message });
                removed.push(dotted(&path));
            }
            found => {
                problems.push(Problem { line, key: found.map(|p| dotted(&p)).unwrap_or_default(), message });
                break None;
            }
        }
    };
    if let Some(value) = &value {
        for (key, message) in rules(value).0 {
            // A key taken out holds its default now: its rules say nothing about the file.
            if removed
                .iter()
                .any(|r| key == *r || key.starts_with(&format!("{r}.")) || key.starts_with(&format!("{r}[")))
            {
                continue;
            }
            let line = locate(&root, &parse_dotted(&key)).map(|s| line_of(text, s.start));
            problems.push(Problem { line, key, message });
        }
    }
    match value {
        Some(value) if problems.is_empty() => Ok(value),
        _ => {
            problems.sort_by_key(|p| p.line.unwrap_or(usize::MAX));
            Err(problems)
        }
    }
}

/// `missing field `x`` -> `x`.
fn missing_field(message: &str) -> Option<&str> {
    message.strip_prefix("missing field `")?.split('`').next()
}

/// The path of the key (or value) whose span is `span`; with `table_only`, of the table spanning it.
fn find(root: &Spanned<DeTable<'_>>, span: &Range<usize>, table_only: bool) -> Option<Vec<Segment>> {
    if root.span() == *span {
        return Some(Vec::new());
    }
    let mut path = Vec::new();
    find_in(root.get_ref(), span, table_only, &mut path).then_some(path)
}

fn find_in(table: &DeTable<'_>, span: &Range<usize>, table_only: bool, path: &mut Vec<Segment>) -> bool {
    for (key, value) in table.iter() {
        path.push(Segment::Key(key.get_ref().to_string()));
        let here = value.span() == *span || (!table_only && key.span() == *span);
        if (here && (!table_only || value.get_ref().is_table())) || find_value(value, span, table_only, path) {
            return true;
        }
        path.pop();
    }
    false
}

fn find_value(value: &Spanned<DeValue<'_>>, span: &Range<usize>, table_only: bool, path: &mut Vec<Segment>) -> bool {
    match value.get_ref() {
        DeValue::Table(t) => find_in(t, span, table_only, path),
        DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                path.push(Segment::Index(i));
                let here = item.span() == *span && (!table_only || item.get_ref().is_table());
                if here || find_value(item, span, table_only, path) {
                    return true;
                }
                path.pop();
            }
            false
        }
        _ => false,
    }
}

/// The span of the key at `path` (or of the deepest part of it the document has).
fn locate(root: &Spanned<DeTable<'_>>, path: &[Segment]) -> Option<Range<usize>> {
    let mut value: Option<&Spanned<DeValue<'_>>> = None;
    let mut best = None;
    let mut table = Some(root.get_ref());
    for segment in path {
        match segment {
            Segment::Key(k) => {
                let (key, v) = table?.iter().find(|(key, _)| key.get_ref() == k)?;
                best = Some(key.span());
                value = Some(v);
            }
            Segment::Index(i) => {
                let item = value?.get_ref().as_array()?.get(*i)?;
                best = Some(item.span());
                value = Some(item);
            }
        }
        table = value.and_then(|v| v.get_ref().as_table());
    }
    best
}

fn is_unknown_field(message: &str) -> bool {
    message.starts_with("unknown field `")
}

/// A value of the type serde expected, to stand in for a wrong one: the first allowed value of an enum, or
/// a neutral value of a plain type; None when the expected type is not one of those.
fn placeholder(message: &str) -> Option<DeValue<'static>> {
    if let Some(rest) = message.strip_prefix("unknown variant ") {
        let allowed = rest.split_once("expected ")?.1;
        let first = allowed.trim_start_matches("one of ").strip_prefix('`')?.split('`').next()?;
        return Some(DeValue::String(first.to_owned().into()));
    }
    let expected = message.strip_prefix("invalid type: ").or_else(|| message.strip_prefix("invalid value: "))?;
    let expected = expected.split_once(", expected ")?.1;
    let literal = match toml_type(expected).as_str() {
        "a whole number, 0 or more" | "a whole number" => "1",
        "a number" => "1.0",
        "a string" => "\"\"",
        "true or false" => "false",
        "a list" => "[]",
        "a table" => "{}",
        _ => return None,
    };
    DeValue::parse(literal).ok().map(Spanned::into_inner)
}

/// The value at `path`.
fn value_at_mut<'t, 'i>(table: &'t mut DeTable<'i>, path: &[Segment]) -> Option<&'t mut Spanned<DeValue<'i>>> {
    let (Segment::Key(first), rest) = path.split_first()? else { return None };
    let (_, mut value) = table.iter_mut().find(|(key, _)| key.get_ref() == first)?;
    for segment in rest {
        value = match (segment, value.get_mut()) {
            (Segment::Key(k), DeValue::Table(t)) => t.iter_mut().find(|(key, _)| key.get_ref() == k)?.1,
            (Segment::Index(i), DeValue::Array(items)) => items.get_mut(*i)?,
            _ => return None,
        };
    }
    Some(value)
}

/// Takes the key at `path` out of the document.
fn remove(root: &mut Spanned<DeTable<'_>>, path: &[Segment]) {
    remove_in(root.get_mut(), path);
}

fn remove_in(table: &mut DeTable<'_>, path: &[Segment]) {
    match path {
        [Segment::Key(last)] => {
            table.remove(last.as_str());
        }
        [Segment::Key(k), rest @ ..] => {
            if let Some((_, value)) = table.iter_mut().find(|(key, _)| key.get_ref() == k) {
                remove_below(value, rest);
            }
        }
        _ => {}
    }
}

fn remove_below(value: &mut Spanned<DeValue<'_>>, path: &[Segment]) {
    match (value.get_mut(), path) {
        (DeValue::Table(t), _) => remove_in(t, path),
        (DeValue::Array(items), [Segment::Index(i), rest @ ..]) => {
            if let Some(item) = items.get_mut(*i) {
                remove_below(item, rest);
            }
        }
        _ => {}
    }
}

/// Rewrites serde's Rust-flavoured wording ("expected u32", "a sequence", "struct Participant") in TOML's.
fn in_toml_terms(message: &str) -> String {
    if let Some(field) = message.strip_prefix("unknown field `") {
        let (name, rest) = field.split_once('`').unwrap_or((field, ""));
        return format!("unknown key `{name}`{}", rest.replace(", expected", "; expected"));
    }
    if let Some(variant) = message.strip_prefix("unknown variant ") {
        return format!("unknown value {variant}");
    }
    for prefix in ["invalid type: ", "invalid value: "] {
        if let Some(rest) = message.strip_prefix(prefix) {
            if let Some((found, expected)) = rest.split_once(", expected ") {
                return format!("expected {}, found {}", toml_type(expected), toml_found(found));
            }
        }
    }
    message.to_owned()
}

/// serde's `expected` wording as a TOML type.
fn toml_type(expected: &str) -> String {
    let e = expected.trim();
    match e {
        "u8" | "u16" | "u32" | "u64" | "u128" | "usize" => "a whole number, 0 or more".to_owned(),
        "i8" | "i16" | "i32" | "i64" | "i128" | "isize" => "a whole number".to_owned(),
        "f32" | "f64" => "a number".to_owned(),
        "a boolean" | "bool" => "true or false".to_owned(),
        "a sequence" | "sequence" => "a list".to_owned(),
        "a map" | "map" => "a table".to_owned(),
        "a string" | "a borrowed string" | "char" => "a string".to_owned(),
        _ if e.starts_with("struct ") || e.starts_with("a map") => "a table".to_owned(),
        _ => e.to_owned(),
    }
}

/// serde's `found` wording (`string "x"`, `integer `5``, `sequence`) as a TOML value.
fn toml_found(found: &str) -> String {
    let f = found.trim();
    for (rust, toml) in [
        ("string ", "a string "),
        ("integer ", "the whole number "),
        ("floating point ", "the number "),
        ("boolean ", ""),
    ] {
        if let Some(rest) = f.strip_prefix(rust) {
            return format!("{toml}{}", rest.trim_matches('`'));
        }
    }
    match f {
        "sequence" => "a list".to_owned(),
        "map" => "a table".to_owned(),
        other => other.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rust_types_are_named_as_toml_types() {
        assert_eq!(
            in_toml_terms("invalid type: string \"20\", expected u32"),
            "expected a whole number, 0 or more, found a string \"20\""
        );
        assert_eq!(
            in_toml_terms("invalid type: string \"x\", expected a sequence"),
            "expected a list, found a string \"x\""
        );
        assert_eq!(
            in_toml_terms("invalid type: integer `3`, expected a string"),
            "expected a string, found the whole number 3"
        );
        assert_eq!(
            in_toml_terms("invalid type: sequence, expected struct D2aOptions"),
            "expected a table, found a list"
        );
    }

    #[test]
    fn dotted_paths_round_trip() {
        let path = parse_dotted("participants[0].traits.sense of control");
        assert_eq!(
            path,
            vec![
                Segment::Key("participants".into()),
                Segment::Index(0),
                Segment::Key("traits".into()),
                Segment::Key("sense of control".into())
            ]
        );
        assert_eq!(dotted(&path), "participants[0].traits.sense of control");
    }
}
