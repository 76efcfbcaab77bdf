//! The OpenAI-compatible dialect (vLLM, SGLang, llama.cpp, Ollama `/v1`, DashScope
//! compatible mode): the request body and the interpreter of one SSE chunk.

use serde_json::{Value, json};

use super::piece::{Piece, finish_reason, parse_json, server_message, str_field, stream_error};
use super::{data_url, role_name};
use crate::vlm::{ChatMessage, ChatRequest, Role, VlmError};

/// OpenAI chat completions: plain string content except a user turn with an image,
/// which becomes a content array with the image first (Qwen's documented order).
pub(crate) fn openai_body(request: &ChatRequest, skip_special_tokens_field: bool) -> Value {
    let messages: Vec<Value> = request
        .messages
        .iter()
        .map(|m: &ChatMessage| {
            let content = match &m.image {
                Some(image) if m.role == Role::User => json!([
                    {"type": "image_url", "image_url": {"url": data_url(&image.jpeg)}},
                    {"type": "text", "text": m.text},
                ]),
                _ => json!(m.text),
            };
            json!({"role": role_name(m.role), "content": content})
        })
        .collect();
    let mut body = json!({
        "model": request.model,
        "messages": messages,
        "temperature": 0,
        "max_tokens": request.max_tokens,
        "stream": true,
        "stream_options": {"include_usage": true},
    });
    if skip_special_tokens_field {
        body["skip_special_tokens"] = json!(false);
    }
    body
}

/// One OpenAI chunk (or a whole non-streamed completion).
pub(super) fn openai_event(data: &str) -> Result<Piece, VlmError> {
    if data.trim() == "[DONE]" {
        return Ok(Piece {
            done: true,
            ..Piece::default()
        });
    }
    let v = parse_json(data)?;
    if let Some(message) = server_message(&v) {
        return Err(stream_error(message));
    }
    let mut piece = Piece {
        model: str_field(&v, "model"),
        ..Piece::default()
    };
    // A usage-only chunk has `"choices": []`.
    if let Some(choice) = v.get("choices").and_then(|c| c.get(0)) {
        let content = choice
            .pointer("/delta/content")
            .or_else(|| choice.pointer("/message/content"));
        piece.text = content.and_then(Value::as_str).unwrap_or("").to_string();
        piece.finish = choice
            .get("finish_reason")
            .and_then(Value::as_str)
            .map(finish_reason);
    }
    Ok(piece)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vlm::FinishReason;

    #[test]
    fn openai_chunks() {
        let p = openai_event(r#"{"model":"m","choices":[{"index":0,"delta":{"role":"assistant","content":null},"finish_reason":null}]}"#).unwrap();
        assert_eq!(p.text, "");
        assert_eq!(p.model.as_deref(), Some("m"));
        let p =
            openai_event(r#"{"choices":[{"delta":{"content":"hi"},"finish_reason":"length"}]}"#)
                .unwrap();
        assert_eq!(
            (p.text.as_str(), p.finish),
            ("hi", Some(FinishReason::Length))
        );
        let p = openai_event(r#"{"choices":[],"usage":{"prompt_tokens":3}}"#).unwrap();
        assert_eq!(p, Piece::default());
        assert!(openai_event("[DONE]").unwrap().done);
        let e = openai_event(r#"{"error":{"message":"boom","type":"InternalServerError"}}"#)
            .unwrap_err();
        assert!(matches!(e, VlmError::Stream { reason } if reason.contains("boom")));
    }
}
