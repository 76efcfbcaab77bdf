//! The one rosbridge WebSocket client, shared by the arm backend ([`super::RosbridgeArm`])
//! and the camera (`src/camera`): it opens `ws://host:port/path` with the [`ws`]
//! framing, runs a reader task that answers pings and broadcasts every JSON text message,
//! and sends JSON ops. The connection is a [`Link`], so its state and loss are reported
//! as the other real-arm links report theirs.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use serde_json::Value;
use tokio::net::TcpStream;
use tokio::sync::broadcast;

use super::ws;
use crate::arm::session::{self, Link, SharedWriter};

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

/// An open rosbridge connection: the link and the server's handshake head.
pub struct Opened {
    pub link: Link<Value>,
    /// The HTTP head of the server's 101 answer (its `Server` header names it).
    pub handshake: String,
}

/// Opens the WebSocket within `timeout` ("timed out" past it); `received` counts the
/// JSON messages read from then on.
pub async fn open(
    ep: &Endpoint,
    timeout: Duration,
    received: Arc<AtomicU64>,
) -> Result<Opened, String> {
    let fut = async {
        let mut s = TcpStream::connect((ep.host.as_str(), ep.port))
            .await
            .map_err(|e| format!("{e}"))?;
        let _ = s.set_nodelay(true);
        let head = ws::client_handshake(&mut s, &ep.host, ep.port, &ep.path).await?;
        Ok::<_, String>((s, head))
    };
    let (stream, handshake) = tokio::time::timeout(timeout, fut)
        .await
        .map_err(|_| "timed out".to_string())??;
    let (rd, wr) = stream.into_split();
    received.store(0, Ordering::Relaxed);
    let (link, _) = Link::spawn(wr, |writer, tx| read_loop(rd, writer, tx, received));
    Ok(Opened { link, handshake })
}

/// Sends one JSON op as a text frame.
pub async fn send(link: &Link<Value>, v: &Value) -> Result<(), String> {
    link.send_bytes(&ws::client_frame(ws::OP_TEXT, v.to_string().as_bytes()))
        .await
}

/// Sends a close frame (1000, normal); the socket closes when the link is dropped.
pub async fn close(link: &Link<Value>) {
    let _ = session::write_flushed(
        link.writer(),
        &ws::client_frame(ws::OP_CLOSE, &1000u16.to_be_bytes()),
    )
    .await;
}

/// The `Server` header of a handshake head.
pub fn server_name(handshake: &str) -> Option<&str> {
    ws::header(handshake, "server")
}

/// Reads frames until the WebSocket fails or closes, answering pings and broadcasting
/// each JSON text message; returns why it stopped.
async fn read_loop(
    mut rd: tokio::net::tcp::OwnedReadHalf,
    writer: SharedWriter,
    tx: broadcast::Sender<Value>,
    received: Arc<AtomicU64>,
) -> String {
    let mut partial: Vec<u8> = Vec::new();
    let mut partial_op = 0u8;
    loop {
        let f = match ws::read_frame(&mut rd).await {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                break "rosbridge closed the connection".to_string();
            }
            Err(e) => break format!("connection lost: {e}"),
        };
        match f.opcode {
            ws::OP_PING => {
                let _ = session::write_flushed(&writer, &ws::client_frame(ws::OP_PONG, &f.payload))
                    .await;
            }
            ws::OP_PONG => {}
            ws::OP_CLOSE => {
                let _ =
                    session::write_flushed(&writer, &ws::client_frame(ws::OP_CLOSE, &f.payload))
                        .await;
                let code = (f.payload.len() >= 2)
                    .then(|| u16::from_be_bytes([f.payload[0], f.payload[1]]));
                let why = String::from_utf8_lossy(f.payload.get(2..).unwrap_or(&[])).into_owned();
                break format!("rosbridge closed the WebSocket (code {code:?} {why})");
            }
            ws::OP_TEXT | ws::OP_BINARY | ws::OP_CONT => {
                if f.opcode != ws::OP_CONT {
                    partial.clear();
                    partial_op = f.opcode;
                }
                partial.extend_from_slice(&f.payload);
                if partial.len() > ws::MAX_MESSAGE {
                    break "message too long".to_string();
                }
                if f.fin {
                    let data = std::mem::take(&mut partial);
                    if partial_op == ws::OP_TEXT
                        && let Ok(v) = serde_json::from_slice::<Value>(&data)
                    {
                        received.fetch_add(1, Ordering::Relaxed);
                        let _ = tx.send(v);
                    }
                }
            }
            op => break format!("unknown WebSocket opcode {op}"),
        }
    }
}
