"""core/reduce_slerp.py, the fast path of reduce_keys for quaternion LINEAR tracks: the same
kept keys as the generic path (or fewer, with the bound still exact), a sound screening (a
segment it passes meets the bound at every probe, one it fails does not), and the interval
bound it skips the inner probes with.
"""
from __future__ import annotations

import numpy as np
import pytest

import pipeline
from pipeline.clean import clean_channel
from pipeline.core import fix_sign_flips, quat_from_euler
from pipeline.core import reduce as red
from pipeline.core import reduce_slerp as rs
from pipeline.core.quat import normalize
from pipeline.core.reduce import playback_error, reduce_keys

from helpers import SHARED_ASSETS

DEG = np.pi / 180


def _reference(monkeypatch, t, q, tol):
    with monkeypatch.context() as m:
        m.setattr(red, "_FAST_MIN", np.inf)             # the generic path
        return reduce_keys(t, q, tol)


def _assert_bound(t, q, r, tol):
    k = r.indices
    out = dict(times=t[k], values=q[k]) if k.shape[0] > 1 else dict(times=t[:1], values=q[:1])
    e = playback_error(dict(times=t, values=q), out)
    assert e <= tol * (1 + 1e-9) + 1e-12, (e, tol)
    assert r.max_error == pytest.approx(e, rel=1e-6, abs=1e-12)


def _track(rng, n, noise, speed, flips=0.1, uniform=False):
    t = np.arange(n) / 30.0 if uniform else np.cumsum(rng.uniform(0.01, 0.06, n))
    f = rng.uniform(0.3, 3.0, 3) * speed
    e = np.stack([np.sin(t * f[0]) * 1.5, np.cos(t * f[1]) * 0.9, np.sin(t * f[2] + 1) * 2.0], 1)
    e += rng.normal(0, noise, e.shape)
    q = quat_from_euler(e, "xyz")
    return t, q * np.where(rng.random(n) < flips, -1.0, 1.0)[:, None]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_same_keys_as_the_generic_path_on_random_tracks(rng, monkeypatch, seed):
    rng = np.random.default_rng(seed)
    for noise, speed, n, uniform in ((1e-5, 0.3, 1500, False), (1e-4, 1.0, 800, True),
                                     (1e-3, 2.0, 600, False), (0.05, 1.0, 300, True),
                                     (1e-7, 0.05, 2500, True)):
        t, q = _track(rng, n, noise, speed, uniform=uniform)
        for tol in (0.01 * DEG, 0.1 * DEG, 2.0 * DEG):
            fast = reduce_keys(t, q, tol)
            ref = _reference(monkeypatch, t, q, tol)
            _assert_bound(t, q, fast, tol)
            assert fast.num_keys <= ref.num_keys, (n, noise, tol)
            assert fast.num_keys >= 0.97 * ref.num_keys      # not a different algorithm


def _real_channels():
    for rel in ("gltf_fox/Fox.glb", "gltf_cesiumman/CesiumMan.glb",
                "gltf_robotexpressive/RobotExpressive.glb", "gltf_raylib_robot/robot.glb"):
        for ch in pipeline.read(SHARED_ASSETS / rel).channels:
            c, _ = clean_channel(ch)
            if c.num_keys > 2 and c.is_quat and c.interpolation == "LINEAR":
                yield c


def test_same_keys_as_the_generic_path_on_real_tracks(monkeypatch):
    kf = kr = same = total = 0
    for c in _real_channels():
        for tol in (0.01 * DEG, 0.05 * DEG, 0.5 * DEG):
            fast = reduce_keys(c.times, c.values, tol)
            ref = _reference(monkeypatch, c.times, c.values, tol)
            _assert_bound(c.times, c.values, fast, tol)
            assert fast.num_keys <= ref.num_keys
            kf, kr = kf + fast.num_keys, kr + ref.num_keys
            same += np.array_equal(fast.indices, ref.indices)
            total += 1
    assert total > 50 and kf <= kr
    assert same >= 0.9 * total


def test_long_segments_beyond_the_windows(monkeypatch):
    # a slow uniform spin with tiny noise: segments far longer than 64 intervals (galloping)
    rng = np.random.default_rng(5)
    n = 3000
    t = np.arange(n) / 60.0
    ang = 0.2 * t + rng.normal(0, 1e-7, n)
    q = np.stack([np.zeros(n), np.sin(ang / 2), np.zeros(n), np.cos(ang / 2)], 1)
    q[:, 0] = 1e-5 * np.sin(0.7 * t)
    q = normalize(q)
    tol = 0.01 * DEG
    fast = reduce_keys(t, q, tol)
    ref = _reference(monkeypatch, t, q, tol)
    _assert_bound(t, q, fast, tol)
    assert np.diff(fast.indices).max() > rs._WINDOW_MAX
    assert fast.num_keys <= ref.num_keys


def test_screening_is_sound(rng):
    """Every segment the screening passes meets the bound at every probe (exact kernels),
    every one it fails does not; only the ambiguous ones are left to the exact check."""
    for noise, speed, tol in ((1e-6, 0.1, 0.01 * DEG), (1e-5, 0.2, 0.1 * DEG),
                              (1e-4, 1.0, 2.0 * DEG)):
        t, q = _track(rng, 600, noise, speed)
        Q = fix_sign_flips(normalize(q))
        tr = rs.SlerpTrack(t, Q, tol)
        i = rng.integers(0, 560, 4000)
        d = rng.integers(2, 24, 4000)
        st = tr.screen(i, d)
        exact = tr.seg_errors(i, i + d)
        c = np.einsum("ij,ij->i", Q[i], Q[i + d])
        feasible = (exact <= tol) & (c >= 0)
        assert np.all(feasible[st == 1]) and not np.any(feasible[st == 0])
        assert (st == 1).sum() > 50 and (st == 0).sum() > 50        # not vacuous
        assert (st == 2).mean() < 0.2
        # the table's slices give the same decisions as the ragged screening
        best = tr.reach_table()
        for k in rng.integers(0, 590, 50):
            ok = [d for d in range(2, rs._TABLE + 1)
                  if k + d <= 599 and tr.ok(np.array([k]), np.array([d]))[0]]
            assert best[k] == (max(ok) if ok else 1)


def test_interval_bound_holds_on_random_arcs(rng):
    """Inside an input interval the error is at most (1 + kappa) times the larger error at
    its two keys (the bound the screening and the final measurement skip probes with)."""
    m = 20000
    a_all = rng.uniform(1e-4, 0.45, m)                   # reference arc (half angle)
    L = rng.uniform(1e-5, 0.03, m)                       # half bound
    x0 = normalize(rng.normal(size=(m, 4)))
    tang = rng.normal(size=(m, 4))
    tang -= np.einsum("ij,ij->i", tang, x0)[:, None] * x0
    tang = normalize(tang)
    x1 = x0 * np.cos(a_all)[:, None] + tang * np.sin(a_all)[:, None]

    def perturb(x, th):
        v = rng.normal(size=x.shape)
        v -= np.einsum("ij,ij->i", v, x)[:, None] * x
        v = normalize(v)
        return x * np.cos(th)[:, None] + v * np.sin(th)[:, None]
    y0 = perturb(x0, L * rng.uniform(0, 1, m))
    y1 = perturb(x1, L * rng.uniform(0, 1, m))
    # half of them: both ends pushed the same way off the arc's plane (the geodesic through
    # them bulges away in the middle: the 1 / cos(a / 2) part of the factor)
    h = m // 2
    nrm = rng.normal(size=(h, 4))
    for b in (x0[:h], tang[:h]):
        nrm -= np.einsum("ij,ij->i", nrm, b)[:, None] * b
    nrm = normalize(nrm)
    th = L[:h][:, None]
    y0[:h] = x0[:h] * np.cos(th) + nrm * np.sin(th)
    y1[:h] = x1[:h] * np.cos(th) + nrm * np.sin(th)
    f = np.linspace(0, 1, 41)[None, :]
    xs = rs.slerp_short(x0[:, None], x1[:, None], f)
    ys = rs.slerp_short(y0[:, None], y1[:, None], f)
    inner = rs.angle_unit(xs, ys).max(axis=1) / 2       # half angles
    ends = np.maximum(rs.angle_unit(x0, y0), rs.angle_unit(x1, y1)) / 2
    kap = 0.6 * (a_all + 2 * L) + a_all ** 2 + L ** 2
    assert np.all(inner <= ends * (1 + kap) + 1e-12)
    excess = inner / np.maximum(ends, 1e-300) - 1
    assert (excess > 1e-9).mean() > 0.01                 # inner probes can exceed the keys
    assert (excess / kap).max() > 0.02                   # and the factor is not vacuous


def test_fast_repair_keys_equals_the_generic_one(rng, monkeypatch):
    """repair_keys (USD joints sharing one time axis) on quaternion LINEAR tracks: the same
    repaired keys and measured error as the generic path, from a far too coarse start."""
    for noise, tol in ((1e-4, 0.05 * DEG), (1e-3, 0.5 * DEG)):
        t, q = _track(rng, 500, noise, 0.5)
        start = np.array([0, 120, 499])
        fast = red.repair_keys(t, q, start, tol)
        with monkeypatch.context() as m:
            m.setattr(red, "_FAST_MIN", np.inf)
            ref = red.repair_keys(t, q, start, tol)
        assert fast.num_keys > 3 and fast.ok
        assert np.array_equal(fast.indices, ref.indices)
        assert fast.max_error == pytest.approx(ref.max_error, rel=1e-6)


def test_windows_top_down_and_all_at_once_agree(monkeypatch):
    """The two ways of finding a start's farthest end in a window give the same ends."""
    t, q = _track(np.random.default_rng(0), 900, 1e-6, 0.05, uniform=True)
    tr = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), 0.02 * DEG)
    S = np.arange(0, 850, 3)
    for d0, d1 in rs._windows(rs._TABLE):
        top, etop = tr._window(S, d0, d1)
        monkeypatch.setattr(rs, "_DESCEND", 0)
        every, _ = tr._window(S, d0, d1)
        monkeypatch.setattr(rs, "_DESCEND", 64)
        assert np.array_equal(top, every)
        assert (top > 0).any() and (top < d1).any()       # both outcomes occur
        # the segment maxima the walk hands to the final measure: the largest key E of
        # each chosen segment, as the measure computes it
        r = np.flatnonzero((top > 0) & np.isfinite(etop))
        assert r.size > 10
        i, j = S[r], S[r] + top[r]
        owner, off = rs._ragged(j - i - 1)
        k = i[owner] + off + 1
        cs, ss, rate = tr._chords(i, j)
        e = tr._inner_E(k, i[owner], j[owner], cs[owner], ss[owner], rate[owner])
        want = np.maximum.reduceat(e, np.cumsum(j - i - 1) - (j - i - 1))
        assert np.allclose(etop[r], want, rtol=1e-6, atol=1e-14)


def test_measure_from_the_walks_segment_maxima_is_the_full_measure():
    """The final measure restricted by the walk's per-segment key maxima flags the same
    intervals as the one over every key: the same maximum error, the same violations."""
    rng = np.random.default_rng(5)
    for noise, tol in ((1e-5, 0.01 * DEG), (1e-3, 0.3 * DEG)):
        t, q = _track(rng, 3000, noise, 0.3)
        tr = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), tol)
        kept = tr.walk()
        seg = tr.segE[kept[:-1]]
        assert np.isfinite(seg).mean() > 0.9
        assert tr.measure(kept, seg) == tr.measure(kept) and tr.measure(kept)[0] > 0.5 * tol
        # too few keys (violations), nothing known: the same bad intervals and errors
        few = kept[::3] if kept[-1] == kept[::3][-1] else np.append(kept[::3], kept[-1])
        w0, b0 = tr.measure(few)
        w1, b1 = tr.measure(few, np.full(few.shape[0] - 1, np.nan))
        assert w0 == w1 > tol and np.array_equal(b0[0], b1[0]) and np.array_equal(b0[1], b1[1])


def _bulging_segments(rng, m):
    """A track of ``m`` 4-key groups: a segment's ends on a great circle, its two inner keys
    pushed off it the same way (the input's arc between them bulges further out in the
    middle: its inner probes are worse than its keys)."""
    A = normalize(rng.normal(size=(m, 4)))
    T = rng.normal(size=(m, 4))
    T = normalize(T - np.einsum("ij,ij->i", T, A)[:, None] * A)
    N = rng.normal(size=(m, 4))
    for b in (A, T):
        N -= np.einsum("ij,ij->i", N, b)[:, None] * b
    N = normalize(N)
    w = rng.uniform(0.3, 0.9, m)[:, None]                 # the chord's angle on S3
    dl = rng.uniform(1e-4, 1e-3, m)[:, None]
    keys = [A] + [normalize(A * np.cos(f * w) + T * np.sin(f * w) + dl * N)
                  for f in (1 / 3, 2 / 3)] + [A * np.cos(w) + T * np.sin(w)]
    q = np.stack(keys, 1).reshape(-1, 4)
    t = (np.arange(4 * m) + np.repeat(np.arange(m), 4)).astype(np.float64) / 30.0
    return t, fix_sign_flips(q)


def _probe_args(tr, t, Q, i, d):
    """probe_status's chord arguments and the key maxima (as the table hands them over)."""
    c = np.einsum("ij,ij->i", Q[i], Q[i + d])
    sn = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    rate = np.arctan2(sn, c) / (t[i + d] - t[i])
    lens = d - 1
    own, off = rs._ragged(lens)
    k = i[own] + off + 1
    ek = tr._inner_E(k, i[own], (i + d)[own], c[own], sn[own], rate[own])
    return c, 1.0 / sn, rate, np.maximum.reduceat(ek, np.cumsum(lens) - lens)


@pytest.mark.parametrize("table", [True, False])
def test_probe_screen_is_sound(rng, table):
    """probe_status (E at the inner probes, from the keys' dots): every segment it passes
    meets the bound at every probe (exact kernels), every one it fails does not; it
    decides segments whose keys pass but whose inner probes do not (bulging arcs: the bound
    between their key and probe maxima, then just over their error), and the random
    segments of random tracks near the bound, leaving few to the exact check; with and
    without the table's dots."""
    t, Q = _bulging_segments(rng, 300)
    i = np.arange(300) * 4
    d = np.full(300, 3)
    tr1 = rs.SlerpTrack(t, Q, 1.0)
    exact = tr1.seg_errors(i, i + d)
    c, inv, rate, ekey = _probe_args(tr1, t, Q, i, d)
    keyang = 2.0 * np.sqrt(ekey)
    assert np.all(exact > keyang * (1 + 1e-4))            # the probes are worse
    for s in rng.choice(300, 8, replace=False):
        for lim in (0.5 * (exact[s] + keyang[s]), exact[s] * (1 + 1e-5)):
            tr = rs.SlerpTrack(t, Q, lim)
            if table:
                tr.reach_table()
            st = tr.probe_status(i, i + d, c, inv, rate, ekey)
            assert np.all(exact[st == 1] <= lim) and np.all(exact[st == 0] > lim)
            assert st[s] == (1 if lim > exact[s] else 0)      # the probes decided it
    nnear = namb = 0
    for noise, speed, n in ((1e-5, 0.5, 500), (1e-4, 1.0, 400), (3e-5, 2.0, 500)):
        t, q = _track(rng, n, noise, speed)
        Q = fix_sign_flips(normalize(q))
        i = rng.integers(0, n - 40, 3000)
        d = np.where(rng.random(3000) < 0.8, rng.integers(2, rs._TABLE + 1, 3000),
                     rng.integers(9, 30, 3000))
        tr1 = rs.SlerpTrack(t, Q, 1.0)
        exact = tr1.seg_errors(i, i + d)
        c, inv, rate, ekey = _probe_args(tr1, t, Q, i, d)
        ok = (c >= 0) & (inv <= 1e6)
        i, d, exact, c, inv, rate, ekey = (x[ok] for x in (i, d, exact, c, inv, rate, ekey))
        for lim in np.quantile(exact[exact < 0.02], [0.3, 0.6, 0.9]):
            tr = rs.SlerpTrack(t, Q, lim)
            if table:
                tr.reach_table()
            st = tr.probe_status(i, i + d, c, inv, rate, ekey)
            assert np.all(exact[st == 1] <= lim) and np.all(exact[st == 0] > lim)
            near = np.abs(exact / lim - 1) < 3e-2
            namb += (st[near] == 2).sum()
            nnear += near.sum()
    assert nnear > 100 and namb <= 0.05 * nnear           # (a quantile is some error)


def test_probe_status_in_scratch_rows_is_the_allocated_one(rng):
    """probe_status's temporaries in the buffer's scratch rows (segments whose probes fit
    in a row) give the statuses of the same segments evaluated in fresh arrays (too many
    to fit), with and without the table's dots; the table's results are unchanged by it."""
    t, q = _track(rng, 600, 3e-5, 1.0)
    Q = fix_sign_flips(normalize(q))
    i = rng.integers(0, 600 - 12, 4000)
    d = rng.integers(2, rs._TABLE + 1, 4000)
    tr1 = rs.SlerpTrack(t, Q, 1.0)
    exact = tr1.seg_errors(i, i + d)
    c, inv, rate, ekey = _probe_args(tr1, t, Q, i, d)
    ok = (c >= 0) & (inv <= 1e6)
    i, d, exact, c, inv, rate, ekey = (x[ok] for x in (i, d, exact, c, inv, rate, ekey))
    for table in (True, False):
        for lim in np.quantile(exact, [0.3, 0.7]):
            tr = rs.SlerpTrack(t, Q, lim)
            if table:
                best = tr.reach_table().copy()
            p1 = tr.p1
            assert p1 * d.sum() > tr.n                        # all at once: allocated
            st = tr.probe_status(i, i + d, c, inv, rate, ekey)
            assert np.all(exact[st == 1] <= lim) and np.all(exact[st == 0] > lim)
            assert (st == 1).any() and (st == 0).any()
            step = 12                                         # a chunk: in scratch rows
            for s0 in range(0, i.shape[0], step):
                sl = slice(s0, s0 + step)
                assert p1 * d[sl].sum() <= tr.n
                got = tr.probe_status(i[sl], i[sl] + d[sl], c[sl], inv[sl], rate[sl],
                                      ekey[sl])
                assert np.array_equal(got, st[sl])
            if table:
                assert np.array_equal(tr.reach_table(), best)


def test_table_blocks_agree_with_rows_and_exact(rng, monkeypatch):
    """The table's dots and screens in blocks of starts (long tracks) give the same farthest
    ends and key maxima as row by row, and the exact farthest end at the blocks' edges and
    the track's end."""
    monkeypatch.setattr(rs, "_SCREEN_BLOCK", 1000)
    t, q = _track(rng, 5200, 1e-6, 0.3)
    Q = fix_sign_flips(normalize(q))
    tol = 0.05 * DEG
    for other in range(2):            # pooled buffers holding another track's table
        t0, q0 = _track(rng, 5200, 1e-6, 0.3)
        tr0 = rs.SlerpTrack(t0, fix_sign_flips(normalize(q0)), tol)
        tr0.reach_table()
        rs._give_buffer(tr0)
    tr = rs.SlerpTrack(t, Q, tol)
    best = tr.reach_table().copy()
    segE = tr.segE.copy()
    rs._give_buffer(tr)
    with monkeypatch.context() as m:
        m.setattr(rs, "_SCREEN_MIN", np.inf)
        tr2 = rs.SlerpTrack(t, Q, tol)
        assert np.array_equal(tr2.reach_table(), best)
        assert np.array_equal(tr2.segE, segE, equal_nan=True)
    assert len(set(best[:-9].tolist())) == rs._TABLE           # every length occurs
    edges = np.concatenate([np.arange(1000, 5200, 1000)[:, None] + np.arange(-12, 4),
                            np.arange(5200 - 12, 5199)[None]], axis=None)
    for k in edges:
        ok = [d for d in range(2, rs._TABLE + 1)
              if k + d <= 5199 and tr2.ok(np.array([k]), np.array([d]))[0]]
        assert best[k] == (max(ok) if ok else 1), k


def test_table_of_short_tracks_is_exact(rng):
    """Tracks of a few keys (fewer than the table's lengths, shorter than a screen block):
    every start's farthest end is the exact one."""
    for n in (3, 5, 9, 10, 17, 40, 64, 130):
        t, q = _track(rng, n, 1e-6, 0.3)
        tr = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), 0.05 * DEG)
        best = tr.reach_table()
        for k in range(n - 2):
            ok = [d for d in range(2, min(rs._TABLE, n - 1 - k) + 1)
                  if tr.ok(np.array([k]), np.array([d]))[0]]
            assert best[k] == (max(ok) if ok else 1), (n, k)


def test_unit_rows_in_blocks_from_float32_and_negated_rows(rng):
    """unit_rows (blocks of _TAB_BLOCK keys) is fix_sign_flips(normalize(q)) bit for bit, from
    float64 or float32 values, and with ``neg`` that of the values with those rows negated."""
    n = 2 * rs._TAB_BLOCK + 123
    t, q = _track(rng, n, 1e-4, 0.5, flips=0.0)
    q *= rng.uniform(0.999, 1.001, (n, 1))                     # not unit
    for v in (q, q.astype(np.float32)):
        neg = np.sort(rng.choice(n, 500, replace=False))
        v2 = np.array(v, dtype=np.float64)
        v2[neg] *= -1.0
        want = fix_sign_flips(normalize(v2))
        Q, C, c1, buf = rs.unit_rows(v, neg)
        assert np.array_equal(Q, want)
        assert np.array_equal(c1, rs.consecutive_dots(np.ascontiguousarray(want.T)))
        rs.release(buf)
        Q, C, c1, buf = rs.unit_rows(v2)                     # (flips: the sign fix runs)
        assert np.array_equal(Q, want)
        rs.release(buf)
    bad = q.copy()
    bad[n - 5] = np.nan                                        # in the last block
    with pytest.raises(ValueError, match=f"index {n - 5}"):
        rs.unit_rows(bad)


def test_track_factors_in_blocks(rng):
    """SlerpTrack's per-interval factors (computed in blocks) are the whole-array formula's."""
    n = 2 * rs._TAB_BLOCK + 77
    t, q = _track(rng, n, 1e-3, 3.0)
    q[1000:1010] = quat_from_euler(rng.uniform(-3, 3, (10, 3)), "xyz")     # big arcs: inf
    Q = fix_sign_flips(normalize(q))
    tol = 0.05 * DEG
    tr = rs.SlerpTrack(t, Q, tol)
    c1 = rs.consecutive_dots(np.ascontiguousarray(Q.T))
    L = 0.5 * tol
    a = np.arctan2(np.sqrt(np.maximum(1.0 - c1 * c1, 0.0)), np.abs(c1))
    fi = (1.0 + (0.6 * (a + 2.0 * L) + a * a + L * L)) ** 2 * (1.0 + tr.rel)
    fi[a + 2.0 * L > 0.5] = np.inf
    assert np.isinf(fi).sum() >= 5
    assert tr._fmax == tr.Fint.max() == np.inf
    ok = rs.SlerpTrack(t[:900], Q[:900], tol)                 # (no big arc)
    assert np.isfinite(ok.Fint).all() and ok._fmax == ok.Fint.max()
    np.testing.assert_allclose(tr.Fint, fi, rtol=1e-15)
    want = np.concatenate([fi[:1], np.maximum(fi[:-1], fi[1:]), fi[-1:]])
    np.testing.assert_allclose(tr.Fkey, want, rtol=1e-15)
    assert np.array_equal(tr.dt, np.diff(t))


def test_range_max(rng):
    x = rng.random(1000)
    cut = np.unique(np.concatenate([[0, 1000], rng.choice(np.arange(1, 1000), 80)]))
    a, b = cut[:-1], cut[1:]
    pick = rng.random(a.shape[0]) < 0.5
    pick[-1] = True                                            # a range ending with x
    got = rs._range_max(x, a[pick], b[pick])
    assert np.array_equal(got, [x[i:j].max() for i, j in zip(a[pick], b[pick])])


def test_reduce_keys_negate_is_the_negated_values(rng, monkeypatch):
    """``negate``: the reduction of the values with those rows negated, bit for bit, on the
    slerp path and the generic one."""
    t, q = _track(rng, 3000, 1e-4, 0.5, flips=0.0)
    neg = np.flatnonzero(rng.random(3000) < 0.05)
    q2 = q.copy()
    q2[neg] *= -1.0
    for v, v2 in ((q, q2), (q.astype(np.float32), q2.astype(np.float32))):
        for tol in (0.01 * DEG, 0.5 * DEG):
            a = reduce_keys(t, v, tol, negate=neg)
            b = reduce_keys(t, v2, tol)
            assert np.array_equal(a.indices, b.indices) and a.max_error == b.max_error
    ref = _reference(monkeypatch, t, q2, 0.1 * DEG)
    with monkeypatch.context() as m:
        m.setattr(red, "_FAST_MIN", np.inf)
        got = reduce_keys(t, q, 0.1 * DEG, negate=neg[::-1])         # (any order)
    assert np.array_equal(got.indices, ref.indices) and got.max_error == ref.max_error
    with pytest.raises(ValueError, match="negate"):
        reduce_keys(t, q, 0.1 * DEG, negate=[3000])


def test_unit_rows_factors_are_the_tracks(rng):
    """unit_rows(..., lim) fills the factors SlerpTrack computes itself (bit for bit), also
    when its own sign fix runs (flips left in the values)."""
    n = 2 * rs._TAB_BLOCK + 5
    tol = 0.02 * DEG
    for flips in (0.0, 0.05):
        t, q = _track(rng, n, 1e-3, 2.0, flips=flips)
        Q, C, c1, buf, fmax = rs.unit_rows(q, None, tol)
        fi, fk = buf[rs._R_FINT, :n - 1].copy(), buf[rs._R_FKEY, :n].copy()
        tr = rs.SlerpTrack(t, Q.copy(), tol, 4, None, c1.copy())
        assert np.array_equal(fi, tr.Fint) and np.array_equal(fk, tr.Fkey)
        assert fmax == tr._fmax == tr.Fint.max()
        given = rs.SlerpTrack(t, Q, tol, 4, C, c1, buf, fmax)
        assert np.array_equal(given.Fint, tr.Fint) and given._fmax == fmax
        rs._give_buffer(given)


def _path_by_doubling(nxt):
    n = nxt.shape[0]
    jump, path = nxt.copy(), np.array([0])
    while path[-1] != n - 1:
        path = np.concatenate([path, jump[path]])
        jump = jump[jump]
    return path[:int(np.searchsorted(path, n - 1)) + 1]


def test_path_read_off_the_image_of_the_jump_is_the_doubling_path(rng, monkeypatch):
    """_path (the path read off the prefix and the image of f^32 after pruning, or plain
    doubling when pruning does not settle) is the path of plain pointer doubling: random
    greedy-like pointers (chains merge), interleaved chains that never merge (pruning gives
    up: the doubling goes on), short paths, long jumps."""
    cases = []
    for n in (2, 3, 40, 70, 1000, 20000):
        for kind in range(4):
            i = np.arange(n)
            if kind == 0:
                step = rng.integers(1, 9, n)
            elif kind == 1:
                step = np.where(rng.random(n) < 0.02, rng.integers(9, 200, n), rng.integers(1, 4, n))
            elif kind == 2:
                step = np.full(n, 2)                         # even and odd chains never merge
            else:
                step = np.ones(n, dtype=np.intp)
            nxt = np.minimum(i + step, n - 1)
            nxt[-1] = n - 1
            cases.append(nxt)
    used = []
    real = rs._path_in
    monkeypatch.setattr(rs, "_path_in", lambda *a: used.append(real(*a)) or used[-1])
    for nxt in cases:
        given = nxt.copy()
        got = rs._path(given)
        assert np.array_equal(got, _path_by_doubling(nxt)) and got.dtype == np.intp
        assert np.array_equal(given, nxt)                    # (nxt is only read)
    assert sum(u is not None for u in used) >= 6             # (the image reading was used)
    assert any(u is None for u in used)                      # (and gave up on some)
    monkeypatch.undo()
    assert rs._path_in(np.minimum(np.arange(500) + 2, 499), *_jump_prefix(500)) is None


def test_path_in_takes_a_chain_of_candidates_as_the_path(rng, monkeypatch):
    """When the prefix and the image of f^32 form a chain from 0 to the end, _path_in returns
    them without a pruning pass (none allowed here); a candidate set that is no chain (keys
    off the path) still goes to the passes (none: None)."""
    monkeypatch.setattr(rs, "_PATH_PRUNE", 0)
    for n in (40, 1000, 20000):
        nxt = np.minimum(np.arange(n) + rng.integers(1, 9, n), n - 1)
        path = _path_by_doubling(nxt)
        if path.shape[0] <= 32:
            continue
        J = nxt.copy()
        for _ in range(5):
            J = J[J]
        J = J[path]                                   # (only the path's chains)
        J[0] = path[32]
        got = rs._path_in(nxt, J, path[:32])
        assert got is not None and np.array_equal(got, path)
        extra = J.copy()
        off = np.setdiff1d(np.arange(1, n - 1), path)
        extra[1] = off[-1]                            # a key off the path
        assert rs._path_in(nxt, extra, path[:32]) is None


def _jump_prefix(n):
    """f^32 and the first 32 path keys of the interleaved chains i -> i + 2."""
    nxt = np.minimum(np.arange(n) + 2, n - 1)
    J = nxt.copy()
    for _ in range(5):
        J = J[J]
    return J, np.arange(0, 64, 2)


def _reach_long_window_by_window(tr, starts):
    """The long starts' ends looked up window by window, each window's ambiguous pairs
    checked exactly before the next (the walk's rule, without deferring the exact checks)."""
    n = tr.n
    best = np.full(starts.shape[0], rs._TABLE)
    alive = np.arange(starts.shape[0])
    edge = rs._TABLE
    for d0, d1 in rs._windows(rs._TABLE):
        alive = alive[(best[alive] >= edge - rs._SCAN) & (starts[alive] + d0 <= n - 1)]
        if alive.size == 0:
            return starts + best
        far, _ = tr._window(starts[alive], d0, d1)
        upd = far > best[alive]
        best[alive[upd]] = far[upd]
        edge = d1
    for a in alive[best[alive] >= edge - rs._SCAN]:
        i = int(starts[a])
        if i + edge + 1 <= n - 1:
            best[a] = rs.reach(tr._ok1, i, n, i + int(best[a])) - i
    return starts + best


def _walk_round_by_round(tr):
    n = tr.n
    r = tr.reach_table().copy()
    nxt = np.arange(n) + r
    nxt[-1] = n - 1
    long = (r == rs._TABLE) & (np.arange(n) + rs._TABLE < n - 1)
    into = np.zeros(n, dtype=bool)
    into[nxt[~long]] = True
    into[0] = True
    todo = np.flatnonzero(long & into)
    done = np.zeros(n, dtype=bool)
    while todo.size:
        nxt[todo] = _reach_long_window_by_window(tr, todo)
        done[todo] = True
        tgt = np.zeros(n, dtype=bool)
        tgt[nxt[todo]] = True
        todo = np.flatnonzero(long & tgt & ~done)
    return rs._path(nxt)


def test_deferred_exact_checks_give_the_window_by_window_walk(monkeypatch):
    """The walk takes the long windows' ambiguous pairs as passing, checks them exactly at
    the end and goes on from the settled ends it did not follow: the same kept keys as
    checking them window by window (on tracks with long segments, ambiguous pairs, and
    segments past the windows)."""
    pending = []
    settle = rs.SlerpTrack._long_settle

    def counting(self, rounds):
        pending.append(sum(r.shape[0] for rnd in rounds if rnd.best is None
                           for _, r, _, _ in rnd.amb))
        return settle(self, rounds)
    monkeypatch.setattr(rs.SlerpTrack, "_long_settle", counting)
    rng = np.random.default_rng(11)
    tracks = [(_track(rng, 4000, 1e-6, 0.05, uniform=True), 0.02 * DEG)]
    # spins with a slight wobble: long segments, errors near the bound over wide intervals
    # (many ambiguous pairs), one with segments past the windows
    for rate, amp, f, tol in ((1.5, 3e-3, 0.3, 0.1), (3.0, 2e-3, 0.5, 0.1),
                              (0.6, 1e-3, 0.7, 0.05)):
        t = np.cumsum(rng.uniform(0.02, 0.05, 4000))
        q = np.stack([amp * np.sin(f * t), np.sin(rate * t / 2), amp * np.cos(1.3 * f * t),
                      np.cos(rate * t / 2)], 1)
        tracks.append(((t, q), tol * DEG))
    longest = 0

    def walks():
        nonlocal longest
        for (t, q), tol in tracks:
            tr = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), tol)
            kept = tr.walk()
            seg = tr.segE[kept[:-1]].copy()
            ref = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), tol)
            want = _walk_round_by_round(ref)
            assert np.array_equal(kept, want)
            longest = max(longest, int(np.diff(kept).max()))
            # the segment maxima handed to the measure: those of the chosen windows
            assert tr.measure(kept, seg) == ref.measure(want)
    walks()
    assert sum(pending) > 30                             # ambiguous pairs were deferred
    assert longest > rs._WINDOW_MAX                      # and galloping met
    # a screen that leaves most candidates to the exact check (sound: the exact check
    # decides them; many fail) gives the same walk
    coin = np.random.default_rng(1)

    def unsure(f):
        def g(self, gram, tb, fkc, rows, dd, *p):
            st, ep = f(self, gram, tb, fkc, rows, dd, *p)
            flip = coin.random(rows.shape[0]) < 0.75
            st[flip & (st != 2)] = 2
            ep[flip] = np.nan
            return st, ep
        return g
    for name in ("_window_longest", "_window_pairs"):
        monkeypatch.setattr(rs.SlerpTrack, name, unsure(getattr(rs.SlerpTrack, name)))
    pending.clear()
    walks()
    assert sum(pending) > 2000
    assert len(pending) > 2 * len(tracks)    # failing ones: the closure went on (settled again)


def test_longest_candidate_steps_match_the_ragged_checks():
    """A window's longest-candidate step on the window's rows gives the ragged check's
    statuses and key maxima bit for bit."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.02, 0.05, 1500))        # a spin with a slight wobble
    q = np.stack([3e-3 * np.sin(0.3 * t), np.sin(0.75 * t), 3e-3 * np.cos(0.4 * t),
                  np.cos(0.75 * t)], 1)
    tr = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), 0.1 * DEG)
    S = np.sort(rng.choice(1400, 300, replace=False))
    seen = set()
    for d0, d1 in rs._windows(rs._TABLE):
        W = d1 + 1
        w = rs._KEYS[:W, None] + S
        Cw = tr.columns().take(w, axis=1)
        tb = tr.t.take(w)
        tb -= tb[:1]
        fk = tr.Fkey.take(w)
        gram = rs._Win(list(Cw))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            D, P, odd = rs._middle_screen(gram, tb, d0, d1)
            fkc = np.maximum.accumulate(fk[1:], axis=0)
            for sub in (np.arange(S.shape[0]), np.sort(rng.choice(S.shape[0], 80, False))):
                top = rng.integers(0, D.shape[0], sub.shape[0])
                p = P[:, top, sub]
                a, ea = tr._window_longest(gram, tb, fkc, sub, D[top], p)
                b, eb = tr._window_pairs(gram, tb, fk, sub, D[top], p[0], p[1], p[2], p[3],
                                         odd[top, sub])
                assert np.array_equal(a, b)
                assert np.array_equal(ea, eb, equal_nan=True)
                seen |= set(a.tolist())
    assert seen == {0, 1, 2}                             # every status met


def test_exact_check_of_the_flagged_intervals_is_the_full_one(rng):
    """The walk's exact check of ambiguous segments evaluates only the intervals whose
    bound does not keep them within the limit: the same verdict as every probe's."""
    met = set()
    for noise, speed, tol, n in ((1e-6, 0.1, 0.01 * DEG, 800), (1e-5, 0.3, 0.1 * DEG, 800),
                                 (1e-4, 1.0, 1.0 * DEG, 600), (0.02, 2.0, 3.0 * DEG, 400)):
        t, q = _track(rng, n, noise, speed)
        tr = rs.SlerpTrack(t, fix_sign_flips(normalize(q)), tol)
        best = tr.reach_table()                   # (the tabulated dots, as in the walk)
        i = rng.integers(0, n - 70, 3000)
        j = i + rng.integers(1, 66, 3000)
        # and the borderline ones: the table's farthest ends and one past them
        k = np.arange(n - 10)
        i = np.concatenate([i, k, k])
        j = np.concatenate([j, k + best[k], k + best[k] + 1])
        want = tr.seg_errors(i, j) <= tol
        assert np.array_equal(tr._exact_ok(i, j), want)
        met |= set(want.tolist())
    assert met == {False, True}
