//! The reply as it builds up over one attempt: each event interpreted by its dialect,
//! new text forwarded at once.

use tokio::sync::mpsc::UnboundedSender;

use super::Failure;
use super::dashscope::dashscope_event;
use super::framing::Event;
use super::ollama::ollama_event;
use super::openai::openai_event;
use super::piece::{parse_json, server_message, stream_error};
use crate::vlm::{Completion, Dialect, FinishReason, VlmError};

/// The reply as it builds up over one attempt.
pub(super) struct ReplyState {
    text: String,
    finish: Option<FinishReason>,
    model: String,
    done: bool,
}

impl ReplyState {
    pub(super) fn new(requested_model: &str) -> ReplyState {
        ReplyState {
            text: String::new(),
            finish: None,
            model: requested_model.to_string(),
            done: false,
        }
    }

    pub(super) fn delivered(&self) -> bool {
        !self.text.is_empty()
    }

    /// Applies one event, forwarding new text at once. True when the server said the
    /// stream is over.
    pub(super) fn take(
        &mut self,
        dialect: Dialect,
        event: Event,
        deltas: &UnboundedSender<String>,
    ) -> Result<bool, Failure> {
        let piece = if event.name.as_deref() == Some("error") {
            let message = parse_json(&event.data)
                .ok()
                .and_then(|v| server_message(&v))
                .unwrap_or_else(|| event.data.clone());
            Err(stream_error(message))
        } else {
            match dialect {
                Dialect::OpenAi => openai_event(&event.data),
                Dialect::Ollama => ollama_event(&event.data),
                Dialect::DashScope => dashscope_event(&event.data, &self.text),
            }
        }
        .map_err(|error| Failure {
            error,
            retry_after: None,
            delivered: self.delivered(),
        })?;
        if !piece.text.is_empty() {
            self.text.push_str(&piece.text);
            // The caller may have stopped listening; the reply still completes.
            let _ = deltas.send(piece.text);
        }
        if let Some(model) = piece.model {
            self.model = model;
        }
        if piece.finish.is_some() {
            self.finish = piece.finish;
        }
        self.done |= piece.done;
        Ok(self.done)
    }

    pub(super) fn finish(self) -> Result<Completion, VlmError> {
        let finish = match (self.finish, self.done) {
            (Some(finish), _) => finish,
            (None, true) => FinishReason::Stop,
            (None, false) => {
                return Err(VlmError::Stream {
                    reason: "the stream ended before the reply was complete".into(),
                });
            }
        };
        Ok(Completion {
            text: self.text,
            finish,
            model: self.model,
        })
    }
}
