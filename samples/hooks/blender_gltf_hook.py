"""Blender add-on: clean rotations of every glTF the built-in glTF exporter writes.

Blender's glTF exporter writes every quaternion with w >= 0, so any rotation that crosses
180 degrees gets a sign flip in the file (Blender's own importer hides it; other players do
not). This add-on cleans each exported ``.glb``/``.gltf`` in place right after it is written.

Install: Edit > Preferences > Add-ons > Install from Disk... this file (rotclean must be
importable by Blender's Python without usd-core, see the README), then enable
"Import-Export: rotclean glTF post-export". A farm script enables it the same way the
exporter looks for it, through the preferences (importing the module and calling
``register()`` is not enough: the exporter only looks at ``bpy.context.preferences.addons``)::

    import addon_utils, bpy
    addon_utils.enable("blender_gltf_hook", default_set=True)   # the file is in scripts/addons
    bpy.ops.export_scene.gltf(filepath="shot.glb")               # cleaned before this returns

How it hooks in. glTF-Blender-IO (``io_scene_gltf2``) looks in every enabled add-on module for

* ``glTF2ExportUserExtension``: its ``post_export_hook(export_settings)`` runs inside the
  export operator *after* the file is written (Blender 4.x), in the UI and in background mode
  alike. That is where the file is cleaned, so the operator returns a clean file.
* ``glTF2_post_export_callback(export_settings)``: called *before* the file is written
  (``save()`` runs the post callbacks, then ``__write_file``). With an exporter that calls the
  post-export hook it does nothing; with an older one it records the path and cleans it
  later: in the UI with a ``bpy.app.timers`` job once the file is on disk, in background
  mode (``blender -b``, ``bpy`` as a module), where timers never fire and a pending timer can
  hang the process at exit (bpy 4.5.17), at interpreter exit (``atexit``).

What it cleaned is printed to stdout (Blender's console; the terminal of a farm job), one
line per file. :func:`clean_exported_file` cleans any written file, :func:`clean_document` a
``pygltflib.GLTF2`` in memory.
"""
from __future__ import annotations

import atexit
import functools
import logging
import os
from pathlib import Path

try:  # inside Blender
    import bpy
except ImportError:  # outside Blender (tests, command line)
    bpy = None

import pipeline

bl_info = {
    "name": "rotclean glTF post-export",
    "description": "Fix quaternion sign flips in glTF files written by the glTF exporter",
    "category": "Import-Export",
    "version": (0, 1, 0),
    "blender": (3, 6, 0),
    "location": "File > Export > glTF 2.0 (runs automatically)",
}

log = logging.getLogger("rotclean.hooks.gltf")

#: clean options applied to every export (same keywords as ``pipeline.clean``)
OPTIONS: dict = {}
#: how long the deferred callback waits for the exporter to write the file (seconds)
WAIT_FOR_FILE = 30.0
_POLL = 0.1
#: files recorded by the post-export callback (older exporters): path -> mtime before export
_PENDING: dict[str, float | None] = {}
_ATEXIT_REGISTERED = False


def _say(message: str) -> None:
    """Blender shows stdout in its console at the default level (logging.INFO it does not)."""
    print(message, flush=True)


def clean_exported_file(path, **options) -> "pipeline.FileReport":
    """Clean a written ``.gltf``/``.glb`` in place; returns rotclean's report."""
    report = pipeline.clean_file(path, in_place=True, **{**OPTIONS, **options})
    s = report.summary
    line = (f"rotclean: {Path(path).name}: {s['sign_flips_fixed']} sign flip(s) fixed in "
            f"{s['channels_changed']} of {s['channels']} channel(s)")
    log.info(line)
    _say(line)
    for ch in report.channels:
        for w in ch.unfixable_warnings():
            log.warning("rotclean: %s", w)
            _say(f"rotclean: warning: {w}")
    return report


def _clean_reporting(path) -> None:
    """Clean ``path``; a file rotclean cannot clean is reported, never raised into Blender."""
    _PENDING.pop(str(path), None)
    try:
        clean_exported_file(path)
    except pipeline.RotcleanError as exc:
        log.error("rotclean: %s", exc)
        _say(f"rotclean: error: {exc}")


def clean_document(gltf, **options) -> "pipeline.FileReport":
    """Clean a ``pygltflib.GLTF2`` in memory (for exporters built on pygltflib)."""
    return pipeline.clean_gltf(gltf, **{**OPTIONS, **options})


def _deferred_clean(path: str, started_mtime: float | None, deadline: float, clock):
    """Timer body: clean ``path`` once the exporter has (re)written it. Returns the delay
    until the next try, or None when done (the ``bpy.app.timers`` protocol)."""
    if not _written(path, started_mtime):
        if clock() < deadline:
            return _POLL
        _PENDING.pop(path, None)
        log.error("rotclean: %s was not written; nothing cleaned", path)
        _say(f"rotclean: error: {path} was not written; nothing cleaned")
        return None
    _clean_reporting(path)
    return None


def _written(path: str, started_mtime: float | None) -> bool:
    try:
        mtime = os.stat(path).st_mtime
    except OSError:
        return False
    return started_mtime is None or mtime != started_mtime


def clean_pending_at_exit() -> list[str]:
    """``atexit`` body (background mode, older exporters): clean every recorded export that
    was written; returns the paths cleaned."""
    done = []
    for path, started in list(_PENDING.items()):
        if _written(path, started):
            _clean_reporting(path)
            done.append(path)
        else:
            _PENDING.pop(path, None)
            _say(f"rotclean: error: {path} was not written; nothing cleaned")
    return done


class glTF2ExportUserExtension:  # noqa: N801 (name fixed by the exporter)
    """glTF-Blender-IO user extension: ``post_export_hook`` runs inside the export operator
    after the file is written, so the file is cleaned before the operator returns."""

    def pre_export_hook(self, export_settings):
        # this exporter calls post_export_hook: the callback below has nothing to schedule
        export_settings["rotclean_post_export_hook"] = True

    def post_export_hook(self, export_settings):
        path = export_settings.get("gltf_filepath")
        if path and os.path.exists(path):
            _clean_reporting(path)


def glTF2_post_export_callback(export_settings):  # noqa: N802 (name fixed by the exporter)
    """Called by Blender's glTF exporter before it writes the file. With an exporter that
    calls ``post_export_hook`` (see :class:`glTF2ExportUserExtension`) there is nothing to
    do; otherwise the path is recorded and cleaned once written: by a timer in the UI, at
    interpreter exit in background mode (no timers run there)."""
    import time
    global _ATEXIT_REGISTERED
    path = export_settings.get("gltf_filepath")
    if not path or export_settings.get("rotclean_post_export_hook"):
        return
    if bpy is None:
        raise RuntimeError("glTF2_post_export_callback needs Blender's bpy; outside Blender "
                           "call clean_exported_file(path)")
    path = str(path)
    try:
        before = os.stat(path).st_mtime  # an older export at the same path
    except OSError:
        before = None
    _PENDING[path] = before
    if getattr(bpy.app, "background", False):
        if not _ATEXIT_REGISTERED:
            atexit.register(clean_pending_at_exit)
            _ATEXIT_REGISTERED = True
        _say(f"rotclean: {Path(path).name} will be cleaned when Blender exits "
             f"(this exporter has no post_export_hook)")
        return
    job = functools.partial(_deferred_clean, path, before,
                            time.monotonic() + WAIT_FOR_FILE, time.monotonic)
    bpy.app.timers.register(job, first_interval=0.0)


def register():  # Blender add-on protocol; the exporter finds the hooks by name on the
    pass           # module of every add-on enabled in the preferences


def unregister():
    pass
