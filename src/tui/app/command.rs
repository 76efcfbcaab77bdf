//! Enter: an instruction for the model, or a slash command.

use serde_json::json;

use super::{App, ChatEntry, Effect, Overlay, Phase, Who};

impl App {
    /// Enter: a slash command or an instruction. An empty line sends nothing.
    pub(super) fn submit(&mut self) -> Vec<Effect> {
        let text = self.input_text().trim().to_string();
        if text.is_empty() {
            return Vec::new();
        }
        self.set_input("");
        self.history_pos = None;
        if self.history.last() != Some(&text) {
            self.history.push(text.clone());
        }
        self.scroll_up = 0;
        if let Some(cmd) = text.strip_prefix('/') {
            return self.command(cmd.trim());
        }
        if !matches!(self.phase, Phase::Idle) {
            self.say(
                Who::System,
                "Busy: wait for the current request, or press Esc to cancel it.",
            );
            return Vec::new();
        }
        let Some(on) = self.scene.clone() else {
            let why = if self.scene_error.is_some() {
                "the scene could not be loaded"
            } else {
                "the scene is still loading"
            };
            self.say(Who::System, format!("Not sent: {why}."));
            return Vec::new();
        };
        let mut fx = Vec::new();
        // A new instruction voids the card on screen.
        if let Some(c) = self.card.take() {
            self.say(
                Who::System,
                "The previous confirm card was voided by the new instruction.",
            );
            fx.push(self.log(
                "card_voided",
                json!({ "card": c.id, "why": "new instruction" }),
            ));
        }
        self.overlay = Overlay::default();
        let req = self.id();
        self.chat.push(ChatEntry {
            at: self.wall,
            who: Who::Operator,
            text: text.clone(),
            badge: None,
            streaming: false,
        });
        self.chat.push(ChatEntry {
            at: self.wall,
            who: Who::Assistant,
            text: String::new(),
            badge: None,
            streaming: true,
        });
        self.phase = Phase::Asking {
            req,
            since: self.now,
            on: on.frame,
        };
        fx.push(self.log(
            "turn",
            json!({ "req": req, "instruction": text, "frame": on.frame }),
        ));
        fx.push(Effect::Ask {
            req,
            instruction: text,
            on,
        });
        fx
    }

    fn command(&mut self, cmd: &str) -> Vec<Effect> {
        let (name, arg) = cmd.split_once(char::is_whitespace).unwrap_or((cmd, ""));
        let arg = arg.trim();
        match name {
            "help" => {
                self.help = true;
                Vec::new()
            }
            "quit" | "q" => {
                self.should_quit = true;
                vec![Effect::Quit]
            }
            "reset" => {
                let mut fx = self.void_card("reset");
                self.overlay = Overlay::default();
                self.say(Who::System, "Fresh conversation on this scene.");
                fx.push(Effect::ResetConversation);
                fx
            }
            "save" => vec![Effect::SaveMarkdown(self.markdown())],
            "capture" => self.capture(),
            "connect" => self.connect_command(),
            "scene" => {
                if arg.is_empty() {
                    self.say(Who::System, "Usage: /scene N or /scene NAME");
                    return Vec::new();
                }
                let target = arg
                    .parse::<usize>()
                    .ok()
                    .filter(|n| (1..=self.entries()).contains(n))
                    .map(|n| n - 1)
                    .or_else(|| {
                        self.scenes
                            .iter()
                            .position(|p| p.file_name().and_then(|n| n.to_str()) == Some(arg))
                    })
                    .or_else(|| {
                        (arg == "live" && self.live.is_some()).then_some(self.scenes.len())
                    });
                match target {
                    Some(i) => self.go_to_scene(i),
                    None => {
                        self.say(
                            Who::System,
                            format!("No scene '{arg}' (1..{}).", self.entries()),
                        );
                        Vec::new()
                    }
                }
            }
            "model" => {
                if arg.is_empty() {
                    self.say(Who::System, format!("Model: {}", self.status.vlm));
                    return Vec::new();
                }
                vec![Effect::SetModel(arg.to_string())]
            }
            "theme" => {
                match self.themes.iter().find(|t| t.name == arg) {
                    Some(t) => {
                        self.theme = t.clone();
                        self.say(Who::System, format!("Theme: {arg}"));
                    }
                    None => {
                        let names: Vec<&str> =
                            self.themes.iter().map(|t| t.name.as_str()).collect();
                        self.say(
                            Who::System,
                            format!("No theme '{arg}'; themes: {}", names.join(", ")),
                        );
                    }
                }
                Vec::new()
            }
            other => {
                self.say(
                    Who::System,
                    format!("Unknown command /{other}; /help lists them."),
                );
                Vec::new()
            }
        }
    }

    pub(super) fn void_card(&mut self, why: &str) -> Vec<Effect> {
        match self.card.take() {
            Some(c) => {
                self.say(
                    Who::System,
                    format!("Confirm card voided ({why}); nothing was sent."),
                );
                vec![self.log("card_voided", json!({ "card": c.id, "why": why }))]
            }
            None => Vec::new(),
        }
    }
}
