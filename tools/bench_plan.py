#!/usr/bin/env python3
"""Whole-process speed of `qwengrasp plan SCENE --box ... --json` on every labelled
object of a scene folder (default ../shared/data/scenes): N process runs per object,
wall time from spawn to exit, and the plan's own `timing_ms` per stage.

    tools/bench_plan.py [--bin target/release/qwengrasp] [--scenes DIR] [--runs 20]
                        [--warmup 3] [--only SUBSTRING] [--size 640x480]
                        [--planner geometric]
                        [--dump FILE.jsonl] [--per-object] [--instructions]
                        [--against OTHER_BIN]

Prints the load average before and after (other builds on a 2-core machine change the
figures), the spawn cost of /bin/true measured the same way (included in every figure,
not subtracted), p50 / p90 / max over the objects of each object's median, the slowest
single run, and the stage breakdown (median over the objects of each stage's per-object
median, and the slowest object's). `--dump` writes each object's plan JSON without
`timing_ms`, one line per object, to compare the grasps of two builds.
`--instructions` instead runs each object once under `valgrind --tool=callgrind` and
prints p50 / p90 / max of the instructions executed per process (all threads): a
figure that other load on the machine does not change, for comparing two builds.
`--against OTHER_BIN` compares two builds in the same minutes instead: per object the
two binaries run in turn, run by run (which one goes first alternates), and it prints
both builds' p50 / p90 / max, the per-object change, and the objects whose plans (the
JSON without `timing_ms`) differ between them.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path


def percentile(xs, q):
    """Nearest-rank percentile (q in [0, 100]) of a non-empty list."""
    s = sorted(xs)
    k = max(0, min(len(s) - 1, int(round(q / 100.0 * len(s) + 0.5)) - 1))
    return s[k]


def child_cpu_s():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_run(cmd):
    """Wall milliseconds, the child's CPU milliseconds (user + system, both cores: a
    figure that load from other processes changes much less), and its output."""
    c0 = child_cpu_s()
    t0 = time.perf_counter_ns()
    out = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ms = (time.perf_counter_ns() - t0) / 1e6
    return ms, out, (child_cpu_s() - c0) * 1e3


def objects(scenes_dir, only, size=""):
    for d in sorted(p for p in Path(scenes_dir).iterdir() if (p / "scene.json").is_file()):
        if only and only not in d.name:
            continue
        meta = json.loads((d / "scene.json").read_text())
        cam = meta.get("camera", {})
        if size and f"{cam.get('width')}x{cam.get('height')}" != size:
            continue
        for o in meta.get("objects", []):
            yield d, o.get("label", str(o.get("id"))), o["box"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    root = Path(__file__).resolve().parent.parent
    ap.add_argument("--bin", default=str(root / "target/release/qwengrasp"))
    ap.add_argument("--scenes", default=str(root / "../shared/data/scenes"))
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--only", default="")
    ap.add_argument("--size", default="", help="only scenes of this image size, e.g. 640x480")
    ap.add_argument("--planner", default="geometric")
    ap.add_argument("--dump", default="")
    ap.add_argument("--per-object", action="store_true")
    ap.add_argument("--instructions", action="store_true")
    ap.add_argument("--against", default="", help="a second binary, run in turn with --bin")
    a = ap.parse_args()
    if not Path(a.bin).is_file():
        sys.exit(f"bench_plan: no binary at {a.bin}: run `cargo build --release` first")
    if not Path(a.scenes).is_dir():
        sys.exit(f"bench_plan: no scene folder at {a.scenes}")

    if a.instructions:
        return instructions(a)
    if a.against:
        if not Path(a.against).is_file():
            sys.exit(f"bench_plan: no binary at {a.against}")
        return against(a)
    load_before = os.getloadavg()
    spawn = [timed_run(["/bin/true"])[0] for _ in range(a.runs)]
    cpus_all = []
    rows = []
    dump = open(a.dump, "w") if a.dump else None
    for scene, label, box in objects(a.scenes, a.only, a.size):
        cmd = [a.bin, "plan", str(scene), "--box", ",".join(map(str, box)), "--json",
               "--planner", a.planner]
        for _ in range(a.warmup):
            timed_run(cmd)
        walls, stages, cpus = [], {}, []
        first = None
        for _ in range(a.runs):
            ms, out, cpu = timed_run(cmd)
            cpus.append(cpu)
            if out.returncode != 0:
                sys.exit(f"bench_plan: {' '.join(cmd)} failed: {out.stderr.decode().strip()}")
            v = json.loads(out.stdout)
            walls.append(ms)
            for k, t in v.get("timing_ms", {}).items():
                stages.setdefault(k, []).append(t)
            if first is None:
                first = v
        if dump:
            first.pop("timing_ms", None)
            dump.write(json.dumps({"scene": scene.name, "box": box, "plan": first},
                                  sort_keys=True) + "\n")
        med = {k: statistics.median(t) for k, t in stages.items()}
        rows.append((scene.name, label, statistics.median(walls), max(walls), med))
        cpus_all.append(statistics.median(cpus))
        if a.per_object:
            print(f"{scene.name:28} {label[:24]:24} median {rows[-1][2]:6.1f} ms  max "
                  f"{rows[-1][3]:6.1f}  " + " ".join(f"{k} {t:.1f}" for k, t in med.items()),
                  flush=True)
    load_after = os.getloadavg()
    if not rows:
        sys.exit("bench_plan: no labelled objects found")

    medians = [r[2] for r in rows]
    slowest = max(rows, key=lambda r: r[2])
    keys = []
    for r in rows:
        keys += [k for k in r[4] if k not in keys]
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}; "
          f"/bin/true spawn median {statistics.median(spawn):.2f} ms (included below)")
    print(f"{len(rows)} objects, {a.runs} runs each ({a.warmup} warm-up), planner {a.planner}")
    print()
    print("| whole process, ms | p50 | p90 | max |")
    print("|---|---|---|---|")
    print(f"| per-object median | {percentile(medians, 50):.1f} | {percentile(medians, 90):.1f} "
          f"| {max(medians):.1f} |")
    print(f"| single run | | | {max(r[3] for r in rows):.1f} |")
    print(f"| CPU time (user + system), per-object median | {percentile(cpus_all, 50):.1f} "
          f"| {percentile(cpus_all, 90):.1f} | {max(cpus_all):.1f} |")
    print()
    print("| stage (`timing_ms`) | median over objects | p90 | slowest object |")
    print("|---|---|---|---|")
    for k in keys:
        vals = [r[4][k] for r in rows if k in r[4]]
        print(f"| {k} | {percentile(vals, 50):.2f} | {percentile(vals, 90):.2f} "
              f"| {slowest[4].get(k, float('nan')):.2f} |")
    print()
    print(f"slowest object: {slowest[0]} / {slowest[1]} (median {slowest[2]:.1f} ms)")


def plan_cmd(binary, scene, box, planner):
    return [binary, "plan", str(scene), "--box", ",".join(map(str, box)), "--json",
            "--planner", planner]


def plan_run(cmd):
    """Wall ms and the plan without its timings (for comparing two builds' grasps)."""
    ms, out, _ = timed_run(cmd)
    if out.returncode != 0:
        sys.exit(f"bench_plan: {' '.join(cmd)} failed: {out.stderr.decode().strip()}")
    v = json.loads(out.stdout)
    v.pop("timing_ms", None)
    return ms, json.dumps(v, sort_keys=True)


def against(a):
    """Two builds interleaved run by run on every object."""
    bins = [a.bin, a.against]
    load_before = os.getloadavg()
    spawn = [timed_run(["/bin/true"])[0] for _ in range(a.runs)]
    medians = {b: [] for b in bins}
    differ = []
    for scene, label, box in objects(a.scenes, a.only, a.size):
        cmds = {b: plan_cmd(b, scene, box, a.planner) for b in bins}
        for _ in range(a.warmup):
            for b in bins:
                timed_run(cmds[b])
        walls = {b: [] for b in bins}
        plans = {}
        for i in range(a.runs):
            for b in (bins if i % 2 == 0 else bins[::-1]):
                ms, plan = plan_run(cmds[b])
                walls[b].append(ms)
                plans.setdefault(b, plan)
        if plans[bins[0]] != plans[bins[1]]:
            differ.append(f"{scene.name} / {label}")
        for b in bins:
            medians[b].append(statistics.median(walls[b]))
        if a.per_object:
            print(f"{scene.name:28} {label[:24]:24} " + "  ".join(
                f"{statistics.median(walls[b]):6.1f}" for b in bins) + " ms", flush=True)
    if not medians[bins[0]]:
        sys.exit("bench_plan: no labelled objects found")
    load_after = os.getloadavg()
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}; "
          f"/bin/true spawn median {statistics.median(spawn):.2f} ms (included below)")
    n = len(medians[bins[0]])
    print(f"{n} objects, {a.runs} runs each of both builds in turn ({a.warmup} warm-up), "
          f"planner {a.planner}")
    print()
    print("| whole process, per-object median, ms | p50 | p90 | max |")
    print("|---|---|---|---|")
    for b in bins:
        m = medians[b]
        print(f"| `{b}` | {percentile(m, 50):.1f} | {percentile(m, 90):.1f} | {max(m):.1f} |")
    change = [y - x for x, y in zip(medians[bins[0]], medians[bins[1]])]
    print(f"| change per object (second - first) | {percentile(change, 50):+.2f} "
          f"| {percentile(change, 90):+.2f} | {max(change):+.2f} |")
    print()
    print(f"plans that differ between the builds: {len(differ)} of {n}")
    for d in differ:
        print(f"  {d}")


def instructions(a):
    """One callgrind run per object: instructions per `plan` process."""
    import re
    counts = []
    for scene, label, box in objects(a.scenes, a.only, a.size):
        cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", a.bin,
               "plan", str(scene), "--box", ",".join(map(str, box)), "--json",
               "--planner", a.planner]
        try:
            out = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        except FileNotFoundError:
            sys.exit("bench_plan: --instructions needs valgrind (Debian package valgrind)")
        m = re.search(rb"Collected : (\d+)", out.stderr)
        if out.returncode != 0 or not m:
            sys.exit(f"bench_plan: {' '.join(cmd)} failed: {out.stderr.decode()[-400:]}")
        counts.append(int(m.group(1)) / 1e6)
        if a.per_object:
            print(f"{scene.name:28} {label[:24]:24} {counts[-1]:8.1f} M", flush=True)
    if not counts:
        sys.exit("bench_plan: no labelled objects found")
    print(f"{len(counts)} objects, planner {a.planner}, instructions per process (callgrind)")
    print()
    print("| instructions, millions | p50 | p90 | max |")
    print("|---|---|---|---|")
    print(f"| per object | {percentile(counts, 50):.0f} | {percentile(counts, 90):.0f} "
          f"| {max(counts):.0f} |")


if __name__ == "__main__":
    main()
