# blender -b --python .ci/blender_pose_compare.py -- FILE.glb OBJ_DIR FPS FRAME [FRAME ...]
# Imports the glb in Blender, evaluates the skinned mesh at the given frames (scene frame = t / FPS * scene fps)
# and compares it with OBJ_DIR/frame_%06d.obj (our own LBS frames). Blender is Z-up: glTF (x, y, z) = (x, z, -y).
# Prints one line per frame: BLENDER_POSE frame max_err/bbox (nearest-vertex distance, order-independent).
import sys, json
import numpy
if not hasattr(numpy, "bool"):
    numpy.bool = bool
import bpy

argv = sys.argv[sys.argv.index("--") + 1:]
path, obj_dir, fps = argv[0], argv[1], float(argv[2])
frames = [int(a) for a in argv[3:]]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
scene = bpy.context.scene
scene_fps = scene.render.fps / scene.render.fps_base
mesh_obj = [o for o in bpy.data.objects if o.type == "MESH"][0]
worst = 0.0
for t in frames:
    f = t / fps * scene_fps
    scene.frame_set(int(f), subframe=f - int(f))
    dg = bpy.context.evaluated_depsgraph_get()
    ev = mesh_obj.evaluated_get(dg)
    m = ev.to_mesh()
    mw = mesh_obj.matrix_world
    got = numpy.array([list(mw @ v.co) for v in m.vertices])
    ev.to_mesh_clear()
    got = numpy.stack([got[:, 0], got[:, 2], -got[:, 1]], axis=1)  # back to glTF Y-up
    want = numpy.array([[float(x) for x in l.split()[1:4]]
                        for l in open(f"{obj_dir}/frame_{t:06d}.obj") if l.startswith("v ")])
    diag = numpy.linalg.norm(want.max(0) - want.min(0))
    d2 = ((got[:, None, :] - want[None, :, :]) ** 2).sum(-1)
    err = max(numpy.sqrt(d2.min(1)).max(), numpy.sqrt(d2.min(0)).max()) / diag
    worst = max(worst, err)
    print(f"BLENDER_POSE frame {t} verts {len(got)}/{len(want)} max_err/bbox {err:.2e}")
print("BLENDER_POSE " + json.dumps({"frames": frames, "worst": worst, "ok": bool(worst < 1e-3)}))
