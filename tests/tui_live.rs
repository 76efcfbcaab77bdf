//! The terminal's camera entry: the "live" entry after the scene list, `/capture` and
//! Ctrl+R, a new frame voiding the card, the status bar's camera and frame age, and the
//! safety property of tests/tui.rs extended to captures: no card older than the newest
//! camera frame is ever sent.

#[path = "common/screen.rs"]
mod screen;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use nalgebra::Isometry3;
use proptest::prelude::*;
use ratatui::Terminal;
use ratatui::backend::TestBackend;

use qwengrasp::arm::{ArmBackend, ArmModel, FrameSource, MotionPlan, SimArm};
use qwengrasp::keys::Keymap;
use qwengrasp::scene::{PixelBox, Scene, scene_list};
use qwengrasp::tui::app::{
    App, Effect, Event, FrameId, LiveCamera, LoadedScene, Overlay, PlannedGrasp, StatusInfo,
};
use qwengrasp::tui::theme::Themes;
use qwengrasp::tui::ui;
use qwengrasp::vlm::{Verdict, VerdictBody};

const CAMERA: &str = "rosbridge://127.0.0.1:9090";
/// The live entry's place in the scene list: after the three fixture scenes.
const LIVE_INDEX: usize = 3;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes")
}

fn key(c: KeyCode) -> Event {
    Event::Key(KeyEvent::new(c, KeyModifiers::NONE))
}

fn ctrl(c: char) -> Event {
    Event::Key(KeyEvent::new(KeyCode::Char(c), KeyModifiers::CONTROL))
}

/// The confirm key as the operator presses it: after a frame was drawn (120x40, the
/// card whole), as the event loop draws before every key.
fn confirm(app: &mut App) -> Vec<Effect> {
    screen::draw(app, 120, 40);
    app.handle(ctrl('y'))
}

fn typed(app: &mut App, s: &str) -> Vec<Effect> {
    s.chars()
        .flat_map(|c| app.handle(key(KeyCode::Char(c))))
        .collect()
}

fn fixture_scene(index: usize) -> (Arc<Scene>, Arc<image::RgbImage>) {
    static CACHE: std::sync::OnceLock<Vec<(Arc<Scene>, Arc<image::RgbImage>)>> =
        std::sync::OnceLock::new();
    CACHE.get_or_init(|| {
        scene_list(&fixtures())
            .unwrap()
            .iter()
            .map(|p| {
                let s = Scene::load(p).unwrap();
                let c = s.load_color().unwrap();
                (Arc::new(s), Arc::new(c))
            })
            .collect()
    })[index]
        .clone()
}

/// What the runtime delivers for `frame`: a scene, or for the live entry a
/// camera frame (synth-table-three, as the fake camera publishes).
fn loaded(frame: FrameId) -> LoadedScene {
    let index = if frame.scene_index == LIVE_INDEX {
        1
    } else {
        frame.scene_index
    };
    let (scene, color) = fixture_scene(index);
    LoadedScene::new(frame, scene, color)
}

fn new_app(camera: bool) -> (App, Instant) {
    let t0 = Instant::now();
    let status = StatusInfo {
        vlm: "offline".into(),
        arm: "SIM ur5e".into(),
        arm_connected: true,
        viewer: "off".into(),
        image: "half-blocks".into(),
    };
    let theme = Themes::built_in().load("dark").unwrap();
    let mut app = App::new(
        scene_list(&fixtures()).unwrap(),
        Keymap::default(),
        theme,
        status,
        t0,
    );
    if camera {
        app.live = Some(LiveCamera::new(CAMERA));
    }
    let fx = app.start();
    let Some(Effect::LoadScene(f)) = fx.first() else {
        panic!("{fx:?}")
    };
    app.handle(Event::SceneLoaded(Ok(loaded(*f))));
    (app, t0)
}

fn capture_of(fx: &[Effect]) -> Option<FrameId> {
    fx.iter().find_map(|e| match e {
        Effect::Capture(f) => Some(*f),
        _ => None,
    })
}

fn sim_motion() -> MotionPlan {
    static PLAN: std::sync::OnceLock<MotionPlan> = std::sync::OnceLock::new();
    PLAN.get_or_init(|| {
        let arm = SimArm::new(ArmModel::builtin("ur5e").unwrap());
        let t = Isometry3::from_parts(
            nalgebra::Translation3::new(0.45, -0.08, 0.03),
            nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::x_axis(),
                std::f64::consts::PI,
            ),
        );
        arm.check(&t, 0.045, FrameSource::Scene)
            .plan
            .expect("the sim UR5e reaches it")
    })
    .clone()
}

fn planned(on: FrameId) -> PlannedGrasp {
    let motion = sim_motion();
    PlannedGrasp {
        on,
        t_base_grasp: motion.grasp,
        width_m: 0.045,
        score: 0.81,
        planner: qwengrasp::grasp::PlannerKind::Geometric,
        ranker: qwengrasp::grasp::rank::RankerKind::Hand,
        depth_scale: qwengrasp::grasp::depth_scale::DepthScale::uncalibrated(),
        frame: FrameSource::Scene,
        frame_name: "UR Base, from the scene's camera_to_base".into(),
        motion: Ok(motion),
        notes: Vec::new(),
        overlay: Overlay::default(),
        plan_json: serde_json::json!({}),
    }
}

fn grasp_verdict() -> Verdict {
    Verdict {
        body: VerdictBody::Grasp {
            target: Some("red box".into()),
            box_px: PixelBox {
                x1: 375,
                y1: 202,
                x2: 446,
                y2: 294,
            },
        },
        reply: "[offline] Grasping the red box.".into(),
        note: None,
    }
}

/// A line, Enter, a grasp verdict and a plan on the frame the request was made on.
fn ask_and_plan(app: &mut App) -> Vec<Effect> {
    app.handle(Event::Paste("grasp it".into()));
    let mut fx = app.handle(key(KeyCode::Enter));
    if let Some(req) = fx.iter().find_map(|e| match e {
        Effect::Ask { req, .. } => Some(*req),
        _ => None,
    }) {
        fx.extend(app.handle(Event::VlmDone {
            req,
            result: Ok((grasp_verdict(), String::new())),
        }));
        if let Some(on) = fx.iter().find_map(|e| match e {
            Effect::Plan { on, .. } => Some(on.frame),
            _ => None,
        }) {
            fx.extend(app.handle(Event::PlanDone {
                req,
                result: Ok(Box::new(planned(on))),
            }));
        }
    }
    fx
}

fn executes(fx: &[Effect]) -> bool {
    fx.iter().any(|e| matches!(e, Effect::Execute(_)))
}

fn screen_text(app: &App) -> String {
    let mut t = Terminal::new(TestBackend::new(180, 40)).unwrap();
    t.draw(|f| {
        ui::render(app, f);
    })
    .unwrap();
    let buf = t.backend().buffer();
    let mut s = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            s.push_str(buf[(x, y)].symbol());
        }
        s.push('\n');
    }
    s
}

/// Ctrl+R and /capture take a frame on the live entry; the frame on screen gets a card,
/// a new capture voids it (the old card can never be sent again), the status bar shows
/// the camera and the frame's age, and the live entry is the last in the list.
#[test]
fn a_new_frame_voids_the_card_and_the_old_card_is_refused() {
    let (mut app, t0) = new_app(true);
    assert_eq!(app.entries(), 4);
    assert!(screen_text(&app).contains("camera rosbridge://127.0.0.1:9090 no frame yet"));
    let first = capture_of(&app.handle(ctrl('r'))).expect("a capture");
    assert_eq!(first.scene_index, LIVE_INDEX);
    assert_eq!(app.frame_on_screen(), None);
    assert!(screen_text(&app).contains("capturing a camera frame..."));
    app.handle(Event::SceneLoaded(Ok(loaded(first))));
    assert_eq!(app.frame_on_screen(), Some(first));
    app.handle(Event::Tick(t0 + Duration::from_millis(4200)));
    let s = screen_text(&app);
    assert!(s.contains(" live 4/4 "), "{s}");
    assert!(
        s.contains("camera rosbridge://127.0.0.1:9090 frame 4.2 s old"),
        "{s}"
    );
    ask_and_plan(&mut app);
    let card = app.card.clone().expect("a card on the live frame");
    assert_eq!(card.plan.on, first);
    // /capture: the card is voided at once, a new frame is asked for.
    typed(&mut app, "/capture");
    let second = capture_of(&app.handle(key(KeyCode::Enter))).expect("a capture");
    assert!(app.card.is_none());
    assert!(
        app.chat
            .iter()
            .any(|e| e.text.contains("Confirm card voided (new camera frame)"))
    );
    // The old frame arriving late is not shown; the new one is.
    assert!(app.handle(Event::SceneLoaded(Ok(loaded(first)))).is_empty());
    app.handle(Event::SceneLoaded(Ok(loaded(second))));
    assert_eq!(app.frame_on_screen(), Some(second));
    // The old card, however it got back, is refused.
    app.card = Some(card.clone());
    assert!(!executes(&confirm(&mut app)));
    // A card of the frame on screen when the camera says a newer one arrived (defence
    // in depth: the screen and the camera's newest frame are checked apart).
    ask_and_plan(&mut app);
    let fresh = app.card.clone().unwrap();
    assert_eq!(fresh.plan.on, second);
    let newer = FrameId {
        generation: second.generation + 1,
        ..second
    };
    app.live.as_mut().unwrap().newest = Some((newer, app.now));
    let fx = confirm(&mut app);
    assert!(!executes(&fx));
    assert!(
        app.chat
            .iter()
            .any(|e| e.text.contains("a newer camera frame arrived"))
    );
    app.live.as_mut().unwrap().newest = Some((second, app.now));
    app.card = Some(fresh.clone());
    let fx = confirm(&mut app);
    assert!(
        fx.iter()
            .any(|e| matches!(e, Effect::Execute(c) if **c == fresh))
    );
}

/// Stepping: the live entry is after the last scene; its first visit captures, a
/// later visit reloads the newest frame; `/scene live` goes there; a failed capture is
/// one line. Without a camera Ctrl+R and /capture say so and do nothing.
#[test]
fn the_live_entry_in_the_scene_list() {
    let (mut app, _) = new_app(true);
    app.handle(key(KeyCode::Left)); // scene 1 -> the live entry (wraps)
    assert_eq!(app.index, 3);
    let f = app.wanted;
    app.handle(Event::SceneLoaded(Err((
        f,
        "camera x: no colour image".into(),
    ))));
    assert!(
        app.chat
            .iter()
            .any(|e| e.text == "Capture failed: camera x: no colour image")
    );
    assert!(screen_text(&app).contains("capture failed (Ctrl+R retries)"));
    let f = capture_of(&app.handle(ctrl('r'))).unwrap();
    app.handle(Event::SceneLoaded(Ok(loaded(f))));
    let fx = app.handle(key(KeyCode::Right)); // -> scene 1
    assert!(matches!(fx.last(), Some(Effect::LoadScene(g)) if g.scene_index == 0));
    typed(&mut app, "/scene live");
    let fx = app.handle(key(KeyCode::Enter));
    assert!(
        matches!(fx.last(), Some(Effect::LoadScene(g)) if g.scene_index == LIVE_INDEX),
        "{fx:?}"
    );
    let (mut plain, _) = new_app(false);
    assert_eq!(plain.entries(), 3);
    assert!(plain.handle(ctrl('r')).is_empty());
    typed(&mut plain, "/capture");
    assert!(plain.handle(key(KeyCode::Enter)).is_empty());
    assert!(plain.chat.iter().any(|e| e.text.starts_with("No camera:")));
    assert!(!screen_text(&plain).contains("│ camera "));
}

#[derive(Debug, Clone)]
enum Op {
    Type(char),
    Enter,
    Esc,
    Left,
    Right,
    Capture,
    Confirm,
    Tick(u64),
    /// Deliver one of the loads and captures in flight (any of them: out of order).
    Deliver(usize),
    AskAndPlan,
    ArmDone,
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        2 => prop::char::range('a', 'z').prop_map(Op::Type),
        1 => Just(Op::Enter),
        1 => Just(Op::Esc),
        1 => Just(Op::Left),
        1 => Just(Op::Right),
        3 => Just(Op::Capture),
        4 => Just(Op::Confirm),
        1 => (0u64..40).prop_map(Op::Tick),
        4 => (0usize..4).prop_map(Op::Deliver),
        3 => Just(Op::AskAndPlan),
        1 => Just(Op::ArmDone),
    ]
}

/// Random sessions with captures among scene changes, loads and captures delivered
/// in any order: every `Execute` follows the confirm key, for the card on screen, of
/// the frame on screen, and when that is a camera frame, of the newest one delivered;
/// a capture request always leaves no card. The window is 80x24 (the smallest common
/// one), drawn after every event as the event loop draws, and a card is sent only when
/// that frame showed all of it.
#[test]
fn no_card_older_than_the_newest_frame_is_sent() {
    use proptest::test_runner::{Config, TestRunner};
    const SESSIONS: u32 = 300;
    let mut runner = TestRunner::new(Config {
        cases: SESSIONS,
        ..Config::default()
    });
    let live_executes = std::cell::Cell::new(0usize);
    let sessions_live = std::cell::Cell::new(0usize);
    let sessions = (prop::bool::ANY, prop::collection::vec(op(), 1..60));
    runner
        .run(&sessions, |(on_live, ops)| {
            let (mut app, t0) = new_app(true);
            // Half the sessions start on a camera frame (captured and delivered), so
            // Executes on camera frames are met often enough to be tested.
            let start: &[Op] = if on_live {
                &[Op::Capture, Op::Deliver(0)]
            } else {
                &[]
            };
            let ops = start.iter().cloned().chain(ops);
            let mut in_flight: Vec<FrameId> = Vec::new();
            let mut newest_delivered: Option<FrameId> = None;
            let mut t = t0;
            let mut session_live = false;
            let mut screen = screen::draw(&mut app, 80, 24);
            for o in ops {
                let card_before = app.card.clone();
                let seen_whole = card_before
                    .as_ref()
                    .is_some_and(|c| screen::card_whole_on(screen.backend().buffer(), c, "Ctrl+Y"));
                let shown_before = app.frame_on_screen();
                let newest_before = newest_delivered;
                let is_confirm = matches!(o, Op::Confirm);
                let mut delivered = None;
                let fx = match o {
                    Op::Type(c) => app.handle(key(KeyCode::Char(c))),
                    Op::Enter => app.handle(key(KeyCode::Enter)),
                    Op::Esc => app.handle(key(KeyCode::Esc)),
                    Op::Left => app.handle(key(KeyCode::Left)),
                    Op::Right => app.handle(key(KeyCode::Right)),
                    Op::Capture => app.handle(ctrl('r')),
                    Op::Confirm => app.handle(ctrl('y')),
                    Op::Tick(s) => {
                        t += Duration::from_secs(s);
                        app.handle(Event::Tick(t))
                    }
                    Op::Deliver(k) if !in_flight.is_empty() => {
                        let f = in_flight.remove(k % in_flight.len());
                        delivered = Some(f);
                        app.handle(Event::SceneLoaded(Ok(loaded(f))))
                    }
                    Op::Deliver(_) => Vec::new(),
                    Op::AskAndPlan => ask_and_plan(&mut app),
                    Op::ArmDone => app.handle(Event::Arm(qwengrasp::tui::app::ArmReport::Done)),
                };
                if let Some(f) = delivered
                    && f.scene_index == LIVE_INDEX
                    && app.frame_on_screen() == Some(f)
                {
                    newest_delivered = Some(f);
                }
                let mut asked_capture = false;
                for e in &fx {
                    match e {
                        Effect::LoadScene(f) | Effect::Capture(f) => {
                            in_flight.push(*f);
                            asked_capture |= matches!(e, Effect::Capture(_));
                        }
                        Effect::Execute(c) => {
                            prop_assert!(is_confirm, "Execute without the confirm key");
                            let before = card_before.as_ref().expect("a card was on screen");
                            prop_assert!(seen_whole, "a card sent that 80x24 did not show whole");
                            prop_assert_eq!(&**c, before);
                            prop_assert_eq!(Some(c.plan.on), shown_before);
                            if c.plan.on.scene_index == LIVE_INDEX {
                                prop_assert_eq!(
                                    Some(c.plan.on),
                                    newest_before,
                                    "an old camera frame"
                                );
                                live_executes.set(live_executes.get() + 1);
                                session_live = true;
                            }
                        }
                        _ => {}
                    }
                }
                if asked_capture {
                    prop_assert!(app.card.is_none(), "a card survived a capture request");
                }
                screen = screen::draw(&mut app, 80, 24);
            }
            if session_live {
                sessions_live.set(sessions_live.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    let n = sessions_live.get();
    println!(
        "{n}/{SESSIONS} random sessions reached an Execute on a camera frame ({} in all); every one was checked",
        live_executes.get()
    );
    assert!(
        n * 10 >= SESSIONS as usize,
        "only {n}/{SESSIONS} sessions executed on a camera frame"
    );
}
