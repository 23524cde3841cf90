"""``clean_many``: a batch as an iterator of reports, on the local process pool or on a
Dask cluster.

    >>> for rep in pipeline.clean_many(["assets/"], "cleaned/"):          # doctest: +SKIP
    ...     print(rep.input, rep.status)
    >>> from dask.distributed import Client                               # doctest: +SKIP
    >>> with Client("tcp://scheduler:8786") as client:                    # doctest: +SKIP
    ...     reports = list(pipeline.clean_many(["/shared/assets"], "/shared/clean",
    ...                                        client=client, resample="bezier"))
"""
from __future__ import annotations

import os
from concurrent.futures import as_completed
from typing import Callable, Iterator, Sequence

from . import batch
from .api import options_from
from .errors import OptionError
from .report import FileReport

__all__ = ["clean_many"]


def _iter_pool(fn, items: list[tuple], jobs: int, on_result: Callable | None,
               shared=None) -> Iterator[FileReport]:
    """``fn(*it, shared)`` for each item on a local process pool (as :func:`batch.pool_map`,
    ``shared`` sent to each worker once), yielded in input order as soon as each next
    report is there."""
    if jobs == 1 or len(items) <= 1:
        for it in items:
            r = fn(*it, shared)
            if on_result:
                on_result(r)
            yield r
        return
    ex = batch.pool_executor(min(jobs, len(items)), shared)
    try:
        futures = {batch.submit_shared(ex, fn, it): i for i, it in enumerate(items)}
        done: dict[int, FileReport] = {}
        nxt = 0
        for fut in as_completed(futures):
            r = fut.result()
            done[futures[fut]] = r
            if on_result:
                on_result(r)
            while nxt in done:
                yield done.pop(nxt)
                nxt += 1
    finally:  # also on Ctrl-C or an iterator closed early: running files finish, no new ones
        ex.shutdown(wait=True, cancel_futures=True)


def clean_many(paths: Sequence, out=None, client=None, *, in_place: bool = False,
               override=None, overwrite: bool = False, dry_run: bool = False,
               glob: str | None = None, jobs: int | None = None,
               files_per_task: int | None = None, options=None,
               on_result: Callable[[FileReport], None] | None = None,
               **kwargs) -> Iterator[FileReport]:
    """Clean every file under ``paths`` (files and folders, as the CLI's ``clean``) and
    return an iterator of :class:`~pipeline.report.FileReport`, one per file, in input
    order (``on_result(report)`` is called as each file finishes, in completion order).

    ``client``: a ``dask.distributed.Client``; files run on its workers (they must see the
    same paths: shared storage), see :mod:`pipeline.cluster`. Without it, a local process
    pool of ``jobs`` processes (default: the ``-j`` rule, :func:`pipeline.batch.default_jobs`). Destinations as
    :func:`pipeline.batch.run_clean` (``out``, ``in_place`` or ``override``); clean options
    (``resample="bezier"``, ``fps=24``, ...) as keywords or ``options=CleanOptions(...)``.

    Options and the file list are checked and planned at the call (bad options raise
    here); the work starts when the iterator is first advanced. Closing the iterator early
    cancels the files not started."""
    from .batch import check_destinations
    opts = options_from(options, **kwargs)
    check_destinations(paths, out, in_place, override, dry_run)
    planned = batch.plan(paths, out, in_place=in_place or override is not None, glob=glob)
    if client is not None:
        from .cluster import iter_clean
        return iter_clean(client, planned, options=opts, in_place=in_place, override=override,
                          overwrite=overwrite, dry_run=dry_run, files_per_task=files_per_task,
                          on_result=on_result)
    n = batch.default_jobs([j.src for j in planned]) if jobs is None else int(jobs)
    if n < 1:
        raise OptionError(f"Expected `jobs` to be at least 1, got {jobs}")
    siblings = {os.path.abspath(j.src): os.path.abspath(j.dst) for j in planned
                if j.dst is not None} if len(planned) > 1 else None   # as batch.run_clean
    items = [(j, opts, in_place, override, overwrite, dry_run) for j in planned]
    return _iter_pool(batch._clean_one, items, n, on_result, siblings)
