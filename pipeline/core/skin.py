"""World-space geometry math: transforms through a hierarchy, linear blend skinning,
vertex displacement, shell radii and the length -> angle budget of each joint.

numpy only. Column-vector convention: a point ``p`` (3,) maps to ``M[:3, :3] @ p + M[:3, 3]``;
a child's world matrix is ``world[parent] @ local[child]``. Arrays of joints are indexed
``(J, T, 4, 4)`` (joint, time); the Python loops run over joints (hierarchy order) and chunks
of times, never over keys one by one.

Error bound used by :func:`angle_budgets`: a rotation error ``theta_a`` at joint ``a`` moves
everything below ``a`` rigidly about ``a``'s origin, so a point at distance ``d`` moves by
``2 sin(theta_a / 2) d <= theta_a d``; errors along a chain add (triangle inequality, rigid
motions keep distances). A skinned vertex is a convex blend of points each carried by one
joint, so its displacement is at most the largest of theirs. With ``reach[a]`` the largest
distance from ``a`` to any point it carries and ``depth[a]`` the largest number of animated
joints on a chain through ``a``, ``theta_a = L / (depth[a] reach[a])`` keeps every point within
``L`` (each chain sums at most ``depth`` terms of at most ``L / depth``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["quat_to_matrix", "trs_matrices", "world_matrices", "transform_points", "skin_points",
           "max_displacement", "chain_depth", "descendants_mask", "angle_budgets"]


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) xyzw (normalized first)."""
    q = np.asarray(q, dtype=np.float64)
    n = np.sqrt(np.einsum("...k,...k->...", q, q))
    q = q / np.where(n > 0, n, 1.0)[..., None]
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def trs_matrices(t, q, s) -> np.ndarray:
    """``T @ R @ S`` (..., 4, 4) of translations (..., 3), quaternions (..., 4), scales (..., 3)."""
    t = np.asarray(t, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    r = quat_to_matrix(q)
    shape = np.broadcast_shapes(t.shape[:-1], s.shape[:-1], r.shape[:-2])
    m = np.zeros(shape + (4, 4))
    m[..., :3, :3] = r * s[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def world_matrices(parents, local) -> np.ndarray:
    """World matrices (J, T, 4, 4) from local ones (J, T, 4, 4) and ``parents`` (J,) int
    (-1 for a root); a parent must come before its children."""
    parents = np.asarray(parents, dtype=np.int64)
    local = np.asarray(local, dtype=np.float64)
    out = np.empty_like(local)
    for j, p in enumerate(parents):
        if p >= j:
            raise ValueError(f"joint {j}: parent {p} must come before its child")
        out[j] = local[j] if p < 0 else out[p] @ local[j]
    return out


def transform_points(m, p) -> np.ndarray:
    """``m`` (..., 4, 4) applied to points ``p`` (V, 3) -> (..., V, 3)."""
    m = np.asarray(m, dtype=np.float64)
    return np.einsum("...ij,vj->...vi", m[..., :3, :3], p) + m[..., None, :3, 3]


def skin_points(skin_mats, points, joints, weights) -> np.ndarray:
    """Linear blend skinning: ``sum_k w_vk (skin_mats[j_vk] @ p_v)`` -> (T, V, 3).

    ``skin_mats`` (J, T, 4, 4): world @ inverse bind of each joint; ``points`` (V, 3) in the
    bind space; ``joints`` (V, K) int, ``weights`` (V, K) (rows summing to 1)."""
    skin_mats = np.asarray(skin_mats, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    j = np.asarray(joints, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    nt = skin_mats.shape[1]
    out = np.zeros((nt, p.shape[0], 3))
    for k in range(j.shape[1]):          # influences per vertex (4 or 8), not keys
        used = w[:, k] != 0
        if not used.any():
            continue
        m = skin_mats[j[used, k]]          # (V', T, 4, 4)
        q = np.einsum("vtij,vj->tvi", m[..., :3, :3], p[used]) + np.swapaxes(m[..., :3, 3], 0, 1)
        out[:, used] += w[used, k][None, :, None] * q
    return out


def max_displacement(a, b) -> np.ndarray:
    """Largest distance over times between points ``a`` and ``b`` (T, V, 3) -> (V,)."""
    d = np.asarray(a) - np.asarray(b)
    return np.sqrt(np.einsum("tvk,tvk->tv", d, d)).max(axis=0) if d.shape[0] else \
        np.zeros(d.shape[1])


def descendants_mask(parents) -> np.ndarray:
    """(J, J) bool: ``m[a, b]`` when ``b`` is ``a`` or below it (parents before children)."""
    parents = np.asarray(parents, dtype=np.int64)
    n = parents.shape[0]
    m = np.eye(n, dtype=bool)
    for j in range(n):
        p = parents[j]
        if p >= 0:
            m[:, j] |= m[:, p]
    return m


def chain_depth(parents, animated) -> np.ndarray:
    """(J,) int: the largest number of ``animated`` joints on a root-to-leaf chain through each
    joint (at least 1)."""
    parents = np.asarray(parents, dtype=np.int64)
    animated = np.asarray(animated, dtype=bool)
    n = parents.shape[0]
    above = np.zeros(n, dtype=np.int64)          # animated joints from the root to j, j included
    for j in range(n):
        above[j] = (above[parents[j]] if parents[j] >= 0 else 0) + int(animated[j])
    below = above.copy()                          # largest `above` of any descendant
    for j in range(n - 1, -1, -1):
        p = parents[j]
        if p >= 0:
            below[p] = max(below[p], below[j])
    # chain through j: animated above j plus the most below it = max over descendants
    return np.maximum(below, 1)


def angle_budgets(length, reach, depth) -> np.ndarray:
    """Per-joint angle budget (radians) so a chain of rotation errors moves no point by more
    than ``length``: ``length / (depth * reach)`` (see module), capped at pi; joints with
    ``reach == 0`` move nothing: pi."""
    reach = np.asarray(reach, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    with np.errstate(divide="ignore"):
        th = np.where(reach > 0, float(length) / (depth * np.where(reach > 0, reach, 1.0)), np.pi)
    return np.minimum(th, np.pi)
