"""--report on clean/check and the report command: the page embeds exactly the records
--json prints (curve samples beside them), and --json itself is unchanged."""
from __future__ import annotations

import shutil

from helpers.cli import GLTF_CLEAN, GLTF_INVALID, USD_FLIP, json_lines, run
from helpers.htmlreport import embedded_meta, embedded_records, embedded_samples


def _no_samples_anywhere(obj) -> bool:
    if isinstance(obj, dict):
        return "samples" not in obj and all(_no_samples_anywhere(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_no_samples_anywhere(v) for v in obj)
    return True


def test_clean_report_embeds_the_json_lines_and_the_flip_curve(tmp_path):
    page = tmp_path / "rep" / "report.html"            # missing folder is made
    args = ["clean", USD_FLIP, GLTF_CLEAN, "-o", tmp_path / "out", "-j", "1", "--json"]
    plain = run(*args)
    shutil.rmtree(tmp_path / "out")
    res = run(*args, "--report", page)
    assert res.exit_code == plain.exit_code == 0, res.stderr
    recs = json_lines(res.stdout)
    before = json_lines(plain.stdout)
    assert recs == [{**r, "elapsed": recs[i]["elapsed"]} for i, r in enumerate(before)]
    assert _no_samples_anywhere(recs)                   # --json is unchanged by --report
    assert f"rotclean: report: {page}" in res.stderr
    html = page.read_text()
    assert embedded_records(html) == recs
    samples = embedded_samples(html)
    assert list(samples[0]) == ["0"] and samples[0]["0"]["flips"] == [1.0]
    assert samples[1] == {}
    meta = embedded_meta(html)
    assert meta["command"] == "clean" and meta["options"]["fix_flips"] is True


def test_check_report_has_passed_and_fails_like_check(tmp_path):
    page = tmp_path / "check.html"
    res = run("check", USD_FLIP, GLTF_INVALID, "-j", "1", "--json", "--report", page)
    assert res.exit_code == 1
    recs = json_lines(res.stdout)
    assert [r["passed"] for r in recs] == [False, False]
    assert embedded_records(page.read_text()) == recs
    assert recs[1]["status"] == "error" and recs[1]["error"].startswith(str(GLTF_INVALID))


def test_in_place_report_plots_the_inputs_as_they_were(tmp_path):
    src = tmp_path / "flip.usdz"
    shutil.copy(USD_FLIP, src)
    page = tmp_path / "r.html"
    res = run("clean", src, "--in-place", "-j", "1", "--report", page)
    assert res.exit_code == 0, res.stderr
    samples = embedded_samples(page.read_text())
    assert samples[0]["0"]["flips"] == [1.0]            # the flip the rewrite removed
    again = json_lines(run("check", src, "--json").stdout)
    assert again[0]["channels"][0]["sign_flips"] == 0


def test_report_command_from_json_lines(tmp_path):
    res = run("clean", USD_FLIP, GLTF_INVALID, "-o", tmp_path / "out", "-j", "1", "--json")
    lines = tmp_path / "run.jsonl"
    lines.write_text(res.stdout.replace("\n", "\n\n"))       # blank lines are skipped
    recs = json_lines(res.stdout)
    page = tmp_path / "r.html"
    out = run("report", lines, "-o", page, "--title", "Shot 42 </script>")
    assert out.exit_code == 0, out.stderr
    assert out.stdout.strip() == f"{lines} -> {page}: 2 files, 1 failure"
    html = page.read_text()
    assert embedded_records(html) == recs and embedded_samples(html) == [{}, {}]
    assert "<title>Shot 42 &lt;/script&gt;</title>" in html
    # --plots re-reads the inputs; - reads stdin
    out = run("report", "-", "-o", page, "--plots", input=res.stdout)
    assert out.exit_code == 0, out.stderr
    assert embedded_samples(page.read_text())[0]["0"]["flips"] == [1.0]


def test_report_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"input": "a", "status": "ok"}\n{oops\n')
    res = run("report", bad, "-o", tmp_path / "r.html")
    assert res.exit_code == 1 and not (tmp_path / "r.html").exists()
    assert res.stderr.strip() == (f"rotclean: error: {bad}: line 2: not JSON (Expecting "
                                  f"property name enclosed in double quotes at column 2)")
    res = run("report", bad, "-o", tmp_path / "r.txt")
    assert res.exit_code == 2 and ".html" in res.stderr
    # a bad --report is refused before the batch writes anything
    res = run("clean", USD_FLIP, "-o", tmp_path / "out", "--report", tmp_path / "r.pdf")
    assert res.exit_code == 2 and not (tmp_path / "out").exists()
