//! The runtime: terminal setup and restore, the event loop, and the tasks that perform
//! the app's effects (scene loading, model calls, planning, the arm) and report back.
//! The loop never waits on any of them: it only reads events and redraws.

use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossterm::event::{
    DisableBracketedPaste, EnableBracketedPaste, Event as CtEvent, EventStream, KeyEventKind,
};
use futures_util::StreamExt;
use nalgebra::{Isometry3, Point3};
use serde_json::Value;
use tokio::sync::mpsc::{UnboundedReceiver, UnboundedSender, unbounded_channel};
use tokio_util::sync::CancellationToken;

use super::app::{
    App, ArmReport, Effect, Event, FrameId, LoadedScene, Overlay, PlannedGrasp, StatusInfo,
};
use super::keymap::Keymap;
use super::theme::{self, Theme};
use crate::arm::{ArmBackend, ArmEvent, ArmSettings, MotionPlan};
use crate::config::{AppConfig, state_dir};
use crate::grasp::gripper::GripperProfile;
use crate::scene::{PixelBox, PixelMask, Scene, scene_list};
use crate::session::grounder::{Grounder, History, for_settings};
use crate::session::{ArmContext, propose_masked};
use crate::viz::{ArmDrawing, PlanDrawing, Viz};

mod lift;
use crate::vlm::VlmSettings;
use crate::vlm::prompts::Prompts;
use lift::LiftTarget;

/// Everything the session needs, from config and flags.
pub struct TuiOptions {
    pub scenes_dir: PathBuf,
    pub config: AppConfig,
    pub prompts: Prompts,
    /// Write the session's JSONL transcript to the state folder.
    pub transcript: bool,
    /// Where the Rerun log goes.
    pub rerun: crate::viz::RerunSink,
}

/// Effects are performed here; results come back on `tx` as events.
struct Runtime {
    tx: UnboundedSender<Event>,
    settings: VlmSettings,
    prompts: Arc<Prompts>,
    /// The model, or the offline grounder: the same trait `ask` grounds through.
    grounder: Arc<dyn Grounder>,
    scenes: Vec<PathBuf>,
    /// What the turns on a frame left for the next one (the model's conversation or
    /// the offline grounder's last verdict); used only for turns on that frame, reset
    /// when a new frame is shown.
    history: Option<(FrameId, History)>,
    /// Requests in flight: their cancel token, instruction and frame.
    pending: HashMap<u64, (CancellationToken, String, FrameId)>,
    arm: Arc<dyn ArmBackend>,
    /// What every plan of this session is made for: the same arm as `arm`.
    planning: ArmContext,
    halt: Option<CancellationToken>,
    log: Option<std::sync::mpsc::Sender<Value>>,
    /// The Rerun log (a channel to its thread; `Viz::off()` when off).
    viz: Viz,
    /// Instructions sent so far (the log's `turn` timeline), and the turn of each
    /// request id (the app's ids also number cards, so they are not turns).
    turns: u64,
    turn_of_req: HashMap<u64, u64>,
    /// The cell's camera (`[camera]`, `--camera`), and the folder of its newest frame
    /// (what the live entry reloads).
    camera: Option<Arc<crate::camera::RosbridgeCamera>>,
    latest_capture: Option<PathBuf>,
    /// The motion running: its target on the frame it was planned on, for the check
    /// after the lift.
    lift_target: Option<LiftTarget>,
}

/// A session ready to run: the app state, the runtime that performs its effects, and
/// the channel the runtime's tasks report on.
pub struct Session {
    pub app: App,
    /// Terminal graphics for the scene image (none: half-blocks).
    pub graphics: super::ui::Graphics,
    runtime: Runtime,
    rx: UnboundedReceiver<Event>,
}

impl Session {
    /// Builds the session (scenes, keymap, theme, arm, transcript) from the options.
    pub fn new(opts: TuiOptions) -> anyhow::Result<Session> {
        let scenes = scene_list(&opts.scenes_dir)?;
        let tui = &opts.config.tui;
        let keymap = Keymap::new(tui.confirm_key, tui.halt_key)
            .map_err(|e| anyhow::anyhow!("config [tui]: {e}"))?;
        let themes_src = theme::Themes::find(tui.themes_dir.as_deref());
        let theme = themes_src.load(&tui.theme)?;
        let themes: Vec<Theme> = themes_src
            .names()
            .iter()
            .filter_map(|n| themes_src.load(n).ok())
            .collect();
        let arm = crate::arm::connect::open(&opts.config.arm)?;
        let settings = opts.config.vlm.clone();
        let status = StatusInfo {
            vlm: vlm_label(&settings),
            arm: match arm.mode() {
                crate::arm::ArmMode::Sim => format!("SIM {}", arm_model_name(&opts.config.arm)),
                crate::arm::ArmMode::Real => format!("REAL {}", opts.config.arm.url),
            },
            arm_connected: arm.mode() == crate::arm::ArmMode::Sim,
            viewer: "off".into(),
            image: "half-blocks".into(),
        };
        let camera = opts
            .config
            .camera
            .camera(&arm.model().base_frame)
            .map_err(|e| anyhow::anyhow!("config [camera]: {e}"))?
            .map(Arc::new);
        let mut app = App::new(scenes.clone(), keymap, theme, status, Instant::now());
        app.live = camera
            .as_ref()
            .map(|c| super::app::LiveCamera::new(c.url.to_string()));
        app.wall = chrono::Local::now();
        app.themes = themes;
        app.card_ttl = Duration::from_secs_f64(tui.card_expiry_s.max(1.0));
        let (tx, rx) = unbounded_channel();
        let log = if opts.transcript {
            start_transcript()
        } else {
            None
        };
        if let Some((path, _)) = &log {
            app.say(
                super::app::Who::System,
                format!("Transcript: {}", path.display()),
            );
        }
        // The viewer is optional: a sink that cannot open is reported, the session goes on.
        let viz = match Viz::open(&opts.rerun, crate::viz::session_rrd_path) {
            Ok(v) => {
                if v.is_on() {
                    app.say(super::app::Who::System, format!("Rerun log: {}", v.label()));
                }
                v
            }
            Err(e) => {
                app.say(super::app::Who::System, format!("Rerun log off: {e}"));
                Viz::off()
            }
        };
        app.status.viewer = short_label(viz.label());
        let prompts = Arc::new(opts.prompts);
        let runtime = Runtime {
            tx,
            grounder: for_settings(&settings, prompts.clone()),
            settings,
            prompts,
            scenes,
            history: None,
            pending: HashMap::new(),
            planning: ArmContext::new(
                arm.clone(),
                &opts.config.arm,
                opts.config.grasp.clone(),
                None,
            )
            .map_err(anyhow::Error::msg)?,
            arm,
            halt: None,
            log: log.map(|(_, s)| s),
            viz,
            turns: 0,
            turn_of_req: HashMap::new(),
            camera,
            latest_capture: None,
            lift_target: None,
        };
        Ok(Session {
            app,
            graphics: super::ui::Graphics::default(),
            runtime,
            rx,
        })
    }

    /// Runs the event loop on `terminal` with key events from `keys` until the operator
    /// quits (or `keys` ends). Must be called inside a tokio runtime.
    pub async fn run<B: ratatui::backend::Backend, K>(
        &mut self,
        terminal: &mut ratatui::Terminal<B>,
        mut keys: K,
    ) -> anyhow::Result<()>
    where
        K: futures_util::Stream<Item = std::io::Result<CtEvent>> + Unpin,
        B::Error: Send + Sync + 'static,
    {
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        let fx = self.app.start();
        self.runtime.perform(&mut self.app, fx);
        // A real arm's session is opened in the background; until it answers, the status
        // bar says disconnected and nothing can be sent.
        if self.runtime.arm.mode() == crate::arm::ArmMode::Real {
            let (arm, tx) = (self.runtime.arm.clone(), self.runtime.tx.clone());
            tokio::spawn(async move {
                let r = arm.connect_and_identify().await.map_err(|e| e.to_string());
                let _ = tx.send(Event::ArmConnected(r));
            });
        }
        loop {
            let (app, gfx) = (&self.app, &mut self.graphics);
            let mut drawn = super::card::Drawn::default();
            terminal.draw(|f| drawn = super::ui::render_with(app, f, gfx))?;
            self.app.drawn(drawn);
            let ev = tokio::select! {
                ct = keys.next() => match ct {
                    Some(Ok(CtEvent::Key(k))) if k.kind != KeyEventKind::Release => Some(Event::Key(k)),
                    Some(Ok(CtEvent::Paste(s))) => Some(Event::Paste(s)),
                    Some(_) => None, // resize: the next draw adapts
                    None => return Ok(()),
                },
                Some(ev) = self.rx.recv() => Some(ev),
                _ = tick.tick() => Some(Event::Tick(Instant::now())),
            };
            if let Some(ev) = ev {
                self.step(ev);
            }
            // Drain what else arrived, then draw once.
            while let Ok(ev) = self.rx.try_recv() {
                self.step(ev);
            }
            if self.app.should_quit {
                return Ok(());
            }
        }
    }

    /// The channel the runtime's tasks report on (scene loads, model replies, plans, the
    /// arm). Anything sent here is handled as those reports are: tests deliver late or
    /// out-of-order results through it.
    pub fn events(&self) -> UnboundedSender<Event> {
        self.runtime.tx.clone()
    }

    /// Closes the Rerun log, waiting at most 500 ms (a viewer that does not answer
    /// cannot hold the exit); true when it closed in time.
    pub fn finish(&mut self) -> bool {
        std::mem::replace(&mut self.runtime.viz, Viz::off()).close(Duration::from_millis(500))
    }

    fn step(&mut self, ev: Event) {
        let tick = matches!(ev, Event::Tick(_));
        self.app.wall = chrono::Local::now();
        self.runtime.intercept(&ev);
        let fx = self.app.handle(ev);
        self.runtime.perform(&mut self.app, fx);
        // A real arm's session can drop while nothing is sent: polled each tick, so the
        // status bar and the confirm rule follow within 100 ms.
        if tick
            && self.app.status.arm_connected
            && let Err(why) = self.runtime.arm.connection_state()
        {
            self.step(Event::ArmConnected(Err(format!("connection lost: {why}"))));
        }
    }
}

/// Opens the TUI on `opts.scenes_dir` and runs until the operator quits. The terminal
/// is restored on exit and on panic.
pub fn run(opts: TuiOptions) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut session = {
        let _guard = rt.enter();
        Session::new(opts)?
    };
    // ratatui's hook restores the terminal on a panic; paste mode is ours to undo.
    let mut terminal = ratatui::init();
    let restore = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let _ = crossterm::execute!(std::io::stdout(), DisableBracketedPaste);
        restore(info);
    }));
    let _ = crossterm::execute!(std::io::stdout(), EnableBracketedPaste);
    session.graphics = super::ui::Graphics::detect();
    session.app.status.image = session.graphics.name().to_string();
    let result = rt.block_on(session.run(&mut terminal, EventStream::new()));
    let _ = crossterm::execute!(std::io::stdout(), DisableBracketedPaste);
    ratatui::restore();
    session.finish();
    // Tasks still running (a model call, a motion) are dropped, not waited for.
    rt.shutdown_timeout(Duration::from_millis(200));
    result
}

/// The status bar's viewer label: the home folder written as `~`.
fn short_label(label: &str) -> String {
    match std::env::var("HOME") {
        Ok(h) if !h.is_empty() => label.replacen(&h, "~", 1),
        _ => label.to_string(),
    }
}

fn vlm_label(s: &VlmSettings) -> String {
    match &s.endpoint {
        None => "offline".into(),
        Some(_) => format!("{} · {}", s.dialect.as_str(), s.model),
    }
}

fn arm_model_name(s: &ArmSettings) -> String {
    s.url
        .parse::<crate::arm::connect::ArmUrl>()
        .ok()
        .and_then(|u| crate::arm::connect::model_for(&u, s).ok())
        .map(|m| m.name)
        .unwrap_or_else(|| s.model.clone())
}

/// The JSONL transcript: a writer thread, so the loop never waits on the disk.
fn start_transcript() -> Option<(PathBuf, std::sync::mpsc::Sender<Value>)> {
    let dir = state_dir().join("transcripts");
    std::fs::create_dir_all(&dir).ok()?;
    let path = dir.join(format!(
        "{}.jsonl",
        chrono::Local::now().format("%Y%m%d-%H%M%S")
    ));
    let mut file = std::fs::File::create(&path).ok()?;
    let (tx, rx) = std::sync::mpsc::channel::<Value>();
    std::thread::spawn(move || {
        for v in rx {
            if writeln!(file, "{v}").and_then(|_| file.flush()).is_err() {
                break;
            }
        }
    });
    Some((path, tx))
}

impl Runtime {
    /// Keeps the runtime's side of an event: the scene for tasks, the conversation.
    fn intercept(&mut self, ev: &Event) {
        match ev {
            Event::HistoryReady(frame, h) => {
                self.history = Some((*frame, (**h).clone()));
            }
            Event::VlmDone { req, result } => {
                if let Some((_, instruction, frame)) = self.pending.remove(req)
                    && let Ok((verdict, raw)) = result
                {
                    if let Some(turn) = self.turn_of_req.get(req) {
                        self.viz.verdict(*turn, verdict);
                    }
                    match &mut self.history {
                        Some((f, h)) if *f == frame => h.record(&instruction, raw, verdict),
                        _ => {
                            let mut h = History::Fresh;
                            h.record(&instruction, raw, verdict);
                            self.history = Some((frame, h));
                        }
                    }
                }
            }
            Event::Arm(ArmReport::Done) => {
                self.halt = None;
                if let Some(t) = self.lift_target.take() {
                    self.check_lift(t);
                }
            }
            Event::Arm(ArmReport::Halted | ArmReport::Failed(_)) => {
                self.halt = None;
                self.lift_target = None;
            }
            _ => {}
        }
    }

    fn perform(&mut self, app: &mut App, fx: Vec<Effect>) {
        for e in fx {
            match e {
                Effect::LoadScene(frame) => self.load_scene(frame),
                Effect::Capture(frame) => self.capture(frame),
                Effect::SceneShown(s) => {
                    // A camera frame shown is the live entry's newest (a late one that
                    // was dropped is not).
                    if s.frame.scene_index == self.scenes.len() {
                        self.latest_capture = Some(s.scene.dir.clone());
                    }
                    self.viz
                        .scene(s.frame.scene_index, s.scene.clone(), s.color.clone());
                    if let Some(m) = &s.marks {
                        self.viz.marks(m.clone());
                    }
                    self.history = None;
                }
                Effect::Ask {
                    req,
                    instruction,
                    on,
                } => {
                    self.turns += 1;
                    self.turn_of_req.insert(req, self.turns);
                    self.viz.turn(self.turns, &instruction);
                    self.ask(req, instruction, on)
                }
                Effect::Cancel { req } => {
                    if let Some((tok, ..)) = self.pending.remove(&req) {
                        tok.cancel();
                    }
                }
                Effect::Plan { req, bbox, on } => self.plan(req, bbox, on),
                Effect::Execute(card) => {
                    // Defence in depth: the card's frame is the one on screen, and what
                    // is sent is the card's own plan.
                    let on_screen = app.frame_on_screen();
                    match &card.plan.motion {
                        Ok(plan) if on_screen == Some(card.plan.on) => {
                            self.lift_target = app.scene.as_ref().map(|s| LiftTarget {
                                turn: self.turns,
                                before: s.scene.clone(),
                                bbox: card.box_px,
                                target: card.target.clone(),
                                live: s.frame.scene_index == self.scenes.len(),
                            });
                            self.execute(plan.clone())
                        }
                        Ok(_) => {
                            let _ = self.tx.send(Event::Arm(ArmReport::Failed(format!(
                                "not sent: the card is for {}, the screen shows {}",
                                card.plan.on,
                                on_screen.map_or_else(|| "no scene".into(), |f| f.to_string())
                            ))));
                        }
                        Err(e) => {
                            let _ = self
                                .tx
                                .send(Event::Arm(ArmReport::Failed(format!("not sent: {e}"))));
                        }
                    }
                }
                Effect::Halt => {
                    if let Some(h) = &self.halt {
                        h.cancel();
                    }
                }
                Effect::ResetConversation => {
                    self.history = None;
                }
                Effect::SetModel(name) => {
                    if self.settings.endpoint.is_none() {
                        app.say(super::app::Who::System, "No model endpoint is configured (offline); set [vlm] endpoint in the config.");
                    } else {
                        self.settings.model = name;
                        self.grounder = for_settings(&self.settings, self.prompts.clone());
                        self.history = None;
                        app.status.vlm = vlm_label(&self.settings);
                        app.say(
                            super::app::Who::System,
                            format!("Model: {}", app.status.vlm),
                        );
                    }
                }
                Effect::Log(v) => {
                    if self.viz.is_on() {
                        self.viz.chat(v.clone());
                    }
                    if let Some(l) = &self.log {
                        let _ = l.send(v);
                    }
                }
                Effect::SaveMarkdown(md) => {
                    let tx = self.tx.clone();
                    tokio::task::spawn_blocking(move || {
                        let dir = state_dir().join("sessions");
                        let path = dir.join(format!(
                            "{}.md",
                            chrono::Local::now().format("%Y%m%d-%H%M%S")
                        ));
                        let r = std::fs::create_dir_all(&dir)
                            .and_then(|_| std::fs::write(&path, md))
                            .map(|_| path)
                            .map_err(|e| e.to_string());
                        let _ = tx.send(Event::Saved(r));
                    });
                }
                Effect::Quit => {}
            }
        }
    }

    fn load_scene(&mut self, frame: FrameId) {
        let path = match self.scenes.get(frame.scene_index) {
            Some(p) => p.clone(),
            // The live entry: its newest frame again, or a first one.
            None => match self.latest_capture.clone() {
                Some(p) => p,
                None => return self.capture(frame),
            },
        };
        let tx = self.tx.clone();
        let settings = self.settings.clone();
        tokio::task::spawn_blocking(move || {
            let r = Scene::load(&path)
                .map_err(|e| e.to_string())
                .and_then(|s| LoadedScene::read(frame, s, &settings));
            let _ = tx.send(Event::SceneLoaded(r.map_err(|e| (frame, e))));
        });
    }

    /// A new camera frame, written under the captures folder and loaded as the live
    /// entry's frame `frame`, off the event loop; a failure comes back as a failed load.
    fn capture(&mut self, frame: FrameId) {
        let tx = self.tx.clone();
        let settings = self.settings.clone();
        let Some(camera) = self.camera.clone() else {
            let _ = tx.send(Event::SceneLoaded(Err((
                frame,
                "no camera configured".into(),
            ))));
            return;
        };
        tokio::spawn(async move {
            let r = match camera.capture().await {
                Ok(f) => tokio::task::spawn_blocking(move || -> Result<LoadedScene, String> {
                    let out = crate::camera::captures_dir()
                        .map_err(|e| e.to_string())?
                        .join(crate::camera::write::capture_name(chrono::Local::now()));
                    let s = crate::camera::write_frame(&f, &out).map_err(|e| e.to_string())?;
                    LoadedScene::read(frame, s, &settings)
                })
                .await
                .unwrap_or_else(|e| Err(format!("capture task: {e}"))),
                Err(e) => Err(e.to_string()),
            };
            let _ = tx.send(Event::SceneLoaded(r.map_err(|e| (frame, e))));
        });
    }

    /// One grounding turn on the scene the request was made on (never another), with
    /// that scene's history.
    fn ask(&mut self, req: u64, instruction: String, on: LoadedScene) {
        let (frame, scene, marks) = (on.frame, on.scene, on.marks);
        let tok = CancellationToken::new();
        self.pending
            .insert(req, (tok.clone(), instruction.clone(), frame));
        let tx = self.tx.clone();
        let history = self
            .history
            .clone()
            .filter(|(f, _)| *f == frame)
            .map(|(_, h)| h)
            .unwrap_or_default();
        let (dtx, mut drx) = unbounded_channel::<String>();
        let turn = self
            .grounder
            .ground(scene, marks, instruction, history, dtx, tok);
        tokio::spawn(async move {
            let deltas = tx.clone();
            let forward = tokio::spawn(async move {
                while let Some(text) = drx.recv().await {
                    let _ = deltas.send(Event::VlmDelta { req, text });
                }
            });
            let result = turn.await;
            let _ = forward.await;
            let result = match result {
                Ok(g) => {
                    let _ = tx.send(Event::HistoryReady(frame, Box::new(g.history)));
                    Ok((g.verdict, g.raw_text.unwrap_or_default()))
                }
                Err(e) => Err(e.to_string()),
            };
            let _ = tx.send(Event::VlmDone { req, result });
        });
    }

    /// Plans on the scene the verdict was made on; the result names that frame.
    fn plan(&mut self, req: u64, bbox: PixelBox, on: LoadedScene) {
        let (frame, scene, marks) = (on.frame, on.scene, on.marks);
        let tx = self.tx.clone();
        let ctx = self.planning.clone();
        let viz = self.viz.clone();
        let turn = self.turn_of_req.get(&req).copied().unwrap_or(self.turns);
        // Off the event loop: the learned planner's network runs here.
        tokio::task::spawn_blocking(move || {
            // A mark's box: the box filter keeps to that same mark's mask.
            let mask = marks
                .as_ref()
                .and_then(|m| m.with_box(&bbox).map(|o| m.mask_of(o)));
            let r = plan_for_card(&scene, frame, bbox, mask.as_ref(), &ctx).map(|(p, d)| {
                viz.plan(turn, d);
                p
            });
            let _ = tx.send(Event::PlanDone {
                req,
                result: r.map(Box::new).map_err(|e| e.to_string()),
            });
        });
    }

    /// Sends the card's plan as it is: the backend re-checks it
    /// ([`ArmBackend::validate`]) and refuses rather than re-plan.
    fn execute(&mut self, plan: MotionPlan) {
        let tx = self.tx.clone();
        let arm = self.arm.clone();
        let halt = CancellationToken::new();
        self.halt = Some(halt.clone());
        // The card on screen belongs to the latest turn (a new instruction voids it).
        let (viz, turn) = (self.viz.clone(), self.turns);
        tokio::spawn(async move {
            let (etx, mut erx) = unbounded_channel::<ArmEvent>();
            let fwd = tx.clone();
            let drawn = arm.clone();
            let forward = tokio::spawn(async move {
                while let Some(ev) = erx.recv().await {
                    let r = match ev {
                        ArmEvent::Step {
                            index,
                            total,
                            name,
                            detail,
                            q_rad,
                        } => {
                            if let Some(q) = q_rad {
                                viz.arm_step(turn, &name, drawn.model().link_points_base_m(&q));
                            }
                            ArmReport::Step {
                                index: index + 1,
                                total,
                                name,
                                detail,
                            }
                        }
                        ArmEvent::Done => ArmReport::Done,
                        ArmEvent::Halted => ArmReport::Halted,
                        ArmEvent::Failed(e) => ArmReport::Failed(e),
                    };
                    let _ = fwd.send(Event::Arm(r));
                }
            });
            let r = arm.execute(plan, etx, halt).await;
            let _ = forward.await;
            if let Err(e) = r
                && !matches!(e, crate::arm::ArmError::Halted)
            {
                let _ = tx.send(Event::Arm(ArmReport::Failed(e.to_string())));
            }
        });
    }
}

/// Why there is no card for a box.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CardError {
    /// The planner is not set up.
    #[error(transparent)]
    Planner(#[from] crate::grasp::cgn::CgnError),
    /// The planner declined: no grasp, and why.
    #[error(transparent)]
    Declined(crate::grasp::Declined),
    /// A grasp, but no base frame to send it in (no support plane to assume one from).
    #[error("no support plane to assume a base frame from")]
    NoBaseFrame,
}

/// The card for a box on the scene of frame `on`, from the session's [`propose`] (the
/// same plan `plan` and `ask` make): the pose in the base frame, the arm's
/// [`MotionPlan`] (what the card shows and the confirm key sends), the overlay on the
/// image and the viewer's drawing (candidates, chosen grasp, the arm at its waypoints).
pub fn plan_for_card(
    scene: &Scene,
    on: FrameId,
    bbox: PixelBox,
    mask: Option<&PixelMask>,
    ctx: &ArmContext,
) -> Result<(PlannedGrasp, PlanDrawing), CardError> {
    let t0 = Instant::now();
    let proposal = propose_masked(scene, bbox, mask, ctx, 1)?;
    let gripper = &proposal.gripper;
    let mut drawing = PlanDrawing::of(scene, &proposal.outcome, gripper, proposal.base);
    let plan_json = proposal.json(1, t0.elapsed().as_secs_f64() * 1e3);
    let (Some(g), Some(base), Some(reach)) = (
        proposal.outcome.grasp(),
        proposal.base,
        proposal.reach.clone(),
    ) else {
        return Err(match proposal.outcome.declined() {
            Some(d) => CardError::Declined(d.clone()),
            None => CardError::NoBaseFrame,
        });
    };
    let (t_base_cam, frame) = (base.t_base_cam, base.source);
    let t_base_grasp = t_base_cam * g.t_cam_grasp;
    if let Ok(plan) = &reach.plan {
        let model = ctx.arm.model();
        drawing.arm = Some(ArmDrawing {
            t_cam_base: t_base_cam.inverse(),
            links_base_m: [
                ("pre-grasp", &plan.q_pre_grasp_rad),
                ("grasp", &plan.q_grasp_rad),
                ("lift", &plan.q_lift_rad),
            ]
            .iter()
            .map(|(n, q)| (n.to_string(), model.link_points_base_m(q)))
            .collect(),
            tcp_path_base_m: [plan.pre_grasp, plan.grasp, plan.lift]
                .iter()
                .map(|t| Point3::from(t.translation.vector))
                .collect(),
            assumed_frame: frame.is_assumed(),
        });
    }
    let overlay = Overlay {
        target_box: Some(bbox),
        candidate_boxes: Vec::new(),
        gripper_segments_px: gripper_outline_px(scene, gripper, &g.t_cam_grasp, g.width_m),
    };
    Ok((
        PlannedGrasp {
            on,
            t_base_grasp,
            width_m: g.width_m,
            score: g.score,
            planner: proposal.outcome.planner,
            frame,
            frame_name: crate::session::frame_name(scene, ctx.arm.model(), frame),
            depth_scale: proposal.outcome.depth_scale.clone(),
            motion: reach.plan.map_err(|e| e.to_string()),
            notes: reach.notes,
            overlay,
            plan_json,
        },
        drawing,
    ))
}

/// The gripper's boxes (palm and fingers, at the planned opening) as image segments.
fn gripper_outline_px(
    scene: &Scene,
    gripper: &GripperProfile,
    t_cam_grasp: &Isometry3<f64>,
    width_m: f64,
) -> Vec<[(f64, f64); 2]> {
    let cam = scene.camera();
    gripper
        .wireframe_g(gripper.drawn_opening_m(width_m))
        .iter()
        .filter_map(|[a, b]| {
            Some([
                cam.project(&(t_cam_grasp * a))?,
                cam.project(&(t_cam_grasp * b))?,
            ])
        })
        .collect()
}
