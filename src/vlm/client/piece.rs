//! What one decoded event adds to the reply, and the JSON readers every dialect's
//! interpreter shares (finish reasons, fields, the server's own error messages).

use serde_json::Value;

use super::errors::{MAX_REASON_CHARS, one_line};
use crate::vlm::{FinishReason, VlmError};

/// What one event adds to the reply.
#[derive(Debug, Default, PartialEq)]
pub(super) struct Piece {
    /// New text (never a repeat).
    pub(super) text: String,
    pub(super) finish: Option<FinishReason>,
    pub(super) model: Option<String>,
    /// The server said the stream is over (`[DONE]`, Ollama `done:true`).
    pub(super) done: bool,
}

pub(super) fn finish_reason(reason: &str) -> FinishReason {
    match reason {
        "stop" | "eos" | "end_turn" => FinishReason::Stop,
        "length" | "max_tokens" => FinishReason::Length,
        other => FinishReason::Other(other.to_string()),
    }
}

pub(super) fn parse_json(data: &str) -> Result<Value, VlmError> {
    serde_json::from_str(data).map_err(|e| VlmError::BadResponse {
        detail: format!("not JSON ({e}): {}", one_line(data, 80)),
    })
}

pub(super) fn str_field(v: &Value, key: &str) -> Option<String> {
    v.get(key)
        .and_then(Value::as_str)
        .filter(|s| !s.is_empty())
        .map(str::to_string)
}

/// The server's own error message in any of the known shapes: `{"error":{"message"}}`,
/// `{"error":"..."}`, `{"object":"error","message"}`, DashScope `{"code","message"}`,
/// FastAPI `{"detail"}`. `None` for a body that is not an error.
pub(super) fn server_message(v: &Value) -> Option<String> {
    match v.get("error") {
        Some(Value::String(s)) if !s.is_empty() => return Some(s.clone()),
        Some(e @ Value::Object(_)) => {
            let message = str_field(e, "message").unwrap_or_else(|| e.to_string());
            let kind = str_field(e, "type").or_else(|| str_field(e, "code"));
            return Some(with_kind(&message, kind));
        }
        _ => {}
    }
    if v.get("object").and_then(Value::as_str) == Some("error") {
        let message = str_field(v, "message").unwrap_or_else(|| "error".into());
        return Some(with_kind(&message, str_field(v, "type")));
    }
    if v.get("output").is_none() && v.get("choices").is_none() {
        if let Some(code) = str_field(v, "code") {
            return Some(match str_field(v, "message") {
                Some(message) => with_kind(&message, Some(code)),
                None => code,
            });
        }
        if let Some(message) = str_field(v, "message").or_else(|| str_field(v, "detail")) {
            return Some(message);
        }
    }
    None
}

/// `message (kind)`, the message shortened first so the kind survives.
fn with_kind(message: &str, kind: Option<String>) -> String {
    match kind {
        Some(kind) => format!("{} ({})", one_line(message, 110), one_line(&kind, 30)),
        None => message.to_string(),
    }
}

pub(super) fn stream_error(message: String) -> VlmError {
    VlmError::Stream {
        reason: one_line(&message, MAX_REASON_CHARS),
    }
}
