//! The 3D view's eye, set in the recording's blueprint so that the view opens on the
//! target and its grasp rather than on the camera frustum. rerun 0.36's Rust SDK sends
//! a layout ([`rerun::blueprint::Blueprint`]) but keeps a 3D view's properties (its
//! `EyeControls3D`) and its id private, so the layout is sent by hand: built into
//! memory, its 3D view found by class, sent to the recording as the active and default
//! blueprint, and each plan's eye logged afterwards into that same blueprint store.

use rerun::external::re_log_types::{BlueprintActivationCommand, LogMsg, StoreId};
use rerun::external::re_sdk_types::blueprint::archetypes::{EyeControls3D, ViewBlueprint};
use rerun::log::Chunk;

/// The application id of the recording and its blueprint.
pub(super) const APP: &str = "qwengrasp";

/// Where a 3D view's eye is set: the blueprint store and the view's path in it.
pub(super) struct Eye {
    blueprint_id: StoreId,
    /// `view/<id>` of the 3D view.
    view_path: String,
    /// The next step of the blueprint's timeline (each eye after the one before).
    step: i64,
}

/// Sends `layout` to `rec` (active and default). Returns the handle for its 3D view's
/// eye; `None` (the layout sent or not) when the SDK's messages are not as expected.
pub(super) fn send_layout(
    rec: &rerun::RecordingStream,
    layout: &rerun::blueprint::Blueprint,
) -> Option<Eye> {
    let (mem, storage) = rerun::RecordingStreamBuilder::new(APP).memory().ok()?;
    let activation = rerun::blueprint::BlueprintActivation {
        make_active: true,
        make_default: true,
    };
    layout.send(&mem, activation).ok()?;
    mem.flush_blocking().ok()?;
    let mut msgs = Vec::new();
    let mut command = None;
    let mut view_path = None;
    for m in storage.take() {
        match &m {
            LogMsg::BlueprintActivationCommand(c) => command = Some(c.clone()),
            LogMsg::SetStoreInfo(i) if i.info.store_id.kind() == rerun::StoreKind::Blueprint => {
                msgs.push(m)
            }
            LogMsg::ArrowMsg(id, a) if id.kind() == rerun::StoreKind::Blueprint => {
                if view_path.is_none()
                    && let Ok(c) = Chunk::from_arrow_msg(a)
                    && is_3d_view(&c)
                {
                    view_path = Some(c.entity_path().to_string());
                }
                msgs.push(m);
            }
            _ => {}
        }
    }
    let command = command?;
    let blueprint_id = command.blueprint_id.clone();
    rec.send_blueprint(msgs, command);
    Some(Eye {
        blueprint_id,
        view_path: view_path?.trim_start_matches('/').to_string(),
        step: 1,
    })
}

/// Whether the chunk is a view's blueprint of class "3D".
fn is_3d_view(c: &Chunk) -> bool {
    let class = ViewBlueprint::descriptor_class_identifier().component;
    c.iter_component::<rerun::blueprint::components::ViewClass>(class)
        .any(|row| row.iter().any(|v| v.0.as_str() == "3D"))
}

impl Eye {
    /// The 3D view's eye from now on: at `position`, looking at `look_target`, `up` up
    /// (world coordinates, metres).
    pub(super) fn look_at(
        &mut self,
        rec: &rerun::RecordingStream,
        position: [f32; 3],
        look_target: [f32; 3],
        up: [f32; 3],
    ) {
        let Ok((bp, storage)) = rerun::RecordingStreamBuilder::new(APP)
            .recording_id(self.blueprint_id.recording_id().clone())
            .blueprint()
            .memory()
        else {
            return;
        };
        bp.set_time_sequence("blueprint", self.step);
        self.step += 1;
        let eye = EyeControls3D::new()
            .with_position(position)
            .with_look_target(look_target)
            .with_eye_up(up);
        if bp
            .log(format!("{}/EyeControls3D", self.view_path), &eye)
            .is_err()
            || bp.flush_blocking().is_err()
        {
            return;
        }
        let msgs: Vec<LogMsg> = storage
            .take()
            .into_iter()
            .filter(|m| matches!(m, LogMsg::ArrowMsg(..)))
            .collect();
        rec.send_blueprint(
            msgs,
            BlueprintActivationCommand {
                blueprint_id: self.blueprint_id.clone(),
                make_active: false,
                make_default: true,
            },
        );
    }
}
