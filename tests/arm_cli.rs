//! `qwengrasp arm check`: connects, reports the controller, and moves nothing.

use std::process::Command;

use fake_bcap::{FakeConfig, FakeController};
use qwengrasp::arm::bcap::func;

/// The command's stdout, after checking it exited 0 (else its stderr is the failure).
fn succeeded(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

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
    let stdout = succeeded(&out);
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

/// Issue 11, point 7: a workspace with negative numbers (the normal case for a box
/// centred on the base) is accepted by every option that takes coordinates; a bad one
/// is a one-line error naming the box.
#[test]
fn negative_coordinates_are_accepted() {
    let home = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
            .args(args)
            .env_remove("QWENGRASP_CONFIG")
            .env("XDG_CONFIG_HOME", home.path())
            .output()
            .unwrap()
    };
    let out = run(&[
        "arm",
        "check",
        "--arm",
        "sim",
        "--workspace",
        "-0.4,0.4,-0.4,0.4,-0.05,0.5",
    ]);
    let stdout = succeeded(&out);
    assert!(
        stdout.contains("workspace box -0.4,0.4,-0.4,0.4,-0.05,0.5 m"),
        "{stdout}"
    );
    // The stderr of a command that must fail.
    let failed = |args: &[&str]| {
        let out = run(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = failed(&[
        "arm",
        "check",
        "--arm",
        "sim",
        "--workspace",
        "0.4,-0.4,0,1,0,1",
    ]);
    assert!(err.contains("x0 (0.4) must be below x1 (-0.4)"), "{err}");
    // The terminal's flag: parsed (the error is about the missing scenes, not the flag).
    let err = failed(&[
        "--workspace",
        "-0.4,0.4,-0.4,0.4,-0.05,0.5",
        "/nonexistent/scenes",
    ]);
    assert!(err.contains("/nonexistent/scenes"), "{err}");
    assert!(!err.contains("unexpected argument"), "{err}");
    // A pixel box with a negative number is the box's own error, not a parser's.
    let scene = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/scenes/synth-table-three"
    );
    let err = failed(&["plan", scene, "--box", "-5,10,100,200"]);
    assert!(!err.contains("unexpected argument"), "{err}");
    assert!(err.contains("--box"), "{err}");
}

#[path = "common/fake_bcap.rs"]
mod fake_bcap;
