"""Error-bounded key reduction of rotation tracks, measured on the sphere.

:func:`reduce_keys` keeps the fewest keys (a subset of the input keys, with their original
values: an *interpolating* reduction) such that the playback of the kept keys stays within
``tol`` radians of the playback of all keys, the error being the rotation angle between the
two rotations. Playback models (what players do):

* quaternion LINEAR: slerp, shortest path (``q ~ -q``),
* Euler LINEAR: linear interpolation of each angle, then composition in the channel's order
  (USD rotate ops),
* STEP: hold the previous key,
* quaternion CUBICSPLINE: glTF Hermite per component, then normalize; the kept keys keep
  their own (per second) tangents, so a kept segment ``i -> j`` is the Hermite curve of
  ``v_i, b_i, v_j, a_j`` over ``t_j - t_i``,
* ``cubic=True`` (quaternion input, LINEAR or CUBICSPLINE): the output is written as glTF
  CUBICSPLINE with the tangents of the C1 spherical Bezier of the *kept* keys
  (:func:`cubic_tangents`), so the keys are chosen for that playback.

Where the error is measured
---------------------------
At every input key time and at ``probes`` (default 4) evenly spaced points inside each input
interval. After choosing, the whole kept track is measured again on all those points and any
violation is repaired by inserting the input key next to the worst point of the violating
segment (repeated until none is left), so the returned ``max_error`` is the measured maximum,
never an estimate.

Algorithm (why this one)
------------------------
Greedy farthest reach: from the last kept key ``i``, the farthest ``j`` whose segment
``i -> j`` meets the bound at all probes in ``[t_i, t_j]``. Ends up to 8 intervals away are
tabulated for every key at once (:func:`_reach_table`: one vectorized evaluation per length,
exact farthest end, no monotonicity assumed; for slerp an algebraic shortcut makes it a few
passes over tabulated dot products). Farther ends are searched by galloping (steps 1, 2,
4, ...) then bisection, plus a look at the few ends past the first failure (where the motion
turns, ``i -> j`` can fail while ``i -> j + 2`` passes); each candidate is checked exactly
with one vectorized evaluation over all probes of the segment. For the local models
(LINEAR, STEP, Hermite with kept tangents) a segment's playback depends only on its two
end keys, so the check is exact, and greedy farthest reach is
optimal when feasibility is monotone (``i -> j`` feasible implies ``k -> j`` feasible for
``i < k < j``), which holds for most real motion. Where it does not, the true minimum
(dynamic program over all key pairs, in tests/test_core_reduce.py) measures the gap: 0 keys on
the tracks tested. A dynamic program here would be exact but costs O(N^2 L) probe
evaluations against O(N log L) for the greedy; ``lookahead > 1`` chooses among the largest
ends of a key the one reaching farthest (breadth-first search over reach layers: exact when
each key's feasible ends form an interval), at ``lookahead`` times the cost; on the shared
assets it kept no fewer keys, so it is off by default. The Python loop runs over kept
segments and search steps only. The cubic output is not local (a key's tangent depends on
its kept neighbours): its check assumes the next kept key lies one segment length further,
and the global repair pass makes the bound exact.

Quaternion LINEAR tracks (the common case, and the large mocap files) take the fast path of
:mod:`.reduce_slerp`: the same greedy and the same exact final measurement, but each segment
is screened on its interior keys from tabulated key dot products (no probe table, no sine per
probe), the probes inside intervals are bounded from the keys' errors, and only segments near
the bound are evaluated at every probe; on the tracks tested it keeps the same keys (at large
bounds, where feasibility has long gaps, its windows can reach farther than the galloping).

A segment longer than one input interval whose end keys have a negative dot product (more
than 180 degrees of rotation apart) is never taken, so the kept keys of a sign-fixed track
are sign-fixed too and Hermite tangents keep consistent signs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .euler import quat_from_euler, validate_order
from .quat import TINY as _TINY, as_quats, fix_sign_flips, normalize, quat_log, quat_multiply
from .reduce_slerp import angle_unit as _angle_unit, dot as _dot, reach as _reach, \
    slerp_short as _slerp_short
from .sampling import check_times, bezier_control_points, sample_cubicspline, sample_slerp, \
    sample_step

__all__ = ["Reduction", "reduce_keys", "repair_keys", "cubic_tangents", "playback",
           "playback_error", "probe_times"]

STEP, LINEAR, CUBICSPLINE = "STEP", "LINEAR", "CUBICSPLINE"
#: relative slack on ``tol`` for rounding (1e-12 rad at 1 rad is far below any storage)
_SLACK = 1e-12
#: fractions of the bound the cubic greedy is run with (then repaired to the full bound)
_CUBIC_MARGINS = (1.0, 0.8, 0.6)


@dataclass(frozen=True)
class Reduction:
    """Result of :func:`reduce_keys`.

    ``indices``: kept key indices (sorted, int); ``max_error``: measured maximum playback
    error in radians over all probes; ``ok``: ``max_error <= tol`` (False only for
    ``cubic=True`` when even all keys do not meet the bound: the caller should not write
    the cubic form then); ``tangents``: for ``cubic=True`` the (in, out) Hermite tangents of
    the kept keys (per second, (K, 4) each), else None.
    """
    indices: np.ndarray
    max_error: float
    ok: bool = True
    tangents: tuple[np.ndarray, np.ndarray] | None = None
    #: for ``cubic=True``: the kept keys as unit quaternions with the signs the tangents
    #: belong to (write these with the tangents), else None
    quats: np.ndarray | None = None

    @property
    def num_keys(self) -> int:
        return int(self.indices.shape[0])


# ----------------------------------------------------------------------------- small kernels

def _hermite(v0, m0, v1, m1, td, s):
    """glTF Hermite (per component, tangents per second, ``td`` the segment duration) at
    ``s`` in [0, 1], normalized."""
    s = s[..., None]
    s2 = s * s
    s3 = s2 * s
    h01 = 3.0 * s2 - 2.0 * s3
    td = np.asarray(td)[..., None]
    p = (1.0 - h01) * v0 + (s3 - 2.0 * s2 + s) * td * m0 + h01 * v1 + (s3 - s2) * td * m1
    n = np.sqrt(_dot(p, p))
    return p / np.maximum(n, _TINY)[..., None]


def cubic_tangents(times, quats):
    """glTF CUBICSPLINE (in, out) tangents, per second, (N, 4) each, of the C1 spherical
    Bezier through unit, sign-fixed ``quats`` (the construction of ``sample_bezier``).

    From the Shoemake control points ``a_n`` (outgoing) and ``b_n`` (incoming) of
    :func:`~.sampling.bezier_control_points`: the Bezier leaves ``q_n`` with S3 velocity
    ``q_n 3 log(q_n^-1 a_n) / dt_n`` and arrives with ``q_n 3 log(b_n^-1 q_n) / dt_{n-1}``;
    both equal ``q_n V_n`` (the control points are scaled by the adjacent durations), so the
    in- and out-tangent of every key are the same vector: the Hermite curve is C1 in R^4, and
    after normalization (the key is unit, the tangent orthogonal to it) C1 on the sphere.
    The tangent carries the key's sign. First key: in = out; last key: out = in.
    """
    t = check_times(times)
    q = as_quats(quats)
    n = t.shape[0]
    if n < 2:
        z = np.zeros_like(q)
        return z, z.copy()
    a, b = bezier_control_points(t, q)
    dt = np.diff(t)
    qc = q.copy()
    qc[:, :3] *= -1.0                                        # q^-1 of unit q
    out_t = np.zeros_like(q)
    in_t = np.zeros_like(q)
    vo = quat_log(quat_multiply(qc[:-1], a[:-1])) * (3.0 / dt)[:, None]
    vi = -quat_log(quat_multiply(qc[1:], b[1:])) * (3.0 / dt)[:, None]
    pad = np.zeros((n - 1, 4))
    pad[:, :3] = vo
    out_t[:-1] = quat_multiply(q[:-1], pad)
    pad[:, :3] = vi
    in_t[1:] = quat_multiply(q[1:], pad)
    in_t[0] = out_t[0]
    out_t[-1] = in_t[-1]
    return in_t, out_t


# ----------------------------------------------------------------------------- playback

def probe_times(times, probes: int = 4) -> np.ndarray:
    """Every key time plus ``probes`` evenly spaced points inside each interval, sorted:
    shape ((N - 1) (probes + 1) + 1,); probe ``k (probes + 1)`` is key ``k`` exactly."""
    t = check_times(times)
    u = np.arange(probes + 1) / (probes + 1)
    if t.shape[0] == 1:
        return t.copy()
    inner = (t[:-1, None] + np.diff(t)[:, None] * u).ravel()
    return np.concatenate([inner, t[-1:]])


def playback(times, values, new_times, *, interpolation=LINEAR, representation="quat",
             order=None, in_tangents=None, out_tangents=None) -> np.ndarray:
    """Unit quaternions (M, 4) a player shows at ``new_times`` for one track (clamped ends)."""
    t = check_times(times)
    v = np.asarray(values, dtype=np.float64)
    nt = np.asarray(new_times, dtype=np.float64)
    if representation == "quat":
        if interpolation == STEP:
            return normalize(sample_step(t, v, nt))
        if interpolation == CUBICSPLINE:
            return sample_cubicspline(t, in_tangents, v, out_tangents, nt)
        return sample_slerp(t, v, nt)
    order = validate_order(order)
    if interpolation == STEP:
        e = sample_step(t, v, nt)
    elif interpolation == LINEAR:
        e = np.stack([np.interp(nt, t, v[:, k]) for k in range(v.shape[1])], axis=-1)
    else:
        raise ValueError(f"Euler tracks play STEP or LINEAR, got {interpolation!r}")
    return quat_from_euler(e, order)


def playback_error(ref: dict, out: dict, probes: int = 4) -> float:
    """Largest rotation angle (radians) between two tracks' playbacks, measured at the
    reference's :func:`probe_times` and at the output's key times.

    ``ref``, ``out``: keyword dicts for :func:`playback` (``times``, ``values``,
    ``interpolation``, ...). Independent of the reducer's own kernels: it uses the samplers
    of :mod:`.sampling`, so it also measures other tools' outputs (other key times, values).
    """
    t = np.union1d(probe_times(ref["times"], probes), np.asarray(out["times"], np.float64))
    t = t[(t >= ref["times"][0]) & (t <= ref["times"][-1])]
    a = playback(new_times=t, **ref)
    b = playback(new_times=t, **out)
    return float(_angle_unit(a, b).max()) if t.size else 0.0


# ----------------------------------------------------------------------------- reducer

class _Track:
    """Probe times, reference playback and the output kernel of one track."""

    def __init__(self, times, values, interpolation, representation, order, in_t, out_t,
                 cubic, probes):
        self.t = t = check_times(times)
        self.n = n = t.shape[0]
        self.p1 = probes + 1
        self.interp = interpolation
        self.cubic = cubic
        self.euler = representation != "quat"
        self.T = probe_times(t, probes)
        v = np.asarray(values, dtype=np.float64)
        if self.euler:
            self.order = validate_order(order)
            if v.ndim != 2 or v.shape != (n, len(self.order)):
                raise ValueError(f"Expected Euler values of shape ({n}, {len(self.order)}), "
                                 f"got {v.shape}")
            if interpolation not in (STEP, LINEAR):
                raise ValueError(f"Euler tracks play STEP or LINEAR, got {interpolation!r}")
            if cubic:
                raise ValueError("cubic output needs quaternion input")
            self.E = v
            self.Q = quat_from_euler(v, self.order)
        else:
            v = as_quats(v, "values")
            if v.shape[0] != n:
                raise ValueError(f"Expected {n} values, got {v.shape[0]}")
            if cubic and interpolation == STEP:
                raise ValueError("cubic output of a STEP track is not a hold; refused")
            if interpolation == CUBICSPLINE:
                self.V = v                       # raw: the Hermite formula uses them as given
                self.A = np.asarray(in_t, dtype=np.float64)
                self.B = np.asarray(out_t, dtype=np.float64)
                if self.A.shape != v.shape or self.B.shape != v.shape:
                    raise ValueError("CUBICSPLINE needs in/out tangents of the values' shape")
            self.Q = fix_sign_flips(normalize(v)) if interpolation != CUBICSPLINE \
                else normalize(v)
        self.R = playback(t, v, self.T, interpolation=interpolation,
                          representation=representation, order=order,
                          in_tangents=in_t, out_tangents=out_t)

    # output playback at probes ``sl`` of segments (i, j) (scalars or per-probe arrays)
    def output(self, i, j, sl, tang=None):
        T = self.T[sl]
        t = self.t
        if self.interp == STEP:
            k = np.where(T >= t[j], j, i)
            if self.euler:
                return quat_from_euler(self.E[k], self.order)
            return self.Q[k]
        u = (T - t[i]) / (t[j] - t[i])
        if self.cubic:
            m0, m1 = tang
            return _hermite(self.Q[i], m0, self.Q[j], m1, t[j] - t[i], u)
        if self.euler:
            e = self.E[i] + (self.E[j] - self.E[i]) * np.asarray(u)[..., None]
            return quat_from_euler(e, self.order)
        if self.interp == CUBICSPLINE:
            return _hermite(self.V[i], self.B[i], self.V[j], self.A[j], t[j] - t[i], u)
        return _slerp_short(self.Q[i], self.Q[j], u)

    def seg_error(self, i, j, tang=None) -> float:
        sl = slice(i * self.p1, j * self.p1 + 1)
        return float(_angle_unit(self.R[sl], self.output(i, j, sl, tang)).max())

    def local_tangents(self, p, i, j, nxt):
        """Cubic tangents at keys i (out) and j (in) from the kept window p, i, j, nxt
        (None: no key there): the formula of :func:`cubic_tangents` for two keys."""
        return self._key_tangent(p, i, j), self._key_tangent(i, j, nxt)

    def _key_tangent(self, a, k, b):
        """S3 velocity ``q_k V_k`` of key k between kept neighbours a and b (None at an end),
        as ``sample_bezier``'s ``_tangents`` computes it (chord ``q_b - q_a`` made orthogonal
        to ``q_k``; linear ends), with the sign of ``Q[k]``."""
        Q, t = self.Q, self.t
        qk = Q[k]
        qa = np.zeros(4) if a is None else Q[a] * (1.0 if Q[a] @ qk >= 0 else -1.0)
        qb = np.zeros(4) if b is None else Q[b] * (1.0 if Q[b] @ qk >= 0 else -1.0)
        d = qb - qa
        u = d - (qk @ d) * qk
        nv = float(np.sqrt(u @ u))
        rate = 2.0 * np.arctan2(nv, qa @ qk + qk @ qb)
        if a is None or b is None:
            rate *= 0.5
        span = t[k if b is None else b] - t[k if a is None else a]
        return u * (rate / span / max(nv, _TINY))

    def errors(self, kept, tang=None) -> np.ndarray:
        """Error at every probe of the playback of the kept keys (sorted indices)."""
        kept = np.asarray(kept)
        if kept.shape[0] == 1:
            out = self.output(kept[0], kept[0], slice(None)) if self.interp == STEP else \
                np.broadcast_to(self.Q[kept[0]], self.R.shape)
            return _angle_unit(self.R, out)
        seg = np.searchsorted(kept, np.arange(self.T.shape[0]) // self.p1, side="right") - 1
        seg = np.clip(seg, 0, kept.shape[0] - 2)
        i, j = kept[seg], kept[seg + 1]
        if self.cubic:
            tin, tout = tang
            return _angle_unit(self.R, self.output(i, j, slice(None), (tout[seg], tin[seg + 1])))
        return _angle_unit(self.R, self.output(i, j, slice(None)))


def reduce_keys(times, values, tol, *, interpolation=LINEAR, representation="quat",
                order=None, in_tangents=None, out_tangents=None, cubic=False,
                probes=4, lookahead=1, negate=None) -> Reduction:
    """Fewest keys whose playback stays within ``tol`` radians of the input's (see module).

    ``values``: quaternions (N, 4) xyzw (any sign; the playback is sign-fixed like players)
    or Euler angles (N, k) in radians with ``representation="euler"`` and ``order``.
    ``interpolation``: the input's (and, unless ``cubic``, the output's) interpolation.
    Returns a :class:`Reduction` with the kept indices (always the first key; the last key
    too unless the track is within ``tol`` of its first key everywhere: then one key).

    ``negate``: key indices (quaternions) whose values are negated first, a sign fix the
    caller has not applied to ``values`` (the clean's, kept as a
    :class:`~pipeline.model.KeyPatch`): the result is that of the negated values, bit for
    bit, without a negated copy of the track on the slerp path.
    """
    tol = float(tol)
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"Expected `tol` to be a finite angle >= 0 (radians), got {tol!r}")
    if int(probes) < 4:
        raise ValueError(f"Expected `probes` >= 4, got {probes!r}")
    lim = tol * (1.0 + _SLACK) + 1e-15
    if negate is not None:
        negate = _negated_keys(negate, np.shape(values)[0], representation)
    if (representation == "quat" and interpolation == LINEAR and not cubic
            and int(lookahead) <= 1 and lim >= _FAST_MIN):
        return _reduce_slerp_fast(times, values, lim, int(probes), negate)
    if negate is not None and negate.size:
        if interpolation == CUBICSPLINE:
            raise ValueError("Expected no `negate` for CUBICSPLINE keys (their tangents "
                             "change sign with them)")
        values = np.array(values, dtype=np.float64)
        values[negate] *= -1.0
    tr = _Track(times, values, interpolation, representation, order, in_tangents,
                out_tangents, bool(cubic), int(probes))
    n = tr.n
    # constant (within tol): one key
    e1 = tr.errors(np.array([0]))
    if n == 1 or float(e1.max()) <= lim:
        tang = None
        if cubic:
            z = np.zeros((1, 4))
            tang = (z, z.copy())
        return Reduction(np.array([0]), float(e1.max()) if n > 1 else 0.0, True, tang,
                         tr.Q[:1].copy() if cubic else None)

    if cubic:
        # the check guesses the next kept key; a margin on the bound leaves room for the
        # tangents the repair changes: the fewest keys over a few margins wins
        best = None
        for f in _CUBIC_MARGINS:
            k, err, tang = _repair(tr, np.asarray(_greedy_cubic(tr, lim * f)), lim)
            key = (err.max() > lim, k.shape[0], err.max())
            if best is None or key < best[0]:
                best = (key, k, err, tang)
        _, kept, err, tang = best
        return Reduction(kept, float(err.max()), bool(err.max() <= lim), tang,
                         tr.Q[kept].copy())
    else:
        cache = {}

        def ok(i, j):
            r = cache.get((i, j))
            if r is None:
                r = cache[(i, j)] = bool((j == i + 1 or _dot(tr.Q[i], tr.Q[j]) >= 0)
                                         and tr.seg_error(i, j) <= lim)
            return r

        if int(lookahead) > 1:
            kept = _select(ok, n, int(lookahead))
        else:
            kept = _walk(tr, ok, lim)
    kept, err, tang = _repair(tr, np.asarray(kept), lim)
    quats = tr.Q[kept].copy() if cubic else None
    return Reduction(kept, float(err.max()), bool(err.max() <= lim), tang, quats)


#: smallest bound the fast slerp path takes (its screening compares squared angles)
_FAST_MIN = 1e-6


def _negated_keys(negate, n, representation):
    """``reduce_keys``'s ``negate`` as sorted distinct indices (intp) in ``[0, n)``."""
    neg = np.asarray(negate, dtype=np.intp).reshape(-1)
    if representation != "quat":
        raise ValueError("Expected `negate` for quaternion values only")
    if neg.size and (int(neg.min()) < 0 or int(neg.max()) >= n):
        raise ValueError(f"Expected `negate` indices in [0, {n}), got {neg.min()}..{neg.max()}")
    if neg.size > 1 and not (neg[1:] > neg[:-1]).all():
        neg = np.unique(neg)
    return neg


def _reduce_slerp_fast(times, values, lim, probes, negate=None) -> Reduction:
    """quaternion LINEAR, local output: :mod:`.reduce_slerp` (same greedy, same exact final
    measurement, segment checks on the keys); ``negate``: see :func:`reduce_keys`."""
    from .reduce_slerp import reduce_slerp, release, unit_rows
    t = check_times(times)
    q = np.asarray(values)
    if q.dtype != np.float32:             # (float32: converted exactly by unit_rows)
        q = as_quats(np.asarray(q, dtype=np.float64), "values")
    elif q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"Expected `values` to have shape (N, 4), got {q.shape}")
    if q.shape[0] != t.shape[0]:
        raise ValueError(f"Expected {t.shape[0]} values, got {q.shape[0]}")
    n = t.shape[0]
    if n == 1:
        normalize(np.asarray(q, dtype=np.float64))    # (its errors for a bad key)
        return Reduction(np.array([0]), 0.0)
    # fix_sign_flips(normalize(q)) on component rows
    Q, C, c1, buf, fmax = unit_rows(q, negate if negate is not None and negate.size else None,
                                    lim)
    # constant within the bound? the keys' dots with the first key say no for most tracks;
    # before them, a necessary condition: keys within angle h of the first one (the dots'
    # test) are within 2 h of each other, which most tracks fail at their fastest interval
    cmin = np.cos(min(0.5 * lim, 1.5)) - 1e-12
    h = float(np.arccos(min(1.0, max(-1.0, cmin))))
    c1min = float(c1.min())
    if c1min < 0.0:                                   # (after the sign fix: rare)
        c1min = float(np.abs(c1).min())
    if (c1min >= np.cos(min(2.0 * h, np.pi)) - 1e-12
            and float(np.abs(Q @ Q[0]).min()) >= cmin):
        # maybe: measure every probe exactly
        T = probe_times(t, probes)
        e1 = _angle_unit(Q[0], sample_slerp(t, Q, T))
        if float(e1.max()) <= lim:
            release(buf)
            return Reduction(np.array([0]), float(e1.max()))
    kept, err = reduce_slerp(t, Q, lim, probes, cols=C, c1=c1, buf=buf, factors=fmax)
    return Reduction(kept, float(err), bool(err <= lim))


def repair_keys(times, values, kept, tol, *, interpolation=LINEAR, representation="quat",
                order=None, in_tangents=None, out_tangents=None, probes=4) -> Reduction:
    """The given ``kept`` keys (sorted indices; the first and last key are added), measured
    at every probe and repaired (keys inserted) until the playback meets ``tol``: for channels
    that must share key times (the union of what each needs is not always enough, since
    feasibility is not monotone). Local playback models only (no cubic output)."""
    tol = float(tol)
    lim = tol * (1.0 + _SLACK) + 1e-15
    if representation == "quat" and interpolation == LINEAR and lim >= _FAST_MIN:
        from .reduce_slerp import SlerpTrack, repair
        t = check_times(times)
        q = as_quats(np.asarray(values, dtype=np.float64), "values")
        if q.shape[0] != t.shape[0]:
            raise ValueError(f"Expected {t.shape[0]} values, got {q.shape[0]}")
        if t.shape[0] == 1:
            return Reduction(np.array([0]), 0.0)
        k = np.union1d(np.asarray(kept, dtype=np.intp), [0, t.shape[0] - 1])
        k, err = repair(SlerpTrack(t, fix_sign_flips(normalize(q)), lim, int(probes)), k)
        return Reduction(k, float(err), bool(err <= lim))
    tr = _Track(times, values, interpolation, representation, order, in_tangents,
                out_tangents, False, int(probes))
    k = np.union1d(np.asarray(kept, dtype=np.intp), [0, tr.n - 1])
    if tr.n == 1:
        return Reduction(np.array([0]), 0.0)
    k, err, _ = _repair(tr, k, lim)
    return Reduction(k, float(err.max()), bool(err.max() <= lim))


#: segment lengths (in input intervals) checked for every start key at once
_TABLE = 8
#: start keys per chunk of the table (bounds the temporaries: starts x probes x 4 floats)
_TABLE_CHUNK = 1 << 13


def _reach_table(tr, lim, d_max):
    """For every key ``i``: the largest ``d <= d_max`` whose segment ``i -> i + d`` meets the
    bound (1 at least), vectorized over the keys: one evaluation per length and chunk of
    starts, whatever the number of keys. Exact farthest reach within ``d_max`` (no
    monotonicity assumed)."""
    n, p1 = tr.n, tr.p1
    best = np.ones(n, dtype=np.intp)
    best[-1] = 0
    for d in range(2, min(d_max, n - 1) + 1):
        m = d * p1 + 1
        off = np.arange(m)
        for s in range(0, n - d, _TABLE_CHUNK):
            i = np.arange(s, min(s + _TABLE_CHUNK, n - d))
            j = i + d
            P = (i * p1)[:, None] + off
            I = np.repeat(i, m)
            J = I + d
            err = _angle_unit(tr.R[P.ravel()], tr.output(I, J, P.ravel())).reshape(-1, m)
            good = err.max(axis=1) <= lim
            good &= _dot(tr.Q[i], tr.Q[j]) >= 0
            best[i[good]] = d
    return best


def _reach_table_slerp(tr, lim, d_max):
    """:func:`_reach_table` for quaternion LINEAR, about 20x faster: the error only needs
    ``c = R . out`` (``err <= lim`` iff ``|c| >= cos(lim / 2)``), and with
    ``out = p cos(uw) + r sin(uw)``, ``r = (q - (p.q) p) / s``, that is
    ``cos(uw) R.p + sin(uw) (R.q - (p.q) R.p) / s``: the dots of every probe with the key
    before it (``R.p``) and after it (``R.q``) are tabulated once per start key, so each
    length costs a few ufunc passes over (starts, probes) arrays. The comparison is accurate
    to ~1e-6 relative at bounds >= 1e-5 rad (smaller ones use :func:`_reach_table`); the
    final measurement (:func:`_repair`) is the exact one either way."""
    n, p1, t, Q, R, T = tr.n, tr.p1, tr.t, tr.Q, tr.R, tr.T
    L = min(d_max, n - 1) * p1 + 1
    M = T.shape[0]
    best = np.ones(n, dtype=np.intp)
    best[-1] = 0
    cos_lim = np.cos(0.5 * min(lim, np.pi))
    off = np.arange(L)
    for s0 in range(0, n - 1, _TABLE_CHUNK):
        i = np.arange(s0, min(s0 + _TABLE_CHUNK, n - 1))
        # probes after start i (A: dot with Q[i], U: time since t_i), before key k (C)
        g = np.minimum(i[:, None] * p1 + off, M - 1)
        A = np.einsum("imk,ik->im", R[g], Q[i])
        U = T[g] - t[i][:, None]
        k_hi = min(s0 + _TABLE_CHUNK + d_max, n)
        k = np.arange(s0, k_hi)
        gk = np.maximum(k[:, None] * p1 - off, 0)
        C = np.einsum("imk,ik->im", R[gk], Q[k])           # C[k - s0, m'] = R[k p1 - m'].Q[k]
        for d in range(2, min(d_max, n - 1) + 1):
            ok_i = i[i + d <= n - 1]
            if ok_i.size == 0:
                break
            r0 = ok_i - s0
            m = d * p1 + 1
            p, q = Q[ok_i], Q[ok_i + d]
            c = _dot(p, q)
            sg = np.where(c < 0, -1.0, 1.0)
            c = c * sg
            sq = np.sqrt(np.maximum(1.0 - c * c, 0.0))
            w = np.arctan2(sq, c)[:, None]
            rp = A[r0, :m]
            rq = C[r0 + d][:, d * p1 - np.arange(m)] * sg[:, None]
            u = U[r0, :m] / (t[ok_i + d] - t[ok_i])[:, None]
            uw = u * w
            rr = (rq - c[:, None] * rp) / np.maximum(sq, _TINY)[:, None]
            co = np.cos(uw) * rp + np.sin(uw) * rr
            good = np.abs(co).min(axis=1) >= cos_lim
            good &= sg > 0
            best[ok_i[good]] = d
    return best


def _walk(tr, ok, lim):
    """Greedy farthest reach: ends within ``_TABLE`` intervals from :func:`_reach_table`
    (exact), longer ones by :func:`_reach` (galloping + bisection from ``i + _TABLE``)."""
    n = tr.n
    d_max = _TABLE
    # the fast slerp table compares cosines: accurate for bounds from 1e-5 rad (2e-3 deg) up
    local_slerp = not (tr.euler or tr.cubic or tr.interp in (STEP, CUBICSPLINE)) and lim >= 1e-5
    r = (_reach_table_slerp if local_slerp else _reach_table)(tr, lim, d_max)
    kept = [0]
    i = 0
    while i < n - 1:
        if r[i] == d_max and i + d_max < n - 1:
            j = _reach(ok, i, n, i + d_max)
        else:
            j = i + int(r[i])
        kept.append(j)
        i = j
    return kept


def _select(ok, n, lookahead):
    """Kept keys (list) for a local segment test ``ok(i, j)``: layered farthest reach.

    From the current key ``a`` with reach ``r(a)`` (farthest verified end), the next key is,
    among the up to ``lookahead`` largest verified ends of ``a`` that are new in this layer,
    the one reaching farthest itself. With every new end as a candidate this is breadth-first
    search over the layers of keys reachable with k segments, i.e. the true minimum when each
    key's feasible ends form an interval; ``lookahead=1`` is plain greedy farthest reach.
    """
    kept = [0]
    a, ra, prev = 0, _reach(ok, 0, n, 2), 0
    while ra < n - 1:
        cands = [ra]
        c = ra - 1
        while len(cands) < lookahead and c > max(a, prev):
            if ok(a, c):
                cands.append(c)
            c -= 1
        best, rbest = cands[0], -1
        for c in cands:
            rc = _reach(ok, c, n, ra)
            if rc > rbest:
                best, rbest = c, rc
        kept.append(best)
        prev, a, ra = ra, best, rbest
    kept.append(n - 1)
    return kept


def _greedy_cubic(tr, lim):
    """Greedy farthest reach for the cubic output: the tangent at a segment's end depends on
    the next kept key, assumed one segment length further (the repair pass makes it exact)."""
    n = tr.n
    kept = [0]
    i, guess = 0, 2
    while i < n - 1:
        prev = kept[-2] if len(kept) > 1 else None

        def ok(i_, j):
            if j > i_ + 1 and _dot(tr.Q[i_], tr.Q[j]) < 0:
                return False
            if j == n - 1:
                return tr.seg_error(i_, j, tr.local_tangents(prev, i_, j, None)) <= lim
            for nxt in sorted({min(n - 1, j + max(1, (j - i_) // 2)), min(n - 1, 2 * j - i_)}):
                if tr.seg_error(i_, j, tr.local_tangents(prev, i_, j, nxt)) > lim:
                    return False
            return True

        j = _reach(ok, i, n, i + guess)
        guess = j - i
        kept.append(j)
        i = j
    return kept


def _kept_tangents(tr, kept):
    """(in, out) tangents of the cubic output of the kept keys, for the signs of
    ``tr.Q[kept]`` (sign-fixed already: segments never join keys more than 180 deg apart)."""
    q = fix_sign_flips(tr.Q[kept])
    tin, tout = cubic_tangents(tr.t[kept], q)
    sgn = np.where(_dot(q, tr.Q[kept]) < 0, -1.0, 1.0)[:, None]
    return tin * sgn, tout * sgn


def _repair(tr, kept, lim):
    """Re-measure the kept track at every probe; while a probe exceeds ``lim``, insert in each
    violating segment the input key nearest to its worst probe. Returns (kept, errors, tang)."""
    while True:
        tang = _kept_tangents(tr, kept) if tr.cubic else None
        err = tr.errors(kept, tang)
        bad = err > lim
        if not bad.any():
            return kept, err, tang
        interval = np.arange(err.shape[0]) // tr.p1
        seg = np.clip(np.searchsorted(kept, interval, side="right") - 1, 0, kept.shape[0] - 2)
        add = []
        for s in np.unique(seg[bad]):
            a, b = kept[s], kept[s + 1]
            if b - a < 2:
                continue                       # nothing left to insert in this segment
            if tr.cubic:
                k = (a + b) // 2               # even spacing keeps the tangents good
            else:
                m = np.flatnonzero(seg == s)
                w = m[np.argmax(err[m])]       # worst probe
                k = int(round(w / tr.p1))      # nearest key (probe units)
            add.append(min(max(k, a + 1), b - 1))
        if not add:
            return kept, err, tang             # all keys of the violating segments kept
        kept = np.union1d(kept, np.array(add, dtype=kept.dtype))
