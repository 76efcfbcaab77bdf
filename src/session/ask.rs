//! One instruction on one scene, end to end: scene -> (the session's [`Grounder`](crate::session::grounder::Grounder):
//! verdict) -> (the session's [`propose`]: grasp plan). The headless `qwengrasp ask`
//! command runs this; the terminal runs the same two steps turn by turn, keeping the
//! [`History`] of each scene.

use std::sync::Arc;
use std::time::Instant;

use serde_json::{Value, json};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use crate::objects::FoundObjects;
use crate::scene::Scene;
use crate::session::grounder::{History, for_settings};
use crate::session::{ArmContext, Proposal, propose_masked};
use crate::vlm::VlmSettings;
use crate::vlm::prompts::Prompts;
use crate::vlm::verdict::Verdict;

/// What one `ask` produced.
#[derive(Debug, Clone)]
pub struct AskOutcome {
    pub verdict: Verdict,
    /// "openai", "ollama", "dashscope" or "offline".
    pub backend: String,
    pub model: String,
    /// Time from sending the request to the whole reply (the grounder's time offline).
    pub latency_ms: f64,
    /// The `plan` contract JSON, for a grasp.
    pub plan: Option<Value>,
    /// The session's proposal behind `plan` (for the viewer).
    pub proposal: Option<Proposal>,
    /// What the model wrote, verbatim (None offline).
    pub raw_text: Option<String>,
    /// A frame without labels: the objects found in it, which the verdict's marks
    /// number.
    pub marks: Option<Arc<FoundObjects>>,
}

impl AskOutcome {
    /// The `ask --json` object.
    pub fn to_json(&self) -> Value {
        json!({
            "kind": self.verdict.kind().as_str(),
            "target": self.verdict.target(),
            "box": self.verdict.box_px().map(|b| [b.x1, b.y1, b.x2, b.y2]),
            "candidates": self.verdict.candidates().iter().map(|b| [b.x1, b.y1, b.x2, b.y2]).collect::<Vec<_>>(),
            "reply": self.verdict.reply,
            "backend": self.backend,
            "model": self.model,
            "latency_ms": (self.latency_ms * 1000.0).round() / 1000.0,
            "plan": self.plan,
            "marks": self.marks.as_ref().map(|m| marks_json(m)),
        })
    }
}

/// The marks of a frame without labels, for `ask --json`: each one's number, box,
/// colour, size on the table and height (metres), shape, and where the number is drawn.
pub fn marks_json(found: &FoundObjects) -> Value {
    json!(
        found
            .objects
            .iter()
            .map(|o| json!({
                "mark": o.mark,
                "box": [o.box_px.x1, o.box_px.y1, o.box_px.x2, o.box_px.y2],
                "colour": o.colour,
                "size_m": [round_mm(o.size_m[0]), round_mm(o.size_m[1])],
                "height_m": round_mm(o.height_m),
                "shape": o.shape,
                "mark_px": [o.mark_px.0, o.mark_px.1],
            }))
            .collect::<Vec<_>>()
    )
}

fn round_mm(m: f64) -> f64 {
    (m * 1000.0).round() / 1000.0
}

/// Asks the model (or, with no endpoint, the offline grounder) about `instruction` on
/// `scene`, and for a `grasp` verdict makes the session's [`propose`] on its box (the
/// plan `plan` and the terminal make). Streamed text pieces go to `on_delta` as they
/// arrive.
pub async fn ask(
    scene: &Scene,
    instruction: &str,
    settings: &VlmSettings,
    prompts: &Prompts,
    arm: &ArmContext,
    mut on_delta: impl FnMut(&str),
) -> anyhow::Result<AskOutcome> {
    let grounder = for_settings(settings, Arc::new(prompts.clone()));
    let (tx, mut rx) = mpsc::unbounded_channel::<String>();
    // The offline grounder on a frame without labels, or a model pointing with marks:
    // the objects are found once, listed, shown to the model and grounded among.
    let marks = if settings.marks_wanted(!scene.meta.objects.is_empty()) {
        crate::vlm::offline::find_marks(scene).ok().map(Arc::new)
    } else {
        None
    };
    let call = grounder.ground(
        Arc::new(scene.clone()),
        marks,
        instruction.to_string(),
        History::Fresh,
        tx,
        CancellationToken::new(),
    );
    tokio::pin!(call);
    let grounding = loop {
        tokio::select! {
            Some(piece) = rx.recv() => on_delta(&piece),
            done = &mut call => break done?,
        }
    };
    while let Ok(piece) = rx.try_recv() {
        on_delta(&piece);
    }
    let mut out = AskOutcome {
        verdict: grounding.verdict,
        backend: grounding.backend,
        model: grounding.model,
        latency_ms: grounding.latency_ms,
        plan: None,
        proposal: None,
        raw_text: grounding.raw_text,
        marks: grounding.marks,
    };
    if let Some(bbox) = out.verdict.box_px() {
        let t0 = Instant::now();
        // A mark's box: the box filter keeps to that mark's mask.
        let mask = out
            .marks
            .as_ref()
            .and_then(|m| m.with_box(&bbox).map(|o| m.mask_of(o)));
        let proposal =
            propose_masked(scene, bbox, mask.as_ref(), arm, 1).map_err(anyhow::Error::msg)?;
        out.plan = Some(proposal.json(1, t0.elapsed().as_secs_f64() * 1e3));
        out.proposal = Some(proposal);
    }
    Ok(out)
}
