"""How a player plays a rotation channel, and what resampling it costs.

Sampling works *piecewise* across duplicate key pairs (two keys at one time, an exporter's way
of writing a step, :func:`core.find_duplicate_times`): the track is split at each pair, each
piece is sampled on its own, and a sample at exactly the pair's time takes the later key's
value (so a resampled grid keeps the jump at that time). Without pairs it is one call of the
core sampler.

:func:`resample_cost` compares the input's playback with the output's: the largest angle
between them at every input key time and at the midpoint of every output interval
(``resample_error_deg``), and the grid steps turning by more than 90 degrees (too coarse a
grid for the motion).
"""
from __future__ import annotations

import numpy as np

from . import core
from .model import CUBICSPLINE, STEP

#: a grid step turning by more than this (degrees) is reported as ``undersampled``
UNDERSAMPLED_DEG = 90.0


def piecewise(times: np.ndarray, new_times: np.ndarray, fn, ncomp: int) -> np.ndarray:
    """``fn(a, b, t)`` (samples of keys ``a:b`` at times ``t``) evaluated per piece between
    duplicate pairs; a time equal to a pair's time goes to the later piece."""
    dup = core.find_duplicate_times(times)
    n = times.shape[0]
    if dup.size == 0:
        return fn(0, n, new_times)
    bounds = np.concatenate([[0], dup, [n]])
    which = np.searchsorted(times[dup], new_times, side="right")   # piece of each sample
    out = np.empty(new_times.shape + (ncomp,))
    order = np.argsort(which, kind="stable")
    cuts = np.searchsorted(which[order], np.arange(bounds.size))
    for p in range(bounds.size - 1):     # one call per piece (per duplicate pair)
        sel = order[cuts[p]:cuts[p + 1]]
        if sel.size:
            out[sel] = fn(int(bounds[p]), int(bounds[p + 1]), new_times[sel])
    return out


def _one_key(values, a, t):
    return np.broadcast_to(values[a], t.shape + values.shape[1:]).copy()


def sample_quats(times, q, new_times, interpolation: str, *, in_t=None, out_t=None,
                 method: str = "slerp", step: str = "hold") -> np.ndarray:
    """Quaternion samples of a track (piecewise across duplicate pairs). ``method``
    ("slerp"/"bezier") is the curve for LINEAR tracks; STEP holds unless ``step`` is
    "interpolate"; CUBICSPLINE is the glTF Hermite curve."""
    def fn(a, b, t):
        if b - a == 1:
            return _one_key(q, a, t)
        ts, qs = times[a:b], q[a:b]
        if interpolation == STEP and step == "hold":
            return core.sample_step(ts, qs, t)
        if interpolation == CUBICSPLINE:
            return core.sample_cubicspline(ts, in_t[a:b], qs, out_t[a:b], t)
        if method == "bezier":
            return core.sample_bezier(ts, qs, t)
        return core.sample_slerp(ts, qs, t)
    return piecewise(times, np.asarray(new_times, np.float64), fn, 4)


def sample_angles(times, angles, new_times, interpolation: str) -> np.ndarray:
    """Euler angle samples as a player interpolates them: linearly per component (held for
    STEP), piecewise across duplicate pairs."""
    k = angles.shape[1]

    def fn(a, b, t):
        if b - a == 1:
            return _one_key(angles, a, t)
        ts, vs = times[a:b], angles[a:b]
        if interpolation == STEP:
            return core.sample_step(ts, vs, t)
        return np.stack([np.interp(t, ts, vs[:, j]) for j in range(k)], axis=-1)
    return piecewise(times, np.asarray(new_times, np.float64), fn, k)


def eval_times(key_times: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Every input key time and every output interval's midpoint, sorted."""
    mid = 0.5 * (grid[1:] + grid[:-1])
    return np.sort(np.concatenate([key_times, mid]))


class ResampleCost:
    """What a resample costs (:func:`resample_cost`, :func:`quat_resample_cost`).

    ``error_deg``: the largest angle (degrees) between the input's and the output's playback
    over every input key time and output interval midpoint (0 when there are none);
    ``worst_time``: the first of those times where it occurs; :meth:`over` the times above a
    limit; ``under``: indices ``i`` of grid steps ``i-1 -> i`` turning by more than
    :data:`UNDERSAMPLED_DEG`, ``steps_max_deg`` the largest of those turns (None if none).

    Built from parts ``(times, key, angles, key_of)`` (the key times, the midpoints: each
    sorted, together the times of :func:`eval_times`): ``key`` (m,) increases with the angle
    at each time, ``angles(idx)`` gives the angles (degrees) at indices ``idx``, and
    ``key_of(deg)`` a key at or below that of the angle ``deg`` (candidates for a limit).
    Only the worst time's angle is computed unless :meth:`over` asks for more.
    """

    def __init__(self, parts, under, steps_max_deg):
        self._parts = [p for p in parts if p[0].size]
        self.under = under
        self.steps_max_deg = steps_max_deg
        self.error_deg, self.worst_time = 0.0, None
        best = []
        for t, key, angles, _ in self._parts:
            i = int(np.argmax(key))
            best.append((float(angles(np.array([i]))[0]), -float(t[i])))
        if best:
            err, neg_t = max(best)
            self.error_deg, self.worst_time = err, -neg_t

    def over(self, limit_deg: float, first: int = 5) -> tuple[int, np.ndarray]:
        """``(count, first times)``: how many evaluated times play more than ``limit_deg``
        apart, and the earliest ``first`` of them (sorted)."""
        hits = []
        for t, key, angles, key_of in self._parts:
            cand = np.flatnonzero(key >= key_of(limit_deg))
            hits.append(t[cand[angles(cand) > limit_deg]])
        count = sum(h.size for h in hits)
        times = np.sort(np.concatenate(hits)) if hits else np.empty(0)
        return count, times[:first]


def _exact_part(t, ang):
    """A :class:`ResampleCost` part of angles known at every time."""
    return t, ang, lambda idx: ang[idx], lambda deg: deg


def _steps(out_quats):
    """``(under, steps_max_deg)`` of grid steps turning by more than UNDERSAMPLED_DEG: candidates
    by a dot product (a margin below the limit's cosine), their angles by
    :func:`core.angle_between` (the definition)."""
    if out_quats.shape[0] < 2:
        return np.empty(0, dtype=np.intp), None
    a, b = out_quats[:-1], out_quats[1:]
    d = np.abs(np.einsum("ij,ij->i", a, b))
    n = np.sqrt(np.einsum("ij,ij->i", a, a) * np.einsum("ij,ij->i", b, b))
    cand = np.flatnonzero(~(d > n * (np.cos(np.radians(UNDERSAMPLED_DEG / 2)) + 1e-9)))
    if cand.size == 0:
        return np.empty(0, dtype=np.intp), None
    steps = np.degrees(core.angle_between(a[cand], b[cand]))
    keep = steps > UNDERSAMPLED_DEG
    if not keep.any():
        return np.empty(0, dtype=np.intp), None
    return cand[keep] + 1, float(steps[keep].max())


def resample_cost(in_play, out_play, key_times, grid, out_quats) -> ResampleCost:
    """The cost of any resample, from its playbacks: ``in_play(t)`` / ``out_play(t)`` give
    the input's / output's played quaternions at times ``t``; ``out_quats`` are the output's
    keys on ``grid`` (their consecutive steps are checked against :data:`UNDERSAMPLED_DEG`).
    Evaluates both at every time of :func:`eval_times` (the definition; quaternion channels
    use :func:`quat_resample_cost`, which gives the same figures with less work)."""
    t = eval_times(key_times, grid)
    ang = np.degrees(core.angle_between(in_play(t), out_play(t)))
    under, smax = _steps(out_quats)
    return ResampleCost([_exact_part(t, ang)], under, smax)


def _right(x, v):
    """``np.searchsorted(x, v, side="right")`` of sorted ``x`` and sorted ``v``: the line-guess
    placement of :func:`core.sampling._place` (exact), then the equal values moved past."""
    pos = core.sampling._place(x, v)
    n = x.shape[0]
    eq = x[np.minimum(pos, n - 1)] == v
    pos += eq            # x strictly increasing: at most one equal value
    return pos


def _unit_rows(q) -> np.ndarray:
    """Unit component-major rows (4, N) float64 of (N, 4) quaternions (any sign)."""
    r = np.array(q.T, dtype=np.float64, order="C")
    n = np.einsum("ij,ij->j", r, r)
    np.sqrt(n, out=n)
    r /= n
    return r


def _chord_part(t, p, q):
    """A :class:`ResampleCost` part of unit component-major rows ``p``, ``q`` (4, m) played
    at times ``t``: the key is ``|p - s q|^2`` (``s`` the sign of ``p.q``), the squared chord,
    ``4 sin^2(angle / 4)``; angles are computed where asked, ``4 atan2(|p - s q|, |p + s q|)``
    (the rotation angle of ``p^-1 q``, :func:`core.angle_between`, no quaternion product)."""
    d = np.einsum("ij,ij->j", p, q)
    neg = d < 0.0
    d = np.subtract(p, q, out=np.empty_like(p))
    if neg.any():
        np.add(p, q, out=d, where=neg)
    key = np.einsum("ij,ij->j", d, d)

    def angles(idx):
        pi, qi = p[:, idx], q[:, idx]
        qi *= np.where(np.einsum("ij,ij->j", pi, qi) < 0.0, -1.0, 1.0)
        dn = np.sqrt(np.einsum("ij,ij->j", pi - qi, pi - qi))
        sn = np.sqrt(np.einsum("ij,ij->j", pi + qi, pi + qi))
        return np.degrees(4.0 * np.arctan2(dn, sn))

    def key_of(deg):
        return 4.0 * np.sin(np.radians(deg) / 4.0) ** 2 * (1.0 - 1e-6)

    return t, key, angles, key_of


def quat_resample_cost(times, q, interpolation: str, grid, out_quats, out_interpolation: str,
                       *, in_t=None, out_t=None) -> ResampleCost:
    """:func:`resample_cost` of a quaternion resample: input keys ``(times, q)`` played as
    ``interpolation`` (tangents ``in_t``/``out_t`` for CUBICSPLINE), output keys
    ``(grid, out_quats)`` played as ``out_interpolation`` (LINEAR slerp or STEP hold).

    The same figures as evaluating both playbacks at every time of :func:`eval_times`, with
    the work each time needs only: at an input key time the input's playback is the key
    itself (the later key of a duplicate pair), and the output's is its key where the time is
    a grid point, else one slerp (or hold) of the two grid keys around it; at an output
    midpoint the output's playback is ``normalize(a + s b)`` of its two keys (slerp at
    ``u = 1/2``; the hold ``a`` for STEP) and the input's is sampled. Angles come from
    ``4 atan2(|p - s q|, |p + s q|)`` of unit quaternions, no quaternion product.
    """
    t = np.asarray(times, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    if g.shape[0] < 2 or t.shape[0] < 1:
        return resample_cost(
            lambda x: sample_quats(t, q, x, interpolation, in_t=in_t, out_t=out_t),
            lambda x: sample_quats(g, out_quats, x, out_interpolation), t, g, out_quats)
    mid = 0.5 * (g[1:] + g[:-1])
    if not ((mid > g[:-1]).all() and (mid < g[1:]).all()):   # steps of one ulp: no midpoint
        return resample_cost(
            lambda x: sample_quats(t, q, x, interpolation, in_t=in_t, out_t=out_t),
            lambda x: sample_quats(g, out_quats, x, out_interpolation), t, g, out_quats)
    held = out_interpolation == STEP
    o = _unit_rows(out_quats)                        # (4, M)
    m = g.shape[0]

    # input key times: the input's playback is its keys (the later one of a duplicate pair)
    p = _unit_rows(q)
    dup = core.find_duplicate_times(t)
    if dup.size:
        p[:, dup - 1] = p[:, dup]
    # the output's playback there: the grid key at or before each time, slerped toward the
    # next one unless the time is that grid key's (or the output holds)
    j = _right(g, t) - 1
    np.clip(j, 0, m - 1, out=j)
    qa = np.take(o, j, axis=1)
    if not held:
        inside = np.flatnonzero(g[j] != t)
        inside = inside[j[inside] < m - 1]              # after the last grid key: clamped
        if inside.size:
            k = j[inside]
            u = (t[inside] - g[k]) / (g[k + 1] - g[k])
            np.clip(u, 0.0, 1.0, out=u)
            qa[:, inside] = core.slerp_rows(o[:, k], o[:, k + 1], u)
    keys_part = _chord_part(t, p, qa)

    # output midpoints: the output's playback is the normalized sum of its two keys
    if held:
        qb = o[:, :-1].copy()
    else:
        a, b = o[:, :-1], o[:, 1:]
        s = np.where(np.einsum("ij,ij->j", a, b) < 0.0, -1.0, 1.0)
        qb = b * s
        qb += a
        qb /= np.sqrt(np.einsum("ij,ij->j", qb, qb))
    if interpolation != STEP and interpolation != CUBICSPLINE and not dup.size \
            and t.shape[0] > 1:
        # slerp of the input's two keys around each midpoint (no search beyond the keys)
        n = t.shape[0]
        k = _right(t, mid) - 1
        np.clip(k, 0, n - 2, out=k)
        u = (mid - t[k]) / (t[k + 1] - t[k])
        np.clip(u, 0.0, 1.0, out=u)
        pb = core.slerp_rows(p[:, k], p[:, k + 1], u)
    else:
        pb = _unit_rows(sample_quats(t, q, mid, interpolation, in_t=in_t, out_t=out_t))
    under, smax = _steps(out_quats)
    return ResampleCost([keys_part, _chord_part(mid, pb, qb)], under, smax)
