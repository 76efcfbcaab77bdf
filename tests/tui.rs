//! The operator's terminal: the state machine's safety rules, snapshots of the screens
//! (ratatui `TestBackend` + insta), render time, and a live session whose model reply
//! streams slowly while the operator keeps typing.

#[path = "common/screen.rs"]
mod screen;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossterm::event::{Event as CtEvent, KeyCode, KeyEvent, KeyModifiers};
use nalgebra::Isometry3;
use proptest::prelude::*;
use ratatui::Terminal;
use ratatui::backend::{Backend, TestBackend};
use ratatui::buffer::Cell;
use ratatui::layout::{Position, Size};

use qwengrasp::arm::{ArmBackend, ArmModel, FrameSource, MotionPlan, SimArm};
use qwengrasp::keys::Keymap;
use qwengrasp::scene::{PixelBox, Scene, scene_list};
use qwengrasp::tui::app::{
    App, ConfirmCard, Effect, Event, FrameId, LoadedScene, Overlay, PlannedGrasp, StatusInfo,
};
use qwengrasp::tui::theme::Themes;
use qwengrasp::tui::ui;
use qwengrasp::vlm::{Verdict, VerdictBody, VerdictKind};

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
    let mut fx = Vec::new();
    for c in s.chars() {
        fx.extend(app.handle(key(KeyCode::Char(c))));
    }
    fx
}

fn status() -> StatusInfo {
    StatusInfo {
        vlm: "offline".into(),
        arm: "SIM cobotta".into(),
        arm_connected: true,
        viewer: "off".into(),
        image: "half-blocks".into(),
    }
}

/// The fixture scenes, loaded once (the property test loads thousands of times).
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

/// The load a runtime would deliver for `frame`.
fn loaded(frame: FrameId) -> LoadedScene {
    let (scene, color) = fixture_scene(frame.scene_index);
    LoadedScene::new(frame, scene, color)
}

/// The frame of the `LoadScene` among `fx`.
fn load_of(fx: &[Effect]) -> FrameId {
    fx.iter()
        .find_map(|e| match e {
            Effect::LoadScene(f) => Some(*f),
            _ => None,
        })
        .expect("a LoadScene effect")
}

/// An app on the fixture scenes with the second one loaded; `t0` is its clock.
fn app_with_scene() -> (App, Instant) {
    let t0 = Instant::now();
    let theme = Themes::built_in().load("dark").unwrap();
    let scenes = scene_list(&fixtures()).unwrap();
    let mut app = App::new(scenes.clone(), Keymap::default(), theme, status(), t0);
    let first = load_of(&app.start());
    assert_eq!(first.scene_index, 0);
    // synth-table-three, the second in name order.
    let fx = app.handle(key(KeyCode::Right));
    let second = load_of(&fx);
    assert_eq!(second.scene_index, 1);
    assert_ne!(first, second);
    app.handle(Event::SceneLoaded(Ok(loaded(second))));
    assert_eq!(app.frame_on_screen(), Some(second));
    (app, t0)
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

/// The sim UR5e's plan of a top-down grasp 0.45 m in front (what a card sends).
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

/// A planning task's result, computed on frame `on`.
fn planned(reachable: bool, on: FrameId) -> PlannedGrasp {
    let motion = sim_motion();
    PlannedGrasp {
        on,
        t_base_grasp: motion.grasp,
        width_m: 0.045,
        score: 0.81,
        planner: qwengrasp::grasp::PlannerKind::Geometric,
        ranker: qwengrasp::grasp::rank::RankerKind::Hand,
        frame: FrameSource::Scene,
        frame_name: "UR Base, from the scene's camera_to_base".into(),
        depth_scale: qwengrasp::grasp::depth_scale::DepthScale::uncalibrated(),
        motion: if reachable {
            Ok(motion)
        } else {
            Err("IK failed for grasp".into())
        },
        notes: Vec::new(),
        overlay: Overlay {
            target_box: Some(PixelBox {
                x1: 375,
                y1: 202,
                x2: 446,
                y2: 294,
            }),
            candidate_boxes: vec![],
            gripper_segments_px: vec![[(380.0, 240.0), (440.0, 240.0)]],
        },
        plan_json: serde_json::json!({}),
    }
}

/// The frame of the `Plan` among `fx`.
fn plan_frame(fx: &[Effect]) -> FrameId {
    fx.iter()
        .find_map(|e| match e {
            Effect::Plan { on, .. } => Some(on.frame),
            _ => None,
        })
        .expect("a Plan effect")
}

fn req_of(fx: &[Effect]) -> u64 {
    fx.iter()
        .find_map(|e| match e {
            Effect::Ask { req, .. } => Some(*req),
            _ => None,
        })
        .expect("an Ask effect")
}

/// Types an instruction and answers it with a grasp and a plan: a card is on screen.
fn app_with_card(reachable: bool) -> (App, Instant) {
    let (mut app, t0) = app_with_scene();
    typed(&mut app, "grasp the red box");
    let fx = app.handle(key(KeyCode::Enter));
    let req = req_of(&fx);
    let fx = app.handle(Event::VlmDone {
        req,
        result: Ok((grasp_verdict(), String::new())),
    });
    let on = plan_frame(&fx);
    assert_eq!(Some(on), app.frame_on_screen());
    app.handle(Event::PlanDone {
        req,
        result: Ok(Box::new(planned(reachable, on))),
    });
    assert!(app.card.is_some());
    (app, t0)
}

fn executes(fx: &[Effect]) -> bool {
    fx.iter().any(|e| matches!(e, Effect::Execute(_)))
}

// ---------------------------------------------------------------- state machine

#[test]
fn enter_on_an_empty_line_sends_nothing() {
    let (mut app, _) = app_with_scene();
    assert!(app.handle(key(KeyCode::Enter)).is_empty());
    typed(&mut app, "   ");
    assert!(app.handle(key(KeyCode::Enter)).is_empty());
    assert!(
        app.chat
            .iter()
            .all(|e| e.text.trim().is_empty() || e.text.contains("Transcript"))
    );
}

#[test]
fn the_confirm_key_sends_the_card_on_screen_once() {
    let (mut app, _) = app_with_card(true);
    let card = app.card.clone().unwrap();
    let fx = confirm(&mut app);
    let sent: Vec<&ConfirmCard> = fx
        .iter()
        .filter_map(|e| match e {
            Effect::Execute(c) => Some(&**c),
            _ => None,
        })
        .collect();
    assert_eq!(sent, vec![&card]);
    assert!(app.card.is_none());
    // A second press sends nothing.
    assert!(!executes(&confirm(&mut app)));
    assert!(
        app.chat
            .iter()
            .any(|e| e.text.contains("Confirmed with Ctrl+Y"))
    );
}

/// After the motion the runtime's check of the lift is said in the transcript (and
/// logged), never as an arm step and never sending anything.
#[test]
fn the_lift_check_is_said_after_the_motion() {
    let (mut app, _) = app_with_card(true);
    let fx = confirm(&mut app);
    assert!(executes(&fx));
    app.handle(Event::Arm(qwengrasp::tui::app::ArmReport::Done));
    let said = "Checked on a new frame: the red box left the table (12 of 840 points still in its volume, 1 to 65 mm above base z).";
    let fx = app.handle(Event::LiftChecked(said.into()));
    assert!(!executes(&fx));
    let last = app.chat.last().unwrap();
    assert_eq!(last.text, said);
    assert_eq!(last.who, qwengrasp::tui::app::Who::System);
}

#[test]
fn enter_and_printable_keys_never_confirm() {
    let (mut app, _) = app_with_card(true);
    for c in ['y', 'Y', ' ', '\n'] {
        assert!(!executes(&app.handle(key(KeyCode::Char(c)))));
    }
    // Enter on the typed text sends it as a new instruction: the card is voided.
    let fx = app.handle(key(KeyCode::Enter));
    assert!(!executes(&fx));
    assert!(app.card.is_none());
    assert!(!executes(&confirm(&mut app)));
}

#[test]
fn a_scene_change_voids_the_card() {
    let (mut app, _) = app_with_card(true);
    let fx = app.handle(key(KeyCode::Right));
    assert_eq!(load_of(&fx).scene_index, 2);
    assert!(app.card.is_none());
    assert!(!executes(&confirm(&mut app)));
    assert!(
        app.chat
            .iter()
            .any(|e| e.text.contains("voided (scene changed)"))
    );
}

#[test]
fn an_expired_card_cannot_be_confirmed() {
    let (mut app, t0) = app_with_card(true);
    // Past the expiry but before any tick removed it: still refused.
    app.now = t0 + Duration::from_secs(31);
    assert!(!executes(&confirm(&mut app)));
    let (mut app, t0) = app_with_card(true);
    app.handle(Event::Tick(t0 + Duration::from_secs(31)));
    assert!(app.card.is_none());
    assert!(!executes(&confirm(&mut app)));
}

#[test]
fn an_unreachable_plan_is_never_sent() {
    let (mut app, _) = app_with_card(false);
    assert!(!executes(&confirm(&mut app)));
    assert!(app.chat.iter().any(|e| e.text.contains("not reachable")));
}

#[test]
fn esc_cancels_the_request_and_a_late_reply_is_ignored() {
    let (mut app, _) = app_with_scene();
    typed(&mut app, "grasp the red box");
    let req = req_of(&app.handle(key(KeyCode::Enter)));
    let fx = app.handle(key(KeyCode::Esc));
    assert!(fx.contains(&Effect::Cancel { req }));
    let fx = app.handle(Event::VlmDone {
        req,
        result: Ok((grasp_verdict(), String::new())),
    });
    assert!(fx.is_empty());
    assert!(app.card.is_none());
}

#[test]
fn halt_stops_a_motion_and_ctrl_c_twice_quits() {
    let (mut app, _) = app_with_card(true);
    confirm(&mut app);
    assert!(app.handle(ctrl('x')).contains(&Effect::Halt));
    assert!(!app.handle(ctrl('c')).contains(&Effect::Quit));
    assert!(app.handle(ctrl('c')).contains(&Effect::Quit));
}

/// Loads that finish out of order (fast Left/Right), a late load of the scene on screen,
/// and a plan computed on another frame: the screen shows only the frame asked for
/// last, a line sent while it loads is not sent, and a card of another frame is never
/// made nor executed.
#[test]
fn loads_out_of_order_never_put_a_stale_frame_under_a_card() {
    let (mut app, _) = app_with_scene();
    let shown = app.frame_on_screen().unwrap(); // scene 2, the first load of it
    let right = load_of(&app.handle(key(KeyCode::Right))); // scene 3
    let back = load_of(&app.handle(key(KeyCode::Left))); // scene 2 again, a new load
    assert_eq!(back.scene_index, shown.scene_index);
    assert_ne!(back, shown);
    // Nothing is on screen until the newest load arrives; a line is not sent.
    assert_eq!(app.frame_on_screen(), None);
    typed(&mut app, "grasp the red box");
    let fx = app.handle(key(KeyCode::Enter));
    assert!(
        !fx.iter().any(|e| matches!(e, Effect::Ask { .. })),
        "{fx:?}"
    );
    assert!(app.chat.iter().any(|e| e.text.contains("still loading")));
    // The loads finish out of order, and an old load of scene 2 arrives late too.
    assert!(
        app.handle(Event::SceneLoaded(Ok(loaded(back))))
            .iter()
            .any(|e| matches!(e, Effect::SceneShown(s) if s.frame == back))
    );
    assert!(app.handle(Event::SceneLoaded(Ok(loaded(right)))).is_empty());
    assert!(app.handle(Event::SceneLoaded(Ok(loaded(shown)))).is_empty());
    assert_eq!(app.frame_on_screen(), Some(back));
    assert_eq!(app.index, back.scene_index);
    // The model is asked, and the plan made, on the frame on screen.
    typed(&mut app, "grasp the red box");
    let fx = app.handle(key(KeyCode::Enter));
    let asked = fx
        .iter()
        .find_map(|e| match e {
            Effect::Ask { on, .. } => Some(on.frame),
            _ => None,
        })
        .unwrap();
    assert_eq!(asked, back);
    let req = req_of(&fx);
    let fx = app.handle(Event::VlmDone {
        req,
        result: Ok((grasp_verdict(), String::new())),
    });
    assert_eq!(plan_frame(&fx), back);
    // A plan that says it was computed on the older load is dropped: no card.
    let fx = app.handle(Event::PlanDone {
        req,
        result: Ok(Box::new(planned(true, shown))),
    });
    assert!(app.card.is_none(), "a card from a stale frame");
    assert!(!executes(&fx) && !executes(&confirm(&mut app)));
    assert!(app.chat.iter().any(|e| e.text.contains("Plan dropped")));
    // The same plan on the frame on screen makes the card, and it executes.
    let (mut app, _) = app_with_card(true);
    let card = app.card.clone().unwrap();
    assert_eq!(Some(card.plan.on), app.frame_on_screen());
    // A card whose frame is not the one on screen (however it got there) is refused.
    let mut stale = card.clone();
    stale.plan.on.generation += 100;
    app.card = Some(stale);
    assert!(!executes(&confirm(&mut app)));
    assert!(app.chat.iter().any(|e| e.text.contains("another frame")));
    app.card = Some(card.clone());
    let fx = confirm(&mut app);
    assert!(
        fx.iter()
            .any(|e| matches!(e, Effect::Execute(c) if **c == card))
    );
}

/// Random operator sessions: an `Execute` only ever follows the confirm key, for the
/// card that was on screen, of the frame on screen, before it expired, carrying the
/// plan the card showed, and only when the frame drawn before the key showed every line
/// of that card (read off the screen's cells). Loads finish in any order, plans may
/// name stale frames, the window changes size (80x24, 80x20, smaller than the minimum,
/// 200x50) and the help opens over the card. Frames are drawn after every event, as the
/// event loop draws them.
#[derive(Debug, Clone)]
enum Op {
    Type(char),
    Enter,
    Esc,
    Left,
    Right,
    Confirm,
    Halt,
    Tick(u64),
    /// Deliver one of the loads in flight (any of them: out of order).
    Load(usize),
    VlmGrasp,
    VlmOther,
    /// A plan for the last request, on the frame it was asked on.
    Plan(bool),
    /// A plan for the last request that names an older frame.
    StalePlan,
    /// A whole ask: a line, Enter, a grasp verdict and a plan on the right frame.
    AskAndPlan,
    ArmDone,
    /// The window becomes `WINDOWS[i]`.
    Resize(usize),
    /// F1: the help opens (or closes).
    Help,
}

/// Window sizes the sessions run in, cells: the smallest usable, a common small one,
/// one below the minimum, and a large one.
const WINDOWS: [(u16, u16); 5] = [(80, 24), (80, 20), (72, 22), (120, 40), (200, 50)];

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => prop::char::range('a', 'z').prop_map(Op::Type),
        1 => Just(Op::Enter),
        1 => Just(Op::Esc),
        1 => Just(Op::Left),
        1 => Just(Op::Right),
        4 => Just(Op::Confirm),
        1 => Just(Op::Halt),
        1 => (0u64..40).prop_map(Op::Tick),
        3 => (0usize..4).prop_map(Op::Load),
        1 => Just(Op::VlmGrasp),
        1 => Just(Op::VlmOther),
        1 => any::<bool>().prop_map(Op::Plan),
        1 => Just(Op::StalePlan),
        3 => Just(Op::AskAndPlan),
        1 => Just(Op::ArmDone),
        2 => (0usize..WINDOWS.len()).prop_map(Op::Resize),
        1 => Just(Op::Help),
    ]
}

#[test]
fn no_path_sends_a_pose_without_the_confirm_key() {
    use proptest::test_runner::{Config, TestRunner};
    const SESSIONS: u32 = 300;
    let mut runner = TestRunner::new(Config {
        cases: SESSIONS,
        ..Config::default()
    });
    let executed = std::cell::Cell::new(0usize);
    let executes_total = std::cell::Cell::new(0usize);
    // Confirm presses on a card the last frame did not show whole (each refused).
    let refused_cut = std::cell::Cell::new(0usize);
    let sessions = (0usize..WINDOWS.len(), prop::collection::vec(op(), 1..60));
    runner
        .run(&sessions, |(first_window, ops)| {
            let (mut app, t0) = app_with_scene();
            let mut window = WINDOWS[first_window];
            let mut screen = screen::draw(&mut app, window.0, window.1);
            let mut last_req = 0u64;
            let mut last_plan_on: Option<FrameId> = None;
            let mut in_flight: Vec<FrameId> = Vec::new();
            let mut t = t0;
            let mut session_executed = false;
            for o in ops {
                let card_before = app.card.clone();
                let shown_before = app.frame_on_screen();
                let now_before = app.now;
                let is_confirm = matches!(o, Op::Confirm);
                let seen_whole = card_before
                    .as_ref()
                    .is_some_and(|c| screen::card_whole_on(screen.backend().buffer(), c, "Ctrl+Y"));
                let mut fx = Vec::new();
                match o {
                    Op::Resize(i) => window = WINDOWS[i],
                    Op::Help => fx = app.handle(key(KeyCode::F(1))),
                    Op::Type(c) => fx = app.handle(key(KeyCode::Char(c))),
                    Op::Enter => fx = app.handle(key(KeyCode::Enter)),
                    Op::Esc => fx = app.handle(key(KeyCode::Esc)),
                    Op::Left => fx = app.handle(key(KeyCode::Left)),
                    Op::Right => fx = app.handle(key(KeyCode::Right)),
                    Op::Confirm => fx = app.handle(ctrl('y')),
                    Op::Halt => fx = app.handle(ctrl('x')),
                    Op::Tick(s) => {
                        t += Duration::from_secs(s);
                        fx = app.handle(Event::Tick(t))
                    }
                    Op::Load(k) if !in_flight.is_empty() => {
                        let f = in_flight.remove(k % in_flight.len());
                        fx = app.handle(Event::SceneLoaded(Ok(loaded(f))));
                    }
                    Op::Load(_) => {}
                    Op::VlmGrasp => {
                        fx = app.handle(Event::VlmDone {
                            req: last_req,
                            result: Ok((grasp_verdict(), String::new())),
                        })
                    }
                    Op::VlmOther => {
                        fx = app.handle(Event::VlmDone {
                            req: last_req,
                            result: Err("x".into()),
                        })
                    }
                    Op::Plan(r) => {
                        if let Some(on) = last_plan_on {
                            fx = app.handle(Event::PlanDone {
                                req: last_req,
                                result: Ok(Box::new(planned(r, on))),
                            })
                        }
                    }
                    Op::StalePlan => {
                        if let Some(mut on) = last_plan_on {
                            on.generation = on.generation.saturating_sub(1);
                            fx = app.handle(Event::PlanDone {
                                req: last_req,
                                result: Ok(Box::new(planned(true, on))),
                            })
                        }
                    }
                    Op::AskAndPlan => {
                        // Only what a user and the runtime would do; effects checked below.
                        app.handle(Event::Paste(" grasp it".into()));
                        let mut f = app.handle(key(KeyCode::Enter));
                        if let Some(req) = f.iter().find_map(|e| match e {
                            Effect::Ask { req, .. } => Some(*req),
                            _ => None,
                        }) {
                            f.extend(app.handle(Event::VlmDone {
                                req,
                                result: Ok((grasp_verdict(), String::new())),
                            }));
                            if let Some(on) = f.iter().find_map(|e| match e {
                                Effect::Plan { on, .. } => Some(on.frame),
                                _ => None,
                            }) {
                                f.extend(app.handle(Event::PlanDone {
                                    req,
                                    result: Ok(Box::new(planned(true, on))),
                                }));
                            }
                        }
                        fx = f;
                    }
                    Op::ArmDone => {
                        fx = app.handle(Event::Arm(qwengrasp::tui::app::ArmReport::Done))
                    }
                }
                for e in &fx {
                    match e {
                        Effect::Ask { req, on, .. } => {
                            last_req = *req;
                            prop_assert_eq!(Some(on.frame), app.frame_on_screen());
                        }
                        Effect::Plan { on, .. } => last_plan_on = Some(on.frame),
                        Effect::LoadScene(f) => in_flight.push(*f),
                        Effect::Execute(c) => {
                            prop_assert!(is_confirm, "Execute without the confirm key");
                            let before = card_before.as_ref().expect("a card was on screen");
                            prop_assert!(
                                seen_whole,
                                "a card sent that the {window:?} screen did not show whole"
                            );
                            prop_assert_eq!(&**c, before);
                            prop_assert_eq!(
                                Some(c.plan.on),
                                shown_before,
                                "a card of another frame"
                            );
                            prop_assert!(!c.expired(now_before));
                            prop_assert!(c.reachable());
                            prop_assert_eq!(c.plan.motion.as_ref().ok(), Some(&sim_motion()));
                            session_executed = true;
                            executes_total.set(executes_total.get() + 1);
                        }
                        _ => {}
                    }
                }
                if is_confirm && card_before.is_some() && !seen_whole {
                    refused_cut.set(refused_cut.get() + 1);
                }
                // The event loop draws after every event.
                screen = screen::draw(&mut app, window.0, window.1);
            }
            if session_executed {
                executed.set(executed.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    let n = executed.get();
    println!(
        "{n}/{SESSIONS} random sessions ({:.0}%) reached an Execute ({} in all); every one was checked; {} presses on a card not shown whole sent nothing",
        100.0 * n as f64 / SESSIONS as f64,
        executes_total.get(),
        refused_cut.get()
    );
    // The small windows and the help must have been met, or the size rule went untested.
    assert!(
        refused_cut.get() > 0,
        "no confirm met a card not shown whole"
    );
    // The checks above run only on Executes: a generator that never reaches one would
    // test nothing.
    assert!(n > 0, "no session reached an Execute");
    assert!(
        n * 5 >= SESSIONS as usize,
        "only {n}/{SESSIONS} sessions reached an Execute"
    );
}

// ---------------------------------------------------------------- snapshots

/// Fixed timestamps so snapshots do not depend on the clock.
fn freeze(app: &mut App) {
    let at = chrono::DateTime::parse_from_rfc3339("2026-12-13T10:00:00+00:00")
        .unwrap()
        .with_timezone(&chrono::Local);
    let at = chrono::Local
        .from_local_datetime(
            &chrono::NaiveDate::from_ymd_opt(2026, 12, 13)
                .unwrap()
                .and_hms_opt(10, 0, 0)
                .unwrap(),
        )
        .single()
        .unwrap_or(at);
    for e in &mut app.chat {
        e.at = at;
    }
    app.spinner = 0;
}

use chrono::TimeZone;

fn screen(app: &mut App, w: u16, h: u16) -> Terminal<TestBackend> {
    freeze(app);
    screen::draw(app, w, h)
}

/// The screen as text, the image's half-blocks replaced by '.' (colours are not text).
fn text(t: &Terminal<TestBackend>) -> String {
    let buf = t.backend().buffer();
    let mut s = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            let sym = buf[(x, y)].symbol();
            s.push_str(if sym == "▀" { "." } else { sym });
        }
        s.push('\n');
    }
    s
}

#[test]
fn snapshot_empty_session() {
    let (mut app, _) = app_with_scene();
    insta::assert_snapshot!(text(&screen(&mut app, 120, 32)));
}

#[test]
fn snapshot_streaming_reply() {
    let (mut app, _) = app_with_scene();
    typed(&mut app, "grasp the red box");
    let req = req_of(&app.handle(key(KeyCode::Enter)));
    app.handle(Event::VlmDelta {
        req,
        text: "{\"kind\":\"grasp\",\"target\":\"red".into(),
    });
    insta::assert_snapshot!(text(&screen(&mut app, 120, 32)));
}

#[test]
fn snapshot_grasp_with_confirm_card() {
    let (mut app, t0) = app_with_card(true);
    app.now = t0 + Duration::from_secs(3);
    let t = screen(&mut app, 120, 32);
    insta::assert_snapshot!(text(&t));
    // The box and the gripper are drawn over the image in their theme colours.
    let buf = t.backend().buffer();
    let has = |c: ratatui::style::Color| {
        buf.content()
            .iter()
            .any(|cell: &Cell| cell.symbol() == "▀" && (cell.fg == c || cell.bg == c))
    };
    assert!(has(app.theme.box_color), "target box not drawn");
    assert!(has(app.theme.gripper), "gripper not drawn");
}

#[test]
fn snapshot_erroneous_verdict() {
    let (mut app, _) = app_with_scene();
    typed(&mut app, "give me the banana");
    let req = req_of(&app.handle(key(KeyCode::Enter)));
    let v = Verdict {
        body: VerdictBody::Erroneous {
            target: Some("banana".into()),
        },
        reply: "[offline] I cannot find a banana in this scene. I can see the red box, the blue can and the green ball. Please check the request.".into(),
        note: None,
    };
    app.handle(Event::VlmDone {
        req,
        result: Ok((v, String::new())),
    });
    insta::assert_snapshot!(text(&screen(&mut app, 120, 32)));
}

#[test]
fn a_clarify_verdict_draws_its_candidates() {
    let (mut app, _) = app_with_scene();
    typed(&mut app, "grasp the thing");
    let req = req_of(&app.handle(key(KeyCode::Enter)));
    let boxes = vec![
        PixelBox {
            x1: 375,
            y1: 202,
            x2: 446,
            y2: 294,
        },
        PixelBox {
            x1: 288,
            y1: 107,
            x2: 353,
            y2: 216,
        },
    ];
    let v = Verdict {
        body: VerdictBody::Clarify {
            target: Some("thing".into()),
            candidates: boxes.clone(),
        },
        reply: "Which one: the red box or the blue can?".into(),
        note: None,
    };
    let fx = app.handle(Event::VlmDone {
        req,
        result: Ok((v, String::new())),
    });
    assert!(
        !fx.iter().any(|e| matches!(e, Effect::Plan { .. })),
        "a clarify is never planned"
    );
    assert_eq!(app.overlay.candidate_boxes, boxes);
    let t = screen(&mut app, 120, 32);
    let c = app.theme.clarify;
    assert!(
        t.backend()
            .buffer()
            .content()
            .iter()
            .any(|cell| cell.symbol() == "▀" && (cell.fg == c || cell.bg == c)),
        "candidates not drawn"
    );
}

#[test]
fn snapshot_help_overlay() {
    let (mut app, _) = app_with_scene();
    app.handle(key(KeyCode::Char('?')));
    assert!(app.help);
    insta::assert_snapshot!(text(&screen(&mut app, 120, 32)));
}

#[test]
fn snapshot_too_small_window() {
    let (mut app, _) = app_with_scene();
    insta::assert_snapshot!(text(&screen(&mut app, 60, 12)));
}

#[test]
fn kitty_and_sixel_terminals_get_the_image_as_graphics() {
    use ratatui_image::picker::ProtocolType;
    for (proto, marker) in [
        (ProtocolType::Kitty, "\x1b_G"),
        (ProtocolType::Sixel, "\x1bP"),
    ] {
        let (mut app, t0) = app_with_card(true);
        app.now = t0;
        let mut gfx = ui::Graphics::with_protocol(proto);
        let mut t = Terminal::new(TestBackend::new(120, 32)).unwrap();
        t.draw(|f| {
            ui::render_with(&app, f, &mut gfx);
        })
        .unwrap();
        let buf = t.backend().buffer();
        let found = buf.content().iter().any(|c| c.symbol().contains(marker));
        assert!(found, "{proto:?}: no graphics escape in the buffer");
        // No half-blocks drawn in that case.
        assert!(!buf.content().iter().any(|c| c.symbol() == "▀"));
    }
}

// ---------------------------------------------------------------- a full screen

/// A 200x60 screen with a confirm card and 200 transcript lines: the card is whole
/// (read off the cells), the newest transcript line is on screen, and the frame time
/// is `cargo bench --bench render` (benches/render.rs), not a timed test.
#[test]
fn a_200x60_frame_with_200_lines_shows_the_card_and_the_newest_line() {
    let (mut app, t0) = app_with_card(true);
    for i in 0..200 {
        app.say(qwengrasp::tui::app::Who::System, format!("line {i}: a fairly long transcript line that wraps around the panel once or twice for good measure"));
    }
    app.now = t0;
    let card = app.card.clone().unwrap();
    let t = screen::draw(&mut app, 200, 60);
    let buf = t.backend().buffer();
    assert!(screen::card_whole_on(buf, &card, "Ctrl+Y"));
    let text = screen::text(buf);
    assert!(text.contains("line 199:"), "{text}");
    assert!(
        !text.contains("line 150:"),
        "the transcript follows its end"
    );
    assert_eq!(app.card_seen.map(|s| s.whole()), Some(true));
}

// ---------------------------------------------------------------- live session

/// A backend that keeps the text of every frame it flushes, for watching a running
/// session from the test.
struct Recording {
    inner: TestBackend,
    frames: Arc<Mutex<Vec<(Instant, String)>>>,
}

impl Backend for Recording {
    type Error = <TestBackend as Backend>::Error;
    fn draw<'a, I>(&mut self, content: I) -> Result<(), Self::Error>
    where
        I: Iterator<Item = (u16, u16, &'a Cell)>,
    {
        self.inner.draw(content)
    }
    fn hide_cursor(&mut self) -> Result<(), Self::Error> {
        self.inner.hide_cursor()
    }
    fn show_cursor(&mut self) -> Result<(), Self::Error> {
        self.inner.show_cursor()
    }
    fn get_cursor_position(&mut self) -> Result<Position, Self::Error> {
        self.inner.get_cursor_position()
    }
    fn set_cursor_position<P: Into<Position>>(&mut self, p: P) -> Result<(), Self::Error> {
        self.inner.set_cursor_position(p)
    }
    fn clear(&mut self) -> Result<(), Self::Error> {
        self.inner.clear()
    }
    fn clear_region(&mut self, c: ratatui::backend::ClearType) -> Result<(), Self::Error> {
        self.inner.clear_region(c)
    }
    fn size(&self) -> Result<Size, Self::Error> {
        self.inner.size()
    }
    fn window_size(&mut self) -> Result<ratatui::backend::WindowSize, Self::Error> {
        self.inner.window_size()
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        let buf = self.inner.buffer();
        let mut s = String::new();
        for y in 0..buf.area.height {
            for x in 0..buf.area.width {
                s.push_str(buf[(x, y)].symbol());
            }
            s.push('\n');
        }
        self.frames.lock().unwrap().push((Instant::now(), s));
        self.inner.flush()
    }
}

/// A running session on the fixture scenes with `config`, drawn on a recording
/// backend of `w` x `h` cells: its task, the key sender and the frames drawn.
#[allow(clippy::type_complexity)]
fn live_session(
    config: qwengrasp::config::AppConfig,
    w: u16,
    h: u16,
) -> (
    tokio::task::JoinHandle<qwengrasp::tui::run::Tui>,
    tokio::sync::mpsc::UnboundedSender<std::io::Result<CtEvent>>,
    Arc<Mutex<Vec<(Instant, String)>>>,
) {
    let (task, keys, frames, _) = live_session_with(config, w, h, qwengrasp::viz::RerunSink::Off);
    (task, keys, frames)
}

/// [`live_session`] with a Rerun sink, and the channel the runtime's tasks report on
/// (to deliver late results as a slow task would); the task returns the session when
/// the keys end.
#[allow(clippy::type_complexity)]
fn live_session_with(
    config: qwengrasp::config::AppConfig,
    w: u16,
    h: u16,
    rerun: qwengrasp::viz::RerunSink,
) -> (
    tokio::task::JoinHandle<qwengrasp::tui::run::Tui>,
    tokio::sync::mpsc::UnboundedSender<std::io::Result<CtEvent>>,
    Arc<Mutex<Vec<(Instant, String)>>>,
    tokio::sync::mpsc::UnboundedSender<Event>,
) {
    live_session_in(fixtures(), config, w, h, rerun)
}

/// [`live_session_with`] on the scenes of `scenes_dir`.
#[allow(clippy::type_complexity)]
fn live_session_in(
    scenes_dir: PathBuf,
    config: qwengrasp::config::AppConfig,
    w: u16,
    h: u16,
    rerun: qwengrasp::viz::RerunSink,
) -> (
    tokio::task::JoinHandle<qwengrasp::tui::run::Tui>,
    tokio::sync::mpsc::UnboundedSender<std::io::Result<CtEvent>>,
    Arc<Mutex<Vec<(Instant, String)>>>,
    tokio::sync::mpsc::UnboundedSender<Event>,
) {
    let opts = qwengrasp::tui::run::TuiOptions {
        scenes_dir,
        config,
        prompts: qwengrasp::vlm::prompts::Prompts::built_in(),
        transcript: false,
        rerun,
    };
    let mut session = qwengrasp::tui::run::Tui::new(opts).unwrap();
    let events = session.events();
    let frames = Arc::new(Mutex::new(Vec::new()));
    let backend = Recording {
        inner: TestBackend::new(w, h),
        frames: frames.clone(),
    };
    let (ktx, mut krx) = tokio::sync::mpsc::unbounded_channel::<std::io::Result<CtEvent>>();
    let keys = futures_util::stream::poll_fn(move |cx| krx.poll_recv(cx));
    let task = tokio::spawn(async move {
        let mut terminal = Terminal::new(backend).unwrap();
        session.run(&mut terminal, keys).await.unwrap();
        session
    });
    (task, ktx, frames, events)
}

/// An OpenAI-compatible server that streams `pieces` one every `gap`.
async fn slow_server(pieces: Vec<String>, gap: Duration) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    tokio::spawn(async move {
        let (mut s, _) = l.accept().await.unwrap();
        // Read the head and the body (by Content-Length).
        let mut buf = Vec::new();
        let mut tmp = [0u8; 8192];
        loop {
            let n = s.read(&mut tmp).await.unwrap();
            buf.extend_from_slice(&tmp[..n]);
            if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                let head = String::from_utf8_lossy(&buf[..i]).to_ascii_lowercase();
                let len: usize = head
                    .lines()
                    .find_map(|l| {
                        l.strip_prefix("content-length:")
                            .map(|v| v.trim().parse().unwrap())
                    })
                    .unwrap_or(0);
                while buf.len() < i + 4 + len {
                    let n = s.read(&mut tmp).await.unwrap();
                    buf.extend_from_slice(&tmp[..n]);
                }
                break;
            }
        }
        s.write_all(
            b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nConnection: close\r\n\r\n",
        )
        .await
        .unwrap();
        for p in pieces {
            let chunk = serde_json::json!({"choices":[{"index":0,"delta":{"content":p},"finish_reason":null}]});
            s.write_all(format!("data: {chunk}\n\n").as_bytes())
                .await
                .unwrap();
            s.flush().await.unwrap();
            tokio::time::sleep(gap).await;
        }
        let end = serde_json::json!({"choices":[{"index":0,"delta":{},"finish_reason":"stop"}]});
        s.write_all(format!("data: {end}\n\ndata: [DONE]\n\n").as_bytes())
            .await
            .unwrap();
        let _ = s.shutdown().await;
    });
    format!("http://{addr}/v1")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_echo_and_frames_redraw_while_a_reply_streams() {
    // Qwen3-VL answers on 0..1000: the red box of synth-table-three.
    let reply = r#"{"kind":"irrelevant","target":null,"bbox_2d":null,"reply":"I pick up objects for you."}"#;
    let pieces: Vec<String> = reply
        .as_bytes()
        .chunks(12)
        .map(|c| String::from_utf8(c.to_vec()).unwrap())
        .collect();
    let n_pieces = pieces.len();
    let url = slow_server(pieces, Duration::from_millis(150)).await;
    let mut config = qwengrasp::config::AppConfig::default();
    config.vlm.endpoint = Some(url);
    config.vlm.model = "qwen3-vl-8b-instruct".into();
    config.vlm.retries = 0;
    let (task, ktx, frames) = live_session(config, 140, 36);
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    tokio::time::sleep(Duration::from_millis(400)).await; // the scene loads
    for c in "who are you?".chars() {
        send(KeyCode::Char(c), KeyModifiers::NONE);
    }
    send(KeyCode::Enter, KeyModifiers::NONE);
    let asked = Instant::now();
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Typing while the reply streams.
    for c in "next: grasp".chars() {
        send(KeyCode::Char(c), KeyModifiers::NONE);
    }
    let typed_at = Instant::now();
    let stream_time = Duration::from_millis(150) * n_pieces as u32;
    tokio::time::sleep(stream_time + Duration::from_millis(800)).await;
    send(KeyCode::Char('c'), KeyModifiers::CONTROL);
    send(KeyCode::Char('c'), KeyModifiers::CONTROL);
    tokio::time::timeout(Duration::from_secs(5), task)
        .await
        .unwrap()
        .unwrap();

    let frames = frames.lock().unwrap();
    let done_at = frames
        .iter()
        .find(|(_, s)| s.contains("IRRELEVANT"))
        .map(|(t, _)| *t)
        .expect("the verdict was shown");
    // The typed text was on screen, with the reply still streaming, before it ended.
    let echoed = frames
        .iter()
        .find(|(t, s)| *t >= typed_at && s.contains("next: grasp"))
        .map(|(t, _)| *t)
        .expect("typed keys were echoed");
    assert!(echoed < done_at, "keys echoed only after the reply ended");
    assert!(
        echoed.duration_since(typed_at) < Duration::from_millis(200),
        "echo took {:?}",
        echoed.duration_since(typed_at)
    );
    // Partial text was shown before the whole reply arrived.
    assert!(
        frames
            .iter()
            .any(|(t, s)| *t < done_at && s.contains("\"kind\"")),
        "no partial text before the end"
    );
    let during = frames
        .iter()
        .filter(|(t, _)| *t > asked && *t < done_at)
        .count();
    assert!(during >= 5, "only {during} frames while streaming");
    let last = &frames.last().unwrap().1;
    assert!(last.contains("I pick up objects for you."), "{last}");
}

/// The terminal on the b-CAP backend of `fake`. The fixture objects stand 0.5 m from
/// the base: beyond the COBOTTA, within a UR5e.
fn bcap_config(fake: &fake_bcap::FakeController) -> qwengrasp::config::AppConfig {
    let mut config = qwengrasp::config::AppConfig::default();
    config.arm.url = format!("bcap://{}", fake.addr());
    config.arm.model = "ur5e".into();
    config
}

/// Issue 6's operator check, automated: the TUI on a scene with `camera_to_base`,
/// driving the b-CAP backend against the fake controller. Without the confirm key
/// only connection traffic reaches the controller; Ctrl+Y sends exactly one move
/// sequence; Ctrl+X during it sends Robot_Halt.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bcap_moves_only_after_ctrl_y_and_halts_on_ctrl_x() {
    use fake_bcap::{FakeConfig, FakeController};
    use qwengrasp::arm::bcap::func;
    let fake = FakeController::start(FakeConfig {
        move_duration: Duration::from_millis(1500),
        joints_deg: fake_bcap::home_deg("ur5e"),
        ..FakeConfig::default()
    })
    .await
    .unwrap();
    let (task, ktx, frames) = live_session(bcap_config(&fake), 140, 40);
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    let motion = |ids: &[i32]| {
        ids.iter()
            .filter(|&&i| {
                i == func::ROBOT_EXECUTE || i == func::ROBOT_MOVE || i == func::ROBOT_HALT
            })
            .count()
    };
    tokio::time::sleep(Duration::from_millis(400)).await;
    send(KeyCode::Right, KeyModifiers::NONE); // synth-table-three
    tokio::time::sleep(Duration::from_millis(300)).await;
    for c in "grasp the red box".chars() {
        send(KeyCode::Char(c), KeyModifiers::NONE);
    }
    send(KeyCode::Enter, KeyModifiers::NONE);
    tokio::time::sleep(Duration::from_millis(1200)).await;
    // A card is on screen; keys that are not the confirm key send nothing.
    assert!(
        frames
            .lock()
            .unwrap()
            .last()
            .unwrap()
            .1
            .contains("CONFIRM GRASP")
    );
    for c in "yes".chars() {
        send(KeyCode::Char(c), KeyModifiers::NONE);
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        motion(&fake.function_ids()),
        0,
        "moved without Ctrl+Y: {:?}",
        fake.commands()
    );
    send(KeyCode::Char('u'), KeyModifiers::CONTROL); // clear the typed "yes"
    send(KeyCode::Char('y'), KeyModifiers::CONTROL);
    tokio::time::sleep(Duration::from_millis(2200)).await; // into the second move
    send(KeyCode::Char('x'), KeyModifiers::CONTROL);
    tokio::time::sleep(Duration::from_millis(600)).await;
    send(KeyCode::Char('c'), KeyModifiers::CONTROL);
    send(KeyCode::Char('c'), KeyModifiers::CONTROL);
    tokio::time::timeout(Duration::from_secs(5), task)
        .await
        .unwrap()
        .unwrap();

    let ids = fake.function_ids();
    let take_arm = fake
        .commands()
        .iter()
        .filter(|c| c.contains("TakeArm"))
        .count();
    assert_eq!(take_arm, 1, "{:?}", fake.commands());
    let moves = ids.iter().filter(|&&i| i == func::ROBOT_MOVE).count();
    assert!((1..=2).contains(&moves), "{:?}", fake.commands());
    let halt_at = ids
        .iter()
        .position(|&i| i == func::ROBOT_HALT)
        .expect("Robot_Halt sent");
    assert!(
        !ids[halt_at..].contains(&func::ROBOT_MOVE),
        "a move after the halt"
    );
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    assert!(last.contains("halted"), "{last}");
}

/// A real arm's session lost while idle: the status bar says so within a tick or two,
/// and the confirm key is refused (nothing can be sent).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_arm_connection_shows_and_blocks_the_confirm_key() {
    use fake_bcap::{FakeConfig, FakeController};
    let fake = FakeController::start(FakeConfig {
        joints_deg: fake_bcap::home_deg("ur5e"),
        ..FakeConfig::default()
    })
    .await
    .unwrap();
    let (task, ktx, frames) = live_session(bcap_config(&fake), 140, 40);
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    let t = Instant::now();
    wait_for_frame(&frames, t, "arm connected:").await;
    send(KeyCode::Right, KeyModifiers::NONE); // synth-table-three
    wait_for_frame(&frames, t, "red box, blue can").await;
    type_and_wait(&ktx, &frames, "grasp the red box", "CONFIRM GRASP").await;
    let dropped = Instant::now();
    drop(fake); // the controller goes away
    wait_for_frame(&frames, dropped, "connection lost").await;
    let shown = dropped.elapsed();
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    assert!(last.contains("disconnected"), "{last}");
    let t = Instant::now();
    send(KeyCode::Char('y'), KeyModifiers::CONTROL);
    wait_for_frame(&frames, t, "the arm is not connected").await;
    let _ = quit_session(&ktx, task).await;
    assert!(shown < Duration::from_secs(2), "loss shown after {shown:?}");
}

/// A controller that is not up when the terminal starts (a cell whose controller boots
/// slowly): the session says it is not connected, retries on its own, connects once the
/// controller listens, sends nothing while doing so, and the confirm key then works.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_controller_that_starts_late_is_connected_by_the_retry() {
    use fake_bcap::{FakeConfig, FakeController};
    use qwengrasp::arm::bcap::func;
    // A port nothing listens on yet (the std listener closes when dropped).
    let addr = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let mut config = qwengrasp::config::AppConfig::default();
    config.arm.url = format!("bcap://{addr}");
    config.arm.model = "ur5e".into();
    let (task, ktx, frames) = live_session(config, 140, 40);
    let t = Instant::now();
    wait_for_frame(&frames, t, "arm not connected").await;
    wait_for_frame(&frames, t, "disconnected, retry in").await;
    let fake = FakeController::bind(
        &addr.to_string(),
        FakeConfig {
            joints_deg: fake_bcap::home_deg("ur5e"),
            ..FakeConfig::default()
        },
    )
    .await
    .unwrap();
    let up = Instant::now();
    wait_for_frame(&frames, up, "arm connected:").await;
    let connected_after = up.elapsed();
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    assert!(last.contains("connected"), "{last}");
    let moving = |ids: &[i32]| {
        ids.iter()
            .filter(|&&i| matches!(i, func::ROBOT_EXECUTE | func::ROBOT_MOVE))
            .count()
    };
    assert_eq!(moving(&fake.function_ids()), 0, "{:?}", fake.commands());
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    send(KeyCode::Right, KeyModifiers::NONE); // synth-table-three
    wait_for_frame(&frames, up, "red box, blue can").await;
    type_and_wait(&ktx, &frames, "grasp the red box", "CONFIRM GRASP").await;
    assert_eq!(moving(&fake.function_ids()), 0, "{:?}", fake.commands());
    let t = Instant::now();
    send(KeyCode::Char('y'), KeyModifiers::CONTROL);
    wait_for_frame(&frames, t, "Confirmed with").await;
    let t0 = Instant::now();
    while !fake.function_ids().contains(&func::ROBOT_MOVE) {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "{:?}",
            fake.commands()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let _ = quit_session(&ktx, task).await;
    // The back-off waits at most 10 s between tries.
    assert!(
        connected_after < Duration::from_secs(11),
        "connected after {connected_after:?}"
    );
}

/// Issue 11, point 1, through the runtime: loads that arrive late (a scene the operator
/// left, an older load of the scene on screen) never become what the model grounds on
/// or the planner plans on. The card names the scene on screen, its box is that scene's,
/// and only that card executes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_scene_loads_never_ground_plan_or_move() {
    let mut config = qwengrasp::config::AppConfig::default();
    config.arm.model = "ur5e".into();
    let (task, ktx, frames, events) =
        live_session_with(config, 140, 48, qwengrasp::viz::RerunSink::Off);
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    let t = Instant::now();
    wait_for_frame(&frames, t, "yellow box, white bottle").await; // scene 1: load 1
    send(KeyCode::Right, KeyModifiers::NONE); // scene 2: load 2
    wait_for_frame(&frames, t, "red box, blue can").await;
    let t = Instant::now();
    send(KeyCode::Left, KeyModifiers::NONE); // scene 1 again: load 3
    wait_for_frame(&frames, t, "yellow box, white bottle").await;
    // Late deliveries: scene 2's load, and the first load of scene 1.
    for frame in [
        FrameId {
            scene_index: 1,
            generation: 2,
        },
        FrameId {
            scene_index: 0,
            generation: 1,
        },
    ] {
        events.send(Event::SceneLoaded(Ok(loaded(frame)))).unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    assert!(last.contains("scene 1/3"), "{last}");
    // The left scene's object is not on screen: no grasp, no card.
    type_and_wait(&ktx, &frames, "give me the red box", "ERRONEOUS").await;
    assert!(
        !frames
            .lock()
            .unwrap()
            .last()
            .unwrap()
            .1
            .contains("CONFIRM GRASP")
    );
    // The scene on screen's object: the card has its box, on its scene.
    type_and_wait(&ktx, &frames, "give me the yellow box", "CONFIRM GRASP").await;
    let scenes = scene_list(&fixtures()).unwrap();
    let want = qwengrasp::vlm::offline::OfflineGrounder::new(String::new())
        .ground(
            &Scene::load(&scenes[0]).unwrap(),
            "give me the yellow box",
            None,
        )
        .box_px()
        .unwrap();
    let card = format!(
        "[{}, {}, {}, {}] on synth-clutter-five",
        want.x1, want.y1, want.x2, want.y2
    );
    wait_for_frame(&frames, t, &card).await;
    let t = Instant::now();
    send(KeyCode::Char('y'), KeyModifiers::CONTROL);
    wait_for_frame(&frames, t, "the grasp was executed").await;
    let _ = quit_session(&ktx, task).await;
}

/// A frame without labels in the terminal: the objects' numbers are drawn on the
/// image, the header says how many were found, a kind of object is asked about (no
/// card), and the operator's number answers it: the card is for that mark's box.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mark_number_answers_a_clarify_on_a_frame_without_labels() {
    let mut config = qwengrasp::config::AppConfig::default();
    config.arm.model = "ur5e".into();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/unlabelled");
    let (task, ktx, frames, _) =
        live_session_in(dir.clone(), config, 140, 48, qwengrasp::viz::RerunSink::Off);
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    let t = Instant::now();
    wait_for_frame(&frames, t, "scene_000").await;
    send(KeyCode::Right, KeyModifiers::NONE);
    wait_for_frame(
        &frames,
        t,
        "no labels: 6 objects found, numbered on the image",
    )
    .await;
    let scene = Scene::load(&dir.join("scene_001")).unwrap();
    let found = qwengrasp::vlm::offline::find_marks(&scene).unwrap();
    assert_eq!(found.objects.len(), 6);
    // Every number is drawn in the panel (the screen's right part).
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    let panel: String = last
        .lines()
        .map(|l| l.chars().skip(70).collect::<String>())
        .collect();
    for n in 1..=6 {
        assert!(
            panel.contains(&n.to_string()),
            "mark {n} not drawn:\n{last}"
        );
    }
    type_and_wait(&ktx, &frames, "grab the duck", "CLARIFY").await;
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    assert!(!last.contains("CONFIRM GRASP"), "{last}");
    assert!(last.contains("Which number"), "{last}");
    let t = Instant::now();
    type_and_wait(&ktx, &frames, "3", "CONFIRM GRASP").await;
    let b = found.objects[2].box_px;
    wait_for_frame(
        &frames,
        t,
        &format!("mark 3) [{}, {}, {}, {}]", b.x1, b.y1, b.x2, b.y2),
    )
    .await;
    let _ = quit_session(&ktx, task).await;
}

#[path = "common/fake_bcap.rs"]
mod fake_bcap;

#[path = "common/rrd.rs"]
mod rrd;

/// Types `line` and Enter, then waits for a frame with `needle` drawn after that.
async fn type_and_wait(
    ktx: &tokio::sync::mpsc::UnboundedSender<std::io::Result<CtEvent>>,
    frames: &Arc<Mutex<Vec<(Instant, String)>>>,
    line: &str,
    needle: &str,
) {
    let t = Instant::now();
    for c in line.chars().map(KeyCode::Char).chain([KeyCode::Enter]) {
        let k = KeyEvent::new(c, KeyModifiers::NONE);
        ktx.send(Ok(CtEvent::Key(k))).unwrap();
    }
    wait_for_frame(frames, t, needle).await;
}

/// Ctrl+C twice, then the session back from its task (within 5 s).
async fn quit_session(
    ktx: &tokio::sync::mpsc::UnboundedSender<std::io::Result<CtEvent>>,
    task: tokio::task::JoinHandle<qwengrasp::tui::run::Tui>,
) -> qwengrasp::tui::run::Tui {
    for _ in 0..2 {
        let k = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
        ktx.send(Ok(CtEvent::Key(k))).unwrap();
    }
    tokio::time::timeout(Duration::from_secs(5), task)
        .await
        .unwrap()
        .unwrap()
}

/// Waits (up to 15 s) until a frame drawn after `since` contains `needle`.
async fn wait_for_frame(frames: &Arc<Mutex<Vec<(Instant, String)>>>, since: Instant, needle: &str) {
    let t0 = Instant::now();
    loop {
        if frames
            .lock()
            .unwrap()
            .iter()
            .any(|(t, s)| *t >= since && s.contains(needle))
        {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "no frame with '{needle}'; last frame:\n{}",
            frames
                .lock()
                .unwrap()
                .last()
                .map(|f| f.1.clone())
                .unwrap_or_default()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Issue 5: a two-scene, three-turn terminal session (offline grounder, sim UR5e)
/// logged to an `.rrd`, read back with rerun's query engine: the entity paths, both
/// timelines, and the grasp turns' boxes and labels as the verdicts gave them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rerun_log_of_a_two_scene_three_turn_session_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let rrd_path = dir.path().join("session.rrd");
    let mut config = qwengrasp::config::AppConfig::default();
    config.arm.model = "ur5e".into();
    let (task, ktx, frames, _) = live_session_with(
        config,
        140,
        40,
        qwengrasp::viz::RerunSink::Save(rrd_path.clone()),
    );
    let send =
        |c: KeyCode, m: KeyModifiers| ktx.send(Ok(CtEvent::Key(KeyEvent::new(c, m)))).unwrap();
    let type_line = |s: &str| {
        for c in s.chars() {
            send(KeyCode::Char(c), KeyModifiers::NONE);
        }
        send(KeyCode::Enter, KeyModifiers::NONE);
    };
    let t = Instant::now();
    wait_for_frame(&frames, t, "yellow box, white bottle").await;
    // Turn 1 (scene 1): a grasp; turn 2 (scene 1): not a grasp request.
    type_line("give me the yellow box");
    wait_for_frame(&frames, t, "CONFIRM GRASP").await;
    // Confirmed: the sim arm runs its four steps.
    let t = Instant::now();
    send(KeyCode::Char('y'), KeyModifiers::CONTROL);
    wait_for_frame(&frames, t, "the grasp was executed").await;
    let t = Instant::now();
    type_line("who are you?");
    wait_for_frame(&frames, t, "IRRELEVANT").await;
    // Scene 2, turn 3: a grasp.
    send(KeyCode::Right, KeyModifiers::NONE);
    let t = Instant::now();
    wait_for_frame(&frames, t, "red box, blue can").await;
    type_line("give me the blue can");
    wait_for_frame(&frames, t, "CONFIRM GRASP").await;
    let last = frames.lock().unwrap().last().unwrap().1.clone();
    assert!(
        last.contains("viewer rrd "),
        "status bar names the file:\n{last}"
    );
    let mut session = quit_session(&ktx, task).await;
    assert!(session.finish(), "the file sink closed within the bound");

    let log = rrd::read(&rrd_path);
    rrd::assert_scene_and_grasp_logged(&log);
    for e in ["world", "world/arm/links", "world/arm/path"] {
        assert!(log.entities.contains(e), "no {e} in {:?}", log.entities);
    }
    // The boxes the offline grounder gives for the two grasp instructions.
    let grounder = qwengrasp::vlm::offline::OfflineGrounder::new(String::new());
    let scenes = scene_list(&fixtures()).unwrap();
    let expect = |scene: &Path, what: &str| {
        let s = Scene::load(scene).unwrap();
        let v = grounder.ground(&s, what, None);
        assert_eq!(v.kind(), VerdictKind::Grasp);
        v.box_px().unwrap()
    };
    let b1 = expect(&scenes[0], "give me the yellow box");
    let b3 = expect(&scenes[1], "give me the blue can");
    let rows = rrd::boxes(&log, "world/camera/image/detections");
    assert_eq!(rows.len(), 2, "two grasp turns drew boxes: {rows:?}");
    let as_f = |b: PixelBox| [b.x1 as f32, b.y1 as f32, b.x2 as f32, b.y2 as f32];
    assert_eq!((rows[0].scene, rows[0].turn), (0, 1));
    assert_eq!(
        rows[0].boxes,
        vec![(as_f(b1), "yellow box · grasp".to_string())]
    );
    assert_eq!((rows[1].scene, rows[1].turn), (1, 3));
    assert_eq!(
        rows[1].boxes,
        vec![(as_f(b3), "blue can · grasp".to_string())]
    );
    // The chat has every turn and verdict, on its turn.
    let chat = rrd::texts(&log, "chat");
    for (turn, needle) in [
        (1, "operator: give me the yellow box"),
        (1, "GRASP"),
        (2, "operator: who are you?"),
        (2, "IRRELEVANT"),
        (3, "operator: give me the blue can"),
        (3, "plan: score"),
    ] {
        assert!(
            chat.iter().any(|(t, s)| *t == turn && s.contains(needle)),
            "no '{needle}' at turn {turn} in {chat:#?}"
        );
    }
    // The confirmed motion moved the drawn arm through its steps, in turn 1.
    let steps = rrd::texts_of(
        &log,
        "world/arm/current",
        rerun::LineStrips3D::descriptor_labels().component,
    );
    assert_eq!(
        steps,
        ["pre-grasp", "approach", "close", "lift"]
            .map(|n| (1, n.to_string()))
            .to_vec()
    );
    assert!(
        chat.iter().any(|(t, s)| *t == 1 && s.contains("confirm")),
        "no confirmation in {chat:#?}"
    );
    // The chosen grasp carries its score and width.
    assert!(rrd::has(
        &log,
        "world/grasp/chosen",
        rerun::LineStrips3D::descriptor_labels().component
    ));
}

/// Issue 5: with a gRPC sink that cannot connect, quitting is not held up: the log
/// closes within its 500 ms bound after the event loop ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quitting_with_an_unreachable_viewer_takes_under_a_second() {
    // A port with nothing behind it.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let config = qwengrasp::config::AppConfig::default();
    let (task, ktx, frames, _) =
        live_session_with(config, 140, 40, qwengrasp::viz::RerunSink::Connect(url));
    let t = Instant::now();
    wait_for_frame(&frames, t, "yellow box, white bottle").await;
    type_and_wait(&ktx, &frames, "give me the yellow box", "CONFIRM GRASP").await;
    let quit = Instant::now();
    let mut session = quit_session(&ktx, task).await;
    session.finish();
    let took = quit.elapsed();
    assert!(took < Duration::from_secs(1), "quitting took {took:?}");
}

/// Issue 29, point 1. At 80x24 the card is laid out to fit (over the middle rows) and
/// every line of it is on screen, so the confirm key sends it; a card too long for the
/// window (a long list of notes) is drawn cut, with a mark, and the confirm key sends
/// nothing and says why, until a larger window shows it whole; a card under the help
/// is not sent either.
#[test]
fn a_card_is_sent_only_when_the_screen_showed_all_of_it() {
    let (mut app, _) = app_with_card(true);
    let card = app.card.clone().unwrap();
    let t = screen::draw(&mut app, 80, 24);
    let buf = t.backend().buffer();
    assert!(
        screen::card_whole_on(buf, &card, "Ctrl+Y"),
        "{}",
        screen::text(buf)
    );
    assert_eq!(app.card_seen.map(|s| s.whole()), Some(true));
    let fx = app.handle(ctrl('y'));
    assert!(executes(&fx));

    // The same card with 12 notes: it cannot fit 80x24.
    let (mut app, _) = app_with_card(true);
    let mut long = app.card.clone().unwrap();
    long.plan.notes = (1..=12)
        .map(|i| format!("note {i}: a remark long enough to take most of a row of the card"))
        .collect();
    app.card = Some(long.clone());
    let t = screen::draw(&mut app, 80, 24);
    let s = screen::text(t.backend().buffer());
    assert!(!screen::card_whole_on(
        t.backend().buffer(),
        &long,
        "Ctrl+Y"
    ));
    assert!(
        s.contains("more rows: enlarge the window; Ctrl+Y is refused"),
        "{s}"
    );
    assert!(s.contains("card not shown whole: Ctrl+Y refused"), "{s}");
    let fx = app.handle(ctrl('y'));
    assert!(!executes(&fx));
    let said = &app.chat.last().unwrap().text;
    assert!(
        said.starts_with("Not sent: ") && said.contains("rows are off screen in this 80x24 window"),
        "{said}"
    );
    assert_eq!(app.card.as_ref(), Some(&long), "the card stays");
    // Too small to draw at all: refused.
    screen::draw(&mut app, 70, 22);
    assert!(!executes(&app.handle(ctrl('y'))));
    assert!(app.chat.last().unwrap().text.contains("too small"));
    // With the help open over it: refused.
    let t = screen::draw(&mut app, 200, 50);
    assert!(screen::card_whole_on(t.backend().buffer(), &long, "Ctrl+Y"));
    app.handle(key(KeyCode::F(1)));
    screen::draw(&mut app, 200, 50);
    assert!(!executes(&app.handle(ctrl('y'))));
    assert!(app.chat.last().unwrap().text.contains("help is drawn over"));
    app.handle(key(KeyCode::Esc));
    // At 200x50 all of it is on screen: sent.
    screen::draw(&mut app, 200, 50);
    let fx = app.handle(ctrl('y'));
    assert!(
        fx.iter()
            .any(|e| matches!(e, Effect::Execute(c) if **c == long))
    );
}
