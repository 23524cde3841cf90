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


# ----------------------------------------------------------------------------- resample cost
def _reference_cost(t, q, interp, grid, out, out_interp, in_t=None, out_t=None):
    """The definition of ``resample_error_deg``, slowly: both playbacks at every time of
    eval_times, angles of the relative quaternion (quat_multiply)."""
    te = playback.eval_times(t, grid)
    a = playback.sample_quats(t, q, te, interp, in_t=in_t, out_t=out_t)
    b = playback.sample_quats(grid, out, te, out_interp)
    r = core.quat_multiply(core.quat_conjugate(a), b)
    ang = np.degrees(2.0 * np.arctan2(np.linalg.norm(r[:, :3], axis=1), np.abs(r[:, 3])))
    steps = np.degrees(core.angle_between(out[:-1], out[1:]))
    return te, ang, np.flatnonzero(steps > playback.UNDERSAMPLED_DEG) + 1, steps


def _random_track(rng, trial):
    n = int(rng.integers(2, 80))
    steps = rng.integers(1, 20, n) * rng.choice([1 / 64, 0.01])
    steps[0] = 0.0
    if trial % 4 == 0 and n > 4:                 # a duplicate pair (a step written as 2 keys)
        steps[int(rng.integers(2, n - 1))] = 0.0
    t = np.cumsum(steps)
    q = rng.normal(size=(n, 4))
    if trial % 2:                                # smooth motion (small steps), and fast spins
        q = np.cumsum(q * rng.choice([0.05, 0.5]), axis=0) + [0, 0, 0, 1.0]
    q[rng.random(n) < 0.2] *= -1                 # sign flips
    q *= rng.uniform(0.9, 1.1, (n, 1))           # not unit
    return t, q



def _assert_cost_is(cost, te, ang, under, steps, trial):
    """``cost`` (a ResampleCost) says what the reference angles ``ang`` at times ``te`` say:
    the largest angle, the undersampled steps, and the worst time and the times over a limit
    wherever rounding cannot decide them."""
    assert abs(cost.error_deg - ang.max()) <= 1e-9, trial
    assert cost.under.tolist() == under.tolist()
    if under.size:
        assert abs(cost.steps_max_deg - steps.max()) <= 1e-9
    order = np.sort(ang)
    if ang.max() > 1e-6 and (order.size < 2 or order[-1] - order[-2] > 1e-9):
        assert cost.worst_time == te[np.argmax(ang)]
    for lim in (0.5 * ang.max(), 0.1 * ang.max(), 1.0):
        if np.abs(ang - lim).min() > 1e-9:
            count, first = cost.over(lim)
            over = np.flatnonzero(ang > lim)
            assert count == over.size and first.tolist() == te[over[:5]].tolist(), trial

def test_quat_resample_cost_is_the_definition(rng):
    """The fast cost (keys are their own playback, midpoints are normalized sums, chords
    instead of quaternion products) equals the definition on random tracks with flips,
    duplicate pairs, non-unit keys, STEP / LINEAR / CUBICSPLINE inputs, slerp / Bezier /
    held outputs, sign-fixed or not."""
    checked = {"LINEAR": 0, "STEP": 0, "CUBICSPLINE": 0}
    for trial in range(240):
        t, q = _random_track(rng, trial)
        interp = ("LINEAR", "STEP", "CUBICSPLINE")[trial % 3]
        in_t = out_t = None
        if interp == "CUBICSPLINE":
            in_t, out_t = rng.normal(size=q.shape), rng.normal(size=q.shape)
        grid = core.uniform_grid(t[0], t[-1], float(rng.choice([2.0, 7.0, 24.0, 30.0])))
        out_interp = "STEP" if interp == "STEP" and trial % 2 else "LINEAR"
        out = playback.sample_quats(t, q, grid, interp, in_t=in_t, out_t=out_t,
                                    method="bezier" if trial % 5 else "slerp",
                                    step="hold" if out_interp == "STEP" else "interpolate")
        if trial % 3 == 1:
            out = core.fix_sign_flips(out)
        te, ang, under, steps = _reference_cost(t, q, interp, grid, out, out_interp, in_t, out_t)
        cost = playback.quat_resample_cost(t, q, interp, grid, out, out_interp,
                                           in_t=in_t, out_t=out_t)
        _assert_cost_is(cost, te, ang, under, steps, trial)
        checked[interp] += 1
    assert min(checked.values()) >= 60


def test_quat_resample_cost_at_rounding_level(rng):
    """A resample that reproduces the input (grid through every key, same curve) costs
    rounding only, as the definition does; a 2-key track at any grid costs nothing."""
    t = np.arange(11) / 10.0
    q = _unit(rng, 11)
    grid = core.uniform_grid(0.0, 1.0, 10.0)
    out = core.sample_slerp(t, q, grid)
    cost = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR")
    assert cost.error_deg < 1e-9
    count, first = cost.over(1e-6)
    assert count == 0 and first.size == 0
    t2, q2 = np.array([0.0, 1.0]), _unit(rng, 2)
    g2 = core.uniform_grid(0.0, 1.0, 7.0)
    cost = playback.quat_resample_cost(t2, q2, "LINEAR", g2, core.sample_slerp(t2, q2, g2),
                                       "LINEAR")
    assert cost.error_deg < 1e-9


def _keyed_track(rng, n, dtype, start=0.0):
    """``n`` keys at 120 fps from ``start`` (times rounded to float32, as a glb stores them),
    smooth motion with sign flips and non-unit keys, values in ``dtype``."""
    t = (start + np.arange(n) / 120.0).astype(np.float32).astype(np.float64)
    q = np.cumsum(rng.normal(size=(n, 4)) * rng.choice([0.02, 0.3]), axis=0) + [0, 0, 0, 1.0]
    q[rng.random(n) < 0.05] *= -1
    q *= rng.uniform(0.95, 1.05, (n, 1))
    return t, q.astype(dtype)


def test_quat_resample_cost_of_a_grid_through_the_keys_is_the_same(rng):
    """Given the sampler's rows (``p``) and the grid's keys (``key_at``), the cost takes
    the every-other-key path (60 fps of 120 fps, odd and even key counts), the strided path
    (30 and 40 fps) or the searched one (50 fps, key_at refused): the same figures as
    without them, and as the definition."""
    from pipeline.clean import _snap
    for trial in range(60):
        dtype = (np.float32, np.float64)[trial % 2]
        n = int(rng.integers(3, 400))
        t, q = _keyed_track(rng, n, dtype, start=float(rng.choice([0.0, 0.5, 700.0])))
        fps = float((60.0, 60.0, 30.0, 40.0, 50.0)[trial % 5])
        grid, at = _snap(core.uniform_grid(t[0], t[-1], fps), t, fps)
        keys = core.bezier_keys(t, q, dots=True)
        hit = (at >= 0) & (at < n - 1)
        out = core.fix_sign_flips(core.sample_bezier_keys(keys, grid, (at, hit)))
        key_at = at if (at >= 0).all() else None
        if fps == 60.0:
            assert key_at is not None
        plain = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR")
        fast = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR",
                                           p=keys[1], key_at=key_at,
                                           pdots=keys[2] if trial % 3 else None)
        assert abs(fast.error_deg - plain.error_deg) <= 1e-9, trial
        assert fast.worst_time == plain.worst_time or plain.error_deg < 1e-6
        assert fast.under.tolist() == plain.under.tolist()
        assert fast.steps_max_deg == plain.steps_max_deg
        for lim in (0.5 * plain.error_deg, 0.1 * plain.error_deg):
            (c1, f1), (c2, f2) = fast.over(lim), plain.over(lim)
            assert c1 == c2 and f1.tolist() == f2.tolist()
        te, ang, under, _ = _reference_cost(t, q, "LINEAR", grid, out, "LINEAR")
        assert abs(fast.error_deg - ang.max()) <= 1e-9
        assert fast.under.tolist() == under.tolist()


def test_every_other_key_cost_finds_undersampled_steps(rng):
    """A spin of 60 deg per key: 120 deg per grid step at 60 fps, every step undersampled
    (the candidates by the keys' dots, the angles from the output), as without key_at."""
    from pipeline.clean import _snap
    n = 41
    t = (np.arange(n) / 120.0).astype(np.float32).astype(np.float64)
    h = np.radians(60.0) * np.arange(n) / 2
    z = np.zeros(n)
    q = np.stack([z, z, np.sin(h), np.cos(h)], axis=1)
    grid, at = _snap(core.uniform_grid(t[0], t[-1], 60.0), t, 60.0)
    keys = core.bezier_keys(t, q)
    out = core.fix_sign_flips(core.sample_bezier_keys(keys, grid))
    plain = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR")
    fast = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR", p=keys[1], key_at=at)
    assert plain.under.size == grid.size - 1
    assert fast.under.tolist() == plain.under.tolist()
    assert abs(fast.steps_max_deg - plain.steps_max_deg) <= 1e-9
    assert abs(fast.error_deg - plain.error_deg) <= 1e-9


def _every_other_track(rng, n, spin):
    """``n`` keys whose grid keys are every other one (``t[2i] = i / 60``) and the keys
    between anywhere inside their step (the midpoint before or after them), unit or not,
    sign-flipped, smooth or spinning up to ~150 deg per key (``A.C < 0`` and ``B.Z < 0``)."""
    t = np.empty(n)
    t[0::2] = np.arange((n + 1) // 2) / 60.0
    t[1::2] = t[0:n - 1:2][: n // 2] + rng.uniform(0.05, 0.95, n // 2) / 60.0
    q = np.cumsum(rng.normal(size=(n, 4)) * spin, axis=0) + [0, 0, 0, 1.0]
    q[rng.random(n) < 0.2] *= -1
    q *= rng.uniform(0.9, 1.1, (n, 1))
    return t, q


def test_every_other_key_cost_is_the_definition_for_any_rows(rng, monkeypatch):
    """The every-other-key path with rows not sign-fixed (``p`` not given), middle keys
    anywhere in their grid step (the input's midpoint slerp before and after them) and arcs
    past 90 degrees (negative dots): the definition's figures."""
    taken = []
    real = playback._every_other_key_cost
    monkeypatch.setattr(playback, "_every_other_key_cost",
                        lambda *a, **k: taken.append(1) or real(*a, **k))
    seen = {"before": 0, "after": 0, "obtuse": 0}
    for trial in range(80):
        n = int(rng.integers(5, 300))
        t, q = _every_other_track(rng, n, float(rng.choice([0.02, 0.3, 1.5])))
        grid = t[::2] if n % 2 else np.append(t[:-1:2], t[-1])
        key_at = np.append(np.arange(0, n - 1, 2), n - 1)
        if n % 2:
            key_at = np.arange(0, n, 2)
        out = playback.sample_quats(t, q, grid, "LINEAR", method="bezier")
        if trial % 2:
            out = core.fix_sign_flips(out)
        before = len(taken)
        cost = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR", key_at=key_at)
        assert len(taken) == before + 1, trial
        te, ang, under, steps = _reference_cost(t, q, "LINEAR", grid, out, "LINEAR")
        _assert_cost_is(cost, te, ang, under, steps, trial)
        mid = 0.5 * (grid[1:] + grid[:-1])[: (n - 1) // 2]
        after = t[1:2 * mid.size:2] <= mid
        seen["before"] += int((~after).sum())
        seen["after"] += int(after.sum())
        u = q / np.linalg.norm(q, axis=1, keepdims=True)
        seen["obtuse"] += int((np.einsum("ij,ij->i", u[0:-2:2], u[2::2]) < 0).sum())
    assert min(seen.values()) > 50, seen


def test_the_grid_plan_is_reused_for_immutable_times_only(rng):
    """Channels sharing immutable key times and grid reuse one plan (the same figures as
    fresh copies of the arrays); writeable times are planned again at every call (changed
    times give their own figures)."""
    from pipeline.clean import _snap
    t, _ = _keyed_track(rng, 301, np.float64)
    grid, at = _snap(core.uniform_grid(t[0], t[-1], 60.0), t, 60.0)
    for a in (t, grid, at):
        a.setflags(write=False)
    for trial in range(4):
        _, q = _keyed_track(rng, 301, (np.float32, np.float64)[trial % 2])
        keys = core.bezier_keys(t, q, dots=True)
        out = core.sample_bezier_keys(keys, grid, (at, (at >= 0) & (at < t.size - 1)))
        shared = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR",
                                             p=keys[1], key_at=at, pdots=keys[2])
        assert playback._plans.last[0]() is t
        plan = playback._plans.last[3]
        fresh = playback.quat_resample_cost(t.copy(), q, "LINEAR", grid.copy(), out, "LINEAR",
                                            p=keys[1], key_at=at.copy(), pdots=keys[2])
        assert shared.error_deg == fresh.error_deg and shared.worst_time == fresh.worst_time
        assert shared.over(0.1 * shared.error_deg)[0] == fresh.over(0.1 * fresh.error_deg)[0]
        again = playback.quat_resample_cost(t, q, "LINEAR", grid, out, "LINEAR",
                                            p=keys[1], key_at=at, pdots=keys[2])
        assert playback._plans.last[3] is plan and again.error_deg == shared.error_deg
    # writeable times, moved between calls: the middle keys' times change the figures
    tw, gw = t.copy(), grid.copy()
    first = playback.quat_resample_cost(tw, q, "LINEAR", gw, out, "LINEAR", key_at=at)
    tw[1:-1:2] = tw[0:-2:2] + 0.9 * (tw[2::2] - tw[0:-2:2])
    moved = playback.quat_resample_cost(tw, q, "LINEAR", gw, out, "LINEAR", key_at=at)
    te, ang, _, _ = _reference_cost(tw, q, "LINEAR", gw, out, "LINEAR")
    assert abs(moved.error_deg - ang.max()) <= 1e-9
    assert abs(moved.error_deg - first.error_deg) > 1e-6
