"""Flips in Blender's own exports, before and after the rotclean hooks (figures for the README).

Runs tests/blender/scene.py (the 5-object test scene: 2 quaternion spinners, 1 Euler wheel,
a 3-bone rig, every rotation crossing 180 deg) in Blender's Python (.venv-blender, ``make
blender-venv``) with the hooks enabled and the raw exports kept, and prints per export the
sign flips / Euler jumps rotclean inspect finds in Blender's file and in the hooked one, the
exit code and wall time of the Blender process, and for CUBICSPLINE how far the clean moves
the playback inside and outside the segments that cross a flip.

    .venv/bin/python bench/blender_flips.py
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import pipeline  # noqa: E402
from pipeline.core.sampling import sample_cubicspline  # noqa: E402

BLENDER_PY = os.environ.get("ROTCLEAN_BLENDER_PYTHON", str(ROOT / ".venv-blender" / "bin" / "python"))
ALL = ["sampled.glb", "separate.gltf", "cubic.glb", "trs.usda", "orient.usda"]


def counts(path):
    rep = pipeline.inspect(path)
    c = [ch.counts() for ch in rep.channels]
    return sum(x["sign_flips"] for x in c), sum(x["euler_jumps"] for x in c)


def angle_deg(a, b):
    d = np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    return np.degrees(4 * np.arcsin(np.clip(d / 2, 0, 1)))


def cubic_change(raw, clean, fps=240):
    kept, changed = 0.0, []
    cc = {ch.target: ch for ch in pipeline.read(clean).channels}
    for ch in pipeline.read(raw).channels:
        t = np.arange(ch.times[0], ch.times[-1], 1.0 / fps)
        c = cc[ch.target]
        qa = sample_cubicspline(ch.times, ch.in_tangents, ch.values, ch.out_tangents, t)
        qb = sample_cubicspline(c.times, c.in_tangents, c.values, c.out_tangents, t)
        seg = np.clip(np.searchsorted(ch.times, t, side="right") - 1, 0, len(ch.times) - 2)
        flip = (np.einsum("ij,ij->i", ch.values[:-1], ch.values[1:]) < 0)[seg]
        d = angle_deg(qa, qb)
        kept = max(kept, float(d[~flip].max()))
        changed.append(float(d[flip].max()))
    return kept, min(changed), max(changed)


def main():
    tmp = Path(tempfile.mkdtemp(prefix="rotclean-blender-"))
    addons = tmp / "scripts" / "addons"
    addons.mkdir(parents=True)
    for hook in ("blender_gltf_hook.py", "blender_usd_hook.py"):
        shutil.copy(ROOT / "samples" / "hooks" / hook, addons)
    job = {"out": str(tmp / "out"), "hooks": True, "keep_raw": True, "exports": ALL,
           "result": str(tmp / "r.json")}
    (tmp / "job.json").write_text(json.dumps(job))
    env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp / "scripts"),
           "BLENDER_USER_CONFIG": str(tmp / "config")}
    t0 = time.perf_counter()
    proc = subprocess.run([BLENDER_PY, str(ROOT / "tests" / "blender" / "scene.py"), "export",
                           str(tmp / "job.json")], capture_output=True, text=True, timeout=600,
                          env=env)
    wall = time.perf_counter() - t0
    print(f"bpy process: exit {proc.returncode} after {wall:.1f} s (hooks on, background mode)")
    if proc.returncode:
        print(proc.stdout[-3000:], proc.stderr[-3000:])
        return 1
    res = json.loads((tmp / "r.json").read_text())
    print(f"pxr in Blender: {'.'.join(map(str, res['pxr']['pxr_version']))} from "
          f"{res['pxr']['pxr_file']}; usd-core installed: {res['pxr']['usd_core']}")
    print(f"{'export':<16}{'Blender: flips':>16}{'Euler jumps':>13}{'hooked: flips':>15}{'Euler jumps':>13}")
    for name in ALL:
        out = Path(res["files"][name]["path"])
        raw = out.parent / "raw" / out.name
        (fr, er), (fc, ec) = counts(raw), counts(out)
        print(f"{name:<16}{fr:>16}{er:>13}{fc:>15}{ec:>13}")
    out = Path(res["files"]["cubic.glb"]["path"])
    kept, lo, hi = cubic_change(out.parent / "raw" / out.name, out)
    print(f"CUBICSPLINE playback (glTF spec, 240 Hz), clean vs Blender's file: segments crossing "
          f"a flip change by {lo:.1f}-{hi:.1f} deg; every other segment by at most {kept:.2g} deg")
    shutil.rmtree(tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
