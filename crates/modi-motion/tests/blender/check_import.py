"""Blender-side check for modi-motion's exports (run by tests/blender_import.rs, needs the `blender` binary).

Usage: blender -b --factory-startup --python check_import.py -- EXPECTED.json
EXPECTED.json: {"files": [{"path": ..., "kind": "bvh"|"gltf", "scale": metres per file unit, "fps": fps,
                 "positions": {joint name: [[x, y, z] per frame]} (metres, Y up),
                 "rest": {joint name: [x, y, z]} (optional: the bind pose's joint positions)}]}
For every file: import it into an empty scene with Blender's own importers, evaluate every frame and print one JSON
line {"path", "max_err_m", "joints"} comparing the world head position of each bone (or empty) named like a joint
with the expected position mapped to Blender's Z-up frame, (x, y, z) -> (x, -z, y); with "rest", also the largest
distance of the armature's rest-pose bone heads from the expected bind pose ("rest_err_m" over "rest_joints").
"""
import builtins
import json
import sys

# Debian's Blender 3.4 runs on Python 3.11, where its BVH importer's open(path, 'rU') fails: drop the 'U'.
_open = builtins.open
builtins.open = lambda file, mode="r", *a, **k: _open(file, mode.replace("U", ""), *a, **k)
# ... and its glTF importer uses `numpy.bool`, removed in NumPy 1.24.
try:
    import numpy

    if "bool" not in numpy.__dict__:
        numpy.bool = bool
except ImportError:
    pass

import bpy
from mathutils import Vector

args = sys.argv[sys.argv.index("--") + 1:]
spec = json.load(open(args[0]))
for f in spec["files"]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(round(f["fps"]))
    scene.render.fps_base = scene.render.fps / f["fps"]
    if f["kind"] == "bvh":
        bpy.ops.import_anim.bvh(filepath=f["path"], global_scale=f["scale"], frame_start=1, use_fps_scale=False,
                                update_scene_fps=False, update_scene_duration=True, rotate_mode="NATIVE",
                                axis_forward="-Z", axis_up="Y")
    else:
        bpy.ops.import_scene.gltf(filepath=f["path"])
    # name -> function returning the world position at the current frame
    getters = {}
    for ob in scene.objects:
        if ob.type == "ARMATURE":
            for pb in ob.pose.bones:
                getters[pb.name] = (lambda ob=ob, pb=pb: ob.matrix_world @ pb.head)
        else:
            getters.setdefault(ob.name, (lambda ob=ob: ob.matrix_world.translation.copy()))
    err, used, missing = 0.0, 0, []
    frames = len(next(iter(f["positions"].values())))
    # glTF animations are imported as actions starting at frame 0 or 1 depending on the importer version: try both
    best = None
    for start in (0, 1):
        err, used, missing = 0.0, 0, []
        for t in range(frames):
            scene.frame_set(start + t)
            for name, traj in f["positions"].items():
                g = getters.get(name)
                if g is None:
                    if t == 0:
                        missing.append(name)
                    continue
                if t == 0:
                    used += 1
                x, y, z = traj[t]
                err = max(err, (g() - Vector((x, -z, y))).length)
        if best is None or err < best[0]:
            best = (err, used, missing, start)
    # the rest (bind) pose Blender built: bone heads in rest position
    rest_err, rest_used = 0.0, 0
    for name, (x, y, z) in f.get("rest", {}).items():
        for ob in scene.objects:
            if ob.type == "ARMATURE" and name in ob.data.bones:
                rest_err = max(rest_err, (ob.matrix_world @ ob.data.bones[name].head_local - Vector((x, -z, y))).length)
                rest_used += 1
    print("MODI_RESULT " + json.dumps({"path": f["path"], "max_err_m": best[0], "joints": best[1],
                                       "missing": best[2], "first_frame": best[3],
                                       "rest_err_m": rest_err, "rest_joints": rest_used}), flush=True)
