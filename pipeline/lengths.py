"""Length tolerances: ``"0.5mm"``, ``"1cm"``, ``"0.001m"``, ``"2u"`` (scene units).

A length is converted to scene units with the file's metres per unit (glTF: 1; USD: the
stage's ``metersPerUnit``). ``u`` is the file's own unit, whatever it is.
(pipeline/units.py of issue 12 parses angles; :func:`is_length` tells the two apart.)
"""
from __future__ import annotations

import math
import re

from .errors import OptionError

__all__ = ["LENGTH_UNITS", "is_length", "parse_length", "to_scene_units", "format_length"]

#: metres per unit of each length suffix (``u``: scene units, resolved per file)
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "um": 1e-6, "u": None}
_TEXT = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]+)\s*$")


def is_length(value) -> bool:
    """True when ``value`` is a string ending in a length unit (``0.5mm``, ``2u``)."""
    if not isinstance(value, str):
        return False
    m = _TEXT.match(value)
    return bool(m) and m.group(2).lower() in LENGTH_UNITS


def parse_length(value, name: str = "reduce") -> tuple[float, str]:
    """``(number, unit)`` of a length tolerance such as ``"0.5mm"``; unit in
    :data:`LENGTH_UNITS`. Raises :class:`OptionError` (one line) for anything else or a
    value that is not finite and > 0."""
    m = _TEXT.match(value) if isinstance(value, str) else None
    if not m or m.group(2).lower() not in LENGTH_UNITS:
        raise OptionError(f"Expected `{name}` to be a length such as 0.5mm, 1cm, 0.001m or 2u "
                          f"(scene units), got {value!r}")
    num = float(m.group(1))
    if not (math.isfinite(num) and num > 0):
        raise OptionError(f"Expected `{name}` to be a finite length > 0, got {value!r}")
    return num, m.group(2).lower()


def to_scene_units(value, meters_per_unit: float, name: str = "reduce") -> float:
    """A length tolerance in the scene units of a file with ``meters_per_unit``."""
    num, unit = parse_length(value, name)
    mpu = LENGTH_UNITS[unit]
    if mpu is None:
        return num
    return num * mpu / float(meters_per_unit)


def format_length(units: float, meters_per_unit: float) -> str:
    """``"0.42mm"`` text of a length in scene units."""
    m = units * meters_per_unit
    if m == 0:
        return "0mm"
    if abs(m) >= 1:
        return f"{m:.4g}m"
    if abs(m) >= 0.01:
        return f"{m * 100:.4g}cm"
    return f"{m * 1000:.4g}mm"
