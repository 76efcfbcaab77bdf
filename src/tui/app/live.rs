//! The camera's "live" entry, after the scene list: `/capture` and its key take a new
//! frame, which is a new frame like any scene load (it voids the card and cancels what
//! was asked on the old one), and the confirm key refuses a card older than the newest
//! frame.

use std::time::{Duration, Instant};

use super::{App, Effect, FrameId, Who};

/// The cell's camera as the terminal knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveCamera {
    /// The camera's URL, for the status bar (`rosbridge://10.0.0.5:9090`).
    pub label: String,
    /// The newest frame delivered and when it arrived (the app's clock).
    pub newest: Option<(FrameId, Instant)>,
}

impl LiveCamera {
    pub fn new(label: impl Into<String>) -> LiveCamera {
        LiveCamera {
            label: label.into(),
            newest: None,
        }
    }

    /// How old the newest frame is at `now`.
    pub fn age(&self, now: Instant) -> Option<Duration> {
        self.newest.map(|(_, at)| now.saturating_duration_since(at))
    }
}

impl App {
    /// Scenes plus the live entry, if there is a camera.
    pub fn entries(&self) -> usize {
        self.scenes.len() + usize::from(self.live.is_some())
    }

    /// Whether entry `i` is the camera's live entry.
    pub fn is_live(&self, i: usize) -> bool {
        self.live.is_some() && i == self.scenes.len()
    }

    /// `/capture` and the capture key: a new frame on the live entry.
    pub(super) fn capture(&mut self) -> Vec<Effect> {
        if self.live.is_none() {
            self.say(
                Who::System,
                "No camera: start with --camera rosbridge://HOST[:PORT] or set [camera] url in the config.",
            );
            return Vec::new();
        }
        self.go_to_entry(self.scenes.len(), true)
    }

    /// Why a card planned on `on` must not be sent because a newer camera frame exists.
    pub(super) fn superseded(&self, on: FrameId) -> Option<&'static str> {
        let newest = self.live.as_ref()?.newest.map(|(f, _)| f);
        (self.is_live(on.scene_index) && newest != Some(on))
            .then_some("a newer camera frame arrived after the card was planned")
    }
}
