//! Qwen-VL generations and the coordinate frame each one answers in.

use serde::{Deserialize, Serialize};

/// A Qwen-VL model generation. Boxes mean different things in each:
/// - `QwenVl`: `<ref>..</ref><box>(x1,y1),(x2,y2)</box>` on [0, 1000); the official
///   grounding eval divides by 999 before scaling to the image.
/// - `Qwen2Vl`: `<|box_start|>(x1,y1),(x2,y2)<|box_end|>`, 0..1000 relative (px = v/1000*W).
/// - `Qwen25Vl`: JSON `bbox_2d` in ABSOLUTE pixels of the image the model saw (after
///   the server's resize; this crate resizes client-side so that frame is known).
/// - `Qwen3Vl`: the same JSON, 0..1000 relative again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
pub enum Generation {
    #[serde(rename = "qwen-vl")]
    #[value(name = "qwen-vl")]
    QwenVl,
    #[serde(rename = "qwen2-vl")]
    #[value(name = "qwen2-vl")]
    Qwen2Vl,
    #[serde(rename = "qwen2.5-vl")]
    #[value(name = "qwen2.5-vl")]
    Qwen25Vl,
    #[serde(rename = "qwen3-vl")]
    #[value(name = "qwen3-vl")]
    Qwen3Vl,
}

/// The frame a model's numbers are in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoordFrame {
    /// Relative: pixel = value / `divisor` * image side (1000, or 999 for Qwen-VL).
    Relative { divisor: f64 },
    /// Absolute pixels of the image as sent.
    AbsoluteSent,
}

impl Generation {
    /// Guesses the generation from the names servers use: `Qwen/Qwen2.5-VL-7B-Instruct`
    /// (vLLM, SGLang), `qwen2.5-vl-72b-instruct` (DashScope), `qwen2.5vl:7b` (Ollama),
    /// `qwen3-vl-plus`, `Qwen/Qwen-VL-Chat`, GGUF file names... `None` when the name says
    /// nothing: then the config must name it, since a box read in the wrong scale sends
    /// the arm to the wrong object.
    ///
    /// DashScope's `qwen-vl-max` / `qwen-vl-plus` (and their `-latest` / dated names) are
    /// served by Qwen2.5-VL-based models, so they read as `Qwen25Vl`.
    pub fn from_model_name(name: &str) -> Option<Generation> {
        // Keep letters and digits, and '.' between digits ("2.5"); drop the rest.
        let lower = name.to_ascii_lowercase();
        let base = lower.rsplit('/').next().unwrap_or(&lower);
        let squashed: String = base
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '.')
            .collect();
        let s = squashed.replace("2.5", "25").replace("2_5", "25");
        if s.contains("qwen3vl") || s.contains("qwen3omni") {
            return Some(Generation::Qwen3Vl);
        }
        if s.contains("qwen25vl") || s.contains("qwen25omni") {
            return Some(Generation::Qwen25Vl);
        }
        if s.contains("qwen2vl") {
            return Some(Generation::Qwen2Vl);
        }
        if s.contains("qwenvlmax") || s.contains("qwenvlplus") || s.contains("qwenvlocr") {
            return Some(Generation::Qwen25Vl);
        }
        if s.contains("qwenvl") {
            return Some(Generation::QwenVl);
        }
        None
    }

    /// The frame of boxes this generation writes in its native format, and in the
    /// JSON contract when the prompt's coordinate hint for it is followed.
    pub fn frame(self) -> CoordFrame {
        match self {
            Generation::QwenVl => CoordFrame::Relative { divisor: 999.0 },
            Generation::Qwen2Vl | Generation::Qwen3Vl => CoordFrame::Relative { divisor: 1000.0 },
            Generation::Qwen25Vl => CoordFrame::AbsoluteSent,
        }
    }

    /// Short name, as in config files and the prompts' file names.
    pub fn as_str(self) -> &'static str {
        match self {
            Generation::QwenVl => "qwen-vl",
            Generation::Qwen2Vl => "qwen2-vl",
            Generation::Qwen25Vl => "qwen2.5-vl",
            Generation::Qwen3Vl => "qwen3-vl",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Generation::*;

    #[test]
    fn names_servers_use() {
        for (name, g) in [
            ("Qwen/Qwen2.5-VL-7B-Instruct", Qwen25Vl),
            ("qwen2.5-vl-72b-instruct", Qwen25Vl),
            ("qwen2.5vl:7b", Qwen25Vl),
            ("Qwen2.5-VL-7B-Instruct-Q4_K_M.gguf", Qwen25Vl),
            ("qwen3-vl-8b-instruct", Qwen3Vl),
            ("qwen3-vl-plus", Qwen3Vl),
            ("qwen3-vl-235b-a22b-instruct", Qwen3Vl),
            ("Qwen/Qwen3-VL-8B-Instruct", Qwen3Vl),
            ("qwen3vl:8b", Qwen3Vl),
            ("Qwen/Qwen-VL-Chat", QwenVl),
            ("qwen-vl-chat", QwenVl),
            ("Qwen/Qwen-VL", QwenVl),
            ("qwen2-vl-7b-instruct", Qwen2Vl),
            ("Qwen/Qwen2-VL-72B-Instruct", Qwen2Vl),
            ("qwen-vl-max", Qwen25Vl),
            ("qwen-vl-max-latest", Qwen25Vl),
            ("qwen-vl-plus-2025-01-25", Qwen25Vl),
        ] {
            assert_eq!(Generation::from_model_name(name), Some(g), "{name}");
        }
        for name in [
            "llava:13b",
            "gpt-4o",
            "qwen2.5:7b",
            "Qwen/Qwen2-7B-Instruct",
            "",
        ] {
            assert_eq!(Generation::from_model_name(name), None, "{name}");
        }
    }
}
