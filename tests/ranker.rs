//! The Refine stage's rank as `plan` acts on it: the score of each listed grasp is the
//! model in `models/ranker.json` applied to that grasp's `features` (computed here from
//! the file, not through the crate's ranker), or with `--ranker hand` the hand weights of
//! its `quality`; the fitted rank re-orders the hand rank's pool; the JSON says which
//! ranked.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/scenes")
        .join(name)
}

/// `plan DIR --box B --json --top 5 [extra]` with no user config.
fn plan(dir: &Path, bbox: &str, extra: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args(["plan", dir.to_str().unwrap(), "--box", bbox, "--json"])
        .args(if extra.contains(&"--top") {
            &[][..]
        } else {
            &["--top", "5"][..]
        })
        .args(extra)
        .env_remove("QWENGRASP_CONFIG")
        .env("XDG_CONFIG_HOME", "/nonexistent")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Every box of the fixture scenes (their labelled objects).
fn boxes() -> Vec<(PathBuf, String)> {
    let mut out = Vec::new();
    for name in ["synth-clutter-five", "synth-table-three"] {
        let dir = fixture(name);
        let meta: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("scene.json")).unwrap())
                .unwrap();
        for o in meta["objects"].as_array().unwrap() {
            let b = numbers(&o["box"]);
            out.push((dir.clone(), format!("{},{},{},{}", b[0], b[1], b[2], b[3])));
        }
    }
    out
}

#[test]
fn each_listed_score_is_the_fitted_models_estimate_of_its_features() {
    let file: Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/ranker.json"))
            .unwrap(),
    )
    .unwrap();
    let (mean, scale, w) = (
        numbers(&file["mean"]),
        numbers(&file["scale"]),
        numbers(&file["weights"]),
    );
    let bias = file["bias"].as_f64().unwrap();
    // Chosen in the config, as a cell would.
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("config.toml");
    std::fs::write(&cfg, "[grasp]\nranker = \"fitted\"\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let mut checked = 0;
    for (dir, bbox) in boxes() {
        let v = plan(&dir, &bbox, &["--config", cfg]);
        assert_eq!(v["ranker"], "fitted", "{v}");
        for g in v["top"].as_array().unwrap() {
            let x = numbers(&g["features"]);
            assert_eq!(x.len(), w.len());
            // The features are the quality's own numbers.
            let q = &g["quality"];
            assert_eq!(x[0], q["antipodal"].as_f64().unwrap());
            assert_eq!(x[8], q["descent"].as_f64().unwrap());
            let contacts = g["contacts"].as_f64().unwrap();
            assert!((x[7] - (1.0 + contacts).ln()).abs() < 1e-12);
            let z: f64 = bias
                + (0..x.len())
                    .map(|i| w[i] * (x[i] - mean[i]) / scale[i])
                    .sum::<f64>();
            let p = 1.0 / (1.0 + (-z).exp());
            let s = g["score"].as_f64().unwrap();
            assert!((s - p).abs() < 1e-9, "score {s}, model {p}: {g}");
            checked += 1;
        }
    }
    assert!(checked >= 10, "only {checked} grasps listed");
}

#[test]
fn the_default_hand_rank_is_the_weighted_quality_and_says_so() {
    let mut checked = 0;
    for (dir, bbox) in boxes() {
        // The default.
        let v = plan(&dir, &bbox, &[]);
        assert_eq!(v["ranker"], "hand", "{v}");
        for g in v["top"].as_array().unwrap() {
            let q = &g["quality"];
            let f = |k: &str| q[k].as_f64().unwrap();
            let geometric = 0.30 * f("antipodal")
                + 0.20 * f("verticality")
                + 0.20 * f("centring")
                + 0.15 * f("coverage")
                + 0.15 * f("narrowness");
            // A network proposal's (the default is `both` once the model is set up)
            // is a quarter the network's confidence.
            let want = match q["network"].as_f64() {
                Some(c) => 0.75 * geometric + 0.25 * c.clamp(0.0, 1.0),
                None => geometric,
            };
            let s = g["score"].as_f64().unwrap();
            assert!((s - want).abs() < 1e-9, "score {s}, hand {want}: {g}");
            checked += 1;
        }
    }
    assert!(checked >= 10, "only {checked} grasps listed");
}

/// The hand rank lists the straight-down tier (every grasp of which ranks above the
/// tilted ones) best first; the fitted one lists its re-ordered pool best first.
#[test]
fn the_grasps_are_listed_best_first() {
    let cos_down = 12f64.to_radians().cos();
    for ranker in ["fitted", "hand"] {
        for (dir, bbox) in boxes() {
            let v = plan(&dir, &bbox, &["--ranker", ranker]);
            let listed: Vec<f64> = v["top"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|g| {
                    ranker == "fitted" || g["quality"]["descent"].as_f64().unwrap() >= cos_down
                })
                .map(|g| g["score"].as_f64().unwrap())
                .collect();
            assert!(
                listed.windows(2).all(|p| p[0] >= p[1]),
                "{ranker} on {bbox}: {listed:?}"
            );
        }
    }
}

/// The fitted ranker re-orders the hand rank's first eight grasps (the pool it was
/// fitted on) and reaches no others: the same grasps, another order, at least once.
#[test]
fn the_fitted_rank_reorders_the_hand_ranks_pool() {
    let key = |g: &Value| {
        let p = numbers(&g["position"]);
        format!(
            "{:.5} {:.5} {:.5} {:.5}",
            p[0],
            p[1],
            p[2],
            g["width"].as_f64().unwrap()
        )
    };
    let mut reordered = 0;
    for (dir, bbox) in boxes() {
        let list = |ranker: &str| -> Vec<String> {
            let v = plan(&dir, &bbox, &["--ranker", ranker, "--top", "8"]);
            v["top"].as_array().unwrap().iter().map(key).collect()
        };
        let (hand, fitted) = (list("hand"), list("fitted"));
        let mut a = hand.clone();
        let mut b = fitted.clone();
        a.sort();
        b.sort();
        assert_eq!(a, b, "{bbox}: hand {hand:?}, fitted {fitted:?}");
        reordered += usize::from(hand != fitted);
    }
    assert!(reordered >= 1, "the fitted rank changed no order");
}

#[test]
fn a_misspelt_ranker_is_one_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args([
            "plan",
            fixture("synth-table-three").to_str().unwrap(),
            "--box",
            "10,10,50,50",
            "--ranker",
            "learned",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("use fitted or hand"), "{err}");
}
