//! A fake ROS 2 camera behind rosbridge for manual tests of `--camera`:
//! `cargo run --release --example fake_rosbridge_camera -- --port 9090 [--scene DIR]
//! [--color rgb8|bgr8|rgba8|bgra8] [--depth 16UC1|32FC1] [--detections]`.
//! Every connection gets the scene (default: fixtures/scenes/synth-table-three) on the
//! realsense2_camera topics, with /tf and /tf_static, and with `--detections` its
//! labelled objects as a vision_msgs/msg/Detection2DArray on /detections.

use std::path::PathBuf;

#[path = "../tests/common/rosbridge_server.rs"]
mod fake;

use fake::{CameraFeed, camera_server};

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut port = 9090u16;
    let mut scene =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    let mut feed = CameraFeed::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_default();
        match a.as_str() {
            "--port" => port = value().parse()?,
            "--scene" => scene = PathBuf::from(value()),
            "--color" => feed.color_encoding = value(),
            "--depth" => feed.depth_encoding = value(),
            "--detections" => feed.publish_detections = true,
            other => anyhow::bail!(
                "unknown argument {other:?} (--port N, --scene DIR, --color ENC, --depth ENC, --detections)"
            ),
        }
    }
    qwengrasp::scene::Scene::load(&scene)?;
    let port = camera_server(&scene, feed.clone(), port).await;
    println!(
        "fake rosbridge camera on ws://127.0.0.1:{port}/: {} ({} + {}){}",
        scene.display(),
        feed.color_encoding,
        feed.depth_encoding,
        if feed.publish_detections {
            ", detections on /detections"
        } else {
            ""
        }
    );
    // Serve until killed (Ctrl-C).
    std::future::pending::<()>().await;
    Ok(())
}
