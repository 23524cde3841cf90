"""The one-pass scan and fix (core.scan) give the same results as the separate passes.

``scan_quats`` replaces ``diagnose_quats``' own dot products and the clean's second pass
(``check_quats`` + ``find_ambiguous_180`` + ``fix_sign_flips`` per run): these tests pin that
the indices, the fixed values (byte for byte, float32 tracks rounded once as the encoder
does) and the channel reports are the ones the separate passes give, on random tracks and
on tracks built to sit at every threshold."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline import core
from pipeline.clean import _clean_quat, _clean_quat_separate, _inspect, clean_channel
from pipeline.core import diagnostics as D
from pipeline.core.scan import fix_from_scan, fix_rows_from_scan, scan_quats
from pipeline.model import CUBICSPLINE, LINEAR, RotationChannel
from pipeline.options import CleanOptions


def _walk(rng, n, step=0.2, flip_rate=0.05):
    q = np.cumsum(rng.normal(0, step, (n, 4)), axis=0) + [0, 0, 0, 3]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[rng.random(n) < flip_rate] *= -1
    return q


def _edge_track(rng, dtype, unit_only=False):
    """A track with keys and steps at every threshold: ~180 degree steps with |dot| just
    below / above 1e-6 and exactly 0, norms at 1 +- 1e-3 (just in / out), zero, tiny and huge
    keys, NaN and inf."""
    q = _walk(rng, 400)
    for i, dot in zip(range(10, 400, 12), (0.0, 5e-7, -5e-7, 1e-6, -1e-6, 1.0000001e-6,
                                            -1.0000001e-6, 9.999999e-7, -9.999999e-7, 2e-6,
                                            -2e-6, 1e-5, -1e-5, 1.2e-5, -1.2e-5)):
        p = q[i - 1]
        r = rng.normal(size=4)
        r -= (r @ p) * p
        r /= np.linalg.norm(r)
        q[i] = dot * p + np.sqrt(1 - dot * dot) * r     # unit, dot with the previous = dot
    if unit_only:     # every key unit: the scan's fast path (min/max of the norms)
        return q.astype(dtype)
    for i, s in zip(range(200, 240, 3), (1 + 1e-3, 1 - 1e-3, 1 + 1.0000001e-3, 1 - 0.999999e-3,
                                         1.0011, 0.9989, 1.01, 0.99, 1e-3, 1e3, 1e-11, 1e16)):
        q[i] *= s
    q = q.astype(dtype)
    if dtype == np.float64:
        q[300] *= 1e154
        q[303] *= 1e-300
    q[330] = 0.0
    q[333] = [np.nan, 0, 0, 1]
    q[336] = [np.inf, 0, 0, 1]
    return q


def _separate(q, non_unit_tol, ambiguous_tol=D.AMBIGUOUS_TOL):
    q64 = np.asarray(q, dtype=np.float64)
    k = D.check_quats(q64, non_unit_tol)
    return (k["nan"], k["zero"], k["non_unit"], D.find_ambiguous_180(q64, ambiguous_tol),
            D.find_sign_flips(q64, ambiguous_tol=ambiguous_tol))


def _assert_scan_equal(q, tol):
    s = scan_quats(q, non_unit_tol=tol)
    nan, zero, nu, amb, flips = _separate(q, tol)
    for name, got, want in (("nan", s.nan, nan), ("zero", s.zero, zero),
                            ("non_unit", s.non_unit, nu), ("ambiguous", s.ambiguous, amb),
                            ("flips", s.flips, flips)):
        np.testing.assert_array_equal(got, want, err_msg=name)
    return s


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("tol", [1e-3, 1e-2, D.NON_UNIT_TOL])
def test_scan_equals_the_separate_detectors_at_every_threshold(rng, dtype, tol):
    q = _edge_track(rng, dtype)
    s = _assert_scan_equal(q, tol)
    assert s.nan.size == 2 and s.zero.size >= 1 and s.ambiguous.size >= 3 and s.flips.size > 5


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("tol", [1e-3, 1e-2])
def test_scan_fast_path_of_unit_tracks_equals_the_separate_detectors(rng, dtype, tol, monkeypatch):
    q = _edge_track(rng, dtype, unit_only=True)
    from pipeline.core import scan as S
    taken = []
    real = S._all_clearly_unit
    monkeypatch.setattr(S, "_all_clearly_unit", lambda *a: taken.append(real(*a)) or taken[-1])
    s = _assert_scan_equal(q, tol)
    assert taken and taken[0] is not None          # the fast path decided
    assert s.ambiguous.size >= 3 and s.flips.size > 5 and not s.non_unit.size


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_scan_equals_the_separate_detectors_on_random_tracks(rng, dtype):
    for n in (0, 1, 2, 3, 1000, 70_000):
        q = (_walk(rng, n) * rng.uniform(0.995, 1.005, (n, 1))).astype(dtype)
        _assert_scan_equal(q, 1e-3)
    # random signs and directions: about half the steps flip, some near 180 degrees
    q = rng.normal(size=(50_000, 4)).astype(dtype)
    _assert_scan_equal(q, 1e-3)


def test_scan_reuses_its_arrays_without_mixing_tracks(rng):
    """The screening arrays kept for the next track (per thread): longer, shorter, other
    dtype and non-unit tracks in turn, each scanned as on its own."""
    tracks = [(_walk(rng, n, flip_rate=0.02) * rng.uniform(0.99, 1.01, (n, 1))).astype(dt)
              for n, dt in ((30_000, np.float32), (700, np.float32), (30_001, np.float32),
                            (20_000, np.float64), (30_000, np.float32), (2, np.float64))]
    for q in tracks + tracks[::-1]:
        _assert_scan_equal(q, 1e-3)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-2, 2, width=32)] * 4), min_size=0, max_size=40),
       st.sampled_from([np.float32, np.float64]))
def test_scan_equals_the_separate_detectors_property(rows, dtype):
    q = np.array(rows, dtype=dtype).reshape(-1, 4)
    _assert_scan_equal(q, 1e-3)


def _reference_fix(q, tol, normalize=True, fix_flips=True):
    """The clean's separate passes (pipeline.clean._clean_quat_separate), float64."""
    ch = RotationChannel("t", np.arange(len(q), dtype=float), np.asarray(q, np.float64),
                         meta={"non_unit_tol": tol})
    rep = _inspect(ch)[0]
    return _clean_quat_separate(ch, CleanOptions(normalize=normalize, fix_flips=fix_flips), rep)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("normalize,fix_flips", [(True, True), (False, True), (True, False)])
def test_fix_from_scan_gives_the_separate_passes_bytes(rng, dtype, normalize, fix_flips):
    q = _edge_track(rng, dtype)
    q = q[np.isfinite(q).all(axis=1) & (np.linalg.norm(q.astype(float), axis=1) > 1e-9)]
    for track in (q, rng.normal(size=(20_000, 4)).astype(dtype),
                  _walk(rng, 30_000, flip_rate=0.01).astype(dtype)):
        ref, _, _, ref_changed = _reference_fix(track, 1e-3, normalize, fix_flips)
        s = scan_quats(track, non_unit_tol=1e-3)
        out, neg, norm_idx = fix_from_scan(track, s, normalize=normalize, fix_flips=fix_flips)
        assert out.dtype == track.dtype              # no float64 copy of a float32 track
        # float32: the reference's float64 values rounded once, as the glTF encoder does
        assert out.tobytes() == ref.astype(track.dtype).tobytes()
        changed = neg.copy()
        changed[norm_idx] = True
        np.testing.assert_array_equal(changed, ref_changed)
        # the same fix as the changed keys only: applied to a copy, the same bytes
        rows, keys, idx = fix_rows_from_scan(track, s, normalize=normalize, fix_flips=fix_flips)
        np.testing.assert_array_equal(rows, np.flatnonzero(ref_changed))
        np.testing.assert_array_equal(idx, norm_idx)
        assert keys.dtype == track.dtype and keys.shape == (rows.size, 4)
        patched = track.copy()
        patched[rows] = keys
        assert patched.tobytes() == out.tobytes()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("flip_rate", [0.001, 0.01, 0.3])
@pytest.mark.parametrize("ambiguous", [False, True])
def test_fix_rows_from_scan_is_fix_from_scan_at_the_changed_keys(rng, dtype, flip_rate,
                                                                ambiguous):
    """Sparse flip runs (the negated keys as ranges), dense ones and runs cut by ambiguous
    steps, with non-unit keys inside and outside negated runs: the changed keys, patched into
    a copy, are fix_from_scan's bytes."""
    for _ in range(3):
        q = _walk(rng, 4000, step=0.05, flip_rate=flip_rate)
        bad = rng.choice(4000, 40, replace=False)
        q[bad] *= rng.choice([0.9, 1.05, 3.0], size=(40, 1))
        if ambiguous:
            q[1500] = [0.5, 0.5, 0.5, 0.5]
            q[1501] = [0.5, -0.5, 0.5, -0.5]
        q = q.astype(dtype)
        s = scan_quats(q, non_unit_tol=1e-3)
        assert s.non_unit.size >= 30 and s.flips.size and bool(s.ambiguous.size) == ambiguous
        for normalize, fix_flips in ((True, True), (False, True), (True, False)):
            out, neg, norm_idx = fix_from_scan(q, s, normalize=normalize, fix_flips=fix_flips)
            rows, keys, idx = fix_rows_from_scan(q, s, normalize=normalize, fix_flips=fix_flips)
            changed = neg.copy()
            changed[norm_idx] = True
            np.testing.assert_array_equal(rows, np.flatnonzero(changed))
            patched = q.copy()
            patched[rows] = keys
            assert keys.dtype == q.dtype and patched.tobytes() == out.tobytes()


def _channel(q, interp=LINEAR, rng=None):
    n = len(q)
    t = np.arange(n) / 30.0
    kw = {}
    if interp == CUBICSPLINE:
        kw = dict(in_tangents=rng.normal(size=(n, 4)), out_tangents=rng.normal(size=(n, 4)))
    return RotationChannel("ch", t, q, interpolation=interp, **kw)


@pytest.mark.parametrize("interp", [LINEAR, CUBICSPLINE])
@pytest.mark.parametrize("opts", [{}, {"normalize": False}, {"fix_flips": False}])
def test_clean_channel_fused_equals_separate_passes(rng, interp, opts):
    q = _walk(rng, 5000, flip_rate=0.02)
    q[100] *= 1.01
    q[2000] = [0.5, 0.5, 0.5, 0.5]
    q[2001] = [0.5, -0.5, 0.5, -0.5]      # a 180 degree step: ambiguous
    ch = _channel(q, interp, rng)
    o = CleanOptions(**opts)
    rep_f, scan = _inspect(ch)
    rep_s = _inspect(ch)[0]
    fused = _clean_quat(ch, o, rep_f, scan)
    sep = _clean_quat_separate(ch, o, rep_s)
    assert rep_f.to_dict() == rep_s.to_dict()
    for a, b in zip(fused, sep):
        np.testing.assert_array_equal(a, b)
    # and the report of the whole clean names the same counts
    new, rep = clean_channel(ch, o)
    assert rep.sign_flips_fixed == (0 if o.fix_flips is False else len(scan.flips))
    assert rep.problems == rep_s.problems


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("interp", [LINEAR, "STEP", CUBICSPLINE])
@pytest.mark.parametrize("opts", [{}, {"normalize": False}, {"fix_flips": False},
                                  {"resample": "slerp", "fps": 10}, {"reduce": "0.1deg"}])
def test_clean_channel_patch_is_the_same_channel_as_its_keys(rng, dtype, interp, opts):
    """``patch=True`` gives a fix that only changed keys as a KeyPatch: applied, the channel
    (bytes) and report of the plain clean; resampled, reduced, CUBICSPLINE or unchanged
    channels come back as plain channels."""
    from pipeline.model import KeyPatch
    q = _walk(rng, 5000, flip_rate=0.02)
    q[100] *= 1.01
    q[2000] = [0.5, 0.5, 0.5, 0.5]
    q[2001] = [0.5, -0.5, 0.5, -0.5]      # a 180 degree step: ambiguous
    q = q.astype(dtype)
    q.setflags(write=False)               # a reader's stored (read-only) array
    ch = _channel(q, interp, rng)
    o = CleanOptions(**opts)
    ref, rep_ref = clean_channel(ch, o)
    got, rep = clean_channel(ch, o, patch=True)
    assert rep.to_dict() == rep_ref.to_dict()
    if interp == CUBICSPLINE or "resample" in opts or "reduce" in opts:
        assert not isinstance(got, KeyPatch)
        np.testing.assert_array_equal(got.values, ref.values)
        return
    assert isinstance(got, KeyPatch) and got.source is ch
    assert got.keys.dtype == ch.values.dtype
    new = got.channel()
    assert new.values.tobytes() == ref.values.tobytes() and new.values.dtype == ref.values.dtype
    np.testing.assert_array_equal(got.rows, np.flatnonzero((ref.values != q).any(axis=1)))
    assert new.times is ch.times and new.interpolation == ref.interpolation
    assert not new.values.flags.writeable
    # nothing to fix: the channel itself, in both
    again, rep2 = clean_channel(ref, o, patch=True)
    assert again is ref and rep2.samples_changed == 0


def test_diagnose_quats_is_built_from_the_scan(rng):
    q = _edge_track(rng, np.float64)
    t = np.arange(len(q), dtype=float)
    probs = D.diagnose_quats(t, q, "x", non_unit_tol=1e-3)
    nan, zero, nu, amb, flips = _separate(q, 1e-3)
    by = {p.code: p for p in probs}
    assert by["nan"].count == nan.size and by["zero_quat"].count == zero.size
    assert by["non_unit"].count == nu.size and by["ambiguous_180"].count == amb.size
    assert by["sign_flips"].count == flips.size
    assert by["sign_flips"].first_indices == tuple(int(i) for i in flips[:5])
    assert core.quat_problems(t, scan_quats(q, non_unit_tol=1e-3), "x") == probs


@pytest.mark.parametrize("order", ["xyz", "ZXZ", "z"])
@pytest.mark.parametrize("mode", ["auto", "always"])
def test_euler_clean_filters_once_with_the_separate_passes_results(rng, order, mode):
    k = len(order)
    a = np.cumsum(rng.uniform(-0.3, 0.6, (3000, k)), axis=0)
    a = (a + np.pi) % (2 * np.pi) - np.pi                   # wrapped: many jumps
    t = np.arange(3000) / 24.0
    ch = RotationChannel("e", t, a, representation="euler", order=order)
    rep, un = _inspect(ch, mode)
    sep = D.diagnose_euler(t, a, order, "e", mode=mode)      # its own filter_euler
    assert rep.problems == sep and sep[0].code == "euler_jumps" and sep[0].count > 10
    ref = core.filter_euler(a, order, mode, times=t)[0]
    np.testing.assert_array_equal(un, ref)
    new, crep = clean_channel(ch, CleanOptions(euler_filter=mode))
    np.testing.assert_array_equal(new.values, ref)
    assert crep.euler_jumps_fixed == sep[0].count


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("method,fps", [("bezier", 60), ("bezier", 50), ("slerp", 50)])
@pytest.mark.parametrize("kind", ["flips", "ambiguous", "non_unit"])
def test_resample_from_stored_keys_equals_the_clean_then_resample(rng, monkeypatch, dtype,
                                                                   method, fps, kind):
    """Without keys to normalize or ambiguous steps the resampler gets the stored keys (it
    normalizes and sign-fixes them itself): the same samples, byte for byte, as when it gets
    the clean's fixed keys; with them the clean's fix runs first, as before."""
    import sys
    C = sys.modules["pipeline.clean"]     # the module (pipeline.clean is also a function)
    q = _walk(rng, 3000, flip_rate=0.02)
    if kind == "ambiguous":
        q[1500] = [0.5, 0.5, 0.5, 0.5]
        q[1501] = [0.5, -0.5, 0.5, -0.5]
    elif kind == "non_unit":
        q[700] *= 1.2
    t = (np.arange(3000) / 120.0).astype(np.float32).astype(np.float64)
    vals = q.astype(dtype)
    vals.setflags(write=False)
    ch = RotationChannel("r", t, vals)
    o = CleanOptions(resample=method, fps=fps)
    new, rep = clean_channel(ch, o)
    monkeypatch.setattr(C, "_sampler_fixes_it", lambda *a: False)
    ref, ref_rep = clean_channel(ch, o)
    assert new.values.tobytes() == ref.values.tobytes()
    assert rep.to_dict() == ref_rep.to_dict() and rep.sign_flips_fixed > 10


def test_time_checks_of_a_shared_read_only_times_array_run_once(rng):
    """Channels sharing one read-only times array (a glTF input accessor) get its time checks
    from one computation; a writable array is checked every time (it may have changed)."""
    q = _walk(rng, 50)
    t = np.arange(50, dtype=float)
    t[10] = t[9] - 0.5                             # one non-increasing step
    t.setflags(write=False)
    a = D.diagnose_quats(t, q, "a")
    assert D._LAST_TIMES[0] is t
    b = D.diagnose_quats(t, q, "a")
    assert [p.to_dict() for p in a] == [p.to_dict() for p in b]
    assert [p.first_indices for p in a if p.code == "non_increasing_times"] == [(10,)]
    w = np.arange(50, dtype=float)
    assert not [p for p in D.diagnose_quats(w, q, "w") if p.code == "non_increasing_times"]
    w[20] = w[19] - 0.5                            # changed in place: found at once
    assert [p.first_indices for p in D.diagnose_quats(w, q, "w")
            if p.code == "non_increasing_times"] == [(20,)]


def test_flip_parity_of_sparse_runs_equals_the_xor_accumulate(rng):
    """Few flips (no ambiguous step): the negated keys set as ranges are the parity of the
    flips, for even and odd flip counts and a flip at the last key."""
    from pipeline.core.scan import QuatScan, flip_parity
    empty = np.zeros(0, np.int64)
    for n, k in ((1000, 0), (1000, 1), (1000, 2), (1000, 7), (5000, 40), (50, 49), (10, 1)):
        for _ in range(5):
            flips = np.sort(rng.choice(np.arange(1, n), size=k, replace=False)).astype(np.int64)
            if k == 1 and n == 10:
                flips = np.array([9], np.int64)
            s = QuatScan(n, empty, empty, empty, empty, flips, 1e-2, 1e-6)
            toggle = np.zeros(n, bool)
            toggle[flips] = True
            np.testing.assert_array_equal(flip_parity(s), np.logical_xor.accumulate(toggle))


def test_time_checks_fast_path_and_the_known_increasing_times(rng):
    """The one-pass check of increasing times gives what the full checks give on tracks with
    and without NaN, inf, duplicates and decreases; an immutable array found increasing is
    known to check_times / not_reducible, any other array (or a writeable one) is checked."""
    from pipeline.core import sampling as S
    from pipeline.reduce import not_reducible

    def slow(t):
        nan_t = ~np.isfinite(t)
        bad = D.find_non_increasing_times(t, allow_pairs=True)
        return nan_t, bad[~nan_t[bad]], D.find_duplicate_times(t)

    for trial in range(60):
        n = int(rng.integers(2, 40))
        t = np.cumsum(rng.uniform(0.01, 1.0, n)) - 3.0
        kind = trial % 6
        if kind == 1:
            t[rng.integers(n)] = np.nan
        elif kind == 2:
            t[rng.integers(n)] = (np.inf, -np.inf)[trial % 2]
        elif kind == 3 and n > 2:
            i = int(rng.integers(1, n))
            t[i] = t[i - 1]
        elif kind == 4 and n > 2:
            i = int(rng.integers(1, n))
            t[i] = t[i - 1] - 0.5
        elif kind == 5:
            t[:] = np.sort(t)[::-1] if trial % 2 else t
        D._LAST_TIMES[:] = [None, None]
        S._INCREASING[0] = None
        want = slow(t)
        got = D._time_problems(t, "x", n)
        assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, want))
        ok = bool(np.isfinite(t).all() and (np.diff(t) > 0).all())
        assert S.known_increasing(t) is False          # writeable: never known
        t.setflags(write=False)
        D._time_problems(t, "x", n)
        assert S.known_increasing(t) is ok
        if ok:
            assert S.check_times(t) is t
        else:
            with pytest.raises(ValueError, match="finite|strictly increasing"):
                S.check_times(t)
        ch = RotationChannel("r", t, _walk(rng, n))
        assert (not_reducible(ch) == "") == bool((np.diff(t) > 0).all())
    # a view of a writeable array is never known
    w = np.arange(10.0)
    v = w[:]
    v.setflags(write=False)
    S.mark_increasing(v)
    assert not S.known_increasing(v)
