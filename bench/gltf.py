"""glTF benchmark: rotclean vs gltfpack / gltf-transform on one big LINEAR glb, same run.

    .venv/bin/python bench/gltf.py [--joints 100] [--keys 100000] [--flips 0.01] [--repeat 3]
                                   [--no-check]

Generates ``bench/_data/big_<joints>x<keys>_<flips>.glb`` (about 160 MB for 100 x 100,000: float
rotation outputs plus one shared float input), then runs as subprocesses, measuring wall time
and peak RSS of each (``ru_maxrss`` of a one-child wrapper process):

* ``rotclean clean IN -o OUT`` (fix sign flips only) and ``--resample bezier --fps 60``;
* ``gltfpack -i IN -o OUT -af 0`` and ``gltf-transform resample IN OUT`` when installed
  (``npm install --prefix bench/_data/node gltfpack @gltf-transform/cli``; found on PATH too).

Floors (issue 15), measured in the same interleaved rounds:

* ``floor: read + write bytes``: a Python process that imports numpy, reads the input's bytes
  and writes them back (what any Python tool that rewrites the file pays); goal: fix-only
  wall <= 1.5x it, fix-only peak RSS <= 1.5x the input size;
* ``gltfpack -af 60``: the linear resample at 60 fps; goal: ``--resample bezier --fps 60``
  wall <= 1.0x it (``rotclean bezier 50`` is printed too: a 50 fps grid puts 4 of 5 samples
  between the 120 fps keys, where the curve is evaluated, not copied);
* small files: ``rotclean check`` of a 10 kB glTF (``--small``, a real sample) against
  ``python -c "import numpy, click, pygltflib"``, ``--small-repeat`` interleaved rounds;
  goal <= 1.3x.

``--cpu N`` measures only the Bezier clean itself, in this process: CPU time of
``clean_channel`` (``--resample bezier --fps 60``) per channel on the first N channels, and of
its report's cost, against the floor of ``fix_channel`` on the same channels (``bezier_cpu``).

The accuracy of the written Bezier samples (float32) against the float64 evaluation of the
same curve (``sample_bezier`` on the cleaned keys) is printed for a few channels.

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
import ctypes, json, os, resource, subprocess, sys, time
try:   # orphans (a forkserver and its workers) are reparented to this process and reaped
    ctypes.CDLL(None).prctl(36, 1, 0, 0, 0)       # here: PR_SET_CHILD_SUBREAPER
except (OSError, AttributeError):
    pass
PAGE = os.sysconf("SC_PAGE_SIZE")

def tree_rss(root):
    kids, rss = {}, {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat", "rb") as f:
                    st = f.read().rsplit(b")", 1)[1].split()
            except OSError:
                continue
            kids.setdefault(int(st[1]), []).append(int(d))
            rss[int(d)] = int(st[21]) * PAGE
    total, todo = 0, [root]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo.extend(kids.get(p, ()))
    return total

t = time.perf_counter()
p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
peak = 0
while p.poll() is None:
    peak = max(peak, tree_rss(p.pid))
    time.sleep(0.05)
err = p.stderr.read()
wall = time.perf_counter() - t
while True:             # the workers' CPU is counted once their forkserver is reaped
    try:
        os.wait()
    except ChildProcessError:
        break
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
rss = max(ru.ru_maxrss * 1024, peak)
print(json.dumps({"rc": p.returncode, "wall": wall, "rss": rss, "cpu": ru.ru_utime + ru.ru_stime,
                  "err": err.decode(errors="replace")[-400:]}))
"""


def measure(cmd: list[str]) -> dict:
    """Wall time (s), CPU time (s) and peak memory (bytes) of ``cmd`` run as the only child
    of a wrapper. CPU: the whole process tree's (worker processes included: the wrapper is
    the subreaper of orphans and reaps them before reading its children's usage). Memory:
    the larger of ``ru_maxrss`` of the children (one process: Node's or Python's whole
    process, file-backed pages included) and the peak of the tree's summed RSS, sampled
    every 50 ms (several processes)."""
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
    """A node tool: the repository's own (``npm ci`` installs gltfpack, pinned in
    package.json), bench/_data/node's, or one on PATH."""
    for local in (ROOT / "node_modules" / ".bin" / name,
                  DATA / "node" / "node_modules" / ".bin" / name):
        if local.exists():
            return str(local)
    return shutil.which(name)


#: the floor: a Python process that imports numpy, reads the input's bytes, writes them back
FLOOR = "import sys, numpy\ndata = open(sys.argv[1], 'rb').read()\nopen(sys.argv[2], 'wb').write(data)"
#: the floor of a small run: the imports of any Python tool with rotclean's dependencies
IMPORT_FLOOR = "import numpy, click, pygltflib"
SMALL = ROOT.parent / "shared" / "assets" / "gltf_blender_all_animations" / "03_all_animations.gltf"


def bezier_accuracy(src: Path, out: Path, fps: float, channels: int = 5) -> tuple[float, int]:
    """Largest angle (radians) between the written Bezier samples (float32) and the float64
    evaluation of the same curve (``sample_bezier`` of the cleaned keys), over the first
    ``channels`` channels; and the number of samples compared."""
    sys.path.insert(0, str(ROOT))
    import numpy as np
    import pipeline
    from pipeline.clean import clean_channel
    from pipeline.core.quat import angle_between
    from pipeline.options import CleanOptions
    a, b = pipeline.read(src), pipeline.read(out)
    worst, count = 0.0, 0
    opts = CleanOptions(resample="bezier", fps=fps)
    for ch, got in list(zip(a.channels, b.channels))[:channels]:
        ref, _ = clean_channel(ch, opts)            # float64 throughout (the Asset path)
        assert np.array_equal(ref.times.astype(np.float32), got.times.astype(np.float32))
        ang = angle_between(ref.values, got.values)
        worst, count = max(worst, float(ang.max())), count + ang.size
    return worst, count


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


def small_ratio(rc: list[str], path: Path, repeat: int) -> tuple[float, float]:
    """Best wall of ``rotclean check PATH`` and of ``python -c IMPORT_FLOOR``, interleaved
    (check exits 1 when it finds problems: that is not a failure here)."""
    best = [float("inf"), float("inf")]
    for _ in range(max(1, repeat)):
        for k, cmd in enumerate(([*rc, "check", str(path)], [sys.executable, "-c", IMPORT_FLOOR])):
            t = time.perf_counter()
            r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            wall = time.perf_counter() - t
            if r.returncode not in (0, 1):
                raise SystemExit(f"{' '.join(cmd)} failed: {r.stderr.decode()[-400:]}")
            best[k] = min(best[k], wall)
    return best[0], best[1]


def bezier_cpu(src: Path, channels: int, repeat: int) -> None:
    """``--cpu N``: CPU time per channel of the ``--resample bezier --fps 60`` clean
    (``clean_channel``) on the first N channels of ``src``, given as the stream path gives
    them (stored float32 keys, one shared read-only time array), and of its report's cost
    (``playback.quat_resample_cost``, part of it), against ``fix_channel`` (the lossless clean
    of the same channel: the floor), interleaved, best of ``repeat`` per channel."""
    sys.path.insert(0, str(ROOT))
    import importlib
    from pipeline import playback
    from pipeline.io.gltf.reader import iter_channels, open_gltf
    from pipeline.options import CleanOptions
    clean = importlib.import_module("pipeline.clean")
    doc, buffers, _, _ = open_gltf(src, mapped=True)
    chs = []
    for c in iter_channels(doc, buffers, src, [], cache_size=4, stored_float=True):
        chs.append(c)
        if len(chs) == channels:
            break
    opts = CleanOptions(resample="bezier", fps=60.0)
    real, spent = playback.quat_resample_cost, [0.0]

    def timed(*a, **k):
        t0 = time.process_time()
        r = real(*a, **k)
        spent[0] += time.process_time() - t0
        return r
    inf = float("inf")
    bez, cost, fix = [inf] * len(chs), [inf] * len(chs), [inf] * len(chs)
    playback.quat_resample_cost = timed
    try:
        for _ in range(max(1, repeat)):
            for i, c in enumerate(chs):
                t0 = time.process_time()
                clean.fix_channel(c)
                t1 = time.process_time()
                spent[0] = 0.0
                clean.clean_channel(c, opts)
                t2 = time.process_time()
                fix[i], bez[i] = min(fix[i], t1 - t0), min(bez[i], t2 - t1)
                cost[i] = min(cost[i], spent[0])
    finally:
        playback.quat_resample_cost = real
    n = sum(c.num_keys for c in chs) / len(chs)
    b, k, f = (1e3 * sum(x) / len(chs) for x in (bez, cost, fix))
    print(f"bezier 60 fps clean_channel CPU per channel ({len(chs)} channels of {n:,.0f} keys, "
          f"best of {repeat}): {b:.2f} ms, of which the report's cost (quat_resample_cost) "
          f"{k:.2f} ms; fix_channel (floor) {f:.2f} ms; ratio {b / f:.2f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--joints", type=int, default=100)
    ap.add_argument("--keys", type=int, default=100_000)
    ap.add_argument("--flips", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=3,
                    help="rounds; the commands run interleaved, each one's fastest run is kept")
    ap.add_argument("--no-check", action="store_true",
                    help="skip counting the sign flips left in each output")
    ap.add_argument("--small", type=Path, default=SMALL,
                    help="the small glTF for the check-vs-imports floor (default: a 10 kB "
                         "real sample in ../shared/assets)")
    ap.add_argument("--small-repeat", type=int, default=10)
    ap.add_argument("--cpu", type=int, default=0, metavar="N",
                    help="only the bezier 60 fps clean's CPU per channel on the first N "
                         "channels, in this process, against fix_channel's (see bezier_cpu)")
    args = ap.parse_args(argv)
    src = make_input(args.joints, args.keys, args.flips)
    if args.cpu:
        return bezier_cpu(src, args.cpu, args.repeat)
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
    runs["rotclean bezier 50"] = ([*rc, "clean", str(src), "-o", str(out / "bezier50.glb"),
                                   "--overwrite", "--resample", "bezier", "--fps", "50"],
                                  out / "bezier50.glb")
    runs["floor: read + write bytes"] = ([sys.executable, "-c", FLOOR, str(src),
                                          str(out / "floor.glb")], out / "floor.glb")
    if tool("gltfpack"):
        runs["gltfpack -af 0"] = ([tool("gltfpack"), "-i", str(src), "-o", str(out / "pack.glb"),
                                   "-af", "0"], out / "pack.glb")
        runs["gltfpack -af 60"] = ([tool("gltfpack"), "-i", str(src), "-o",
                                    str(out / "pack60.glb"), "-af", "60"], out / "pack60.glb")
    if tool("gltf-transform"):
        runs["gltf-transform resample"] = ([tool("gltf-transform"), "resample", str(src),
                                            str(out / "resample.glb")], out / "resample.glb")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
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
    print(f"\n  {'command':26s} {'wall':>8s} {'CPU':>8s} {'peak RSS':>10s} {'RSS/input':>10s} "
          f"{'wall/gltfpack':>14s} {'wall/gltf-transform':>20s}")
    for name, r in res.items():
        print(f"  {name:26s} {r['wall']:6.2f} s {r['cpu']:6.2f} s {r['rss'] / 1e6:7.0f} MB "
              f"{r['rss'] / size:9.2f}x {_ratio(r['wall'], pack):>14s} "
              f"{_ratio(r['wall'], gtr):>20s}")
    missing = [t for t in ("gltfpack", "gltf-transform") if not tool(t)]
    if missing:
        print(f"  not installed (skipped): {', '.join(missing)}")

    fix, bez = res["rotclean fix"], res["rotclean bezier 60"]
    floor = res["floor: read + write bytes"]
    small = small_ratio(rc, args.small, args.small_repeat) if args.small.exists() else None
    print("\ngoals (issue 15), each against its floor measured above:")

    def goal(label, ours, theirs, limit, unit="s"):
        ok = "PASS" if ours <= limit * theirs else "FAIL"
        print(f"  {label:44s} {ours:7.2f} {unit} vs {theirs:7.2f} {unit}: "
              f"ratio {ours / theirs:5.2f} (<= {limit:g})  {ok}")
    goal("fix-only wall / floor (read + write bytes)", fix["wall"], floor["wall"], 1.5)
    print(f"  (CPU time, less sensitive to a loaded machine: {fix['cpu']:.2f} s vs "
          f"{floor['cpu']:.2f} s, ratio {fix['cpu'] / floor['cpu']:.2f})")
    goal("fix-only peak RSS / input size", fix["rss"] / 1e6, size / 1e6, 1.5, "MB")
    pack60 = res.get("gltfpack -af 60", {}).get("wall")
    if pack60:
        goal("bezier 60 fps wall / gltfpack -af 60 wall", bez["wall"], pack60, 1.0)
        p60 = res["gltfpack -af 60"]
        print(f"  (CPU time: {bez['cpu']:.2f} s vs {p60['cpu']:.2f} s, ratio "
              f"{bez['cpu'] / p60['cpu']:.2f})")
        print(f"  (bezier 50 fps, samples between keys: {res['rotclean bezier 50']['wall']:.2f} s, "
              f"ratio {res['rotclean bezier 50']['wall'] / pack60:.2f} to gltfpack -af 60)")
    else:
        print("  bezier 60 fps vs gltfpack -af 60: gltfpack not installed (npm ci)")
    if small:
        goal(f"check {args.small.name} ({args.small.stat().st_size / 1e3:.0f} kB) / "
             f"imports", small[0], small[1], 1.3)
    else:
        print(f"  small-file check: {args.small} not found (pass --small)")
    err, count = bezier_accuracy(src, out / "bezier.glb", 60.0)
    err50, count50 = bezier_accuracy(src, out / "bezier50.glb", 50.0)
    print(f"  bezier accuracy, written float32 vs float64 curve: max {err:.2e} rad over "
          f"{count:,} samples at 60 fps, {err50:.2e} rad over {count50:,} at 50 fps")
    print("issue 3 ratios:")
    if pack:
        print(f"  fix-only wall / gltfpack -af 0 wall: {fix['wall'] / pack:.2f}")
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
