"""The in-memory asset: the rotation channels of one file plus the format's native document.

An :class:`Asset` is what ``pipeline.read`` returns and ``pipeline.write`` takes. Its channels
are immutable :class:`~pipeline.model.RotationChannel` objects; cleaning replaces them in
``asset.channels`` (same order, same ``key``) and the format module's writer puts every
channel whose values changed back where it came from.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .model import RotationChannel
from .core.problems import Problem


@dataclass
class Asset:
    path: Path | None          # where it was read from (None for an in-memory document)
    format: str                # "gltf" or "usd"
    channels: list[RotationChannel]
    native: Any = None         # pygltflib.GLTF2 / pxr.Usd.Stage / format module's own state
    warnings: list[Problem] = field(default_factory=list)   # file-level problems found on read
    original: dict[Any, RotationChannel] = field(default_factory=dict)  # key -> channel as read

    def __post_init__(self):
        if not self.original:
            self.original = {c.key: c for c in self.channels}

    def changed_channels(self) -> list[RotationChannel]:
        """Channels that are not the very object read from the file."""
        return [c for c in self.channels if self.original.get(c.key) is not c]

    def __repr__(self) -> str:
        return f"Asset({self.path}, {self.format}, {len(self.channels)} rotation channels)"
