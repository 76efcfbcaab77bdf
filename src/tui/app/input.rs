//! Keys: the action the key table finds for a press, performed; the input box and its
//! history.

use crossterm::event::KeyEvent;
use serde_json::json;
use tui_textarea::TextArea;

use super::{App, Effect, Phase, Who};
use crate::keys::{Action, KeyContext};

impl App {
    /// A key press: the action [`crate::keys::Keymap::action`] finds for it, or a
    /// character for the input box. The motion keys work in every state and are never
    /// text.
    pub(super) fn key(&mut self, k: KeyEvent) -> Vec<Effect> {
        if k.kind == crossterm::event::KeyEventKind::Release {
            return Vec::new();
        }
        let cx = KeyContext {
            help_open: self.help,
            input_empty: self.input_is_empty(),
            input_lines: self.input.lines().len(),
        };
        let action = self.keymap.action(&k, &cx);
        // Any other key between two Ctrl+C presses disarms the quit.
        if !matches!(action, Some(Action::Confirm | Action::Halt | Action::Quit)) {
            self.quit_armed = None;
        }
        match action {
            Some(a) => self.act(a, k),
            // With the help open a key no row has does nothing.
            None if self.help => Vec::new(),
            None => {
                self.input.input(k);
                Vec::new()
            }
        }
    }

    /// Performs a key's action; `k` is the key, for [`Action::Edit`].
    fn act(&mut self, a: Action, k: KeyEvent) -> Vec<Effect> {
        match a {
            Action::Confirm => return self.confirm(),
            Action::Halt => return self.halt(),
            Action::Quit => {
                if self.quit_armed.is_some() {
                    self.should_quit = true;
                    return vec![Effect::Quit];
                }
                self.quit_armed = Some(self.now);
                self.say(Who::System, "Press Ctrl+C again to quit.");
            }
            Action::OpenHelp => self.help = true,
            Action::CloseHelp => self.help = false,
            Action::Submit => return self.submit(),
            Action::Newline => self.input.insert_newline(),
            Action::Escape => return self.escape(),
            Action::PrevScene => return self.step_scene(-1),
            Action::NextScene => return self.step_scene(1),
            Action::ScrollUp => self.scroll_up = self.scroll_up.saturating_add(10),
            Action::ScrollDown => self.scroll_up = self.scroll_up.saturating_sub(10),
            Action::HistoryBack => self.history_back(),
            Action::HistoryForward => self.history_forward(),
            Action::Capture => return self.capture(),
            Action::Edit => {
                self.input.input(k);
            }
        }
        Vec::new()
    }

    pub(super) fn set_input(&mut self, s: &str) {
        self.input = TextArea::new(s.split('\n').map(str::to_string).collect());
        super::super::welcome::set_placeholder(self);
        self.input.move_cursor(tui_textarea::CursorMove::End);
    }

    fn history_back(&mut self) {
        if self.history.is_empty() {
            return;
        }
        let pos = match self.history_pos {
            None => self.history.len() - 1,
            Some(0) => 0,
            Some(p) => p - 1,
        };
        self.history_pos = Some(pos);
        let s = self.history[pos].clone();
        self.set_input(&s);
    }

    fn history_forward(&mut self) {
        match self.history_pos {
            None => {}
            Some(p) if p + 1 >= self.history.len() => {
                self.history_pos = None;
                self.set_input("");
            }
            Some(p) => {
                self.history_pos = Some(p + 1);
                let s = self.history[p + 1].clone();
                self.set_input(&s);
            }
        }
    }

    fn escape(&mut self) -> Vec<Effect> {
        match self.phase.clone() {
            Phase::Asking { req, .. } | Phase::Planning { req, .. } => {
                self.phase = Phase::Idle;
                if let Some(e) = self.chat.last_mut()
                    && e.streaming
                {
                    e.streaming = false;
                    e.text.push_str(" [cancelled]");
                }
                self.say(Who::System, "Cancelled.");
                vec![
                    Effect::Cancel { req },
                    self.log("cancel", json!({ "req": req })),
                ]
            }
            _ => {
                let fx = self.void_card("Esc");
                if fx.is_empty() {
                    self.set_input("");
                }
                fx
            }
        }
    }
}
