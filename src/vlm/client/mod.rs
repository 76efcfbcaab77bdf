//! The production HTTP client: one [`HttpBackend`] per configured endpoint, speaking
//! one of three dialects (OpenAI-compatible SSE, Ollama native NDJSON, DashScope native
//! cumulative SSE; shapes in `shared/vlm/formats.md`).
//!
//! Layout: this module holds the backend (settings checks, the request loop with its
//! timeouts, retries and cancellation, the glue that puts the image into a request);
//! [`openai`], [`ollama`] and [`dashscope`] build each dialect's request body and
//! interpret its events into a [`piece::Piece`] of reply; [`framing`] cuts the reply
//! bytes into events (SSE or NDJSON); [`reply`] accumulates the pieces; [`limits`]
//! holds the clock and the retry waits; [`errors`] turns failures into one-line
//! reasons. The pure parts are unit-tested in their files; the whole client is
//! exercised against a replay server in `tests/vlm_replay.rs`.

mod dashscope;
mod errors;
mod framing;
mod limits;
mod ollama;
mod openai;
mod piece;
mod reply;

use std::fmt;
use std::time::{Duration, Instant};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use bytes::Bytes;
use futures_util::StreamExt;
use reqwest::header::{self, HeaderMap, HeaderValue};
use serde_json::Value;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::{Backend, BoxFuture, ChatRequest, Completion, Dialect, Role, VlmError, VlmSettings};
use dashscope::dashscope_body;
use errors::{MAX_REASON_CHARS, REDACTED, error_chain, error_reason, one_line, scrub};
use framing::{Decoder, Event, Framing};
use limits::{Clock, backoff, body_error, jitter, parse_retry_after, read_all};
use ollama::ollama_body;
use openai::openai_body;
use reply::ReplyState;

/// Error bodies are read up to this size: enough for any JSON error, bounded for HTML.
const MAX_ERROR_BODY: usize = 64 * 1024;
/// A non-streamed JSON reply larger than this is refused rather than buffered.
const MAX_WHOLE_BODY: usize = 16 * 1024 * 1024;

/// An HTTP model backend. Holds the API key in memory only; its `Debug` output and every
/// error it returns are scrubbed of it.
///
/// Limits of one [`Backend::chat`] call: `timeout_s` is a deadline for the whole call,
/// retries and their waits included (a retry wait that would pass it is not taken);
/// `first_byte_timeout_s` bounds each wait for headers or for the next body bytes;
/// retry waits together stay within `retry_budget_s`.
pub struct HttpBackend {
    client: reqwest::Client,
    dialect: Dialect,
    /// The endpoint as configured (trailing slashes removed), for messages.
    endpoint: String,
    /// The full URL requests are posted to.
    url: String,
    api_key: Option<String>,
    api_key_env: Option<String>,
    /// vLLM strips Qwen2-VL box tokens unless told not to; hosted APIs may reject the field.
    send_skip_special_tokens: bool,
    timeout: Duration,
    first_byte_timeout: Duration,
    retries: u32,
    retry_budget: Duration,
}

impl fmt::Debug for HttpBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HttpBackend")
            .field("dialect", &self.dialect)
            .field("url", &self.url)
            .field("api_key", &self.api_key.as_ref().map(|_| REDACTED))
            .field("api_key_env", &self.api_key_env)
            .field("timeout", &self.timeout)
            .field("first_byte_timeout", &self.first_byte_timeout)
            .field("retries", &self.retries)
            .field("retry_budget", &self.retry_budget)
            .finish_non_exhaustive()
    }
}

impl HttpBackend {
    /// Checks the settings, reads the API key from the environment variable they name
    /// and builds the HTTP client. Fails with [`VlmError::Config`] on a missing or
    /// malformed endpoint, an unset key variable (named, never its value) or bad limits.
    pub fn new(settings: &VlmSettings) -> Result<HttpBackend, VlmError> {
        let raw = settings
            .endpoint
            .as_deref()
            .map(str::trim)
            .filter(|e| !e.is_empty())
            .ok_or_else(|| {
                VlmError::Config("no endpoint configured for the model server".into())
            })?;
        let endpoint = raw.trim_end_matches('/').to_string();
        let parsed = reqwest::Url::parse(&endpoint).map_err(|e| {
            VlmError::Config(format!("the endpoint {endpoint:?} is not a valid URL: {e}"))
        })?;
        if !matches!(parsed.scheme(), "http" | "https") {
            return Err(VlmError::Config(format!(
                "the endpoint {endpoint:?} must start with http:// or https://"
            )));
        }
        let host = parsed.host_str().unwrap_or("").to_ascii_lowercase();
        let send_skip_special_tokens = !(host.contains("dashscope") || host.contains("openai.com"));

        let api_key = match settings.api_key_env.as_deref() {
            None => None,
            Some(var) => match std::env::var(var) {
                Ok(key) if !key.trim().is_empty() => Some(key.trim().to_string()),
                _ => {
                    return Err(VlmError::Config(format!(
                        "the API key variable ${var} is not set (or empty); export it or drop api_key_env"
                    )));
                }
            },
        };

        let mut headers = HeaderMap::new();
        if let Some(key) = &api_key {
            let mut value = HeaderValue::from_str(&format!("Bearer {key}")).map_err(|_| {
                VlmError::Config(format!(
                    "the API key in ${} is not a valid HTTP header value",
                    settings.api_key_env.as_deref().unwrap_or("?")
                ))
            })?;
            value.set_sensitive(true);
            headers.insert(header::AUTHORIZATION, value);
        }
        if settings.dialect == Dialect::DashScope {
            headers.insert("X-DashScope-SSE", HeaderValue::from_static("enable"));
        }
        let client = reqwest::Client::builder()
            .user_agent(concat!("qwengrasp/", env!("CARGO_PKG_VERSION")))
            .default_headers(headers)
            .build()
            .map_err(|e| VlmError::Config(format!("cannot build the HTTP client: {e}")))?;

        Ok(HttpBackend {
            client,
            dialect: settings.dialect,
            url: request_url(settings.dialect, &endpoint),
            endpoint,
            api_key,
            api_key_env: settings.api_key_env.clone(),
            send_skip_special_tokens,
            timeout: positive_secs("timeout_s", settings.timeout_s)?,
            first_byte_timeout: positive_secs(
                "first_byte_timeout_s",
                settings.first_byte_timeout_s,
            )?,
            retries: settings.retries,
            retry_budget: non_negative_secs("retry_budget_s", settings.retry_budget_s)?,
        })
    }

    /// The URL requests go to (useful for logs; contains no secret).
    pub fn url(&self) -> &str {
        &self.url
    }

    fn body(&self, request: &ChatRequest) -> Value {
        match self.dialect {
            Dialect::OpenAi => openai_body(request, self.send_skip_special_tokens),
            Dialect::Ollama => ollama_body(request),
            Dialect::DashScope => dashscope_body(request),
        }
    }

    /// One chat call: attempts plus retry waits, all under one overall deadline.
    async fn run(
        &self,
        request: ChatRequest,
        deltas: UnboundedSender<String>,
        cancel: CancellationToken,
    ) -> Result<Completion, VlmError> {
        let body = Bytes::from(self.body(&request).to_string());
        let clock = Clock {
            deadline: Instant::now() + self.timeout,
            total: self.timeout,
            stall: self.first_byte_timeout,
        };
        let mut waited = Duration::ZERO;
        let mut attempt = 0u32;
        loop {
            if cancel.is_cancelled() {
                return Err(VlmError::Cancelled);
            }
            let failure = match self
                .attempt(body.clone(), &request.model, &deltas, &cancel, &clock)
                .await
            {
                Ok(done) => return Ok(done),
                Err(failure) => failure,
            };
            let retryable = matches!(
                failure.error,
                VlmError::Unreachable { .. }
                    | VlmError::Http {
                        status: 429 | 503,
                        ..
                    }
            );
            if !retryable || failure.delivered || attempt >= self.retries {
                return Err(failure.error);
            }
            let wait = failure
                .retry_after
                .unwrap_or_else(|| backoff(attempt) + jitter());
            // Give up now rather than sleep past the budget or the whole-request deadline.
            if waited + wait > self.retry_budget || Instant::now() + wait >= clock.deadline {
                return Err(failure.error);
            }
            tokio::select! {
                biased;
                _ = cancel.cancelled() => return Err(VlmError::Cancelled),
                _ = tokio::time::sleep(wait) => {}
            }
            waited += wait;
            attempt += 1;
        }
    }

    /// One HTTP exchange. The error says whether reply text already went out (then it
    /// must not be retried) and what `Retry-After` the server asked for.
    async fn attempt(
        &self,
        body: Bytes,
        model: &str,
        deltas: &UnboundedSender<String>,
        cancel: &CancellationToken,
        clock: &Clock,
    ) -> Result<Completion, Failure> {
        let send = self
            .client
            .post(&self.url)
            .header(header::CONTENT_TYPE, "application/json")
            .body(body)
            .send();
        let response = clock
            .guard(cancel, send)
            .await?
            .map_err(|e| self.send_error(&e))?;

        let status = response.status();
        if !status.is_success() {
            let retry_after = response
                .headers()
                .get(header::RETRY_AFTER)
                .and_then(|v| v.to_str().ok())
                .and_then(parse_retry_after);
            let content_type = content_type(&response);
            let mut stream = Box::pin(response.bytes_stream());
            // A body that cannot be read whole still has its status: use what arrived.
            let raw = read_all(&mut stream, cancel, clock, MAX_ERROR_BODY, true).await?;
            let reason = error_reason(
                status.as_u16(),
                status.canonical_reason(),
                &content_type,
                &raw,
                self.api_key_env.as_deref(),
            );
            return Err(Failure {
                error: VlmError::Http {
                    status: status.as_u16(),
                    reason,
                },
                retry_after,
                delivered: false,
            });
        }

        let framing = Framing::for_reply(self.dialect, &content_type(&response));
        let mut stream = Box::pin(response.bytes_stream());
        let mut reply = ReplyState::new(model);
        if framing == Framing::WholeJson {
            let raw = read_all(&mut stream, cancel, clock, MAX_WHOLE_BODY, false).await?;
            let text = String::from_utf8_lossy(&raw);
            reply.take(self.dialect, Event::data(text.trim()), deltas)?;
            return reply.finish().map_err(Failure::from);
        }

        let mut decoder = Decoder::new(framing);
        loop {
            let chunk = match clock
                .guard(cancel, stream.next())
                .await
                .map_err(|f| f.after(&reply))?
            {
                None => break,
                Some(Ok(chunk)) => chunk,
                Some(Err(e)) => {
                    return Err(Failure {
                        error: body_error(&e, clock),
                        retry_after: None,
                        delivered: reply.delivered(),
                    });
                }
            };
            for event in decoder.push(&chunk) {
                if reply.take(self.dialect, event, deltas)? {
                    return reply.finish().map_err(Failure::from);
                }
            }
        }
        for event in decoder.finish() {
            if reply.take(self.dialect, event, deltas)? {
                break;
            }
        }
        reply.finish().map_err(Failure::from)
    }

    fn send_error(&self, e: &reqwest::Error) -> Failure {
        let error = if e.is_timeout() {
            VlmError::Timeout(self.first_byte_timeout)
        } else {
            // Refused, reset, DNS, TLS: the server was not reached or hung up before
            // answering, which is what a retry can fix.
            VlmError::Unreachable {
                endpoint: self.endpoint.clone(),
                detail: one_line(&error_chain(e), MAX_REASON_CHARS),
            }
        };
        Failure::from(error)
    }

    /// Scrubs the API key out of every text an error carries.
    fn redact(&self, error: VlmError) -> VlmError {
        let Some(key) = self.api_key.as_deref() else {
            return error;
        };
        let s = |t: String| scrub(&t, key);
        match error {
            VlmError::Unreachable { endpoint, detail } => VlmError::Unreachable {
                endpoint: s(endpoint),
                detail: s(detail),
            },
            VlmError::Http { status, reason } => VlmError::Http {
                status,
                reason: s(reason),
            },
            VlmError::Stream { reason } => VlmError::Stream { reason: s(reason) },
            VlmError::BadResponse { detail } => VlmError::BadResponse { detail: s(detail) },
            VlmError::Config(text) => VlmError::Config(s(text)),
            VlmError::Image(text) => VlmError::Image(s(text)),
            other @ (VlmError::Timeout(_) | VlmError::Cancelled) => other,
        }
    }
}

impl Backend for HttpBackend {
    fn name(&self) -> &str {
        self.dialect.as_str()
    }

    fn chat<'a>(
        &'a self,
        request: ChatRequest,
        deltas: UnboundedSender<String>,
        cancel: CancellationToken,
    ) -> BoxFuture<'a, Result<Completion, VlmError>> {
        Box::pin(async move {
            self.run(request, deltas, cancel)
                .await
                .map_err(|e| self.redact(e))
        })
    }
}

// ---------------------------------------------------------------------------------------
// Settings helpers

fn request_url(dialect: Dialect, endpoint: &str) -> String {
    // Tolerate a full URL where a base was asked for.
    match dialect {
        Dialect::OpenAi if endpoint.ends_with("/chat/completions") => endpoint.to_string(),
        Dialect::OpenAi => format!("{endpoint}/chat/completions"),
        Dialect::Ollama if endpoint.ends_with("/api/chat") => endpoint.to_string(),
        Dialect::Ollama => format!("{endpoint}/api/chat"),
        Dialect::DashScope if endpoint.ends_with("/generation") => endpoint.to_string(),
        Dialect::DashScope if endpoint.ends_with("/api/v1") => {
            format!("{endpoint}/services/aigc/multimodal-generation/generation")
        }
        Dialect::DashScope => {
            format!("{endpoint}/api/v1/services/aigc/multimodal-generation/generation")
        }
    }
}

fn positive_secs(name: &str, secs: f64) -> Result<Duration, VlmError> {
    match Duration::try_from_secs_f64(secs) {
        Ok(d) if !d.is_zero() => Ok(d),
        _ => Err(VlmError::Config(format!(
            "{name} must be a positive number of seconds, not {secs}"
        ))),
    }
}

fn non_negative_secs(name: &str, secs: f64) -> Result<Duration, VlmError> {
    Duration::try_from_secs_f64(secs).map_err(|_| {
        VlmError::Config(format!(
            "{name} must be zero or a positive number of seconds, not {secs}"
        ))
    })
}

fn role_name(role: Role) -> &'static str {
    match role {
        Role::System => "system",
        Role::User => "user",
        Role::Assistant => "assistant",
    }
}

fn data_url(jpeg: &[u8]) -> String {
    format!("data:image/jpeg;base64,{}", BASE64.encode(jpeg))
}
/// A failed attempt, with what the retry loop needs to decide.
struct Failure {
    error: VlmError,
    retry_after: Option<Duration>,
    delivered: bool,
}

impl Failure {
    fn after(mut self, reply: &ReplyState) -> Failure {
        self.delivered = reply.delivered();
        self
    }
}

impl From<VlmError> for Failure {
    fn from(error: VlmError) -> Failure {
        Failure {
            error,
            retry_after: None,
            delivered: false,
        }
    }
}

fn content_type(response: &reqwest::Response) -> String {
    response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string()
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;
    use crate::vlm::ChatMessage;

    #[test]
    fn urls_per_dialect() {
        assert_eq!(
            request_url(Dialect::OpenAi, "http://h:8000/v1"),
            "http://h:8000/v1/chat/completions"
        );
        assert_eq!(
            request_url(Dialect::Ollama, "http://h:11434"),
            "http://h:11434/api/chat"
        );
        assert_eq!(
            request_url(Dialect::DashScope, "https://dashscope.aliyuncs.com"),
            "https://dashscope.aliyuncs.com/api/v1/services/aigc/multimodal-generation/generation"
        );
    }

    #[test]
    fn hosted_apis_get_no_skip_special_tokens_field() {
        for (endpoint, expect) in [
            (
                "https://dashscope-intl.aliyuncs.com/compatible-mode/v1",
                false,
            ),
            ("https://api.openai.com/v1", false),
            ("http://127.0.0.1:8000/v1", true),
        ] {
            let settings = VlmSettings {
                endpoint: Some(endpoint.into()),
                ..VlmSettings::default()
            };
            let backend = HttpBackend::new(&settings).unwrap();
            let request = ChatRequest {
                model: "m".into(),
                messages: vec![ChatMessage::user("hi", None)],
                max_tokens: 8,
            };
            let body = backend.body(&request);
            assert_eq!(
                body.get("skip_special_tokens").is_some(),
                expect,
                "{endpoint}"
            );
            assert_eq!(
                body["messages"][0],
                json!({"role": "user", "content": "hi"})
            );
        }
    }
}
