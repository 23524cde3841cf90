"""Euler <-> quaternion conversions and Euler track continuity (pipeline/core/euler.py).

scipy's Rotation is the oracle for the conventions; hypothesis drives the properties.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from pipeline.core.euler import (quat_from_euler, euler_from_quat, unroll_euler, unwrap_angles,
                                 validate_order)
from tests.conftest import assert_same_rotation

SEQS = [a + b + c for a in "xyz" for b in "xyz" for c in "xyz" if a != b and b != c]
ORDERS = SEQS + [s.upper() for s in SEQS]
assert len(ORDERS) == 24
TWO_PI = 2 * np.pi


def is_symmetric(order):
    return order[0].lower() == order[2].lower()


def lock_values(order):
    return (0.0, np.pi) if is_symmetric(order) else (np.pi / 2, -np.pi / 2)


def alternate(angles, order):
    """The other Euler triple of the same rotation (independent restatement for the tests)."""
    a, b, c = np.moveaxis(np.asarray(angles, dtype=float), -1, 0)
    b2 = -b if is_symmetric(order) else np.pi - b
    return np.stack([a + np.pi, b2, c + np.pi], axis=-1)


def total_variation(track):
    return float(np.abs(np.diff(track, axis=0)).sum())


def torus_dist(a, b):
    d = (np.asarray(a) - np.asarray(b) + np.pi) % TWO_PI - np.pi
    return np.abs(d)


def scipy_as_euler(q, order):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock warning
        return Rotation.from_quat(q).as_euler(order)


order_st = st.sampled_from(ORDERS)
seed_st = st.integers(0, 2**32 - 1)


# ---------------------------------------------------------------- validate_order

@pytest.mark.parametrize("order", ORDERS + ["x", "Y", "xy", "ZX", "xzx"])
def test_validate_order_accepts(order):
    assert validate_order(order) == order


@pytest.mark.parametrize("order", ["xyq", "", "xxy", "xYz", "xyzx", "XX", 3, None, "abc"])
def test_validate_order_rejects_with_one_line_message(order):
    with pytest.raises(ValueError) as ei:
        validate_order(order)
    msg = str(ei.value)
    assert "\n" not in msg and "`order`" in msg and repr(order) in msg


def test_error_message_names_the_bad_order():
    with pytest.raises(ValueError, match=r"got 'xyq'$"):
        quat_from_euler([0.0, 0.0, 0.0], "xyq")


# ---------------------------------------------------------------- quat_from_euler vs scipy

@pytest.mark.parametrize("order", ORDERS)
def test_quat_from_euler_matches_scipy_all_24(order, rng):
    ang = rng.uniform(-2 * TWO_PI, 2 * TWO_PI, (500, 3))
    assert_same_rotation(quat_from_euler(ang, order), Rotation.from_euler(order, ang).as_quat())
    deg = np.rad2deg(ang)
    assert_same_rotation(quat_from_euler(deg, order, degrees=True),
                         Rotation.from_euler(order, deg, degrees=True).as_quat())


@settings(max_examples=200, deadline=None)
@given(order_st, st.lists(st.floats(-720, 720, allow_nan=False), min_size=3, max_size=3),
       st.booleans())
def test_quat_from_euler_matches_scipy_property(order, angles, degrees):
    ang = np.array(angles) if degrees else np.deg2rad(angles)
    q = quat_from_euler(ang, order, degrees=degrees)
    assert q.shape == (4,)
    assert_same_rotation(q, Rotation.from_euler(order, ang, degrees=degrees).as_quat())


@pytest.mark.parametrize("order", ["x", "y", "z", "X", "xy", "zx", "YZ"])
def test_quat_from_euler_short_orders_match_scipy(order, rng):
    ang = rng.uniform(-7, 7, (50, len(order)))
    assert_same_rotation(quat_from_euler(ang, order), Rotation.from_euler(order, ang).as_quat())


def test_extrinsic_xyz_applies_x_first():
    a, b, c = 0.3, -0.7, 1.1
    expected = (Rotation.from_euler("z", c) * Rotation.from_euler("y", b)
                * Rotation.from_euler("x", a))
    assert_same_rotation(quat_from_euler([a, b, c], "xyz"), expected.as_quat())
    intrinsic = (Rotation.from_euler("x", a) * Rotation.from_euler("y", b)
                 * Rotation.from_euler("z", c))
    assert_same_rotation(quat_from_euler([a, b, c], "XYZ"), intrinsic.as_quat())


def test_quat_from_euler_keeps_leading_shape_and_checks_last_dim(rng):
    ang = rng.uniform(-3, 3, (4, 5, 3))
    q = quat_from_euler(ang, "zyx")
    assert q.shape == (4, 5, 4) and q.dtype == np.float64
    assert_same_rotation(q.reshape(-1, 4), quat_from_euler(ang.reshape(-1, 3), "zyx"))
    with pytest.raises(ValueError, match="last dimension 3"):
        quat_from_euler(rng.uniform(size=(5, 2)), "xyz")


# ---------------------------------------------------------------- euler_from_quat

@pytest.mark.parametrize("order", ORDERS)
def test_euler_from_quat_equals_scipy_away_from_lock(order, rng):
    q = Rotation.random(2000, random_state=rng.integers(2**31)).as_quat()
    ours = euler_from_quat(q, order)
    theirs = scipy_as_euler(q, order)
    mid = theirs[:, 1]
    away = np.min([np.abs(mid - v) for v in lock_values(order)], axis=0) > 1e-6
    assert away.sum() > 1900
    assert np.allclose(ours[away], theirs[away], atol=1e-12, rtol=0)
    assert np.all((ours >= -np.pi) & (ours < np.pi))
    assert_same_rotation(quat_from_euler(ours, order), q)
    deg = euler_from_quat(q, order, degrees=True)
    assert np.allclose(np.deg2rad(deg), ours, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(order_st, seed_st)
def test_euler_from_quat_round_trips_random(order, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(16, 4)) * rng.uniform(0.1, 10.0)  # need not be unit
    assert_same_rotation(quat_from_euler(euler_from_quat(q, order), order), q)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("offset", [0.0, 1e-15, -1e-14, 1e-12, 1e-10, -1e-9, 1e-8, -1e-8])
def test_euler_from_quat_round_trips_at_and_near_gimbal_lock(order, offset, rng):
    for lock in lock_values(order):
        ang = rng.uniform(-np.pi, np.pi, (300, 3))
        ang[:, 1] = lock + offset
        q = quat_from_euler(ang, order)
        e = euler_from_quat(q, order)
        assert np.all(np.isfinite(e))
        assert_same_rotation(quat_from_euler(e, order), q, atol=1e-12)
        if offset == 0.0:
            # scipy's convention at lock: third angle 0, middle at the lock value
            assert np.all(e[:, 2] == 0.0)
            assert np.allclose(torus_dist(e[:, 1], lock), 0.0, atol=1e-12)
            assert np.allclose(torus_dist(e, scipy_as_euler(q, order)), 0.0, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(order_st, seed_st, st.sampled_from([0, 1, 2]))
def test_euler_from_quat_with_reference_is_same_rotation_and_near_reference(order, seed, where):
    """where: 0 generic, 1 at gimbal lock, 2 within 1e-8 of it."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-np.pi, np.pi, (20, 3))
    if where:
        ang[:, 1] = rng.choice(lock_values(order), 20) + (1e-8 * rng.uniform(-1, 1, 20)
                                                          if where == 2 else 0.0)
    q = quat_from_euler(ang, order)
    # a reference near one of the solutions, several turns away, sometimes far off
    base = np.where(rng.random((20, 1)) < 0.5, ang, alternate(ang, order))
    ref = base + rng.normal(0, 0.4, base.shape) + TWO_PI * rng.integers(-3, 4, base.shape)
    ref[::5] = rng.uniform(-20, 20, (4, 3))
    e = euler_from_quat(q, order, reference=ref)
    assert_same_rotation(quat_from_euler(e, order), q, atol=1e-12)
    assert np.all(np.abs(e - ref) <= np.pi + 1e-9)
    # no other candidate (the two solutions, nearest unwrap) is closer in L1
    prim = euler_from_quat(q, order)
    for cand in (prim, alternate(prim, order)):
        near = cand + TWO_PI * np.round((ref - cand) / TWO_PI)
        assert np.all(np.abs(e - ref).sum(1) <= np.abs(near - ref).sum(1) + 1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_reference_recovers_the_exact_input_triple(order, rng):
    """Unwrapped input angles near the reference come back exactly, alternate and turns included."""
    ang = rng.uniform(-np.pi, np.pi, (200, 3))
    if is_symmetric(order):
        ang[:, 1] = rng.uniform(0.2, np.pi - 0.2, 200) * rng.choice([-1, 1], 200)
    else:
        ang[:, 1] = rng.uniform(-1.3, 1.3, 200) + rng.choice([0, np.pi], 200)
    ang += TWO_PI * rng.integers(-2, 3, ang.shape)
    ref = ang + rng.normal(0, 0.05, ang.shape)
    e = euler_from_quat(quat_from_euler(ang, order), order, reference=ref)
    assert np.allclose(e, ang, atol=1e-9)
    e_deg = euler_from_quat(quat_from_euler(ang, order), order, reference=np.rad2deg(ref),
                            degrees=True)
    assert np.allclose(e_deg, np.rad2deg(ang), atol=1e-7)


@pytest.mark.parametrize("order", ORDERS)
def test_reference_at_gimbal_lock_splits_towards_the_reference(order, rng):
    for lock in lock_values(order):
        ang = rng.uniform(-np.pi, np.pi, (100, 3))
        ang[:, 1] = lock
        q = quat_from_euler(ang, order)
        # the input triple itself as the reference: it is the closest, distance 0
        e = euler_from_quat(q, order, reference=ang)
        assert np.allclose(e, ang, atol=1e-9)
        # a reference off only in the free direction: result is still exactly the rotation
        ref = ang + rng.uniform(-1, 1, (100, 1)) * np.array([1.0, 0.0, 1.0])
        e = euler_from_quat(q, order, reference=ref)
        assert_same_rotation(quat_from_euler(e, order), q, atol=1e-12)
        assert np.abs(e - ref).sum(1).max() <= np.abs(ang - ref).sum(1).max() + 1e-9


def test_euler_from_quat_single_axis_and_shapes(rng):
    ang = rng.uniform(-np.pi, np.pi, (30, 1))
    q = quat_from_euler(ang, "z")
    assert np.allclose(euler_from_quat(q, "z"), ang, atol=1e-12)
    assert np.allclose(euler_from_quat(-q, "Z"), ang, atol=1e-12)  # q ~ -q
    ref = ang + TWO_PI * 3
    assert np.allclose(euler_from_quat(q, "z", reference=ref), ref, atol=1e-9)
    assert euler_from_quat(quat_from_euler(rng.uniform(size=(2, 3, 3)), "xyz"), "xyz").shape \
        == (2, 3, 3)
    with pytest.raises(ValueError, match="1- or 3-axis"):
        euler_from_quat(q, "xy")
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        euler_from_quat(rng.uniform(size=(3, 3)), "xyz")


# ---------------------------------------------------------------- unwrap / unroll

def test_unwrap_angles_matches_np_unwrap(rng):
    a = rng.uniform(-np.pi, np.pi, (100, 3))
    assert np.array_equal(unwrap_angles(a), np.unwrap(a, axis=0))
    assert np.allclose(unwrap_angles(np.rad2deg(a).T, degrees=True, axis=1),
                       np.rad2deg(np.unwrap(a, axis=0)).T)


def test_179_to_minus_179_becomes_181():
    out = unroll_euler([[179.0, 10.0, -20.0], [-179.0, 10.0, -20.0]], "xyz", degrees=True)
    assert np.allclose(out, [[179, 10, -20], [181, 10, -20]], atol=1e-12)
    out = unroll_euler(np.deg2rad([[179.0], [-179.0], [-170.0]]), "z")
    assert np.allclose(np.rad2deg(out[:, 0]), [179, 181, 190])


def test_unroll_clean_track_is_unchanged(rng):
    t = np.linspace(0, 1, 200)[:, None]
    track = np.hstack([np.sin(4 * t), 0.5 * np.cos(3 * t), t - 0.5])
    for order in ("xyz", "ZXZ"):
        assert np.array_equal(unroll_euler(track, order), track)


@st.composite
def messy_tracks(draw):
    """A random smooth track, its primary Euler values wrapped to +-180, swaps injected."""
    order = draw(order_st)
    rng = np.random.default_rng(draw(seed_st))
    n = draw(st.integers(2, 120))
    t = np.linspace(0, 1, n)[:, None]
    freq = rng.uniform(0, 8, (1, 3))
    amp = rng.uniform(0, 4, (1, 3))
    smooth = amp * np.sin(freq * t + rng.uniform(0, TWO_PI, (1, 3))) + rng.uniform(-8, 8, (1, 3))
    if draw(st.booleans()):  # drive the middle angle through gimbal lock
        smooth[:, 1] = rng.choice(lock_values(order)) + rng.uniform(-0.3, 0.3) * (t[:, 0] - 0.5)
    q = quat_from_euler(smooth, order)
    raw = euler_from_quat(q, order)
    swap = rng.random(n) < draw(st.sampled_from([0.0, 0.1, 0.5]))
    raw[swap] = alternate(raw[swap], order)
    raw += TWO_PI * rng.integers(-1, 2, raw.shape) * (rng.random(raw.shape) < 0.2)
    return order, raw, q


@settings(max_examples=400, deadline=None)
@given(messy_tracks())
def test_unroll_keeps_rotations_and_never_increases_total_variation(case):
    order, raw, q = case
    out = unroll_euler(raw, order)
    assert out.shape == raw.shape
    assert_same_rotation(quat_from_euler(out, order), q, atol=1e-9)
    assert total_variation(out) <= total_variation(np.unwrap(raw, axis=0)) + 1e-9
    # every step is a shortest one modulo a full turn
    assert np.all(np.abs(np.diff(out, axis=0)) <= np.pi + 1e-9)
    # idempotent up to rounding
    assert np.allclose(unroll_euler(out, order), out, atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_unroll_recovers_smooth_track_from_alternate_swaps(order, rng):
    n = 300
    t = np.linspace(0, 1, n)[:, None]
    mid = (np.pi / 2 if is_symmetric(order) else 0.0)
    smooth = np.hstack([3 * np.sin(3 * t), mid + 0.8 * np.sin(5 * t), 7 * t])
    q = quat_from_euler(smooth, order)
    raw = euler_from_quat(q, order)
    swap = rng.random(n) < 0.4
    raw[swap] = (alternate(raw[swap], order) + np.pi) % TWO_PI - np.pi
    out = unroll_euler(raw, order)
    assert_same_rotation(quat_from_euler(out, order), q)
    # the smooth track (or its alternate when the first sample was swapped: the first sample
    # keeps its solution) up to one constant turn offset per component
    expected = alternate(smooth, order) if swap[0] else smooth
    offset = out - expected
    assert np.allclose(offset, offset[0], atol=1e-9)
    assert np.allclose(offset[0] / TWO_PI, np.round(offset[0] / TWO_PI), atol=1e-9)
    assert total_variation(out) < 0.05 * total_variation(np.unwrap(raw, axis=0))


@pytest.mark.parametrize("order", ["xyz", "ZYX", "zxz", "YXY"])
def test_unroll_gimbal_lock_stretch_has_no_jumps(order):
    """Converted through a stretch of exact gimbal lock (third angle 0 there, as scipy does)
    and across it (alternate flips): the unrolled track has no jump and the rotations stay."""
    n = 120
    t = np.linspace(0, 1, n)
    lock = lock_values(order)[0]
    mid = lock + np.where((t > 0.3) & (t < 0.6), 0.0, 0.4 * (t - 0.45))
    smooth = np.c_[2.0 * np.sin(2 * t) + 1.0, mid, 1.5 * np.cos(3 * t)]
    q = quat_from_euler(smooth, order)
    raw = euler_from_quat(q, order)
    assert np.any(raw[:, 2] == 0.0)  # the converter's lock convention kicked in
    assert np.abs(np.diff(np.unwrap(raw, axis=0), axis=0)).max() > 1.0  # jumps in the input
    out = unroll_euler(raw, order)
    assert_same_rotation(quat_from_euler(out, order), q)
    step = np.abs(np.diff(out, axis=0)).max()
    smooth_step = np.abs(np.diff(smooth, axis=0)).max()
    assert step < 3 * smooth_step, (step, smooth_step)
    assert total_variation(out) <= total_variation(np.unwrap(raw, axis=0))


def test_unroll_lock_stretch_at_track_ends_and_whole_track():
    order = "xyz"
    ang = np.zeros((6, 3))
    ang[:, 0] = [0.5, 0.6, 0.7, 0.1, 0.1, 0.1]
    ang[:, 1] = [np.pi / 2, np.pi / 2, np.pi / 2, 0.3, 0.3, np.pi / 2]
    ang[:, 2] = [0.0, 0.0, 0.0, 0.2, 0.2, 0.0]
    q = quat_from_euler(ang, order)
    out = unroll_euler(ang, order)
    assert_same_rotation(quat_from_euler(out, order), q)
    assert total_variation(out) <= total_variation(np.unwrap(ang, axis=0))
    whole = np.c_[np.linspace(0, 2, 10), np.full(10, -np.pi / 2), np.zeros(10)]
    out = unroll_euler(whole, "XYZ")
    assert_same_rotation(quat_from_euler(out, "XYZ"), quat_from_euler(whole, "XYZ"))
    assert total_variation(out) <= total_variation(whole) + 1e-12


def test_unroll_degrees_and_short_orders(rng):
    raw = rng.uniform(-180, 180, (50, 3))
    out_deg = unroll_euler(raw, "yzx", degrees=True)
    out_rad = unroll_euler(np.deg2rad(raw), "yzx")
    assert np.allclose(np.deg2rad(out_deg), out_rad, atol=1e-9)
    two = rng.uniform(-np.pi, np.pi, (40, 2))
    assert np.array_equal(unroll_euler(two, "xy"), np.unwrap(two, axis=0))
    one = rng.uniform(-np.pi, np.pi, (40, 1))
    assert np.array_equal(unroll_euler(one, "Y"), np.unwrap(one, axis=0))
    assert unroll_euler(np.zeros((1, 3)), "xyz").shape == (1, 3)


def test_unroll_rejects_bad_input():
    with pytest.raises(ValueError, match="non-finite angle at key 2"):
        unroll_euler([[0, 0, 0], [0, 0, 0], [np.nan, 0, 0]], "xyz")
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        unroll_euler(np.zeros((2, 2, 3)), "xyz")
    with pytest.raises(ValueError, match="`order`"):
        unroll_euler(np.zeros((2, 3)), "xYz")


def viterbi_min_tv(raw, order):
    """Brute-force 2-state dynamic programme: least total variation over per-sample choices of
    primary/alternate, each step measured modulo full turns (what np.unwrap realizes)."""
    cands = [raw, alternate(raw, order)]
    cost = np.zeros(2)
    for i in range(1, len(raw)):
        new = np.empty(2)
        for s in range(2):
            new[s] = min(cost[p] + torus_dist(cands[p][i - 1], cands[s][i]).sum() for p in range(2))
        cost = new
    return cost.min()


@settings(max_examples=100, deadline=None)
@given(order_st, seed_st)
def test_unroll_reaches_the_viterbi_optimum(order, seed):
    rng = np.random.default_rng(seed)
    raw = euler_from_quat(Rotation.random(25, random_state=seed % 2**31).as_quat(), order)
    if rng.random() < 0.5:  # smoother: a random walk with swaps
        walk = np.cumsum(rng.normal(0, 0.3, (25, 3)), axis=0)
        raw = euler_from_quat(quat_from_euler(walk, order), order)
        swap = rng.random(25) < 0.3
        raw[swap] = alternate(raw[swap], order)
    out = unroll_euler(raw, order)
    assert np.isclose(total_variation(out), viterbi_min_tv(raw, order), rtol=1e-12, atol=1e-9)


def test_gimbal_tol_gives_canonical_values_for_float32_data(rng):
    ang = rng.uniform(-np.pi, np.pi, (100, 3))
    ang[:, 1] = np.pi / 2
    # a lock pose computed in float32 arithmetic: noise of float32 size on every component
    q32 = quat_from_euler(ang, "XYZ") + rng.normal(0, 1e-7, (100, 4))
    strict = euler_from_quat(q32, "XYZ")
    assert np.all(strict[:, 2] != 0.0)               # exact decomposition, arbitrary split
    assert_same_rotation(quat_from_euler(strict, "XYZ"), q32, atol=1e-12)
    loose = euler_from_quat(q32, "XYZ", gimbal_tol=1e-3)
    assert np.all(loose[:, 2] == 0.0) and np.allclose(loose[:, 1], np.pi / 2)
    assert_same_rotation(quat_from_euler(loose, "XYZ"), q32, atol=1e-5)


@pytest.mark.parametrize("order", ["xyz", "zyx"])
def test_unroll_keeps_continuous_spin_through_and_ending_at_lock(order):
    """A steady +30 deg/frame spin on all axes (the dancing-cubes asset) passes y = 90 deg
    and ends there: it is continuous as authored, so nothing may change."""
    ang = np.deg2rad(np.repeat(np.arange(240.0, 811.0, 30.0)[:, None], 3, axis=1))
    out = unroll_euler(ang, order)
    np.testing.assert_array_equal(out, ang)
