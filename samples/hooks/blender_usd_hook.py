"""Blender add-on: clean rotations of every USD file Blender's USD exporter writes.

A ``bpy.types.USDHook`` (Blender 4.x): ``on_export(export_context)`` runs after the exporter
has authored the whole stage and immediately before it saves it; the hook cleans the stage
in memory with :func:`pipeline.clean_stage`, which authors only the rotation samples it
changes (sign flips of ``xformOp:orient`` and SkelAnimation ``rotations``, Euler wraps of
``xformOp:rotateXYZ``) and touches nothing else.

Install: Edit > Preferences > Add-ons > Install from Disk... this file (rotclean installed
into Blender's Python without usd-core, see the README), then enable
"Import-Export: rotclean USD export hook". A farm script::

    import addon_utils, bpy
    addon_utils.enable("blender_usd_hook", default_set=True)   # the file is in scripts/addons
    bpy.ops.wm.usd_export(filepath="shot.usdc")                 # saved already cleaned

One USD per process: the stage Blender hands to the hook comes from Blender's own USD build
(pxr 25.02 in Blender 4.5), so rotclean must run on that ``pxr``, never on usd-core's.
``register()`` imports it through :func:`pipeline.io.usd_version.import_pxr` (which puts
Blender's bundled ``pxr`` first on ``sys.path`` when ``bpy`` is a Python module, and checks
its version); Blender converts the stage to a Python object only when ``pxr`` is importable.
If that fails the hook is not registered and the reason is printed.

What it cleaned is printed to stdout (Blender's console, a farm job's log), one line per
export; an export rotclean cannot clean is reported and ``on_export`` returns False
(Blender then reports the hook as failed; the file is still written as exported).
"""
from __future__ import annotations

import logging
from pathlib import Path

try:  # inside Blender
    import bpy
except ImportError:  # outside Blender (tests, command line)
    bpy = None

import pipeline

bl_info = {
    "name": "rotclean USD export hook",
    "description": "Fix quaternion sign flips and Euler wraps in USD files written by Blender",
    "category": "Import-Export",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "File > Export > Universal Scene Description (runs automatically)",
}

log = logging.getLogger("rotclean.hooks.blender_usd")

#: clean options applied to every export (same keywords as ``pipeline.clean``)
OPTIONS: dict = {}


def _say(message: str) -> None:
    print(message, flush=True)


def clean_export_stage(stage, **options) -> "pipeline.FileReport":
    """Clean the rotations of the stage Blender is exporting (its edit target gets the
    cleaned samples); prints one line. Raises ``pipeline.RotcleanError``."""
    report = pipeline.clean_stage(stage, **{**OPTIONS, **options})
    s = report.summary
    name = stage.GetRootLayer().GetDisplayName() or "<stage>"
    line = (f"rotclean: {name}: {s['sign_flips_fixed']} sign flip(s) and "
            f"{s['euler_jumps_fixed']} Euler jump(s) fixed in {s['channels_changed']} of "
            f"{s['channels']} channel(s)")
    log.info(line)
    _say(line)
    for ch in report.channels:
        for w in ch.unfixable_warnings():
            _say(f"rotclean: warning: {w}")
    return report


def on_export(export_context) -> bool:
    """The body of ``RotcleanUSDHook.on_export``: True when the stage was cleaned."""
    try:
        clean_export_stage(export_context.get_stage())
    except pipeline.RotcleanError as exc:
        log.error("rotclean: %s", exc)
        _say(f"rotclean: error: {exc}")
        return False
    return True


def _hook_class(base):
    class RotcleanUSDHook(base):
        bl_idname = "rotclean_usd_hook"
        bl_label = "rotclean"
        bl_description = "Fix rotation sign flips and Euler wraps before the USD file is saved"

        @staticmethod
        def on_export(export_context):
            return on_export(export_context)

    return RotcleanUSDHook


_registered = None


def register():
    """Blender add-on protocol: register the USD hook (on Blender's own pxr)."""
    global _registered
    if bpy is None:
        raise RuntimeError("blender_usd_hook.register needs Blender's bpy; outside Blender "
                           "call pipeline.clean_stage(stage)")
    from pipeline.io.usd_version import import_pxr
    try:
        Usd = import_pxr()
    except pipeline.RotcleanError as exc:
        _say(f"rotclean: error: USD export hook not registered: {exc}")
        return
    cls = _hook_class(bpy.types.USDHook)
    bpy.utils.register_class(cls)
    _registered = cls
    v = Usd.GetVersion()
    _say(f"rotclean: USD export hook registered (pxr {v[1]}.{v[2]:02d} from "
         f"{Path(Usd.__file__).parents[2]})")


def unregister():
    global _registered
    if _registered is not None:
        bpy.utils.unregister_class(_registered)
        _registered = None
