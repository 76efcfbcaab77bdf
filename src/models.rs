//! The model files this crate ships in `models/` (arms, grippers), found by name.

/// `models/<folder>/<name>.toml` of this crate, for a built-in arm or gripper; the name
/// may only hold letters, digits, '-' and '_' (it is not a path).
pub fn builtin_model_file(folder: &str, name: &str) -> anyhow::Result<std::path::PathBuf> {
    anyhow::ensure!(
        !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
        "{folder} name {name:?}: only letters, digits, '-' and '_'"
    );
    Ok(std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(folder)
        .join(format!("{name}.toml")))
}
