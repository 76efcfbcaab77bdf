//! A fake DENSO b-CAP controller for manual tests of the `bcap` arm backend:
//! `cargo run --release --example fake_bcap -- --port 5007 [--move-ms 1500] [--arm-model ur5e]`
//! (the arm starts at that arm file's home pose; default cobotta).
//! Logs every received command with its decoded arguments, one line each.

use std::sync::Arc;
use std::time::Duration;

#[path = "../tests/common/fake_bcap.rs"]
mod fake;

use fake::{FakeConfig, FakeController};

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut port = 5007u16;
    let mut move_ms = 1500u64;
    let mut model = "cobotta".to_string();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--port" => port = args.next().unwrap_or_default().parse()?,
            "--move-ms" => move_ms = args.next().unwrap_or_default().parse()?,
            "--arm-model" => model = args.next().unwrap_or_default(),
            other => anyhow::bail!(
                "unknown argument {other:?} (--port N, --move-ms N, --arm-model cobotta|ur5e)"
            ),
        }
    }
    let cfg = FakeConfig {
        move_duration: Duration::from_millis(move_ms),
        on_packet: Some(Arc::new(|p| {
            println!("#{:<5} {}", p.serial, p.describe_request());
        })),
        joints_deg: fake::home_deg(&model),
        ..FakeConfig::default()
    };
    let fake = FakeController::bind(&format!("127.0.0.1:{port}"), cfg).await?;
    println!(
        "fake b-CAP controller on {} (moves take {move_ms} ms)",
        fake.addr()
    );
    // Serve until killed (Ctrl-C).
    std::future::pending::<()>().await;
    drop(fake);
    Ok(())
}
