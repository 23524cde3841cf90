"""How a player plays a rotation channel, and what resampling it costs.

Sampling works *piecewise* across duplicate key pairs (two keys at one time, an exporter's way
of writing a step, :func:`core.find_duplicate_times`): the track is split at each pair, each
piece is sampled on its own, and a sample at exactly the pair's time takes the later key's
value (so a resampled grid keeps the jump at that time). Without pairs it is one call of the
core sampler.

:func:`resample_cost` compares the input's playback with the output's: the largest angle
between them at every input key time and at the midpoint of every output interval
(``resample_error_deg``), and the grid steps turning by more than 90 degrees (too coarse a
grid for the motion).
"""
from __future__ import annotations

import numpy as np

from . import core
from .model import CUBICSPLINE, STEP

#: a grid step turning by more than this (degrees) is reported as ``undersampled``
UNDERSAMPLED_DEG = 90.0


def piecewise(times: np.ndarray, new_times: np.ndarray, fn, ncomp: int) -> np.ndarray:
    """``fn(a, b, t)`` (samples of keys ``a:b`` at times ``t``) evaluated per piece between
    duplicate pairs; a time equal to a pair's time goes to the later piece."""
    dup = core.find_duplicate_times(times)
    n = times.shape[0]
    if dup.size == 0:
        return fn(0, n, new_times)
    bounds = np.concatenate([[0], dup, [n]])
    which = np.searchsorted(times[dup], new_times, side="right")   # piece of each sample
    out = np.empty(new_times.shape + (ncomp,))
    order = np.argsort(which, kind="stable")
    cuts = np.searchsorted(which[order], np.arange(bounds.size))
    for p in range(bounds.size - 1):     # one call per piece (per duplicate pair)
        sel = order[cuts[p]:cuts[p + 1]]
        if sel.size:
            out[sel] = fn(int(bounds[p]), int(bounds[p + 1]), new_times[sel])
    return out


def _one_key(values, a, t):
    return np.broadcast_to(values[a], t.shape + values.shape[1:]).copy()


def sample_quats(times, q, new_times, interpolation: str, *, in_t=None, out_t=None,
                 method: str = "slerp", step: str = "hold") -> np.ndarray:
    """Quaternion samples of a track (piecewise across duplicate pairs). ``method``
    ("slerp"/"bezier") is the curve for LINEAR tracks; STEP holds unless ``step`` is
    "interpolate"; CUBICSPLINE is the glTF Hermite curve."""
    def fn(a, b, t):
        if b - a == 1:
            return _one_key(q, a, t)
        ts, qs = times[a:b], q[a:b]
        if interpolation == STEP and step == "hold":
            return core.sample_step(ts, qs, t)
        if interpolation == CUBICSPLINE:
            return core.sample_cubicspline(ts, in_t[a:b], qs, out_t[a:b], t)
        if method == "bezier":
            return core.sample_bezier(ts, qs, t)
        return core.sample_slerp(ts, qs, t)
    return piecewise(times, np.asarray(new_times, np.float64), fn, 4)


def sample_angles(times, angles, new_times, interpolation: str) -> np.ndarray:
    """Euler angle samples as a player interpolates them: linearly per component (held for
    STEP), piecewise across duplicate pairs."""
    k = angles.shape[1]

    def fn(a, b, t):
        if b - a == 1:
            return _one_key(angles, a, t)
        ts, vs = times[a:b], angles[a:b]
        if interpolation == STEP:
            return core.sample_step(ts, vs, t)
        return np.stack([np.interp(t, ts, vs[:, j]) for j in range(k)], axis=-1)
    return piecewise(times, np.asarray(new_times, np.float64), fn, k)


def eval_times(key_times: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Every input key time and every output interval's midpoint, sorted."""
    mid = 0.5 * (grid[1:] + grid[:-1])
    return np.sort(np.concatenate([key_times, mid]))


def resample_cost(in_play, out_play, key_times, grid, out_quats):
    """``(error_deg, times over (angles), undersampled step indices, step angles_deg)``.

    ``in_play(t)`` / ``out_play(t)`` give the input's / output's played quaternions at times
    ``t``; ``out_quats`` are the output's keys on ``grid`` (their consecutive steps are
    checked against :data:`UNDERSAMPLED_DEG`)."""
    t = eval_times(key_times, grid)
    ang = np.degrees(core.angle_between(in_play(t), out_play(t)))
    steps = np.degrees(core.angle_between(out_quats[:-1], out_quats[1:]))
    under = np.flatnonzero(steps > UNDERSAMPLED_DEG) + 1
    return t, ang, under, steps
