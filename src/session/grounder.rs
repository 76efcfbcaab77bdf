//! Who decides what an instruction means: Qwen-VL over HTTP or the offline keyword
//! grounder, behind one trait, so `ask` and the terminal take the same path from an
//! instruction to a verdict.

use std::sync::Arc;
use std::time::Instant;

use futures_util::future::BoxFuture;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use crate::objects::FoundObjects;
use crate::objects::{MARK_LABEL_BG, draw_mark_labels};
use crate::scene::Scene;
use crate::vlm::client::HttpBackend;
use crate::vlm::conversation::Conversation;
use crate::vlm::offline::OfflineGrounder;
use crate::vlm::parse::parse_reply;
use crate::vlm::prompts::Prompts;
use crate::vlm::verdict::{Verdict, decide, decide_marks};
use crate::vlm::{Backend, Generation, GroundingMode, VlmError, VlmSettings, image};

/// The marks a model is shown: those the operator sees (given), else found here. None
/// found is an error: the model would have nothing to point with.
fn marks_for(
    scene: &Scene,
    color: &::image::RgbImage,
    given: Option<Arc<FoundObjects>>,
) -> Result<Arc<FoundObjects>, VlmError> {
    let found = match given {
        Some(m) => m,
        None => Arc::new(
            crate::objects::find_objects(scene, color, &crate::objects::FindSettings::default())
                .map_err(|e| {
                    VlmError::Image(format!(
                        "grounding = \"marks\", but no objects could be looked for in this frame: {e}"
                    ))
                })?,
        ),
    };
    if found.objects.is_empty() {
        return Err(VlmError::Image(
            "grounding = \"marks\", but no object stands on the table in this frame to number; set [vlm] grounding = \"box\" or check the scene".into(),
        ));
    }
    Ok(found)
}

/// What the earlier turns on one scene left for the next one.
#[derive(Debug, Clone, Default)]
pub enum History {
    /// No turn yet (or the conversation was reset).
    #[default]
    Fresh,
    /// The model's conversation: the encoded image and the earlier turns.
    Model(Box<Conversation>),
    /// The offline grounder's last verdict ("the other one", "yes").
    Offline(Box<Verdict>),
}

impl History {
    /// Keeps a finished turn: the model's conversation records it; otherwise the
    /// verdict is what the next turn may refer to.
    pub fn record(&mut self, instruction: &str, raw_text: &str, verdict: &Verdict) {
        match self {
            History::Model(c) => c.record(instruction, raw_text, verdict.clone()),
            _ => *self = History::Offline(Box::new(verdict.clone())),
        }
    }
}

/// One grounded instruction.
#[derive(Debug, Clone)]
pub struct Grounding {
    pub verdict: Verdict,
    /// What the model wrote, verbatim (None offline).
    pub raw_text: Option<String>,
    /// "openai", "ollama", "dashscope" or "offline".
    pub backend: String,
    pub model: String,
    /// From sending the request to the whole reply (the grounder's time offline).
    pub latency_ms: f64,
    /// The history to keep for the next turn on this scene (before this turn is
    /// recorded: see [`History::record`]).
    pub history: History,
    /// The objects found in a frame without labels that the verdict was made among
    /// (the marks given, or those found for it).
    pub marks: Option<Arc<FoundObjects>>,
}

/// Turns an instruction on a scene into a verdict.
pub trait Grounder: Send + Sync {
    /// "openai", "ollama", "dashscope" or "offline".
    fn name(&self) -> &str;
    /// Streamed text goes to `deltas` as it arrives; `cancel` abandons the turn.
    /// `marks`: the objects found in a frame without labels, as the operator sees them
    /// numbered (`None`: found here when needed).
    #[allow(clippy::too_many_arguments)]
    fn ground(
        &self,
        scene: Arc<Scene>,
        marks: Option<Arc<FoundObjects>>,
        instruction: String,
        history: History,
        deltas: UnboundedSender<String>,
        cancel: CancellationToken,
    ) -> BoxFuture<'static, Result<Grounding, VlmError>>;
}

/// The grounder the settings name: the model when an endpoint is set, else offline.
pub fn for_settings(settings: &VlmSettings, prompts: Arc<Prompts>) -> Arc<dyn Grounder> {
    match settings.endpoint {
        Some(_) => Arc::new(ModelGrounder {
            settings: settings.clone(),
            prompts,
        }),
        None => Arc::new(KeywordGrounder(Arc::new(OfflineGrounder::new(
            prompts.self_description.clone(),
        )))),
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

/// Qwen-VL behind an OpenAI-compatible, Ollama or DashScope server.
pub struct ModelGrounder {
    settings: VlmSettings,
    prompts: Arc<Prompts>,
}

impl Grounder for ModelGrounder {
    fn name(&self) -> &str {
        self.settings.dialect.as_str()
    }

    fn ground(
        &self,
        scene: Arc<Scene>,
        marks: Option<Arc<FoundObjects>>,
        instruction: String,
        history: History,
        deltas: UnboundedSender<String>,
        cancel: CancellationToken,
    ) -> BoxFuture<'static, Result<Grounding, VlmError>> {
        let settings = self.settings.clone();
        let prompts = self.prompts.clone();
        Box::pin(async move {
            let generation = generation_for(&settings)?;
            // The conversation is made on the first turn of a scene (the image is
            // encoded off the event loop) and kept for the follow-ups.
            let conversation = match history {
                History::Model(c) => *c,
                _ => {
                    let sc = scene.clone();
                    let policy = settings.image;
                    let mode = settings.grounding;
                    let given = marks.clone();
                    let (sent, marks) = tokio::task::spawn_blocking(move || {
                        let mut color = sc
                            .load_color()
                            .map_err(|e| VlmError::Image(e.to_string()))?;
                        // Set-of-mark prompting: the objects found in the frame are
                        // numbered on the image the model sees.
                        let marks = match mode {
                            GroundingMode::Box => None,
                            GroundingMode::Marks => Some(marks_for(&sc, &color, given)?),
                        };
                        if let Some(m) = &marks {
                            let spots: Vec<(usize, (u32, u32))> =
                                m.objects.iter().map(|o| (o.mark, o.mark_px)).collect();
                            draw_mark_labels(&mut color, &spots, MARK_LABEL_BG);
                        }
                        let sent = image::prepare(&color, &policy).map_err(|e| {
                            VlmError::Image(format!("cannot encode the scene image: {e}"))
                        })?;
                        Ok::<_, VlmError>((sent, marks))
                    })
                    .await
                    .map_err(|e| VlmError::Image(format!("image task failed: {e}")))??;
                    let c = Conversation::new(scene.name(), Arc::new(sent), generation);
                    match marks {
                        Some(m) => c.with_marks(m),
                        None => c,
                    }
                }
            };
            let request =
                conversation.request(&prompts, &settings.model, settings.max_tokens, &instruction);
            let backend = HttpBackend::new(&settings)?;
            let t0 = Instant::now();
            let completion = backend.chat(request, deltas, cancel).await?;
            let latency_ms = t0.elapsed().as_secs_f64() * 1e3;
            let reply = parse_reply(&completion.text);
            let verdict = match &conversation.marks {
                Some(m) => decide_marks(&reply, &completion.finish, m),
                None => decide(&reply, &completion.finish, &conversation.frame()),
            };
            let marks = conversation.marks.clone().or(marks);
            Ok(Grounding {
                verdict,
                backend: backend.name().to_string(),
                model: completion.model,
                latency_ms,
                raw_text: Some(completion.text),
                history: History::Model(Box::new(conversation)),
                marks,
            })
        })
    }
}

/// The offline keyword grounder (no server): the scene's labels and geometry.
pub struct KeywordGrounder(pub Arc<OfflineGrounder>);

impl Grounder for KeywordGrounder {
    fn name(&self) -> &str {
        "offline"
    }

    fn ground(
        &self,
        scene: Arc<Scene>,
        marks: Option<Arc<FoundObjects>>,
        instruction: String,
        history: History,
        _deltas: UnboundedSender<String>,
        _cancel: CancellationToken,
    ) -> BoxFuture<'static, Result<Grounding, VlmError>> {
        let g = self.0.clone();
        Box::pin(async move {
            // It reads the depth image: off the event loop.
            tokio::task::spawn_blocking(move || {
                let t0 = Instant::now();
                let previous = match &history {
                    History::Offline(v) => Some(&**v),
                    _ => None,
                };
                let (verdict, marks) = g.ground_seen(&scene, marks, &instruction, previous);
                Grounding {
                    verdict,
                    raw_text: None,
                    backend: "offline".into(),
                    model: "offline".into(),
                    latency_ms: t0.elapsed().as_secs_f64() * 1e3,
                    history,
                    marks,
                }
            })
            .await
            .map_err(|e| VlmError::Config(format!("offline grounder failed: {e}")))
        })
    }
}
