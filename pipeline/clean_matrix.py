"""Format-neutral inspection and cleaning of one animated-matrix channel (representation
``matrix``, values (N, 16) row-major, row-vector convention; USD ``xformOp:transform``).

* inspect: non-finite / non-increasing keys (errors), ``matrix_not_rigid`` keys (shear,
  mirroring: reported, never changed) and ``matrix_shrink`` steps (component-wise
  interpolation shrinks the object by more than 1%; the message names the worst one).
* clean (``fix_matrices``, on by default): a channel with ``matrix_shrink`` whose keys may
  move (not ``meta["fixed_times"]``, as USD value clips have) gets keys inserted (rotation
  slerped between the polar rotations, scale and translation linear) until no step between
  rigid keys shrinks by more than 0.1%; existing keys stay bit-identical.
* ``resample``: the grid of the other channels; rotation by slerp or the C1 Bezier, scale and
  translation linear (STEP channels held).
"""
from __future__ import annotations

import numpy as np

from . import core
from .core import matrix as cm
from .core.diagnostics import find_non_increasing_times
from .core.problems import MATRIX_SHRINK, NAN_VALUES, NON_INCREASING_TIMES, Problem
from .model import STEP, RotationChannel
from .options import CleanOptions, DEFAULTS
from .report import ChannelReport

__all__ = ["inspect_matrix_channel", "clean_matrix_channel"]


def _time_range(ch):
    return (float(ch.times[0]), float(ch.times[-1])) if ch.num_keys else None


def inspect_matrix_channel(ch: RotationChannel) -> ChannelReport:
    problems: list[Problem] = []
    bad_v = np.flatnonzero(~np.isfinite(ch.values).all(axis=1) | ~np.isfinite(ch.times))
    bad_t = find_non_increasing_times(ch.times)
    if bad_v.size:
        problems.append(core.problem_at(NAN_VALUES, ch.target, bad_v, ch.times))
    if bad_t.size:
        problems.append(core.problem_at(NON_INCREASING_TIMES, ch.target, bad_t, ch.times))
    if not problems:
        problems.extend(cm.diagnose_matrices(ch.times, ch.values, ch.target))
    return ChannelReport(target=ch.target, representation=ch.representation, order=None,
                         interpolation=ch.interpolation, keys_in=ch.num_keys,
                         keys_out=ch.num_keys, time_range=_time_range(ch), problems=problems)


def clean_matrix_channel(ch: RotationChannel, options: CleanOptions = DEFAULTS, *,
                         default_fps: float | None = None):
    """``(channel, report)``; ``channel is ch`` when nothing changed."""
    from .clean import raise_on_errors, read_only, resample_track
    report = inspect_matrix_channel(ch)
    raise_on_errors(report)
    if ch.num_keys < 2:
        return ch, report
    if options.resample:
        m = cm.as_matrices(ch.values)
        _, r, _ = cm.polar_decompose(m)
        q = cm.quat_from_rotation(r)
        grid, _, interp = resample_track(ch, q, None, None, options, default_fps)
        if interp == STEP:
            i = np.clip(np.searchsorted(ch.times, grid, side="right") - 1, 0, ch.num_keys - 1)
            values = m[i]
        else:
            values = cm.resample(ch.times, m, grid, options.resample)
        report.resampled = options.resample
        report.keys_out = int(grid.size)
        report.samples_changed = report.keys_out
        return ch.replace(times=read_only(grid), values=read_only(values.reshape(-1, 16)),
                          interpolation=interp), report
    shrink = next((p for p in report.problems if p.code == MATRIX_SHRINK), None)
    if (shrink is None or not options.fix_matrices or ch.interpolation == STEP
            or ch.meta.get("fixed_times")):        # value clips: no keys can be inserted
        return ch, report
    times, values, inserted = cm.refine(ch.times, ch.values)
    report.keys_out = int(times.size)
    report.samples_changed = inserted
    report.matrix_shrink_fixed = shrink.count
    return ch.replace(times=read_only(times), values=read_only(values.reshape(-1, 16))), report
