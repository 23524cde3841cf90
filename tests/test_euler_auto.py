"""The ``auto`` Euler filter (pipeline.core.euler_auto): authored turns are kept, representation
artefacts (wraps) are unrolled; densified keys for turn-preserving resampling; options."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from helpers import assert_same_rotation
from pipeline import core
from pipeline.clean import clean_channel, inspect_channel
from pipeline.core import problems as P
from pipeline.core.euler_auto import (classify_euler_steps, densify_euler, filter_euler,
                                      played_turn_steps, unroll_euler_auto)
from pipeline.errors import OptionError
from pipeline.model import EULER, RotationChannel
from pipeline.options import CleanOptions, DEFAULTS

R = np.radians
ORDERS3 = ("xyz", "zyx", "yxz", "XYZ", "zxz", "YXY")


def _auto(deg, order="z", times=None):
    out, kept = filter_euler(R(np.asarray(deg, float)), order, "auto", times=times)
    return np.degrees(out), kept.tolist()


def _tv(a):
    return float(np.abs(np.diff(a, axis=0)).sum())


# ----------------------------------------------------------------------------- the rule

@pytest.mark.parametrize("deg", [[[0], [1440]], [[0], [360]], [[0], [200]], [[0], [-720]],
                                 [[90], [-450]]])
def test_sparse_authored_turns_are_kept_exactly(deg):
    """animatedTop (0 -> 1440), sphere2 (0 -> 360), timeSampling (0 -> 200): kept bit-exact,
    reported as kept; ``always`` (today's filter) makes them the short way."""
    a = R(np.array(deg, float))
    out, kept = filter_euler(a, "z", "auto")
    np.testing.assert_array_equal(out, a)
    assert kept.tolist() == [1]
    short, _ = filter_euler(a, "z", "always")
    assert abs(np.degrees(short[1, 0] - short[0, 0])) <= 180.0


def test_principal_range_wraps_are_unrolled():
    out, kept = _auto([[170], [175], [179], [-178], [-170]])
    np.testing.assert_allclose(out[:, 0], [170, 175, 179, 182, 190])
    assert kept == []
    out, kept = _auto([[-180], [180]])              # atan2 sign noise at +-180: same rotation
    np.testing.assert_allclose(out[:, 0], [-180, -180])


def test_wrap_outside_the_principal_range_unrolled_on_motion_evidence():
    """A [0, 360) exporter (or a curve already unrolled once): the motion on both sides
    shows the step continues it."""
    t = np.linspace(0.0, 3.0, 91)
    deg = np.linspace(200.0, 200.0 + 3 * 300.0, t.size) % 360.0
    out, kept = _auto(deg[:, None], times=t)
    np.testing.assert_allclose(out[:, 0], np.linspace(200.0, 1100.0, t.size), atol=1e-9)
    assert kept == []
    # non-uniform key times: evidence scales the neighbour steps by duration
    t2 = np.cumsum(np.r_[0.0, np.where(np.arange(20) % 2, 1.0, 2.0)])
    v = 10.0 * t2 + 330.0
    out, kept = _auto((v % 360.0)[:, None], times=t2)
    np.testing.assert_allclose(out[:, 0], v, atol=1e-9)


@pytest.mark.parametrize("deg, times, kept_at", [
    ([[0], [0], [360], [360]], None, [2]),               # hold, turn, hold: no motion evidence
    ([[0], [200], [400], [600], [800]], None, [1, 2, 3, 4]),   # steady authored 200 deg/key
    ([[0], [1], [362], [363]], [0, 10, 100, 110], [2]),  # slow creep, then a turn over 90 frames
    ([[358], [359], [1], [359], [358]], None, [2, 3]),   # jitter at a [0,360) wrap: unsure, kept
    ([[0], [10], [380]], None, [2]),                     # last step: only one side
])
def test_steps_without_evidence_are_kept(deg, times, kept_at):
    out, kept = _auto(deg, times=times)
    np.testing.assert_allclose(out, deg, atol=1e-12)
    assert kept == kept_at


def test_three_axis_turn_kept_and_principal_alternate_flip_fixed():
    out, kept = _auto([[0, 0, 0], [0, 0, 720]], "xyz")
    np.testing.assert_array_equal(out, [[0, 0, 0], [0, 0, 720]])
    assert kept == [1]
    deg = [[10, 80, 20], [15, 85, 25], [-160, 95, -150], [-155, 90, -145]]   # alternate swap
    out, kept = _auto(deg, "xyz")
    always, _ = filter_euler(R(np.array(deg, float)), "xyz", "always")
    np.testing.assert_allclose(out, np.degrees(always))
    assert kept == [] and np.abs(np.diff(out, axis=0)).max() < 10


@pytest.mark.parametrize("order", ORDERS3)
def test_alternate_run_outside_principal_range_fixed_on_evidence(order, rng):
    """A smooth track offset by a full turn (values beyond 180) with a run replaced by the
    alternate triple: both switches have moving neighbours, so ``auto`` unrolls like always."""
    n = 40
    t = np.arange(n) / 24.0
    base = np.cumsum(rng.uniform(1.0, 3.0, size=(n, 3)), axis=0) + [360.0, 10.0, 360.0]
    if order[0].lower() == order[2].lower():
        base[:, 1] = 40.0 + 20.0 * np.sin(np.arange(n) / 7.0)      # proper Euler: 0 < b < 180
    else:
        base[:, 1] = 20.0 * np.sin(np.arange(n) / 7.0)
    sym = order[0].lower() == order[2].lower()
    alt = base.copy()
    alt[:, 0] += 180.0
    alt[:, 1] = -base[:, 1] if sym else 180.0 - base[:, 1]
    alt[:, 2] += 180.0
    damaged = base.copy()
    damaged[15:25] = alt[15:25] - 360.0 * np.round(alt[15:25] / 360.0) + 360.0
    out, kept = filter_euler(R(damaged), order, "auto", times=t)
    assert kept.size == 0
    np.testing.assert_allclose(np.degrees(out), base, atol=1e-9)
    assert_same_rotation(core.quat_from_euler(out, order), core.quat_from_euler(R(damaged), order))


def test_kept_step_after_an_alternate_switch_plays_the_authored_step():
    """A wrap fixed by the alternate solution, then an authored 720 deg turn: the turn is
    kept (its middle angle's sign follows the alternate, which plays the same rotations)."""
    deg = np.array([[10, 80, 20], [15, 85, 25], [-160, 95, -150], [-160, 95, 570]], float)
    out, kept = filter_euler(R(deg), "xyz", "auto")
    assert kept.tolist() == [3]
    step = np.degrees(out[3] - out[2])
    np.testing.assert_allclose(np.abs(step), [0, 0, 720], atol=1e-9)
    assert_same_rotation(core.quat_from_euler(out, "xyz"), core.quat_from_euler(R(deg), "xyz"))
    # linear playback of the kept step equals the input's at every parameter
    s = np.linspace(0, 1, 33)[:, None]
    assert_same_rotation(core.quat_from_euler(out[2] + s * (out[3] - out[2]), "xyz"),
                         core.quat_from_euler(R(deg[2] + s * (deg[3] - deg[2])), "xyz"))


def test_modes_and_legacy_bools():
    a = R(np.array([[0.0], [1440.0]]))
    np.testing.assert_array_equal(filter_euler(a, "z", "off")[0], a)
    np.testing.assert_array_equal(filter_euler(a, "z", False)[0], a)
    np.testing.assert_allclose(filter_euler(a, "z", True)[0], [[0.0], [0.0]], atol=1e-12)
    with pytest.raises(ValueError, match="euler_filter"):
        filter_euler(a, "z", "sometimes")


def test_find_euler_jumps_and_diagnose_follow_the_mode():
    a = R(np.array([[0.0], [1440.0]]))
    t = np.array([0.0, 8.0])
    assert core.find_euler_jumps(a, "z").tolist() == [1]               # always (legacy default)
    assert core.find_euler_jumps(a, "z", mode="auto", times=t).size == 0
    assert core.find_euler_jumps(a, "z", mode="off").size == 0
    auto = core.diagnose_euler(t, a, "z", "</Top.xformOp:rotateZ:spin>")
    assert [(p.code, p.severity, p.fixable, p.first_indices) for p in auto] == \
        [(P.AMBIGUOUS_EULER_STEP, P.WARNING, False, (1,))]
    always = core.diagnose_euler(t, a, "z", "t", mode="always")
    assert [(p.code, p.fixable) for p in always] == [(P.EULER_JUMPS, True)]
    assert core.diagnose_euler(t, a, "z", "t", mode="off") == []
    wrap = R(np.array([[179.0], [-179.0]]))
    assert [p.code for p in core.diagnose_euler(t, wrap, "z", "t")] == [P.EULER_JUMPS]


def test_clean_channel_modes():
    ch = RotationChannel("</Top.xformOp:rotateZ:spin>", np.array([0.0, 8.0]),
                         R(np.array([[0.0], [1440.0]])), representation=EULER, order="z")
    new, rep = clean_channel(ch)                                         # auto (default)
    assert new is ch and rep.euler_jumps_fixed == 0 and not rep.changed
    assert rep.counts()[P.AMBIGUOUS_EULER_STEP] == 1
    assert rep.to_dict()["ambiguous_euler_step"] == 1 and rep.to_dict()["warnings"]
    new, rep = clean_channel(ch, CleanOptions(euler_filter="always"))
    np.testing.assert_allclose(new.values, 0.0, atol=1e-12)
    assert rep.euler_jumps_fixed == 1
    assert clean_channel(ch, CleanOptions(euler_filter=False))[0] is ch
    assert inspect_channel(ch, "always").counts()[P.EULER_JUMPS] == 1


def test_dense_wrapped_spin_is_still_fixed_by_default():
    t = np.linspace(0.0, 2.0, 121)
    deg = (np.linspace(0.0, 360.0 * 3, t.size) + 180.0) % 360.0 - 180.0
    ch = RotationChannel("</A.xformOp:rotateZ>", t, R(deg)[:, None], representation=EULER,
                         order="z")
    auto, rep = clean_channel(ch)
    always, _ = clean_channel(ch, CleanOptions(euler_filter="always"))
    np.testing.assert_array_equal(auto.values, always.values)
    np.testing.assert_allclose(np.degrees(auto.values[:, 0]), np.linspace(0, 1080, t.size),
                               atol=1e-9)
    assert rep.euler_jumps_fixed > 0 and rep.counts()[P.AMBIGUOUS_EULER_STEP] == 0


def test_options_validate_the_mode():
    assert DEFAULTS.euler_filter == "auto"
    assert CleanOptions(euler_filter=True).euler_filter == "always"
    assert CleanOptions(euler_filter=False).euler_filter == "off"
    for m in ("auto", "always", "off"):
        assert CleanOptions(euler_filter=m).euler_filter == m
    for bad in ("on", None, 1, "AUTO"):
        with pytest.raises(OptionError, match="euler_filter"):
            CleanOptions(euler_filter=bad)


# ----------------------------------------------------------------------------- properties

principal = st.floats(-180.0, 180.0, allow_nan=False)
wide = st.floats(-2000.0, 2000.0, allow_nan=False)


def _track(draw_angles, k):
    return st.lists(st.tuples(*([draw_angles] * k)), min_size=2, max_size=25)


@settings(max_examples=150)
@given(rows=_track(principal, 3), order=st.sampled_from(ORDERS3))
def test_auto_equals_always_on_principal_range_data(rows, order):
    a = R(np.array(rows))
    auto, kept = filter_euler(a, order, "auto")
    always, _ = filter_euler(a, order, "always")
    assert kept.size == 0
    np.testing.assert_array_equal(auto, always)
    assert _tv(auto) <= _tv(a) + 1e-9                     # never more variation than off


@settings(max_examples=150)
@given(rows=_track(principal, 1))
def test_auto_equals_always_on_principal_single_axis(rows):
    a = R(np.array(rows))
    np.testing.assert_array_equal(filter_euler(a, "x", "auto")[0],
                                  filter_euler(a, "x", "always")[0])


@settings(max_examples=200)
@given(rows=_track(wide, 1), gaps=st.lists(st.floats(0.01, 10.0), min_size=24, max_size=24))
def test_single_axis_auto_keeps_rotations_and_each_step_is_authored_or_shortest(rows, gaps):
    a = R(np.array(rows))
    t = np.r_[0.0, np.cumsum(gaps)][:a.shape[0]]
    out, kept = filter_euler(a, "y", "auto", times=t)
    d_in, d_out = np.diff(a[:, 0]), np.diff(out[:, 0])
    short = d_in - 2 * np.pi * np.round(d_in / (2 * np.pi))
    assert np.all(np.isclose(d_out, d_in, atol=1e-9) | np.isclose(np.abs(d_out), np.abs(short),
                                                                   atol=1e-9))
    np.testing.assert_allclose(d_out[kept - 1], d_in[kept - 1], atol=1e-9)
    assert _tv(out) <= _tv(a) + 1e-9
    k = np.round((out - a) / (2 * np.pi))
    np.testing.assert_allclose(out - a, 2 * np.pi * k, atol=1e-9)


@settings(max_examples=150)
@given(rows=_track(wide, 3), order=st.sampled_from(ORDERS3))
def test_three_axis_auto_keeps_rotations_and_kept_steps(rows, order):
    a = R(np.array(rows))
    out, kept = filter_euler(a, order, "auto", times=np.arange(a.shape[0]) / 24.0)
    assert_same_rotation(core.quat_from_euler(out, order), core.quat_from_euler(a, order),
                         atol=1e-8)
    d_in, d_out = np.diff(a, axis=0), np.diff(out, axis=0)
    np.testing.assert_allclose(np.abs(d_out[kept - 1]), np.abs(d_in[kept - 1]), atol=1e-8)
    # ... so a kept step plays as authored (linear interpolation, the way USD plays it)
    s = np.linspace(0.0, 1.0, 9)[:, None, None]
    play_in = a[kept - 1] + s * d_in[kept - 1]
    play_out = out[kept - 1] + s * d_out[kept - 1]
    assert_same_rotation(core.quat_from_euler(play_out, order),
                         core.quat_from_euler(play_in, order), atol=1e-7)
    # a kept step is a jump of ``always``; auto leaves no other jump than always's
    _, jump, art, _ = classify_euler_steps(a, order, times=np.arange(a.shape[0]) / 24.0)
    assert set((kept - 1).tolist()) == set(np.flatnonzero(jump & ~art).tolist())


# ----------------------------------------------------------------------------- densify

def test_played_turn_steps():
    a = R(np.array([[0.0], [170.0], [-170.0], [190.0], [1630.0]]))
    assert played_turn_steps(a, "z").tolist() == [False, True, True, True]


@settings(max_examples=150)
@given(rows=_track(wide, 3), fps=st.sampled_from([None, 0.7, 3.0, 24.0]))
def test_densify_keeps_keys_and_splits_on_the_linear_playback(rows, fps):
    a = R(np.array(rows))
    t = np.arange(a.shape[0]) * 0.5
    steps = played_turn_steps(a, "xyz")
    grid = None if fps is None else core.uniform_grid(t[0], t[-1], fps)
    kt, ka = densify_euler(t, a, grid, steps=steps)
    assert np.all(np.diff(kt) > 0)
    orig = np.searchsorted(kt, t)
    np.testing.assert_array_equal(kt[orig], t)
    np.testing.assert_array_equal(ka[orig], a)
    for c in range(3):                                      # every new key on the playback
        np.testing.assert_allclose(ka[:, c], np.interp(kt, t, a[:, c]), atol=1e-9)
    # each selected step: parts of at most 90 deg (L1), or, when the grid has fewer points
    # inside it than that needs, exactly the grid points inside it
    for i in np.flatnonzero(steps):
        inner = kt[(kt > t[i]) & (kt < t[i + 1])]
        vals = ka[orig[i]:orig[i + 1] + 1]
        if grid is not None:
            g_in = grid[(grid > t[i]) & (grid < t[i + 1])]
            need = np.ceil(np.abs(a[i + 1] - a[i]).sum() / (np.pi / 2))
            if need - 1 > g_in.size:
                np.testing.assert_array_equal(inner, g_in)
                continue
        assert np.abs(np.diff(vals, axis=0)).sum(axis=1).max() <= np.pi / 2 + 1e-9
    # unselected steps get no new key
    for i in np.flatnonzero(~steps):
        assert orig[i + 1] == orig[i] + 1


def test_densify_uses_grid_points_when_the_grid_is_coarse():
    t = np.array([0.0, 8.0])
    a = R(np.array([[0.0], [1440.0]]))
    grid = np.arange(0.0, 8.5, 2.0)                        # 0, 2, 4, 6, 8: 3 inside, 16 needed
    kt, ka = densify_euler(t, a, grid, steps=np.array([True]))
    np.testing.assert_array_equal(kt, grid)
    np.testing.assert_allclose(np.degrees(ka[:, 0]), [0, 360, 720, 1080, 1440])
    kt, ka = densify_euler(t, a, steps=np.array([True]))
    assert kt.size == 17 and np.allclose(np.diff(np.degrees(ka[:, 0])), 90.0)


# ----------------------------------------------------------------------------- resampling

@settings(max_examples=120)
@given(rows=_track(wide, 1), gaps=st.lists(st.integers(1, 40), min_size=24, max_size=24),
       fps=st.sampled_from([None, 0.3, 5.0, 24.0]), mode=st.sampled_from(["off", "auto"]),
       axis=st.sampled_from("xyz"))
def test_slerp_resample_of_a_single_axis_op_is_its_linear_playback(rows, gaps, fps, mode, axis):
    """At every grid sample the written angle is the linear interpolation of the (filtered)
    keys, i.e. what USD plays: no turn is lost, however many turns a step has."""
    a = R(np.array(rows))
    t = np.r_[0.0, np.cumsum(gaps)][:a.shape[0]] / 24.0
    ch = RotationChannel(f"</A.xformOp:rotate{axis.upper()}>", t, a, representation=EULER,
                         order=axis, meta={"default_fps": 24.0})
    new, rep = clean_channel(ch, CleanOptions(resample="slerp", fps=fps, euler_filter=mode))
    keys, _ = filter_euler(a, axis, mode, times=t)
    want = np.interp(new.times, t, keys[:, 0])
    np.testing.assert_allclose(new.values[:, 0], want, rtol=0,
                               atol=1e-9 * max(1.0, np.abs(a).max()))
    assert rep.keys_out == new.times.size


@settings(max_examples=80)
@given(start=st.tuples(principal, st.floats(-80.0, 80.0), principal),
       moves=st.lists(st.tuples(st.integers(0, 2), wide), min_size=1, max_size=8),
       order=st.sampled_from(("xyz", "zyx", "yxz", "XYZ", "ZXY")),
       fps=st.sampled_from([None, 1.0, 6.0]), mode=st.sampled_from(["off", "auto"]))
def test_slerp_resample_of_one_component_at_a_time_is_usd_playback(start, moves, order, fps,
                                                                    mode):
    """A step that moves one angle of a three-axis op is a geodesic (a one-parameter subgroup
    times a constant), so USD's linear playback of it is a slerp however many turns it makes:
    the slerp resample must reproduce it at every grid sample, turns included."""
    rows = [np.array(start, float)]
    for comp, amount in moves:
        nxt = rows[-1].copy()
        nxt[comp] += amount
        rows.append(nxt)
    a = R(np.array(rows))
    a[:, 1] = np.clip(a[:, 1], -R(80.0), R(80.0))          # stay away from gimbal lock
    t = np.arange(a.shape[0]) * 0.5
    ch = RotationChannel("</A.xformOp:rotateXYZ>", t, a, representation=EULER, order=order,
                         meta={"default_fps": 24.0})
    new, _ = clean_channel(ch, CleanOptions(resample="slerp", fps=fps, euler_filter=mode))
    keys, _ = filter_euler(a, order, mode, times=t)
    play = np.stack([np.interp(new.times, t, keys[:, k]) for k in range(3)], axis=1)
    assert_same_rotation(core.quat_from_euler(new.values, order),
                         core.quat_from_euler(play, order), atol=1e-7)
    np.testing.assert_allclose(new.values, play, rtol=0, atol=1e-7 * max(1.0, np.abs(a).max()))


def test_unroll_keeping():
    a = R(np.array([[0.0], [1440.0], [1450.0], [1100.0]]))
    out = core.unroll_euler_keeping(a, "z", [True, False, False])
    np.testing.assert_allclose(np.degrees(out[:, 0]), [0, 1440, 1450, 1460])
    np.testing.assert_allclose(np.degrees(core.unroll_euler_keeping(a, "z", [False] * 3)[:, 0]),
                               [0, 0, 10, 20], atol=1e-9)
