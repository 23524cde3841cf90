"""Resampling of key tracks: slerp, C1 spherical Bezier, step, glTF cubic spline, uniform grids.

Every sampler takes strictly increasing key ``times`` (N,), key values (N, k) and arbitrary
``new_times`` (any shape; the result has shape ``new_times.shape + (k,)``), and is *clamped*:
before the first key it returns the first key, after the last key the last one.

Quaternion samplers normalize and sign-fix the keys first (:func:`~.quat.fix_sign_flips`),
so they interpolate along the shortest path and their results are unit quaternions (xyzw).

Implementation: per-segment quantities are computed once over the keys and stored in a
component-major table (one row per quantity, one column per segment); samples are then
evaluated in cache-sized chunks: ``np.searchsorted`` finds each sample's segment, one
``np.take`` gathers the segment's columns and the formula runs on contiguous 1-D rows.
Chunking keeps the temporaries in cache, so throughput is the same at 10^4 and 10^7 samples.
"""
from __future__ import annotations

import math

import numpy as np

from .quat import _TINY, as_quats, fix_sign_flips, normalize

__all__ = ["sample_slerp", "sample_bezier", "sample_step", "sample_cubicspline", "uniform_grid"]

#: samples per evaluation chunk
_CHUNK = 1 << 14
#: segments per table chunk when the samples are sorted
_KEY_CHUNK = 1 << 12


# ----------------------------------------------------------------------------- validation

def _check_times(times, name="times") -> np.ndarray:
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"Expected `{name}` to have shape (N,) with N >= 1, got {t.shape}")
    if not np.isfinite(t).all():
        i = int(np.argmax(~np.isfinite(t)))
        raise ValueError(f"Expected `{name}` to be finite, got {name}[{i}] = {t[i]}")
    if t.shape[0] > 1:
        dt = np.diff(t)
        if not (dt > 0).all():
            i = int(np.argmax(~(dt > 0))) + 1
            raise ValueError(f"Expected `{name}` to be strictly increasing, got {name}[{i}] = "
                             f"{float(t[i])!r} <= {name}[{i - 1}] = {float(t[i - 1])!r}")
    return t


def _check_new_times(new_times) -> np.ndarray:
    nt = np.asarray(new_times, dtype=np.float64)
    if not np.isfinite(nt).all():
        raise ValueError("Expected `new_times` to be finite")
    return nt


def _check_values(values, n, name="values") -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"Expected `{name}` to have shape (N, k), got {v.shape}")
    if v.shape[0] != n:
        raise ValueError(f"Expected `times` and `{name}` to have the same length, "
                         f"got {n} and {v.shape[0]}")
    return v


def _check_key_quats(times, quats):
    t = _check_times(times)
    q = as_quats(quats)
    if q.shape[0] != t.shape[0]:
        raise ValueError(f"Expected `times` and `quats` to have the same length, "
                         f"got {t.shape[0]} and {q.shape[0]}")
    return t, fix_sign_flips(normalize(q))


# ----------------------------------------------------------------------------- chunk driver

def _segments(t, tc):
    """Segment index (into the N-1 segments) of the clamped sample times ``tc``.

    The binary search runs on the keys spanned by ``[tc.min(), tc.max()]`` only: for sorted
    samples (the usual uniform grid) that is a short, cache-resident slice of ``t``; for any
    order it is still correct.
    """
    lo = int(np.searchsorted(t, tc.min(), side="right")) - 1
    hi = int(np.searchsorted(t, tc.max(), side="right")) + 1
    lo = max(lo, 0)
    idx = np.searchsorted(t[lo:hi], tc, side="right")
    idx += lo - 1
    np.clip(idx, 0, t.shape[0] - 2, out=idx)
    return idx


def _sorted_segments(tk, tc):
    """:func:`_segments` for sorted ``tc`` within ``[tk[0], tk[-1]]``, in ~linear time.

    Only the keys inside ``(tc[0], tc[-1]]`` matter; they are placed among the samples (one
    binary search per *key*, fewer than samples when resampling densely) and counted with
    ``bincount`` + ``cumsum``: ``idx[j] = #{keys <= tc[j]} - 1``.
    """
    m = tc.shape[0]
    a = int(np.searchsorted(tk, tc[0], side="right"))
    b = int(np.searchsorted(tk, tc[-1], side="right"))
    starts_at = np.searchsorted(tc, tk[a:b], side="left")
    idx = np.cumsum(np.bincount(starts_at, minlength=m + 1)[:m])
    idx += a - 1
    np.clip(idx, 0, tk.shape[0] - 2, out=idx)
    return idx


def _run(t, nt, k, build, kernel, chunk=None, key_chunk=None):
    """Evaluate a piecewise sampler over ``nt``; returns ``nt.shape + (k,)``.

    ``build(s, e)`` returns the component-major table (rows, e - s) of segments ``s..e-1``;
    ``kernel(tc, idx, tab) -> (k, m)`` evaluates clamped times ``tc`` in segments ``idx``
    (columns of ``tab``).

    Sorted samples (the usual grid) are evaluated key chunk by key chunk: the table of
    ``key_chunk`` segments is built, the samples falling in them are evaluated, and the
    table is dropped, so it stays in cache and segments without samples cost nothing.
    Unsorted samples get the whole table, then chunks of ``chunk`` samples.
    """
    chunk = chunk or _CHUNK
    key_chunk = key_chunk or _KEY_CHUNK
    flat = nt.reshape(-1)
    m = flat.shape[0]
    out = np.empty((m, k))
    lo, hi = t[0], t[-1]
    nseg = t.shape[0] - 1
    if m == 0:
        return out.reshape(nt.shape + (k,))
    if m > 1 and not (flat[1:] >= flat[:-1]).all():
        tab = build(0, nseg)
        for i in range(0, m, chunk):
            tc = np.clip(flat[i:i + chunk], lo, hi)
            out[i:i + chunk] = kernel(tc, _segments(t, tc), tab).T
        return out.reshape(nt.shape + (k,))
    starts = np.arange(0, nseg, key_chunk)
    # sample split points: segment chunk [s, e) takes t[s] <= tc < t[e] (clamped ends included)
    cuts = np.searchsorted(flat, t[starts[1:]], side="left")
    cuts = np.concatenate([[0], cuts, [m]])
    for j, s in enumerate(starts):
        i0, i1 = int(cuts[j]), int(cuts[j + 1])
        if i0 == i1:
            continue
        e = min(s + key_chunk, nseg)
        tab = build(s, e)
        tk = t[s:e + 1]
        for i in range(i0, i1, chunk):
            i2 = min(i + chunk, i1)
            tc = np.clip(flat[i:i2], lo, hi)
            out[i:i2] = kernel(tc, _sorted_segments(tk, tc), tab).T
    return out.reshape(nt.shape + (k,))


def _constant(value, nt):
    return np.broadcast_to(value, nt.shape + value.shape[-1:]).copy()


# ----------------------------------------------------------------------------- slerp

def sample_slerp(times, quats, new_times) -> np.ndarray:
    """Piecewise slerp through the keys, clamped outside ``[times[0], times[-1]]``.

    Keys are normalized and sign-fixed first, so each segment takes the shorter arc
    (the same curve as scipy's ``Slerp``). Returns unit quaternions ``new_times.shape + (4,)``.
    """
    t, q = _check_key_quats(times, quats)
    nt = _check_new_times(new_times)
    if t.shape[0] == 1:
        return _constant(q[0], nt)
    qt = np.ascontiguousarray(q.T)

    def build(s, e):
        # rows: t_i, arc rate w_i / dt_i, p (4), r (4)
        tab = np.empty((10, e - s))
        r, w = _cm_basis(qt[:, s:e], qt[:, s + 1:e + 1])
        tab[0] = t[s:e]
        np.divide(w, t[s + 1:e + 1] - t[s:e], out=tab[1])
        tab[2:6] = qt[:, s:e]
        tab[6:10] = r
        return tab

    def kernel(tc, idx, tab):
        g = np.take(tab, idx, axis=1)
        th = (tc - g[0]) * g[1]
        return g[2:6] * np.cos(th) + g[6:10] * np.sin(th)

    return _run(t, nt, 4, build, kernel)


# ----------------------------------------------------------------------------- bezier

def _gs_slerp(a, b, u, tmp=None):
    """Great-circle slerp of unit component-major (4, m) rows ``a`` -> ``b`` at ``u`` (m,).

    Gram-Schmidt form (see :mod:`.quat`); ``tmp`` is an optional (4, m) scratch buffer. The
    angle is ``atan(s / c)`` when every ``c > 0`` (3x cheaper than ``atan2``, same accuracy).
    """
    c = _cm_dot(a, b)
    r = np.multiply(a, c, out=tmp)
    np.subtract(b, r, out=r)
    s = _cm_dot(r, r)
    np.sqrt(s, out=s)
    if c.size and c.min() > 0:
        th = np.divide(s, c)
        np.arctan(th, out=th)
    else:
        th = np.arctan2(s, c)
    th *= u
    f = np.sin(th)
    np.maximum(s, _TINY, out=s)
    f /= s
    r *= f
    np.cos(th, out=th)
    out = np.multiply(a, th)
    out += r
    return out


# Component-major helpers: quaternions as (4, m) rows x, y, z, w (1-D contiguous ufunc loops,
# much faster than (m, 4) arrays with (m, 1) broadcasts).

def _cm_dot(a, b):
    """Dot products of (4, m) rows -> (m,) (einsum: one pass, faster than 4 row products)."""
    return np.einsum("ij,ij->j", a, b)


def _cm_mul(p, q):
    """Hamilton product of (4, m) rows (``p`` may be a (4,) vector's conjugate etc.)."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw,
                     pw * qw - px * qx - py * qy - pz * qz])


def _cm_conj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def _cm_log(q):
    """(3, m) pure-quaternion log of unit (4, m) rows (see :func:`~.quat.quat_log`)."""
    s = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    return q[:3] * (np.arctan2(s, q[3]) / np.maximum(s, _TINY))


def _cm_exp(v):
    """(4, m) unit quaternions exp of (3, m) pure quaternions (see :func:`~.quat.quat_exp`)."""
    th = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    out = np.empty((4,) + th.shape)
    np.multiply(v, np.sin(th) / np.maximum(th, _TINY), out=out[:3])
    np.cos(th, out=out[3])
    return out


def _cm_basis(p, q):
    """(r, w) of :func:`~.quat._slerp_basis` for (4, m) rows."""
    c = _cm_dot(p, q)
    r = q - p * c
    s = np.sqrt(_cm_dot(r, r))
    r /= np.maximum(s, _TINY)
    return r, np.arctan2(s, c)


def _cm_control_points(t, q):
    """Control points ``(a, b)`` (4, n) of :func:`sample_bezier` for component-major keys (4, n).

    ``a[:, n]`` is the outgoing point of key n (unused for the last key), ``b[:, n]`` the incoming
    one (unused for the first key); see :func:`sample_bezier` for the construction.
    """
    n = q.shape[1]
    dt = np.diff(t)
    vel = np.empty((3, n))  # body-frame angular velocity (S3 arc length per second) per key
    if n >= 3:
        qp, qc, qn = q[:, :-2], q[:, 1:-1], q[:, 2:]
        bis = qc * (2.0 * _cm_dot(qp, qc))
        bis -= qp                                   # double(q_{n-1}, q_n)
        bis += qn
        bis /= np.maximum(np.sqrt(_cm_dot(bis, bis)), _TINY)   # bisect(double, q_{n+1})
        vel[:, 1:-1] = _cm_log(_cm_mul(_cm_conj(qc), bis)) * (2.0 / (dt[:-1] + dt[1:]))
    vel[:, 0] = _cm_log(_cm_mul(_cm_conj(q[:, :1]), q[:, 1:2]))[:, 0] / dt[0]
    vel[:, -1] = -_cm_log(_cm_mul(_cm_conj(q[:, -1:]), q[:, -2:-1]))[:, 0] / dt[-1]
    a = q.copy()
    b = q.copy()
    a[:, :-1] = _cm_mul(q[:, :-1], _cm_exp(vel[:, :-1] * (dt / 3.0)))
    b[:, 1:] = _cm_mul(q[:, 1:], _cm_exp(vel[:, 1:] * (dt / -3.0)))
    return a, b


def bezier_control_points(times, quats):
    """Outgoing/incoming control points ``(a, b)``, each (N, 4), of :func:`sample_bezier`.

    ``quats`` must be unit and sign-fixed. Segment ``n`` (key ``n`` to ``n + 1``) has control
    points ``quats[n], a[n], b[n+1], quats[n+1]``; ``a[-1]`` and ``b[0]`` are unused (equal to
    the key). Exposed for tests and plots.
    """
    t = _check_times(times)
    q = as_quats(quats)
    if t.shape[0] < 2:
        return q.copy(), q.copy()
    a, b = _cm_control_points(t, np.ascontiguousarray(q.T))
    return a.T.copy(), b.T.copy()


def _bezier_table(t, qt, s, e):
    """Component-major table of :func:`sample_bezier` for segments ``s..e-1``.

    ``qt``: the sign-fixed unit keys, component-major (4, N). Rows: ``t_n``, ``1/dt_n``, the arc
    lengths ``w1, w2, w3`` of the first De Casteljau level (``q_n -> a_n``, ``a_n -> b_{n+1}``,
    ``b_{n+1} -> q_{n+1}``), then the start point and unit tangent ``(p, r)`` of each of those
    arcs (8 rows per arc). Segments ``s..e-1`` need keys ``s-1..e+1`` (the neighbours of their
    keys), so the end rule only ever applies at the track's real ends.
    """
    n = t.shape[0]
    lo, hi = max(s - 1, 0), min(e + 2, n)
    a, b = _cm_control_points(t[lo:hi], qt[:, lo:hi])
    i, j = s - lo, e - lo           # window columns of keys s and e
    x0, x1, x2, x3 = qt[:, s:e], a[:, i:j], b[:, i + 1:j + 1], qt[:, s + 1:e + 1]
    tab = np.empty((29, e - s))
    tab[0] = t[s:e]
    np.subtract(t[s + 1:e + 1], t[s:e], out=tab[1])
    np.divide(1.0, tab[1], out=tab[1])
    for k, (x, y) in enumerate(((x0, x1), (x1, x2), (x2, x3))):
        r, w = _cm_basis(x, y)
        tab[2 + k] = w
        tab[5 + 8 * k:9 + 8 * k] = x
        tab[9 + 8 * k:13 + 8 * k] = r
    return tab


def sample_bezier(times, quats, new_times) -> np.ndarray:
    """C1 spherical cubic Bezier through every key (Shoemake 1985), C1 in *time*.

    Keys are normalized and sign-fixed first. Segment ``n`` runs from key ``n`` to key
    ``n+1`` with control points ``q_n, a_n, b_{n+1}, q_{n+1}`` and is evaluated at
    ``u = (t - t_n) / dt_n`` by De Casteljau with slerp (three levels: 3 + 2 + 1 slerps).
    Results are unit quaternions ``new_times.shape + (4,)``, clamped outside the key range.

    Control points (``exp``/``log`` are the quaternion exp/log, ``|log|`` = S3 arc length):

    * Interior key ``n``: Shoemake's construction gives the tangent point
      ``s_n = bisect(double(q_{n-1}, q_n), q_{n+1})`` with ``double(p, q) = 2(p.q)q - p`` and
      ``bisect(p, q) = (p+q)/|p+q|``. The key's body-frame angular velocity is taken as
      ``V_n = log(q_n^-1 s_n) / ((dt_{n-1} + dt_n) / 2)`` (the chord ``q_{n-1} -> q_{n+1}`` over the
      time it spans: the non-uniform Catmull-Rom tangent; it reproduces a constant-speed
      rotation about a fixed axis exactly, whatever the key times).
    * The control points are placed along that velocity, scaled by the adjacent durations:
      ``a_n = q_n exp(V_n dt_n / 3)`` (outgoing) and ``b_n = q_n exp(-V_n dt_{n-1} / 3)`` (incoming).
      A cubic Bezier leaves ``q_n`` with velocity ``3 log(q_n^-1 a_n) / dt_n = V_n`` and arrives
      with ``3 log(b_n^-1 q_n) / dt_{n-1} = V_n``: the angular velocity is continuous across
      every key (C1 in time). With uniform times this is exactly Shoemake's
      ``a_n = slerp(q_n, s_n, 1/3)``, ``b_n = double(a_n, q_n)``.
    * End conditions ("linear ends"): the end velocity is the chord velocity of the end
      segment, i.e. ``a_0 = slerp(q_0, q_1, 1/3)`` and ``b_{N-1} = slerp(q_{N-1}, q_{N-2}, 1/3)``.
      Hence two keys give exactly ``slerp`` (all control points on one great circle, evenly
      spaced), and one key gives a constant.
    """
    t, q = _check_key_quats(times, quats)
    nt = _check_new_times(new_times)
    n = t.shape[0]
    if n == 1:
        return _constant(q[0], nt)
    qt = np.ascontiguousarray(q.T)

    def kernel(tc, idx, tab):
        g = np.take(tab, idx, axis=1)      # fresh gathered copy: safe to work in place
        u = (tc - g[0]) * g[1]
        np.clip(u, 0.0, 1.0, out=u)
        th = np.empty_like(u)
        cs = np.empty_like(u)
        lv = []
        for j in range(3):                 # first level: precomputed arcs, p cos + r sin
            np.multiply(u, g[2 + j], out=th)
            x = g[5 + 8 * j:9 + 8 * j]
            x *= np.cos(th, out=cs)
            y = g[9 + 8 * j:13 + 8 * j]
            y *= np.sin(th, out=cs)
            x += y
            lv.append(x)
        tmp = np.empty((4, u.shape[0]))
        d = _gs_slerp(lv[0], lv[1], u, tmp)
        e = _gs_slerp(lv[1], lv[2], u, tmp)
        return _gs_slerp(d, e, u, tmp)

    return _run(t, nt, 4, lambda s, e: _bezier_table(t, qt, s, e), kernel, chunk=_CHUNK // 2)


# ----------------------------------------------------------------------------- step / cubic

def sample_step(times, values, new_times) -> np.ndarray:
    """Hold the previous key (STEP), clamped: ``values[i]`` for ``times[i] <= t < times[i+1]``.

    Works for quaternions and any (N, k) values; returns ``new_times.shape + (k,)``.
    Values are returned as given (no normalization or sign fixing).
    """
    t = _check_times(times)
    v = _check_values(values, t.shape[0])
    nt = _check_new_times(new_times)
    idx = np.searchsorted(t, nt, side="right") - 1
    np.clip(idx, 0, t.shape[0] - 1, out=idx)
    return v[idx]


def sample_cubicspline(times, in_tangents, values, out_tangents, new_times, *,
                       normalize_result: bool | None = None) -> np.ndarray:
    """glTF 2.0 CUBICSPLINE (Hermite) interpolation, clamped outside the key range.

    For ``t_k <= t <= t_{k+1}``, ``td = t_{k+1} - t_k``, ``s = (t - t_k) / td`` (glTF 2.0 spec,
    Appendix C)::

        p(s) = (2s^3 - 3s^2 + 1) v_k + td (s^3 - 2s^2 + s) b_k
             + (-2s^3 + 3s^2) v_{k+1} + td (s^3 - s^2) a_{k+1}

    with ``b_k`` the out-tangent of key k and ``a_{k+1}`` the in-tangent of key k+1 (tangents
    are per second). ``normalize_result``: None (default) normalizes when the values are
    quaternions, i.e. have 4 components; pass False to keep raw (N, 4) values.
    """
    t = _check_times(times)
    n = t.shape[0]
    v = _check_values(values, n)
    a = _check_values(in_tangents, n, "in_tangents")
    b = _check_values(out_tangents, n, "out_tangents")
    for name, x in (("in_tangents", a), ("out_tangents", b)):
        if x.shape != v.shape:
            raise ValueError(f"Expected `{name}` to have shape {v.shape}, got {x.shape}")
    nt = _check_new_times(new_times)
    k = v.shape[1]
    unit = (k == 4) if normalize_result is None else bool(normalize_result)
    if n == 1:
        out = _constant(v[0], nt)
    else:
        def build(s, e):
            # per segment: t_k, td, v_k, td*b_k, v_{k+1}, td*a_{k+1} (component-major)
            dt = t[s + 1:e + 1] - t[s:e]
            return np.concatenate([t[None, s:e], dt[None], v[s:e].T, b[s:e].T * dt,
                                   v[s + 1:e + 1].T, a[s + 1:e + 1].T * dt])

        def kernel(tc, idx, tab):
            g = np.take(tab, idx, axis=1)
            s = (tc - g[0]) / g[1]
            s2 = s * s
            s3 = s2 * s
            h01 = 3.0 * s2 - 2.0 * s3
            h00 = 1.0 - h01
            h10 = s3 - 2.0 * s2 + s
            h11 = s3 - s2
            o = 2
            return (g[o:o + k] * h00 + g[o + k:o + 2 * k] * h10
                    + g[o + 2 * k:o + 3 * k] * h01 + g[o + 3 * k:o + 4 * k] * h11)

        out = _run(t, nt, k, build, kernel)
    if unit:
        out = normalize(out)
    return out


# ----------------------------------------------------------------------------- grid

def uniform_grid(t0, t1, fps) -> np.ndarray:
    """Sample times ``t0, t0 + 1/fps, ...`` ending exactly at ``t1`` (float64 seconds).

    Grid points are ``t0 + k / fps`` (no accumulated rounding). The last point is ``t1``
    itself: when the last grid point lies within a snapping tolerance of ``t1`` it is replaced
    by ``t1``, otherwise ``t1`` is appended (so the final interval may be shorter than 1/fps,
    but never a near-duplicate). The tolerance is ``max(1e-6 / fps, 2.4e-7 * max(|t0|, |t1|))``:
    a millionth of a frame, or two float32 ulps of the times (glTF stores times as float32, so
    a key authored at frame 61 of 30 fps arrives as ``2.0333333015``, not ``61/30``).
    ``t0 == t1`` gives ``[t0]``; a span shorter than the tolerance gives ``[t0, t1]`` (both
    endpoints are always kept).
    """
    t0 = float(t0)
    t1 = float(t1)
    fps = float(fps)
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise ValueError(f"Expected finite `t0` and `t1`, got {t0!r} and {t1!r}")
    if t1 < t0:
        raise ValueError(f"Expected `t1` >= `t0`, got t0={t0!r}, t1={t1!r}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"Expected `fps` to be a positive number, got {fps!r}")
    # (at most half a frame: with |t| ~ 1e15 s two float32 ulps would be years of grid)
    tol = min(max(1e-6 / fps, 2.4e-7 * max(abs(t0), abs(t1))), 0.5 / fps)
    count = int(math.floor((t1 - t0 + tol) * fps))  # last k with t0 + k/fps <= t1 + tol
    if count == 0:  # never drop the first point
        return np.array([t0] if t1 == t0 else [t0, t1])
    grid = t0 + np.arange(count + 1, dtype=np.float64) / fps
    while count > 1 and grid[-1] > t1 + tol:  # guard against rounding in the floor
        grid = grid[:-1]
        count -= 1
    if t1 - grid[-1] <= tol:
        grid[-1] = t1
    else:
        grid = np.append(grid, t1)
    return grid
