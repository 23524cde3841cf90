"""Resampling of key tracks: slerp, C1 spherical Bezier, step, glTF cubic spline, uniform grids.

Every sampler takes strictly increasing key ``times`` (N,), key values (N, k) and arbitrary
``new_times`` (any shape; the result has shape ``new_times.shape + (k,)``), and is *clamped*:
before the first key it returns the first key, after the last key the last one.

Quaternion samplers normalize and sign-fix the keys first (:func:`~.quat.fix_sign_flips`),
so they interpolate along the shortest path and their results are unit quaternions (xyzw).

Implementation: per-segment quantities are computed once over the keys and stored in a
component-major table (one row per quantity, one column per segment); samples are then
evaluated in cache-sized chunks: each sample's segment is found (sorted samples: the keys are
placed among them once, see :func:`_place`; otherwise ``np.searchsorted``), one ``np.take``
gathers the segments' columns and the formula runs on contiguous 1-D rows, with temporaries
in buffers reused from chunk to chunk (:class:`_Scratch`). Chunking keeps the temporaries in
cache, so throughput is the same at 10^4 and 10^7 samples.

Trigonometry: cos and sin always come in pairs and are computed from ``tan`` of the half
angle (:func:`_cos_sin_2x`): numpy's float64 ``tan``, ``arctan2`` and ``sqrt`` are SIMD
loops, its ``sin`` and ``cos`` are not (about 4x slower each).
"""
from __future__ import annotations

import math

import numpy as np

from .quat import TINY, as_quats, fix_sign_flips, normalize

__all__ = ["sample_slerp", "slerp_rows", "sample_bezier", "bezier_keys", "sample_bezier_keys",
           "sample_step", "sample_cubicspline",
           "uniform_grid"]

#: samples per evaluation chunk
_CHUNK = 1 << 14
#: segments per table chunk when the samples are sorted
_KEY_CHUNK = 1 << 12
#: at most this many samples are evaluated segment by segment (no key placement)
_FEW = 8


# ----------------------------------------------------------------------------- validation

#: the last immutable times array found finite and strictly increasing (the channels of a
#: glTF animation share one; a channel's clean checks its times in its report, its reduction
#: and its track: one pass for all of them)
_INCREASING = [None]


def immutable(t) -> bool:
    """Whether no writeable array shares ``t``'s memory (its values cannot change)."""
    b = t
    while isinstance(b, np.ndarray):
        if b.flags.writeable:
            return False
        b = b.base
    return True


def known_increasing(t) -> bool:
    """Whether ``t`` is the last immutable times array found finite and strictly
    increasing (:func:`mark_increasing`)."""
    return t is _INCREASING[0]


def mark_increasing(t) -> None:
    """Record ``t`` (1-D float64, finite, strictly increasing: the caller checked) as
    :func:`known_increasing` when it is immutable."""
    if isinstance(t, np.ndarray) and t.dtype == np.float64 and t.ndim == 1 and immutable(t):
        _INCREASING[0] = t


def strictly_increasing(t) -> bool:
    """``(np.diff(t) > 0).all()`` (True for a known increasing ``t`` without a pass)."""
    return known_increasing(t) or bool((t[1:] > t[:-1]).all())


def check_times(times, name="times") -> np.ndarray:
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"Expected `{name}` to have shape (N,) with N >= 1, got {t.shape}")
    if known_increasing(t):
        return t
    if not np.isfinite(t).all():
        i = int(np.argmax(~np.isfinite(t)))
        raise ValueError(f"Expected `{name}` to be finite, got {name}[{i}] = {t[i]}")
    if t.shape[0] > 1:
        dt = np.diff(t)
        if not (dt > 0).all():
            i = int(np.argmax(~(dt > 0))) + 1
            raise ValueError(f"Expected `{name}` to be strictly increasing, got {name}[{i}] = "
                             f"{float(t[i])!r} <= {name}[{i - 1}] = {float(t[i - 1])!r}")
        mark_increasing(t)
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


#: keys per chunk of :func:`_check_key_quats` (its (4, chunk) rows stay in cache through
#: the copy, the norms, the division, the dots and the sign fix)
_KEY_CHECK_CHUNK = 1 << 14


def _check_key_quats(times, quats, pad=0, dots=False, out=None):
    """Validated key times (N,) and the normalized, sign-fixed keys *component-major* (4, N).

    Same keys as ``fix_sign_flips(normalize(quats))`` (the rule of :func:`~.quat.fix_sign_flips`:
    key ``i`` is negated when the number of negative dots ``q[j-1] . q[j]``, ``j <= i``, is odd),
    computed directly on the (4, N) rows the samplers use: a transposing copy, row dots and
    a multiply by +-1 (the bits of a negation), chunk by chunk while the rows are in cache,
    no (N, 4) x (N, 1) broadcasts. With ``pad``, the returned rows are a view into a
    (4, N + 2 pad) array whose ``pad`` columns on each side are zero (neighbours beyond the
    track's ends). Zero or non-finite keys raise :func:`~.quat.normalize`'s error. With
    ``dots``, also the dots of consecutive returned keys (N - 1,) (``|d|`` of the dots that
    found the flips: the fixed keys' own; None for keys normalized by the reference path).
    ``out``: the (4, N + 2 pad) and (N - 1,) float64 arrays to fill (reused by a caller
    cleaning many tracks: new pages cost page faults), new ones when None.
    """
    t = check_times(times)
    # a stored float32 track is converted by the transposing copy below (no float64 copy)
    q = quats if (isinstance(quats, np.ndarray) and quats.dtype == np.float32
                  and quats.ndim == 2 and quats.shape[1] == 4) else as_quats(quats)
    n = t.shape[0]
    if q.shape[0] != n:
        raise ValueError(f"Expected `times` and `quats` to have the same length, "
                         f"got {n} and {q.shape[0]}")
    if out is None:
        buf, d = np.empty((4, n + 2 * pad)), np.empty(max(n - 1, 0))
    else:
        buf, d = out
        if buf.shape != (4, n + 2 * pad) or d.shape != (max(n - 1, 0),):
            raise ValueError(f"Expected `out` arrays of shapes {(4, n + 2 * pad)} and "
                             f"{(max(n - 1, 0),)}, got {buf.shape} and {d.shape}")
    buf[:, :pad] = 0.0
    buf[:, pad + n:] = 0.0
    qt = buf[:, pad:pad + n]
    prev = np.empty((4, 1))         # the previous chunk's last key, normalized, before its fix
    parity = False
    sg = np.empty(min(_KEY_CHECK_CHUNK, n))
    fl = np.empty(sg.shape[0], dtype=bool)
    for s in range(0, n, _KEY_CHECK_CHUNK):
        e = min(s + _KEY_CHECK_CHUNK, n)
        qc = qt[:, s:e]
        qc[...] = q[s:e].T
        norm = _cm_dot(qc, qc)
        np.sqrt(norm, out=norm)
        if not (norm.min() > 0.0 and norm.max() < math.inf):    # (NaN fails both)
            normalize(q)               # raises the error naming the first bad key, and should
            qt[...] = fix_sign_flips(normalize(q)).T   # it accept the keys: the reference path
            return (t, qt, None) if dots else (t, qt)
        qc /= norm
        if s:
            d[s - 1:s] = _cm_dot(prev, qc[:, :1])
        np.einsum("ij,ij->j", qc[:, :-1], qc[:, 1:], out=d[s:e - 1])
        prev[:, 0] = qc[:, -1]
        k0 = 1 if s == 0 else 0        # first key of the chunk with a step before it
        m = e - s - k0
        if m:
            flip = np.less(d[s + k0 - 1:e - 1], 0.0, out=fl[:m])
            if parity:                 # the parity carried from the previous chunk
                flip[0] = not flip[0]
            k = int(np.count_nonzero(flip))
            if not k:                  # no key of the chunk to negate
                parity = False
                continue
            np.logical_xor.accumulate(flip, out=flip)
            parity = bool(flip[-1])
            sgc = sg[:m]
            np.copyto(sgc, flip)
            sgc *= -2.0
            sgc += 1.0
            qc[:, k0:] *= sgc
    if dots:
        np.abs(d, out=d)
        return t, qt, d
    return t, qt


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


def _place(x, v):
    """``np.searchsorted(x, v, side="left")`` for sorted ``x`` (m,) and sorted ``v``, fast.

    The count of ``x`` below each ``v`` is guessed from a straight line through ``x``'s ends
    (exact, up to rounding, for a uniform grid: the usual resampling grid) and verified,
    ``x[g-1] < v <= x[g]``; only the values where the guess fails are binary searched. Either
    way the result is the exact count. ``v`` outside ``(x[0], x[-1]]`` gets 0 or ``m``.
    """
    m = x.shape[0]
    span = float(x[-1]) - float(x[0])
    slope = (m - 1) / span if span > 0 else math.inf
    if not (math.isfinite(span) and math.isfinite(slope)):   # absurd spans: no line to guess
        return np.searchsorted(x, v, side="left")
    pos = np.empty(v.shape[0], dtype=np.intp)
    a = int(np.searchsorted(v, x[0], side="right"))      # v <= x[0]: none below
    b = int(np.searchsorted(v, x[-1], side="right"))     # v > x[-1]: all below
    pos[:a] = 0
    pos[b:] = m
    if b > a:
        w = v[a:b]
        g = w - x[0]                     # in (0, span]
        g *= slope
        np.ceil(g, out=g)
        np.clip(g, 1, m - 1, out=g)
        gi = pos[a:b]
        gi[...] = g
        ok = np.take(x, gi, mode="clip") >= w
        gi -= 1
        ok &= np.take(x, gi, mode="clip") < w
        gi += 1
        if not ok.all():
            bad = np.flatnonzero(~ok)
            # rounded key times (float32 in a file) are off the line by a fraction of a step:
            # the guess is one off; the rest are binary searched
            gb, wb = gi[bad], w[bad]
            up = x[gb] < wb                        # too low by one? (gb <= m - 1)
            gb[up & (gb < m - 1)] += 1
            dn = ~up
            gb[dn & (gb > 1)] -= 1
            ok2 = (x[gb] >= wb) & (x[gb - 1] < wb)
            if not ok2.all():
                b2 = np.flatnonzero(~ok2)
                gb[b2] = np.searchsorted(x, wb[b2], side="left")
            gi[bad] = gb
    return pos


def _sorted_segments(pos, i, i2, s, nseg):
    """Segment indices, relative to segment ``s``, of sorted samples ``i..i2-1``.

    ``pos[k - 1]`` is the number of samples before key ``k`` (:func:`_place`), so sample ``j``
    lies in segment ``#{k >= 1: pos[k - 1] <= j}`` (clamped to the last segment): runs of
    equal indices between consecutive ``pos``, built with one ``np.repeat``.
    """
    ka = int(np.searchsorted(pos, i, side="right"))
    kb = int(np.searchsorted(pos, i2 - 1, side="right"))
    seg = np.arange(ka - s, kb - s + 1)
    if kb >= nseg:
        np.minimum(seg, nseg - 1 - s, out=seg)
    edges = np.empty(kb - ka + 2, dtype=np.intp)      # run boundaries i, pos[ka:kb], i2
    edges[0], edges[-1] = i, i2
    edges[1:-1] = pos[ka:kb]
    return np.repeat(seg, edges[1:] - edges[:-1])


def _ends(n, cols):
    """Index objects of the start and end keys of a table's segments, relative to the key
    chunk's first key: all ``n`` segments (``cols=None``, slices: views) or ``cols`` only."""
    if cols is None:
        return slice(0, n), slice(1, n + 1)
    return cols, cols + 1


def _run(t, nt, k, build, kernel, chunk=None, key_chunk=None):
    """Evaluate a piecewise sampler over ``nt``; returns ``nt.shape + (k,)``.

    ``build(s, e, cols)`` returns the component-major table (rows, columns) of segments
    ``s..e-1`` (``cols=None``) or of the segments ``s + cols`` only (``cols``: sorted offsets,
    see :func:`_ends`); ``kernel(tc, idx, tab, out)`` evaluates clamped times ``tc`` in
    table columns ``idx`` into ``out``, a (k, m) view of the result rows (so the last ufunc
    writes the (m, k) result directly, no transposing copy); it must not write to ``tc``.
    ``idx=None``: column ``i`` is sample ``i``'s and ``tab`` is the kernel's to overwrite
    (a sparse key chunk with one sample per segment).

    Sorted samples (the usual grid) are evaluated key chunk by key chunk: the table of
    ``key_chunk`` segments is built, the samples falling in them are evaluated, and the
    table is dropped, so it stays in cache and segments without samples cost nothing. The
    keys are placed among the samples once (:func:`_place`), which gives every chunk's
    segment indices without a search per sample. A key chunk with fewer samples than half
    its segments (resampling a dense track at a lower rate) builds only the columns of the
    segments that hold samples. Unsorted samples get the whole table, then chunks of
    ``chunk`` samples.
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
    if m <= _FEW and nseg > 8 * _FEW:
        # a few samples (the last key of a grid through keys): one table of one segment
        # each, not a placement of every key
        tc = np.clip(flat, lo, hi)
        idx = _segments(t, tc)
        zero = np.zeros(1, dtype=np.intp)
        for i in range(m):
            s = int(idx[i])
            kernel(tc[i:i + 1], zero, build(s, s + 1, None), out[i:i + 1].T)
        return out.reshape(nt.shape + (k,))
    if m > 1 and not (flat[1:] >= flat[:-1]).all():
        tab = build(0, nseg, None)
        for i in range(0, m, chunk):
            tc = np.clip(flat[i:i + chunk], lo, hi)
            kernel(tc, _segments(t, tc), tab, out[i:i + chunk].T)
        return out.reshape(nt.shape + (k,))
    pos = _place(flat, t[1:])
    # only samples before i_lo or from i_hi on need clamping
    i_lo, i_hi = int(np.searchsorted(flat, lo, "left")), int(np.searchsorted(flat, hi, "right"))
    starts = np.arange(0, nseg, key_chunk)
    # sample split points: segment chunk [s, e) takes t[s] <= tc < t[e] (clamped ends included)
    cuts = np.concatenate([[0], pos[starts[1:] - 1], [m]])
    for j, s in enumerate(starts):
        i0, i1 = int(cuts[j]), int(cuts[j + 1])
        if i0 == i1:
            continue
        e = min(s + key_chunk, nseg)
        idx = _sorted_segments(pos, i0, i1, s, nseg)
        if 2 * (i1 - i0) < e - s:          # sparse: build the used segments only
            new = np.empty(idx.shape[0], dtype=bool)
            new[0] = True
            np.not_equal(idx[1:], idx[:-1], out=new[1:])
            tab = build(s, e, idx[new])
            if new.all() and i1 - i0 <= chunk:
                # one sample per segment (a grid coarser than the keys): the table's
                # columns are the samples' own, in order: evaluated in place, no gather
                tc = flat[i0:i1]
                if i0 < i_lo or i1 > i_hi:
                    tc = np.clip(tc, lo, hi)
                kernel(tc, None, tab, out[i0:i1].T)
                continue
            idx = np.cumsum(new)
            idx -= 1                       # column of each sample's segment in tab
        else:
            tab = build(s, e, None)
        for i in range(i0, i1, chunk):
            i2 = min(i + chunk, i1)
            tc = flat[i:i2]
            if i < i_lo or i2 > i_hi:
                tc = np.clip(tc, lo, hi)
            kernel(tc, idx[i - i0:i2 - i0], tab, out[i:i2].T)
    return out.reshape(nt.shape + (k,))


def _constant(value, nt):
    return np.broadcast_to(value, nt.shape + value.shape[-1:]).copy()


class _Scratch:
    """Reusable float64 buffers for a kernel's temporaries, handed out in any shape.

    ``ws("name", *shape)`` returns a C-contiguous view of a flat buffer kept across chunks.
    Allocating and freeing MB-sized temporaries per chunk lets glibc hand memory back to the
    OS and fault it in again on the next chunk (measured: 2x slower kernels at some chunk
    sizes); reusing the buffers keeps the throughput the same at every size.
    """

    def __init__(self):
        self._bufs = {}

    def __call__(self, name, *shape):
        n = math.prod(shape)
        b = self._bufs.get(name)
        if b is None or b.shape[0] < n:
            b = self._bufs[name] = np.empty(n)
        return b[:n].reshape(shape)


# ----------------------------------------------------------------------------- trig helpers

def _cos_sin_2x(h, c=None, s=None):
    """``(cos 2h, sin 2h)`` of (m,) half angles ``h`` (any finite values), from ``tau = tan h``.

    ``k = 2 / (1 + tau^2)``, ``cos = k - 1``, ``sin = tau k`` (tangent half-angle formulas):
    numpy's float64 ``tan`` is a SIMD loop while ``sin`` and ``cos`` call scalar libm, so one
    ``tan`` and five arithmetic ops cost about a quarter of ``sin`` + ``cos``. Accurate to
    ~1.5 ulp (absolute) for every angle (at ``2h = pi``, ``tau`` ~ 1.6e16 and ``tau^2`` is still
    finite). ``c``, ``s``: optional (m,) outputs (``s`` may be ``h`` itself).
    """
    tau = np.tan(h, out=s)
    k = np.multiply(tau, tau, out=c)
    k += 1.0
    np.divide(2.0, k, out=k)
    tau *= k
    k -= 1.0
    return k, tau


# ----------------------------------------------------------------------------- slerp

def sample_slerp(times, quats, new_times) -> np.ndarray:
    """Piecewise slerp through the keys, clamped outside ``[times[0], times[-1]]``.

    Keys are normalized and sign-fixed first, so each segment takes the shorter arc
    (the same curve as scipy's ``Slerp``). Returns unit quaternions ``new_times.shape + (4,)``.
    """
    t, qt = _check_key_quats(times, quats)
    nt = _check_new_times(new_times)
    if t.shape[0] == 1:
        return _constant(qt[:, 0].copy(), nt)

    def build(s, e, cols):
        # rows: t_i, half arc rate w_i / (2 dt_i), p (4), r (4)
        j0, j1 = _ends(e - s, cols)
        tk, qk = t[s:e + 1], qt[:, s:e + 1]
        p = qk[:, j0]
        r, w = _cm_basis(p, qk[:, j1])
        tab = np.empty((10, w.shape[0]))
        tab[0] = tk[j0]
        w *= 0.5
        np.divide(w, tk[j1] - tab[0], out=tab[1])
        tab[2:6] = p
        tab[6:10] = r
        return tab

    ws = _Scratch()

    def kernel(tc, idx, tab, out):
        m = tc.shape[0]
        g = tab if idx is None else np.take(tab, idx, axis=1, mode="clip", out=ws("g", 10, m))
        h = np.subtract(tc, g[0], out=ws("h", m))
        h *= g[1]
        c, s = _cos_sin_2x(h, ws("c", m), h)
        p, r = g[2:6], g[6:10]
        p *= c
        r *= s
        np.add(p, r, out=out)

    return _run(t, nt, 4, build, kernel)


def slerp_rows(a, b, u, out=None, ws=None) -> np.ndarray:
    """Shortest-arc slerps of unit component-major rows ``a`` -> ``b`` (4, m) at ``u`` (m,).

    The curve of :func:`sample_slerp` between two keys (``b`` is negated where ``a.b < 0``,
    as the samplers' sign fix does; the same Gram-Schmidt form ``a cos(uw) + r sin(uw)``;
    ``u = 0`` gives ``a`` exactly), for callers that already know each sample's pair of keys
    and its parameter ``u`` in [0, 1] (no segment search, no key table). ``out``: optional
    (4, m) result; ``ws``: a :class:`_Scratch` for the temporaries (reused by a caller that
    evaluates chunk after chunk). Evaluated in chunks of ``_CHUNK`` samples.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    m = u.shape[0]
    if out is None:
        out = np.empty((4, m))
    ws = ws or _Scratch()
    for i in range(0, m, _CHUNK):
        j = min(i + _CHUNK, m)
        n = j - i
        ai, bi = a[:, i:j], b[:, i:j]
        c = np.einsum("ij,ij->j", ai, bi, out=ws("sr_c", n))
        sg = np.less(c, 0.0, out=ws("sr_sg", n))   # the samplers' rule: flip when a.b < 0
        sg *= -2.0
        sg += 1.0
        c *= sg
        r = np.multiply(bi, sg, out=ws("sr_r", 4, n))
        r -= np.multiply(ai, c, out=ws("sr_t", 4, n))   # b (sign-fixed) - (a.b) a
        s = np.einsum("ij,ij->j", r, r, out=ws("sr_s", n))
        np.sqrt(s, out=s)
        h = np.arctan2(s, c, out=ws("sr_h", n))
        h *= 0.5
        h *= u[i:j]
        cs, sn = _cos_sin_2x(h, ws("sr_cs", n), h)
        np.maximum(s, TINY, out=s)
        sn /= s
        o = out[:, i:j]
        np.multiply(ai, cs, out=o)
        r *= sn
        o += r
    return out


# ----------------------------------------------------------------------------- bezier
# Component-major helpers: quaternions as (4, m) rows x, y, z, w (1-D contiguous ufunc loops,
# much faster than (m, 4) arrays with (m, 1) broadcasts).

def _cm_dot(a, b):
    """Dot products of (4, m) rows -> (m,) (einsum: one pass, faster than 4 row products)."""
    return np.einsum("ij,ij->j", a, b)


def _cm_basis(p, q):
    """Unit tangent ``r`` at ``p`` toward ``q`` and arc angle ``w`` (see
    :func:`~.quat._slerp_unit`) of unit (4, m) rows: ``slerp(p, q, u) = p cos(uw) + r sin(uw)``."""
    c = _cm_dot(p, q)
    r = q - p * c
    s = np.sqrt(_cm_dot(r, r))
    r /= np.maximum(s, TINY)
    return r, np.arctan2(s, c)


def _gs_slerp(a, b, hu, out, ws):
    """Great-circle slerps of unit component-major rows ``a`` -> ``b`` (..., 4, m), into ``out``.

    ``hu``: *half* the parameter, ``u / 2`` (m,); ``out`` may be any (strided) view of the
    right shape, e.g. the transposed result rows; leading axes batch several slerps in one
    set of ufunc calls; ``ws``: a :class:`_Scratch` for the temporaries. Gram-Schmidt form (see
    :mod:`.quat`): ``r = b - (a.b) a``, ``w = atan2(|r|, a.b)``, result
    ``a cos(uw) + r sin(uw) / |r|``; cos and sin come from :func:`_cos_sin_2x`.
    """
    lead = a.shape[:-2]
    m = a.shape[-1]
    c = np.einsum("...im,...im->...m", a, b, out=ws("sl_c", *lead, m))
    r = np.multiply(a, c[..., None, :], out=ws("sl_r", *lead, 4, m))
    np.subtract(b, r, out=r)
    s = np.einsum("...im,...im->...m", r, r, out=ws("sl_s", *lead, m))
    np.sqrt(s, out=s)
    th = np.arctan2(s, c, out=ws("sl_th", *lead, m))
    th *= hu
    cs, sn = _cos_sin_2x(th, c, th)
    np.maximum(s, TINY, out=s)
    sn /= s
    r *= sn[..., None, :]
    ac = np.multiply(a, cs[..., None, :], out=ws("sl_a", *lead, 4, m))
    return np.add(ac, r, out=out)


def _tangents(tp, qp, k0, k1):
    """Per-key data of the Bezier control points for keys ``k0..k1-1``.

    ``tp`` (N + 2,), ``qp`` (4, N + 2): key times and sign-fixed unit keys, padded with one
    column on each side (``tp`` repeats the end times, ``qp`` is zero there). Returns
    ``(uq, rate)``: ``rate`` (m,) is ``|V_k|``, the S3 arc speed of the key's body-frame
    angular velocity ``V_k`` (see :func:`sample_bezier`), and ``uq = q_k (V_k / |V_k|, 0)``
    (4, m) the unit tangent of S3 at ``q_k`` along it, so that
    ``q_k exp(V_k x) = q_k cos(|V_k| x) + uq sin(|V_k| x)``.

    Interior keys: ``q_k^-1 s_k`` is proportional to ``q_k^-1 (2 (q_{k-1}.q_k) q_k - q_{k-1}
    + q_{k+1})``, with scalar part ``q_{k-1}.q_k + q_k.q_{k+1}`` and the vector part ``v`` of
    ``q_k^-1 d``, ``d = q_{k+1} - q_{k-1}``. ``log`` only needs their ratio (``atan2``), so the
    bisector is never normalized, and ``q_k (v, 0) = d - (q_k.d) q_k`` (``q_k q_k^-1 d = d``):
    the tangent direction is the chord ``d`` made orthogonal to ``q_k``. At the track's ends
    the missing neighbour is the zero padding, which gives the chord rule ``log(q_0^-1 q_1)``,
    ``-log(q_{N-1}^-1 q_{N-2})``.
    """
    n = tp.shape[0] - 2
    cur = qp[:, k0 + 1:k1 + 1]
    cc = _cm_dot(qp[:, k0:k1 + 1], qp[:, k0 + 1:k1 + 2])   # q_{k-1}.q_k for k0..k1
    cp, cn = cc[:-1], cc[1:]
    uq = np.subtract(qp[:, k0 + 2:k1 + 2], qp[:, k0:k1])   # d
    r = np.multiply(cur, cn - cp)                          # (q_k.d) q_k
    uq -= r
    nv = _cm_dot(uq, uq)
    np.sqrt(nv, out=nv)
    cn = cn + cp
    rate = np.arctan2(nv, cn, out=cn)
    rate *= 2.0
    if k0 == 0:
        rate[0] *= 0.5                       # ends: one segment, not a mean of two
    if k1 == n:
        rate[-1] *= 0.5
    rate /= tp[k0 + 2:k1 + 2] - tp[k0:k1]   # t_{k+1} - t_{k-1}: twice the mean duration
    np.maximum(nv, TINY, out=nv)
    uq /= nv
    return uq, rate


def _padded_times(t):
    return np.concatenate([t[:1], t, t[-1:]])


class _PaddedTimes:
    """``_padded_times(t)`` for slices (step 1) without the copy: a view of ``t`` inside,
    a new array only for a slice that reaches a padded end (evaluating a few samples of a
    long track, e.g. its last one, reads a few times, not all of them)."""
    __slots__ = ("t", "shape")

    def __init__(self, t):
        self.t = t
        self.shape = (t.shape[0] + 2,)

    def __getitem__(self, sl):
        a, b, step = sl.indices(self.shape[0])
        if step != 1:
            raise IndexError("_PaddedTimes takes slices of step 1")
        n = self.t.shape[0]
        if a >= 1 and b <= n + 1:
            return self.t[a - 1:max(a - 1, b - 1)]
        idx = np.clip(np.arange(a, max(a, b)) - 1, 0, n - 1)
        return self.t[idx]


def bezier_control_points(times, quats):
    """Outgoing/incoming control points ``(a, b)``, each (N, 4), of :func:`sample_bezier`.

    ``quats`` must be unit and sign-fixed. Segment ``n`` (key ``n`` to ``n + 1``) has control
    points ``quats[n], a[n], b[n+1], quats[n+1]``; ``a[-1]`` and ``b[0]`` are unused (equal to
    the key). Exposed for tests and plots.
    """
    t = check_times(times)
    q = as_quats(quats)
    n = t.shape[0]
    if n < 2:
        return q.copy(), q.copy()
    qp = np.zeros((4, n + 2))
    qp[:, 1:-1] = q.T
    uq, rate = _tangents(_padded_times(t), qp, 0, n)
    dt = np.diff(t)
    a, b = q.T.copy(), q.T.copy()
    c, s = _cos_sin_2x(rate[:-1] * dt / 6.0)           # exp(V_n dt_n / 3)
    a[:, :-1] = a[:, :-1] * c + uq[:, :-1] * s
    c, s = _cos_sin_2x(rate[1:] * dt / 6.0)            # exp(-V_n dt_{n-1} / 3)
    b[:, 1:] = b[:, 1:] * c - uq[:, 1:] * s
    return a.T.copy(), b.T.copy()


def _bezier_table(tp, qp, s, e, cols=None):
    """Component-major table (29, m) of :func:`sample_bezier` for segments ``s..e-1``, or for
    segments ``s + cols`` only (see :func:`_ends`).

    ``tp``, ``qp``: padded times and keys (see :func:`_tangents`). Rows: ``t_n``, ``1/dt_n``,
    the *half* arc angles ``w1/2, w2/2, w3/2`` of the first De Casteljau level (arcs
    ``q_n -> a_n``, ``a_n -> b_{n+1}``, ``b_{n+1} -> q_{n+1}``), then the start point ``p`` and
    unit tangent ``r`` of each of those arcs (8 rows per arc; the arc is ``p cos(uw) + r sin(uw)``).

    The outer arcs come straight from the key tangents: ``q_n -> a_n = q_n exp(V_n dt_n / 3)``
    has ``p = q_n``, ``r = uq_n``, ``w1 = |V_n| dt_n / 3`` (at most 2 pi / 3, so it is the short
    arc); ``b_{n+1} = q_{n+1} exp(-V_{n+1} dt_n / 3)`` and the arc ``b_{n+1} -> q_{n+1}`` has
    ``r = uq_{n+1} cos w3 + q_{n+1} sin w3``. Only the middle arc needs a Gram-Schmidt basis.
    """
    uq, rate = _tangents(tp, qp, s, e + 1)        # keys s..e
    j0, j1 = _ends(e - s, cols)
    tk, qk = tp[s + 1:e + 2], qp[:, s + 1:e + 2]
    t0 = tk[j0]
    tab = np.empty((29, t0.shape[0]))
    tab[0] = t0
    dt = tk[j1] - t0
    np.divide(1.0, dt, out=tab[1])
    dt *= 1.0 / 6.0
    np.multiply(rate[j0], dt, out=tab[2])
    np.multiply(rate[j1], dt, out=tab[4])
    q0, q1 = qk[:, j0], qk[:, j1]
    u0, u1 = uq[:, j0], uq[:, j1]
    p0, r0, a, r1, b, r2 = (tab[5 + 4 * k:9 + 4 * k] for k in range(6))
    p0[...] = q0
    r0[...] = u0
    c, sn = _cos_sin_2x(tab[2])
    np.multiply(q0, c, out=a)
    a += u0 * sn
    c, sn = _cos_sin_2x(tab[4])
    np.multiply(q1, c, out=b)
    b -= u1 * sn
    np.multiply(u1, c, out=r2)
    r2 += q1 * sn
    cab = _cm_dot(a, b)
    np.multiply(a, cab, out=r1)
    np.subtract(b, r1, out=r1)
    sab = np.sqrt(_cm_dot(r1, r1))
    r1 /= np.maximum(sab, TINY)
    np.arctan2(sab, cab, out=tab[3])
    tab[3] *= 0.5
    return tab


def _samples_on_keys(t, nt):
    """``(key index, hit)`` of a sorted ``nt``: ``hit`` marks the samples that fall exactly
    on a key time (not the last key: u = 1 there is evaluated), ``key index`` is that key;
    ``None`` when ``nt`` is not sorted or no sample does."""
    flat = nt.reshape(-1)
    if flat.shape[0] == 0 or (flat.shape[0] > 1 and not (flat[1:] >= flat[:-1]).all()):
        return None
    k = _place(t[:-1], flat) if t.shape[0] > 2 else np.zeros(flat.shape[0], np.intp)
    np.minimum(k, t.shape[0] - 2, out=k)
    hit = t[k] == flat
    if not hit.any():
        return None
    return k, hit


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

    Cost: per key, the tangent (one ``atan2``) and per segment the first-level arcs (their
    outer two come from the tangents, the middle one needs an ``atan2``); per sample the
    gather of 29 table rows and six slerps, each one ``tan`` (plus an ``atan2`` and a
    ``sqrt`` on levels 2 and 3). What bounds it is memory traffic, not the math: about 30
    ufunc passes over (4, m) rows per chunk (bench/core.py prints the split).
    """
    return sample_bezier_keys(bezier_keys(times, quats), new_times)


def bezier_keys(times, quats, dots=False, out=None):
    """The checked keys of :func:`sample_bezier`: ``(times, rows)``, the key times (N,) and
    the normalized, sign-fixed keys component-major (4, N) (a view into a zero-padded
    buffer); with ``dots``, ``(times, rows, dots)``, the dots of consecutive rows (N - 1,)
    (None if the keys were normalized by the reference path). Computed once, they serve
    :func:`sample_bezier_keys` and a resample's cost (``pipeline.playback.quat_resample_cost``'s
    ``p`` and ``pdots``). ``out``: the buffers to fill, ``(4, N + 2)`` and ``(N - 1,)``
    float64 (the rows are a view of the first, the dots the second), new ones when None."""
    return _check_key_quats(times, quats, pad=1, dots=dots, out=out)


def sample_bezier_keys(keys, new_times, on_key=None) -> np.ndarray:
    """:func:`sample_bezier` of keys checked by :func:`bezier_keys`. ``on_key``: the
    ``(key index, hit)`` of the samples when the caller has placed them already (``hit``:
    exactly on a key time other than the last one, ``key index`` that key; other entries
    unused), the same as the sampler finds itself for sorted ``new_times``."""
    t, qt = keys[:2]
    nt = _check_new_times(new_times)
    n = t.shape[0]
    if n == 1:
        return _constant(qt[:, 0].copy(), nt)
    if on_key is None:
        on_key = _samples_on_keys(t, nt)
    elif not on_key[1].any():
        on_key = None
    if on_key is not None:
        # samples at a key time are that key (u = 0: every De Casteljau level returns its
        # first point), so only the others need the curve: a 120 fps track resampled at
        # 60 or 30 fps evaluates nothing, a 50 fps grid one sample in five fewer
        flat = nt.reshape(-1)
        out = np.empty((flat.shape[0], 4))
        at, hit = on_key
        m = flat.shape[0]
        s = int(at[1] - at[0]) if m > 2 else 0
        if (s > 0 and hit[:-1].all() and at[0] >= 0 and at[0] + s * (m - 2) < n
                and (at[1:-1] - at[:-2] == s).all()):
            # every sample but the last on a key, every s keys (a 120 fps track at 60 or
            # 30 fps): a strided copy of the keys
            out[:-1].T[...] = qt[:, int(at[0]):int(at[0]) + s * (m - 2) + 1:s]
            if hit[-1]:
                out[-1] = qt[:, int(at[-1])]
                return out if nt.ndim == 1 else out.reshape(nt.shape + (4,))
            rest = np.array([m - 1])
        else:
            # every sample's key (the others overwritten); "clip": no bounds pass (at < N);
            # from the padded buffer itself (np.take copies a strided view whole first)
            np.take(qt.base, at + 1, axis=1, mode="clip", out=out.T)
            if hit.all():
                return out if nt.ndim == 1 else out.reshape(nt.shape + (4,))
            rest = ~hit
        out[rest] = _bezier_eval(t, qt, flat[rest])
        return out if nt.ndim == 1 else out.reshape(nt.shape + (4,))
    return _bezier_eval(t, qt, nt)


def _bezier_eval(t, qt, nt):
    """The curve of :func:`sample_bezier` at ``nt`` from its checked keys (``qt``: the padded
    component-major rows of :func:`_check_key_quats`)."""
    qp = qt.base
    tp = _PaddedTimes(t)

    ws = _Scratch()

    def kernel(tc, idx, tab, out):
        m = tc.shape[0]
        g = tab if idx is None else \
            np.take(tab, idx, axis=1, mode="clip", out=ws("g", 29, m))   # gathered copy
        u = np.subtract(tc, g[0], out=ws("u", m))
        u *= g[1]
        np.clip(u, 0.0, 1.0, out=u)
        h = g[2:5]                         # first level: 3 precomputed arcs, p cos + r sin
        h *= u
        c, s = _cos_sin_2x(h, ws("c", 3, m), h)
        arcs = g[5:29].reshape(3, 2, 4, m)
        p, r = arcs[:, 0], arcs[:, 1]
        p *= c[:, None, :]
        r *= s[:, None, :]
        p += r
        u *= 0.5                           # _gs_slerp takes the half parameter
        d = _gs_slerp(p[:2], p[1:], u, ws("d", 2, 4, m), ws)     # second level: 2 slerps
        _gs_slerp(d[0], d[1], u, out, ws)                        # third level

    return _run(t, nt, 4, lambda s, e, cols: _bezier_table(tp, qp, s, e, cols), kernel,
                chunk=_CHUNK // 2)


# ----------------------------------------------------------------------------- step / cubic

def sample_step(times, values, new_times) -> np.ndarray:
    """Hold the previous key (STEP), clamped: ``values[i]`` for ``times[i] <= t < times[i+1]``.

    Works for quaternions and any (N, k) values; returns ``new_times.shape + (k,)``.
    Values are returned as given (no normalization or sign fixing).
    """
    t = check_times(times)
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
    t = check_times(times)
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
        def build(s, e, cols):
            # per segment: t_k, td, v_k, td*b_k, v_{k+1}, td*a_{k+1} (component-major)
            j0, j1 = _ends(e - s, cols)
            tk, vk, ak, bk = t[s:e + 1], v[s:e + 1], a[s:e + 1], b[s:e + 1]
            dt = tk[j1] - tk[j0]
            return np.concatenate([tk[None, j0], dt[None], vk[j0].T, bk[j0].T * dt,
                                   vk[j1].T, ak[j1].T * dt])

        def kernel(tc, idx, tab, out):
            g = tab if idx is None else np.take(tab, idx, axis=1, mode="clip")
            s = (tc - g[0]) / g[1]
            s2 = s * s
            s3 = s2 * s
            h01 = 3.0 * s2 - 2.0 * s3
            h00 = 1.0 - h01
            h10 = s3 - 2.0 * s2 + s
            h11 = s3 - s2
            o = 2
            np.add(g[o:o + k] * h00 + g[o + k:o + 2 * k] * h10 + g[o + 2 * k:o + 3 * k] * h01,
                   g[o + 3 * k:o + 4 * k] * h11, out=out)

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
