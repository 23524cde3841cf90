"""The fast path of :func:`~.reduce.reduce_keys` for quaternion LINEAR (slerp) tracks.

Same greedy farthest reach and the same exact final measurement as the generic path, but
the segment checks work on the *keys* and their dot products, and the probes inside the
input intervals are only evaluated where a bound says they could matter:

* error at an interior key ``k`` of a candidate segment ``i -> j`` (slerp at ``u``): with
  ``alpha = Q_k . Q_i``, ``beta`` = ``Q_k``'s coordinate along the arc's unit tangent at
  ``Q_i`` (``(Q_k . Q_j - c alpha) / sin w``), the half error angle ``theta`` satisfies
  ``cos theta = cos(gamma) cos(Delta)`` (spherical Pythagoras) with ``sin^2 gamma = 1 -
  alpha^2 - beta^2`` (distance from the arc's great circle) and ``Delta = atan2(beta, alpha) -
  u w`` (along it): ``E = 1 - alpha^2 - beta^2 + Delta^2`` is ``theta^2`` to a relative
  ``theta^2`` and costs one ``atan2``, no sine or cosine per probe;
* the probes inside input interval ``k``: both the input's playback and the segment's are
  constant-speed great-circle arcs over that interval, so (slerp weights ``W0 + W1 <=
  1 / cos(a/2)``, ``|dW/da| <= 0.14 a`` for arcs ``a <= 0.5`` rad, ``|a - b| <= 2 theta``)
  the error inside is at most ``(1 + kappa_k)`` times the larger error at its two keys, with
  ``kappa_k = 0.6 (a_k + 2 L) + a_k^2 + L^2`` (``a_k`` the interval's arc, ``L`` the half
  bound). Segments whose keys pass with that factor (the table: the track's largest first,
  the segment's own for the few near the bound) pass; the few within it of the bound
  (and any near the rounding margin) are evaluated exactly at every probe, with the generic
  kernels;
* (the table's segments within that factor) ``E`` at the inner probes themselves: the
  input's probe at fraction ``f`` of interval ``K`` is ``W0 Q_K + W1 Q_K+1`` (slerp weights
  ``sin((1 - f) a) / sin a``, ``sin(f a) / sin a``), so its ``alpha`` and its dot with the
  segment's end are the same combination of the keys' (tabulated) dots, and ``E`` holds at
  that point as at a key (:meth:`SlerpTrack.probe_status`; the weights' rounding moves the
  point by a few ulps: one more ``_ABS`` of margin). Only the segments within the rounding
  margin of the bound at a probe are left to the exact evaluation.

The greedy: ends up to ``_TABLE`` intervals from every key at once (exact farthest within it,
no monotonicity assumed; the dots and the middle-key screens of every length in blocks of
starts, the ambiguous segments of every length checked at the end, a start staying
undecided below them); the starts the walk can reach whose table end is ``_TABLE`` (found
by closure: key 0, ends of short segments, ends of resolved long ones) are resolved together,
one closure round per step along the chains of long segments, in windows of ends (9-16,
17-32, 33-64: exact farthest in each, the next window looked at when the farthest is within
``_SCAN`` of its edge; in a window, on its keys laid out keys-major, the middle key screens
every length at once, each start's longest candidate is checked in full, twice going down,
then all the remaining candidates of the starts left at once), beyond by galloping +
bisection per segment. The segments the screen leaves ambiguous are taken as passing by the
rounds (they nearly always do) and checked exactly once at the end, all rounds at once and
only at the intervals their bound does not clear; every start's end is then settled window
by window as above, and the closure goes on from the settled ends the rounds did not
follow (so the ends are those of checking each window exactly before the next). The
table screens each length's middle key by its distance from the chord's great circle first
(a lower bound of its error, no ``atan2``, no division: on slices of tabulated dots, for
every start at once). The path is then read off by pointer doubling: a few squarings, then
the keys of the image of the last jump that a kept key leads to (the greedy's chains from
other starts have merged into the path there; else the doubling goes on). No Python loop
per key or per kept segment (except segments longer than 64 intervals, which are few by
construction). A track's per-key arrays are rows of one buffer, pooled between tracks; the
keys' unit component rows, their consecutive dots (the table's first row itself) and the
inner-probe factors are computed in one pass of L2-sized blocks (:func:`unit_rows`); the
table's per-length temporaries and its ambiguous segments' probe arrays live in rows of
that buffer free at the time (fresh arrays of 10^4-10^5 elements cost page faults: about
a thousand per 10^5-key track, some 2 us each).

The final measurement: errors at every key, the interval bound, and exact evaluation of
every probe of each interval whose bound reaches the largest key error or the limit; so the
returned maximum is the measured maximum over all probes, and violations are repaired as in
the generic path. The walk hands over the largest key error it met in each chosen segment,
so the key errors are recomputed only in the few segments that can reach that threshold
(the same intervals are flagged).
"""
from __future__ import annotations

import numpy as np

from .quat import TINY as _TINY, fix_sign_flips, normalize

#: ends tabulated for every key at once
_TABLE = 8
#: ends checked past the farthest passing one (non-interval feasibility)
_SCAN = 3
#: windows at least this wide are checked all lengths at once, narrower ones by each start's
#: longest candidate (the middle key's screen) first (the widest window, 33-64, is narrower:
#: :meth:`SlerpTrack._window_all` is the all-at-once check the tests compare the walk with)
_DESCEND = 64
#: longest segment found by windows (longer ones: galloping + bisection per segment)
_WINDOW_MAX = 64
#: longest-candidate steps of a window (on its rows) before the remaining candidates are
#: checked all at once (ragged)
_DENSE = 2
#: key offsets in a window
_KEYS = np.arange(_WINDOW_MAX + 2)


def _windows(table):
    """Windows of segment lengths for the starts whose table end is ``table``: (9, 16),
    (17, 32), (33, 64) for a table of 8."""
    out, lo = [], table
    while lo < _WINDOW_MAX:
        out.append((lo + 1, min(2 * lo, _WINDOW_MAX)))
        lo = 2 * lo
    return tuple(out)
#: starts per block of the table's dot products and screens (a block's (8, B) operands fit
#: in the L2 cache)
_SCREEN_BLOCK = 8192
#: keys per block of unit_rows' passes (the operands of a block fit in the L2 cache)
_TAB_BLOCK = 16384
#: tracks shorter than this: the table's dots and screens row by row
_SCREEN_MIN = 2048
#: elements per chunk of the ragged evaluations (bounds temporaries to a few MB)
_CHUNK = 1 << 16
#: relative margin of the screening (rounding of E, E vs theta^2 is added per bound)
_REL = 1e-6
#: chords shorter than this (sine of the half angle) are checked exactly
_SHORT = 1e-6
#: absolute rounding of E (dot products of unit float64 quaternions)
_ABS = 4e-15


def dot(a, b):
    """Row-wise dot product of (..., 4) arrays (broadcast)."""
    return np.einsum("...k,...k->...", a, b)


def angle_unit(r, q):
    """Rotation angle between unit quaternions ``r`` and ``q`` (broadcast), in [0, pi]:
    ``2 atan2(|q - (r.q) r|, |r.q|)`` (Gram-Schmidt form: accurate at 0 and near pi)."""
    c = dot(r, q)
    d = q - c[..., None] * r
    return 2.0 * np.arctan2(np.sqrt(dot(d, d)), np.abs(c))


def slerp_short(p, q, u):
    """Shortest-path slerp of unit ``p``, ``q`` (broadcast, (..., 4)) at ``u`` (...,)."""
    c = dot(p, q)
    sg = np.where(c < 0, -1.0, 1.0)
    q = q * sg[..., None]
    c = c * sg
    r = q - c[..., None] * p
    s = np.sqrt(dot(r, r))
    w = np.arctan2(s, c) * u
    return p * np.cos(w)[..., None] + r * (np.sin(w) / np.maximum(s, _TINY))[..., None]


def _cdot(C, a, b):
    """Dot products of keys ``a`` and ``b`` (index arrays) from component rows ``C`` (4, N)."""
    return C[0, a] * C[0, b] + C[1, a] * C[1, b] + C[2, a] * C[2, b] + C[3, a] * C[3, b]


def consecutive_dots(C):
    """``Q_k . Q_{k+1}`` (N - 1,) from component rows ``C``, summed ``((x + y) + z) + w``."""
    m = C.shape[1] - 1
    return _consecutive(C, np.empty(m), np.empty(m))


def _dot4(a, b):
    """Dot products of component lists ``a``, ``b`` (4 arrays each) in the order of
    :func:`dot`'s einsum, ``(a0 b0 + a2 b2) + (a1 b1 + a3 b3)`` (bitwise the same)."""
    s = a[0] * b[0]
    s += a[2] * b[2]
    u = a[1] * b[1]
    u += a[3] * b[3]
    s += u
    return s


def _slerp_rows(C, a, b, u):
    """``slerp_short(Q[a], Q[b], u)`` as 4 component arrays of ``u``'s shape (P, M) (or
    broadcast (P, 1)), from component rows ``C`` (4, N) and index arrays ``a``, ``b`` (M,):
    the same operations in the same order."""
    p = [C[k, a] for k in range(4)]
    q = [C[k, b] for k in range(4)]
    c = _dot4(p, q)
    neg = c < 0
    if neg.any():
        sg = np.where(neg, -1.0, 1.0)
        q = [x * sg for x in q]
        c = c * sg
    r = []
    for k in range(4):
        x = c * p[k]
        np.subtract(q[k], x, out=x)
        r.append(x)
    s = np.sqrt(_dot4(r, r))
    w = np.arctan2(s, c) * u
    sw = np.sin(w)
    np.cos(w, out=w)
    sw /= np.maximum(s, _TINY)
    out = []
    for k in range(4):
        o = p[k] * w
        o += r[k] * sw
        out.append(o)
    return out

def _row_max(r, d, e):
    """Per distinct row of ``r``: its largest ``d`` and that pair's ``e``."""
    o = np.lexsort((d, r))                                # per row, its largest d last
    r, d, e = r[o], d[o], e[o]
    last = np.ones(r.shape[0], dtype=bool)
    last[:-1] = r[1:] != r[:-1]
    return r[last], d[last], e[last]


class _Win:
    """Dot products of the keys of windows (``Cw``: 4 component arrays (W, L), keys-major:
    key ``m`` of the window of start ``r`` the input key ``S_r + m``, so the per-start
    operands broadcast along long contiguous rows): ``r0`` (W, L) with the window's first
    key, :meth:`pair` any others."""

    def __init__(self, Cw):
        self.Cw = Cw
        self.L = Cw[0].shape[1]
        self.flat = [x.reshape(-1) for x in Cw]
        self.r0 = _dot4(Cw, [x[:1] for x in Cw])

    def pair(self, r, a, b):
        """Dots of keys ``a`` and ``b`` of the windows of starts ``r`` (index arrays,
        broadcast)."""
        fa = a * self.L + r
        fb = b * self.L + r
        return _dot4([x.take(fa) for x in self.flat], [x.take(fb) for x in self.flat])


def _key_E(al, be, tm, rate=None, out=None):
    """The key error measure ``E = 1 - alpha^2 - beta^2 + Delta^2`` (module docstring) with
    ``Delta = atan2(beta, alpha) - tm * rate`` (``rate`` None: ``tm`` is that product
    already); ``al`` and ``be`` are overwritten, ``out``: where E goes (else a new array)."""
    dl = np.arctan2(be, al, out=out)
    dl -= tm if rate is None else tm * rate
    dl *= dl
    be *= be
    dl -= be
    al *= al
    dl -= al
    dl += 1.0
    return dl


def _range_max(x, a, b):
    """``x[a_i:b_i].max()`` for ranges ``a_i < b_i <= len(x)``: their elements gathered one
    after the other (ragged), one ``reduceat`` (the gaps between them are not read)."""
    lens = b - a
    owner, off = _ragged(lens)
    off += a[owner]
    return np.maximum.reduceat(x.take(off), np.cumsum(lens) - lens)


def _unseen(ends, long, done):
    """The distinct long starts among ``ends`` not resolved yet (sorted)."""
    ends = np.sort(ends[long[ends]])
    keep = ~done[ends]
    keep[1:] &= ends[1:] != ends[:-1]
    return ends[keep]


def _running_max(x):
    """``np.maximum.accumulate(x, axis=0)`` by doubling (a few long operations instead of
    one per row)."""
    y = x.copy()
    k = 1
    while k < y.shape[0]:
        y[k:] = np.maximum(y[k:], y[:-k])
        k *= 2
    return y


def _settle_window(far, efar, r, d, e):
    """A window's farthest passing ends ``far`` (and their ``efar``) from its screened ones
    and its exactly passing ambiguous pairs (rows ``r``, lengths ``d``, their E ``e``)."""
    if r.size:
        r, d, e = _row_max(r, d, e)
        up = d > far[r]
        far[r[up]] = d[up]
        efar[r[up]] = e[up]


class _Round:
    """One closure round of the walk's long starts (:meth:`SlerpTrack._long_round`): the
    starts ``S``, per window looked at (rows of ``S``, screened farthest ends, their E), the
    ambiguous pairs (window, rows of it, lengths, E), whether every window was looked at;
    ``best``/``ebest`` once settled."""

    def __init__(self, S, wins, amb, full):
        self.S, self.wins, self.amb, self.full = S, wins, amb, full
        self.best = self.ebest = None


_NONE = np.zeros(0, dtype=np.intp)
#: per table length d: the interior keys whose Fkey cover a segment's d intervals
_FKEY_OFF = {d: np.array(sorted(set(range(1, d, 2)) | {d - 1})) for d in range(2, _TABLE + 1)}
_AR = np.arange(0)


def _arange(n):
    """``np.arange(n)`` (read-only: a view of a cached one)."""
    global _AR
    if _AR.shape[0] < n:
        _AR = np.arange(n)
        _AR.flags.writeable = False
    return _AR[:n]


def _ragged(lens):
    """(owner, offset) of every element of consecutive runs of the given lengths."""
    lens = np.asarray(lens, dtype=np.intp)
    tot = int(lens.sum())
    owner = np.repeat(np.arange(lens.shape[0]), lens)
    starts = np.cumsum(lens) - lens
    off = np.arange(tot) - starts[owner]
    return owner, off


def _half_bound(lim):
    """``(L, L^2, rel)`` of bound ``lim``: the half angle (on S3), its square and the relative
    margin of E vs theta^2 (and rounding)."""
    L = 0.5 * lim
    L2 = L * L
    return L, L2, _REL + 4.0 * L2


def _factors(c1, fi, fk, lim, sb, B):
    """:func:`_factor_block` of every interval of the dots ``c1``, in blocks of ``B`` (the
    operands stay in L2), and the track's ends of ``fk``; returns the largest factor."""
    m = c1.shape[0]
    fmax = -np.inf
    for s0 in range(0, m, B):
        fmax = _factor_block(c1, fi, fk, s0, min(s0 + B, m), lim, sb, fmax)
    fk[0] = fi[0]
    fk[-1] = fi[-1]
    return fmax


def _factor_block(c1, fi, fk, s0, s1, lim, sb, fmax, positive=False):
    """The inner-probe factors ``fi`` (``(1 + kappa)^2 (1 + rel)``, module docstring; inf for
    arcs ``a + 2 L > 0.5``) of intervals ``s0 .. s1 - 1`` from their keys' dots ``c1``, and
    ``fk`` (the larger factor of a key's two intervals) of keys ``max(s0, 1) .. s1 - 1``;
    ``sb``: float scratch of the block's size; ``positive``: every dot of the block is > 0
    (then ``|c| = c``). Returns the largest factor so far (``fmax`` and the block's).

    The block's largest factor is that of its largest arc ``amax``, computed by the same
    operations: each is non-decreasing in ``a >= 0`` (a product or sum of non-decreasing
    terms, rounded), so the largest arc gives the largest factor; an arc with ``a + 2 L >
    0.5`` exists iff ``amax + 2 L > 0.5`` (a NaN arc: neither, as ``NaN > 0.5`` is False
    element by element; ``amax`` is then NaN, and so is the result)."""
    L, L2, rel = _half_bound(lim)
    m = s1 - s0
    c, f = c1[s0:s1], fi[s0:s1]
    # the arc of each interval (half its rotation angle); only its size matters
    s = np.multiply(c, c, out=sb[:m])
    np.subtract(1.0, s, out=s)
    np.maximum(s, 0.0, out=s)
    np.sqrt(s, out=s)
    a = np.arctan2(s, c if positive else np.abs(c, out=f), out=s)
    amax = float(a.max())
    big = a + 2.0 * L > 0.5 if amax + 2.0 * L > 0.5 else None      # (rare)
    # kap = 0.6 (a + 2 L) + a^2 + L^2; fi = (1 + kap)^2 (1 + rel)
    np.multiply(a, a, out=f)
    a += 2.0 * L
    a *= 0.6
    f += a
    f += L2
    f += 1.0
    f *= f
    f *= 1.0 + rel
    if big is not None:
        f[big] = np.inf
        top = np.inf
    else:                                   # (the same operations on the largest arc)
        top = amax * amax
        top += (amax + 2.0 * L) * 0.6
        top += L2
        top += 1.0
        top *= top
        top *= 1.0 + rel
    fmax = float(np.maximum(fmax, top))                      # (NaN stays)
    lo = max(s0, 1)
    np.maximum(fi[lo - 1:s1 - 1], fi[lo:s1], out=fk[lo:s1])
    return fmax


class SlerpTrack:
    """Sign-fixed unit keys ``Q`` (N, 4) at times ``t`` of a slerp track, bound ``lim``
    (radians, rotation angle), ``probes`` points inside each interval."""

    def __init__(self, t, Q, lim, probes=4, cols=None, c1=None, buf=None, factors=None):
        """``cols``: ``Q``'s component rows (4, N) if the caller has them; ``c1``: the dots
        of consecutive keys, summed as below; ``buf``: the track's buffer if the caller
        took it (:func:`unit_rows`); ``factors``: the largest inner-probe factor when
        ``unit_rows(..., lim=lim)`` filled the factor rows of ``buf`` (None: computed here)."""
        self.t = t
        self.Q = Q
        self._cols = cols
        self._buf = buf
        self.n = n = t.shape[0]
        self.p1 = probes + 1
        self.lim = lim
        L, self.L2, self.rel = _half_bound(lim)
        self.L2lo = self.L2 * (1.0 - self.rel) - _ABS
        self.L2hi = self.L2 * (1.0 + self.rel) + _ABS
        # per interval arc (half rotation angle) and the inner-probe factor (1 + kappa)^2
        if n > 1:
            if c1 is None:
                c1 = consecutive_dots(self.columns())
            self._c1 = c1
            # the per-key arrays of the track: rows of one pooled buffer (few page faults)
            if self._buf is None:
                self._buf = _take_buffer(_ROWS, n)
            if factors is not None:                  # (unit_rows(..., lim) filled them)
                self.Fint, self.Fkey = self._row(_R_FINT, n - 1), self._row(_R_FKEY, n)
                self._fmax = float(factors)
                return
            fi = self._row(_R_FINT, n - 1)
            fk = self._row(_R_FKEY, n)
            B = min(n - 1, _TAB_BLOCK)
            self._fmax = _factors(c1, fi, fk, lim, self._row(_R_SCRATCH, B), B)
            self.Fint, self.Fkey = fi, fk

    def __getattr__(self, name):
        # (attributes not set) ``dt``, the interval lengths, on first use: the exact checks
        # take t[K + 1] - t[K] of the few intervals they need themselves
        if name == "dt" and "t" in self.__dict__:
            t = self.t
            buf = self.__dict__.get("_buf")
            out = buf[_R_DT, :t.shape[0] - 1] if buf is not None else None
            self.dt = np.subtract(t[1:], t[:-1], out=out)
            return self.dt
        raise AttributeError(name)

    def _scratch(self, rows, m):
        """The first ``m`` elements of the buffer's rows ``rows`` (scratch arrays)."""
        return [self._buf[r, :m] for r in rows]

    def _row(self, r, m, dtype=None):
        """Row ``r`` of the track's buffer, its first ``m`` elements (as ``dtype``)."""
        row = self._buf[r, :m]
        return row if dtype is None else row.view(dtype)

    # ------------------------------------------------------------------ screening
    def screen(self, I, D):
        """Screen segments ``I -> I + D`` (D >= 2) at their interior keys: status per segment,
        1 pass, 0 fail, 2 ambiguous (needs the exact check). Ragged, chunked."""
        I = np.asarray(I, dtype=np.intp)
        D = np.asarray(D, dtype=np.intp)
        out = np.empty(I.shape[0], dtype=np.int8)
        lens = D - 1
        cum = np.cumsum(lens)
        s = 0
        while s < I.shape[0]:
            base = cum[s - 1] if s else 0
            e = int(np.searchsorted(cum, base + _CHUNK, side="right"))
            e = max(e, s + 1)
            out[s:e] = self._screen(I[s:e], D[s:e])
            s = e
        return out

    def _screen(self, I, D):
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            return self._screen_kernel(I, D)

    def _screen_kernel(self, I, D):
        Q, t = self.Q, self.t
        J = I + D
        owner, off = _ragged(D - 1)
        K = I[owner] + off + 1
        qi, qj = Q[I], Q[J]
        c = dot(qi, qj)
        sn = np.sqrt(np.maximum(1.0 - c * c, 0.0))
        w = np.arctan2(sn, c)
        rate = w / (t[J] - t[I])
        tiny = sn < _SHORT                        # (nearly) equal ends: exact check
        inv = 1.0 / np.where(tiny, 1.0, sn)
        qk = Q[K]
        al = dot(qk, qi[owner])
        be = (dot(qk, qj[owner]) - c[owner] * al) * inv[owner]
        dl = np.arctan2(be, al) - (t[K] - t[I][owner]) * rate[owner]
        E = 1.0 - al * al - be * be + dl * dl
        E = np.maximum(E, 0.0)
        starts = np.cumsum(D - 1) - (D - 1)
        emax = np.maximum.reduceat(E, starts)
        efmax = np.maximum.reduceat(E * self.Fkey[K], starts)
        st = np.where(efmax <= self.L2lo, 1, np.where(emax <= self.L2hi, 2, 0)).astype(np.int8)
        st[(emax > 2.0) | tiny | ~np.isfinite(emax)] = 2   # near-antipodal, tiny chords
        st[c < 0] = 0
        return st

    # ------------------------------------------------------------------ exact
    def seg_errors(self, I, J):
        """Exact largest error over every probe of each segment ``I -> J`` (J > I)."""
        I = np.asarray(I, dtype=np.intp)
        J = np.asarray(J, dtype=np.intp)
        res = np.empty(I.shape[0])
        cum = np.cumsum(J - I)
        s = 0
        per = max(1, _CHUNK // self.p1)
        while s < I.shape[0]:
            base = cum[s - 1] if s else 0
            e = max(int(np.searchsorted(cum, base + per, side="right")), s + 1)
            owner, off = _ragged(J[s:e] - I[s:e])
            err = self._interval_errors(I[s:e][owner], J[s:e][owner], I[s:e][owner] + off)
            starts = np.cumsum(J[s:e] - I[s:e]) - (J[s:e] - I[s:e])
            res[s:e] = np.maximum.reduceat(err.max(axis=1), starts)
            s = e
        return res

    def _interval_errors(self, I, J, K):
        """Exact errors (M, p1 + 1) at the probes of input intervals ``K`` (key K, inner
        probes, key K + 1) of the playback of segments ``I -> J`` against the input's.

        The arithmetic of ``angle_unit(slerp_short(Q_K, Q_K+1, f), slerp_short(Q_I, Q_J,
        u))`` element by element (same operations in the same order, dots summed as
        :func:`dot`'s einsum does on SIMD builds: ``(x0 + x2) + (x1 + x3)``), on component
        rows laid out probe-major ((p1 + 1, M): long inner loops, no (M, p1 + 1, 4)
        temporaries); the transpose is returned."""
        C, t = self.columns(), self.t
        p1 = self.p1
        f = (np.arange(p1 + 1) / p1)[:, None]                    # 0, 1/p1, ..., 1
        tK, tK1 = t[K], t[K + 1]
        T = tK + f * (tK1 - tK)                                  # (dt[K], as it was)
        T[-1] = tK1
        tI = t[I]
        u = T
        u -= tI
        u /= t[J] - tI
        out = _slerp_rows(C, I, J, u)
        # the input's playback at the inner probes; the keys themselves at both ends
        inner = _slerp_rows(C, K, K + 1, f[1:-1])
        ref = []
        for k in range(4):
            r = np.empty_like(u)
            r[1:-1] = inner[k]
            r[0] = C[k, K]
            r[-1] = C[k, K + 1]
            ref.append(r)
        # angle_unit(ref, out)
        c = _dot4(ref, out)
        d = []
        for k in range(4):
            x = c * ref[k]
            np.subtract(out[k], x, out=x)
            d.append(x)
        err = _dot4(d, d)
        np.sqrt(err, out=err)
        np.abs(c, out=c)
        np.arctan2(err, c, out=err)
        err *= 2.0
        return err.T

    def ok(self, I, D):
        """Exact feasibility (bool per segment) after screening."""
        st = self.screen(I, D)
        amb = np.flatnonzero(st == 2)
        if amb.size:
            I = np.asarray(I)
            D = np.asarray(D)
            e = self.seg_errors(I[amb], I[amb] + D[amb])
            st[amb] = (e <= self.lim).astype(np.int8)
        return st == 1

    def probe_status(self, I, J, c, inv, rate, ekey):
        """Status (1 pass, 0 fail, 2 exact check needed) of segments ``I -> J`` (chord dot
        ``c``, 1/sine ``inv``, angular rate ``rate``; no tiny chord) from ``E`` at their
        inner probes: the input's probe at fraction ``f`` of interval ``K`` is ``W0 Q_K +
        W1 Q_K+1`` (slerp weights), so its dots with the segment's ends are the same
        combination of the keys' dots (module docstring). ``ekey``: the largest key E per
        segment (NaN: not known; a key within the rounding margin needs the exact check).
        Pass: every key's and probe's ``E`` below the lower margin; fail: a key's or a
        probe's over the upper one (and ``E <= 2``: the small-angle regime, as for keys).
        The keys' dots
        come from the table (:meth:`reach_table`) for segments it covers."""
        t, p1, n = self.t, self.p1, self.n
        D = J - I
        owner, off = _ragged(D)
        Io = I.take(owner)
        K = Io + off                                                   # intervals (M,)
        Do = D.take(owner)
        Gb = getattr(self, "_G", None)
        if Gb is not None and D.max() < Gb.shape[0]:
            flat = Gb.reshape(-1)
            a0 = flat.take(off * n + Io)                  # Q_K . Q_I     (off 0: row 0, set)
            a0[off == 0] = 1.0
            a1 = flat.take((off + 1) * n + Io)            # Q_K+1 . Q_I
            b0 = flat.take((Do - off) * n + K)            # Q_K . Q_J
            last = off == Do - 1
            b1 = flat.take((Do - off - 1) * n + K + 1)    # Q_K+1 . Q_J   (last: row 0, set)
            b1[last] = 1.0
            c1 = Gb[1].take(K)
        else:
            C = self.columns()
            Jo = J.take(owner)
            a0, a1 = _cdot(C, K, Io), _cdot(C, K + 1, Io)
            b0, b1 = _cdot(C, K, Jo), _cdot(C, K + 1, Jo)
            c1 = _cdot(C, K, K + 1)
        co, io, ro = c.take(owner), inv.take(owner), rate.take(owner)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            s = np.multiply(c1, c1)
            np.subtract(1.0, s, out=s)
            np.maximum(s, 0.0, out=s)
            np.sqrt(s, out=s)
            a = np.arctan2(s, c1, out=s)
            # S[k - 1] = sin(k a / p1), k = 1 .. p1; W1 = sin(f a) / sin a, W0 = sin((1-f) a)
            # / sin a at f = k / p1 (k = 1 .. p1 - 1): W0 is W1 reversed
            fr = (np.arange(1, p1 + 1) / p1)[:, None]
            # the (p1, M) temporaries: scratch rows of the buffer when they fit (after the
            # table's lengths: its rows are free; fresh arrays cost page faults)
            M = K.shape[0]
            if self._buf is not None and p1 * M <= n:
                S, aq, be, tq, E, tmp = (x.reshape(p1, M) for x in
                                         self._scratch(_R_LEVEL, p1 * M))
                aq, be, tq, E, tmp = aq[:-1], be[:-1], tq[:-1], E[:-1], tmp[:-1]
            else:
                S = np.empty((p1, M))
                aq, be, tq, E, tmp = (np.empty((p1 - 1, M)) for _ in range(5))
            np.multiply(fr, a, out=S)
            np.sin(S, out=S)
            sa = S[-1]
            flat = sa == 0.0
            if flat.any():                                   # equal keys: weights f, 1 - f
                S[:, flat] = fr
                sa = S[-1]
            S /= sa
            W1, W0 = S[:-1], S[-2::-1]
            np.multiply(W0, a0, out=aq)                     # (the same operations as
            aq += np.multiply(W1, a1, out=tmp)              # aq = W0 a0 + W1 a1, ...)
            np.multiply(W0, b0, out=be)
            be += np.multiply(W1, b1, out=tmp)
            be -= np.multiply(co, aq, out=tmp)
            be *= io
            # time from I of each probe, times the chord's rate
            np.multiply(fr[:-1], self.dt.take(K), out=tq)
            tq += t.take(K) - t.take(Io)
            tq *= ro
            _key_E(aq, be, tq, out=E)
            first = np.cumsum(D) - D
            emax = np.maximum.reduceat(E.max(axis=0), first)
            fail = np.logical_or.reduceat(((E > self.L2hi + _ABS) & (E <= 2.0)).any(axis=0),
                                          first)
        st = np.full(I.shape[0], 2, dtype=np.int8)
        st[(emax <= self.L2lo - _ABS) & (ekey <= self.L2lo)] = 1
        st[fail | ((ekey > self.L2hi) & (ekey <= 2.0))] = 0
        return st

    # ------------------------------------------------------------------ greedy
    def reach_table(self):
        """Farthest end within ``_TABLE`` (exact, every d checked) of every key.

        Lengths from ``_TABLE`` down, each over the keys not decided yet (a key is decided
        by its first passing length). Per length: the middle key's distance from the chord's
        great circle for every start at once (a lower bound of ``E``: no ``atan2``, no
        division; it rules out most segments), the middle key's full ``E`` for the
        undecided ones it keeps, then every other interior key of the candidates left (all
        keys at once: they mostly pass). The dot products ``Q_i . Q_{i+m}`` are tabulated
        once, and the distance screens of every length with them, in blocks of starts (the
        operands stay in cache: :meth:`_table_screen`); the ambiguous segments are checked
        (:meth:`_table_exact`) before the next length."""
        n = self.n
        best = self._row(_R_BEST, n, np.intp)
        best.fill(1)
        best[-1] = 0
        # the largest key E of each start's chosen segment (NaN: not known; no interior key: 0)
        self.segE = self._row(_R_SEGE, n)
        self.segE.fill(0.0)
        dmax = min(_TABLE, n - 1)
        if dmax < 2:
            return best
        t = self.t
        Gb = self._buf[:dmax + 1]
        G = [None] + [Gb[m, :n - m] for m in range(1, dmax + 1)]
        bad = self._table_screen(dmax)                # bad[d - 2, i]: ruled out by the screen
        self._G = Gb                            # reused by key_errors
        und = np.ones(n, dtype=bool)            # undecided starts (ends i + 1 always pass)
        und[n - 2:] = False
        # the largest inner-probe factor (Fint) of the track
        Fmax = float(self.Fint.max())
        amb, wins = [], []
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for d in range(dmax, 1, -1):
                L = n - d
                m = d // 2
                c, al, g2 = G[d][:L], G[m][:L], G[d - m][m:m + L]
                keep = np.greater(und[:L], bad[d - 2, :L], out=bad[d - 2, :L])
                k = np.flatnonzero(keep)
                if k.size == 0:
                    continue
                # (in scratch rows of the buffer: fresh arrays cost page faults; cc, inv, rate
                # are read after _table_level, the others are dead by then)
                cc, inv, rate = self._scratch(_R_MID, k.size)
                alk, sn, be, tk, t2, dl = self._scratch(_R_LEVEL, k.size)
                c.take(k, out=cc, mode="clip")                # (valid indices: no clipping)
                al.take(k, out=alk, mode="clip")
                np.multiply(cc, cc, out=sn)
                np.subtract(1.0, sn, out=sn)
                np.maximum(sn, 0.0, out=sn)
                np.sqrt(sn, out=sn)
                tiny = sn < _SHORT
                np.multiply(cc, alk, out=be)
                g2.take(k, out=t2, mode="clip")
                np.subtract(t2, be, out=be)
                np.maximum(sn, _SHORT, out=inv)
                np.divide(1.0, inv, out=inv)
                be *= inv
                np.arctan2(sn, cc, out=rate)
                t.take(k, out=tk, mode="clip")
                t[d:].take(k, out=t2, mode="clip")
                t2 -= tk
                rate /= t2
                t[m:].take(k, out=t2, mode="clip")
                t2 -= tk
                t2 *= rate                                 # (tm * rate, in place)
                _key_E(alk, be, t2, out=dl)
                odd = ~(dl <= 2.0)                         # near-antipodal or not finite
                odd |= tiny
                j = (dl <= self.L2hi) | odd
                j &= cc >= 0.0                             # (ruled out: not the shortest path)
                j = np.flatnonzero(j)
                if j.size == 0:
                    continue
                I = k.take(j)
                # _table_level's operands (scratch rows too; only read there)
                cj, ij, rj, ej, tj = self._scratch(_R_ARGS, j.size)
                for x, y in ((cc, cj), (inv, ij), (rate, rj), (dl, ej), (tk, tj)):
                    x.take(j, out=y, mode="clip")
                st, em = self._table_level(G, I, d, cj, ij, rj, ej, odd.take(j), Fmax, tj)
                w = st == 1
                won = I[w]
                und[won] = False
                wins.append((won, d, em[w]))
                w = np.flatnonzero(st == 2)
                if w.size:                      # (the start stays undecided: lower lengths)
                    jw = j.take(w)
                    amb.append((I.take(w), np.full(w.size, d), cc.take(jw), inv.take(jw),
                                rate.take(jw), em.take(w), odd.take(jw)))
        if wins:                                # (one pass over best and segE)
            won = np.concatenate([w for w, d, e in wins])
            best[won] = np.repeat([d for w, d, e in wins], [w.size for w, d, e in wins])
            self.segE[won] = np.concatenate([e for w, d, e in wins])
        if amb:
            # the ambiguous segments of every length at once: a start's farthest end is the
            # longest of its screened pass and its ambiguous lengths that pass
            I, D, c, inv, rate, em, odd = (np.concatenate(x) for x in zip(*amb))
            good = self._table_exact(I, D, c, inv, rate, em, odd)
            _settle_window(best, self.segE, I[good], D[good], em[good])
        return best

    def _table_screen(self, dmax):
        """Tabulate ``G[m][i] = Q_i . Q_{i+m}`` (rows 1 .. dmax of the buffer; row 1 the
        consecutive dots ``c1``, the others an einsum over the components, on numpy 2.4 the
        same bits as ``((x + y) + z) + w``: nothing
        depends on those bits beyond the screens' rounding margins) and screen every length ``d = 2 .. dmax`` of every start by its
        middle key ``m = d // 2``: ``(1 - L2hi - alpha^2) s2 > (Q_m . Q_d - c alpha)^2``
        (``1 - alpha^2 - beta^2 > L2hi`` times ``sin^2`` of the chord: no division) rules the
        segment out; tiny chords are kept (:meth:`_screen_fix`). In blocks of
        starts, all lengths of a block at once (2-D slices of sliding views: the block's
        operands stay in cache). Returns ``bad`` (dmax - 1, n) bool (a view of the buffer's
        rows ``_R_TM ..``: scratch during the table)."""
        n = self.n
        C = self.columns()
        buf = self._buf
        Gb = buf[:dmax + 1]
        nd = dmax - 1
        bad = buf[_R_TM].view(bool)[:nd * n].reshape(nd, n)
        K1 = 1.0 - self.L2hi
        # starts [0, nf): every row's operands inside the track (the 2-D blocks); a block's
        # screen lags its dots by dmax starts (it needs the dots of keys i .. i + dmax)
        nf = n - dmax if dmax == _TABLE and n >= _SCREEN_MIN else 0
        B = max(1, min(_SCREEN_BLOCK, n // dmax - dmax))      # (n >= _SCREEN_MIN: >= 248)
        if nf > 0:
            Bs = B + dmax
            scr = buf[_R_TM + 1:_R_TM + 4]           # scratch rows, (dmax, Bs) each
            tmp, s2b, pb = (scr[r, :dmax * Bs].reshape(dmax, Bs) for r in range(3))
            x4b = tmp[:4]
            xb = tmp[4:6]
            # W[k, m - 1, i] = C[k, i + m]
            W = np.lib.stride_tricks.sliding_window_view(C, dmax + 1, axis=1)[:, :, 1:]
            W = W.transpose(0, 2, 1)
        # row 1: the consecutive dots (the buffer's row itself when unit_rows made them)
        g1, c1 = Gb[1, :n - 1], self._c1
        if not (c1.__array_interface__["data"][0] == g1.__array_interface__["data"][0]
                and c1.strides == g1.strides):
            np.copyto(g1, c1)
        with np.errstate(invalid="ignore", over="ignore"):
            # the last starts (their rows end inside the blocks): row by row, first (the
            # blocks' last screens read them)
            for m in range(2, dmax + 1):
                if nf < n - m:
                    g = Gb[m, nf:n - m]
                    np.multiply(C[0, nf:n - m], C[0, nf + m:], out=g)
                    for k in (1, 2, 3):
                        g += C[k, nf:n - m] * C[k, nf + m:]
            r0, fix = 0, []
            for s0 in range(0, nf, B):
                s1 = min(s0 + B, nf)
                w = s1 - s0
                np.einsum("ki,kmi->mi", C[:, s0:s1], W[:, 1:, s0:s1], out=Gb[2:, s0:s1])
                r1 = s1 if s1 == nf else s1 - dmax            # the starts screened now
                w = r1 - r0
                if w <= 0:
                    continue
                # s2 = 1 - c^2 of every length; 1 - L2hi - alpha^2 of the middle keys 1 .. 4
                c = Gb[2:, r0:r1]
                s2 = np.multiply(c, c, out=s2b[:nd, :w])
                np.subtract(1.0, s2, out=s2)
                if not s2.min() >= 4.0 * _SHORT * _SHORT:
                    fix.append((r0, r1))                      # (sqrt(s2) < _SHORT there)
                x4 = np.multiply(Gb[1:5, r0:r1], Gb[1:5, r0:r1], out=x4b[:, :w])
                np.subtract(K1, x4, out=x4)
                # lengths 2m, 2m + 1 share their middle key m: (Q_m . Q_d - c alpha)^2
                for m in range(1, 5):
                    h = min(2, dmax + 1 - 2 * m)
                    r = 2 * m - 2
                    p = np.multiply(Gb[2 * m:2 * m + h, r0:r1], Gb[m, r0:r1], out=pb[:h, :w])
                    np.subtract(Gb[m:m + h, r0 + m:r1 + m], p, out=p)
                    np.multiply(p, p, out=p)
                    x = np.multiply(s2[r:r + h], x4[m - 1], out=xb[:h, :w])
                    np.greater(x, p, out=bad[r:r + h, r0:r1])
                r0 = r1
            for r0, r1 in fix:
                self._screen_fix(bad[:, r0:r1], Gb[2:, r0:r1])
            for d in range(2, dmax + 1):
                L = n - d
                if nf >= L:
                    continue
                m = d // 2
                c, al, g2 = Gb[d, nf:L], Gb[m, nf:L], Gb[d - m, nf + m:m + L]
                s2 = 1.0 - c * c
                p = g2 - c * al
                p *= p
                x = K1 - al * al
                x *= s2
                np.greater(x, p, out=bad[d - 2, nf:L])
                self._screen_fix(bad[d - 2:d - 1, nf:L], c[None])
        return bad

    @staticmethod
    def _screen_fix(bad, c):
        """The screen's exception on ``bad`` (rows of lengths, ``c`` their chords' dots):
        tiny chords kept (the exact check judges them; a no-op unless some ``1 - c^2 <
        4 _SHORT^2``: the blocks call it only then). (Segments with ``c < 0`` are ruled out with the
        middle key's ``E``.)"""
        bad &= ~(np.sqrt(np.maximum(1.0 - c * c, 0.0)) < _SHORT)       # tiny chords: kept

    def _table_exact(self, I, D, c, inv, rate, em, odd):
        """Feasibility of the table's ambiguous segments ``I -> I + D``:
        :meth:`probe_status`, the exact check for the rest and the odd ones."""
        st = np.full(I.shape[0], 2, dtype=np.int8)
        k = np.flatnonzero(~odd)
        if k.size:
            Ik = I.take(k)
            st[k] = self.probe_status(Ik, Ik + D.take(k), c.take(k), inv.take(k),
                                      rate.take(k), em.take(k))
        r = np.flatnonzero(st == 2)
        if r.size:
            st[r] = self.seg_errors(I.take(r), I.take(r) + D.take(r)) <= self.lim
        return st == 1

    def _table_level(self, G, I, d, c, inv, rate, em, odd, F, tI):
        """Screening status (1 pass, 0 fail, 2 ambiguous) of segments ``I -> I + d`` whose
        middle key passed (``em``: its error; ``odd``: for the exact check; ``F``: the
        track's largest ``Fint``; ``tI``: the starts' times): every other interior key of all
        of them at once (they mostly
        pass). A key over the bound fails the segment; one the screen cannot judge (near
        antipodal, not finite) makes it ambiguous unless another key fails it. Returns
        (status, largest key E per segment: NaN where the screen could not judge).

        Only the largest ``E - 1`` over the keys is kept per key (``+ 1`` is monotone: the
        same largest ``E``); the few segments where it exceeds 1 or is not finite (a key the
        screen cannot judge, :meth:`_table_odd`) are judged key by key again."""
        t = self.t
        mid = d // 2
        # the temporaries in scratch rows of the buffer (fresh arrays of this size cost page
        # faults); emax too (the caller copies what it keeps before the next level)
        al, be, x, dl, tm, emax = self._scratch(_R_LEVEL, I.shape[0])
        first = True
        # keys m and d - m read the same two rows of the table: one after the other (the
        # rows' lines are still in cache)
        for m in sorted(range(1, d), key=lambda m: (min(m, d - m), m)):
            if m == mid:
                continue
            G[m].take(I, out=al, mode="clip")                 # (valid indices: no clipping)
            G[d - m][m:].take(I, out=be, mode="clip")
            np.multiply(c, al, out=x)
            be -= x
            be *= inv
            e = emax if first else dl
            np.arctan2(be, al, out=e)
            t[m:].take(I, out=tm, mode="clip")
            tm -= tI
            tm *= rate
            e -= tm
            e *= e
            be *= be
            e -= be
            al *= al
            e -= al
            if not first:
                np.maximum(emax, dl, out=emax)
            first = False
        if first:
            np.copyto(emax, em)
        else:
            emax += 1.0
            np.maximum(emax, em, out=emax)
        # the inner-probe factor, the max of Fint over the segment's intervals: its largest
        # value over the track first (it decides the most; for the rest, near the bound, the
        # segment's own)
        st = np.less_equal(np.multiply(emax, F, out=x), self.L2lo).view(np.int8)
        st = 2 - st                                                # 1 pass, 2 ambiguous
        r = np.flatnonzero((st == 2) & (emax <= self.L2lo))
        if r.size:
            # Fkey[I + k] = max(Fint[I + k - 1], Fint[I + k]) (interior keys 0 < k < d): the
            # keys 1, 3, 5, .. (and d - 1) cover the intervals 0 .. d - 1, the same maximum
            Ir = I.take(r)
            fwin = self.Fkey.take(Ir[:, None] + _FKEY_OFF[d]).max(axis=1)
            fwin *= emax.take(r)
            st[r[fwin <= self.L2lo]] = 1
        st[emax > self.L2hi] = 0
        bad = ~(emax <= 2.0)
        bad |= odd
        if bad.any():
            r = np.flatnonzero(bad)
            st[r], emax[r] = self._table_odd(G, I.take(r), d, c.take(r), inv.take(r),
                                             rate.take(r), em.take(r), odd.take(r))
        return st, emax

    def _table_odd(self, G, I, d, c, inv, rate, em, odd):
        """:meth:`_table_level`'s status and key maximum (NaN: not judged) of segments with
        a key the screen cannot judge: a key over the bound fails the segment, otherwise
        it is ambiguous."""
        t = self.t
        emax = em.copy()
        fail = np.zeros(I.shape[0], dtype=bool)
        amb = odd.copy()
        for m in range(1, d):
            if m == d // 2:
                continue
            al = G[m].take(I)
            be = c * al
            np.subtract(G[d - m][m:].take(I), be, out=be)
            be *= inv
            dl = _key_E(al, be, t[m:].take(I) - t.take(I), rate)
            fail |= (dl > self.L2hi) & (dl <= 2.0)
            amb |= ~(dl <= 2.0)
            np.maximum(emax, dl, out=emax)
        st = np.full(I.shape[0], 2, dtype=np.int8)
        st[fail] = 0
        st[odd] = 2                                      # (a tiny chord: not judged here)
        emax[amb | odd] = np.nan                         # (its E: not a bound there)
        return st, emax

    def reach_long(self, starts, long=None):
        """Farthest ends of ``starts`` (their table end is ``_TABLE``), see the module, and
        the largest key E of each one's segment (NaN: not known): ``(S, ends, E)`` with
        ``S`` the starts resolved, ``starts`` and, with ``long`` (mask of every key whose
        table end is ``_TABLE``), every long start their ends lead to (the walk's closure).

        In rounds (one per step along the chains of long segments), each taking the
        ambiguous pairs of its windows as passing (they nearly always do); one exact check
        of all of them at the end settles every start's end window by window, and the
        closure goes on (more rounds) from the settled ends the rounds did not follow."""
        todo = np.asarray(starts, dtype=np.intp)
        rounds, out = [], []
        if long is not None:
            done = np.zeros(long.shape[0], dtype=bool)
        while todo.size:
            new = []
            while todo.size:
                rnd, ends = self._long_round(todo)
                new.append(rnd)
                if long is None:
                    break
                done[todo] = True
                todo = _unseen(ends, long, done)
            rounds += new
            got = self._long_settle(new)
            out += got
            if long is not None:
                todo = _unseen(np.concatenate([e for e, _ in got]), long, done)
        if not rounds:
            return todo, todo, np.zeros(0)
        S = np.concatenate([rnd.S for rnd in rounds])
        return S, np.concatenate([e for e, _ in out]), np.concatenate([e for _, e in out])

    def _long_round(self, starts):
        """The windows of ``starts`` (their table end is ``_TABLE``) by the screen alone, the
        ambiguous pairs taken as passing and left for one exact check later
        (:meth:`_long_settle`). A start's next window is looked at when its farthest end so
        far (so taken) is within ``_SCAN`` of the edge: every window the exact outcomes
        look at is looked at (a window's screened outcome does not depend on the others';
        its exact farthest end, the larger of its screened pass and its exactly passing
        ambiguous lengths, is at most the one so taken, so a start's exact end so far never
        exceeds the one so taken). Returns (the round, the ends so taken)."""
        n = self.n
        S = np.asarray(starts, dtype=np.intp)
        L = S.shape[0]
        hi = np.full(L, _TABLE, dtype=np.intp)      # the end, ambiguous pairs passing
        wins, amb = [], []
        alive = np.arange(L)
        edge = _TABLE
        for w, (d0, d1) in enumerate(_windows(_TABLE)):
            alive = alive[(hi[alive] >= edge - _SCAN) & (S[alive] + d0 <= n - 1)]
            if alive.size == 0:
                break
            far, efar, r, d, e = self._window_screened(S[alive], d0, d1)
            wins.append((alive, far, efar))
            hi[alive] = np.maximum(hi[alive], far)
            if r.size:
                amb.append((w, r, d, e))
                np.maximum.at(hi, alive[r], d)
            edge = d1
        rnd = _Round(S, wins, amb, len(wins) == len(_windows(_TABLE)))
        if rnd.full and (hi >= edge - _SCAN).any():
            # beyond the last window (galloping from the settled end): settle now
            self._long_settle([rnd])
            return rnd, S + rnd.best
        return rnd, S + hi

    def _long_settle(self, rounds):
        """Settle rounds of :meth:`_long_round`: one exact check of all their ambiguous
        pairs, then each start's end window by window (and galloping + bisection beyond
        the last window, one segment at a time). Returns (ends, largest key E of each
        segment: NaN where not known) per round."""
        n = self.n
        I, J = [], []
        for rnd in rounds:
            if rnd.best is None:
                for w, r, d, e in rnd.amb:
                    i = rnd.S[rnd.wins[w][0][r]]
                    I.append(i)
                    J.append(i + d)
        good = None
        if I:
            I = np.concatenate(I)
            good = self._exact_ok(I, np.concatenate(J))
        out, g0 = [], 0
        for rnd in rounds:
            S = rnd.S
            if rnd.best is None:
                best = np.full(S.shape[0], _TABLE, dtype=np.intp)
                ebest = self.segE[S]
                edge = _TABLE
                passing = [[] for _ in rnd.wins]
                for w, r, d, e in rnd.amb:
                    g = good[g0:g0 + r.shape[0]]
                    g0 += r.shape[0]
                    passing[w].append((r[g], d[g], e[g]))
                for w, (alive, far, efar) in enumerate(rnd.wins):
                    if passing[w]:
                        far, efar = far.copy(), efar.copy()
                        for r, d, e in passing[w]:
                            _settle_window(far, efar, r, d, e)
                    upd = (best[alive] >= edge - _SCAN) & (far > best[alive])
                    best[alive[upd]] = far[upd]
                    ebest[alive[upd]] = efar[upd]
                    edge = _windows(_TABLE)[w][1]
                if rnd.full:
                    # beyond the last window: galloping + bisection, one segment at a time
                    for a in np.flatnonzero(best >= edge - _SCAN):
                        i = int(S[a])
                        if i + edge + 1 > n - 1:
                            continue
                        best[a] = reach(self._ok1, i, self.n, i + int(best[a])) - i
                        ebest[a] = np.nan
                rnd.best, rnd.ebest = best, ebest
            out.append((S + rnd.best, rnd.ebest))
        return out

    def _exact_ok(self, I, J):
        """``seg_errors(I, J) <= lim`` (bool per segment ``I -> J``, J > I) evaluating
        exactly only the intervals whose bound (as :meth:`measure`'s: the larger key error E
        at its two keys, :meth:`_inner_E`, times ``Fint``) does not keep all their probes
        within the bound: the others' probes are within it (the screen's and the measure's
        interval bound), so the largest error is over the bound iff one of the evaluated
        probes is."""
        lens = J - I
        ns = I.shape[0]
        if ns == 0:
            return np.ones(0, dtype=bool)
        owner, off = _ragged(lens - 1)
        k = I[owner] + off + 1                             # inner keys
        cs, ss, rt = self._chords(I, J)
        base = np.cumsum(lens + 1) - (lens + 1)            # keys 0 .. len of each segment
        Ek = np.zeros(int(base[-1] + lens[-1] + 1))
        if k.size:
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                Ek[base[owner] + off + 1] = self._inner_E(k, I[owner], J[owner], cs[owner],
                                                          ss[owner], rt[owner])
        owner, off = _ragged(lens)                         # intervals 0 .. len - 1
        at = base[owner] + off
        kk = I[owner] + off
        bound = (np.maximum(Ek[at], Ek[at + 1]) * (1.0 + self.rel) + _ABS) * self.Fint[kk]
        f = np.flatnonzero(~(bound < self.L2lo))
        worst = np.zeros(ns)
        step = max(1, _CHUNK // self.p1)
        for s in range(0, f.size, step):
            g = f[s:s + step]
            o = owner[g]
            e = self._interval_errors(I[o], J[o], kk[g]).max(axis=1)
            np.maximum.at(worst, o, e)
        return worst <= self.lim                           # (NaN: not within)

    def _window(self, S, d0, d1):
        """Farthest passing end d in [d0, d1] (-1: none) of each start in ``S``, exact
        (:meth:`_window_screened`, then the exact check of its ambiguous pairs)."""
        far, efar, r, d, e = self._window_screened(S, d0, d1)
        if r.size:
            good = self.seg_errors(S[r], S[r] + d) <= self.lim
            _settle_window(far, efar, r[good], d[good], e[good])
        return far, efar

    def _window_screened(self, S, d0, d1):
        """The farthest end d in [d0, d1] (-1: none) of each start in ``S`` the screen
        passes, its largest key E, and the ambiguous pairs (rows, lengths, E) longer than
        that (the exact check decides them; the farthest passing end is the larger of the
        two). The keys of each start's window (component rows, :class:`_Win`: the dots with
        the start at once, the other dots a segment check needs on demand), the middle key
        of every (start, length) pair at once; then by each start's longest candidate first
        (:meth:`_window_down`), or, for wide windows, every candidate at once
        (:meth:`_window_all`)."""
        n = self.n
        W = d1 + 1
        C, t, fk = self.columns(), self.t, self.Fkey
        if int(S.max()) + d1 <= n - 1:
            # rows of sliding-window views (contiguous copies along the keys), turned
            # keys-major
            m = n - W + 1
            s1 = C.strides[1]
            Cw = np.ndarray((4, m, W), C.dtype, C, 0, (C.strides[0], s1, s1))[:, S]
            Cw = Cw.transpose(0, 2, 1).copy()
            tb = np.ndarray((m, W), t.dtype, t, 0, (t.strides[0],) * 2)[S].T.copy()
            fk = np.ndarray((m, W), fk.dtype, fk, 0, (fk.strides[0],) * 2)[S].T.copy()
        else:                                    # (the track's end: last key repeated)
            w = _KEYS[:W, None] + S                                      # (W, L)
            np.minimum(w, n - 1, out=w)
            Cw = C.take(w, axis=1)
            tb = t.take(w)
            fk = fk.take(w)
        tb -= tb[:1]
        gram = _Win(list(Cw))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            D, P, _ = _middle_screen(gram, tb, d0, d1)
            cand = ~(P[3] > self.L2hi)                  # (the odd ones: NaN, kept)
            cand &= P[0] >= 0
            cand &= S <= n - 1 - D[:, None]
            if d1 - d0 >= _DESCEND:
                return self._window_all(S, D, P, cand, gram, tb, fk)
            return self._window_down(gram, tb, fk, _running_max(fk[1:]), D, cand, P,
                                     S.shape[0])

    def _window_down(self, gram, tb, fk, fkc, D, cand, P, L):
        """:meth:`_window_screened` by candidates (``cand``, ``P``: of the middle-key
        screen, ``fkc``: the running maxima of ``fk`` from key 1 on): per start, its longest
        pair the middle key does not rule out, checked at every interior key (all starts at
        once, on the window's rows: :meth:`_window_longest`), until one passes or none is
        left (after ``_DENSE`` such steps, all the remaining candidates of the few starts
        left at once, ragged). The ambiguous pairs met on the way (a start goes on below
        them) are returned."""
        nd = D.shape[0]
        far = np.full(L, -1)
        efar = np.full(L, np.nan)
        amb_r, amb_d, amb_e = [], [], []
        rows = np.flatnonzero(cand.any(axis=0))
        for _ in range(_DENSE):
            if rows.size == 0:
                break
            top = nd - 1 - np.argmax(cand[::-1, rows], axis=0)           # longest candidate
            cand[top, rows] = False
            dd = D[top]
            p = P.reshape(4, -1).take(top * L + rows, axis=1)          # (C order)
            st, ep = self._window_longest(gram, tb, fkc, rows, dd, p)
            won = st == 1
            far[rows[won]] = dd[won]
            efar[rows[won]] = ep[won]
            amb = st == 2
            amb_r.append(rows[amb])
            amb_d.append(dd[amb])
            amb_e.append(ep[amb])
            keep = cand[:, rows].any(axis=0)
            keep &= ~won
            rows = rows[keep]
        if rows.size:
            # the few rows left: all their remaining candidates at once (the farthest truly
            # passing one is the same as going down one by one)
            ri, ci = np.nonzero(cand[:, rows].T)
            rr = rows[ri]
            p = P[:, ci, rr]
            st, ep = self._window_pairs(gram, tb, fk, rr, D[ci], p[0], p[1], p[2], p[3],
                                        np.isnan(p[3]))
            won = np.flatnonzero(st == 1)
            if won.size:              # (pairs by row, then length: each row's last is its
                r = rr[won]           # farthest)
                last = np.ones(won.shape[0], dtype=bool)
                np.not_equal(r[1:], r[:-1], out=last[:-1])
                won = won[last]
                far[rr[won]] = D[ci[won]]
                efar[rr[won]] = ep[won]
            amb = (st == 2) & (D[ci] > far[rr])
            amb_r.append(rr[amb])
            amb_d.append(D[ci[amb]])
            amb_e.append(ep[amb])
        if amb_r:
            return far, efar, np.concatenate(amb_r), np.concatenate(amb_d), \
                np.concatenate(amb_e)
        return far, efar, _NONE, _NONE, _NONE.astype(np.float64)

    def _window_longest(self, gram, tb, fkc, rows, dd, p):
        """:meth:`_window_pairs` for one length ``dd`` per distinct window ``rows``
        (sorted; ``p``: their ``c``, ``inv``, ``rate``, ``em`` from :func:`_middle_screen`):
        on their keys 1 .. max(dd) - 1 as (keys, rows) blocks (no ragged indexing), the
        same arithmetic in the same order (the same bits). ``fkc``: the running maxima of
        the windows' ``Fkey`` from key 1 on."""
        Cw, r0 = gram.Cw, gram.r0
        c, inv, rate, em = p
        w = int(dd.max())
        nr = rows.shape[0]
        if nr == r0.shape[1]:                             # every row (rows is 0 .. L - 1)
            Cr = [x[1:w] for x in Cw]
            al = r0[1:w].copy()
            tm = tb[1:w]
        else:
            Cr = [x[1:w].take(rows, axis=1) for x in Cw]   # (C order, unlike x[1:w, rows])
            al = r0[1:w].take(rows, axis=1)
            tm = tb[1:w].take(rows, axis=1)
        qd = [x[dd, rows] for x in Cw]
        pd = _dot4(Cr, qd)                                # Q_m . Q_d (as _Win.pair)
        be = c * al
        np.subtract(pd, be, out=be)
        be *= inv
        dl = np.arctan2(be, al)
        dl -= tm * rate
        al *= al
        E = np.subtract(1.0, al, out=al)
        be *= be
        E -= be
        dl *= dl
        E += dl                                           # 1 - al^2 - be^2 + dl^2
        E[_KEYS[1:w, None] >= dd] = -np.inf               # keys 1 .. dd - 1 only
        emax = E.max(axis=0)
        np.maximum(emax, em, out=emax)                    # (em: NaN where odd)
        bad = ~(emax <= 2.0)                 # near-antipodal, not finite, odd: exact check
        ok = emax * fkc[dd - 2, rows] <= self.L2lo
        st = (emax <= self.L2hi).astype(np.int8)
        st *= 2
        st -= ok                                          # 1 pass, 2 ambiguous, 0 fail
        st[bad] = 2
        emax[bad] = np.nan
        st[c < 0] = 0
        return st, emax

    def _window_pairs(self, gram, tb, fk, rows, dd, c, inv, rate, em, odd):
        """Status (1 pass, 0 fail, 2 ambiguous) of one length ``dd`` per window row
        ``rows`` whose middle key passed (``em``, ``odd``: its error, for the exact check):
        every interior key, ragged. Returns (status, largest key E: NaN where unknown)."""
        st = np.full(rows.shape[0], 2, dtype=np.int8)
        ep = np.full(rows.shape[0], np.nan)
        k = np.flatnonzero(~odd)
        if k.size:
            lens = dd[k] - 1
            owner, off = _ragged(lens)
            ro, mo, do = rows[k][owner], off + 1, dd[k][owner]
            al = gram.r0[mo, ro]
            be = (gram.pair(ro, mo, do) - c[k][owner] * al) * inv[k][owner]
            dl = np.arctan2(be, al) - tb[mo, ro] * rate[k][owner]
            E = 1.0 - al * al - be * be + dl * dl
            first = np.cumsum(lens) - lens
            emax = np.maximum(np.maximum.reduceat(E, first), em[k])
            bad = np.logical_or.reduceat((E > 2.0) | ~np.isfinite(E), first)
            fwin = np.maximum.reduceat(fk[mo, ro], first)
            sub = np.where(emax * fwin <= self.L2lo, 1, np.where(emax <= self.L2hi, 2, 0))
            sub[bad] = 2
            st[k] = sub
            emax[bad] = np.nan
            ep[k] = emax
        st[c < 0] = 0
        return st, ep

    def _window_all(self, S, D, P, cand, gram, tb, fk):
        """:meth:`_window_screened` with every candidate length at once (the other keys of
        the (start, length) pairs the middle key passes, ragged)."""
        L = S.shape[0]
        c, inv, rate, em = P
        st = np.zeros(c.shape, dtype=np.int8)
        st[cand] = 2                                    # (the odd ones stay ambiguous)
        ep = np.full(c.shape, np.nan)
        di, li = np.nonzero(cand & ~np.isnan(em))
        if di.size:
            lens = D[di] - 1
            owner, off = _ragged(lens)
            lo, do, mo = li[owner], D[di][owner], off + 1
            cc = c[di, li][owner]
            al = gram.r0[mo, lo]
            be = (gram.pair(lo, mo, do) - cc * al) * inv[di, li][owner]
            dl = np.arctan2(be, al) - tb[mo, lo] * rate[di, li][owner]
            E = 1.0 - al * al - be * be + dl * dl
            first = np.cumsum(lens) - lens
            emax = np.maximum.reduceat(E, first)
            fwin = np.maximum.reduceat(fk[mo, lo], first)
            sub = np.where(emax * fwin <= self.L2lo, 1, np.where(emax <= self.L2hi, 2, 0))
            bad = np.logical_or.reduceat((E > 2.0) | ~np.isfinite(E), first)
            sub[bad] = 2
            emax[bad] = np.nan
            st[di, li] = sub
            ep[di, li] = emax
        far = np.where(st == 1, D[:, None], -1).max(axis=0)
        efar = np.full(L, np.nan)
        hit = np.flatnonzero(far >= 0)
        efar[hit] = ep[far[hit] - D[0], hit]
        ai, ar = np.nonzero((st == 2) & (D[:, None] > far))
        return far, efar, ar, D[ai], ep[ai, ar]

    def _ok1(self, i, j):
        return bool(self.ok(np.array([i]), np.array([j - i]))[0])

    def walk(self):
        """Kept keys of greedy farthest reach (sorted int array)."""
        n = self.n
        if n <= 2:
            return np.arange(n)
        r = self.reach_table()
        nxt = self._row(_R_NXT, n, np.intp)
        np.add(r, _arange(n), out=nxt)
        nxt[-1] = n - 1
        long = r == _TABLE
        long[max(0, n - 1 - _TABLE):] = False               # (i + _TABLE < n - 1)
        # closure: starts the walk can reach (key 0, ends of short and of resolved segments)
        into = np.zeros(n, dtype=bool)
        into[nxt[~long]] = True
        into[0] = True
        todo = np.flatnonzero(np.logical_and(long, into, out=into))
        S, e, eb = self.reach_long(todo, long)
        nxt[S] = e
        self.segE[S] = eb
        return _path(nxt, self._row(_R_S2, n, np.intp), self._row(_R_P, n, np.intp))

    # ------------------------------------------------------------------ final check
    def columns(self):
        """The keys as 4 contiguous component rows (gathers and dots without einsum)."""
        if getattr(self, "_cols", None) is None:
            self._cols = np.ascontiguousarray(self.Q.T)
        return self._cols

    def key_errors(self, kept):
        """Approximate squared half errors E (N,) at every key, and the segment ends."""
        n = self.n
        nk = kept.shape[0]
        if nk >= 2 and kept[0] == 0 and kept[-1] == n - 1:      # (as the walk and repair)
            seg = np.empty(n, dtype=np.intp)
            seg[:-1] = np.repeat(np.arange(nk - 1), np.diff(kept))
            seg[-1] = nk - 2
            free = np.ones(n, dtype=bool)
            free[kept] = False
            inner = np.flatnonzero(free)
        else:
            seg = np.clip(np.searchsorted(kept, np.arange(n), side="right") - 1, 0, nk - 2)
            ar = np.arange(n)
            inner = np.flatnonzero((ar > kept[seg]) & (ar < kept[seg + 1]))
        I, J = kept[seg], kept[seg + 1]
        E = np.zeros(n)
        if inner.size:
            cs, ss, rs = self._chords(kept[:-1], kept[1:])
            for s in range(0, inner.size, _CHUNK):
                k = inner[s:s + _CHUNK]
                sg = seg[k]
                E[k] = self._inner_E(k, I[k], J[k], cs[sg], ss[sg], rs[sg])
        return E, I, J

    def _chords(self, a, b):
        """Per segment ``a -> b``: the chord's dot, sine and angular rate."""
        C, t = self.columns(), self.t
        cs = _cdot(C, a, b)
        ss = np.sqrt(np.maximum(1.0 - cs * cs, 0.0))
        rs = np.arctan2(ss, cs) / (t[b] - t[a])
        return cs, ss, rs

    def _inner_E(self, k, i, j, c, sn, rate):
        """E at keys ``k`` inside segments ``i -> j`` (chord dot ``c``, sine ``sn``, rate)."""
        Q, t, n = self.Q, self.t, self.n
        C = self.columns()
        tiny = sn < _SHORT
        Gb = getattr(self, "_G", None)
        if Gb is None:
            al, bk = _cdot(C, k, i), _cdot(C, k, j)
        else:                                         # tabulated by reach_table
            far = np.flatnonzero(j - i >= Gb.shape[0])
            near = np.minimum(j - i, Gb.shape[0] - 1)
            flat = Gb.reshape(-1)                     # rows by offset: one take
            al = flat.take(np.minimum(k - i, near) * n + i)
            bk = flat.take(np.minimum(j - k, near) * n + k)
            if far.size:
                al[far] = _cdot(C, k[far], i[far])
                bk[far] = _cdot(C, k[far], j[far])
        be = (bk - c * al) / np.where(tiny, 1.0, sn)
        dl = np.arctan2(be, al) - (t[k] - t[i]) * rate
        e = np.maximum(1.0 - al * al - be * be + dl * dl, 0.0)
        if tiny.any():                    # (nearly) equal ends: exact
            m = np.flatnonzero(tiny)
            u = (t[k[m]] - t[i[m]]) / (t[j[m]] - t[i[m]])
            e[m] = (0.5 * angle_unit(Q[k[m]], slerp_short(Q[i[m]], Q[j[m]], u))) ** 2
        return e

    def measure(self, kept, segE=None):
        """(max error, worst probe error per interval of the violating segments) of the
        kept keys: exact at every probe whose interval bound reaches the key maximum or the
        limit. Returns (max_error, bad) with ``bad`` the (interval, probe error, probe index
        in the interval) triples over the limit.

        ``segE`` (per kept segment, from the walk: the largest key E the screen met in it,
        NaN where unknown) bounds each segment's interval bounds from above: the key errors
        are computed only in the segments that can reach the (lower bound of the) flagging
        threshold; the flagged intervals, hence the result, are the same."""
        n = self.n
        if segE is None or n < 2 or kept.shape[0] < 2 or kept[0] != 0 or kept[-1] != n - 1:
            return self._measure_all(kept)
        a, b = kept[:-1], kept[1:]
        ln = b - a
        mi = np.flatnonzero(ln > 1)                         # the segments with inner keys
        if not mi.size:
            return 0.0, None
        rel = self.rel
        e = np.asarray(segE, dtype=np.float64)[mi]
        mx = float(np.fmax.reduce(e))                       # (NaN: unknown, left out)
        lo = mx * (1.0 - rel) - _ABS if mx == mx else 0.0
        thr_lb = max(0.0, min(self.L2lo, lo * (1.0 - rel) - _ABS))
        # ub = eu Fw, Fw the largest factor over the segment's intervals; the track's
        # largest factor first (eu Fmax >= eu Fw: rounding is monotone), so Fw is only
        # needed for the few segments that test keeps (the same selection)
        eu = e * (1.0 + rel)
        eu += 2.0 * _ABS
        eu *= 1.0 + rel
        c = np.flatnonzero(~(eu * self._fmax < thr_lb))       # (NaN: kept)
        sel = mi[c]
        if sel.size:
            Fw = _range_max(self.Fint, a[sel], b[sel])
            sel = sel[~(eu[c] * Fw < thr_lb)]                   # (NaN: selected)
        sa, sb = a[sel], b[sel]
        owner, off = _ragged(ln[sel] - 1)
        k = sa[owner] + off + 1                             # their inner keys
        cs, ss, rs = self._chords(sa, sb)
        # E at the keys the bounds below read: the selected segments' ends (0) and inner
        # keys (a row free after the table)
        E = self._row(_R_F2, n) if self._buf is not None else np.empty(n)
        E[sa] = 0.0
        E[sb] = 0.0
        emax = 0.0
        if k.size:
            E[k] = ek = self._inner_E(k, sa[owner], sb[owner], cs[owner], ss[owner], rs[owner])
            emax = max(emax, float(ek.max()))
        thr = max(0.0, min(self.L2lo, emax * (1.0 - rel) - _ABS))
        owner, off = _ragged(ln[sel])
        kk = sa[owner] + off                                # their intervals
        bound = (np.maximum(E[kk], E[kk + 1]) * (1.0 + rel) + _ABS) * self.Fint[kk]
        f = np.flatnonzero(~(bound < thr))
        return self._flagged(kk[f], sa[owner[f]], sb[owner[f]])

    def _flagged(self, flag, I, J):
        """(max error, bad) of :meth:`measure` from the flagged intervals and their
        segments' ends."""
        if flag.size == 0:
            return 0.0, None
        errs = np.empty((flag.size, self.p1 + 1))
        step = _CHUNK // self.p1
        for s in range(0, flag.size, step):
            errs[s:s + step] = self._interval_errors(I[s:s + step], J[s:s + step],
                                                     flag[s:s + step])
        worst = float(errs.max())
        over = errs > self.lim
        bad = None
        if over.any():
            rows = np.flatnonzero(over.any(axis=1))
            bad = (flag[rows], errs[rows])
        return worst, bad

    def _measure_all(self, kept):
        """:meth:`measure` from the key errors of every key."""
        E, I, J = self.key_errors(kept)
        if self.n < 2:
            return 0.0, None
        multi = (J[:-1] - I[:-1]) > 1                       # intervals of long segments
        bound = (np.maximum(E[:-1], E[1:]) * (1.0 + self.rel) + _ABS) * self.Fint
        emax = float(E.max())
        thr = max(0.0, min(self.L2lo, emax * (1.0 - self.rel) - _ABS))
        flag = np.flatnonzero(multi & ~(bound < thr))
        return self._flagged(flag, I[flag], J[flag])


#: the buffers ((_ROWS, N) float64: the table, the per-key arrays, the scratch) of finished
#: tracks, reused by the next track of the same size: fresh ones cost a page fault per 4 kB
#: (about 2-3 ms per 10^5 keys); at most _POOL_KEEP of them, each at most _POOL_MAX elements
_POOL: list = []
_POOL_KEEP = 4
_POOL_MAX = 1 << 22
#: rows of a track's buffer: G (0 .. _TABLE), TM, then one row each
_R_TM = _TABLE + 1
(_R_S2, _R_P, _R_X, _R_F2, _R_F4, _R_SEGE, _R_BEST, _R_NXT, _R_FINT, _R_FKEY, _R_DT,
 _R_SCRATCH) = range(2 * (_TABLE + 1), 2 * (_TABLE + 1) + 12)
#: the consecutive dots: the table's row G[1] itself (Q_i . Q_i+1, the same bits), so the
#: table does not compute that row again
_R_C1 = 1
_R_C = _R_SCRATCH + 1                    # the unit keys' component rows (4)
#: scratch rows during the table's lengths (after its screen): the middle key's per-segment
#: operands kept across a length (3), the temporaries of a length (6: _table_level's, or
#: before it the middle key's)
_R_MID = (_R_TM + 1, _R_TM + 2, _R_TM + 3)
_R_LEVEL = (_R_TM + 4, _R_TM + 5, _R_TM + 6, _R_TM + 7, _R_TM + 8, _R_X)
#: and _table_level's operands (rows the walk and measure use after the table)
_R_ARGS = (_R_F4, _R_SCRATCH, _R_F2, _R_S2, _R_P)
_ROWS = _R_C + 4


def _take_buffer(rows, n):
    try:
        buf = _POOL.pop()                   # (atomic: threads of a stream share the pool)
    except IndexError:
        buf = None
    if buf is None or buf.shape != (rows, n):
        buf = np.empty((rows, n))
    return buf


def _give_buffer(tr):
    buf = getattr(tr, "_buf", None)
    tr._buf = tr._G = tr.segE = tr.Fint = tr.Fkey = tr.dt = tr._cols = None
    release(buf)


def release(buf):
    """Hand a track's buffer back to the pool (nothing may use it afterwards)."""
    if buf is not None and buf.size <= _POOL_MAX and len(_POOL) < _POOL_KEEP:
        _POOL.append(buf)


def unit_rows(q, neg=None, lim=None):
    """``fix_sign_flips(normalize(q))`` of quaternions ``q`` (N >= 2, 4) float64 or float32
    (converted exactly) as ``(Q, C, c1, buf)``: ``Q`` (N, 4) (a view of ``C``), its component
    rows ``C`` (4, N), the consecutive dots ``c1`` (as :func:`consecutive_dots`) and the
    pooled buffer holding them (for :class:`SlerpTrack`, or :func:`release`). The squares are
    summed as ``normalize``'s einsum does on numpy's SIMD builds (``(x0 + x2) + (x1 + x3)``:
    the same bits); the sign fix is the identity when every consecutive dot is clearly
    positive (a channel the caller already sign-fixed).

    ``neg`` (sorted distinct key indices, or None): keys to negate first (the caller's sign
    fix, not applied to ``q`` yet): the result is that of ``q`` with those rows negated, bit
    for bit (such a key is divided by its negated norm: ``x / -s == -(x / s)`` exactly).

    ``lim`` (or None): also the inner-probe factors of :class:`SlerpTrack` with that bound,
    in the buffer's rows, each block's from its dots while they are in cache; then a fifth
    item, the largest factor (``SlerpTrack``'s ``factors``).

    In blocks of :data:`_TAB_BLOCK` keys (the copy, the norms, the division and the dots of
    a block stay in the L2 cache)."""
    n = q.shape[0]
    buf = _take_buffer(_ROWS, n)
    C = buf[_R_C:_R_C + 4]
    c1 = buf[_R_C1, :n - 1]
    B = min(n, _TAB_BLOCK)
    u, v = buf[_R_P, :B], buf[_R_X, :B]
    bad = False
    cmin = np.inf
    fmax = -np.inf
    if lim is not None:
        fi, fk = buf[_R_FINT, :n - 1], buf[_R_FKEY, :n]
        sb = buf[_R_SCRATCH, :B]
    if neg is not None:                           # (the negated keys of each block)
        nb = np.searchsorted(neg, np.arange(0, n + B, B)).tolist()
    for s0 in range(0, n, B):
        s1 = min(s0 + B, n)
        m = s1 - s0
        Cb = C[:, s0:s1]
        np.copyto(Cb, q[s0:s1].T)
        s = buf[_R_S2, s0:s1]
        np.multiply(Cb[0], Cb[0], out=s)               # (x0 + x2) + (x1 + x3), as einsum
        s += np.multiply(Cb[2], Cb[2], out=u[:m])
        np.multiply(Cb[1], Cb[1], out=u[:m])
        u[:m] += np.multiply(Cb[3], Cb[3], out=v[:m])
        s += u[:m]
        # finite and > 0 (a NaN makes the min NaN, an inf the max inf)
        if not (s.min() > 0 and s.max() < np.inf):
            bad = True
            break
        np.sqrt(s, out=s)
        if neg is not None:
            j0, j1 = nb[s0 // B], nb[s0 // B + 1]
            if j1 > j0:
                r = neg[j0:j1] - s0
                s[r] = -s[r]
        Cb /= s
        # the dots of keys k, k + 1 for k + 1 in this block (key s0 - 1 is done)
        a0 = max(s0 - 1, 0)
        d = c1[a0:s1 - 1]
        if d.size:
            _consecutive(C[:, a0:s1], d, v[:d.size])
            dmin = float(d.min())
            cmin = min(cmin, dmin)
            if lim is not None:
                fmax = _factor_block(c1, fi, fk, a0, s1 - 1, lim, sb, fmax, dmin > 0.0)
    if bad:
        release(buf)
        normalize(np.asarray(q, dtype=np.float64))    # raises, naming the key
    if not cmin > 1e-6:
        np.copyto(C, fix_sign_flips(C.T).T)
        _consecutive(C, c1, buf[_R_X, :n - 1])
        if lim is not None:                           # (the new dots' factors)
            fmax = _factors(c1, fi, fk, lim, sb, B)
    if lim is None:
        return C.T, C, c1, buf
    fk[0] = fi[0]
    fk[-1] = fi[-1]
    return C.T, C, c1, buf, fmax


def _consecutive(C, out, tmp):
    """:func:`consecutive_dots` into ``out``."""
    np.multiply(C[0, :-1], C[0, 1:], out=out)
    for k in (1, 2, 3):
        out += np.multiply(C[k, :-1], C[k, 1:], out=tmp)
    return out


#: squarings of the path's doubling before the path is read off the image of the jump
_PATH_SQUARINGS = 5
#: pruning passes of that reading before the doubling goes on instead
_PATH_PRUNE = 4


def _path(nxt, a=None, b=None):
    """Keys visited from 0 following ``nxt`` (nxt[i] > i, nxt[-1] = n - 1), by doubling
    (``a``, ``b``: two int scratch arrays of ``nxt``'s size for the jumps, or None).

    After :data:`_PATH_SQUARINGS` squarings the jump is ``f^m`` (``m = 2^5``, ``f`` =
    ``nxt``) and the path's first ``m`` keys are known; every later key is ``f^m`` of an
    earlier one, so the path lies in the prefix and the image of ``f^m``, where the greedy's
    chains from other starts have (nearly always) merged into it: :func:`_path_in` reads it
    off there; else the doubling goes on."""
    n = nxt.shape[0]
    if a is None:
        a, b = np.empty(n, dtype=np.intp), np.empty(n, dtype=np.intp)
    jump = nxt                                      # (read only: squarings into a, b)
    path = np.array([0], dtype=np.intp)
    rounds = 0
    while True:
        path = np.concatenate([path, jump.take(path)])
        if path[-1] == n - 1:                       # (the next jump is not needed)
            break
        np.take(jump, jump, out=b, mode="wrap")     # (valid indices; unbuffered)
        jump, b = b, (a if jump is nxt else jump)
        rounds += 1
        if rounds == _PATH_SQUARINGS:
            got = _path_in(nxt, jump, path)
            if got is not None:
                return got
    return path[:int(np.searchsorted(path, n - 1)) + 1]


def _path_in(nxt, jump, prefix):
    """The path of :func:`_path` from its first keys ``prefix`` (``p_0 = 0 .. p_{m-1}``) and
    ``jump = f^m``, or None if not found in :data:`_PATH_PRUNE` passes.

    Candidates ``S``: the prefix and the image of ``jump`` (they hold the path: ``p_k =
    f^m(p_{k-m})``). A pass keeps the prefix and every key of ``S`` that is ``f`` of a key
    of ``S``; every path key stays (by induction from ``p_0``). When a pass keeps all, ``S``
    is the path: from a kept key other than ``n - 1`` and the prefix, a key of ``S`` leads
    to it, a smaller one, and so on down (strictly decreasing: ``f(i) > i``) to a prefix
    key, so it is reached from 0; ``n - 1`` is (the path ends there). Sorted, as the path.

    First, ``S`` itself is the path when it is a chain, ``S_0 = 0``, ``f(S_k) = S_{k+1}``,
    ``S_last = n - 1`` (``S_k = p_k`` by induction, and the path ends at ``n - 1``): one
    gather instead of a pass (the greedy's chains have nearly always merged by then)."""
    n = nxt.shape[0]
    mark = np.zeros(n, dtype=bool)
    mark[jump] = True
    mark[prefix] = True
    S = np.flatnonzero(mark)
    if S[0] == 0 and S[-1] == n - 1 and (nxt.take(S[:-1]) == S[1:]).all():
        return S
    for _ in range(_PATH_PRUNE):
        pred = np.zeros(n, dtype=bool)
        pred[nxt.take(S)] = True
        pred[prefix] = True
        keep = pred.take(S)
        if keep.all():
            return S
        S = S[keep]
    return None


def repair(tr: SlerpTrack, kept, segE=None):
    """Insert keys until the measured error meets the bound (the generic path's rule: in each
    violating segment the input key nearest to its worst probe). Returns (kept, max_error).
    ``segE``: the walk's per-segment key maxima of ``kept`` (see :meth:`SlerpTrack.measure`)."""
    while True:
        worst, bad = tr.measure(kept, segE)
        segE = None
        if bad is None:
            return kept, worst
        ks, errs = bad
        seg = np.clip(np.searchsorted(kept, ks, side="right") - 1, 0, kept.shape[0] - 2)
        add = []
        for s in np.unique(seg):
            a, b = int(kept[s]), int(kept[s + 1])
            if b - a < 2:
                continue
            rows = np.flatnonzero(seg == s)
            r = rows[np.argmax(errs[rows].max(axis=1))]
            p = int(np.argmax(errs[r]))
            k = int(ks[r]) + (1 if p * 2 >= tr.p1 else 0)      # nearest key (probe units)
            add.append(min(max(k, a + 1), b - 1))
        if not add:
            return kept, worst
        kept = np.union1d(kept, np.array(add, dtype=kept.dtype))


def reduce_slerp(t, Q, lim, probes=4, cols=None, c1=None, buf=None, factors=None):
    """Kept keys and measured max error of greedy farthest reach on a sign-fixed unit
    slerp track (``n >= 2``; the caller handled constant tracks). ``cols``, ``c1``, ``buf``,
    ``factors``: see :class:`SlerpTrack` (the buffer is released at the end)."""
    tr = SlerpTrack(t, Q, lim, probes, cols, c1, buf, factors)
    kept = tr.walk()
    segE = tr.segE[kept[:-1]] if getattr(tr, "segE", None) is not None else None
    out = repair(tr, kept, segE)
    _give_buffer(tr)                        # tr is dropped: its buffer is free
    return out


def _middle_screen(gram, tb, d0, d1):
    """The middle-key screen of every window length ``d0..d1`` of each start (columns of
    the windows' dots ``gram`` and time steps ``tb``): ``(D, P, odd)``, the lengths, and
    stacked in ``P`` (4, nd, L) the end dots ``c``, 1/sin of the end angles ``inv``, the
    chord's angular rate ``rate`` and the middle key's squared error measure ``em`` (NaN
    where the screen cannot judge: short chords, non-finite; ``odd`` marks them)."""
    D = _KEYS[d0:d1 + 1]
    P = np.empty((4, D.shape[0], gram.L))
    c, inv, rate, em = P
    np.copyto(c, gram.r0[d0:d1 + 1])
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        sn = np.multiply(c, c)                          # sqrt(max(1 - c^2, 0)), in place
        np.subtract(1.0, sn, out=sn)
        np.maximum(sn, 0.0, out=sn)
        np.sqrt(sn, out=sn)
        tiny = sn < _SHORT
        np.arctan2(sn, c, out=rate)
        rate /= tb[d0:d1 + 1]
        np.divide(1.0, sn, out=inv)
        np.copyto(inv, 1.0, where=tiny)                 # (1 / where(tiny, 1, sn))
        mid = D // 2
        al = gram.r0[mid]
        # the middle keys' dots with the ends (:meth:`_Win.pair`'s operands: rows)
        be = _dot4([x[mid] for x in gram.Cw], [x[d0:d1 + 1] for x in gram.Cw])
        ca = np.multiply(c, al, out=sn)
        be -= ca
        be *= inv                                       # (pd - c al) inv
        dl = np.arctan2(be, al)
        tm = tb[mid]
        tm *= rate
        dl -= tm                                        # atan2(be, al) - tm rate
        np.multiply(al, al, out=em)
        np.subtract(1.0, em, out=em)
        be *= be
        em -= be
        dl *= dl
        em += dl                                        # 1 - al^2 - be^2 + dl^2
        odd = tiny | (em > 2.0) | ~np.isfinite(em)
        em[odd] = np.nan
    return D, P, odd


def reach(ok, i, n, guess):
    """Farthest j in (i, n-1] with ok(i, j) found by galloping from the end ``guess`` (up in
    steps 1, 2, 4, ... while it passes) then bisection; ``i + 1`` when nothing farther passes.
    Exact when the passing ends form an interval (the usual case); a few ends past the first
    failure are tried too (``_SCAN``). The general reducer's search, and this one's for starts
    beyond the table."""
    lo, hi = i + 1, None
    if lo >= n - 1:
        return n - 1
    j = min(n - 1, max(i + 2, guess))
    if ok(i, j):
        lo, step = j, 1
        while lo < n - 1:
            j = min(n - 1, lo + step)
            step *= 2
            if ok(i, j):
                lo = j
            else:
                hi = j
                break
        if hi is None:
            return lo
    else:
        hi = j
    lo = bisect_reach(ok, i, lo, hi)
    # the passing ends need not be an interval (a key where the motion turns can fail while
    # a later one passes): look a few ends past the first failure and continue from there
    for j in range(lo + 2, min(n, lo + 2 + _SCAN)):
        if ok(i, j):
            return reach(ok, i, n, j)
    return lo


def bisect_reach(ok, i, lo, hi):
    """The farthest end in ``[lo, hi)`` with ``ok(i, end)`` by bisection, given that ``lo``
    passes and ``hi`` fails (exact when the passing ends form an interval)."""
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(i, mid):
            lo = mid
        else:
            hi = mid
    return lo
