//! Choosing a scene (or the camera's live entry after the list) and showing the frame
//! asked for last.

use serde_json::json;

use super::{App, Effect, FrameId, LoadedScene, Overlay, Phase, Who};

impl App {
    /// Asks for a new load of scene `i` (a new generation) and takes what is on screen
    /// off it: until that load arrives nothing is asked or planned.
    pub(super) fn want_scene(&mut self, i: usize) -> Effect {
        self.index = i;
        self.wanted = FrameId {
            scene_index: i,
            generation: self.wanted.generation + 1,
        };
        self.scene = None;
        // The live entry before its first frame: that frame is taken now.
        if self.is_live(i) && self.live.as_ref().is_some_and(|l| l.newest.is_none()) {
            return Effect::Capture(self.wanted);
        }
        Effect::LoadScene(self.wanted)
    }

    pub(super) fn step_scene(&mut self, d: i64) -> Vec<Effect> {
        let n = self.entries() as i64;
        if n == 0 {
            return Vec::new();
        }
        let i = ((self.index as i64 + d).rem_euclid(n)) as usize;
        self.go_to_scene(i)
    }

    pub(super) fn go_to_scene(&mut self, i: usize) -> Vec<Effect> {
        self.go_to_entry(i, false)
    }

    /// Leaves what is on screen for entry `i` (with `fresh_capture`, a new camera frame
    /// for the live entry): the card is voided and requests in flight cancelled, as for
    /// any new frame.
    pub(super) fn go_to_entry(&mut self, i: usize, fresh_capture: bool) -> Vec<Effect> {
        let why = if fresh_capture {
            "new camera frame"
        } else {
            "scene changed"
        };
        let mut fx = self.void_card(why);
        if let Phase::Asking { req, .. } | Phase::Planning { req, .. } = self.phase {
            fx.push(Effect::Cancel { req });
            if let Some(e) = self.chat.last_mut()
                && e.streaming
            {
                e.streaming = false;
                e.text.push_str(&format!(" [cancelled: {why}]"));
            }
            self.phase = Phase::Idle;
        }
        self.overlay = Overlay::default();
        self.scene_error = None;
        fx.push(match self.want_scene(i) {
            Effect::LoadScene(f) if fresh_capture => Effect::Capture(f),
            e => e,
        });
        fx
    }

    /// Only the load of the frame asked for last is shown; any other (a scene the
    /// operator left, or an older load of this one finishing late) is dropped.
    pub(super) fn scene_loaded(
        &mut self,
        r: Result<LoadedScene, (FrameId, String)>,
    ) -> Vec<Effect> {
        match r {
            Ok(s) if s.frame == self.wanted => {
                let name = s.scene.name().to_string();
                if self.is_live(s.frame.scene_index)
                    && let Some(l) = &mut self.live
                {
                    l.newest = Some((s.frame, self.now));
                }
                self.scene = Some(s.clone());
                self.scene_error = None;
                super::super::welcome::set_placeholder(self);
                let log = self.log(
                    "scene",
                    json!({ "index": self.index, "name": name, "frame": s.frame }),
                );
                vec![Effect::SceneShown(s), log]
            }
            Ok(_) => Vec::new(),
            Err((f, e)) if f == self.wanted => {
                self.scene = None;
                self.scene_error = Some(e.clone());
                let what = if self.is_live(f.scene_index) {
                    "Capture failed".to_string()
                } else {
                    format!("Cannot load scene {}", f.scene_index + 1)
                };
                self.say(Who::System, format!("{what}: {e}"));
                Vec::new()
            }
            Err(_) => Vec::new(),
        }
    }
}
