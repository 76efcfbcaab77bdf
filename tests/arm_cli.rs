//! `qwengrasp arm check`: connects, reports the controller, and moves nothing.

use std::process::Command;

use qwengrasp::arm::bcap::fake::{FakeConfig, FakeController};
use qwengrasp::arm::bcap::func;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_check_reports_the_controller_and_moves_nothing() {
    let fake = FakeController::start(FakeConfig::default()).await.unwrap();
    let url = format!("bcap://{}", fake.addr());
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
            .args(["arm", "check", "--arm", &url])
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("COBOTTA") && stdout.contains("nothing was moved"),
        "{stdout}"
    );
    let ids = fake.function_ids();
    assert_eq!(
        &ids[..3],
        &[
            func::SERVICE_START,
            func::CONTROLLER_CONNECT,
            func::CONTROLLER_GET_ROBOT
        ]
    );
    for moving in [func::ROBOT_EXECUTE, func::ROBOT_MOVE] {
        assert!(!ids.contains(&moving), "{:?}", fake.commands());
    }
}

#[test]
fn arm_check_on_nothing_listening_is_one_line() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args(["arm", "check", "--arm", &format!("bcap://127.0.0.1:{port}")])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("cannot connect"), "{err}");
}
