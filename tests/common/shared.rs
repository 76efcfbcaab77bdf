//! Inputs outside the repository: `../shared` (the recorded scenes, REGNet's
//! predictions, the GraspNet sample). Tests that read them skip with a note when they are
//! absent, so `cargo test` passes on the repository alone; with
//! `QWENGRASP_REQUIRE_SHARED=1` (set by `.ci/run`) an absent input fails the test.

use std::path::PathBuf;

/// `../shared/<rel>` if it exists; otherwise `None` with a note, or a panic naming it
/// when `QWENGRASP_REQUIRE_SHARED` is set.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared")
        .join(rel);
    if p.exists() {
        return Some(p);
    }
    let required =
        std::env::var_os("QWENGRASP_REQUIRE_SHARED").is_some_and(|v| !v.is_empty() && v != "0");
    assert!(
        !required,
        "{} is missing and QWENGRASP_REQUIRE_SHARED is set: this test needs ../shared (the shared read-only material next to the repository)",
        p.display()
    );
    eprintln!(
        "skipped: {} is missing (set QWENGRASP_REQUIRE_SHARED=1 to make that a failure)",
        p.display()
    );
    None
}
