"""Benchmark of the quaternion core and samplers against numpy / numpy-quaternion / scipy.

Usage: .venv/bin/python bench/core.py [--quick]

Figures and ratios are measured in one run (best of R repeats, wall time, single thread; the
samplers and their scipy peers run interleaved, R and R/2 times, so noise hits both alike):

* ``fix_sign_flips`` at 10^7 keys against its floor, ``numpy.copy`` of the same (N, 4) array
  (interleaved 1:1; goal: at least 0.6x the copy's speed), and (M quaternions/s) vs a naive
  full-array numpy version and
  numpy-quaternion's ``quaternion.unflip_rotors`` (on its native quaternion array, conversion
  not timed), on a mocap-like track (few flips) and on random signs (50% flips).
* ``sample_slerp`` 5*10^5 keys -> 2*10^6 samples and -> 10^7 samples vs scipy ``Slerp``
  (build + evaluate), plus an unchunked numpy slerp for the 10^7 case.
* ``sample_bezier`` vs scipy ``RotationSpline`` (build + evaluate), same work, with the
  time split (key prep / control points + tables / evaluation).
* One glTF-like channel: 10^5 keys at 120 fps (float32 times) resampled on the 60 fps
  ``uniform_grid`` (what ``clean --resample bezier --fps 60`` does per channel: fewer samples
  than keys, so per-key work and per-call overheads show), Bezier and slerp vs scipy.

``--quick`` divides the sizes by 20 (for a smoke run; ratios at small sizes are not the floors).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.quat import fix_sign_flips  # noqa: E402
from pipeline.core import sampling  # noqa: E402
from pipeline.core.sampling import sample_bezier, sample_slerp, uniform_grid  # noqa: E402


def best_of(fn, repeat):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def interleaved(ours, peer, repeat, npeer=None):
    """Best times of ``ours`` (``repeat`` runs) and ``peer`` (``repeat // 2`` runs, at least 1)
    run interleaved (ours, ours, peer, ours, ours, peer, ...), so that machine noise (a shared
    or virtualized host) hits both alike instead of one side's whole block of runs.
    Returns ``(t_ours, out_ours, t_peer, out_peer)``."""
    best = [float("inf"), float("inf")]
    outs = [None, None]
    npeer = npeer or max(1, repeat // 2)

    def run(k, fn):
        t0 = time.perf_counter()
        outs[k] = fn()
        best[k] = min(best[k], time.perf_counter() - t0)

    for i in range(repeat):
        run(0, ours)
        if (i + 1) * npeer // repeat > i * npeer // repeat:
            run(1, peer)
    return best[0], outs[0], best[1], outs[1]


def line(name, seconds, work, unit, peers=()):
    s = f"  {name:<44} {seconds * 1e3:9.1f} ms  {work / seconds / 1e6:8.1f} M {unit}/s"
    print(s)
    for pname, psec in peers:
        if psec is None:
            print(f"      vs {pname:<38} (not available)")
        else:
            print(f"      vs {pname:<38} {psec * 1e3:9.1f} ms   ours is {psec / seconds:6.2f}x faster")


def naive_fix(q):
    """The obvious full-array numpy version (O(N) temporaries of every step)."""
    d = np.einsum("ij,ij->i", q[1:], q[:-1])
    flip = np.logical_xor.accumulate(d < 0)
    sign = np.ones(len(q))
    sign[1:][flip] = -1.0
    return q * sign[:, None]


def naive_slerp(times, quats, new_times):
    """Unchunked numpy piecewise slerp (all (M, 4) temporaries at once)."""
    q = naive_fix(quats / np.linalg.norm(quats, axis=1, keepdims=True))
    tc = np.clip(new_times, times[0], times[-1])
    i = np.clip(np.searchsorted(times, tc, side="right") - 1, 0, len(times) - 2)
    u = (tc - times[i]) / (times[i + 1] - times[i])
    p, r = q[i], q[i + 1]
    c = np.einsum("ij,ij->i", p, r)
    o = r - c[:, None] * p
    s = np.linalg.norm(o, axis=1)
    w = np.arctan2(s, c)
    return p * np.cos(u * w)[:, None] + o * (np.sin(u * w) / np.maximum(s, 1e-300))[:, None]


def mocap_track(rng, n, step=0.05, flip_rate=0.01):
    rv = np.cumsum(rng.normal(0.0, step, (n, 3)), axis=0)
    from scipy.spatial.transform import Rotation
    q = Rotation.from_rotvec(rv).as_quat()
    q[rng.random(n) < flip_rate] *= -1
    return q


def bench_flips(n, repeat, rng):
    print(f"fix_sign_flips, {n:,} keys")
    try:
        import quaternion as npq
    except ImportError:  # pragma: no cover
        npq = None
    random_q = rng.normal(size=(n, 4))
    random_q /= np.linalg.norm(random_q, axis=1, keepdims=True)
    for label, q in (("mocap-like, 1% flipped keys", mocap_track(rng, n)),
                     ("random signs, ~50% flips", random_q)):
        # the floor (issue 15): numpy.copy of the same (N, 4) array, interleaved 1:1
        ours, out, tc, _ = interleaved(lambda: fix_sign_flips(q), lambda: np.copy(q),
                                       2 * repeat, npeer=2 * repeat)
        ok = "PASS" if tc / ours >= 0.6 else "FAIL"
        print(f"  {label}: fix_sign_flips {ours * 1e3:.1f} ms vs numpy.copy {tc * 1e3:.1f} ms: "
              f"speed {tc / ours:.2f}x numpy.copy's (goal >= 0.6)  {ok}")
        tn, ref = best_of(lambda: naive_fix(q), repeat)
        assert np.array_equal(out, ref)
        tq = None
        if npq is not None:
            qa = npq.as_quat_array(np.ascontiguousarray(q[:, [3, 0, 1, 2]]))
            tq, res = best_of(lambda: npq.unflip_rotors(qa), repeat)
            assert np.array_equal(npq.as_float_array(res)[:, [1, 2, 3, 0]], out)
        line(label, ours, n, "quats",
             [("naive numpy (einsum + xor.accumulate)", tn),
              ("numpy-quaternion unflip_rotors", tq)])


def bench_slerp(nk, nsamples, repeat, rng, with_naive=False):
    from scipy.spatial.transform import Rotation, Slerp
    t = np.cumsum(rng.uniform(0.5, 1.5, nk))
    q = mocap_track(rng, nk, step=0.1)
    nt = np.linspace(t[0], t[-1], nsamples)
    ours, out, ts, ref = interleaved(lambda: sample_slerp(t, q, nt),
                                     lambda: Slerp(t, Rotation.from_quat(q))(nt).as_quat(), repeat)
    err = np.max(np.minimum(np.linalg.norm(out - ref, axis=1), np.linalg.norm(out + ref, axis=1)))
    peers = [("scipy Slerp (build + evaluate)", ts)]
    if with_naive:
        tn, _ = best_of(lambda: naive_slerp(t, q, nt), max(1, repeat // 2))
        peers.append(("unchunked numpy slerp", tn))
    line(f"sample_slerp {nk:,} keys -> {nsamples:,}", ours, nsamples, "samples", peers)
    print(f"      max |ours - scipy| = {err:.1e}")


def bench_bezier(nk, nsamples, repeat, rng):
    from scipy.spatial.transform import Rotation, RotationSpline
    t = np.cumsum(rng.uniform(0.5, 1.5, nk))
    q = mocap_track(rng, nk, step=0.1)
    nt = np.linspace(t[0], t[-1], nsamples)
    ours, _, ts, _ = interleaved(lambda: sample_bezier(t, q, nt),
                                 lambda: RotationSpline(t, Rotation.from_quat(q))(nt).as_quat(),
                                 repeat)
    line(f"sample_bezier {nk:,} keys -> {nsamples:,}", ours, nsamples, "samples",
         [("scipy RotationSpline (build + evaluate)", ts)])
    # where the time goes: key prep (normalize + sign fix), per-segment tables, evaluation
    prep, (tt, qt) = best_of(lambda: sampling._check_key_quats(t, q, pad=1), repeat)
    tp, qp = sampling._padded_times(tt), qt.base
    kc = sampling._KEY_CHUNK

    def tables():   # one key chunk at a time, as sample_bezier does (a list would keep all)
        for s in range(0, nk - 1, kc):
            sampling._bezier_table(tp, qp, s, min(s + kc, nk - 1))

    build, _ = best_of(tables, repeat)
    ev = ours - prep - build
    print(f"      split: key prep {prep * 1e3:.0f} ms, control points + tables {build * 1e3:.0f} ms "
          f"({build / nk * 1e9:.0f} ns/key), evaluation {ev * 1e3:.0f} ms "
          f"({ev / nsamples * 1e9:.0f} ns/sample: gather + 6 slerps = 6 tan + 3 atan2 + 3 sqrt)")


def bench_channel(nk, fps, repeat, rng):
    from scipy.spatial.transform import Rotation, RotationSpline, Slerp
    t = (np.arange(nk) / 120.0).astype(np.float32).astype(np.float64)
    q = mocap_track(rng, nk, step=0.05)
    grid = uniform_grid(t[0], t[-1], fps)
    for name, ours_fn, peer, peer_fn in (
            ("sample_bezier", sample_bezier, "scipy RotationSpline",
             lambda: RotationSpline(t, Rotation.from_quat(q))(grid).as_quat()),
            ("sample_slerp", sample_slerp, "scipy Slerp",
             lambda: Slerp(t, Rotation.from_quat(q))(grid).as_quat())):
        ours, _, tp, _ = interleaved(lambda: ours_fn(t, q, grid), peer_fn, repeat)
        line(f"{name} {nk:,} keys @120 -> {grid.size:,} @{fps:g}", ours, grid.size, "samples",
             [(f"{peer} (build + evaluate)", tp)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes / 20 (smoke run)")
    args = ap.parse_args(argv)
    div = 20 if args.quick else 1
    repeat = 3 if args.quick else 5
    rng = np.random.default_rng(0)
    print(f"numpy {np.__version__}, best of {repeat}{' (quick)' if args.quick else ''}")
    bench_flips(10_000_000 // div, repeat, rng)
    print("sample_slerp")
    bench_slerp(500_000 // div, 2_000_000 // div, repeat, rng)
    bench_slerp(500_000 // div, 10_000_000 // div, max(1, repeat - 2), rng, with_naive=True)
    print("sample_bezier")
    bench_bezier(500_000 // div, 2_000_000 // div, repeat, rng)
    print("one glTF-like channel (per-channel work of clean --resample ... --fps 60)")
    bench_channel(100_000 // div, 60, 3 * repeat, rng)


if __name__ == "__main__":
    main()
