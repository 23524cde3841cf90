"""Dask worker preload for tests/test_cluster.py (``dask worker --preload THIS_FILE``).

Holds the atomic write of any output whose name contains ``HOLD``: right after its
temporary file is created, the worker writes ``$ROTCLEAN_TEST_FLAGS/started-<name>``
(its pid) and waits until ``$ROTCLEAN_TEST_FLAGS/release-<name>`` exists. The test kills
the worker (or presses Ctrl-C) while it is held: deterministic, no sleeps as
synchronisation. Files without ``HOLD`` in their name are not affected.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from pipeline.io import atomic

# Dask may import a preload file more than once in a process: wrap the original only
_temp_path_for = getattr(atomic.temp_path_for, "held_original", atomic.temp_path_for)
HOLD_LIMIT = 600.0  # a test that never releases fails by its own timeout, not by hanging


def _held_temp_path_for(dst):
    tmp = _temp_path_for(dst)
    flags = os.environ.get("ROTCLEAN_TEST_FLAGS")
    name = Path(dst).name
    if flags and "HOLD" in name:
        release = Path(flags) / f"release-{name}"
        if not release.exists():
            started = Path(flags) / f"started-{name}"
            part = started.with_name(started.name + ".part")
            part.write_text(f"{os.getpid()} {tmp}")
            os.replace(part, started)  # the test never reads half a line
            end = time.monotonic() + HOLD_LIMIT
            while not release.exists() and time.monotonic() < end:
                time.sleep(0.01)
    return tmp


_held_temp_path_for.held_original = _temp_path_for
atomic.temp_path_for = _held_temp_path_for
