"""Before/after plots of rotation channels, so an artist sees what ``clean`` changed.

One row per channel, two panels:

* **curves**: quaternion components x, y, z, w (or Euler angles in degrees) over time, the
  original dashed and faded, the cleaned one solid;
* **angular speed** (degrees per second) of what a per-component interpolator plays between
  keys: a sign flip shows as a spike of (360° - angle) / dt, an Euler wrap as a spin of about
  360° / dt; after cleaning the spikes are gone.

Where the original has a sign flip (dot < 0 between consecutive quaternion keys) or an Euler
jump (a step that the cleaned curve shortens) a red marker is drawn in both panels.

matplotlib is an optional dependency (``pip install 'rotclean[plot]'``). The figure is drawn
with the Agg canvas directly (no pyplot, no global backend switch), so this works headless
and inside DCCs that run their own Qt backend.
"""
from __future__ import annotations

import fnmatch
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import MissingDependencyError, OptionError, RotcleanIOError, UnsupportedError
from .model import RotationChannel
from .report import short_target

__all__ = ["plot_channels", "plot_file", "select_channels", "angular_speed", "flip_times",
           "jump_times", "MAX_CHANNELS"]

#: channels drawn when no ``targets`` are given (the ones with changes first)
MAX_CHANNELS = 6
#: sub-steps per key interval used to measure the Euler path a per-component player takes
_EULER_SUBSTEPS = 8

_COMPONENT_COLORS = ("tab:red", "tab:green", "tab:blue", "tab:gray")


def _require_matplotlib():
    try:
        from matplotlib.figure import Figure
        from matplotlib.backends.backend_agg import FigureCanvasAgg
    except ImportError as exc:
        raise MissingDependencyError(
            "plotting needs matplotlib, an optional extra: pip install 'rotclean[plot]' "
            f"(or pip install matplotlib) ({exc})") from exc
    return Figure, FigureCanvasAgg


def _as_quats(ch: RotationChannel) -> np.ndarray:
    if ch.is_quat:
        q = np.asarray(ch.values, dtype=np.float64)
        n = np.linalg.norm(q, axis=1, keepdims=True)
        return q / np.where(n > 0, n, 1.0)
    from . import core
    return core.quat_from_euler(ch.values, ch.order)


def _half_arc(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Angle (rad) between unit quaternions as 4D vectors, in [0, pi]: 2 atan2(|p-q|, |p+q|),
    accurate near 0 and pi (acos of a dot is not)."""
    return 2.0 * np.arctan2(np.linalg.norm(p - q, axis=-1), np.linalg.norm(p + q, axis=-1))


def _step_angles_quat(q: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) swept between consecutive keys by a per-component (not
    shortest-path) interpolation: twice the 4D arc, so a negative dot sweeps the long way
    (more than 180°)."""
    return 2.0 * _half_arc(q[:-1], q[1:])


def _step_angles_euler(ch: RotationChannel) -> np.ndarray:
    """Angle (rad) swept between consecutive keys when the Euler angles are interpolated per
    component (what USD and most DCCs do), measured on a few sub-steps per interval."""
    from . import core
    a = np.asarray(ch.values, dtype=np.float64)
    u = np.linspace(0.0, 1.0, _EULER_SUBSTEPS + 1)
    dense = a[:-1, None, :] + u[None, :, None] * (a[1:] - a[:-1])[:, None, :]
    q = core.quat_from_euler(dense.reshape(-1, a.shape[1]), ch.order)
    q = q.reshape(a.shape[0] - 1, _EULER_SUBSTEPS + 1, 4)
    arc = _half_arc(q[:, :-1], q[:, 1:])
    return (2.0 * np.minimum(arc, np.pi - arc)).sum(axis=1)


def angular_speed(ch: RotationChannel) -> tuple[np.ndarray, np.ndarray]:
    """``(mid_times, speed)``: per key interval, the angular speed in degrees per second of a
    per-component interpolation of ``ch`` (STEP channels: 0 between keys)."""
    if ch.num_keys < 2:
        return np.empty(0), np.empty(0)
    t = ch.times
    dt = np.diff(t)
    if ch.is_quat:
        ang = _step_angles_quat(_as_quats(ch))
    else:
        ang = _step_angles_euler(ch)
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(dt > 0, np.degrees(ang) / dt, np.nan)
    if ch.interpolation == "STEP":
        speed = np.zeros_like(speed)
    return 0.5 * (t[:-1] + t[1:]), speed


def flip_times(ch: RotationChannel) -> np.ndarray:
    """Times of the keys that arrive through a sign flip: the detector ``inspect`` uses
    (:func:`pipeline.core.find_sign_flips`: dot < 0, steps of ~180° excluded as ambiguous)."""
    if not ch.is_quat or ch.num_keys < 2:
        return np.empty(0)
    from . import core
    return ch.times[core.find_sign_flips(ch.values)]


def jump_times(ch: RotationChannel) -> np.ndarray:
    """Times of the Euler keys whose step from the previous key an equivalent triple
    shortens: the detector ``inspect`` uses (:func:`pipeline.core.find_euler_jumps`)."""
    if ch.is_quat or ch.num_keys < 2 or not np.isfinite(ch.values).all():
        return np.empty(0)
    from . import core
    return ch.times[core.find_euler_jumps(ch.values, ch.order)]


def _curves(ch: RotationChannel) -> tuple[np.ndarray, list[str], str]:
    if ch.is_quat:
        return np.asarray(ch.values), ["x", "y", "z", "w"], "quaternion"
    return (np.degrees(ch.values), [f"{c}" for c in ch.order],
            f"Euler {ch.order} (deg)")


def select_channels(pairs: Sequence[tuple[RotationChannel, RotationChannel]],
                    targets: Sequence[str] | None = None, *,
                    max_channels: int = MAX_CHANNELS):
    """Pick the ``(before, after)`` pairs to draw.

    ``targets``: each is matched against a channel's target exactly, as a glob
    (``*Arm*``) or as a substring; every target must match something. Without targets the
    channels that changed come first, then the others, up to ``max_channels``."""
    pairs = list(pairs)
    if targets:
        chosen, seen = [], set()
        for pat in targets:
            hits = [i for i, (b, _) in enumerate(pairs)
                    if b.target == pat or fnmatch.fnmatchcase(b.target, pat) or pat in b.target]
            if not hits:
                known = ", ".join(b.target for b, _ in pairs[:8]) or "(none)"
                more = " ..." if len(pairs) > 8 else ""
                raise OptionError(f"no rotation channel matches {pat!r}; channels: {known}{more}")
            for i in hits:
                if i not in seen:
                    seen.add(i)
                    chosen.append(pairs[i])
        return chosen
    changed = [p for p in pairs if p[0] is not p[1]]
    same = [p for p in pairs if p[0] is p[1]]
    return (changed + same)[:max_channels]


def plot_channels(pairs: Sequence[tuple[RotationChannel, RotationChannel]], path, *,
                  title: str | None = None, dpi: int = 100) -> Path:
    """Draw ``(before, after)`` channel pairs into a PNG at ``path``; returns the path.

    The PNG is written atomically (a failure never leaves a partial file)."""
    Figure, FigureCanvasAgg = _require_matplotlib()
    pairs = list(pairs)
    if not pairs:
        raise OptionError("nothing to plot: no channels were selected")
    path = Path(path)
    n = len(pairs)
    fig = Figure(figsize=(12, 3.2 * n + (0.6 if title else 0)), dpi=dpi,
                 layout="constrained")
    FigureCanvasAgg(fig)
    if title:
        fig.suptitle(title, fontsize=11)
    axes = fig.subplots(n, 2, squeeze=False)
    for row, (before, after) in enumerate(pairs):
        ax_c, ax_s = axes[row]
        vb, names, ylabel = _curves(before)
        va, _, _ = _curves(after)
        step = before.interpolation == "STEP"
        draw = (lambda ax, *a, **k: ax.step(*a, where="post", **k)) if step else \
            (lambda ax, *a, **k: ax.plot(*a, **k))
        for k, name in enumerate(names):
            color = _COMPONENT_COLORS[k % len(_COMPONENT_COLORS)]
            draw(ax_c, before.times, vb[:, k], linestyle="--", color=color, alpha=0.45,
                 linewidth=1.0, marker="." if before.num_keys <= 60 else None,
                 label=None)
            draw(ax_c, after.times, va[:, k], linestyle="-", color=color, linewidth=1.4,
                 label=name)
        ax_c.plot([], [], linestyle="--", color="black", alpha=0.45, label="before")
        ax_c.set_ylabel(ylabel)
        ax_c.set_title(short_target(before.target), fontsize=9, loc="left")
        ax_c.grid(True, alpha=0.3)

        _, sb = angular_speed(before)
        _, sa = angular_speed(after)
        # one constant speed per key interval (what a linear player does), drawn as steps:
        # readable for 2-key channels too, where a line through interval midpoints is a dot
        if sb.size:
            ax_s.stairs(sb, before.times, linestyle="--", color="tab:orange", alpha=0.6,
                        label="before", baseline=None)
        if sa.size:
            ax_s.stairs(sa, after.times, linestyle="-", color="tab:purple", label="after",
                        baseline=None)
        ax_s.set_ylabel("angular speed (deg/s)")
        ax_s.grid(True, alpha=0.3)
        top = float(np.nanmax(np.concatenate([sb, sa, [0.0]])))
        typical = float(np.nanpercentile(sa, 95)) if sa.size and np.isfinite(sa).any() else 0.0
        if top > 20.0 * max(typical, 1.0):
            # spikes dwarf the cleaned curve: a symlog axis shows both
            ax_s.set_yscale("symlog", linthresh=max(1.0, typical))
            ax_s.set_ylim(0.0, 2.0 * top)
        else:
            ax_s.set_ylim(0.0, max(1.0, 1.1 * top))
            ax_s.ticklabel_format(axis="y", useOffset=False, style="plain")

        marks = flip_times(before) if before.is_quat else jump_times(before)
        kind = "sign flip" if before.is_quat else "Euler jump"
        for j, t in enumerate(marks):
            for ax in (ax_c, ax_s):
                ax.axvline(t, color="red", alpha=0.35, linewidth=1.0,
                           label=kind if (j == 0 and ax is ax_s) else None)
        if len(marks):
            ax_c.plot(marks, np.interp(marks, before.times, vb[:, 0]), "x", color="red",
                      markersize=7)
        summary = f"{before.num_keys} keys"
        if after.num_keys != before.num_keys:
            summary += f" -> {after.num_keys}"
        if len(marks):
            summary += f", {len(marks)} {kind}{'s' if len(marks) != 1 else ''}"
        ax_s.set_title(summary, fontsize=9, loc="left")
        ax_c.legend(fontsize=7, ncol=len(names) + 1, loc="upper right")
        ax_s.legend(fontsize=7, loc="upper right")
        if row == n - 1:
            ax_c.set_xlabel("time (s)")
            ax_s.set_xlabel("time (s)")

    from .io.atomic import atomic_outputs
    if not path.parent.is_dir() and str(path.parent):
        raise RotcleanIOError(f"output folder {str(path.parent)!r} does not exist", path=path)
    with atomic_outputs([path], overwrite=True) as (tmp,):
        fig.savefig(tmp, format="png")
    return path


def plot_file(src, dst, *, targets: Sequence[str] | None = None,
              max_channels: int = MAX_CHANNELS, overwrite: bool = False, options=None,
              **kwargs):
    """Read ``src``, clean it in memory with the given options (nothing is written back) and
    plot the selected channels before/after into the PNG ``dst``. Returns the
    :class:`~pipeline.report.FileReport` of the clean, its ``output`` set to ``dst``."""
    from .api import read, clean, options_from
    from .io.paths import check_output_free
    opts = options_from(options, **kwargs)
    _require_matplotlib()  # fail before reading a large file
    dst = Path(dst)
    if dst.suffix.lower() != ".png":
        raise OptionError(f"plot output must be a .png file, got {dst.name!r}", path=dst)
    check_output_free(dst, overwrite=overwrite)
    asset = read(src)
    before = list(asset.channels)
    if str(dst.parent):
        dst.parent.mkdir(parents=True, exist_ok=True)
    report = clean(asset, opts)
    report.input = str(src)
    # matrices (USD xformOp:transform) have no rotation curve to draw here
    pairs = [(b, a) for b, a in zip(before, asset.channels) if b.num_keys >= 1
             and b.representation != "matrix"]
    if not pairs:
        raise UnsupportedError(_nothing_to_plot(asset), path=src)
    try:
        pairs = select_channels(pairs, targets, max_channels=max_channels)
        plot_channels(pairs, dst, title=f"{Path(src).name}: before (dashed) / after (solid)")
    except OptionError as exc:
        raise exc.locate(path=src)
    report.output = str(dst)
    return report


def _nothing_to_plot(asset) -> str:
    """Why a file has no plottable channel, naming what was found."""
    found = [f"{short_target(c.target)} (no keys)" for c in asset.channels]
    found += [f"{short_target(w.target)} ({w.message.split(';')[0]})" for w in asset.warnings
              if w.code == "unsupported"]
    if not found:
        return "nothing to plot: the file has no animated rotation channels"
    more = f" and {len(found) - 6} more" if len(found) > 6 else ""
    return ("nothing to plot: no animated rotation channel rotclean can read; found "
            + ", ".join(found[:6]) + more)
