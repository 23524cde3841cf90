"""Worker processes for the costly channels of one big file (``clean --reduce`` of a
streamed glTF).

A batch of many files is spread over processes file by file (:mod:`pipeline.batch`); one big
file would still run on one core, and reducing 100 channels of 10^5 keys costs seconds.
While such a file is cleaned, its big channels are cleaned in worker processes
(:func:`clean_channel` itself, so the channels and reports are the same as in this process)
and the others here; results are taken in the channels' order, so the output bytes and the
report do not depend on the number of workers.

Off unless allowed: the CLI allows as many workers as the run has CPUs (``-j N``: N; ``-j 1``:
none), an API caller with :func:`allowed`. Inside a batch's or a cluster's worker process
nothing is offloaded (the batch already uses the CPUs), and a file smaller than
:data:`MIN_FILE_BYTES` or not reduced runs in this process (the pool's start-up would cost
more than it saves). Resampling is not offloaded: it costs about 7 ms per 10^5-key channel,
and sending the channel to a worker and its samples back costs as much (measured:
``--resample bezier --fps 60`` of 100 such channels took 1.37 s with 2 workers, 1.26 s in
one process).

The pool starts with the first big file (forked from this process when that is safe, see
:func:`_context`) and lives until the outermost :func:`allowed` block ends. If a worker dies
(killed, out of memory), the channel it had and every later one are cleaned here.
"""
from __future__ import annotations

import contextlib
import threading

__all__ = ["allowed", "workers_for", "active", "clean_channel"]

#: a channel is sent to a worker from this many keys (below it, the transfer is a large
#: part of the work)
MIN_KEYS = 20_000
#: files smaller than this are cleaned in one process
MIN_FILE_BYTES = 8 << 20
#: what the forkserver imports once for all workers (``__main__``: the program's main module,
#: which each worker would import again otherwise)
PRELOAD = ("__main__", "numpy", "pipeline.clean", "pipeline.reduce",
           "pipeline.core.reduce_slerp")

_LOCK = threading.Lock()
_allowed = 1          # workers allowed by the innermost allowed() block
_depth = 0            # nesting of allowed() blocks (the pool ends with the outermost)
_pool = None          # the ProcessPoolExecutor, started at the first big channel
_active = 0           # workers of the file being cleaned (active() block), 0: none


@contextlib.contextmanager
def allowed(workers: int):
    """Within this block a big file may use ``workers`` processes (1: none); the pool is
    shut down when the outermost block ends."""
    global _allowed, _depth
    with _LOCK:
        before = _allowed
        _allowed = max(1, int(workers))
        _depth += 1
    try:
        yield
    finally:
        with _LOCK:
            _allowed = before
            _depth -= 1
            last = _depth == 0
        if last:
            shutdown()


def _in_worker() -> bool:
    """True in a process started by multiprocessing (a batch or cluster worker)."""
    import multiprocessing
    return multiprocessing.parent_process() is not None


def workers_for(file_bytes: int | None, options) -> int:
    """Processes to clean a file of ``file_bytes`` with ``options``: 1 (this one) unless
    the run allows more, the file is big and it is reduced."""
    if _allowed <= 1 or not file_bytes or file_bytes < MIN_FILE_BYTES:
        return 1
    if options.reduce is None:
        return 1
    if _in_worker():
        return 1
    return _allowed


@contextlib.contextmanager
def active(workers: int):
    """Channels cleaned in this block by :func:`clean_channel` go to ``workers`` processes
    (``workers <= 1``: all here). The workers are started now, in the calling thread."""
    global _active
    before = _active
    _active = workers if workers > 1 else 0
    try:
        if _active:
            _start()
        yield
    finally:
        _active = before


def _noop() -> None:
    return None


def _start() -> None:
    """Start the pool's processes (a no-op task each way): with ``fork`` they are forked
    here, while this thread is the only one."""
    from concurrent.futures.process import BrokenProcessPool
    try:
        _executor().submit(_noop).result()
    except BrokenProcessPool:
        global _active
        _active = 0


def _context():
    """How workers start. ``fork`` when it is safe: this process runs no other thread and
    has not loaded USD (whose libraries keep threads and locks a fork would copy held); the
    workers then have everything imported at once (a forkserver first imports numpy and
    the clean path itself, about 0.25 s before the first channel). Else the forkserver
    (imports :data:`PRELOAD` once), else ``spawn``."""
    import multiprocessing
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1 and not _usd_loaded():
        return multiprocessing.get_context("fork")
    if "forkserver" in methods:
        from multiprocessing import forkserver
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))  # (no effect if already running)
        forkserver.ensure_running()
        return ctx
    return multiprocessing.get_context("spawn")


def _usd_loaded() -> bool:
    import sys
    return any(m == "pxr" or m.startswith("pxr.") for m in list(sys.modules))


def _executor():
    global _pool
    with _LOCK:
        if _pool is None:
            from concurrent.futures import ProcessPoolExecutor
            _pool = ProcessPoolExecutor(max_workers=_active, mp_context=_context(),
                                        initializer=_init_worker)
        return _pool


#: glibc malloc settings of a worker (mallopt parameter, value): arrays up to 64 MB come
#: from the heap and up to 256 MB of free heap is kept, so a track's temporaries reuse the
#: previous track's pages instead of new zeroed ones (about 1,400 page faults and 4-6 ms of
#: 40 ms per 10^5-key reduction); a worker's memory stays at its largest channel's need
_MALLOPT = ((-3, 64 << 20), (-1, 256 << 20))        # M_MMAP_THRESHOLD, M_TRIM_THRESHOLD


def _init_worker() -> None:
    from .batch import _ignore_sigint
    _ignore_sigint()
    try:
        import ctypes
        libc = ctypes.CDLL(None)
        for param, value in _MALLOPT:
            libc.mallopt(param, value)
    except (OSError, AttributeError):        # not glibc: the defaults
        pass


def shutdown() -> None:
    """Stop the worker processes (if any)."""
    global _pool
    with _LOCK:
        pool, _pool = _pool, None
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)


def _remote(ch, options, default_fps, patch=False):
    """:func:`pipeline.clean.clean_channel` in a worker: ``None`` for an unchanged channel
    (the caller's own object then stands for it, as ``clean_channel`` returns ``ch``), and
    a :class:`~pipeline.model.KeyPatch` as its rows and keys (its source is the caller's)."""
    from .clean import clean_channel as clean
    from .model import KeyPatch
    new, report = clean(ch, options, default_fps=default_fps, patch=patch)
    if new is ch:
        return None, report
    if isinstance(new, KeyPatch):
        return ("patch", new.rows, new.keys), report
    return new, report


def clean_channel(ch, options, *, default_fps=None, patch=False):
    """:func:`pipeline.clean.clean_channel`, in a worker process when an :func:`active`
    block is on and ``ch`` is big; same result either way."""
    global _active
    from .clean import clean_channel as clean
    if not _active or ch.num_keys < MIN_KEYS:
        return clean(ch, options, default_fps=default_fps, patch=patch)
    from concurrent.futures.process import BrokenProcessPool
    try:
        new, report = _executor().submit(_remote, ch, options, default_fps, patch).result()
    except BrokenProcessPool:
        _active = 0              # a worker died: this channel and the next ones here
        shutdown()
        return clean(ch, options, default_fps=default_fps, patch=patch)
    if new is None:
        return ch, report
    if isinstance(new, tuple):
        from .model import KeyPatch
        return KeyPatch(ch, new[1], new[2]), report
    return new, report
