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
            k if k.len() > 1 && k.starts_with('f') && k[1..].parse::<u8>().is_ok() => {
                KeyCode::F(k[1..].parse().unwrap())
            }
            k if k.chars().count() == 1 => KeyCode::Char(k.chars().next().unwrap()),
            other => return Err(format!("unknown key '{other}' in '{s}'")),
        };
        Ok(KeyBinding { code, mods })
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

/// The configurable bindings; the rest are fixed and listed in [`Keymap::help`].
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
    /// Builds the keymap from config strings, refusing unsafe motion keys.
    pub fn from_config(confirm: &str, halt: &str) -> Result<Keymap, String> {
        let confirm = KeyBinding::parse(confirm)?;
        confirm
            .check_safe_for_motion()
            .map_err(|e| format!("confirm key: {e}"))?;
        let halt = KeyBinding::parse(halt)?;
        if halt == confirm {
            return Err("the halt key must differ from the confirm key".into());
        }
        Ok(Keymap { confirm, halt })
    }

    /// (keys, what they do), in the order the help overlay shows them.
    pub fn help(&self) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = vec![
            ("Enter".into(), "send the instruction".into()),
            ("Alt+Enter, Ctrl+J".into(), "new line in the input".into()),
            ("Up / Down".into(), "input history".into()),
            (
                "Left / Right".into(),
                "previous / next scene (input empty)".into(),
            ),
            (
                "Alt+Left / Alt+Right".into(),
                "previous / next scene (always)".into(),
            ),
            ("PgUp / PgDn".into(), "scroll the transcript".into()),
            (
                "Esc".into(),
                "cancel the request in flight, or void the confirm card".into(),
            ),
            (
                self.confirm.to_string(),
                "CONFIRM: send the plan on the card to the arm".into(),
            ),
            (self.halt.to_string(), "HALT the motion in progress".into()),
            ("? or F1".into(), "this help (input empty)".into()),
            ("Ctrl+C twice".into(), "quit".into()),
        ];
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
        assert!(Keymap::from_config("ctrl+x", "ctrl+x").is_err());
        let k = KeyBinding::parse("Ctrl+Y").unwrap();
        assert_eq!(k.to_string(), "Ctrl+Y");
        assert!(k.matches(&KeyEvent::new(KeyCode::Char('y'), KeyModifiers::CONTROL)));
        assert!(!k.matches(&KeyEvent::new(KeyCode::Char('y'), KeyModifiers::NONE)));
    }
}
