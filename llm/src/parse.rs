//! Getting JSON out of an answer: strictly when the server honoured the schema, leniently when it did not.

/// Finds the JSON object in an answer that may wrap it in prose or a code fence.
///
/// Returns the whole text when it parses; otherwise the first balanced `{...}` that parses.
pub fn extract_json(text: &str) -> Option<serde_json::Value> {
    let trimmed = text.trim();
    if let Ok(v) = serde_json::from_str(trimmed) {
        return Some(v);
    }
    let bytes = trimmed.as_bytes();
    let mut start = 0;
    while let Some(open) = trimmed[start..].find('{').map(|i| i + start) {
        let (mut depth, mut in_str, mut escaped) = (0i32, false, false);
        for (i, &b) in bytes.iter().enumerate().skip(open) {
            if in_str {
                match b {
                    _ if escaped => escaped = false,
                    b'\\' => escaped = true,
                    b'"' => in_str = false,
                    _ => {}
                }
                continue;
            }
            match b {
                b'"' => in_str = true,
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        if let Ok(v) = serde_json::from_str(&trimmed[open..=i]) {
                            return Some(v);
                        }
                        break;
                    }
                }
                _ => {}
            }
        }
        start = open + 1;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_json_in_prose_and_fences() {
        assert_eq!(extract_json(r#"{"a":1}"#).unwrap()["a"], 1);
        assert_eq!(extract_json("Sure! ```json\n{\"a\": \"}\"}\n```").unwrap()["a"], "}");
        assert_eq!(extract_json("x {bad} then {\"b\":2}").unwrap()["b"], 2);
        assert!(extract_json("no json here").is_none());
        assert!(extract_json("{\"a\":").is_none());
    }
}
