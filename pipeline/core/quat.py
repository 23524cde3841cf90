"""Quaternion basics: numpy only, vectorized, float64, **x, y, z, w** order.

All functions broadcast over leading axes ``(..., 4)`` unless stated otherwise. The product is
Hamilton's, matching scipy's composition: ``R(quat_multiply(p, q)) == R(p) * R(q)``.

Numerics
--------
* Angles are computed with ``atan2`` of a sine-like and a cosine-like quantity, never with
  ``acos`` of a dot product, so they are accurate to ~1e-16 rad at 0 and near 180 degrees.
* :func:`slerp` uses the Gram-Schmidt form ``p cos(u w) + r sin(u w)`` with
  ``r = (q - (p.q) p) / |q - (p.q) p|`` and ``w = atan2(|q - (p.q) p|, p.q)``: no division by a
  vanishing ``sin(w)``, exact endpoints, unit result to rounding.
"""
from __future__ import annotations

import numpy as np

__all__ = ["normalize", "fix_sign_flips", "slerp", "quat_dot", "quat_multiply", "quat_conjugate",
           "angle_between", "quat_exp", "quat_log", "as_quats"]

#: rows per chunk for streaming passes (keeps temporaries in cache)
_CHUNK = 1 << 13
#: fix_sign_flips gathers the odd-parity rows of a chunk when fewer than 1/_SPARSE of them
_SPARSE = 8
#: byte alignment of fix_sign_flips' output and chunk buffers: a cache line (numpy's own
#: allocations start 16 bytes past one, so that every 64-byte SIMD store of a ufunc spans two
#: lines: about 4% of the random-signs fix)
_ALIGN = 64
#: floor for a sine before dividing by it (0/TINY == 0, x/TINY finite for |x| <= 1)
TINY = 1e-300


def as_quats(quats, name: str = "quats", *, ndim: int | None = 2) -> np.ndarray:
    """``quats`` as a float64 array of shape (N, 4) (or (..., 4) with ``ndim=None``).

    Raises ``ValueError("Expected `quats` to have shape (N, 4), got (3, 3)")`` otherwise.
    Returns the input itself when it already is a float64 array (no copy).
    """
    q = np.asarray(quats, dtype=np.float64)
    if ndim == 2:
        if q.ndim != 2 or q.shape[1] != 4:
            raise ValueError(f"Expected `{name}` to have shape (N, 4), got {q.shape}")
    elif q.ndim < 1 or q.shape[-1] != 4:
        raise ValueError(f"Expected `{name}` to have shape (..., 4), got {q.shape}")
    return q


def _aligned_empty(shape, dtype=np.float64) -> np.ndarray:
    """An uninitialized C-contiguous array whose data starts on a :data:`_ALIGN` boundary: a
    view into a buffer ``_ALIGN`` bytes longer, made read-only (the view stays writeable), so
    that code walking ``.base`` for a writeable owner (``sampling.immutable``) sees none."""
    dtype = np.dtype(dtype)
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    size = dtype.itemsize
    for d in shape:
        size *= d
    raw = np.empty(size + _ALIGN, np.uint8)
    off = -raw.ctypes.data % _ALIGN
    a = raw[off:off + size].view(dtype).reshape(shape)
    raw.flags.writeable = False
    return a


def _chunk_buffers(c: int, aligned: bool = True):
    """fix_sign_flips' buffers for chunks of up to ``c`` keys, cut from one cache-line aligned
    allocation (or, ``aligned=False``, for a short track, plain ones): products (c, 4) float64,
    dots (c,) float64, toggles (c rounded up to whole uint64 words, bool) and four bytes per
    key (c,) uint32."""
    c8 = -(-c // 8) * 8
    if not aligned:
        return np.empty((c, 4)), np.empty(c), np.empty(c8, np.bool_), np.empty(c, np.uint32)
    sizes = (32 * c, 8 * c, c8, 4 * c)
    parts = [-(-b // _ALIGN) * _ALIGN for b in sizes]
    arena = _aligned_empty(sum(parts), np.uint8)
    out, o = [], 0
    for b, part, dt in zip(sizes, parts, (np.float64, np.float64, np.bool_, np.uint32)):
        out.append(arena[o:o + b].view(dt))
        o += part
    prod, dot, odd, bytes4 = out
    return prod.reshape(c, 4), dot, odd, bytes4


def quat_dot(p, q) -> np.ndarray:
    """4D dot product over the last axis, broadcasting: shape ``broadcast(p, q).shape[:-1]``."""
    p = as_quats(p, "p", ndim=None)
    q = as_quats(q, "q", ndim=None)
    return np.einsum("...i,...i->...", p, q)


def normalize(q) -> np.ndarray:
    """Unit quaternions ``q / |q|`` (new array, shape (..., 4)).

    Raises ``ValueError`` naming the first offending index for zero-norm or non-finite input.
    """
    q = as_quats(q, "q", ndim=None)
    n = np.sqrt(np.einsum("...i,...i->...", q, q))
    bad = ~(n > 0) | ~np.isfinite(n)
    if bad.any():
        i = np.unravel_index(int(np.argmax(bad)), n.shape)
        where = f" at index {i[0] if len(i) == 1 else tuple(int(k) for k in i)}" if n.ndim else ""
        what = "zero norm" if n[i] == 0 else "non-finite"
        raise ValueError(f"Found {what} quaternion{where}: {q[i].tolist()}")
    return q / n[..., None]


def quat_conjugate(q) -> np.ndarray:
    """Conjugate ``(-x, -y, -z, w)``: the inverse rotation of a unit quaternion."""
    q = as_quats(q, "q", ndim=None)
    out = -q
    out[..., 3] = q[..., 3]
    return out


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product ``p q`` (xyzw), broadcasting; ``R(p q) = R(p) R(q)`` as in scipy."""
    p = as_quats(p, "p", ndim=None)
    q = as_quats(q, "q", ndim=None)
    px, py, pz, pw = np.moveaxis(p, -1, 0)
    qx, qy, qz, qw = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
        pw * qw - px * qx - py * qy - pz * qz,
    ], axis=-1)


def angle_between(p, q) -> np.ndarray:
    """Rotation angle (radians, in [0, pi]) of ``p^-1 q``, broadcasting; q ~ -q.

    Uses ``2 atan2(|v|, |w|)`` of the relative quaternion, accurate near 0 and near pi;
    inputs need not be unit (the ratio is scale free).
    """
    r = quat_multiply(quat_conjugate(p), q)
    v = np.sqrt(np.einsum("...i,...i->...", r[..., :3], r[..., :3]))
    return 2.0 * np.arctan2(v, np.abs(r[..., 3]))


def quat_exp(v) -> np.ndarray:
    """Unit quaternion ``exp(v)`` of pure quaternions ``v`` (..., 3): ``(sin|v| v/|v|, cos|v|)``.

    ``|v|`` is the half rotation angle (the arc length on S3), so ``exp(rotvec / 2)`` is the
    rotation of ``rotvec``. Stable at ``v = 0``.
    """
    v = np.asarray(v, dtype=np.float64)
    th = np.sqrt(np.einsum("...i,...i->...", v, v))
    out = np.empty(v.shape[:-1] + (4,))
    out[..., :3] = v * (np.sin(th) / np.maximum(th, TINY))[..., None]
    out[..., 3] = np.cos(th)
    return out


def quat_log(q) -> np.ndarray:
    """Pure-quaternion log (..., 3) of unit quaternions: ``atan2(|v|, w) v / |v|`` (0 at identity).

    Inverse of :func:`quat_exp` for ``|log| < pi``. The magnitude is the half rotation angle
    (arc length on S3), in [0, pi]; ``q`` with ``w < 0`` gives the long way round.
    """
    q = as_quats(q, "q", ndim=None)
    v = q[..., :3]
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    return v * (np.arctan2(s, q[..., 3]) / np.maximum(s, TINY))[..., None]


def fix_sign_flips(quats, out=None) -> np.ndarray:
    """Continuous copy of a quaternion track (N, 4): each key in the hemisphere of the previous.

    Only signs change (``q`` and ``-q`` are the same rotation), so every key keeps its rotation.
    Key ``i`` is negated when the number of negative dots ``q[j-1] . q[j]`` for ``j <= i``
    (computed on the *input*) is odd; a dot of exactly 0 (or NaN) counts as the same hemisphere.
    Returns a new float64 array (the input is not modified), or ``out`` (below).

    No Python loop per key. The input is copied to the output whole (one memcpy, which glibc
    streams past the cache for a large array: the fastest write there is; the output's pages
    are faulted in first, one write per 4 kB, which is cheaper than faulting inside the
    copy; a float32 input is converted straight into the output instead), then the output is
    fixed in place in cache-sized chunks (:data:`_CHUNK` keys, starting on cache lines where
    the output's rows allow it: a long track's new output and the chunk buffers are
    :data:`_ALIGN`-aligned, :func:`_aligned_empty`):
    per chunk the dots are one multiply plus column sums in the order ``((x + y) + z) + w``
    (the chunk's first dot, taken with a previous key already negated, is the exact negative
    of the input's), the parity of the negative ones is carried from chunk to chunk, and

    * a chunk with few keys to negate (a mocap track) only records the runs of odd keys
      between its negative dots (no per-key parity array): they are negated at the end, in
      one take and one put of whole rows over the track;
    * a chunk with many (random signs) is negated in place while it is in cache: the
      running parity as +-1 bytes, 8 keys per uint64 word (:func:`_odd_signs`), four bytes
      per key cast to a (m, 4) table of +-1.0, one multiply.

    Negation is a multiply by -1.0 (exact), as it always was: the bits are those of
    ``q * (1 - 2 parity)[:, None]``. The only O(N) allocation is the output; temporaries are
    a few chunk-sized buffers and the indices of the keys negated at the end.

    ``out``: an optional C-contiguous float64 (N, 4) array for the result, which may be
    ``quats`` itself (fixed in place: no copy); it must not overlap ``quats`` otherwise.
    """
    if (out is None and isinstance(quats, np.ndarray) and quats.dtype.kind == "f"
            and quats.dtype != np.float64 and quats.ndim == 2 and quats.shape[1] == 4):
        q = None     # float32 (a glTF output): converted straight into the output, fixed there
        n = quats.shape[0]
    else:
        q = as_quats(quats)
        n = q.shape[0]
    if out is None:
        if n > 4 * _CHUNK:
            out = _aligned_empty((n, 4))
            out.reshape(-1)[::512] = 0.0      # fault the output's pages in, one write each
        else:    # a short track: per-call costs matter more than aligned stores
            out = np.empty((n, 4))
    elif not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == (n, 4)
              and out.flags.c_contiguous and out.flags.writeable):
        raise ValueError(f"Expected `out` to be a writeable C-contiguous float64 array of "
                         f"shape {(n, 4)}")
    if q is None:
        np.copyto(out, quats)
        q = out
    elif out is not q:
        np.copyto(out, q)
    if n < 2:
        return out
    c = min(_CHUNK, n)    # keys per chunk (the first has c - 1, or c after an odd row)
    prod, dot, odd, bytes4 = _chunk_buffers(c, aligned=n > 4 * _CHUNK)  # odd: whole words
    words = wtop = wacc = full_dense = None      # made for the first dense chunk
    full = (prod, dot, odd[:c], *prod.T)    # the views of a whole chunk, made once
    starts = [1]
    if n > c:
        base = out.ctypes.data
        if base % 32 == 0:    # rows on 32-byte boundaries: chunks start on cache lines
            starts += range(c + (base // 32 & 1), n, c)
        else:
            starts += range(1 + c, n, c)
    bounds = []
    parity = negated = False     # parity so far; whether out[s - 1] was negated in place
    for s, e in zip(starts, starts[1:] + [n]):
        m = e - s
        oc = out[s:e]
        if m == c:
            pp, dd, nn, x, y, z, w = full
        else:
            pp, dd, nn = prod[:m], dot[:m], odd[:m]
            x, y, z, w = pp.T
        np.multiply(out[s - 1:e - 1], oc, out=pp)
        np.add(x, y, out=dd)
        dd += z
        dd += w
        np.less(dd, 0.0, out=nn)
        if negated:      # the dot with the input's key is -dd[0] (exact): negative iff dd[0] > 0
            nn[0] = dd[0] > 0.0
        if parity:       # fold the carried parity into the chunk's first toggle
            nn[0] = not nn[0]
        k = int(np.count_nonzero(nn))
        parity = bool(k & 1)
        negated = False
        if k == 0:
            continue
        runs = _sparse_runs(nn, k, m)
        if runs is not None:
            runs += s
            bounds.append(runs)
            continue
        if 2 * m < _CHUNK:     # a short chunk (a short track's): fewer calls
            np.logical_xor.accumulate(nn, out=nn)
            _negate_rows(oc, nn, bytes4, prod)   # the products are dead: their buffer, the table
            negated = parity
            continue
        # many toggles: the running parity as +-1 bytes, four per key, cast to a (m, 4) table
        # in the products' (dead) buffer, one multiply of the chunk in cache
        if words is None:
            words = odd.view("<u8")      # little-endian words: byte j is key j
            wtop = np.empty(len(words), "<u8")
            wacc = np.empty(len(words), "<u8")
            full_dense = (words, wtop, wacc, bytes4, odd.view(np.uint8)[:c],
                          bytes4.view(np.int8).reshape(c, 4))
        if m == c:
            ww, wt, wa, b4, b1, t8 = full_dense
        else:
            nw = -(-m // 8)
            ww, wt, wa, b4 = words[:nw], wtop[:nw], wacc[:nw], bytes4[:m]
            b1, t8 = odd.view(np.uint8)[:m], b4.view(np.int8).reshape(m, 4)
        _odd_signs(ww, wt, wa)
        np.copyto(b4, b1)            # one byte -> four: 0x01 -> 0x01010101, 0xFF -> 0xFFFFFFFF
        b4 *= _BYTES4
        np.copyto(pp, t8)
        np.multiply(oc, pp, out=oc)
        negated = parity
    if bounds:
        edges = np.concatenate(bounds)
        starts = edges[0::2]
        lengths = edges[1::2] - starts
        if int(lengths.max()) == 1:
            rows = starts
        else:
            total = int(lengths.sum())
            rows = np.arange(total) + np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
        _negate_gathered(out, q, rows)
    return out


_BYTES8 = np.uint64(0x0101010101010101)
_BYTES4 = np.uint32(0x01010101)


def _odd_signs(words, top, acc) -> None:
    """In place: the toggles (bool bytes) packed in ``words`` (uint64, little-endian, 8 keys
    each) become the int8 sign of their running parity, 1 (even) or -1 (odd, 0xFF), for the
    same result as ``1 - 2 logical_xor.accumulate`` (bytes past the last key may be junk: they
    only reach later bytes of the last word). ``top``, ``acc``: uint64 buffers as long.

    A multiply by 0x0101...01 puts in every byte the sum of the bytes up to it (at most 8: no
    carry between bytes), the low bit is its parity within the word; the parity of the words
    before is an xor-accumulate over the words' last bytes (8 times shorter than a byte-wise
    ``logical_xor.accumulate``, which runs a scalar loop)."""
    np.multiply(words, _BYTES8, out=words)
    np.bitwise_and(words, _BYTES8, out=words)         # parity within the word, per byte
    np.right_shift(words, 56, out=top)                # the word's own parity
    np.multiply(top, _BYTES8, out=top)                # ... in every byte
    np.bitwise_xor.accumulate(top, out=acc)
    np.bitwise_xor(acc, top, out=acc)                 # parity of the words before
    np.bitwise_xor(words, acc, out=words)             # running parity: 0 or 1 per byte
    np.multiply(words, np.uint64(0xFE), out=words)    # 0 or 0xFE (no carry)
    np.bitwise_or(words, _BYTES8, out=words)          # 0x01 or 0xFF: int8 +1 or -1


def _sparse_runs(toggles, k: int, m: int):
    """Positions (ints, even count, chunk-relative) bounding the runs of odd keys
    ``[p0, p1), [p2, p3), ...`` of a chunk of ``m`` keys with ``k`` parity toggles, or None
    when they are not few (fewer than 1/:data:`_SPARSE` of the keys, in runs of any length)."""
    if k * _SPARSE >= m:
        return None
    pos = np.flatnonzero(toggles)
    odd_keys = int(pos[1::2].sum()) - int(pos[0::2].sum()) + (m if k & 1 else 0)
    if odd_keys * _SPARSE >= m:
        return None
    return np.append(pos, m) if k & 1 else pos


def _negate_gathered(a, src, rows) -> None:
    """``a[rows] = src[rows] * -1`` for C-contiguous (N, 4) arrays of one dtype and sorted row
    indices: one ``take`` and one put of whole rows (through a void view: numpy's fancy
    indexing of 2-D rows is several times slower)."""
    vals = np.take(src, rows, axis=0)
    vals *= a.dtype.type(-1)
    row = np.dtype((np.void, 4 * a.dtype.itemsize))
    if a.flags.c_contiguous:
        a.view(row).reshape(-1)[rows] = vals.view(row).reshape(-1)
    else:
        a[rows] = vals


def _negate_rows(a, odd, bytes4, table) -> None:
    """Multiply by -1 (exact) the rows of ``a`` (m, 4) where ``odd`` (bool, m) is True, in place,
    m at most the length of the buffers ``bytes4`` (uint32) and ``table`` (m, 4), ``a``'s dtype.

    Nothing for no odd row, one multiply for all; the odd rows gathered when they are fewer
    than 1/:data:`_SPARSE` (:func:`_negate_gathered`); otherwise one contiguous multiply by a
    (m, 4) table of +-1: the bytes of a uint32 0/1 times 0xFEFEFEFE plus 0x01010101 are four
    int8 -1/+1, which cast to the table in one call (a (m, 1) broadcast would run an inner
    loop of 4 per row)."""
    m = a.shape[0]
    k = int(np.count_nonzero(odd))
    if k == 0:
        return
    minus = a.dtype.type(-1)
    if k == m:
        np.multiply(a, minus, out=a)
    elif k * _SPARSE < m:
        _negate_gathered(a, a, np.flatnonzero(odd))
    else:
        b = bytes4[:m]
        np.copyto(b, odd, casting="unsafe")
        b *= 0xFEFEFEFE
        b += 0x01010101
        t = table[:m]
        np.copyto(t, b.view(np.int8).reshape(m, 4))
        np.multiply(a, t, out=a)


def negate_rows(a, odd) -> None:
    """Multiply by -1 (exact, in place) the rows of a float (N, 4) array ``a`` where ``odd``
    (bool, N) is True, chunk by chunk (see :func:`_negate_rows`); ``a`` keeps its dtype."""
    n = a.shape[0]
    k = int(np.count_nonzero(odd))
    if k == 0:
        return
    if k * _SPARSE < n:      # few odd rows (the usual track): one gather for the whole array
        _negate_gathered(a, a, np.flatnonzero(odd))
        return
    c = min(_CHUNK, n)
    bytes4 = np.empty(c, np.uint32)
    table = np.empty((c, 4), a.dtype)
    for s in range(0, n, c):
        _negate_rows(a[s:s + c], odd[s:s + c], bytes4, table)


def slerp(p, q, u) -> np.ndarray:
    """Spherical linear interpolation from ``p`` (u=0) to ``q`` (u=1), shortest path.

    ``p``, ``q``: (..., 4), normalized here; ``u``: scalar or array broadcasting with
    ``p.shape[:-1]``. ``q`` is negated where ``p . q < 0`` (the shorter arc; at exactly 180
    degrees, ``p . q == 0``, ``q`` is kept). Stable for tiny angles (the Gram-Schmidt form never
    divides by ``sin`` of the angle) and near 180 degrees; the result is unit to rounding.
    ``u`` outside [0, 1] extrapolates along the same great circle.
    """
    p = normalize(p)
    q = normalize(q)
    u = np.asarray(u, dtype=np.float64)
    c = np.einsum("...i,...i->...", p, q)
    sgn = np.where(c < 0, -1.0, 1.0)
    q = q * sgn[..., None]
    c = c * sgn
    return _slerp_unit(p, q, c, u)


def _slerp_unit(p, q, c, u):
    """Great-circle slerp of unit ``p``, ``q`` with ``c = p . q`` (no sign handling)."""
    r = q - c[..., None] * p
    s = np.sqrt(np.einsum("...i,...i->...", r, r))
    w = np.arctan2(s, c)
    uw = u * w
    return p * np.cos(uw)[..., None] + r * (np.sin(uw) / np.maximum(s, TINY))[..., None]

