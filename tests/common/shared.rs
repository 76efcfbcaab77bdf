//! Inputs outside the repository: `../shared` (the recorded scenes, REGNet's
//! predictions, the GraspNet sample). The tests that read them are
//! `#[ignore = "needs ../shared ..."]`, so `cargo test --release` passes on the
//! repository alone and counts them as ignored; `cargo test --release -- --ignored`
//! (which `.ci/run` runs) runs them, and there an absent input fails the test.

use std::path::PathBuf;

/// `../shared/<rel>`; a panic naming it when it is absent.
pub fn shared(rel: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared")
        .join(rel);
    assert!(
        p.exists(),
        "{} is missing: this test needs ../shared (the shared read-only material next to the repository)",
        p.display()
    );
    p
}
