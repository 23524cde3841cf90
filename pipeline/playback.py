"""How a player plays a rotation channel, and what resampling it costs.

Sampling works *piecewise* across duplicate key pairs (two keys at one time, an exporter's way
of writing a step, :func:`core.find_duplicate_times`): the track is split at each pair, each
piece is sampled on its own, and a sample at exactly the pair's time takes the later key's
value (so a resampled grid keeps the jump at that time). Without pairs it is one call of the
core sampler.

:func:`resample_cost` compares the input's playback with the output's: the largest angle
between them at every input key time and at the midpoint of every output interval
(``resample_error_deg``), and the grid steps turning by more than 90 degrees (too coarse a
grid for the motion). :func:`quat_resample_cost` gives the same figures for a quaternion
resample with the work each of those times needs only (the definition evaluates both
playbacks at every time: 1.5e7 evaluations for 100 channels of 100,000 keys).
"""
from __future__ import annotations

import threading
import weakref

import numpy as np

from . import core
from .core.sampling import immutable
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

    Built from parts (:class:`_ExactPart`, :class:`_DotPart`: the key times and the
    midpoints, each sorted, together the times of :func:`eval_times`); only the worst
    time's angle is computed unless :meth:`over` asks for more.
    """

    def __init__(self, parts, under, steps_max_deg):
        self._parts = [p for p in parts if p.t.size]
        self.under = under
        self.steps_max_deg = steps_max_deg
        self.error_deg, self.worst_time = 0.0, None
        best = []
        for part in self._parts:     # the angles of every time whose key is within the
            key = part.key           # key's rounding of the largest: the first largest angle
            cand = np.flatnonzero(key >= key.max() - part.margin)
            ang = part.angles(cand)
            i = int(np.argmax(ang))
            best.append((float(ang[i]), -float(part.t[cand[i]])))
        if best:
            err, neg_t = max(best)
            self.error_deg, self.worst_time = err, -neg_t

    def over(self, limit_deg: float, first: int = 5) -> tuple[int, np.ndarray]:
        """``(count, first times)``: how many evaluated times play more than ``limit_deg``
        apart, and the earliest ``first`` of them (sorted)."""
        hits = []
        for part in self._parts:     # keys beyond the limit's key by more than their rounding
            k0 = part.key_of(limit_deg)       # are over it; the angles decide the others
            key = part.key
            sure = np.greater(key, k0 + part.margin)
            band = np.greater_equal(key, k0 - part.margin)
            band &= ~sure
            cand = np.flatnonzero(band)
            idx = np.flatnonzero(sure)
            if cand.size:
                idx = np.sort(np.concatenate([idx, cand[part.angles(cand) > limit_deg]]))
            hits.append(part.t[idx])
        count = sum(h.size for h in hits)
        times = np.sort(np.concatenate(hits)) if hits else np.empty(0)
        return count, times[:first]


class _ExactPart:
    """A :class:`ResampleCost` part: times ``t`` (sorted), a ``key`` per time that increases
    with the angle there, ``angles(idx)`` the angles (degrees) at indices ``idx`` and
    ``key_of(deg)`` the key of an angle ``deg``; keys are exact to ``margin`` (the angles of
    every time within it of a bound are computed). Here: angles known at every time, they
    are their own key."""

    margin = 0.0

    def __init__(self, t, ang):
        self.t, self.key = t, ang

    def angles(self, idx):
        return self.key[idx]

    @staticmethod
    def key_of(deg):
        return deg


def _steps(out_quats):
    """``(under, steps_max_deg)`` of grid steps turning by more than UNDERSAMPLED_DEG: candidates
    by a dot product (a margin below the limit's cosine), their angles by
    :func:`core.angle_between` (the definition)."""
    if out_quats.shape[0] < 2:
        return np.empty(0, dtype=np.intp), None
    return _over_limit(out_quats[:-1], out_quats[1:], None)


def _steps_at(out_quats, steps):
    """:func:`_steps` of the grid steps ``steps`` (sorted; ``i``: ``i -> i + 1``) only, the
    others known to turn by less than the limit: the same filter and angles."""
    if steps.size == 0:
        return np.empty(0, dtype=np.intp), None
    return _over_limit(out_quats[steps], out_quats[steps + 1], steps)


def _over_limit(a, b, steps):
    """The steps ``a[i] -> b[i]`` (numbered ``steps[i]``, or ``i`` without) over the limit, as
    ``(under, steps_max_deg)``."""
    d = np.abs(np.einsum("ij,ij->i", a, b))
    n = np.sqrt(np.einsum("ij,ij->i", a, a) * np.einsum("ij,ij->i", b, b))
    cand = np.flatnonzero(~(d > n * (np.cos(np.radians(UNDERSAMPLED_DEG / 2)) + 1e-9)))
    if cand.size == 0:
        return np.empty(0, dtype=np.intp), None
    ang = np.degrees(core.angle_between(a[cand], b[cand]))
    keep = ang > UNDERSAMPLED_DEG
    if not keep.any():
        return np.empty(0, dtype=np.intp), None
    idx = cand[keep] if steps is None else steps[cand[keep]]
    return idx + 1, float(ang[keep].max())


def resample_cost(in_play, out_play, key_times, grid, out_quats) -> ResampleCost:
    """The cost of any resample, from its playbacks: ``in_play(t)`` / ``out_play(t)`` give
    the input's / output's played quaternions at times ``t``; ``out_quats`` are the output's
    keys on ``grid`` (their consecutive steps are checked against :data:`UNDERSAMPLED_DEG`).
    Evaluates both at every time of :func:`eval_times` (the definition; quaternion channels
    use :func:`quat_resample_cost`, which gives the same figures with less work)."""
    t = eval_times(key_times, grid)
    ang = np.degrees(core.angle_between(in_play(t), out_play(t)))
    under, smax = _steps(out_quats)
    return ResampleCost([_ExactPart(t, ang)], under, smax)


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


#: evaluations per chunk of :func:`quat_resample_cost` (temporaries of (4, chunk) float64
#: stay in cache and are reused)
_COST_CHUNK = 1 << 14

_cost_scratch = threading.local()


def _scratch():
    """This thread's scratch buffers of :func:`quat_resample_cost` (chunk-sized temporaries
    only, nothing a :class:`ResampleCost` keeps): kept across calls, as fresh 128 kB
    buffers are new pages each call (about 550 page faults per 10^5-key channel)."""
    ws = getattr(_cost_scratch, "ws", None)
    if ws is None:
        ws = _cost_scratch.ws = core.sampling._Scratch()
    return ws


class _DotPart(_ExactPart):
    """A :class:`ResampleCost` part (see :class:`_ExactPart`) of playbacks given two ways:
    ``dots()``, the dot products ``p.q`` of the input's and the output's played unit
    quaternions at every time (formulas that need no played quaternion: see
    :func:`quat_resample_cost`), and ``pq(idx)``, those unit quaternions (4, m) at times
    ``t[idx]``. The key is ``-|p.q|`` (it increases with the angle ``2 acos|p.q|``), exact to
    rounding (``margin``); angles are computed where asked, from ``pq``:
    ``4 atan2(|p - s q|, |p + s q|)`` with ``s`` the sign of ``p.q`` (the rotation angle of
    ``p^-1 q``, as :func:`core.angle_between`, no quaternion product), accurate at 0."""

    #: bound of the rounding of ``|p.q|`` from the formulas (a few ulps of 1)
    margin = 1e-12

    def __init__(self, t, dots, pq):
        self.t, self._pq = t, pq
        key = self.key = dots()
        np.abs(key, out=key)
        np.negative(key, out=key)

    def angles(self, idx):
        out = np.empty(idx.shape[0])
        for i in range(0, idx.shape[0], _COST_CHUNK):
            p, q = self._pq(idx[i:i + _COST_CHUNK])
            q = q * np.where(np.einsum("ij,ij->j", p, q) < 0.0, -1.0, 1.0)
            dn = np.sqrt(np.einsum("ij,ij->j", p - q, p - q))
            sn = np.sqrt(np.einsum("ij,ij->j", p + q, p + q))
            out[i:i + _COST_CHUNK] = np.degrees(4.0 * np.arctan2(dn, sn))
        return out

    @staticmethod
    def key_of(deg):
        return -np.cos(np.radians(deg) / 2.0)


def _arcs(a, b, ws, r=None, w=None):
    """Slerp basis of unit component-major rows ``a`` -> ``b`` (4, L): the unit tangent ``r``
    (4, L) at ``a`` toward the sign-fixed ``b`` and the arc ``w`` (L,), so that
    ``slerp(a, b, u) = a cos(uw) + r sin(uw)`` (as :func:`core.slerp_rows`). Chunk by chunk
    into ``r``, ``w`` (new arrays unless given)."""
    L = a.shape[1]
    r = np.empty((4, L)) if r is None else r
    w = np.empty(L) if w is None else w
    for i in range(0, L, _COST_CHUNK):
        j = min(i + _COST_CHUNK, L)
        n = j - i
        ai, bi, ri = a[:, i:j], b[:, i:j], r[:, i:j]
        c = np.einsum("ij,ij->j", ai, bi, out=ws("ar_c", n))
        sg = np.less(c, 0.0, out=ws("ar_g", n))
        sg *= -2.0
        sg += 1.0
        c *= sg
        np.multiply(bi, sg, out=ri)
        ri -= np.multiply(ai, c, out=ws("ar_t", 4, n))
        sn = np.einsum("ij,ij->j", ri, ri, out=ws("ar_s", n))
        np.sqrt(sn, out=sn)
        np.arctan2(sn, c, out=w[i:j])
        np.maximum(sn, core.quat.TINY, out=sn)
        ri /= sn
    return r, w


def _slerp_dots(v, x, r, w, k, u, ws, views=False):
    """``v_i . slerp(x_k, x_{k+1}, u)`` for unit rows ``v`` (4, m) (a view or an array),
    segments ``k`` (m,) and parameters ``u`` (m,), from the slerp basis ``(r, w)`` of
    :func:`_arcs` (``r=None``: computed for each sample's segment):
    ``(v.x_k) cos(u w_k) + (v.r_k) sin(u w_k)``; chunk by chunk, no played quaternion. ``v``
    may be a callable ``v(i, j)`` giving the rows of samples ``i..j-1``. ``views``: ``k`` is
    ``0, 1, ..., m - 1`` (sample ``i`` in segment ``i``: slices, no gather)."""
    m = k.shape[0]
    out = np.empty(m)
    for i in range(0, m, _COST_CHUNK):
        j = min(i + _COST_CHUNK, m)
        c = j - i
        ks = k[i:j]
        vi = v(i, j) if callable(v) else v[:, i:j]
        if views:
            g = x[:, i:j]
        else:
            g = np.take(x, ks, axis=1, mode="clip", out=ws("sd_g", 4, c))
        d0 = np.einsum("ij,ij->j", vi, g, out=ws("sd_0", c))
        if views:
            rr = r[:, i:j]
            h = ws("sd_h", c)
            h[...] = w[i:j]
        elif r is None:
            ks1 = ks + 1
            gb = np.take(x, ks1, axis=1, mode="clip", out=ws("sd_b", 4, c))
            rr, h = _arcs(g, gb, ws, r=ws("sd_r", 4, c), w=ws("sd_h", c))
        else:
            rr = np.take(r, ks, axis=1, mode="clip", out=ws("sd_r", 4, c))
            h = np.take(w, ks, mode="clip", out=ws("sd_h", c))
        d1 = np.einsum("ij,ij->j", vi, rr, out=ws("sd_1", c))
        h *= u[i:j]
        h *= 0.5
        cs, sn = core.sampling._cos_sin_2x(h, ws("sd_c", c), h)
        d0 *= cs
        d1 *= sn
        np.add(d0, d1, out=out[i:j])
    return out


def _grid_key_dots(pk, o, r, w, j, u, key_at, steps, ws):
    """:func:`_slerp_dots` of every key ``pk`` (4, N) with the output's slerp at it, for a grid
    through the keys (``key_at``, see :func:`quat_resample_cost`): a key on the grid is the
    grid key (``u = 0``: the dot ``pk . o``, what the slerp gives there), the last key is one
    slerp at ``u = 1``, and only the keys between grid points are slerped, as strided views
    when the grid is every ``s`` keys (keys ``s i + r`` are in grid step ``i``)."""
    n, m = pk.shape[1], o.shape[1]
    out = np.empty(n)
    on = key_at[:-1]
    s = int(steps[0])
    if (steps == s).all():
        out[0:n - 1:s] = np.einsum("ij,ij->j", pk[:, 0:n - 1:s], o[:, :-1])
        seg = np.arange(m - 1)
        for rr in range(1, s):
            ks = slice(rr, n - 1, s)
            out[ks] = _slerp_dots(pk[:, ks], o, r, w, seg, u[ks], ws, views=True)
    else:
        out[on] = np.einsum("ij,ij->j", pk[:, on], o[:, :-1])
        off = np.ones(n, bool)
        off[on] = False
        off[-1] = False
        off = np.flatnonzero(off)
        if off.size:
            out[off] = _slerp_dots(pk[:, off], o, r, w, j[off], u[off], ws)
    out[-1:] = _slerp_dots(pk[:, -1:], o, r, w, j[-1:], u[-1:], ws)
    return out


def _pick(rows, sel, ws, name):
    """``rows[:, sel]``: a view for a slice, a gathered copy into scratch for indices."""
    if isinstance(sel, slice):
        return rows[:, sel]
    return np.take(rows, sel, axis=1, mode="clip", out=ws(name, rows.shape[0], sel.shape[0]))


class _GridPlan:
    """What :func:`quat_resample_cost` needs of key times ``t``, a grid ``g`` and the grid's
    key indices ``key_at`` (or None) alone: the same for every channel sharing them (the
    channels of a glTF animation share one input accessor, so it is made once, see
    :func:`_grid_plan`). ``mid``: the grid's midpoints; ``inside``: every midpoint strictly
    inside its step (else the cost is the definition's); ``dup``: the duplicate pairs;
    ``key_at``, ``steps``: the key indices and their steps when the grid runs through the
    keys from the first to the last (else None); ``every_other``: that grid is every other
    key (the last step may be one key); :meth:`every_other_times` the per-step times of
    :func:`_every_other_key_cost`."""

    def __init__(self, t, g, key_at):
        n, m = t.shape[0], g.shape[0]
        self.mid = mid = 0.5 * (g[1:] + g[:-1])
        self.inside = bool(m >= 2 and n >= 1 and (mid > g[:-1]).all() and (mid < g[1:]).all())
        self.key_at = self.steps = None
        self.every_other = False
        self._eo = None
        if not self.inside:
            return
        self.dup = dup = core.find_duplicate_times(t)
        if key_at is None:
            return
        steps = np.diff(key_at)
        if (dup.size or key_at.shape[0] != m or key_at[0] != 0 or key_at[-1] != n - 1
                or not (steps > 0).all() or not np.array_equal(t[key_at], g)):
            return
        self.key_at, self.steps = key_at, steps
        self.every_other = bool(n > 1 and m > 2 and (steps[:-1] == 2).all() and steps[-1] <= 2)

    def every_other_times(self, t, g):
        """``(hu, hv, after)`` of the steps of two keys ``A = t[2i]``, ``B = t[2i + 1]``,
        ``C = t[2i + 2]`` (``g[i] = A``, ``g[i + 1] = C``): ``hu`` half the slerp parameter
        of ``B`` on the grid step (``(B - A) / (C - A)``, clipped to [0, 1]); ``after``: the
        step's midpoint ``mid`` is at or after ``B`` (the input plays ``B -> C`` there, else
        ``A -> B``); ``hv`` half the parameter of ``mid`` from ``B`` toward the other key of
        that segment (``(mid - B) / (C - B)`` after, ``(B - mid) / (B - A)`` before, clipped)."""
        if self._eo is None:
            q2 = (t.shape[0] - 1) // 2
            ta, tb, tc = t[0:2 * q2:2], t[1:2 * q2 + 1:2], t[2:2 * q2 + 2:2]
            hu = (tb - g[:q2]) / (g[1:q2 + 1] - g[:q2])
            np.clip(hu, 0.0, 1.0, out=hu)
            hu *= 0.5
            mid = self.mid[:q2]
            after = tb <= mid
            hv = np.where(after, (mid - tb) / (tc - tb), (tb - mid) / (tb - ta))
            np.clip(hv, 0.0, 1.0, out=hv)
            hv *= 0.5
            self._eo = (hu, hv, after)
        return self._eo


#: the last grid plan, per thread: ``(weakrefs to t, g, key_at or None, plan)``
_plans = threading.local()


def _grid_plan(times, grid, key_at, t, g) -> _GridPlan:
    """:class:`_GridPlan` of ``(t, g, key_at)`` (``t``, ``g``: ``times``, ``grid`` as float64
    arrays), reused while ``times``, ``grid`` and ``key_at`` are the same immutable arrays
    (glTF channels sharing an input accessor and its placed grid)."""
    frozen = all(a is None or (isinstance(a, np.ndarray) and immutable(a))
                 for a in (times, grid, key_at))
    last = getattr(_plans, "last", None)
    if (frozen and last is not None and last[0]() is times and last[1]() is grid
            and (last[2]() if last[2] is not None else None) is key_at):
        return last[3]
    plan = _GridPlan(t, g, key_at)
    if frozen:
        _plans.last = (weakref.ref(times), weakref.ref(grid),
                       None if key_at is None else weakref.ref(key_at), plan)
    return plan


def quat_resample_cost(times, q, interpolation: str, grid, out_quats, out_interpolation: str,
                       *, in_t=None, out_t=None, p=None, key_at=None,
                       pdots=None) -> ResampleCost:
    """:func:`resample_cost` of a quaternion resample: input keys ``(times, q)`` played as
    ``interpolation`` (tangents ``in_t``/``out_t`` for CUBICSPLINE), output keys
    ``(grid, out_quats)`` played as ``out_interpolation`` (LINEAR slerp or STEP hold).

    The same figures as evaluating both playbacks at every time of :func:`eval_times`, with
    the work each time needs only: at an input key time the input's playback is the key
    itself (the later key of a duplicate pair), and the output's is one slerp (or hold) of
    the two grid keys around it (``u = 0``, the grid key itself, where the time is one); at
    an output midpoint the output's playback is ``normalize(a + s b)`` of its two keys
    (slerp at ``u = 1/2``; the hold ``a`` for STEP) and the input's one slerp of its two keys
    around it (sampled by :func:`sample_quats` for STEP, CUBICSPLINE and duplicate pairs).
    The largest angle is found on dot products ``p.q`` that need no played quaternion (a
    slerp's dot with ``v`` is ``(v.a) cos(uw) + (v.r) sin(uw)`` with the arc's basis ``r, w``
    computed once per segment), and its angle computed once, from the played quaternions,
    for the times within rounding of it (:class:`_DotPart`).

    What the caller knows already can be given: ``p``, the unit keys component-major (4, N)
    (any signs, e.g. the sampler's :func:`core.bezier_keys` rows), and ``key_at``, the key
    index of every grid point when each one is a key time (``grid == times[key_at]``, from
    the first key to the last): then each key's grid segment needs no search, the keys on
    the grid need no slerp (``u = 0``) and, for a grid every ``s`` keys, the others are
    strided views (no gather). ``pdots``: the dots ``p[:, k] . p[:, k + 1]`` (N - 1,) of the
    rows given (:func:`core.bezier_keys` with ``dots=True``), used on a grid every other key.
    """
    t = np.asarray(times, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    n, m = t.shape[0], g.shape[0]
    if key_at is not None:
        key_at = np.asarray(key_at)
    plan = _grid_plan(times, grid, key_at, t, g)
    mid = plan.mid
    if not plan.inside:
        # no grid interval, or steps of one ulp (no midpoint inside): the definition
        return resample_cost(
            lambda x: sample_quats(t, q, x, interpolation, in_t=in_t, out_t=out_t),
            lambda x: sample_quats(g, out_quats, x, out_interpolation), t, g, out_quats)
    held = out_interpolation == STEP
    ws = _scratch()
    if p is None:
        p = _unit_rows(q)                            # (4, N)
    dup = plan.dup
    fast_in = interpolation != STEP and interpolation != CUBICSPLINE and not dup.size and n > 1
    if key_at is not None:
        key_at, steps = plan.key_at, plan.steps
        if held or key_at is None:
            key_at = None                            # not a grid through the keys: search
        elif fast_in and plan.every_other:
            # (the last step may be one key: an odd count of key steps)
            return _every_other_key_cost(t, p, g, plan, out_quats, ws, pdots)
    o = _unit_rows(out_quats)                        # (4, M)
    if not p.flags.c_contiguous:     # (the sampler's rows are a view: np.take of a strided
        p = np.ascontiguousarray(p)  # array copies it whole, at every call)

    # the input's playback at its key times: the keys (the later one of a duplicate pair)
    pk = p
    if dup.size:
        pk = p.copy()
        pk[:, dup - 1] = p[:, dup]
    # the output's there: grid key j at or before each time, slerped toward j + 1 by u
    if key_at is None:
        j = _right(g, t) - 1
        hold = np.clip(j, 0, m - 1) if held else None     # the held key: the last one at the end
        np.clip(j, 0, m - 2, out=j)
    else:                       # keys key_at[i] .. key_at[i + 1] - 1 are in grid step i
        hold = None
        j = np.empty(n, np.intp)
        j[:-1] = np.repeat(np.arange(m - 1), steps)
        j[-1] = m - 2
    u = t - g[j]
    u /= g[j + 1] - g[j]
    np.clip(u, 0.0, 1.0, out=u)

    def keys_pq(sel):
        if held:
            return pk[:, sel], _pick(o, hold[sel], ws, "pq_a")
        js, us = j[sel], u[sel]
        qa = np.take(o, js, axis=1, mode="clip")
        inside = np.flatnonzero(us > 0.0)    # u = 0: the grid key itself (what slerp gives)
        if inside.size:
            ji = js[inside]
            a = np.take(o, ji, axis=1, mode="clip", out=ws("pq_a", 4, ji.size))
            b = np.take(o, ji + 1, axis=1, mode="clip", out=ws("pq_b", 4, ji.size))
            qa[:, inside] = core.slerp_rows(a, b, us[inside], out=ws("pq_q", 4, ji.size), ws=ws)
        return pk[:, sel], qa

    # at the output midpoints: the input's playback (one slerp of its two keys, or sampled)
    if fast_in:
        k = _right(t, mid) - 1
        np.clip(k, 0, n - 2, out=k)
        uk = mid - t[k]
        uk /= t[k + 1] - t[k]
        np.clip(uk, 0.0, 1.0, out=uk)
    else:
        pb = _unit_rows(sample_quats(t, q, mid, interpolation, in_t=in_t, out_t=out_t))

    def mids_out(sel):          # the output's played quaternions at midpoints sel
        if isinstance(sel, slice):
            a, b = o[:, sel.start:sel.stop], o[:, sel.start + 1:sel.stop + 1]
        else:
            a, b = o[:, sel], o[:, sel + 1]
        c = a.shape[1]
        if held:
            qm = a
        else:
            s = np.less(np.einsum("ij,ij->j", a, b, out=ws("pm_s", c)), 0.0,
                        out=ws("pm_sg", c))
            s *= -2.0
            s += 1.0
            qm = np.multiply(b, s, out=ws("pm_q", 4, c))
            qm += a
            nrm = np.einsum("ij,ij->j", qm, qm, out=ws("pm_n", c))
            np.sqrt(nrm, out=nrm)
            qm /= nrm
        return qm

    def mids_pq(sel):
        qm = mids_out(sel)
        if not fast_in:
            return pb[:, sel], qm
        c = qm.shape[1]
        ks = k[sel]
        pa = np.take(p, ks, axis=1, mode="clip", out=ws("pm_pa", 4, c))
        pn = np.take(p, ks + 1, axis=1, mode="clip", out=ws("pm_pb", 4, c))
        return core.slerp_rows(pa, pn, uk[sel], out=ws("pm_p", 4, c), ws=ws), qm

    def keys_dots():
        if held:
            return np.einsum("ij,ij->j", pk, np.take(o, hold, axis=1, mode="clip"))
        r, w = _arcs(o[:, :-1], o[:, 1:], ws)
        if key_at is None:
            return _slerp_dots(pk, o, r, w, j, u, ws)
        return _grid_key_dots(pk, o, r, w, j, u, key_at, steps, ws)

    def mids_dots():
        if not fast_in:
            dots = np.empty(m - 1)
            for i in range(0, m - 1, _COST_CHUNK):
                e = min(i + _COST_CHUNK, m - 1)
                dots[i:e] = np.einsum("ij,ij->j", pb[:, i:e], mids_out(slice(i, e)))
            return dots
        return _slerp_dots(lambda i, e: mids_out(slice(i, e)), p, None, None, k, uk, ws)

    under, smax = _steps(out_quats)
    return ResampleCost([_DotPart(t, keys_dots, keys_pq), _DotPart(mid, mids_dots, mids_pq)],
                        under, smax)


def _every_other_key_cost(t, p, g, plan, out_quats, ws, pdots=None) -> ResampleCost:
    """:func:`quat_resample_cost` of LINEAR keys ``(t, p)`` (unit rows (4, N), any signs, no
    duplicate pair) resampled on the grid ``g = t[::2]`` (a 120 fps track at 60 fps; the last
    grid step may be one key step, ``g[-1] = t[-1]``: the output keys are ``out_quats``, the
    Bezier's values at those keys), with the same figures; ``plan`` the :class:`_GridPlan`
    of ``(t, g)`` (its per-step times are the same for every channel of the times).

    Every time's dot ``|p.q|`` (the filter of :class:`_DotPart`: only the times within
    rounding of the largest angle get their angle, from the played quaternions as the
    general path computes them) follows from three dots per grid step ``i``, of the keys
    ``A = p[2i]``, ``B = p[2i + 1]``, ``C = p[2i + 2]``: ``A.B``, ``B.C``, ``A.C`` (no gather,
    no (4, M) temporary). The output's grid keys are ``A`` and ``C`` (up to sign and
    rounding), so at key ``B`` the output plays ``slerp(A, C, u)`` and
    ``B.slerp(A, C, u) = (B.A) cos(uw) + (B.r) sin(uw)`` with ``c = |A.C| = cos w``,
    ``r = (s C - c A) / sin w``; at the grid key ``A`` the output plays ``A`` (dot 1). At the
    step's midpoint the output plays ``m = (A + s C) / sqrt(2 + 2c)`` (so ``m.A = m.(s C) =
    sqrt(2 + 2c) / 2``) and the input one slerp of ``A -> B`` or ``B -> C``: up to sign (the
    key is ``-|p.q|``) the slerp from ``B`` toward ``Z = A`` or ``s C`` by ``v``, whose dot
    with ``m`` has the same form, from ``m.B`` and ``m.Z``. These dots are within a few ulps
    of the general path's (far inside the filter's margin), and the last key and the last
    step (the Bezier's end value) are computed as there.
    """
    n, m = t.shape[0], g.shape[0]
    mid = plan.mid
    if pdots is not None and pdots.shape != (n - 1,):
        pdots = None
    q2 = (n - 1) // 2           # the steps of two keys (then one of one key if n - 1 is odd)
    lim = np.cos(np.radians(UNDERSAMPLED_DEG / 2)) + 2e-9
    key = np.empty(n)           # the dots at the keys: 1 at the grid keys
    key[0:n - 1:2] = 1.0
    dots = np.empty(m - 1)      # at the midpoints
    cand = []                   # grid steps that may turn by more than the limit
    hu, hv, after = plan.every_other_times(t, g)

    def arc(c, i):
        """``(|c|, 1 + |c|, sin w, w)`` of the arcs with cosines ``c`` (``sin w`` at least
        TINY), into scratch buffers."""
        q = c.shape[0]
        ca = np.abs(c, out=ws("eo_ca" + i, q))
        op = np.add(1.0, ca, out=ws("eo_op" + i, q))
        sn = np.subtract(1.0, ca, out=ws("eo_sn" + i, q))
        sn *= op
        np.maximum(sn, 0.0, out=sn)
        np.sqrt(sn, out=sn)
        w = np.arctan2(sn, ca, out=ws("eo_w" + i, q))
        np.maximum(sn, core.quat.TINY, out=sn)
        return ca, op, sn, w

    def along(d0, d1, sn, w, hu, out):
        """``d0 cos(2 hu w) + (d1 / sin w) sin(2 hu w)`` into ``out`` (``w``, ``d1``
        overwritten): with ``tau = tan(hu w)``, ``k = 2 / (1 + tau^2)``, ``cos = k - 1`` and
        ``sin = tau k`` (as :func:`core.sampling._cos_sin_2x`), so the sum is
        ``k (d0 + tau d1 / sin w) - d0`` (two passes fewer)."""
        tau = np.multiply(w, hu, out=w)
        np.tan(tau, out=tau)
        k = np.multiply(tau, tau, out=ws("eo_k", tau.shape[0]))
        k += 1.0
        np.divide(2.0, k, out=k)
        r = np.divide(d1, sn, out=d1)
        r *= tau
        r += d0
        r *= k
        np.subtract(r, d0, out=out)

    for i in range(0, q2, _COST_CHUNK):
        e = min(i + _COST_CHUNK, q2)
        c = e - i
        A, B, C = (p[:, 2 * i + o:2 * e + o:2] for o in range(3))
        if pdots is None:
            cab = np.einsum("ij,ij->j", A, B, out=ws("eo_ab", c))
            cbc = np.einsum("ij,ij->j", B, C, out=ws("eo_bc", c))
        else:                  # the consecutive keys' dots, known: views, no dot product
            cab, cbc = pdots[2 * i:2 * e:2], pdots[2 * i + 1:2 * e + 1:2]
        cac = np.einsum("ij,ij->j", A, C, out=ws("eo_ac", c))
        ca, op, sn, w = arc(cac, "")
        if not ca.min() > lim:
            cand.append(np.flatnonzero(~(ca > lim)) + i)
        # s: -1 where A.C < 0 (the sign rule of _arcs: +1 at -0.0, made +0.0 by the add)
        sc = np.add(cac, 0.0, out=ws("eo_sc", c))
        np.copysign(1.0, sc, out=sc)
        sc *= cbc                                        # B.(s C)
        # at the key B the output plays slerp(A, s C, u): d0 = B.A, d1 = B.(s C - c A)
        d1 = np.multiply(ca, cab, out=ws("eo_d1", c))
        np.subtract(sc, d1, out=d1)
        along(cab, d1, sn, w, hu[i:e], key[2 * i + 1:2 * e + 1:2])
        # at the midpoint the output plays m = (A + s C) / |A + s C|, |A + s C|^2 = 2 + 2c
        nm = np.multiply(op, 2.0, out=op)
        np.sqrt(nm, out=nm)
        mb = np.add(cab, sc, out=ws("eo_mb", c))         # m.B
        mb /= nm
        nm *= 0.5                                        # m.A = m.(s C)
        # and the input slerp(B, Z, v) (up to sign): Z = A before B, s C from B on;
        # d0 = m.B, d1 = m.(z Z) - |B.Z| m.B, z the sign rule of B.Z
        cz = ws("eo_cz", c)
        np.copyto(cz, cab)
        np.copyto(cz, sc, where=after[i:e])
        cz += 0.0                                        # (-0.0 -> +0.0: z = +1 there)
        caz, _, snz, wz = arc(cz, "z")
        dz = np.copysign(nm, cz, out=nm)
        dz -= np.multiply(caz, mb, out=caz)
        along(mb, dz, snz, wz, hv[i:e], dots[i:e])

    def ocols(idx):          # unit output keys (4, len(idx)), as the general path's rows
        return _unit_rows(out_quats[idx])

    def mid_kuk(sel):        # input segment k and parameter uk at midpoints sel
        ks = 2 * sel + (t[2 * sel + 1] <= mid[sel])
        us = mid[sel] - t[ks]
        us /= t[ks + 1] - t[ks]
        np.clip(us, 0.0, 1.0, out=us)
        return ks, us

    def key_ju(sel):         # grid step j and parameter u of keys sel (the general path's)
        js = sel >> 1
        np.minimum(js, m - 2, out=js)
        us = t[sel] - g[js]
        us /= g[js + 1] - g[js]
        np.clip(us, 0.0, 1.0, out=us)
        return js, us

    # the last key and the last midpoint (of the last step, of one or two key steps): the
    # last grid key is the Bezier's end value
    e = np.array([m - 2])
    last = ocols(np.array([m - 2, m - 1]))
    key[-1] = _slerp_dots(p[:, -1:], last, None, None, np.zeros(1, np.intp), np.ones(1), ws)[0]
    qm = last[:, :1] + last[:, 1:] * (-1.0 if float(last[:, 0] @ last[:, 1]) < 0.0 else 1.0)
    qm /= np.sqrt(float(qm[:, 0] @ qm[:, 0]))
    ke, ue = mid_kuk(e)
    k0 = int(ke[0])         # (a view of the two keys: np.take copies a strided array whole)
    dots[-1] = _slerp_dots(qm, p[:, k0:k0 + 2], None, None, np.zeros(1, np.intp), ue, ws)[0]

    def keys_pq(sel):
        js, us = key_ju(sel)
        qa = ocols(js)
        inside = np.flatnonzero(us > 0.0)    # u = 0: the grid key itself (what slerp gives)
        if inside.size:
            ji = js[inside]
            qa[:, inside] = core.slerp_rows(ocols(ji), ocols(ji + 1), us[inside], ws=ws)
        return p[:, sel], qa

    def mids_pq(sel):
        a, b = ocols(sel), ocols(sel + 1)
        sg = np.where(np.einsum("ij,ij->j", a, b) < 0.0, -1.0, 1.0)
        qm = b * sg
        qm += a
        qm /= np.sqrt(np.einsum("ij,ij->j", qm, qm))
        ks, us = mid_kuk(sel)
        return core.slerp_rows(p[:, ks], p[:, ks + 1], us, ws=ws), qm

    # grid steps turning by more than UNDERSAMPLED_DEG: the candidates by |A.C| (a wider
    # margin than _steps' own) and the last step, their angles by _steps on the output
    cand = np.concatenate(cand) if cand else np.empty(0, np.intp)
    if not (cand.size and cand[-1] == m - 2):
        cand = np.append(cand, m - 2)
    under, smax = _steps_at(out_quats, cand)
    return ResampleCost([_DotPart(t, lambda: key, keys_pq),
                         _DotPart(mid, lambda: dots, mids_pq)], under, smax)
