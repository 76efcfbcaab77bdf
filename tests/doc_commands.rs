//! Every command the README and `docs/` show runs as written.
//!
//! Commands are the lines of code blocks (fenced, or indented four spaces) and the inline
//! `qwengrasp ...` spans without placeholders. Each is checked by what it is:
//!
//! - `qwengrasp ARGS` and `cargo run --release -- ARGS`: the real command line's
//!   definitions accept ARGS; `plan`, `ask` and `import` on the repository's files are
//!   run by the built binary and must succeed (paths under /tmp go to a fresh folder);
//! - `cargo run --example NAME`, `cargo test --test NAME`, `cargo bench --bench NAME`:
//!   the target exists;
//! - `tools/...` and `../shared/...` scripts: the file exists and is executable.
//!
//! A line that starts with any other program fails the check, so a new kind of command
//! in the guide gets a rule here. Commands that read `../shared` run in the ignored
//! test (`cargo test --release -- --ignored`, as in CI).

#[path = "common/shared.rs"]
mod shared;

use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Parser;
use qwengrasp::cli::Cli;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// One command as the guide shows it.
#[derive(Debug, Clone)]
struct DocCommand {
    /// `README.md:12`.
    place: String,
    text: String,
    /// From a code block (every line there that names a program is a command), not an
    /// inline span.
    block: bool,
}

fn guide_files() -> Vec<PathBuf> {
    let mut files = vec![repo().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(repo().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

/// The programs a guide's command may start with.
const PROGRAMS: &[&str] = &["qwengrasp", "cargo", "python3"];

fn names_a_program(line: &str) -> bool {
    let first = words_after_env(line).into_iter().next().unwrap_or_default();
    PROGRAMS.contains(&first.as_str())
        || first.starts_with("tools/")
        || first.starts_with("../shared/")
        || first.starts_with("~/")
}

/// The words of a command, leading `NAME=value` assignments dropped.
fn words_after_env(line: &str) -> Vec<String> {
    let words = shlex::split(line).unwrap_or_default();
    let skip = words
        .iter()
        .take_while(|w| {
            w.split_once('=').is_some_and(|(k, _)| {
                !k.is_empty() && k.chars().all(|c| c.is_ascii_uppercase() || c == '_')
            })
        })
        .count();
    words[skip..].to_vec()
}

/// `text` without a trailing `# comment`, split at `&&`.
fn pieces(text: &str) -> Vec<String> {
    let text = match text.find("   #") {
        Some(i) => &text[..i],
        None => text,
    };
    text.split("&&")
        .map(|p| p.trim().to_string())
        .filter(|p| !p.is_empty())
        .collect()
}

fn collect() -> Vec<DocCommand> {
    let mut out = Vec::new();
    for file in guide_files() {
        let name = file.strip_prefix(repo()).unwrap().display().to_string();
        let text = std::fs::read_to_string(&file).unwrap();
        let mut fence: Option<String> = None;
        let mut prev_blank = true;
        let mut in_indented = false;
        for (i, line) in text.lines().enumerate() {
            let place = format!("{name}:{}", i + 1);
            if let Some(lang) = line.trim_start().strip_prefix("```") {
                fence = match fence {
                    Some(_) => None,
                    None => Some(lang.trim().to_string()),
                };
                continue;
            }
            let code = match &fence {
                Some(lang) if ["", "sh", "bash", "console", "shell"].contains(&lang.as_str()) => {
                    Some(line.trim().trim_start_matches("$ ").to_string())
                }
                Some(_) => None,
                None => {
                    in_indented = line.starts_with("    ") && (prev_blank || in_indented);
                    in_indented.then(|| line.trim().to_string())
                }
            };
            prev_blank = line.trim().is_empty();
            if let Some(code) = code {
                for p in pieces(&code) {
                    if names_a_program(&p) {
                        out.push(DocCommand {
                            place: place.clone(),
                            text: p,
                            block: true,
                        });
                    }
                }
                continue;
            }
            if fence.is_some() {
                continue;
            }
            // Inline spans: `qwengrasp ...` without placeholders (SCENE, URL, [...], a|b).
            for span in line.split('`').skip(1).step_by(2) {
                let placeholder = span.contains(['[', '|', '{', '\\', '<'])
                    || span.contains("...")
                    || shlex::split(span).unwrap_or_default().iter().any(|w| {
                        let caps = w.chars().filter(|c| c.is_ascii_uppercase()).count();
                        caps >= 2 && !w.starts_with("Qwen/") && !w.contains("=")
                    });
                if (span.starts_with("qwengrasp ") || span.starts_with("cargo run --release -- "))
                    && !placeholder
                {
                    out.push(DocCommand {
                        place: place.clone(),
                        text: span.to_string(),
                        block: false,
                    });
                }
            }
        }
    }
    out
}

/// The arguments after the program name, when the command is the binary.
fn binary_args(words: &[String]) -> Option<Vec<String>> {
    match words.first().map(String::as_str) {
        Some("qwengrasp") => Some(words[1..].to_vec()),
        Some("cargo") if words.get(1).map(String::as_str) == Some("run") => {
            if words.iter().any(|w| w == "--example") {
                return None;
            }
            match words.iter().position(|w| w == "--") {
                Some(i) => Some(words[i + 1..].to_vec()),
                None => Some(Vec::new()),
            }
        }
        _ => None,
    }
}

fn target_exists(kind: &str, name: &str) -> bool {
    let dir = match kind {
        "--example" => "examples",
        "--test" => "tests",
        "--bench" => "benches",
        _ => return false,
    };
    repo().join(dir).join(format!("{name}.rs")).is_file()
        || repo().join(dir).join(name).join("main.rs").is_file()
}

fn executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

fn reads_shared(c: &DocCommand) -> bool {
    c.text.contains("../shared")
}

/// Checks one command; `Err` says what is wrong. `run` runs `plan`, `ask` and `import`.
fn check(c: &DocCommand, tmp: &Path) -> Result<(), String> {
    let words = words_after_env(&c.text);
    let Some(first) = words.first() else {
        return Err("no words".into());
    };
    if let Some(args) = binary_args(&words) {
        let argv = std::iter::once("qwengrasp".to_string()).chain(args.iter().cloned());
        if let Err(e) = Cli::try_parse_from(argv) {
            use clap::error::ErrorKind;
            // `--help` is a command too; prose may name a command without its
            // arguments ("made by `qwengrasp synth`"), but a block shows it whole.
            let fine = matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion)
                || (!c.block && e.kind() == ErrorKind::MissingRequiredArgument);
            if !fine {
                return Err(format!("the command line refuses it: {e}"));
            }
            return Ok(());
        }
        let sub = args.first().map(String::as_str);
        if matches!(sub, Some("plan" | "ask" | "import")) && !c.text.contains("://") {
            return run(&args, tmp);
        }
        return Ok(());
    }
    match first.as_str() {
        "cargo" => {
            for kind in ["--example", "--test", "--bench"] {
                for (i, w) in words.iter().enumerate() {
                    if w == kind {
                        let name = words.get(i + 1).ok_or("no target name")?;
                        if !target_exists(kind, name) {
                            return Err(format!("no {kind} target {name}"));
                        }
                    }
                }
            }
            let sub = words.get(1).map(String::as_str);
            if !matches!(sub, Some("test" | "build" | "install" | "bench" | "run")) {
                return Err(format!("cargo {sub:?}: no rule for it here"));
            }
            Ok(())
        }
        "python3" => {
            let script = words.get(1).ok_or("python3 without a script")?;
            let p = repo().join(script);
            p.is_file()
                .then_some(())
                .ok_or_else(|| format!("{} is not a file", p.display()))
        }
        w if w.starts_with("~/") => Ok(()),
        w => {
            let p = repo().join(w);
            executable(&p)
                .then_some(())
                .ok_or_else(|| format!("{} is not an executable file", p.display()))
        }
    }
}

fn run(args: &[String], tmp: &Path) -> Result<(), String> {
    // A fresh folder per command for what it writes under /tmp.
    let out = tempfile::tempdir_in(tmp).unwrap();
    let out_dir = out.path();
    let args: Vec<String> = args
        .iter()
        .map(|a| match a.find("/tmp/") {
            Some(i) => format!("{}{}", &a[..i], out_dir.join(&a[i + 5..]).display()),
            None => a.clone(),
        })
        .collect();
    eprintln!("running qwengrasp {}", args.join(" "));
    let result = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args(&args)
        .current_dir(repo())
        .env("XDG_STATE_HOME", tmp.join("state"))
        .env("XDG_CACHE_HOME", tmp.join("cache"))
        .env_remove("QWENGRASP_CONFIG")
        .env("XDG_CONFIG_HOME", tmp.join("config"))
        .output()
        .map_err(|e| e.to_string())?;
    if !result.status.success() {
        return Err(format!(
            "{args:?} exited {}: {}",
            result.status,
            String::from_utf8_lossy(&result.stderr)
        ));
    }
    Ok(())
}

fn check_all(which: impl Fn(&DocCommand) -> bool) -> usize {
    let tmp = tempfile::tempdir().unwrap();
    let commands: Vec<DocCommand> = collect().into_iter().filter(|c| which(c)).collect();
    let failures: Vec<String> = commands
        .iter()
        .filter_map(|c| {
            check(c, tmp.path())
                .err()
                .map(|e| format!("{}: `{}`: {e}", c.place, c.text))
        })
        .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    for c in &commands {
        eprintln!("checked {}: {}", c.place, c.text);
    }
    commands.len()
}

#[test]
fn every_command_of_the_guide_runs_as_written() {
    let n = check_all(|c| !reads_shared(c));
    // The README alone shows the two commands, install, the model server, the arm, the
    // camera and plan/ask: a checker that found fewer would be looking in the wrong place.
    let readme = collect()
        .into_iter()
        .filter(|c| c.place.starts_with("README.md:") && c.block)
        .count();
    assert!(readme >= 12, "{readme} commands found in the README");
    assert!(n >= 20, "{n} commands checked");
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn every_command_of_the_guide_on_the_shared_material_runs_as_written() {
    shared::shared("data/scenes");
    let n = check_all(reads_shared);
    assert!(n >= 3, "{n} commands on ../shared checked");
}

/// The checker itself: a wrong flag, a missing example, a plan on a box outside the
/// image and a program it has no rule for are each caught.
#[test]
fn the_checker_catches_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let c = |t: &str| DocCommand {
        place: "x".into(),
        text: t.into(),
        block: true,
    };
    for bad in [
        "qwengrasp plan fixtures/scenes/synth-table-three --bx 1,2,3,4",
        "cargo run --release -- --arm-modl ur5e",
        "cargo run --release --example no_such_example",
        "cargo test --release --test no_such_test",
        "qwengrasp plan fixtures/scenes/synth-table-three --box 5000,5000,5010,5010",
        "tools/no_such_tool.sh",
    ] {
        assert!(check(&c(bad), tmp.path()).is_err(), "{bad} passed");
    }
    assert!(!names_a_program("make all"));
    for good in [
        "qwengrasp --arm sim --workspace -0.4,0.4,-0.4,0.4,-0.05,0.5",
        "cargo run --release -- plan fixtures/scenes/synth-table-three --box 10,10,600,470 --json",
        "INSTA_UPDATE=always cargo test --release --test plan_snapshots",
    ] {
        assert_eq!(check(&c(good), tmp.path()), Ok(()), "{good}");
    }
}
