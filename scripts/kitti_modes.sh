#!/bin/bash
# The shared KITTI runs for both segmentation modes (issue 13): a = scans 0→2 from a cold start,
# b = 9→0 warm, scored on 2, 1, 0; d = each of scans 0–2 alone on a fresh grid, pooled.
#   scripts/kitti_modes.sh [BUILD_DIR]        (default: build)
# Prints one Markdown row per run and mode. Without ../shared's KITTI scans it says so and exits 0.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BUILD="${1:-$ROOT/build}"
SEQ="$ROOT/../shared/data/semantickitti/sequences/00"
EVAL="$BUILD/bin/terragrid-eval"
if [ ! -d "$SEQ/velodyne" ]; then
  echo "kitti_modes: shared KITTI scans not found at $SEQ; skipped"
  exit 0
fi
[ -x "$EVAL" ] || { echo "kitti_modes: $EVAL not built" >&2; exit 1; }
score() {  # JSON lines (pooled counts) on stdin → "precision recall F1 IoU TP FP FN"
  /usr/bin/python3 -c '
import json, sys
tp = fp = fn = 0
for line in sys.stdin:
    j = json.loads(line); tp += j["tp"]; fp += j["fp"]; fn += j["fn"]
p, r = tp / (tp + fp), tp / (tp + fn)
print("| %.4f | %.4f | %.4f | %.4f | %d | %d | %d |" % (p, r, 2 * tp / (2 * tp + fp + fn), tp / (tp + fp + fn), tp, fp, fn))'
}
echo "| run | mode | precision | recall | F1 | IoU_ground | TP | FP | FN |"
echo "|---|---|---|---|---|---|---|---|---|"
for mode in groundgrid terragrid; do
  set_mode=(--set "segmentation.mode=$mode")
  echo "| a (0→2, cold) | $mode $("$EVAL" --sequence "$SEQ" --frames 0-2 --json "${set_mode[@]}" | score)"
  echo "| b (9→0, scored 2–0) | $mode $("$EVAL" --sequence "$SEQ" --frames 9-0 --eval 2-0 --json "${set_mode[@]}" | score)"
  echo "| d (each scan alone) | $mode $(for f in 0 1 2; do "$EVAL" --sequence "$SEQ" --frames $f --json "${set_mode[@]}"; done | score)"
done
