#!/usr/bin/env bash
# Check exported files with real clients.
#   .ci/check_exports.sh FILE.glb FILE.bvh [MIN_BONES] [DURATION_S]
# - Khronos glTF validator (npm package gltf-validator, installed into $GV_DIR, default .gv, when npm and node
#   exist): fails on any error, prints the warnings.
# - Blender (when `blender` exists): imports the glb and the bvh and checks the armature, bone count and the
#   action's duration (.ci/blender_check_compat.py around blender_check.py).
# Sample files: T4D_EXPORT_OUT=DIR cargo test --workspace write_sample_exports -- --ignored
#   then .ci/check_exports.sh DIR/fox_walk.glb DIR/fox_walk.bvh 20 0.7083
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"
glb="${1:?usage: check_exports.sh FILE.glb FILE.bvh [MIN_BONES] [DURATION_S]}"
bvh="${2:?usage: check_exports.sh FILE.glb FILE.bvh [MIN_BONES] [DURATION_S]}"
min_bones="${3:-1}"
duration="${4:-0}"
tools="${T4D_TOOLS:-$root/../shared/tools}"
[ -d "$tools" ] || tools=/work/shared/tools
status=0

for f in "$glb" "$bvh"; do
  [ -s "$f" ] || { echo "missing or empty: $f" >&2; exit 2; }
done

if command -v node >/dev/null && command -v npm >/dev/null; then
  gv="${GV_DIR:-$root/.gv}"
  if [ ! -d "$gv/node_modules/gltf-validator" ]; then
    npm install --silent --prefix "$gv" gltf-validator >/dev/null
  fi
  report="$(mktemp)"
  NODE_PATH="$gv/node_modules" node "$tools/gltf_validate.js" "$glb" >"$report"
  python3 - "$report" <<'PY' || status=1
import json, sys
r = json.load(open(sys.argv[1]))
i = r["issues"]
print(f"VALIDATOR errors {i['numErrors']} warnings {i['numWarnings']} infos {i['numInfos']} hints {i['numHints']}")
for m in i["messages"]:
    print(f"  severity {m['severity']} {m['code']} {m.get('pointer', '')}: {m['message']}")
sys.exit(1 if i["numErrors"] > 0 else 0)
PY
  rm -f "$report"
else
  echo "node/npm not found: skipping the glTF validator"
fi

if command -v blender >/dev/null; then
  for f in "$glb" "$bvh"; do
    line="$(blender -b --python "$here/blender_check_compat.py" -- "$f" "$min_bones" "$duration" \
      "$tools/blender_check.py" 2>&1 | grep BLENDER_CHECK || true)"
    echo "$f: ${line:-BLENDER_CHECK missing}"
    case "$line" in *'"ok": true'*) ;; *) status=1 ;; esac
  done
else
  echo "blender not found: skipping the Blender import check"
fi
exit $status
