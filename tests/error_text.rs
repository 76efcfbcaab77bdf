//! What a new user reads when a path is wrong: one line on stderr, each cause said once,
//! with what to do, from the binary as a user runs it.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_qwengrasp"))
}

/// (exit ok, stderr) of the binary with no config of the user's.
fn run(args: &[&str]) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin())
        .args(args)
        .env("XDG_CONFIG_HOME", dir.path().join("no-config"))
        .env("XDG_STATE_HOME", dir.path())
        .env_remove("QWENGRASP_CONFIG")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// One line, and no part of it (split at ": ") said twice.
fn assert_one_line_each_cause_once(err: &str) {
    let line = err.trim();
    assert_eq!(line.lines().count(), 1, "{err}");
    let parts: Vec<&str> = line.split(": ").collect();
    for (i, p) in parts.iter().enumerate() {
        assert!(!parts[i + 1..].contains(p), "'{p}' said twice: {line}");
    }
    assert!(!line.contains("os error"), "{line}");
}

#[test]
fn a_missing_scene_folder_is_one_line_saying_what_to_give() {
    // The terminal on a folder that is not there.
    let (ok, err) = run(&["/nonexistent"]);
    assert!(!ok);
    assert_one_line_each_cause_once(&err);
    assert!(
        err.starts_with("qwengrasp: /nonexistent: no such folder: name a scene folder")
            && err.contains("scene.json")
            && err.contains("built-in scenes"),
        "{err}"
    );
    // `ask` and `plan` on one.
    for args in [
        vec!["ask", "/nonexistent", "give me the red box", "--offline"],
        vec!["plan", "/nonexistent", "--box", "1,1,5,5"],
    ] {
        let (ok, err) = run(&args);
        assert!(!ok);
        assert_one_line_each_cause_once(&err);
        assert!(
            err.contains("no such folder") && err.contains("scene.json"),
            "{err}"
        );
    }
    // A file where a folder belongs.
    let scene_json = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/scenes/synth-table-three/scene.json"
    );
    let (ok, err) = run(&[scene_json]);
    assert!(!ok);
    assert_one_line_each_cause_once(&err);
    assert!(err.contains("is a file, not a folder"), "{err}");
}

#[test]
fn a_missing_config_file_is_one_line_saying_where_it_came_from() {
    let (ok, err) = run(&["--config", "/nonexistent/config.toml"]);
    assert!(!ok);
    assert_one_line_each_cause_once(&err);
    assert!(
        err.contains("/nonexistent/config.toml: no such file")
            && err.contains("--config")
            && err.contains("$QWENGRASP_CONFIG"),
        "{err}"
    );
}
