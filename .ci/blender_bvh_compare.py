# blender -b --python .ci/blender_bvh_compare.py -- FILE.bvh JOINTS.json FRAME [FRAME ...]
# Imports a BVH written by t4d's Export in Blender and compares the world tail of every bone `joint_<j>` at BVH
# frame t (Blender frame t + 1) with JOINTS.json[t][j] (our posed joint positions, glTF Y-up; Blender is Z-up).
# Zero-length bones (children of the root, which share its head) are skipped: Blender lengthens them.
import builtins, sys, json
_open = builtins.open
builtins.open = lambda f, mode="r", *a, **k: _open(f, mode.replace("U", "") or "r", *a, **k)
import bpy
from mathutils import Vector

argv = sys.argv[sys.argv.index("--") + 1:]
path, joints_path = argv[0], argv[1]
frames = [int(a) for a in argv[2:]]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=path)
arm = [o for o in bpy.data.objects if o.type == "ARMATURE"][0]
jp = json.load(_open(joints_path))
worst, checked = 0.0, 0
allp = [Vector(p) for f in jp for p in f]
lo = Vector([min(p[i] for p in allp) for i in range(3)])
hi = Vector([max(p[i] for p in allp) for i in range(3)])
diag = (hi - lo).length
for t in frames:
    bpy.context.scene.frame_set(t + 1)
    for pb in arm.pose.bones:
        j = int(pb.name.split("_")[1])
        rest = arm.data.bones[pb.name]
        want = Vector(jp[t][j])
        got = arm.matrix_world @ pb.tail
        got = Vector((got.x, got.z, -got.y))
        if rest.length < 1e-6 * diag or (rest.parent is None):
            continue
        worst = max(worst, (got - want).length / diag)
        checked += 1
print("BLENDER_BVH " + json.dumps({"frames": frames, "bones_checked": checked, "worst": worst, "ok": worst < 1e-3}))
