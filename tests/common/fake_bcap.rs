//! An in-process fake b-CAP controller for tests and manual runs
//! (`cargo run --release --example fake_bcap -- --port 5007`): a TCP server speaking the
//! wire format of `qwengrasp::arm::bcap::codec`, answering with handles, sending an interim
//! `S_EXECUTING` reply before the final reply of each Robot_Move and holding that final
//! reply for a configurable move duration (a Robot_Halt ends it early with `E_ABORT`).
//! Records every packet it receives. Knobs: fail a function (or one Robot_Execute
//! command) with an error code, drop the connection on the k-th move.
//!
//! Shared by the tests (`#[path = "common/fake_bcap.rs"] mod fake_bcap;`) and
//! `examples/fake_bcap.rs`; not part of the library.

#![allow(dead_code)]

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, mpsc};
use tokio::task::JoinHandle;

use qwengrasp::arm::bcap::codec::{E_ABORT, E_FAIL, Packet, S_EXECUTING, S_OK, Variant, func};

/// Handles the fake gives out.
pub const CONTROLLER_HANDLE: i32 = 0x0C01;
pub const ROBOT_HANDLE: i32 = 0x0A01;
/// Variable handles start here.
pub const FIRST_VARIABLE_HANDLE: i32 = 0x0B01;

/// Reply with `code` to `function` (and, when `command` is set, only to a Robot_Execute
/// of that command).
#[derive(Debug, Clone, PartialEq)]
pub struct FailRule {
    pub function: i32,
    pub command: Option<String>,
    pub code: i32,
}

/// Called with every received packet (the example prints it).
pub type PacketHook = Arc<dyn Fn(&Packet) + Send + Sync>;

#[derive(Clone)]
pub struct FakeConfig {
    /// How long each Robot_Move takes before its final reply.
    pub move_duration: Duration,
    pub fail: Vec<FailRule>,
    /// Drop the connection when the k-th Robot_Move (1-based) arrives, after its
    /// interim reply.
    pub drop_on_move: Option<usize>,
    /// The value of the robot variable `@TYPE_NAME`.
    pub type_name: String,
    pub on_packet: Option<PacketHook>,
    /// What `Robot_Execute(robot, "GetToolDef", N)` answers for tool N (a
    /// `"P(x, y, z, rx, ry, rz)"` string); a tool not listed answers EMPTY.
    pub tool_defs: Vec<(i32, String)>,
    /// The arm's joints at start, degrees (what `CurJnt` answers until a `J(...)` move
    /// ends; then that move's target). Default: the COBOTTA's home.
    pub joints_deg: Vec<f64>,
}

/// The home pose of a built-in arm file, degrees (the fake's `joints_deg`).
pub fn home_deg(model: &str) -> Vec<f64> {
    qwengrasp::arm::ArmModel::builtin(model)
        .expect("a built-in arm")
        .home_rad
        .iter()
        .map(|q| q.to_degrees())
        .collect()
}

/// The joints of a `"J(j1, .., jn)"` position, degrees.
fn parse_j(s: &str) -> Option<Vec<f64>> {
    let inner = s.trim().strip_prefix('J')?.trim();
    let inner = inner.strip_prefix('(')?.strip_suffix(')')?;
    inner.split(',').map(|t| t.trim().parse().ok()).collect()
}

impl Default for FakeConfig {
    fn default() -> Self {
        FakeConfig {
            move_duration: Duration::from_millis(20),
            fail: Vec::new(),
            drop_on_move: None,
            type_name: "COBOTTA".into(),
            on_packet: None,
            tool_defs: Vec::new(),
            joints_deg: home_deg("cobotta"),
        }
    }
}

impl std::fmt::Debug for FakeConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeConfig")
            .field("move_duration", &self.move_duration)
            .field("fail", &self.fail)
            .field("drop_on_move", &self.drop_on_move)
            .field("type_name", &self.type_name)
            .finish_non_exhaustive()
    }
}

/// One received packet and how many moves were pending (final reply not yet sent)
/// when it arrived.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    pub packet: Packet,
    pub moves_pending: usize,
}

#[derive(Default)]
struct State {
    received: Vec<Received>,
    moves_seen: usize,
    next_var: i32,
    /// handle -> (name, value)
    vars: HashMap<i32, (String, Variant)>,
    /// The arm's joints, degrees (`CurJnt`); `None` until the first read or move.
    joints_deg: Option<Vec<f64>>,
}

/// A running fake controller; stops when dropped, closing the connections it serves
/// (as a controller that powers off would).
pub struct FakeController {
    addr: SocketAddr,
    state: Arc<Mutex<State>>,
    task: JoinHandle<()>,
    conns: Arc<Mutex<Vec<JoinHandle<()>>>>,
}

impl Drop for FakeController {
    fn drop(&mut self) {
        self.task.abort();
        for c in self.conns.lock().expect("fake conns").drain(..) {
            c.abort();
        }
    }
}

impl FakeController {
    /// Listens on 127.0.0.1 with a free port.
    pub async fn start(config: FakeConfig) -> std::io::Result<FakeController> {
        Self::bind("127.0.0.1:0", config).await
    }

    /// Listens on `addr` (connections are served one after another, each on its own task).
    pub async fn bind(addr: &str, config: FakeConfig) -> std::io::Result<FakeController> {
        let listener = TcpListener::bind(addr).await?;
        let addr = listener.local_addr()?;
        let state = Arc::new(Mutex::new(State {
            next_var: FIRST_VARIABLE_HANDLE,
            ..State::default()
        }));
        let st = state.clone();
        let conns = Arc::new(Mutex::new(Vec::new()));
        let served = conns.clone();
        let task = tokio::spawn(async move {
            while let Ok((sock, _)) = listener.accept().await {
                let _ = sock.set_nodelay(true);
                let mut c = served.lock().expect("fake conns");
                c.push(tokio::spawn(serve(sock, config.clone(), st.clone())));
                c.retain(|c: &JoinHandle<()>| !c.is_finished());
            }
        });
        Ok(FakeController {
            addr,
            state,
            task,
            conns,
        })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Every received packet, in order.
    pub fn received(&self) -> Vec<Received> {
        self.state.lock().expect("fake state").received.clone()
    }

    /// The function ids received, in order.
    pub fn function_ids(&self) -> Vec<i32> {
        self.received().iter().map(|r| r.packet.id).collect()
    }

    /// Received packets as readable lines.
    pub fn commands(&self) -> Vec<String> {
        self.received()
            .iter()
            .map(|r| r.packet.describe_request())
            .collect()
    }

    /// The current value of a variable by name (`@LOCK`), if it was put.
    pub fn variable(&self, name: &str) -> Option<Variant> {
        let st = self.state.lock().expect("fake state");
        st.vars
            .values()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.clone())
    }
}

fn reply(serial: u16, id: i32, args: Vec<Variant>) -> Vec<u8> {
    Packet {
        serial,
        version: 0,
        id,
        args,
    }
    .encode()
}

async fn serve(sock: TcpStream, cfg: FakeConfig, state: Arc<Mutex<State>>) {
    let (mut rd, mut wr) = sock.into_split();
    let (tx, mut rx) = mpsc::unbounded_channel::<Vec<u8>>();
    let writer = tokio::spawn(async move {
        while let Some(b) = rx.recv().await {
            if wr.write_all(&b).await.is_err() {
                break;
            }
        }
    });
    let pending = Arc::new(AtomicUsize::new(0));
    let halt = Arc::new(Notify::new());
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let mut movers = Vec::new();
    'conn: loop {
        loop {
            let p = match Packet::decode(&buf) {
                Ok(Some((p, used))) => {
                    buf.drain(..used);
                    p
                }
                Ok(None) => break,
                Err(_) => break 'conn,
            };
            if let Some(hook) = &cfg.on_packet {
                hook(&p);
            }
            let move_index = {
                let mut st = state.lock().expect("fake state");
                st.received.push(Received {
                    packet: p.clone(),
                    moves_pending: pending.load(Ordering::SeqCst),
                });
                if p.id == func::ROBOT_MOVE {
                    st.moves_seen += 1;
                    Some(st.moves_seen)
                } else {
                    None
                }
            };
            let command = p.args.get(1).and_then(Variant::as_str);
            if let Some(rule) = cfg.fail.iter().find(|r| {
                r.function == p.id && r.command.as_deref().is_none_or(|c| command == Some(c))
            }) {
                let _ = tx.send(reply(p.serial, rule.code, vec![]));
                continue;
            }
            match p.id {
                func::ROBOT_MOVE => {
                    let _ = tx.send(reply(p.serial, S_EXECUTING, vec![]));
                    if move_index.is_some() && move_index == cfg.drop_on_move {
                        break 'conn;
                    }
                    pending.fetch_add(1, Ordering::SeqCst);
                    let (tx, pending, halt, dur, serial) = (
                        tx.clone(),
                        pending.clone(),
                        halt.clone(),
                        cfg.move_duration,
                        p.serial,
                    );
                    let target = p.args.get(2).and_then(Variant::as_str).and_then(parse_j);
                    let st_move = state.clone();
                    movers.push(tokio::spawn(async move {
                        let code = tokio::select! {
                            _ = tokio::time::sleep(dur) => S_OK,
                            _ = halt.notified() => E_ABORT,
                        };
                        if code == S_OK && target.is_some() {
                            st_move.lock().expect("fake state").joints_deg = target;
                        }
                        pending.fetch_sub(1, Ordering::SeqCst);
                        let _ = tx.send(reply(serial, code, vec![]));
                    }));
                }
                func::ROBOT_HALT => {
                    halt.notify_waiters();
                    let _ = tx.send(reply(p.serial, S_OK, vec![]));
                }
                func::CONTROLLER_CONNECT => {
                    let _ = tx.send(reply(p.serial, S_OK, vec![Variant::I4(CONTROLLER_HANDLE)]));
                }
                func::CONTROLLER_GET_ROBOT => {
                    let _ = tx.send(reply(p.serial, S_OK, vec![Variant::I4(ROBOT_HANDLE)]));
                }
                func::ROBOT_GET_VARIABLE | func::CONTROLLER_GET_VARIABLE => {
                    let name = command.unwrap_or_default().to_string();
                    let h = {
                        let mut st = state.lock().expect("fake state");
                        let h = st.next_var;
                        st.next_var += 1;
                        let value = if name.eq_ignore_ascii_case("@TYPE_NAME") {
                            Variant::Bstr(cfg.type_name.clone())
                        } else {
                            Variant::Empty
                        };
                        st.vars.insert(h, (name, value));
                        h
                    };
                    let _ = tx.send(reply(p.serial, S_OK, vec![Variant::I4(h)]));
                }
                func::VARIABLE_GET_VALUE => {
                    let h = p.args.first().and_then(Variant::as_i32).unwrap_or(-1);
                    let v = state
                        .lock()
                        .expect("fake state")
                        .vars
                        .get(&h)
                        .map(|v| v.1.clone());
                    let _ = tx.send(match v {
                        Some(v) => reply(p.serial, S_OK, vec![v]),
                        None => reply(p.serial, E_FAIL, vec![]),
                    });
                }
                func::VARIABLE_PUT_VALUE => {
                    let h = p.args.first().and_then(Variant::as_i32).unwrap_or(-1);
                    let mut st = state.lock().expect("fake state");
                    let ok = match (st.vars.get_mut(&h), p.args.get(1)) {
                        (Some(slot), Some(v)) => {
                            slot.1 = v.clone();
                            true
                        }
                        _ => false,
                    };
                    drop(st);
                    let code = if ok { S_OK } else { E_FAIL };
                    let _ = tx.send(reply(p.serial, code, vec![]));
                }
                func::ROBOT_EXECUTE => {
                    let def = match (p.args.get(1).and_then(Variant::as_str), p.args.get(2)) {
                        (Some("GetToolDef"), Some(Variant::I4(n))) => cfg
                            .tool_defs
                            .iter()
                            .find(|(t, _)| t == n)
                            .map(|(_, d)| Variant::Bstr(d.clone())),
                        // RC8 answers 8 doubles, the unused axes 0.
                        (Some("CurJnt"), _) => {
                            let mut st = state.lock().expect("fake state");
                            let mut j = st
                                .joints_deg
                                .get_or_insert_with(|| cfg.joints_deg.clone())
                                .clone();
                            j.resize(8, 0.0);
                            Some(Variant::ArrayR8(j))
                        }
                        _ => None,
                    };
                    let _ = tx.send(reply(p.serial, S_OK, vec![def.unwrap_or(Variant::Empty)]));
                }
                _ => {
                    let _ = tx.send(reply(p.serial, S_OK, vec![]));
                }
            }
        }
        match rd.read(&mut chunk).await {
            Ok(0) | Err(_) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
    for m in movers {
        m.abort();
    }
    // Give queued replies (an interim reply before a drop) a moment to go out.
    drop(tx);
    let _ = tokio::time::timeout(Duration::from_millis(200), writer).await;
}
