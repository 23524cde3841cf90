"""Length tolerance vs one angle for every joint (issue 13), measured in the same run.

    python bench/world.py [--tol 1mm] [--plot docs/world_error.png] [FILE ...]

For each file: ``--reduce LENGTH`` through :func:`pipeline.world.reduce_world` (per-joint
budgets from the shells, verified on the skinned poses), then the largest single angle whose
reduction of every channel keeps the same bound (bisection, each step verified the same way).
Prints keys in/out and the largest vertex displacement of both, and their key ratio. With
``--plot``: the largest vertex displacement over time of the first file for both, against
the bound.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import pipeline
from pipeline import world

ASSETS = ROOT.parent / "shared" / "assets"
DEFAULT = [ASSETS / "gltf_cesiumman" / "CesiumMan.glb", ASSETS / "gltf_fox" / "Fox.glb",
           ASSETS / "usdz_usdwg_RiggedSimple" / "RiggedSimple.usdz",
           ASSETS / "gltf_raylib_robot" / "robot.glb"]


def single_angle(rig, L, steps=16, scan=12):
    """The single angle (all channels) within L with the fewest keys: bisection for the
    largest passing angle, then (the error is not monotone in the angle) a scan of ``scan``
    angles from 0.8x to 2.5x of it; returns (angle, channels, errors) of the fewest keys."""
    red = world.default_reducer()

    def trial(th):
        o = world._share_times(rig, {k: red(ch, th) for k, ch in rig.channels.items()})
        return o, world.world_errors(rig, o)
    lo, hi = 0.0, 0.2
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if trial(mid)[1]["max"] <= L:
            lo = mid
        else:
            hi = mid
    o, e = trial(lo)
    best = (sum(c.num_keys for c in o.values()), lo, o, e)
    for th in lo * np.geomspace(0.8, 2.5, scan):
        o, e = trial(th)
        k = sum(c.num_keys for c in o.values())
        if e["max"] <= L and k < best[0]:
            best = (k, th, o, e)
    return best[1:]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--tol", default="1mm")
    ap.add_argument("--plot", type=Path)
    args = ap.parse_args(argv)
    files = args.files or DEFAULT
    print(f"tolerance {args.tol}: keys kept and largest vertex displacement, length budget "
          f"vs the single angle with the same bound")
    print(f"{'file':24} {'keys in':>8} {'length':>8} {'moved':>9} {'angle':>10} {'keys':>8} "
          f"{'moved':>9} {'ratio':>6} {'time':>6}")
    first = None
    for f in files:
        t0 = time.perf_counter()
        asset = pipeline.read(f)
        rig = world.load_rig(f, asset)
        chans, rep = world.reduce_world(asset, args.tol, rig=rig)
        el = time.perf_counter() - t0
        L = rep["tolerance"]
        th, o, e = single_angle(rig, L)
        ks = sum(c.num_keys for c in o.values())
        mm = 1000 * rig.meters_per_unit
        print(f"{f.name:24} {rep['keys_in']:8d} {rep['keys_out']:8d} "
              f"{rep['world_error'] * mm:7.4f}mm {math.degrees(th):9.5f}° {ks:8d} "
              f"{e['max'] * mm:7.4f}mm {rep['keys_out'] / ks:6.3f} {el:5.1f}s")
        if first is None:
            new = {c.key: c for c in chans}
            first = (f, rig, world.world_errors(rig, new), e, rep, ks, th)
    if args.plot:
        plot(args.plot, *first)


def plot(path, f, rig, e_len, e_ang, rep, ks, th):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    mm = 1000 * rig.meters_per_unit
    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=110)
    c = 0
    t = e_len["times"][c]
    ax.plot(t, e_ang["series"][c] * mm, color="#c55", lw=1.2,
            label=f"one angle for every joint ({math.degrees(th):.4f}°): {ks} keys")
    ax.plot(t, e_len["series"][c] * mm, color="#25a", lw=1.2,
            label=f"--reduce {rep['tolerance_m'] * 1000:g}mm (per-joint budgets): "
                  f"{rep['keys_out']} keys")
    ax.axhline(rep["tolerance"] * mm, color="k", lw=0.8, ls="--", label="bound")
    ax.set_xlabel("time (s): every input key and interval midpoint")
    ax.set_ylabel("largest vertex\ndisplacement (mm)")
    ax.set_title(f"{f.name}: {rig.num_points} skinned vertices, {len(rig.channels)} rotation "
                 f"channels, {rep['keys_in']} keys in", fontsize=10)
    ax.set_ylim(0, rep["tolerance"] * mm * 1.25)
    ax.legend(fontsize=8, loc="upper right", framealpha=0.9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
