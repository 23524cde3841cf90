"""glTF benchmark: rotclean vs gltfpack / gltf-transform on one big LINEAR glb, same run.

    .venv/bin/python bench/gltf.py [--joints 100] [--keys 100000] [--flips 0.01] [--repeat 1]

Generates ``bench/_data/big_<joints>x<keys>.glb`` (about 160 MB for 100 x 100,000: float
rotation outputs plus one shared float input), then runs as subprocesses, measuring wall time
and peak RSS of each (``ru_maxrss`` of a one-child wrapper process):

* ``rotclean clean IN -o OUT`` (fix sign flips only) and ``--resample bezier --fps 60``;
* ``gltfpack -i IN -o OUT -af 0`` and ``gltf-transform resample IN OUT`` when installed
  (``npm install --prefix bench/_data/node gltfpack @gltf-transform/cli``; found on PATH too).

Neither peer fixes sign flips: gltfpack re-quantizes/keeps keys, gltf-transform drops
redundant keys. They are the speed/memory reference for reading and writing the same file.
Prints figures and the ratios the issue's goal is stated in (fix-only wall <= gltfpack's,
peak RSS <= 3x the input size).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DATA = HERE / "_data"
sys.path.insert(0, str(ROOT / "samples"))

_WRAPPER = r"""
import resource, subprocess, sys, time, json
t = time.perf_counter()
r = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
wall = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
print(json.dumps({"rc": r.returncode, "wall": wall, "rss": rss,
                  "err": r.stderr.decode(errors="replace")[-400:]}))
"""


def measure(cmd: list[str]) -> dict:
    """Wall time (s) and peak RSS (bytes) of ``cmd`` run as the only child of a wrapper."""
    out = subprocess.run([sys.executable, "-c", _WRAPPER, *cmd], capture_output=True, text=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if res["rc"] != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({res['rc']}): {res['err']}")
    return res


def make_input(joints: int, keys: int, flips: float) -> Path:
    import synth_gltf
    DATA.mkdir(parents=True, exist_ok=True)
    path = DATA / f"big_{joints}x{keys}_{flips:g}.glb"
    if not path.exists():
        t = time.perf_counter()
        synth_gltf.mocap_chain(path, joints=joints, keys=keys, fps=120.0, rate=flips, seed=11,
                               fast=True)
        print(f"generated {path.name} ({path.stat().st_size / 1e6:.1f} MB) in "
              f"{time.perf_counter() - t:.1f} s")
    return path


def tool(name: str) -> str | None:
    local = DATA / "node" / "node_modules" / ".bin" / name
    return str(local) if local.exists() else shutil.which(name)


def rotclean() -> list[str]:
    exe = shutil.which("rotclean", path=str(ROOT / ".venv" / "bin")) or shutil.which("rotclean")
    return [exe] if exe else [sys.executable, str(ROOT / "cli.py")]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--joints", type=int, default=100)
    ap.add_argument("--keys", type=int, default=100_000)
    ap.add_argument("--flips", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=1, help="runs per command (best is kept)")
    args = ap.parse_args(argv)
    src = make_input(args.joints, args.keys, args.flips)
    size = src.stat().st_size
    out = DATA / "out"
    out.mkdir(exist_ok=True)
    rc = rotclean()
    runs = {
        "rotclean fix": [*rc, "clean", str(src), "-o", str(out / "fix.glb"), "--overwrite"],
        "rotclean bezier 60": [*rc, "clean", str(src), "-o", str(out / "bezier.glb"),
                               "--overwrite", "--resample", "bezier", "--fps", "60"],
    }
    if tool("gltfpack"):
        runs["gltfpack -af 0"] = [tool("gltfpack"), "-i", str(src), "-o", str(out / "pack.glb"),
                                  "-af", "0"]
    if tool("gltf-transform"):
        runs["gltf-transform resample"] = [tool("gltf-transform"), "resample", str(src),
                                           str(out / "resample.glb")]
    print(f"input: {src.name}, {size / 1e6:.1f} MB, {args.joints} joints x {args.keys} keys, "
          f"~{args.flips:.0%} flipped keys")
    res = {}
    for name, cmd in runs.items():
        best = min((measure(cmd) for _ in range(args.repeat)), key=lambda r: r["wall"])
        res[name] = best
        print(f"  {name:26s} wall {best['wall']:7.2f} s   peak RSS {best['rss'] / 1e6:7.0f} MB "
              f"({best['rss'] / size:4.2f}x input)")
    missing = [t for t in ("gltfpack", "gltf-transform") if not tool(t)]
    if missing:
        print(f"  not installed (skipped): {', '.join(missing)}")
    fix = res["rotclean fix"]
    if "gltfpack -af 0" in res:
        print(f"ratio fix-only wall / gltfpack wall: {fix['wall'] / res['gltfpack -af 0']['wall']:.2f}"
              f" (goal <= 1)")
    if "gltf-transform resample" in res:
        print(f"ratio bezier-60 wall / gltf-transform resample wall: "
              f"{res['rotclean bezier 60']['wall'] / res['gltf-transform resample']['wall']:.2f}")
    print(f"ratio fix-only peak RSS / input size: {fix['rss'] / size:.2f} (goal <= 3)")


if __name__ == "__main__":
    main()
