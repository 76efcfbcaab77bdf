//! The Rerun log: why a grasp was chosen, turn by turn, in 3D.
//!
//! One dedicated thread owns the [`rerun::RecordingStream`] (its time context is per
//! thread) and is fed by a channel, so the terminal's event loop only ever sends a
//! message: it never logs, flushes or waits on a sink. [`Viz::close`] bounds the wait at
//! exit, so a gRPC sink with no viewer behind it cannot hold the process.
//!
//! Entities (world = the robot base frame, z up: the scene's `camera_to_base`, else,
//! from a scene's first plan on, the base frame that plan was made in, the one its
//! confirm card shows, assumed from the table when nothing calibrates it; before that
//! plan, the camera frame; `world/frame` draws its axes, labelled with where it came
//! from):
//! `world/camera` (extrinsics) -> `world/camera/image` (pinhole) with `rgb`, `depth`
//! (metric) and `detections` (the verdict's boxes); `world/points` (coloured,
//! downsampled); `world/grasp/candidates` (gripper wireframes coloured by score);
//! `world/grasp/chosen`; `world/arm` (`links` at the waypoints, `path` of the TCP,
//! `current`: the sim arm as a confirmed motion runs);
//! `chat` (every turn, verdict, confirmation and halt). Timelines: `scene`, `turn`
//! (sequences) and rerun's own `log_time` (wall clock).

mod draw;
mod eye;

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender};
use std::time::Duration;

use image::RgbImage;
use nalgebra::{Isometry3, Point3};
use serde_json::Value;

use crate::objects::FoundObjects;
use crate::scene::Scene;
use crate::vlm::verdict::Verdict;

pub use draw::{ArmDrawing, GraspWire, PlanDrawing};

/// The viewer's default gRPC address (`rerun` listens there when started without
/// arguments).
pub const DEFAULT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Where the log goes: `--rerun off|spawn|connect[=URL]|save=FILE.rrd|auto`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunSink {
    Off,
    /// Start a viewer (`rerun` on PATH) and stream to it.
    Spawn,
    /// Stream to a running viewer at this gRPC URL.
    Connect(String),
    /// Write an `.rrd` file.
    Save(PathBuf),
    /// Connect when a viewer listens on the default port, else save to the session's
    /// `.rrd` in the state folder.
    Auto,
}

impl FromStr for RerunSink {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        match s {
            "off" | "none" => return Ok(RerunSink::Off),
            "spawn" => return Ok(RerunSink::Spawn),
            "connect" => return Ok(RerunSink::Connect(DEFAULT_URL.into())),
            "auto" => return Ok(RerunSink::Auto),
            _ => {}
        }
        if let Some(url) = s.strip_prefix("connect=") {
            let url = if url.contains("://") {
                url.to_string()
            } else {
                // HOST:PORT
                format!("rerun+http://{url}/proxy")
            };
            return Ok(RerunSink::Connect(url));
        }
        if let Some(p) = s.strip_prefix("save=") {
            if p.is_empty() {
                return Err("save= needs a file name (save=session.rrd)".into());
            }
            return Ok(RerunSink::Save(PathBuf::from(p)));
        }
        Err(format!(
            "'{s}' is not a Rerun sink: use off, spawn, connect, connect=URL, save=FILE.rrd or auto"
        ))
    }
}

impl std::fmt::Display for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RerunSink::Off => f.write_str("off"),
            RerunSink::Spawn => f.write_str("spawn"),
            RerunSink::Connect(url) => write!(f, "connect={url}"),
            RerunSink::Save(p) => write!(f, "save={}", p.display()),
            RerunSink::Auto => f.write_str("auto"),
        }
    }
}

/// `[tui] rerun = "..."`: read into a sink with the config, so a bad one is reported
/// with the file.
impl serde::Serialize for RerunSink {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> serde::Deserialize<'de> for RerunSink {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Why the log could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error(
        "cannot start the Rerun viewer: {0} (install it with `pip install rerun-sdk==0.36.3`, which provides the `rerun` command, or use --rerun save=FILE.rrd)"
    )]
    Spawn(String),
    #[error("cannot use the Rerun viewer address '{url}': {why}")]
    Url { url: String, why: String },
    #[error("cannot write the Rerun recording {path}: {why}")]
    Save { path: PathBuf, why: String },
}

enum Msg {
    Scene {
        index: usize,
        scene: Arc<Scene>,
        color: Arc<RgbImage>,
    },
    Marks(Arc<FoundObjects>),
    Turn {
        turn: u64,
        instruction: String,
    },
    Verdict {
        turn: u64,
        verdict: Verdict,
    },
    Plan {
        turn: u64,
        drawing: Box<PlanDrawing>,
    },
    /// The sim arm reached (started towards) step `name`: its links, base frame.
    ArmStep {
        turn: u64,
        name: String,
        links_base_m: Vec<Point3<f64>>,
    },
    Chat(Value),
    LiftCheck(u64, Box<LiftCheckLog>),
    /// Flush (bounded by the duration), drop the stream, then answer.
    Close(Duration, Sender<()>),
}

/// What the viewer shows of a check after a lift: the frame planned on, the frame
/// after the lift, the target's box and the verdict (`lifted`: `None` when it could
/// not tell).
#[derive(Debug, Clone)]
pub struct LiftCheckLog {
    pub before: Arc<Scene>,
    pub after: Arc<Scene>,
    pub bbox: crate::scene::PixelBox,
    pub verdict: String,
    pub lifted: Option<bool>,
}

/// A handle on the log thread; cheap to clone (tasks get their own). `Viz::off()` does
/// nothing at all.
#[derive(Clone)]
pub struct Viz {
    tx: Option<Sender<Msg>>,
    label: String,
}

impl Viz {
    /// No log: every call returns at once.
    pub fn off() -> Viz {
        Viz {
            tx: None,
            label: "off".into(),
        }
    }

    /// Opens the sink and starts the log thread. `auto_save`: the `.rrd` to write when
    /// `Auto` finds no viewer.
    pub fn open(sink: &RerunSink, auto_save: impl FnOnce() -> PathBuf) -> Result<Viz, VizError> {
        // The layout is sent by hand once the stream is open (see `eye`).
        let builder = rerun::RecordingStreamBuilder::new(eye::APP);
        let (rec, label) = match sink {
            RerunSink::Off => return Ok(Viz::off()),
            RerunSink::Spawn => {
                let rec = builder.spawn().map_err(|e| {
                    let e = e.to_string();
                    // The SDK's own text spans many lines and quotes all of PATH.
                    VizError::Spawn(if e.contains("Failed to find Rerun Viewer executable") {
                        "no `rerun` on PATH".to_string()
                    } else {
                        e.lines().next().unwrap_or("unknown error").to_string()
                    })
                })?;
                (rec, "spawned viewer".to_string())
            }
            RerunSink::Connect(url) => connect(builder, url)?,
            RerunSink::Save(path) => save(builder, path)?,
            RerunSink::Auto => {
                if viewer_listening(Duration::from_millis(150)) {
                    connect(builder, DEFAULT_URL)?
                } else {
                    let path = auto_save();
                    if let Some(dir) = path.parent() {
                        std::fs::create_dir_all(dir).map_err(|e| VizError::Save {
                            path: path.clone(),
                            why: e.to_string(),
                        })?;
                    }
                    save(builder, &path)?
                }
            }
        };
        let eye = eye::send_layout(&rec, &layout());
        let (tx, rx) = mpsc::channel();
        std::thread::Builder::new()
            .name("rerun-log".into())
            .spawn(move || run(rec, eye, rx))
            .map_err(|e| VizError::Save {
                path: PathBuf::new(),
                why: format!("cannot start the log thread: {e}"),
            })?;
        Ok(Viz {
            tx: Some(tx),
            label,
        })
    }

    pub fn is_on(&self) -> bool {
        self.tx.is_some()
    }

    /// For the status bar: "off", "rerun 127.0.0.1:9876", "rrd /path/x.rrd", ...
    pub fn label(&self) -> &str {
        &self.label
    }

    fn send(&self, m: Msg) {
        if let Some(tx) = &self.tx {
            // A dead log thread (a panic in the SDK) must not take the session down.
            let _ = tx.send(m);
        }
    }

    /// A scene was opened (scene index `index` on the `scene` timeline): camera, image,
    /// depth, points; the previous scene's boxes and grasps are cleared.
    pub fn scene(&self, index: usize, scene: Arc<Scene>, color: Arc<RgbImage>) {
        self.send(Msg::Scene {
            index,
            scene,
            color,
        });
    }

    /// The objects found in a frame without labels (after its [`Self::scene`]): their
    /// masks as one segmentation image, class id = mark number, and their boxes with
    /// number, colour and shape, under `world/camera/image/marks`.
    pub fn marks(&self, marks: Arc<FoundObjects>) {
        self.send(Msg::Marks(marks));
    }

    /// The operator's instruction of turn `turn` (clears the previous turn's boxes and
    /// grasps).
    pub fn turn(&self, turn: u64, instruction: &str) {
        self.send(Msg::Turn {
            turn,
            instruction: instruction.to_string(),
        });
    }

    pub fn verdict(&self, turn: u64, verdict: &Verdict) {
        self.send(Msg::Verdict {
            turn,
            verdict: verdict.clone(),
        });
    }

    pub fn plan(&self, turn: u64, drawing: PlanDrawing) {
        self.send(Msg::Plan {
            turn,
            drawing: Box::new(drawing),
        });
    }

    /// The arm moving: its links (base frame) at the target of step `name` of the
    /// motion confirmed in turn `turn`, drawn at `world/arm/current` in the frame of the
    /// last plan's arm.
    pub fn arm_step(&self, turn: u64, name: &str, links_base_m: Vec<Point3<f64>>) {
        self.send(Msg::ArmStep {
            turn,
            name: name.to_string(),
            links_base_m,
        });
    }

    /// The success check after the lift of turn `turn`.
    pub fn lift_check(&self, turn: u64, check: LiftCheckLog) {
        self.send(Msg::LiftCheck(turn, Box::new(check)));
    }

    /// One transcript record (the terminal's JSONL entry) as a `chat` line.
    pub fn chat(&self, record: Value) {
        self.send(Msg::Chat(record));
    }

    /// Flushes what was logged and closes the sink, waiting at most `timeout`. Returns
    /// whether the log thread finished in time (a gRPC sink with no viewer does not: its
    /// data is dropped, and the caller goes on).
    pub fn close(self, timeout: Duration) -> bool {
        let Some(tx) = self.tx else {
            return true;
        };
        let (ack_tx, ack_rx) = mpsc::channel();
        // Most of the budget for the flush itself, the rest for the drop of a file sink.
        if tx.send(Msg::Close(timeout.mul_f64(0.8), ack_tx)).is_err() {
            return true;
        }
        ack_rx.recv_timeout(timeout).is_ok()
    }
}

/// The viewer's layout: the 3D scene (the logged cloud, not the viewer's own cloud of
/// the depth image on top of it), the camera image with the boxes (depth in its own
/// tab), the chat, on the `turn` timeline; made active when the recording starts. The
/// 3D view's eye is set by each plan ([`eye`]).
fn layout() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextLogView, TimePanel, Vertical,
    };
    let depth = "world/camera/image/depth";
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("scene and grasps")
                .with_origin("world")
                .with_contents(["+ world/**".to_string(), format!("- {depth}")])
                .into(),
            Vertical::new([
                Tabs::new([
                    Spatial2DView::new("camera")
                        .with_origin("world/camera/image")
                        .with_contents([
                            "+ world/camera/image/**".to_string(),
                            format!("- {depth}"),
                        ])
                        .into(),
                    Spatial2DView::new("depth")
                        .with_origin("world/camera/image")
                        .with_contents([depth.to_string()])
                        .into(),
                ])
                .into(),
                TextLogView::new("chat").with_origin("chat").into(),
            ])
            .with_row_shares([0.6, 0.4])
            .into(),
        ])
        .with_column_shares([0.6, 0.4]),
    )
    .with_time_panel(TimePanel::new().with_timeline("turn"))
}

fn connect(
    builder: rerun::RecordingStreamBuilder,
    url: &str,
) -> Result<(rerun::RecordingStream, String), VizError> {
    let rec = builder
        .connect_grpc_opts(url.to_string())
        .map_err(|e| VizError::Url {
            url: url.to_string(),
            why: e.to_string(),
        })?;
    let short = url
        .split("://")
        .nth(1)
        .unwrap_or(url)
        .trim_end_matches("/proxy")
        .to_string();
    Ok((rec, format!("rerun {short}")))
}

fn save(
    builder: rerun::RecordingStreamBuilder,
    path: &std::path::Path,
) -> Result<(rerun::RecordingStream, String), VizError> {
    let rec = builder.save(path).map_err(|e| VizError::Save {
        path: path.to_path_buf(),
        why: e.to_string(),
    })?;
    Ok((rec, format!("rrd {}", path.display())))
}

/// Is something accepting connections on the viewer's default port?
fn viewer_listening(timeout: Duration) -> bool {
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], rerun::DEFAULT_SERVER_PORT));
    std::net::TcpStream::connect_timeout(&addr, timeout).is_ok()
}

/// The session's `.rrd` in the state folder, named by the start time.
pub fn session_rrd_path() -> PathBuf {
    crate::shipped::state_dir().join("recordings").join(format!(
        "{}.rrd",
        chrono::Local::now().format("%Y%m%d-%H%M%S")
    ))
}

/// The log thread: one message at a time, in order, with the time context set here.
/// `close` is answered after the stream is dropped (a file's footer, a gRPC sink's
/// last send happen there).
fn run(rec: rerun::RecordingStream, eye: Option<eye::Eye>, rx: Receiver<Msg>) {
    let mut log = draw::Logger::new(rec, eye);
    for m in rx {
        match m {
            Msg::Scene {
                index,
                scene,
                color,
            } => log.scene(index, &scene, &color),
            Msg::Marks(m) => log.marks(&m),
            Msg::Turn { turn, instruction } => log.turn(turn, &instruction),
            Msg::Verdict { turn, verdict } => log.verdict(turn, &verdict),
            Msg::Plan { turn, drawing } => log.plan(turn, &drawing),
            Msg::ArmStep {
                turn,
                name,
                links_base_m,
            } => log.arm_step(turn, &name, &links_base_m),
            Msg::Chat(v) => log.chat(&v),
            Msg::LiftCheck(turn, check) => log.lift_check(turn, &check),
            Msg::Close(timeout, ack) => {
                // Dropping the stream is what completes a gRPC sink's send (and a file's
                // footer): ack only after it, so `close` returns true only when all is
                // out. A viewer that stalls cannot hold the caller: `close` waits for the
                // ack no longer than its timeout.
                log.flush(timeout);
                drop(log);
                let _ = ack.send(());
                return;
            }
        }
    }
    // Every handle dropped without close: flush what is there (no one waits).
    log.flush(Duration::from_secs(2));
}

/// Camera-frame points to the log's world frame.
pub(crate) fn to_world(t_world_cam: &Isometry3<f64>, p_cam: &Point3<f64>) -> [f32; 3] {
    let p = t_world_cam * p_cam;
    [p.x as f32, p.y as f32, p.z as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sinks_parse() {
        assert_eq!("off".parse::<RerunSink>().unwrap(), RerunSink::Off);
        assert_eq!(
            "connect".parse::<RerunSink>().unwrap(),
            RerunSink::Connect(DEFAULT_URL.into())
        );
        assert_eq!(
            "connect=10.0.0.2:9877".parse::<RerunSink>().unwrap(),
            RerunSink::Connect("rerun+http://10.0.0.2:9877/proxy".into())
        );
        assert_eq!(
            "save=a/b.rrd".parse::<RerunSink>().unwrap(),
            RerunSink::Save("a/b.rrd".into())
        );
        assert!("save=".parse::<RerunSink>().is_err());
        assert!("viewer".parse::<RerunSink>().is_err());
    }
}
