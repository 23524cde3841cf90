"""Key reduction benchmark: rotclean ``--reduce`` against gltf-transform and gltfpack, same run.

    .venv/bin/python bench/reduce.py [--assets fox,cesiumman,robotexpressive,raylib_robot,mocap]
    .venv/bin/python bench/reduce.py --big [...]   (bench/reduce_big.py: wall/RSS goal, 10^7 keys)

For every asset (shared glTF assets, plus ``mocap``: the synthetic 12-joint x 2000-key chain
of samples/synth_gltf.py) the peers run as installed by ``npm ci`` (package.json pins them):

* ``gltf-transform resample IN OUT`` (default tolerance 1e-4, per component, greedy),
* ``gltfpack -i IN -o OUT`` (default: 30 fps resampling, int16 rotations).

Each output's rotation playback is measured against the input's (rotclean's evaluator,
``pipeline.core.reduce.playback_error``: rotation angle at every input key time and at 4
points inside every input interval, plus the output's key times; channels matched by
animation and node name; a channel a peer dropped plays its node's static rotation). ``E`` is
the peer's largest error; rotclean then runs ``--reduce E`` and ``--reduce E --cubic`` on the
same input and is measured the same way. Prints one table: rotation keys, rotation bytes
(the rotation samplers' accessors, a shared input counted once), rotation-only bytes (those
no translation/scale/weights sampler uses too), other animation bytes (translation, scale,
weights: rotclean leaves them as they are, the peers resample them as well), file bytes,
largest error, and rotclean's keys and bytes as ratios of the peer's (goal: keys < 1 at an
error <= the peer's, bytes <= 1).
"""
from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "samples"))

import pipeline  # noqa: E402
from pipeline.clean import fix_channel  # noqa: E402
from pipeline.core.reduce import playback_error  # noqa: E402
from pipeline.io.gltf import binary as gb  # noqa: E402

SHARED = ROOT.parent / "shared" / "assets"
ASSETS = {
    "fox": SHARED / "gltf_fox" / "Fox.glb",
    "cesiumman": SHARED / "gltf_cesiumman" / "CesiumMan.glb",
    "robotexpressive": SHARED / "gltf_robotexpressive" / "RobotExpressive.glb",
    "raylib_robot": SHARED / "gltf_raylib_robot" / "robot.glb",
}


def npx(name: str) -> str:
    exe = ROOT / "node_modules" / ".bin" / name
    if not exe.exists():
        raise SystemExit(f"{name} is not installed: run `npm ci` in {ROOT}")
    return str(exe)


def run(cmd):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed: {r.stderr.strip()[-400:]}")


def _doc(path):
    from pipeline.io.gltf.reader import open_gltf
    doc, buffers, _, _ = open_gltf(Path(path), mapped=False)
    return doc


def _node_name(doc, target: str) -> str:
    return target.split('(node "', 1)[1].rstrip('")') if '(node "' in target else target


def _rotation_key(doc, ch):
    a = ch.key[0] if isinstance(ch.key, tuple) else None
    name = (doc["animations"][a].get("name") or str(a)) if a is not None else ""
    return name, _node_name(doc, ch.target)


def rotation_stats(path):
    """(rotation keys, rotation accessor bytes, rotation-only bytes, other animation bytes,
    file bytes) of a glTF file: rotation bytes count every accessor a rotation sampler uses
    (a shared one once), rotation-only bytes those no other sampler uses (what the rotations
    cost the file on their own), other animation bytes the accessors of translation, scale
    and weights samplers (which rotclean leaves alone and glTF-Transform resamples too)."""
    doc = _doc(path)
    asset = pipeline.read(path)
    keys = sum(c.num_keys for c in asset.channels)
    rot, other = set(), set()
    for anim in doc.get("animations") or []:
        for ch in anim.get("channels") or []:
            s = anim["samplers"][ch["sampler"]]
            is_rot = (ch.get("target") or {}).get("path") == "rotation"
            (rot if is_rot else other).update((s["input"], s["output"]))

    def nbytes(accs):
        return sum(doc["accessors"][i]["count"] * gb.NUM_COMPONENTS[doc["accessors"][i]["type"]]
                   * gb.DTYPES[doc["accessors"][i]["componentType"]].itemsize for i in accs)
    return keys, nbytes(rot), nbytes(rot - other), nbytes(other), Path(path).stat().st_size


def _track(ch):
    return dict(times=ch.times, values=ch.values, interpolation=ch.interpolation,
                representation=ch.representation, order=ch.order,
                in_tangents=ch.in_tangents, out_tangents=ch.out_tangents)


def max_error(src, out) -> float:
    """Largest rotation playback error (radians) of ``out`` against ``src`` (see module)."""
    a, b = pipeline.read(src), pipeline.read(out)
    da, db = _doc(src), _doc(out)
    theirs = {_rotation_key(db, c): c for c in b.channels}
    nodes = {n.get("name"): n for n in db.get("nodes") or []}
    worst = 0.0
    for c in a.channels:
        ref, _ = fix_channel(c)
        k = _rotation_key(da, c)
        if k in theirs:
            got = _track(theirs[k])
        else:      # dropped: the node's own rotation plays
            rot = (nodes.get(k[1]) or {}).get("rotation", [0.0, 0.0, 0.0, 1.0])
            got = dict(times=ref.times[:1], values=np.array([rot], float))
        worst = max(worst, playback_error(_track(ref), got))
    return worst


def bench(name, src, tmp: Path):
    rows = []
    kin, *sizes = rotation_stats(src)
    rows.append((name, "input", kin, *sizes, 0.0, ""))
    peers = {
        "gltf-transform resample": lambda o: run([npx("gltf-transform"), "resample", src, o]),
        "gltfpack": lambda o: run([npx("gltfpack"), "-i", src, "-o", o]),
    }
    for label, fn in peers.items():
        out = tmp / f"{name}_{label.split()[0]}.glb"
        fn(out)
        e = max_error(src, out)
        k, b, *sizes = rotation_stats(out)
        rows.append((name, label, k, b, *sizes, math.degrees(e), ""))
        tol = f"{max(e, 1e-9)!r}rad"
        for cubic in (False, True):
            ours = tmp / f"{name}_rotclean_{label.split()[0]}_{int(cubic)}.glb"
            pipeline.clean_file(src, ours, overwrite=True, reduce=tol, cubic=cubic)
            eo = max_error(src, ours)
            ko, bo, *sizes_o = rotation_stats(ours)
            what = f"rotclean --reduce E{' --cubic' if cubic else ''}"
            rows.append((name, what, ko, bo, *sizes_o, math.degrees(eo),
                         f"E={math.degrees(e):.3g}deg ({label.split()[0]}); keys x{ko / k:.2f}"
                         f", rot bytes x{bo / b:.2f}, rot-only x{sizes_o[0] / sizes[0]:.2f}"))
    return rows


def main():
    if "--big" in sys.argv[1:]:           # issue 12's wall/memory goal: bench/reduce_big.py
        sys.path.insert(0, str(HERE))
        import reduce_big
        return reduce_big.main(sys.argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", default=",".join([*ASSETS, "mocap"]))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name in args.assets.split(","):
            if name == "mocap":
                import synth_gltf
                src = synth_gltf.mocap_chain(tmp / "mocap_chain.glb")
            else:
                src = ASSETS[name]
                if not src.exists():
                    raise SystemExit(f"missing shared asset {src}")
            rows.extend(bench(name, src, tmp))
            print(f"{name}: done", file=sys.stderr)
    head = ("asset", "tool", "rot keys", "rot bytes", "rot-only bytes", "other anim bytes",
            "file bytes", "max err deg", "vs peer")
    table = [head] + [(*r[:2], *map(str, r[2:7]), f"{r[7]:.4g}", r[8]) for r in rows]
    w = [max(len(r[i]) for r in table) for i in range(len(head))]
    print("| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(head)) + " |")
    print("|" + "|".join("-" * (x + 2) for x in w) + "|")
    for r in table[1:]:
        print("| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |")


if __name__ == "__main__":
    if shutil.which("node") is None:
        raise SystemExit("node is not installed")
    main()
