//! The first screen's words: a short welcome at the top of the transcript until the
//! operator sends the first instruction, and the input's placeholder. Both take their
//! example instructions from the labelled objects of the scene on screen, and the
//! welcome names the keys as the key table ([`crate::keys::KEY_TABLE`]) does, so a
//! configured confirm or halt key is the one it shows.

use super::app::{App, Who};
use crate::keys::{Action, KEY_TABLE, Keymap, When};
use crate::scene::Scene;

/// Up to two instructions for `scene`, built from its first two labelled objects ("give
/// me the red box", "pick up the blue can"); a scene with one object gets one and
/// "what can you do?"; an unlabelled scene none.
pub fn examples(scene: &Scene) -> Vec<String> {
    let labels: Vec<&str> = scene
        .meta
        .objects
        .iter()
        .map(|o| o.label.as_str())
        .collect();
    match labels.as_slice() {
        [] => Vec::new(),
        [only] => vec![format!("give me the {only}"), "what can you do?".into()],
        [a, b, ..] => vec![format!("give me the {a}"), format!("pick up the {b}")],
    }
}

/// How the help overlay names the keys of `action` ("Ctrl+Y", "? or F1"): the label of
/// the key table's row for it.
pub fn key_label(keymap: &Keymap, action: Action) -> Option<String> {
    let row = KEY_TABLE.iter().find(|b| {
        b.keys
            .iter()
            .any(|k| k.action == action && k.when != When::HelpOpen)
    })?;
    keymap
        .help()
        .into_iter()
        .find(|(_, what)| what == row.help)
        .map(|(keys, _)| keys)
}

/// The welcome's lines (unwrapped), while the operator has sent nothing; empty after.
pub fn welcome(app: &App) -> Vec<String> {
    if app.chat.iter().any(|e| e.who == Who::Operator) {
        return Vec::new();
    }
    let key = |a: Action| key_label(&app.keymap, a).unwrap_or_else(|| "?".into());
    let mut lines = vec![
        "Welcome to qwengrasp. Type what the robot should pick up: it shows the grasp on a card and moves nothing until you confirm."
            .to_string(),
    ];
    if let Some(s) = &app.scene {
        let ex = examples(&s.scene);
        match ex.as_slice() {
            [a, b, ..] => lines.push(format!("Try \"{a}\" or \"{b}\".")),
            _ if app.status.vlm == "offline" && s.marks.as_ref().is_some_and(|m| !m.objects.is_empty()) => lines.push(
                "This scene has no labels: the objects found in it are numbered on the image. Say a number, or a colour, size, shape or place (\"the tallest one\", \"the red one on the left\"); kinds of object need a Qwen-VL server (--endpoint)."
                    .into(),
            ),
            _ if app.status.vlm == "offline" => lines.push(
                "This scene has no object labels, so the offline grounder cannot find objects in it; a Qwen-VL server can (--endpoint)."
                    .into(),
            ),
            _ => lines.push("Describe the object, e.g. \"the object on the left\".".into()),
        }
    }
    lines.push(format!(
        "{} confirms the card, {} halts a motion, {} shows all keys.",
        key(Action::Confirm),
        key(Action::Halt),
        key(Action::OpenHelp)
    ));
    lines
}

/// The input's placeholder: an example instruction for the scene on screen.
pub fn placeholder(scene: Option<&Scene>) -> String {
    match scene.and_then(|s| examples(s).into_iter().next()) {
        Some(e) => format!("Type an instruction (\"{e}\") or /help"),
        None => "Type an instruction or /help".into(),
    }
}

/// Sets the input's placeholder for the scene now on screen.
pub fn set_placeholder(app: &mut App) {
    let text = placeholder(app.scene.as_ref().map(|s| &*s.scene));
    app.input.set_placeholder_text(text);
}
