"""Worker processes for the costly channels of one big file (``clean --reduce`` of a
streamed glTF).

A batch of many files is spread over processes file by file (:mod:`pipeline.batch`); one big
file would still run on one core, and reducing 100 channels of 10^5 keys costs seconds.
While such a file is cleaned, its big channels are shared by this process (one at a time)
and worker processes (:func:`clean_channel` itself, so the channels and reports are the same
as in this process), the small ones cleaned here; results are taken in the channels' order,
so the output bytes and the report do not depend on the number of workers. ``N`` processes
are this one and ``N - 1`` workers: two busy processes on two cores, not three.

What travels is small (:func:`_ship`, :func:`_remote`): a channel whose keys lie in the
memory-mapped input goes as the names of its arrays (:mod:`pipeline.io.mapped`: the worker
maps the file itself; the key times shared by the channels are decoded once per worker),
and a reduction comes back as the indices of the keys kept and the fix's changes among them,
the channel being rebuilt here from this process's own keys (:func:`pipeline.reduce.take_keys`,
the same arrays bit for bit). Sending the arrays and the reduced channels instead cost about
0.5 s of CPU for 100 channels of 10^5 keys (pickling, pipes, fresh pages).

Off unless allowed: the CLI allows as many processes as the run has CPUs (``-j N``: N;
``-j 1``: none), an API caller with :func:`allowed`. Inside a batch's or a cluster's worker
process nothing is offloaded (the batch already uses the CPUs), and a file smaller than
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
import dataclasses
import threading

import numpy as np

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
_allowed = 1          # processes allowed by the innermost allowed() block
_depth = 0            # nesting of allowed() blocks (the pool ends with the outermost)
_pool = None          # the ProcessPoolExecutor, started at the first big channel
_active = 0           # processes of the file being cleaned (active() block), 0: one
#: this process's share: while the workers clean channels, one at a time is cleaned here
#: (by the thread that holds this lock), so ``N`` processes clean with ``N - 1`` workers
_HERE = threading.Lock()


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
    """Channels cleaned in this block by :func:`clean_channel` are shared by ``workers``
    processes: this one (one channel at a time, whichever thread calls first) and ``workers
    - 1`` worker processes (``workers <= 1``: all here). The workers are started now, in
    the calling thread."""
    global _active, _ship_mapped
    before = _active
    _active = workers if workers > 1 else 0
    _ship_mapped = True
    try:
        if _active:
            keep_freed_memory()          # (this process cleans its share in a thread)
            _start()
        yield
    finally:
        _active = before


def _noop() -> None:
    return None


def _start() -> None:
    """Start the pool's processes (by a no-op task): with ``fork`` they are forked here,
    while this thread is the only one (the first ``submit`` forks them all before it starts
    the pool's own thread). Not waited for: this process cleans its first channel meanwhile."""
    from concurrent.futures.process import BrokenProcessPool
    try:
        _executor().submit(_noop)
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
        _preload()   # once here, not once per forked worker at its first channel
        return multiprocessing.get_context("fork")
    if "forkserver" in methods:
        from multiprocessing import forkserver
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))  # (no effect if already running)
        forkserver.ensure_running()
        return ctx
    return multiprocessing.get_context("spawn")


def _preload() -> None:
    """Import :data:`PRELOAD` (but ``__main__``) here: the reducer's modules are imported
    lazily, and a forked worker would otherwise import them itself (about 80 ms each)."""
    import importlib
    for name in PRELOAD:
        if name != "__main__":
            importlib.import_module(name)


def _usd_loaded() -> bool:
    import sys
    return any(m == "pxr" or m.startswith("pxr.") for m in list(sys.modules))


def _executor():
    global _pool
    with _LOCK:
        if _pool is None:
            from concurrent.futures import ProcessPoolExecutor
            _pool = ProcessPoolExecutor(max_workers=max(1, _active - 1), mp_context=_context(),
                                        initializer=_init_worker)
        return _pool


#: glibc malloc settings of a worker (mallopt parameter, value): arrays up to 64 MB come
#: from the heap and up to 256 MB of free heap is kept, so a track's temporaries reuse the
#: previous track's pages instead of new zeroed ones (about 1,400 page faults and 4-6 ms of
#: 40 ms per 10^5-key reduction); a worker's memory stays at its largest channel's need
_MALLOPT = ((-3, 64 << 20), (-1, 256 << 20))        # M_MMAP_THRESHOLD, M_TRIM_THRESHOLD


_kept_freed = False


def keep_freed_memory() -> bool:
    """Apply :data:`_MALLOPT` to this process (once; glibc only): True when it is in force.
    Workers do it at their start; the calling process when it cleans its own share of a big
    file's channels (:func:`active`): that share runs in a thread, whose glibc arena would
    otherwise map and unmap each large temporary (measured: 38-44 ms per 10^5-key channel
    there instead of 30-32)."""
    global _kept_freed
    if not _kept_freed:
        try:
            import ctypes
            libc = ctypes.CDLL(None)
            _kept_freed = all(libc.mallopt(param, value) == 1 for param, value in _MALLOPT)
        except (OSError, AttributeError):        # not glibc: the defaults
            pass
    return _kept_freed


def _init_worker() -> None:
    from .batch import _ignore_sigint
    _ignore_sigint()
    keep_freed_memory()


def shutdown() -> None:
    """Stop the worker processes (if any)."""
    global _pool
    with _LOCK:
        pool, _pool = _pool, None
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)


#: fields of a channel that hold arrays (sent by name when they lie in a mapped input)
_ARRAYS = ("times", "values", "in_tangents", "out_tangents")
_ship_mapped = True   # False once a worker could not map an input again (then arrays travel)


def _ship(ch):
    """What travels to a worker for ``ch``: its fields, each array that lies in a mapped
    input file (or its key times decoded from one) as its name (:mod:`pipeline.io.mapped`:
    the worker maps the file itself; no copy of the keys goes through the pipe)."""
    from .io import mapped
    f = {k.name: getattr(ch, k.name) for k in dataclasses.fields(ch)}
    f["meta"] = dict(ch.meta)
    named = {}
    if _ship_mapped:
        for name in _ARRAYS:
            d = mapped.describe(f[name])
            if d is not None:
                named[name], f[name] = d, None
    return f, named


def _unship(shipped):
    from .io import mapped
    from .model import _rebuild
    f, named = shipped
    for name, d in named.items():
        f[name] = mapped.load(d)
    return _rebuild(f)


def _remote(shipped, options, default_fps, patch=False):
    """:func:`pipeline.clean.clean_channel` in a worker, its result in the fewest bytes the
    caller rebuilds it from with its own channel ``ch`` (:func:`_rebuilt`): ``None`` for
    ``ch`` itself, ``("patch", rows, keys)`` for a :class:`~pipeline.model.KeyPatch` of it,
    ``("take", kept, at, keys)`` for a reduction that keeps the keys ``kept`` of the fixed
    ``ch`` (:func:`pipeline.reduce.take_keys`; ``at``, ``keys``: the kept keys the fix
    changed, positions in ``kept`` and new values), else the new channel.
    ``("stale", None)``: the input could not be mapped again (the caller cleans ``ch``)."""
    from .clean import clean_channel, reduce_parts
    from .io import mapped
    from .model import KeyPatch
    try:
        ch = _unship(shipped)
    except mapped.StaleFile:
        return "stale", None
    fix = kept = None
    if options.reduce is None:
        new, report = clean_channel(ch, options, default_fps=default_fps, patch=patch)
    else:
        new, report, fix, kept = reduce_parts(ch, options, default_fps=default_fps,
                                              build=False)
    _release(ch, shipped[1])
    if new is ch:
        return None, report
    if isinstance(new, KeyPatch):
        return ("patch", new.rows, new.keys), report
    if kept is None:
        return new, report
    if not (fix is ch or (isinstance(fix, KeyPatch) and fix.source is ch)):
        from .reduce import take_keys         # (a fix that is not a patch: its new keys)
        return take_keys(fix, kept), report
    sent = kept.astype(np.int32) if ch.num_keys <= np.iinfo(np.int32).max else kept
    if fix is ch:
        return ("take", sent, None, None), report
    from .reduce import patched_kept              # the fixed rows among the kept ones
    return ("take", sent, *patched_kept(kept, fix)), report


#: a worker drops the resident pages of the inputs it mapped after about this many bytes
_RELEASE_EVERY = 32 << 20
_loaded = 0


def _release(ch, named) -> None:
    global _loaded
    from .io import mapped
    _loaded += sum(getattr(ch, name).nbytes for name, d in named.items() if d[0] == "view")
    if _loaded >= _RELEASE_EVERY:
        _loaded = 0
        mapped.release()


def _rebuilt(ch, new):
    """The result :func:`_remote` sent, rebuilt with the caller's own ``ch``."""
    if new is None:
        return ch
    if isinstance(new, tuple):
        if new[0] == "patch":
            from .model import KeyPatch
            return KeyPatch(ch, new[1], new[2])
        from .reduce import take_keys
        return take_keys(ch, new[1], new[2], new[3])
    return new


def clean_channel(ch, options, *, default_fps=None, patch=False):
    """:func:`pipeline.clean.clean_channel`, in a worker process when an :func:`active`
    block is on and ``ch`` is big; same result either way."""
    global _active, _ship_mapped
    from .clean import clean_channel as clean
    if not _active or ch.num_keys < MIN_KEYS:
        return clean(ch, options, default_fps=default_fps, patch=patch)
    if _HERE.acquire(blocking=False):       # this process's share of the channels
        try:
            return clean(ch, options, default_fps=default_fps, patch=patch)
        finally:
            _HERE.release()
    from concurrent.futures.process import BrokenProcessPool
    try:
        new, report = _executor().submit(_remote, _ship(ch), options, default_fps,
                                         patch).result()
    except BrokenProcessPool:
        _active = 0              # a worker died: this channel and the next ones here
        shutdown()
        return clean(ch, options, default_fps=default_fps, patch=patch)
    if isinstance(new, str):     # "stale": the worker could not map the input: arrays travel
        _ship_mapped = False
        return clean(ch, options, default_fps=default_fps, patch=patch)
    return _rebuilt(ch, new), report
