//! Framing: reply bytes -> lines -> events. A line splitter with a server-sent-events
//! and a newline-delimited-JSON decoder on top; which one a reply gets is read from its
//! content type.

use crate::vlm::Dialect;

/// How the reply body is cut into events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Framing {
    Sse,
    Ndjson,
    /// The server ignored `stream` and sent one JSON document.
    WholeJson,
}

impl Framing {
    pub(super) fn for_reply(dialect: Dialect, content_type: &str) -> Framing {
        let ct = content_type.to_ascii_lowercase();
        if ct.contains("event-stream") {
            Framing::Sse
        } else if ct.contains("ndjson") || ct.contains("jsonl") {
            Framing::Ndjson
        } else if ct.contains("json") {
            Framing::WholeJson
        } else if dialect == Dialect::Ollama {
            Framing::Ndjson
        } else {
            Framing::Sse
        }
    }
}

/// One decoded event: an SSE event (its `event:` name, if any, and joined `data:`
/// lines) or one NDJSON line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Event {
    pub(super) name: Option<String>,
    pub(super) data: String,
}

impl Event {
    pub(super) fn data(data: &str) -> Event {
        Event {
            name: None,
            data: data.to_string(),
        }
    }
}

/// Cuts bytes into lines at `\n`, dropping a trailing `\r`. Works on bytes so a UTF-8
/// character split across network chunks is joined before it is decoded.
#[derive(Debug, Default)]
struct LineSplitter {
    pending: Vec<u8>,
}

impl LineSplitter {
    fn push(&mut self, chunk: &[u8]) -> Vec<String> {
        let mut lines = Vec::new();
        for &b in chunk {
            if b == b'\n' {
                lines.push(Self::decode(&std::mem::take(&mut self.pending)));
            } else {
                self.pending.push(b);
            }
        }
        lines
    }

    /// The last line if the body did not end with a newline.
    fn finish(&mut self) -> Option<String> {
        (!self.pending.is_empty()).then(|| Self::decode(&std::mem::take(&mut self.pending)))
    }

    fn decode(line: &[u8]) -> String {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        String::from_utf8_lossy(line).into_owned()
    }
}

/// Server-sent events: `data:` lines (space after the colon optional) joined until a
/// blank line; `:` comments and `id:`/`retry:` fields ignored; `event:` kept because
/// DashScope names its error frames.
#[derive(Debug, Default)]
pub(super) struct SseDecoder {
    lines: LineSplitter,
    name: Option<String>,
    data: Vec<String>,
}

impl SseDecoder {
    fn push(&mut self, chunk: &[u8]) -> Vec<Event> {
        let lines = self.lines.push(chunk);
        lines.into_iter().filter_map(|l| self.line(&l)).collect()
    }

    fn finish(&mut self) -> Vec<Event> {
        let mut events: Vec<Event> = self
            .lines
            .finish()
            .and_then(|l| self.line(&l))
            .into_iter()
            .collect();
        events.extend(self.dispatch());
        events
    }

    fn line(&mut self, line: &str) -> Option<Event> {
        if line.is_empty() {
            return self.dispatch();
        }
        if line.starts_with(':') {
            return None;
        }
        let (field, value) = match line.split_once(':') {
            Some((f, v)) => (f, v.strip_prefix(' ').unwrap_or(v)),
            None => (line, ""),
        };
        match field {
            "data" => self.data.push(value.to_string()),
            "event" => self.name = Some(value.to_string()),
            _ => {}
        }
        None
    }

    fn dispatch(&mut self) -> Option<Event> {
        let name = self.name.take();
        if self.data.is_empty() {
            return None;
        }
        let data = std::mem::take(&mut self.data).join("\n");
        Some(Event { name, data })
    }
}

/// Newline-delimited JSON: one event per non-blank line.
#[derive(Debug, Default)]
pub(super) struct NdjsonDecoder {
    lines: LineSplitter,
}

impl NdjsonDecoder {
    fn push(&mut self, chunk: &[u8]) -> Vec<Event> {
        Self::events(self.lines.push(chunk))
    }

    fn finish(&mut self) -> Vec<Event> {
        Self::events(self.lines.finish())
    }

    fn events(lines: impl IntoIterator<Item = String>) -> Vec<Event> {
        lines
            .into_iter()
            .filter(|l| !l.trim().is_empty())
            .map(|l| Event::data(l.trim()))
            .collect()
    }
}

pub(super) enum Decoder {
    Sse(SseDecoder),
    Ndjson(NdjsonDecoder),
}

impl Decoder {
    pub(super) fn new(framing: Framing) -> Decoder {
        match framing {
            Framing::Ndjson => Decoder::Ndjson(NdjsonDecoder::default()),
            Framing::Sse | Framing::WholeJson => Decoder::Sse(SseDecoder::default()),
        }
    }
    pub(super) fn push(&mut self, chunk: &[u8]) -> Vec<Event> {
        match self {
            Decoder::Sse(d) => d.push(chunk),
            Decoder::Ndjson(d) => d.push(chunk),
        }
    }
    pub(super) fn finish(&mut self) -> Vec<Event> {
        match self {
            Decoder::Sse(d) => d.finish(),
            Decoder::Ndjson(d) => d.finish(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sse(chunks: &[&str]) -> Vec<Event> {
        let mut d = SseDecoder::default();
        let mut out: Vec<Event> = chunks.iter().flat_map(|c| d.push(c.as_bytes())).collect();
        out.extend(d.finish());
        out
    }

    #[test]
    fn sse_handles_crlf_comments_and_missing_space() {
        let events = sse(&[
            ": keep-alive\r\n\r\ndata: {\"a\":1}\r\n\r\nda",
            "ta:{\"b\":2}\n\nid:1\nevent:result\n:HTTP_STATUS/200\ndata:x\n\n",
            "data: [DONE]",
        ]);
        let data: Vec<&str> = events.iter().map(|e| e.data.as_str()).collect();
        assert_eq!(data, ["{\"a\":1}", "{\"b\":2}", "x", "[DONE]"]);
        assert_eq!(events[2].name.as_deref(), Some("result"));
        assert_eq!(events[0].name, None);
    }

    #[test]
    fn sse_joins_multiline_data_and_utf8_split_across_chunks() {
        let bytes = "data: 击掌\ndata: b\n\n".as_bytes();
        let mut d = SseDecoder::default();
        let mut events = d.push(&bytes[..8]);
        events.extend(d.push(&bytes[8..]));
        assert_eq!(events, vec![Event::data("击掌\nb")]);
    }

    #[test]
    fn ndjson_splits_lines_and_keeps_the_unterminated_last() {
        let mut d = NdjsonDecoder::default();
        let mut events = d.push(b"{\"a\":1}\r\n\n{\"b\"");
        events.extend(d.push(b":2}"));
        events.extend(d.finish());
        assert_eq!(
            events,
            vec![Event::data("{\"a\":1}"), Event::data("{\"b\":2}")]
        );
    }
}
