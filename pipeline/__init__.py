"""rotclean: clean rotation animation in USD and glTF assets.

    >>> import pipeline
    >>> report = pipeline.clean_file("in.glb", "out.glb")          # doctest: +SKIP

See README.md for the API.
"""
from .errors import *  # noqa: F401,F403
from .model import RotationChannel  # noqa: F401
from .options import CleanOptions, DEFAULTS  # noqa: F401
from .report import ChannelReport, FileReport, Problem  # noqa: F401

__version__ = "0.1.0"

_API = ("read", "clean", "write", "clean_file", "inspect", "check", "clean_stage", "clean_gltf")

# Imported eagerly (not via __getattr__): the submodule pipeline/clean.py would otherwise
# shadow the function `pipeline.clean` as soon as anything imports it. This costs nothing
# extra (numpy is already loaded by the report types) and still never imports pxr or
# pygltflib: format modules load on first use.
from .api import (read, clean, write, clean_file, inspect, check,  # noqa: E402,F401
                  clean_stage, clean_gltf)


def __getattr__(name):
    if name == "clean_many":  # pipeline/many.py: batches on a local pool or a Dask cluster
        from .many import clean_many
        return clean_many
    if name == "core":
        import importlib
        return importlib.import_module(".core", __name__)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
