"""The Python API: read, clean, write, clean_file, inspect, check and the exporter hooks.

Option names and defaults are those of :class:`pipeline.options.CleanOptions` (the CLI uses
the same). Every function raises only :class:`pipeline.errors.RotcleanError` subclasses for
bad input.
"""
from __future__ import annotations

import contextlib
import os
import struct
import time
from pathlib import Path

from . import io as _io
from .asset import Asset
from .clean import fix_channel, inspect_channel
from .core.problems import UNSUPPORTED
from .errors import FormatError, OptionError, RotcleanError, context
from .io.paths import check_destination, check_input, check_output_free
from .options import CleanOptions, DEFAULTS
from .report import ChannelReport, FileReport

__all__ = ["read", "clean", "write", "clean_file", "inspect", "check", "clean_stage",
           "clean_gltf", "options_from"]


def options_from(options: CleanOptions | None = None, **kwargs) -> CleanOptions:
    """A CleanOptions from an existing one and/or keyword overrides."""
    if options is not None and not isinstance(options, CleanOptions):
        raise OptionError(f"Expected `options` to be a CleanOptions, got {type(options).__name__}")
    base = options or DEFAULTS
    if kwargs:
        return CleanOptions.from_kwargs(**{**base.__dict__, **kwargs})
    return base


#: built-in errors a format module could let out on a hostile document whose field has a type
#: or shape its checks missed. Only a safety net: the glTF reader and writer check every
#: field they use and raise a located FormatError (tests/test_fuzz.py asserts this net is
#: never hit for glTF inputs).
_MALFORMED = (TypeError, KeyError, AttributeError, IndexError, ValueError, OverflowError,
              ZeroDivisionError, RecursionError, struct.error)


@contextlib.contextmanager
def _file_context(path):
    """Errors out of a format module name ``path`` (:func:`pipeline.errors.context`), and,
    as the last line of defence for the contract "bad input raises RotcleanError only", a
    stray built-in error becomes a one-line FormatError naming it (``malformed file
    (TypeError: ...)``). Reaching the latter means a format module missed a check: the
    message names the file but not the field, so fix the check instead."""
    try:
        with context(path=path):
            yield
    except RotcleanError:
        raise
    except _MALFORMED as exc:
        text = " ".join(str(exc).split())[:200]
        raise FormatError(f"malformed file ({type(exc).__name__}: {text})", path=path) from exc


def read(path) -> Asset:
    """Read the rotation channels of a glTF or USD file."""
    with context(path=path):
        fmt = _io.format_for(path)
        p = check_input(path)
    with _file_context(p):
        return fmt.read(p)


def clean(asset: Asset, options: CleanOptions | None = None, **kwargs) -> FileReport:
    """Clean every rotation channel of ``asset`` in memory; returns the report.

    ``asset.channels`` is updated (channels that need no change stay the same objects)."""
    opts = options_from(options, **kwargs)
    _io.by_name(asset.format)  # an unknown format is a programming error: fail first
    opts.check_format(asset.format)
    t0 = time.perf_counter()
    report = FileReport(input=str(asset.path) if asset.path else "<memory>", format=asset.format,
                        warnings=list(asset.warnings))
    with context(path=asset.path):
        for i, ch in enumerate(asset.channels):
            new, rep = fix_channel(ch, opts, default_fps=ch.meta.get("default_fps"))
            asset.channels[i] = new
            report.channels.append(rep)
        if opts.reduce_length is not None:   # a length: vertices in world space (issue 13)
            from .world import reduce_cleaned
            reduce_cleaned(asset, report, opts.reduce_length)
        elif opts.reduce is not None:   # after every fix: joints sharing times reduce together
            from .reduce import reduce_channels
            asset.channels[:] = reduce_channels(asset.channels, report.channels, opts)
    report.elapsed = time.perf_counter() - t0
    return report


def write(asset: Asset, path, *, overwrite: bool = False, options: CleanOptions | None = None,
          **kwargs) -> None:
    """Write ``asset`` to ``path`` (format from the suffix; must be the asset's own format)."""
    opts = options_from(options, **kwargs)
    fmt = _io.by_name(asset.format)
    dst = check_destination(fmt, path)
    with _file_context(asset.path or dst), context(path=dst):
        fmt.write(asset, dst, overwrite=overwrite, options=opts)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _check_destinations(fmt: _io.Format, src: Path, dst, in_place: bool, override,
                        overwrite: bool, dry_run: bool):
    """The one check of where ``clean_file`` writes: exactly one destination, of the input's
    format, not the input itself, and free unless ``overwrite``."""
    chosen = (dst is not None) + bool(in_place) + (override is not None)
    if chosen > 1 or (chosen == 0 and not dry_run):
        raise OptionError("give exactly one of an output path, in_place=True or override=LAYER",
                          path=src)
    if dst is not None:
        dst = check_destination(fmt, dst)
        if _same_file(src, dst):
            raise OptionError("output is the input; use in_place=True to modify the input",
                              path=src)
        check_output_free(dst, overwrite=overwrite)
    if override is not None:
        override = Path(override)
        if not fmt.override:
            raise OptionError(f"override layers are for USD files (a layer that sublayers the "
                              f"input); write {fmt.name} to an output path", path=src)
        if _same_file(src, override):
            raise OptionError("the override layer cannot be the input", path=src)
        check_output_free(override, overwrite=overwrite)
    return dst, override


def clean_file(src, dst=None, *, in_place: bool = False, override=None, overwrite: bool = False,
               dry_run: bool = False, options: CleanOptions | None = None, siblings=None,
               **kwargs) -> FileReport:
    """Read ``src``, clean it and write the result; returns the report.

    Exactly one destination: ``dst`` (a new file, same format family as ``src``),
    ``in_place=True`` (replace the input; for USD, the layer holding the samples) or
    ``override`` (USD: a new layer that sublayers the input and holds only the cleaned
    opinions). An existing output is refused without ``overwrite=True``; the input is never
    modified unless ``in_place``. ``dry_run=True`` does everything but write (so it fails
    where the real run would, e.g. on an existing output) and ``dst`` may then be omitted.
    Clean options (``resample``, ``fps``, ``euler_filter`` ...) as in :func:`clean`.
    ``siblings`` (input path -> output path of the other files of a batch): USD asset paths
    to those files point at their outputs."""
    opts = options_from(options, **kwargs)
    t0 = time.perf_counter()
    src = Path(src)
    with context(path=src):
        fmt = _io.format_for(src)
        opts.check_format(fmt.name)
        dst, override = _check_destinations(fmt, src, dst, in_place, override, overwrite,
                                            dry_run)
    bytes_in = _file_bytes(src)
    if override is None and fmt.stream and opts.reduce_length is None:
        # (a length tolerance poses every joint together: the Asset path)
        report = _clean_streamed(fmt, src, None if dry_run else (src if in_place else dst),
                                 opts, overwrite=overwrite or in_place, file_bytes=bytes_in)
        report.dry_run = dry_run
        report.bytes_in = bytes_in
        report.bytes_out = _file_bytes(report.output) if report.output else None
        report.elapsed = time.perf_counter() - t0
        return report
    asset = read(src)
    report = clean(asset, opts)
    report.input = str(src)
    report.dry_run = dry_run
    if not dry_run:
        with _file_context(src):
            if in_place:
                written = fmt.write_in_place(asset, options=opts)
                # the files rewritten (USD: the layers holding the samples), else the input
                report.output = ", ".join(map(str, written or ())) or str(src)
            elif override is not None:
                fmt.write_override(asset, override, overwrite=overwrite)
                report.output = str(override)
            else:
                fmt.write(asset, dst, overwrite=overwrite, options=opts, siblings=siblings)
                report.output = str(dst)
    report.bytes_in = bytes_in
    report.bytes_out = _file_bytes(report.output) if report.output else None
    report.elapsed = time.perf_counter() - t0
    return report


def _file_bytes(path) -> int | None:
    """Size of a written file plus, for a ``.gltf``, its external (relative-URI) buffers;
    None when it cannot be measured (the report is informative, never a failure)."""
    try:
        p = Path(path)
        total = p.stat().st_size
        if p.suffix.lower() == ".gltf":
            import json
            from urllib.parse import unquote
            doc = json.loads(p.read_text(encoding="utf-8"))
            for b in doc.get("buffers") or []:
                uri = b.get("uri") if isinstance(b, dict) else None
                if isinstance(uri, str) and not uri.startswith("data:") and "://" not in uri:
                    f = (p.parent / unquote(uri)).resolve()
                    if f.is_file() and p.parent.resolve() in f.parents:
                        total += f.stat().st_size
        return int(total)
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def _clean_streamed(fmt: _io.Format, src: Path, dst, opts: CleanOptions, *,
                    overwrite: bool, file_bytes: int | None) -> FileReport:
    """:func:`clean_file` through the format's streaming path (glTF): each channel is decoded,
    cleaned and encoded for the output in turn, so only one is in memory as float64. Same
    output file and report as read + clean + write. A big file reduced where worker
    processes are allowed (:mod:`pipeline.offload`) has its big channels cleaned in
    them, several at once (``file_bytes``: the input's size, :func:`_file_bytes`)."""
    from . import offload
    with context(path=src):
        p = check_input(src)
    report = FileReport(input=str(src), format=fmt.name)
    workers = offload.workers_for(file_bytes, opts)
    reps = []

    def one(ch):   # patch: a fixed channel as its changed keys (the writer keeps the rest)
        new, rep = offload.clean_channel(ch, opts, default_fps=ch.meta.get("default_fps"),
                                         patch=True)
        reps.append((ch.key, rep))
        return new
    with _file_context(src), offload.active(workers):
        # (threads: one cleans here, two per worker process keep it fed: one channel being
        # cleaned there, the next one already sent)
        report.warnings = list(fmt.stream_file(p, dst, one, overwrite=overwrite, options=opts,
                                               workers=2 * workers - 1 if workers > 1 else 1))
    if workers > 1:              # threads finish in any order; channels are in document order
        reps.sort(key=lambda kr: kr[0])
    report.channels.extend(rep for _, rep in reps)
    report.output = str(dst) if dst is not None else None
    return report


def inspect(path, *, euler_filter="auto") -> FileReport:
    """Report the rotation channels of a file and their problems, changing nothing.
    Euler jumps are the steps ``clean`` with that ``euler_filter`` mode would change."""
    t0 = time.perf_counter()
    mode = CleanOptions(euler_filter=euler_filter).euler_filter
    asset = read(path)
    rows = [inspect_channel(ch, mode) for ch in asset.channels]
    others = []
    for w in asset.warnings:
        if w.code == UNSUPPORTED:
            rows.append(unsupported_row(w))   # a rotation seen but not handled: its own row
        else:
            others.append(w)
    report = FileReport(input=str(path), format=asset.format, warnings=others, channels=rows)
    report.elapsed = time.perf_counter() - t0
    return report


def unsupported_row(problem) -> ChannelReport:
    """The inspect row of a rotation rotclean saw but does not handle (spline, value clips,
    animated matrix, instance prototype): representation and order from the attribute name,
    no keys read, and the ``unsupported`` problem with its reason."""
    name = problem.target.rsplit(".", 1)[-1].rstrip(">")
    op = name.split(":")[1] if name.startswith("xformOp:") and ":" in name else name
    if op == "orient" or name == "rotations" or "rotations[" in problem.target:
        rep, order = "quat", None
    elif op.startswith("rotate") and op[6:].isalpha() and op[6:].upper() == op[6:]:
        rep, order = "euler", op[6:].lower()
    elif op == "transform":
        rep, order = "matrix", None
    else:
        rep, order = "unknown", None
    interp = "SPLINE" if "spline" in problem.message else "-"
    return ChannelReport(target=problem.target, representation=rep, order=order,
                         interpolation=interp, keys_in=0, keys_out=0, problems=[problem])


def check(path, *, euler_filter="auto") -> FileReport:
    """Lint a file: the same report as :func:`inspect`; ``report.needs_fixing()`` says whether
    ``clean`` would change something (or something is an error)."""
    return inspect(path, euler_filter=euler_filter)


def clean_stage(stage, options: CleanOptions | None = None, **kwargs) -> FileReport:
    """Exporter hook: clean the rotations of an open ``Usd.Stage`` in memory, authoring the
    cleaned samples into its current edit target. Nothing is saved."""
    from .io import usd as _usd
    opts = options_from(options, **kwargs)
    asset = _usd.from_stage(stage)
    report = clean(asset, opts)
    _usd.apply(asset)
    return report


def clean_gltf(gltf, options: CleanOptions | None = None, *, path=None,
               **kwargs) -> FileReport:
    """Exporter hook: clean the rotations of a ``pygltflib.GLTF2`` in memory (its animation
    accessors and buffers are updated). Nothing is saved.

    External ``.bin`` buffers are read relative to ``path`` (the ``.gltf`` file); by default
    the file ``GLTF2.load`` read the document from, when it did."""
    from .io import gltf as _gltf
    opts = options_from(options, **kwargs)
    if path is None:
        path = _loaded_from(gltf)
    asset = _gltf.from_gltf(gltf, path)
    report = clean(asset, opts)
    _gltf.apply(asset, options=opts)
    return report


def _loaded_from(gltf):
    """The file ``pygltflib.GLTF2.load`` read ``gltf`` from, if it did. pygltflib keeps it
    in private attributes only; read them here and nowhere else."""
    folder, name = getattr(gltf, "_path", None), getattr(gltf, "_name", None)
    return Path(folder) / name if folder and name else None
