//! The operator session as a state machine: events in, state changes and effects out.
//! Nothing here does I/O: the runtime ([`super::run`]) performs the [`Effect`]s (model
//! calls, planning, the arm) as tasks that report back as [`Event`]s, and the render
//! pass ([`super::ui`]) only reads [`App`]. That keeps the one rule that matters
//! testable: no path sends a pose without the confirm key, for the card on screen.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use chrono::{DateTime, Local};
use crossterm::event::KeyEvent;
use serde_json::{Value, json};
use tui_textarea::TextArea;

pub use super::card::{ConfirmCard, FrameId, LoadedScene, Overlay, PlannedGrasp, motion_json};
use super::keymap::{Action, KeyContext, Keymap};
use super::theme::Theme;
use crate::scene::PixelBox;
use crate::vlm::verdict::{Verdict, VerdictKind};

/// Who wrote a transcript line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Who {
    Operator,
    Assistant,
    System,
    Arm,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ChatEntry {
    pub at: DateTime<Local>,
    pub who: Who,
    pub text: String,
    pub badge: Option<VerdictKind>,
    /// Still receiving text.
    pub streaming: bool,
}

/// Something that happened.
#[derive(Debug, Clone)]
pub enum Event {
    Key(KeyEvent),
    Paste(String),
    /// Time passes (spinner, card expiry).
    Tick(Instant),
    /// A scene load finished (or failed) for the frame it was asked for.
    SceneLoaded(Result<LoadedScene, (FrameId, String)>),
    /// A piece of streamed model text for request `req`.
    VlmDelta {
        req: u64,
        text: String,
    },
    /// The verdict for request `req` (or why there is none).
    VlmDone {
        req: u64,
        result: Result<(Verdict, String), String>,
    },
    PlanDone {
        req: u64,
        result: Result<Box<PlannedGrasp>, String>,
    },
    /// A step, the end or a failure of the motion.
    Arm(ArmReport),
    /// A file was written (/save) or could not be.
    Saved(Result<PathBuf, String>),
    /// A real arm's session opened (with who answered), failed to open, or was lost
    /// (the runtime polls the backend's connection state).
    ArmConnected(Result<String, String>),
    /// The runtime's model conversation for a frame (the app ignores it).
    ConversationReady(FrameId, Box<crate::vlm::conversation::Conversation>),
}

#[derive(Debug, Clone, PartialEq)]
pub enum ArmReport {
    Step {
        index: usize,
        total: usize,
        name: String,
        detail: String,
    },
    Done,
    Halted,
    Failed(String),
}

/// What the runtime must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    /// Load a scene for this frame; the result comes back as [`Event::SceneLoaded`].
    LoadScene(FrameId),
    /// The frame now on screen: the runtime logs it and starts a fresh conversation.
    SceneShown(LoadedScene),
    /// Ask the model (or the offline grounder) about `instruction` on the scene `on`.
    Ask {
        req: u64,
        instruction: String,
        on: LoadedScene,
    },
    Cancel {
        req: u64,
    },
    /// Plan a grasp for a grasp verdict's box on the scene `on`.
    Plan {
        req: u64,
        bbox: PixelBox,
        on: LoadedScene,
    },
    /// Send the confirmed plan to the arm. Only [`App::confirm`] emits this.
    Execute(Box<ConfirmCard>),
    Halt,
    /// Start a fresh model conversation for the current scene.
    ResetConversation,
    SetModel(String),
    /// Append to the session's JSONL transcript.
    Log(Value),
    SaveMarkdown(String),
    Quit,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    Idle,
    Asking {
        req: u64,
        since: Instant,
        on: FrameId,
    },
    /// A grasp verdict's plan is being computed: for `target` in `bbox`.
    Planning {
        req: u64,
        since: Instant,
        target: String,
        bbox: PixelBox,
        on: FrameId,
    },
    Moving {
        since: Instant,
    },
}

/// Labels for the status bar.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusInfo {
    /// "offline" or "openai · Qwen/Qwen2.5-VL-7B-Instruct".
    pub vlm: String,
    /// "SIM cobotta" / "REAL ...".
    pub arm: String,
    pub arm_connected: bool,
    pub viewer: String,
    /// How the scene image is drawn: half-blocks, kitty, sixel, iterm2.
    pub image: String,
}

pub struct App {
    pub scenes: Vec<PathBuf>,
    /// The scene the operator chose (shown once loaded).
    pub index: usize,
    /// The frame asked for last: only its load is shown.
    pub wanted: FrameId,
    /// The frame on screen; `None` while the chosen scene loads.
    pub scene: Option<LoadedScene>,
    pub scene_error: Option<String>,
    pub chat: Vec<ChatEntry>,
    /// Lines scrolled up from the bottom; 0 = follow new output.
    pub scroll_up: u16,
    pub input: TextArea<'static>,
    pub history: Vec<String>,
    history_pos: Option<usize>,
    pub phase: Phase,
    next_id: u64,
    pub card: Option<ConfirmCard>,
    pub overlay: Overlay,
    pub help: bool,
    quit_armed: Option<Instant>,
    pub should_quit: bool,
    pub keymap: Keymap,
    pub theme: Theme,
    pub status: StatusInfo,
    pub card_ttl: Duration,
    /// The current time as the app last saw it (from [`Event::Tick`]), for expiry,
    /// elapsed times and the quit window.
    pub now: Instant,
    /// The wall-clock time, for transcript stamps and log lines: the event loop sets it
    /// before each event it hands over, a test to what it needs. The app never reads a
    /// clock itself, so a test drives time as it likes.
    pub wall: DateTime<Local>,
    pub spinner: usize,
    /// Themes the `/theme` command may switch to, loaded by the runtime.
    pub themes: Vec<Theme>,
}

const QUIT_WINDOW: Duration = Duration::from_millis(1500);

impl App {
    pub fn new(
        scenes: Vec<PathBuf>,
        keymap: Keymap,
        theme: Theme,
        status: StatusInfo,
        now: Instant,
    ) -> App {
        let mut input = TextArea::default();
        input.set_placeholder_text("Type an instruction (\"give me the blue mug\") or /help");
        App {
            scenes,
            index: 0,
            wanted: FrameId {
                scene_index: 0,
                generation: 0,
            },
            scene: None,
            scene_error: None,
            chat: Vec::new(),
            scroll_up: 0,
            input,
            history: Vec::new(),
            history_pos: None,
            phase: Phase::Idle,
            next_id: 1,
            card: None,
            overlay: Overlay::default(),
            help: false,
            quit_armed: None,
            should_quit: false,
            keymap,
            theme,
            status,
            card_ttl: Duration::from_secs(30),
            now,
            // Until the event loop sets it.
            wall: DateTime::<Local>::from(std::time::UNIX_EPOCH),
            spinner: 0,
            themes: Vec::new(),
        }
    }

    /// The first effects: load the first scene.
    pub fn start(&mut self) -> Vec<Effect> {
        if self.scenes.is_empty() {
            self.say(
                Who::System,
                "No scenes found: start with `qwengrasp SCENES_DIR`.",
            );
            return Vec::new();
        }
        vec![self.want_scene(0)]
    }

    /// Asks for a new load of scene `i` (a new generation) and takes what is on screen
    /// off it: until that load arrives nothing is asked or planned.
    fn want_scene(&mut self, i: usize) -> Effect {
        self.index = i;
        self.wanted = FrameId {
            scene_index: i,
            generation: self.wanted.generation + 1,
        };
        self.scene = None;
        Effect::LoadScene(self.wanted)
    }

    /// The frame on screen, if a scene is shown.
    pub fn frame_on_screen(&self) -> Option<FrameId> {
        self.scene.as_ref().map(|s| s.frame)
    }

    pub fn input_text(&self) -> String {
        self.input.lines().join("\n")
    }

    fn input_is_empty(&self) -> bool {
        self.input.lines().iter().all(|l| l.is_empty())
    }

    fn id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    pub fn say(&mut self, who: Who, text: impl Into<String>) {
        self.chat.push(ChatEntry {
            at: self.wall,
            who,
            text: text.into(),
            badge: None,
            streaming: false,
        });
    }

    fn log(&self, kind: &str, mut v: Value) -> Effect {
        v["kind"] = json!(kind);
        v["time"] = json!(self.wall.to_rfc3339());
        v["scene"] = json!(self.scene.as_ref().map(|s| s.scene.name().to_string()));
        Effect::Log(v)
    }

    /// Handles one event.
    pub fn handle(&mut self, ev: Event) -> Vec<Effect> {
        match ev {
            Event::Tick(now) => self.tick(now),
            Event::Key(k) => self.key(k),
            Event::Paste(s) => {
                self.input
                    .insert_str(s.replace("\r\n", "\n").replace('\r', "\n"));
                Vec::new()
            }
            Event::SceneLoaded(r) => self.scene_loaded(r),
            Event::VlmDelta { req, text } => {
                if matches!(self.phase, Phase::Asking { req: r, .. } if r == req)
                    && let Some(e) = self.chat.last_mut()
                    && e.streaming
                {
                    e.text.push_str(&text);
                }
                Vec::new()
            }
            Event::VlmDone { req, result } => self.vlm_done(req, result),
            Event::PlanDone { req, result } => self.plan_done(req, result),
            Event::Arm(r) => self.arm_report(r),
            Event::ConversationReady(..) => Vec::new(),
            Event::ArmConnected(r) => {
                match r {
                    Ok(who) => {
                        self.status.arm_connected = true;
                        self.say(Who::Arm, format!("arm connected: {who}"));
                    }
                    Err(e) => {
                        self.status.arm_connected = false;
                        self.say(Who::Arm, format!("arm not connected: {e}. Nothing can be sent; check the controller and restart."));
                    }
                }
                Vec::new()
            }
            Event::Saved(r) => {
                match r {
                    Ok(p) => self.say(Who::System, format!("Saved the session to {}", p.display())),
                    Err(e) => self.say(Who::System, format!("Could not save: {e}")),
                }
                Vec::new()
            }
        }
    }

    fn tick(&mut self, now: Instant) -> Vec<Effect> {
        self.now = now;
        self.spinner = self.spinner.wrapping_add(1);
        let mut fx = Vec::new();
        if let Some(c) = &self.card
            && c.expired(now)
        {
            let id = c.id;
            self.card = None;
            self.say(
                Who::System,
                "The confirm card expired; nothing was sent. Ask again to re-plan.",
            );
            fx.push(self.log("card_expired", json!({ "card": id })));
        }
        if let Some(t) = self.quit_armed
            && now.duration_since(t) > QUIT_WINDOW
        {
            self.quit_armed = None;
        }
        fx
    }

    /// A key press: the action [`Keymap::action`] finds for it, or a character for the
    /// input box. The motion keys work in every state and are never text.
    fn key(&mut self, k: KeyEvent) -> Vec<Effect> {
        if k.kind == crossterm::event::KeyEventKind::Release {
            return Vec::new();
        }
        let cx = KeyContext {
            help_open: self.help,
            input_empty: self.input_is_empty(),
            input_lines: self.input.lines().len(),
        };
        let action = self.keymap.action(&k, &cx);
        // Any other key between two Ctrl+C presses disarms the quit.
        if !matches!(action, Some(Action::Confirm | Action::Halt | Action::Quit)) {
            self.quit_armed = None;
        }
        match action {
            Some(a) => self.act(a, k),
            // With the help open a key no row has does nothing.
            None if self.help => Vec::new(),
            None => {
                self.input.input(k);
                Vec::new()
            }
        }
    }

    /// Performs a key's action; `k` is the key, for [`Action::Edit`].
    fn act(&mut self, a: Action, k: KeyEvent) -> Vec<Effect> {
        match a {
            Action::Confirm => return self.confirm(),
            Action::Halt => return self.halt(),
            Action::Quit => {
                if self.quit_armed.is_some() {
                    self.should_quit = true;
                    return vec![Effect::Quit];
                }
                self.quit_armed = Some(self.now);
                self.say(Who::System, "Press Ctrl+C again to quit.");
            }
            Action::OpenHelp => self.help = true,
            Action::CloseHelp => self.help = false,
            Action::Submit => return self.submit(),
            Action::Newline => self.input.insert_newline(),
            Action::Escape => return self.escape(),
            Action::PrevScene => return self.step_scene(-1),
            Action::NextScene => return self.step_scene(1),
            Action::ScrollUp => self.scroll_up = self.scroll_up.saturating_add(10),
            Action::ScrollDown => self.scroll_up = self.scroll_up.saturating_sub(10),
            Action::HistoryBack => self.history_back(),
            Action::HistoryForward => self.history_forward(),
            Action::Edit => {
                self.input.input(k);
            }
        }
        Vec::new()
    }

    fn set_input(&mut self, s: &str) {
        self.input = TextArea::new(s.split('\n').map(str::to_string).collect());
        self.input
            .set_placeholder_text("Type an instruction (\"give me the blue mug\") or /help");
        self.input.move_cursor(tui_textarea::CursorMove::End);
    }

    fn history_back(&mut self) {
        if self.history.is_empty() {
            return;
        }
        let pos = match self.history_pos {
            None => self.history.len() - 1,
            Some(0) => 0,
            Some(p) => p - 1,
        };
        self.history_pos = Some(pos);
        let s = self.history[pos].clone();
        self.set_input(&s);
    }

    fn history_forward(&mut self) {
        match self.history_pos {
            None => {}
            Some(p) if p + 1 >= self.history.len() => {
                self.history_pos = None;
                self.set_input("");
            }
            Some(p) => {
                self.history_pos = Some(p + 1);
                let s = self.history[p + 1].clone();
                self.set_input(&s);
            }
        }
    }

    /// Enter: a slash command or an instruction. An empty line sends nothing.
    fn submit(&mut self) -> Vec<Effect> {
        let text = self.input_text().trim().to_string();
        if text.is_empty() {
            return Vec::new();
        }
        self.set_input("");
        self.history_pos = None;
        if self.history.last() != Some(&text) {
            self.history.push(text.clone());
        }
        self.scroll_up = 0;
        if let Some(cmd) = text.strip_prefix('/') {
            return self.command(cmd.trim());
        }
        if !matches!(self.phase, Phase::Idle) {
            self.say(
                Who::System,
                "Busy: wait for the current request, or press Esc to cancel it.",
            );
            return Vec::new();
        }
        let Some(on) = self.scene.clone() else {
            let why = if self.scene_error.is_some() {
                "the scene could not be loaded"
            } else {
                "the scene is still loading"
            };
            self.say(Who::System, format!("Not sent: {why}."));
            return Vec::new();
        };
        let mut fx = Vec::new();
        // A new instruction voids the card on screen.
        if let Some(c) = self.card.take() {
            self.say(
                Who::System,
                "The previous confirm card was voided by the new instruction.",
            );
            fx.push(self.log(
                "card_voided",
                json!({ "card": c.id, "why": "new instruction" }),
            ));
        }
        self.overlay = Overlay::default();
        let req = self.id();
        self.chat.push(ChatEntry {
            at: self.wall,
            who: Who::Operator,
            text: text.clone(),
            badge: None,
            streaming: false,
        });
        self.chat.push(ChatEntry {
            at: self.wall,
            who: Who::Assistant,
            text: String::new(),
            badge: None,
            streaming: true,
        });
        self.phase = Phase::Asking {
            req,
            since: self.now,
            on: on.frame,
        };
        fx.push(self.log(
            "turn",
            json!({ "req": req, "instruction": text, "frame": on.frame }),
        ));
        fx.push(Effect::Ask {
            req,
            instruction: text,
            on,
        });
        fx
    }

    fn command(&mut self, cmd: &str) -> Vec<Effect> {
        let (name, arg) = cmd.split_once(char::is_whitespace).unwrap_or((cmd, ""));
        let arg = arg.trim();
        match name {
            "help" => {
                self.help = true;
                Vec::new()
            }
            "quit" | "q" => {
                self.should_quit = true;
                vec![Effect::Quit]
            }
            "reset" => {
                let mut fx = self.void_card("reset");
                self.overlay = Overlay::default();
                self.say(Who::System, "Fresh conversation on this scene.");
                fx.push(Effect::ResetConversation);
                fx
            }
            "save" => vec![Effect::SaveMarkdown(self.markdown())],
            "scene" => {
                if arg.is_empty() {
                    self.say(Who::System, "Usage: /scene N or /scene NAME");
                    return Vec::new();
                }
                let target = arg
                    .parse::<usize>()
                    .ok()
                    .filter(|n| (1..=self.scenes.len()).contains(n))
                    .map(|n| n - 1)
                    .or_else(|| {
                        self.scenes
                            .iter()
                            .position(|p| p.file_name().and_then(|n| n.to_str()) == Some(arg))
                    });
                match target {
                    Some(i) => self.go_to_scene(i),
                    None => {
                        self.say(
                            Who::System,
                            format!("No scene '{arg}' (1..{}).", self.scenes.len()),
                        );
                        Vec::new()
                    }
                }
            }
            "model" => {
                if arg.is_empty() {
                    self.say(Who::System, format!("Model: {}", self.status.vlm));
                    return Vec::new();
                }
                vec![Effect::SetModel(arg.to_string())]
            }
            "theme" => {
                match self.themes.iter().find(|t| t.name == arg) {
                    Some(t) => {
                        self.theme = t.clone();
                        self.say(Who::System, format!("Theme: {arg}"));
                    }
                    None => {
                        let names: Vec<&str> =
                            self.themes.iter().map(|t| t.name.as_str()).collect();
                        self.say(
                            Who::System,
                            format!("No theme '{arg}'; themes: {}", names.join(", ")),
                        );
                    }
                }
                Vec::new()
            }
            other => {
                self.say(
                    Who::System,
                    format!("Unknown command /{other}; /help lists them."),
                );
                Vec::new()
            }
        }
    }

    fn void_card(&mut self, why: &str) -> Vec<Effect> {
        match self.card.take() {
            Some(c) => {
                self.say(
                    Who::System,
                    format!("Confirm card voided ({why}); nothing was sent."),
                );
                vec![self.log("card_voided", json!({ "card": c.id, "why": why }))]
            }
            None => Vec::new(),
        }
    }

    fn escape(&mut self) -> Vec<Effect> {
        match self.phase.clone() {
            Phase::Asking { req, .. } | Phase::Planning { req, .. } => {
                self.phase = Phase::Idle;
                if let Some(e) = self.chat.last_mut()
                    && e.streaming
                {
                    e.streaming = false;
                    e.text.push_str(" [cancelled]");
                }
                self.say(Who::System, "Cancelled.");
                vec![
                    Effect::Cancel { req },
                    self.log("cancel", json!({ "req": req })),
                ]
            }
            _ => {
                let fx = self.void_card("Esc");
                if fx.is_empty() {
                    self.set_input("");
                }
                fx
            }
        }
    }

    fn step_scene(&mut self, d: i64) -> Vec<Effect> {
        if self.scenes.is_empty() {
            return Vec::new();
        }
        let n = self.scenes.len() as i64;
        let i = ((self.index as i64 + d).rem_euclid(n)) as usize;
        self.go_to_scene(i)
    }

    fn go_to_scene(&mut self, i: usize) -> Vec<Effect> {
        let mut fx = self.void_card("scene changed");
        if let Phase::Asking { req, .. } | Phase::Planning { req, .. } = self.phase {
            fx.push(Effect::Cancel { req });
            if let Some(e) = self.chat.last_mut()
                && e.streaming
            {
                e.streaming = false;
                e.text.push_str(" [cancelled: scene changed]");
            }
            self.phase = Phase::Idle;
        }
        self.overlay = Overlay::default();
        self.scene_error = None;
        fx.push(self.want_scene(i));
        fx
    }

    /// Only the load of the frame asked for last is shown; any other (a scene the
    /// operator left, or an older load of this one finishing late) is dropped.
    fn scene_loaded(&mut self, r: Result<LoadedScene, (FrameId, String)>) -> Vec<Effect> {
        match r {
            Ok(s) if s.frame == self.wanted => {
                let name = s.scene.name().to_string();
                self.scene = Some(s.clone());
                self.scene_error = None;
                let log = self.log(
                    "scene",
                    json!({ "index": self.index, "name": name, "frame": s.frame }),
                );
                vec![Effect::SceneShown(s), log]
            }
            Ok(_) => Vec::new(),
            Err((f, e)) if f == self.wanted => {
                self.scene = None;
                self.scene_error = Some(e.clone());
                self.say(
                    Who::System,
                    format!("Cannot load scene {}: {e}", f.scene_index + 1),
                );
                Vec::new()
            }
            Err(_) => Vec::new(),
        }
    }

    fn vlm_done(&mut self, req: u64, result: Result<(Verdict, String), String>) -> Vec<Effect> {
        let Phase::Asking { req: r, on, .. } = self.phase.clone() else {
            return Vec::new(); // cancelled or superseded
        };
        if r != req {
            return Vec::new();
        }
        let mut fx = Vec::new();
        match result {
            Ok((v, raw)) => {
                if let Some(e) = self.chat.last_mut()
                    && e.streaming
                {
                    e.streaming = false;
                    e.text = v.reply.clone();
                    e.badge = Some(v.kind);
                }
                fx.push(self.log("verdict", json!({ "req": req, "verdict": v, "raw": raw })));
                let shown = self.scene.clone().filter(|s| s.frame == on);
                match (v.kind, v.box_px, shown) {
                    (VerdictKind::Grasp, Some(b), Some(shown)) => {
                        self.overlay = Overlay {
                            target_box: Some(b),
                            ..Overlay::default()
                        };
                        self.phase = Phase::Planning {
                            req,
                            since: self.now,
                            target: v.target.clone().unwrap_or_else(|| "target".into()),
                            bbox: b,
                            on,
                        };
                        fx.push(Effect::Plan {
                            req,
                            bbox: b,
                            on: shown,
                        });
                    }
                    (VerdictKind::Grasp, Some(_), None) => {
                        self.say(
                            Who::System,
                            format!("Not planned: the verdict was for {on}, which is no longer on screen."),
                        );
                        self.phase = Phase::Idle;
                    }
                    (VerdictKind::Clarify, _, _) => {
                        self.overlay = Overlay {
                            candidate_boxes: v.candidates.clone(),
                            ..Overlay::default()
                        };
                        self.phase = Phase::Idle;
                    }
                    _ => self.phase = Phase::Idle,
                }
                // Why the verdict differs from what the model said, if it does.
                if let Some(n) = &v.note
                    && self.status.vlm != "offline"
                {
                    self.say(Who::System, format!("note: {n}"));
                }
            }
            Err(e) => {
                if let Some(en) = self.chat.last_mut()
                    && en.streaming
                {
                    en.streaming = false;
                    if en.text.is_empty() {
                        en.text = "(no reply)".into();
                    }
                }
                self.say(Who::System, format!("Model error: {e}"));
                fx.push(self.log("error", json!({ "req": req, "error": e })));
                self.phase = Phase::Idle;
            }
        }
        fx
    }

    fn plan_done(&mut self, req: u64, result: Result<Box<PlannedGrasp>, String>) -> Vec<Effect> {
        let Phase::Planning {
            req: r,
            target,
            bbox: box_px,
            on,
            ..
        } = self.phase.clone()
        else {
            return Vec::new();
        };
        if r != req {
            return Vec::new();
        }
        self.phase = Phase::Idle;
        match result {
            Ok(p) => {
                // The plan names the frame it was computed on: it must be the one the
                // request was made on and the one on screen now.
                let shown = self
                    .scene
                    .as_ref()
                    .filter(|s| s.frame == p.on && p.on == on);
                let Some(scene_name) = shown.map(|s| s.scene.name().to_string()) else {
                    self.say(
                        Who::System,
                        format!(
                            "Plan dropped: it was computed on {}, the screen shows {}; nothing can be sent.",
                            p.on,
                            self.frame_on_screen()
                                .map_or_else(|| "no scene".to_string(), |f| f.to_string())
                        ),
                    );
                    return vec![self.log(
                        "plan_dropped",
                        json!({ "req": req, "frame": p.on, "wanted": on }),
                    )];
                };
                self.overlay = p.overlay.clone();
                let id = self.id();
                let t = p.t_base_grasp.translation.vector;
                let motion = match &p.motion {
                    Ok(m) => motion_json(m),
                    Err(e) => json!({ "unreachable": e }),
                };
                let log = self.log(
                    "plan",
                    json!({
                        "req": req, "card": id, "frame": p.on, "plan": p.plan_json,
                        "pose_base_m": [t.x, t.y, t.z], "width_m": p.width_m,
                        "base_frame": p.frame, "motion": motion, "notes": p.notes,
                    }),
                );
                if let Err(reason) = &p.motion {
                    self.say(
                        Who::System,
                        format!("Grasp planned but not reachable: {reason}"),
                    );
                } else {
                    self.say(
                        Who::System,
                        format!(
                            "Grasp planned (score {:.2}). Press {} to send it to the arm, Esc to drop it.",
                            p.score, self.keymap.confirm
                        ),
                    );
                }
                self.card = Some(ConfirmCard {
                    id,
                    scene_name,
                    target,
                    box_px,
                    plan: *p,
                    created: self.now,
                    expires: self.now + self.card_ttl,
                });
                vec![log]
            }
            Err(reason) => {
                self.say(Who::System, format!("No grasp: {reason}"));
                vec![self.log("plan", json!({ "req": req, "error": reason }))]
            }
        }
    }

    /// The confirm key: sends the card's plan, if it is the current scene's, unexpired,
    /// reachable, and nothing else is running. The only place an `Execute` is made.
    pub fn confirm(&mut self) -> Vec<Effect> {
        let Some(card) = self.card.clone() else {
            self.say(Who::System, "Nothing to confirm.");
            return Vec::new();
        };
        let refuse = if card.expired(self.now) {
            Some("the confirm card has expired")
        } else if self.frame_on_screen() != Some(card.plan.on) {
            Some("the card was planned on another frame than the one on screen")
        } else if !card.reachable() {
            Some("the grasp is not reachable")
        } else if !self.status.arm_connected {
            Some("the arm is not connected")
        } else if !matches!(self.phase, Phase::Idle) {
            Some("something else is running")
        } else {
            None
        };
        if let Some(why) = refuse {
            self.card = None;
            self.say(Who::System, format!("Not sent: {why}."));
            return vec![self.log("confirm_refused", json!({ "card": card.id, "why": why }))];
        }
        self.card = None;
        self.phase = Phase::Moving { since: self.now };
        let t = card.plan.t_base_grasp.translation.vector;
        let speed = card
            .plan
            .motion
            .as_ref()
            .map(|m| m.delivery.speed.to_string())
            .unwrap_or_default();
        self.say(
            Who::Arm,
            format!(
                "Confirmed with {}: sending the grasp on {} to the {} arm (base frame ({:.3}, {:.3}, {:.3}) m, width {:.1} mm, {speed}{}).",
                self.keymap.confirm,
                card.scene_name,
                self.status.arm,
                t.x,
                t.y,
                t.z,
                card.plan.width_m * 1e3,
                if card.plan.frame.is_assumed() { ", assumed frame" } else { "" }
            ),
        );
        let log = self.log(
            "confirm",
            json!({ "card": card.id, "frame": card.plan.on, "pose_base_m": [t.x, t.y, t.z],
                    "width_m": card.plan.width_m, "base_frame": card.plan.frame,
                    "motion": card.plan.motion.as_ref().map(motion_json).unwrap_or_default(),
                    "arm": self.status.arm }),
        );
        vec![log, Effect::Execute(Box::new(card))]
    }

    fn halt(&mut self) -> Vec<Effect> {
        if matches!(self.phase, Phase::Moving { .. }) {
            self.say(Who::Arm, format!("HALT ({}) sent.", self.keymap.halt));
            vec![Effect::Halt, self.log("halt", json!({}))]
        } else {
            self.say(Who::System, "No motion to halt.");
            Vec::new()
        }
    }

    fn arm_report(&mut self, r: ArmReport) -> Vec<Effect> {
        let text = match &r {
            ArmReport::Step {
                index,
                total,
                name,
                detail,
            } => {
                format!("step {index}/{total} {name}: {detail}")
            }
            ArmReport::Done => "done: the grasp was executed.".into(),
            ArmReport::Halted => "halted.".into(),
            ArmReport::Failed(e) => format!("failed: {e}"),
        };
        if !matches!(r, ArmReport::Step { .. }) {
            self.phase = Phase::Idle;
        }
        self.say(Who::Arm, format!("arm: {text}"));
        vec![self.log("arm", json!({ "event": text }))]
    }

    /// The session as Markdown (for /save).
    pub fn markdown(&self) -> String {
        let mut s = String::from("# qwengrasp session\n\n");
        for e in &self.chat {
            let who = match e.who {
                Who::Operator => "**operator**",
                Who::Assistant => "**assistant**",
                Who::System => "_system_",
                Who::Arm => "**arm**",
            };
            let badge = e
                .badge
                .map(|b| format!(" `{}`", b.as_str().to_uppercase()))
                .unwrap_or_default();
            s += &format!(
                "- {} {who}{badge}: {}\n",
                e.at.format("%H:%M:%S"),
                e.text.replace('\n', "  \n  ")
            );
        }
        s
    }
}
