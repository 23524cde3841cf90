"""Format registry: one :class:`Format` record per file format, chosen by suffix.

The records are declared here, so the suffixes and what each format can do are known without
importing a format's third-party dependency (pygltflib, usd-core); the implementation
module is imported on first use. A missing dependency fails then, saying what to install
(trimesh's ``exchange/load.py`` registry is the model).

A format's implementation module provides ``read(path) -> Asset`` and
``write(asset, dst, *, overwrite, options)``, plus the functions its capabilities name:

* ``in_place``: ``write_in_place(asset, *, options)`` edits the layers that hold the samples
  (without it, ``--in-place`` rewrites the file with ``write``);
* ``override``: ``write_override(asset, layer_path, *, overwrite)`` writes a new layer that
  sublayers the input and holds only the cleaned opinions;
* ``stream``: ``stream_file(src, dst, fn, *, overwrite, options) -> warnings`` cleans channel
  by channel without holding an :class:`~pipeline.asset.Asset` (what ``clean_file`` runs).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from ..errors import MissingDependencyError, UnsupportedError

__all__ = ["Format", "FORMATS", "SUFFIXES", "register", "format_for", "by_name"]


@dataclass(frozen=True)
class Format:
    name: str                   #: ``Asset.format`` of what it reads ("gltf", "usd")
    suffixes: tuple[str, ...]   #: lowercase, with the dot
    module: str                 #: implementation module, imported on first use
    requires: str               #: pip package of its third-party dependency
    in_place: bool = False      #: has ``write_in_place``
    override: bool = False      #: has ``write_override``
    stream: bool = False        #: has ``stream_file``
    #: resample grid rate when ``fps`` is not given; None: per file (USD: the stage's
    #: timeCodesPerSecond, one sample per time code), carried by each channel's meta
    default_fps: float | None = None
    #: ``write`` takes ``siblings`` (input -> output of the other files of a batch), so
    #: the paths between outputs point at each other
    siblings: bool = False

    def load(self) -> ModuleType:
        try:
            return importlib.import_module(self.module)
        except ImportError as exc:  # only a missing third-party dependency lands here
            if isinstance(exc, MissingDependencyError) or (
                    getattr(exc, "name", "") and exc.name.startswith("pipeline")):
                raise                       # e.g. usd_version: pxr too old, two USD builds
            raise MissingDependencyError(
                f"reading {self.name} files needs {self.requires}: pip install "
                f"{self.requires} ({exc})") from exc

    def read(self, path):
        return self.load().read(path)

    def write(self, asset, dst, *, overwrite: bool = False, options=None, siblings=None):
        extra = {"siblings": siblings} if siblings and self.siblings else {}
        return self.load().write(asset, dst, overwrite=overwrite, **_opts(options), **extra)

    def write_in_place(self, asset, *, options=None):
        if not self.in_place:
            return self.write(asset, asset.path, overwrite=True, options=options)
        return self.load().write_in_place(asset, **_opts(options))

    def write_override(self, asset, layer_path, *, overwrite: bool = False):
        if not self.override:
            raise UnsupportedError(f"{self.name} has no override layers")
        return self.load().write_override(asset, layer_path, overwrite=overwrite)

    def stream_file(self, src, dst, fn, *, overwrite: bool = False, options=None,
                    workers: int = 1):
        if not self.stream:
            raise UnsupportedError(f"{self.name} has no streaming path")
        more = {"workers": workers} if workers > 1 else {}
        return self.load().stream_file(src, dst, fn, overwrite=overwrite, **_opts(options),
                                       **more)


def _opts(options) -> dict:
    return {} if options is None else {"options": options}


FORMATS: dict[str, Format] = {}      # suffix -> record
_BY_NAME: dict[str, Format] = {}


def register(fmt: Format) -> Format:
    for s in fmt.suffixes:
        FORMATS[s] = fmt
    _BY_NAME[fmt.name] = fmt
    return fmt


register(Format("gltf", (".gltf", ".glb"), "pipeline.io.gltf", "pygltflib",
                stream=True, default_fps=30.0))
register(Format("usd", (".usd", ".usda", ".usdc", ".usdz"), "pipeline.io.usd", "usd-core",
                in_place=True, override=True, siblings=True))

SUFFIXES = tuple(FORMATS)


def format_for(path) -> Format:
    """The format record for ``path``'s suffix; a clear error for unknown suffixes."""
    suffix = Path(path).suffix.lower()
    fmt = FORMATS.get(suffix)
    if fmt is None:
        raise UnsupportedError(
            f"unsupported file type {suffix or '(no suffix)'!r}; expected one of "
            f"{', '.join(SUFFIXES)}", path=path)
    return fmt


def by_name(name: str) -> Format:
    return _BY_NAME[name]
