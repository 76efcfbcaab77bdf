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
use serde_json::Value;
use tokio::sync::mpsc::{UnboundedReceiver, UnboundedSender, unbounded_channel};

use super::app::{App, Event, StatusInfo};
use super::theme::{self, Theme};
use crate::arm::ArmSettings;
use crate::config::{AppConfig, state_dir};
use crate::keys::Keymap;
use crate::scene::scene_list;
use crate::session::ArmContext;
use crate::session::grounder::for_settings;
use crate::viz::Viz;

mod lift;
mod runtime;
use crate::vlm::VlmSettings;
use crate::vlm::prompts::Prompts;
use lift::LiftTarget;
use runtime::Runtime;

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

/// The terminal ready to run: the app state, the runtime that performs its effects, and
/// the channel the runtime's tasks report on.
pub struct Tui {
    pub app: App,
    /// Terminal graphics for the scene image (none: half-blocks).
    pub graphics: super::ui::Graphics,
    runtime: Runtime,
    rx: UnboundedReceiver<Event>,
}

impl Tui {
    /// Builds the terminal (scenes, keymap, theme, arm, transcript) from the options.
    pub fn new(opts: TuiOptions) -> anyhow::Result<Tui> {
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
        Ok(Tui {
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
        // bar says connecting and nothing can be sent. A failure is retried on a back-off.
        if self.runtime.arm.mode() == crate::arm::ArmMode::Real {
            let fx = self.app.connect_arm();
            self.runtime.perform(&mut self.app, fx);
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
        Tui::new(opts)?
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
