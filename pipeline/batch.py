"""Batch runs over files and folders: discovery, output mapping, a process pool, and one
report per file.

A bad file never stops a batch: its :class:`~pipeline.report.FileReport` has
``status="error"`` and ``error`` is the one-line message. Results come back in input order
whatever the number of workers, and each file is processed by the very same function
(:func:`pipeline.api.clean_file` / :func:`pipeline.api.inspect`), so ``jobs=N`` gives the same
reports and the same output bytes as ``jobs=1``.
"""
from __future__ import annotations

import contextlib
import fnmatch
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from .errors import RotcleanError, OptionError, RotcleanIOError
from .io import SUFFIXES
from .io.atomic import TMP_MARKER
from .options import CleanOptions, DEFAULTS
from .report import FileReport

__all__ = ["Job", "discover", "plan", "run_clean", "run_inspect", "default_jobs", "pool_map",
           "pool_executor", "submit_shared"]


@dataclass(frozen=True)
class Job:
    src: Path
    dst: Path | None


def cpus() -> int:
    """The CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


#: the default ``-j`` rule (measured on the 2-core CI machine, see README "Batches"): a worker
#: pool costs about POOL_START seconds (start the workers, import numpy/pxr in each); one
#: file costs about PER_FILE seconds plus PER_MB per megabyte in one process. A batch whose
#: estimate is below POOL_WORTH_IT runs in this process.
POOL_START, PER_FILE, PER_MB = 1.5, 0.015, 0.02
POOL_WORTH_IT = 2 * POOL_START


def serial_estimate(srcs: Sequence) -> float:
    """Seconds one process needs for ``srcs`` by the rule above (unreadable sizes count 0)."""
    size = 0
    for s in srcs:
        with contextlib.suppress(OSError):
            size += os.stat(s).st_size
    return PER_FILE * len(srcs) + PER_MB * size / 1e6


def default_jobs(srcs: Sequence = ()) -> int:
    """Worker processes when none are asked for: 1 when one process finishes the batch in
    about ``2 * POOL_START`` seconds or less (a pool would only add its start-up), else the
    CPUs this process may use."""
    if len(srcs) < 2 or serial_estimate(srcs) < POOL_WORTH_IT:
        return 1
    return min(cpus(), len(srcs))


def _is_asset(p: Path) -> bool:
    return p.suffix.lower() in SUFFIXES and TMP_MARKER not in p.name


def _inside(p: Path, folder: Path) -> bool:
    try:
        p.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def discover(paths: Sequence, *, glob: str | None = None,
             exclude: Path | None = None) -> list[tuple[Path, Path, Path]]:
    """Expand files and folders into ``(src, root, rel)`` triples.

    Folders are walked recursively in sorted order, skipping hidden folders, rotclean's own
    temporary files, files whose suffix is not one of :data:`pipeline.io.SUFFIXES`, and
    everything under ``exclude`` (the output folder, when it lies inside an input folder).
    ``glob`` filters folder contents, matched on the path relative to the folder and on the
    file name. Files given directly are always kept, whatever their suffix, so the reader
    can say what is wrong with them. A file reached twice is listed once."""
    out, seen = [], set()
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            for dirpath, dirnames, filenames in os.walk(p):
                d = Path(dirpath)
                dirnames[:] = sorted(n for n in dirnames if not n.startswith(".")
                                     and not (exclude is not None and _inside(d / n, exclude)))
                for fn in sorted(filenames):
                    f = d / fn
                    if not _is_asset(f):
                        continue
                    rel = f.relative_to(p)
                    if glob and not (fnmatch.fnmatch(rel.as_posix(), glob)
                                     or fnmatch.fnmatch(fn, glob)):
                        continue
                    key = os.path.abspath(f)
                    if key not in seen:
                        seen.add(key)
                        out.append((f, p, rel))
        else:
            key = os.path.abspath(p)
            if key not in seen:
                seen.add(key)
                out.append((p, p.parent, Path(p.name)))
    return out


def _out_is_folder(paths: Sequence, out: Path) -> bool:
    """One input file and an ``out`` that is not an existing folder and has a file suffix:
    ``out`` is the output file. Anything else: ``out`` is a folder; several inputs (or a
    folder) with an ``out`` named like an asset file (``x.glb``) is refused rather than
    becoming a folder of that name."""
    single_file = len(paths) == 1 and not Path(paths[0]).is_dir()
    if out.is_dir() or str(out).endswith(("/", os.sep)):
        return True
    if not single_file:
        if out.suffix.lower() in SUFFIXES:
            raise OptionError(f"`out` {str(out)!r} names a {out.suffix} file, but there are "
                              f"several inputs (or a folder): give an output folder")
        return True
    return not out.suffix


def plan(paths: Sequence, out=None, *, in_place: bool = False,
         glob: str | None = None) -> list[Job]:
    """Map inputs to outputs.

    * ``in_place`` or no ``out``: every job has ``dst=None``.
    * one input file and ``out`` a file name: ``out`` is the output.
    * otherwise ``out`` is a folder mirroring each input folder's tree (files given directly
      land at its top).

    Raises :class:`OptionError` when an output would be an input or two inputs would write
    the same output."""
    if not paths:
        raise OptionError("no input paths given")
    if in_place or out is None:
        return [Job(src, None) for src, _, _ in discover(paths, glob=glob)]
    out = Path(out)
    if not _out_is_folder(paths, out):
        (src, _, _), = discover(paths, glob=glob)
        jobs = [Job(src, out)]
    else:
        found = discover(paths, glob=glob, exclude=out)
        jobs = [Job(src, out / rel) for src, _, rel in found]
    srcs = {os.path.abspath(j.src): j.src for j in jobs}
    dsts: dict[str, Path] = {}
    for j in jobs:
        d = os.path.abspath(j.dst)
        if d in srcs:
            raise OptionError(f"output {str(j.dst)!r} is an input; write to another folder or "
                              f"use in_place=True", path=j.src)
        if d in dsts:
            raise OptionError(f"{str(dsts[d])!r} and {str(j.src)!r} would both be written to "
                              f"{str(j.dst)!r}; clean them in separate runs", path=j.src)
        dsts[d] = j.src
    return jobs


def _error_report(src, msg: str, t0: float, **kw) -> FileReport:
    return FileReport(input=str(src), output=None, status="error", error=msg,
                      elapsed=time.perf_counter() - t0, **kw)


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and missing parents; return the ones created, deepest first."""
    missing = []
    f = folder
    while not f.exists() and f != f.parent:
        missing.append(f)
        f = f.parent
    folder.mkdir(parents=True, exist_ok=True)
    return missing


def _remove_empty(folders: list[Path]) -> None:
    for f in folders:  # deepest first; stops at the first folder another file now uses
        try:
            f.rmdir()
        except OSError:
            return


def _clean_one(job: Job, opts: CleanOptions, in_place: bool, override, overwrite: bool,
               dry_run: bool, siblings=None) -> FileReport:
    """Clean one file; never raises for a bad file (the report says what went wrong)."""
    from .api import clean_file
    t0 = time.perf_counter()
    made: list[Path] = []
    try:
        try:
            dst = job.dst if job.dst is not None else override
            if dst is not None and not dry_run:
                made = _make_parents(Path(dst).parent)
            return clean_file(job.src, job.dst, in_place=in_place, override=override,
                              overwrite=overwrite, dry_run=dry_run, options=opts,
                              siblings=siblings)
        except BaseException:
            _remove_empty(made)  # a failed file leaves no empty folders behind
            raise
    except RotcleanError as exc:
        msg = str(exc.locate(path=job.src))
    except OSError as exc:  # mkdir and other plain OS failures
        msg = str(RotcleanIOError(exc.strerror or str(exc), path=exc.filename or job.src))
    except MemoryError:
        msg = f"{job.src}: out of memory"
    except Exception as exc:  # a bug must not stop a batch; say so plainly
        msg = (f"{job.src}: internal error ({type(exc).__name__}: "
               f"{' '.join(str(exc).split())}); please report this file")
    return _error_report(job.src, msg, t0, dry_run=dry_run)


def _inspect_one(src: Path) -> FileReport:
    from .api import inspect
    t0 = time.perf_counter()
    try:
        return inspect(src)
    except RotcleanError as exc:
        msg = str(exc.locate(path=src))
    except MemoryError:
        msg = f"{src}: out of memory"
    except Exception as exc:
        msg = (f"{src}: internal error ({type(exc).__name__}: "
               f"{' '.join(str(exc).split())}); please report this file")
    return _error_report(src, msg, t0)


def _mp_context():
    """Workers start from a clean interpreter (forkserver, else spawn), never by forking a
    parent that may hold USD/TBB threads or open stages."""
    import multiprocessing   # here: a one-file run (the usual small one) never needs it
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's business. A worker interrupted at an
    arbitrary point could leave a temporary file behind (e.g. between creating it and
    registering it for cleanup); instead the parent cancels the files not yet started and
    waits for the running ones, which finish their atomic write (complete output or none)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


_SHARED = None   # a pool worker's copy of pool_map's ``shared`` argument


def _init_pool_worker(shared) -> None:
    global _SHARED
    _ignore_sigint()
    _SHARED = shared


def _call_shared(fn, args: tuple):
    return fn(*args, _SHARED)


def pool_executor(jobs: int, shared=None):
    """A process pool of ``jobs`` workers that ignore Ctrl-C and hold ``shared``, sent to
    each worker once (see :func:`submit_shared`)."""
    from concurrent.futures import ProcessPoolExecutor   # only for a pool
    return ProcessPoolExecutor(max_workers=jobs, mp_context=_mp_context(),
                               initializer=_init_pool_worker, initargs=(shared,))


def submit_shared(ex, fn, args: tuple):
    """``fn(*args, shared)`` on a :func:`pool_executor` pool: ``shared`` (the batch's
    input -> output map, 1.3 MB pickled for 10,000 files) is not pickled with every file."""
    return ex.submit(_call_shared, fn, args)


def pool_map(fn, items: list[tuple], jobs: int | None,
             on_result: Callable | None, shared=None) -> list[FileReport]:
    """``[fn(*it, shared) for it in items]`` (``fn(*it)`` without ``shared``), in a process
    pool when ``jobs > 1`` and there is more than one item; results in input order,
    ``on_result`` called as each one finishes. ``shared`` goes to each worker once."""
    n = len(items)
    # a run in this process may still use the CPUs for one big file (pipeline.offload):
    # -j N allows N processes, the default all of them
    inner = cpus() if jobs is None else int(jobs)
    jobs = default_jobs([it[0].src if isinstance(it[0], Job) else it[0] for it in items]) \
        if jobs is None else int(jobs)
    if jobs < 1:
        raise OptionError(f"Expected `jobs` to be at least 1, got {jobs}")
    extra = () if shared is None else (shared,)
    if jobs == 1 or n <= 1:
        from . import offload
        results = []
        with offload.allowed(inner):
            for it in items:
                r = fn(*it, *extra)
                results.append(r)
                if on_result:
                    on_result(r)
        return results
    from concurrent.futures import as_completed   # only for a pool
    results: list[FileReport | None] = [None] * n
    with pool_executor(min(jobs, n), shared) as ex:
        futures = {(submit_shared(ex, fn, it) if extra else ex.submit(fn, *it)): i
                   for i, it in enumerate(items)}
        try:
            for fut in as_completed(futures):
                r = fut.result()
                results[futures[fut]] = r
                if on_result:
                    on_result(r)
        except BaseException:
            ex.shutdown(wait=True, cancel_futures=True)
            raise
    return results  # type: ignore[return-value]


def check_destinations(paths, out, in_place, override, dry_run) -> None:
    """The destination rules of a batch clean (local or on a cluster): exactly one of
    ``out``, ``in_place`` and ``override`` (none with ``dry_run``); ``override`` for one file."""
    given = (out is not None) + bool(in_place) + (override is not None)
    if given > 1:
        raise OptionError("use only one of `out`, in_place=True and override=LAYER")
    if given == 0 and not dry_run:
        raise OptionError("give `out`, in_place=True or override=LAYER")
    if override is not None and (len(paths) != 1 or Path(paths[0]).is_dir()):
        raise OptionError("override=LAYER takes exactly one input file")


def run_clean(paths: Sequence, out=None, *, in_place: bool = False, override=None,
              overwrite: bool = False, dry_run: bool = False, glob: str | None = None,
              jobs: int | None = 1, options: CleanOptions = DEFAULTS,
              on_result: Callable[[FileReport], None] | None = None,
              planned: list[Job] | None = None) -> list[FileReport]:
    """Clean every file under ``paths``; one report per file, in input order.

    Exactly one destination: ``out`` (file or folder, see :func:`plan`), ``in_place`` or
    ``override`` (one USD file); with ``dry_run`` none is needed. ``planned`` reuses the jobs
    of an earlier :func:`plan` call with the same arguments."""
    check_destinations(paths, out, in_place, override, dry_run)
    jobs_ = planned if planned is not None else \
        plan(paths, out, in_place=in_place or override is not None, glob=glob)
    # outputs of a batch refer to each other where their inputs did
    siblings = {os.path.abspath(j.src): os.path.abspath(j.dst) for j in jobs_
                if j.dst is not None} if len(jobs_) > 1 else None
    items = [(j, options, in_place, override, overwrite, dry_run) for j in jobs_]
    return pool_map(_clean_one, items, jobs, on_result, shared=siblings)


def run_inspect(paths: Sequence, *, glob: str | None = None, jobs: int | None = 1,
                on_result: Callable[[FileReport], None] | None = None) -> list[FileReport]:
    """Inspect every file under ``paths``; one report per file, in input order."""
    items = [(src,) for src, _, _ in discover(paths, glob=glob)]
    return pool_map(_inspect_one, items, jobs, on_result)
