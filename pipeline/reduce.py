"""Error-bounded key reduction of cleaned channels (``CleanOptions.reduce``).

Runs after the fixes (so the kept keys are already sign-fixed / unrolled): each channel keeps
the fewest of its keys whose playback stays within the tolerance of its own playback
(:func:`pipeline.core.reduce.reduce_keys`); with ``cubic`` (glTF) quaternion channels are
written as CUBICSPLINE with the tangents of the C1 spherical Bezier of the kept keys where
that form meets the bound with fewer keys, else they keep their own interpolation
(``ChannelReport.reduced`` says which was written).

Channels that must share one time axis (USD SkelAnimation joints: one rotations array per
time sample; readers mark them with ``meta["shared_times"]``) keep the union of the times
each needs, re-measured and repaired until every joint meets the bound; the report gives
each joint's own need (``keys_needed``) next to ``keys_out``.
"""
from __future__ import annotations

import math

import numpy as np

from .core.reduce import Reduction, reduce_keys, repair_keys
from .core.sampling import strictly_increasing
from .core.problems import NOT_RESAMPLED, Problem
from .model import CUBICSPLINE, EULER, LINEAR, QUAT, STEP, KeyPatch, RotationChannel
from .options import CleanOptions
from .report import ChannelReport

__all__ = ["reduce_channel", "reduce_channels", "reduce_kept", "reduce_negated", "patched_kept",
           "take_keys"]


def not_reducible(ch: RotationChannel) -> str:
    """Why ``ch``'s keys cannot be reduced here ("" when they can): matrices have their own
    interpolation rule, and keys with fixed times (USD value clips live in clip time, splines
    are knots of a curve) or equal times (a step written as two keys) are kept."""
    if ch.representation not in (QUAT, EULER):
        return f"{ch.representation} channels"
    if ch.meta.get("fixed_times"):
        return "keys at fixed times (value clips, splines)"
    if ch.num_keys > 1 and not strictly_increasing(ch.times):
        return "channels with equal key times"
    return ""


def _model(ch: RotationChannel) -> dict:
    return dict(interpolation=ch.interpolation, representation=ch.representation,
                order=ch.order, in_tangents=ch.in_tangents, out_tangents=ch.out_tangents)


def _ro(a):
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def _reduction(ch: RotationChannel, tol: float, cubic: bool) -> tuple[Reduction, bool]:
    """(reduction, cubic used) of one channel. With ``cubic`` the CUBICSPLINE form is taken
    when it meets the bound with fewer keys than the reduction in the channel's own
    interpolation. (A CUBICSPLINE key stores three quaternions, so the file only shrinks
    when it needs fewer than about 40% of the LINEAR keys; the report gives the bytes.)"""
    own = reduce_keys(ch.times, ch.values, tol, **_model(ch))
    if cubic and ch.is_quat and ch.interpolation != STEP and own.num_keys > 2:
        r = reduce_keys(ch.times, ch.values, tol, cubic=True, **_model(ch))
        if r.ok and r.num_keys < own.num_keys:
            return r, True
    return own, False


def _taken(ch: RotationChannel, r: Reduction, cubic: bool) -> bool:
    """Whether :func:`_apply` gives ``take_keys(ch, r.indices)`` (some keys of ``ch`` in its
    own interpolation)."""
    n = r.indices.shape[0]
    return not cubic and n != ch.num_keys and not (n == 1 and ch.interpolation == CUBICSPLINE)


def _apply(ch: RotationChannel, r: Reduction, cubic: bool) -> RotationChannel:
    k = r.indices
    if _taken(ch, r, cubic):
        return take_keys(ch, k)
    if k.shape[0] == 1 and (cubic or ch.interpolation == CUBICSPLINE):
        # one key plays a constant whatever the interpolation; glTF wants >= 2 keys for
        # CUBICSPLINE, so a constant is written LINEAR
        v = r.quats if cubic else ch.values[k]
        if ch.is_quat:
            v = v / np.linalg.norm(v, axis=1, keepdims=True)
        return ch.replace(times=_ro(ch.times[k]), values=_ro(v), interpolation=LINEAR,
                          in_tangents=None, out_tangents=None)
    if cubic:
        return ch.replace(times=_ro(ch.times[k]), values=_ro(r.quats), interpolation=CUBICSPLINE,
                          in_tangents=_ro(r.tangents[0]), out_tangents=_ro(r.tangents[1]))
    return ch                                   # every key kept


def take_keys(ch: RotationChannel, k: np.ndarray, at=None, keys=None) -> RotationChannel:
    """``ch`` with only its keys ``k`` (sorted indices; same interpolation), as the reduction
    writes them: times float64, values float64 or the stored float32 ones (a reader's
    read-only float32 array: the kept keys are those keys, no precision is lost).
    ``at``, ``keys``: the kept keys ``at`` (positions in ``k``) are ``keys`` instead of
    ``ch``'s (a worker process's fixed keys over the input's own: :mod:`pipeline.offload`).
    (``np.take`` along axis 0: a gather of rows, several times faster than ``values[k]``.)"""
    v = np.take(ch.values, k, axis=0)
    if at is not None:
        v[at] = keys
    if v.dtype == np.float32:
        v.setflags(write=False)
    else:
        v = _ro(v)

    def tangents(t):
        return None if t is None else _ro(np.take(t, k, axis=0))
    return ch.replace(times=_ro(np.take(ch.times, k)), values=v,
                      in_tangents=tangents(ch.in_tangents), out_tangents=tangents(ch.out_tangents))


def _record(report: ChannelReport, num_keys: int, interpolation: str, r: Reduction) -> None:
    report.keys_out = num_keys
    report.reduced = interpolation
    report.reduce_error_deg = float(math.degrees(r.max_error))


def reduce_channel(ch: RotationChannel, report: ChannelReport,
                   options: CleanOptions) -> RotationChannel:
    """``ch`` (cleaned) with the fewest keys meeting ``options.reduce``; updates ``report``
    (``keys_out``, ``reduced``, ``reduce_error_deg``). Returns ``ch`` itself when every key
    is needed and the interpolation stays."""
    return reduce_kept(ch, report, options)[0]


def reduce_kept(ch: RotationChannel, report: ChannelReport, options: CleanOptions, *,
                build: bool = True) -> tuple[RotationChannel | None, np.ndarray | None]:
    """``(reduce_channel(ch, report, options), k)``: ``k`` the indices of the keys kept when
    the result is ``take_keys(ch, k)``, else ``None`` (``ch`` itself, a CUBICSPLINE form).
    ``build=False``: that result is not made (``(None, k)``; the report is the same)."""
    tol = options.reduce_tol
    if tol is None or ch.num_keys == 0:
        return ch, None
    why = not_reducible(ch)
    if why:
        report.problems.append(Problem(code=NOT_RESAMPLED, target=ch.target, count=ch.num_keys,
                                       message=f"keys kept: `reduce` does not apply to {why}"))
        return ch, None
    if ch.num_keys == 1:
        report.reduced, report.reduce_error_deg = ch.interpolation, 0.0
        return ch, None
    r, cubic = _reduction(ch, tol, options.cubic)
    if _taken(ch, r, cubic):
        _record(report, r.indices.shape[0], ch.interpolation, r)
        return (take_keys(ch, r.indices) if build else None), r.indices
    new = _apply(ch, r, cubic)
    _record(report, new.num_keys, new.interpolation, r)
    return new, None


def reduce_negated(fix: RotationChannel | KeyPatch, report: ChannelReport,
                   options: CleanOptions, *, build: bool = True):
    """:func:`reduce_kept` of ``fix.channel()`` for what ``fix_channel(..., patch=True)``
    returned, without building that channel, when the patch only negates keys (a sign fix,
    no key normalized) of a LINEAR quaternion channel reduced in its own interpolation: the
    reduction takes the negated rows from the patch (:func:`reduce_keys`'s ``negate``) and
    only the kept keys are built (:func:`take_keys` of the source with the patch's keys
    among them: the same bits, the negation is exact). Same ``(new, kept)`` and report as
    ``reduce_kept(fix.channel(), report, options, build=build)``; ``None`` when it does not
    apply (the caller then builds the fixed channel)."""
    if not isinstance(fix, KeyPatch):
        return None
    src = fix.source
    tol = options.reduce_tol
    if (tol is None or options.cubic or report.non_unit_fixed or not src.is_quat
            or src.interpolation != LINEAR or src.num_keys < 2 or src.in_tangents is not None
            or src.out_tangents is not None or fix.keys.dtype != src.values.dtype
            or not_reducible(src)):
        return None
    r = reduce_keys(src.times, src.values, tol, negate=fix.rows, **_model(src))
    k = r.indices
    _record(report, k.shape[0], LINEAR, r)
    if k.shape[0] == src.num_keys:               # every key kept: the fixed channel
        return fix.channel(), None
    if not build:
        return None, k
    return take_keys(src, k, *patched_kept(k, fix)), k


def patched_kept(k: np.ndarray, patch: KeyPatch):
    """``(at, keys)``: the positions in the kept indices ``k`` (sorted) of the rows ``patch``
    changed that ``k`` keeps, and their new keys (:func:`take_keys`'s ``at``, ``keys``)."""
    rows = patch.rows
    at = np.searchsorted(k, rows)
    hit = at < k.shape[0]
    hit[hit] = k[at[hit]] == rows[hit]
    return at[hit], patch.keys[hit]


def reduce_channels(channels: list[RotationChannel], reports: list[ChannelReport],
                    options: CleanOptions) -> list[RotationChannel]:
    """:func:`reduce_channel` for each channel; channels with the same
    ``meta["shared_times"]`` keep one common set of key times (see the module docstring)."""
    out = list(channels)
    groups: dict[str, list[int]] = {}
    for i, ch in enumerate(channels):
        g = ch.meta.get("shared_times")
        if g is not None and ch.num_keys > 1 and not not_reducible(ch):
            groups.setdefault(g, []).append(i)
        else:
            out[i] = reduce_channel(ch, reports[i], options)
    tol = options.reduce_tol
    for members in groups.values():
        chs = [channels[i] for i in members]
        if any(c.times.shape != chs[0].times.shape or not np.array_equal(c.times, chs[0].times)
               for c in chs):
            for i in members:          # not one axis after all: the writer will say so
                out[i] = reduce_channel(channels[i], reports[i], options)
            continue
        own = [reduce_keys(c.times, c.values, tol, **_model(c)) for c in chs]
        union = np.unique(np.concatenate([r.indices for r in own]))
        while True:
            rs = [repair_keys(c.times, c.values, union, tol, **_model(c)) for c in chs]
            grown = np.unique(np.concatenate([r.indices for r in rs]))
            if grown.shape[0] == union.shape[0]:
                break
            union = grown
        for i, c, r, mine in zip(members, chs, rs, own):
            new = _apply(c, r, False)
            _record(reports[i], new.num_keys, new.interpolation, r)
            reports[i].keys_needed = mine.num_keys
            out[i] = new
    return out
