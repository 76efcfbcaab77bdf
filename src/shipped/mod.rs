//! Where the files this crate ships come from at run time: the prompts, themes, arm and
//! gripper descriptions and the fixture scenes are compiled into the binary, so an
//! installed `qwengrasp` needs no source tree. Each folder can be replaced by one of the
//! operator's, looked up in this order: a flag or config key, else an environment
//! variable, else the XDG data folder (`$XDG_DATA_HOME/qwengrasp/<folder>`, when it
//! exists), else the built-in copy. The arm and gripper descriptions are found file by
//! file ([`builtin_model_file`]).

mod models;

pub use models::{ModelFile, builtin_model_file, builtin_text};

use std::fmt;
use std::path::{Path, PathBuf};

/// `$XDG_DATA_HOME/qwengrasp`, else `~/.local/share/qwengrasp`; `None` without `HOME`.
pub fn data_dir() -> Option<PathBuf> {
    std::env::var_os("XDG_DATA_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
        .map(|d| d.join("qwengrasp"))
}

/// Where a folder of shipped files was taken from; shown in errors so an operator knows
/// which copy was read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// A flag or config key named the folder.
    Explicit(PathBuf),
    /// The environment variable (its name) named the folder.
    Env(&'static str, PathBuf),
    /// `<data dir>/<folder>`, which exists.
    DataDir(PathBuf),
    /// The copy compiled into the binary.
    BuiltIn,
}

impl Origin {
    /// The first of: `explicit`, `$env_var` (non-empty), `<data dir>/<folder>` when it is
    /// a folder, the built-in copy.
    pub fn find(explicit: Option<&Path>, env_var: &'static str, folder: &str) -> Origin {
        if let Some(p) = explicit {
            return Origin::Explicit(p.to_path_buf());
        }
        if let Some(d) = std::env::var_os(env_var).filter(|d| !d.is_empty()) {
            return Origin::Env(env_var, PathBuf::from(d));
        }
        match data_dir().map(|d| d.join(folder)).filter(|d| d.is_dir()) {
            Some(d) => Origin::DataDir(d),
            None => Origin::BuiltIn,
        }
    }

    /// The folder to read, `None` for the built-in copy.
    pub fn dir(&self) -> Option<&Path> {
        match self {
            Origin::Explicit(p) | Origin::Env(_, p) | Origin::DataDir(p) => Some(p),
            Origin::BuiltIn => None,
        }
    }
}

impl fmt::Display for Origin {
    /// Why this copy was read: "named by a flag or the config", "from $VAR", ...
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::Explicit(_) => write!(f, "named by a flag or the config"),
            Origin::Env(var, _) => write!(f, "from ${var}"),
            Origin::DataDir(_) => write!(f, "the XDG data folder"),
            Origin::BuiltIn => write!(f, "built into the binary"),
        }
    }
}

/// The fixture scenes (`fixtures/scenes/`, 0.25 MB): the terminal's default scene list.
/// `Scene` reads folders, so they are written out to the cache folder on first use.
const SCENE_FILES: &[(&str, &[u8])] = &[
    (
        "synth-clutter-five/color.png",
        include_bytes!("../../fixtures/scenes/synth-clutter-five/color.png"),
    ),
    (
        "synth-clutter-five/depth.png",
        include_bytes!("../../fixtures/scenes/synth-clutter-five/depth.png"),
    ),
    (
        "synth-clutter-five/mask.png",
        include_bytes!("../../fixtures/scenes/synth-clutter-five/mask.png"),
    ),
    (
        "synth-clutter-five/scene.json",
        include_bytes!("../../fixtures/scenes/synth-clutter-five/scene.json"),
    ),
    (
        "synth-table-three/color.png",
        include_bytes!("../../fixtures/scenes/synth-table-three/color.png"),
    ),
    (
        "synth-table-three/depth.png",
        include_bytes!("../../fixtures/scenes/synth-table-three/depth.png"),
    ),
    (
        "synth-table-three/mask.png",
        include_bytes!("../../fixtures/scenes/synth-table-three/mask.png"),
    ),
    (
        "synth-table-three/scene.json",
        include_bytes!("../../fixtures/scenes/synth-table-three/scene.json"),
    ),
    (
        "synth-wide-720/color.png",
        include_bytes!("../../fixtures/scenes/synth-wide-720/color.png"),
    ),
    (
        "synth-wide-720/depth.png",
        include_bytes!("../../fixtures/scenes/synth-wide-720/depth.png"),
    ),
    (
        "synth-wide-720/mask.png",
        include_bytes!("../../fixtures/scenes/synth-wide-720/mask.png"),
    ),
    (
        "synth-wide-720/scene.json",
        include_bytes!("../../fixtures/scenes/synth-wide-720/scene.json"),
    ),
];

/// `$XDG_CACHE_HOME/qwengrasp`, else `~/.cache/qwengrasp`, else the temp folder's.
fn cache_dir() -> PathBuf {
    std::env::var_os("XDG_CACHE_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir)
        .join("qwengrasp")
}

/// Writes the built-in scenes under `root` (a file is rewritten only when it differs,
/// so two terminals starting at once read whole files).
pub fn write_builtin_scenes(root: &Path) -> anyhow::Result<()> {
    for (name, bytes) in SCENE_FILES {
        let path = root.join(name);
        if std::fs::read(&path).is_ok_and(|b| b == *bytes) {
            continue;
        }
        let write = || -> std::io::Result<()> {
            std::fs::create_dir_all(path.parent().unwrap_or(root))?;
            let tmp = path.with_extension(format!("tmp{}", std::process::id()));
            std::fs::write(&tmp, bytes)?;
            std::fs::rename(&tmp, &path)
        };
        write().map_err(|e| {
            anyhow::anyhow!(
                "cannot write the built-in scene file {}: {e} (name a scene folder: \
                 `qwengrasp SCENES_DIR`, or set $QWENGRASP_SCENES)",
                path.display()
            )
        })?;
    }
    Ok(())
}

/// The terminal's scene list when none is named: `$QWENGRASP_SCENES`, else
/// `<data dir>/scenes` when it exists, else the built-in scenes written to
/// `<cache dir>/scenes-<version>`.
pub fn default_scenes_dir() -> anyhow::Result<(PathBuf, Origin)> {
    let origin = Origin::find(None, "QWENGRASP_SCENES", "scenes");
    if let Some(d) = origin.dir() {
        return Ok((d.to_path_buf(), origin));
    }
    let root = cache_dir().join(format!("scenes-{}", env!("CARGO_PKG_VERSION")));
    write_builtin_scenes(&root)?;
    Ok((root, Origin::BuiltIn))
}

/// The XDG state folder of this app (`$XDG_STATE_HOME/qwengrasp`, else
/// `~/.local/state/qwengrasp`): transcripts, exports, recordings.
pub fn state_dir() -> std::path::PathBuf {
    std::env::var_os("XDG_STATE_HOME")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".local/state"))
        })
        .unwrap_or_else(std::env::temp_dir)
        .join("qwengrasp")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every file of `fixtures/scenes/` is built in (a new fixture cannot be forgotten).
    #[test]
    fn builtin_scenes_are_the_fixture_folder() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes");
        let mut on_disk = Vec::new();
        for scene in std::fs::read_dir(&root).unwrap() {
            let scene = scene.unwrap().path();
            for f in std::fs::read_dir(&scene).unwrap() {
                let f = f.unwrap().path();
                let rel = f.strip_prefix(&root).unwrap().to_str().unwrap().to_string();
                on_disk.push((rel, std::fs::read(&f).unwrap()));
            }
        }
        on_disk.sort();
        let built_in: Vec<(String, Vec<u8>)> = SCENE_FILES
            .iter()
            .map(|(n, b)| (n.to_string(), b.to_vec()))
            .collect();
        assert_eq!(
            on_disk.iter().map(|(n, _)| n).collect::<Vec<_>>(),
            built_in.iter().map(|(n, _)| n).collect::<Vec<_>>()
        );
        assert!(on_disk == built_in, "a built-in scene file differs");
    }

    #[test]
    fn builtin_scenes_write_out_and_load() {
        let dir = tempfile::tempdir().unwrap();
        write_builtin_scenes(dir.path()).unwrap();
        // A second write finds every file current.
        write_builtin_scenes(dir.path()).unwrap();
        let list = crate::scene::scene_list(dir.path()).unwrap();
        assert_eq!(list.len(), 3);
        for s in &list {
            crate::scene::Scene::load(s).unwrap();
        }
    }
}
