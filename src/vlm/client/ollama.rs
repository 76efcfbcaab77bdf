//! The Ollama native dialect (`/api/chat`): the request body and the interpreter of
//! one NDJSON line.

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde_json::{Value, json};

use super::piece::{Piece, finish_reason, parse_json, server_message, str_field, stream_error};
use super::role_name;
use crate::vlm::{ChatRequest, FinishReason, VlmError};

/// Ollama native chat: images ride beside the text as bare base64.
pub(crate) fn ollama_body(request: &ChatRequest) -> Value {
    let messages: Vec<Value> = request
        .messages
        .iter()
        .map(|m| {
            let mut message = json!({"role": role_name(m.role), "content": m.text});
            if let Some(image) = &m.image {
                message["images"] = json!([BASE64.encode(&image.jpeg)]);
            }
            message
        })
        .collect();
    json!({
        "model": request.model,
        "messages": messages,
        "stream": true,
        "options": {"temperature": 0, "num_predict": request.max_tokens},
    })
}

/// One Ollama NDJSON line (or a whole non-streamed reply).
pub(super) fn ollama_event(data: &str) -> Result<Piece, VlmError> {
    let v = parse_json(data)?;
    if let Some(message) = server_message(&v) {
        return Err(stream_error(message));
    }
    let done = v.get("done").and_then(Value::as_bool).unwrap_or(false);
    Ok(Piece {
        text: v
            .pointer("/message/content")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string(),
        finish: done.then(|| {
            v.get("done_reason")
                .and_then(Value::as_str)
                .map_or(FinishReason::Stop, finish_reason)
        }),
        model: str_field(&v, "model"),
        done,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ollama_lines() {
        let p = ollama_event(r#"{"model":"qwen2.5vl:7b","message":{"role":"assistant","content":"The"},"done":false}"#).unwrap();
        assert_eq!((p.text.as_str(), p.done), ("The", false));
        let p = ollama_event(r#"{"done":true,"done_reason":"length"}"#).unwrap();
        assert_eq!((p.done, p.finish), (true, Some(FinishReason::Length)));
        assert!(ollama_event(r#"{"error":"out of memory"}"#).is_err());
    }
}
