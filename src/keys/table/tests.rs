//! The key table: its entries, the help drawn from it, and configured confirm and halt
//! keys.

use super::*;

#[test]
fn motion_keys_must_be_chords() {
    assert!(Keymap::from_config("ctrl+y", "ctrl+x").is_ok());
    assert!(Keymap::from_config("f9", "ctrl+x").is_ok());
    for bad in ["enter", "y", "shift+y", "space", "ctrl+enter", "tab"] {
        assert!(Keymap::from_config(bad, "ctrl+x").is_err(), "{bad}");
    }
    // Keys the terminal already binds, as confirm or as halt.
    for bound in [
        "ctrl+j",
        "ctrl+J",
        "alt+enter",
        "ctrl+c",
        "f1",
        "ctrl+m",
        "ctrl+i",
        "ctrl+h",
        "alt+left",
        "ctrl+r",
    ] {
        let e = Keymap::from_config(bound, "ctrl+x").unwrap_err();
        assert!(
            matches!(
                e,
                KeymapError::AlreadyBound {
                    which: "confirm",
                    ..
                } | KeymapError::UnsafeConfirm(KeyError::Enter(_) | KeyError::AltChord(_))
            ),
            "{bound}: {e}"
        );
        let e = Keymap::from_config("ctrl+y", bound).unwrap_err();
        assert!(
            matches!(e, KeymapError::AlreadyBound { which: "halt", .. }),
            "{bound}: {e}"
        );
    }
    // Issue 29: a confirm key that a fixed row catches with extra modifiers (the
    // dispatcher's rule), and any Alt chord (Esc then the key forges it).
    let alt = |e: &KeymapError| matches!(e, KeymapError::UnsafeConfirm(KeyError::AltChord(_)));
    let bound_as = |e: &KeymapError, w: &str| matches!(e, KeymapError::AlreadyBound { what, .. } if what.contains(w));
    for (bad, is) in [
        (
            "ctrl+left",
            &(|e: &KeymapError| bound_as(e, "previous / next scene"))
                as &dyn Fn(&KeymapError) -> bool,
        ),
        ("ctrl+alt+j", &alt),
        ("ctrl+alt+c", &alt),
        ("ctrl+shift+c", &|e: &KeymapError| bound_as(e, "quit")),
        ("ctrl+down", &|e: &KeymapError| bound_as(e, "")),
        ("alt+y", &alt),
        ("alt+f2", &alt),
    ] {
        let e = Keymap::from_config(bad, "ctrl+x").unwrap_err();
        assert!(is(&e), "{bad}: {e}");
    }
    assert!(
        Keymap::from_config("alt+y", "ctrl+x")
            .unwrap_err()
            .to_string()
            .contains("Esc then the key")
    );
    assert_eq!(
        Keymap::from_config("ctrl+y", "ctrl+Y"),
        Err(KeymapError::HaltIsConfirm)
    );
    assert_eq!(
        Keymap::from_config("ctrl+x", "ctrl+x"),
        Err(KeymapError::HaltIsConfirm)
    );
    let k = KeyBinding::parse("Ctrl+Y").unwrap();
    assert_eq!(k.to_string(), "Ctrl+Y");
    assert!(k.matches(&KeyEvent::new(KeyCode::Char('y'), KeyModifiers::CONTROL)));
    assert!(!k.matches(&KeyEvent::new(KeyCode::Char('y'), KeyModifiers::NONE)));
}

/// The table reads presses as the hand-written dispatch did: extra modifiers on a
/// fixed key still count, `?` only without a chord, Alt+Enter is not Enter.
#[test]
fn table_dispatch() {
    let km = Keymap::default();
    let cx = KeyContext {
        help_open: false,
        input_empty: true,
        input_lines: 1,
    };
    let typing = KeyContext {
        input_empty: false,
        ..cx
    };
    let help = KeyContext {
        help_open: true,
        ..cx
    };
    let k = |c: KeyCode, m: KeyModifiers| KeyEvent::new(c, m);
    let a = |k: KeyEvent, cx: &KeyContext| km.action(&k, cx);
    assert_eq!(a(k(KeyCode::Enter, NONE), &cx), Some(Action::Submit));
    assert_eq!(a(k(KeyCode::Enter, CTRL), &cx), Some(Action::Submit));
    assert_eq!(a(k(KeyCode::Enter, ALT), &cx), Some(Action::Newline));
    assert_eq!(
        a(k(KeyCode::Char('j'), CTRL | ALT), &cx),
        Some(Action::Newline)
    );
    assert_eq!(
        a(k(KeyCode::Char('c'), CTRL | ALT), &help),
        Some(Action::Quit)
    );
    assert_eq!(a(k(KeyCode::Char('y'), CTRL), &help), Some(Action::Confirm));
    assert_eq!(
        a(k(KeyCode::Char('?'), KeyModifiers::SHIFT), &cx),
        Some(Action::OpenHelp)
    );
    assert_eq!(a(k(KeyCode::Char('?'), CTRL), &cx), None);
    assert_eq!(a(k(KeyCode::Char('?'), NONE), &typing), None);
    assert_eq!(a(k(KeyCode::F(1), NONE), &typing), Some(Action::OpenHelp));
    assert_eq!(a(k(KeyCode::Left, CTRL), &cx), Some(Action::PrevScene));
    assert_eq!(a(k(KeyCode::Left, NONE), &typing), None);
    assert_eq!(a(k(KeyCode::Left, ALT), &typing), Some(Action::PrevScene));
    assert_eq!(
        a(k(KeyCode::Char('q'), NONE), &help),
        Some(Action::CloseHelp)
    );
    assert_eq!(a(k(KeyCode::Char('x'), NONE), &help), None);
    assert_eq!(a(k(KeyCode::Left, ALT), &help), None);
    let many = KeyContext {
        input_lines: 2,
        ..typing
    };
    assert_eq!(a(k(KeyCode::Up, NONE), &many), None);
    assert_eq!(a(k(KeyCode::Up, NONE), &typing), Some(Action::HistoryBack));
    // Halt may be a key that a fixed row has with fewer modifiers: the configured
    // key wins.
    let km = Keymap::from_config("ctrl+y", "ctrl+pageup").unwrap();
    assert_eq!(
        km.action(&k(KeyCode::PageUp, CTRL), &cx),
        Some(Action::Halt)
    );
}
