"""Post-export hook for USD exporters: clean rotations before (or right after) the file is saved.

Three ways to wire it, from most to least integrated:

* **In memory, before save** (any exporter that hands you the ``Usd.Stage``)::

      from usd_export_hook import post_export
      report = post_export(stage)          # authors cleaned samples into stage's edit target
      stage.GetRootLayer().Save()

* **Maya (maya-usd)**: ``register()`` adds an export *chaser* named ``rotclean``; its
  ``PostExport`` runs on the stage maya-usd just wrote, before maya-usd saves it::

      import usd_export_hook; usd_export_hook.register()
      cmds.mayaUSDExport(file=path, chaser=["rotclean"])

* **On the written file** (Houdini ROP post-write script, a publish step, a farm job)::

      from usd_export_hook import post_export_file
      post_export_file(hou.pwd().parm("lopoutput").eval())     # cleans in place

Every function returns rotclean's :class:`~pipeline.report.FileReport` and raises
``pipeline.RotcleanError`` (one line naming the file and channel) on data that cannot be
cleaned, so a pipeline can fail the export instead of shipping it. Clean options are the
same keywords as ``pipeline.clean`` (``resample="bezier"``, ``fps=24``, ``euler_filter=False``,
...). Nothing here needs Maya or Houdini: the tests run every function on plain USD files.
"""
from __future__ import annotations

import logging
from pathlib import Path

import pipeline

log = logging.getLogger("rotclean.hooks.usd")

#: name under which ``register()`` registers the maya-usd export chaser
CHASER_NAME = "rotclean"


def post_export(stage, **options) -> "pipeline.FileReport":
    """Clean every rotation of an open ``Usd.Stage`` in memory (its current edit target gets
    the cleaned samples). Call it before saving the stage."""
    report = pipeline.clean_stage(stage, **options)
    _log(report)
    return report


def post_export_file(path, *, override=None, **options) -> "pipeline.FileReport":
    """Clean an exported USD file on disk: in place (the layer that holds the samples), or,
    with ``override="x_clean.usda"``, into a new layer that sublayers the export and holds
    only the cleaned opinions (the export itself stays byte-identical)."""
    if override is not None:
        report = pipeline.clean_file(path, override=override, overwrite=True, **options)
    else:
        report = pipeline.clean_file(path, in_place=True, **options)
    _log(report)
    return report


def gate(path, *, strict: bool = False) -> bool:
    """True when ``path`` needs no rotation fix (``rotclean check`` as a function)."""
    report = pipeline.check(path)
    return not (report.needs_fixing() or (strict and report.has_warnings()))


def _log(report) -> None:
    s = report.summary
    log.info("rotclean: %s: %d channel(s), %d changed, %d sign flip(s) and %d Euler jump(s) fixed",
             Path(report.input).name if report.input else "<stage>", s["channels"],
             s["channels_changed"], s["sign_flips_fixed"], s["euler_jumps_fixed"])
    for ch in report.channels:
        for w in ch.unfixable_warnings():
            log.warning("rotclean: %s", w)


# ---------------------------------------------------------------------------- maya-usd
def _chaser_class(base):
    class RotcleanExportChaser(base):
        """maya-usd export chaser: cleans the exported stage in ``PostExport``."""

        def __init__(self, factoryContext, *args, **kwargs):
            super().__init__(factoryContext, *args, **kwargs)
            self.stage = factoryContext.GetStage()

        def PostExport(self):  # noqa: N802 (maya-usd's name)
            try:
                post_export(self.stage)
            except pipeline.RotcleanError as exc:
                log.error("rotclean: %s", exc)
                return False  # maya-usd reports the export as failed
            finally:
                self.stage = None  # do not keep the stage alive
            return True

    return RotcleanExportChaser


def register(name: str = CHASER_NAME):
    """Register the export chaser with maya-usd (inside Maya); returns the chaser class."""
    import mayaUsd.lib as mayaUsdLib  # only available inside Maya
    cls = _chaser_class(mayaUsdLib.ExportChaser)
    mayaUsdLib.ExportChaser.Register(cls, name)
    return cls
