"""Which ``pxr`` rotclean runs on, and whether it is new enough.

A DCC ships its own USD build: the ``bpy`` 4.5 wheel carries pxr 25.02 inside the package
(``bpy/4.5/python/lib/python3.11/site-packages/pxr``), Maya (maya-usd) and Houdini do the same.
Two USD builds in one process are unsafe (the stage an exporter hands to a hook comes from the
DCC's build), so inside a DCC rotclean must import the DCC's ``pxr``:

* :func:`import_pxr` puts Blender's bundled ``pxr`` first on ``sys.path`` when ``bpy`` is
  already imported (``bpy`` as a Python module does not put it there itself; the Blender
  application does), then imports ``pxr`` and checks its version against
  :data:`OLDEST_SUPPORTED`, raising a one-line :class:`~pipeline.errors.MissingDependencyError`
  that names both versions. If another ``pxr`` is already imported in a Blender process, it
  says so instead of mixing builds.
* :func:`spline_source` / :func:`has` / :func:`require`: USD splines are evaluated from
  25.05 on (``Usd.ResolveInfoSourceSpline``, ``Get`` at a time); 25.02 parses them and
  answers ``Usd.Attribute.HasSpline`` (the reader still reports them as ``unsupported``) but
  ``Get`` returns None. :func:`require` raises an :class:`~pipeline.errors.UnsupportedError`
  naming the feature, the version it needs and the version in use.
* :func:`diagnostic_trap`: ``Tf.DiagnosticTrap`` where it exists; on older USD a stand-in
  on ``Tf.Error.Mark`` that traps errors (USD warnings then reach stderr).

The USD format module calls :func:`import_pxr` before its own ``from pxr import ...``.
"""
from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

from ..errors import MissingDependencyError, UnsupportedError

#: oldest USD rotclean supports: Blender 4.5's bundled build
OLDEST_SUPPORTED = (0, 25, 2)
#: features that need a newer USD than the oldest supported: name -> (first version, test)
NEWER_FEATURES = {
    "splines": ((0, 25, 5), lambda Usd: hasattr(Usd, "ResolveInfoSourceSpline")),
}
# Tf.DiagnosticTrap (USD warnings kept off stderr) is missing in 25.02 too: see diagnostic_trap


def version_str(v) -> str:
    """``(0, 25, 2)`` -> ``"25.02"`` (USD's own spelling)."""
    return f"{v[1]}.{v[2]:02d}"


def blender_pxr_dir() -> Path | None:
    """The ``site-packages`` folder holding Blender's bundled ``pxr``, when ``bpy`` is loaded
    and bundles one (``bpy`` wheel or the Blender application); else None."""
    bpy = sys.modules.get("bpy")
    if bpy is None:
        return None
    try:
        local = bpy.utils.resource_path("LOCAL")
    except Exception:  # a stand-in bpy (tests) or a build without resources
        return None
    py = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    for site in (Path(local) / "python" / "lib" / py / "site-packages",
                 Path(local) / "python" / "lib" / "site-packages"):          # Windows layout
        if (site / "pxr" / "__init__.py").is_file():
            return site
    return None


def _within(path, folder: Path) -> bool:
    try:
        return Path(os.path.realpath(path)).is_relative_to(os.path.realpath(folder))
    except (TypeError, ValueError):
        return False


def import_pxr():
    """Import the ``pxr`` rotclean must use in this process and check its version; returns
    the ``pxr.Usd`` module. Raises :class:`MissingDependencyError` (one line) when there is
    no ``pxr``, when it is older than :data:`OLDEST_SUPPORTED`, or when a ``pxr`` other than
    Blender's own is already imported in a Blender process."""
    bundled = blender_pxr_dir()
    if bundled is not None:
        loaded = sys.modules.get("pxr")
        if loaded is not None and not _within(loaded.__file__, bundled):
            raise MissingDependencyError(
                f"two USD builds in one process: pxr is already imported from "
                f"{Path(loaded.__file__).parent}, but Blender bundles its own in {bundled}; "
                f"install rotclean without usd-core inside Blender "
                f"(pip install --no-deps rotclean)")
        if str(bundled) not in sys.path:
            sys.path.insert(0, str(bundled))
    try:
        Usd = importlib.import_module("pxr.Usd")
    except ImportError as exc:
        raise MissingDependencyError(
            f"reading USD files needs pxr (USD {version_str(OLDEST_SUPPORTED)} or newer): "
            f"pip install usd-core, or run inside a DCC that bundles USD ({exc})") from exc
    check_version(tuple(Usd.GetVersion()), where=Path(Usd.__file__).parent.parent)
    return Usd


def check_version(version, *, where=None) -> None:
    """Raise :class:`MissingDependencyError` when ``version`` (``Usd.GetVersion()``) is older
    than :data:`OLDEST_SUPPORTED`."""
    if tuple(version) < OLDEST_SUPPORTED:
        at = f" from {where}" if where else ""
        raise MissingDependencyError(
            f"pxr{at} is USD {version_str(version)}; rotclean needs USD "
            f"{version_str(OLDEST_SUPPORTED)} or newer (pip install -U usd-core, or a newer DCC)")


def has(feature: str, Usd=None) -> bool:
    """Whether the imported ``pxr`` has ``feature`` (a key of :data:`NEWER_FEATURES`)."""
    if Usd is None:
        Usd = importlib.import_module("pxr.Usd")
    return bool(NEWER_FEATURES[feature][1](Usd))


def require(feature: str, *, path=None, target=None, Usd=None) -> None:
    """Raise :class:`UnsupportedError` when the imported ``pxr`` lacks ``feature``, naming the
    feature, the version it needs and the version in use."""
    if Usd is None:
        Usd = importlib.import_module("pxr.Usd")
    first, _ = NEWER_FEATURES[feature]
    if not has(feature, Usd):
        raise UnsupportedError(
            f"USD {feature} need USD {version_str(first)} or newer; this pxr is USD "
            f"{version_str(Usd.GetVersion())}", path=path, target=target)


def spline_source(Usd=None):
    """``Usd.ResolveInfoSourceSpline``, or None on a USD without splines."""
    if Usd is None:
        Usd = importlib.import_module("pxr.Usd")
    return getattr(Usd, "ResolveInfoSourceSpline", None)


class _MarkTrap:
    """``Tf.DiagnosticTrap``'s interface on ``Tf.Error.Mark`` (USD 25.02): errors posted
    inside the block are collected and cleared; warnings cannot be trapped there."""

    def __init__(self, Tf):
        self._mark = Tf.Error.Mark()

    def __enter__(self):
        self._mark.SetMark()
        return self

    def __exit__(self, *exc):
        return False

    def GetErrors(self):  # noqa: N802 (Tf's names)
        return list(self._mark.GetErrors())

    def GetWarnings(self):  # noqa: N802
        return []

    def Clear(self):  # noqa: N802
        self._mark.Clear()


def diagnostic_trap(Tf=None):
    """A ``Tf.DiagnosticTrap()``, or :class:`_MarkTrap` on a USD without it."""
    if Tf is None:
        Tf = importlib.import_module("pxr.Tf")
    trap = getattr(Tf, "DiagnosticTrap", None)
    return trap() if trap is not None else _MarkTrap(Tf)
