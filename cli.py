"""rotclean command line: each command parses options and calls one library function.

Exit codes: 0 success / nothing to fix, 1 failures / something to fix, 2 usage errors.
Reports go to stdout (``--json``: one JSON object per file, JSON lines); progress and
messages go to stderr.
"""
from __future__ import annotations

import json
import os
import sys
import time

import click

from pipeline import batch
from pipeline.errors import RotcleanError, OptionError
from pipeline.options import CleanOptions, DEFAULTS, RESAMPLE_METHODS
from pipeline.report import FileReport

CONTEXT = dict(help_option_names=["-h", "--help"], max_content_width=100)


def _err(msg: str) -> None:
    click.echo(f"rotclean: {msg}", err=True)


def _progress_wanted(as_json: bool) -> bool:
    return not as_json and sys.stderr.isatty()


class _Progress:
    """click's progress bar on stderr, only for interactive batches."""

    def __init__(self, total: int, enabled: bool, label: str):
        self.bar = None
        if enabled and total > 1:
            self.bar = click.progressbar(length=total, label=label, file=sys.stderr)
            self.bar.__enter__()

    def step(self, _report=None):
        if self.bar is not None:
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.__exit__(None, None, None)


def _fmt_times(ts, n=3):
    return ", ".join(f"{t:g}s" for t in list(ts)[:n])


def _problem_summary(ch: dict) -> str:
    parts = []
    for code in ("sign_flips", "euler_jumps", "non_unit", "ambiguous_180", "unsupported"):
        if ch.get(code):
            first = ch["first_times"].get(code) or []
            at = f" @{_fmt_times(first, 2)}" if first else ""
            parts.append(f"{code} {ch[code]}{at}")
    return "; ".join(parts) or "-"


def _print_inspect(rep: FileReport) -> None:
    d = rep.to_dict()
    if rep.status != "ok":
        click.echo(f"{rep.input}: error: {rep.error}")
        return
    click.echo(f"{rep.input} ({rep.format}, {len(rep.channels)} rotation channel(s))")
    rows = [("TARGET", "REPR", "INTERP", "KEYS", "TIME", "PROBLEMS")]
    for ch in d["channels"]:
        rep_ = ch["representation"] + (f" {ch['order']}" if ch["order"] else "")
        tr = ch["time_range"]
        trs = f"{tr[0]:g}-{tr[1]:g}s" if tr else "-"
        rows.append((ch["target"], rep_, ch["interpolation"], str(ch["keys"]), trs,
                     _problem_summary(ch)))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        click.echo("  " + "  ".join(c.ljust(w) for c, w in zip(r[:5], widths)) + "  " + r[5])
    for w in rep.warnings:
        click.echo(f"  warning: {w}")


def _clean_line(rep: FileReport) -> str:
    if rep.status != "ok":
        return f"error {rep.error}"
    s = rep.summary
    dest = rep.output or ("(dry run)" if rep.dry_run else "-")
    resampled = sum(1 for c in rep.channels if c.resampled)
    extra = f", {resampled} resampled" if resampled else ""
    return (f"ok    {rep.input} -> {dest}: {s['channels']} channel(s), "
            f"{s['channels_changed']} changed, {s['sign_flips_fixed']} sign flip(s) fixed, "
            f"{s['euler_jumps_fixed']} Euler jump(s) fixed, {s['non_unit_fixed']} non-unit "
            f"key(s) normalized{extra}")


@click.group(context_settings=CONTEXT)
@click.version_option(package_name="rotclean", prog_name="rotclean")
def main():
    """Clean rotation animation in USD and glTF assets: fix quaternion sign flips, unroll
    Euler curves, resample with slerp or C1 spherical Bezier."""


paths_arg = click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
json_opt = click.option("--json", "as_json", is_flag=True,
                        help="One JSON object per file on stdout (JSON lines).")
glob_opt = click.option("--glob", default=None, metavar="PATTERN",
                        help="In folders, only files matching PATTERN (e.g. '*.glb').")
jobs_opt = click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
                        help="Worker processes (default: number of CPUs).")


def _summary(reports, started, kind="files"):
    failed = sum(1 for r in reports if r.status != "ok")
    chans = sum(len(r.channels) for r in reports)
    fixes = sum(r.summary["sign_flips_fixed"] + r.summary["euler_jumps_fixed"]
                + r.summary["non_unit_fixed"] for r in reports)
    return (f"{len(reports)} file(s), {chans} channel(s), {fixes} fix(es), {failed} failure(s), "
            f"{time.perf_counter() - started:.2f}s")


@main.command(context_settings=CONTEXT)
@paths_arg
@json_opt
@glob_opt
@jobs_opt
def inspect(paths, as_json, glob, jobs):
    """Show each rotation channel and the problems found."""
    started = time.perf_counter()
    reps = batch.run_inspect(paths, glob=glob, jobs=jobs or 1)
    if not reps:
        _err("no glTF or USD files found in " + ", ".join(paths))
        sys.exit(1)
    for rep in reps:
        if as_json:
            click.echo(rep.to_json())
        else:
            _print_inspect(rep)
    if any(r.status != "ok" for r in reps):
        if not as_json:
            for r in reps:
                if r.status != "ok":
                    _err(f"error: {r.error}")
        sys.exit(1)


@main.command(context_settings=CONTEXT)
@paths_arg
@json_opt
@glob_opt
@jobs_opt
@click.option("--strict", is_flag=True, help="Also fail (exit 1) on warnings.")
def check(paths, as_json, glob, jobs, strict):
    """Lint for pipeline gates: exit 0 when nothing needs fixing, 1 when something does."""
    reps = batch.run_inspect(paths, glob=glob, jobs=jobs or 1)
    if not reps:
        _err("no glTF or USD files found in " + ", ".join(paths))
        sys.exit(1)
    failing = False
    for rep in reps:
        bad = rep.status != "ok" or rep.needs_fixing() or (strict and rep.has_warnings())
        failing |= bad
        if as_json:
            d = rep.to_dict()
            d["passed"] = not bad
            click.echo(json.dumps(d))
            continue
        if rep.status != "ok":
            click.echo(f"{rep.error}")
            continue
        for p in rep.all_problems():
            if p.fixable or strict or p.severity == "error":
                click.echo(f"{rep.input}: {p}")
    sys.exit(1 if failing else 0)


def _clean_options(f):
    opts = [
        click.option("--resample", type=click.Choice(RESAMPLE_METHODS), default=None,
                     help="Resample every channel on a uniform grid."),
        click.option("--fps", type=click.FloatRange(min=0, min_open=True, max=1e6), default=None,
                     help="Grid rate for --resample (default: glTF 30, USD timeCodesPerSecond)."),
        click.option("--no-euler-filter", "no_euler_filter", is_flag=True,
                     help="Leave Euler curves as authored (no unroll)."),
        click.option("--float-output", "output_float", is_flag=True,
                     help="glTF: write quantized rotation outputs as float."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


@main.command(context_settings=CONTEXT)
@paths_arg
@click.option("-o", "--output", "out", type=click.Path(path_type=str), default=None,
              help="Output file, or folder for several inputs / a folder input.")
@_clean_options
@click.option("--in-place", is_flag=True, help="Modify the inputs (USD: the layer holding the samples).")
@click.option("--override", type=click.Path(path_type=str), default=None, metavar="LAYER",
              help="USD: write a new layer that sublayers the input with only the cleaned opinions.")
@click.option("--overwrite", is_flag=True, help="Replace existing outputs.")
@click.option("--dry-run", is_flag=True, help="Report what would change; write nothing.")
@glob_opt
@jobs_opt
@json_opt
def clean(paths, out, resample, fps, no_euler_filter, output_float, in_place, override,
          overwrite, dry_run, glob, jobs, as_json):
    """Fix flips and wraps, optionally resample, and write cleaned files."""
    given = sum(x for x in (out is not None, in_place, override is not None))
    if given > 1:
        raise click.UsageError("use only one of -o/--output, --in-place, --override")
    if given == 0 and not dry_run:
        raise click.UsageError("give -o/--output OUT, --in-place or --override LAYER")
    if fps is not None and resample is None:
        raise click.UsageError("--fps needs --resample slerp|bezier")
    try:
        options = DEFAULTS.replace(resample=resample, fps=fps, euler_filter=not no_euler_filter,
                                   output_float=output_float)
    except OptionError as exc:
        raise click.UsageError(str(exc))
    started = time.perf_counter()
    total = len(batch.plan(paths, out, in_place=True, glob=glob))
    if total == 0:
        _err("no glTF or USD files found in " + ", ".join(paths))
        sys.exit(1)
    progress = _Progress(total, _progress_wanted(as_json), "cleaning")
    try:
        reps = batch.run_clean(paths, out, in_place=in_place, override=override,
                               overwrite=overwrite, dry_run=dry_run, glob=glob,
                               jobs=jobs, options=options, on_result=progress.step)
    except OptionError as exc:
        progress.close()
        raise click.UsageError(str(exc))
    except KeyboardInterrupt:
        progress.close()
        _err("interrupted")
        sys.exit(130)
    progress.close()
    for rep in reps:
        if as_json:
            click.echo(rep.to_json())
        elif rep.status == "ok":
            click.echo(_clean_line(rep))
        else:
            _err(f"error: {rep.error}")
    if not as_json:
        _err(_summary(reps, started))
    sys.exit(1 if any(r.status != "ok" for r in reps) else 0)


if __name__ == "__main__":
    main()
