"""Compact before/after curve data for the HTML batch report (opt-in, never in ``--json``).

The reports rotclean prints carry counts and the first times of each problem, no key values.
To draw a before/after plot of a channel the HTML report needs the curves, so for channels
that had problems :func:`add_samples` re-reads the input, cleans it in memory with the run's
options (nothing is written) and adds a ``samples`` field to that channel's record:

``{"v": 1, "kind": "quat"|"euler", "labels": ["x", "y", "z", "w"] (or the Euler order's
letters), "unit": ""|"deg", "tscale": 1000, "vscale": 1000|10, "sscale": 10,
"before": CURVE, "after": CURVE, "flips": [t...], "jumps": [t...], "keys": [n_before,
n_after], "points": [shown_before, shown_after]}``

with ``CURVE = {"t": D, "v": [D per component], "st": D, "s": D}``: key times and values
(quaternion components, or Euler angles in degrees) and the angular speed in degrees per
second at the middle of each key interval. Every ``D`` is a list of ints, *delta encoded*:
the real series is ``cumsum(D) / scale`` (times with ``tscale``, values with ``vscale``,
speed with ``sscale``), which keeps the JSON small (smooth curves give 1-3 digit deltas).
A speed that is not finite is ``null`` (then the running sum skips it).

At most :data:`MAX_POINTS` points per series: curves keep a uniform subset of the keys plus
the keys either side of every marked flip/jump; the speed keeps the largest value of each of
``MAX_POINTS`` consecutive buckets, so a spike is never decimated away. ``flips`` are the
times of keys that arrive through a sign flip (negative dot), ``ambiguous`` through a ~180
degree step, ``jumps`` those of Euler keys whose step ``unroll_euler`` changes (the
diagnostics' own definitions, so the marks match the counts; at most :data:`MAX_MARKS` each).
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from .model import RotationChannel
from .plot import angular_speed

__all__ = ["channel_samples", "add_samples", "samples_for_files", "attach_samples",
           "wants_plot", "decode", "MAX_POINTS", "MAX_MARKS", "SAMPLES_VERSION"]

#: most points of one series (curve keys or speed buckets)
MAX_POINTS = 96
#: most flip/jump marker times listed per channel
MAX_MARKS = 24
SAMPLES_VERSION = 1
TSCALE = 1000.0
QSCALE = 1000.0
ESCALE = 10.0
SSCALE = 10.0


def _delta(a: np.ndarray, scale: float) -> list:
    """Scaled ints, delta encoded; non-finite entries become None (skipped by the sum)."""
    a = np.asarray(a, dtype=np.float64)
    ok = np.isfinite(a)
    ints = np.zeros(a.shape, dtype=np.int64)
    ints[ok] = np.rint(np.clip(a[ok] * scale, -9e15, 9e15)).astype(np.int64)
    kept = ints[ok]
    d = np.empty_like(kept)
    if kept.size:
        d[0] = kept[0]
        d[1:] = np.diff(kept)
    out: list = [None] * a.size
    for i, v in zip(np.flatnonzero(ok).tolist(), d.tolist()):
        out[i] = v
    return out


def decode(d: Sequence, scale: float) -> np.ndarray:
    """Inverse of the delta encoding (None -> NaN); for tests and tools."""
    vals = np.array([np.nan if v is None else v for v in d], dtype=np.float64)
    ok = np.isfinite(vals)
    out = np.full(vals.shape, np.nan)
    out[ok] = np.cumsum(vals[ok]) / scale
    return out


def _curve_indices(times: np.ndarray, marks: np.ndarray, max_points: int) -> np.ndarray:
    """Uniform subset of the key indices plus the keys either side of each mark time."""
    n = times.shape[0]
    if n <= max_points:
        return np.arange(n)
    j = np.searchsorted(times, marks[:MAX_MARKS])
    near = np.concatenate([j - 1, j]) if j.size else np.empty(0, np.intp)
    base = np.rint(np.linspace(0, n - 1, max(2, max_points - near.size))).astype(np.intp)
    return np.unique(np.clip(np.concatenate([base, near]), 0, n - 1))


def _speed_buckets(t: np.ndarray, s: np.ndarray, max_points: int):
    """The largest speed of each of ``max_points`` consecutive buckets (NaN counts as -inf)."""
    n = t.shape[0]
    if n <= max_points:
        return t, s
    bucket = (np.arange(n) * max_points) // n
    key = np.where(np.isfinite(s), s, -np.inf)
    order = np.lexsort((key, bucket))          # by bucket, then ascending speed
    ends = np.flatnonzero(np.diff(bucket[order], append=max_points))  # last of each bucket
    pick = np.sort(order[ends])
    return t[pick], s[pick]


def _quat_marks(ch: RotationChannel) -> tuple[np.ndarray, np.ndarray]:
    """Times of the keys arriving through a sign flip and through an ambiguous ~180 degree
    step, as the diagnostics count them (``core.find_sign_flips`` / ``find_ambiguous_180``)."""
    if not ch.is_quat or ch.num_keys < 2:
        return np.empty(0), np.empty(0)
    from . import core
    return (ch.times[core.find_sign_flips(ch.values)],
            ch.times[core.find_ambiguous_180(ch.values)])


def _jump_marks(ch: RotationChannel) -> np.ndarray:
    """Times of the Euler keys whose step ``unroll_euler`` changes (``core.find_euler_jumps``,
    the definition the ``euler_jumps`` count uses)."""
    if ch.is_quat or ch.num_keys < 2 or not np.isfinite(ch.values).all():
        return np.empty(0)
    from . import core
    return ch.times[core.find_euler_jumps(ch.values, ch.order)]


def _values(ch: RotationChannel) -> tuple[np.ndarray, float]:
    if ch.is_quat:
        return np.asarray(ch.values, dtype=np.float64), QSCALE
    return np.degrees(np.asarray(ch.values, dtype=np.float64)), ESCALE


def _curve(ch: RotationChannel, marks: np.ndarray, max_points: int) -> dict:
    vals, vscale = _values(ch)
    idx = _curve_indices(ch.times, marks, max_points)
    st, s = angular_speed(ch)
    st, s = _speed_buckets(st, s, max_points)
    return {"t": _delta(ch.times[idx], TSCALE),
            "v": [_delta(vals[idx, k], vscale) for k in range(vals.shape[1])],
            "st": _delta(st, TSCALE), "s": _delta(s, SSCALE)}


def channel_samples(before: RotationChannel, after: RotationChannel, *,
                    max_points: int = MAX_POINTS) -> dict:
    """The compact ``samples`` record of one channel, before and after cleaning (see the
    module docstring for the layout)."""
    flips, ambiguous = _quat_marks(before)
    jumps = _jump_marks(before)
    marks = np.sort(np.concatenate([flips, jumps, ambiguous]))
    quat = before.is_quat
    b = _curve(before, marks, max_points)
    a = _curve(after, marks, max_points)
    return {
        "v": SAMPLES_VERSION,
        "kind": "quat" if quat else "euler",
        "labels": ["x", "y", "z", "w"] if quat else list(before.order or ""),
        "unit": "" if quat else "deg",
        "tscale": TSCALE, "vscale": QSCALE if quat else ESCALE, "sscale": SSCALE,
        "before": b, "after": a,
        "flips": [round(float(t), 6) for t in flips[:MAX_MARKS]],
        "jumps": [round(float(t), 6) for t in jumps[:MAX_MARKS]],
        "ambiguous": [round(float(t), 6) for t in ambiguous[:MAX_MARKS]],
        "keys": [before.num_keys, after.num_keys],
        "points": [len(b["t"]), len(a["t"])],
    }


#: problem codes whose channels get plot data (the ones a curve shows)
PLOTTED_CODES = ("sign_flips", "euler_jumps", "non_unit", "ambiguous_180", "precision_loss")


def wants_plot(ch: dict) -> bool:
    return (ch.get("keys_in") or 0) > 1 and any(
        (p.get("count") or 0) > 0 and p.get("code") in PLOTTED_CODES
        for p in ch.get("problems") or [])


def _file_samples(path: str, options, targets: tuple[str, ...] | None,
                  max_points: int) -> dict[str, dict]:
    """``{target: samples}`` for the named channels of one file (read and cleaned in memory;
    ``targets=None``: the channels whose problems a curve shows). A file that cannot be read
    or cleaned now gives what was found before the failure (its record keeps its counts)."""
    from .api import read
    from .clean import clean_channel, inspect_channel
    from .errors import RotcleanError
    wanted = None if targets is None else set(targets)
    out: dict[str, dict] = {}
    try:
        asset = read(path)
        for ch in asset.channels:
            if ch.target in out or ch.representation == "matrix":   # no curve drawn
                continue
            if wanted is None:
                if not wants_plot(inspect_channel(ch).to_dict()):
                    continue
            elif ch.target not in wanted:
                continue
            new, _ = clean_channel(ch, options, default_fps=ch.meta.get("default_fps"))
            out[ch.target] = channel_samples(ch, new, max_points=max_points)
    except (RotcleanError, MemoryError):
        return out
    return out


def samples_for_files(paths: Sequence[str], options=None, *, jobs: int | None = 1,
                      max_points: int = MAX_POINTS) -> dict[str, dict[str, dict]]:
    """``{input: {target: samples}}`` for the channels with problems of each file, read
    now. For an ``--in-place`` run, call it before the run (the inputs are rewritten), then
    :func:`attach_samples` to the run's records."""
    from .batch import pool_map
    from .options import DEFAULTS
    opts = options if options is not None else DEFAULTS
    items = [(str(p), opts, None, max_points) for p in paths]
    results = pool_map(_file_samples, items, jobs, None) if items else []
    return {str(p): r for p, r in zip(paths, results)}


def attach_samples(records: Iterable[dict], table: dict[str, dict[str, dict]]) -> list[dict]:
    """Put ``table[input][target]`` as ``samples`` on the matching channel records that had
    problems (dicts updated in place); returns the records."""
    records = list(records)
    for rec in records:
        found = table.get(rec.get("input")) or {}
        for c in rec.get("channels") or []:
            if wants_plot(c) and c.get("target") in found:
                c["samples"] = found[c["target"]]
    return records


def add_samples(records: Iterable[dict], options=None, *, jobs: int | None = 1,
                max_points: int = MAX_POINTS) -> list[dict]:
    """Add ``samples`` to the channel records that had problems, by re-reading each such
    file's *input* and cleaning it in memory with ``options`` (a CleanOptions, default
    :data:`~pipeline.options.DEFAULTS`). Returns the records (the dicts are updated in place).

    Call it while the inputs are as they were cleaned from: after a ``-o``/``--override``
    run, a dry run or a check; for ``--in-place`` use :func:`samples_for_files` before the
    run."""
    from .batch import pool_map
    from .options import DEFAULTS
    opts = options if options is not None else DEFAULTS
    records = list(records)
    todo: list[tuple[int, list[dict]]] = []
    for i, rec in enumerate(records):
        if rec.get("status") != "ok":
            continue
        chans = [c for c in rec.get("channels") or [] if wants_plot(c)]
        if chans:
            todo.append((i, chans))
    items = [(records[i]["input"], opts, tuple(c["target"] for c in chans), max_points)
             for i, chans in todo]
    results = pool_map(_file_samples, items, jobs, None) if items else []
    table = {records[i]["input"]: found for (i, _), found in zip(todo, results)}
    return attach_samples(records, table)
