"""Reports: plain data objects that serialise to JSON.

``ChannelReport`` per rotation channel, ``FileReport`` per file. Field names are a contract
(the CLI's ``--json`` prints exactly ``FileReport.to_dict()``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from .core.problems import COLUMNS, CODES, ERROR, WARNING, Problem

__all__ = ["Problem", "ChannelReport", "FileReport", "short_target"]

#: targets longer than this are shortened for display (tables, plot titles); JSON keeps them
SHORT_TARGET = 60


def short_target(target: str, width: int = SHORT_TARGET) -> str:
    """``target`` for display in ``width`` characters: a long USD joint path keeps its last
    joints (``</Anim.rotations[joint ".../Forearm/Hand"]>``), a long prim path its last
    prims (``</.../Arm/Hand.xformOp:orient>``). Full targets stay in ``--json``."""
    if len(target) <= width:
        return target
    head, sep, joint = target.partition('[joint "')
    if sep:
        path = joint.rstrip('"]>')
        room = width - len(head) - len(sep) - len('"]>') - 4
        parts = path.split("/")
        kept = []
        while parts and len("/".join([parts[-1], *kept])) <= max(room, len(parts[-1])):
            kept.insert(0, parts.pop())
        return f'{head}{sep}{".../" if parts else ""}{"/".join(kept)}"]>'
    if target.startswith("</") and target.endswith(">"):
        prim, dot, prop = target[2:-1].partition(".")
        parts = prim.split("/")
        kept = []
        room = width - len(prop) - 8
        while parts and len("/".join([parts[-1], *kept])) <= max(room, len(parts[-1])):
            kept.insert(0, parts.pop())
        return f"</{'.../' if parts else ''}{'/'.join(kept)}{dot}{prop}>"
    return target[: width - 3] + "..."


@dataclass
class ChannelReport:
    target: str
    representation: str
    order: str | None
    interpolation: str
    keys_in: int
    keys_out: int
    time_range: tuple[float, float] | None = None
    sign_flips_fixed: int = 0
    euler_jumps_fixed: int = 0
    non_unit_fixed: int = 0
    samples_changed: int = 0
    #: matrix steps that shrank by more than 1%, refined by inserted keys
    matrix_shrink_fixed: int = 0
    resampled: str | None = None
    problems: list[Problem] = field(default_factory=list)
    #: ``reduce``: the interpolation written (LINEAR / STEP / CUBICSPLINE), the measured
    #: largest playback error (degrees) and, for channels sharing one time axis (USD
    #: SkelAnimation joints), the keys this channel alone needs (``keys_out`` is the union)
    reduced: str | None = None
    reduce_error_deg: float | None = None
    keys_needed: int | None = None
    #: resampled channels: largest angle (degrees) between input and output playback
    resample_error_deg: float | None = None
    #: with a length tolerance (pipeline.world): largest distance of the vertices the
    #: channel's joint moves from it, and their largest displacement vs the input (scene
    #: units); None otherwise (and then absent from to_dict)
    shell_radius: float | None = None
    world_error: float | None = None

    @property
    def keys(self) -> int:
        return self.keys_in

    @property
    def changed(self) -> bool:
        return bool(self.samples_changed or self.sign_flips_fixed or self.euler_jumps_fixed
                    or self.non_unit_fixed or self.resampled or self.matrix_shrink_fixed
                    or (self.reduced and (self.keys_out != self.keys_in
                                          or self.reduced != self.interpolation)))

    def unfixable_warnings(self) -> list[Problem]:
        """Problems ``clean`` cannot fix (``ambiguous_180``, ``unsupported``...): they remain
        in the output and are worth a look."""
        return [p for p in self.problems if p.severity == WARNING and not p.fixable]

    def counts(self) -> dict[str, int]:
        """Problem counts by code (every code present, 0 when absent)."""
        c = {code: 0 for code in CODES}
        for p in self.problems:
            c[p.code] = c.get(p.code, 0) + p.count
        return c

    def to_dict(self) -> dict[str, Any]:
        counts = self.counts()
        first = {p.code: p.to_dict()["first_times"] for p in self.problems}
        return {
            "target": self.target,
            "representation": self.representation,
            "order": self.order,
            "interpolation": self.interpolation,
            "keys": self.keys_in,
            "keys_in": self.keys_in,
            "keys_out": self.keys_out,
            "time_range": ([t if math.isfinite(t) else None for t in self.time_range]
                           if self.time_range else None),
            **{code: counts[code] for code in COLUMNS},
            "first_times": first,
            "sign_flips_fixed": self.sign_flips_fixed,
            "euler_jumps_fixed": self.euler_jumps_fixed,
            "non_unit_fixed": self.non_unit_fixed,
            "matrix_shrink_fixed": self.matrix_shrink_fixed,
            "samples_changed": self.samples_changed,
            "resampled": self.resampled,
            "reduced": self.reduced,
            "reduce_error_deg": self.reduce_error_deg,
            "keys_needed": self.keys_needed,
            "resample_error_deg": self.resample_error_deg,
            "problems": [p.to_dict() for p in self.problems],
            "warnings": [str(p) for p in self.unfixable_warnings()],
            **({"shell_radius": self.shell_radius, "world_error": self.world_error}
               if self.world_error is not None else {}),
        }


@dataclass
class FileReport:
    input: str
    output: str | None = None
    status: str = "ok"          # "ok" | "error"
    error: str | None = None
    format: str | None = None
    channels: list[ChannelReport] = field(default_factory=list)
    warnings: list[Problem] = field(default_factory=list)   # file-level (unsupported attrs...)
    elapsed: float = 0.0
    dry_run: bool = False
    #: file sizes (the main file plus its external buffers), input and written output
    bytes_in: int | None = None
    bytes_out: int | None = None
    #: with a length tolerance: pipeline.world's bound and measured largest displacement
    #: (tolerance, world_error, their _m forms, meters_per_unit, keys_in/out); else None
    world: dict | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def all_problems(self) -> list[Problem]:
        out = list(self.warnings)
        for c in self.channels:
            out.extend(c.problems)
        return out

    def needs_fixing(self) -> bool:
        """True when some problem is fixable by ``clean`` (or is an error)."""
        return any(p.fixable or p.severity == ERROR for p in self.all_problems())

    def has_warnings(self) -> bool:
        return any(p.severity in (WARNING, ERROR) for p in self.all_problems())

    @property
    def summary(self) -> dict[str, int]:
        return {
            "channels": len(self.channels),
            "sign_flips_fixed": sum(c.sign_flips_fixed for c in self.channels),
            "euler_jumps_fixed": sum(c.euler_jumps_fixed for c in self.channels),
            "non_unit_fixed": sum(c.non_unit_fixed for c in self.channels),
            "matrix_shrink_fixed": sum(c.matrix_shrink_fixed for c in self.channels),
            "channels_changed": sum(1 for c in self.channels if c.changed),
            "keys_in": sum(c.keys_in for c in self.channels),
            "keys_out": sum(c.keys_out for c in self.channels),
            # keys kept only because channels share one time axis (USD SkelAnimation joints)
            "keys_shared_cost": sum(c.keys_out - c.keys_needed for c in self.channels
                                    if c.keys_needed is not None),
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "input": self.input,
            "output": self.output,
            "status": self.status,
            "error": self.error,
            "format": self.format,
            "dry_run": self.dry_run,
            "elapsed": round(self.elapsed, 6),
            "bytes_in": self.bytes_in,
            "bytes_out": self.bytes_out,
            "summary": self.summary,
            "warnings": [p.to_dict() for p in self.warnings],
            "channels": [c.to_dict() for c in self.channels],
            **({"world": self.world} if self.world is not None else {}),
        }

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), allow_nan=False, **kw)
