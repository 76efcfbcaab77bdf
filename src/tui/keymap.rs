//! Key bindings. The help overlay is generated from [`Keymap::help`], so what it says
//! is what the keys do.

use std::fmt;

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// One key with modifiers, e.g. `ctrl+y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyBinding {
    pub code: KeyCode,
    pub mods: KeyModifiers,
}

impl KeyBinding {
    pub const fn new(code: KeyCode, mods: KeyModifiers) -> Self {
        KeyBinding { code, mods }
    }

    pub fn ctrl(c: char) -> Self {
        KeyBinding::new(KeyCode::Char(c), KeyModifiers::CONTROL)
    }

    /// Parses `ctrl+y`, `alt+enter`, `f2`, `ctrl+shift+g`.
    pub fn parse(s: &str) -> Result<KeyBinding, String> {
        let mut mods = KeyModifiers::NONE;
        let parts: Vec<String> = s
            .split('+')
            .map(|p| p.trim().to_ascii_lowercase())
            .collect();
        let (key, rest) = parts.split_last().ok_or("empty key")?;
        for m in rest {
            mods |= match m.as_str() {
                "ctrl" | "control" => KeyModifiers::CONTROL,
                "alt" | "meta" => KeyModifiers::ALT,
                "shift" => KeyModifiers::SHIFT,
                other => return Err(format!("unknown modifier '{other}' in '{s}'")),
            };
        }
        let code = match key.as_str() {
            "enter" | "return" => KeyCode::Enter,
            "esc" | "escape" => KeyCode::Esc,
            "tab" => KeyCode::Tab,
            "space" => KeyCode::Char(' '),
            "backspace" => KeyCode::Backspace,
            "left" => KeyCode::Left,
            "right" => KeyCode::Right,
            "up" => KeyCode::Up,
            "down" => KeyCode::Down,
            "pageup" | "pgup" => KeyCode::PageUp,
            "pagedown" | "pgdn" => KeyCode::PageDown,
            "home" => KeyCode::Home,
            "end" => KeyCode::End,
            "delete" | "del" => KeyCode::Delete,
            "insert" | "ins" => KeyCode::Insert,
            k if k.len() > 1 && k.starts_with('f') && k[1..].parse::<u8>().is_ok() => {
                KeyCode::F(k[1..].parse().unwrap())
            }
            k if k.chars().count() == 1 => KeyCode::Char(k.chars().next().unwrap()),
            other => return Err(format!("unknown key '{other}' in '{s}'")),
        };
        Ok(KeyBinding { code, mods })
    }

    /// The same key as `other` (letters in either case, Shift ignored as in [`Self::matches`]).
    pub fn same_key(&self, other: &KeyBinding) -> bool {
        self.matches(&KeyEvent::new(other.code, other.mods))
    }

    pub fn matches(&self, k: &KeyEvent) -> bool {
        let norm = |c: KeyCode| match c {
            KeyCode::Char(ch) => KeyCode::Char(ch.to_ascii_lowercase()),
            other => other,
        };
        norm(k.code) == norm(self.code)
            && (k.modifiers - KeyModifiers::SHIFT) == (self.mods - KeyModifiers::SHIFT)
    }

    /// Keys that could be hit while typing can never confirm a motion: Enter, and any
    /// printable key without Ctrl or Alt.
    pub fn check_safe_for_motion(&self) -> Result<(), String> {
        if self.code == KeyCode::Enter {
            return Err(format!(
                "{self} cannot confirm a motion: Enter sends instructions"
            ));
        }
        let chord = self
            .mods
            .intersects(KeyModifiers::CONTROL | KeyModifiers::ALT);
        let printable = matches!(self.code, KeyCode::Char(_));
        if printable && !chord {
            return Err(format!(
                "{self} is a printable key; use Ctrl or Alt with it"
            ));
        }
        if !chord && !matches!(self.code, KeyCode::F(_)) {
            return Err(format!(
                "{self} is too easy to hit; use a Ctrl/Alt chord or a function key"
            ));
        }
        Ok(())
    }
}

impl fmt::Display for KeyBinding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.mods.contains(KeyModifiers::CONTROL) {
            write!(f, "Ctrl+")?;
        }
        if self.mods.contains(KeyModifiers::ALT) {
            write!(f, "Alt+")?;
        }
        if self.mods.contains(KeyModifiers::SHIFT) {
            write!(f, "Shift+")?;
        }
        match self.code {
            KeyCode::Char(' ') => write!(f, "Space"),
            KeyCode::Char(c) => write!(f, "{}", c.to_ascii_uppercase()),
            KeyCode::F(n) => write!(f, "F{n}"),
            KeyCode::Enter => write!(f, "Enter"),
            KeyCode::Esc => write!(f, "Esc"),
            other => write!(f, "{other:?}"),
        }
    }
}

const NONE: KeyModifiers = KeyModifiers::NONE;
const CTRL: KeyModifiers = KeyModifiers::CONTROL;
const ALT: KeyModifiers = KeyModifiers::ALT;

/// The keys the terminal binds itself, with the help overlay's label (empty: not listed)
/// and what they do: the help is generated from this table and neither motion key may
/// be one of them.
/// Ctrl+M, Ctrl+I and Ctrl+H are listed with Enter, Tab and Backspace: most terminals
/// send the same byte for them.
pub const FIXED_KEYS: &[(&[KeyBinding], &str, &str)] = &[
    (
        &[
            KeyBinding::new(KeyCode::Enter, NONE),
            KeyBinding::new(KeyCode::Char('m'), CTRL),
        ],
        "Enter",
        "send the instruction",
    ),
    (
        &[
            KeyBinding::new(KeyCode::Enter, ALT),
            KeyBinding::new(KeyCode::Char('j'), CTRL),
        ],
        "Alt+Enter, Ctrl+J",
        "new line in the input",
    ),
    (
        &[
            KeyBinding::new(KeyCode::Up, NONE),
            KeyBinding::new(KeyCode::Down, NONE),
        ],
        "Up / Down",
        "input history",
    ),
    (
        &[
            KeyBinding::new(KeyCode::Left, NONE),
            KeyBinding::new(KeyCode::Right, NONE),
        ],
        "Left / Right",
        "previous / next scene (input empty)",
    ),
    (
        &[
            KeyBinding::new(KeyCode::Left, ALT),
            KeyBinding::new(KeyCode::Right, ALT),
        ],
        "Alt+Left / Alt+Right",
        "previous / next scene (always)",
    ),
    (
        &[
            KeyBinding::new(KeyCode::PageUp, NONE),
            KeyBinding::new(KeyCode::PageDown, NONE),
        ],
        "PgUp / PgDn",
        "scroll the transcript",
    ),
    (
        &[KeyBinding::new(KeyCode::Esc, NONE)],
        "Esc",
        "cancel the request in flight, or void the confirm card",
    ),
    (
        &[
            KeyBinding::new(KeyCode::Char('?'), NONE),
            KeyBinding::new(KeyCode::F(1), NONE),
        ],
        "? or F1",
        "this help (input empty)",
    ),
    (
        &[KeyBinding::new(KeyCode::Char('c'), CTRL)],
        "Ctrl+C twice",
        "quit",
    ),
    (
        &[
            KeyBinding::new(KeyCode::Tab, NONE),
            KeyBinding::new(KeyCode::Char('i'), CTRL),
            KeyBinding::new(KeyCode::Backspace, NONE),
            KeyBinding::new(KeyCode::Char('h'), CTRL),
        ],
        "",
        "editing the input",
    ),
];

/// What the terminal already binds `k` to, if anything ([`FIXED_KEYS`]).
pub fn fixed_binding(k: &KeyBinding) -> Option<&'static str> {
    FIXED_KEYS
        .iter()
        .find(|(keys, _, _)| keys.iter().any(|b| b.same_key(k)))
        .map(|(_, _, what)| *what)
}

/// The configurable bindings; the rest are fixed ([`FIXED_KEYS`]) and listed in
/// [`Keymap::help`].
#[derive(Debug, Clone, PartialEq)]
pub struct Keymap {
    /// Sends the plan on the confirm card to the arm.
    pub confirm: KeyBinding,
    /// Stops a motion in progress.
    pub halt: KeyBinding,
}

impl Default for Keymap {
    fn default() -> Self {
        Keymap {
            confirm: KeyBinding::ctrl('y'),
            halt: KeyBinding::ctrl('x'),
        }
    }
}

impl Keymap {
    /// Builds the keymap from config strings, refusing unsafe motion keys and keys the
    /// terminal already binds (Ctrl+J is "new line", Ctrl+C quits, F1 is help...).
    pub fn from_config(confirm: &str, halt: &str) -> Result<Keymap, String> {
        let confirm = KeyBinding::parse(confirm)?;
        confirm
            .check_safe_for_motion()
            .map_err(|e| format!("confirm key: {e}"))?;
        let halt = KeyBinding::parse(halt)?;
        for (which, k) in [("confirm", &confirm), ("halt", &halt)] {
            if let Some(what) = fixed_binding(k) {
                return Err(format!(
                    "{which} key: {k} is already bound to \"{what}\"; choose another chord"
                ));
            }
        }
        if halt.same_key(&confirm) {
            return Err("the halt key must differ from the confirm key".into());
        }
        Ok(Keymap { confirm, halt })
    }

    /// (keys, what they do), in the order the help overlay shows them.
    pub fn help(&self) -> Vec<(String, String)> {
        // An empty label: reserved (same byte as Enter, Tab, Backspace), not listed.
        let mut v: Vec<(String, String)> = FIXED_KEYS
            .iter()
            .filter(|(_, label, _)| !label.is_empty())
            .map(|(_, label, what)| (label.to_string(), what.to_string()))
            .collect();
        // The motion keys after Esc, where an operator looks for them.
        let at = FIXED_KEYS
            .iter()
            .position(|(_, l, _)| *l == "Esc")
            .map_or(0, |i| i + 1);
        v.insert(
            at,
            (
                self.confirm.to_string(),
                "CONFIRM: send the plan on the card to the arm".into(),
            ),
        );
        v.insert(
            at + 1,
            (self.halt.to_string(), "HALT the motion in progress".into()),
        );
        for (c, what) in SLASH_COMMANDS {
            v.push((c.to_string(), what.to_string()));
        }
        v
    }
}

pub const SLASH_COMMANDS: &[(&str, &str)] = &[
    ("/help", "this help"),
    ("/scene N|NAME", "go to scene N (1-based) or by name"),
    ("/model NAME", "switch the model"),
    ("/reset", "start a fresh conversation on this scene"),
    ("/save", "export the session as Markdown"),
    ("/theme NAME", "switch the colour theme"),
    ("/quit", "quit"),
];

#[cfg(test)]
mod tests {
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
        ] {
            let e = Keymap::from_config(bound, "ctrl+x").unwrap_err();
            assert!(
                e.contains("already bound") || e.contains("Enter sends"),
                "{bound}: {e}"
            );
            let e = Keymap::from_config("ctrl+y", bound).unwrap_err();
            assert!(
                e.contains("already bound") || e.contains("halt"),
                "{bound}: {e}"
            );
        }
        assert!(Keymap::from_config("ctrl+y", "ctrl+Y").is_err());
        assert!(Keymap::from_config("ctrl+x", "ctrl+x").is_err());
        let k = KeyBinding::parse("Ctrl+Y").unwrap();
        assert_eq!(k.to_string(), "Ctrl+Y");
        assert!(k.matches(&KeyEvent::new(KeyCode::Char('y'), KeyModifiers::CONTROL)));
        assert!(!k.matches(&KeyEvent::new(KeyCode::Char('y'), KeyModifiers::NONE)));
    }
}
