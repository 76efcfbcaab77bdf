//! Runs a prepared `qwengrasp plan ... --json` and reads its one JSON object.

use std::process::Command;

/// The plan JSON of `cmd`, which must succeed (its stderr is the failure message).
pub fn plan_json(mut cmd: Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
