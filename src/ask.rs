//! One instruction on one scene, end to end: scene -> (VLM verdict) -> grasp plan.
//! The headless `qwengrasp ask` command runs this; the TUI runs the same steps turn by
//! turn with a kept [`Conversation`].

use std::sync::Arc;
use std::time::Instant;

use serde_json::{Value, json};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use crate::scene::Scene;
use crate::session::{ArmContext, Proposal, propose};
use crate::vlm::client::HttpBackend;
use crate::vlm::conversation::Conversation;
use crate::vlm::offline::OfflineGrounder;
use crate::vlm::parse::parse_reply;
use crate::vlm::prompts::Prompts;
use crate::vlm::verdict::{Verdict, decide};
use crate::vlm::{Backend, Generation, VlmError, VlmSettings, image};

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
        })
    }
}

/// The generation the boxes will be read in: the config's, else the model name's.
pub fn generation_for(settings: &VlmSettings) -> Result<Generation, VlmError> {
    settings
        .generation
        .or_else(|| Generation::from_model_name(&settings.model))
        .ok_or_else(|| {
            VlmError::Config(format!(
                "cannot tell which Qwen-VL generation '{}' is, so its boxes cannot be read safely; set vlm.generation (qwen-vl, qwen2-vl, qwen2.5-vl or qwen3-vl) in the config or pass --generation",
                settings.model
            ))
        })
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
    on_delta: impl FnMut(&str),
) -> anyhow::Result<AskOutcome> {
    let mut out = if settings.endpoint.is_none() {
        let t0 = Instant::now();
        let verdict =
            OfflineGrounder::new(prompts.self_description.clone()).ground(scene, instruction, None);
        AskOutcome {
            verdict,
            backend: "offline".into(),
            model: "offline".into(),
            latency_ms: t0.elapsed().as_secs_f64() * 1e3,
            plan: None,
            proposal: None,
            raw_text: None,
        }
    } else {
        ask_model(scene, instruction, settings, prompts, on_delta).await?
    };
    if let Some(bbox) = out.verdict.box_px() {
        let t0 = Instant::now();
        let proposal = propose(scene, bbox, arm, 1).map_err(anyhow::Error::msg)?;
        out.plan = Some(proposal.json(1, t0.elapsed().as_secs_f64() * 1e3));
        out.proposal = Some(proposal);
    }
    Ok(out)
}

async fn ask_model(
    scene: &Scene,
    instruction: &str,
    settings: &VlmSettings,
    prompts: &Prompts,
    mut on_delta: impl FnMut(&str),
) -> anyhow::Result<AskOutcome> {
    let generation = generation_for(settings)?;
    let color = scene.load_color()?;
    let sent = image::prepare(&color, &settings.image)
        .map_err(|e| anyhow::anyhow!("cannot encode the scene image: {e}"))?;
    let conversation = Conversation::new(scene.name(), Arc::new(sent), generation);
    let request = conversation.request(prompts, &settings.model, settings.max_tokens, instruction);
    let backend = HttpBackend::new(settings)?;
    let (tx, mut rx) = mpsc::unbounded_channel::<String>();
    let t0 = Instant::now();
    let call = backend.chat(request, tx, CancellationToken::new());
    tokio::pin!(call);
    let completion = loop {
        tokio::select! {
            Some(piece) = rx.recv() => on_delta(&piece),
            done = &mut call => break done?,
        }
    };
    while let Ok(piece) = rx.try_recv() {
        on_delta(&piece);
    }
    let latency_ms = t0.elapsed().as_secs_f64() * 1e3;
    let verdict = decide(
        &parse_reply(&completion.text),
        &completion.finish,
        &conversation.frame(),
    );
    Ok(AskOutcome {
        verdict,
        backend: backend.name().to_string(),
        model: completion.model,
        latency_ms,
        plan: None,
        proposal: None,
        raw_text: Some(completion.text),
    })
}
