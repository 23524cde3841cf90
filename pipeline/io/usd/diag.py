"""USD diagnostics -> rotclean errors.

USD reports problems three ways: it raises ``Tf.ErrorException``, it returns ``None`` /
``False``, and it prints warnings and errors to stderr through its diagnostic manager.
:func:`usd_call` traps all three (``Tf.DiagnosticTrap`` keeps USD's own diagnostics off
stderr) and turns failures into one-line :class:`~pipeline.errors.RotcleanError` messages
naming the file and the cause.
"""
from __future__ import annotations

import contextlib
import re
from typing import Iterator

from pxr import Tf

from ...errors import FormatError, RotcleanError

__all__ = ["usd_call", "tf_message", "Trapped"]


#: distinct USD error texts kept in one message (a failing write repeats the same few)
MAX_PARTS = 3
_NAMESPACE = re.compile(r"pxrInternal_v\d+(?:_\d+)*__pxrReserved__(?:::|_)")


def _tidy(text) -> str:
    """One line, without USD's internal C++ namespace (``pxrInternal_v0_26_11__...::``)."""
    return _NAMESPACE.sub("", " ".join(str(text).split()))


def tf_message(exc: BaseException) -> str:
    """The human part of a ``Tf.ErrorException`` (its errors' commentary), one line."""
    parts = []
    for arg in getattr(exc, "args", ()):
        text = getattr(arg, "commentary", None)
        parts.append(str(text if text is not None else arg))
    unique = list(dict.fromkeys(_tidy(p) for p in parts if p and p.strip()))
    msg = "; ".join(unique[:MAX_PARTS]) or type(exc).__name__
    if len(unique) > MAX_PARTS:
        msg += f" (and {len(unique) - MAX_PARTS} more)"
    return msg


class Trapped:
    """What a :func:`usd_call` block trapped: USD warnings and (non-raised) errors."""

    def __init__(self):
        self.warnings: list[str] = []
        self.errors: list[str] = []


@contextlib.contextmanager
def usd_call(path, action: str, error_cls: type[RotcleanError] = FormatError,
             *, fail_on_errors: bool = True) -> Iterator[Trapped]:
    """Run a block of USD calls with its diagnostics trapped.

    A ``Tf.ErrorException`` (or a USD error posted without raising, when ``fail_on_errors``)
    becomes ``error_cls("<action>: <cause>", path=path)``. USD warnings are collected in the
    yielded :class:`Trapped` and kept off stderr.
    """
    trapped = Trapped()
    with Tf.DiagnosticTrap() as trap:
        try:
            yield trapped
        except Tf.ErrorException as exc:
            trap.Clear()
            raise error_cls(f"{action}: {tf_message(exc)}", path=path) from None
        finally:
            trapped.warnings = [_tidy(w.commentary) for w in trap.GetWarnings()]
            trapped.errors = [_tidy(e.commentary) for e in trap.GetErrors()]
            trap.Clear()
    if fail_on_errors and trapped.errors:
        raise error_cls(f"{action}: {trapped.errors[0]}", path=path)
