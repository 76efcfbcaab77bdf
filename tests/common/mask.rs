//! Which labelled object a scene's instance mask shows at a pixel, for the tests that
//! check whose surface a planner's points lie on.

use qwengrasp::scene::CameraIntrinsics;

/// The object the mask shows at pixel `(u, v)`, looked for in the 5 pixels at and
/// above it (the gqcnn masks sit 1-4 px above the image): `own_id` if it is among
/// them, else the nearest other object, else 0. Pixels outside the image are skipped.
pub fn object_at(mask: &[u16], cam: &CameraIntrinsics, u: u32, v: u32, own_id: u16) -> u16 {
    if u >= cam.width {
        return 0;
    }
    let window: Vec<u16> = (v.saturating_sub(4)..=v)
        .filter(|&v| v < cam.height)
        .map(|v| mask[(v * cam.width + u) as usize])
        .collect();
    if window.contains(&own_id) {
        own_id
    } else {
        window
            .iter()
            .rev()
            .copied()
            .find(|&id| id != 0)
            .unwrap_or(0)
    }
}
