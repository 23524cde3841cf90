"""Stable problem codes and the :class:`Problem` record (pure Python, no dependencies).

Problems found in an asset are *reported*, not raised. Codes are a contract: tools parse them.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict
import math
from typing import Any

ERROR = "error"
WARNING = "warning"


@dataclass(frozen=True)
class Check:
    """One named check (OpenUSD's named validators are the model): its stable ``code``, its
    ``severity``, whether ``clean`` fixes it, whether ``inspect`` shows it as a column (and
    the JSON channel rows count it under its own key), and a one-line description."""
    code: str
    severity: str
    fixable: bool
    column: bool
    description: str
    #: for an ERROR: what the message says when this problem stops ``clean`` on a channel
    stops_clean: str = ""


#: every problem code rotclean reports, in display order. Adding a check = one entry here
#: and one detector (core/diagnostics.py, or a format reader for file-level problems).
REGISTRY: dict[str, Check] = {}


def _check(code: str, severity: str, fixable: bool, description: str, *,
           column: bool = False, stops_clean: str = "") -> str:
    REGISTRY[code] = Check(code, severity, fixable, column, description, stops_clean)
    return code


SIGN_FLIPS = _check("sign_flips", WARNING, True, column=True, description=(
    "steps with negative quaternion dot (long way round)"))
EULER_JUMPS = _check("euler_jumps", WARNING, True, column=True, description=(
    "Euler steps that an equivalent triple makes shorter"))
NON_UNIT = _check("non_unit", WARNING, True, column=True, description=(
    "quaternion keys whose norm is off 1 by more than a tolerance"))
AMBIGUOUS_180 = _check("ambiguous_180", WARNING, False, column=True, description=(
    "steps of ~180 deg: the shortest path is undefined"))
AMBIGUOUS_EULER_STEP = _check("ambiguous_euler_step", WARNING, False, column=True, description=(
    "Euler steps kept as authored although an equivalent triple is shorter (a deliberate turn "
    "between keys, or a wrap with no evidence; --euler-filter always unrolls them)"))
UNSUPPORTED = _check("unsupported", WARNING, False, column=True, description=(
    "a rotation rotclean saw but does not handle (spline, clips, matrix...); left unchanged"))
ZERO_QUAT = _check("zero_quat", ERROR, False, description=(
    "zero-length quaternion keys are not rotations"),
    stops_clean="zero-length quaternion (not a rotation)")
NAN_VALUES = _check("nan", ERROR, False, description="keys with NaN/inf values or times",
                    stops_clean="non-finite value (NaN or inf)")
NON_INCREASING_TIMES = _check("non_increasing_times", ERROR, False, description=(
    "key times not strictly increasing"), stops_clean="key times are not strictly increasing")
DUPLICATE_TIMES = _check("duplicate_times", WARNING, False, column=True, description=(
    "two consecutive keys at the same time (a step: the later key holds from that time)"))
RESAMPLE_ERROR = _check("resample_error", WARNING, False, description=(
    "resampling moves the playback by more than --max-resample-error"))
UNDERSAMPLED = _check("undersampled", WARNING, False, description=(
    "a resampled grid step turns by more than 90 deg: the grid is too coarse for the motion"))
PRECISION_LOSS = _check("precision_loss", WARNING, False, description=(
    "cleaned values the storage type cannot hold accurately"))

MATRIX_SHRINK = _check("matrix_shrink", WARNING, True, column=True, description=(
    "matrix steps whose component-wise interpolation shrinks the object by more than 1%"))
MATRIX_NOT_RIGID = _check("matrix_not_rigid", WARNING, False, column=True, description=(
    "matrix keys that are not a rotation times a scale (shear, mirroring); kept as authored"))
NOT_RESAMPLED = _check("not_resampled", WARNING, False, description=(
    "kept its keys under --resample (value clips: keys in clip time; splines)"))
UNRESOLVED_ASSET = _check("unresolved_asset", WARNING, False, description=(
    "a reference, payload or sublayer that does not resolve; what composes is still cleaned"))

CODES = tuple(REGISTRY)
#: the codes ``inspect`` shows as columns and the JSON channel rows count by name
COLUMNS = tuple(c for c, chk in REGISTRY.items() if chk.column)


@dataclass(frozen=True)
class Problem:
    """One kind of problem on one target.

    ``count`` is how many keys/steps have it; ``first_times`` the first few times (seconds)
    where it occurs; ``first_indices`` the matching key indices (for a step, the index of the
    key the step arrives at).
    """
    code: str
    target: str
    count: int
    severity: str | None = None      # None: the code's registry severity
    message: str = ""
    first_times: tuple[float, ...] = ()
    first_indices: tuple[int, ...] = ()
    fixable: bool | None = None      # None: whether ``clean`` fixes the code (registry)

    def __post_init__(self):
        check = REGISTRY[self.code]            # an unregistered code is a programming error
        if self.severity is None:
            object.__setattr__(self, "severity", check.severity)
        if self.fixable is None:
            object.__setattr__(self, "fixable", check.fixable)
        if not self.message:
            object.__setattr__(self, "message", check.description)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        # NaN/inf are not JSON: a non-finite key time is reported as null
        d["first_times"] = [float(t) if math.isfinite(t) else None for t in self.first_times]
        d["first_indices"] = [int(i) for i in self.first_indices]
        return d

    def __str__(self) -> str:
        where = ""
        if self.first_times:
            shown = ", ".join(f"{t:g}s" for t in self.first_times[:3])
            where = f" (first at {shown})"
        msg = f" {self.message}" if self.message else ""
        return f"{self.target}: {self.code}: {self.count}{where}{msg}"
