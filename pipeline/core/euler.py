"""Euler angles <-> quaternions, and continuity of Euler tracks (numpy only, vectorized).

Conventions (scipy's, see CONTRIBUTING.md)
------------------------------------------
* ``order`` is 1 to 3 axis letters, all lowercase = **extrinsic** (fixed axes) or all uppercase =
  **intrinsic** (moving axes); no axis may repeat consecutively. The 12 three-axis sequences are
  the 6 Tait-Bryan ones (``xyz xzy yxz yzx zxy zyx``, "asymmetric") and the 6 proper Euler ones
  (``xyx xzx yxy yzy zxz zyz``, "symmetric").
* Angles are packed in the order of the letters. Extrinsic ``"xyz"`` is ``R = Rz(c) Ry(b) Rx(a)``
  (x applied first); intrinsic ``"XYZ"`` is ``R = Rx(a) Ry(b) Rz(c)``. USD ``rotateXYZ`` is
  extrinsic ``"xyz"``.
* Quaternions are (..., 4) float64 in x, y, z, w order; angles are radians unless ``degrees=True``.

Equivalent triples
------------------
Away from gimbal lock a rotation has exactly two Euler triples modulo 2*pi per component:
the primary one and the *alternate* one,

* asymmetric (Tait-Bryan): ``(a + pi, pi - b, c + pi)``,
* symmetric (proper Euler): ``(a + pi, -b, c + pi)``.

At gimbal lock (middle angle +-pi/2 for asymmetric, 0 or pi for symmetric) only ``a + s*c`` is
determined (``s = +-1`` depends on the order and on which lock), so the split between the first and
third angle is free. Distances between triples are L1 in angle space after unwrapping each
component to the nearest 2*pi multiple (the same measure as the total variation of a track).
"""
from __future__ import annotations

import numpy as np

from .quat import quat_multiply

__all__ = ["validate_order", "quat_from_euler", "euler_from_quat", "unroll_euler",
           "unwrap_angles", "GIMBAL_TOL"]

#: Middle-angle distance (radians) to gimbal lock under which the first/third split is treated
#: as free. Re-splitting there changes the rotation by at most about ``GIMBAL_TOL * pi`` rad, so
#: the default keeps every result the same rotation to float64 precision. Data stored in float32
#: or half precision can pass a larger ``gimbal_tol`` (e.g. 1e-6) to get canonical lock values.
GIMBAL_TOL = 1e-12

_AXES = "xyz"
_ORDER_MSG = ("Expected `order` to be 1 to 3 axes from 'xyz' (lowercase: extrinsic) or 'XYZ' "
              "(uppercase: intrinsic) with no axis repeated consecutively, e.g. 'xyz' or 'ZXZ'")


def validate_order(order) -> str:
    """Return ``order`` if it is a valid scipy-style Euler order, else raise ValueError.

    Valid: 1 to 3 letters, all from ``xyz`` (extrinsic) or all from ``XYZ`` (intrinsic), no axis
    repeated consecutively (``"x"``, ``"xy"``, ``"xyz"``, ``"ZXZ"`` ...).
    """
    if isinstance(order, str) and 1 <= len(order) <= 3:
        low = order.lower()
        same_case = order.islower() or order.isupper()
        if same_case and all(ch in _AXES for ch in low) and \
                all(low[i] != low[i + 1] for i in range(len(low) - 1)):
            return order
    raise ValueError(f"{_ORDER_MSG}, got {order!r}")


def _axis_quat(axis: int, angle):
    q = np.zeros(angle.shape + (4,), dtype=np.float64)
    q[..., 3] = np.cos(0.5 * angle)
    q[..., axis] = np.sin(0.5 * angle)
    return q


def _wrap(x, half=np.pi):
    """Wrap to [-half, half) like scipy's as_euler output."""
    return (x + half) % (2.0 * half) - half


def _nearest(x, ref, half=np.pi):
    """``x`` shifted by a multiple of the period to lie within ``half`` of ``ref``."""
    period = 2.0 * half
    return x + period * np.round((ref - x) / period)


def _order_info(order: str):
    """For a 3-axis order: (axis indices as written, extrinsic, symmetric, parity), parity being
    the sign of the permutation (i, j, k) of the first two axes and the remaining one."""
    axes = [_AXES.index(ch) for ch in order.lower()]
    extrinsic = order.islower()
    symmetric = axes[0] == axes[2]
    i, j = axes[0], axes[1]
    k = 3 - i - j
    parity = (i - j) * (j - k) * (k - i) // 2
    return axes, extrinsic, symmetric, parity


def _lock_sign(order: str, upper: np.ndarray) -> np.ndarray:
    """``s`` such that at gimbal lock the rotation depends only on ``a + s*c``.

    ``upper`` selects the lock: middle angle +pi/2 (asymmetric) or pi (symmetric) where True,
    -pi/2 or 0 where False. Derivation: at lock the middle rotation maps the first axis onto
    +-the third, so the outer rotations combine about one axis (see module docstring).
    """
    _, extrinsic, symmetric, parity = _order_info(order)
    if symmetric:
        return np.where(upper, -1.0, 1.0)
    sgn = np.where(upper, 1.0, -1.0)
    return (-parity if extrinsic else parity) * sgn


def _alternate(angles, symmetric: bool, half=np.pi):
    """The other Euler triple of the same rotation (see module docstring)."""
    alt = np.empty_like(angles)
    alt[..., 0] = angles[..., 0] + half
    alt[..., 1] = -angles[..., 1] if symmetric else half - angles[..., 1]
    alt[..., 2] = angles[..., 2] + half
    return alt


def _as_angles(angles, k: int, name="angles"):
    a = np.asarray(angles, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != k:
        raise ValueError(f"Expected `{name}` to have last dimension {k} (one angle per axis of "
                         f"the order), got shape {a.shape}")
    return a


# ---------------------------------------------------------------- conversions

def quat_from_euler(angles, order: str, *, degrees: bool = False) -> np.ndarray:
    """Quaternions (..., 4) xyzw of Euler ``angles`` (..., k), k = len(order), for any order.

    Same rotations as scipy ``Rotation.from_euler(order, angles).as_quat()``; extrinsic
    orders compose later axes on the left (``"xyz"``: q = qz * qy * qx), intrinsic on the right.
    """
    order = validate_order(order)
    a = _as_angles(angles, len(order))
    if degrees:
        a = np.deg2rad(a)
    axes = [_AXES.index(ch) for ch in order.lower()]
    q = _axis_quat(axes[0], a[..., 0])
    for n in range(1, len(axes)):
        e = _axis_quat(axes[n], a[..., n])
        q = quat_multiply(e, q) if order.islower() else quat_multiply(q, e)
    return q


def _primary(q, order: str):
    """Bernardes & Viollet (2022) quaternion -> Euler, as scipy's ``as_euler`` computes it.

    Returns (angles wrapped to [-pi, pi), the internal middle angle ``theta`` in [0, pi]; lock
    is at theta 0 or pi). Near lock the split between first and third angle is ill
    conditioned but exact for the input, and ``a + s*c`` stays well conditioned.
    """
    axes, extrinsic, symmetric, _ = _order_info(order)
    i, j, k = axes if extrinsic else axes[::-1]
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    if symmetric:
        a, b, c, d = q[..., 3], q[..., i], q[..., j], q[..., k] * sign
    else:
        a = q[..., 3] - q[..., j]
        b = q[..., i] + q[..., k] * sign
        c = q[..., j] + q[..., 3]
        d = q[..., k] * sign - q[..., i]
    # sqrt of squares rather than hypot (3x faster); fine for quaternions of norm > 1e-150
    theta = 2.0 * np.arctan2(np.sqrt(c * c + d * d), np.sqrt(a * a + b * b))
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)
    out = np.empty(q.shape[:-1] + (3,), dtype=np.float64)
    first, third = (0, 2) if extrinsic else (2, 0)
    np.subtract(half_sum, half_diff, out=out[..., first])
    np.add(half_sum, half_diff, out=out[..., third])
    if symmetric:
        out[..., 1] = theta
    else:
        out[..., third] *= sign
        np.subtract(theta, 0.5 * np.pi, out=out[..., 1])
    # all values are in [-2pi, 2pi]: one conditional turn wraps them to [-pi, pi)
    out -= (2.0 * np.pi) * (out >= np.pi)
    out += (2.0 * np.pi) * (out < -np.pi)
    return out, theta


def euler_from_quat(quats, order: str, *, degrees: bool = False, reference=None,
                    gimbal_tol: float = GIMBAL_TOL) -> np.ndarray:
    """Euler angles (..., k) of quaternions (..., 4) xyzw (need not be unit) in ``order``.

    Three-axis orders use the Bernardes & Viollet (2022) method (as scipy does), which is
    accurate at and near gimbal lock; the result is always the input rotation (to float64
    precision), and away from lock equals scipy ``as_euler`` (angles in [-pi, pi)).

    Without ``reference``: at gimbal lock (middle angle within ``gimbal_tol`` of the lock) the
    third angle is 0 and the middle angle the exact lock value, as scipy does.

    With ``reference`` (broadcastable to the output, same unit): each result is the equivalent
    triple closest to it -- the primary or the alternate solution, each component shifted by a
    multiple of 2*pi to within pi of the reference, whichever is nearer in L1 (ties keep the
    primary); at gimbal lock the free first/third split is the one nearest the reference (the
    change ``e`` needed in ``a + s*c`` is shared equally, which is L1- and L2-optimal).

    Single-axis orders give the twist angle about that axis, ``2*atan2(q_axis, w)`` (exact when
    the rotation is about that axis). Two-axis orders cannot represent every rotation and raise.
    """
    order = validate_order(order)
    q = np.asarray(quats, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ValueError(f"Expected `quats` to have shape (..., 4), got {q.shape}")
    ref = None
    if reference is not None:
        ref = np.asarray(reference, dtype=np.float64)
        if degrees:
            ref = np.deg2rad(ref)
    if len(order) == 2:
        raise ValueError(f"euler_from_quat needs a 1- or 3-axis order (a 2-axis order cannot "
                         f"represent every rotation), got {order!r}")
    if len(order) == 1:
        ax = _AXES.index(order.lower())
        out = _wrap(2.0 * np.arctan2(q[..., ax], q[..., 3]))[..., None]
        if ref is not None:
            out = _nearest(out, _broadcast_ref(ref, out.shape))
        return np.rad2deg(out) if degrees else out

    out, theta = _primary(q, order)
    _, _, symmetric, _ = _order_info(order)
    lock = (theta <= gimbal_tol) | (theta >= np.pi - gimbal_tol)
    any_lock = bool(np.any(lock))
    if any_lock:
        upper = theta[lock] > 0.5 * np.pi
        s = _lock_sign(order, upper)
        sigma = out[lock, 0] + s * out[lock, 2]               # well conditioned at lock
        if symmetric:
            b_lock = np.where(upper, np.pi, 0.0)
        else:
            b_lock = np.where(upper, 0.5 * np.pi, -0.5 * np.pi)

    if ref is None:
        if any_lock:
            out[lock, 0] = _wrap(sigma)
            out[lock, 1] = _wrap(b_lock)
            out[lock, 2] = 0.0
        return np.rad2deg(out) if degrees else out

    ref = _broadcast_ref(ref, out.shape)
    cand_p = _nearest(out, ref)
    cand_a = _nearest(_alternate(out, symmetric), ref)
    dist_p = np.abs(cand_p - ref).sum(axis=-1)
    dist_a = np.abs(cand_a - ref).sum(axis=-1)
    res = np.where((dist_a < dist_p)[..., None], cand_a, cand_p)
    if any_lock:
        ra, rb, rc = ref[lock, 0], ref[lock, 1], ref[lock, 2]
        e = _wrap(sigma - (ra + s * rc))
        res[lock, 0] = ra + 0.5 * e
        res[lock, 1] = _nearest(b_lock, rb)
        res[lock, 2] = rc + s * 0.5 * e
    return np.rad2deg(res) if degrees else res


def _broadcast_ref(ref, shape):
    try:
        return np.broadcast_to(ref, shape)
    except ValueError:
        raise ValueError(f"Expected `reference` to broadcast to the result shape {shape}, "
                         f"got shape {ref.shape}") from None


# ---------------------------------------------------------------- continuity of tracks

def unwrap_angles(angles, *, degrees: bool = False, axis: int = 0) -> np.ndarray:
    """Per-component 2*pi (or 360) unwrap along ``axis``, like ``np.unwrap``: every step becomes
    the shortest one modulo a full turn. Each value keeps its angle modulo a full turn."""
    a = np.asarray(angles, dtype=np.float64)
    return np.unwrap(a, axis=axis, period=360.0 if degrees else 2.0 * np.pi)


def _torus_l1(x, y, half):
    """Per-row L1 distance of angle vectors, each component modulo a full turn."""
    return np.abs(_wrap(y - x, half)).sum(axis=-1)


def unroll_euler(angles, order: str, *, degrees: bool = False,
                 gimbal_tol: float = GIMBAL_TOL) -> np.ndarray:
    """Continuity filter for an Euler track (N, k) in ``order``: same rotations, fewer jumps.

    Guarantees: every sample is the same rotation as the input, and the total variation
    ``sum_i sum_comp |angle[i] - angle[i-1]|`` is never larger than that of a per-component
    unwrap (``np.unwrap``). One- and two-axis tracks are exactly ``np.unwrap``.

    Three-axis tracks, in three vectorized passes:

    1. *Alternate solutions.* Each sample may be replaced by its alternate triple ``alt(x)``.
       ``alt`` is an isometry and an involution of the angle torus with its L1 metric, so the
       cost of step i only depends on whether the two samples use the same solution
       (``d(x[i-1], x[i])``) or not (``d(x[i-1], alt(x[i]))``). The optimal (Viterbi) labelling
       therefore decouples: switch at step i iff that is strictly cheaper, label = cumulative
       XOR of the switches (the first sample keeps its solution).
    2. ``np.unwrap`` per component: each step becomes its torus distance.
    3. *Gimbal-lock stretches* (middle angle within ``gimbal_tol`` of a lock, same lock
       throughout): only ``sigma = a + s*c`` is fixed there; the free coordinate ``u = a - s*c``
       is moved from its value before the stretch to its value after it in proportion to the
       accumulated ``|d sigma|``, which minimizes the stretch's L1 variation
       (``|da| + |dc| = max(|d sigma|, |d u|)``). With one neighbour, ``u`` is held. Stretches
       touching a different lock are left as they are, and so are stretches at a track end
       through which no component steps by more than 45 degrees (continuous authored motion
       is not re-split on a guess).

    A re-split can make the other solution cheaper for the sample after a stretch, so tracks
    with lock stretches repeat passes 1-3 (at most ``_MAX_ROUNDS``) until nothing changes; each
    pass can only lower the total variation. Non-finite values raise ValueError.
    """
    order = validate_order(order)
    x = _as_angles(angles, len(order))
    if x.ndim != 2:
        raise ValueError(f"Expected `angles` to have shape (N, {len(order)}), got {x.shape}")
    bad = ~np.isfinite(x).all(axis=1)
    if np.any(bad):
        raise ValueError(f"unroll_euler: non-finite angle at key {int(np.argmax(bad))}")
    half = 180.0 if degrees else np.pi
    period = 2.0 * half
    if len(order) < 3 or x.shape[0] < 2:
        return np.unwrap(x, axis=0, period=period)
    _, _, symmetric, _ = _order_info(order)
    tol = gimbal_tol * half / np.pi
    z = x
    for _ in range(_MAX_ROUNDS):
        prev = z
        z = np.unwrap(_choose_solutions(z, symmetric, half), axis=0, period=period)
        z, locked = _resplit_locks(z, order, symmetric, half, tol)
        if not locked:
            break
        z = np.unwrap(z, axis=0, period=period)
        if np.allclose(z, prev, rtol=0.0, atol=1e-12 * half):
            break
    return z


#: Rounds of passes 1-3 of :func:`unroll_euler` for tracks with gimbal-lock stretches.
_MAX_ROUNDS = 4


def _choose_solutions(x, symmetric, half):
    """Pass 1 of :func:`unroll_euler`: the per-sample primary/alternate labelling."""
    alt = _alternate(x, symmetric, half)
    same = _torus_l1(x[:-1], x[1:], half)
    cross = _torus_l1(x[:-1], alt[1:], half)
    switch = np.empty(x.shape[0], dtype=bool)
    switch[0] = False
    # the margin keeps the input where both are equal up to rounding
    np.less(cross, same - 1e-12 * half, out=switch[1:])
    label = np.logical_xor.accumulate(switch)
    return np.where(label[:, None], alt, x)


def _resplit_locks(z, order, symmetric, half, tol):
    """Pass 3 of :func:`unroll_euler` (see there); ``z`` is an unwrapped (N, 3) track.

    Returns (new track, whether any lock stretch was re-split)."""
    n = z.shape[0]
    b = z[:, 1]
    if symmetric:
        dev_low, dev_up = _wrap(b, half), _wrap(b - half, half)
    else:
        dev_low, dev_up = _wrap(b + 0.5 * half, half), _wrap(b - 0.5 * half, half)
    cls = np.zeros(n, dtype=np.int8)                    # 0: free, 1: lower lock, 2: upper lock
    cls[np.abs(dev_low) <= tol] = 1
    cls[np.abs(dev_up) <= tol] = 2
    if not np.any(cls):
        return z, False
    # maximal runs of one class; keep lock runs whose existing neighbours are free samples
    starts = np.flatnonzero(np.r_[True, cls[1:] != cls[:-1]])
    run_cls = cls[starts]
    ends = np.r_[starts[1:], n]                          # exclusive
    prev_cls = np.r_[-1, run_cls[:-1]]                   # -1: no neighbour
    next_cls = np.r_[run_cls[1:], -1]
    keep = (run_cls > 0) & (prev_cls <= 0) & (next_cls <= 0)
    # A stretch at a track end has one neighbour, so its split is a guess (u held): there,
    # only re-split when some step into or through it moves a component by more than 45
    # degrees (what a converter's arbitrary split at lock produces). Authored motion that is
    # already continuous up to the end (e.g. a steady spin ending at y = 90 deg) is kept.
    one_sided = (prev_cls < 0) | (next_cls < 0)
    big = np.abs(np.diff(z, axis=0)).max(axis=1) > 0.25 * half
    cbig = np.r_[0, np.cumsum(big)]
    lo = np.maximum(starts - 1, 0)
    hi = np.minimum(np.r_[starts[1:], n], n - 1)
    keep &= ~one_sided | ((cbig[hi] - cbig[lo]) > 0)
    if not np.any(keep):
        return z, False
    starts, ends, run_cls = starts[keep], ends[keep], run_cls[keep]
    has_prev, has_next = prev_cls[keep] == 0, next_cls[keep] == 0
    lengths = ends - starts
    first = np.r_[0, np.cumsum(lengths)[:-1]]           # run starts in the flat arrays
    last = first + lengths - 1
    run = np.repeat(np.arange(len(starts)), lengths)
    idx = _ranges(starts, lengths)

    s_run = _lock_sign(order, run_cls == 2)
    s = s_run[run]
    sigma = z[idx, 0] + s * z[idx, 2]                   # fixed by the rotation
    prev_i, next_i = np.maximum(starts - 1, 0), np.minimum(ends, n - 1)
    sig_prev = z[prev_i, 0] + s_run * z[prev_i, 2]
    sig_next = z[next_i, 0] + s_run * z[next_i, 2]
    u_prev = z[prev_i, 0] - s_run * z[prev_i, 2]
    u_next = z[next_i, 0] - s_run * z[next_i, 2]
    u_own = z[starts, 0] - s_run * z[starts, 2]
    u0 = np.where(has_prev, u_prev, np.where(has_next, u_next, u_own))
    u1 = np.where(has_next, u_next, u0)

    # |d sigma| of every step from the entry anchor to the exit anchor
    dsig = np.abs(np.diff(sigma, prepend=sigma[0]))
    dsig[first] = np.where(has_prev, np.abs(sigma[first] - sig_prev), 0.0)
    cum = np.cumsum(dsig)
    cum -= (cum[first] - dsig[first])[run]              # cumulative within each run
    total = cum[last] + np.where(has_next, np.abs(sig_next - sigma[last]), 0.0)
    # zero sigma motion: share u evenly over the steps instead
    steps = np.arange(len(idx)) - first[run] + has_prev[run]
    n_steps = np.maximum(lengths - 1 + has_prev + has_next, 1)
    tot = total[run]
    frac = np.where(tot > 0, cum / np.where(tot > 0, tot, 1.0), steps / n_steps[run])
    u = u0[run] + (u1 - u0)[run] * frac

    out = z.copy()
    out[idx, 0] = 0.5 * (sigma + u)
    out[idx, 2] = s * 0.5 * (sigma - u)
    return out, True


def _ranges(starts, lengths):
    """Concatenated ``arange(s, s + l)`` for each (s, l), vectorized."""
    first = np.r_[0, np.cumsum(lengths)[:-1]]
    step = np.ones(int(lengths.sum()), dtype=np.int64)
    step[first[1:]] = starts[1:] - (starts[:-1] + lengths[:-1] - 1)
    step[0] = starts[0]
    return np.cumsum(step)
