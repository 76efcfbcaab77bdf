//! The binary as `cargo install` leaves it: run from an unrelated folder with a fresh
//! HOME and no `QWENGRASP_*` folder variables, it reads its prompts, themes, arm and
//! gripper files from what is built into it (not from this source tree), and a folder of
//! the operator's replaces them in the documented order.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Every variable that could point the binary at a folder (or a config) of files.
const FOLDER_VARS: &[&str] = &[
    "QWENGRASP_PROMPTS",
    "QWENGRASP_THEMES",
    "QWENGRASP_ARMS",
    "QWENGRASP_GRIPPERS",
    "QWENGRASP_SCENES",
    "QWENGRASP_CONFIG",
    "QWENGRASP_CGN_DIR",
];

/// A temp folder holding a copy of one fixture scene, and a HOME of its own.
struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Sandbox {
        let dir = tempfile::tempdir().unwrap();
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
        let dst = dir.path().join("scene");
        std::fs::create_dir_all(&dst).unwrap();
        for f in std::fs::read_dir(&src).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, dst.join(f.file_name().unwrap())).unwrap();
        }
        std::fs::create_dir_all(dir.path().join("home")).unwrap();
        Sandbox { dir }
    }

    fn home(&self) -> PathBuf {
        self.dir.path().join("home")
    }

    /// The binary in the sandbox: current dir the sandbox, HOME its `home/`, the XDG
    /// folders unset (so they default under that HOME), no folder variables.
    fn run(&self, args: &[&str], env: &[(&str, &Path)]) -> Output {
        let mut c = Command::new(env!("CARGO_BIN_EXE_qwengrasp"));
        c.current_dir(self.dir.path()).env("HOME", self.home());
        for v in FOLDER_VARS.iter().chain(&[
            "XDG_DATA_HOME",
            "XDG_CONFIG_HOME",
            "XDG_CACHE_HOME",
            "XDG_STATE_HOME",
        ]) {
            c.env_remove(v);
        }
        for (k, v) in env {
            c.env(k, v);
        }
        c.args(args).output().unwrap()
    }
}

fn succeeded(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "stdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn failed(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn plan_ask_and_arm_check_need_no_source_tree() {
    let s = Sandbox::new();
    let plan = succeeded(&s.run(
        &["plan", "scene", "--box", "375,202,446,294", "--json"],
        &[],
    ));
    let v: serde_json::Value = serde_json::from_str(&plan).unwrap();
    assert!(v["grasp"].is_object(), "{plan}");

    let ask = succeeded(&s.run(
        &["ask", "scene", "give me the red box", "--offline", "--json"],
        &[],
    ));
    let v: serde_json::Value = serde_json::from_str(&ask).unwrap();
    assert_eq!(v["kind"], "grasp", "{ask}");
    assert!(v["plan"]["grasp"].is_object(), "{ask}");

    // The built-in arms (and the gripper profile the COBOTTA's file names).
    for model in ["ur5e", "cobotta"] {
        let out = succeeded(&s.run(&["arm", "check", "--arm", "sim", "--arm-model", model], &[]));
        assert!(out.contains("nothing was moved"), "{out}");
    }
}

#[test]
fn a_folder_of_the_operators_replaces_the_built_in_one_in_order() {
    let s = Sandbox::new();
    let ask = |env: &[(&str, &Path)], extra: &[&str]| {
        let mut args = vec!["ask", "scene", "what can you do?", "--offline"];
        args.extend(extra);
        s.run(&args, env)
    };
    // The XDG data folder, when it exists, is read instead of the built-in prompts: an
    // empty one fails, naming the file and where the folder came from.
    let data_prompts = s.home().join(".local/share/qwengrasp/prompts");
    std::fs::create_dir_all(&data_prompts).unwrap();
    let e = failed(&ask(&[], &[]));
    assert!(
        e.contains(
            &data_prompts
                .join("coords-qwen-vl.txt")
                .display()
                .to_string()
        ) && e.contains("the XDG data folder"),
        "{e}"
    );
    // $QWENGRASP_PROMPTS comes before the data folder ...
    let repo_prompts = Path::new(env!("CARGO_MANIFEST_DIR")).join("prompts");
    succeeded(&ask(&[("QWENGRASP_PROMPTS", &repo_prompts)], &[]));
    let empty = s.dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = failed(&ask(&[("QWENGRASP_PROMPTS", &empty)], &[]));
    assert!(e.contains("from $QWENGRASP_PROMPTS"), "{e}");
    // ... and the flag before both.
    let dir = repo_prompts.to_str().unwrap();
    succeeded(&ask(
        &[("QWENGRASP_PROMPTS", &empty)],
        &["--prompts-dir", dir],
    ));

    // An arm file of one's own, by name, beside the built-in ones.
    let arms = s.home().join(".local/share/qwengrasp/arms");
    std::fs::create_dir_all(&arms).unwrap();
    std::fs::write(arms.join("ur5e.toml"), "not = [an arm").unwrap();
    let e = failed(&s.run(&["arm", "check", "--arm", "sim"], &[]));
    assert!(
        e.contains(&arms.join("ur5e.toml").display().to_string()),
        "{e}"
    );
    let out = succeeded(&s.run(
        &["arm", "check", "--arm", "sim", "--arm-model", "cobotta"],
        &[],
    ));
    assert!(out.contains("nothing was moved"), "{out}");
}

#[test]
fn help_names_the_lookup_order() {
    let s = Sandbox::new();
    let help = succeeded(&s.run(&["--help"], &[]));
    for want in [
        "--prompts-dir",
        "--themes-dir",
        "$QWENGRASP_PROMPTS",
        "$QWENGRASP_THEMES",
        "$QWENGRASP_ARMS",
        "$QWENGRASP_GRIPPERS",
        "$QWENGRASP_SCENES",
        "$QWENGRASP_CGN_DIR",
        "~/.local/share/qwengrasp",
        "built",
    ] {
        assert!(help.contains(want), "{want} missing from:\n{help}");
    }
    let help = succeeded(&s.run(&["ask", "--help"], &[]));
    assert!(
        help.contains("--prompts-dir") && help.contains("DATA/prompts"),
        "{help}"
    );
}
