//! One key with modifiers (`ctrl+y`), as the config names it: parsed when the config
//! is read, so a mistyped key is reported with the file and the key.

use std::fmt;

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Why a key name is not a key, or a key cannot confirm a motion.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("empty key")]
    Empty,
    #[error("unknown modifier '{modifier}' in '{text}'")]
    UnknownModifier { modifier: String, text: String },
    #[error("unknown key '{key}' in '{text}'")]
    UnknownKey { key: String, text: String },
    #[error(
        "{0} is an Alt chord: a terminal sends it as Esc then the key, so Esc followed by the key would confirm; use a Ctrl chord or a function key"
    )]
    AltChord(KeyBinding),
    #[error("{0} cannot confirm a motion: Enter sends instructions")]
    Enter(KeyBinding),
    #[error("{0} is a printable key; use a Ctrl chord")]
    Printable(KeyBinding),
    #[error("{0} is too easy to hit; use a Ctrl chord or a function key")]
    TooEasy(KeyBinding),
}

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
    pub fn parse(s: &str) -> Result<KeyBinding, KeyError> {
        let mut mods = KeyModifiers::NONE;
        let parts: Vec<String> = s
            .split('+')
            .map(|p| p.trim().to_ascii_lowercase())
            .collect();
        let (key, rest) = parts.split_last().ok_or(KeyError::Empty)?;
        for m in rest {
            mods |= match m.as_str() {
                "ctrl" | "control" => KeyModifiers::CONTROL,
                "alt" | "meta" => KeyModifiers::ALT,
                "shift" => KeyModifiers::SHIFT,
                other => {
                    return Err(KeyError::UnknownModifier {
                        modifier: other.to_string(),
                        text: s.to_string(),
                    });
                }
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
            other => {
                return Err(KeyError::UnknownKey {
                    key: other.to_string(),
                    text: s.to_string(),
                });
            }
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

    /// Keys that could be hit while typing, or forged, can never confirm a motion: Enter,
    /// any printable key without Ctrl, and any Alt chord: a terminal sends Alt+key as Esc
    /// then the key, so Esc (meant to drop the card) followed by the key within the
    /// terminal's escape time arrives as the Alt chord.
    pub fn check_safe_for_motion(&self) -> Result<(), KeyError> {
        if self.mods.contains(KeyModifiers::ALT) {
            return Err(KeyError::AltChord(*self));
        }
        if self.code == KeyCode::Enter {
            return Err(KeyError::Enter(*self));
        }
        let chord = self
            .mods
            .intersects(KeyModifiers::CONTROL | KeyModifiers::ALT);
        let printable = matches!(self.code, KeyCode::Char(_));
        if printable && !chord {
            return Err(KeyError::Printable(*self));
        }
        if !chord && !matches!(self.code, KeyCode::F(_)) {
            return Err(KeyError::TooEasy(*self));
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

impl Serialize for KeyBinding {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string().to_ascii_lowercase())
    }
}

impl<'de> Deserialize<'de> for KeyBinding {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        KeyBinding::parse(&text).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_read_back_as_written() {
        for k in [
            "ctrl+y",
            "alt+f2",
            "f5",
            "ctrl+shift+g",
            "ctrl+pageup",
            "ctrl+space",
        ] {
            let b = KeyBinding::parse(k).unwrap();
            let text = b.to_string().to_ascii_lowercase();
            assert_eq!(KeyBinding::parse(&text), Ok(b), "{k} -> {text}");
        }
    }
}
