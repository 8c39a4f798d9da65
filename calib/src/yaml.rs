//! A small YAML reader for the subset calibration files use: block mappings and sequences
//! (including PyYAML's `key:\n- item` and `- - x` layouts), flow sequences and mappings that may
//! span lines (`data: [1, 2,\n 3]`), plain and quoted scalars, comments, `%YAML` directives,
//! `!!tags` (ignored) and `---` document separators.
//!
//! Written here rather than taken from a crate: the subset is small, the files' quirks (trailing
//! spaces, no final newline, `cols` that disagree with `data`) are all above the syntax level, and
//! errors can carry the file name and line that the crate's error type wants.

use crate::error::CalibError;

/// A parsed value with the 1-based line it started on.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Node {
    pub value: Value,
    pub line: usize,
}

/// The value kinds of the subset.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Value {
    Null,
    Scalar(String),
    Seq(Vec<Node>),
    Map(Vec<(String, Node)>),
}

impl Node {
    /// The value under `key` when this is a mapping.
    pub fn get(&self, key: &str) -> Option<&Node> {
        match &self.value {
            Value::Map(entries) => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    /// Keys of a mapping, in file order (empty otherwise).
    pub fn keys(&self) -> Vec<&str> {
        match &self.value {
            Value::Map(entries) => entries.iter().map(|(k, _)| k.as_str()).collect(),
            _ => Vec::new(),
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match &self.value {
            Value::Scalar(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        self.as_str().and_then(|s| s.trim().parse::<f64>().ok())
    }

    pub fn as_seq(&self) -> Option<&[Node]> {
        match &self.value {
            Value::Seq(items) => Some(items),
            _ => None,
        }
    }

    /// A short description for error messages ("a mapping", "3 values", "the text `abc`").
    pub fn describe(&self) -> String {
        match &self.value {
            Value::Null => "nothing".to_string(),
            Value::Scalar(s) => format!("`{s}`"),
            Value::Seq(items) => format!("a list of {} items", items.len()),
            Value::Map(_) => "a mapping".to_string(),
        }
    }
}

#[derive(Clone, Debug)]
struct Line {
    indent: usize,
    text: String,
    line: usize,
}

/// Splits `text` into YAML documents at `---` lines and parses each. A text without separators
/// is one document.
pub(crate) fn parse_documents(file: &str, text: &str) -> Result<Vec<Node>, CalibError> {
    let mut docs = Vec::new();
    let mut current: Vec<(usize, &str)> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let t = raw.trim_end();
        if t == "---" || t.starts_with("--- ") || t == "..." {
            if current
                .iter()
                .any(|(_, l)| !strip_comment(l).trim().is_empty())
            {
                docs.push(parse_lines(file, &current)?);
            }
            current.clear();
            continue;
        }
        current.push((i + 1, raw));
    }
    if current
        .iter()
        .any(|(_, l)| !strip_comment(l).trim().is_empty())
    {
        docs.push(parse_lines(file, &current)?);
    }
    Ok(docs)
}

/// Parses a single-document text.
pub(crate) fn parse(file: &str, text: &str) -> Result<Node, CalibError> {
    let mut docs = parse_documents(file, text)?;
    match docs.len() {
        1 => Ok(docs.remove(0)),
        0 => Err(CalibError::Syntax {
            file: file.to_string(),
            line: 1,
            message: "empty document".into(),
        }),
        n => Err(CalibError::Syntax {
            file: file.to_string(),
            line: 1,
            message: format!("expected one YAML document, found {n} (separated by `---`)"),
        }),
    }
}

/// Removes a `#` comment that is not inside quotes (a `#` starts a comment at the line start
/// or after whitespace).
fn strip_comment(s: &str) -> &str {
    let bytes = s.as_bytes();
    let mut quote: Option<u8> = None;
    for (i, &b) in bytes.iter().enumerate() {
        match quote {
            Some(q) if b == q => quote = None,
            Some(_) => {}
            None if b == b'"' || b == b'\'' => quote = Some(b),
            None if b == b'#' && (i == 0 || bytes[i - 1] == b' ' || bytes[i - 1] == b'\t') => {
                return &s[..i];
            }
            None => {}
        }
    }
    s
}

/// Net `[`/`{` depth of a line outside quotes.
fn bracket_depth(s: &str) -> i64 {
    let mut depth = 0;
    let mut quote: Option<char> = None;
    for c in s.chars() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None => match c {
                '"' | '\'' => quote = Some(c),
                '[' | '{' => depth += 1,
                ']' | '}' => depth -= 1,
                _ => {}
            },
        }
    }
    depth
}

fn parse_lines(file: &str, raw: &[(usize, &str)]) -> Result<Node, CalibError> {
    let syntax = |line: usize, message: String| CalibError::Syntax {
        file: file.to_string(),
        line,
        message,
    };
    let mut lines: Vec<Line> = Vec::new();
    let mut i = 0;
    while i < raw.len() {
        let (no, l) = raw[i];
        i += 1;
        if l.starts_with('%') {
            continue; // `%YAML:1.0` (OpenCV FileStorage) and other directives
        }
        if l.contains('\t') && l.trim_start_matches(' ').starts_with('\t') {
            return Err(syntax(no, "tab used for indentation".into()));
        }
        let content = strip_comment(l).trim_end();
        if content.trim().is_empty() {
            continue;
        }
        let indent = content.len() - content.trim_start().len();
        let mut text = content.trim_start().to_string();
        // A flow collection may continue on the next lines: join until brackets balance.
        let mut depth = bracket_depth(&text);
        while depth > 0 {
            let Some(&(_, next)) = raw.get(i) else {
                return Err(syntax(no, "unclosed `[` or `{`".into()));
            };
            i += 1;
            let next = strip_comment(next).trim();
            text.push(' ');
            text.push_str(next);
            depth += bracket_depth(next);
        }
        if depth < 0 {
            return Err(syntax(no, "unbalanced `]` or `}`".into()));
        }
        lines.push(Line {
            indent,
            text,
            line: no,
        });
    }
    if lines.is_empty() {
        return Ok(Node {
            value: Value::Null,
            line: 1,
        });
    }
    let mut pos = 0;
    let indent = lines[0].indent;
    let node = parse_block(file, &mut lines, &mut pos, indent)?;
    if pos < lines.len() {
        return Err(syntax(
            lines[pos].line,
            format!("unexpected indentation or content `{}`", lines[pos].text),
        ));
    }
    Ok(node)
}

fn is_dash(text: &str) -> bool {
    text == "-" || text.starts_with("- ")
}

/// Finds the `:` that ends a mapping key (followed by a space or the end of the line, outside
/// quotes and brackets).
fn key_split(text: &str) -> Option<(usize, usize)> {
    let bytes = text.as_bytes();
    let mut quote: Option<u8> = None;
    let mut depth = 0i32;
    for (i, &b) in bytes.iter().enumerate() {
        match quote {
            Some(q) if b == q => quote = None,
            Some(_) => {}
            None => match b {
                b'"' | b'\'' if i == 0 => quote = Some(b),
                b'[' | b'{' => depth += 1,
                b']' | b'}' => depth -= 1,
                b':' if depth == 0 && (i + 1 == bytes.len() || bytes[i + 1] == b' ') => {
                    return Some((i, i + 1));
                }
                _ => {}
            },
        }
    }
    None
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    if s.len() >= 2
        && ((s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\'')))
    {
        s[1..s.len() - 1].to_string()
    } else {
        s.to_string()
    }
}

/// Drops a leading `!tag` (`!!opencv-matrix`, `!!float`).
fn strip_tag(s: &str) -> &str {
    let s = s.trim();
    if s.starts_with('!') {
        match s.find(' ') {
            Some(i) => s[i..].trim_start(),
            None => "",
        }
    } else {
        s
    }
}

fn parse_block(
    file: &str,
    lines: &mut [Line],
    pos: &mut usize,
    indent: usize,
) -> Result<Node, CalibError> {
    let first = &lines[*pos];
    let line = first.line;
    if is_dash(&first.text) {
        let mut items = Vec::new();
        while *pos < lines.len() && lines[*pos].indent == indent && is_dash(&lines[*pos].text) {
            let cur = lines[*pos].clone();
            let rest = cur.text[1..].trim_start();
            if rest.is_empty() {
                *pos += 1;
                if *pos < lines.len() && lines[*pos].indent > indent {
                    let ind = lines[*pos].indent;
                    items.push(parse_block(file, lines, pos, ind)?);
                } else {
                    items.push(Node {
                        value: Value::Null,
                        line: cur.line,
                    });
                }
            } else {
                // `- rest`: the rest is a block node that starts at the column of `rest`.
                let offset = cur.text.len() - rest.len();
                lines[*pos].indent = indent + offset;
                lines[*pos].text = rest.to_string();
                items.push(parse_block(file, lines, pos, indent + offset)?);
            }
        }
        return Ok(Node {
            value: Value::Seq(items),
            line,
        });
    }
    if key_split(&first.text).is_none() {
        // A lone scalar or flow collection.
        let text = first.text.clone();
        *pos += 1;
        return parse_flow_text(file, strip_tag(&text), line);
    }
    let mut entries: Vec<(String, Node)> = Vec::new();
    while *pos < lines.len() && lines[*pos].indent == indent && !is_dash(&lines[*pos].text) {
        let cur = lines[*pos].clone();
        let Some((k_end, v_start)) = key_split(&cur.text) else {
            return Err(CalibError::Syntax {
                file: file.to_string(),
                line: cur.line,
                message: format!("expected `key: value`, found `{}`", cur.text),
            });
        };
        let key = unquote(&cur.text[..k_end]);
        let value_text = strip_tag(&cur.text[v_start..]).to_string();
        *pos += 1;
        let value = if value_text.is_empty() {
            match lines.get(*pos) {
                Some(next)
                    if next.indent > indent || (next.indent == indent && is_dash(&next.text)) =>
                {
                    let ind = next.indent;
                    parse_block(file, lines, pos, ind)?
                }
                _ => Node {
                    value: Value::Null,
                    line: cur.line,
                },
            }
        } else {
            parse_flow_text(file, &value_text, cur.line)?
        };
        if entries.iter().any(|(k, _)| *k == key) {
            return Err(CalibError::Syntax {
                file: file.to_string(),
                line: cur.line,
                message: format!("duplicate key `{key}`"),
            });
        }
        entries.push((key, value));
    }
    Ok(Node {
        value: Value::Map(entries),
        line,
    })
}

/// Parses a value written on one (joined) line: a flow collection or a scalar.
fn parse_flow_text(file: &str, text: &str, line: usize) -> Result<Node, CalibError> {
    let t = text.trim();
    if t.starts_with('[') || t.starts_with('{') {
        let chars: Vec<char> = t.chars().collect();
        let mut p = 0;
        let node = parse_flow(file, &chars, &mut p, line)?;
        skip_ws(&chars, &mut p);
        if p != chars.len() {
            return Err(CalibError::Syntax {
                file: file.to_string(),
                line,
                message: format!("unexpected text after a flow collection in `{t}`"),
            });
        }
        Ok(node)
    } else {
        Ok(Node {
            value: Value::Scalar(unquote(t)),
            line,
        })
    }
}

fn skip_ws(c: &[char], p: &mut usize) {
    while *p < c.len() && c[*p].is_whitespace() {
        *p += 1;
    }
}

fn parse_flow(file: &str, c: &[char], p: &mut usize, line: usize) -> Result<Node, CalibError> {
    let err = |message: String| CalibError::Syntax {
        file: file.to_string(),
        line,
        message,
    };
    skip_ws(c, p);
    let Some(&open) = c.get(*p) else {
        return Err(err("unexpected end of a flow collection".into()));
    };
    match open {
        '[' => {
            *p += 1;
            let mut items = Vec::new();
            loop {
                skip_ws(c, p);
                if c.get(*p) == Some(&']') {
                    *p += 1;
                    break;
                }
                items.push(parse_flow(file, c, p, line)?);
                skip_ws(c, p);
                match c.get(*p) {
                    Some(',') => *p += 1,
                    Some(']') => {
                        *p += 1;
                        break;
                    }
                    _ => return Err(err("expected `,` or `]` in a flow sequence".into())),
                }
            }
            Ok(Node {
                value: Value::Seq(items),
                line,
            })
        }
        '{' => {
            *p += 1;
            let mut entries = Vec::new();
            loop {
                skip_ws(c, p);
                if c.get(*p) == Some(&'}') {
                    *p += 1;
                    break;
                }
                let key = flow_scalar(c, p, true);
                skip_ws(c, p);
                if c.get(*p) != Some(&':') {
                    return Err(err(format!(
                        "expected `:` after key `{key}` in a flow mapping"
                    )));
                }
                *p += 1;
                let value = parse_flow(file, c, p, line)?;
                entries.push((unquote(&key), value));
                skip_ws(c, p);
                match c.get(*p) {
                    Some(',') => *p += 1,
                    Some('}') => {
                        *p += 1;
                        break;
                    }
                    _ => return Err(err("expected `,` or `}` in a flow mapping".into())),
                }
            }
            Ok(Node {
                value: Value::Map(entries),
                line,
            })
        }
        _ => {
            let s = flow_scalar(c, p, false);
            Ok(Node {
                value: Value::Scalar(unquote(strip_tag(&s))),
                line,
            })
        }
    }
}

/// Reads a scalar inside a flow collection: quoted, or plain up to `,` `]` `}` (and `:` for
/// keys).
fn flow_scalar(c: &[char], p: &mut usize, is_key: bool) -> String {
    skip_ws(c, p);
    let start = *p;
    if let Some(&q) = c.get(*p).filter(|&&q| q == '"' || q == '\'') {
        *p += 1;
        while *p < c.len() && c[*p] != q {
            *p += 1;
        }
        *p = (*p + 1).min(c.len());
        return c[start..*p].iter().collect();
    }
    while *p < c.len() {
        let ch = c[*p];
        if ch == ',' || ch == ']' || ch == '}' || (is_key && ch == ':') {
            break;
        }
        *p += 1;
    }
    c[start..*p].iter().collect::<String>().trim().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalars(n: &Node) -> Vec<String> {
        n.as_seq()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap().to_string())
            .collect()
    }

    #[test]
    fn camera_info_layout_with_multiline_flow_and_trailing_spaces() {
        let t = "image_width: 240\ncamera_matrix: \n  rows: 3  \n  cols: 3\n  data: [1, 0, 2,\n         0, 3, 4,\n         0, 0, 1]\ndistortion_model: plumb_bob # comment\nname: \"a # b\"";
        let n = parse("f", t).unwrap();
        assert_eq!(n.get("image_width").unwrap().as_f64(), Some(240.0));
        let cm = n.get("camera_matrix").unwrap();
        assert_eq!(cm.get("rows").unwrap().as_f64(), Some(3.0));
        assert_eq!(
            scalars(cm.get("data").unwrap()),
            ["1", "0", "2", "0", "3", "4", "0", "0", "1"]
        );
        assert_eq!(
            n.get("distortion_model").unwrap().as_str(),
            Some("plumb_bob")
        );
        assert_eq!(n.get("name").unwrap().as_str(), Some("a # b"));
    }

    #[test]
    fn pyyaml_block_sequences_and_nested_dashes() {
        let t = "intrinsics:\n  cam0:\n    camera_matrix:\n    - 1.5\n    - 2.5\n    T:\n    - - 1\n      - 2\n    - - 3\n      - 4\nlist:\n  - {a: 1, b: [2, 3]}\n  - key: v\n    other: w\n";
        let n = parse("f", t).unwrap();
        let cam0 = n.get("intrinsics").unwrap().get("cam0").unwrap();
        assert_eq!(scalars(cam0.get("camera_matrix").unwrap()), ["1.5", "2.5"]);
        let rows = cam0.get("T").unwrap().as_seq().unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(scalars(&rows[1]), ["3", "4"]);
        let list = n.get("list").unwrap().as_seq().unwrap();
        assert_eq!(list[0].get("b").map(scalars).unwrap(), ["2", "3"]);
        assert_eq!(list[1].get("other").unwrap().as_str(), Some("w"));
    }

    #[test]
    fn documents_directives_and_tags() {
        let t = "%YAML:1.0\nK: !!opencv-matrix\n  rows: 1\n  data: [1.]\n---\nx: 2\n";
        let d = parse_documents("f", t).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(
            d[0].get("K").unwrap().get("rows").unwrap().as_f64(),
            Some(1.0)
        );
        assert_eq!(d[1].get("x").unwrap().as_f64(), Some(2.0));
    }

    #[test]
    fn syntax_errors_name_the_line() {
        let e = parse("cam.yaml", "a: 1\nb: [1, 2\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cam.yaml:2") && e.contains("unclosed"), "{e}");
        let e = parse("cam.yaml", "a: 1\n   b: 2\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cam.yaml:2"), "{e}");
        let e = parse("cam.yaml", "a: 1\na: 2\n").unwrap_err().to_string();
        assert!(e.contains("duplicate key `a`"), "{e}");
    }
}
