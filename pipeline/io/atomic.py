"""Atomic output: write to a temporary file in the destination folder, fsync, rename.

A failure (exception, disk full, kill) never leaves a partial file at the final path.
"""
from __future__ import annotations

import contextlib
import errno
import os
import threading
from pathlib import Path
from typing import Iterator

from ..errors import RotcleanIOError
from .paths import check_writable

TMP_MARKER = ".rotclean-tmp-"

_TAG = threading.local()


def current_temp_tag() -> str:
    """The tag put into temporary names made by this thread (``""`` outside
    :func:`temp_tag`). A batch on a cluster tags its temporaries so that the ones a killed
    worker left behind can be found and removed (``pipeline.cluster``)."""
    return getattr(_TAG, "value", "")


@contextlib.contextmanager
def temp_tag(tag: str) -> Iterator[None]:
    """Temporary files and staging folders made in this thread inside the block carry
    ``tag`` in their name (right after the marker)."""
    old = current_temp_tag()
    _TAG.value = tag
    try:
        yield
    finally:
        _TAG.value = old


def _mkstemp(prefix: str, suffix: str, folder: str) -> tuple[int, str]:
    """``tempfile.mkstemp`` (a new file, O_EXCL, mode 0o600) without importing tempfile (and
    shutil, random: 20 ms of a small file's run): random names from ``os.urandom``."""
    flags = (os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0))
    for _ in range(100):
        name = os.path.join(folder, f"{prefix}{os.urandom(6).hex()}{suffix}")
        try:
            return os.open(name, flags, 0o600), os.path.abspath(name)
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no unused temporary file name found")


def temp_path_for(dst: Path) -> Path:
    """A fresh, unused path next to ``dst`` that keeps ``dst``'s suffix (USD picks the
    file format from the suffix)."""
    dst = Path(dst)
    fd, name = _mkstemp(f".{dst.stem}{TMP_MARKER}{current_temp_tag()}", dst.suffix,
                        str(dst.parent) if str(dst.parent) else ".")
    os.close(fd)
    return Path(name)


def _final_mode(dst: Path) -> int:
    """Permissions for a new output: the existing file's when replacing one, else what
    ``open()`` would give (0o666 minus the umask), not mkstemp's private 0o600."""
    try:
        return os.stat(dst).st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def oserror(exc: OSError, dst) -> RotcleanIOError:
    cause = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        cause = "no space left on device"
    return RotcleanIOError(f"cannot write output: {cause}", path=dst)


def _backup(d: Path) -> Path | None:
    """A hard link to the existing ``d`` under a temporary name (None when ``d`` does not
    exist or the file system has no hard links)."""
    if not d.exists():
        return None
    b = temp_path_for(d)
    try:
        os.unlink(b)
        os.link(d, b)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(b)
        return None
    return b


def _replace_all(tmps: list[Path], dsts: list[Path]) -> None:
    """Rename every temporary onto its destination. With several files (a .gltf and its
    .bin), a rename failing halfway puts the files already replaced back (from hard-link
    backups) or removes the ones that are new, so the set stays the consistent original."""
    if len(dsts) == 1:
        os.replace(tmps[0], dsts[0])
        return
    backups = [_backup(d) for d in dsts]
    done = 0
    try:
        for t, d in zip(tmps, dsts):
            os.replace(t, d)
            done += 1
    except BaseException:
        for d, b in list(zip(dsts, backups))[:done]:
            with contextlib.suppress(OSError):
                if b is not None:
                    os.replace(b, d)
                else:
                    os.unlink(d)
        raise
    finally:
        for b in backups:
            if b is not None:
                with contextlib.suppress(OSError):
                    os.unlink(b)


@contextlib.contextmanager
def atomic_outputs(dsts: list[Path], *, overwrite: bool = False) -> Iterator[list[Path]]:
    """Yield temporary paths for ``dsts``; on success fsync and rename each onto its final
    path (the last one last, so a .gltf appears only after its .bin); on any failure remove
    the temporaries and leave the destinations untouched."""
    dsts = [Path(d) for d in dsts]
    for d in dsts:
        check_writable(d, overwrite=overwrite)
    tmps: list[Path] = []
    try:
        try:
            for d in dsts:
                tmps.append(temp_path_for(d))
        except OSError as exc:
            raise oserror(exc, dsts[len(tmps)]) from exc
        yield tmps
        try:
            for t, d in zip(tmps, dsts):
                _fsync(t)
                os.chmod(t, _final_mode(d))
            _replace_all(tmps, dsts)
            with contextlib.suppress(OSError):
                dirfd = os.open(dsts[-1].parent if str(dsts[-1].parent) else ".", os.O_RDONLY)
                try:
                    os.fsync(dirfd)
                finally:
                    os.close(dirfd)
        except OSError as exc:
            raise oserror(exc, dsts[0]) from exc
    except BaseException:
        for t in tmps:
            with contextlib.suppress(OSError):
                os.unlink(t)
        raise
