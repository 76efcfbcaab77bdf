//! Colour themes: `themes/*.toml` of the repository, compiled into the binary, or a
//! folder of the operator's (see [`Themes::find`]).

use std::path::Path;
use std::str::FromStr;

use ratatui::style::Color;
use serde::Deserialize;

use crate::shipped::Origin;

/// The shipped themes, by name.
const BUILT_IN: &[(&str, &str)] = &[
    ("dark", include_str!("../../themes/dark.toml")),
    (
        "high-contrast",
        include_str!("../../themes/high-contrast.toml"),
    ),
    ("light", include_str!("../../themes/light.toml")),
];

/// Where the themes are read from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Themes {
    pub origin: Origin,
}

impl Themes {
    /// `explicit` (config `[tui] themes_dir`, `--themes-dir`), else `$QWENGRASP_THEMES`,
    /// else `$XDG_DATA_HOME/qwengrasp/themes` when it exists, else the built-in themes.
    pub fn find(explicit: Option<&Path>) -> Themes {
        Themes {
            origin: Origin::find(explicit, "QWENGRASP_THEMES", "themes"),
        }
    }

    /// The themes compiled into the binary.
    pub fn built_in() -> Themes {
        Themes {
            origin: Origin::BuiltIn,
        }
    }

    /// The theme called `name`; errors name the file, its origin and the bad field.
    pub fn load(&self, name: &str) -> anyhow::Result<Theme> {
        match self.origin.dir() {
            Some(dir) => {
                Theme::load(dir, name).map_err(|e| anyhow::anyhow!("{e} ({})", self.origin))
            }
            None => {
                let Some((_, text)) = BUILT_IN.iter().find(|(n, _)| *n == name) else {
                    anyhow::bail!(
                        "theme '{name}': no such built-in theme (themes: {})",
                        self.names().join(", ")
                    );
                };
                Theme::parse(text, &format!("built-in themes/{name}.toml"))
            }
        }
    }

    /// The theme names, sorted.
    pub fn names(&self) -> Vec<String> {
        match self.origin.dir() {
            Some(dir) => Theme::list(dir),
            None => BUILT_IN.iter().map(|(n, _)| n.to_string()).collect(),
        }
    }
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
    /// The numbers of the objects found in a frame without labels, drawn on the image
    /// (the number's background; the digits are black).
    pub mark: Color,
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
    /// Added after the first themes: a theme without it draws the marks in its box
    /// colour.
    #[serde(default)]
    mark: Option<String>,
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
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a theme file's text; `file` (its path or name) goes into the errors.
    fn parse(text: &str, file: &str) -> anyhow::Result<Theme> {
        let f: ThemeFile = toml::from_str(text)
            .map_err(|e| anyhow::anyhow!("theme {file}: {}", one_line(&e.to_string())))?;
        let c = |field: &str, v: &str| {
            Color::from_str(v)
                .map_err(|_| anyhow::anyhow!("theme {file}: {field} = {v:?} is not a colour"))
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
            mark: c("mark", f.mark.as_deref().unwrap_or(&f.box_color))?,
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
        let themes = Themes::built_in();
        let names = themes.names();
        assert_eq!(names, ["dark", "high-contrast", "light"]);
        for want in &names {
            let t = themes.load(want).unwrap();
            assert_eq!(&t.name, want);
        }
        let e = themes.load("nope").unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("dark"), "{e}");
    }

    /// A theme written before the `mark` key still loads: its marks take the box
    /// colour; with the key, its own.
    #[test]
    fn a_theme_without_mark_draws_marks_in_its_box_colour() {
        let text = include_str!("../../themes/dark.toml");
        let old: String = text
            .lines()
            .filter(|l| !l.starts_with("mark ="))
            .map(|l| format!("{l}\n"))
            .collect();
        let t = Theme::parse(&old, "old.toml").unwrap();
        assert_eq!(t.mark, t.box_color);
        let t = Theme::parse(
            &old.replace("card_bg", "mark = \"#ff0000\"\ncard_bg"),
            "new.toml",
        )
        .unwrap();
        assert_eq!(t.mark, Color::Rgb(255, 0, 0));
    }

    /// The built-in themes are the repository's `themes/`, and its files read alike.
    #[test]
    fn built_in_themes_are_the_repository_folder() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("themes");
        let from_dir = Themes::find(Some(&dir));
        assert_eq!(from_dir.names(), Themes::built_in().names());
        for n in from_dir.names() {
            assert_eq!(
                from_dir.load(&n).unwrap(),
                Themes::built_in().load(&n).unwrap()
            );
        }
        let e = from_dir.load("nope").unwrap_err().to_string();
        assert!(
            e.contains("nope.toml") && e.contains("named by a flag"),
            "{e}"
        );
    }
}
