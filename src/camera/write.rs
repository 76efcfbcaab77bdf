//! A captured frame as a scene folder (`../shared/spec/scene-format.md`), written
//! atomically: into a hidden temporary folder beside the target, read back with the
//! scene reader (every rule of the spec, and the pixels compared), then renamed into
//! place. A failure at any step removes the temporary folder, so no half-written scene
//! is ever left where a scene list would find it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::Frame;
use crate::scene::{SCENE_FORMAT, Scene, SceneMeta, write_scene};

/// `$XDG_DATA_HOME/qwengrasp/captures` (`~/.local/share/...`), where the terminal's
/// captures go.
pub fn captures_dir() -> Result<PathBuf, WriteError> {
    crate::shipped::data_dir()
        .map(|d| d.join("captures"))
        .ok_or(WriteError::NoCapturesDir)
}

/// Why a capture was not written (nothing is left behind: the folder is staged and
/// renamed into place only when it reads back as the frame).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WriteError {
    #[error("no folder for captures: set $XDG_DATA_HOME or $HOME")]
    NoCapturesDir,
    #[error("{0}: already exists; name a new folder")]
    Exists(String),
    #[error("{0}: not a folder name")]
    NotAFolderName(String),
    #[error("{folder}: cannot create: {why}")]
    CannotCreate { folder: String, why: String },
    /// Writing, reading back or renaming the staged folder failed.
    #[error("{folder}: capture not written: {why}")]
    NotWritten { folder: String, why: String },
    /// Written, but the scene reader refuses it.
    #[error("{0}")]
    Unreadable(String),
}

/// A capture's folder name from the wall-clock time: `capture-YYYYMMDD-HHMMSS-mmm`.
pub fn capture_name(at: chrono::DateTime<chrono::Local>) -> String {
    at.format("capture-%Y%m%d-%H%M%S-%3f").to_string()
}

/// Writes `frame` as the scene folder `out` (which must not exist) and returns the scene
/// read back from it; errors are one line naming the folder.
pub fn write_frame(frame: &Frame, out: &Path) -> Result<Scene, WriteError> {
    static SERIAL: AtomicU64 = AtomicU64::new(0);
    let shown = out.display().to_string();
    if out.exists() {
        return Err(WriteError::Exists(shown));
    }
    let name = out
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|n| !n.is_empty())
        .ok_or_else(|| WriteError::NotAFolderName(shown.clone()))?
        .to_string();
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| WriteError::CannotCreate {
        folder: parent.display().to_string(),
        why: e.to_string(),
    })?;
    let tmp = parent.join(format!(
        ".{name}.partial-{}-{}",
        std::process::id(),
        SERIAL.fetch_add(1, Ordering::Relaxed)
    ));
    let meta = SceneMeta {
        format: SCENE_FORMAT.into(),
        name,
        camera: frame.intrinsics,
        depth_scale: frame.depth_scale_m(),
        camera_to_base: frame.t_base_cam.map(|t| {
            let m = t.to_homogeneous();
            std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
        }),
        base_frame: frame.t_base_cam.map(|_| frame.base_frame.clone()),
        base_frame_via: frame.base_chain.clone(),
        objects: frame.objects.clone(),
        source: Some(frame.source.clone()),
    };
    let staged = (|| {
        write_scene(&tmp, &meta, &frame.color, &frame.depth_mm, None)
            .map_err(|e| format!("{e:#}"))?;
        check_read_back(&tmp, frame)?;
        std::fs::rename(&tmp, out).map_err(|e| format!("cannot rename into place: {e}"))
    })();
    if let Err(e) = staged {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(WriteError::NotWritten {
            folder: shown,
            why: e,
        });
    }
    Scene::load(out).map_err(|e| WriteError::Unreadable(e.to_string()))
}

/// The folder as the scene reader sees it holds exactly the frame's pixels.
fn check_read_back(dir: &Path, frame: &Frame) -> Result<(), String> {
    let s = Scene::load(dir).map_err(|e| format!("read back: {e}"))?;
    if s.depth.raw != frame.depth_mm {
        return Err("read back: the depth image differs from the capture".into());
    }
    let color = s.load_color().map_err(|e| format!("read back: {e}"))?;
    if color != frame.color {
        return Err("read back: the colour image differs from the capture".into());
    }
    Ok(())
}
