//! Talking to Qwen-VL: one instruction and the scene image in, a [`Verdict`] out.
//!
//! Data flow: [`conversation`] builds the messages (system prompt, few-shot turns,
//! earlier turns of this scene, the new instruction with the image as sent) ->
//! a [`Backend`] streams the reply text ([`client`] for the HTTP dialects,
//! [`offline`] when no endpoint is configured) -> [`parse`] reads whatever the model
//! wrote -> [`verdict`] maps boxes from the model's coordinate frame
//! ([`generation`]) back to pixels of the original scene image and decides the kind.

pub mod client;
pub mod conversation;
pub mod generation;
pub mod image;
pub mod offline;
pub mod parse;
pub mod prompts;
pub mod verdict;

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

pub use generation::Generation;
pub use verdict::{Verdict, VerdictBody, VerdictKind};

/// How a server wants to be spoken to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Dialect {
    /// OpenAI-compatible `POST {base}/chat/completions` with SSE streaming (vLLM, SGLang,
    /// llama.cpp, Ollama `/v1`, DashScope compatible mode). `base` includes `/v1`.
    #[value(name = "openai")]
    OpenAi,
    /// Ollama native `POST {root}/api/chat`, NDJSON streaming.
    Ollama,
    /// DashScope native multimodal generation, cumulative SSE frames.
    #[value(name = "dashscope")]
    DashScope,
}

impl Dialect {
    /// "openai", "ollama" or "dashscope": the backend's name in outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            Dialect::OpenAi => "openai",
            Dialect::Ollama => "ollama",
            Dialect::DashScope => "dashscope",
        }
    }
}

/// The image as sent to the model: already resized client-side (see [`image`]), so the
/// frame the model answers in is known.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SentImage {
    /// JPEG bytes.
    pub jpeg: Vec<u8>,
    /// Size of the image sent, pixels.
    pub width_px: u32,
    pub height_px: u32,
    /// Size of the original scene image, pixels.
    pub original_width_px: u32,
    pub original_height_px: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    System,
    User,
    Assistant,
}

/// One chat message; at most one image, on user messages.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatMessage {
    pub role: Role,
    pub text: String,
    pub image: Option<Arc<SentImage>>,
}

impl ChatMessage {
    pub fn system(text: impl Into<String>) -> Self {
        ChatMessage {
            role: Role::System,
            text: text.into(),
            image: None,
        }
    }
    pub fn user(text: impl Into<String>, image: Option<Arc<SentImage>>) -> Self {
        ChatMessage {
            role: Role::User,
            text: text.into(),
            image,
        }
    }
    pub fn assistant(text: impl Into<String>) -> Self {
        ChatMessage {
            role: Role::Assistant,
            text: text.into(),
            image: None,
        }
    }
}

/// What to send.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatRequest {
    pub model: String,
    pub messages: Vec<ChatMessage>,
    /// Upper bound on generated tokens.
    pub max_tokens: u32,
}

/// Why the model stopped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub enum FinishReason {
    Stop,
    /// Cut off by the token limit: the text may be truncated.
    Length,
    Other(String),
}

/// The whole reply after the stream ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Completion {
    pub text: String,
    pub finish: FinishReason,
    /// Model name the server reported (or the one requested).
    pub model: String,
}

/// A failed request, in one line that names the server's reason and what to do.
/// Never contains the API key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VlmError {
    #[error(
        "cannot reach the model server at {endpoint}: {detail}; is it running, and is the endpoint right?"
    )]
    Unreachable { endpoint: String, detail: String },
    #[error("the model server answered HTTP {status}: {reason}")]
    Http { status: u16, reason: String },
    #[error("the model server broke off the reply: {reason}")]
    Stream { reason: String },
    #[error("the model server sent something unreadable: {detail}")]
    BadResponse { detail: String },
    #[error("no reply from the model server within {0:?}")]
    Timeout(Duration),
    #[error("cancelled")]
    Cancelled,
    #[error("configuration: {0}")]
    Config(String),
    /// The scene's image could not be read or encoded for the model.
    #[error("{0}")]
    Image(String),
}

/// Settings of one model endpoint (config file and CLI flags fill these).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlmSettings {
    /// OpenAI dialect: base URL including `/v1`; Ollama: the server root; DashScope
    /// native: the API root (`https://dashscope.aliyuncs.com`). `None` = offline.
    pub endpoint: Option<String>,
    pub model: String,
    pub dialect: Dialect,
    /// Name of the environment variable holding the API key (never the key itself).
    pub api_key_env: Option<String>,
    /// Whole-request limit, seconds.
    pub timeout_s: f64,
    /// Limit for the first byte of the reply, seconds.
    pub first_byte_timeout_s: f64,
    /// Retries on 429/503 (honouring Retry-After) and connection failures.
    pub retries: u32,
    /// All retry waits together stay under this, seconds.
    pub retry_budget_s: f64,
    /// Overrides the generation guessed from the model name.
    pub generation: Option<Generation>,
    pub image: image::ImagePolicy,
    pub max_tokens: u32,
    /// How the model points at the target: a box, or the number of a mark drawn on
    /// the image (set-of-mark prompting over the objects found in the frame).
    pub grounding: GroundingMode,
}

impl VlmSettings {
    /// Whether a frame's objects are found and numbered for grounding: by the model
    /// with `grounding = "marks"`; by the offline grounder (no endpoint) on a frame
    /// without labels. A model pointing with boxes sees no numbers, so none are shown.
    pub fn marks_wanted(&self, labelled: bool) -> bool {
        self.grounding == GroundingMode::Marks || (self.endpoint.is_none() && !labelled)
    }
}

/// `[vlm] grounding`: how the model points at the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroundingMode {
    /// `bbox_2d` in the generation's coordinates.
    #[default]
    Box,
    /// The objects found in the frame are numbered on the image sent; the model names
    /// the number, and the verdict's box (and the plan's mask) is that mark's.
    Marks,
}

impl Default for VlmSettings {
    fn default() -> Self {
        VlmSettings {
            endpoint: None,
            model: "Qwen/Qwen2.5-VL-7B-Instruct".into(),
            dialect: Dialect::OpenAi,
            api_key_env: None,
            timeout_s: 60.0,
            first_byte_timeout_s: 30.0,
            retries: 3,
            retry_budget_s: 20.0,
            generation: None,
            image: image::ImagePolicy::default(),
            max_tokens: 512,
            grounding: GroundingMode::Box,
        }
    }
}

pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// A model backend. `chat` streams text pieces into `deltas` as they arrive (each
/// piece is new text, never a repeat: cumulative dialects are turned into increments)
/// and resolves to the whole reply. Cancelling `cancel` stops the request at once
/// (the connection is dropped) and resolves to [`VlmError::Cancelled`].
pub trait Backend: Send + Sync {
    /// "openai", "ollama", "dashscope" or "offline".
    fn name(&self) -> &str;
    fn chat<'a>(
        &'a self,
        request: ChatRequest,
        deltas: UnboundedSender<String>,
        cancel: CancellationToken,
    ) -> BoxFuture<'a, Result<Completion, VlmError>>;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Marks are found for whoever grounds with them, and only then: a model pointing
    /// with boxes would never see numbers the operator is shown.
    #[test]
    fn marks_are_wanted_by_the_offline_grounder_on_unlabelled_frames_and_by_marks_mode() {
        let offline = VlmSettings::default();
        assert!(offline.marks_wanted(false) && !offline.marks_wanted(true));
        let model = VlmSettings {
            endpoint: Some("http://127.0.0.1:8000/v1".into()),
            ..VlmSettings::default()
        };
        assert!(!model.marks_wanted(false) && !model.marks_wanted(true));
        let marks = VlmSettings {
            grounding: GroundingMode::Marks,
            ..model
        };
        assert!(marks.marks_wanted(false) && marks.marks_wanted(true));
    }
}
