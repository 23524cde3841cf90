"""One self-contained HTML page for a batch: summary, sortable/filterable table of files,
per-file details with lazily drawn SVG before/after plots.

The page embeds the records exactly as ``--json`` prints them (one ``FileReport.to_dict()``
per line; ``check`` adds ``passed``) and, beside them, the ``samples`` of
:mod:`pipeline.plotdata` that the channels with problems may carry (one line per record,
parsed only when that file is opened); its script renders everything from them: one
source of truth, no network (CSS and JS are inlined from the package data files
``pipeline/htmlreport_assets/report.css`` / ``report.js``).

Embedding is safe for any path or message: the JSON lines sit in a
``<script type="application/x-ndjson">`` element with ``<``, ``>`` and ``&`` written as JSON
``\\u`` escapes, so no text in a record can close the element or open a comment.
"""
from __future__ import annotations

import datetime as _dt
import html
import json
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Iterable, Sequence

from .errors import InputError, OptionError, RotcleanIOError

__all__ = ["render_html", "write_html", "write_batch_report", "load_jsonl", "parse_jsonl",
           "check_destination", "records_of", "split_samples",
           "embed_json", "DEFAULT_TITLE"]

DEFAULT_TITLE = "rotclean report"
_ASSETS = "htmlreport_assets"


def _asset(name: str) -> str:
    return resources.files(__package__).joinpath(_ASSETS, name).read_text(encoding="utf-8")


def embed_json(obj) -> str:
    """``json.dumps`` safe to place inside a ``<script>`` element: ``<``, ``>``, ``&`` and
    non-ASCII (so U+2028/2029 too) are ``\\u`` escapes, still the same JSON value."""
    text = json.dumps(obj, allow_nan=False, separators=(",", ":"), ensure_ascii=True)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _clean_value(v):
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, (list, tuple)):
        return [_clean_value(x) for x in v]
    return str(v)


def split_samples(records: Sequence[dict]) -> tuple[list[dict], list[dict]]:
    """``(records without samples, [{channel index: samples} per record])``: the page embeds
    the records as ``--json`` prints them and the curve samples (:mod:`pipeline.plotdata`)
    beside them, one line per record, parsed only when that file is opened. The input
    dicts are not changed."""
    plain, samples = [], []
    for r in records:
        chans = r.get("channels") if isinstance(r, dict) else None
        found = {}
        if isinstance(chans, list) and any(isinstance(c, dict) and "samples" in c for c in chans):
            new = []
            for k, c in enumerate(chans):
                if isinstance(c, dict) and "samples" in c:
                    found[str(k)] = c["samples"]
                    c = {key: v for key, v in c.items() if key != "samples"}
                new.append(c)
            r = {**r, "channels": new}
        plain.append(r)
        samples.append(found)
    return plain, samples


def render_html(records: Sequence[dict], *, options: dict | None = None,
                title: str = DEFAULT_TITLE, command: str | None = None,
                wall_time: float | None = None, generated: str | None = None) -> str:
    """The HTML page (a str) for ``records`` (dicts as printed by ``--json``).

    ``options``: the options used (e.g. the CleanOptions fields), shown in the summary;
    ``command``: ``"clean"``/``"check"``/... (how statuses are worded); ``wall_time``: the
    batch's wall-clock seconds (else the page shows the sum of the files' ``elapsed``);
    ``generated``: a timestamp string (default: now, UTC)."""
    records = list(records)
    for i, r in enumerate(records):
        if not isinstance(r, dict):
            raise InputError(f"record {i + 1} is a {type(r).__name__}, expected a JSON object")
    meta = {
        "title": str(title),
        "command": command,
        "options": ({str(k): _clean_value(v) for k, v in options.items()}
                    if options is not None else None),
        "wall_time": float(wall_time) if wall_time is not None else None,
        "generated": generated or _dt.datetime.now(_dt.timezone.utc).strftime(
            "%Y-%m-%d %H:%M UTC"),
        "records": len(records),
    }
    plain, samples = split_samples(records)
    try:
        lines = "\n".join(embed_json(r) for r in plain)
        sample_lines = "\n".join(embed_json(s) for s in samples)
    except ValueError as exc:  # NaN/inf are not JSON
        raise InputError(f"records are not JSON-serialisable ({exc})") from exc
    t = html.escape(str(title))
    return "".join([
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n",
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n",
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'; img-src data:\">\n",
        f"<title>{t}</title>\n<style>\n", _asset("report.css"), "</style>\n</head>\n<body>\n",
        f"<header class=\"top\"><h1 id=\"title\">{t}</h1><p id=\"subtitle\"></p></header>\n",
        "<noscript><p class=\"noscript\">This report is drawn by its embedded script; "
        "enable JavaScript to see it.</p></noscript>\n<main id=\"app\"></main>\n",
        "<script type=\"application/json\" id=\"rotclean-meta\">", embed_json(meta),
        "</script>\n<script type=\"application/x-ndjson\" id=\"rotclean-records\">\n",
        lines, "\n</script>\n",
        "<script type=\"application/x-ndjson\" id=\"rotclean-samples\">\n", sample_lines,
        "\n</script>\n<script>\n", _asset("report.js"), "</script>\n</body>\n</html>\n",
    ])


def write_html(records: Sequence[dict], dst, *, overwrite: bool = True, **kwargs) -> Path:
    """Render ``records`` (see :func:`render_html`, same keyword arguments) and write the page
    to ``dst`` atomically; returns the path. The folder must exist."""
    from .io.atomic import atomic_outputs, oserror
    dst = Path(dst)
    if dst.suffix.lower() not in (".html", ".htm"):
        raise RotcleanIOError(f"report must be an .html file, got {dst.name!r}", path=dst)
    data = render_html(records, **kwargs).encode("utf-8")
    with atomic_outputs([dst], overwrite=overwrite) as (tmp,):
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise oserror(exc, dst) from exc
    return dst


def load_jsonl(path) -> list[dict]:
    """The records of a JSON-lines file (what ``--json`` prints); blank lines are skipped.
    A line that is not a JSON object is a one-line :class:`InputError` naming the file and
    the line number."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RotcleanIOError("file not found", path=p) from None
    except IsADirectoryError:
        raise RotcleanIOError("is a folder, expected a JSON-lines file", path=p) from None
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", path=p) from None
    except OSError as exc:
        raise RotcleanIOError(exc.strerror or str(exc), path=p) from None
    return parse_jsonl(text, p)


def parse_jsonl(text: str, name="<stdin>") -> list[dict]:
    """:func:`load_jsonl` of text already read (``name`` is the file named in errors)."""
    out: list[dict] = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"line {n}: not JSON ({exc.msg} at column {exc.colno})",
                             path=name) from None
        if not isinstance(rec, dict):
            raise InputError(f"line {n}: expected a JSON object (a file report), got "
                             f"{type(rec).__name__}", path=name)
        if "input" not in rec or "status" not in rec:
            raise InputError(f"line {n}: not a rotclean file report (no \"input\"/\"status\"); "
                             f"make it with --json", path=name)
        out.append(rec)
    return out


def check_destination(dst) -> Path:
    """Refuse a report path that is not ``.html``/``.htm`` before a batch runs."""
    dst = Path(dst)
    if dst.suffix.lower() not in (".html", ".htm"):
        raise OptionError(f"the report must be an .html file, got {dst.name!r}", path=dst)
    if dst.is_dir():
        raise OptionError("the report path is a folder; give a file name ending in .html",
                          path=dst)
    return dst


def write_batch_report(reports: Iterable, dst, *, command: str | None = None, options=None,
                       wall_time: float | None = None, samples: bool = True,
                       jobs: int | None = 1, presamples: dict | None = None,
                       title: str = DEFAULT_TITLE) -> Path:
    """The report of a batch run: ``reports`` (FileReports or their dicts, in order) with
    curve samples for the channels that had problems (``samples=True``: inputs re-read and
    cleaned in memory with ``options``, a CleanOptions; or ``presamples``, the table of
    :func:`pipeline.plotdata.samples_for_files` taken before an ``--in-place`` run), written
    atomically to ``dst`` (missing folders are made; an existing report is replaced).
    The page lists ``options`` as the options used (none when ``options`` is None)."""
    from . import plotdata
    from .options import DEFAULTS
    dst = check_destination(dst)
    opts = options if options is not None else DEFAULTS
    records = records_of(reports)
    if presamples is not None:
        plotdata.attach_samples(records, presamples)
    elif samples:
        plotdata.add_samples(records, opts, jobs=jobs)
    if str(dst.parent):
        try:
            dst.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RotcleanIOError(f"cannot make the report's folder: {exc.strerror or exc}",
                                  path=dst) from None
    shown = ({f.name: getattr(opts, f.name) for f in fields(opts)}
             if options is not None else None)
    return write_html(records, dst, options=shown, command=command, wall_time=wall_time,
                      title=title)


def records_of(reports: Iterable) -> list[dict]:
    """Report objects (``FileReport``) or dicts as the dicts the page embeds (dicts are
    copied one level deep, so adding samples leaves the caller's records alone)."""
    out = []
    for r in reports:
        if isinstance(r, dict):
            if isinstance(r.get("channels"), list):
                r = {**r, "channels": [dict(c) if isinstance(c, dict) else c
                                       for c in r["channels"]]}
        else:
            r = r.to_dict()
        out.append(r)
    return out

