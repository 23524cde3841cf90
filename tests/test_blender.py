"""The Blender hooks in a real Blender: ``bpy`` (pinned in .venv-blender, its own venv since
the wheel pins numpy < 2) runs tests/blender/scene.py in a subprocess with a timeout (a hang
is a failure). The add-ons are enabled through the add-on machinery (``addon_utils.enable``
from a user scripts folder), the exports are checked here with usd-core and the CLI, and
re-imported into Blender to compare rotations with the scene at every frame.

``make test`` creates .venv-blender (``make blender-venv``); these tests fail, never skip,
when it or ``bpy`` is missing. ``ROTCLEAN_BLENDER_PYTHON`` points them at another Python
that has ``bpy`` and rotclean (without usd-core).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pipeline

from conftest import ROOT

BLENDER_PY = os.environ.get("ROTCLEAN_BLENDER_PYTHON", str(ROOT / ".venv-blender" / "bin" / "python"))
SCENE = ROOT / "tests" / "blender" / "scene.py"
HOOKS = ROOT / "samples" / "hooks"
TIMEOUT = 600        # seconds per Blender process; a hang at exit fails the test
ALL = ["sampled.glb", "separate.gltf", "cubic.glb", "trs.usda", "orient.usda"]
MAX_DEG = 0.001


def _blender(tmp, cmd, job):
    """Run scene.py in Blender's Python; returns (result dict, completed process)."""
    if not os.path.exists(BLENDER_PY):
        pytest.fail(f"{BLENDER_PY} not found: run `make blender-venv` (bpy in .venv-blender) "
                    f"or set ROTCLEAN_BLENDER_PYTHON")
    tmp.mkdir(parents=True, exist_ok=True)
    addons = tmp / "scripts" / "addons"          # where "Install from Disk..." puts add-ons
    addons.mkdir(parents=True, exist_ok=True)
    for hook in ("blender_gltf_hook.py", "blender_usd_hook.py"):
        shutil.copy(HOOKS / hook, addons / hook)
    job = {**job, "result": str(tmp / f"{cmd}.json")}
    (tmp / f"{cmd}_job.json").write_text(json.dumps(job))
    env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp / "scripts"),
           "BLENDER_USER_CONFIG": str(tmp / "config")}
    env.pop("PYTHONPATH", None)
    try:
        proc = subprocess.run([BLENDER_PY, str(SCENE), cmd, str(tmp / f"{cmd}_job.json")],
                              capture_output=True, text=True, timeout=TIMEOUT, env=env,
                              cwd=tmp)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"Blender did not exit within {TIMEOUT}s ({cmd}): {exc.stdout!r:.2000}")
    assert proc.returncode == 0, (f"Blender exited {proc.returncode} ({cmd})\n"
                                  f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return json.loads((tmp / f"{cmd}.json").read_text()), proc


@pytest.fixture(scope="module")
def hooked(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hooked")
    res, proc = _blender(tmp, "export", {"out": str(tmp / "out"), "hooks": True, "exports": ALL,
                                         "keep_raw": True})
    return tmp, res, proc


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plain")
    res, proc = _blender(tmp, "export", {"out": str(tmp / "out"), "hooks": False, "exports": ALL})
    return tmp, res, proc


def _problems(path):
    rep = pipeline.inspect(path)
    return sum(ch.counts()["sign_flips"] + ch.counts()["euler_jumps"] for ch in rep.channels)


def _check_cli(path):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), "check", str(path)],
                          capture_output=True, text=True, timeout=120)


def _angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    return np.degrees(4 * np.arcsin(np.clip(d / 2, 0, 1)))


# ---------------------------------------------------------------------------- the scene
def test_blender_own_exports_carry_flips(plain):
    """Without the hooks, every export of the scene has flips (the defect the hooks fix)."""
    _, res, _ = plain
    counts = {name: _problems(f["path"]) for name, f in res["files"].items()}
    assert all(n > 0 for n in counts.values()), counts
    assert res["enabled"] == []


def test_exports_with_the_hooks_have_no_flips_and_pass_check(hooked):
    tmp, res, proc = hooked
    assert sorted(res["enabled"]) == ["blender_gltf_hook", "blender_usd_hook"]
    assert set(res["files"]) == set(ALL)
    for name, f in res["files"].items():
        assert f["result"] == ["FINISHED"], name
        assert _problems(f["path"]) == 0, name
        cli = _check_cli(f["path"])
        assert cli.returncode == 0, (name, cli.stdout, cli.stderr)
    # what the hooks cleaned is on stdout, where Blender shows it
    for name in ALL:
        assert f"rotclean: {name}: " in proc.stdout, (name, proc.stdout[-3000:])
    assert "rotclean: error" not in proc.stdout


def test_blender_runs_on_its_own_pxr(hooked):
    _, res, proc = hooked
    pxr = res["pxr"]
    assert pxr["usd_core"] is None                   # no usd-core in Blender's environment
    bundled = os.path.join(pxr["bpy_dir"], "python", "")  # bpy/4.5/python/lib/.../pxr
    assert pxr["pxr_file"] is not None and pxr["pxr_file"].startswith(bundled), pxr
    assert tuple(pxr["pxr_version"]) >= (0, 25, 2)
    v = pxr["pxr_version"]
    assert f"USD export hook registered (pxr {v[1]}.{v[2]:02d} from {pxr['bpy_dir']}" in proc.stdout


def _raw(res, name):
    """The export as Blender wrote it, before the hook cleaned it (scene.py keep_raw)."""
    path = Path(res["files"][name]["path"])
    return path.parent / "raw" / path.name


def test_hooks_touch_only_rotations_usd(hooked):
    from pxr import Usd
    rot = ("xformOp:orient", "xformOp:rotateXYZ", "rotations")
    for name in ("trs.usda", "orient.usda"):
        a = Usd.Stage.Open(str(_raw(hooked[1], name)))
        b = Usd.Stage.Open(hooked[1]["files"][name]["path"])
        assert _problems(_raw(hooked[1], name)) > 0
        pa = [p.GetPath() for p in a.Traverse()]
        assert pa == [p.GetPath() for p in b.Traverse()]
        compared = 0
        for path in pa:
            pb = b.GetPrimAtPath(path)
            for attr in a.GetPrimAtPath(path).GetAttributes():
                other = pb.GetAttribute(attr.GetName())
                assert other, (path, attr.GetName())
                if attr.GetName() in rot:
                    continue
                times = attr.GetTimeSamples()
                assert times == other.GetTimeSamples(), (path, attr.GetName())
                for t in times or [Usd.TimeCode.Default()]:
                    assert attr.Get(t) == other.Get(t), (path, attr.GetName(), t)
                compared += 1
        assert compared > 20


def test_hooks_touch_only_rotations_gltf(hooked):
    import pygltflib
    for name in ("sampled.glb", "separate.gltf", "cubic.glb"):
        assert _problems(_raw(hooked[1], name)) > 0
        a = pygltflib.GLTF2.load(str(_raw(hooked[1], name)))
        b = pygltflib.GLTF2.load(hooked[1]["files"][name]["path"])
        da, db = json.loads(a.to_json()), json.loads(b.to_json())
        for key in ("nodes", "meshes", "skins", "scenes", "materials"):
            assert da.get(key) == db.get(key), (name, key)
        rot_outputs = {b_s.output for anim in b.animations for ch in anim.channels
                       if ch.target.path == "rotation"
                       for b_s in [anim.samplers[ch.sampler]]}
        others = [i for i in range(len(a.accessors)) if i not in rot_outputs]
        assert others and rot_outputs
        for i in others:
            assert _accessor_bytes(a, i) == _accessor_bytes(b, i), (name, i)


def _accessor_bytes(g, i):
    acc = g.accessors[i]
    view = g.bufferViews[acc.bufferView]
    buf = g.buffers[view.buffer]
    data = g.binary_blob() if buf.uri is None else (Path(g._path) / buf.uri).read_bytes()
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    return bytes(data[start:(view.byteOffset or 0) + view.byteLength])


# ---------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", ["sampled.glb", "separate.gltf", "trs.usda", "orient.usda"])
def test_reimported_clean_file_plays_the_scene_at_every_frame(hooked, name, tmp_path):
    _, res, _ = hooked
    imp, _ = _blender(tmp_path, "import", {"file": res["files"][name]["path"]})
    assert imp["pxr"]["usd_core"] is None
    scene = res["scene"]
    assert {"Spin", "Tumble", "Wheel", "bone:Root", "bone:Mid", "bone:Tip"} <= set(scene)
    for key, q in scene.items():
        assert key in imp["scene"], (name, key, sorted(imp["scene"]))
        assert len(imp["scene"][key]) == len(q) == 48
        worst = _angle_deg(q, imp["scene"][key]).max()
        assert worst < MAX_DEG, (name, key, worst)


def _cubic_playback(path, fps=240):
    """Per channel: the file's CUBICSPLINE played as the glTF spec says (Hermite on the
    components, then normalized) at ``fps``, and which samples lie in a segment whose keys
    have a negative dot (a flip) in this file."""
    from pipeline.core.sampling import sample_cubicspline
    out = {}
    for ch in pipeline.read(path).channels:
        assert ch.interpolation == "CUBICSPLINE"
        t = np.arange(ch.times[0], ch.times[-1], 1.0 / fps)
        q = sample_cubicspline(ch.times, ch.in_tangents, ch.values, ch.out_tangents, t)
        seg = np.clip(np.searchsorted(ch.times, t, side="right") - 1, 0, len(ch.times) - 2)
        flip = np.einsum("ij,ij->i", ch.values[:-1], ch.values[1:]) < 0
        out[ch.target] = (q, flip[seg])
    return out


def test_cubicspline_clean_changes_only_the_segments_that_cross_a_flip(hooked):
    """Blender's cubic export forces w >= 0 per key, so the segment that crosses a flip is
    a Hermite arc from q to nearly -q: 177-180 deg off. The clean changes exactly those
    segments (they were the defect) and plays every other one as before."""
    raw = _cubic_playback(_raw(hooked[1], "cubic.glb"))
    clean = _cubic_playback(hooked[1]["files"]["cubic.glb"]["path"])
    assert raw.keys() == clean.keys() and len(raw) == 6
    worst_kept, worst_changed = 0.0, []
    for target, (q_raw, in_flip) in raw.items():
        d = _angle_deg(q_raw, clean[target][0])
        assert in_flip.any() and not clean[target][1].any(), target
        worst_kept = max(worst_kept, d[~in_flip].max())
        worst_changed.append(d[in_flip].max())
    assert worst_kept < MAX_DEG
    assert min(worst_changed) > 170.0, worst_changed


# ---------------------------------------------------------------------------- exit paths
def test_background_fallback_cleans_at_exit_and_exits(tmp_path):
    """An exporter without post_export_hook: the callback schedules no timer in background
    mode (bpy 4.5 hangs at exit on one) and the file is cleaned at interpreter exit."""
    res, proc = _blender(tmp_path, "export", {"out": str(tmp_path / "out"), "hooks": True,
                                              "exports": ["sampled.glb"],
                                              "drop_post_export_hook": True})
    path = res["files"]["sampled.glb"]["path"]
    assert "will be cleaned when Blender exits" in proc.stdout
    assert proc.stdout.index("scene.py: export done") < proc.stdout.index(
        "rotclean: sampled.glb: ")                  # cleaned after the script, at exit
    assert _problems(path) == 0 and _check_cli(path).returncode == 0


# ---------------------------------------------------------------------------- newer USD
def test_splines_on_blenders_usd_are_reported_not_a_failure(tmp_path):
    """A rotation spline (written here by usd-core 26.11): on Blender's pxr rotclean still
    reports it as unsupported, and asking for spline support names both versions."""
    from pxr import Usd, UsdGeom, Ts
    path = tmp_path / "spline.usda"
    stage = Usd.Stage.CreateNew(str(path))
    attr = UsdGeom.Xform.Define(stage, "/X").AddRotateZOp().GetAttr()
    spline = Ts.Spline("float")
    for t, v in ((0, 0.0), (10, 270.0)):
        spline.SetKnot(Ts.Knot(typeName="float", time=t, value=v))
    attr.SetSpline(spline)
    stage.Save()
    res, _ = _blender(tmp_path / "b", "inspect", {"file": str(path)})
    rep = res["report"]
    assert rep["status"] == "ok", rep
    (row,) = rep["channels"]
    assert row["target"] == "</X.xformOp:rotateZ>" and row["unsupported"] == 1, row
    v = res["pxr"]["pxr_version"]
    if tuple(v) < (0, 25, 5):
        assert "25.05" in res["require_splines"] and f"{v[1]}.{v[2]:02d}" in res["require_splines"]
    else:
        assert res["require_splines"] is None
