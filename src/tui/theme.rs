//! Colour themes, read from `themes/*.toml` at run time.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use ratatui::style::Color;
use serde::Deserialize;

/// Where the themes are: `$QWENGRASP_THEMES`, else this repository's `themes/`.
pub fn default_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("QWENGRASP_THEMES") {
        return PathBuf::from(d);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("themes")
}

#[derive(Debug, Clone, PartialEq)]
pub struct Theme {
    pub name: String,
    pub fg: Color,
    pub bg: Color,
    pub muted: Color,
    pub accent: Color,
    pub border: Color,
    pub operator: Color,
    pub assistant: Color,
    pub system: Color,
    pub arm: Color,
    pub grasp: Color,
    pub erroneous: Color,
    pub irrelevant: Color,
    pub clarify: Color,
    pub warning: Color,
    pub error: Color,
    /// The target box drawn on the image.
    pub box_color: Color,
    /// The chosen gripper drawn on the image.
    pub gripper: Color,
    pub card_bg: Color,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ThemeFile {
    name: String,
    fg: String,
    bg: String,
    muted: String,
    accent: String,
    border: String,
    operator: String,
    assistant: String,
    system: String,
    arm: String,
    grasp: String,
    erroneous: String,
    irrelevant: String,
    clarify: String,
    warning: String,
    error: String,
    #[serde(rename = "box")]
    box_color: String,
    gripper: String,
    card_bg: String,
}

impl Theme {
    /// Reads `dir/NAME.toml`; errors name the file and the bad field.
    pub fn load(dir: &Path, name: &str) -> anyhow::Result<Theme> {
        let path = dir.join(format!("{name}.toml"));
        let text = std::fs::read_to_string(&path).map_err(|e| {
            anyhow::anyhow!(
                "theme '{name}': cannot read {}: {e} (themes: {})",
                path.display(),
                Self::list(dir).join(", ")
            )
        })?;
        let f: ThemeFile = toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!("theme {}: {}", path.display(), one_line(&e.to_string()))
        })?;
        let c = |field: &str, v: &str| {
            Color::from_str(v).map_err(|_| {
                anyhow::anyhow!("theme {}: {field} = {v:?} is not a colour", path.display())
            })
        };
        Ok(Theme {
            name: f.name,
            fg: c("fg", &f.fg)?,
            bg: c("bg", &f.bg)?,
            muted: c("muted", &f.muted)?,
            accent: c("accent", &f.accent)?,
            border: c("border", &f.border)?,
            operator: c("operator", &f.operator)?,
            assistant: c("assistant", &f.assistant)?,
            system: c("system", &f.system)?,
            arm: c("arm", &f.arm)?,
            grasp: c("grasp", &f.grasp)?,
            erroneous: c("erroneous", &f.erroneous)?,
            irrelevant: c("irrelevant", &f.irrelevant)?,
            clarify: c("clarify", &f.clarify)?,
            warning: c("warning", &f.warning)?,
            error: c("error", &f.error)?,
            box_color: c("box", &f.box_color)?,
            gripper: c("gripper", &f.gripper)?,
            card_bg: c("card_bg", &f.card_bg)?,
        })
    }

    /// Theme names in `dir`, sorted.
    pub fn list(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let p = e.path();
                (p.extension().is_some_and(|x| x == "toml"))
                    .then(|| p.file_stem()?.to_str().map(str::to_string))
                    .flatten()
            })
            .collect();
        names.sort();
        names
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_themes_load() {
        let dir = default_dir();
        let names = Theme::list(&dir);
        for want in ["dark", "light", "high-contrast"] {
            assert!(names.iter().any(|n| n == want), "{names:?}");
            let t = Theme::load(&dir, want).unwrap();
            assert_eq!(t.name, want);
        }
        let e = Theme::load(&dir, "nope").unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("dark"), "{e}");
    }
}
