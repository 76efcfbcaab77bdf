//! The operator session as a state machine: events in, state changes and effects out.
//! Nothing here does I/O: the runtime ([`super::run`]) performs the [`Effect`]s (model
//! calls, planning, the arm) as tasks that report back as [`Event`]s, and the render
//! pass ([`super::ui`]) only reads [`App`]. That keeps the one rule that matters
//! testable: no path sends a pose without the confirm key, for the card on screen.

mod command;
mod input;
mod link;
mod live;
mod motion;
mod reply;
mod scene;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use chrono::{DateTime, Local};
use crossterm::event::KeyEvent;
use serde_json::{Value, json};
use tui_textarea::TextArea;

pub use super::card::{
    CardShown, ConfirmCard, Drawn, FrameId, LoadedScene, Overlay, PlannedGrasp, motion_json,
};
use super::theme::Theme;
use crate::keys::Keymap;
use crate::scene::PixelBox;
use crate::vlm::verdict::{Verdict, VerdictKind};
pub use link::{ArmLink, RETRY_BACKOFF};
pub use live::LiveCamera;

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
    HistoryReady(FrameId, Box<crate::session::grounder::History>),
    /// After a motion ended: whether the target left the table (a new camera frame
    /// compared with the planned one), or why that was not checked.
    LiftChecked(String),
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
    /// Take a new camera frame as the live entry's frame `FrameId`; it comes back as
    /// [`Event::SceneLoaded`], as a scene load does.
    Capture(FrameId),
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
    /// Open the real arm's session (connect and identify; nothing moves); the answer
    /// comes back as [`Event::ArmConnected`].
    ConnectArm,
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
    /// What the frame drawn last showed of the card ([`App::drawn`]); the confirm key
    /// reads it.
    pub card_seen: Option<CardShown>,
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
    /// The cell's camera (`--camera`): a "live" entry after `scenes`.
    pub live: Option<LiveCamera>,
    /// A real arm's session: connecting, or when it is tried again.
    pub link: ArmLink,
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
        input.set_placeholder_text(super::welcome::placeholder(None));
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
            card_seen: None,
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
            live: None,
            link: ArmLink::default(),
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

    /// What a drawn frame showed (the event loop calls this after every draw, a test
    /// after it renders): the confirm key sends only a card it saw whole.
    pub fn drawn(&mut self, d: Drawn) {
        self.card_seen = d.card;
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
            Event::HistoryReady(..) => Vec::new(),
            Event::ArmConnected(r) => self.arm_connected(r),
            Event::LiftChecked(text) => {
                self.say(Who::System, text.clone());
                vec![self.log("lift_check", json!({ "verdict": text }))]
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
        fx.extend(self.retry_arm_if_due());
        fx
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

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::TimeZone;

    /// The app stamps what it says and logs with the time it was given, not a clock.
    #[test]
    fn stamps_come_from_the_wall_time_given() {
        let theme = super::super::theme::Themes::built_in()
            .load("dark")
            .unwrap();
        let status = StatusInfo {
            vlm: "offline".into(),
            arm: "SIM cobotta".into(),
            arm_connected: true,
            viewer: "off".into(),
            image: "half-blocks".into(),
        };
        let mut app = App::new(Vec::new(), Keymap::default(), theme, status, Instant::now());
        let at = Local.with_ymd_and_hms(2026, 12, 13, 10, 0, 0).unwrap();
        app.wall = at;
        app.say(Who::System, "hello");
        assert_eq!(app.chat.last().unwrap().at, at);
        let Effect::Log(v) = app.log("test", json!({})) else {
            panic!("not a log")
        };
        assert_eq!(v["time"], json!(at.to_rfc3339()));
        assert!(app.markdown().contains("- 10:00:00 _system_: hello"));
    }
}
