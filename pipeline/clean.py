"""Format-neutral cleaning of one rotation channel.

``inspect_channel`` finds problems; ``clean_channel`` fixes what can be fixed and returns a new
channel (or the *same object* when nothing changed, so writers can skip it) plus a report.

What cleaning does, in order:

1. Refuse data that is not a rotation track (NaN/inf, zero quaternions, non-increasing
   times): :class:`~pipeline.errors.ChannelDataError` naming the target and key index.
2. Quaternions: normalize keys whose norm is off by more than the diagnostic tolerance
   (keys within storage precision are left bit-identical); fix sign flips with the
   shortest-path rule (each key in the hemisphere of the previous one). Steps of about 180°
   (|dot| < 1e-6) are *ambiguous*: they are reported and the sign relation across them is
   kept as authored, never guessed. CUBICSPLINE tangents are negated with their value.
3. Euler: the Euler filter in ``options.euler_filter`` mode with the channel's own order:
   ``always`` is ``core.unroll_euler`` (360° unwraps and the alternate solution, every step
   the shortest); ``auto`` (default) unrolls only representation artefacts and keeps authored
   turns (``core.unroll_euler_auto``); ``off`` keeps every angle. Every sample stays the same
   rotation.
4. Resample (optional) on a uniform grid from the first to the last key through the
   quaternion form: slerp or C1 spherical Bézier for LINEAR channels, the glTF Hermite curve
   for CUBICSPLINE, hold for STEP (unless ``step="interpolate"``). Euler channels are written
   back as Euler of the same order, each sample the triple closest to the original curve,
   and keep every turn they play (see ``_resample_euler``).
5. Reduce (optional, ``reduce``): the fewest keys whose playback stays within the tolerance
   of the fixed channel's playback (:mod:`pipeline.reduce`).
"""
from __future__ import annotations

import threading
import weakref

import numpy as np

from . import core, playback
from .core.problems import (REGISTRY, ERROR, SIGN_FLIPS, EULER_JUMPS, NON_UNIT, AMBIGUOUS_180,
                            PRECISION_LOSS, NOT_RESAMPLED, RESAMPLE_ERROR, UNDERSAMPLED,
                            Problem)
from .errors import ChannelDataError
from .core.sampling import immutable
from .model import KeyPatch, RotationChannel, EULER, MATRIX, STEP, LINEAR, CUBICSPLINE
from .options import CleanOptions, DEFAULTS
from .report import ChannelReport

#: glTF's usual authoring rate; used for ``resample`` when neither ``fps`` nor the
#: format gives a rate.
FALLBACK_FPS = 30.0
#: most samples one resampled channel may get (a day at 120 fps); a key time such as 1e12 s
#: is refused instead of allocating a grid of that size
MAX_RESAMPLE_KEYS = 10_000_000
#: largest Euler angle magnitude (radians) cleaned; float64 steps are 1.2e-7 rad there
MAX_EULER_ANGLE = 1e9

__all__ = ["inspect_channel", "clean_channel", "fix_channel", "unit_tolerance", "FALLBACK_FPS"]


def read_only(a):
    """Mark a freshly computed array read-only so the channel shares it instead of copying."""
    if isinstance(a, np.ndarray) and a.dtype in (np.float64, np.float32):
        a.setflags(write=False)
    return a


def _time_range(ch: RotationChannel):
    if ch.num_keys == 0:
        return None
    return (float(ch.times[0]), float(ch.times[-1]))


#: |norm - 1| above which a key counts as non-unit, by storage. Float storage is exact to
#: ~1e-7, so 1e-3 flags real exporter bugs (text-rounded exports are off by ~2e-4) (and stays below the Khronos validator's 0.00769);
#: normalized 8/16-bit integers and half floats are off by up to ~0.008 / ~0.001 by
#: quantization alone, so they get 1e-2 (the writer re-quantizes from unit values anyway).
FLOAT_UNIT_TOL = 1e-3
QUANTIZED_UNIT_TOL = 1e-2


def unit_tolerance(ch: RotationChannel) -> float:
    """The non-unit tolerance for ``ch``'s storage (``meta["non_unit_tol"]`` overrides)."""
    if "non_unit_tol" in ch.meta:
        return float(ch.meta["non_unit_tol"])
    if ch.meta.get("normalized") or ch.meta.get("precision") == "half":
        return QUANTIZED_UNIT_TOL
    return FLOAT_UNIT_TOL


def inspect_channel(ch: RotationChannel, euler_filter="auto") -> ChannelReport:
    """Problems of ``ch`` as a report (nothing is changed, nothing raised); Euler jumps are
    the steps the Euler filter in mode ``euler_filter`` would change."""
    if ch.representation == MATRIX:
        from .clean_matrix import inspect_matrix_channel
        return inspect_matrix_channel(ch)
    return _inspect(ch, euler_filter)[0]


def _inspect(ch: RotationChannel, euler_filter="auto"):
    """``(report, scan)``: the report and what it was built from, which the fix reuses: for
    quaternions the one-pass scan (:func:`core.scan_quats`), for Euler the filtered track
    (``None`` when it was not computed)."""
    scan = None
    if ch.is_quat:
        scan = core.scan_quats(ch.values, non_unit_tol=unit_tolerance(ch))
        problems = core.quat_problems(ch.times, scan, ch.target)
    else:
        # the filtered track finds the jumps and is the fix: computed once
        filtered = {}
        problems = core.diagnose_euler(ch.times, ch.values, ch.order, ch.target,
                                       mode=euler_filter, filtered=filtered)
        scan = filtered.get("values")
    report = ChannelReport(
        target=ch.target, representation=ch.representation, order=ch.order,
        interpolation=ch.interpolation, keys_in=ch.num_keys, keys_out=ch.num_keys,
        time_range=_time_range(ch), problems=list(problems))
    return report, scan


def raise_on_errors(report: ChannelReport) -> None:
    for p in report.problems:
        if p.severity == ERROR:
            where = ""
            if p.first_indices:
                idx = ", ".join(str(i) for i in p.first_indices[:3])
                more = " ..." if p.count > 3 else ""
                where = f" at key {idx}{more}"
            what = REGISTRY[p.code].stops_clean or p.code
            raise ChannelDataError(f"{what}{where} ({p.count} key(s)); fix the export, "
                                   f"rotclean does not guess", target=report.target)


def _problem(report: ChannelReport, code: str):
    return next((p for p in report.problems if p.code == code), None)


def _fix_flips_keep_ambiguous(q: np.ndarray, ambiguous: np.ndarray) -> np.ndarray:
    """Shortest-path sign fix, but never across an ambiguous (~180°) step: each run between
    ambiguous steps is fixed on its own, its first key keeping its authored sign."""
    if ambiguous.size == 0:
        return core.fix_sign_flips(q)
    out = np.empty_like(q)
    bounds = [0, *sorted(int(i) for i in ambiguous), q.shape[0]]
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b > a:
            out[a:b] = core.fix_sign_flips(q[a:b])
    return out


def _clean_quat_separate(ch: RotationChannel, opts: CleanOptions, report: ChannelReport):
    """The quaternion fixes as separate passes (check_quats, find_ambiguous_180,
    fix_sign_flips per run): the reference :func:`_clean_quat` must equal (tests pin it)."""
    q = np.asarray(ch.values, dtype=np.float64)
    changed = np.zeros(ch.num_keys, dtype=bool)
    nu = _problem(report, NON_UNIT)
    if opts.normalize and nu is not None:
        idx = core.check_quats(q, unit_tolerance(ch))["non_unit"]
        q = q.copy()
        # pre-scale by the largest component: |q| of a 1e154 or 1e-300 key over/underflows
        sub = q[idx] / np.max(np.abs(q[idx]), axis=1, keepdims=True)
        q[idx] = sub / np.linalg.norm(sub, axis=1, keepdims=True)
        changed[idx] = True
        report.non_unit_fixed = int(len(idx))
    in_t, out_t = ch.in_tangents, ch.out_tangents
    flips = _problem(report, SIGN_FLIPS)
    if opts.fix_flips and flips is not None:
        amb = _problem(report, AMBIGUOUS_180)
        amb_idx = (np.asarray(core.find_ambiguous_180(q), dtype=np.intp) if amb
                   else np.empty(0, np.intp))
        fixed = _fix_flips_keep_ambiguous(q, amb_idx)
        neg = np.signbit(np.einsum("ij,ij->i", fixed, q))  # keys whose sign was changed
        if ch.interpolation == CUBICSPLINE:
            sign = np.where(neg, -1.0, 1.0)[:, None]
            in_t, out_t = in_t * sign, out_t * sign
        changed |= neg
        # every non-ambiguous negative step is fixed (ambiguous ones are not flips)
        report.sign_flips_fixed = int(flips.count)
        q = fixed
    return q, in_t, out_t, changed


def _clean_quat(ch: RotationChannel, opts: CleanOptions, report: ChannelReport, scan,
                *, float64: bool = False):
    """Normalize and fix signs from the channel's one scan (:func:`core.fix_from_scan`): the
    dots that found the flips are not computed again, and a float32 track stays float32
    (``float64=True`` gives float64 values, for the resampler)."""
    q = ch.values
    if float64 and q.dtype != np.float64:
        q = q.astype(np.float64)
    q, neg, norm_idx = core.fix_from_scan(q, scan, normalize=opts.normalize,
                                          fix_flips=opts.fix_flips)
    changed = neg.copy() if norm_idx.size else neg
    if norm_idx.size:
        changed[norm_idx] = True
        report.non_unit_fixed = int(norm_idx.size)
    in_t, out_t = ch.in_tangents, ch.out_tangents
    if opts.fix_flips and scan.flips.size:
        if ch.interpolation == CUBICSPLINE:
            sign = np.where(neg, -1.0, 1.0)[:, None]
            in_t, out_t = in_t * sign, out_t * sign
        report.sign_flips_fixed = int(scan.flips.size)
    return q, in_t, out_t, changed


def _clean_quat_patch(ch: RotationChannel, opts: CleanOptions, report: ChannelReport, scan):
    """What :func:`_clean_quat` and the end of :func:`fix_channel` give a LINEAR/STEP channel
    (``ch`` itself when nothing changed, the same report), the new channel as a
    :class:`KeyPatch` of the keys that changed (:func:`core.fix_rows_from_scan`)."""
    rows, keys, norm_idx = core.fix_rows_from_scan(ch.values, scan, normalize=opts.normalize,
                                                   fix_flips=opts.fix_flips)
    if norm_idx.size:
        report.non_unit_fixed = int(norm_idx.size)
    if opts.fix_flips and scan.flips.size:
        report.sign_flips_fixed = int(scan.flips.size)
    report.samples_changed = int(rows.size)
    if not rows.size:
        return ch, report
    return KeyPatch(ch, rows, keys), report


def _sampler_fixes_it(ch: RotationChannel, opts: CleanOptions, scan, report) -> bool:
    """Whether the resampler gets the same keys from the stored values as from the clean's
    fix: slerp and Bezier normalize every key and make each one continuous with the previous
    from the first key on (the shortest-path rule), which is what the clean's fix gives them
    when no key is normalized by it and no ambiguous step is kept as authored. Then the
    clean's own pass (a float64 copy and a sign multiply per key) is skipped."""
    if ch.interpolation == CUBICSPLINE or (ch.interpolation == STEP and opts.step == "hold"):
        return False
    if any(p.code == "duplicate_times" for p in report.problems):
        return False       # sampled piece by piece: each piece would start from its own sign
    if opts.normalize and scan.non_unit.size:
        return False
    return not (opts.fix_flips and scan.ambiguous.size)


def snap_to_keys(grid: np.ndarray, times: np.ndarray, fps: float) -> np.ndarray:
    """Grid points within rounding of a key time become that key time exactly, so a key
    stored as float32 (e.g. 1/3 s) is not missed by a STEP hold one frame late."""
    return _snap(grid, times, fps)[0]


def _snap(grid: np.ndarray, times: np.ndarray, fps: float):
    """``(snapped grid, key index)`` of :func:`snap_to_keys`: ``key index`` (intp, one per
    snapped grid point) is the key whose time the point now is, -1 for a point between keys
    (the placement the sampler and the cost would otherwise each search again)."""
    # searchsorted(times, grid) by core's line-guess placement (exact; fast on a uniform grid)
    j = np.clip(core.sampling._place(times, grid) if grid.size > 1 and np.all(grid[1:] >= grid[:-1])
                else np.searchsorted(times, grid), 1, len(times) - 1)
    lo, hi = times[j - 1], times[j]
    first = np.abs(grid - lo) <= np.abs(hi - grid)
    near = np.where(first, lo, hi)
    tol = np.minimum(1e-6 * np.maximum(1.0, np.abs(grid)), 0.25 / fps)
    on = np.abs(grid - near) <= tol
    out = np.where(on, near, grid)
    at = j - first
    at[~on] = -1
    # a grid point that snapped onto its neighbour's time (the last regular point onto the end
    # key, whose snapping tolerance is wider than the grid's own) is the same sample: drop it
    dup = (out[1:] == out[:-1]) & (grid[1:] != grid[:-1])
    if dup.any():
        moved = np.flatnonzero(dup)
        moved = np.where(out[moved] != grid[moved], moved, moved + 1)
        out = np.delete(out, moved)
        at = np.delete(at, moved)
    return out, at


def _grid(ch: RotationChannel, opts: CleanOptions, default_fps: float | None,
          placed: bool = False):
    """The uniform resample grid of ``ch`` (first to last key, snapped to key times); with
    ``placed``, ``(grid, key index)`` (see :func:`_snap`)."""
    fps = opts.fps or default_fps or ch.meta.get("default_fps") or FALLBACK_FPS
    t = ch.times
    n = (float(t[-1]) - float(t[0])) * float(fps)
    if not n < MAX_RESAMPLE_KEYS:    # checked before the grid is allocated
        raise ChannelDataError(f"resampling {float(t[-1]) - float(t[0]):g} s at {fps:g} fps "
                               f"needs {n:.3g} samples (limit {MAX_RESAMPLE_KEYS:.0e}); refused",
                               target=ch.target)
    grid, at = _snap(core.uniform_grid(float(t[0]), float(t[-1]), float(fps)), t, float(fps))
    if grid.size > 1 and not np.all(grid[1:] > grid[:-1]):
        raise ChannelDataError(f"key times near {float(t[-1]):g} s are too coarse in float64 "
                               f"(step {np.spacing(float(t[-1])):g} s) to resample at {fps:g} "
                               f"fps; refused", target=ch.target)
    return (grid, at) if placed else grid


def resample_track(ch: RotationChannel, q: np.ndarray, in_t, out_t, opts: CleanOptions,
              default_fps: float | None, *, grid=None, times=None):
    """Sample the (cleaned) quaternion curve on the uniform grid. Returns (times, quats, interp).

    ``grid`` (default: :func:`_grid`) and ``times`` (the key times of ``q``, default
    ``ch.times``; Euler channels pass densified keys) may be given."""
    if grid is None:
        grid = _grid(ch, opts, default_fps)
    t = ch.times if times is None else times
    # overflow on degenerate input (keys 5e-324 s apart) is caught by the finiteness check
    # below and reported as one error line, not as numpy RuntimeWarnings on stderr
    # duplicate key pairs (a step written as two keys at one time) are sampled piecewise:
    # the grid sample at the pair's time takes the later value
    interp = STEP if ch.interpolation == STEP and opts.step == "hold" else LINEAR
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        values = playback.sample_quats(t, q, grid, ch.interpolation, in_t=in_t, out_t=out_t,
                                       method=opts.resample, step=opts.step)
    if not np.isfinite(values).all():   # e.g. keys 5e-324 s apart: 1/dt overflows
        raise ChannelDataError(f"resampling gives non-finite values (smallest key step "
                               f"{np.diff(t).min():g} s); refused", target=ch.target)
    return grid, values, interp


def _bezier_once(ch: RotationChannel, opts: CleanOptions, report: ChannelReport) -> bool:
    """Whether a Bezier resample of ``ch`` is one sampler call on the whole track (LINEAR
    keys, no duplicate pairs): then its keys are checked once, for the sampler and the cost,
    and the grid's placement among the keys is found once (:func:`_resample_bezier`)."""
    return (opts.resample == "bezier" and ch.interpolation == LINEAR
            and not any(p.code == "duplicate_times" for p in report.problems))


#: the last placed grid, per thread: ``(weakref to the key times, fps, grid, key index)``;
#: the channels of a glTF animation share one (read-only) input accessor, so its grid is
#: made and placed once, not once per channel
_placed = threading.local()


def _placed_grid(ch: RotationChannel, opts: CleanOptions, default_fps: float | None):
    """:func:`_grid` with ``placed=True``, reused while the channels' key times are the same
    read-only array (glTF channels sharing an input accessor) at the same rate."""
    t = ch.times
    fps = opts.fps or default_fps or ch.meta.get("default_fps") or FALLBACK_FPS
    last = getattr(_placed, "last", None)
    if last is not None and last[0]() is t and last[1] == fps:
        return last[2], last[3]
    grid, at = _grid(ch, opts, default_fps, placed=True)
    if isinstance(t, np.ndarray) and immutable(t):    # (no writeable view can move it)
        grid.setflags(write=False)
        at.setflags(write=False)
        _placed.last = (weakref.ref(t), fps, grid, at)
    return grid, at


#: the last :func:`core.bezier_keys` buffers per thread: ``thread id -> (weakref to the key
#: times, (rows buffer, dots))``, dropped with the times (see :func:`_key_buffers`)
_key_bufs: dict = {}


def _key_buffers(t: np.ndarray):
    """The ``out`` buffers of :func:`core.bezier_keys` for keys at the immutable times ``t``:
    the same ones for the channels sharing ``t`` one after another in this thread (glTF
    channels sharing an input accessor: each track's fresh 5 N float64 would be new zeroed
    pages, about 1,200 page faults per 10^5 keys). One pair per thread, for the last times
    seen, freed with them; None for writeable times. The keys of the previous channel of
    ``t`` in this thread are overwritten: callers drop them first."""
    if not (isinstance(t, np.ndarray) and t.ndim == 1 and immutable(t)):
        return None
    tid = threading.get_ident()
    last = _key_bufs.get(tid)
    if last is not None and last[0]() is t:
        return last[1]
    n = t.shape[0]
    bufs = (np.empty((4, n + 2)), np.empty(max(n - 1, 0)))

    def drop(ref, tid=tid):
        cur = _key_bufs.get(tid)
        if cur is not None and cur[0] is ref:
            _key_bufs.pop(tid, None)
    _key_bufs[tid] = (weakref.ref(t, drop), bufs)
    return bufs


def _resample_bezier(ch: RotationChannel, q: np.ndarray, opts: CleanOptions,
                     default_fps: float | None):
    """:func:`resample_track` of a :func:`_bezier_once` channel, with what the cost reuses:
    ``(times, values, LINEAR, rows, key_at)``; ``rows`` the checked unit keys (4, N) and
    the dots of consecutive ones (:func:`core.bezier_keys`), ``key_at`` the key index of every grid point when each one is
    a key time (None otherwise). The same samples as :func:`resample_track`."""
    grid, at = _placed_grid(ch, opts, default_fps)
    t = ch.times
    n = t.shape[0]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        keys = core.bezier_keys(t, q, dots=True, out=_key_buffers(t))
        hit = at >= 0
        all_on = bool(hit.all())
        hit &= at < n - 1           # the last key is evaluated (u = 1), as the sampler does
        values = core.sample_bezier_keys(keys, grid, (at, hit))
    if not np.isfinite(values).all():   # e.g. keys 5e-324 s apart: 1/dt overflows
        raise ChannelDataError(f"resampling gives non-finite values (smallest key step "
                               f"{np.diff(t).min():g} s); refused", target=ch.target)
    return grid, values, LINEAR, keys[1:], (at if all_on else None)


#: spacing of half floats between 128 and 256 degrees: what a half rotate op stores at +-180
HALF_SPACING_AT_180 = 0.125


def _check_half_range(ch: RotationChannel, times: np.ndarray, values: np.ndarray,
                      report: ChannelReport) -> None:
    """Half-precision Euler ops: unrolling many turns pushes angles to where half floats are
    coarse (4 degrees apart at 4096). Warn with the error the file will carry; the rotations
    are still written (re-authoring the op as float is the artist's call)."""
    if ch.representation != EULER or ch.meta.get("precision") != "half" or values.size == 0:
        return
    deg = np.abs(np.degrees(values))
    peak = float(deg.max())
    if peak < 256.0:
        return
    spacing = 2.0 ** (np.floor(np.log2(np.maximum(deg, 1.0))) - 10)   # half ulp in degrees
    bad = np.flatnonzero((spacing > HALF_SPACING_AT_180).any(axis=1))
    worst = float(spacing.max()) / 2
    report.problems.append(core.problem_at(
        PRECISION_LOSS, ch.target, bad, times,
        message=(f"unrolled angles reach {peak:.0f} deg, where half floats are "
                 f"{2 * worst:g} deg apart: written samples are off by up to {worst:g} deg; "
                 f"author the op as float, or set `euler_filter` off")))


def _samples_of_curve(ch: RotationChannel, options: CleanOptions, default_fps):
    """An Euler channel whose keys are the knots of a curve the format evaluates itself
    (``meta["evaluate"](seconds, rate, knots)`` -> radians; USD splines): the curve through
    the cleaned knots (Euler filter as for any channel), sampled on the resample grid. A
    spline's values are continuous angles, so the samples need no unrolling."""
    keys, report = clean_channel(ch, options.replace(resample=None, fps=None, step="hold",
                                                     spline_to_samples=False))
    if ch.num_keys < 2:
        return keys, report
    fps = float(options.fps or default_fps or ch.meta.get("default_fps") or FALLBACK_FPS)
    grid = snap_to_keys(core.uniform_grid(float(ch.times[0]), float(ch.times[-1]), fps),
                        ch.times, fps)
    # the curve through the cleaned keys, as the format evaluates it
    values = np.asarray(ch.meta["evaluate"](grid, ch.meta.get("time_codes_per_second", fps),
                                            keys.values), dtype=np.float64)
    if not np.isfinite(values).all():     # blocked segments have no value to sample
        report.problems.append(Problem(code=NOT_RESAMPLED, target=ch.target, count=ch.num_keys,
                                       message="curve has blocked segments (no value to "
                                               "sample); kept as a curve, its keys cleaned"))
        return keys, report
    report.resampled = options.resample
    report.keys_out = int(grid.size)
    report.samples_changed = report.keys_out
    meta = {**ch.meta, "spline_to_samples": True}
    return ch.replace(times=read_only(grid), values=read_only(values), interpolation=LINEAR,
                      meta=meta), report


def _report_resample(ch: RotationChannel, cost, times, opts: CleanOptions,
                     report: ChannelReport) -> None:
    """``resample_error_deg`` (input vs output playback at every input key time and output
    interval midpoint), a ``resample_error`` warning above ``opts.max_resample_error`` and
    ``undersampled`` for grid steps turning by more than 90 degrees. ``cost()`` gives the
    :class:`~pipeline.playback.ResampleCost`."""
    with np.errstate(invalid="ignore", over="ignore"):
        cost = cost()
    err = cost.error_deg
    report.resample_error_deg = err
    if err > opts.max_resample_error:
        count, shown = cost.over(opts.max_resample_error)
        report.problems.append(Problem(
            code=RESAMPLE_ERROR, target=ch.target, count=int(count),
            message=(f"resampling moves the playback by up to {err:.3g} deg (at "
                     f"{cost.worst_time:g}s; limit {opts.max_resample_error:g} deg): raise "
                     f"`fps` or resample less"),
            first_times=tuple(float(x) for x in shown)))
    under = cost.under
    if under.size:
        report.problems.append(core.problem_at(
            UNDERSAMPLED, ch.target, under, times,
            message=(f"grid steps turn by up to {cost.steps_max_deg:.0f} deg (over 90 deg, "
                     f"first at {times[under[0]]:g}s): the grid is too coarse for this "
                     f"motion; raise `fps`")))


def clean_channel(ch: RotationChannel, options: CleanOptions = DEFAULTS, *,
                  default_fps: float | None = None,
                  patch: bool = False) -> tuple[RotationChannel | KeyPatch, ChannelReport]:
    """Clean one channel. Returns ``(channel, report)``; ``channel is ch`` when nothing changed.

    With ``options.reduce`` the fixed channel then keeps the fewest keys meeting the bound
    (:func:`pipeline.reduce.reduce_channel`; channels sharing one time axis are reduced
    together by :func:`pipeline.reduce.reduce_channels`, which ``api.clean`` calls).

    ``patch=True``: a changed quaternion channel that is not resampled nor reduced (LINEAR or
    STEP keys) comes back as a :class:`~pipeline.model.KeyPatch` of ``ch`` (the keys the fix
    changed), not as a new channel: ``patch.channel()`` is that channel, the report is the
    same."""
    if options.reduce is not None:
        return reduce_parts(ch, options, default_fps=default_fps)[:2]
    return fix_channel(ch, options, default_fps=default_fps, patch=patch)


def reduce_parts(ch: RotationChannel, options: CleanOptions, *,
                 default_fps: float | None = None, build: bool = True):
    """:func:`clean_channel` with ``options.reduce``, and what its result is made of:
    ``(new, report, fix, kept)``. ``fix``: the fixed ``ch`` as ``fix_channel(...,
    patch=True)`` gives it (``ch``, a :class:`KeyPatch` of it or a new channel), ``kept``:
    the indices of the fixed channel's keys ``new`` keeps when ``new`` is
    ``reduce.take_keys(fixed, kept)``, else ``None``. (A worker process sends ``kept`` and
    the patch back instead of the keys, with ``build=False``: ``new`` is then ``None``
    whenever ``kept`` is not: :mod:`pipeline.offload`.)"""
    from .reduce import reduce_kept, reduce_negated
    fix, report = fix_channel(ch, options, default_fps=default_fps, patch=True)
    # a sign fix reaches the reduction as the patch's negated rows (no fixed copy of the
    # whole track); anything else as the fixed channel
    done = reduce_negated(fix, report, options, build=build)
    if done is None:
        fixed = fix.channel() if isinstance(fix, KeyPatch) else fix
        done = reduce_kept(fixed, report, options, build=build)
    return done[0], report, fix, done[1]


def fix_channel(ch: RotationChannel, options: CleanOptions = DEFAULTS, *,
                default_fps: float | None = None,
                patch: bool = False) -> tuple[RotationChannel | KeyPatch, ChannelReport]:
    """Steps 1-4 of the module docstring (no reduction); ``patch`` as in
    :func:`clean_channel`."""
    if options.resample and ch.meta.get("fixed_times"):
        if options.spline_to_samples and ch.meta.get("evaluate") is not None:
            return _samples_of_curve(ch, options, default_fps)
        # keys that cannot move (USD value clips: they live in clip time; splines unless
        # spline_to_samples): fixed, not resampled
        new, report = fix_channel(ch, options.replace(resample=None, fps=None, step="hold"),
                                    default_fps=default_fps)
        report.problems.append(Problem(code=NOT_RESAMPLED, target=ch.target,
                                       count=ch.num_keys))
        return new, report
    if ch.representation == MATRIX:
        from .clean_matrix import clean_matrix_channel
        return clean_matrix_channel(ch, options, default_fps=default_fps)
    report, scan = _inspect(ch, options.euler_filter)
    raise_on_errors(report)
    if ch.num_keys == 0:
        return ch, report

    if ch.is_quat:
        if options.resample and ch.num_keys > 1 and _sampler_fixes_it(ch, options, scan, report):
            q, in_t, out_t = ch.values, None, None
            if options.fix_flips and scan.flips.size:
                report.sign_flips_fixed = int(scan.flips.size)
        elif patch and not options.resample and ch.interpolation != CUBICSPLINE:
            return _clean_quat_patch(ch, options, report, scan)
        else:
            q, in_t, out_t, changed = _clean_quat(ch, options, report, scan,
                                                  float64=bool(options.resample))
        if options.resample and ch.num_keys > 1:
            rows, key_at = None, None
            if _bezier_once(ch, options, report):
                times, values, interp, rows, key_at = _resample_bezier(ch, q, options,
                                                                       default_fps)
                # the sampler's own new float64 array: fixed in place below (no copy)
                fresh = values.dtype == np.float64 and values.flags.c_contiguous \
                    and values.flags.writeable
            else:
                times, values, interp = resample_track(ch, q, in_t, out_t, options, default_fps)
                fresh = False
            if options.fix_flips:  # a grid step can span > 180 deg (fast spin, low fps)
                values = core.fix_sign_flips(values, out=values if fresh else None)
            _report_resample(
                ch, lambda: playback.quat_resample_cost(ch.times, q, ch.interpolation, times,
                                                        values, interp, in_t=in_t, out_t=out_t,
                                                        p=rows[0] if rows else None,
                                                        pdots=rows[1] if rows else None,
                                                        key_at=key_at),
                times, options, report)
            report.resampled = options.resample
            report.keys_out = int(times.shape[0])
            report.samples_changed = report.keys_out
            new = ch.replace(times=read_only(times), values=read_only(values), interpolation=interp,
                             in_tangents=None, out_tangents=None)
            return new, report
        report.samples_changed = int(changed.sum())
        if not changed.any():
            return ch, report
        return ch.replace(values=read_only(q), in_tangents=in_t, out_tangents=out_t), report

    # Euler
    a = ch.values
    huge = np.abs(a) > MAX_EULER_ANGLE
    if huge.any():
        i = int(np.argmax(huge.any(axis=1)))
        raise ChannelDataError(f"angle {a[huge][0]:g} rad at key {i} is beyond "
                               f"±{MAX_EULER_ANGLE:g} rad (float64 keeps no usable precision "
                               f"for unrolling there); refused", target=ch.target)
    mode = options.euler_filter
    if mode != "off" and ch.num_keys > 1:
        un = scan if scan is not None else core.filter_euler(a, ch.order, mode,
                                                              times=ch.times)[0]
        row_changed = np.any(np.abs(un - a) > 1e-12, axis=1)
        if row_changed.any():
            jumps = _problem(report, EULER_JUMPS)
            report.euler_jumps_fixed = int(jumps.count) if jumps else 0
            a = un
    else:
        row_changed = np.zeros(ch.num_keys, dtype=bool)
    if options.resample and ch.num_keys > 1:
        times, e, interp = _resample_euler(ch, a, options, default_fps)
        # the cost: USD (and glTF texture rotations) play angles linearly, both ways
        _report_resample(
            ch, lambda: playback.resample_cost(
                lambda t: core.quat_from_euler(
                    playback.sample_angles(ch.times, a, t, ch.interpolation), ch.order),
                lambda t: core.quat_from_euler(playback.sample_angles(times, e, t, interp),
                                               ch.order),
                ch.times, times, core.quat_from_euler(e, ch.order)),
            times, options, report)
        report.resampled = options.resample
        report.keys_out = int(times.shape[0])
        report.samples_changed = report.keys_out
        _check_half_range(ch, times, e, report)
        return ch.replace(times=read_only(times), values=read_only(e), interpolation=interp), report
    report.samples_changed = int(row_changed.sum())
    if not row_changed.any():
        return ch, report
    _check_half_range(ch, ch.times, a, report)
    return ch.replace(values=read_only(a)), report


def _resample_euler(ch: RotationChannel, a: np.ndarray, options: CleanOptions,
                    default_fps: float | None):
    """Resample the (filtered) Euler track ``a`` without losing a turn.

    USD plays a rotate op by interpolating its angles linearly, so a step between two keys may
    be several turns (0 -> 1440 deg), which the shortest quaternion path between the keys
    drops. Steps the quaternion path does not follow (``core.played_turn_steps``) first get
    intermediate keys on the linear playback (``core.densify_euler``: parts of at most 90 deg,
    or the grid points inside the step), then the quaternion curve is sampled as for any
    channel and each sample written as the triple closest to the linear playback. For a
    single-axis op a slerp between keys less than 180 deg apart *is* the linear playback, so
    ``slerp`` reproduces the input's playback at every grid sample exactly (to rounding).
    Densifying rather than interpolating angles keeps the quaternion curve's shape (slerp,
    Bezier) wherever keys are less than a half turn apart, i.e. resampling of dense curves is
    as before.
    """
    grid = _grid(ch, options, default_fps)
    kt, ka = ch.times, a
    steps = core.played_turn_steps(a, ch.order)
    if steps.any() and (ch.interpolation != STEP or options.step != "hold"):
        kt, ka = core.densify_euler(ch.times, a, grid, steps=steps)
    q = core.fix_sign_flips(core.quat_from_euler(ka, ch.order))
    times, values, interp = resample_track(ch, q, None, None, options, default_fps, grid=grid,
                                      times=kt)
    # each resampled triple is the equivalent closest to the (continuous) played curve
    ref = playback.sample_angles(ch.times, a, times, STEP if interp == STEP else LINEAR)
    e = core.euler_from_quat(values, ch.order, reference=ref)
    # a decode near gimbal lock may pick the other solution: unroll the grid like the keys,
    # except across grid steps whose playback is itself a turn (always: everywhere; off: no)
    mode = options.euler_filter
    if mode == "always":
        e = core.unroll_euler(e, ch.order)
    elif mode == "auto" and times.size > 1:
        e = core.unroll_euler_keeping(e, ch.order, core.played_turn_steps(ref, ch.order))
    return times, e, interp
