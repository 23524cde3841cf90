"""glTF benchmark: rotclean vs gltfpack / gltf-transform on one big LINEAR glb, same run.

    .venv/bin/python bench/gltf.py [--joints 100] [--keys 100000] [--flips 0.01] [--repeat 3]
                                   [--no-check]

Generates ``bench/_data/big_<joints>x<keys>_<flips>.glb`` (about 160 MB for 100 x 100,000: float
rotation outputs plus one shared float input), then runs as subprocesses, measuring wall time
and peak RSS of each (``ru_maxrss`` of a one-child wrapper process):

* ``rotclean clean IN -o OUT`` (fix sign flips only) and ``--resample bezier --fps 60``;
* ``gltfpack -i IN -o OUT -af 0`` and ``gltf-transform resample IN OUT`` when installed
  (``npm install --prefix bench/_data/node gltfpack @gltf-transform/cli``; found on PATH too).

Neither peer fixes sign flips: gltfpack re-quantizes/keeps keys, gltf-transform drops
redundant keys. They are the speed/memory reference for reading and writing the same file.
The commands run interleaved for ``--repeat`` rounds (so machine noise hits all of them
alike) and each one's fastest run is kept. Prints a table (wall, peak RSS, RSS/input, wall
ratios to both peers), the issue's goals with PASS/FAIL (fix-only wall <= gltfpack's, peak
RSS <= 3x the input size), and the sign flips ``rotclean inspect`` finds in every output.

rotclean's ``clean_file`` streams a glTF (see ``pipeline.io.gltf.stream_file``): the input is
memory-mapped and one channel at a time is decoded, cleaned and encoded, so its peak is about
the input's animation data once, not three float64 copies of it.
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
    """Wall time (s) and peak RSS (bytes) of ``cmd`` run as the only child of a wrapper
    (``ru_maxrss`` of the children: Node's or Python's whole process, file-backed pages
    included)."""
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


def sign_flips_left(path: Path) -> int | str:
    """Sign flips ``rotclean inspect`` finds in a written file (what a peer left unfixed)."""
    sys.path.insert(0, str(ROOT))
    import pipeline
    try:
        rep = pipeline.inspect(path)
    except Exception as exc:  # a peer may write what rotclean does not read (e.g. meshopt)
        return f"unreadable ({type(exc).__name__})"
    return sum(p.count for c in rep.channels for p in c.problems if p.code == "sign_flips")


def _ratio(a: float, b: float | None) -> str:
    return f"{a / b:5.2f}x" if b else "     -"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--joints", type=int, default=100)
    ap.add_argument("--keys", type=int, default=100_000)
    ap.add_argument("--flips", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=3,
                    help="rounds; the commands run interleaved, each one's fastest run is kept")
    ap.add_argument("--no-check", action="store_true",
                    help="skip counting the sign flips left in each output")
    args = ap.parse_args(argv)
    src = make_input(args.joints, args.keys, args.flips)
    size = src.stat().st_size
    out = DATA / "out"
    out.mkdir(exist_ok=True)
    rc = rotclean()
    runs = {
        "rotclean fix": ([*rc, "clean", str(src), "-o", str(out / "fix.glb"), "--overwrite"],
                         out / "fix.glb"),
        "rotclean bezier 60": ([*rc, "clean", str(src), "-o", str(out / "bezier.glb"),
                                "--overwrite", "--resample", "bezier", "--fps", "60"],
                               out / "bezier.glb"),
    }
    if tool("gltfpack"):
        runs["gltfpack -af 0"] = ([tool("gltfpack"), "-i", str(src), "-o", str(out / "pack.glb"),
                                   "-af", "0"], out / "pack.glb")
    if tool("gltf-transform"):
        runs["gltf-transform resample"] = ([tool("gltf-transform"), "resample", str(src),
                                            str(out / "resample.glb")], out / "resample.glb")
    print(f"input: {src.name}, {size / 1e6:.1f} MB, {args.joints} joints x {args.keys:,} keys, "
          f"~{args.flips:.0%} flipped keys; best of {args.repeat} interleaved run(s)")
    res: dict[str, dict] = {}
    for _ in range(max(1, args.repeat)):
        for name, (cmd, _) in runs.items():
            r = measure(cmd)
            if name not in res or r["wall"] < res[name]["wall"]:
                res[name] = r
    pack = res.get("gltfpack -af 0", {}).get("wall")
    gtr = res.get("gltf-transform resample", {}).get("wall")
    print(f"\n  {'command':26s} {'wall':>8s} {'peak RSS':>10s} {'RSS/input':>10s} "
          f"{'wall/gltfpack':>14s} {'wall/gltf-transform':>20s}")
    for name, r in res.items():
        print(f"  {name:26s} {r['wall']:6.2f} s {r['rss'] / 1e6:7.0f} MB {r['rss'] / size:9.2f}x "
              f"{_ratio(r['wall'], pack):>14s} {_ratio(r['wall'], gtr):>20s}")
    missing = [t for t in ("gltfpack", "gltf-transform") if not tool(t)]
    if missing:
        print(f"  not installed (skipped): {', '.join(missing)}")

    fix, bez = res["rotclean fix"], res["rotclean bezier 60"]
    print("\ngoals (issue 3):")
    if pack:
        ok = "PASS" if fix["wall"] <= pack else "FAIL"
        print(f"  fix-only wall <= gltfpack -af 0 wall: {fix['wall']:.2f} s vs {pack:.2f} s, "
              f"ratio {fix['wall'] / pack:.2f}  {ok}")
    ok = "PASS" if fix["rss"] <= 3 * size else "FAIL"
    print(f"  fix-only peak RSS <= 3x input:        {fix['rss'] / 1e6:.0f} MB vs "
          f"{3 * size / 1e6:.0f} MB, ratio {fix['rss'] / size:.2f}  {ok}")
    print("other ratios:")
    if pack:
        print(f"  fix-only peak RSS / gltfpack peak RSS: "
              f"{fix['rss'] / res['gltfpack -af 0']['rss']:.2f}")
    if gtr:
        print(f"  bezier-60 wall / gltf-transform resample wall: {bez['wall'] / gtr:.2f}; "
              f"peak RSS ratio {bez['rss'] / res['gltf-transform resample']['rss']:.2f}")
    if not args.no_check:
        left = {name: sign_flips_left(path) for name, (_, path) in runs.items()}
        print("sign flips left in each output (rotclean inspect; the peers do not fix them):")
        for name, n in left.items():
            print(f"  {name:26s} {n}")


if __name__ == "__main__":
    main()
