//! The confirm card on screen: the card waiting for the operator (made from the
//! session's [`PlannedGrasp`]) and what the render pass reports of it.

use std::time::Instant;

use serde::Serialize;

use crate::scene::PixelBox;
pub use crate::session::card::{
    CardError, FrameId, LoadedScene, Overlay, PlannedGrasp, motion_json, plan_for_card,
};

/// A planned grasp waiting for the operator's confirmation. The card on screen is drawn
/// from `plan` and the confirm key sends `plan.motion`: nothing else.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfirmCard {
    pub id: u64,
    pub scene_name: String,
    pub target: String,
    pub box_px: PixelBox,
    /// The planning task's result as it came (its frame `plan.on`: confirm refuses the
    /// card on any other).
    pub plan: PlannedGrasp,
    pub created: Instant,
    pub expires: Instant,
}

impl ConfirmCard {
    pub fn expired(&self, now: Instant) -> bool {
        now >= self.expires
    }

    pub fn reachable(&self) -> bool {
        self.plan.motion.is_ok()
    }
}

/// What the frame drawn last showed of the card on screen (the render pass reports it,
/// the event loop hands it to [`crate::tui::app::App::drawn`]): the confirm key sends a
/// card only when the frame the operator looked at showed every line of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct CardShown {
    /// The card's id ([`ConfirmCard::id`]).
    pub card: u64,
    /// The window, cells (columns, rows).
    pub window: (u16, u16),
    /// False when the window was too small to draw the card at all.
    pub drawn: bool,
    /// Rows the whole card needs where it was drawn, borders included.
    pub rows_needed: usize,
    /// Rows of it that were not drawn.
    pub hidden_rows: usize,
    /// The help overlay was drawn over it.
    pub covered_by_help: bool,
}

impl CardShown {
    /// A card that was not drawn at all (the window is below the smallest size).
    pub fn not_drawn(card: u64, window: (u16, u16)) -> CardShown {
        CardShown {
            card,
            window,
            drawn: false,
            rows_needed: 0,
            hidden_rows: 0,
            covered_by_help: false,
        }
    }

    /// Every line of the card was on screen and nothing covered it.
    pub fn whole(&self) -> bool {
        self.drawn && self.hidden_rows == 0 && !self.covered_by_help
    }

    /// Why the card was not shown whole, for the operator; `None` when it was.
    pub fn why_not_whole(&self) -> Option<String> {
        let (w, h) = self.window;
        if self.whole() {
            None
        } else if self.covered_by_help {
            Some("the help is drawn over the confirm card: close it (Esc) and read the card".into())
        } else if !self.drawn {
            Some(format!(
                "the {w}x{h} window is too small to draw the confirm card: enlarge it"
            ))
        } else {
            Some(format!(
                "{} of the confirm card's {} rows are off screen in this {w}x{h} window: enlarge it until the card fits",
                self.hidden_rows, self.rows_needed
            ))
        }
    }
}

/// What a drawn frame reports back to the app.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Drawn {
    /// The card on screen and how much of it was shown; `None` without a card.
    pub card: Option<CardShown>,
}
