//! The check after a lift ("did it work?"): a new camera frame compared with the one the
//! grasp was planned on, said in the chat and logged to the viewer.

use std::sync::Arc;

use super::{Event, Runtime};
use crate::scene::{PixelBox, Scene};
use crate::session::lift_check::check_lift;

/// What the check after a lift compares: the planned frame, the target's box, its name,
/// whether the frame is the camera's (a recorded scene cannot be compared with the cell).
pub(super) struct LiftTarget {
    pub(super) turn: u64,
    pub(super) before: Arc<Scene>,
    pub(super) bbox: PixelBox,
    pub(super) target: String,
    pub(super) live: bool,
}

impl Runtime {
    /// After a motion that ended well: with the camera, a new frame (written under the
    /// captures folder) compared with the planned one ([`check_lift`]), both logged to
    /// the viewer; without one, or for a recorded scene, a line that it was not checked.
    pub(super) fn check_lift(&mut self, t: LiftTarget) {
        let tx = self.tx.clone();
        let (camera, true) = (self.camera.clone(), t.live) else {
            let _ = tx.send(Event::LiftChecked(format!(
                "Not checked whether the {} left the table: the grasp was planned on a recorded scene, not a camera frame.",
                t.target
            )));
            return;
        };
        let Some(camera) = camera else {
            let _ = tx.send(Event::LiftChecked(format!(
                "Not checked whether the {} left the table: no camera.",
                t.target
            )));
            return;
        };
        let viz = self.viz.clone();
        tokio::spawn(async move {
            let text = match camera.capture().await {
                Err(e) => format!("Not checked whether the {} left the table: {e}", t.target),
                Ok(f) => tokio::task::spawn_blocking(move || {
                    let out = crate::camera::captures_dir().and_then(|d| {
                        let after = d.join(format!(
                            "{}-after-lift",
                            crate::camera::write::capture_name(chrono::Local::now())
                        ));
                        crate::camera::write_frame(&f, &after)
                    });
                    let after = match out {
                        Ok(s) => Arc::new(s),
                        Err(e) => {
                            return format!(
                                "Not checked whether the {} left the table: {e}",
                                t.target
                            );
                        }
                    };
                    let (text, lifted) = match check_lift(&t.before, &after, &t.bbox) {
                        Ok(c) => (c.say(&t.target), Some(c.lifted)),
                        Err(e) => (
                            format!("Whether the {} left the table was {e}", t.target),
                            None,
                        ),
                    };
                    viz.lift_check(
                        t.turn,
                        crate::viz::LiftCheckLog {
                            before: t.before.clone(),
                            after,
                            bbox: t.bbox,
                            verdict: text.clone(),
                            lifted,
                        },
                    );
                    text
                })
                .await
                .unwrap_or_else(|e| format!("lift check task: {e}")),
            };
            let _ = tx.send(Event::LiftChecked(text));
        });
    }
}
