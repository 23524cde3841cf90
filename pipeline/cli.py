"""rotclean command line. Each command parses its options and calls one library function.

Exit codes: 0 success / nothing to fix; 1 a file failed / something needs fixing; 2 usage
errors (click's own). Reports go to stdout (``--json``: one JSON object per file, JSON
lines); errors, progress and the summary line go to stderr. A user error is one line,
``rotclean: error: <file>: <target>: <cause>``, never a traceback.
"""
from __future__ import annotations

import contextlib
import functools
import json
import re
import sys
import time
from dataclasses import fields

import click

from . import batch
from .core.problems import COLUMNS
from .errors import RotcleanError, OptionError
from .options import CleanOptions, DEFAULTS, EULER_FILTER_MODES, RESAMPLE_METHODS, STEP_MODES
from .report import FileReport, short_target

CONTEXT = dict(help_option_names=["-h", "--help"], max_content_width=100)



# --------------------------------------------------------------------------- helpers
def _err(msg: str) -> None:
    click.echo(f"rotclean: error: {cli_words(msg)}", err=True)


#: API parameter -> command-line flag, for the messages the library writes in API terms
FLAGS = {**{f.name: "--" + f.name.replace("_", "-") for f in fields(CleanOptions)},
         "overwrite": "--overwrite", "in_place": "--in-place", "override": "--override",
         "dry_run": "--dry-run", "out": "-o/--output", "jobs": "-j/--jobs",
         "scheduler": "--scheduler"}


def cli_words(msg: str) -> str:
    """A library message in command-line terms: ```fps``` and ``overwrite=True`` become
    ``--fps`` and ``--overwrite``; other words are kept."""
    msg = re.sub(r"\b(\w+)=(?:True|LAYER)\b",
                 lambda m: (FLAGS[m[1]] + (" LAYER" if m[0].endswith("LAYER") else ""))
                 if m[1] in FLAGS else m[0], msg)
    return re.sub(r"`(\w+)`", lambda m: FLAGS.get(m[1], m[0]), msg)


def _note(msg: str) -> None:
    click.echo(f"rotclean: {msg}", err=True)


def _user_errors(f):
    """Turn a RotcleanError escaping a command into one stderr line and exit 1 (usage-type
    OptionErrors into click's usage error, exit 2)."""
    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        try:
            return f(*args, **kwargs)
        except OptionError as exc:
            raise click.UsageError(cli_words(str(exc)))
        except RotcleanError as exc:
            _err(str(exc))
            # --scheduler unreachable: nothing was done (pipeline.cluster is imported only
            # by a --scheduler run, the only one that raises its SchedulerError)
            cl = sys.modules.get("pipeline.cluster")
            sys.exit(2 if cl is not None and isinstance(exc, cl.SchedulerError) else 1)
    return wrapper


class _Progress:
    """click's progress bar on stderr, only for interactive batches of several files."""

    def __init__(self, total: int, enabled: bool, label: str):
        self.bar = None
        if enabled and total > 1:
            self.bar = click.progressbar(length=total, label=label, file=sys.stderr,
                                         show_pos=True)
            self.bar.__enter__()

    def step(self, _report=None):
        if self.bar is not None:
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


@contextlib.contextmanager
def _progress(total: int, as_json: bool, label: str):
    """A progress bar around a batch; Ctrl-C closes it and exits 130 with one line."""
    progress = _Progress(total, _progress_wanted(as_json), label)
    try:
        yield progress
    except KeyboardInterrupt:
        progress.close()
        _err("interrupted")
        sys.exit(130)
    finally:
        progress.close()


def _progress_wanted(as_json: bool) -> bool:
    return not as_json and sys.stderr.isatty()


def _fmt_times(ts, n=3):
    return ", ".join(f"{t:g}s" for t in list(ts)[:n])


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 'es' if word.endswith(('x', 's')) else 's'}"


def _summary(reports: list[FileReport], started: float, *, fixes: bool) -> str:
    """``files, channels, fixes (or problems), failures, time`` for the end of a batch."""
    failed = sum(1 for r in reports if r.status != "ok")
    chans = sum(len(r.channels) for r in reports)
    if fixes:
        n = sum(r.summary["sign_flips_fixed"] + r.summary["euler_jumps_fixed"]
                + r.summary["non_unit_fixed"] + r.summary.get("matrix_shrink_fixed", 0)
                for r in reports)
        what = _plural(n, "fix")
    else:   # every problem listed (each channel's, and the file-level warnings)
        n = sum(p.count for r in reports for p in r.all_problems())
        what = _plural(n, "problem")
    return (f"{_plural(len(reports), 'file')}, {_plural(chans, 'channel')}, {what}, "
            f"{_plural(failed, 'failure')}, {time.perf_counter() - started:.2f}s")


def _problem_summary(ch: dict) -> str:
    """Every problem of a channel row (columns first, then errors and other warnings)."""
    counts: dict[str, int] = {}
    for p in ch.get("problems") or []:
        counts[p["code"]] = counts.get(p["code"], 0) + p["count"]
    codes = [c for c in COLUMNS if counts.get(c)] + [c for c in counts if c not in COLUMNS]
    parts = []
    for code in codes:
        first = ch["first_times"].get(code) or []
        at = f" @ {_fmt_times(first, 2)}" if first else ""
        parts.append(f"{code} {counts[code]}{at}")
    return "; ".join(parts) or "ok"


def _print_inspect(rep: FileReport) -> None:
    d = rep.to_dict()
    click.echo(f"{rep.input} ({rep.format}, {_plural(len(rep.channels), 'rotation channel')})")
    rows = [("TARGET", "REPR", "INTERP", "KEYS", "TIME", "PROBLEMS")]
    for ch in d["channels"]:
        rep_ = ch["representation"] + (f" {ch['order']}" if ch["order"] else "")
        tr = ch["time_range"]
        trs = f"{tr[0]:g}-{tr[1]:g}s" if tr else "-"
        rows.append((short_target(ch["target"]), rep_, ch["interpolation"], str(ch["keys"]), trs,
                     _problem_summary(ch)))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        click.echo("  " + "  ".join(c.ljust(w) for c, w in zip(r[:5], widths)) + "  " + r[5])
    for w in [*rep.warnings, *(p for c in rep.channels for p in c.problems
                               if p.code == "unsupported")]:
        click.echo(cli_words(f"  warning: {w}"))


def _clean_line(rep: FileReport) -> str:
    s = rep.summary
    dest = rep.output or "(dry run, nothing written)"
    resampled = sum(1 for c in rep.channels if c.resampled)
    extra = f", {resampled} resampled" if resampled else ""
    errs = [c for c in rep.channels if c.resample_error_deg is not None]
    if errs:
        worst = max(errs, key=lambda c: c.resample_error_deg)
        extra += (f" (playback moved by up to {worst.resample_error_deg:.3g} deg, "
                  f"{worst.target})")
    if s.get("matrix_shrink_fixed"):
        extra += f", {s['matrix_shrink_fixed']} matrix shrink step(s) refined"
    red = [c for c in rep.channels if c.reduced]
    if red:
        err = max(c.reduce_error_deg or 0.0 for c in red)
        cub = sum(1 for c in red if c.reduced == "CUBICSPLINE")
        shared = s["keys_shared_cost"]
        extra += (f", keys {s['keys_in']} -> {s['keys_out']} (max error {err:.3g} deg"
                  f"{f', {cub} CUBICSPLINE' if cub else ''}"
                  f"{f', {shared} kept for shared joint times' if shared else ''})")
    if rep.bytes_in is not None and rep.bytes_out is not None:
        extra += f", {rep.bytes_in} -> {rep.bytes_out} bytes"
    warn = len(rep.warnings) + sum(len(c.unfixable_warnings()) for c in rep.channels)
    wtxt = f", {_plural(warn, 'warning')}" if warn else ""
    return (f"{rep.input} -> {dest}: {_plural(s['channels'], 'channel')}, "
            f"{s['channels_changed']} changed, {s['sign_flips_fixed']} sign flip(s) fixed, "
            f"{s['euler_jumps_fixed']} Euler jump(s) fixed, {s['non_unit_fixed']} key(s) "
            f"normalized{extra}{wtxt}{_world_text(rep)}")


def _world_text(rep: FileReport) -> str:
    """``, keys 912 -> 727, vertices moved <= 0.92mm of 1mm (worst: <target>)`` after a
    length-bounded reduction (pipeline.world), else empty."""
    w = rep.world
    if not w:
        return ""
    from .lengths import format_length
    mpu = w["meters_per_unit"]
    worst = max((c for c in rep.channels if c.world_error is not None),
                key=lambda c: c.world_error, default=None)
    at = f" (worst: {short_target(worst.target)})" if worst is not None else ""
    return (f", keys {w['keys_in']} -> {w['keys_out']}, vertices moved <= "
            f"{format_length(w['world_error'], mpu)} of {format_length(w['tolerance'], mpu)}{at}")


def _no_files(paths) -> None:
    _err("no glTF or USD files found in " + ", ".join(paths))
    sys.exit(1)


# --------------------------------------------------------------------------- options
paths_arg = click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
json_opt = click.option("--json", "as_json", is_flag=True,
                        help="One JSON object per file on stdout (JSON lines).")
glob_opt = click.option("--glob", default=None, metavar="PATTERN",
                        help="In folders, only files matching PATTERN (e.g. '*.glb').")
jobs_opt = click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
                        help="Worker processes (default: 1 when one process finishes the batch in about 3 s, "
                             "else the number of CPUs; a big glTF reduced on its own shares "
                             "its channels among that many processes, this one included; "
                             "see README).")
report_opt = click.option(
    "--report", "report_html", type=click.Path(path_type=str), default=None,
    metavar="FILE.html",
    help="Also write a self-contained HTML report of the batch, with before/after plots of "
         "the channels that had problems (replaced if it exists).")


def _check_report(report_html):
    """Refuse a bad --report path before the batch runs."""
    if report_html is not None:
        from .htmlreport import check_destination
        check_destination(report_html)


def _write_report(report_html, reps, started, *, command, options=DEFAULTS, jobs=None,
                  records=None, presamples=None) -> None:
    """The --report page (pipeline.htmlreport) of a finished batch, before the exit."""
    if report_html is None:
        return
    from .htmlreport import write_batch_report
    write_batch_report(records if records is not None else reps, report_html, command=command,
                       options=options, wall_time=time.perf_counter() - started, jobs=jobs,
                       presamples=presamples)
    _note(f"report: {report_html}")


class _Angle(click.ParamType):
    """An angle with its unit: ``1deg``, ``0.5°``, ``0.01rad`` or a bare number (degrees);
    the value is in degrees."""
    name = "angle"
    _UNITS = {"": 1.0, "deg": 1.0, "°": 1.0, "rad": 180.0 / 3.141592653589793}

    def convert(self, value, param, ctx):
        if isinstance(value, (int, float)):
            return float(value)
        m = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(deg|°|rad)?\s*",
                         str(value))
        if not m:
            self.fail(f"{value!r} is not an angle (e.g. 1deg, 0.5deg, 0.01rad)", param, ctx)
        return float(m[1]) * self._UNITS[m[2] or ""]


ANGLE = _Angle()
scheduler_opt = click.option(
    "--scheduler", default=None, metavar="ADDRESS",
    help="Run the files on Dask distributed: tcp://HOST:PORT of a running scheduler, or "
         "local[:N] for N local worker processes. Workers must see the same paths (shared "
         "storage). Needs the extra rotclean[dask].")


def _check_scheduler(scheduler, jobs) -> None:
    if scheduler is None:
        return
    if jobs is not None:
        raise click.UsageError("use either -j/--jobs or --scheduler (local:N sets the "
                               "number of local workers)")
    from . import cluster
    cluster.parse_scheduler(scheduler)  # OptionError -> usage error


def _prepare_cluster(scheduler) -> None:
    """Start a ``local:N`` cluster in the background while the batch is planned (nothing for a
    local run, which does not import pipeline.cluster at all)."""
    if scheduler is not None:
        from . import cluster
        cluster.prepare(scheduler)


def _clean_option_decls() -> dict:
    """One click option per :class:`CleanOptions` field, defaults from ``DEFAULTS``."""
    return {
        "resample": click.option(
            "--resample", type=click.Choice(RESAMPLE_METHODS), default=DEFAULTS.resample,
            help="Resample every channel on a uniform grid (slerp, or C1 spherical Bezier "
                 "through the keys)."),
        "fps": click.option(
            "--fps", type=float, default=DEFAULTS.fps, metavar="N",
            help="Grid rate for --resample, samples per second (default: glTF 30, USD the "
                 "stage's timeCodesPerSecond)."),
        "fix_flips": click.option(
            "--fix-flips/--no-fix-flips", "fix_flips", default=DEFAULTS.fix_flips,
            show_default=True, help="Fix quaternion sign flips (shortest-path rule)."),
        "euler_filter": click.option(
            "--euler-filter", "euler_filter", type=click.Choice(EULER_FILTER_MODES),
            default=DEFAULTS.euler_filter, show_default=True, is_flag=False,
            flag_value="always",
            help="Euler curves (USD rotate ops): auto unrolls wraps (179 -> -179) and keeps "
                 "authored turns (0 -> 1440 between keys); always unrolls every step to the "
                 "nearest equivalent angles; off keeps every angle."),
        "normalize": click.option(
            "--normalize/--no-normalize", "normalize", default=DEFAULTS.normalize,
            show_default=True, help="Normalize non-unit quaternion keys."),
        "step": click.option(
            "--step", type=click.Choice(STEP_MODES), default=DEFAULTS.step, show_default=True,
            help="STEP channels under --resample: hold the keys or interpolate."),
        "max_resample_error": click.option(
            "--max-resample-error", "max_resample_error", type=ANGLE,
            default=DEFAULTS.max_resample_error, metavar="ANGLE", show_default="1deg",
            help="Warn (resample_error) when resampling moves a channel's playback by more "
                 "than ANGLE (e.g. 0.5deg, 0.01rad; a bare number is degrees)."),
        "output_float": click.option(
            "--output-float", "output_float", is_flag=True, default=DEFAULTS.output_float,
            help="glTF: write quantized (normalized integer) rotations as float."),
        "fix_matrices": click.option(
            "--fix-matrices/--no-fix-matrices", "fix_matrices", default=DEFAULTS.fix_matrices,
            show_default=True,
            help="USD xformOp:transform: insert keys where interpolating the matrices "
                 "shrinks the object (rotation slerped, scale and translation linear)."),
        "spline_to_samples": click.option(
            "--spline-to-samples", "spline_to_samples", is_flag=True,
            default=DEFAULTS.spline_to_samples,
            help="USD splines under --resample: write time samples and remove the spline "
                 "(default: a spline stays a spline, its knots cleaned)."),
        "reduce": click.option(
            "--reduce", "reduce", default=DEFAULTS.reduce, metavar="ANGLE|LENGTH",
            help="Keep the fewest keys whose playback stays within ANGLE of the input's "
                 "(e.g. 0.05deg, 1e-3rad; a bare number is degrees), or within LENGTH for "
                 "every vertex in world space (0.5mm, 1cm, 0.001m, 2u: scene units)."),
        "cubic": click.option(
            "--cubic", "cubic", is_flag=True, default=DEFAULTS.cubic,
            help="glTF with --reduce: write CUBICSPLINE (C1 spherical Bezier tangents), keys "
                 "chosen for that playback."),
    }


#: the clean options the CLI takes: every field of CleanOptions, in declaration order
CLEAN_OPTION_NAMES = tuple(f.name for f in fields(CleanOptions))


def clean_option_params():
    """The click options for every :class:`CleanOptions` field (a field without a declared
    option is a KeyError at import). Parameter names are the field names, so
    ``CleanOptions(**those)`` is the result."""
    decls = _clean_option_decls()
    return [decls[name] for name in CLEAN_OPTION_NAMES]


#: ``--no-euler-filter``: the former off switch, an alias of ``--euler-filter off``
no_euler_filter_opt = click.option("--no-euler-filter", "no_euler_filter", is_flag=True,
                                   default=False, help="Same as --euler-filter off.")


def _clean_options(f):
    for o in reversed([*clean_option_params(), no_euler_filter_opt]):
        f = o(f)
    return f


def _options_from_params(params: dict) -> CleanOptions:
    """The CleanOptions of a command's parameters; its rules are CleanOptions' own
    (``__post_init__``), so the CLI and the API refuse the same things."""
    kw = {k: params.pop(k) for k in CLEAN_OPTION_NAMES}
    if params.pop("no_euler_filter", False):
        if kw["euler_filter"] not in (DEFAULTS.euler_filter, "off"):
            raise click.UsageError(f"--no-euler-filter contradicts --euler-filter "
                                   f"{kw['euler_filter']}")
        kw["euler_filter"] = "off"
    try:
        return CleanOptions(**kw)
    except OptionError as exc:
        raise click.UsageError(cli_words(str(exc)))


# --------------------------------------------------------------------------- commands
@click.group(context_settings=CONTEXT)
@click.version_option(package_name="rotclean", prog_name="rotclean")
def main():
    """Clean rotation animation in USD and glTF assets: fix quaternion sign flips, unroll
    Euler curves, resample with slerp or C1 spherical Bezier, keep everything else."""


def _run_inspect(paths, glob, jobs, as_json, label, scheduler=None):
    _check_scheduler(scheduler, jobs)
    _prepare_cluster(scheduler)
    started = time.perf_counter()
    n = len(batch.discover(paths, glob=glob))
    if n == 0:
        _no_files(paths)
    with _progress(n, as_json, label) as progress:
        if scheduler is None:
            reps = batch.run_inspect(paths, glob=glob, jobs=jobs, on_result=progress.step)
        else:
            from . import cluster
            reps = cluster.run_inspect(paths, scheduler=scheduler, glob=glob,
                                       on_result=progress.step)
    return reps, started


def _finish(reps, started, as_json: bool, show, *, fixes: bool, report=None) -> None:
    """Reports on stdout (JSON lines, or ``show(rep)`` per good file), errors and the
    summary on stderr, the HTML report (``report``: a no-argument callable), then exit 1
    if any file failed."""
    for rep in reps:
        if as_json:
            click.echo(rep.to_json())
        elif rep.status == "ok":
            show(rep)
    for rep in reps:
        if rep.status != "ok":
            _err(rep.error)
    _note(_summary(reps, started, fixes=fixes))
    if report is not None:
        report()
    sys.exit(1 if any(r.status != "ok" for r in reps) else 0)


@main.command(context_settings=CONTEXT, short_help="List rotation channels and their problems.")
@paths_arg
@json_opt
@glob_opt
@jobs_opt
@scheduler_opt
@_user_errors
def inspect(paths, as_json, glob, jobs, scheduler):
    """Show each rotation channel and the problems found (changes nothing)."""
    reps, started = _run_inspect(paths, glob, jobs, as_json, "inspecting", scheduler)
    _finish(reps, started, as_json, _print_inspect, fixes=False)


@main.command(context_settings=CONTEXT, short_help="Lint: exit 1 when something needs fixing.")
@paths_arg
@json_opt
@click.option("--strict", is_flag=True, help="Also fail (exit 1) on warnings.")
@glob_opt
@jobs_opt
@scheduler_opt
@report_opt
@_user_errors
def check(paths, as_json, strict, glob, jobs, scheduler, report_html):
    """Lint for pipeline gates: exit 0 when nothing needs fixing, 1 when something does."""
    _check_report(report_html)
    reps, started = _run_inspect(paths, glob, jobs, as_json, "checking", scheduler)
    failing = False
    records = []
    for rep in reps:
        bad = rep.status != "ok" or rep.needs_fixing() or (strict and rep.has_warnings())
        failing |= bad
        if as_json or report_html is not None:
            d = rep.to_dict()
            d["passed"] = not bad
            records.append(d)
        if as_json:
            click.echo(json.dumps(d))
            continue
        if rep.status != "ok":
            continue
        for p in rep.all_problems():
            if p.fixable or strict or p.severity == "error":
                click.echo(cli_words(f"{rep.input}: {p}"))
    for rep in reps:
        if rep.status != "ok":
            _err(rep.error)
    _note(_summary(reps, started, fixes=False))
    _write_report(report_html, reps, started, command="check", jobs=jobs, records=records)
    sys.exit(1 if failing else 0)


@main.command(context_settings=CONTEXT, short_help="Fix flips and Euler wraps; write cleaned files.")
@paths_arg
@click.option("-o", "--output", "out", type=click.Path(path_type=str), default=None,
              metavar="OUT", help="Output file, or folder for several inputs / a folder input "
                                  "(mirrors the input tree).")
@_clean_options
@click.option("--in-place", is_flag=True,
              help="Modify the inputs (USD: the layer holding the samples).")
@click.option("--override", type=click.Path(path_type=str), default=None, metavar="LAYER",
              help="USD: write a new layer that sublayers the input with only the cleaned "
                   "opinions.")
@click.option("--overwrite", is_flag=True, help="Replace existing outputs.")
@click.option("--dry-run", is_flag=True,
              help="Report what would change and what would fail; write nothing.")
@glob_opt
@jobs_opt
@scheduler_opt
@json_opt
@report_opt
@_user_errors
def clean(paths, out, in_place, override, overwrite, dry_run, glob, jobs, scheduler, as_json,
          report_html, **params):
    """Fix flips and wraps, optionally resample, and write cleaned files."""
    options = _options_from_params(params)
    _check_report(report_html)
    _check_scheduler(scheduler, jobs)
    given = (out is not None) + in_place + (override is not None)
    if given > 1:
        raise click.UsageError("use only one of -o/--output, --in-place and --override")
    if given == 0 and not dry_run:
        raise click.UsageError("give -o/--output OUT, --in-place or --override LAYER")
    _prepare_cluster(scheduler)     # local:N: its workers start while the batch is planned
    started = time.perf_counter()
    planned = batch.plan(paths, out, in_place=in_place or override is not None, glob=glob)
    if not planned:
        _no_files(paths)
    presamples = None
    if report_html is not None and in_place and not dry_run:
        # the inputs are about to be rewritten: take the report's curves from them first
        from .plotdata import samples_for_files
        presamples = samples_for_files([str(j.src) for j in planned], options, jobs=jobs)
    with _progress(len(planned), as_json, "cleaning") as progress:
        if scheduler is None:
            reps = batch.run_clean(paths, out, in_place=in_place, override=override,
                                   overwrite=overwrite, dry_run=dry_run, glob=glob, jobs=jobs,
                                   options=options, on_result=progress.step, planned=planned)
        else:
            from . import cluster
            reps = cluster.run_clean(paths, out, scheduler=scheduler, in_place=in_place,
                                     override=override, overwrite=overwrite, dry_run=dry_run,
                                     options=options, on_result=progress.step,
                                     planned=planned)
    _finish(reps, started, as_json, lambda rep: click.echo(_clean_line(rep)), fixes=True,
            report=lambda: _write_report(report_html, reps, started, command="clean",
                                         options=options, jobs=jobs, presamples=presamples))


@main.command(context_settings=CONTEXT, short_help="Plot channels before/after cleaning to a PNG.")
@click.argument("path", type=click.Path(path_type=str))
@click.option("-o", "--output", "out", type=click.Path(path_type=str), required=True,
              metavar="FILE.png", help="PNG to write.")
@click.option("-t", "--target", "targets", multiple=True, metavar="T",
              help="Channel to plot: its target, a glob ('*Arm*') or a substring. Repeatable. "
                   "Default: the channels that change, up to 6.")
@_clean_options
@click.option("--overwrite", is_flag=True, help="Replace an existing PNG.")
@_user_errors
def plot(path, out, targets, overwrite, **params):
    """Plot channels before/after cleaning: curves and angular speed, flips marked."""
    options = _options_from_params(params)
    from .plot import plot_file
    rep = plot_file(path, out, targets=list(targets) or None, overwrite=overwrite,
                    options=options)
    n = len(rep.channels)
    click.echo(f"{path} -> {out}: {_plural(n, 'channel')} read, "
               f"{rep.summary['channels_changed']} changed by cleaning")


@main.command("report", context_settings=CONTEXT,
              short_help="HTML report of a run's JSON lines (--json output).")
@click.argument("jsonl", type=click.Path(path_type=str), metavar="REPORT.jsonl")
@click.option("-o", "--output", "out", type=click.Path(path_type=str), required=True,
              metavar="FILE.html", help="HTML page to write (replaced if it exists).")
@click.option("--plots", is_flag=True,
              help="Re-read the inputs named in the records and add before/after plots of "
                   "the channels with problems, cleaned in memory with the clean options "
                   "given here (use the run's; inputs changed by --in-place show the "
                   "cleaned curves as 'before').")
@click.option("--title", default=None, metavar="TEXT", help="Page title.")
@_clean_options
@jobs_opt
@_user_errors
def report(jsonl, out, plots, title, jobs, **params):
    """Write a self-contained HTML report from the JSON lines that `rotclean clean|check
    --json` printed (REPORT.jsonl, or - for stdin)."""
    options = _options_from_params(params)
    from .htmlreport import (DEFAULT_TITLE, check_destination, load_jsonl, parse_jsonl,
                             write_batch_report)
    check_destination(out)
    records = parse_jsonl(sys.stdin.read()) if jsonl == "-" else load_jsonl(jsonl)
    write_batch_report(records, out, options=options if plots else None, samples=plots,
                       jobs=jobs, title=title or DEFAULT_TITLE)
    failed = sum(1 for r in records if r.get("status") != "ok")
    click.echo(f"{jsonl} -> {out}: {_plural(len(records), 'file')}, "
               f"{_plural(failed, 'failure')}")


@main.command(context_settings=CONTEXT,
              short_help="Largest vertex displacement between two versions of an asset.")
@click.argument("a", type=click.Path(path_type=str))
@click.argument("b", type=click.Path(path_type=str))
@click.option("--max", "max_length", default=None, metavar="LENGTH",
              help="Exit 1 when the largest displacement is above LENGTH (0.5mm, 1cm, "
                   "0.001m, 2u: scene units).")
@json_opt
@_user_errors
def compare(a, b, max_length, as_json):
    """Pose A and B at every key time and midpoint of A's animation, skin their vertices and
    print the largest vertex displacement, per channel and overall (a gate after any tool)."""
    from .world import compare as world_compare
    rep = world_compare(a, b, max_length=max_length)
    if as_json:
        click.echo(json.dumps(rep))
    else:
        from .lengths import format_length
        mpu = rep["meters_per_unit"]
        worst = sorted(rep["channels"], key=lambda r: (-r["caused"], -r["world_error"]))[:10]
        for r in worst:
            click.echo(f"  {short_target(r['target'])}  shell "
                       f"{format_length(r['shell_radius'], mpu)}  its vertices moved "
                       f"{format_length(r['world_error'], mpu)}  by this channel alone "
                       f"{format_length(r['caused'], mpu)}")
        limit = f" (max {max_length})" if max_length is not None else ""
        click.echo(f"{a} -> {b}: largest vertex displacement {rep['shown']}{limit} over "
                   f"{rep['vertices']} vertices, {_plural(len(rep['channels']), 'channel')}")
    if rep.get("ok") is False:
        _err(f"{b}: moves a vertex by {rep['shown']}, more than --max {max_length}")
        sys.exit(1)


if __name__ == "__main__":
    main()
