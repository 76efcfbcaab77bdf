//! Reads whatever a Qwen-VL model wrote: the verdict contract JSON (fenced or not,
//! with prose around it, Python literals, drifted keys, truncated), the native JSON
//! grounding of Qwen2.5/3-VL, Qwen-VL's `<ref>/<box>` tags, Qwen2-VL's box tokens and
//! their special-token-stripped form, and bare numbers. It never fails: what it cannot
//! read becomes prose, and [`super::verdict::decide`] turns the result into a verdict.
//!
//! Numbers stay in the model's coordinates here; only the verdict stage knows the frame.

use std::sync::LazyLock;

use regex::Regex;
use serde_json::{Map, Value};

/// Which syntax a box was written in (it decides the coordinate frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxSyntax {
    /// Qwen-VL `<ref>..</ref><box>(x1,y1),(x2,y2)</box>`: [0, 1000), divide by 999.
    RefTag,
    /// Qwen2-VL `<|box_start|>(x1,y1),(x2,y2)<|box_end|>`: 0..1000.
    BoxTokens,
    /// The same with the special tokens stripped by the server: `label(x1,y1),(x2,y2)`.
    StrippedTokens,
    /// JSON `bbox_2d` (or a drifted key): the generation's JSON frame.
    Json,
    /// Four bare numbers `x1,y1,x2,y2 label`: the generation's JSON frame.
    Plain,
}

/// A box as the model wrote it, in its coordinates (not yet checked).
#[derive(Debug, Clone, PartialEq)]
pub struct RawBox {
    pub coords: [f64; 4],
    pub label: Option<String>,
    pub syntax: BoxSyntax,
}

/// A point (Qwen3-VL `point_2d`), model coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct RawPoint {
    pub xy: [f64; 2],
    pub label: Option<String>,
}

/// The verdict kind the model stated in the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatedKind {
    Grasp,
    Erroneous,
    Irrelevant,
    Clarify,
}

/// Everything read from one reply.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelReply {
    /// `kind` of the contract, when the model wrote one we recognise.
    pub kind: Option<StatedKind>,
    pub target: Option<String>,
    pub boxes: Vec<RawBox>,
    pub points: Vec<RawPoint>,
    /// The contract's `reply` text.
    pub reply: Option<String>,
    /// Text outside the structured parts (think blocks, fences and JSON removed).
    pub prose: String,
    /// The JSON was cut off and had to be closed to be read.
    pub truncated: bool,
    /// A box field was present but not four numbers (or not a list of such).
    pub malformed_box: Option<String>,
    /// Mark numbers named (`"mark": 3`, `"mark": [2, 5]`, "mark 3" in prose), for
    /// `[vlm] grounding = "marks"`; in the order written.
    pub marks: Vec<i64>,
    /// A mark field that is not a number (or a list of them).
    pub malformed_mark: Option<String>,
}

static THINK: LazyLock<Regex> =
    LazyLock::new(|| Regex::new(r"(?s)<think>.*?(</think>|\z)").unwrap());
static NUM: &str = r"\s*(-?\d+(?:\.\d+)?)\s*";
static REF_BOX: LazyLock<Regex> = LazyLock::new(|| {
    Regex::new(&format!(
        r"(?s)(?:<ref>(.*?)</ref>\s*)?<box>\s*\({NUM},{NUM}\)\s*,?\s*\({NUM},{NUM}\)\s*</box>"
    ))
    .unwrap()
});
static BOX_TOKENS: LazyLock<Regex> = LazyLock::new(|| {
    Regex::new(&format!(
        r"(?s)(?:<\|object_ref_start\|>(.*?)<\|object_ref_end\|>\s*)?<\|box_start\|>\s*\({NUM},{NUM}\)\s*,?\s*\({NUM},{NUM}\)\s*<\|box_end\|>"
    ))
    .unwrap()
});
static STRIPPED: LazyLock<Regex> = LazyLock::new(|| {
    Regex::new(&format!(
        r"([^()\n,;:]*?)\s*\({NUM},{NUM}\)\s*,?\s*\({NUM},{NUM}\)"
    ))
    .unwrap()
});
static PLAIN: LazyLock<Regex> = LazyLock::new(|| {
    Regex::new(&format!(
        r"(?m)^\s*{NUM},{NUM},{NUM},{NUM}(?:\s+([^\n]*?))?\s*$"
    ))
    .unwrap()
});
static FENCE: LazyLock<Regex> =
    LazyLock::new(|| Regex::new(r"(?m)^\s*(```+\s*[A-Za-z]*|json)\s*$").unwrap());

/// Reads one reply text.
pub fn parse_reply(text: &str) -> ModelReply {
    let mut out = ModelReply::default();
    let text = THINK.replace_all(text, " ").into_owned();

    // 1. Native tag formats (Qwen-VL, Qwen2-VL and its stripped form).
    let mut rest = text.clone();
    for (re, syntax) in [
        (&*REF_BOX, BoxSyntax::RefTag),
        (&*BOX_TOKENS, BoxSyntax::BoxTokens),
    ] {
        let found = tag_boxes(re, &rest, syntax);
        if !found.is_empty() {
            out.boxes.extend(found);
            rest = re.replace_all(&rest, " ").into_owned();
        }
    }
    if !out.boxes.is_empty() {
        out.prose = clean_prose(&rest);
        return out;
    }

    // 2. JSON anywhere in the text (fenced or not).
    if let Some((value, span, truncated)) = find_json(&text) {
        out.truncated = truncated;
        read_json(&value, &mut out);
        let mut prose = String::new();
        prose.push_str(&text[..span.0]);
        prose.push(' ');
        prose.push_str(&text[span.1..]);
        out.prose = clean_prose(&FENCE.replace_all(&prose, " "));
        if out.kind.is_some()
            || !out.boxes.is_empty()
            || !out.points.is_empty()
            || out.malformed_box.is_some()
            || out.target.is_some()
            || !out.marks.is_empty()
            || out.malformed_mark.is_some()
        {
            return out;
        }
        // JSON that is none of ours: treat the text as prose below.
        out = ModelReply::default();
    }

    // 3. Boxes whose special tokens the server stripped: `label(x1,y1),(x2,y2)`.
    let stripped = tag_boxes(&STRIPPED, &text, BoxSyntax::StrippedTokens);
    if !stripped.is_empty() {
        out.boxes = stripped;
        out.prose = clean_prose(&STRIPPED.replace_all(&text, " "));
        return out;
    }
    // 4. Four bare numbers and a label on a line.
    for c in PLAIN.captures_iter(&text) {
        let n = |i: usize| c.get(i).and_then(|m| m.as_str().parse::<f64>().ok());
        if let (Some(a), Some(b), Some(x), Some(y)) = (n(1), n(2), n(3), n(4)) {
            out.boxes.push(RawBox {
                coords: [a, b, x, y],
                label: c
                    .get(5)
                    .map(|m| m.as_str().trim().to_string())
                    .filter(|s| !s.is_empty()),
                syntax: BoxSyntax::Plain,
            });
        }
    }
    if !out.boxes.is_empty() {
        out.prose = clean_prose(&PLAIN.replace_all(&text, " "));
        return out;
    }
    out.prose = clean_prose(&text);
    out.marks = MARK_WORDS
        .captures_iter(&out.prose)
        .filter_map(|c| c[1].parse::<i64>().ok())
        .collect();
    out
}

fn tag_boxes(re: &Regex, text: &str, syntax: BoxSyntax) -> Vec<RawBox> {
    let mut out = Vec::new();
    for c in re.captures_iter(text) {
        let n = |i: usize| c.get(i).and_then(|m| m.as_str().parse::<f64>().ok());
        if let (Some(a), Some(b), Some(x), Some(y)) = (n(2), n(3), n(4), n(5)) {
            let label = c
                .get(1)
                .map(|m| {
                    m.as_str()
                        .trim()
                        .trim_end_matches([':', '：'])
                        .trim()
                        .to_string()
                })
                .filter(|s| !s.is_empty());
            out.push(RawBox {
                coords: [a, b, x, y],
                label,
                syntax,
            });
        }
    }
    out
}

/// Collapses whitespace, drops leftover fences and special tokens.
fn clean_prose(s: &str) -> String {
    let s = s.replace("```json", " ").replace("```", " ");
    let s = s
        .replace("<|im_end|>", " ")
        .replace("<|endoftext|>", " ")
        .replace("<|im_start|>", " ");
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The first JSON object or array in `text` that can be read, strictly, as Python
/// literals, or closed after a cut-off; with its byte span and whether it was cut off.
fn find_json(text: &str) -> Option<(Value, (usize, usize), bool)> {
    let starts: Vec<usize> = text
        .char_indices()
        .filter(|(_, c)| *c == '{' || *c == '[')
        .map(|(i, _)| i)
        .collect();
    let mut best_truncated: Option<(Value, (usize, usize))> = None;
    for &i in &starts {
        let tail = &text[i..];
        if let Some((v, len)) = parse_prefix(tail) {
            if useful(&v) {
                return Some((v, (i, i + len), false));
            }
            continue;
        }
        let py = python_to_json(tail);
        if let Some((v, _)) = parse_prefix(&py) {
            if useful(&v) {
                // The converted text is not the same length; the value ends where the
                // original's brackets balance.
                let end = i + balanced_len(tail).unwrap_or(tail.len());
                return Some((v, (i, end), false));
            }
            continue;
        }
        if best_truncated.is_none()
            && balanced_len(tail).is_none()
            && let Some(v) = close_truncated(&py)
            && useful(&v)
        {
            best_truncated = Some((v, (i, text.len())));
        }
    }
    best_truncated.map(|(v, span)| (v, span, true))
}

/// Whether a JSON value looks like a verdict or grounding (not, say, `[1]` in prose).
fn useful(v: &Value) -> bool {
    match v {
        Value::Object(m) => !m.is_empty(),
        Value::Array(a) => a.iter().any(|e| e.is_object()),
        _ => false,
    }
}

/// Parses one JSON value at the start of `s`; returns it and its byte length.
fn parse_prefix(s: &str) -> Option<(Value, usize)> {
    let mut it = serde_json::Deserializer::from_str(s).into_iter::<Value>();
    match it.next() {
        Some(Ok(v)) => Some((v, it.byte_offset())),
        _ => None,
    }
}

/// Byte length of the bracketed value at the start of `s`, if its brackets balance.
fn balanced_len(s: &str) -> Option<usize> {
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    let mut escaped = false;
    for (i, c) in s.char_indices() {
        if let Some(q) = quote {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == q {
                quote = None;
            }
            continue;
        }
        match c {
            '"' | '\'' => quote = Some(c),
            '{' | '[' => depth += 1,
            '}' | ']' => {
                depth -= 1;
                if depth == 0 {
                    return Some(i + 1);
                }
                if depth < 0 {
                    return None;
                }
            }
            _ => {}
        }
    }
    None
}

/// Python literal syntax (as `ast.literal_eval` reads) to JSON: single-quoted strings,
/// True / False / None. Double-quoted strings are kept as they are.
fn python_to_json(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let chars: Vec<char> = s.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c == '"' || c == '\'' {
            let q = c;
            out.push('"');
            i += 1;
            while i < chars.len() && chars[i] != q {
                match chars[i] {
                    '\\' if i + 1 < chars.len() => {
                        if chars[i + 1] == '\'' {
                            out.push('\'');
                        } else {
                            out.push('\\');
                            out.push(chars[i + 1]);
                        }
                        i += 2;
                        continue;
                    }
                    '"' => out.push_str("\\\""),
                    '\n' => out.push_str("\\n"),
                    ch => out.push(ch),
                }
                i += 1;
            }
            if i < chars.len() {
                out.push('"');
                i += 1;
            }
            continue;
        }
        if c.is_ascii_alphabetic() {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            let word: String = chars[start..i].iter().collect();
            out.push_str(match word.as_str() {
                "True" => "true",
                "False" => "false",
                "None" => "null",
                w => w,
            });
            continue;
        }
        out.push(c);
        i += 1;
    }
    out
}

/// Closes a cut-off JSON text (open string, dangling comma or colon, open brackets)
/// and reads it.
fn close_truncated(s: &str) -> Option<Value> {
    let mut stack: Vec<char> = Vec::new();
    let mut in_str = false;
    let mut escaped = false;
    for c in s.chars() {
        if in_str {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_str = false;
            }
            continue;
        }
        match c {
            '"' => in_str = true,
            '{' => stack.push('}'),
            '[' => stack.push(']'),
            '}' | ']' => {
                stack.pop();
            }
            _ => {}
        }
    }
    let mut t = s.trim_end().to_string();
    if in_str {
        t.push('"');
    }
    // Drop a trailing comma, colon or a key without a value.
    loop {
        let trimmed = t.trim_end();
        if let Some(x) = trimmed.strip_suffix(',') {
            t = x.to_string();
        } else if let Some(x) = trimmed.strip_suffix(':') {
            // `"key":` -> drop the key too.
            let x = x.trim_end();
            match x
                .strip_suffix('"')
                .and_then(|y| y.rfind('"').map(|k| y[..k].to_string()))
            {
                Some(before) => t = before,
                None => t = x.to_string(),
            }
        } else {
            break;
        }
    }
    while let Some(c) = stack.pop() {
        t.push(c);
    }
    serde_json::from_str(&t).ok()
}

const BOX_KEYS: [&str; 6] = ["bbox_2d", "bbox", "box", "bbox2d", "box_2d", "bounding_box"];
const REPLY_KEYS: [&str; 5] = ["reply", "answer", "response", "message", "text"];
const LABEL_KEYS: [&str; 5] = ["target", "label", "name", "object", "description"];

fn read_json(v: &Value, out: &mut ModelReply) {
    match v {
        Value::Array(items) => {
            for item in items {
                if let Value::Object(m) = item {
                    read_object(m, out, true);
                }
            }
        }
        Value::Object(m) => read_object(m, out, false),
        _ => {}
    }
}

fn read_object(m: &Map<String, Value>, out: &mut ModelReply, in_list: bool) {
    let get = |keys: &[&str]| keys.iter().find_map(|k| m.get(*k).filter(|v| !v.is_null()));
    let label = LABEL_KEYS
        .iter()
        .find_map(|k| m.get(*k).and_then(Value::as_str))
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty());
    if !in_list {
        if let Some(k) = m
            .get("kind")
            .or_else(|| m.get("verdict"))
            .and_then(Value::as_str)
        {
            out.kind = stated_kind(k);
        }
        if out.target.is_none() {
            out.target = label.clone();
        }
        if let Some(r) = REPLY_KEYS
            .iter()
            .find_map(|k| m.get(*k).and_then(Value::as_str))
        {
            out.reply = Some(r.trim().to_string());
        }
    } else if out.target.is_none() {
        out.target = label.clone();
    }
    if let Some(b) = get(&BOX_KEYS) {
        match boxes_of(b) {
            Some(list) => out.boxes.extend(list.into_iter().map(|coords| RawBox {
                coords,
                label: label.clone(),
                syntax: BoxSyntax::Json,
            })),
            None => {
                out.malformed_box = Some(format!("box field is not four numbers: {}", short(b)))
            }
        }
    }
    if let Some(v) = get(&MARK_KEYS) {
        match marks_of(v) {
            Some(list) => out.marks.extend(list),
            None => out.malformed_mark = Some(format!("mark field is not a number: {}", short(v))),
        }
    }
    if let Some(p) = get(&["point_2d", "point"])
        && let Some(xy) = numbers(p).filter(|n| n.len() == 2)
    {
        out.points.push(RawPoint {
            xy: [xy[0], xy[1]],
            label,
        });
    }
}

const MARK_KEYS: [&str; 5] = ["mark", "marks", "mark_id", "mark_number", "mark_2d"];

/// A mark number or a list of them: 3, "3", "#3", "mark 3", [2, 5]. `None` when any is
/// not a whole number.
fn marks_of(v: &Value) -> Option<Vec<i64>> {
    let one = |x: &Value| -> Option<i64> {
        match x {
            Value::Number(n) => n.as_i64().or_else(|| {
                n.as_f64()
                    .filter(|f| f.fract() == 0.0 && f.is_finite())
                    .map(|f| f as i64)
            }),
            Value::String(s) => s
                .trim()
                .trim_start_matches(|c: char| !c.is_ascii_digit() && c != '-')
                .parse::<i64>()
                .ok(),
            _ => None,
        }
    };
    match v {
        Value::Array(a) => a.iter().map(one).collect::<Option<Vec<i64>>>(),
        x => one(x).map(|n| vec![n]),
    }
}

/// "mark 3", "Mark #3", "marker no. 3" in prose (a model that answered in words).
static MARK_WORDS: LazyLock<Regex> =
    LazyLock::new(|| Regex::new(r"(?i)\bmark(?:er)?\s*(?:no\.?|number|#)?\s*(\d+)\b").unwrap());

fn stated_kind(k: &str) -> Option<StatedKind> {
    match k.trim().to_ascii_lowercase().as_str() {
        "grasp" | "grab" | "pick" => Some(StatedKind::Grasp),
        "erroneous" | "error" | "absent" | "not_found" | "missing" => Some(StatedKind::Erroneous),
        "irrelevant" | "chat" | "answer" => Some(StatedKind::Irrelevant),
        "clarify" | "ambiguous" => Some(StatedKind::Clarify),
        _ => None,
    }
}

/// One box `[x1,y1,x2,y2]`, or a list of them. Numbers may be strings.
fn boxes_of(v: &Value) -> Option<Vec<[f64; 4]>> {
    if let Some(n) = numbers(v) {
        return (n.len() == 4).then(|| vec![[n[0], n[1], n[2], n[3]]]);
    }
    let list = v.as_array()?;
    let mut out = Vec::new();
    for item in list {
        let n = numbers(item)?;
        if n.len() != 4 {
            return None;
        }
        out.push([n[0], n[1], n[2], n[3]]);
    }
    (!out.is_empty()).then_some(out)
}

/// A flat list of finite numbers (or numeric strings).
fn numbers(v: &Value) -> Option<Vec<f64>> {
    let a = v.as_array()?;
    a.iter()
        .map(|x| match x {
            Value::Number(n) => n.as_f64(),
            Value::String(s) => s.trim().parse::<f64>().ok(),
            _ => None,
        })
        .map(|x| x.filter(|f| f.is_finite()))
        .collect()
}

fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(60).collect::<String>())
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_literals_become_json() {
        let v: Value = serde_json::from_str(&python_to_json(
            "{'a': 'it\\'s', 'b': True, 'c': None, \"d\": \"x'y\"}",
        ))
        .unwrap();
        assert_eq!(v["a"], "it's");
        assert_eq!(v["b"], true);
        assert!(v["c"].is_null());
        assert_eq!(v["d"], "x'y");
    }

    #[test]
    fn truncated_json_is_closed() {
        let v = close_truncated(r#"{"kind":"grasp","target":"sponge","bbox_2d":[233,41"#).unwrap();
        assert_eq!(v["bbox_2d"], serde_json::json!([233, 41]));
        let v = close_truncated(r#"{"kind":"grasp","target":"spo"#).unwrap();
        assert_eq!(v["target"], "spo");
        let v = close_truncated(r#"{"kind":"grasp","reply":"#).unwrap();
        assert_eq!(v["kind"], "grasp");
    }
}
