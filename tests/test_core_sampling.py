"""pipeline.core.sampling: slerp / Bezier / step / cubic-spline samplers and uniform grids."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation as R, Slerp

from helpers import assert_same_rotation
from pipeline.core import sampling
from pipeline.core.quat import (angle_between, fix_sign_flips, normalize, quat_conjugate, quat_dot,
                               quat_exp, quat_log, quat_multiply, slerp)
from pipeline.core.sampling import (bezier_control_points, sample_bezier, sample_cubicspline,
                                    sample_slerp, sample_step, uniform_grid)

seeds = st.integers(0, 2**32 - 1)


def track(rng, n, step=0.4, flip_rate=0.3, dt=(0.05, 2.0)):
    """Random non-uniform key times and a wandering rotation track with random sign flips."""
    times = np.cumsum(rng.uniform(*dt, n)) - 1.0
    rv = np.cumsum(rng.normal(0.0, step, (n, 3)), axis=0)
    q = R.from_rotvec(rv).as_quat()
    q[rng.random(n) < flip_rate] *= -1
    return times, q


def world_velocity(f, t, h):
    """World-frame angular velocity (rad/s) of the sampler ``f`` at ``t`` by a one-sided difference
    over ``h`` (h < 0: left side)."""
    a, b = R.from_quat(f(t)), R.from_quat(f(t + h))
    return (b * a.inv()).as_rotvec() / h[:, None]


# ----------------------------------------------------------------------------- slerp

@given(seeds, st.integers(2, 60))
@settings(max_examples=50, deadline=None)
def test_sample_slerp_agrees_with_scipy(seed, n):
    rng = np.random.default_rng(seed)
    t, q = track(rng, n)
    nt = np.concatenate([rng.uniform(t[0] - 1, t[-1] + 1, 300), t])
    got = sample_slerp(t, q, nt)
    want = Slerp(t, R.from_quat(q))(np.clip(nt, t[0], t[-1])).as_quat()
    assert_same_rotation(got, want, 1e-12)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-15)


def test_sample_slerp_hits_keys_and_clamps(rng):
    t, q = track(rng, 30)
    fixed = fix_sign_flips(q)
    np.testing.assert_allclose(sample_slerp(t, q, t), fixed, atol=1e-15)
    out = sample_slerp(t, q, [t[0] - 5.0, t[-1] + 5.0])
    np.testing.assert_allclose(out, fixed[[0, -1]], atol=1e-15)
    # shortest path: consecutive samples never jump hemispheres
    dense = sample_slerp(t, q, np.linspace(t[0], t[-1], 5000))
    assert np.all(quat_dot(dense[1:], dense[:-1]) > 0)


def test_sample_slerp_shapes_and_order(rng):
    t, q = track(rng, 40)
    nt = rng.uniform(t[0] - 1, t[-1] + 1, 1000)   # unsorted
    ref = sample_slerp(t, q, np.sort(nt))
    got = sample_slerp(t, q, nt)
    np.testing.assert_allclose(got[np.argsort(nt, kind="stable")], ref, atol=1e-15)
    assert sample_slerp(t, q, nt.reshape(10, 100)).shape == (10, 100, 4)
    np.testing.assert_array_equal(sample_slerp(t, q, nt.reshape(10, 100)), got.reshape(10, 100, 4))
    assert sample_slerp(t, q, 0.5).shape == (4,)


def test_sample_slerp_one_key():
    out = sample_slerp([1.0], [[0, 0, 0, 2.0]], [0.0, 1.0, 3.0])
    np.testing.assert_array_equal(out, np.tile([0, 0, 0, 1.0], (3, 1)))


# ----------------------------------------------------------------------------- bezier

def reference_bezier(q0, a, b, q1, u):
    """De Casteljau with the public slerp (three levels), one segment, scalar ``u``."""
    l1 = [slerp(q0, a, u), slerp(a, b, u), slerp(b, q1, u)]
    l2 = [slerp(l1[0], l1[1], u), slerp(l1[1], l1[2], u)]
    return slerp(l2[0], l2[1], u)


@given(seeds, st.integers(2, 40))
@settings(max_examples=40, deadline=None)
def test_bezier_through_keys_unit_and_clamped(seed, n):
    rng = np.random.default_rng(seed)
    t, q = track(rng, n)
    fixed = fix_sign_flips(q)
    np.testing.assert_allclose(sample_bezier(t, q, t), fixed, atol=1e-12)
    dense = sample_bezier(t, q, np.linspace(t[0] - 1, t[-1] + 1, 2000))
    np.testing.assert_allclose(np.linalg.norm(dense, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(dense[0], fixed[0], atol=1e-15)
    np.testing.assert_allclose(dense[-1], fixed[-1], atol=1e-12)


@given(seeds, st.integers(3, 40))
@settings(max_examples=40, deadline=None)
def test_bezier_is_c1_in_time_on_non_uniform_times(seed, n):
    rng = np.random.default_rng(seed)
    t, q = track(rng, n, dt=(0.02, 2.0))      # neighbouring durations differ up to 100x
    f = lambda x: sample_bezier(t, q, x)      # noqa: E731
    k = np.arange(1, n - 1)
    if k.size == 0:
        return
    dt = np.diff(t)
    tk = t[k]
    hl, hr = -1e-6 * dt[k - 1], 1e-6 * dt[k]
    wl = world_velocity(f, tk, hl)
    wr = world_velocity(f, tk, hr)
    sl, sr = np.linalg.norm(wl, axis=1), np.linalg.norm(wr, axis=1)
    # left/right angular speed within 1% at every interior key (and the same vector)
    np.testing.assert_allclose(sl, sr, rtol=0.01, atol=1e-6)
    np.testing.assert_allclose(wl, wr, rtol=0, atol=0.01 * np.max(sr) + 1e-6)


def test_textbook_shoemake_is_not_c1_in_time(rng):
    """The uniform-parameter construction breaks C1 in time on non-uniform times, and the test
    metric above sees it: the scaling by segment durations is what makes sample_bezier C1."""
    t = np.array([0.0, 0.1, 1.1])
    q = R.from_rotvec([[0, 0, 0], [0.3, 0, 0], [0.6, 0.1, 0]]).as_quat()
    double = lambda p, r: 2 * np.dot(p, r) * r - p                           # noqa: E731
    bis = normalize(double(q[0], q[1]) + q[2])
    a1 = slerp(q[1], bis, 1 / 3)
    b1 = double(a1, q[1])
    a0, b2 = slerp(q[0], q[1], 1 / 3), slerp(q[2], q[1], 1 / 3)
    h = 1e-7
    left = angle_between(reference_bezier(q[0], a0, b1, q[1], 1 - h), q[1]) / (h * 0.1)
    right = angle_between(q[1], reference_bezier(q[1], a1, b2, q[2], h)) / (h * 1.0)
    assert abs(left / right - 1) > 0.5       # textbook: speeds differ by ~dt ratio
    ours = lambda x: sample_bezier(t, q, x)                                   # noqa: E731
    sl = np.linalg.norm(world_velocity(ours, t[1:2], np.array([-1e-7])))
    sr = np.linalg.norm(world_velocity(ours, t[1:2], np.array([1e-7])))
    assert abs(sl / sr - 1) < 1e-3


def test_bezier_uniform_times_is_exactly_shoemake(rng):
    t = np.arange(12) * 0.5
    _, q = track(rng, 12, flip_rate=0.0)
    q = fix_sign_flips(q)
    a, b = bezier_control_points(t, q)
    double = lambda p, r: 2 * quat_dot(p, r)[..., None] * r - p               # noqa: E731
    bis = normalize(double(q[:-2], q[1:-1]) + q[2:])
    want_a = slerp(q[1:-1], bis, 1 / 3)
    np.testing.assert_allclose(a[1:-1], want_a, atol=1e-13)
    np.testing.assert_allclose(b[1:-1], double(want_a, q[1:-1]), atol=1e-13)
    # documented end conditions: slerp toward the neighbour at 1/3
    np.testing.assert_allclose(a[0], slerp(q[0], q[1], 1 / 3), atol=1e-14)
    np.testing.assert_allclose(b[-1], slerp(q[-1], q[-2], 1 / 3), atol=1e-14)


def docstring_control_points(t, q):
    """The construction in ``sample_bezier``'s docstring, written with the public quat functions
    (no shared code with the sampler's tables): V_n from Shoemake's bisector, a_n / b_n by exp."""
    n = len(t)
    dt = np.diff(t)
    double = lambda p, r: 2 * quat_dot(p, r)[..., None] * r - p               # noqa: E731
    vel = np.empty((n, 3))
    bis = normalize(double(q[:-2], q[1:-1]) + q[2:])
    mean_dt = (dt[:-1] + dt[1:]) / 2
    vel[1:-1] = quat_log(quat_multiply(quat_conjugate(q[1:-1]), bis)) / mean_dt[:, None]
    vel[0] = quat_log(quat_multiply(quat_conjugate(q[0]), q[1])) / dt[0]
    vel[-1] = -quat_log(quat_multiply(quat_conjugate(q[-1]), q[-2])) / dt[-1]
    a, b = q.copy(), q.copy()
    a[:-1] = quat_multiply(q[:-1], quat_exp(vel[:-1] * (dt / 3)[:, None]))
    b[1:] = quat_multiply(q[1:], quat_exp(-vel[1:] * (dt / 3)[:, None]))
    return a, b


@given(seeds, st.integers(2, 30))
@settings(max_examples=40)
def test_bezier_control_points_follow_the_documented_construction(seed, n):
    rng = np.random.default_rng(seed)
    t, q = track(rng, n, step=0.8, dt=(0.01, 2.0))    # non-uniform times, big steps
    fixed = fix_sign_flips(q)
    a, b = bezier_control_points(t, fixed)
    want_a, want_b = docstring_control_points(t, fixed)
    np.testing.assert_allclose(a[:-1], want_a[:-1], atol=1e-13)
    np.testing.assert_allclose(b[1:], want_b[1:], atol=1e-13)
    # and the sampler evaluates exactly those control points (De Casteljau, public slerp)
    seg = rng.integers(0, n - 1, 20)
    u = rng.uniform(0, 1, 20)
    got = sample_bezier(t, q, t[seg] + u * (t[seg + 1] - t[seg]))
    for k in range(20):
        want = reference_bezier(fixed[seg[k]], want_a[seg[k]], want_b[seg[k] + 1],
                                fixed[seg[k] + 1], u[k])
        assert_same_rotation(got[k], want, 1e-12)


def test_bezier_evaluation_is_de_casteljau(rng):
    t, q = track(rng, 8)
    fixed = fix_sign_flips(q)
    a, b = bezier_control_points(t, fixed)
    for seg in range(7):
        for u in (0.0, 0.2, 0.5, 0.9):
            want = reference_bezier(fixed[seg], a[seg], b[seg + 1], fixed[seg + 1], u)
            got = sample_bezier(t, q, t[seg] + u * (t[seg + 1] - t[seg]))
            np.testing.assert_allclose(got, want, atol=1e-13)


def test_bezier_two_keys_is_slerp(rng):
    for _ in range(10):
        t = np.sort(rng.uniform(-3, 3, 2))
        q = R.random(2, random_state=rng.integers(1 << 31)).as_quat()
        nt = np.linspace(t[0] - 0.5, t[1] + 0.5, 200)
        np.testing.assert_allclose(sample_bezier(t, q, nt), sample_slerp(t, q, nt), atol=1e-14)


def test_bezier_keeps_constant_speed_rotation_on_any_times(rng):
    axis = normalize(rng.normal(size=3).tolist() + [0.0])[:3]
    t = np.cumsum(rng.uniform(0.01, 1.0, 20))
    rate = 1.3   # rad/s about a fixed axis
    q = R.from_rotvec(np.outer(t * rate, axis)).as_quat()
    nt = np.linspace(t[0], t[-1], 777)
    want = R.from_rotvec(np.outer(nt * rate, axis)).as_quat()
    assert_same_rotation(sample_bezier(t, q, nt), want, 1e-12)


def test_bezier_sign_fixes_its_input(rng):
    t, q = track(rng, 25, flip_rate=0.0)
    flipped = q.copy()
    flipped[rng.random(25) < 0.5] *= -1
    nt = np.linspace(t[0], t[-1], 500)
    assert_same_rotation(sample_bezier(t, flipped, nt), sample_bezier(t, q, nt), 1e-13)
    dense = sample_bezier(t, flipped, nt)
    assert np.all(quat_dot(dense[1:], dense[:-1]) > 0)


def test_bezier_one_key():
    out = sample_bezier([2.0], [[0, 0, 1.0, 0]], [0.0, 5.0])
    np.testing.assert_array_equal(out, [[0, 0, 1.0, 0], [0, 0, 1.0, 0]])


@pytest.mark.parametrize("sampler", ["slerp", "bezier", "cubic"])
def test_chunking_does_not_change_results(rng, monkeypatch, sampler):
    t, q = track(rng, 300)
    tang_in, tang_out = rng.normal(size=(2, 300, 4))
    f = {"slerp": lambda x: sample_slerp(t, q, x),
         "bezier": lambda x: sample_bezier(t, q, x),
         "cubic": lambda x: sample_cubicspline(t, tang_in, q, tang_out, x)}[sampler]
    grid = np.linspace(t[0] - 1, t[-1] + 1, 4001)      # sorted: key-chunked path
    grid = np.concatenate([grid[:2000], np.repeat(t[150], 7), grid[2000:]])  # ties at a key
    grid.sort()
    shuffled = rng.permutation(grid)                   # unsorted: whole-table path
    ref_sorted, ref_shuffled = f(grid), f(shuffled)
    order = np.argsort(shuffled, kind="stable")
    np.testing.assert_allclose(ref_shuffled[order], ref_sorted, atol=1e-15)
    monkeypatch.setattr(sampling, "_CHUNK", 16)
    monkeypatch.setattr(sampling, "_KEY_CHUNK", 7)
    np.testing.assert_allclose(f(grid), ref_sorted, atol=1e-15)
    np.testing.assert_allclose(f(shuffled), ref_shuffled, atol=1e-15)
    sparse = grid[::500]                                # most key chunks have no sample
    np.testing.assert_allclose(f(sparse), ref_sorted[::500], atol=1e-15)


# ----------------------------------------------------------------------------- internals

def test_key_prep_is_normalize_then_fix_sign_flips(rng):
    _, q = track(rng, 5000, flip_rate=0.5)
    q *= rng.uniform(0.1, 10.0, (5000, 1))              # not unit
    q[100] = [0, 0, 0, 1.0]
    q[101] = [1.0, 0, 0, 0]                             # exactly 180 degrees: dot 0, no flip
    q[102] = [-1.0, 0, 0, 0]
    t = np.arange(5000.0)
    got_t, qt = sampling._check_key_quats(t, q, pad=1)
    want = fix_sign_flips(normalize(q))
    assert qt.shape == (4, 5000) and np.array_equal(got_t, t)
    np.testing.assert_array_equal(np.signbit(qt.T), np.signbit(want))   # same sign choices
    np.testing.assert_allclose(qt.T, want, rtol=0, atol=3e-16)
    np.testing.assert_array_equal(qt.base[:, [0, -1]], 0.0)           # zero padding
    with pytest.raises(ValueError, match=r"non-finite quaternion at index 3"):
        sampling._check_key_quats(t[:5], np.vstack([q[:3], [[np.nan, 0, 0, 1]], q[:1]]))


@given(seeds, st.sampled_from(["uniform", "float32 keys", "jittered", "ties", "random"]),
       st.integers(1, 400), st.integers(1, 400))
@settings(max_examples=200)
def test_place_is_searchsorted_left(seed, kind, m, n):
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        x = rng.uniform(-5, 5) + np.arange(m) / 60.0
        v = np.sort(rng.uniform(x[0] - 1, x[-1] + 1, n))
    elif kind == "float32 keys":   # keys at 120 fps stored as float32, samples at 60 fps
        x = np.arange(m) / 60.0
        v = (np.arange(n) / 120.0).astype(np.float32).astype(np.float64)
    elif kind == "jittered":
        x = np.sort(np.arange(m) + rng.normal(0, 0.3, m))
        v = np.sort(rng.choice(np.concatenate([x, rng.uniform(-2, m + 2, n)]), n))
    elif kind == "ties":
        x = np.sort(rng.integers(0, 10, m).astype(float))
        v = np.sort(rng.integers(-1, 12, n).astype(float))
    else:
        x = np.sort(rng.exponential(1.0, m))
        v = np.sort(rng.exponential(1.0, n))
    np.testing.assert_array_equal(sampling._place(x, v), np.searchsorted(x, v, side="left"))


def test_place_with_absurd_spans():
    x = np.array([-1e308, 0.0, 1e308])                # x[-1] - x[0] overflows
    v = np.array([-1e308, -1.0, 5e307, 1e308, 1.7e308])
    np.testing.assert_array_equal(sampling._place(x, v), np.searchsorted(x, v, side="left"))
    x = np.array([0.0, 5e-324, 1e-323])               # tiny span: huge slope, no NaN
    v = np.array([0.0, 5e-324, 1e-323, 1.0])
    with np.errstate(all="raise"):
        np.testing.assert_array_equal(sampling._place(x, v), np.searchsorted(x, v, side="left"))


def test_cos_sin_from_tangent_of_half_angle(rng):
    h = np.concatenate([rng.uniform(-4, 4, 100_000), [0.0, 1e-300, np.pi / 2, -np.pi / 2,
                                                      np.nextafter(np.pi / 2, 0), 1e3]])
    c, s = sampling._cos_sin_2x(h.copy())
    np.testing.assert_allclose(c, np.cos(2 * h), rtol=0, atol=4e-16)
    np.testing.assert_allclose(s, np.sin(2 * h), rtol=0, atol=4e-16)
    assert np.isfinite(c).all() and np.isfinite(s).all()


@pytest.mark.parametrize("sampler", [sample_slerp, sample_bezier])
def test_sparse_resampling_equals_dense_evaluation(rng, monkeypatch, sampler):
    """Resampling 10k keys at a low rate builds only the segments holding samples; the values
    equal the same times evaluated inside a dense grid (every segment built)."""
    t, q = track(rng, 10_000, dt=(0.005, 0.02))
    sparse = np.linspace(t[0] - 0.1, t[-1] + 0.1, 700)           # ~1 sample per 14 segments
    dense = np.sort(np.concatenate([sparse, np.linspace(t[0], t[-1], 40_000)]))
    at = np.searchsorted(dense, sparse)
    built = []
    orig = sampling._ends
    monkeypatch.setattr(sampling, "_ends", lambda n, cols: built.append(cols) or orig(n, cols))
    kept = sparse.copy()
    got = sampler(t, q, sparse)
    np.testing.assert_array_equal(sparse, kept)                  # kernels never write new_times
    assert all(c is not None for c in built) and sum(len(c) for c in built) <= 700
    built.clear()
    want = sampler(t, q, dense)[at]
    assert all(c is None for c in built)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- step / cubic

def test_sample_step_holds_previous_key(rng):
    t = np.array([0.0, 1.0, 2.5])
    v = rng.normal(size=(3, 3))
    out = sample_step(t, v, [-1.0, 0.0, 0.999, 1.0, 2.0, 2.5, 9.0])
    np.testing.assert_array_equal(out, v[[0, 0, 0, 1, 1, 2, 2]])
    q = rng.normal(size=(3, 4))
    np.testing.assert_array_equal(sample_step(t, q, [0.5, 3.0]), q[[0, 2]])  # values as given


def scalar_gltf_cubic(times, a, v, b, t):
    """glTF 2.0 Appendix C, one sample at a time."""
    if t <= times[0]:
        return v[0]
    if t >= times[-1]:
        return v[-1]
    k = int(np.searchsorted(times, t, side="right") - 1)
    td = times[k + 1] - times[k]
    s = (t - times[k]) / td
    return ((2 * s**3 - 3 * s**2 + 1) * v[k] + td * (s**3 - 2 * s**2 + s) * b[k]
            + (-2 * s**3 + 3 * s**2) * v[k + 1] + td * (s**3 - s**2) * a[k + 1])


@given(seeds, st.integers(1, 12), st.sampled_from([1, 3, 4]))
@settings(max_examples=50, deadline=None)
def test_sample_cubicspline_matches_gltf_formula(seed, n, k):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.1, 1.0, n))
    v, a, b = rng.normal(size=(3, n, k))
    nt = np.concatenate([rng.uniform(t[0] - 1, t[-1] + 1, 50), t])
    want = np.array([scalar_gltf_cubic(t, a, v, b, x) for x in nt])
    raw = sample_cubicspline(t, a, v, b, nt, normalize_result=False)
    np.testing.assert_allclose(raw, want, rtol=1e-12, atol=1e-12)
    auto = sample_cubicspline(t, a, v, b, nt)
    if k == 4:   # quaternions: normalized
        np.testing.assert_allclose(auto, want / np.linalg.norm(want, axis=1, keepdims=True),
                                   rtol=1e-12, atol=1e-12)
    else:
        np.testing.assert_array_equal(auto, raw)


def test_cubicspline_with_zero_tangents_passes_keys(rng):
    t = np.array([0.0, 0.5, 2.0])
    q = normalize(rng.normal(size=(3, 4)))
    z = np.zeros_like(q)
    np.testing.assert_allclose(sample_cubicspline(t, z, q, z, t), q, atol=1e-15)


# ----------------------------------------------------------------------------- validation

def test_validation_messages():
    with pytest.raises(ValueError, match=r"^Expected `quats` to have shape \(N, 4\), got \(3, 3\)$"):
        sample_slerp([0, 1, 2], np.zeros((3, 3)), [0.5])
    with pytest.raises(ValueError, match=r"same length, got 3 and 2"):
        sample_bezier([0, 1, 2], np.tile([0, 0, 0, 1.0], (2, 1)), [0.5])
    with pytest.raises(ValueError, match=r"strictly increasing, got times\[2\] = 1\.0 <= times\[1\] = 1\.0"):
        sample_slerp([0, 1, 1], np.tile([0, 0, 0, 1.0], (3, 1)), [0.5])
    with pytest.raises(ValueError, match=r"finite, got times\[1\] = nan"):
        sample_step([0, np.nan], np.zeros((2, 3)), [0.5])
    with pytest.raises(ValueError, match=r"N >= 1"):
        sample_step([], np.zeros((0, 3)), [0.5])
    with pytest.raises(ValueError, match=r"zero norm quaternion at index 1"):
        sample_slerp([0, 1], [[0, 0, 0, 1.0], [0, 0, 0, 0]], [0.5])
    with pytest.raises(ValueError, match=r"`out_tangents` to have shape \(2, 4\), got \(2, 3\)"):
        sample_cubicspline([0, 1], np.zeros((2, 4)), np.ones((2, 4)), np.zeros((2, 3)), [0.5])


# ----------------------------------------------------------------------------- grid

def test_uniform_grid_endpoints_and_spacing():
    g = uniform_grid(0.0, 1.0, 30)
    assert g.shape == (31,) and g[0] == 0.0 and g[-1] == 1.0
    np.testing.assert_array_equal(g[:-1], np.arange(30) / 30)   # t0 + k/fps, no accumulation
    g = uniform_grid(0.0, 1.01, 30)
    assert g[-1] == 1.01 and g[-2] == 1.0 and g.shape == (32,)   # shorter last interval
    assert np.array_equal(uniform_grid(2.0, 2.0, 24), [2.0])
    assert np.array_equal(uniform_grid(2.0, 2.0 + 1e-12, 24), [2.0, 2.0 + 1e-12])


def test_uniform_grid_snaps_float32_end_time():
    t1 = float(np.float32(61 / 30))     # glTF float32 time of frame 61 at 30 fps
    t1_up = float(np.nextafter(np.float32(61 / 30), np.float32(3)))
    for end in (t1, t1_up):
        g = uniform_grid(0.0, end, 30)
        assert g[-1] == end and g.shape == (62,)
        assert np.min(np.diff(g)) > 0.5 / 30


@given(st.floats(-1e3, 1e3), st.floats(0.0, 100.0), st.sampled_from([1, 23.976, 24, 25, 30, 60, 120]))
@settings(max_examples=200, deadline=None)
def test_uniform_grid_properties(t0, span, fps):
    t1 = t0 + span
    g = uniform_grid(t0, t1, fps)
    assert g[0] == t0 and g[-1] == t1
    if t1 > t0:
        d = np.diff(g)
        assert np.all(d > 0)
        tol = max(1e-6 / fps, 2.4e-7 * max(abs(t0), abs(t1)))   # documented snapping tolerance
        assert np.all(d[:-1] <= 1 / fps * (1 + 1e-9) + 1e-9)
        assert d[-1] <= 1 / fps + tol * (1 + 1e-9)
        if span > 1e-6 / fps:       # both endpoints are kept even when closer than that
            assert d[-1] > 1e-7 / fps   # no near-duplicate at the end
        np.testing.assert_allclose(g[:-1], t0 + np.arange(g.size - 1) / fps, rtol=0, atol=1e-12)


def test_uniform_grid_errors():
    with pytest.raises(ValueError, match="positive"):
        uniform_grid(0, 1, 0)
    with pytest.raises(ValueError, match=r"`t1` >= `t0`"):
        uniform_grid(1, 0, 30)
    with pytest.raises(ValueError, match="finite"):
        uniform_grid(0, np.inf, 30)


def test_samplers_survive_repeated_keys_and_180_degree_steps():
    t = np.arange(6, dtype=float)
    q = np.array([[0, 0, 0, 1.0], [0, 0, 0, 1.0], [1.0, 0, 0, 0], [1.0, 0, 0, 0],
                  [0, 1.0, 0, 0], [0, 0, 0, -1.0]])   # holds, exact 180 deg steps
    nt = np.linspace(-1, 7, 401)
    for f in (sample_slerp, sample_bezier):
        out = f(t, q, nt)
        assert np.all(np.isfinite(out))
        np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-14)
        assert_same_rotation(f(t, q, t), q, 1e-12)
    assert sample_bezier(t, q, np.zeros(0)).shape == (0, 4)
    assert sample_slerp(t, q, np.zeros((0, 3))).shape == (0, 3, 4)


@pytest.mark.parametrize("sampler", ["slerp", "bezier"])
def test_a_few_samples_equal_the_dense_evaluation(rng, sampler):
    """A few samples of a long track (the last key of a grid through keys) are evaluated
    segment by segment: the same values as among many samples."""
    t, q = track(rng, 2000)
    f = sample_slerp if sampler == "slerp" else sample_bezier
    dense = np.linspace(t[0] - 0.5, t[-1] + 0.5, 5001)
    ref = f(t, q, dense)
    for pick in ([17], [0, 2500, 5000], [4999, 5000], list(range(100, 108))):
        np.testing.assert_allclose(f(t, q, dense[pick]), ref[pick], atol=1e-15)
    # on a grid through every other key, the last sample (u = 1) is the curve's end
    grid = np.concatenate([t[::2], t[-1:]])
    got = f(t, q, grid)
    np.testing.assert_allclose(got[:-1], fix_sign_flips(q)[::2][:got.shape[0] - 1], atol=1e-12)
    np.testing.assert_allclose(got[-1], f(t, q, dense[-2:])[-1], atol=1e-15)


def test_slerp_rows_is_sample_slerp_between_two_keys(rng):
    t, q = track(rng, 60, flip_rate=0.3)
    nt = np.sort(rng.uniform(t[0], t[-1], 3000))
    k = np.clip(np.searchsorted(t, nt, side="right") - 1, 0, t.shape[0] - 2)
    u = (nt - t[k]) / (t[k + 1] - t[k])
    unit = q / np.linalg.norm(q, axis=1, keepdims=True)
    got = sampling.slerp_rows(unit[k].T, unit[k + 1].T, u).T
    assert_same_rotation(got, sample_slerp(t, q, nt), 1e-13)
    np.testing.assert_array_equal(sampling.slerp_rows(unit[k].T, unit[k + 1].T, 0.0 * u).T,
                                  unit[k])       # u = 0: the first key exactly


def test_checked_keys_flip_free_chunks_carry_the_parity(rng, monkeypatch):
    """Chunks without a negative dot (skipped: nothing to negate) after a chunk ending on a
    negated key, or on an even parity: the same bits as the one-pass fix."""
    monkeypatch.setattr(sampling, "_KEY_CHECK_CHUNK", 50)
    n = 400
    t = np.arange(n) / 120.0
    for start, stop in ((30, 49), (30, 130), (50, 100), (99, 101), (0, 0)):
        q = np.cumsum(rng.normal(size=(n, 4)) * 0.02, axis=0) + [0, 0, 0, 1.0]
        q[start:stop] *= -1           # one flipped run: two negative dots at most
        buf = np.zeros((4, n + 2))    # the one-pass check, in the same padded rows
        ref = buf[:, 1:-1]
        ref[...] = q.T
        ref /= np.sqrt(np.einsum("ij,ij->j", ref, ref))
        par = np.logical_xor.accumulate(np.einsum("ij,ij->j", ref[:, :-1], ref[:, 1:]) < 0)
        np.negative(ref[:, 1:], out=ref[:, 1:], where=par)
        _, qt = sampling.bezier_keys(t, q)
        assert np.array_equal(qt, ref), (start, stop)
        assert np.all(np.einsum("ij,ij->j", qt[:, :-1], qt[:, 1:]) > 0)


def test_checked_keys_in_chunks_are_the_whole_track_fix(rng):
    """The key check (chunks of 16384 keys, the flip parity carried across) gives the bits of
    one pass over the track: copy, normalize, negate the keys after an odd count of negative
    dots; its dots are the fixed keys' consecutive dots (to rounding)."""
    for n in (1, 2, 3, 16384, 16385, 16386, 40000):
        for dtype in (np.float32, np.float64):
            t = np.arange(n) / 120.0
            q = np.cumsum(rng.normal(size=(n, 4)) * 0.3, axis=0) + [0, 0, 0, 1.0]
            q[rng.random(n) < 0.05] *= -1
            q = q.astype(dtype)
            buf = np.zeros((4, n + 2))        # the one-pass check, in the same padded rows
            ref = buf[:, 1:-1]
            ref[...] = q.T
            ref /= np.sqrt(np.einsum("ij,ij->j", ref, ref))
            if n > 1:
                par = np.logical_xor.accumulate(np.einsum("ij,ij->j", ref[:, :-1], ref[:, 1:]) < 0)
                np.negative(ref[:, 1:], out=ref[:, 1:], where=par)
            tt, qt, d = sampling.bezier_keys(t, q, dots=True)
            assert np.array_equal(qt, ref)
            # into given buffers (stale values in them): the same keys and dots, in them
            out = (np.full((4, n + 2), np.nan), np.full(max(n - 1, 0), np.nan))
            _, qo, do = sampling.bezier_keys(t, q, dots=True, out=out)
            assert qo.base is out[0] and do is out[1]
            assert np.array_equal(out[0], buf) and np.array_equal(do, d)
            # (einsum may sum a (4, 1) pair in another order: equal to rounding)
            assert np.allclose(d, np.einsum("ij,ij->j", ref[:, :-1], ref[:, 1:]),
                               rtol=0, atol=4e-16)
            assert (d >= 0).all()


def test_sample_bezier_keys_on_every_s_th_key_is_sample_bezier(rng):
    """Samples on every s-th key (the strided copy), with and without the last key, and any
    grid placed by the caller: the bits of sample_bezier."""
    n = 301
    t = (np.arange(n) / 120.0).astype(np.float32).astype(np.float64)
    q = np.cumsum(rng.normal(size=(n, 4)) * 0.2, axis=0) + [0, 0, 0, 1.0]
    q[rng.random(n) < 0.05] *= -1
    keys = sampling.bezier_keys(t, q)
    for grid in (t[::2], t[::3], np.append(t[::4], t[-1]), t[1:-1:5], t, t[:-1],
                 np.linspace(t[0], t[-1], 97)):
        at = np.searchsorted(t, grid)
        at = np.where(t[np.minimum(at, n - 1)] == grid, at, -1)
        hit = (at >= 0) & (at < n - 1)
        ref = sample_bezier(t, q, grid)
        assert np.array_equal(sampling.sample_bezier_keys(keys, grid, (at, hit)), ref)
        assert np.array_equal(sampling.sample_bezier_keys(keys, grid), ref)


def test_padded_times_view_is_the_padded_array():
    """The Bezier evaluation reads its padded key times through a view (no copy of a long
    track's times for a few samples): every slice equals the padded array's."""
    from pipeline.core.sampling import _PaddedTimes, _padded_times
    t = np.cumsum(np.random.default_rng(3).random(7)) + 0.5
    view, full = _PaddedTimes(t), _padded_times(t)
    assert view.shape == full.shape
    for a in range(0, full.shape[0] + 2):
        for b in range(a, full.shape[0] + 2):
            assert np.array_equal(view[a:b], full[a:b]), (a, b)
    with pytest.raises(IndexError):
        view[::2]
