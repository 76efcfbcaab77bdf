//! The runtime: performs the app's effects (grounding, planning, scene loads, captures,
//! motions) on tasks, and reports their results as events; it never draws.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;

use serde_json::Value;
use tokio::sync::mpsc::{UnboundedSender, unbounded_channel};
use tokio_util::sync::CancellationToken;

use super::*;
use crate::arm::{ArmBackend, ArmEvent, MotionPlan};
use crate::config::state_dir;
use crate::scene::{PixelBox, Scene};
use crate::session::ArmContext;
use crate::session::card::plan_for_card;
use crate::session::grounder::{Grounder, History, for_settings};
use crate::tui::app::{App, ArmReport, Effect, Event, FrameId, LoadedScene};
use crate::viz::Viz;

/// Effects are performed here; results come back on `tx` as events.
pub(super) struct Runtime {
    pub(super) tx: UnboundedSender<Event>,
    pub(super) settings: VlmSettings,
    pub(super) prompts: Arc<Prompts>,
    /// The model, or the offline grounder: the same trait `ask` grounds through.
    pub(super) grounder: Arc<dyn Grounder>,
    pub(super) scenes: Vec<PathBuf>,
    /// What the turns on a frame left for the next one (the model's conversation or
    /// the offline grounder's last verdict); used only for turns on that frame, reset
    /// when a new frame is shown.
    pub(super) history: Option<(FrameId, History)>,
    /// Requests in flight: their cancel token, instruction and frame.
    pub(super) pending: HashMap<u64, (CancellationToken, String, FrameId)>,
    pub(super) arm: Arc<dyn ArmBackend>,
    /// What every plan of this session is made for: the same arm as `arm`.
    pub(super) planning: ArmContext,
    pub(super) halt: Option<CancellationToken>,
    pub(super) log: Option<std::sync::mpsc::Sender<Value>>,
    /// The Rerun log (a channel to its thread; `Viz::off()` when off).
    pub(super) viz: Viz,
    /// Instructions sent so far (the log's `turn` timeline), and the turn of each
    /// request id (the app's ids also number cards, so they are not turns).
    pub(super) turns: u64,
    pub(super) turn_of_req: HashMap<u64, u64>,
    /// The cell's camera (`[camera]`, `--camera`), and the folder of its newest frame
    /// (what the live entry reloads).
    pub(super) camera: Option<Arc<crate::camera::RosbridgeCamera>>,
    pub(super) latest_capture: Option<PathBuf>,
    /// The motion running: its target on the frame it was planned on, for the check
    /// after the lift.
    pub(super) lift_target: Option<LiftTarget>,
}

impl Runtime {
    /// Keeps the runtime's side of an event: the scene for tasks, the conversation.
    pub(super) fn intercept(&mut self, ev: &Event) {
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

    pub(super) fn perform(&mut self, app: &mut App, fx: Vec<Effect>) {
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
                Effect::ConnectArm => {
                    let (arm, tx) = (self.arm.clone(), self.tx.clone());
                    tokio::spawn(async move {
                        let r = arm.connect_and_identify().await.map_err(|e| e.to_string());
                        let _ = tx.send(Event::ArmConnected(r));
                    });
                }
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
                        app.say(super::super::app::Who::System, "No model endpoint is configured (offline); set [vlm] endpoint in the config.");
                    } else {
                        self.settings.model = name;
                        self.grounder = for_settings(&self.settings, self.prompts.clone());
                        self.history = None;
                        app.status.vlm = vlm_label(&self.settings);
                        app.say(
                            super::super::app::Who::System,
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

    pub(super) fn load_scene(&mut self, frame: FrameId) {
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
                .and_then(|s| LoadedScene::read(frame, s, &settings).map_err(|e| e.to_string()));
            let _ = tx.send(Event::SceneLoaded(r.map_err(|e| (frame, e))));
        });
    }

    /// A new camera frame, written under the captures folder and loaded as the live
    /// entry's frame `frame`, off the event loop; a failure comes back as a failed load.
    pub(super) fn capture(&mut self, frame: FrameId) {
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
                    LoadedScene::read(frame, s, &settings).map_err(|e| e.to_string())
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
    pub(super) fn ask(&mut self, req: u64, instruction: String, on: LoadedScene) {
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
    pub(super) fn plan(&mut self, req: u64, bbox: PixelBox, on: LoadedScene) {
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
    pub(super) fn execute(&mut self, plan: MotionPlan) {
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
