"""The checks on paths every command and API call shares, each with one wording: the input
exists and is a readable file, the output is free (or ``overwrite``), the output's folder
exists, the destination's suffix belongs to the format."""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import OptionError, OutputExistsError, RotcleanIOError


def check_input(path) -> Path:
    """``path`` as a Path, or a one-line error: missing, a folder, or unreadable."""
    p = Path(path)
    if not p.exists():
        raise RotcleanIOError("file not found", path=p)
    if p.is_dir():
        raise RotcleanIOError("is a folder, expected a file", path=p)
    if not os.access(p, os.R_OK):
        raise RotcleanIOError("permission denied", path=p)
    return p


def check_output_free(dst, *, overwrite: bool) -> None:
    """An existing output is refused unless ``overwrite``."""
    if not overwrite and Path(dst).exists():
        raise OutputExistsError("output exists (overwrite=True replaces it)", path=dst)


def check_writable(dst, *, overwrite: bool) -> None:
    """The output is free and its folder exists."""
    dst = Path(dst)
    check_output_free(dst, overwrite=overwrite)
    parent = dst.parent if str(dst.parent) else Path(".")
    if not parent.is_dir():
        raise RotcleanIOError(f"output folder {str(parent)!r} does not exist", path=dst)


def check_destination(fmt, dst) -> Path:
    """``dst`` ends in one of the suffixes of ``fmt`` (a :class:`pipeline.io.Format`):
    rotclean writes a file in the format it read."""
    dst = Path(dst)
    if dst.suffix.lower() not in fmt.suffixes:
        raise OptionError(
            f"cannot write {fmt.name} to a {dst.suffix or 'suffix-less'} file; rotclean keeps "
            f"the format (use {' or '.join(fmt.suffixes)})", path=dst)
    return dst
