#!/usr/bin/env python3
"""Fit the Refine stage's ranker on simulated grasp outcomes (models/ranker.json).

Two steps, each reproducible from its seed:

  tools/fit_ranker.py collect --seed 101 --count 20 --noise none --out /tmp/rank/none-101
      Generates graspsim scenes (random_urdfs ids 0:500 by default; the evaluation tables
      use seeds 1-3, so pick others), runs `qwengrasp plan --top K --json --ranker hand`
      on every listed object and executes *each* of the K listed grasps in PyBullet with
      graspsim's gripper (not only the chosen one). Writes records.jsonl: one line per
      executed grasp with the plan's `features` vector, its rank and the outcome.
      K (--top, default 8) is the pool the planner's fitted rank re-orders
      (RERANK_POOL in src/grasp/refine.rs): at run time it ranks exactly the grasps
      this step executes, so the held-out figures below are the planner's own.

  tools/fit_ranker.py fit --data /tmp/rank/* --seed 1 --out models/ranker.json
      L2-regularised logistic regression over the standardised features, fitted by
      Newton's method. Reports 5-fold cross-validated accuracy (folds by scene, so no
      scene is in its own test fold) and, per noise model, the held-out success of the
      grasp each rank would pick among a target's executed ones, against the hand rank's
      first. Then fits on everything and writes the coefficients. With --within the weights
      are fitted on pairs of one target's grasps (one lifted, one failed) instead.

  tools/fit_ranker.py score --models models/ranker.json /tmp/w.json --data /tmp/rank/ho-*
      The held-out check: on pools collected from seeds no model was fitted on, the
      outcome of the hand rank's first grasp against each model's pick, per noise model.

  tools/fit_ranker.py misses --results res-*.json --top 16 --out /tmp/rank/misses
      For every target an eval.py results file lists as executed but not lifted, re-runs
      its recorded plan command with `--top K` (its own --ranker, else the hand rank)
      and executes each listed grasp, as `collect` does. Prints, per target, which ranks
      lift ('+') and which do not ('.'), how often the second grasp lifts, and the score
      gap between the first two: whether a miss is a candidate the planner lacks or a
      near-tie it ranked wrong.

It needs graspsim's Python (pybullet, numpy): it re-runs itself under
$GRASPSIM_PYTHON, else $HOME/.cache/graspsim-venv/bin/python (made by
../shared/bench/graspsim/setup.sh), when the current one lacks them.
"""
import argparse
import json
import os
import shlex
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_GRASPSIM = os.path.normpath(os.path.join(ROOT, "..", "shared", "bench", "graspsim"))


def _reexec_if_needed():
    try:
        import numpy  # noqa: F401
        import pybullet  # noqa: F401
        return
    except ImportError:
        pass
    py = os.environ.get("GRASPSIM_PYTHON") or os.path.expanduser("~/.cache/graspsim-venv/bin/python")
    if os.environ.get("_FIT_RANKER_REEXEC") or not os.access(py, os.X_OK):
        sys.exit("fit_ranker: needs numpy and pybullet; run ../shared/bench/graspsim/setup.sh "
                 "(or set GRASPSIM_PYTHON)")
    os.environ["_FIT_RANKER_REEXEC"] = "1"
    os.execv(py, [py] + sys.argv)


_reexec_if_needed()

import numpy as np  # noqa: E402

FEATURES = ["antipodal", "verticality", "centring", "coverage", "narrowness", "network",
            "learned", "log_contacts", "descent", "width_margin_m", "log_neighbour_points"]

# ---------------------------------------------------------------------------- collect

_W = {}


def _worker_init(graspsim):
    sys.path.insert(0, graspsim)
    import common as C
    import eval as E
    import sim
    p = C.import_pybullet()
    _W.update(C=C, E=E, sim=sim, p=p, cid=C.connect())


def _execute_top(cmd, scene_dir, scene, target_id, base):
    """Runs one plan command and executes each grasp it lists on the target, in order:
    one record per grasp (rank, score, features, outcome), or one with the error."""
    sim, p, cid, C, E = _W["sim"], _W["p"], _W["cid"], _W["C"], _W["E"]
    state = C.load_json(os.path.join(scene_dir, "state.json"))
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    base = dict(base, planner_ms=round((time.time() - t0) * 1e3, 1))
    if r.returncode != 0:
        return [dict(base, error="plan exit %d: %s" % (r.returncode, r.stderr[-300:]))], None
    out = json.loads(r.stdout)
    recs = []
    for rank, cand in enumerate(out.get("top", [])):
        _, T, width, _ = E.grasp_to_world({"frame": "camera", "grasp": cand},
                                          scene["camera_to_base"])
        res = sim.execute_grasp(p, cid, state, target_id, T, width)
        recs.append(dict(base, rank=rank, score=cand["score"], features=cand["features"],
                         planner=out.get("planner"), outcome=res["outcome"],
                         success=int(res["outcome"] == "success")))
    return recs, out


def _one_target(task):
    scene_dir, ob, template, meta = task
    scene = _W["C"].load_json(os.path.join(scene_dir, "scene.json"))
    cmd = shlex.split(_W["E"].fill_template(template, scene_dir, ob["box"]))
    base = dict(meta, scene=scene["name"], target_id=int(ob["id"]), label=ob["label"])
    recs, out = _execute_top(cmd, scene_dir, scene, int(ob["id"]), base)
    if out is not None and not recs:
        recs.append(dict(base, declined=out.get("kind") or out.get("reason")))
    return recs


def collect(a):
    from multiprocessing import Pool
    py = sys.executable
    scenes = os.path.join(a.out, "scenes")
    os.makedirs(a.out, exist_ok=True)
    if not os.path.isdir(scenes):
        subprocess.run([py, os.path.join(a.graspsim, "gen_scenes.py"), "--seed", str(a.seed),
                        "--count", str(a.count), "--urdf-range", a.urdf_range, "--objects",
                        a.objects, "--noise", a.noise, "--out", scenes, "--jobs",
                        str(a.jobs), "--quiet"], check=True)
    template = ("%s plan {scene} --box {x1},{y1},{x2},{y2} --json --top %d --planner %s "
                "--ranker hand" % (shlex.quote(a.bin), a.top, a.planner))
    if a.config:
        template += " --config " + shlex.quote(a.config)
    meta = {"seed": a.seed, "noise": a.noise}
    tasks = []
    for name in sorted(os.listdir(scenes)):
        sd = os.path.join(scenes, name)
        if not os.path.isfile(os.path.join(sd, "scene.json")):
            continue
        with open(os.path.join(sd, "scene.json")) as f:
            for ob in json.load(f)["objects"]:
                tasks.append((sd, ob, template, meta))
    n_ok = n = 0
    with Pool(a.jobs, initializer=_worker_init, initargs=(a.graspsim,)) as pool, \
            open(os.path.join(a.out, "records.jsonl"), "w") as f:
        for recs in pool.imap(_one_target, tasks):
            for rec in recs:
                f.write(json.dumps(rec) + "\n")
                if "success" in rec:
                    n += 1
                    n_ok += rec["success"]
    print("collect: %d targets, %d grasps executed, %d lifted (%.3f)"
          % (len(tasks), n, n_ok, n_ok / max(n, 1)))


def _with_top(cmd, top):
    """The recorded command listing `top` grasps: its own --top dropped, its --ranker kept
    (the hand rank where it names none), so the first listed is the grasp that missed."""
    out, skip = [], False
    for tok in cmd:
        if skip:
            skip = False
        elif tok == "--top":
            skip = True
        elif not tok.startswith("--top="):
            out.append(tok)
    if not any(t == "--ranker" or t.startswith("--ranker=") for t in out):
        out += ["--ranker", "hand"]
    return out + ["--top", str(top)]


def _one_miss(task):
    rec, top = task
    cmd = _with_top(shlex.split(rec["command"]), top)
    base = dict(scene_dir=rec["scene_dir"], scene=rec["scene"], target_id=int(rec["target_id"]),
                label=rec["label"], first_outcome=rec["outcome"])
    scene = _W["C"].load_json(os.path.join(rec["scene_dir"], "scene.json"))
    return _execute_top(cmd, rec["scene_dir"], scene, int(rec["target_id"]), base)[0]


def misses(a):
    from multiprocessing import Pool
    tasks = []
    for fn in a.results:
        with open(fn) as f:
            for rec in json.load(f)["records"]:
                if rec.get("outcome") not in ("success", "declined", "planner error"):
                    tasks.append((rec, a.top))
    os.makedirs(a.out, exist_ok=True)
    rows = []
    errors = 0
    with Pool(a.jobs, initializer=_worker_init, initargs=(a.graspsim,)) as pool, \
            open(os.path.join(a.out, "records.jsonl"), "w") as f:
        for recs in pool.imap(_one_miss, tasks):
            for rec in recs:
                f.write(json.dumps(rec) + "\n")
            done = [r for r in recs if "success" in r]
            if not done:
                for r in recs:
                    if "error" in r:
                        errors += 1
                        print("%s target %d: %s" % (r["scene_dir"], r["target_id"], r["error"]))
                continue
            marks = "".join("+" if r["success"] else "." for r in done)
            print("%s %s target %d (%s): %s" % (os.path.basename(os.path.dirname(done[0]["scene_dir"])),
                                                done[0]["scene"], done[0]["target_id"],
                                                done[0]["label"], marks))
            rows.append(done)
    two = [d for d in rows if len(d) > 1]
    gaps = sorted(d[0]["score"] - d[1]["score"] for d in two)
    print("misses: %d targets; the first grasp lifts on re-execution %d; the second lifts %d "
          "of %d; some grasp of the %d lifts %d; median score gap first-second %.4f"
          % (len(rows), sum(d[0]["success"] for d in rows), sum(d[1]["success"] for d in two),
             len(two), a.top, sum(any(r["success"] for r in d) for d in rows),
             gaps[len(gaps) // 2] if gaps else float("nan")))
    if errors:
        sys.exit("fit_ranker: %d of %d plan commands failed (above)" % (errors, len(tasks)))


# -------------------------------------------------------------------------------- fit

def _fit_logistic(X, y, l2, iters=50):
    """Newton's method on the L2-penalised log-likelihood (no penalty on the bias)."""
    n, d = X.shape
    A = np.hstack([np.ones((n, 1)), X])
    w = np.zeros(d + 1)
    reg = np.full(d + 1, l2)
    reg[0] = 0.0
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-A @ w))
        g = A.T @ (p - y) + reg * w
        H = (A * (p * (1 - p))[:, None]).T @ A + np.diag(reg) + 1e-9 * np.eye(d + 1)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w[0], w[1:]


def _fit_pairwise(D, wt, l2, iters=50):
    """Within-target (Bradley-Terry) fit: each row of D is a lifted grasp's standardised
    features minus a failed one's of the same target, each weighted by wt. Maximises
    sum wt * log sigmoid(D @ w) - l2/2 |w|^2 (no bias: a target's grasps share it)."""
    n, d = D.shape
    w = np.zeros(d)
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-D @ w))
        g = -D.T @ (wt * (1 - p)) + l2 * w
        H = (D * (wt * p * (1 - p))[:, None]).T @ D + l2 * np.eye(d) + 1e-9 * np.eye(d)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w


def _fit_within(Z, y, keys, l2):
    """The within-target model: weights from the pairs of each target whose executed
    grasps both lifted and failed (every target's pairs weigh 1 together), then the
    bias alone on every grasp, so the score still reads as a chance of lifting. Only
    the weights order a target's grasps: what makes one object easier than another
    (the pooled fit's strongest terms) cannot choose between grasps of one object."""
    by = {}
    for i, k in enumerate(keys):
        by.setdefault(k, []).append(i)
    rows, wts = [], []
    for idx in by.values():
        ok = [i for i in idx if y[i] == 1]
        bad = [i for i in idx if y[i] == 0]
        if not ok or not bad:
            continue
        for i in ok:
            for j in bad:
                rows.append(Z[i] - Z[j])
                wts.append(1.0 / (len(ok) * len(bad)))
    if not rows:
        sys.exit("fit_ranker: no target has both a lifted and a failed grasp")
    D, wt = np.array(rows), np.array(wts)
    w = _fit_pairwise(D, wt, l2)
    s = Z @ w
    b = 0.0
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-(b + s)))
        g = float((p - y).sum())
        h = float((p * (1 - p)).sum()) + 1e-9
        b -= g / h
        if abs(g / h) < 1e-10:
            break
    # Per feature, how often it is higher on the lifted grasp of a pair (ties half),
    # each mixed target weighing 1: what a within-target rank can use.
    higher = ((D > 0) + 0.5 * (D == 0)).T @ wt / wt.sum()
    n_mixed = sum(1 for idx in by.values() if 0 < sum(y[i] for i in idx) < len(idx))
    return b, w, len(by), n_mixed, higher


def _standardise(X):
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    scale[scale < 1e-9] = 1.0
    return mean, scale


def _prob(X, mean, scale, bias, w):
    return 1.0 / (1.0 + np.exp(-(bias + ((X - mean) / scale) @ w)))


def _load(paths):
    recs = []
    for d in paths:
        fn = os.path.join(d, "records.jsonl") if os.path.isdir(d) else d
        with open(fn) as f:
            recs += [json.loads(line) for line in f if line.strip()]
    return [r for r in recs if "success" in r]


def _auc(score, y):
    """Chance that a lifted grasp outranks a failed one (ties count half)."""
    order = np.argsort(score, kind="mergesort")
    s = np.asarray(score)[order]
    ranks = np.empty(len(s))
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[i:j + 1] = (i + j) / 2.0 + 1.0
        i = j + 1
    yy = np.asarray(y)[order]
    pos = yy.sum()
    neg = len(yy) - pos
    if pos == 0 or neg == 0:
        return float("nan")
    return float((ranks[yy == 1].sum() - pos * (pos + 1) / 2.0) / (pos * neg))


def _pick_rates(recs, prob):
    """Per noise model: targets, success of the hand rank's first, of the fitted pick."""
    by_target = {}
    for r, p in zip(recs, prob):
        key = (r["noise"], r["seed"], r["scene"], r["target_id"])
        by_target.setdefault(key, []).append((r["rank"], p, r["success"]))
    out = {}
    for (noise, *_), cands in by_target.items():
        hand = min(cands)[2]
        fitted = max(cands, key=lambda c: (c[1], -c[0]))[2]
        o = out.setdefault(noise, [0, 0, 0, 0, 0])
        o[0] += 1
        o[1] += hand
        o[2] += fitted
        o[3] += fitted and not hand
        o[4] += hand and not fitted
    return out


def fit(a):
    recs = _load(a.data)
    if not recs:
        sys.exit("fit_ranker: no executed grasps in %s" % a.data)
    for r in recs:
        if len(r["features"]) != len(FEATURES):
            sys.exit("fit_ranker: a record has %d features, this script knows %d: recollect"
                     % (len(r["features"]), len(FEATURES)))
    X = np.array([r["features"] for r in recs], dtype=float)
    y = np.array([r["success"] for r in recs], dtype=float)
    scenes = sorted({(r["noise"], r["seed"], r["scene"]) for r in recs})
    rng = np.random.default_rng(a.seed)
    order = rng.permutation(len(scenes))
    fold_of_scene = {scenes[i]: k % a.folds for k, i in enumerate(order)}
    fold = np.array([fold_of_scene[(r["noise"], r["seed"], r["scene"])] for r in recs])
    keys = [(r["noise"], r["seed"], r["scene"], r["target_id"]) for r in recs]

    def fit_on(sel):
        """Standardisation and model fitted on the selected grasps; with --within also
        (targets, mixed targets, per-feature share of pairs) for the report."""
        mean, scale = _standardise(X[sel])
        Z = (X[sel] - mean) / scale
        if a.within:
            b, w, *info = _fit_within(Z, y[sel], [k for k, s_ in zip(keys, sel) if s_], a.l2)
            return mean, scale, b, w, info
        b, w = _fit_logistic(Z, y[sel], a.l2)
        return mean, scale, b, w, None

    cv_prob = np.zeros(len(recs))
    for k in range(a.folds):
        tr, te = fold != k, fold == k
        mean, scale, b, w, _ = fit_on(tr)
        cv_prob[te] = _prob(X[te], mean, scale, b, w)
    acc = float(((cv_prob >= 0.5) == (y == 1)).mean())
    eps = 1e-12
    logloss = float(-(y * np.log(cv_prob + eps) + (1 - y) * np.log(1 - cv_prob + eps)).mean())
    base = float(max(y.mean(), 1 - y.mean()))
    picks = _pick_rates(recs, cv_prob)
    auc = _auc(cv_prob, y)
    auc_hand = _auc(np.array([r["score"] for r in recs]), y)
    print("%d executed grasps on %d targets of %d scenes; %.3f of them lifted"
          % (len(recs), sum(v[0] for v in picks.values()), len(scenes), y.mean()))
    print("cross-validated (%d folds by scene): accuracy %.3f (majority class %.3f), log-loss %.3f"
          % (a.folds, acc, base, logloss))
    print("AUC (a lifted grasp ranked above a failed one): fitted %.3f held out, hand %.3f"
          % (auc, auc_hand))
    print("held-out pick among each target's executed grasps:")
    print("  noise       targets   hand first   fitted pick")
    per_noise = {}
    for noise in sorted(picks):
        t, h, f_, _, _ = picks[noise]
        per_noise[noise] = {"targets": t, "hand_first": round(h / t, 4), "fitted_pick": round(f_ / t, 4)}
        print("  %-10s %8d   %10.3f   %11.3f" % (noise, t, h / t, f_ / t))
    mean, scale, b, w, info = fit_on(np.ones(len(recs), dtype=bool))
    if info:
        n_t, n_mixed, higher = info
        print("within-target fit: %d of %d targets have both lifted and failed grasps"
              % (n_mixed, n_t))
        print("share of (lifted, failed) pairs of one target where the lifted one is higher:")
        for name, h in sorted(zip(FEATURES, higher), key=lambda t: -t[1]):
            print("  %-22s %.3f" % (name, h))
    print("coefficients (standardised):")
    for name, wi in zip(FEATURES, w):
        print("  %-22s %+.3f" % (name, wi))
    model = {
        "format": "qwengrasp-ranker/1",
        "features": FEATURES,
        "mean": [round(float(v), 6) for v in mean],
        "scale": [round(float(v), 6) for v in scale],
        "weights": [round(float(v), 6) for v in w],
        "bias": round(float(b), 6),
        "fitted": {
            "by": "tools/fit_ranker.py fit" + (" --within" if a.within else ""),
            "seed": a.seed,
            "l2": a.l2,
            "data": sorted({"%s seed %d" % (r["noise"], r["seed"]) for r in recs}),
            "grasps": len(recs),
            "lifted": int(y.sum()),
            "scenes": len(scenes),
            "cv_folds": a.folds,
            "cv_accuracy": round(acc, 4),
            "cv_majority_class": round(base, 4),
            "cv_log_loss": round(logloss, 4),
            "cv_auc": round(auc, 4),
            "hand_auc": round(auc_hand, 4),
            "cv_pick": per_noise,
        },
    }
    with open(a.out, "w") as f:
        json.dump(model, f, indent=1)
        f.write("\n")
    print("wrote", a.out)


def score(a):
    """Held-out check of written models: for each target of the collected pools, the outcome
    of the hand rank's first grasp against each model's pick (the pool the planner's fitted
    rank re-orders, so this is the planner's own pick), per noise model."""
    recs = _load(a.data)
    if not recs:
        sys.exit("fit_ranker: no executed grasps in %s" % a.data)
    X = np.array([r["features"] for r in recs], dtype=float)
    seeds = sorted({r["seed"] for r in recs})
    print("held out: %d grasps, seeds %s" % (len(recs), ", ".join(map(str, seeds))))
    for fn in a.models:
        with open(fn) as f:
            m = json.load(f)
        if m.get("features") != FEATURES:
            sys.exit("fit_ranker: %s lists other features than this script" % fn)
        used = set(m.get("fitted", {}).get("data", []))
        overlap = sorted(used & {"%s seed %d" % (r["noise"], r["seed"]) for r in recs})
        if overlap:
            sys.exit("fit_ranker: %s was fitted on %s: not held out" % (fn, ", ".join(overlap)))
        prob = _prob(X, np.array(m["mean"]), np.array(m["scale"]), m["bias"], np.array(m["weights"]))
        picks = _pick_rates(recs, prob)
        print("%s (%s):" % (fn, m.get("fitted", {}).get("by", "?")))
        print("  noise      targets   hand first   model pick   model-only   hand-only")
        for noise in sorted(picks):
            t, h, f_, fo, ho = picks[noise]
            print("  %-10s %7d   %10.3f   %10.3f   %10d   %9d" % (noise, t, h / t, f_ / t, fo, ho))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="plan and execute the top grasps of generated scenes")
    c.add_argument("--seed", type=int, required=True)
    c.add_argument("--count", type=int, default=20, help="scenes")
    c.add_argument("--noise", default="none", choices=["none", "dex", "realsense"])
    c.add_argument("--urdf-range", default="0:500")
    c.add_argument("--objects", default="mixed", choices=["random", "named", "mixed"])
    c.add_argument("--top", type=int, default=8, help="grasps executed per target")
    c.add_argument("--planner", default="both", choices=["geometric", "cgn", "both"])
    c.add_argument("--config", help="qwengrasp config (dex: support_plane_z_base = 0)")
    c.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "qwengrasp"))
    c.add_argument("--graspsim", default=DEFAULT_GRASPSIM)
    c.add_argument("--jobs", type=int, default=2)
    c.add_argument("--out", required=True)
    m = sub.add_parser("misses", help="execute the top grasps of the targets an eval missed")
    m.add_argument("--results", nargs="+", required=True, help="eval.py --json-out files")
    m.add_argument("--top", type=int, default=16, help="grasps executed per target")
    m.add_argument("--graspsim", default=DEFAULT_GRASPSIM)
    m.add_argument("--jobs", type=int, default=2)
    m.add_argument("--out", required=True)
    f = sub.add_parser("fit", help="fit the logistic ranker and write it")
    f.add_argument("--data", nargs="+", required=True, help="collect folders or records.jsonl")
    f.add_argument("--seed", type=int, default=1, help="seed of the cross-validation folds")
    f.add_argument("--folds", type=int, default=5)
    f.add_argument("--l2", type=float, default=1.0)
    f.add_argument("--within", action="store_true",
                   help="fit the weights on pairs of grasps of the same target (one lifted, "
                        "one failed) instead of on every grasp pooled")
    f.add_argument("--out", default=os.path.join(ROOT, "models", "ranker.json"))
    s = sub.add_parser("score", help="held-out pick rates of model files on collected pools")
    s.add_argument("--models", nargs="+", required=True, help="ranker JSON files")
    s.add_argument("--data", nargs="+", required=True, help="collect folders not in any fit")
    a = ap.parse_args()
    if a.cmd == "collect":
        a.bin = os.path.abspath(a.bin)
        collect(a)
    elif a.cmd == "misses":
        misses(a)
    elif a.cmd == "score":
        score(a)
    else:
        fit(a)


if __name__ == "__main__":
    main()
