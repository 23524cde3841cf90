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
``i -> j`` meets the bound at all probes in ``[t_i, t_j]`` is searched by galloping from the
previous segment's length (doubling) then bisection, each candidate checked exactly with one
vectorized evaluation over all probes of the segment. For the local models (LINEAR, STEP,
Hermite with kept tangents) a segment's playback depends only on its two end keys, so the
check is exact; greedy farthest reach is then optimal whenever feasibility is monotone
(``i -> j`` feasible implies ``k -> j`` and ``i -> k`` feasible for ``i < k < j``), which holds
for most real motion; where it does not, the test suite's dynamic program (the true minimum)
shows the gap (a few percent at most on the tracks tested). Cost: O(N log L) probe
evaluations for segments of L keys, with a Python loop only over kept segments and search
steps. A dynamic program over all key pairs would be exact but O(N^2 L). The cubic output is
not local (a key's tangent depends on its kept neighbours): the check assumes the next kept
key lies one segment length further, and the global repair pass makes the bound exact.

A segment longer than one input interval whose end keys have a negative dot product (more
than 180 degrees of rotation apart) is never taken, so the kept keys of a sign-fixed track
are sign-fixed too and Hermite tangents keep consistent signs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .euler import quat_from_euler, validate_order
from .quat import _TINY, as_quats, fix_sign_flips, normalize, quat_log, quat_multiply
from .sampling import _check_times, bezier_control_points, sample_cubicspline, sample_slerp, \
    sample_step

__all__ = ["Reduction", "reduce_keys", "cubic_tangents", "playback", "playback_error",
           "probe_times"]

STEP, LINEAR, CUBICSPLINE = "STEP", "LINEAR", "CUBICSPLINE"
#: relative slack on ``tol`` for rounding (1e-12 rad at 1 rad is far below any storage)
_SLACK = 1e-12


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

    @property
    def num_keys(self) -> int:
        return int(self.indices.shape[0])


# ----------------------------------------------------------------------------- small kernels

def _dot(a, b):
    return np.einsum("...k,...k->...", a, b)


def _angle_unit(r, q):
    """Rotation angle between unit quaternions ``r`` and ``q`` (broadcast), in [0, pi]:
    ``2 atan2(|q - (r.q) r|, |r.q|)`` (Gram-Schmidt form: accurate at 0 and near pi)."""
    c = _dot(r, q)
    d = q - c[..., None] * r
    return 2.0 * np.arctan2(np.sqrt(_dot(d, d)), np.abs(c))


def _slerp_short(p, q, u):
    """Shortest-path slerp of unit ``p``, ``q`` (broadcast, (..., 4)) at ``u`` (...,)."""
    c = _dot(p, q)
    sg = np.where(c < 0, -1.0, 1.0)
    q = q * sg[..., None]
    c = c * sg
    r = q - c[..., None] * p
    s = np.sqrt(_dot(r, r))
    w = np.arctan2(s, c) * u
    return p * np.cos(w)[..., None] + r * (np.sin(w) / np.maximum(s, _TINY))[..., None]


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
    t = _check_times(times)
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
    t = _check_times(times)
    u = np.arange(probes + 1) / (probes + 1)
    if t.shape[0] == 1:
        return t.copy()
    inner = (t[:-1, None] + np.diff(t)[:, None] * u).ravel()
    return np.concatenate([inner, t[-1:]])


def playback(times, values, new_times, *, interpolation=LINEAR, representation="quat",
             order=None, in_tangents=None, out_tangents=None) -> np.ndarray:
    """Unit quaternions (M, 4) a player shows at ``new_times`` for one track (clamped ends)."""
    t = _check_times(times)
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
        self.t = t = _check_times(times)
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
        """Cubic tangents at keys i (out) and j (in) from the kept window p, i, j, nxt."""
        w = [k for k in (p, i, j, nxt) if k is not None]
        w = sorted(set(w))
        tin, tout = cubic_tangents(self.t[w], fix_sign_flips(self.Q[w]))
        sgn = np.sign(_dot(fix_sign_flips(self.Q[w]), self.Q[w]))[:, None]
        tin, tout = tin * sgn, tout * sgn               # tangents carry the key's own sign
        return tout[w.index(i)], tin[w.index(j)]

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
                probes=4) -> Reduction:
    """Fewest keys whose playback stays within ``tol`` radians of the input's (see module).

    ``values``: quaternions (N, 4) xyzw (any sign; the playback is sign-fixed like players)
    or Euler angles (N, k) in radians with ``representation="euler"`` and ``order``.
    ``interpolation``: the input's (and, unless ``cubic``, the output's) interpolation.
    Returns a :class:`Reduction` with the kept indices (always the first key; the last key
    too unless the track is within ``tol`` of its first key everywhere: then one key).
    """
    tol = float(tol)
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"Expected `tol` to be a finite angle >= 0 (radians), got {tol!r}")
    if int(probes) < 4:
        raise ValueError(f"Expected `probes` >= 4, got {probes!r}")
    tr = _Track(times, values, interpolation, representation, order, in_tangents,
                out_tangents, bool(cubic), int(probes))
    n = tr.n
    lim = tol * (1.0 + _SLACK) + 1e-15
    # constant (within tol): one key
    e1 = tr.errors(np.array([0]))
    if n == 1 or float(e1.max()) <= lim:
        tang = None
        if cubic:
            z = np.zeros((1, 4))
            tang = (z, z.copy())
        return Reduction(np.array([0]), float(e1.max()) if n > 1 else 0.0, True, tang)

    kept = [0]
    i, guess = 0, 2
    while i < n - 1:
        prev = kept[-2] if len(kept) > 1 else None

        def ok(j):
            if j > i + 1 and _dot(tr.Q[i], tr.Q[j]) < 0:
                return False
            tang = None
            if tr.cubic:
                nxt = j + (j - i) if j + (j - i) <= n - 1 else (n - 1 if j < n - 1 else None)
                tang = tr.local_tangents(prev, i, j, nxt)
            return tr.seg_error(i, j, tang) <= lim

        j = _reach(ok, i, n, guess)
        guess = j - i
        kept.append(j)
        i = j
    kept = np.array(kept)
    kept, err, tang = _repair(tr, kept, lim)
    return Reduction(kept, float(err.max()), bool(err.max() <= lim), tang)


def _reach(ok, i, n, guess):
    """Farthest j in (i, n-1] with ok(j), by galloping from ``i + guess`` then bisection
    (``i + 1`` is taken when nothing farther passes)."""
    lo, hi = i + 1, None
    if lo == n - 1:
        return lo
    j = min(n - 1, i + max(2, guess))
    if ok(j):
        lo, step = j, max(1, j - i)
        while lo < n - 1:
            j = min(n - 1, lo + step)
            step *= 2
            if ok(j):
                lo = j
            else:
                hi = j
                break
        if hi is None:
            return lo
    else:
        hi = j
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _kept_tangents(tr, kept):
    q = fix_sign_flips(tr.Q[kept])
    tin, tout = cubic_tangents(tr.t[kept], q)
    sgn = np.sign(_dot(q, tr.Q[kept]))[:, None]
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
            m = np.flatnonzero(seg == s)
            w = m[np.argmax(err[m])]           # worst probe
            k = int(round(w / tr.p1))          # nearest key (probe units)
            k = min(max(k, a + 1), b - 1)
            add.append(k)
        if not add:
            return kept, err, tang             # all keys of the violating segments kept
        kept = np.union1d(kept, np.array(add, dtype=kept.dtype))
