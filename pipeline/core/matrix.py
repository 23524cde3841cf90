"""Animated 4x4 transform matrices: polar decomposition, the shrink of component-wise
interpolation, and refinement/resampling that interpolates rotation by slerp.

Matrices are float64 (..., 4, 4) in the **row-vector** convention of USD/Gf (``v' = v M``;
translation in row 3; ``M = S R T``: scale/stretch, then rotation, then translation). The
linear part ``L = M[:3, :3]`` is split by the left polar decomposition ``L = P R`` (``P``
symmetric positive semi-definite: scale and shear; ``R`` orthogonal). A matrix is a
*rotation times scale* when ``det R = +1``, ``P`` is diagonal (axis-aligned scale; no shear)
and the projective column is (0, 0, 0, 1); only such keys are refined.

Why: USD interpolates a matrix component by component, so between samples ``theta`` apart
the object shrinks by ``1 - cos(theta / 2)`` at the midpoint (9% of its size left at 170 deg).
:func:`segment_shrink` measures it against the intended motion (rotation slerped, ``P`` and
translation linear); :func:`refine` inserts keys until every step is below a bound.

numpy only; loops run over refinement passes or over the few sample fractions, never over keys.
"""
from __future__ import annotations

import numpy as np

from . import problems as P
from .diagnostics import problem_at
from .quat import fix_sign_flips, slerp
from .sampling import sample_bezier, sample_slerp

__all__ = ["as_matrices", "polar_decompose", "quat_from_rotation", "rotation_from_quat",
           "compose", "scaled_rotation_keys", "segment_shrink", "refine", "resample",
           "diagnose_matrices", "SHRINK_REPORT", "SHRINK_TARGET", "RIGID_TOL"]

#: a step is a problem above this shrink (1%)
SHRINK_REPORT = 1e-2
#: refinement goes on until every step is below this shrink (0.1%)
SHRINK_TARGET = 1e-3
#: relative size of shear (off-diagonal of P) / projective terms still counted as none
RIGID_TOL = 1e-5
#: fractions of a step where the shrink is measured (the worst for a pure rotation is 1/2)
_FRACTIONS = (0.25, 0.5, 0.75)


def as_matrices(values) -> np.ndarray:
    """(N, 16) row-major or (N, 4, 4) -> float64 (N, 4, 4) (a view when possible)."""
    m = np.asarray(values, dtype=np.float64)
    if m.ndim == 2 and m.shape[1] == 16:
        m = m.reshape(-1, 4, 4)
    if m.ndim != 3 or m.shape[1:] != (4, 4):
        raise ValueError(f"Expected matrices of shape (N, 4, 4) or (N, 16), got {m.shape}")
    return m


def polar_decompose(m):
    """``(P, R, t)`` of matrices (N, 4, 4): ``M[:3, :3] = P @ R`` (left polar, by SVD),
    translation ``t = M[3, :3]``. ``R`` may have determinant -1 (a mirrored matrix)."""
    m = as_matrices(m)
    lin = m[:, :3, :3]
    u, s, vt = np.linalg.svd(lin)
    r = u @ vt
    p = (u * s[:, None, :]) @ np.swapaxes(u, 1, 2)
    return p, r, m[:, 3, :3].copy()


def quat_from_rotation(r) -> np.ndarray:
    """xyzw quaternions (N, 4) of row-vector rotation matrices (N, 3, 3) (``v' = v R``, so the
    column-vector matrix is ``R.T``); Shepperd's method, branch per key by ``np.where``."""
    c = np.swapaxes(np.asarray(r, dtype=np.float64), 1, 2)       # column-vector convention
    m00, m11, m22 = c[:, 0, 0], c[:, 1, 1], c[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([
        np.stack([c[:, 2, 1] - c[:, 1, 2], c[:, 0, 2] - c[:, 2, 0], c[:, 1, 0] - c[:, 0, 1],
                  1 + tr], axis=1),
        np.stack([1 + m00 - m11 - m22, c[:, 0, 1] + c[:, 1, 0], c[:, 0, 2] + c[:, 2, 0],
                  c[:, 2, 1] - c[:, 1, 2]], axis=1),
        np.stack([c[:, 0, 1] + c[:, 1, 0], 1 - m00 + m11 - m22, c[:, 1, 2] + c[:, 2, 1],
                  c[:, 0, 2] - c[:, 2, 0]], axis=1),
        np.stack([c[:, 0, 2] + c[:, 2, 0], c[:, 1, 2] + c[:, 2, 1], 1 - m00 - m11 + m22,
                  c[:, 1, 0] - c[:, 0, 1]], axis=1),
    ])                                                   # (4, N, 4): the 4 Shepperd branches
    pick = np.argmax(np.stack([tr, m00, m11, m22]), axis=0)
    q = cand[pick, np.arange(c.shape[0])]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rotation_from_quat(q) -> np.ndarray:
    """Row-vector rotation matrices (N, 3, 3) of xyzw quaternions (N, 4) (normalized here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    c = np.empty((q.shape[0], 3, 3))
    c[:, 0, 0] = 1 - 2 * (y * y + z * z)
    c[:, 0, 1] = 2 * (x * y - z * w)
    c[:, 0, 2] = 2 * (x * z + y * w)
    c[:, 1, 0] = 2 * (x * y + z * w)
    c[:, 1, 1] = 1 - 2 * (x * x + z * z)
    c[:, 1, 2] = 2 * (y * z - x * w)
    c[:, 2, 0] = 2 * (x * z - y * w)
    c[:, 2, 1] = 2 * (y * z + x * w)
    c[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return np.swapaxes(c, 1, 2)


def compose(p, r, t) -> np.ndarray:
    """Matrices (N, 4, 4) from stretch ``P`` (N, 3, 3), rotation ``R`` (N, 3, 3) and
    translation ``t`` (N, 3): ``[[P R, 0], [t, 1]]``."""
    n = np.shape(t)[0]
    m = np.zeros((n, 4, 4))
    m[:, :3, :3] = p @ r
    m[:, 3, :3] = t
    m[:, 3, 3] = 1.0
    return m


def scaled_rotation_keys(m, tol: float = RIGID_TOL) -> np.ndarray:
    """Boolean (N,): which keys are a rotation times an axis-aligned scale (no shear, no
    mirroring, no projective part)."""
    m = as_matrices(m)
    p, r, _ = polar_decompose(m)
    size = np.maximum(np.abs(np.diagonal(p, axis1=1, axis2=2)).max(axis=1), 1e-300)
    off = np.abs(p - np.diagonal(p, axis1=1, axis2=2)[:, :, None] * np.eye(3)).max(axis=(1, 2))
    proj = np.abs(m[:, :3, 3]).max(axis=1) + np.abs(m[:, 3, 3] - 1.0)
    finite = np.isfinite(m).all(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        return (finite & (np.linalg.det(r) > 0) & (off <= tol * size) & (proj <= tol)
                & (np.diagonal(p, axis1=1, axis2=2).min(axis=1) > 0))


def _intended(p0, r0, t0, p1, r1, t1, u):
    """The intended motion at fraction ``u`` (N,) of each step: P, t linear, R slerped."""
    q = slerp(quat_from_rotation(r0), quat_from_rotation(r1), u)
    uu = u[:, None, None]
    return (1 - uu) * p0 + uu * p1, rotation_from_quat(q), (1 - u[:, None]) * t0 + u[:, None] * t1


def segment_shrink(m) -> np.ndarray:
    """Shrink (N-1,) of each step under USD's component-wise interpolation: the largest over
    a few fractions ``u`` of ``1 - smallest singular value of L(u) Lint(u)^-1``, where
    ``L(u)`` is the linear interpolation of the two keys' linear parts and ``Lint(u)`` the
    intended one (rotation slerped, stretch linear). 0 for a step without rotation."""
    m = as_matrices(m)
    if m.shape[0] < 2:
        return np.zeros(0)
    p, r, t = polar_decompose(m)
    worst = np.zeros(m.shape[0] - 1)
    for f in _FRACTIONS:
        u = np.full(m.shape[0] - 1, f)
        lin = (1 - f) * m[:-1, :3, :3] + f * m[1:, :3, :3]
        pi, ri, _ = _intended(p[:-1], r[:-1], t[:-1], p[1:], r[1:], t[1:], u)
        with np.errstate(all="ignore"):
            rel = lin @ np.swapaxes(ri, 1, 2) @ np.linalg.pinv(pi)
            sv = np.linalg.svd(rel, compute_uv=False)
        worst = np.maximum(worst, np.nan_to_num(1.0 - sv.min(axis=1), nan=1.0))
    return np.clip(worst, 0.0, 1.0)


def _step_angles(r) -> np.ndarray:
    """Rotation angle (radians) of each step between row-vector rotations (N, 3, 3)."""
    rel = r[:-1] @ np.swapaxes(r[1:], 1, 2)
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def _subdivide(times, m, counts):
    """Insert ``counts[i] - 1`` keys evenly inside step i (intended motion); keys kept
    verbatim. Returns (times, matrices)."""
    p, r, t = polar_decompose(m)
    n = m.shape[0]
    seg = np.repeat(np.arange(n - 1), counts)
    start = np.cumsum(counts) - counts
    j = np.arange(seg.size) - np.repeat(start, counts)
    u = j / np.repeat(counts, counts).astype(np.float64)
    pi, ri, ti = _intended(p[seg], r[seg], t[seg], p[seg + 1], r[seg + 1], t[seg + 1], u)
    new = compose(pi, ri, ti)
    keep = j == 0
    new[keep] = m[seg[keep]]                       # the keys themselves: bit-identical
    dt = times[seg + 1] - times[seg]
    nt = times[seg] + u * dt
    return np.append(nt, times[-1]), np.concatenate([new, m[-1:]], axis=0)


def refine(times, m, *, target: float = SHRINK_TARGET, fix: np.ndarray | None = None,
           max_passes: int = 12):
    """Insert keys inside the steps that shrink by more than ``target`` (only where ``fix``
    is True, default every step between two scaled-rotation keys) until none does.
    Returns ``(times, matrices, inserted)``; keys are kept bit-identical."""
    t = np.asarray(times, dtype=np.float64)
    m = as_matrices(m)
    if m.shape[0] < 2:
        return t, m.copy(), 0
    rigid = scaled_rotation_keys(m)
    allowed = rigid[:-1] & rigid[1:] if fix is None else np.asarray(fix, bool)
    _, r, _ = polar_decompose(m)
    theta_max = 2.0 * np.arccos(1.0 - target)
    counts = np.where(allowed, np.maximum(1, np.ceil(_step_angles(r) / theta_max)), 1)
    counts = counts.astype(np.intp)
    for _ in range(max_passes):
        nt, nm = _subdivide(t, m, counts)
        shrink = segment_shrink(nm)
        seg = np.repeat(np.arange(m.shape[0] - 1), counts)
        bad = np.zeros(m.shape[0] - 1, dtype=bool)
        np.logical_or.at(bad, seg, shrink > target)
        bad &= allowed
        if not bad.any():
            break
        counts = np.where(bad, counts * 2, counts)
    return nt, nm, int(nt.size - t.size)


def resample(times, m, new_times, method: str = "slerp") -> np.ndarray:
    """Matrices at ``new_times``: rotation sampled by ``method`` ("slerp" or "bezier") on the
    polar rotations, stretch and translation linear, held beyond the ends. Steps touching a
    key that is not a rotation times a scale are sampled as USD plays them (component-wise
    linear), so such keys are never reinterpreted."""
    t = np.asarray(times, dtype=np.float64)
    m = as_matrices(m)
    g = np.asarray(new_times, dtype=np.float64)
    p, r, tr = polar_decompose(m)
    rigid = scaled_rotation_keys(m)
    r = np.where(rigid[:, None, None], r, np.eye(3))      # no quaternion of a mirror
    q = fix_sign_flips(quat_from_rotation(r))
    qs = sample_bezier(t, q, g) if method == "bezier" else sample_slerp(t, q, g)
    i = np.clip(np.searchsorted(t, g, side="right") - 1, 0, t.size - 2)
    u = np.clip((g - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    ps = (1 - u)[:, None, None] * p[i] + u[:, None, None] * p[i + 1]
    ts = (1 - u)[:, None] * tr[i] + u[:, None] * tr[i + 1]
    out = compose(ps, rotation_from_quat(qs), ts)
    plain = ~(rigid[i] & rigid[i + 1])
    if plain.any():
        uu = u[plain][:, None, None]
        out[plain] = (1 - uu) * m[i[plain]] + uu * m[i[plain] + 1]
    return out


def diagnose_matrices(times, m, target: str, *, report: float = SHRINK_REPORT) -> list:
    """Problems of a matrix track: ``matrix_not_rigid`` keys (shear, mirroring, projective
    terms: reported, never fixed) and ``matrix_shrink`` steps (between two rigid keys,
    shrinking more than ``report``), the message naming the worst shrink and where."""
    t = np.asarray(times, dtype=np.float64)
    m = as_matrices(m)
    out = []
    rigid = scaled_rotation_keys(m)
    bad = np.flatnonzero(~rigid)
    if bad.size:
        out.append(problem_at(P.MATRIX_NOT_RIGID, target, bad, t,
                              "keys are not a rotation times a scale (shear, mirroring or "
                              "projective terms); kept as authored"))
    if m.shape[0] < 2:
        return out
    shrink = segment_shrink(m)
    shrink[~(rigid[:-1] & rigid[1:])] = 0.0
    steps = np.flatnonzero(shrink > report)
    if steps.size:
        w = int(np.argmax(shrink))
        out.append(problem_at(
            P.MATRIX_SHRINK, target, steps + 1, t,
            f"steps where USD's matrix interpolation shrinks the object by more than "
            f"{report:.0%}; worst {shrink[w]:.1%} between {t[w]:g}s and {t[w + 1]:g}s "
            f"(keys {w}-{w + 1})"))
    return out
