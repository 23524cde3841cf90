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
from ..usd_version import diagnostic_trap

__all__ = ["usd_call", "tf_message"]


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


@contextlib.contextmanager
def usd_call(path, action: str, error_cls: type[RotcleanError] = FormatError) -> Iterator[None]:
    """Run a block of USD calls with its diagnostics trapped (kept off stderr).

    A ``Tf.ErrorException``, or a USD error posted without raising, becomes
    ``error_cls("<action>: <cause>", path=path)``; USD warnings are dropped.
    """
    with diagnostic_trap(Tf) as trap:
        try:
            yield
        except Tf.ErrorException as exc:
            trap.Clear()
            raise error_cls(f"{action}: {tf_message(exc)}", path=path) from None
        errors = [_tidy(e.commentary) for e in trap.GetErrors()]
        trap.Clear()
    if errors:
        raise error_cls(f"{action}: {errors[0]}", path=path)
