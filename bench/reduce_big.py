"""Key reduction at scale (issue 12): rotclean ``--reduce 0.01deg`` against ``gltf-transform
resample`` on the big synthetic glb, same run.

    .venv/bin/python bench/reduce_big.py [--joints 100] [--keys 100000] [--repeat 3]
                                         [--tol 0.01deg] [--error-channels 10]
    .venv/bin/python bench/reduce.py --big ...        (the same)

The input is ``bench/gltf.py``'s ``make_input`` (``samples/synth_gltf.py mocap_chain``: 100
joints x 100,000 LINEAR keys at 120 fps, one shared float input, ~1% flipped keys, ~160 MB),
generated once into bench/_data. The two commands run as subprocesses in interleaved rounds
(machine noise hits both alike; each one's fastest run is kept), each the only child of a
wrapper that reports wall time, CPU time (user + system) and peak RSS (``ru_maxrss``).

Goals (issue 12), printed with PASS/FAIL:

* rotclean ``--reduce 0.01deg`` wall <= gltf-transform resample wall (the CPU ratio is
  printed too: the machine may be shared, CPU time is the steadier of the two);
* rotclean's peak RSS <= 3x the input file size.

Then the rotation keys each output keeps and its largest rotation playback error against the
input (``bench/reduce.py``'s evaluator: every input key time and 4 points inside every input
interval, plus the output's key times), over the first ``--error-channels`` channels
(0: all; the error of 100 channels takes a while).

``--jobs`` compares rotclean ``-j 2`` with ``-j 1`` instead (the cost of the worker process,
:mod:`pipeline.offload`), interleaved, best of ``--repeat``, and checks the outputs are the
same bytes. Goals: the process tree's CPU with ``-j 2`` within 5% of ``-j 1``'s, and the
``-j 2`` wall <= ``-j 1`` CPU / 2 + 0.25 s (the two cores share the work; about 0.25 s
of start-up and writing is serial).

``--cpu N`` measures only the reducer itself, in this process: CPU time of
``core.reduce_keys`` (the quaternion LINEAR fast path) per channel on the first N channels
of the big file after ``fix_channel``, against the floor of ``fix_channel`` (the lossless
clean of the same channel), interleaved, best of ``--repeat``; and the keys it keeps.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

import gltf as gbench  # noqa: E402  (bench/gltf.py: make_input, measure, tool, rotclean)


def _keys(path) -> int:
    import pipeline
    return sum(c.num_keys for c in pipeline.read(path).channels)


def _error(src, out, channels: int) -> float:
    """Largest rotation playback error (degrees) of ``out`` against ``src`` over the first
    ``channels`` rotation channels (0: all), channels matched by animation and node name."""
    import pipeline
    from pipeline.clean import fix_channel
    from pipeline.core.reduce import playback_error
    import reduce as rbench                        # bench/reduce.py: the same matching
    a, b = pipeline.read(src), pipeline.read(out)
    da, db = rbench._doc(src), rbench._doc(out)
    theirs = {rbench._rotation_key(db, c): c for c in b.channels}
    nodes = {n.get("name"): n for n in db.get("nodes") or []}
    worst = 0.0
    for c in a.channels[:channels or None]:
        ref, _ = fix_channel(c)
        k = rbench._rotation_key(da, c)
        if k in theirs:
            got = rbench._track(theirs[k])
        else:
            rot = (nodes.get(k[1]) or {}).get("rotation", [0.0, 0.0, 0.0, 1.0])
            got = dict(times=ref.times[:1], values=np.array([rot], float))
        worst = max(worst, playback_error(rbench._track(ref), got))
    return math.degrees(worst)


def _cpu(src, channels: int, tol: str, repeat: int) -> None:
    """``--cpu``: reduce_keys CPU per channel against fix_channel's, same channels."""
    import pipeline
    from pipeline.clean import fix_channel
    from pipeline.core.reduce import reduce_keys
    from pipeline.units import parse_angle
    lim = parse_angle(tol)
    chs = pipeline.read(src).channels[:channels]
    red, fix, kept = [math.inf] * len(chs), [math.inf] * len(chs), [0] * len(chs)
    for _ in range(max(1, repeat)):
        for i, c in enumerate(chs):
            t0 = time.process_time()
            f = fix_channel(c)[0]
            t1 = time.process_time()
            r = reduce_keys(f.times, f.values, lim)
            t2 = time.process_time()
            fix[i], red[i], kept[i] = min(fix[i], t1 - t0), min(red[i], t2 - t1), r.num_keys
    n = sum(c.num_keys for c in chs) / len(chs)
    r, f = 1e3 * sum(red) / len(chs), 1e3 * sum(fix) / len(chs)
    print(f"reduce_keys --reduce {tol} CPU per channel ({len(chs)} channels of {n:,.0f} keys, "
          f"best of {repeat}): {r:.1f} ms; fix_channel (floor) {f:.1f} ms; ratio {r / f:.2f}")
    print(f"  keys kept: {sum(kept):,} ({sum(kept) / (n * len(chs)):.1%})")


def _jobs(src: Path, out: Path, tol: str, repeat: int) -> None:
    """rotclean ``-j 2`` against ``-j 1``: CPU of the process tree, wall, same bytes."""
    outs = {j: out / f"reduce_j{j}.glb" for j in (1, 2)}
    cmds = {j: [*gbench.rotclean(), "clean", str(src), "-o", str(outs[j]), "--overwrite",
                "--reduce", tol, "-j", str(j)] for j in (1, 2)}
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"input: {src.name}, {src.stat().st_size / 1e6:.1f} MB; rotclean --reduce {tol}, "
          f"best of {repeat} interleaved run(s) (CPU: the fastest CPU run, wall: the fastest)")
    cpu: dict[int, dict] = {}
    wall: dict[int, dict] = {}
    for _ in range(max(1, repeat)):
        for j in (1, 2):
            r = gbench.measure(cmds[j])
            if j not in cpu or r["cpu"] < cpu[j]["cpu"]:
                cpu[j] = r
            if j not in wall or r["wall"] < wall[j]["wall"]:
                wall[j] = r
    print(f"\n  {'command':10s} {'wall':>8s} {'CPU':>8s} {'peak RSS':>10s}")
    for j in (1, 2):
        print(f"  -j {j:<7d} {wall[j]['wall']:6.2f} s {cpu[j]['cpu']:6.2f} s "
              f"{max(wall[j]['rss'], cpu[j]['rss']) / 1e6:7.0f} MB")
    same = outs[1].read_bytes() == outs[2].read_bytes()
    print("\ngoals (the offload of one big file):")
    ratio = cpu[2]["cpu"] / cpu[1]["cpu"]
    print(f"  CPU -j 2 / -j 1: {cpu[2]['cpu']:.2f} s / {cpu[1]['cpu']:.2f} s = {ratio:.3f} "
          f"(<= 1.05)  {'PASS' if ratio <= 1.05 else 'FAIL'}")
    bound = cpu[1]["cpu"] / 2 + 0.25
    print(f"  wall -j 2: {wall[2]['wall']:.2f} s (<= CPU -j 1 / 2 + 0.25 s = {bound:.2f} s)  "
          f"{'PASS' if wall[2]['wall'] <= bound else 'FAIL'}")
    print(f"  output -j 2 == -j 1 (bytes): {same}  {'PASS' if same else 'FAIL'}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--big", action="store_true", help="(accepted for bench/reduce.py --big)")
    ap.add_argument("--joints", type=int, default=100)
    ap.add_argument("--keys", type=int, default=100_000)
    ap.add_argument("--flips", type=float, default=0.01)
    ap.add_argument("--tol", default="0.01deg")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--error-channels", type=int, default=10)
    ap.add_argument("--jobs", action="store_true",
                    help="rotclean -j 2 against -j 1 (the offload's cost) instead")
    ap.add_argument("--cpu", type=int, default=0, metavar="N",
                    help="only the reducer's CPU per channel on the first N channels")
    args = ap.parse_args(argv)
    src = gbench.make_input(args.joints, args.keys, args.flips)
    if args.cpu:
        return _cpu(src, args.cpu, args.tol, args.repeat)
    size = src.stat().st_size
    out = gbench.DATA / "out"
    out.mkdir(exist_ok=True)
    if args.jobs:
        return _jobs(src, out, args.tol, args.repeat)
    gtr = gbench.tool("gltf-transform")
    if not gtr:
        raise SystemExit("gltf-transform is not installed: run `npm ci`")
    ours, theirs = out / "reduce.glb", out / "resample.glb"
    runs = {
        "gltf-transform resample": [gtr, "resample", str(src), str(theirs)],
        f"rotclean --reduce {args.tol}": [*gbench.rotclean(), "clean", str(src), "-o", str(ours),
                                          "--overwrite", "--reduce", args.tol],
    }
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"input: {src.name}, {size / 1e6:.1f} MB, {args.joints} joints x {args.keys:,} keys; "
          f"best of {args.repeat} interleaved run(s)")
    res: dict[str, dict] = {}
    for _ in range(max(1, args.repeat)):
        for name, cmd in runs.items():
            r = gbench.measure(cmd)
            if name not in res or r["wall"] < res[name]["wall"]:
                res[name] = r
    peer, me = res["gltf-transform resample"], res[f"rotclean --reduce {args.tol}"]
    print(f"\n  {'command':26s} {'wall':>8s} {'CPU':>8s} {'peak RSS':>10s} {'RSS/input':>10s}")
    for name, r in res.items():
        print(f"  {name:26s} {r['wall']:6.2f} s {r['cpu']:6.2f} s {r['rss'] / 1e6:7.0f} MB "
              f"{r['rss'] / size:9.2f}x")
    print("\ngoals (issue 12):")
    ok = me["wall"] <= peer["wall"]
    print(f"  --reduce wall / gltf-transform resample wall: {me['wall']:.2f} s / "
          f"{peer['wall']:.2f} s = {me['wall'] / peer['wall']:.2f} (<= 1)  "
          f"{'PASS' if ok else 'FAIL'}")
    print(f"    (CPU: {me['cpu']:.2f} s / {peer['cpu']:.2f} s = {me['cpu'] / peer['cpu']:.2f})")
    ok = me["rss"] <= 3 * size
    print(f"  --reduce peak RSS / input size: {me['rss'] / 1e6:.0f} MB / {size / 1e6:.0f} MB = "
          f"{me['rss'] / size:.2f} (<= 3)  {'PASS' if ok else 'FAIL'}")
    kin = args.joints * args.keys
    ko, kt = _keys(ours), _keys(theirs)
    which = f"first {args.error_channels}" if args.error_channels else "all"
    eo = _error(src, ours, args.error_channels)
    et = _error(src, theirs, args.error_channels)
    print(f"\nrotation keys (input {kin:,}) and largest playback error ({which} channels):")
    print(f"  rotclean --reduce {args.tol:9s} {ko:>12,} keys ({ko / kin:.1%})  max error "
          f"{eo:.4g} deg")
    print(f"  gltf-transform resample {kt:>12,} keys ({kt / kin:.1%})  max error {et:.4g} deg")
    print(f"  rotclean keys / gltf-transform keys: {ko / kt:.2f}")


if __name__ == "__main__":
    main()
