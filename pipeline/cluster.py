"""Batches on Dask distributed: ``--scheduler tcp://HOST:PORT`` or ``--scheduler local[:N]``.

The files of a batch are found and mapped to outputs on the client exactly as for a local
run (:func:`pipeline.batch.plan`), then cleaned or inspected on the cluster's workers by the
very functions the local pool runs (:func:`pipeline.batch._clean_one`,
:func:`pipeline.batch._inspect_one`), so reports and output bytes equal ``-j 1``.

* Inputs travel as absolute paths, never as bytes: the workers must see the client's files
  (inputs and output folders) at the same paths, i.e. on shared storage. Reports name the
  paths as the user gave them. A worker that cannot read an input the client saw reports a
  one-line error naming the worker address and the path; the batch goes on.
* Small files are grouped into tasks of several files (``files_per_task``; automatic by
  default: guided sizes, see :func:`chunk`) so the scheduler's per-task cost stays small
  next to the work; a file above :data:`BYTES_PER_TASK` is always a task of its own, and
  runs first. Reports stream back per task (``on_result`` is called as each file's report
  arrives) and are yielded in input order.
* ``local[:N]``: :func:`prepare` starts the LocalCluster while the batch is planned; its
  workers are forks of a forkserver that imported Dask and the clean path once.
* A worker killed in the middle of a task: the scheduler runs the task again on another
  worker (Dask reschedules tasks of a lost worker up to ``distributed.scheduler.allowed-
  failures`` times, default 3; ``retries=`` covers a task that raised). Outputs are atomic
  (``pipeline.io.atomic``), so a destination holds the complete old file, the complete new
  one, or nothing. The rerun may find outputs the dead attempt had already renamed into
  place: outputs that did not exist when the batch started are then replaced (same bytes),
  not refused. Temporary files a dead worker leaves next to the outputs carry the batch's
  tag (``pipeline.io.atomic.temp_tag``) and are removed when the batch ends. A task whose
  workers die every time is rerun one file per task, so only the culprit file is reported
  as an error.
* Scheduler unreachable at the start: :class:`SchedulerError` (the CLI exits 2), nothing
  written. Ctrl-C (or closing the iterator): tasks not yet running are cancelled, running
  ones finish their atomic writes, then the batch's temporary files are removed.

Limits: ``--in-place`` on a rerun after a worker death cleans the file the dead attempt had
already replaced (same output, but the report then counts no fixes); temporary files of a
dead worker are looked for in the output folders (``-o``, ``--override``) or the input
files' folders (``--in-place``), not in other folders an in-place USD edit may touch; a
worker killed between renaming a .gltf's .bin and the .gltf itself (the renames are
back to back) leaves the .bin, and the rerun reports "output exists" for that file.
"""
from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import pickle
import re
import secrets
import shutil
import signal
import threading
import warnings
from pathlib import Path
from typing import Callable, Iterator, Sequence

from . import batch
from .batch import Job
from .errors import MissingDependencyError, OptionError, RotcleanIOError
from .io import atomic
from .options import CleanOptions, DEFAULTS
from .report import FileReport

__all__ = ["SchedulerError", "parse_scheduler", "connect", "iter_clean", "iter_inspect",
           "run_clean", "run_inspect", "prepare", "chunk", "BYTES_PER_TASK",
           "MAX_FILES_PER_TASK", "TASKS_PER_THREAD"]

EXTRA = "pip install 'rotclean[dask]'"
#: a file this big is a task of its own; smaller files are grouped up to this many bytes
BYTES_PER_TASK = 4 << 20
#: at most this many files in one task (automatic sizes, see :func:`chunk`)
MAX_FILES_PER_TASK = 256
#: automatic task sizes: each task takes the files left over this many tasks per thread
TASKS_PER_THREAD = 2
#: ``retries=`` of every task (a task that raised; worker deaths are the scheduler's
#: ``allowed-failures``)
RETRIES = 2
#: seconds to wait, after Ctrl-C, for running tasks to finish their atomic writes
STOP_TIMEOUT = 120.0


#: Dask settings for the workers of ``local[:N]`` (and recommended for ``dask worker``): the
#: worker's periodic callbacks wake its event loop, which takes the GIL from the running
#: file; at the defaults (profiler every 10 ms, loop health check every 20 ms, memory every
#: 100 ms, host metrics every 500 ms) that costs a quarter of a worker's CPU time on a
#: loaded 2-core machine (bench/cluster.py).
QUIET_WORKERS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


class SchedulerError(RotcleanIOError):
    """The Dask scheduler cannot be reached (the CLI exits 2; nothing was written)."""


def require_distributed():
    """The ``distributed`` module, or a one-line MissingDependencyError naming the extra."""
    try:
        import distributed
    except ImportError as exc:
        raise MissingDependencyError(
            f"`scheduler` needs Dask distributed, an optional extra: {EXTRA} ({exc})") from None
    return distributed


def parse_scheduler(spec: str) -> tuple[str, object]:
    """``("local", N or None)`` for ``local`` / ``local:N``, ``("address", addr)`` for a
    scheduler address (``tcp://HOST:PORT``, any ``scheme://``, or ``HOST:PORT`` = tcp)."""
    s = str(spec).strip()
    if s == "local" or s.startswith("local:"):
        if s == "local":
            return "local", None
        n = s[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise OptionError(f"`scheduler` {spec!r}: expected local or local:N with N >= 1 "
                              f"worker processes")
        return "local", int(n)
    if re.fullmatch(r"[a-z][a-z0-9+]*://\S+", s):
        return "address", s
    if re.fullmatch(r"[^\s:/]+:\d+", s):
        return "address", "tcp://" + s
    raise OptionError(f"`scheduler` {spec!r}: expected tcp://HOST:PORT or local[:N]")


#: what a worker imports before its first task: the clean and inspect path of every
#: format (a missing optional dependency is reported per file, as locally)
CLEAN_PATH = ("pipeline.api", "pipeline.io.gltf", "pipeline.io.usd")
#: what the forkserver that ``local[:N]`` forks its workers from imports, once for all of
#: them (``__main__``: the program's main module, which a worker would import otherwise)
WORKER_MODULES = ("__main__", "distributed", __name__, *CLEAN_PATH)


def import_clean_path() -> None:
    """Import the modules :data:`CLEAN_PATH` (those whose dependency is installed)."""
    import importlib
    for name in CLEAN_PATH:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)


def dask_setup(worker=None) -> None:
    """Worker preload (``LocalCluster`` workers get it; ``dask worker --preload
    pipeline.cluster`` for others): the clean path is imported before the first task, and
    Ctrl-C is the client's business. Worker processes of a LocalCluster share the
    terminal's process group; the client cancels what has not started and lets running
    tasks finish their atomic writes."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    import_clean_path()


def _forkserver():
    """The multiprocessing context ``local[:N]`` starts its workers with: the forkserver
    (started now, in the background, with :data:`WORKER_MODULES` imported: a worker is
    then a fork of a process that has the imports done, not a fresh interpreter doing
    them again), or None where there is none. A forkserver already running (an earlier
    pool or cluster of this process) is used as it is."""
    import importlib.util
    import multiprocessing
    if ("forkserver" not in multiprocessing.get_all_start_methods()
            or importlib.util.find_spec("distributed") is None):   # (the extra's error follows)
        return None
    from multiprocessing import forkserver
    ctx = multiprocessing.get_context("forkserver")
    with _FORKSERVER_LOCK:
        ctx.set_forkserver_preload(list(WORKER_MODULES))
        forkserver.ensure_running()
    return ctx


_FORKSERVER_LOCK = threading.Lock()


def prepare(spec: str | None) -> None:
    """Start what ``spec`` needs before the batch is planned, so that the two overlap: for
    ``local[:N]``, the forkserver its workers fork from, and the LocalCluster itself in a
    background thread; :func:`connect` with the same ``spec`` takes that cluster (a
    cluster never taken is closed when the process exits). Nothing for a scheduler
    address or None, or without the ``dask`` extra (:func:`connect` then says so)."""
    if spec is None:
        return
    kind, arg = parse_scheduler(spec)
    if kind != "local" or _forkserver() is None:
        return
    n = arg or batch.cpus()
    with _STARTING_LOCK:
        if n not in _STARTING:
            _STARTING[n] = _LocalStart(n)


class _LocalStart:
    """``_start_local(n)`` in a background thread (:func:`prepare`)."""

    def __init__(self, n: int):
        self.n, self.made, self.error = n, None, None
        self.thread = threading.Thread(target=self._run, name="rotclean-local-cluster",
                                       daemon=True)
        self.thread.start()
        _close_at_exit()

    def _run(self):
        try:
            self.made = _start_local(self.n)
        except BaseException as exc:   # raised by take(), in the thread that connects
            self.error = exc

    def take(self):
        self.thread.join()
        if self.error is not None:
            raise self.error
        return self.made


_STARTING: dict[int, _LocalStart] = {}
_STARTING_LOCK = threading.Lock()


@functools.lru_cache(maxsize=None)
def _close_at_exit() -> None:
    import atexit

    def close_untaken():
        with _STARTING_LOCK:
            left = list(_STARTING.values())
            _STARTING.clear()
        for start in left:
            with contextlib.suppress(BaseException):
                _stop_local(*start.take())
    atexit.register(close_untaken)


def _discard(spec: str) -> None:
    """Close the cluster :func:`prepare` started for ``spec``, if any (not taken)."""
    kind, arg = parse_scheduler(spec)
    if kind == "local":
        with _STARTING_LOCK:
            start = _STARTING.pop(arg or batch.cpus(), None)
        if start is not None:
            with contextlib.suppress(Exception):
                _stop_local(*start.take())


@contextlib.contextmanager
def _prepared(spec: str):
    """:func:`prepare` ``spec`` for a block that plans the batch; if the block fails, a
    cluster started for it is closed."""
    prepare(spec)
    try:
        yield
    except BaseException:
        _discard(spec)
        raise


def _start_local(n: int):
    """A LocalCluster of ``n`` single-threaded worker processes and a Client of it."""
    distributed = require_distributed()
    import dask
    ctx = _forkserver()
    preload = [*(dask.config.get("distributed.worker.preload", None) or []), __name__]
    settings = dict(QUIET_WORKERS)
    if ctx is not None:
        settings["distributed.worker.multiprocessing-method"] = "forkserver"
    with warnings.catch_warnings(), dask.config.set(settings):
        # (the warning: its HTTP server moving off a busy port 8787)
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        cluster = distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
            silence_logs=logging.ERROR, preload=preload)
    try:
        client = distributed.Client(cluster, set_as_default=False)
    except BaseException:
        cluster.close()
        raise
    return cluster, client


def _stop_local(cluster, client) -> None:
    try:
        client.close()
    finally:
        cluster.close()


@contextlib.contextmanager
def connect(spec: str, *, timeout=None) -> Iterator[object]:
    """A ``distributed.Client`` for ``spec`` (see :func:`parse_scheduler`); ``local[:N]``
    starts a LocalCluster of N single-threaded worker processes (default: the CPUs) for
    the block, or takes the one :func:`prepare` started. ``timeout`` defaults to Dask's
    ``distributed.comm.timeouts.connect``."""
    kind, arg = parse_scheduler(spec)
    if kind == "local":
        n = arg or batch.cpus()
        with _STARTING_LOCK:
            start = _STARTING.pop(n, None)
        cluster, client = start.take() if start is not None else _start_local(n)
        try:
            yield client
        finally:
            _stop_local(cluster, client)
        return
    distributed = require_distributed()
    try:
        kw = {} if timeout is None else {"timeout": timeout}
        client = distributed.Client(arg, set_as_default=False, **kw)
    except (OSError, TimeoutError, ValueError) as exc:
        cause = " ".join(str(exc).split()) or type(exc).__name__
        raise SchedulerError(f"cannot reach the Dask scheduler at {arg} ({cause}); is "
                             f"`dask scheduler` running there?") from None
    try:
        yield client
    finally:
        client.close()


# --------------------------------------------------------------------------- worker side
_LOCK = threading.Lock()  # one file at a time per worker process (USD stages, temp tags)


def _worker_address() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return "(not a Dask worker)"


def _was_rerun() -> bool:
    """True when a worker died while running this task before (the scheduler's count).
    The probe is a nested function, so it travels by value: the scheduler does not need
    rotclean installed."""
    def suspicious(key, dask_scheduler=None):
        ts = dask_scheduler.tasks.get(key)
        return 0 if ts is None else ts.suspicious
    try:
        from distributed import get_client, get_worker
        key = get_worker().get_current_task()
        return get_client().run_on_scheduler(suspicious, key) > 0
    except Exception:  # no scheduler to ask: treat as a first run (refuse existing outputs)
        return False


def _unreadable(src: str) -> str | None:
    try:
        os.stat(src)
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    if not os.access(src, os.R_OK):
        return "permission denied"
    return None


def _cannot_read(src: str, cause: str, where: str) -> FileReport:
    return FileReport(input=src, status="error",
                      error=f"{src}: cannot read the input on worker {where}: {cause} "
                            f"(workers must see the client's files at the same paths)")


_SIBLINGS: tuple = (None, None)   # the last pickled sibling map a task got, and the map


def _siblings(blob: bytes | None) -> dict | None:
    """The batch's sibling map from its pickle, unpickled once per worker process: every
    task of a batch gets the same scattered bytes object (so the USD writer's normalized
    copy is also made once, pipeline.io.usd.writer)."""
    global _SIBLINGS
    if blob is None or not isinstance(blob, (bytes, bytearray, memoryview)):
        return blob
    if _SIBLINGS[0] is not blob:
        _SIBLINGS = (blob, pickle.loads(blob))
    return _SIBLINGS[1]


def run_task(kind: str, tag: str, items: list, common: tuple,
             siblings: bytes | None = None) -> list[FileReport]:
    """One task: the files ``items`` through the local pool's per-file function, in order.
    ``kind`` "clean": items ``(Job, fresh, seen)``, common ``(options, in_place, override,
    overwrite, dry_run)``; "inspect": items ``(src, seen)``. ``seen``: the client could
    stat the input; ``fresh``: the output did not exist when the batch started;
    ``siblings``: the batch's input -> output map (outputs refer to each other where their
    inputs did), as :func:`pipeline.batch.run_clean` passes it, pickled."""
    where = _worker_address()
    siblings = _siblings(siblings)
    rerun = None
    out = []
    with _LOCK, atomic.temp_tag(tag):
        for it in items:
            if kind == "clean":
                job, fresh, seen = it
                src = str(job.src)
            else:
                src, seen = it
            cause = _unreadable(src) if seen else None
            if cause is not None:
                out.append(_cannot_read(src, cause, where))
            elif kind == "clean":
                opts, in_place, override, overwrite, dry_run = common
                target = job.dst if job.dst is not None else override
                if fresh and not overwrite and not dry_run and os.path.lexists(target):
                    # absent when the batch started, there now: written by an attempt of
                    # this task on a worker that died since? (asked only in that case)
                    if rerun is None:
                        rerun = _was_rerun()
                    overwrite = rerun
                out.append(batch._clean_one(job, opts, in_place, override, overwrite,
                                            dry_run, siblings))
            else:
                out.append(batch._inspect_one(Path(src)))
    return out


# --------------------------------------------------------------------------- client side
def _abs(p) -> Path | None:
    return None if p is None else Path(os.path.abspath(p))


def _size(p: Path) -> int | None:
    try:
        return os.stat(p).st_size
    except OSError:
        return None


class _Existing:
    """Which destinations exist at the start: one listing per folder, not a stat per file."""

    def __init__(self):
        self.names: dict[str, set[str]] = {}

    def __contains__(self, p: Path) -> bool:
        d = str(p.parent)
        if d not in self.names:
            try:
                self.names[d] = set(os.listdir(d))
            except OSError:
                self.names[d] = set()
        return p.name in self.names[d]


def chunk(sizes: Sequence[int | None], threads: int,
          files_per_task: int | None = None) -> list[list[int]]:
    """Group file indices (input order) into tasks of at most :data:`BYTES_PER_TASK` bytes
    (a bigger file is a task of its own) and at most ``files_per_task`` files.

    Automatic (``files_per_task=None``): guided sizes. Each task takes the files left over
    ``TASKS_PER_THREAD * threads``, at most :data:`MAX_FILES_PER_TASK`, at least one: a
    batch is a few hundred-file tasks (each costs the scheduler, the client and the worker
    about 5 ms whatever its size) that shrink towards the end, so the threads finish
    together (the last tasks are single files, not a large task on one worker while the
    others idle)."""
    n = len(sizes)
    if files_per_task is not None and files_per_task < 1:
        raise OptionError(f"Expected `files_per_task` to be at least 1, got {files_per_task}")
    share = TASKS_PER_THREAD * max(1, threads)
    tasks, cur, nbytes, cap = [], [], 0, 0
    for i, s in enumerate(sizes):
        s = s or 0
        if cur and (len(cur) >= cap or nbytes + s > BYTES_PER_TASK):
            tasks.append(cur)
            cur, nbytes = [], 0
        if not cur:
            cap = files_per_task if files_per_task is not None else \
                max(1, min(MAX_FILES_PER_TASK, math.ceil((n - i) / share)))
        cur.append(i)
        nbytes += s
    if cur:
        tasks.append(cur)
    return tasks


def _replace_paths(text: str | None, pairs) -> str | None:
    if text is None:
        return None
    for a, b in pairs:
        if a != b:
            text = text.replace(a, b)
    return text


def _as_given(rep: FileReport, pairs) -> FileReport:
    """Report paths as the user gave them (tasks ran on absolute paths)."""
    rep.input = _replace_paths(rep.input, pairs)
    rep.output = _replace_paths(rep.output, pairs)
    rep.error = _replace_paths(rep.error, pairs)
    return rep


def _lost(src: str, msg: str) -> FileReport:
    return FileReport(input=src, status="error", error=f"{src}: {msg}")


def _sweep(folders, tag: str) -> int:
    """Remove this batch's temporary files and staging folders (a killed worker's
    leftovers) from ``folders``; returns how many were removed."""
    marks = (f"rotclean-tmp-{tag}", f"rotclean-usdz-{tag}", f"rotclean-usdz-fix-{tag}")
    n = 0
    for d in folders:
        try:
            entries = list(os.scandir(d))
        except OSError:
            continue
        for e in entries:
            if e.name.startswith(".") and any(m in e.name for m in marks):
                with contextlib.suppress(OSError):
                    if e.is_dir(follow_symlinks=False):
                        shutil.rmtree(e.path)
                    else:
                        os.unlink(e.path)
                    n += 1
    return n


def _stop(client, futures) -> None:
    """Ctrl-C / iterator closed: cancel the tasks not running yet, wait for the running
    ones (they finish their atomic writes), then cancel whatever is left."""
    import time

    def processing(keys, dask_scheduler=None):
        tasks = dask_scheduler.tasks
        return [k for k in keys if k in tasks and tasks[k].state == "processing"]

    pending = [f for f in futures if not f.done()]
    if not pending:
        return
    try:
        running = set(client.run_on_scheduler(processing, [f.key for f in pending]))
    except Exception:
        running = set()
    client.cancel([f for f in pending if f.key not in running])
    end = time.monotonic() + STOP_TIMEOUT
    try:
        for f in pending:
            if f.key in running:
                with contextlib.suppress(Exception):
                    f.result(timeout=max(0.0, end - time.monotonic()))
    except BaseException:  # a second Ctrl-C: stop waiting
        pass
    client.cancel(pending)


def _stream(client, kind: str, items: list, displays: list[str], pairs: list, common,
            sizes, folders, siblings: bytes | None, files_per_task,
            on_result) -> Iterator[FileReport]:
    """Run the prepared batch (:func:`_clean_work`, :func:`_inspect_work`) on ``client``."""
    import distributed
    from distributed.scheduler import KilledWorker

    tag = f"{secrets.token_hex(6)}-"
    threads = sum(client.nthreads().values()) or 1
    groups = chunk(sizes, threads, files_per_task)
    futures: dict[str, object] = {}
    members: dict[str, list[int]] = {}
    seq = 0
    # sent to each worker once (not with every task): it names every output of the batch;
    # pickled here, as one bytes object (Dask serializes a dict item by item: 0.5 s for
    # 10,000 files, against 10 ms for the bytes)
    shared = None if siblings is None else client.scatter([siblings], broadcast=True,
                                                          hash=False)[0]

    def submit(idx_lists, priority=0):
        nonlocal seq
        if not idx_lists:
            return []
        keys = [f"rotclean-{kind}-{tag}{seq + i}" for i in range(len(idx_lists))]
        seq += len(idx_lists)
        futs = client.map(run_task, [kind] * len(keys), [tag] * len(keys),
                          [[items[i] for i in g] for g in idx_lists], [common] * len(keys),
                          [shared] * len(keys), key=keys, pure=False, retries=RETRIES,
                          priority=priority)
        for k, f, g in zip(keys, futs, idx_lists):
            futures[k] = f
            members[k] = g
        return futs

    results: dict[int, FileReport] = {}
    nxt = 0
    finished = False
    try:
        # files above BYTES_PER_TASK first (the longest tasks), then the groups in input
        # order: their sizes shrink towards the end (see chunk)
        large = [len(g) == 1 and (sizes[g[0]] or 0) > BYTES_PER_TASK for g in groups]
        ac = distributed.as_completed(
            submit([g for g, b in zip(groups, large) if b], priority=1)
            + submit([g for g, b in zip(groups, large) if not b]), loop=client.loop)
        for fut in ac:
            idxs = members.pop(fut.key)
            futures.pop(fut.key, None)
            try:
                reps = fut.result()
            except KilledWorker as exc:
                if len(idxs) > 1:  # find the culprit: rerun one file per task
                    for f in submit([[i] for i in idxs]):
                        ac.add(f)
                    continue
                last = getattr(getattr(exc, "last_worker", None), "address", "?")
                reps = [_lost(displays[idxs[0]],
                              f"{exc.allowed_failures + 1} workers died while processing "
                              f"this file (the last one {last}); it may crash rotclean, "
                              f"try it alone with -j 1")]
            except Exception as exc:  # cancelled by someone else, scheduler lost, a bug
                cause = " ".join(str(exc).split()) or type(exc).__name__
                reps = [_lost(displays[i], f"task failed on the cluster "
                                           f"({type(exc).__name__}: {cause})") for i in idxs]
            fut.release()
            for i, r in zip(idxs, reps):
                r = _as_given(r, pairs[i])
                results[i] = r
                if on_result:
                    on_result(r)
            while nxt in results:
                yield results.pop(nxt)
                nxt += 1
        finished = True
    finally:
        if not finished:
            _stop(client, list(futures.values()))
        if folders:
            _sweep(folders, tag)


def _check_client(client):
    require_distributed()
    from distributed import Client
    if not isinstance(client, Client):
        raise OptionError(f"Expected `client` to be a dask.distributed.Client, got "
                          f"{type(client).__name__}")


def _clean_work(jobs: list[Job], *, options: CleanOptions, in_place: bool, override,
                overwrite: bool, dry_run: bool) -> tuple:
    """What the client prepares for a clean batch (no cluster needed yet): absolute paths,
    which outputs exist, sizes, the folders to sweep, the pickled sibling map."""
    ov = _abs(override)
    existing = _Existing()
    items, displays, pairs, sizes, folders = [], [], [], [], {}
    for j in jobs:
        a = Job(_abs(j.src), _abs(j.dst))
        target = a.dst if a.dst is not None else ov
        fresh = target is not None and target not in existing
        size = _size(a.src)
        items.append((a, fresh, size is not None))
        displays.append(str(j.src))
        sizes.append(size)
        pairs.append([(str(a.src), str(j.src))]
                     + ([(str(a.dst), str(j.dst))] if j.dst is not None else [])
                     + ([(str(ov), str(override))] if override is not None else []))
        if not dry_run:
            folder = (a.dst or ov or a.src).parent
            folders[str(folder)] = None
    common = (options, bool(in_place), ov, bool(overwrite), bool(dry_run))
    siblings = {str(it[0].src): str(it[0].dst) for it in items if it[0].dst is not None} \
        if len(items) > 1 else None   # as batch.run_clean: absolute input -> output
    blob = None if siblings is None else pickle.dumps(siblings, protocol=pickle.HIGHEST_PROTOCOL)
    return ("clean", items, displays, pairs, common, sizes, list(folders), blob)


def _inspect_work(srcs: Sequence) -> tuple:
    items, displays, pairs, sizes = [], [], [], []
    for s in srcs:
        a = _abs(s)
        size = _size(a)
        items.append((str(a), size is not None))
        displays.append(str(s))
        sizes.append(size)
        pairs.append([(str(a), str(s))])
    return ("inspect", items, displays, pairs, None, sizes, [], None)


def iter_clean(client, jobs: list[Job], *, options: CleanOptions = DEFAULTS,
               in_place: bool = False, override=None, overwrite: bool = False,
               dry_run: bool = False, files_per_task: int | None = None,
               on_result: Callable[[FileReport], None] | None = None) -> Iterator[FileReport]:
    """Clean the planned ``jobs`` (see :func:`pipeline.batch.plan`) on ``client``'s
    workers; yields one report per job in input order (``on_result`` as each arrives)."""
    _check_client(client)
    work = _clean_work(jobs, options=options, in_place=in_place, override=override,
                       overwrite=overwrite, dry_run=dry_run)
    return _stream(client, *work, files_per_task, on_result)


def iter_inspect(client, srcs: Sequence, *, files_per_task: int | None = None,
                 on_result: Callable[[FileReport], None] | None = None
                 ) -> Iterator[FileReport]:
    """Inspect ``srcs`` on ``client``'s workers; one report per file, input order."""
    _check_client(client)
    return _stream(client, *_inspect_work(srcs), files_per_task, on_result)


def run_clean(paths: Sequence, out=None, *, scheduler: str, in_place: bool = False,
              override=None, overwrite: bool = False, dry_run: bool = False,
              glob: str | None = None, options: CleanOptions = DEFAULTS,
              on_result: Callable[[FileReport], None] | None = None,
              planned: list[Job] | None = None,
              files_per_task: int | None = None) -> list[FileReport]:
    """:func:`pipeline.batch.run_clean` on the Dask scheduler ``scheduler``
    (``tcp://HOST:PORT`` or ``local[:N]``)."""
    batch.check_destinations(paths, out, in_place, override, dry_run)
    with _prepared(scheduler):      # a local:N cluster starts while the batch is prepared
        jobs = planned if planned is not None else \
            batch.plan(paths, out, in_place=in_place or override is not None, glob=glob)
        work = _clean_work(jobs, options=options, in_place=in_place, override=override,
                           overwrite=overwrite, dry_run=dry_run)
    with connect(scheduler) as client:
        return list(_stream(client, *work, files_per_task, on_result))


def run_inspect(paths: Sequence, *, scheduler: str, glob: str | None = None,
                on_result: Callable[[FileReport], None] | None = None,
                files_per_task: int | None = None) -> list[FileReport]:
    """:func:`pipeline.batch.run_inspect` on the Dask scheduler ``scheduler``."""
    with _prepared(scheduler):
        work = _inspect_work([src for src, _, _ in batch.discover(paths, glob=glob)])
    with connect(scheduler) as client:
        return list(_stream(client, *work, files_per_task, on_result))
