//! Links the `qwengrasp` binary at a fixed address (not as a position-independent
//! executable). A `plan` is one short process: as a PIE, the 55 MB binary's ~48,000
//! relative relocations were applied at every start, writing to ~190 pages of
//! read-only-after-relocation data (one copy-on-write fault each), 0.6 ms of the
//! 2 ms it took to start (`qwengrasp --version`: 2.0 -> 1.4 ms). The libraries it loads
//! are still placed at random addresses.

fn main() {
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        println!("cargo:rustc-link-arg-bins=-no-pie");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
