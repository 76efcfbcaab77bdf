//! The terminal's first screen: the welcome at the top of the transcript and the
//! input's placeholder, both built from the scene on screen (insta snapshots on a
//! labelled and an unlabelled scene), the keys it names read from the keymap, and its
//! example instructions grounded by the offline grounder to the objects they name.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use chrono::TimeZone;
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Terminal;
use ratatui::backend::TestBackend;

use qwengrasp::keys::Keymap;
use qwengrasp::scene::{Scene, scene_list};
use qwengrasp::tui::app::{App, Effect, Event, FrameId, LoadedScene, StatusInfo, Who};
use qwengrasp::tui::theme::Themes;
use qwengrasp::tui::{ui, welcome};
use qwengrasp::vlm::VerdictKind;
use qwengrasp::vlm::offline::OfflineGrounder;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes")
}

fn status() -> StatusInfo {
    StatusInfo {
        vlm: "offline".into(),
        arm: "SIM ur5e".into(),
        arm_connected: true,
        viewer: "rrd".into(),
        image: "half-blocks".into(),
    }
}

/// The app as the terminal starts it on the fixture scenes, with `keymap`, the two
/// lines the runtime says first, and scene `index` loaded (`edit` changes it first).
fn started(keymap: Keymap, index: usize, edit: impl FnOnce(&mut Scene)) -> App {
    let theme = Themes::built_in().load("dark").unwrap();
    let scenes = scene_list(&fixtures()).unwrap();
    let mut app = App::new(scenes.clone(), keymap, theme, status(), Instant::now());
    app.say(
        Who::System,
        "Transcript: ~/.local/state/qwengrasp/transcripts/s.jsonl",
    );
    app.say(
        Who::System,
        "Rerun log: rrd ~/.local/state/qwengrasp/recordings/s.rrd",
    );
    let mut fx = app.start();
    for _ in 0..index {
        fx = app.handle(Event::Key(KeyEvent::new(
            KeyCode::Right,
            KeyModifiers::NONE,
        )));
    }
    let frame: FrameId = fx
        .iter()
        .find_map(|e| match e {
            Effect::LoadScene(f) => Some(*f),
            _ => None,
        })
        .expect("a scene load");
    let mut scene = Scene::load(&scenes[index]).unwrap();
    edit(&mut scene);
    let color = Arc::new(scene.load_color().unwrap());
    app.handle(Event::SceneLoaded(Ok(LoadedScene::new(
        frame,
        Arc::new(scene),
        color,
    ))));
    app
}

/// The screen as text (fixed timestamps; the image's half-blocks as '.').
fn screen_text(app: &mut App, w: u16, h: u16) -> String {
    let at = chrono::Local
        .with_ymd_and_hms(2026, 12, 13, 10, 0, 0)
        .single()
        .unwrap();
    for e in &mut app.chat {
        e.at = at;
    }
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| {
        ui::render(app, f);
    })
    .unwrap();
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
fn snapshot_first_screen_labelled_scene() {
    // synth-table-three: red box, blue can, green ball.
    let mut app = started(Keymap::default(), 1, |_| {});
    let text = screen_text(&mut app, 120, 32);
    assert!(text.contains("\"give me the red box\""), "{text}");
    insta::assert_snapshot!(text);
}

#[test]
fn snapshot_first_screen_unlabelled_scene() {
    // The labels stripped: the welcome says how to point at the objects found, and
    // their numbers are on the image.
    let mut app = started(Keymap::default(), 1, |s| s.meta.objects.clear());
    let text = screen_text(&mut app, 120, 32);
    assert!(
        text.contains("no labels: 3 objects found") && text.contains("Say a number"),
        "{text}"
    );
    for n in ["1", "2", "3"] {
        assert!(
            text.lines().any(|l| l.contains(&format!(".{n}."))),
            "mark {n}: {text}"
        );
    }
    assert!(
        !text.contains("blue mug") && !text.contains("red box"),
        "{text}"
    );
    insta::assert_snapshot!(text);
}

/// The welcome names the keys the keymap has: configured ones as configured.
#[test]
fn the_welcome_names_the_configured_keys() {
    let keymap = Keymap::from_config("f9", "ctrl+b").unwrap();
    let app = started(keymap, 1, |_| {});
    let w = welcome::welcome(&app).join("\n");
    assert!(w.contains("F9 confirms"), "{w}");
    assert!(w.contains("Ctrl+B halts"), "{w}");
    assert!(w.contains("? or F1"), "{w}");
    assert!(!w.contains("Ctrl+Y"), "{w}");
}

/// The welcome's and the placeholder's examples follow the scene on screen, and the
/// offline grounder grasps the very object each one names.
#[test]
fn the_examples_name_objects_of_the_scene_and_ground_to_them() {
    let g = OfflineGrounder::new("I am QwenGrasp.");
    for index in 0..3 {
        let app = started(Keymap::default(), index, |_| {});
        let scene = &app.scene.as_ref().unwrap().scene;
        let ex = welcome::examples(scene);
        assert_eq!(ex.len(), 2, "{ex:?}");
        let w = welcome::welcome(&app).join("\n");
        let placeholder = welcome::placeholder(Some(scene));
        assert!(placeholder.contains(&ex[0]), "{placeholder}");
        for (e, o) in ex.iter().zip(&scene.meta.objects) {
            assert!(w.contains(&format!("\"{e}\"")), "{w}");
            let v = g.ground(scene, e, None);
            assert_eq!(v.kind(), VerdictKind::Grasp, "{e}: {v:?}");
            assert_eq!(v.target(), Some(o.label.as_str()), "{e}: {v:?}");
        }
    }
}

/// Once the operator has sent an instruction the welcome is gone.
#[test]
fn the_welcome_goes_with_the_first_instruction() {
    let mut app = started(Keymap::default(), 1, |_| {});
    assert!(screen_text(&mut app, 120, 32).contains("Welcome to qwengrasp"));
    for c in "grasp the red box".chars() {
        app.handle(Event::Key(KeyEvent::new(
            KeyCode::Char(c),
            KeyModifiers::NONE,
        )));
    }
    app.handle(Event::Key(KeyEvent::new(
        KeyCode::Enter,
        KeyModifiers::NONE,
    )));
    assert!(welcome::welcome(&app).is_empty());
    assert!(!screen_text(&mut app, 120, 32).contains("Welcome to qwengrasp"));
}
