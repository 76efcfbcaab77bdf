//! The preloaded prompts, read at run time from a folder of text files (`prompts/` of
//! the repository by default, or the folder the config names), so operators can tune
//! them without rebuilding.
//!
//! Files: `system.txt` (the verdicts and the JSON contract), `fewshot.txt` (example
//! turns), `coords-<generation>.txt` (how that generation should write boxes) and
//! `self.txt` (the answer to "who are you?" / "what can you do?"). Placeholders:
//! `{image_width}`, `{image_height}` (the image as sent), `{coordinate_hint}` (the
//! generation's coordinate file), `{box_a}`, `{box_b}` (example boxes in that frame).

use std::path::{Path, PathBuf};

use super::Generation;

/// Where the prompts are when the config names no folder: `$QWENGRASP_PROMPTS`, else
/// this repository's `prompts/` (for `cargo run`), else `prompts/` beside the binary.
pub fn default_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("QWENGRASP_PROMPTS") {
        return PathBuf::from(d);
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("prompts");
    if repo.is_dir() {
        return repo;
    }
    std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("prompts")))
        .unwrap_or(repo)
}

#[derive(Debug, Clone, PartialEq)]
pub struct Prompts {
    pub dir: PathBuf,
    system: String,
    fewshot: Vec<(String, String)>,
    coords: Vec<(Generation, String)>,
    pub self_description: String,
}

impl Prompts {
    /// Reads every prompt file of `dir`; the error names the missing or unreadable file.
    pub fn load(dir: &Path) -> anyhow::Result<Prompts> {
        let read = |name: &str| -> anyhow::Result<String> {
            let p = dir.join(name);
            std::fs::read_to_string(&p)
                .map(|s| s.trim().to_string())
                .map_err(|e| anyhow::anyhow!("cannot read prompt file {}: {e}", p.display()))
        };
        let mut coords = Vec::new();
        for g in [
            Generation::QwenVl,
            Generation::Qwen2Vl,
            Generation::Qwen25Vl,
            Generation::Qwen3Vl,
        ] {
            coords.push((g, read(&format!("coords-{}.txt", g.as_str()))?));
        }
        let fewshot = parse_fewshot(&read("fewshot.txt")?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", dir.join("fewshot.txt").display()))?;
        Ok(Prompts {
            dir: dir.to_path_buf(),
            system: read("system.txt")?,
            fewshot,
            coords,
            self_description: read("self.txt")?,
        })
    }

    /// The system prompt for a model of `generation` looking at a `w` x `h` image.
    pub fn system(&self, generation: Generation, w_px: u32, h_px: u32) -> String {
        let hint = self
            .coords
            .iter()
            .find(|(g, _)| *g == generation)
            .map(|(_, s)| s.as_str())
            .unwrap_or_default();
        fill(
            &self.system.replace("{coordinate_hint}", hint),
            generation,
            w_px,
            h_px,
        )
    }

    /// The few-shot (user, assistant) turns, boxes in the generation's frame.
    pub fn fewshot(&self, generation: Generation, w_px: u32, h_px: u32) -> Vec<(String, String)> {
        self.fewshot
            .iter()
            .map(|(u, a)| {
                (
                    fill(u, generation, w_px, h_px),
                    fill(a, generation, w_px, h_px),
                )
            })
            .collect()
    }
}

/// Fills the placeholders. The example boxes sit at 20-35% and 60-75% of the width,
/// written in the generation's frame so the examples never teach the wrong scale.
fn fill(s: &str, generation: Generation, w_px: u32, h_px: u32) -> String {
    let boxed = |fx1: f64, fy1: f64, fx2: f64, fy2: f64| match generation {
        Generation::Qwen25Vl => format!(
            "[{}, {}, {}, {}]",
            (fx1 * w_px as f64).round(),
            (fy1 * h_px as f64).round(),
            (fx2 * w_px as f64).round(),
            (fy2 * h_px as f64).round()
        ),
        _ => format!(
            "[{}, {}, {}, {}]",
            (fx1 * 1000.0).round(),
            (fy1 * 1000.0).round(),
            (fx2 * 1000.0).round(),
            (fy2 * 1000.0).round()
        ),
    };
    s.replace("{image_width}", &w_px.to_string())
        .replace("{image_height}", &h_px.to_string())
        .replace("{box_a}", &boxed(0.20, 0.40, 0.35, 0.62))
        .replace("{box_b}", &boxed(0.60, 0.38, 0.75, 0.60))
}

/// `user:` / `assistant:` line pairs; `#` comments and blank lines skipped.
fn parse_fewshot(text: &str) -> Result<Vec<(String, String)>, String> {
    let mut out = Vec::new();
    let mut user: Option<String> = None;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(u) = line.strip_prefix("user:") {
            if user.is_some() {
                return Err(format!("line {}: two user lines in a row", n + 1));
            }
            user = Some(u.trim().to_string());
        } else if let Some(a) = line.strip_prefix("assistant:") {
            let Some(u) = user.take() else {
                return Err(format!(
                    "line {}: assistant line without a user line",
                    n + 1
                ));
            };
            out.push((u, a.trim().to_string()));
        } else {
            return Err(format!(
                "line {}: expected 'user:' or 'assistant:', got {line:?}",
                n + 1
            ));
        }
    }
    if user.is_some() {
        return Err("the last user line has no assistant line".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vlm::parse::parse_reply;

    #[test]
    fn repository_prompts_load_and_fill() {
        let p = Prompts::load(&default_dir()).unwrap();
        let s = p.system(Generation::Qwen25Vl, 756, 560);
        assert!(s.contains("756x560") && s.contains("absolute pixel"), "{s}");
        assert!(!s.contains('{') || s.contains("\"kind\""));
        assert!(!s.contains("{coordinate_hint}") && !s.contains("{image_width}"));
        let s3 = p.system(Generation::Qwen3Vl, 756, 560);
        assert!(s3.contains("0-1000"));
        // Every few-shot answer is itself a valid contract reply.
        for g in [Generation::Qwen25Vl, Generation::Qwen3Vl] {
            let shots = p.fewshot(g, 756, 560);
            assert!(shots.len() >= 3);
            for (_, a) in shots {
                let r = parse_reply(&a);
                assert!(r.kind.is_some(), "{a}");
                assert!(!a.contains("{box_"), "{a}");
            }
        }
        assert!(p.self_description.contains("Nothing moves"));
    }

    #[test]
    fn fewshot_errors_name_the_line() {
        assert!(
            parse_fewshot("assistant: x")
                .unwrap_err()
                .contains("line 1")
        );
        assert!(
            parse_fewshot("user: a\nuser: b")
                .unwrap_err()
                .contains("line 2")
        );
        assert!(
            parse_fewshot("user: a\nbogus")
                .unwrap_err()
                .contains("line 2")
        );
    }
}
