//! The DashScope native dialect (multimodal generation): the request body and the
//! interpreter of one cumulative SSE frame, turned into an increment.

use serde_json::{Value, json};

use super::errors::one_line;
use super::piece::{Piece, finish_reason, parse_json, server_message, stream_error};
use super::{data_url, role_name};
use crate::vlm::{ChatRequest, VlmError};

/// DashScope native multimodal generation: every content is a list of `{image}` /
/// `{text}` items.
pub(crate) fn dashscope_body(request: &ChatRequest) -> Value {
    let messages: Vec<Value> = request
        .messages
        .iter()
        .map(|m| {
            let mut content = Vec::new();
            if let Some(image) = &m.image {
                content.push(json!({"image": data_url(&image.jpeg)}));
            }
            content.push(json!({"text": m.text}));
            json!({"role": role_name(m.role), "content": content})
        })
        .collect();
    json!({
        "model": request.model,
        "input": {"messages": messages},
        "parameters": {
            "temperature": 0,
            "max_tokens": request.max_tokens,
            "result_format": "message",
        },
    })
}

/// One DashScope frame. Frames repeat the whole text so far; only the new suffix is
/// returned. A frame that does not extend `so_far` (incremental output) is taken as
/// an increment.
pub(super) fn dashscope_event(data: &str, so_far: &str) -> Result<Piece, VlmError> {
    let v = parse_json(data)?;
    let Some(output) = v.get("output") else {
        let message = server_message(&v).unwrap_or_else(|| one_line(data, 120));
        return Err(stream_error(message));
    };
    let (text, finish) = match output.pointer("/choices/0") {
        Some(choice) => {
            let text = match choice.pointer("/message/content") {
                Some(Value::Array(items)) => items
                    .iter()
                    .filter_map(|i| i.get("text").and_then(Value::as_str))
                    .collect::<String>(),
                Some(Value::String(s)) => s.clone(),
                _ => String::new(),
            };
            (text, choice.get("finish_reason"))
        }
        // result_format "text": `output.text`, `output.finish_reason`.
        None => (
            output
                .get("text")
                .and_then(Value::as_str)
                .unwrap_or("")
                .to_string(),
            output.get("finish_reason"),
        ),
    };
    let new_text = match text.strip_prefix(so_far) {
        Some(suffix) => suffix.to_string(),
        None => text,
    };
    Ok(Piece {
        text: new_text,
        finish: finish
            .and_then(Value::as_str)
            .filter(|r| !r.is_empty() && *r != "null")
            .map(finish_reason),
        model: None,
        done: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vlm::FinishReason;

    #[test]
    fn dashscope_frames_become_increments() {
        let frame = |text: &str, finish: &str| {
            format!(
                r#"{{"output":{{"choices":[{{"message":{{"role":"assistant","content":[{{"text":"{text}"}}]}},"finish_reason":"{finish}"}}]}},"request_id":"r"}}"#
            )
        };
        let p = dashscope_event(&frame("Hel", "null"), "").unwrap();
        assert_eq!((p.text.as_str(), p.finish), ("Hel", None));
        let p = dashscope_event(&frame("Hello", "stop"), "Hel").unwrap();
        assert_eq!(
            (p.text.as_str(), p.finish),
            ("lo", Some(FinishReason::Stop))
        );
        let p = dashscope_event(&frame("!", "null"), "Hello").unwrap();
        assert_eq!(p.text, "!");
        let e = dashscope_event(
            r#"{"code":"InvalidApiKey","message":"Invalid API-key provided.","request_id":"x"}"#,
            "",
        )
        .unwrap_err();
        assert!(e.to_string().contains("Invalid API-key provided."));
    }
}
