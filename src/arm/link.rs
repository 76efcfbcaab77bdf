//! What the real-arm backends (`urscript`, `rosbridge`, `bcap`) share, so that none of
//! them borrows another's types:
//!
//! * [`Link`]: one open connection to a controller: the write half (a TCP write half,
//!   or for rosbridge a WebSocket sink), the messages its reader task broadcasts, and
//!   why it was lost. Dropping the last handle stops the reader task.
//! * [`LinkSlot`]: the backend's current link, and its [`ConnectionState`].
//! * [`CommandLog`] / [`SentCommand`]: what was sent, for the UI's log.
//! * [`ControllerInfo`]: what a connection check learned.
//! * [`admit`] / [`validated`]: the gate before anything is sent (an open session and a
//!   plan that passes [`ArmBackend::validate`]: workspace box, arm model, delivery);
//!   [`fail`] and [`report_halt`]: the events every backend reports the same way.

use std::fmt;
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use nalgebra::Isometry3;
use tokio::io::AsyncWriteExt;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use super::{ArmBackend, ArmError, ArmEvent, MotionPlan};

/// One command sent to a controller, for the UI's log.
#[derive(Debug, Clone, PartialEq)]
pub struct SentCommand {
    pub at: SystemTime,
    /// "grasp program", "stop", "publish /qwengrasp/grasp_pose", ...
    pub label: String,
    /// The poses the command carries (base frame), with their step names.
    pub poses: Vec<(String, Isometry3<f64>)>,
    /// The exact text sent (script or JSON).
    pub text: String,
}

/// Every command sent, oldest first.
#[derive(Debug, Default)]
pub struct CommandLog(Mutex<Vec<SentCommand>>);

impl CommandLog {
    pub fn record(
        &self,
        label: impl Into<String>,
        poses: Vec<(String, Isometry3<f64>)>,
        text: impl Into<String>,
    ) {
        self.0.lock().expect("log").push(SentCommand {
            at: SystemTime::now(),
            label: label.into(),
            poses,
            text: text.into(),
        });
    }

    pub fn all(&self) -> Vec<SentCommand> {
        self.0.lock().expect("log").clone()
    }
}

/// What a connection check learned about a controller.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ControllerInfo {
    /// "urscript", "rosbridge".
    pub backend: String,
    /// `host:port` or the WebSocket URL.
    pub address: String,
    /// The controller's identity (software version, server name), when it said.
    pub identity: Option<String>,
    /// The controller's state (robot mode, e-stop, program running), when it said.
    pub state: Option<String>,
    /// Further remarks (packet counts, what was not reported).
    pub notes: Vec<String>,
}

impl fmt::Display for ControllerInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at {}", self.backend, self.address)?;
        match &self.identity {
            Some(i) => write!(f, ": {i}")?,
            None => write!(f, ": identity not reported")?,
        }
        if let Some(s) = &self.state {
            write!(f, "; {s}")?;
        }
        for n in &self.notes {
            write!(f, "; {n}")?;
        }
        Ok(())
    }
}

/// The session with a controller as the terminal sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConnectionState {
    /// Never opened, or closed on purpose.
    NotConnected,
    Open,
    /// Opened, then lost: why.
    Lost(String),
}

impl ConnectionState {
    /// [`ArmBackend::connection_state`]'s answer: `Err` says why not open.
    pub fn into_result(self) -> Result<(), LinkError> {
        match self {
            ConnectionState::NotConnected => Err(LinkError::NotConnected),
            ConnectionState::Lost(why) => Err(LinkError::Lost(why)),
            ConnectionState::Open => Ok(()),
        }
    }
}

/// Why a link to an arm (or a rosbridge server) cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    #[error("not connected")]
    NotConnected,
    /// Opened, then lost: why.
    #[error("{0}")]
    Lost(String),
    /// The server did not answer within the connect time.
    #[error("timed out")]
    TimedOut,
    /// The TCP connection or the WebSocket handshake failed.
    #[error("{0}")]
    Connect(String),
    #[error("send failed: {0}")]
    Send(String),
}

/// The write half `W`, shared by the link and its reader task.
pub type SharedWriter<W = OwnedWriteHalf> = Arc<tokio::sync::Mutex<W>>;

/// Writes `bytes` and flushes.
pub async fn write_flushed(
    w: &tokio::sync::Mutex<OwnedWriteHalf>,
    bytes: &[u8],
) -> Result<(), LinkError> {
    let mut w = w.lock().await;
    w.write_all(bytes)
        .await
        .map_err(|e| LinkError::Send(e.to_string()))?;
    w.flush().await.map_err(|e| LinkError::Send(e.to_string()))
}

/// One open connection: the writer, the messages `M` the reader task broadcasts, and
/// `closed`, cancelled when the reader task ends (the reason in [`Link::lost_reason`]).
pub struct Link<M, W = OwnedWriteHalf> {
    writer: SharedWriter<W>,
    incoming: broadcast::Sender<M>,
    closed: CancellationToken,
    lost: Arc<Mutex<Option<String>>>,
    reader: JoinHandle<()>,
}

impl<M, W> Drop for Link<M, W> {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

impl<M: Clone + Send + 'static, W> Link<M, W> {
    /// Spawns the reader task `read(writer, sender)`: it broadcasts what it reads and
    /// returns why it stopped, which closes the link. The receiver is subscribed before
    /// the task starts, so it misses nothing.
    pub fn spawn<F, R>(wr: W, read: F) -> (Link<M, W>, broadcast::Receiver<M>)
    where
        F: FnOnce(SharedWriter<W>, broadcast::Sender<M>) -> R,
        R: Future<Output = String> + Send + 'static,
    {
        let writer = Arc::new(tokio::sync::Mutex::new(wr));
        let (tx, rx) = broadcast::channel(256);
        let closed = CancellationToken::new();
        let lost = Arc::new(Mutex::new(None));
        let reading = read(writer.clone(), tx.clone());
        let (on_close, why) = (closed.clone(), lost.clone());
        let reader = tokio::spawn(async move {
            let reason = reading.await;
            *why.lock().expect("lost") = Some(reason);
            on_close.cancel();
        });
        let link = Link {
            writer,
            incoming: tx,
            closed,
            lost,
            reader,
        };
        (link, rx)
    }
}

impl<M, W> Link<M, W> {
    pub fn subscribe(&self) -> broadcast::Receiver<M> {
        self.incoming.subscribe()
    }

    /// Cancelled when the connection is lost.
    pub fn closed(&self) -> &CancellationToken {
        &self.closed
    }

    pub fn lost_reason(&self) -> String {
        self.lost
            .lock()
            .expect("lost")
            .clone()
            .unwrap_or_else(|| "connection closed".into())
    }

    /// The writer unless the link is lost (then why).
    pub fn open_writer(&self) -> Result<&tokio::sync::Mutex<W>, LinkError> {
        if self.closed.is_cancelled() {
            return Err(LinkError::Lost(self.lost_reason()));
        }
        Ok(&self.writer)
    }

    /// The writer, for a last message on a link being closed.
    pub fn writer(&self) -> &tokio::sync::Mutex<W> {
        &self.writer
    }
}

impl<M> Link<M> {
    /// Sends `bytes` unless the link is lost (then why).
    pub async fn send_bytes(&self, bytes: &[u8]) -> Result<(), LinkError> {
        write_flushed(self.open_writer()?, bytes).await
    }
}

/// A backend's current link (none, open or lost).
pub struct LinkSlot<M, W = OwnedWriteHalf>(Mutex<Option<Arc<Link<M, W>>>>);

impl<M, W> Default for LinkSlot<M, W> {
    fn default() -> Self {
        LinkSlot(Mutex::new(None))
    }
}

impl<M, W> LinkSlot<M, W> {
    /// The link when it is open.
    pub fn current(&self) -> Option<Arc<Link<M, W>>> {
        self.0
            .lock()
            .expect("conn")
            .as_ref()
            .filter(|c| !c.closed.is_cancelled())
            .cloned()
    }

    pub fn state(&self) -> ConnectionState {
        match self.0.lock().expect("conn").as_ref() {
            None => ConnectionState::NotConnected,
            Some(c) if c.closed.is_cancelled() => ConnectionState::Lost(c.lost_reason()),
            Some(_) => ConnectionState::Open,
        }
    }

    /// Replaces the link (dropping an old one).
    pub fn set(&self, link: Link<M, W>) {
        *self.0.lock().expect("conn") = Some(Arc::new(link));
    }

    /// Forgets the link and hands it over (to close it).
    pub fn take(&self) -> Option<Arc<Link<M, W>>> {
        self.0.lock().expect("conn").take()
    }
}

/// Reports `e` as [`ArmEvent::Failed`] and returns it.
pub fn fail<T>(events: &UnboundedSender<ArmEvent>, e: ArmError) -> Result<T, ArmError> {
    let _ = events.send(ArmEvent::Failed(e.to_string()));
    Err(e)
}

/// [`ArmBackend::validate`] (workspace box, arm model, this backend's delivery), a
/// refusal reported as [`ArmEvent::Failed`].
pub fn validated<A: ArmBackend + ?Sized>(
    arm: &A,
    plan: &MotionPlan,
    events: &UnboundedSender<ArmEvent>,
) -> Result<(), ArmError> {
    match arm.validate(plan) {
        Ok(()) => Ok(()),
        Err(e) => fail(events, e),
    }
}

/// The gate before anything is sent: the open link (else refused: "not connected to
/// `address`") and a [`validated`] plan; a refusal is reported as [`ArmEvent::Failed`].
pub fn admit<A: ArmBackend + ?Sized, M, W>(
    arm: &A,
    slot: &LinkSlot<M, W>,
    address: &str,
    plan: &MotionPlan,
    events: &UnboundedSender<ArmEvent>,
) -> Result<Arc<Link<M, W>>, ArmError> {
    let Some(link) = slot.current() else {
        return fail(
            events,
            ArmError::Refused(format!("not connected to {address}")),
        );
    };
    validated(arm, plan, events)?;
    Ok(link)
}

/// After a halt: [`ArmEvent::Halted`], then, when the stop did not go out, why; always
/// `Err(Halted)`.
pub fn report_halt<T>(
    events: &UnboundedSender<ArmEvent>,
    stop_sent: Result<(), LinkError>,
) -> Result<T, ArmError> {
    let _ = events.send(ArmEvent::Halted);
    if let Err(e) = stop_sent {
        let _ = events.send(ArmEvent::Failed(format!("stop not sent: {e}")));
    }
    Err(ArmError::Halted)
}

/// What `qwengrasp arm check` and [`ArmBackend::connect_and_identify`] do: the report
/// when connected, else `connect`.
pub async fn identify_or_connect(
    connected: bool,
    identify: impl FnOnce() -> ControllerInfo,
    connect: impl Future<Output = Result<ControllerInfo, ArmError>>,
) -> Result<ControllerInfo, ArmError> {
    if connected {
        Ok(identify())
    } else {
        connect.await
    }
}
