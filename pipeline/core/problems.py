"""Stable problem codes and the :class:`Problem` record (pure Python, no dependencies).

Problems found in an asset are *reported*, not raised. Codes are a contract: tools parse them.
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict
import math
from typing import Any

# codes (stable)
SIGN_FLIPS = "sign_flips"            # consecutive quaternion keys with negative dot
EULER_JUMPS = "euler_jumps"          # Euler steps that a nearer equivalent triple would shorten
NON_UNIT = "non_unit"                # quaternion keys whose norm is off 1 by more than a tolerance
ZERO_QUAT = "zero_quat"              # quaternion keys of (near) zero norm: not a rotation
NAN_VALUES = "nan"                   # NaN/inf in values or times
AMBIGUOUS_180 = "ambiguous_180"      # steps of ~180 deg (|dot| < 1e-6): shortest path undefined
NON_INCREASING_TIMES = "non_increasing_times"
UNSUPPORTED = "unsupported"          # a rotation the tool saw but does not handle (spline, clips...)
PRECISION_LOSS = "precision_loss"    # cleaned values the storage type cannot hold accurately

CODES = (SIGN_FLIPS, EULER_JUMPS, NON_UNIT, ZERO_QUAT, NAN_VALUES, AMBIGUOUS_180,
         NON_INCREASING_TIMES, UNSUPPORTED, PRECISION_LOSS)

ERROR = "error"
WARNING = "warning"
INFO = "info"
SEVERITIES = (ERROR, WARNING, INFO)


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
    severity: str = WARNING
    message: str = ""
    first_times: tuple[float, ...] = ()
    first_indices: tuple[int, ...] = ()
    fixable: bool = True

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
