//! A setting that cannot be used as given: one error for every `[section] key` the
//! backends and the camera read (kept apart from `config`, which reads the sections
//! and so depends on the backends).

/// A setting that cannot be used as given (the key named, as in the config file).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingError {
    #[error("{key} must not be empty")]
    Empty { key: String },
    #[error("{key} must be positive, got {value}")]
    NotPositive { key: String, value: f64 },
    /// A frame name that the arm file does not tie to the arm's base frame (`base`).
    #[error(
        "{key} '{frame}' cannot be tied to the arm's base frame ({base}): name one of {known} or {instead}"
    )]
    UntiedFrame {
        key: String,
        frame: String,
        base: String,
        known: String,
        instead: &'static str,
    },
    #[error("{key}: {why}")]
    NotRigid {
        key: String,
        why: crate::scene::RigidError,
    },
    #[error("{key}: {why}")]
    Invalid { key: String, why: String },
}
