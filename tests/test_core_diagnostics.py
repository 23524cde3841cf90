"""Diagnostics of rotation tracks (pipeline/core/diagnostics.py) on constructed cases."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from pipeline.core import problems as P
from pipeline.core.diagnostics import (find_sign_flips, count_sign_flips, find_ambiguous_180,
                                       check_quats, find_non_increasing_times, find_euler_jumps,
                                       diagnose_quats, diagnose_euler)
from pipeline.core.euler import quat_from_euler, euler_from_quat, unroll_euler


def smooth_quats(n, rng):
    """A continuous (all dots > 0) random track."""
    t = np.linspace(0, 1, n)[:, None]
    ang = np.hstack([2 * np.sin(3 * t), np.cos(2 * t), t]) + rng.uniform(-1, 1, (1, 3))
    q = quat_from_euler(ang, "xyz")
    s = np.ones(n)
    s[1:] = np.sign(np.einsum("ij,ij->i", q[:-1], q[1:]))
    return q * np.cumprod(s)[:, None]


def by_code(problems):
    return {p.code: p for p in problems}


# ---------------------------------------------------------------- sign flips / 180

def test_sign_flips_found_at_the_arriving_key(rng):
    q = smooth_quats(50, rng)
    assert count_sign_flips(q) == 0
    flipped = q.copy()
    flipped[[5, 6, 7, 20]] *= -1          # steps 5 (in), 8 (out), 20 (in), 21 (out)
    assert find_sign_flips(flipped).tolist() == [5, 8, 20, 21]
    assert count_sign_flips(flipped) == 4


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_sign_flip_count_matches_random_negations(seed):
    rng = np.random.default_rng(seed)
    q = smooth_quats(40, rng)
    neg = rng.random(40) < 0.3
    sign = np.where(neg, -1.0, 1.0)
    expected = np.flatnonzero(sign[1:] != sign[:-1]) + 1
    assert np.array_equal(find_sign_flips(q * sign[:, None]), expected)


def test_ambiguous_180_steps_are_not_counted_as_flips():
    x90 = np.array([np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    perp = np.array([0, np.sqrt(0.5), -np.sqrt(0.5), 0])   # 180 deg from x90: dot 0
    q = np.array([x90, perp + 4e-11 * x90, x90, perp - 4e-11 * x90, -perp + 4e-11 * x90])
    dots = np.einsum("ij,ij->i", q[:-1], q[1:])
    assert np.all(np.abs(dots[:3]) < 1e-10) and dots[2] < 0 and dots[3] < -0.99
    assert find_ambiguous_180(q).tolist() == [1, 2, 3]
    assert find_sign_flips(q).tolist() == [4]             # the -4e-11 step 3 is not a flip
    # with a tolerance below the dots, step 3 is a plain flip and nothing is ambiguous
    assert find_ambiguous_180(q, tol=1e-12).size == 0
    assert find_sign_flips(q, ambiguous_tol=1e-12).tolist() == [3, 4]


def test_nan_and_zero_keys_take_part_in_no_step_check(rng):
    q = smooth_quats(10, rng)
    q[3] = np.nan
    q[6] = 0.0
    q[7] *= -1
    assert find_sign_flips(q).tolist() == [8]   # 6->7 involves the zero key
    assert find_ambiguous_180(q).size == 0


# ---------------------------------------------------------------- key checks

def test_check_quats_classifies_keys(rng):
    q = Rotation.random(20, random_state=1).as_quat()
    q[2] = [np.nan, 0, 0, 1]
    q[4] = [0, 0, np.inf, 1]
    q[5] = 0.0
    q[6] = [0, 0, 1e-14, 0]
    q[9] *= 1.1
    q[11] *= 0.95
    q[12] *= 1.005                            # within the default tolerance
    out = check_quats(q)
    assert out["nan"].tolist() == [2, 4]
    assert out["zero"].tolist() == [5, 6]
    assert out["non_unit"].tolist() == [9, 11]
    assert check_quats(q, tol=1e-3)["non_unit"].tolist() == [9, 11, 12]


def test_quantized_storage_is_not_non_unit(rng):
    q = Rotation.random(5000, random_state=2).as_quat()
    byte = np.maximum(np.round(q * 127) / 127, -1.0)       # glTF normalized BYTE
    half = q.astype(np.float16).astype(np.float64)
    f32 = q.astype(np.float32).astype(np.float64)
    assert check_quats(byte)["non_unit"].size == 0
    assert check_quats(half)["non_unit"].size == 0
    assert check_quats(f32, tol=1e-5)["non_unit"].size == 0


def test_find_non_increasing_times():
    t = np.array([0.0, 1.0, 1.0, 0.5, 2.0, np.nan, 3.0, np.inf, 4.0])
    assert find_non_increasing_times(t).tolist() == [2, 3, 5, 7]   # 7 -> 8 not compared
    assert find_non_increasing_times([0.0, 2.0, np.nan, 1.0, 1.0]).tolist() == [2, 4]
    assert find_non_increasing_times(np.arange(5.0)).size == 0
    assert find_non_increasing_times([]).size == 0


# ---------------------------------------------------------------- Euler jumps

def test_find_euler_jumps_wraps_and_alternates():
    deg = np.array([[170.0, 10, 0], [179, 10, 0], [-179, 10, 0], [-170, 10, 0],
                    [-170, 10, 0]])
    assert find_euler_jumps(deg, "xyz", degrees=True).tolist() == [2]
    assert find_euler_jumps(np.deg2rad(deg), "xyz").tolist() == [2]
    # an alternate-solution swap at key 3: both steps into and out of it jump
    rad = np.deg2rad([[10.0, 20, 30], [11, 21, 31], [12, 22, 32], [13, 23, 33], [14, 24, 34]])
    swapped = rad.copy()
    swapped[3] = [rad[3, 0] + np.pi, np.pi - rad[3, 1], rad[3, 2] - np.pi]
    assert find_euler_jumps(rad, "XYZ").size == 0
    assert find_euler_jumps(swapped, "XYZ").tolist() == [3, 4]
    assert find_euler_jumps(rad[:1], "xyz").size == 0


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["xyz", "ZYX", "zxz", "YXY"]))
def test_no_jumps_left_after_unroll(seed, order):
    rng = np.random.default_rng(seed)
    raw = euler_from_quat(Rotation.random(30, random_state=seed % 2**31).as_quat(), order)
    raw += 2 * np.pi * rng.integers(-1, 2, raw.shape)
    assert find_euler_jumps(unroll_euler(raw, order), order).size == 0


# ---------------------------------------------------------------- Problem records

def test_diagnose_quats_reports_codes_counts_and_first_keys(rng):
    n = 40
    times = np.arange(n) / 24.0
    q = smooth_quats(n, rng)
    q[list(range(10, 30, 2))] *= -1          # 10 negated keys -> 20 flip steps (10..30)
    q[3] *= 2.0
    clean = diagnose_quats(times, smooth_quats(n, rng), "</A.rot>")
    assert clean == []
    probs = by_code(diagnose_quats(times, q, "</A.rot>"))
    assert set(probs) == {P.SIGN_FLIPS, P.NON_UNIT}
    f = probs[P.SIGN_FLIPS]
    assert (f.count, f.severity, f.fixable, f.target) == (20, P.WARNING, True, "</A.rot>")
    assert f.first_indices == (10, 11, 12, 13, 14)
    assert np.allclose(f.first_times, times[[10, 11, 12, 13, 14]])
    nu = probs[P.NON_UNIT]
    assert (nu.count, nu.first_indices, nu.fixable) == (1, (3,), True)
    assert "sign_flips: 20" in str(f)
    assert f.to_dict()["first_indices"] == [10, 11, 12, 13, 14]


def test_diagnose_quats_errors_and_ambiguous():
    ident, x180 = [0.0, 0, 0, 1], [1.0, 0, 0, 0]
    q = np.array([ident, ident, [np.nan] * 4, ident, ident, [0.0] * 4, ident, x180, x180,
                  ident, ident, np.negative(ident)])
    times = np.arange(12.0)
    times[8] = times[7] - 0.5                  # decreasing at 8 (an equal pair warns)
    times[10] = np.nan                         # nan time at 10 (not also non_increasing)
    probs = diagnose_quats(times, q, "t")
    assert [(p.code, p.first_indices) for p in probs] == [
        (P.NAN_VALUES, (2, 10)), (P.ZERO_QUAT, (5,)), (P.NON_INCREASING_TIMES, (8,)),
        (P.AMBIGUOUS_180, (7, 9)), (P.SIGN_FLIPS, (11,))]
    for p in probs[:3]:
        assert p.severity == P.ERROR and not p.fixable
    assert probs[3].severity == P.WARNING and not probs[3].fixable
    assert probs[4].severity == P.WARNING and probs[4].fixable
    assert [p.count for p in probs] == [2, 1, 1, 2, 1]


def test_first_keys_are_capped_at_five():
    q = np.tile([[0.0, 0, 0, 1], [0, 0, 0, -1]], (10, 1))
    (p,) = diagnose_quats(np.arange(20.0), q, "t")
    assert p.code == P.SIGN_FLIPS and p.count == 19
    assert p.first_indices == (1, 2, 3, 4, 5) and p.first_times == (1.0, 2.0, 3.0, 4.0, 5.0)


def test_diagnose_quats_ambiguous_step_is_not_a_flip():
    x90 = np.array([np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    q = np.array([x90, x90, [0, np.sqrt(0.5), -np.sqrt(0.5), -4e-11], [0, np.sqrt(0.5),
                                                                        -np.sqrt(0.5), 0]])
    probs = by_code(diagnose_quats(np.arange(4.0), q, "t"))
    assert set(probs) == {P.AMBIGUOUS_180}
    assert probs[P.AMBIGUOUS_180].first_indices == (2,)


def test_diagnose_euler(rng):
    times = np.arange(6) / 30.0
    deg = np.array([[170.0, 0, 0], [179, 0, 0], [-179, 0, 0], [-170, 0, 0], [-160, 0, 0],
                    [-150, 0, 0]])
    probs = diagnose_euler(times, deg, "xyz", "</R.xformOp:rotateXYZ>", degrees=True)
    assert [(p.code, p.count, p.first_indices, p.severity, p.fixable) for p in probs] == \
        [(P.EULER_JUMPS, 1, (2,), P.WARNING, True)]
    assert np.isclose(probs[0].first_times[0], 2 / 30)
    assert diagnose_euler(times, np.unwrap(np.deg2rad(deg), axis=0), "xyz", "t") == []
    bad = np.deg2rad(deg)
    bad[4, 1] = np.nan
    t2 = times.copy()
    t2[3] = t2[2] - 0.01   # decreasing (an equal pair is only a warning)
    codes = [(p.code, p.first_indices) for p in diagnose_euler(t2, bad, "xyz", "t")]
    assert codes == [(P.NAN_VALUES, (4,)), (P.NON_INCREASING_TIMES, (3,))]
    single = np.deg2rad([[179.0], [-179.0]])
    assert [p.code for p in diagnose_euler(times[:2], single, "z", "t")] == [P.EULER_JUMPS]


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        find_sign_flips(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="times"):
        diagnose_quats(np.arange(3.0), np.zeros((4, 4)) + [0, 0, 0, 1], "t")
    with pytest.raises(ValueError, match="`order`"):
        find_euler_jumps(np.zeros((3, 3)), "xyq")
