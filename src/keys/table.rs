//! Key bindings: one table ([`KEY_TABLE`]) that the state machine dispatches on and the
//! help overlay lists ([`Keymap::help`]), so what the help says is what the keys do.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use super::binding::{KeyBinding, KeyError};

const NONE: KeyModifiers = KeyModifiers::NONE;
const CTRL: KeyModifiers = KeyModifiers::CONTROL;
const ALT: KeyModifiers = KeyModifiers::ALT;

/// What a key does; the terminal's `App` performs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Send the plan on the confirm card to the arm.
    Confirm,
    /// Stop the motion in progress.
    Halt,
    /// Quit on the second press.
    Quit,
    OpenHelp,
    CloseHelp,
    Submit,
    Newline,
    /// Cancel the request in flight, or void the confirm card, or clear the input.
    Escape,
    PrevScene,
    NextScene,
    ScrollUp,
    ScrollDown,
    HistoryBack,
    HistoryForward,
    /// Take a new frame from the camera (the "live" entry).
    Capture,
    /// Hand the key to the input box (as a key that is in no table row is).
    Edit,
}

/// When a key applies. Every condition but [`When::Always`] and [`When::HelpOpen`]
/// also needs the help closed: while it is open, other keys do nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum When {
    /// In every state, the help open or not.
    Always,
    HelpOpen,
    HelpClosed,
    /// The help closed and nothing typed.
    InputEmpty,
    /// The help closed and the input one line at most (Up/Down move within more).
    OneLine,
}

/// The state a key is read in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyContext {
    pub help_open: bool,
    pub input_empty: bool,
    pub input_lines: usize,
}

impl When {
    pub fn holds(self, cx: &KeyContext) -> bool {
        match self {
            When::Always => true,
            When::HelpOpen => cx.help_open,
            When::HelpClosed => !cx.help_open,
            When::InputEmpty => !cx.help_open && cx.input_empty,
            When::OneLine => !cx.help_open && cx.input_lines <= 1,
        }
    }
}

/// Which press a table key stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chord {
    /// This key with at least these modifiers (Ctrl+Alt+J is still Ctrl+J, Ctrl+Enter
    /// still Enter), the letter's case as given.
    AtLeast(KeyBinding),
    /// This key with exactly these modifiers, as [`KeyBinding::matches`] reads them.
    Exactly(KeyBinding),
    /// The configured confirm key ([`Keymap::confirm`]), matched exactly.
    Confirm,
    /// The configured halt key ([`Keymap::halt`]), matched exactly.
    Halt,
}

/// One key of a table row: the press, when it applies, and what it does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Key {
    pub chord: Chord,
    pub when: When,
    pub action: Action,
}

/// How a row shows in the help overlay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Label {
    /// Listed under this text ("Up / Down").
    Text(&'static str),
    /// Listed under the configured key's name.
    KeyName,
    /// Not listed.
    Hidden,
}

/// One row of the key table: its keys, and one line of the help.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Binding {
    pub keys: &'static [Key],
    /// Keys most terminals send as the same byte as one of `keys` (Ctrl+M is Enter,
    /// Ctrl+I Tab, Ctrl+H Backspace): never dispatched, but no motion key may be one.
    pub same_byte: &'static [KeyBinding],
    pub label: Label,
    /// What the keys do, for the help and for refusing a motion key that is one of them.
    pub help: &'static str,
}

const fn at_least(code: KeyCode, mods: KeyModifiers, when: When, action: Action) -> Key {
    Key {
        chord: Chord::AtLeast(KeyBinding::new(code, mods)),
        when,
        action,
    }
}

/// Every key the terminal reads, in the order the help overlay lists them: the one
/// table that [`Keymap::action`] dispatches on, [`Keymap::help`] lists, and
/// [`Keymap::from_config`] checks the motion keys against.
pub const KEY_TABLE: &[Binding] = &[
    Binding {
        keys: &[at_least(
            KeyCode::Enter,
            NONE,
            When::HelpClosed,
            Action::Submit,
        )],
        same_byte: &[KeyBinding::new(KeyCode::Char('m'), CTRL)],
        label: Label::Text("Enter"),
        help: "send the instruction",
    },
    Binding {
        keys: &[
            at_least(KeyCode::Enter, ALT, When::HelpClosed, Action::Newline),
            at_least(KeyCode::Char('j'), CTRL, When::HelpClosed, Action::Newline),
        ],
        same_byte: &[],
        label: Label::Text("Alt+Enter, Ctrl+J"),
        help: "new line in the input",
    },
    Binding {
        keys: &[
            at_least(KeyCode::Up, NONE, When::OneLine, Action::HistoryBack),
            at_least(KeyCode::Down, NONE, When::OneLine, Action::HistoryForward),
        ],
        same_byte: &[],
        label: Label::Text("Up / Down"),
        help: "input history",
    },
    Binding {
        keys: &[
            at_least(KeyCode::Left, NONE, When::InputEmpty, Action::PrevScene),
            at_least(KeyCode::Right, NONE, When::InputEmpty, Action::NextScene),
        ],
        same_byte: &[],
        label: Label::Text("Left / Right"),
        help: "previous / next scene (input empty)",
    },
    Binding {
        keys: &[
            at_least(KeyCode::Left, ALT, When::HelpClosed, Action::PrevScene),
            at_least(KeyCode::Right, ALT, When::HelpClosed, Action::NextScene),
        ],
        same_byte: &[],
        label: Label::Text("Alt+Left / Alt+Right"),
        help: "previous / next scene (always)",
    },
    Binding {
        keys: &[
            at_least(KeyCode::PageUp, NONE, When::HelpClosed, Action::ScrollUp),
            at_least(
                KeyCode::PageDown,
                NONE,
                When::HelpClosed,
                Action::ScrollDown,
            ),
        ],
        same_byte: &[],
        label: Label::Text("PgUp / PgDn"),
        help: "scroll the transcript",
    },
    Binding {
        keys: &[at_least(
            KeyCode::Char('r'),
            CTRL,
            When::HelpClosed,
            Action::Capture,
        )],
        same_byte: &[],
        label: Label::Text("Ctrl+R"),
        help: "new camera frame, as /capture (with --camera)",
    },
    Binding {
        keys: &[at_least(
            KeyCode::Esc,
            NONE,
            When::HelpClosed,
            Action::Escape,
        )],
        same_byte: &[],
        label: Label::Text("Esc"),
        help: "cancel the request in flight, or void the confirm card",
    },
    // The motion keys after Esc, where an operator looks for them.
    Binding {
        keys: &[Key {
            chord: Chord::Confirm,
            when: When::Always,
            action: Action::Confirm,
        }],
        same_byte: &[],
        label: Label::KeyName,
        help: "CONFIRM: send the plan on the card to the arm",
    },
    Binding {
        keys: &[Key {
            chord: Chord::Halt,
            when: When::Always,
            action: Action::Halt,
        }],
        same_byte: &[],
        label: Label::KeyName,
        help: "HALT the motion in progress",
    },
    Binding {
        keys: &[
            Key {
                chord: Chord::Exactly(KeyBinding::new(KeyCode::Char('?'), NONE)),
                when: When::InputEmpty,
                action: Action::OpenHelp,
            },
            at_least(KeyCode::F(1), NONE, When::HelpClosed, Action::OpenHelp),
        ],
        same_byte: &[],
        label: Label::Text("? or F1"),
        help: "this help (input empty)",
    },
    Binding {
        keys: &[at_least(
            KeyCode::Char('c'),
            CTRL,
            When::Always,
            Action::Quit,
        )],
        same_byte: &[],
        label: Label::Text("Ctrl+C twice"),
        help: "quit",
    },
    Binding {
        keys: &[
            at_least(KeyCode::Tab, NONE, When::HelpClosed, Action::Edit),
            at_least(KeyCode::Backspace, NONE, When::HelpClosed, Action::Edit),
        ],
        same_byte: &[
            KeyBinding::new(KeyCode::Char('i'), CTRL),
            KeyBinding::new(KeyCode::Char('h'), CTRL),
        ],
        label: Label::Hidden,
        help: "editing the input",
    },
    // With the help open, these close it; any other key but the motion keys and
    // Ctrl+C does nothing.
    Binding {
        keys: &[
            at_least(KeyCode::Esc, NONE, When::HelpOpen, Action::CloseHelp),
            at_least(KeyCode::F(1), NONE, When::HelpOpen, Action::CloseHelp),
            at_least(KeyCode::Char('?'), NONE, When::HelpOpen, Action::CloseHelp),
            at_least(KeyCode::Enter, NONE, When::HelpOpen, Action::CloseHelp),
            at_least(KeyCode::Char('q'), NONE, When::HelpOpen, Action::CloseHelp),
        ],
        same_byte: &[],
        label: Label::Hidden,
        help: "close the help",
    },
];

/// What the terminal already binds `k` to, if anything: a key of [`KEY_TABLE`] that
/// the dispatcher would read `k` as (an `AtLeast` chord catches `k` with any extra
/// modifiers: Ctrl+Left is still Left, "previous scene"; Ctrl+Alt+C still Ctrl+C), or
/// one sending the same byte (with extra modifiers too). The motion keys' own rows do
/// not count, nor the keys that close the help (the motion keys act before the help).
pub fn fixed_binding(k: &KeyBinding) -> Option<&'static str> {
    fixed_binding_as(k, true)
}

/// [`fixed_binding`], with `with_extra_mods` false: only the table's keys as written
/// (the halt key may shadow a fixed row with more modifiers: a halt is always safe).
fn fixed_binding_as(k: &KeyBinding, with_extra_mods: bool) -> Option<&'static str> {
    let norm = |c: KeyCode| match c {
        KeyCode::Char(ch) => KeyCode::Char(ch.to_ascii_lowercase()),
        other => other,
    };
    // The dispatcher's AtLeast rule, letters in either case.
    let at_least = |c: &KeyBinding| {
        if !with_extra_mods {
            return c.same_key(k);
        }
        norm(c.code) == norm(k.code)
            && (k.mods - KeyModifiers::SHIFT).contains(c.mods - KeyModifiers::SHIFT)
    };
    KEY_TABLE
        .iter()
        .find(|b| {
            b.keys.iter().any(|key| match key.chord {
                Chord::AtLeast(c) if key.when != When::HelpOpen => at_least(&c),
                Chord::Exactly(c) if key.when != When::HelpOpen => c.same_key(k),
                _ => false,
            }) || b.same_byte.iter().any(at_least)
        })
        .map(|b| b.help)
}

/// The configurable bindings; the rest are fixed ([`KEY_TABLE`]) and listed in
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

/// Why the configured motion keys cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeymapError {
    /// A key name is not a key.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// The confirm key could be hit while typing, or forged.
    #[error("confirm key: {0}")]
    UnsafeConfirm(KeyError),
    /// The terminal already binds the key to `what`.
    #[error("{which} key: {key} is already bound to \"{what}\"; choose another chord")]
    AlreadyBound {
        which: &'static str,
        key: KeyBinding,
        what: &'static str,
    },
    #[error("the halt key must differ from the confirm key")]
    HaltIsConfirm,
}

impl Keymap {
    /// Builds the keymap from config strings, refusing unsafe motion keys and keys the
    /// terminal already binds (Ctrl+J is "new line", Ctrl+C quits, F1 is help...).
    pub fn from_config(confirm: &str, halt: &str) -> Result<Keymap, KeymapError> {
        Keymap::new(KeyBinding::parse(confirm)?, KeyBinding::parse(halt)?)
    }

    /// The keymap with these motion keys, refusing unsafe ones (see [`Self::from_config`]).
    pub fn new(confirm: KeyBinding, halt: KeyBinding) -> Result<Keymap, KeymapError> {
        confirm
            .check_safe_for_motion()
            .map_err(KeymapError::UnsafeConfirm)?;
        for (which, k, strict) in [("confirm", &confirm, true), ("halt", &halt, false)] {
            if let Some(what) = fixed_binding_as(k, strict) {
                return Err(KeymapError::AlreadyBound {
                    which,
                    key: *k,
                    what,
                });
            }
        }
        if halt.same_key(&confirm) {
            return Err(KeymapError::HaltIsConfirm);
        }
        Ok(Keymap { confirm, halt })
    }

    /// Whether `chord` stands for the press `k`, and if so how specific it is: the
    /// configured keys first, then the chord naming more modifiers (Alt+Enter before
    /// Enter).
    fn specificity(&self, chord: Chord, k: &KeyEvent) -> Option<(bool, u32)> {
        let mods = |b: &KeyBinding| (b.mods - KeyModifiers::SHIFT).bits().count_ones();
        match chord {
            Chord::AtLeast(b) => {
                (k.code == b.code && k.modifiers.contains(b.mods)).then(|| (false, mods(&b)))
            }
            Chord::Exactly(b) => b.matches(k).then(|| (false, mods(&b))),
            Chord::Confirm => self.confirm.matches(k).then_some((true, 0)),
            Chord::Halt => self.halt.matches(k).then_some((true, 0)),
        }
    }

    /// The action of the press `k` in the state `cx`: of the table keys that stand for
    /// it and apply, the most specific (the first of equals). `None`: no row has it (a
    /// character for the input box, or nothing while the help is open).
    pub fn action(&self, k: &KeyEvent, cx: &KeyContext) -> Option<Action> {
        let mut best: Option<((bool, u32), Action)> = None;
        for key in KEY_TABLE.iter().flat_map(|b| b.keys) {
            if !key.when.holds(cx) {
                continue;
            }
            if let Some(s) = self.specificity(key.chord, k)
                && best.is_none_or(|(b, _)| s > b)
            {
                best = Some((s, key.action));
            }
        }
        best.map(|(_, a)| a)
    }

    /// (keys, what they do), in the order the help overlay shows them: the listed rows
    /// of [`KEY_TABLE`], then the slash commands.
    pub fn help(&self) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = KEY_TABLE
            .iter()
            .filter_map(|b| {
                let label = match b.label {
                    Label::Text(t) => t.to_string(),
                    Label::KeyName => b
                        .keys
                        .iter()
                        .map(|k| match k.chord {
                            Chord::Confirm => self.confirm.to_string(),
                            Chord::Halt => self.halt.to_string(),
                            Chord::AtLeast(c) | Chord::Exactly(c) => c.to_string(),
                        })
                        .collect::<Vec<_>>()
                        .join(", "),
                    Label::Hidden => return None,
                };
                Some((label, b.help.to_string()))
            })
            .collect();
        for (c, what) in SLASH_COMMANDS {
            v.push((c.to_string(), what.to_string()));
        }
        v
    }
}

pub const SLASH_COMMANDS: &[(&str, &str)] = &[
    ("/help", "this help"),
    ("/scene N|NAME", "go to scene N (1-based), by name, or live"),
    ("/model NAME", "switch the model"),
    ("/reset", "start a fresh conversation on this scene"),
    ("/save", "export the session as Markdown"),
    ("/connect", "connect to the arm now (it is also retried)"),
    ("/theme NAME", "switch the colour theme"),
    ("/quit", "quit"),
];

#[cfg(test)]
mod tests;
