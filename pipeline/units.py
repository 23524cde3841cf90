"""Tolerances with units: ``"0.05deg"``, ``"1e-3rad"``, or a bare number of degrees.

Lengths (``"0.5mm"``: the largest vertex displacement in world space) are parsed by
:mod:`pipeline.lengths` and measured by :mod:`pipeline.world`; :func:`parse_angle` refuses
them with a one-line error.
"""
from __future__ import annotations

import math
import re

from .errors import OptionError

__all__ = ["parse_angle", "format_angle"]

_ANGLE = {"deg": math.pi / 180.0, "°": math.pi / 180.0, "rad": 1.0, "mrad": 1e-3,
          "arcmin": math.pi / 10800.0, "arcsec": math.pi / 648000.0}
_LENGTH = ("mm", "cm", "m", "um", "in", "ft")
_TEXT = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z°]*)\s*$")


def parse_angle(value, name: str = "reduce") -> float:
    """An angle tolerance in radians from ``value``: a number (degrees) or a string with a
    unit (``deg``, ``rad``, ``mrad``, ``arcmin``, ``arcsec``; none: degrees). Must be finite
    and >= 0. Raises :class:`~pipeline.errors.OptionError` with a one-line message."""
    if isinstance(value, bool):
        raise OptionError(f"Expected `{name}` to be an angle such as 0.05deg, got {value!r}")
    if isinstance(value, (int, float)):
        num, unit = float(value), "deg"
    elif isinstance(value, str):
        m = _TEXT.match(value)
        if not m:
            raise OptionError(f"Expected `{name}` to be an angle such as 0.05deg or 1e-3rad, "
                              f"got {value!r}")
        num, unit = float(m.group(1)), (m.group(2) or "deg").lower()
        if unit in _LENGTH:
            raise OptionError(f"`{name}` {value!r} is a length, not an angle; lengths take m, "
                              f"cm, mm, um or u (scene units), e.g. 0.5mm")
        if unit not in _ANGLE:
            raise OptionError(f"`{name}` {value!r}: unknown unit {m.group(2)!r}; use "
                              f"deg or rad (e.g. 0.05deg, 1e-3rad)")
    else:
        raise OptionError(f"Expected `{name}` to be an angle such as 0.05deg, got "
                          f"{type(value).__name__}")
    rad = num * _ANGLE[unit]
    if not (math.isfinite(rad) and rad >= 0):
        raise OptionError(f"Expected `{name}` to be a finite angle >= 0, got {value!r}")
    if rad > math.pi:
        raise OptionError(f"Expected `{name}` to be at most 180deg, got {value!r}")
    return rad


def format_angle(rad: float) -> str:
    """``"0.05deg"`` style text of an angle in radians (for messages and reports)."""
    return f"{math.degrees(rad):.6g}deg"
