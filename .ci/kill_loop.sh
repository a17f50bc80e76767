#!/usr/bin/env bash
# Issue 13: kill -9 the main job at 20 random moments, resuming each time from its disk cache, then let it
# finish. No temporary file may remain in the output or cache folders, and the glb and BVH must be byte-identical
# to an uninterrupted run's.
#   .ci/kill_loop.sh [T4D_GRAPH_BINARY] [KILLS]
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-target/debug/t4d-graph}"
kills="${2:-20}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
ref="$work/ref" run="$work/run" cache="$work/cache"
mkdir -p "$ref" "$run"
job() { # job OUTDIR [extra args]
  local out="$1"; shift
  "$bin" eval graphs/transfer4d.ron -q --set export.path="$out/fox_to_horse.glb" \
    --set export.bvh_path="$out/fox_to_horse.bvh" "$@"
}
t0=$(date +%s.%N)
job "$ref" --no-cache >/dev/null
t1=$(date +%s.%N)
window=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.2f", (b - a) * 1.1 }')
echo "uninterrupted run: $(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }') s; killing $kills times within ${window} s"
for i in $(seq 1 "$kills"); do
  job "$run" --cache-dir "$cache" >/dev/null 2>&1 &
  pid=$!
  sleep "$(awk -v s="$RANDOM$i" -v w="$window" 'BEGIN { srand(s); printf "%.2f", 0.05 + rand() * w }')"
  kill -9 "$pid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
done
job "$run" --cache-dir "$cache" >/dev/null
left="$(find "$run" "$cache" -name '.*.tmp*' | wc -l)"
status=0
if [ "$left" -ne 0 ]; then
  echo "FAIL: $left temporary file(s) left:"; find "$run" "$cache" -name '.*.tmp*' | head; status=1
fi
for f in fox_to_horse.glb fox_to_horse.bvh; do
  if cmp -s "$ref/$f" "$run/$f"; then echo "ok: $f byte-identical to the uninterrupted run's"
  else echo "FAIL: $f differs from the uninterrupted run's"; status=1; fi
done
exit "$status"
