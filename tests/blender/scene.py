"""Runs INSIDE Blender (``bpy`` as a module, .venv-blender): build a rig and objects whose
rotations cross 180 degrees, export or import, and write what happened as JSON.

    python scene.py export JOB.json     # JOB: {"out": dir, "hooks": bool, "exports": [...]}
    python scene.py import JOB.json     # JOB: {"file": path, "out": result.json}

tests/test_blender.py runs it in a subprocess with a timeout (a hang is a failure).
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import bpy
import addon_utils
from mathutils import Euler, Quaternion, Vector

FRAMES = range(1, 49)
#: quaternion-mode objects: name -> (axis, total angle in degrees, key every n frames)
SPINNERS = {"Spin": ((0, 1, 0), 720.0, 8), "Tumble": ((1, 2, 3), 600.0, 6)}
#: pose bones: name -> (parent, axis, total angle, key step)
BONES = {"Root": (None, (0, 0, 1), 540.0, 6), "Mid": ("Root", (1, 0, 0), 400.0, 8),
         "Tip": ("Mid", (1, 1, 0), 300.0, 4)}


def _key_quaternion(target, axis, total, step, path="rotation_quaternion"):
    target.rotation_mode = "QUATERNION"
    axis = Vector(axis).normalized()
    last = FRAMES[-1]
    frames = list(range(FRAMES[0], last + 1, step))
    if frames[-1] != last:
        frames.append(last)
    prev = None
    for f in frames:
        q = Quaternion(axis, math.radians(total * (f - FRAMES[0]) / (last - FRAMES[0])))
        if prev is not None and prev.dot(q) < 0:  # keep the F-curves continuous (as animators key)
            q.negate()
        target.rotation_quaternion = q
        target.keyframe_insert(path, frame=f)
        prev = q.copy()


def build_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    scene.render.fps = 24
    col = scene.collection
    for name, (axis, total, step) in SPINNERS.items():
        ob = bpy.data.objects.new(name, None)
        col.objects.link(ob)
        ob.location = (len(col.objects) * 2.0, 0, 0)
        _key_quaternion(ob, axis, total, step)
    wheel = bpy.data.objects.new("Wheel", None)          # Euler XYZ, Z past 180 degrees
    col.objects.link(wheel)
    wheel.location = (-3.0, 1.0, 0.5)
    wheel.rotation_mode = "XYZ"
    for f in range(FRAMES[0], FRAMES[-1] + 1, 8):
        wheel.rotation_euler = Euler((math.radians(20), 0, math.radians(500 * (f - 1) / 47)))
        wheel.keyframe_insert("rotation_euler", frame=f)

    arm = bpy.data.armatures.new("RigData")
    rig = bpy.data.objects.new("Rig", arm)
    col.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    for i, (name, (parent, *_)) in enumerate(BONES.items()):
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = (0, 0, float(i)), (0, 0, float(i + 1))
        if parent:
            eb.parent = arm.edit_bones[parent]
            eb.use_connect = True
    bpy.ops.object.mode_set(mode="OBJECT")
    # a skinned column so that the rig exports as a glTF skin and a UsdSkel binding
    mesh = bpy.data.meshes.new("BodyMesh")
    verts = [(x, y, z * 0.5) for z in range(7) for x, y in ((-.2, -.2), (.2, -.2), (.2, .2), (-.2, .2))]
    faces = [(4 * k + a, 4 * k + (a + 1) % 4, 4 * (k + 1) + (a + 1) % 4, 4 * (k + 1) + a)
             for k in range(6) for a in range(4)]
    mesh.from_pydata(verts, [], faces)
    body = bpy.data.objects.new("Body", mesh)
    col.objects.link(body)
    body.parent = rig
    groups = {n: body.vertex_groups.new(name=n) for n in BONES}
    for v in mesh.vertices:
        name = list(BONES)[min(int(v.co.z), len(BONES) - 1)]
        groups[name].add([v.index], 1.0, "REPLACE")
    body.modifiers.new("Armature", "ARMATURE").object = rig
    for name, (_, axis, total, step) in BONES.items():
        _key_quaternion(rig.pose.bones[name], axis, total, step)
    return scene


def sample_rotations(scene):
    """World rotation (x, y, z, w) of every object and pose bone (``bone:<name>``: the USD
    importer names the armature after its data) at every frame."""
    out = {}
    for f in FRAMES:
        scene.frame_set(f)
        for ob in scene.objects:
            m = ob.matrix_world
            out.setdefault(ob.name, []).append(_xyzw(m.to_quaternion()))
            if ob.type == "ARMATURE":
                for pb in ob.pose.bones:
                    q = (m @ pb.matrix).to_quaternion()
                    out.setdefault(f"bone:{pb.name}", []).append(_xyzw(q))
    return out


def _xyzw(q):
    q = q.normalized()
    return [q.x, q.y, q.z, q.w]


def pxr_info():
    """Which pxr is imported (if any) and whether another one is installed beside bpy."""
    import importlib.metadata
    mod = sys.modules.get("pxr")
    try:
        usd_core = importlib.metadata.version("usd-core")
    except importlib.metadata.PackageNotFoundError:
        usd_core = None
    info = {"bpy_dir": bpy.utils.resource_path("LOCAL"), "usd_core": usd_core,
            "pxr_file": getattr(mod, "__file__", None)}
    if mod is not None:
        from pxr import Usd
        info["pxr_version"] = list(Usd.GetVersion())
    return info


def _keep_raw_copies():
    """Wrap the hooks' clean steps to save the export as it was before the clean, under the
    same name in a ``raw/`` folder beside it: the glTF files as written, the USD stage's
    root layer as the hook received it."""
    import shutil
    gltf_hook = sys.modules["blender_gltf_hook"]
    usd_hook = sys.modules["blender_usd_hook"]
    clean_gltf, clean_usd = gltf_hook.clean_exported_file, usd_hook.clean_export_stage

    def gltf_raw(path, **kw):
        p = Path(path)
        (p.parent / "raw").mkdir(exist_ok=True)
        for f in [p] + ([p.with_suffix(".bin")] if p.suffix == ".gltf" else []):
            shutil.copy(f, p.parent / "raw" / f.name)
        return clean_gltf(path, **kw)

    def usd_raw(stage, **kw):
        p = Path(stage.GetRootLayer().realPath)
        (p.parent / "raw").mkdir(exist_ok=True)
        stage.GetRootLayer().Export(str(p.parent / "raw" / p.name))
        return clean_usd(stage, **kw)

    gltf_hook.clean_exported_file = gltf_raw
    usd_hook.clean_export_stage = usd_raw


EXPORTS = {
    "sampled.glb": lambda p: bpy.ops.export_scene.gltf(filepath=p, export_format="GLB"),
    "separate.gltf": lambda p: bpy.ops.export_scene.gltf(filepath=p, export_format="GLTF_SEPARATE"),
    "cubic.glb": lambda p: bpy.ops.export_scene.gltf(filepath=p, export_format="GLB",
                                                     export_force_sampling=False),
    "trs.usda": lambda p: bpy.ops.wm.usd_export(filepath=p, export_animation=True,
                                                 xform_op_mode="TRS"),
    "orient.usda": lambda p: bpy.ops.wm.usd_export(filepath=p, export_animation=True,
                                                    xform_op_mode="TOS"),
}


def export(job):
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    scene = build_scene()      # factory settings first: they reset the preferences' add-ons
    if job.get("hooks"):
        for name in ("blender_gltf_hook", "blender_usd_hook"):
            mod = addon_utils.enable(name, default_set=True, handle_error=None)
            assert mod is not None, f"add-on {name} did not enable"
        if job.get("keep_raw"):               # a copy of what Blender wrote, before the clean
            _keep_raw_copies()
        if job.get("drop_post_export_hook"):   # behave like an exporter without post_export_hook
            del sys.modules["blender_gltf_hook"].glTF2ExportUserExtension
    enabled_now = [a for a in bpy.context.preferences.addons.keys() if a.startswith("blender_")]
    result = {"files": {}, "enabled": enabled_now, "scene": sample_rotations(scene)}
    for name in job["exports"]:
        path = str(out / name)
        res = EXPORTS[name](path)
        result["files"][name] = {"path": path, "result": sorted(res)}
    result["pxr"] = pxr_info()
    Path(job["result"]).write_text(json.dumps(result))
    print("scene.py: export done", flush=True)


def import_(job):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    path = job["file"]
    if path.endswith((".glb", ".gltf")):
        bpy.ops.import_scene.gltf(filepath=path)
        # the importer plays the first glTF animation and stashes the others (one per object
        # here) in muted NLA tracks: play each object's own
        for ob in bpy.context.scene.objects:
            ad = ob.animation_data
            if ad is not None and ad.action is None and ad.nla_tracks:
                action = ad.nla_tracks[0].strips[0].action
                ad.action = action
                if getattr(ad, "action_slot", "") is None and action.slots:
                    ad.action_slot = action.slots[0]
    else:
        bpy.ops.wm.usd_import(filepath=path, merge_parent_xform=False)
    scene = bpy.context.scene
    result = {"scene": sample_rotations(scene), "pxr": pxr_info()}
    Path(job["result"]).write_text(json.dumps(result))
    print("scene.py: import done", flush=True)


def inspect(job):
    """rotclean on Blender's pxr: inspect a file, and what a newer-USD feature says."""
    import pipeline
    from pipeline.io import usd_version
    rep = pipeline.inspect(job["file"])
    try:
        usd_version.require("splines")
        splines = None
    except pipeline.RotcleanError as exc:
        splines = str(exc)
    result = {"report": json.loads(rep.to_json()), "require_splines": splines,
              "pxr": pxr_info()}
    Path(job["result"]).write_text(json.dumps(result))


if __name__ == "__main__":
    cmd, job_file = sys.argv[1], sys.argv[2]
    job = json.loads(Path(job_file).read_text())
    {"export": export, "import": import_, "inspect": inspect}[cmd](job)
