"""Find problems in rotation tracks: index arrays, and :class:`Problem` records for reports.

Index conventions: a *step* i goes from key i-1 to key i and is reported by the index i of the
key it arrives at (so step indices are >= 1); a *key* problem is reported by the key's index.

A step of about 180 degrees (``|dot| < ambiguous_tol`` of the normalized keys) has no shortest
path: its dot may come out as -4e-11 or +4e-11 depending on rounding. Such steps are reported
ONLY as ``ambiguous_180``; they are excluded from ``sign_flips`` even when their dot is negative.
Keys that are NaN/inf or (near) zero are reported as such and take part in no step check.
"""
from __future__ import annotations

import numpy as np

from . import problems as P
from .euler import validate_order
from .euler_auto import filter_euler
from .sampling import immutable, mark_increasing
from .scan import QuatScan, scan_quats, sorted_union

__all__ = ["find_sign_flips", "count_sign_flips", "find_ambiguous_180", "check_quats",
           "find_non_increasing_times", "find_duplicate_times", "find_euler_jumps", "diagnose_quats", "diagnose_euler",
           "quat_problems",
           "AMBIGUOUS_TOL", "NON_UNIT_TOL", "ZERO_NORM", "MAX_SHOWN"]

#: |dot| of consecutive normalized keys below which the shortest path is ambiguous.
AMBIGUOUS_TOL = 1e-6
#: Default |norm - 1| above which a key is non-unit. Storage precision must not trip it:
#: glTF normalized BYTE quaternions (KHR_mesh_quantization) are off by up to 4 * 0.5/127 in L1,
#: i.e. |norm - 1| <= 2 * 0.5/127 ~ 0.0079; half floats ~1e-3; float32 ~1e-7. Callers that know the
#: storage (float32/float64) should pass a tighter tolerance, e.g. 1e-5.
NON_UNIT_TOL = 1e-2
#: Norm below which a key is not a rotation at all.
ZERO_NORM = 1e-12
#: How many first times/indices a Problem carries.
MAX_SHOWN = 5


def _as_quats(quats) -> np.ndarray:
    q = np.asarray(quats, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"Expected `quats` to have shape (N, 4), got {q.shape}")
    return q


def _analyze(q):
    """One pass over a track: (finite keys, norms (NaN where non-finite), normalized step dots
    (N-1,), NaN where either key is non-finite or zero). Two einsums, no normalized copy."""
    finite = np.isfinite(q).all(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.sqrt(np.einsum("ij,ij->i", q, q))
    norm[~finite] = np.nan
    valid = finite & (norm >= ZERO_NORM)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        raw = np.einsum("ij,ij->i", q[:-1], q[1:])
        inv = np.where(valid, 1.0 / norm, np.nan)
        raw *= inv[:-1]
        raw *= inv[1:]
    return finite, norm, raw


def _step_dots(q):
    """Normalized dots of consecutive keys (N-1,), NaN where either key is non-finite or zero."""
    return _analyze(q)[2]


def find_ambiguous_180(quats, tol: float = AMBIGUOUS_TOL) -> np.ndarray:
    """Step indices i where ``|dot(q[i-1], q[i])| < tol`` (normalized): a ~180 degree step."""
    d = _step_dots(_as_quats(quats))
    return np.flatnonzero(np.abs(d) < tol) + 1


def find_sign_flips(quats, *, ambiguous_tol: float = AMBIGUOUS_TOL) -> np.ndarray:
    """Step indices i where ``dot(q[i-1], q[i]) < 0``, excluding ambiguous ~180 degree steps."""
    d = _step_dots(_as_quats(quats))
    return np.flatnonzero(d <= -ambiguous_tol) + 1


def count_sign_flips(quats, *, ambiguous_tol: float = AMBIGUOUS_TOL) -> int:
    """Number of steps :func:`find_sign_flips` reports."""
    return int(find_sign_flips(quats, ambiguous_tol=ambiguous_tol).size)


def check_quats(quats, tol: float = NON_UNIT_TOL) -> dict[str, np.ndarray]:
    """Key indices of bad quaternions: ``{'nan': ..., 'zero': ..., 'non_unit': ...}``.

    ``nan``: any non-finite component; ``zero``: norm < ZERO_NORM; ``non_unit``:
    ``|norm - 1| > tol`` among the other keys (see NON_UNIT_TOL for the default).
    """
    q = _as_quats(quats)
    finite = np.isfinite(q).all(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.sqrt(np.einsum("ij,ij->i", q, q))
    return _key_classes(finite, norm, tol)


def _key_classes(finite, norm, tol):
    zero = finite & (norm < ZERO_NORM)
    with np.errstate(invalid="ignore"):
        non_unit = finite & ~zero & (np.abs(norm - 1.0) > tol)
    return {"nan": np.flatnonzero(~finite), "zero": np.flatnonzero(zero),
            "non_unit": np.flatnonzero(non_unit)}


def find_duplicate_times(times) -> np.ndarray:
    """Key indices i of *duplicate pairs*: ``t[i] == t[i-1]`` (finite) with neither
    neighbour at that time too. Exporters write a step as two keys at one time; three or
    more keys at one time are not a step (the middle ones are never seen) and stay
    :func:`find_non_increasing_times`."""
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"Expected `times` to have shape (N,), got {t.shape}")
    if t.size < 2:
        return np.empty(0, dtype=np.intp)
    with np.errstate(invalid="ignore"):
        eq = np.isfinite(t[1:]) & (t[1:] == t[:-1])      # eq[j]: step j+1 has zero length
    alone = eq.copy()
    alone[1:] &= ~eq[:-1]
    alone[:-1] &= ~eq[1:]
    return np.flatnonzero(alone) + 1


def find_non_increasing_times(times, *, allow_pairs: bool = False) -> np.ndarray:
    """Key indices of bad times: every non-finite time, and every i >= 1 with finite
    ``t[i] <= t[i-1]`` (a step next to a non-finite time is not compared). With
    ``allow_pairs``, duplicate pairs (:func:`find_duplicate_times`) are not bad."""
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"Expected `times` to have shape (N,), got {t.shape}")
    finite = np.isfinite(t)
    bad = ~finite
    bad[1:] |= finite[1:] & finite[:-1] & (t[1:] <= t[:-1])
    if allow_pairs:
        bad[find_duplicate_times(t)] = False
    return np.flatnonzero(bad)


def find_euler_jumps(angles, order: str, *, degrees: bool = False,
                     atol: float = 1e-9, mode="always", times=None,
                     return_kept: bool = False, filtered: dict | None = None):
    """Step indices i that the Euler filter in ``mode`` would change (default ``"always"``:
    :func:`~pipeline.core.euler.unroll_euler`; ``"auto"``: :func:`~pipeline.core.euler_auto.
    unroll_euler_auto`, which needs ``times`` for its neighbour evidence; ``"off"``: none).
    With ``return_kept`` also the jumps ``auto`` keeps as authored (empty for other modes).
    ``filtered``: a dict that receives the filtered track as ``filtered["values"]`` (the
    clean's fix: so a channel is filtered once for its report and its fix).

    A step is a jump when the unrolled track's step differs from the input's by more than
    ``atol`` (radians, or degrees with ``degrees=True``) in some component: typically a step
    over pi in one component, or a step the alternate Euler solution makes shorter.
    Angles must be finite (``unroll_euler`` raises ValueError otherwise).
    """
    order = validate_order(order)
    a = np.asarray(angles, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != len(order):
        raise ValueError(f"Expected `angles` of order {order!r} to have shape "
                         f"(N, {len(order)}), got {a.shape}")
    none = np.zeros(0, dtype=np.int64)
    if a.shape[0] < 2:
        return (none, none) if return_kept else none
    out, kept = filter_euler(a, order, mode, times=times, degrees=degrees)
    if filtered is not None:
        filtered["values"] = out
    diff = np.abs(np.diff(out, axis=0) - np.diff(a, axis=0)).max(axis=1)
    jumps = np.flatnonzero(diff > atol) + 1
    return (jumps, kept) if return_kept else jumps


# ---------------------------------------------------------------- Problem records

def problem_at(code, target, idx, times, message=""):
    """A Problem of ``code`` at key/step indices ``idx`` of ``times``: count, the first
    MAX_SHOWN indices and their times; severity, fixable and default message from the
    registry."""
    idx = np.asarray(idx, dtype=np.int64)
    shown = idx[:MAX_SHOWN]
    t = np.asarray(times, dtype=np.float64)
    return P.Problem(code=code, target=target, count=int(idx.size), message=message,
                     first_times=tuple(float(x) for x in t[shown]),
                     first_indices=tuple(int(i) for i in shown))


#: the last read-only times array checked and its result: channels of a glTF animation share
#: one input accessor (one array), so its checks run once, not once per channel
_LAST_TIMES: list = [None, None]


def _time_problems(times, target, n_values):
    """NaN-time keys and non-increasing steps, shared by both diagnose functions."""
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] != n_values:
        raise ValueError(f"{target}: {t.shape} times for {n_values} values")
    if t is _LAST_TIMES[0]:
        return _LAST_TIMES[1]
    n = t.shape[0]
    if n > 1 and np.isfinite(t[0]) and np.isfinite(t[-1]) and bool((t[1:] > t[:-1]).all()):
        # the usual track, in one pass: every step increases (a NaN fails its comparisons),
        # so every time lies between the two finite ends: none non-finite, bad or duplicate
        nan_t = np.zeros(n, dtype=bool)
        bad = dup = np.zeros(0, dtype=np.intp)
        mark_increasing(t)
    else:
        nan_t = ~np.isfinite(t)
        bad = find_non_increasing_times(t, allow_pairs=True)
        bad = bad[~nan_t[bad]]
        dup = find_duplicate_times(t)
    if immutable(t):
        for a in (nan_t, bad, dup):
            a.setflags(write=False)
        _LAST_TIMES[:] = [t, (nan_t, bad, dup)]
    return nan_t, bad, dup


def diagnose_quats(times, quats, target: str, *, non_unit_tol: float = NON_UNIT_TOL,
                   ambiguous_tol: float = AMBIGUOUS_TOL) -> list[P.Problem]:
    """Problems of a quaternion track, in a stable order (only codes that occur):

    ``nan`` (non-finite value or time; ERROR), ``zero_quat`` (ERROR), ``non_increasing_times``
    (ERROR) -- all not fixable -- then ``non_unit`` (WARNING, fixable by normalizing),
    ``ambiguous_180`` (WARNING, not fixable: no shortest path exists) and ``sign_flips``
    (WARNING, fixable). Step problems name the arriving key.
    """
    return quat_problems(times, scan_quats(quats, non_unit_tol=non_unit_tol,
                                           ambiguous_tol=ambiguous_tol), target)


def quat_problems(times, scan: QuatScan, target: str) -> list[P.Problem]:
    """The Problem records of :func:`diagnose_quats` from a :class:`~.scan.QuatScan` (the
    clean scans a channel once and builds its report and its fix from the same scan)."""
    nan_t, non_inc, dup = _time_problems(times, target, scan.n)
    nan_keys = np.flatnonzero(nan_t) if not scan.nan.size else sorted_union(
        np.flatnonzero(nan_t), scan.nan)
    out = []
    if nan_keys.size:
        out.append(problem_at(P.NAN_VALUES, target, nan_keys, times))
    if scan.zero.size:
        out.append(problem_at(P.ZERO_QUAT, target, scan.zero, times))
    if non_inc.size:
        out.append(problem_at(P.NON_INCREASING_TIMES, target, non_inc, times))
    if dup.size:
        out.append(problem_at(P.DUPLICATE_TIMES, target, dup, times))
    if scan.non_unit.size:
        out.append(problem_at(P.NON_UNIT, target, scan.non_unit, times,
                            f"keys with |norm - 1| > {scan.non_unit_tol:g}"))
    if scan.ambiguous.size:
        out.append(problem_at(P.AMBIGUOUS_180, target, scan.ambiguous, times))
    if scan.flips.size:
        out.append(problem_at(P.SIGN_FLIPS, target, scan.flips, times))
    return out


def diagnose_euler(times, angles, order: str, target: str, *,
                   degrees: bool = False, mode="auto",
                   filtered: dict | None = None) -> list[P.Problem]:
    """Problems of an Euler track (N, k): ``nan`` (ERROR), ``non_increasing_times`` (ERROR),
    both not fixable, then (only checked when all values and times are finite and increasing)
    ``euler_jumps`` (WARNING, fixable: the steps the Euler filter in ``mode`` changes) and,
    in mode ``auto``, ``ambiguous_euler_step`` (WARNING, not fixable: steps a shorter
    equivalent exists for but that are kept as authored, e.g. a deliberate 0 -> 1440 deg
    turn between two keys). ``filtered``: a dict that receives the filtered track when it was
    computed with the times (``filtered["values"]``, see :func:`find_euler_jumps`)."""
    order = validate_order(order)
    a = np.asarray(angles, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != len(order):
        raise ValueError(f"{target}: Euler values of order {order!r} must have shape "
                         f"(N, {len(order)}), got {a.shape}")
    nan_t, non_inc, dup = _time_problems(times, target, a.shape[0])
    finite_v = np.isfinite(a).all(axis=1)
    nan_keys = np.flatnonzero(nan_t | ~finite_v)
    out = []
    if nan_keys.size:
        out.append(problem_at(P.NAN_VALUES, target, nan_keys, times))
    if non_inc.size:
        out.append(problem_at(P.NON_INCREASING_TIMES, target, non_inc, times))
    if dup.size:
        out.append(problem_at(P.DUPLICATE_TIMES, target, dup, times))
    if finite_v.all():
        good_t = not nan_t.any() and not non_inc.size
        jumps, kept = find_euler_jumps(a, order, degrees=degrees, mode=mode,
                                       times=times if good_t else None, return_kept=True,
                                       filtered=filtered if good_t else None)
        if jumps.size:
            out.append(problem_at(P.EULER_JUMPS, target, jumps, times))
        if kept.size:
            out.append(problem_at(P.AMBIGUOUS_EULER_STEP, target, kept, times))
    return out
