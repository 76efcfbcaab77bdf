//! The confirm key (the only path to an `Execute`), halt, and the arm's reports.

use serde_json::json;

use super::{App, ArmReport, Effect, Phase, Who, motion_json};

impl App {
    /// The confirm key: sends the card's plan, if it is the current scene's, unexpired,
    /// reachable, shown whole in the frame drawn last, and nothing else is running. The
    /// only place an `Execute` is made.
    pub fn confirm(&mut self) -> Vec<Effect> {
        let Some(card) = self.card.clone() else {
            self.say(Who::System, "Nothing to confirm.");
            return Vec::new();
        };
        let refuse = if card.expired(self.now) {
            Some("the confirm card has expired")
        } else if self.frame_on_screen() != Some(card.plan.on) {
            Some("the card was planned on another frame than the one on screen")
        } else if let Some(why) = self.superseded(card.plan.on) {
            Some(why)
        } else if !card.reachable() {
            Some("the grasp is not reachable")
        } else if !self.status.arm_connected {
            Some("the arm is not connected (it is retried on its own; /connect tries now)")
        } else if !matches!(self.phase, Phase::Idle) {
            Some("something else is running")
        } else {
            None
        };
        if refuse.is_none()
            && let Some(why) = self.not_shown_whole(card.id)
        {
            // The card stays: a larger window shows it whole, and the key works then.
            self.say(Who::System, format!("Not sent: {why}. The card stays."));
            return vec![self.log(
                "confirm_refused",
                json!({ "card": card.id, "why": why, "shown": self.card_seen }),
            )];
        }
        if let Some(why) = refuse {
            self.card = None;
            self.say(Who::System, format!("Not sent: {why}."));
            return vec![self.log("confirm_refused", json!({ "card": card.id, "why": why }))];
        }
        self.card = None;
        self.phase = Phase::Moving { since: self.now };
        let t = card.plan.t_base_grasp.translation.vector;
        let speed = card
            .plan
            .motion
            .as_ref()
            .map(|m| m.delivery.speed.to_string())
            .unwrap_or_default();
        self.say(
            Who::Arm,
            format!(
                "Confirmed with {}: sending the grasp on {} to the {} arm (base frame ({:.3}, {:.3}, {:.3}) m, width {:.1} mm, {speed}{}).",
                self.keymap.confirm,
                card.scene_name,
                self.status.arm,
                t.x,
                t.y,
                t.z,
                card.plan.width_m * 1e3,
                if card.plan.frame.is_assumed() { ", assumed frame" } else { "" }
            ),
        );
        let log = self.log(
            "confirm",
            json!({ "card": card.id, "frame": card.plan.on, "pose_base_m": [t.x, t.y, t.z],
                    "width_m": card.plan.width_m, "base_frame": card.plan.frame,
                    "motion": card.plan.motion.as_ref().map(motion_json).unwrap_or_default(),
                    "arm": self.status.arm }),
        );
        vec![log, Effect::Execute(Box::new(card))]
    }

    /// Why card `id` was not shown whole in the frame drawn last, or `None` when it was.
    fn not_shown_whole(&self, id: u64) -> Option<String> {
        match self.card_seen {
            Some(s) if s.card == id => s.why_not_whole(),
            _ => Some("the confirm card has not been drawn yet".into()),
        }
    }

    pub(super) fn halt(&mut self) -> Vec<Effect> {
        if matches!(self.phase, Phase::Moving { .. }) {
            self.say(Who::Arm, format!("HALT ({}) sent.", self.keymap.halt));
            vec![Effect::Halt, self.log("halt", json!({}))]
        } else {
            self.say(Who::System, "No motion to halt.");
            Vec::new()
        }
    }

    pub(super) fn arm_report(&mut self, r: ArmReport) -> Vec<Effect> {
        let text = match &r {
            ArmReport::Step {
                index,
                total,
                name,
                detail,
            } => {
                format!("step {index}/{total} {name}: {detail}")
            }
            ArmReport::Done => "done: the grasp was executed.".into(),
            ArmReport::Halted => "halted.".into(),
            ArmReport::Failed(e) => format!("failed: {e}"),
        };
        if !matches!(r, ArmReport::Step { .. }) {
            self.phase = Phase::Idle;
        }
        self.say(Who::Arm, format!("arm: {text}"));
        vec![self.log("arm", json!({ "event": text }))]
    }
}
