"""The HTML report in a real browser: Debian's chromium driven by playwright-core
(tests/browser/report_check.mjs). Fails, never skips, when chromium or node is missing
(.ci/run installs both)."""
from __future__ import annotations

import functools
import http.server
import json
import os
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from helpers import ROOT, SAMPLES
from pipeline import batch, htmlreport, plotdata
from pipeline.options import CleanOptions

CHECK_SCRIPT = ROOT / "tests" / "browser" / "report_check.mjs"
CHROMIUM = Path(os.environ.get("ROTCLEAN_CHROMIUM", "/usr/bin/chromium"))   # as launch.mjs
USD_FLIP = "AnimatedTriangle.usdz"
CODE_KEYS = ("sign_flips", "euler_jumps", "non_unit", "ambiguous_180", "unsupported",
             "precision_loss", "zero_quat", "nan", "non_increasing_times")


def _require_browser():
    assert CHROMIUM.exists(), "chromium is not installed: apt-get install -y chromium"
    assert shutil.which("node"), "node is not installed (needed to drive chromium)"
    assert (ROOT / "node_modules" / "playwright-core").is_dir(), \
        "playwright-core is not installed: npm ci"


def _counts(rec: dict) -> dict[str, int]:
    c = {k: 0 for k in CODE_KEYS}
    for p in rec["warnings"] + [p for ch in rec["channels"] for p in ch["problems"]]:
        c[p["code"]] = c.get(p["code"], 0) + p["count"]
    return c


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A clean run over the committed samples plus a broken file whose path and error
    contain ``</script>``; the report has curve samples for the channels with problems."""
    tmp = tmp_path_factory.mktemp("htmlreport")
    src = tmp / "in"
    shutil.copytree(SAMPLES / "usd", src / "usd")
    shutil.copytree(SAMPLES / "gltf", src / "gltf")
    hostile = src / "evil</script><!--" / "x.gltf"   # folder "evil<", file "script><!--/x"
    hostile.parent.mkdir(parents=True)
    hostile.write_text('{"asset": {"version": "2.0"}, "animations": [1]}')
    opts = CleanOptions()
    reps = batch.run_clean([src], tmp / "out", options=opts, jobs=1)
    records = plotdata.add_samples([r.to_dict() for r in reps], opts, jobs=1)
    page = tmp / "report.html"
    htmlreport.write_html(records, page, options=dict(opts.__dict__), command="clean")
    # a big report of the same records under other names (more rows than one page draws)
    many = [{**r, "input": f"{r['input']}.{k}"} for k in range(12) for r in records]
    big = tmp / "big.html"
    htmlreport.write_html(many, big)
    return {"records": records, "page": page, "tmp": tmp, "hostile": str(hostile),
            "big": big, "many": many}


def _drive(report, **plan) -> dict:
    _require_browser()
    plan = {"report": str(report["page"]), "screenshot": str(report["tmp"] / "shot.png"),
            **plan}
    plan_path = report["tmp"] / "plan.json"
    plan_path.write_text(json.dumps(plan))
    proc = subprocess.run(["node", str(CHECK_SCRIPT), str(plan_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "exception" not in out, f"{out['exception']}\nconsole: {out['errors']}"
    return out


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture
def http_root(report):
    """A loopback HTTP server for the report's folder (stopped after the test)."""
    handler = functools.partial(_QuietHandler, directory=str(report["tmp"]))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def test_report_in_chromium(report, http_root):
    records = report["records"]
    assert any(r["status"] == "error" and r["input"] == report["hostile"] for r in records)
    plot_input = next(r["input"] for r in records if r["input"].endswith(USD_FLIP))
    search = "blender"
    code = "euler_jumps"
    out = _drive(report, search=search, code=code, status="error", sortCol="code:sign_flips",
                 plotInput=plot_input[-40:], errorInput="evil<", bigReport=str(report["big"]),
                 httpUrl=f"{http_root}/{report['page'].name}")
    assert out["errors"] == [] and out["requests"] == []
    assert out["title"] == "rotclean report"

    # summary: the CLI's totals
    assert out["summary"]["sum-files"] == str(len(records))
    assert out["summary"]["sum-channels"] == str(sum(len(r["channels"]) for r in records))
    assert out["summary"]["sum-failures"] == str(sum(r["status"] != "ok" for r in records))
    assert out["summary"]["sum-fixes"] == str(sum(
        r["summary"]["sign_flips_fixed"] + r["summary"]["euler_jumps_fixed"]
        + r["summary"]["non_unit_fixed"] for r in records))
    assert "fix_flips" in out["options"]

    # the rows are the records, in input order, with their counts and error text; paths are
    # shown under their common folder, named once above the table
    prefix = out["prefix"]
    assert prefix == str(report["tmp"] / "in") + "/"
    for step in out["steps"].values():
        for r in step:
            r["path"] = prefix + r["path"]
    out["focusedAfterArrows"] = prefix + out["focusedAfterArrows"]
    out["focusAfterEscape"] = prefix + out["focusAfterEscape"]
    rows = out["steps"]["initial"]
    assert [r["path"] for r in rows] == [r["input"] for r in records]
    codes = [c.split(":", 1)[1] for c in out["columns"] if c.startswith("code:")]
    assert {"sign_flips", "euler_jumps", "non_unit"} <= set(codes)
    for row, rec in zip(rows, records):
        assert (row["status_key"] == "error") == (rec["status"] == "error")
        assert row["channels"] == str(len(rec["channels"]))
        # the error without the leading "path: " (the row names the file)
        assert row["error"] == (rec["error"] or "").removeprefix(rec["input"] + ": ")
        assert (row["error"] != "") == (rec["status"] == "error")
        counts = _counts(rec)
        for c in codes:
            assert row[f"code:{c}"] == str(counts[c]), (rec["input"], c)
    fixed = [r for r, rec in zip(rows, records) if rec["summary"]["channels_changed"]]
    assert fixed and all(r["status_key"] == "fixed" for r in fixed)

    # sorting by clicks on a header: ascending then descending, aria-sort follows
    col = "code:sign_flips"
    asc = [int(r[col]) for r in out["steps"]["sortAsc"]]
    desc = [int(r[col]) for r in out["steps"]["sortDesc"]]
    assert asc == sorted(asc) and desc == sorted(desc, reverse=True) and asc != desc
    assert sorted(asc) == sorted(int(r[col]) for r in rows)
    assert out["ariaAsc"][col] == "ascending" and out["ariaDesc"][col] == "descending"
    assert all(v == "none" for k, v in out["ariaAsc"].items() if k != col)
    assert sorted(r["path"] for r in out["steps"]["sortPath"]) == sorted(r["path"] for r in rows)

    # filtering by typing and by the selects; clearing them shows every row again
    assert {r["path"] for r in out["steps"]["search"]} == \
        {rec["input"] for rec in records if search in rec["input"][len(prefix):].lower()}
    assert out["shownSearch"].startswith(f"Showing {len(out['steps']['search'])} of")
    assert {r["path"] for r in out["steps"]["status"]} == \
        {rec["input"] for rec in records if rec["status"] == "error"}
    assert {r["path"] for r in out["steps"]["code"]} == \
        {rec["input"] for rec in records if _counts(rec)[code] > 0}
    assert out["steps"]["code"] and len(out["steps"]["code"]) < len(rows)
    assert len(out["steps"]["reset"]) == len(rows)

    # keyboard: arrows move between rows, Enter/Space open, Escape closes and returns focus
    third = out["steps"]["sortPath"][2]["path"]
    assert out["focusedIsRow"] == "TR"
    assert out["focusedAfterArrows"] == third == out["detailsTitleKeyboard"]
    assert out["detailsHiddenAfterEscape"] and out["focusAfterEscape"] == third
    assert out["detailsOpenBySpace"]

    # a failed file shows its one-line error (path with </script> intact)
    hostile_rec = next(r for r in records if r["input"] == report["hostile"])
    assert out["errorText"] == hostile_rec["error"] and "</script>" in out["errorText"]

    # the plot is drawn when the row is opened, not before
    assert out["svgBefore"] == 0
    assert out["detailsTitle"] == plot_input
    rec = next(r for r in records if r["input"] == plot_input)
    assert out["channelTargets"] == [c["target"] for c in rec["channels"] if c["sign_flips"]]
    p = out["plot"]
    assert p["before"] >= 4 and p["after"] >= 4          # 4 components (+ speed) each
    assert p["flipMarks"] >= 2 * rec["channels"][0]["sign_flips"]   # both panels
    assert "1 sign flip" in p["label"] and p["width"] >= 400

    # a big table: 150 rows first, more on scrolling, End reaches the last record
    many = report["many"]
    assert len(many) > 300 and out["big"]["initial"] == 150
    assert 150 < out["big"]["afterScroll"] < len(many)
    assert out["big"]["afterEnd"] == len(many)
    assert out["big"]["focusedLast"] == str(len(many) - 1)
    assert out["big"]["openedTitle"] == many[-1]["input"]

    # served over HTTP it is the same page
    assert out["http"] == {"status": 200, "rows": len(records)}

    png = Path(report["tmp"] / "shot.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and out["screenshotBytes"] == len(png) > 30_000
