//! The model's verdict and the grasp planned for it: a confirm card, or why there is none.

use serde_json::json;

use super::{App, ConfirmCard, Effect, Overlay, Phase, PlannedGrasp, Who, motion_json};
use crate::vlm::verdict::{Verdict, VerdictBody};

impl App {
    pub(super) fn vlm_done(
        &mut self,
        req: u64,
        result: Result<(Verdict, String), String>,
    ) -> Vec<Effect> {
        let Phase::Asking { req: r, on, .. } = self.phase.clone() else {
            return Vec::new(); // cancelled or superseded
        };
        if r != req {
            return Vec::new();
        }
        let mut fx = Vec::new();
        match result {
            Ok((v, raw)) => {
                if let Some(e) = self.chat.last_mut()
                    && e.streaming
                {
                    e.streaming = false;
                    e.text = v.reply.clone();
                    e.badge = Some(v.kind());
                }
                fx.push(self.log("verdict", json!({ "req": req, "verdict": v, "raw": raw })));
                let shown = self.scene.clone().filter(|s| s.frame == on);
                match (&v.body, shown) {
                    (
                        &VerdictBody::Grasp {
                            ref target,
                            box_px: b,
                        },
                        Some(shown),
                    ) => {
                        self.overlay = Overlay {
                            target_box: Some(b),
                            ..Overlay::default()
                        };
                        self.phase = Phase::Planning {
                            req,
                            since: self.now,
                            target: target.clone().unwrap_or_else(|| "target".into()),
                            bbox: b,
                            on,
                        };
                        fx.push(Effect::Plan {
                            req,
                            bbox: b,
                            on: shown,
                        });
                    }
                    (VerdictBody::Grasp { .. }, None) => {
                        self.say(
                            Who::System,
                            format!("Not planned: the verdict was for {on}, which is no longer on screen."),
                        );
                        self.phase = Phase::Idle;
                    }
                    (VerdictBody::Clarify { candidates, .. }, _) => {
                        self.overlay = Overlay {
                            candidate_boxes: candidates.clone(),
                            ..Overlay::default()
                        };
                        self.phase = Phase::Idle;
                    }
                    _ => self.phase = Phase::Idle,
                }
                // Why the verdict differs from what the model said, if it does.
                if let Some(n) = &v.note
                    && self.status.vlm != "offline"
                {
                    self.say(Who::System, format!("note: {n}"));
                }
            }
            Err(e) => {
                if let Some(en) = self.chat.last_mut()
                    && en.streaming
                {
                    en.streaming = false;
                    if en.text.is_empty() {
                        en.text = "(no reply)".into();
                    }
                }
                self.say(Who::System, format!("Model error: {e}"));
                fx.push(self.log("error", json!({ "req": req, "error": e })));
                self.phase = Phase::Idle;
            }
        }
        fx
    }

    pub(super) fn plan_done(
        &mut self,
        req: u64,
        result: Result<Box<PlannedGrasp>, String>,
    ) -> Vec<Effect> {
        let Phase::Planning {
            req: r,
            target,
            bbox: box_px,
            on,
            ..
        } = self.phase.clone()
        else {
            return Vec::new();
        };
        if r != req {
            return Vec::new();
        }
        self.phase = Phase::Idle;
        match result {
            Ok(p) => {
                // The plan names the frame it was computed on: it must be the one the
                // request was made on and the one on screen now.
                let shown = self
                    .scene
                    .as_ref()
                    .filter(|s| s.frame == p.on && p.on == on);
                let Some(scene_name) = shown.map(|s| s.scene.name().to_string()) else {
                    self.say(
                        Who::System,
                        format!(
                            "Plan dropped: it was computed on {}, the screen shows {}; nothing can be sent.",
                            p.on,
                            self.frame_on_screen()
                                .map_or_else(|| "no scene".to_string(), |f| f.to_string())
                        ),
                    );
                    return vec![self.log(
                        "plan_dropped",
                        json!({ "req": req, "frame": p.on, "wanted": on }),
                    )];
                };
                self.overlay = p.overlay.clone();
                let id = self.id();
                let t = p.t_base_grasp.translation.vector;
                let motion = match &p.motion {
                    Ok(m) => motion_json(m),
                    Err(e) => json!({ "unreachable": e }),
                };
                let log = self.log(
                    "plan",
                    json!({
                        "req": req, "card": id, "frame": p.on, "plan": p.plan_json,
                        "pose_base_m": [t.x, t.y, t.z], "width_m": p.width_m,
                        "base_frame": p.frame, "motion": motion, "notes": p.notes,
                    }),
                );
                if let Err(reason) = &p.motion {
                    self.say(
                        Who::System,
                        format!("Grasp planned but not reachable: {reason}"),
                    );
                } else {
                    self.say(
                        Who::System,
                        format!(
                            "Grasp planned (score {:.2}). Press {} to send it to the arm, Esc to drop it.",
                            p.score, self.keymap.confirm
                        ),
                    );
                }
                self.card = Some(ConfirmCard {
                    id,
                    scene_name,
                    target,
                    box_px,
                    plan: *p,
                    created: self.now,
                    expires: self.now + self.card_ttl,
                });
                vec![log]
            }
            Err(reason) => {
                self.say(Who::System, format!("No grasp: {reason}"));
                vec![self.log("plan", json!({ "req": req, "error": reason }))]
            }
        }
    }
}
