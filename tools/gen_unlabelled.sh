#!/usr/bin/env bash
# Regenerates fixtures/unlabelled: frames without labels for the offline grounder's
# marks (issue 30). The graspsim harness (../shared/bench/graspsim, its venv from its
# setup.sh) renders tabletop scenes for our seed; each scene's objects are stripped from
# scene.json (a camera frame has no labels), and the harness's truth, mask.png and
# state.json, is kept apart under truth/ for tests/marks_grounding.rs to build
# instructions from.
#   tools/gen_unlabelled.sh [SEED] [COUNT]
set -euo pipefail
cd "$(dirname "$0")/.."
seed="${1:-30}"
count="${2:-16}"
G=../shared/bench/graspsim
PY="${GRASPSIM_PYTHON:-$HOME/.cache/graspsim-venv/bin/python}"
[ -x "$PY" ] || "$G/setup.sh"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$PY" "$G/gen_scenes.py" --seed "$seed" --count "$count" --out "$tmp" --jobs 2 >/dev/null
out=fixtures/unlabelled
rm -rf "$out"
mkdir -p "$out/truth"
for d in "$tmp"/scene_*; do
    n="$(basename "$d")"
    mkdir -p "$out/$n" "$out/truth/$n"
    cp "$d/color.png" "$d/depth.png" "$out/$n/"
    cp "$d/mask.png" "$d/state.json" "$out/truth/$n/"
    "$PY" - "$d/scene.json" "$out/$n/scene.json" "$seed" <<'PY'
import json, sys
scene = json.load(open(sys.argv[1]))
scene["objects"] = []
scene["note"] = f"graspsim gen_scenes.py --seed {sys.argv[3]}, objects stripped (tools/gen_unlabelled.sh)"
json.dump(scene, open(sys.argv[2], "w"), indent=1)
PY
done
echo "wrote $(ls -d "$out"/scene_* | wc -l) frames to $out"
