//! The one rosbridge WebSocket client, shared by the arm backend ([`super::RosbridgeArm`])
//! and the camera (`src/camera`): it opens `ws://host:port/path` with tokio-tungstenite
//! (the protocol only, over our own `TcpStream`), runs a reader task that broadcasts
//! every JSON text message (tungstenite answers pings while it reads), and sends JSON
//! ops. The connection is a [`Link`], so its state and loss are reported as the other
//! real-arm links report theirs.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::net::TcpStream;
use tokio::sync::broadcast;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::error::ProtocolError;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tokio_tungstenite::tungstenite::{Error as WsError, Message};

use crate::arm::link::{Link, LinkError};

/// Largest message (and frame) accepted, bytes: a 1280x720 rgb8 image as base64 JSON is
/// ~3.7 MB.
pub const MAX_MESSAGE: usize = 16 << 20;

/// The sending half of an open WebSocket.
pub type WsWriter = SplitSink<WebSocketStream<TcpStream>, Message>;

/// An open rosbridge connection as the arm and the camera hold it.
pub type RosLink = Link<Value, WsWriter>;

/// Where a rosbridge server listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub host: String,
    pub port: u16,
    /// The WebSocket path, "/" for rosbridge_server.
    pub path: String,
}

impl Endpoint {
    pub fn url(&self) -> String {
        format!("ws://{}:{}{}", self.host, self.port, self.path)
    }
}

/// An open rosbridge connection: the link and what the server's handshake said.
pub struct Opened {
    pub link: RosLink,
    /// The `Server` header of the server's 101 answer (it names the server), if sent.
    pub server_name: Option<String>,
}

/// Opens the WebSocket within `timeout` ("timed out" past it); `received` counts the
/// JSON messages read from then on.
pub async fn open(
    ep: &Endpoint,
    timeout: Duration,
    received: Arc<AtomicU64>,
) -> Result<Opened, LinkError> {
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_MESSAGE))
        .max_frame_size(Some(MAX_MESSAGE));
    let fut = async {
        let s = TcpStream::connect((ep.host.as_str(), ep.port))
            .await
            .map_err(|e| LinkError::Connect(e.to_string()))?;
        let _ = s.set_nodelay(true);
        tokio_tungstenite::client_async_with_config(ep.url(), s, Some(config))
            .await
            .map_err(|e| LinkError::Connect(format!("handshake: {e}")))
    };
    let (stream, response) = tokio::time::timeout(timeout, fut)
        .await
        .map_err(|_| LinkError::TimedOut)??;
    let server_name = response
        .headers()
        .get("server")
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim().to_string());
    let (wr, rd) = stream.split();
    received.store(0, Ordering::Relaxed);
    let (link, _) = Link::spawn(wr, |_, tx| read_loop(rd, tx, received));
    Ok(Opened { link, server_name })
}

/// Sends one JSON op as a text message, unless the link is lost (then why).
pub async fn send(link: &RosLink, v: &Value) -> Result<(), LinkError> {
    let mut w = link.open_writer()?.lock().await;
    w.send(Message::text(v.to_string()))
        .await
        .map_err(|e| LinkError::Send(e.to_string()))
}

/// Sends a close frame (1000, normal); the socket closes when the link is dropped.
pub async fn close(link: &RosLink) {
    let frame = CloseFrame {
        code: CloseCode::Normal,
        reason: "".into(),
    };
    let _ = link
        .writer()
        .lock()
        .await
        .send(Message::Close(Some(frame)))
        .await;
}

/// Reads messages until the WebSocket fails or closes, broadcasting each JSON text
/// message (tungstenite queues the pong to a ping and sends it on the next read);
/// returns why it stopped.
async fn read_loop(
    mut rd: SplitStream<WebSocketStream<TcpStream>>,
    tx: broadcast::Sender<Value>,
    received: Arc<AtomicU64>,
) -> String {
    loop {
        let msg = match rd.next().await {
            None | Some(Err(WsError::ConnectionClosed | WsError::AlreadyClosed)) => {
                break "rosbridge closed the connection".to_string();
            }
            Some(Err(WsError::Capacity(e))) => break format!("message too long: {e}"),
            // The server dropped the TCP socket without a close frame.
            Some(Err(WsError::Protocol(ProtocolError::ResetWithoutClosingHandshake))) => {
                break "rosbridge closed the connection".to_string();
            }
            Some(Err(e)) => break format!("connection lost: {e}"),
            Some(Ok(m)) => m,
        };
        match msg {
            Message::Text(t) => {
                if let Ok(v) = serde_json::from_str::<Value>(t.as_str()) {
                    received.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.send(v);
                }
            }
            Message::Close(c) => {
                let (code, why) = match c {
                    Some(f) => (Some(u16::from(f.code)), f.reason.to_string()),
                    None => (None, String::new()),
                };
                break format!("rosbridge closed the WebSocket (code {code:?} {why})");
            }
            Message::Binary(_) | Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => {}
        }
    }
}
