"""core/reduce.py: the error bound holds on random and real tracks, near-optimality against the
true minimum (dynamic programming over key subsets, test code only), and the cubic output.

The bound is checked with ``playback_error`` (the samplers of core/sampling.py, not the
reducer's own kernels) at the reducer's probe points, and the reported ``max_error`` must be
that measured value.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import pipeline
from pipeline.clean import clean_channel
from pipeline.core import (angle_between, fix_sign_flips, quat_from_euler, sample_bezier,
                           sample_cubicspline, sample_slerp, slerp)
from pipeline.core.quat import normalize, quat_conjugate, quat_log, quat_multiply
from pipeline.core.reduce import (_Track, _repair, cubic_tangents, playback_error, probe_times,
                                  reduce_keys)

from helpers import SHARED_ASSETS

DEG = np.pi / 180


def _check(times, values, tol, **kw):
    """Reduce, then measure independently; returns the Reduction."""
    r = reduce_keys(times, values, tol, **kw)
    k = r.indices
    assert k[0] == 0 and np.all(np.diff(k) > 0)
    assert k.shape[0] == 1 or k[-1] == len(times) - 1
    model = {x: kw[x] for x in ("interpolation", "representation", "order") if x in kw}
    ref = dict(times=times, values=values, **model,
               in_tangents=kw.get("in_tangents"), out_tangents=kw.get("out_tangents"))
    out = dict(times=times[k] if k.shape[0] > 1 else times[:1], values=values[k], **model)
    if kw.get("interpolation") == "CUBICSPLINE":
        out.update(in_tangents=kw["in_tangents"][k], out_tangents=kw["out_tangents"][k])
    if kw.get("cubic"):
        out.update(interpolation="CUBICSPLINE", values=r.quats,
                   in_tangents=r.tangents[0], out_tangents=r.tangents[1])
    if k.shape[0] == 1:       # one key: a constant playback over the whole range
        out["times"] = times[:1]
    e = playback_error(ref, out)
    assert e <= tol * (1 + 1e-9) + 1e-12, (e, tol, r.num_keys)
    assert r.max_error == pytest.approx(e, rel=1e-6, abs=1e-12)
    assert r.ok
    return r


def _smooth_quats(rng, n, noise=1e-4, speed=1.0):
    t = np.cumsum(rng.uniform(0.01, 0.06, n))
    f = rng.uniform(0.3, 3.0, 3) * speed
    e = np.stack([np.sin(t * f[0]) * 1.5, np.cos(t * f[1]) * 0.9, np.sin(t * f[2] + 1) * 2.0], 1)
    e += rng.normal(0, noise, e.shape)
    return t, quat_from_euler(e, "xyz"), e


# ----------------------------------------------------------------------------- the bound

@pytest.mark.parametrize("interp", ["LINEAR", "STEP"])
@pytest.mark.parametrize("tol_deg", [0.01, 0.1, 2.0])
def test_bound_random_quat_tracks(rng, interp, tol_deg):
    for noise, speed in ((1e-5, 0.5), (1e-3, 2.0), (0.05, 1.0)):
        t, q, _ = _smooth_quats(rng, 400, noise, speed)
        q = q * np.where(rng.random(len(q)) < 0.2, -1.0, 1.0)[:, None]   # sign flips
        r = _check(t, q, tol_deg * DEG, interpolation=interp)
        assert r.num_keys <= len(t)
    # smooth motion at a coarse bound does get reduced (a reducer that keeps all fails here)
    t, q, _ = _smooth_quats(rng, 400, 1e-6, 0.5)
    assert reduce_keys(t, q, 2.0 * DEG).num_keys < 100


@settings(max_examples=60)
@given(st.integers(2, 40), st.floats(1e-4, 0.5), st.integers(0, 2**32 - 1),
       st.sampled_from(["LINEAR", "STEP"]))
def test_bound_property(n, tol, seed, interp):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(1e-3, 1.0, n))
    steps = rng.normal(0, rng.uniform(0.001, 0.6), (n, 3))
    e = np.cumsum(steps, axis=0)
    q = quat_from_euler(e, "zxy")
    _check(t, q, tol, interpolation=interp)


@pytest.mark.parametrize("order", ["xyz", "zyx", "XZY", "ZXZ", "yxy", "z"])
@pytest.mark.parametrize("interp", ["LINEAR", "STEP"])
def test_bound_euler_orders(rng, order, interp):
    n = 300
    t = np.cumsum(rng.uniform(0.01, 0.05, n))
    k = len(order)
    f = rng.uniform(0.5, 4.0, k)
    e = np.sin(t[:, None] * f) * rng.uniform(0.5, 3.0, k) + rng.normal(0, 1e-3, (n, k))
    e[:, 0] += 2.0 * t                       # a turning axis: angles beyond +-pi
    for tol in (0.05 * DEG, 1.0 * DEG):
        r = _check(t, e, tol, interpolation=interp, representation="euler", order=order)
        if interp == "LINEAR" and tol > 0.5 * DEG:
            assert r.num_keys < n // 2


def _hermite_track(rng, n):
    t = np.cumsum(rng.uniform(0.02, 0.1, n))
    q = fix_sign_flips(quat_from_euler(np.cumsum(rng.normal(0, 0.1, (n, 3)), 0), "xyz"))
    a = rng.normal(0, 0.3, (n, 4))
    b = a + rng.normal(0, 0.05, (n, 4))
    return t, q, a, b


def test_bound_cubicspline_input(rng):
    for n in (2, 3, 50, 200):
        t, q, a, b = _hermite_track(rng, n)
        for tol in (0.02 * DEG, 0.5 * DEG, 5 * DEG):
            _check(t, q, tol, interpolation="CUBICSPLINE", in_tangents=a, out_tangents=b)


def test_constant_channels_become_one_key(rng):
    t = np.cumsum(rng.uniform(0.01, 0.1, 50))
    q = np.tile(normalize(rng.normal(size=4)), (50, 1))
    q[::3] *= -1                                          # same rotation, other sign
    for interp in ("LINEAR", "STEP"):
        r = reduce_keys(t, q, 0.0, interpolation=interp)
        assert r.num_keys == 1 and r.max_error < 1e-12
    e = np.tile([0.3, -1.2, 2.0], (50, 1)) + rng.normal(0, 1e-4, (50, 3))
    r = _check(t, e, 0.1 * DEG, representation="euler", order="xyz")
    assert r.num_keys == 1
    r = reduce_keys(t, e, 1e-6, representation="euler", order="xyz")
    assert r.num_keys > 1                                # below the noise: not constant


def test_uniform_spin_needs_two_keys():
    t = np.linspace(0, 1.5, 61)       # 2 rad/s about z for 1.5 s: 172 deg, the short way
    q = np.stack([np.zeros(61), np.zeros(61), np.sin(t), np.cos(t)], 1)
    r = reduce_keys(t, q, 1e-9)
    assert r.indices.tolist() == [0, 60] and r.max_error < 1e-9
    e = np.stack([np.zeros(61), 2 * t, np.zeros(61)], 1)
    r = reduce_keys(t, e, 1e-9, representation="euler", order="zyx")
    assert r.indices.tolist() == [0, 60]


def test_more_than_half_a_turn_between_kept_keys_is_never_taken():
    # a 270 deg turn in 4 keys: slerp between the ends would go the short way round
    t = np.arange(4.0)
    ang = np.radians([0, 90, 180, 270]) / 2
    q = np.stack([np.zeros(4), np.zeros(4), np.sin(ang), np.cos(ang)], 1)
    r = _check(t, q, 10 * DEG)
    assert r.num_keys >= 3


def test_repair_inserts_keys_until_the_bound_holds(rng):
    t, q, _ = _smooth_quats(rng, 200, 1e-4)
    tol = 0.1 * DEG
    tr = _Track(t, q, "LINEAR", "quat", None, None, None, False, 4)
    kept, err, _ = _repair(tr, np.array([0, 199]), tol)      # a far too coarse start
    assert kept.shape[0] > 2 and err.max() <= tol
    assert playback_error(dict(times=t, values=q),
                          dict(times=t[kept], values=q[kept])) <= tol * (1 + 1e-9)


def test_probe_times_cover_keys_and_intervals():
    t = np.array([0.0, 1.0, 3.0])
    p = probe_times(t, 4)
    assert p.shape == (11,) and p[0] == 0 and p[5] == 1 and p[-1] == 3
    np.testing.assert_allclose(p[6:10], [1.4, 1.8, 2.2, 2.6])


def test_bad_arguments():
    t = np.arange(3.0)
    q = np.tile([0, 0, 0, 1.0], (3, 1))
    for bad in (-1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="tol"):
            reduce_keys(t, q, bad)
    with pytest.raises(ValueError, match="probes"):
        reduce_keys(t, q, 0.1, probes=2)
    with pytest.raises(ValueError, match="Euler"):
        reduce_keys(t, np.zeros((3, 3)), 0.1, representation="euler", order="xyz",
                    interpolation="CUBICSPLINE")
    with pytest.raises(ValueError, match="STEP"):
        reduce_keys(t, q, 0.1, interpolation="STEP", cubic=True)


# ----------------------------------------------------------------------------- real tracks

GLTF_REAL = ["gltf_fox/Fox.glb", "gltf_raylib_robot/robot.glb", "gltf_cesiumman/CesiumMan.glb",
             "gltf_robotexpressive/RobotExpressive.glb"]


def _channels(rel):
    asset = pipeline.read(SHARED_ASSETS / rel)
    for ch in asset.channels:
        c, _ = clean_channel(ch)
        if c.num_keys:
            yield c


def _model(c):
    return dict(interpolation=c.interpolation, representation=c.representation, order=c.order,
                in_tangents=c.in_tangents, out_tangents=c.out_tangents)


@pytest.mark.parametrize("rel", GLTF_REAL)
def test_bound_real_gltf_tracks(rel):
    kin = kout = 0
    for c in _channels(rel):
        r = _check(c.times, c.values, 0.05 * DEG, **_model(c))
        kin, kout = kin + c.num_keys, kout + r.num_keys
        if c.num_keys > 2:     # the same keys held (STEP)
            _check(c.times, c.values, 0.5 * DEG, interpolation="STEP")
    assert kout < kin          # real animation has keys interpolation reproduces


@pytest.mark.parametrize("rel", ["gltf_blender_06_parent-inverse-anim", "gltf_blender_cs_rotate",
                                 "usd_openusd_dancingCubes", "usd_mayausd_MovingCube",
                                 "usd_mayausd_UsdImportCameraTest", "usd_openusd_HWFaceCulling",
                                 "usd_openusd_animatedTop", "usd_openusd_timeSampling"])
def test_bound_real_cubicspline_and_euler_tracks(rel):
    folder = SHARED_ASSETS / rel
    files = sorted(p for p in folder.rglob("*") if p.suffix in (".gltf", ".glb", ".usda", ".usd"))
    seen = set()
    for f in files:
        try:
            asset = pipeline.read(f)
        except pipeline.errors.RotcleanError:
            continue                            # e.g. a layer that is only a part of a stage
        for ch in asset.channels:
            c, _ = clean_channel(ch)
            if not c.num_keys:
                continue
            seen.add((c.representation, c.interpolation))
            for tol in (0.01 * DEG, 1.0 * DEG):
                _check(c.times, c.values, tol, **_model(c))
    assert seen & {("euler", "LINEAR"), ("quat", "CUBICSPLINE")}


# ----------------------------------------------------------------------------- optimality

def _dp_minimum(t, q, tol, probes=4):
    """True minimum number of kept LINEAR keys meeting the bound at the same probes:
    shortest path over all key pairs, each segment checked with the public slerp."""
    n = len(t)
    T = probe_times(t, probes)
    R = sample_slerp(t, q, T)
    Q = fix_sign_flips(normalize(q))
    p1 = probes + 1
    lim = tol * (1 + 1e-12) + 1e-15
    best = np.full(n, n + 1)
    best[0] = 1
    for j in range(1, n):
        for i in range(j - 1, -1, -1):
            if best[i] + 1 >= best[j]:
                continue                     # cannot improve: no need to check the segment
            sl = slice(i * p1, j * p1 + 1)
            u = (T[sl] - t[i]) / (t[j] - t[i])
            m = u.shape[0]
            o = slerp(np.broadcast_to(Q[i], (m, 4)), np.broadcast_to(Q[j], (m, 4)), u)
            if j - i > 1 and np.dot(Q[i], Q[j]) < 0:
                continue
            if angle_between(R[sl], o).max() <= lim:
                best[j] = best[i] + 1
    return int(best[-1])


def _longest_real_channel():
    c = max(_channels("gltf_robotexpressive/RobotExpressive.glb"), key=lambda c: c.num_keys)
    return c.times, c.values


def test_optimality_gap_against_dynamic_programming():
    rng = np.random.default_rng(7)
    tracks = [_smooth_quats(rng, n, noise, 0.2)[:2] for n, noise in ((240, 1e-5), (160, 1e-4),
                                                                 (120, 1e-3))]
    tracks.append(_longest_real_channel())     # its feasible ends are not always an interval
    gaps = []
    for t, q in tracks:
        for tol in (0.05 * DEG, 0.5 * DEG):
            got = reduce_keys(t, q, tol).num_keys
            best = _dp_minimum(t, q, tol)
            assert best <= got <= 1.10 * best, (len(t), tol, got, best)
            gaps.append(got / best - 1)
            assert reduce_keys(t, q, tol, lookahead=4).num_keys <= 1.10 * best
    assert max(gaps) < 0.10
    assert min(len(t) for t, _ in tracks) > 19          # the tracks are reduced at all


# ----------------------------------------------------------------------------- cubic output

def _velocity(times, q, in_t, out_t, at, h):
    """Angular velocity (rad/s, body frame) of the glTF playback at ``at`` by a one-sided
    difference over ``h`` (h < 0: from the left)."""
    a = sample_cubicspline(times, in_t, q, out_t, at)
    b = sample_cubicspline(times, in_t, q, out_t, at + h)
    return 2.0 * quat_log(fix_sign_flips_pairs(quat_multiply(quat_conjugate(a), b))) / h[:, None]


def fix_sign_flips_pairs(r):
    return r * np.where(r[..., 3:] < 0, -1.0, 1.0)



def _assert_c1(times, q, in_t, out_t):
    dt = np.diff(times)
    tk = times[1:-1]
    h = 1e-6 * np.minimum(dt[:-1], dt[1:])
    wl = _velocity(times, q, in_t, out_t, tk, -h)
    wr = _velocity(times, q, in_t, out_t, tk, h)
    mag = np.maximum(np.linalg.norm(wl, axis=1), np.linalg.norm(wr, axis=1))
    diff = np.linalg.norm(wl - wr, axis=1)
    assert np.all(diff <= 0.01 * mag + 1e-6), (diff / np.maximum(mag, 1e-300)).max()
    return mag


def test_cubic_tangents_follow_the_spherical_bezier(rng):
    t, q, _ = _smooth_quats(rng, 200, 0.0, 0.5)
    q = fix_sign_flips(q)
    tin, tout = cubic_tangents(t, q)
    np.testing.assert_allclose(tin[1:-1], tout[1:-1], atol=1e-12)      # one tangent per key
    np.testing.assert_allclose(np.einsum("ij,ij->i", tin, q), 0, atol=1e-12)   # on S3
    dense = np.linspace(t[0], t[-1], 5000)
    herm = sample_cubicspline(t, tin, q, tout, dense)
    bez = sample_bezier(t, q, dense)
    assert angle_between(herm, bez).max() < 1e-4    # the same curve up to the Hermite form
    mag = _assert_c1(t, q, tin, tout)
    assert mag.min() > 0.01                          # moving: the check is not vacuous
    # negating a key negates its tangents (signs consistent across each key)
    q2 = q.copy()
    q2[5:] *= -1
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(cubic_tangents(t, q2)[1][4], tout[4])


@pytest.mark.parametrize("tol_deg", [0.05, 0.5])
def test_cubic_output_is_c1_and_within_tolerance(rng, tol_deg):
    tol = tol_deg * DEG
    for noise, speed in ((0.0, 0.3), (1e-5, 0.3)):
        t, q, _ = _smooth_quats(rng, 400, noise, speed)
        r = _check(t, q, tol, cubic=True)
        _assert_c1(t[r.indices], r.quats, *r.tangents)
        lin = reduce_keys(t, q, tol)
        assert r.num_keys < lin.num_keys          # smooth motion: far fewer keys
    # noisy keys: the C1 curve through all of them still leaves the corners of the input's
    # piecewise slerp by more than a tight bound: ok is False, the error is reported as measured
    t, q, _ = _smooth_quats(rng, 100, 0.01, 1.0)
    r = reduce_keys(t, q, 0.01 * DEG, cubic=True)
    assert not r.ok and r.max_error > 0.01 * DEG and r.num_keys > 90
    tr_err = playback_error(dict(times=t, values=q),
                            dict(times=t[r.indices], values=r.quats, interpolation="CUBICSPLINE",
                                 in_tangents=r.tangents[0], out_tangents=r.tangents[1]))
    assert tr_err == pytest.approx(r.max_error, rel=1e-6)


def _smooth_hermite(n):
    t = np.linspace(0.0, 4.0, n)

    def f(x):
        return quat_from_euler(np.stack([np.sin(x), 0.5 * np.cos(0.7 * x), 0.3 * x], 1), "xyz")
    q = fix_sign_flips(f(t))
    eps = 1e-6
    d = (f(t + eps) - f(t - eps)) / (2 * eps)
    d *= np.where(np.einsum("ij,ij->i", f(t), q) < 0, -1.0, 1.0)[:, None]
    return t, q, d


def test_cubic_output_of_cubicspline_and_real_input(rng):
    t, q, d = _smooth_hermite(80)
    kw = dict(interpolation="CUBICSPLINE", in_tangents=d, out_tangents=d)
    r = _check(t, q, 0.05 * DEG, cubic=True, **kw)
    _assert_c1(t[r.indices], r.quats, *r.tangents)
    assert r.num_keys < 40
    kin = kc = kl = 0
    for c in _channels("gltf_fox/Fox.glb"):
        r = reduce_keys(c.times, c.values, 0.5 * DEG, cubic=True)
        lin = reduce_keys(c.times, c.values, 0.5 * DEG)
        if r.ok:
            _check(c.times, c.values, 0.5 * DEG, cubic=True)
            if r.num_keys > 2:
                _assert_c1(c.times[r.indices], r.quats, *r.tangents)
        kin, kl = kin + c.num_keys, kl + lin.num_keys
        kc += r.num_keys if r.ok else lin.num_keys
    assert kc < kin and kl < kin


def test_local_cubic_tangents_equal_the_full_construction(rng):
    t, q, _ = _smooth_quats(rng, 30, 1e-3, 1.0)
    q = fix_sign_flips(q)
    q[7:] *= -1                                    # the track's own signs need not be fixed
    k = np.array([0, 3, 4, 9, 15, 16, 29])
    tr = _Track(t, q, "LINEAR", "quat", None, None, None, True, 4)
    tin, tout = cubic_tangents(t[k], fix_sign_flips(q[k]))
    sg = np.where(np.einsum("ij,ij->i", fix_sign_flips(q[k]), tr.Q[k]) < 0, -1.0, 1.0)
    for m in range(len(k) - 1):
        prev = k[m - 1] if m else None
        nxt = k[m + 2] if m + 2 < len(k) else None
        a, b = tr.local_tangents(prev, k[m], k[m + 1], nxt)
        np.testing.assert_allclose(a, sg[m] * tout[m], atol=1e-12)
        np.testing.assert_allclose(b, sg[m + 1] * tin[m + 1], atol=1e-12)


def test_fast_slerp_reach_table_equals_the_generic_one(rng, monkeypatch):
    from pipeline.core import reduce as red
    from pipeline.core.reduce import _reach_table, _reach_table_slerp
    monkeypatch.setattr(red, "_TABLE_CHUNK", 700)        # several chunks of start keys
    for noise, tol in ((1e-4, 0.05 * DEG), (1e-3, 0.5 * DEG), (1e-5, 0.01 * DEG)):
        t, q, _ = _smooth_quats(rng, 3000, noise, 0.5)
        q = q * np.where(rng.random(len(q)) < 0.1, -1.0, 1.0)[:, None]
        tr = _Track(t, q, "LINEAR", "quat", None, None, None, False, 4)
        fast = _reach_table_slerp(tr, tol, 8)
        slow = _reach_table(tr, tol, 8)
        assert np.array_equal(fast, slow)
        assert fast.max() > 1 and fast[:-1].min() >= 1
