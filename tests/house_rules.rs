//! The house's own rules, checked on the source tree so they stay true: no public
//! function returns `Result<_, String>` (failures are types), no source file is over
//! 600 lines, and the guide is short and carries no commit hashes.

use std::path::{Path, PathBuf};

use regex::Regex;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn sources() -> Vec<(String, String)> {
    let mut files = Vec::new();
    rust_files(&repo().join("src"), &mut files);
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let name = p.strip_prefix(repo()).unwrap().display().to_string();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect()
}

/// `pub fn f(..) -> Result<T, String>` (not `pub(crate)`, not a private one).
fn string_errors(text: &str) -> Vec<String> {
    let re =
        Regex::new(r"(?s)\bpub\s+(?:async\s+)?fn\s+(\w+)[^{;]*?->\s*Result<[^{;]*?,\s*String\s*>")
            .unwrap();
    re.captures_iter(text).map(|c| c[1].to_string()).collect()
}

#[test]
fn no_public_function_returns_a_string_error() {
    let found: Vec<String> = sources()
        .iter()
        .flat_map(|(name, text)| {
            string_errors(text)
                .into_iter()
                .map(move |f| format!("{name}: {f}"))
        })
        .collect();
    assert!(
        found.is_empty(),
        "Result<_, String> in:\n{}",
        found.join("\n")
    );
    // The check has teeth.
    assert_eq!(
        string_errors("pub fn parse(s: &str) -> Result<u32, String> {"),
        ["parse"]
    );
    assert!(string_errors("pub(crate) fn p() -> Result<u32, String> {").is_empty());
}

#[test]
fn no_source_file_is_over_600_lines() {
    let sources = sources();
    let long: Vec<String> = sources
        .iter()
        .filter(|(_, t)| t.lines().count() > 600)
        .map(|(n, t)| format!("{n}: {} lines", t.lines().count()))
        .collect();
    assert!(long.is_empty(), "{}", long.join("\n"));
    assert!(sources.len() > 100, "{} files read", sources.len());
}

#[test]
fn the_guide_is_short_and_names_no_commits() {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    assert!(
        readme.lines().count() <= 250,
        "README.md: {} lines",
        readme.lines().count()
    );
    let hash = Regex::new(r"`([0-9a-f]{7,12})`").unwrap();
    let mut files = vec![repo().join("README.md"), repo().join("CHANGELOG.md")];
    for e in std::fs::read_dir(repo().join("docs")).unwrap() {
        files.push(e.unwrap().path());
    }
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let hashes: Vec<&str> = hash
            .captures_iter(&text)
            .map(|c| c.get(1).unwrap().as_str())
            .filter(|h| h.chars().any(|c| c.is_ascii_alphabetic()))
            .filter(|h| h.chars().any(|c| c.is_ascii_digit()))
            .collect();
        assert!(hashes.is_empty(), "{}: {hashes:?}", f.display());
    }
    assert!(hash.captures_iter("built on `fcc8874`").next().is_some());
}
