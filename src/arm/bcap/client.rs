//! A b-CAP client over TCP: serial numbers, replies matched by serial (several requests
//! may be in flight on the one connection, so a Robot_Halt can overtake a pending
//! Robot_Move), interim `S_EXECUTING` replies skipped, a timeout per call, and a log of
//! every command sent.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::Isometry3;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::sync::mpsc::UnboundedSender;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

use super::codec::{DecodeError, Packet, Variant, function_name};

/// Why a call did not succeed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BcapError {
    #[error("cannot connect to {addr}: {reason}")]
    Connect { addr: String, reason: String },
    #[error("connection lost: {0}")]
    ConnectionLost(String),
    #[error("{function}: no reply within {after:?}")]
    Timeout { function: String, after: Duration },
    /// The controller answered with a negative HRESULT.
    #[error("{function} failed with 0x{:08X}", *code as u32)]
    Remote { function: String, code: i32 },
    #[error("bad reply: {0}")]
    Decode(#[from] DecodeError),
    #[error("unexpected reply to {function}: {detail}")]
    Unexpected { function: String, detail: String },
}

/// One command as sent, for the operator's log.
#[derive(Debug, Clone, PartialEq)]
pub struct SentCommand {
    pub serial: u16,
    pub function: i32,
    /// The arguments as sent.
    pub args: Vec<Variant>,
    /// Readable form: `Robot_Move(2, 2, "P(250, 0, 150, 180, 0, 90)", "")`.
    pub text: String,
    /// The plan's TCP pose (base frame, metres) when the command is a move.
    pub pose_m: Option<Isometry3<f64>>,
}

type Reply = Result<Packet, BcapError>;

#[derive(Default)]
struct Pending {
    waiting: HashMap<u16, oneshot::Sender<Reply>>,
    /// Set once the connection is gone: why.
    closed: Option<String>,
}

/// A connected b-CAP client.
pub struct BcapClient {
    writer: tokio::sync::Mutex<OwnedWriteHalf>,
    pending: Arc<Mutex<Pending>>,
    serial: Mutex<u16>,
    log: Mutex<Vec<SentCommand>>,
    log_tx: Option<UnboundedSender<SentCommand>>,
    timeout: Duration,
    reader: JoinHandle<()>,
}

impl std::fmt::Debug for BcapClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BcapClient")
            .field("timeout", &self.timeout)
            .finish_non_exhaustive()
    }
}

impl Drop for BcapClient {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

/// A request on its way; await [`InFlight::reply`].
pub struct InFlight {
    function: i32,
    rx: oneshot::Receiver<Reply>,
}

impl InFlight {
    /// The final reply's return values, or why not (`timeout` from now).
    pub async fn reply(self, timeout: Duration) -> Result<Vec<Variant>, BcapError> {
        let function = function_name(self.function);
        match tokio::time::timeout(timeout, self.rx).await {
            Err(_) => Err(BcapError::Timeout {
                function,
                after: timeout,
            }),
            Ok(Err(_)) => Err(BcapError::ConnectionLost("reader stopped".into())),
            Ok(Ok(Err(e))) => Err(e),
            Ok(Ok(Ok(p))) if p.is_error() => Err(BcapError::Remote {
                function,
                code: p.id,
            }),
            Ok(Ok(Ok(p))) => Ok(p.args),
        }
    }
}

impl BcapClient {
    /// Connects to `addr` (`host:port`) within `timeout`; `timeout` is also the default
    /// per-call timeout. `log_tx` receives a copy of every command sent.
    pub async fn connect(
        addr: &str,
        timeout: Duration,
        log_tx: Option<UnboundedSender<SentCommand>>,
    ) -> Result<BcapClient, BcapError> {
        let err = |reason: String| BcapError::Connect {
            addr: addr.to_string(),
            reason,
        };
        let stream = tokio::time::timeout(timeout, TcpStream::connect(addr))
            .await
            .map_err(|_| err(format!("no answer within {timeout:?}")))?
            .map_err(|e| err(e.to_string()))?;
        let _ = stream.set_nodelay(true);
        let (mut rd, wr) = stream.into_split();
        let pending = Arc::new(Mutex::new(Pending::default()));
        let p2 = pending.clone();
        let reader = tokio::spawn(async move {
            let mut buf = Vec::<u8>::new();
            let mut chunk = [0u8; 4096];
            let why = 'read: loop {
                loop {
                    match Packet::decode(&buf) {
                        Ok(None) => break,
                        Ok(Some((p, used))) => {
                            buf.drain(..used);
                            if p.is_interim() {
                                continue;
                            }
                            let tx = p2.lock().expect("pending").waiting.remove(&p.serial);
                            if let Some(tx) = tx {
                                let _ = tx.send(Ok(p));
                            }
                        }
                        Err(e) => break 'read format!("undecodable reply: {e}"),
                    }
                }
                match rd.read(&mut chunk).await {
                    Ok(0) => break "closed by the controller".to_string(),
                    Ok(n) => buf.extend_from_slice(&chunk[..n]),
                    Err(e) => break e.to_string(),
                }
            };
            let mut p = p2.lock().expect("pending");
            p.closed = Some(why.clone());
            for (_, tx) in p.waiting.drain() {
                let _ = tx.send(Err(BcapError::ConnectionLost(why.clone())));
            }
        });
        Ok(BcapClient {
            writer: tokio::sync::Mutex::new(wr),
            pending,
            serial: Mutex::new(1),
            log: Mutex::new(Vec::new()),
            log_tx,
            timeout,
            reader,
        })
    }

    /// Why the connection is gone, if it is.
    pub fn closed(&self) -> Option<String> {
        self.pending.lock().expect("pending").closed.clone()
    }

    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Every command sent so far, in order.
    pub fn sent(&self) -> Vec<SentCommand> {
        self.log.lock().expect("log").clone()
    }

    /// Sends a request and returns at once; its reply is awaited separately, so other
    /// requests (a halt) can be sent meanwhile. `pose_m` is logged with the command.
    pub async fn start(
        &self,
        function: i32,
        args: Vec<Variant>,
        pose_m: Option<Isometry3<f64>>,
    ) -> Result<InFlight, BcapError> {
        // Serials as in DENSO's client: 1 ... 0xFFFF, then 1 again.
        let serial = {
            let mut s = self.serial.lock().expect("serial");
            let v = *s;
            *s = if v == u16::MAX { 1 } else { v + 1 };
            v
        };
        let packet = Packet::request(serial, function, args);
        let (tx, rx) = oneshot::channel();
        {
            let mut p = self.pending.lock().expect("pending");
            if let Some(why) = &p.closed {
                return Err(BcapError::ConnectionLost(why.clone()));
            }
            p.waiting.insert(serial, tx);
        }
        let cmd = SentCommand {
            serial,
            function,
            text: packet.describe_request(),
            args: packet.args.clone(),
            pose_m,
        };
        let bytes = packet.encode();
        let written = {
            let mut w = self.writer.lock().await;
            tokio::time::timeout(self.timeout, w.write_all(&bytes)).await
        };
        let fail = match written {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(BcapError::ConnectionLost(e.to_string())),
            Err(_) => Some(BcapError::Timeout {
                function: function_name(function),
                after: self.timeout,
            }),
        };
        if let Some(e) = fail {
            self.pending
                .lock()
                .expect("pending")
                .waiting
                .remove(&serial);
            return Err(e);
        }
        self.log.lock().expect("log").push(cmd.clone());
        if let Some(tx) = &self.log_tx {
            let _ = tx.send(cmd);
        }
        Ok(InFlight { function, rx })
    }

    /// Request and final reply with the default timeout.
    pub async fn call(&self, function: i32, args: Vec<Variant>) -> Result<Vec<Variant>, BcapError> {
        self.start(function, args, None)
            .await?
            .reply(self.timeout)
            .await
    }

    /// The first return value as a handle (VT_I4).
    pub async fn call_handle(&self, function: i32, args: Vec<Variant>) -> Result<i32, BcapError> {
        let ret = self.call(function, args).await?;
        ret.first()
            .and_then(Variant::as_i32)
            .ok_or_else(|| BcapError::Unexpected {
                function: function_name(function),
                detail: format!("expected a VT_I4 handle, got {ret:?}"),
            })
    }
}
