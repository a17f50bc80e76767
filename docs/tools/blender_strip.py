# Render a strip of frames of an animated glb with Blender's Workbench engine (no GPU needed), side view.
#   blender -b --python docs/tools/blender_strip.py -- FILE.glb OUT.png [FRAMES, default 0,12,24,36,48] [AZIMUTH_DEG, default 90]
# The camera looks at the animation's bounding box over all frames from the given azimuth (about +Y from +Z
# toward +X, glTF convention; Blender's Z-up is glTF's Y-up), 10° above the horizontal.
import sys, math
import numpy
if not hasattr(numpy, "bool"):  # Blender 3.4's glTF importer uses the alias that numpy 1.24 removed
    numpy.bool = bool
import bpy
from mathutils import Vector
argv = sys.argv[sys.argv.index("--") + 1:]
path, out = argv[0], argv[1]
frames = [int(f) for f in (argv[2] if len(argv) > 2 else "0,12,24,36,48").split(",")]
az = math.radians(float(argv[3]) if len(argv) > 3 else 90.0)
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
sc = bpy.context.scene
meshes = [o for o in sc.objects if o.type == "MESH"]
lo, hi = Vector((1e30,) * 3), Vector((-1e30,) * 3)
for f in frames:
    sc.frame_set(f)
    dg = bpy.context.evaluated_depsgraph_get()
    for o in meshes:
        e = o.evaluated_get(dg); m = e.to_mesh()
        for v in m.vertices:
            p = e.matrix_world @ v.co
            lo = Vector(map(min, lo, p)); hi = Vector(map(max, hi, p))
        e.to_mesh_clear()
centre, size = (lo + hi) / 2, (hi - lo).length
# glTF +Z → Blender -Y, glTF +X → Blender +X; elevation 10°
el = math.radians(10.0)
d = Vector((math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)))
cam_data = bpy.data.cameras.new("cam"); cam_data.type = "ORTHO"; cam_data.ortho_scale = size * 1.05; cam_data.clip_start = size * 0.01; cam_data.clip_end = size * 10
cam = bpy.data.objects.new("cam", cam_data); sc.collection.objects.link(cam)
cam.location = centre + d * size * 3
cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
sc.camera = cam
# Cycles on the CPU (Workbench and Eevee need an OpenGL context, which a headless machine lacks)
sc.render.engine = "CYCLES"; sc.cycles.device = "CPU"; sc.cycles.samples = 16; sc.cycles.use_denoising = False
sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN")); sc.collection.objects.link(sun)
sun.data.energy = 2.0; sun.rotation_euler = (d * -1).to_track_quat("-Z", "Y").to_euler()
sun.rotation_euler.z += 0.6
world = bpy.data.worlds.new("w"); sc.world = world; world.use_nodes = True
world.node_tree.nodes["Background"].inputs[0].default_value = (0.35, 0.36, 0.4, 1.0)
# one matte colour for the character, so that creases and folds show
mat = bpy.data.materials.new("clay"); mat.use_nodes = True
mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.55, 0.38, 0.25, 1.0)
for o in meshes:
    o.data.materials.clear(); o.data.materials.append(mat)
# a ground plane under the lowest point of the clip
bpy.ops.mesh.primitive_plane_add(size=size * 6, location=(centre.x, centre.y, lo.z))
sc.render.resolution_x, sc.render.resolution_y = 480, 400
sc.render.film_transparent = False
sc.view_settings.view_transform = "Standard"
import os, tempfile
tmp = tempfile.mkdtemp()
paths = []
for f in frames:
    sc.frame_set(f)
    p = os.path.join(tmp, f"f{f:04d}.png"); sc.render.filepath = p
    bpy.ops.render.render(write_still=True); paths.append(p)
imgs = [bpy.data.images.load(p) for p in paths]
w, h = imgs[0].size
strip = bpy.data.images.new("strip", w * len(imgs), h)
px = numpy.zeros((h, w * len(imgs), 4), dtype=numpy.float32)
for i, im in enumerate(imgs):
    a = numpy.array(im.pixels[:], dtype=numpy.float32).reshape(h, w, 4)
    px[:, i * w:(i + 1) * w] = a
strip.pixels = px.ravel()
strip.filepath_raw = out; strip.file_format = "PNG"; strip.save()
print("STRIP", out, "frames", frames)
