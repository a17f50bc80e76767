# blender -b --python .ci/blender_check_compat.py -- FILE MIN_BONES DURATION_S [CHECK_SCRIPT]
# Runs /work/shared/tools/blender_check.py (or CHECK_SCRIPT) after patching one Blender 3.4 + Python 3.11
# incompatibility: Blender's BVH importer opens files with mode "rU", which Python 3.11 removed.
import builtins
import os
import sys

_open = builtins.open


def _compat_open(file, mode="r", *args, **kwargs):
    if isinstance(mode, str) and "U" in mode:
        mode = mode.replace("U", "") or "r"
    return _open(file, mode, *args, **kwargs)


builtins.open = _compat_open
argv = sys.argv[sys.argv.index("--") + 1:]
script = argv[3] if len(argv) > 3 else os.environ.get(
    "T4D_BLENDER_CHECK", "/work/shared/tools/blender_check.py")
with _open(script) as f:
    code = f.read()
exec(compile(code, script, "exec"), {"__name__": "__main__"})
