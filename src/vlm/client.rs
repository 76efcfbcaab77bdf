//! The production HTTP client: one [`HttpBackend`] per configured endpoint, speaking
//! one of three dialects (OpenAI-compatible SSE, Ollama native NDJSON, DashScope native
//! cumulative SSE; shapes in `shared/vlm/formats.md`).
//!
//! Layout: request body builders per dialect, a line splitter with an SSE and an NDJSON
//! decoder on top, one interpreter per dialect that turns a decoded event into a
//! [`Piece`] of reply, an error-body reader, and the request loop (timeouts, retries,
//! cancellation) that ties them together. The pure parts are unit-tested below; the
//! whole client is exercised against a replay server in `tests/vlm_replay.rs`.

use std::fmt;
use std::pin::Pin;
use std::time::{Duration, Instant};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use bytes::Bytes;
use futures_util::{Stream, StreamExt};
use reqwest::header::{self, HeaderMap, HeaderValue};
use serde_json::{Value, json};
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::{
    Backend, BoxFuture, ChatMessage, ChatRequest, Completion, Dialect, FinishReason, Role,
    VlmError, VlmSettings,
};

/// Longest server-provided text kept in an error reason, characters.
const MAX_REASON_CHARS: usize = 200;
/// Error bodies are read up to this size: enough for any JSON error, bounded for HTML.
const MAX_ERROR_BODY: usize = 64 * 1024;
/// A non-streamed JSON reply larger than this is refused rather than buffered.
const MAX_WHOLE_BODY: usize = 16 * 1024 * 1024;
/// First retry wait without `Retry-After`; doubled on each further retry.
const BACKOFF_START: Duration = Duration::from_millis(500);
/// Stands in for the API key wherever a server echoes it back.
const REDACTED: &str = "[redacted]";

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
            other @ (VlmError::Timeout(_) | VlmError::Cancelled) => other,
        }
    }
}

impl Backend for HttpBackend {
    fn name(&self) -> &str {
        match self.dialect {
            Dialect::OpenAi => "openai",
            Dialect::Ollama => "ollama",
            Dialect::DashScope => "dashscope",
        }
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

// ---------------------------------------------------------------------------------------
// Request bodies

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

// ---------------------------------------------------------------------------------------
// Framing: bytes -> lines -> events

/// How the reply body is cut into events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Framing {
    Sse,
    Ndjson,
    /// The server ignored `stream` and sent one JSON document.
    WholeJson,
}

impl Framing {
    fn for_reply(dialect: Dialect, content_type: &str) -> Framing {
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
struct Event {
    name: Option<String>,
    data: String,
}

impl Event {
    fn data(data: &str) -> Event {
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
struct SseDecoder {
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
struct NdjsonDecoder {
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

enum Decoder {
    Sse(SseDecoder),
    Ndjson(NdjsonDecoder),
}

impl Decoder {
    fn new(framing: Framing) -> Decoder {
        match framing {
            Framing::Ndjson => Decoder::Ndjson(NdjsonDecoder::default()),
            Framing::Sse | Framing::WholeJson => Decoder::Sse(SseDecoder::default()),
        }
    }
    fn push(&mut self, chunk: &[u8]) -> Vec<Event> {
        match self {
            Decoder::Sse(d) => d.push(chunk),
            Decoder::Ndjson(d) => d.push(chunk),
        }
    }
    fn finish(&mut self) -> Vec<Event> {
        match self {
            Decoder::Sse(d) => d.finish(),
            Decoder::Ndjson(d) => d.finish(),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Interpreting events per dialect

/// What one event adds to the reply.
#[derive(Debug, Default, PartialEq)]
struct Piece {
    /// New text (never a repeat).
    text: String,
    finish: Option<FinishReason>,
    model: Option<String>,
    /// The server said the stream is over (`[DONE]`, Ollama `done:true`).
    done: bool,
}

fn finish_reason(reason: &str) -> FinishReason {
    match reason {
        "stop" | "eos" | "end_turn" => FinishReason::Stop,
        "length" | "max_tokens" => FinishReason::Length,
        other => FinishReason::Other(other.to_string()),
    }
}

fn parse_json(data: &str) -> Result<Value, VlmError> {
    serde_json::from_str(data).map_err(|e| VlmError::BadResponse {
        detail: format!("not JSON ({e}): {}", one_line(data, 80)),
    })
}

fn str_field(v: &Value, key: &str) -> Option<String> {
    v.get(key)
        .and_then(Value::as_str)
        .filter(|s| !s.is_empty())
        .map(str::to_string)
}

/// The server's own error message in any of the known shapes: `{"error":{"message"}}`,
/// `{"error":"..."}`, `{"object":"error","message"}`, DashScope `{"code","message"}`,
/// FastAPI `{"detail"}`. `None` for a body that is not an error.
fn server_message(v: &Value) -> Option<String> {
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

fn stream_error(message: String) -> VlmError {
    VlmError::Stream {
        reason: one_line(&message, MAX_REASON_CHARS),
    }
}

/// One OpenAI chunk (or a whole non-streamed completion).
fn openai_event(data: &str) -> Result<Piece, VlmError> {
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

/// One Ollama NDJSON line (or a whole non-streamed reply).
fn ollama_event(data: &str) -> Result<Piece, VlmError> {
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

/// One DashScope frame. Frames repeat the whole text so far; only the new suffix is
/// returned. A frame that does not extend `so_far` (incremental output) is taken as
/// an increment.
fn dashscope_event(data: &str, so_far: &str) -> Result<Piece, VlmError> {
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

/// The reply as it builds up over one attempt.
struct ReplyState {
    text: String,
    finish: Option<FinishReason>,
    model: String,
    done: bool,
}

impl ReplyState {
    fn new(requested_model: &str) -> ReplyState {
        ReplyState {
            text: String::new(),
            finish: None,
            model: requested_model.to_string(),
            done: false,
        }
    }

    fn delivered(&self) -> bool {
        !self.text.is_empty()
    }

    /// Applies one event, forwarding new text at once. True when the server said the
    /// stream is over.
    fn take(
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

    fn finish(self) -> Result<Completion, VlmError> {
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

// ---------------------------------------------------------------------------------------
// Errors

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

/// Whole-request deadline plus the stall limit, applied to every await of an attempt.
struct Clock {
    deadline: Instant,
    total: Duration,
    stall: Duration,
}

impl Clock {
    /// Awaits `fut` unless `cancel` fires or the nearer of the stall limit and the
    /// deadline passes first. Dropping `fut` on the way out drops the connection.
    async fn guard<F: std::future::Future>(
        &self,
        cancel: &CancellationToken,
        fut: F,
    ) -> Result<F::Output, Failure> {
        let left = self.deadline.saturating_duration_since(Instant::now());
        let (limit, error) = if left < self.stall {
            (left, VlmError::Timeout(self.total))
        } else {
            (self.stall, VlmError::Timeout(self.stall))
        };
        tokio::select! {
            biased;
            _ = cancel.cancelled() => Err(Failure::from(VlmError::Cancelled)),
            out = fut => Ok(out),
            _ = tokio::time::sleep(limit) => Err(Failure::from(error)),
        }
    }
}

/// Reads a whole (bounded) body under the clock. With `lenient`, a body that breaks off
/// or grows too large yields what arrived (an error body is only a hint).
async fn read_all<S>(
    stream: &mut Pin<Box<S>>,
    cancel: &CancellationToken,
    clock: &Clock,
    max: usize,
    lenient: bool,
) -> Result<Vec<u8>, Failure>
where
    S: Stream<Item = reqwest::Result<Bytes>> + ?Sized,
{
    let mut raw = Vec::new();
    loop {
        match clock.guard(cancel, stream.next()).await {
            Err(f) if lenient && !matches!(f.error, VlmError::Cancelled) => return Ok(raw),
            Err(f) => return Err(f),
            Ok(None) => return Ok(raw),
            Ok(Some(Ok(chunk))) => {
                raw.extend_from_slice(&chunk);
                if raw.len() > max {
                    if lenient {
                        raw.truncate(max);
                        return Ok(raw);
                    }
                    return Err(Failure::from(VlmError::BadResponse {
                        detail: format!("the reply is larger than {} MiB", max >> 20),
                    }));
                }
            }
            Ok(Some(Err(_))) if lenient => return Ok(raw),
            Ok(Some(Err(e))) => return Err(Failure::from(body_error(&e, clock))),
        }
    }
}

fn body_error(e: &reqwest::Error, clock: &Clock) -> VlmError {
    if e.is_timeout() {
        VlmError::Timeout(clock.stall)
    } else {
        stream_error(format!("the connection broke: {}", error_chain(e)))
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

/// `Retry-After` as delta-seconds; an HTTP-date is treated as unknown.
fn parse_retry_after(value: &str) -> Option<Duration> {
    value.trim().parse::<u64>().ok().map(Duration::from_secs)
}

/// 0.5 s, 1 s, 2 s, ... for retries 0, 1, 2, ...
fn backoff(attempt: u32) -> Duration {
    BACKOFF_START.saturating_mul(1u32 << attempt.min(16))
}

/// Up to 50 ms, so clients that failed together do not retry together.
fn jitter() -> Duration {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    Duration::from_millis(u64::from(nanos % 50))
}

/// The causes of a reqwest error, innermost last, without the URL-bearing top line
/// when there is anything more specific.
fn error_chain(e: &reqwest::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut source = std::error::Error::source(e);
    while let Some(cause) = source {
        let text = cause.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
        source = cause.source();
    }
    if parts.is_empty() {
        e.to_string()
    } else {
        parts.join(": ")
    }
}

/// One line naming the server's message plus what to do about it.
pub(crate) fn error_reason(
    status: u16,
    canonical: Option<&str>,
    content_type: &str,
    body: &[u8],
    api_key_env: Option<&str>,
) -> String {
    let text = String::from_utf8_lossy(body);
    let text = text.trim();
    let message = serde_json::from_str::<Value>(text)
        .ok()
        .and_then(|v| server_message(&v))
        .unwrap_or_else(|| {
            if content_type.contains("html") || text.starts_with('<') {
                html_text(text)
            } else {
                text.to_string()
            }
        });
    let mut message = one_line(&message, MAX_REASON_CHARS - 60);
    if message.is_empty() {
        message = canonical.unwrap_or("no reason given").to_string();
    }
    match hint(status, &message, api_key_env) {
        Some(hint) => format!("{message}; {hint}"),
        None => message,
    }
}

fn hint(status: u16, message: &str, api_key_env: Option<&str>) -> Option<String> {
    let lower = message.to_ascii_lowercase();
    Some(match status {
        401 | 403 => match api_key_env {
            Some(var) => format!("check the API key in ${var}"),
            None => {
                "the server wants an API key: set api_key_env to the variable holding it".into()
            }
        },
        404 => {
            "check the model name and the endpoint (the OpenAI dialect wants the base URL with /v1)"
                .into()
        }
        413 => "the image is too large: lower image.max_pixels".into(),
        429 => "rate limited: wait a little and try again".into(),
        400 if lower.contains("context length")
            || lower.contains("context size")
            || lower.contains("context_size")
            || lower.contains("context window") =>
        {
            "the conversation is too long: /reset".into()
        }
        503 => "the server is busy or still loading the model: try again shortly".into(),
        502 | 504 => "a proxy in front of the model server got no answer from it".into(),
        500..=599 => "the server failed: see its log".into(),
        _ => return None,
    })
}

/// The `<title>` of an HTML page, else its text without tags.
fn html_text(html: &str) -> String {
    let lower = html.to_ascii_lowercase();
    if let (Some(start), Some(end)) = (lower.find("<title>"), lower.find("</title>")) {
        let start = start + "<title>".len();
        if start < end && html.is_char_boundary(start) && html.is_char_boundary(end) {
            return html[start..end].to_string();
        }
    }
    let mut out = String::new();
    let mut in_tag = false;
    for c in html.chars() {
        match c {
            '<' => {
                in_tag = true;
                out.push(' ');
            }
            '>' => in_tag = false,
            c if !in_tag => out.push(c),
            _ => {}
        }
    }
    out
}

/// Collapses all whitespace (newlines included) and control characters to single
/// spaces and cuts to `max` characters.
fn one_line(text: &str, max: usize) -> String {
    let joined = text
        .split(|c: char| c.is_whitespace() || c.is_control())
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join(" ");
    if joined.chars().count() <= max {
        return joined;
    }
    let mut cut: String = joined.chars().take(max.saturating_sub(1)).collect();
    cut.push('…');
    cut
}

fn scrub(text: &str, key: &str) -> String {
    if key.is_empty() {
        text.to_string()
    } else {
        text.replace(key, REDACTED)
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

    #[test]
    fn ollama_lines() {
        let p = ollama_event(r#"{"model":"qwen2.5vl:7b","message":{"role":"assistant","content":"The"},"done":false}"#).unwrap();
        assert_eq!((p.text.as_str(), p.done), ("The", false));
        let p = ollama_event(r#"{"done":true,"done_reason":"length"}"#).unwrap();
        assert_eq!((p.done, p.finish), (true, Some(FinishReason::Length)));
        assert!(ollama_event(r#"{"error":"out of memory"}"#).is_err());
    }

    #[test]
    fn error_reasons_are_one_line_with_hints() {
        let r = error_reason(
            401,
            Some("Unauthorized"),
            "application/json",
            br#"{"error":"Unauthorized"}"#,
            Some("MY_KEY"),
        );
        assert_eq!(r, "Unauthorized; check the API key in $MY_KEY");
        let r = error_reason(400, None, "application/json", br#"{"object":"error","message":"This model's maximum context length is 32768 tokens.\nPlease reduce","type":"BadRequestError","param":null,"code":400}"#, None);
        assert!(r.contains("maximum context length is 32768 tokens. Please reduce"));
        assert!(r.ends_with("/reset"));
        assert!(!r.contains('\n'));
        let r = error_reason(
            502,
            Some("Bad Gateway"),
            "text/html",
            b"<html><head><title>502 Bad Gateway</title></head>\n<body>nginx</body></html>",
            None,
        );
        assert!(r.starts_with("502 Bad Gateway;"));
        let r = error_reason(500, Some("Internal Server Error"), "", b"", None);
        assert!(r.starts_with("Internal Server Error"));
        let long = "x".repeat(5000);
        assert!(
            error_reason(500, None, "text/plain", long.as_bytes(), None)
                .chars()
                .count()
                <= MAX_REASON_CHARS
        );
    }

    #[test]
    fn retry_after_and_backoff() {
        assert_eq!(parse_retry_after(" 3 "), Some(Duration::from_secs(3)));
        assert_eq!(parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT"), None);
        assert_eq!(backoff(0), Duration::from_millis(500));
        assert_eq!(backoff(2), Duration::from_secs(2));
    }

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

    #[test]
    fn scrub_replaces_the_key() {
        assert_eq!(
            scrub("bad key sk-123 given", "sk-123"),
            "bad key [redacted] given"
        );
    }
}
