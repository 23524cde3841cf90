"""Blender add-on: clean rotations of every glTF the built-in glTF exporter writes.

Install: Edit > Preferences > Add-ons > Install... this file (rotclean must be importable
by Blender's Python: ``<blender>/python/bin/python -m pip install rotclean``), then enable
"Import-Export: rotclean glTF post-export".

How it hooks in. Blender's glTF exporter (glTF-Blender-IO, ``io_scene_gltf2``) looks in every
enabled add-on module for a function ``glTF2_post_export_callback(export_settings)`` and calls
it at the end of the export. In glTF-Blender-IO's ``blender/exp/export.py`` that call comes
*after* the document is gathered but *before* the file is written (``save()`` runs the post
callbacks, then ``__write_file``), so the callback cannot edit the file yet. It records
``export_settings["gltf_filepath"]`` and registers a ``bpy.app.timers`` callback, which
Blender runs once the export operator has returned and the file is on disk; that callback
cleans the file in place with :func:`clean_exported_file`.

Background exports (``blender -b -P script.py``) have no event loop, so timers may not run
before Blender exits: there, call :func:`clean_exported_file` yourself after
``bpy.ops.export_scene.gltf(filepath=...)`` (or run ``rotclean clean --in-place`` on the
output). Exporters that build a ``pygltflib.GLTF2`` in memory can call
:func:`clean_document` before saving instead.

Nothing here needs Blender to run: the tests call every function with a stand-in ``bpy``.
"""
from __future__ import annotations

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


def clean_exported_file(path, **options) -> "pipeline.FileReport":
    """Clean a written ``.gltf``/``.glb`` in place; returns rotclean's report."""
    report = pipeline.clean_file(path, in_place=True, **{**OPTIONS, **options})
    s = report.summary
    log.info("rotclean: %s: %d sign flip(s) fixed in %d of %d channel(s)", Path(path).name,
             s["sign_flips_fixed"], s["channels_changed"], s["channels"])
    for ch in report.channels:
        for w in ch.unfixable_warnings():
            log.warning("rotclean: %s", w)
    return report


def clean_document(gltf, **options) -> "pipeline.FileReport":
    """Clean a ``pygltflib.GLTF2`` in memory (for exporters built on pygltflib)."""
    return pipeline.clean_gltf(gltf, **{**OPTIONS, **options})


def _deferred_clean(path: str, started_mtime: float | None, deadline: float, clock):
    """Timer body: clean ``path`` once the exporter has (re)written it. Returns the delay
    until the next try, or None when done (the ``bpy.app.timers`` protocol)."""
    try:
        mtime = os.stat(path).st_mtime
    except OSError:
        mtime = None
    written = mtime is not None and (started_mtime is None or mtime != started_mtime)
    if not written:
        if clock() < deadline:
            return _POLL
        log.error("rotclean: %s was not written; nothing cleaned", path)
        return None
    try:
        clean_exported_file(path)
    except pipeline.RotcleanError as exc:
        log.error("rotclean: %s", exc)
    return None


def glTF2_post_export_callback(export_settings):  # noqa: N802 (name fixed by the exporter)
    """Called by Blender's glTF exporter; schedules the clean of the file it is writing."""
    import time
    path = export_settings.get("gltf_filepath")
    if not path:
        return
    try:
        before = os.stat(path).st_mtime  # an older export at the same path
    except OSError:
        before = None
    job = functools.partial(_deferred_clean, str(path), before,
                            time.monotonic() + WAIT_FOR_FILE, time.monotonic)
    if bpy is None:
        raise RuntimeError("glTF2_post_export_callback needs Blender's bpy; outside Blender "
                           "call clean_exported_file(path)")
    bpy.app.timers.register(job, first_interval=0.0)


def register():  # Blender add-on protocol; the exporter finds the callback by name
    pass


def unregister():
    pass
