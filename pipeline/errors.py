"""Error types of rotclean.

Every error a user can cause (a bad file, a bad option, an output that cannot be written)
is a :class:`RotcleanError`. Subclasses also inherit the matching built-in so callers can
catch ``ValueError`` / ``OSError`` as usual. ``str(err)`` is one line that names the file,
the target (USD-style ``</Rig/Arm.xformOp:rotateXYZ>`` or glTF-style
``animations[0].channels[3] (node "arm")``) where known, and the cause.
"""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

__all__ = [
    "RotcleanError",
    "InputError",
    "FormatError",
    "ChannelDataError",
    "UnsafePathError",
    "UnsupportedError",
    "RotcleanIOError",
    "OutputExistsError",
    "MissingDependencyError",
    "OptionError",
    "context",
]


class RotcleanError(Exception):
    """Root of all rotclean errors. ``path`` is the file, ``target`` the channel (both optional)."""

    def __init__(self, message: str, *, path: str | os.PathLike | None = None,
                 target: str | None = None):
        self.message = " ".join(str(message).split())  # always one line
        self.path = os.fspath(path) if path is not None else None
        self.target = target
        super().__init__(self.__str__())

    def __str__(self) -> str:
        parts = []
        if self.path:
            parts.append(self.path)
        if self.target:
            parts.append(self.target)
        parts.append(self.message)
        return ": ".join(parts)

    def locate(self, *, path=None, target: str | None = None) -> "RotcleanError":
        """Name ``path`` and ``target`` where the raiser did not know them; returns self.
        Call it through :func:`context`, the one place that adds context to errors."""
        if path is not None and self.path is None:
            self.path = os.fspath(path)
        if target is not None and self.target is None:
            self.target = target
        self.args = (self.__str__(),)
        return self


@contextlib.contextmanager
def context(*, path=None, target: str | None = None) -> Iterator[None]:
    """A :class:`RotcleanError` raised inside names ``path`` (the file) and ``target`` (the
    channel) unless it already names its own: lower layers raise with what they know and
    the caller that knows the file or channel wraps the call.

        with context(path=src):
            asset = fmt.read(src)
    """
    try:
        yield
    except RotcleanError as exc:
        exc.locate(path=path, target=target)
        raise


class InputError(RotcleanError, ValueError):
    """The input file's content is bad."""


class FormatError(InputError):
    """The file is not a readable glTF/USD file (corrupt, truncated, wrong magic, bad JSON...)."""


class ChannelDataError(InputError):
    """A rotation channel holds data that cannot be cleaned (NaN/zero quaternion, bad times...)."""


class UnsafePathError(InputError):
    """A file refers to a path outside its own folder (``../`` escape or absolute path)."""


class UnsupportedError(InputError):
    """The file uses a feature rotclean does not handle."""


class RotcleanIOError(RotcleanError, OSError):
    """A file could not be read or written (missing, permission, disk full...)."""


class OutputExistsError(RotcleanIOError, FileExistsError):
    """The output exists and ``overwrite`` was not given."""


class MissingDependencyError(RotcleanError, ImportError):
    """An optional dependency needed for this operation is not installed."""


class OptionError(RotcleanError, ValueError):
    """An option value is invalid (e.g. ``fps <= 0``)."""
