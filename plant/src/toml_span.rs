//! Points a TOML error at the key's line when serde lost it.
//!
//! An internally tagged table (`[road]` with `kind = "..."`) is buffered
//! before it is deserialized, so the `toml` crate can only point at the
//! table's header. The key is usually still findable: the error quotes the
//! unknown field or the offending value, and the header says which lines to
//! search.

/// A key inside a table, where the error is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyAt {
    /// 1-based line.
    pub line: usize,
    /// `table.key`.
    pub key: String,
    /// The line's text.
    pub text: String,
}

/// The key the error is about, if the error points at a table header.
pub fn locate(text: &str, err: &toml::de::Error) -> Option<KeyAt> {
    let span = err.span()?;
    let lines: Vec<&str> = text.lines().collect();
    let header_line = text[..span.start.min(text.len())].matches('\n').count();
    let header = lines.get(header_line)?.trim();
    let table = header.strip_prefix('[')?.strip_suffix(']')?.trim();
    let msg = err.message();
    let needle = quoted_field(msg).or_else(|| offending_literal(msg))?;
    let is_field = quoted_field(msg).is_some();
    for (i, line) in lines.iter().enumerate().skip(header_line + 1) {
        let t = line.trim();
        if t.starts_with('[') {
            break;
        }
        let Some((key, value)) = t.split_once('=') else {
            continue;
        };
        let (key, value) = (key.trim(), value.split('#').next().unwrap_or("").trim());
        let hit = if is_field {
            key == needle
        } else {
            value == needle || value.contains(&needle)
        };
        if hit {
            return Some(KeyAt {
                line: i + 1,
                key: format!("{table}.{key}"),
                text: t.to_string(),
            });
        }
    }
    None
}

/// `unknown field `x`` names the key.
fn quoted_field(msg: &str) -> Option<String> {
    let rest = msg.strip_prefix("unknown field `")?;
    Some(rest.split('`').next()?.to_string())
}

/// `invalid type: string "x", expected f64` quotes the value.
fn offending_literal(msg: &str) -> Option<String> {
    let rest = msg.strip_prefix("invalid type: ")?;
    let what = rest.split(", expected").next()?;
    if let Some(s) = what.strip_prefix("string ") {
        return Some(s.to_string());
    }
    // integer `5`, floating point `1.5`, boolean `true`
    let v = what.split('`').nth(1)?;
    Some(v.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct File {
        road: Road,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
    #[allow(dead_code)]
    enum Road {
        Bump { height_m: f64, length_m: f64 },
    }

    fn key_of(text: &str) -> Option<KeyAt> {
        let e = toml::from_str::<File>(text).unwrap_err();
        locate(text, &e)
    }

    #[test]
    fn a_bad_value_inside_a_tagged_table_is_found() {
        let text = "# top\n[road]\nkind = \"bump\"\nheight_m = 0.1\nlength_m = \"x\"\n";
        let k = key_of(text).expect("found");
        assert_eq!((k.line, k.key.as_str()), (5, "road.length_m"));
        let text = "[road]\nkind = \"bump\"\nheight_m = true\nlength_m = 1.0\n";
        assert_eq!(key_of(text).unwrap().key, "road.height_m");
    }

    #[test]
    fn an_unknown_key_is_found() {
        let text = "[road]\nkind = \"bump\"\nheight_m = 0.1\nlength_m = 1.0\nspeeed = 3.0\n";
        let k = key_of(text).expect("found");
        assert_eq!((k.line, k.key.as_str()), (5, "road.speeed"));
    }
}
