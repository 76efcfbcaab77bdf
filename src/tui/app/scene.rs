//! Choosing a scene and showing the frame asked for last.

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
        Effect::LoadScene(self.wanted)
    }

    pub(super) fn step_scene(&mut self, d: i64) -> Vec<Effect> {
        if self.scenes.is_empty() {
            return Vec::new();
        }
        let n = self.scenes.len() as i64;
        let i = ((self.index as i64 + d).rem_euclid(n)) as usize;
        self.go_to_scene(i)
    }

    pub(super) fn go_to_scene(&mut self, i: usize) -> Vec<Effect> {
        let mut fx = self.void_card("scene changed");
        if let Phase::Asking { req, .. } | Phase::Planning { req, .. } = self.phase {
            fx.push(Effect::Cancel { req });
            if let Some(e) = self.chat.last_mut()
                && e.streaming
            {
                e.streaming = false;
                e.text.push_str(" [cancelled: scene changed]");
            }
            self.phase = Phase::Idle;
        }
        self.overlay = Overlay::default();
        self.scene_error = None;
        fx.push(self.want_scene(i));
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
                self.say(
                    Who::System,
                    format!("Cannot load scene {}: {e}", f.scene_index + 1),
                );
                Vec::new()
            }
            Err(_) => Vec::new(),
        }
    }
}
