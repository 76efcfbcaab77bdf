//! One conversation per scene: follow-ups ("no, the other one", "the one left of it")
//! reach the model with the earlier turns, and a new scene starts a new conversation
//! with the new image.

use std::sync::Arc;

use super::prompts::Prompts;
use super::verdict::{FrameContext, Verdict};
use super::{ChatMessage, ChatRequest, Generation, SentImage};
use crate::objects::FoundObjects;

/// One finished turn.
#[derive(Debug, Clone, PartialEq)]
pub struct Turn {
    pub instruction: String,
    /// What the model wrote, verbatim (sent back as the assistant turn).
    pub assistant_text: String,
    pub verdict: Verdict,
}

#[derive(Debug, Clone)]
pub struct Conversation {
    /// Name of the scene this conversation is about.
    pub scene: String,
    image: Arc<SentImage>,
    generation: Generation,
    turns: Vec<Turn>,
    /// `[vlm] grounding = "marks"`: the objects numbered on the image sent, whose
    /// numbers the model answers with.
    pub marks: Option<Arc<FoundObjects>>,
}

impl Conversation {
    pub fn new(scene: impl Into<String>, image: Arc<SentImage>, generation: Generation) -> Self {
        Conversation {
            scene: scene.into(),
            image,
            generation,
            turns: Vec::new(),
            marks: None,
        }
    }

    /// The conversation about an image that carries `marks` numbered on it.
    pub fn with_marks(mut self, marks: Arc<FoundObjects>) -> Self {
        self.marks = Some(marks);
        self
    }

    /// The frames the model's boxes are read in.
    pub fn frame(&self) -> FrameContext {
        FrameContext {
            generation: self.generation,
            sent_w_px: self.image.width_px,
            sent_h_px: self.image.height_px,
            original_w_px: self.image.original_width_px,
            original_h_px: self.image.original_height_px,
        }
    }

    pub fn turns(&self) -> &[Turn] {
        &self.turns
    }

    pub fn last_verdict(&self) -> Option<&Verdict> {
        self.turns.last().map(|t| &t.verdict)
    }

    /// The request for `instruction`: system prompt, few-shot turns (text only), the
    /// earlier turns of this scene, then the instruction. The image goes once, with the
    /// first user turn of the conversation (servers such as vLLM take one image per
    /// prompt by default).
    pub fn request(
        &self,
        prompts: &Prompts,
        model: &str,
        max_tokens: u32,
        instruction: &str,
    ) -> ChatRequest {
        let (w, h) = (self.image.width_px, self.image.height_px);
        let mut system = prompts.system(self.generation, w, h);
        if let Some(m) = &self.marks {
            system.push_str("\n\n");
            system.push_str(&prompts.marks(m.objects.len()));
        }
        let mut messages = vec![ChatMessage::system(system)];
        // The examples answer with boxes: with marks they would teach the wrong thing.
        if self.marks.is_none() {
            for (u, a) in prompts.fewshot(self.generation, w, h) {
                messages.push(ChatMessage::user(u, None));
                messages.push(ChatMessage::assistant(a));
            }
        }
        for (i, t) in self.turns.iter().enumerate() {
            let image = (i == 0).then(|| self.image.clone());
            messages.push(ChatMessage::user(t.instruction.clone(), image));
            messages.push(ChatMessage::assistant(t.assistant_text.clone()));
        }
        let image = self.turns.is_empty().then(|| self.image.clone());
        messages.push(ChatMessage::user(instruction, image));
        ChatRequest {
            model: model.to_string(),
            messages,
            max_tokens,
        }
    }

    pub fn record(
        &mut self,
        instruction: impl Into<String>,
        assistant_text: impl Into<String>,
        verdict: Verdict,
    ) {
        self.turns.push(Turn {
            instruction: instruction.into(),
            assistant_text: assistant_text.into(),
            verdict,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vlm::Role;
    use crate::vlm::verdict::VerdictBody;

    fn image(tag: u8) -> Arc<SentImage> {
        Arc::new(SentImage {
            jpeg: vec![0xff, 0xd8, tag],
            width_px: 756,
            height_px: 560,
            original_width_px: 640,
            original_height_px: 480,
        })
    }

    fn verdict() -> Verdict {
        Verdict {
            body: VerdictBody::Clarify {
                target: Some("mug".into()),
                candidates: vec![],
            },
            reply: "Which one?".into(),
            note: None,
        }
    }

    #[test]
    fn follow_ups_carry_the_earlier_turns_and_one_image() {
        let prompts = Prompts::built_in();
        let mut c = Conversation::new("scene-a", image(1), Generation::Qwen25Vl);
        let first = c.request(&prompts, "m", 512, "take the cup");
        assert_eq!(
            first.messages.last().unwrap().image.as_deref(),
            Some(&*image(1))
        );
        c.record("take the cup", "{\"kind\":\"clarify\"}", verdict());
        let second = c.request(&prompts, "m", 512, "no, the other one");
        let users: Vec<&ChatMessage> = second
            .messages
            .iter()
            .filter(|m| m.role == Role::User)
            .collect();
        let last = users.last().unwrap();
        assert_eq!(last.text, "no, the other one");
        assert!(last.image.is_none());
        let earlier = second
            .messages
            .iter()
            .rposition(|m| m.text == "take the cup")
            .expect("the earlier instruction is sent again");
        assert!(second.messages[earlier].image.is_some());
        assert_eq!(second.messages[earlier + 1].role, Role::Assistant);
        assert_eq!(second.messages[earlier + 1].text, "{\"kind\":\"clarify\"}");
        assert_eq!(
            second.messages.iter().filter(|m| m.image.is_some()).count(),
            1
        );

        // A new scene: a new conversation, the new image, none of the old turns.
        let other = Conversation::new("scene-b", image(2), Generation::Qwen25Vl);
        let r = other.request(&prompts, "m", 512, "the one left of it");
        assert!(r.messages.iter().all(|m| m.text != "take the cup"));
        assert_eq!(
            r.messages.last().unwrap().image.as_deref(),
            Some(&*image(2))
        );
    }
}
