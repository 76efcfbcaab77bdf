//! The model files this crate ships in `models/` (arms, grippers), compiled into the
//! binary and found by name; an operator's own file of that name takes precedence (see
//! [`builtin_model_file`]).

use std::path::PathBuf;

/// `models/arms/*.toml`, by name.
const ARMS: &[(&str, &str)] = &[
    ("cobotta", include_str!("../../models/arms/cobotta.toml")),
    ("ur5e", include_str!("../../models/arms/ur5e.toml")),
];

/// `models/grippers/*.toml`, by name.
const GRIPPERS: &[(&str, &str)] = &[
    (
        "cobotta",
        include_str!("../../models/grippers/cobotta.toml"),
    ),
    (
        "franka-hand",
        include_str!("../../models/grippers/franka-hand.toml"),
    ),
    (
        "parallel-jaw-80",
        include_str!("../../models/grippers/parallel-jaw-80.toml"),
    ),
    ("regnet", include_str!("../../models/grippers/regnet.toml")),
];

/// Where a named arm or gripper file was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelFile {
    /// The operator's file (`$QWENGRASP_ARMS/NAME.toml`, the XDG data folder's ...).
    Path(PathBuf),
    /// The built-in copy of `models/<folder>/NAME.toml`: its text.
    BuiltIn(&'static str),
}

/// The built-in text of `models/<folder>/<name>.toml` (`folder`: "arms" or "grippers").
pub fn builtin_text(folder: &str, name: &str) -> Option<&'static str> {
    let table = match folder {
        "arms" => ARMS,
        "grippers" => GRIPPERS,
        _ => return None,
    };
    table.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// The environment variable naming a folder of the operator's `folder` files.
fn env_var(folder: &str) -> &'static str {
    match folder {
        "arms" => "QWENGRASP_ARMS",
        _ => "QWENGRASP_GRIPPERS",
    }
}

/// A built-in arm or gripper by name (`folder`: "arms" or "grippers"); the name may only
/// hold letters, digits, '-' and '_' (it is not a path). The first of
/// `$QWENGRASP_ARMS/<name>.toml` (`$QWENGRASP_GRIPPERS`), `<data dir>/<folder>/<name>.toml`
/// that is a file, else the built-in copy: one's own arm can sit beside the built-in ones.
pub fn builtin_model_file(folder: &str, name: &str) -> anyhow::Result<ModelFile> {
    anyhow::ensure!(
        !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
        "{folder} name {name:?}: only letters, digits, '-' and '_'"
    );
    let file = format!("{name}.toml");
    let folders = [
        std::env::var_os(env_var(folder))
            .filter(|d| !d.is_empty())
            .map(PathBuf::from),
        crate::shipped::data_dir().map(|d| d.join(folder)),
    ];
    if let Some(p) = folders
        .iter()
        .flatten()
        .map(|d| d.join(&file))
        .find(|p| p.is_file())
    {
        return Ok(ModelFile::Path(p));
    }
    if let Some(text) = builtin_text(folder, name) {
        return Ok(ModelFile::BuiltIn(text));
    }
    let table = if folder == "arms" { ARMS } else { GRIPPERS };
    let searched: Vec<String> = folders
        .iter()
        .flatten()
        .map(|d| d.display().to_string())
        .collect();
    let kind = folder.trim_end_matches('s');
    anyhow::bail!(
        "no {kind} file {file:?}: not built in (built in: {}){}; or give a path to a .toml file",
        table.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
        match searched.is_empty() {
            true => String::new(),
            false => format!(", not in {}", searched.join(" or ")),
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every file of `models/arms/` and `models/grippers/` is built in.
    #[test]
    fn builtin_tables_are_the_model_folders() {
        for folder in ["arms", "grippers"] {
            let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("models")
                .join(folder);
            let mut names: Vec<String> = std::fs::read_dir(&dir)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .map(|p| p.file_stem().unwrap().to_str().unwrap().to_string())
                .collect();
            names.sort();
            for n in &names {
                let on_disk = std::fs::read_to_string(dir.join(format!("{n}.toml"))).unwrap();
                assert_eq!(
                    builtin_text(folder, n),
                    Some(on_disk.as_str()),
                    "{folder}/{n}"
                );
            }
            let table = if folder == "arms" { ARMS } else { GRIPPERS };
            assert_eq!(table.len(), names.len(), "{folder}: {names:?}");
        }
    }

    #[test]
    fn names_are_not_paths_and_unknown_names_list_the_built_in_ones() {
        assert!(builtin_model_file("arms", "../x").is_err());
        let e = builtin_model_file("arms", "nope").unwrap_err().to_string();
        assert!(e.contains("nope.toml") && e.contains("ur5e"), "{e}");
    }
}
