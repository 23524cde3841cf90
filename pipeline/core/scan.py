"""One pass per quaternion channel: classify every key and step, then fix from that.

:func:`scan_quats` computes the norms and the step dot products of a track once and derives
from them everything the detectors and the fix need: the non-finite, zero and non-unit keys,
the ambiguous (~180 degree) steps and the sign flips. :func:`fix_from_scan` then normalizes
the non-unit keys and fixes the signs from those indices, without another dot product.

The results are *identical* to the separate detectors of :mod:`~pipeline.core.diagnostics`
(``check_quats``, ``find_ambiguous_180``, ``find_sign_flips``) and to the clean's
``fix_sign_flips`` per run between ambiguous steps, and the work stays in the stored dtype:

* A float32 track (a glTF FLOAT output) is scanned in float32 (``(q * q) @ 1`` and
  ``(q[:-1] * q[1:]) @ 1``, no float64 copy of the track). Those sums are within about
  3e-7 (relative) of the float64 ones, so a key or step whose float32 figure is farther
  than :data:`MARGIN_F32` from a threshold is classified the same way the float64 figure
  would be. The few that are not (near-180 degree steps, norms near ``1 +- tol``, zeros,
  overflow, NaN) are recomputed exactly with the float64 arithmetic of ``diagnostics``.
* A float64 track is screened the same way with :data:`MARGIN_F64` (BLAS and einsum sums
  differ in the last bits only) and the same exact recomputation.
* Signs are changed by negation, exact in any dtype; normalized keys are computed in
  float64 and stored once in the track's dtype, as the encoder would round them.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .quat import negate_rows

__all__ = ["QuatScan", "scan_quats", "fix_from_scan", "fix_rows_from_scan", "flip_parity",
           "stored_quats"]

#: |norm - 1| above which a key is non-unit (default of diagnostics.NON_UNIT_TOL)
_NON_UNIT_TOL = 1e-2
_AMBIGUOUS_TOL = 1e-6
_ZERO_NORM = 1e-12
#: screening margins: float32 sums of 4 products are within ~3e-7 (relative) of the
#: float64 ones; float64 sums in another order within ~1e-15
MARGIN_F32 = 1e-5
MARGIN_F64 = 1e-11
#: keys with a screened norm outside [ZERO_BAND, HUGE_BAND] are recomputed exactly
_ZERO_BAND = 1e-10
_HUGE_BAND = {np.dtype(np.float32): 1e17, np.dtype(np.float64): 1e150}


@dataclass(frozen=True)
class QuatScan:
    """What one pass over a quaternion track (N, 4) found (index arrays, int64).

    ``nan``, ``zero``, ``non_unit``: key indices as :func:`diagnostics.check_quats` gives
    them; ``ambiguous``, ``flips``: step indices (>= 1) as ``find_ambiguous_180`` and
    ``find_sign_flips`` give them."""
    n: int
    nan: np.ndarray
    zero: np.ndarray
    non_unit: np.ndarray
    ambiguous: np.ndarray
    flips: np.ndarray
    non_unit_tol: float
    ambiguous_tol: float


def stored_quats(quats) -> np.ndarray:
    """``quats`` as an (N, 4) float32 or float64 array (other dtypes become float64); no copy
    of a float32/float64 array."""
    q = np.asarray(quats)
    if q.dtype != np.float32 and q.dtype != np.float64:
        q = q.astype(np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"Expected `quats` to have shape (N, 4), got {q.shape}")
    return q


#: rows per chunk of the screening pass (its temporaries stay in cache)
_CHUNK = 16384


#: the screening arrays of the last track, per thread, reused by the next one of the same
#: dtype when it is not longer (a fresh 100,000-key track's arrays cost as many page faults
#: as the sums cost arithmetic); kept only while they take at most this many bytes
_KEEP_BYTES = 16 << 20
_scratch = threading.local()


def _screen_arrays(n: int, dt):
    """``(n2, d, tmp, buf)``: (n,), (n-1,), (n-1,) arrays and an (min(_CHUNK, n), 4) buffer of
    dtype ``dt``, this thread's reused ones when they are big enough. Their contents are
    scratch: nothing :func:`scan_quats` returns refers to them."""
    got = getattr(_scratch, "arrays", None)
    if got is None or got[0].dtype != dt or got[0].shape[0] < n or got[3].shape[0] < min(_CHUNK, n):
        got = (np.empty(n, dt), np.empty(n, dt), np.empty(n, dt),
               np.empty((min(_CHUNK, n), 4), dt))
        _scratch.arrays = got if 3 * n * np.dtype(dt).itemsize <= _KEEP_BYTES else None
    m = max(n - 1, 0)
    return got[0][:n], got[1][:m], got[2][:m], got[3]


def _norms2_and_dots(q, n2, d, buf):
    """Squared norms (N,) and raw step dots (N-1,) in ``q``'s dtype, as ``(q*q) @ 1`` and
    ``(q[:-1]*q[1:]) @ 1`` chunk by chunk, into ``n2`` and ``d`` (``buf``: a chunk-sized
    product buffer, reused)."""
    n = q.shape[0]
    ones = np.ones(4, q.dtype)
    for s in range(0, n, _CHUNK):
        e = min(s + _CHUNK, n)
        b = buf[:e - s]
        np.multiply(q[s:e], q[s:e], out=b)
        np.matmul(b, ones, out=n2[s:e])
        e1 = min(e, n - 1)
        if e1 > s:
            b = buf[:e1 - s]
            np.multiply(q[s:e1], q[s + 1:e1 + 1], out=b)
            np.matmul(b, ones, out=d[s:e1])
    return n2, d


def sorted_union(a, b) -> np.ndarray:
    """``np.union1d`` of two int arrays by sort and de-duplication (``np.unique`` imports
    ``numpy.ma``, 45 ms of a small file's run)."""
    r = np.sort(np.concatenate([np.asarray(a, np.int64), np.asarray(b, np.int64)]))
    if r.size > 1:
        r = r[np.concatenate([[True], r[1:] != r[:-1]])]
    return r


def _exact_norms(q, rows):
    """float64 norms (NaN for non-finite keys) of ``q[rows]``, as diagnostics._analyze."""
    x = q[rows].astype(np.float64)
    finite = np.isfinite(x).all(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.sqrt(np.einsum("ij,ij->i", x, x))
    norm[~finite] = np.nan
    return finite, norm


def scan_quats(quats, *, non_unit_tol: float = _NON_UNIT_TOL,
               ambiguous_tol: float = _AMBIGUOUS_TOL) -> QuatScan:
    """Classify the keys and steps of a quaternion track (N, 4) in one pass (see module doc).

    Keys: ``nan`` (a non-finite component), ``zero`` (norm < 1e-12), ``non_unit``
    (``|norm - 1| > non_unit_tol`` among the others). Steps i (key i-1 to key i) between
    valid keys, by their normalized dot d: ``ambiguous`` where ``|d| < ambiguous_tol``,
    ``flips`` where ``d <= -ambiguous_tol``."""
    q = stored_quats(quats)
    n = q.shape[0]
    empty = np.zeros(0, np.int64)
    if n == 0:
        return QuatScan(0, empty, empty, empty, empty, empty, non_unit_tol, ambiguous_tol)
    dt = q.dtype
    margin = MARGIN_F32 if dt == np.float32 else MARGIN_F64
    with np.errstate(all="ignore"):
        # screening pass in the stored dtype: squared norms and raw step dots, by chunks
        nf, d, tmp, buf = _screen_arrays(n, dt)
        _norms2_and_dots(q, nf, d, buf)
        fast = _all_clearly_unit(q, nf, d, non_unit_tol, ambiguous_tol, margin, tmp)
        if fast is not None:
            return fast
        nf = np.sqrt(nf, out=nf)
        # a key is certain when its screened norm is finite, clearly nonzero and not huge,
        # and clearly on one side of the non-unit threshold
        off = np.subtract(nf, 1)
        np.abs(off, out=off)
        non_unit_mask = off > non_unit_tol
        off -= non_unit_tol
        np.abs(off, out=off)
        sure_key = off > margin * np.maximum(nf, 1)
        sure_key &= nf > _ZERO_BAND
        sure_key &= nf < _HUGE_BAND[dt]      # also False for NaN / inf
        non_unit_mask &= sure_key
        del off
        if n > 1:
            d /= nf[:-1]
            d /= nf[1:]
            sure_step = np.abs(d) >= ambiguous_tol + margin
            sure_step &= sure_key[:-1]
            sure_step &= sure_key[1:]
            flip_mask = np.less(d, 0)
            flip_mask &= sure_step
        else:
            sure_step = np.zeros(0, bool)
            flip_mask = np.zeros(0, bool)
    unsure_keys = np.flatnonzero(~sure_key)
    unsure_steps = np.flatnonzero(~sure_step)          # step j between keys j and j+1
    nan_k, zero_k, amb_s = empty, empty, empty
    if unsure_keys.size or unsure_steps.size:
        rows = sorted_union(unsure_keys, sorted_union(unsure_steps, unsure_steps + 1))
        finite, norm = _exact_norms(q, rows)
        # keys
        ki = np.searchsorted(rows, unsure_keys)
        kf, kn = finite[ki], norm[ki]
        zero = kf & (kn < _ZERO_NORM)
        with np.errstate(invalid="ignore"):
            nu = kf & ~zero & (np.abs(kn - 1.0) > non_unit_tol)
        nan_k = unsure_keys[~kf].astype(np.int64)
        zero_k = unsure_keys[zero].astype(np.int64)
        non_unit_mask[unsure_keys[nu]] = True
        # steps: the exact normalized dot of diagnostics._analyze
        if unsure_steps.size:
            amb, flp = _exact_steps(q, unsure_steps, ambiguous_tol)
            amb_s = (amb + 1).astype(np.int64)
            flip_mask[flp] = True
    flips = np.flatnonzero(flip_mask) + 1
    return QuatScan(n, nan_k, zero_k, np.flatnonzero(non_unit_mask), amb_s,
                    flips.astype(np.int64), non_unit_tol, ambiguous_tol)


def _all_clearly_unit(q, n2, d, non_unit_tol, ambiguous_tol, margin, tmp=None):
    """The usual track: every key clearly unit (``|norm - 1| < tol - 2 margin``, checked by
    the min and max of the squared norms; NaN fails it). Then no key is zero, NaN or
    non-unit, and a step's normalized dot has the sign of its raw dot and at least
    ``|raw| / (1 + tol)^2`` in magnitude, so the steps with ``|raw|`` above
    ``(ambiguous_tol + margin)(1 + tol)^2`` are sure; the others (if any) are recomputed
    exactly. Returns the scan, or ``None`` when the track is not of that kind."""
    lo, hi = 1.0 - non_unit_tol + 2 * margin, 1.0 + non_unit_tol - 2 * margin
    if not lo < hi or n2.size == 0:
        return None
    if not (float(n2.min()) > lo * lo and float(n2.max()) < hi * hi):
        return None
    thr = (ambiguous_tol + margin) * (1.0 + non_unit_tol) ** 2
    empty = np.zeros(0, np.int64)
    flips = np.flatnonzero(d <= -thr)
    amb = empty
    absd = np.abs(d, out=tmp)
    if d.size and not float(absd.min()) >= thr:
        near = np.flatnonzero(absd < thr)          # steps j: keys j and j+1
        amb, flp = _exact_steps(q, near, ambiguous_tol)
        if flp.size:
            flips = sorted_union(flips, flp)
    return QuatScan(n2.size, empty, empty, empty, (amb + 1).astype(np.int64),
                    (flips + 1).astype(np.int64), non_unit_tol, ambiguous_tol)


def _exact_steps(q, steps, ambiguous_tol):
    """Of the steps ``steps`` (step j: keys j, j+1), the ambiguous ones and the flips, by the
    exact float64 arithmetic of ``diagnostics._analyze``."""
    rows = sorted_union(steps, steps + 1)
    finite, norm = _exact_norms(q, rows)
    valid = finite & (norm >= _ZERO_NORM)
    i0 = np.searchsorted(rows, steps)
    i1 = np.searchsorted(rows, steps + 1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        inv = np.where(valid, 1.0 / norm, np.nan)
        raw = np.einsum("ij,ij->i", q[steps].astype(np.float64),
                        q[steps + 1].astype(np.float64))
        raw *= inv[i0]
        raw *= inv[i1]
        amb = np.abs(raw) < ambiguous_tol
        flp = raw <= -ambiguous_tol
    return steps[amb], steps[flp]


def _negated_runs(scan: QuatScan):
    """The keys the shortest-path fix negates as sorted indices (int64) when there is no
    ambiguous step and they are few (under 1/8 of the keys): the runs [f0, f1), [f2, f3), ...
    (and [f_last, n) after an odd count) of a mocap track, one concatenation of ranges;
    otherwise None."""
    n = scan.n
    f = scan.flips
    if not f.size or scan.ambiguous.size:
        return None
    starts = f[0::2]
    ends = np.append(f[1::2], n) if f.size % 2 else f[1::2]
    lengths = ends - starts
    total = int(lengths.sum())
    if total * 8 >= n:
        return None
    offsets = starts - (np.cumsum(lengths) - lengths)
    return np.arange(total, dtype=np.int64) + np.repeat(offsets, lengths)


def flip_parity(scan: QuatScan) -> np.ndarray:
    """Keys (bool, N) that the shortest-path fix negates: the parity of the sign flips since
    the last ambiguous step (the first key of each run between ambiguous steps keeps its
    authored sign, as ``fix_sign_flips`` of each run does)."""
    n = scan.n
    f = scan.flips
    rows = _negated_runs(scan)
    if rows is not None:
        par = np.zeros(n, bool)
        par[rows] = True
        return par
    toggle = np.zeros(n, bool)
    toggle[f] = True
    par = np.logical_xor.accumulate(toggle)
    if scan.ambiguous.size and scan.flips.size:
        start = np.zeros(n, np.intp)
        start[scan.ambiguous] = scan.ambiguous
        np.maximum.accumulate(start, out=start)
        par ^= par[start]      # parity relative to the run's first key
    return par


def fix_from_scan(quats, scan: QuatScan, *, normalize: bool = True,
                  fix_flips: bool = True):
    """Apply the clean's quaternion fixes from ``scan`` (no second pass over the dots).

    Returns ``(values, negated, normalized)``: a new array in ``quats``'s dtype (or ``quats``
    itself when nothing is fixed), the keys whose sign changed (bool, N) and the key indices
    normalized. Non-unit keys are normalized in float64 (pre-scaled by their largest
    component, so a 1e154 or 1e-300 key does not over/underflow) and stored once in the
    track's dtype; flips are fixed by negation (exact)."""
    q = stored_quats(quats)
    n = q.shape[0]
    norm_idx = scan.non_unit if normalize else np.zeros(0, np.int64)
    par = flip_parity(scan) if (fix_flips and scan.flips.size) else None
    if par is None and not norm_idx.size:
        return q, np.zeros(n, bool), norm_idx
    out = q.copy()
    if par is not None:   # negation by a multiply by -1 (exact), in place, chunk by chunk
        negate_rows(out, par)
    if norm_idx.size:
        out[norm_idx] = _normalized(q, norm_idx, par[norm_idx] if par is not None else None)
    if par is None:
        return out, np.zeros(n, bool), norm_idx
    return out, par, norm_idx


def _normalized(q, norm_idx, neg):
    """The fixed keys ``norm_idx`` (float64): normalized, pre-scaled by their largest
    component, negated where ``neg`` (bool, one per key of ``norm_idx``; None: nowhere)."""
    sub = q[norm_idx].astype(np.float64)
    sub /= np.max(np.abs(sub), axis=1, keepdims=True)
    sub /= np.linalg.norm(sub, axis=1, keepdims=True)
    if neg is not None:
        sub[neg] *= -1
    return sub


def fix_rows_from_scan(quats, scan: QuatScan, *, normalize: bool = True,
                       fix_flips: bool = True):
    """:func:`fix_from_scan` as the keys it changes: ``(rows, keys, normalized)``, ``rows``
    the sorted key indices negated or normalized (int64), ``keys`` their new values in
    ``quats``'s dtype (``(len(rows), 4)``), ``normalized`` as in :func:`fix_from_scan`. So
    ``values = quats.copy(); values[rows] = keys`` is, bit for bit, the array
    :func:`fix_from_scan` returns, without a new copy of the whole track (a fix-only clean
    changes a few keys of a long one)."""
    q = stored_quats(quats)
    norm_idx = scan.non_unit if normalize else np.zeros(0, np.int64)
    neg = np.zeros(0, np.int64)                 # the negated keys
    if fix_flips and scan.flips.size:
        neg = _negated_runs(scan)
        if neg is None:
            neg = np.flatnonzero(flip_parity(scan))
    rows = sorted_union(neg, norm_idx) if norm_idx.size else neg
    keys = np.take(q, rows, axis=0)             # a copy
    minus = q.dtype.type(-1)
    if rows is neg:
        np.multiply(keys, minus, out=keys)      # exact, as negate_rows
    elif neg.size:
        at = np.searchsorted(rows, neg)
        keys[at] = keys[at] * minus
    if norm_idx.size:
        was_neg = None
        if neg.size:
            k = np.minimum(np.searchsorted(neg, norm_idx), neg.size - 1)
            was_neg = neg[k] == norm_idx
        keys[np.searchsorted(rows, norm_idx)] = _normalized(q, norm_idx, was_neg)
    return rows, keys, norm_idx
