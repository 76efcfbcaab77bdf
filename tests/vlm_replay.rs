//! The production `HttpBackend` against a hand-written HTTP/1.1 replay server.
//!
//! Each test scripts what the server sends (status, headers, body pieces, delays,
//! hold-until-signalled, hang-up) and checks both what the client returned and what the
//! server received. Replayed texts come from `shared/vlm/replay-outputs.md`, wire shapes
//! from `shared/vlm/formats.md`.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use qwengrasp::vlm::client::HttpBackend;
use qwengrasp::vlm::{
    Backend, ChatMessage, ChatRequest, Completion, Dialect, FinishReason, SentImage, VlmError,
    VlmSettings,
};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, mpsc};
use tokio_util::sync::CancellationToken;

// ---------------------------------------------------------------------------------------
// Replay server

/// One scripted step of a response body.
enum Step {
    /// Write these bytes (one chunk when chunked) and flush.
    Send(String),
    Sleep(u64),
    /// Wait until the test signals.
    Wait(Arc<Notify>),
    /// Send nothing more; wait for the client to hang up and report it.
    Hold,
    /// Hang up without finishing the body.
    Abort,
}

struct Reply {
    head_delay_ms: u64,
    status: u16,
    headers: Vec<(String, String)>,
    /// Chunked transfer encoding; otherwise one body with Content-Length.
    chunked: bool,
    steps: Vec<Step>,
}

impl Reply {
    fn stream(content_type: &str) -> Reply {
        Reply {
            head_delay_ms: 0,
            status: 200,
            headers: vec![("Content-Type".into(), content_type.into())],
            chunked: true,
            steps: Vec::new(),
        }
    }
    fn sse() -> Reply {
        Reply::stream("text/event-stream")
    }
    fn ndjson() -> Reply {
        Reply::stream("application/x-ndjson")
    }
    /// A whole body with Content-Length.
    fn body(status: u16, content_type: &str, body: &str) -> Reply {
        Reply {
            head_delay_ms: 0,
            status,
            headers: vec![("Content-Type".into(), content_type.into())],
            chunked: false,
            steps: vec![Step::Send(body.into())],
        }
    }
    fn json(status: u16, body: &str) -> Reply {
        Reply::body(status, "application/json", body)
    }
    fn header(mut self, name: &str, value: &str) -> Reply {
        self.headers.push((name.into(), value.into()));
        self
    }
    fn delay_head(mut self, ms: u64) -> Reply {
        self.head_delay_ms = ms;
        self
    }
    fn send(mut self, piece: impl Into<String>) -> Reply {
        self.steps.push(Step::Send(piece.into()));
        self
    }
    fn sends<S: Into<String>>(mut self, pieces: impl IntoIterator<Item = S>) -> Reply {
        self.steps
            .extend(pieces.into_iter().map(|p| Step::Send(p.into())));
        self
    }
    fn sleep(mut self, ms: u64) -> Reply {
        self.steps.push(Step::Sleep(ms));
        self
    }
    fn wait(mut self, signal: &Arc<Notify>) -> Reply {
        self.steps.push(Step::Wait(signal.clone()));
        self
    }
    fn hold(mut self) -> Reply {
        self.steps.push(Step::Hold);
        self
    }
    fn abort(mut self) -> Reply {
        self.steps.push(Step::Abort);
        self
    }
}

/// A request as the server read it.
#[derive(Debug, Clone)]
struct Seen {
    method: String,
    path: String,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Seen {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).expect("request body is JSON")
    }
}

struct Server {
    addr: SocketAddr,
    seen: Arc<Mutex<Vec<Seen>>>,
    /// One message per connection the client closed while the server held it.
    closed: mpsc::UnboundedReceiver<Instant>,
}

impl Server {
    /// Serves `replies` in order, one per connection (every reply says
    /// `Connection: close`); further connections get a 500.
    async fn start(replies: Vec<Reply>) -> Server {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        Server::on(listener, replies)
    }

    fn on(listener: TcpListener, replies: Vec<Reply>) -> Server {
        let addr = listener.local_addr().unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let (closed_tx, closed) = mpsc::unbounded_channel();
        let log = seen.clone();
        tokio::spawn(async move {
            let mut replies: VecDeque<Reply> = replies.into();
            while let Ok((socket, _)) = listener.accept().await {
                let reply = replies
                    .pop_front()
                    .unwrap_or_else(|| Reply::body(500, "text/plain", "no more scripted replies"));
                tokio::spawn(handle(socket, reply, log.clone(), closed_tx.clone()));
            }
        });
        Server { addr, seen, closed }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn seen(&self) -> Vec<Seen> {
        self.seen.lock().unwrap().clone()
    }

    /// Waits (bounded) for the client to hang up a held connection.
    async fn client_hung_up(&mut self) -> bool {
        matches!(
            tokio::time::timeout(Duration::from_secs(3), self.closed.recv()).await,
            Ok(Some(_))
        )
    }
}

async fn read_request(socket: &mut TcpStream) -> Option<Seen> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    let head_end = loop {
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        let n = socket.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        buf.extend_from_slice(&chunk[..n]);
    };
    let head = String::from_utf8_lossy(&buf[..head_end]).into_owned();
    let mut lines = head.split("\r\n");
    let mut start = lines.next()?.split(' ');
    let method = start.next()?.to_string();
    let path = start.next()?.to_string();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let length: usize = headers
        .iter()
        .find(|(n, _)| n == "content-length")
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0);
    let mut body = buf[head_end + 4..].to_vec();
    while body.len() < length {
        let n = socket.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        body.extend_from_slice(&chunk[..n]);
    }
    Some(Seen {
        method,
        path,
        headers,
        body,
    })
}

fn reason_phrase(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        404 => "Not Found",
        413 => "Payload Too Large",
        429 => "Too Many Requests",
        500 => "Internal Server Error",
        502 => "Bad Gateway",
        503 => "Service Unavailable",
        _ => "Whatever",
    }
}

async fn handle(
    mut socket: TcpStream,
    reply: Reply,
    seen: Arc<Mutex<Vec<Seen>>>,
    closed: mpsc::UnboundedSender<Instant>,
) {
    let Some(request) = read_request(&mut socket).await else {
        return;
    };
    seen.lock().unwrap().push(request);
    tokio::time::sleep(Duration::from_millis(reply.head_delay_ms)).await;

    let mut head = format!(
        "HTTP/1.1 {} {}\r\nConnection: close\r\n",
        reply.status,
        reason_phrase(reply.status)
    );
    for (name, value) in &reply.headers {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    if reply.chunked {
        head.push_str("Transfer-Encoding: chunked\r\n");
    } else {
        let length: usize = reply
            .steps
            .iter()
            .map(|s| match s {
                Step::Send(p) => p.len(),
                _ => 0,
            })
            .sum();
        head.push_str(&format!("Content-Length: {length}\r\n"));
    }
    head.push_str("\r\n");
    if socket.write_all(head.as_bytes()).await.is_err() {
        return;
    }
    let _ = socket.flush().await;

    for step in reply.steps {
        match step {
            Step::Send(piece) => {
                let bytes = if reply.chunked {
                    format!("{:x}\r\n{piece}\r\n", piece.len())
                } else {
                    piece
                };
                if socket.write_all(bytes.as_bytes()).await.is_err() {
                    return;
                }
                let _ = socket.flush().await;
            }
            Step::Sleep(ms) => tokio::time::sleep(Duration::from_millis(ms)).await,
            Step::Wait(signal) => signal.notified().await,
            Step::Hold => {
                // The client sends nothing more: a read returns only when it hangs up.
                let mut scratch = [0u8; 64];
                let hung_up = tokio::time::timeout(Duration::from_secs(10), async {
                    loop {
                        match socket.read(&mut scratch).await {
                            Ok(0) | Err(_) => break,
                            Ok(_) => {}
                        }
                    }
                })
                .await;
                if hung_up.is_ok() {
                    let _ = closed.send(Instant::now());
                }
                return;
            }
            Step::Abort => return,
        }
    }
    if reply.chunked {
        let _ = socket.write_all(b"0\r\n\r\n").await;
    }
    let _ = socket.shutdown().await;
}

// ---------------------------------------------------------------------------------------
// Recorded outputs and wire shapes

const SERVED_MODEL: &str = "Qwen/Qwen2.5-VL-7B-Instruct";
/// V1 from replay-outputs.md.
const V1: &str = r#"{"kind":"grasp","target":"red cup","bbox_2d":[412,288,530,471],"reply":"Found the red cup on the left; grasping it."}"#;
/// R6 from replay-outputs.md (tabs and newlines inside).
const R6: &str = "```json\n[\n\t{\"bbox_2d\": [765, 394, 891, 550], \"label\": \"top right brown cake\"}\n]\n```";
/// R10 from replay-outputs.md (multi-byte text).
const R10: &str = "[\n  {\n    \"bbox\": [60, 395, 204, 578],\n    \"description\": \"巧克力蛋糕，顶部覆盖红色糖霜和彩色糖粒\"\n  }\n]";

/// Cuts `text` into `n` pieces on character boundaries.
fn pieces(text: &str, n: usize) -> Vec<String> {
    let chars: Vec<char> = text.chars().collect();
    let size = chars.len().div_ceil(n);
    chars.chunks(size).map(|c| c.iter().collect()).collect()
}

fn openai_chunk(content: Option<&str>, finish: Option<&str>) -> String {
    let chunk = json!({
        "id": "chatcmpl-1", "object": "chat.completion.chunk", "model": SERVED_MODEL,
        "choices": [{"index": 0, "delta": {"content": content}, "finish_reason": finish}],
    });
    format!("data: {chunk}\n\n")
}

fn openai_usage() -> String {
    let chunk = json!({"id": "chatcmpl-1", "object": "chat.completion.chunk", "model": SERVED_MODEL,
        "choices": [], "usage": {"prompt_tokens": 812, "completion_tokens": 40, "total_tokens": 852}});
    format!("data: {chunk}\n\n")
}

/// A full OpenAI stream of `text` in `n` pieces: role chunk, pieces, stop, usage, DONE.
fn openai_stream(text: &str, n: usize) -> Vec<String> {
    let mut out = vec![format!(
        "data: {}\n\n",
        json!({"object": "chat.completion.chunk", "model": SERVED_MODEL,
            "choices": [{"index": 0, "delta": {"role": "assistant", "content": ""}, "finish_reason": null}]})
    )];
    out.extend(pieces(text, n).iter().map(|p| openai_chunk(Some(p), None)));
    out.push(openai_chunk(None, Some("stop")));
    out.push(openai_usage());
    out.push("data: [DONE]\n\n".into());
    out
}

fn ollama_line(content: &str) -> String {
    format!(
        "{}\n",
        json!({"model": "qwen2.5vl:7b", "created_at": "2025-01-01T00:00:00Z",
            "message": {"role": "assistant", "content": content}, "done": false})
    )
}

fn ollama_done(reason: &str) -> String {
    format!(
        "{}\n",
        json!({"model": "qwen2.5vl:7b", "message": {"role": "assistant", "content": ""},
            "done": true, "done_reason": reason, "total_duration": 1_234_567, "eval_count": 40})
    )
}

fn dashscope_frame(id: usize, text: &str, finish: &str) -> String {
    let data = json!({
        "output": {"choices": [{"message": {"role": "assistant", "content": [{"text": text}]},
            "finish_reason": finish}]},
        "usage": {"input_tokens": 900, "output_tokens": id},
        "request_id": "5a0c7a8e-0000-0000-0000-000000000000",
    });
    format!("id:{id}\nevent:result\n:HTTP_STATUS/200\ndata:{data}\n\n")
}

// ---------------------------------------------------------------------------------------
// Client side helpers

/// Test API keys, one env var per test that needs one.
const KEYS: &[(&str, &str)] = &[
    ("QWENGRASP_TEST_KEY_1", "sk-test-openai-5f0e9c1d"),
    ("QWENGRASP_TEST_KEY_2", "sk-test-dashscope-77aa31"),
    ("QWENGRASP_TEST_KEY_3", "sk-test-llamacpp-0b0b0b"),
    ("QWENGRASP_TEST_KEY_4", "sk-live-SECRET-never-print-me"),
];

/// Sets every test key once, before any test reads one. (The variables are unique to
/// this file; no other code reads or writes them.)
fn key(n: usize) -> (&'static str, &'static str) {
    static SET: OnceLock<()> = OnceLock::new();
    SET.get_or_init(|| {
        for (name, value) in KEYS {
            // SAFETY: done once under the OnceLock; nothing else in the process
            // touches these variable names.
            unsafe { std::env::set_var(name, value) };
        }
    });
    KEYS[n - 1]
}

fn settings(server: &Server, dialect: Dialect) -> VlmSettings {
    let endpoint = match dialect {
        Dialect::OpenAi => server.url("/v1"),
        Dialect::Ollama | Dialect::DashScope => server.url("/"),
    };
    VlmSettings {
        endpoint: Some(endpoint),
        model: "qwen2.5-vl-7b".into(),
        dialect,
        api_key_env: None,
        timeout_s: 5.0,
        first_byte_timeout_s: 2.0,
        retries: 0,
        retry_budget_s: 20.0,
        ..VlmSettings::default()
    }
}

const FAKE_JPEG: &[u8] = &[
    0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, b'J', b'F', b'I', b'F', 0xFF, 0xD9,
];

fn request() -> ChatRequest {
    let image = SentImage {
        jpeg: FAKE_JPEG.to_vec(),
        width_px: 868,
        height_px: 644,
        original_width_px: 640,
        original_height_px: 480,
    };
    ChatRequest {
        model: "qwen2.5-vl-7b".into(),
        messages: vec![
            ChatMessage::system("You are a grasping assistant."),
            ChatMessage::user("pick up the red cup", Some(Arc::new(image))),
        ],
        max_tokens: 64,
    }
}

fn backend(settings: &VlmSettings) -> HttpBackend {
    HttpBackend::new(settings).expect("backend builds")
}

/// Runs one chat to the end, collecting the deltas.
async fn chat(backend: &HttpBackend) -> (Result<Completion, VlmError>, Vec<String>) {
    let (tx, mut rx) = mpsc::unbounded_channel();
    let result = backend.chat(request(), tx, CancellationToken::new()).await;
    let mut deltas = Vec::new();
    while let Ok(d) = rx.try_recv() {
        deltas.push(d);
    }
    (result, deltas)
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

// ---------------------------------------------------------------------------------------
// Happy paths

#[tokio::test]
async fn openai_sse_streams_pieces_and_sends_the_documented_request() {
    let (var, secret) = key(1);
    let mut script = openai_stream(V1, 5);
    // Wire variety: a comment, CRLF line ends, `data:` without a space, an event split
    // across two writes.
    script.insert(0, ": ping\n\n".into());
    script[2] = script[2].replace("\n\n", "\r\n\r\n");
    script[3] = script[3].replacen("data: ", "data:", 1);
    let split = script.remove(4);
    let (a, b) = split.split_at(split.len() / 2);
    let mut reply = Reply::sse()
        .sends(script[..4].to_vec())
        .send(a)
        .sleep(30)
        .send(b);
    reply = reply.sends(script[4..].to_vec());
    let server = Server::start(vec![reply]).await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.endpoint = Some(server.url("/v1/")); // trailing slash tolerated
    s.api_key_env = Some(var.into());
    let backend = backend(&s);
    assert_eq!(backend.name(), "openai");

    let (result, deltas) = chat(&backend).await;
    let done = result.expect("chat succeeds");
    assert_eq!(done.text, V1);
    assert_eq!(done.finish, FinishReason::Stop);
    assert_eq!(done.model, SERVED_MODEL);
    assert_eq!(deltas.concat(), V1);
    assert_eq!(deltas, pieces(V1, 5));

    let seen = server.seen();
    assert_eq!(seen.len(), 1);
    let req = &seen[0];
    assert_eq!(req.method, "POST");
    assert_eq!(req.path, "/v1/chat/completions");
    assert_eq!(
        req.header("authorization"),
        Some(format!("Bearer {secret}").as_str())
    );
    assert!(
        req.header("content-type")
            .unwrap()
            .starts_with("application/json")
    );
    let body = req.json();
    assert_eq!(body["model"], "qwen2.5-vl-7b");
    assert_eq!(body["stream"], true);
    assert_eq!(body["stream_options"]["include_usage"], true);
    assert_eq!(body["temperature"], 0);
    assert_eq!(body["max_tokens"], 64);
    assert_eq!(body["skip_special_tokens"], false);
    assert_eq!(
        body["messages"][0],
        json!({"role": "system", "content": "You are a grasping assistant."})
    );
    let user = &body["messages"][1];
    assert_eq!(user["role"], "user");
    assert_eq!(user["content"][0]["type"], "image_url");
    assert_eq!(
        user["content"][0]["image_url"]["url"],
        format!("data:image/jpeg;base64,{}", BASE64.encode(FAKE_JPEG))
    );
    assert_eq!(
        user["content"][1],
        json!({"type": "text", "text": "pick up the red cup"})
    );
}

#[tokio::test]
async fn openai_plain_json_reply_is_accepted_when_the_server_ignores_stream() {
    let body = json!({"id": "c", "object": "chat.completion", "model": SERVED_MODEL,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": V1}, "finish_reason": "length"}]});
    let server = Server::start(vec![Reply::json(200, &body.to_string())]).await;
    let backend = backend(&settings(&server, Dialect::OpenAi));
    let (result, deltas) = chat(&backend).await;
    let done = result.unwrap();
    assert_eq!(done.text, V1);
    assert_eq!(done.finish, FinishReason::Length);
    assert_eq!(deltas, vec![V1.to_string()]);
    // No key configured: no Authorization header.
    assert_eq!(server.seen()[0].header("authorization"), None);
}

#[tokio::test]
async fn ollama_ndjson_streams_pieces_with_bare_base64_images() {
    let mut lines: Vec<String> = pieces(R6, 6).iter().map(|p| ollama_line(p)).collect();
    lines.push(ollama_done("stop"));
    let server = Server::start(vec![Reply::ndjson().sends(lines)]).await;
    let backend = backend(&settings(&server, Dialect::Ollama));
    assert_eq!(backend.name(), "ollama");

    let (result, deltas) = chat(&backend).await;
    let done = result.unwrap();
    assert_eq!(done.text, R6);
    assert_eq!(done.finish, FinishReason::Stop);
    assert_eq!(done.model, "qwen2.5vl:7b");
    assert_eq!(deltas, pieces(R6, 6));

    let req = &server.seen()[0];
    assert_eq!(req.path, "/api/chat");
    assert_eq!(req.header("authorization"), None);
    let body = req.json();
    assert_eq!(body["model"], "qwen2.5-vl-7b");
    assert_eq!(body["stream"], true);
    assert_eq!(
        body["options"],
        json!({"temperature": 0, "num_predict": 64})
    );
    assert_eq!(
        body["messages"][0],
        json!({"role": "system", "content": "You are a grasping assistant."})
    );
    assert_eq!(body["messages"][1]["content"], "pick up the red cup");
    assert_eq!(
        body["messages"][1]["images"],
        json!([BASE64.encode(FAKE_JPEG)])
    );
}

#[tokio::test]
async fn ollama_length_limit_is_reported() {
    let reply = Reply::ndjson()
        .send(ollama_line(
            "{\"kind\":\"grasp\",\"target\":\"sponge\",\"bbox_2d\":[233,41",
        ))
        .send(ollama_done("length"));
    let server = Server::start(vec![reply]).await;
    let (result, _) = chat(&backend(&settings(&server, Dialect::Ollama))).await;
    assert_eq!(result.unwrap().finish, FinishReason::Length);
}

#[tokio::test]
async fn dashscope_cumulative_frames_become_increments() {
    let (var, secret) = key(2);
    let parts = pieces(R10, 4);
    let mut so_far = String::new();
    let mut frames = Vec::new();
    for (i, part) in parts.iter().enumerate() {
        so_far.push_str(part);
        frames.push(dashscope_frame(i + 1, &so_far, "null"));
    }
    // The last frame repeats the whole text with the finish reason.
    frames.push(dashscope_frame(parts.len() + 1, R10, "stop"));
    let server = Server::start(vec![Reply::sse().sends(frames)]).await;
    let mut s = settings(&server, Dialect::DashScope);
    s.api_key_env = Some(var.into());
    s.model = "qwen-vl-max-latest".into();
    let backend = backend(&s);
    assert_eq!(backend.name(), "dashscope");

    let (result, deltas) = chat(&backend).await;
    let done = result.unwrap();
    assert_eq!(done.text, R10);
    assert_eq!(done.finish, FinishReason::Stop);
    assert_eq!(
        done.model, "qwen2.5-vl-7b",
        "DashScope reports no model: the requested one"
    );
    assert_eq!(deltas, parts, "increments, never repeats");
    assert_eq!(deltas.concat(), R10);

    let req = &server.seen()[0];
    assert_eq!(
        req.path,
        "/api/v1/services/aigc/multimodal-generation/generation"
    );
    assert_eq!(
        req.header("authorization"),
        Some(format!("Bearer {secret}").as_str())
    );
    assert_eq!(req.header("x-dashscope-sse"), Some("enable"));
    let body = req.json();
    assert_eq!(body["model"], "qwen2.5-vl-7b");
    assert_eq!(
        body["parameters"],
        json!({"temperature": 0, "max_tokens": 64, "result_format": "message"})
    );
    let messages = &body["input"]["messages"];
    assert_eq!(
        messages[0],
        json!({"role": "system", "content": [{"text": "You are a grasping assistant."}]})
    );
    assert_eq!(messages[1]["role"], "user");
    assert_eq!(
        messages[1]["content"],
        json!([{"image": format!("data:image/jpeg;base64,{}", BASE64.encode(FAKE_JPEG))},
               {"text": "pick up the red cup"}])
    );
}

// ---------------------------------------------------------------------------------------
// Incremental delivery and cancellation

#[tokio::test]
async fn first_delta_arrives_while_the_server_holds_the_rest() {
    let go_on = Arc::new(Notify::new());
    let script = openai_stream(V1, 3);
    let reply = Reply::sse()
        .sends(script[..2].to_vec())
        .wait(&go_on)
        .sends(script[2..].to_vec());
    let server = Server::start(vec![reply]).await;
    let backend = backend(&settings(&server, Dialect::OpenAi));

    let (tx, mut rx) = mpsc::unbounded_channel();
    let call = backend.chat(request(), tx, CancellationToken::new());
    let watch = async {
        let first = tokio::time::timeout(Duration::from_secs(2), rx.recv())
            .await
            .expect("the first delta must arrive while the server withholds the rest")
            .unwrap();
        go_on.notify_one();
        let mut rest = Vec::new();
        while let Some(d) = rx.recv().await {
            rest.push(d);
        }
        (first, rest)
    };
    let (result, (first, rest)) = tokio::join!(call, watch);
    assert_eq!(result.unwrap().text, V1);
    assert_eq!(first, pieces(V1, 3)[0]);
    assert_eq!(format!("{first}{}", rest.concat()), V1);
}

#[tokio::test]
async fn cancel_mid_stream_returns_promptly_and_drops_the_connection() {
    let script = openai_stream(V1, 3);
    let reply = Reply::sse().sends(script[..2].to_vec()).hold();
    let mut server = Server::start(vec![reply]).await;
    let backend = backend(&settings(&server, Dialect::OpenAi));

    let cancel = CancellationToken::new();
    let (tx, mut rx) = mpsc::unbounded_channel();
    let call = backend.chat(request(), tx, cancel.clone());
    let watch = async {
        let first = tokio::time::timeout(Duration::from_secs(2), rx.recv()).await;
        cancel.cancel();
        (first, Instant::now())
    };
    let (result, (first, cancelled_at)) = tokio::join!(call, watch);
    assert!(
        matches!(first, Ok(Some(_))),
        "a delta arrived before cancelling"
    );
    assert_eq!(result, Err(VlmError::Cancelled));
    assert!(cancelled_at.elapsed() < Duration::from_millis(300));
    assert!(
        server.client_hung_up().await,
        "the server saw the connection closed"
    );
}

#[tokio::test]
async fn cancel_while_waiting_for_headers() {
    let server = Server::start(vec![
        Reply::sse().delay_head(3000).sends(openai_stream(V1, 2)),
    ])
    .await;
    let backend = backend(&settings(&server, Dialect::OpenAi));
    let cancel = CancellationToken::new();
    let canceller = cancel.clone();
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(100)).await;
        canceller.cancel();
    });
    let start = Instant::now();
    let (tx, _rx) = mpsc::unbounded_channel();
    assert_eq!(
        backend.chat(request(), tx, cancel).await,
        Err(VlmError::Cancelled)
    );
    assert!(start.elapsed() < Duration::from_secs(1));
}

#[tokio::test]
async fn cancel_during_a_retry_wait() {
    let limited = Reply::json(
        429,
        r#"{"error":{"message":"slow down","type":"rate_limit"}}"#,
    )
    .header("Retry-After", "5");
    let server = Server::start(vec![limited]).await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 2;
    s.timeout_s = 30.0; // the 5 s wait must fit the whole-request limit to be taken
    let backend = backend(&s);
    let cancel = CancellationToken::new();
    let canceller = cancel.clone();
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(300)).await;
        canceller.cancel();
    });
    let start = Instant::now();
    let (tx, _rx) = mpsc::unbounded_channel();
    assert_eq!(
        backend.chat(request(), tx, cancel).await,
        Err(VlmError::Cancelled)
    );
    assert!(start.elapsed() < Duration::from_secs(1));
    assert_eq!(server.seen().len(), 1);
}

// ---------------------------------------------------------------------------------------
// Error replies

#[tokio::test]
async fn error_bodies_become_one_line_reasons_with_hints() {
    let (var, _) = key(3);
    // (dialect, status, content type, body, the server's text, hint)
    let cases: &[(Dialect, u16, &str, &str, &str, &str)] = &[
        (
            Dialect::OpenAi,
            400,
            "application/json",
            r#"{"error":{"message":"This model's maximum context length is 32768 tokens. However, you requested 40960 tokens (40896 in the messages, 64 in the completion).","type":"BadRequestError","param":null,"code":400}}"#,
            "maximum context length is 32768 tokens",
            "(BadRequestError); the conversation is too long: /reset",
        ),
        (
            Dialect::OpenAi,
            400,
            "application/json",
            r#"{"object":"error","message":"At most 1 image(s) may be provided in one prompt.","type":"BadRequestError","param":null,"code":400}"#,
            "At most 1 image(s) may be provided in one prompt.",
            "BadRequestError",
        ),
        (
            Dialect::OpenAi,
            401,
            "application/json",
            r#"{"error":"Unauthorized"}"#,
            "Unauthorized",
            "check the API key in $QWENGRASP_TEST_KEY_3",
        ),
        (
            Dialect::OpenAi,
            401,
            "application/json",
            r#"{"error":{"code":401,"message":"Invalid API Key","type":"authentication_error"}}"#,
            "Invalid API Key",
            "check the API key in $QWENGRASP_TEST_KEY_3",
        ),
        (
            Dialect::DashScope,
            401,
            "application/json",
            r#"{"code":"InvalidApiKey","message":"Invalid API-key provided.","request_id":"fb53c4ec-1c12-4fc4-a580-cdb7c3261fc1"}"#,
            "Invalid API-key provided.",
            "check the API key in $QWENGRASP_TEST_KEY_3",
        ),
        (
            Dialect::Ollama,
            404,
            "application/json",
            r#"{"error":"model 'qwen2.5vl:72b' not found, try pulling it first"}"#,
            "model 'qwen2.5vl:72b' not found, try pulling it first",
            "check the model name and the endpoint",
        ),
        (
            Dialect::OpenAi,
            404,
            "application/json",
            r#"{"error":{"message":"model \"qwen2.5vl:72b\" not found, try pulling it first","type":"api_error","param":null,"code":null}}"#,
            "model \"qwen2.5vl:72b\" not found",
            "with /v1",
        ),
        (
            Dialect::DashScope,
            413,
            "application/json",
            r#"{"code":"BadRequest.TooLarge","message":"Payload Too Large","request_id":"1"}"#,
            "Payload Too Large",
            "lower image.max_pixels",
        ),
        (
            Dialect::DashScope,
            429,
            "application/json",
            r#"{"code":"Throttling.RateQuota","message":"Requests rate limit exceeded, please try again later.","request_id":"2"}"#,
            "Requests rate limit exceeded, please try again later.",
            "rate limited",
        ),
        (
            Dialect::DashScope,
            400,
            "application/json",
            r#"{"code":"DataInspectionFailed","message":"Input data may contain inappropriate content.","request_id":"3"}"#,
            "Input data may contain inappropriate content.",
            "DataInspectionFailed",
        ),
        (
            Dialect::OpenAi,
            500,
            "text/plain",
            "Internal Server Error\nTraceback (most recent call last):\n  File \"server.py\", line 1\n",
            "Internal Server Error Traceback",
            "see its log",
        ),
        (
            Dialect::OpenAi,
            503,
            "application/json",
            r#"{"error":{"code":503,"message":"Loading model","type":"unavailable_error"}}"#,
            "Loading model",
            "try again shortly",
        ),
        (
            Dialect::OpenAi,
            502,
            "text/html",
            "<html>\r\n<head><title>502 Bad Gateway</title></head>\r\n<body>\r\n<center><h1>502 Bad Gateway</h1></center>\r\n<hr><center>nginx</center>\r\n</body>\r\n</html>\r\n",
            "502 Bad Gateway",
            "got no answer",
        ),
    ];
    for &(dialect, status, content_type, body, message, hint) in cases {
        let server = Server::start(vec![Reply::body(status, content_type, body)]).await;
        let mut s = settings(&server, dialect);
        s.api_key_env = Some(var.into());
        let (result, deltas) = chat(&backend(&s)).await;
        let error = result.expect_err("an error reply");
        assert!(
            matches!(&error, VlmError::Http { status: got, .. } if *got == status),
            "{status}: {error:?}"
        );
        let text = error.to_string();
        assert!(
            !text.contains('\n') && !text.contains('\r'),
            "one line: {text:?}"
        );
        assert!(text.chars().count() < 300, "short: {text}");
        assert!(
            text.contains(message),
            "{status} names the server's message: {text}"
        );
        assert!(text.contains(hint), "{status} says what to do: {text}");
        assert!(deltas.is_empty());
    }
}

#[tokio::test]
async fn openai_error_mid_stream_names_the_reason() {
    let reply = Reply::sse()
        .send(openai_chunk(Some("{\"kind\":"), None))
        .send("data: {\"error\":{\"message\":\"CUDA out of memory. Tried to allocate 2.00 GiB\",\"type\":\"InternalServerError\",\"param\":null,\"code\":500}}\n\n")
        .send("data: [DONE]\n\n");
    let server = Server::start(vec![reply]).await;
    let (result, deltas) = chat(&backend(&settings(&server, Dialect::OpenAi))).await;
    match result {
        Err(VlmError::Stream { reason }) => {
            assert!(reason.contains("CUDA out of memory"), "{reason}")
        }
        other => panic!("expected a stream error, got {other:?}"),
    }
    assert_eq!(deltas, vec!["{\"kind\":".to_string()]);
}

#[tokio::test]
async fn ollama_error_mid_stream_names_the_reason() {
    let reply = Reply::ndjson()
        .send(ollama_line("The"))
        .send("{\"error\":\"an error was encountered while running the model: unexpected EOF\"}\n");
    let server = Server::start(vec![reply]).await;
    let (result, _) = chat(&backend(&settings(&server, Dialect::Ollama))).await;
    let error = result.unwrap_err();
    assert!(
        matches!(&error, VlmError::Stream { reason } if reason.contains("unexpected EOF")),
        "{error:?}"
    );
    assert!(!error.to_string().contains('\n'));
}

#[tokio::test]
async fn dashscope_error_frame_names_the_reason() {
    let reply = Reply::sse()
        .send(dashscope_frame(1, "[", "null"))
        .send("id:2\nevent:error\n:HTTP_STATUS/400\ndata:{\"code\":\"DataInspectionFailed\",\"message\":\"Output data may contain inappropriate content.\",\"request_id\":\"9\"}\n\n");
    let server = Server::start(vec![reply]).await;
    let (result, _) = chat(&backend(&settings(&server, Dialect::DashScope))).await;
    let error = result.unwrap_err();
    assert!(
        matches!(&error, VlmError::Stream { reason } if reason.contains("Output data may contain inappropriate content.")),
        "{error:?}"
    );
}

#[tokio::test]
async fn streams_that_end_early_are_errors() {
    let openai = Reply::sse().sends(openai_stream(V1, 4)[..3].to_vec());
    let ollama = Reply::ndjson()
        .send(ollama_line("The"))
        .send(ollama_line(" mug"));
    let dashscope = Reply::sse().send(dashscope_frame(1, "[", "null"));
    for (dialect, reply) in [
        (Dialect::OpenAi, openai),
        (Dialect::Ollama, ollama),
        (Dialect::DashScope, dashscope),
    ] {
        let server = Server::start(vec![reply]).await;
        let (result, deltas) = chat(&backend(&settings(&server, dialect))).await;
        match result {
            Err(VlmError::Stream { reason }) => {
                assert!(
                    reason.contains("ended before the reply was complete"),
                    "{reason}"
                )
            }
            other => panic!("{dialect:?}: expected a stream error, got {other:?}"),
        }
        assert!(
            !deltas.is_empty(),
            "{dialect:?}: what arrived was still delivered"
        );
    }
}

#[tokio::test]
async fn a_broken_connection_after_text_is_not_retried() {
    let reply = Reply::sse()
        .sends(openai_stream(V1, 4)[..3].to_vec())
        .abort();
    let server = Server::start(vec![reply]).await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 3;
    let (result, _) = chat(&backend(&s)).await;
    assert!(matches!(result, Err(VlmError::Stream { .. })), "{result:?}");
    assert_eq!(server.seen().len(), 1, "no retry once text was delivered");
}

// ---------------------------------------------------------------------------------------
// Timeouts

#[tokio::test]
async fn a_stalled_stream_times_out_after_the_first_byte_limit() {
    let reply = Reply::sse()
        .sends(openai_stream(V1, 4)[..2].to_vec())
        .hold();
    let mut server = Server::start(vec![reply]).await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.first_byte_timeout_s = 0.5;
    let start = Instant::now();
    let (result, deltas) = chat(&backend(&s)).await;
    let elapsed = start.elapsed();
    assert_eq!(result, Err(VlmError::Timeout(Duration::from_millis(500))));
    assert!((0.45..1.5).contains(&secs(elapsed)), "{elapsed:?}");
    assert_eq!(deltas.len(), 1);
    assert!(server.client_hung_up().await);
}

#[tokio::test]
async fn a_slow_first_byte_inside_the_limit_succeeds() {
    let server = Server::start(vec![
        Reply::sse().delay_head(200).sends(openai_stream(V1, 2)),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.first_byte_timeout_s = 0.5;
    let (result, _) = chat(&backend(&s)).await;
    assert_eq!(result.unwrap().text, V1);
}

#[tokio::test]
async fn a_first_byte_past_the_limit_times_out() {
    let server = Server::start(vec![
        Reply::sse().delay_head(2000).sends(openai_stream(V1, 2)),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.first_byte_timeout_s = 0.5;
    let start = Instant::now();
    let (result, _) = chat(&backend(&s)).await;
    assert_eq!(result, Err(VlmError::Timeout(Duration::from_millis(500))));
    assert!(secs(start.elapsed()) < 1.5);
}

#[tokio::test]
async fn the_whole_request_limit_bounds_a_trickling_stream() {
    let mut reply = Reply::sse();
    for piece in pieces(V1, 20) {
        reply = reply.send(openai_chunk(Some(&piece), None)).sleep(150);
    }
    let reply = reply
        .send(openai_chunk(None, Some("stop")))
        .send("data: [DONE]\n\n");
    let server = Server::start(vec![reply]).await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.timeout_s = 1.0;
    s.first_byte_timeout_s = 0.5;
    let start = Instant::now();
    let (result, deltas) = chat(&backend(&s)).await;
    assert_eq!(result, Err(VlmError::Timeout(Duration::from_secs(1))));
    assert!(
        (0.95..1.6).contains(&secs(start.elapsed())),
        "{:?}",
        start.elapsed()
    );
    assert!(deltas.len() >= 3);
}

// ---------------------------------------------------------------------------------------
// Retries

fn rate_limited(retry_after: &str) -> Reply {
    Reply::json(429, r#"{"error":{"message":"Rate limit reached for requests","type":"rate_limit_error","code":"rate_limit_exceeded"}}"#)
        .header("Retry-After", retry_after)
}

#[tokio::test]
async fn retry_after_is_honoured_then_the_reply_streams() {
    let server = Server::start(vec![
        rate_limited("1"),
        Reply::sse().sends(openai_stream(V1, 3)),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 3;
    let start = Instant::now();
    let (result, deltas) = chat(&backend(&s)).await;
    assert_eq!(result.unwrap().text, V1);
    assert_eq!(deltas.concat(), V1);
    assert!(start.elapsed() >= Duration::from_secs(1));
    assert!(start.elapsed() < Duration::from_secs(3));
    assert_eq!(server.seen().len(), 2);
}

#[tokio::test]
async fn a_retry_after_beyond_the_budget_fails_at_once() {
    let server = Server::start(vec![
        rate_limited("3600"),
        Reply::sse().sends(openai_stream(V1, 3)),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 3;
    s.retry_budget_s = 20.0;
    let start = Instant::now();
    let (result, _) = chat(&backend(&s)).await;
    let error = result.unwrap_err();
    assert!(
        matches!(error, VlmError::Http { status: 429, .. }),
        "{error:?}"
    );
    assert!(
        error
            .to_string()
            .contains("Rate limit reached for requests")
    );
    assert!(
        start.elapsed() < Duration::from_millis(500),
        "no sleep: {:?}",
        start.elapsed()
    );
    assert_eq!(server.seen().len(), 1);
}

#[tokio::test]
async fn service_unavailable_is_retried_with_backoff() {
    let busy = || {
        Reply::json(
            503,
            r#"{"error":{"code":503,"message":"Loading model","type":"unavailable_error"}}"#,
        )
    };
    let server = Server::start(vec![
        busy(),
        busy(),
        Reply::sse().sends(openai_stream(V1, 2)),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 2;
    let start = Instant::now();
    let (result, _) = chat(&backend(&s)).await;
    assert_eq!(result.unwrap().text, V1);
    // 0.5 s then 1 s.
    assert!(
        start.elapsed() >= Duration::from_millis(1500),
        "{:?}",
        start.elapsed()
    );
    assert!(start.elapsed() < Duration::from_secs(3));
    assert_eq!(server.seen().len(), 3);
}

#[tokio::test]
async fn retries_run_out_and_return_the_last_error() {
    let busy = || {
        Reply::json(
            503,
            r#"{"error":{"code":503,"message":"Loading model","type":"unavailable_error"}}"#,
        )
    };
    let server = Server::start(vec![busy(), busy(), busy()]).await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 1;
    let (result, _) = chat(&backend(&s)).await;
    assert!(
        matches!(result, Err(VlmError::Http { status: 503, .. })),
        "{result:?}"
    );
    assert_eq!(server.seen().len(), 2);
}

#[tokio::test]
async fn errors_other_than_429_and_503_are_not_retried() {
    let server = Server::start(vec![
        Reply::json(500, r#"{"error":"boom"}"#),
        Reply::sse().sends(openai_stream(V1, 2)),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.retries = 3;
    let (result, _) = chat(&backend(&s)).await;
    assert!(
        matches!(result, Err(VlmError::Http { status: 500, .. })),
        "{result:?}"
    );
    assert_eq!(server.seen().len(), 1);
}

// ---------------------------------------------------------------------------------------
// Unreachable servers

async fn free_port() -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    listener.local_addr().unwrap()
}

#[tokio::test]
async fn nothing_listening_is_unreachable_in_one_line() {
    let addr = free_port().await;
    let s = VlmSettings {
        endpoint: Some(format!("http://{addr}/v1")),
        retries: 0,
        ..VlmSettings::default()
    };
    let (result, _) = chat(&backend(&s)).await;
    let error = result.unwrap_err();
    assert!(matches!(error, VlmError::Unreachable { .. }), "{error:?}");
    let text = error.to_string();
    assert!(!text.contains('\n'), "{text:?}");
    assert!(text.contains(&addr.to_string()), "{text}");
}

#[tokio::test]
async fn a_server_that_comes_up_is_reached_on_retry() {
    let addr = free_port().await;
    let restart = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(150)).await;
        let listener = TcpListener::bind(addr).await.expect("rebind the port");
        Server::on(listener, vec![Reply::sse().sends(openai_stream(V1, 2))])
    });
    let s = VlmSettings {
        endpoint: Some(format!("http://{addr}/v1")),
        retries: 2,
        ..VlmSettings::default()
    };
    let start = Instant::now();
    let (result, _) = chat(&backend(&s)).await;
    assert_eq!(result.unwrap().text, V1);
    assert!(
        start.elapsed() >= Duration::from_millis(500),
        "waited the first backoff"
    );
    assert_eq!(restart.await.unwrap().seen().len(), 1);
}

// ---------------------------------------------------------------------------------------
// Configuration and secrets

#[tokio::test]
async fn configuration_errors_name_the_problem() {
    let none = HttpBackend::new(&VlmSettings::default()).unwrap_err();
    assert!(matches!(none, VlmError::Config(_)), "{none:?}");

    let s = VlmSettings {
        endpoint: Some("http://127.0.0.1:9/v1".into()),
        api_key_env: Some("QWENGRASP_TEST_KEY_NEVER_SET".into()),
        ..VlmSettings::default()
    };
    let unset = HttpBackend::new(&s).unwrap_err();
    assert!(
        matches!(&unset, VlmError::Config(m) if m.contains("QWENGRASP_TEST_KEY_NEVER_SET")),
        "{unset:?}"
    );

    let s = VlmSettings {
        endpoint: Some("not a url".into()),
        ..VlmSettings::default()
    };
    assert!(matches!(HttpBackend::new(&s), Err(VlmError::Config(_))));
}

#[tokio::test]
async fn the_api_key_never_leaks() {
    let (var, secret) = key(4);
    let echo = format!(
        r#"{{"error":{{"message":"Incorrect API key provided: {secret}. You can find your API key at https://example.invalid.","type":"invalid_request_error","code":"invalid_api_key"}}}}"#
    );
    let mid_stream = format!("data: {{\"error\":{{\"message\":\"key {secret} revoked\"}}}}\n\n");
    let server = Server::start(vec![
        Reply::json(401, &echo),
        Reply::sse()
            .send(openai_chunk(Some("a"), None))
            .send(mid_stream),
    ])
    .await;
    let mut s = settings(&server, Dialect::OpenAi);
    s.api_key_env = Some(var.into());
    let backend = backend(&s);

    let debug = format!("{backend:?}");
    assert!(!debug.contains(secret), "{debug}");
    assert!(debug.contains(var));

    let (result, _) = chat(&backend).await;
    let error = result.unwrap_err();
    let text = error.to_string();
    assert!(matches!(error, VlmError::Http { status: 401, .. }));
    assert!(!text.contains(secret), "{text}");
    assert!(!format!("{error:?}").contains(secret));
    assert!(text.contains("Incorrect API key provided"), "{text}");
    assert!(text.contains(&format!("${var}")), "{text}");

    let (result, _) = chat(&backend).await;
    let error = result.unwrap_err();
    assert!(matches!(error, VlmError::Stream { .. }), "{error:?}");
    assert!(!format!("{error} {error:?}").contains(secret));

    for seen in server.seen() {
        assert_eq!(
            seen.header("authorization"),
            Some(format!("Bearer {secret}").as_str())
        );
    }
}
