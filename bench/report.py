"""HTML batch report (issue 17): size and open time of a 2,000-file report in chromium.

    .venv/bin/python bench/report.py [--files 2000] [--repeats 5] [--keep DIR]

Records are made the way a run makes them: synthetic channels (quaternion and Euler, 30 to
2,000 keys, some with sign flips, Euler wraps or non-unit keys) go through the real
``clean_channel``, each file's ``FileReport.to_dict()`` is the record, and the channels that
had problems get the ``samples`` of :mod:`pipeline.plotdata` (as ``--report`` does). About 3%
of the files are failures with a one-line error, as in a real batch.

Prints the report size (with and without curve samples), then the open-to-rendered time in
headless chromium (median of ``--repeats`` fresh pages; time from navigation start until the
first frame after the page's script has built the summary and the table, i.e. laid out and
painted) for the 2,000-file report and, as the
floor measured in the same run, for a one-file report; and the click-to-plot time of the
file with the most plotted channels. Target: under 2 s.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import htmlreport, plotdata  # noqa: E402
from pipeline.clean import clean_channel  # noqa: E402
from pipeline.model import RotationChannel  # noqa: E402
from pipeline.options import DEFAULTS  # noqa: E402
from pipeline.report import FileReport  # noqa: E402
from pipeline.core import quat_from_euler  # noqa: E402

OPEN_SCRIPT = ROOT / "bench" / "open_report.mjs"


def _channel(rng, name: str) -> RotationChannel:
    n = int(rng.choice([30, 60, 120, 240, 500, 2000], p=[.25, .25, .2, .15, .1, .05]))
    t = np.arange(n) / 30.0
    rate = rng.uniform(0.2, 3.0, size=3)
    if rng.random() < 0.6:       # quaternion (glTF-like); 12% of them with flips
        ang = np.stack([np.sin(rate[0] * t), 0.5 * np.sin(rate[1] * t), rate[2] * t], axis=1)
        q = quat_from_euler(ang, "xyz")
        if rng.random() < 0.12:
            idx = rng.choice(n, size=max(1, n // 20), replace=False)
            q[idx] *= -1
        if rng.random() < 0.04:
            q[rng.integers(0, n)] *= 1.01
        return RotationChannel(f"</Rig/{name}.xformOp:orient>", t, q)
    deg = np.stack([40 * np.sin(rate[0] * t), 25 * np.sin(rate[1] * t),
                    (120 * rate[2] * t) % 360 - 180], axis=1)
    if rng.random() > 0.12:      # most Euler curves are continuous already
        deg[:, 2] = 30 * np.sin(rate[2] * t)
    return RotationChannel(f"</Rig/{name}.xformOp:rotateXYZ>", t, np.radians(deg),
                           representation="euler", order="xyz")


def make_records(n_files: int, seed: int = 17) -> list[dict]:
    rng = np.random.default_rng(seed)
    records = []
    for i in range(n_files):
        path = f"/library/shots/sq{i // 100:03d}/sh{i:04d}/anim/char_{i % 37:02d}_v{i % 5 + 1}.glb"
        if rng.random() < 0.03:
            rep = FileReport(input=path, status="error", elapsed=float(rng.uniform(0.001, 0.02)),
                             error=f"{path}: animations[0].samplers[{i % 4}].output: accessor "
                                   f"{i % 9} has 4 elements, expected {i % 9 + 5} (one per key)")
            records.append(rep.to_dict())
            continue
        n_ch = int(rng.choice([1, 2, 4, 6, 8, 12, 20, 40],
                              p=[.15, .15, .2, .15, .15, .1, .07, .03]))
        rep = FileReport(input=path, output=path.replace("/shots/", "/clean/"), format="gltf")
        pairs = []
        t0 = time.perf_counter()
        for k in range(n_ch):
            ch = _channel(rng, f"joint_{k:02d}")
            new, crep = clean_channel(ch, DEFAULTS)
            rep.channels.append(crep)
            pairs.append((ch, new))
        rep.elapsed = time.perf_counter() - t0 + float(rng.uniform(0.005, 0.05))
        rec = rep.to_dict()
        for c, (before, after) in zip(rec["channels"], pairs):
            if plotdata.wants_plot(c):
                c["samples"] = plotdata.channel_samples(before, after)
        records.append(rec)
    return records


def _strip_samples(records):
    out = json.loads(json.dumps(records))
    for r in out:
        for c in r["channels"]:
            c.pop("samples", None)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keep", type=Path, default=None, help="write the reports here")
    args = ap.parse_args(argv)
    out = args.keep or Path(tempfile.mkdtemp(prefix="rotclean-bench-report-"))
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    records = make_records(args.files)
    made = time.perf_counter() - t0
    plotted = sum(1 for r in records for c in r["channels"] if "samples" in c)
    chans = sum(len(r["channels"]) for r in records)
    big = out / "report.html"
    t0 = time.perf_counter()
    htmlreport.write_html(records, big, options=dict(DEFAULTS.__dict__), command="clean")
    write_s = time.perf_counter() - t0
    plain = out / "report-no-samples.html"
    htmlreport.write_html(_strip_samples(records), plain, command="clean")
    one = out / "report-1.html"
    htmlreport.write_html(records[:1], one, command="clean")
    jsonl = sum(len(json.dumps(r)) + 1 for r in _strip_samples(records))

    mb = 1024 * 1024
    print(f"records: {len(records)} files, {chans} channels, {plotted} with curve samples "
          f"({made:.1f} s to make)")
    print(f"--json lines of this batch: {jsonl / mb:.2f} MiB")
    print(f"report.html: {big.stat().st_size / mb:.2f} MiB "
          f"(without samples {plain.stat().st_size / mb:.2f} MiB; "
          f"samples {(big.stat().st_size - plain.stat().st_size) / max(plotted, 1) / 1024:.1f} "
          f"KiB per plotted channel); rendered and written in {write_s:.2f} s")

    proc = subprocess.run(["node", str(OPEN_SCRIPT), str(args.repeats), str(big), str(plain),
                           str(one)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    if proc.returncode != 0:
        print(proc.stderr, file=sys.stderr)
        return 1
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    med = {}
    for f, runs in res.items():
        errs = [e for r in runs for e in r["errors"]]
        if errs:
            print(f"page errors in {f}: {errs[:3]}", file=sys.stderr)
            return 1
        med[f] = (statistics.median(r["painted"] for r in runs),
                  statistics.median(r["rendered"] for r in runs),
                  statistics.median(r["wall"] for r in runs),
                  statistics.median(r["plotMs"] for r in runs if r["plotMs"] is not None)
                  if any(r["plotMs"] is not None for r in runs) else None,
                  runs[0]["rows"])
    floor = med[str(one)][0]
    for f, label in ((big, f"{args.files} files"), (plain, f"{args.files} files, no samples"),
                     (one, "1 file (floor)")):
        r, built, wall, plot, rows = med[str(f)]
        extra = f", click to first plot {plot:.0f} ms" if plot is not None else ""
        print(f"open to rendered (painted), {label}: {r:.0f} ms median of {args.repeats} "
              f"({rows} rows; script done at {built:.0f} ms; {r / floor:.1f}x the 1-file "
              f"floor; wall incl. the driver's round trips {wall:.0f} ms){extra}")
    target = med[str(big)][0]
    print(f"target < 2000 ms: {'met' if target < 2000 else 'NOT met'} ({target:.0f} ms)")
    if not args.keep:
        for p in (big, plain, one):
            p.unlink()
        out.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
