"""Batch runs over files and folders: discovery, output mapping, a process pool, and a
report per file. A bad file never stops the batch: its report has ``status="error"``."""
from __future__ import annotations

import fnmatch
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

from .errors import RotcleanError, OptionError, RotcleanIOError
from .io import SUFFIXES
from .options import CleanOptions, DEFAULTS
from .report import FileReport

__all__ = ["Job", "discover", "plan", "run_clean", "run_inspect"]


@dataclass(frozen=True)
class Job:
    src: Path
    dst: Path | None


def _is_asset(p: Path) -> bool:
    return p.suffix.lower() in SUFFIXES and ".rotclean-tmp-" not in p.name


def discover(paths: Sequence, *, glob: str | None = None) -> list[tuple[Path, Path, Path]]:
    """Expand files and folders (recursive) into ``(src, root, rel)`` triples, sorted per
    folder. Files given directly are kept whatever their suffix (the reader then says what is
    wrong); folder contents are filtered by suffix and ``glob`` (matched on the relative path
    and the file name)."""
    out = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = []
            for dirpath, dirnames, filenames in os.walk(p):
                dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
                for fn in sorted(filenames):
                    f = Path(dirpath) / fn
                    if not _is_asset(f):
                        continue
                    rel = f.relative_to(p)
                    if glob and not (fnmatch.fnmatch(str(rel), glob) or fnmatch.fnmatch(fn, glob)):
                        continue
                    found.append((f, p, rel))
            out.extend(found)
        else:
            out.append((p, p.parent, Path(p.name)))
    return out


def plan(paths: Sequence, out=None, *, in_place: bool = False, glob: str | None = None) -> list[Job]:
    """Map inputs to outputs. One file and an ``out`` that is not a folder: ``out`` is the file.
    Otherwise ``out`` is a folder mirroring the input tree."""
    found = discover(paths, glob=glob)
    if in_place or out is None:
        return [Job(src, None) for src, _, _ in found]
    out = Path(out)
    single = len(paths) == 1 and not Path(paths[0]).is_dir()
    if single and not out.is_dir():
        return [Job(found[0][0], out)]
    return [Job(src, out / rel) for src, _, rel in found]


def _clean_one(job: Job, opts: CleanOptions, in_place: bool, override, overwrite: bool,
               dry_run: bool) -> FileReport:
    from .api import clean_file
    t0 = time.perf_counter()
    try:
        if job.dst is not None and not dry_run:
            job.dst.parent.mkdir(parents=True, exist_ok=True)
        return clean_file(job.src, job.dst, in_place=in_place, override=override,
                          overwrite=overwrite, dry_run=dry_run, options=opts)
    except RotcleanError as exc:
        msg = str(exc)
    except OSError as exc:  # mkdir and other plain OS failures
        msg = str(RotcleanIOError(exc.strerror or str(exc), path=exc.filename or job.src))
    except MemoryError:
        msg = f"{job.src}: out of memory"
    except Exception as exc:  # a bug must not stop a batch; say so plainly
        msg = f"{job.src}: internal error ({type(exc).__name__}: {exc}); please report this file"
    return FileReport(input=str(job.src), output=None, status="error", error=msg,
                      elapsed=time.perf_counter() - t0, dry_run=dry_run)


def _inspect_one(src: Path) -> FileReport:
    from .api import inspect
    t0 = time.perf_counter()
    try:
        return inspect(src)
    except RotcleanError as exc:
        msg = str(exc)
    except Exception as exc:
        msg = f"{src}: internal error ({type(exc).__name__}: {exc}); please report this file"
    return FileReport(input=str(src), status="error", error=msg, elapsed=time.perf_counter() - t0)


def _pool_map(fn, items, jobs: int | None, on_result: Callable | None):
    n = len(items)
    jobs = jobs or os.cpu_count() or 1
    results = []
    if jobs <= 1 or n <= 1:
        for it in items:
            r = fn(*it)
            results.append(r)
            if on_result:
                on_result(r)
        return results
    with ProcessPoolExecutor(max_workers=min(jobs, n)) as ex:
        try:
            for r in ex.map(fn, *zip(*items), chunksize=max(1, min(16, n // (jobs * 8) or 1))):
                results.append(r)
                if on_result:
                    on_result(r)
        except KeyboardInterrupt:
            ex.shutdown(wait=True, cancel_futures=True)
            raise
    return results


def run_clean(paths: Sequence, out=None, *, in_place: bool = False, override=None,
              overwrite: bool = False, dry_run: bool = False, glob: str | None = None,
              jobs: int | None = 1, options: CleanOptions = DEFAULTS,
              on_result: Callable[[FileReport], None] | None = None) -> list[FileReport]:
    """Clean every file under ``paths``; one report per file, in input order."""
    if override is not None and (len(paths) != 1 or Path(paths[0]).is_dir()):
        raise OptionError("--override takes exactly one input file")
    if not in_place and override is None and out is None and not dry_run:
        raise OptionError("give -o OUT, --in-place or --override LAYER")
    jobs_ = plan(paths, out, in_place=in_place or override is not None, glob=glob)
    items = [(j, options, in_place, override, overwrite, dry_run) for j in jobs_]
    return _pool_map(_clean_one, items, jobs, on_result)


def run_inspect(paths: Sequence, *, glob: str | None = None, jobs: int | None = 1,
                on_result: Callable[[FileReport], None] | None = None) -> list[FileReport]:
    items = [(src,) for src, _, _ in discover(paths, glob=glob)]
    return _pool_map(_inspect_one, items, jobs, on_result)
