"""pipeline.playback: sampling across duplicate key pairs, and the cost of a resample."""
from __future__ import annotations

import numpy as np
from hypothesis import given, strategies as st

from helpers import assert_same_rotation

from pipeline import core, playback
from pipeline.clean import clean_channel
from pipeline.model import EULER, RotationChannel
from pipeline.options import CleanOptions


def _reference_pairs(t):
    """Duplicate pairs by a plain loop: t[i] == t[i-1] and neither neighbour equal too."""
    out = []
    for i in range(1, len(t)):
        if t[i] == t[i - 1] and not (i >= 2 and t[i - 2] == t[i - 1]) \
                and not (i + 1 < len(t) and t[i + 1] == t[i]):
            out.append(i)
    return out


@given(st.lists(st.integers(0, 3), min_size=0, max_size=40))
def test_find_duplicate_times_matches_a_loop(steps):
    t = np.cumsum(np.asarray(steps, dtype=np.float64) * 0.5)   # zero steps make equal times
    assert core.find_duplicate_times(t).tolist() == _reference_pairs(t)
    bad = set(core.find_non_increasing_times(t, allow_pairs=True).tolist())
    assert bad.isdisjoint(_reference_pairs(t))
    assert bad | set(_reference_pairs(t)) == set(core.find_non_increasing_times(t).tolist())


def _unit(rng, n):
    q = rng.normal(size=(n, 4))
    return core.fix_sign_flips(q / np.linalg.norm(q, axis=1, keepdims=True))


def test_piecewise_sampling_jumps_at_a_pair(rng):
    t = np.array([0.0, 1.0, 1.0, 2.0, 3.0])
    q = _unit(rng, 5)
    grid = np.array([0.0, 0.5, 0.999, 1.0, 1.5, 3.0])
    for method in ("slerp", "bezier"):
        s = playback.sample_quats(t, q, grid, "LINEAR", method=method)
        assert_same_rotation(s[3], q[2])          # at the pair's time: the later key
        assert_same_rotation(s[0], q[0])
        assert_same_rotation(s[-1], q[4])
        # before the pair: the piece that ends on the earlier key
        ref = core.sample_slerp(t[:2], q[:2], grid[:3]) if method == "slerp" else \
            core.sample_bezier(t[:2], q[:2], grid[:3])
        assert_same_rotation(s[:3], ref, atol=1e-12)
    held = playback.sample_quats(t, q, grid, "STEP")
    assert_same_rotation(held, q[[0, 0, 0, 2, 2, 4]])


def test_resample_on_a_grid_through_the_keys_costs_nothing(rng):
    t = np.arange(11) / 10.0                      # keys on every third 30 fps frame
    q = _unit(rng, 11)
    ch = RotationChannel("</T>", t, q * 0.999 + 0.0)   # not unit: normalized first
    new, rep = clean_channel(ch, CleanOptions(resample="slerp", fps=30))
    assert rep.resample_error_deg < 1e-6
    assert not [p for p in rep.problems if p.code in ("resample_error", "undersampled")]
    # the same keys at 7 fps miss most keys: a measurable cost, reported above 1 deg
    new, rep = clean_channel(ch, CleanOptions(resample="slerp", fps=7))
    t_eval = playback.eval_times(t, new.times)
    ref = np.degrees(core.angle_between(core.sample_slerp(t, q, t_eval),
                                        core.sample_slerp(new.times, new.values, t_eval))).max()
    assert abs(rep.resample_error_deg - ref) < 1e-9
    assert (ref > 1.0) == any(p.code == "resample_error" for p in rep.problems)


def test_euler_resample_reports_its_cost():
    t = np.array([0.0, 1.0, 2.0])
    a = np.radians([[0.0], [100.0], [10.0]])     # single axis, sharp turn at 1 s
    ch = RotationChannel("</R.xformOp:rotateZ>", t, a, representation=EULER, order="z")
    new, rep = clean_channel(ch, CleanOptions(resample="slerp", fps=1.5))
    # grid 0, 2/3, 4/3, 2: the turn at 1 s is cut; played linearly in angle both ways
    t_eval = playback.eval_times(t, new.times)
    played_in = np.interp(t_eval, t, a[:, 0])
    played_out = np.interp(t_eval, new.times, new.values[:, 0])
    ref = np.degrees(np.abs(played_in - played_out)).max()
    assert abs(rep.resample_error_deg - ref) < 1e-6 and ref > 20
