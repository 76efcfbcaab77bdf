//! The preloaded prompts: text files, so operators can tune them without touching the
//! code. The shipped ones (`prompts/` of the repository) are compiled into the binary;
//! a folder of the operator's replaces them: `--prompts-dir` / config `prompts_dir`,
//! else `$QWENGRASP_PROMPTS`, else `$XDG_DATA_HOME/qwengrasp/prompts` when it exists.
//! (`cargo run` rebuilds when `prompts/` changes, so the repository's files are live.)
//!
//! Files: `system.txt` (the verdicts and the JSON contract), `fewshot.txt` (example
//! turns), `coords-<generation>.txt` (how that generation should write boxes) and
//! `self.txt` (the answer to "who are you?" / "what can you do?"). Placeholders:
//! `{image_width}`, `{image_height}` (the image as sent), `{coordinate_hint}` (the
//! generation's coordinate file), `{box_a}`, `{box_b}` (example boxes in that frame).

use std::path::Path;

use super::Generation;
use crate::shipped::Origin;

/// The shipped prompt files, by file name.
const BUILT_IN: &[(&str, &str)] = &[
    ("system.txt", include_str!("../../prompts/system.txt")),
    ("fewshot.txt", include_str!("../../prompts/fewshot.txt")),
    ("self.txt", include_str!("../../prompts/self.txt")),
    ("marks.txt", include_str!("../../prompts/marks.txt")),
    (
        "coords-qwen-vl.txt",
        include_str!("../../prompts/coords-qwen-vl.txt"),
    ),
    (
        "coords-qwen2-vl.txt",
        include_str!("../../prompts/coords-qwen2-vl.txt"),
    ),
    (
        "coords-qwen2.5-vl.txt",
        include_str!("../../prompts/coords-qwen2.5-vl.txt"),
    ),
    (
        "coords-qwen3-vl.txt",
        include_str!("../../prompts/coords-qwen3-vl.txt"),
    ),
];

#[derive(Debug, Clone, PartialEq)]
pub struct Prompts {
    /// Where the files were read from.
    pub origin: Origin,
    system: String,
    fewshot: Vec<(String, String)>,
    coords: Vec<(Generation, String)>,
    pub self_description: String,
    /// How to point with marks (`[vlm] grounding = "marks"`), `{mark_count}` filled.
    marks: String,
}

impl Prompts {
    /// The prompts by the lookup order: `explicit` (flag or config), else
    /// `$QWENGRASP_PROMPTS`, else `$XDG_DATA_HOME/qwengrasp/prompts` when it exists, else
    /// the built-in ones. Errors name the file and where its folder came from.
    pub fn find(explicit: Option<&Path>) -> anyhow::Result<Prompts> {
        Self::from_origin(Origin::find(explicit, "QWENGRASP_PROMPTS", "prompts"))
    }

    /// The prompts compiled into the binary.
    pub fn built_in() -> Prompts {
        Self::from_origin(Origin::BuiltIn).expect("the built-in prompts parse")
    }

    /// Reads every prompt file of `dir`; the error names the missing or unreadable file.
    pub fn load(dir: &Path) -> anyhow::Result<Prompts> {
        Self::from_origin(Origin::Explicit(dir.to_path_buf()))
    }

    fn from_origin(origin: Origin) -> anyhow::Result<Prompts> {
        let label = |name: &str| match origin.dir() {
            Some(d) => format!("prompt file {} ({origin})", d.join(name).display()),
            None => format!("built-in prompt file prompts/{name}"),
        };
        let read = |name: &str| -> anyhow::Result<String> {
            match origin.dir() {
                Some(d) => std::fs::read_to_string(d.join(name))
                    .map(|s| s.trim().to_string())
                    .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", label(name))),
                None => BUILT_IN
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, t)| t.trim().to_string())
                    .ok_or_else(|| anyhow::anyhow!("no {}", label(name))),
            }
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
            .map_err(|e| anyhow::anyhow!("{}: {e}", label("fewshot.txt")))?;
        // marks.txt came later than the others: a folder without it keeps the
        // built-in one.
        let marks = match origin.dir() {
            Some(d) if !d.join("marks.txt").exists() => BUILT_IN
                .iter()
                .find(|(n, _)| *n == "marks.txt")
                .map(|(_, t)| t.trim().to_string())
                .unwrap_or_default(),
            _ => read("marks.txt")?,
        };
        Ok(Prompts {
            system: read("system.txt")?,
            fewshot,
            coords,
            self_description: read("self.txt")?,
            marks,
            origin,
        })
    }

    /// What the system prompt adds when the image carries `count` numbered marks.
    pub fn marks(&self, count: usize) -> String {
        self.marks.replace("{mark_count}", &count.to_string())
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
    fn built_in_prompts_load_and_fill() {
        let p = Prompts::built_in();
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

    /// The built-in prompts are the repository's files, and a folder of them reads alike.
    #[test]
    fn built_in_prompts_are_the_repository_folder() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("prompts");
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        let mut built_in: Vec<String> = BUILT_IN.iter().map(|(n, _)| n.to_string()).collect();
        built_in.sort();
        assert_eq!(names, built_in);
        let from_dir = Prompts::load(&dir).unwrap();
        assert_eq!(
            Prompts {
                origin: Origin::BuiltIn,
                ..from_dir
            },
            Prompts::built_in()
        );
    }

    #[test]
    fn a_missing_file_is_named_with_its_origin() {
        let dir = tempfile::tempdir().unwrap();
        let e = Prompts::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("coords-qwen-vl.txt") && e.contains("named by a flag or the config"),
            "{e}"
        );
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
