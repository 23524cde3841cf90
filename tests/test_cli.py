"""CliRunner tests of every command: exact exit codes, JSON fields, error lines, outputs."""
from __future__ import annotations

import re

import pytest

from helpers.cli import (USD_FLIP, USD_EULER, GLTF_CLEAN, GLTF_AMBIGUOUS, GLTF_INVALID, run,
                         json_lines, flipped_glb, bad_file, copy, digest, negative_dots)

INSPECT_CHANNEL_FIELDS = {"target", "representation", "order", "interpolation", "keys",
                          "time_range", "sign_flips", "euler_jumps", "non_unit", "ambiguous_180",
                          "unsupported", "first_times"}
CLEAN_FILE_FIELDS = {"input", "output", "status", "error", "channels"}
CLEAN_CHANNEL_FIELDS = {"target", "keys_in", "keys_out", "sign_flips_fixed", "euler_jumps_fixed",
                        "warnings"}
ERROR_LINE = re.compile(r"^rotclean: error: (?P<file>[^:]+): (?P<rest>.+)$")
SUMMARY = re.compile(r"^rotclean: (\d+) files?, (\d+) channels?, (\d+) (fix|fixes|problems?), "
                     r"(\d+) failures?, [0-9.]+s$", re.M)


def _no_traceback(res):
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout


# ------------------------------------------------------------------------------ help
def test_help_lists_every_command_with_one_line():
    res = run("--help")
    assert res.exit_code == 0
    lines = res.stdout.split("Commands:")[1].strip().splitlines()
    names = [ln.split()[0] for ln in lines]
    assert names == ["check", "clean", "compare", "inspect", "plot", "report"]
    for ln in lines:
        assert len(ln.split(None, 1)[1]) > 10 and not ln.rstrip().endswith("...")


def test_unknown_option_and_missing_paths_are_usage_errors():
    assert run("inspect").exit_code == 2
    assert run("check", "--bogus", GLTF_CLEAN).exit_code == 2
    assert run("clean", GLTF_CLEAN, "-o", "x.gltf", "--resample", "cubic").exit_code == 2
    assert run("nosuchcommand").exit_code == 2


# ------------------------------------------------------------------------------ inspect
def test_inspect_json_fields_and_values_on_real_usdz():
    res = run("inspect", "--json", USD_FLIP)
    assert res.exit_code == 0, res.stderr
    (rep,) = json_lines(res.stdout)
    assert rep["input"] == str(USD_FLIP) and rep["status"] == "ok"
    (ch,) = rep["channels"]
    assert INSPECT_CHANNEL_FIELDS <= set(ch)
    assert ch["target"] == "</AnimatedTriangle/Geom/node_0.xformOp:orient>"
    assert (ch["representation"], ch["order"], ch["interpolation"], ch["keys"]) == \
        ("quat", None, "LINEAR", 5)
    assert ch["time_range"] == [0.0, 1.0]
    assert (ch["sign_flips"], ch["euler_jumps"], ch["ambiguous_180"], ch["unsupported"]) == \
        (1, 0, 0, 0)
    # 0.707 is stored for sqrt(1/2): norms are off 1 by 1.5e-4, inside the quatf tolerance 1e-3
    assert ch["non_unit"] == 0
    assert ch["first_times"]["sign_flips"] == [1.0]


def test_inspect_json_euler_channels_carry_their_order():
    res = run("inspect", "--json", USD_EULER)
    assert res.exit_code == 0, res.stderr
    (rep,) = json_lines(res.stdout)
    assert [c["representation"] for c in rep["channels"]] == ["euler", "euler"]
    assert [c["order"] for c in rep["channels"]] == ["y", "y"]
    assert all(c["keys"] == 4 for c in rep["channels"])


def test_inspect_human_table_names_channel_and_problem():
    res = run("inspect", USD_FLIP)
    assert res.exit_code == 0
    header, row = res.stdout.splitlines()[1:3]
    assert header.split() == ["TARGET", "REPR", "INTERP", "KEYS", "TIME", "PROBLEMS"]
    assert "xformOp:orient" in row and "sign_flips 1 @ 1s" in row
    assert SUMMARY.search(res.stderr)


def test_inspect_bad_file_one_error_line_exit_1(tmp_path):
    bad = bad_file(tmp_path / "broken.glb")
    res = run("inspect", GLTF_CLEAN, bad)
    assert res.exit_code == 1
    _no_traceback(res)
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("rotclean: error:")]
    assert len(errors) == 1 and ERROR_LINE.match(errors[0]).group("file") == str(bad)
    assert "double_pendulum.gltf (gltf, 2 rotation channels)" in res.stdout  # the good one reported


def test_error_line_names_file_target_and_cause():
    res = run("inspect", GLTF_INVALID)
    assert res.exit_code == 1
    _no_traceback(res)
    (line,) = [ln for ln in res.stderr.splitlines() if ln.startswith("rotclean: error:")]
    assert line.startswith(f"rotclean: error: {GLTF_INVALID}: animations[0].channels[0]: ")
    assert '"id"' in line


def test_inspect_missing_file_and_empty_folder(tmp_path):
    res = run("inspect", tmp_path / "nope.glb")
    assert res.exit_code == 1 and "file not found" in res.stderr
    _no_traceback(res)
    res = run("inspect", tmp_path)
    assert res.exit_code == 1 and "no glTF or USD files found" in res.stderr


# ------------------------------------------------------------------------------ check
def test_check_exit_0_when_nothing_to_fix():
    res = run("check", GLTF_CLEAN)
    assert res.exit_code == 0, res.stdout + res.stderr
    assert res.stdout == ""


def test_check_exit_1_one_line_per_problem_naming_file_and_target(tmp_path):
    f = flipped_glb(tmp_path / "chain.glb", joints=3)
    res = run("check", f)
    assert res.exit_code == 1
    lines = res.stdout.splitlines()
    assert len(lines) == 3  # one sign_flips problem per joint
    for j, ln in enumerate(lines):
        assert ln.startswith(f"{f}: animations[0].channels[{j}] (node \"joint{j}\"): sign_flips: ")


def test_check_strict_fails_on_warnings_only():
    assert run("check", GLTF_AMBIGUOUS).exit_code == 0   # ~180 deg step: a warning, not a fix
    res = run("check", "--strict", GLTF_AMBIGUOUS)
    assert res.exit_code == 1
    assert "ambiguous_180" in res.stdout


def test_check_json_has_passed_field(tmp_path):
    f = flipped_glb(tmp_path / "chain.glb")
    res = run("check", "--json", GLTF_CLEAN, f)
    assert res.exit_code == 1
    reps = json_lines(res.stdout)
    assert [r["passed"] for r in reps] == [True, False]
    assert [r["input"] for r in reps] == [str(GLTF_CLEAN), str(f)]


def test_check_bad_file_is_a_failure(tmp_path):
    res = run("check", bad_file(tmp_path / "x.glb"))
    assert res.exit_code == 1 and res.stderr.startswith("rotclean: error: ")
    _no_traceback(res)


# ------------------------------------------------------------------------------ clean
def test_clean_json_fields_and_fix(tmp_path):
    src = flipped_glb(tmp_path / "in" / "chain.glb")
    before = digest(src)
    out = tmp_path / "out" / "chain.glb"
    res = run("clean", src, "-o", out, "--json")
    assert res.exit_code == 0, res.stderr
    (rep,) = json_lines(res.stdout)
    assert CLEAN_FILE_FIELDS <= set(rep)
    assert (rep["input"], rep["output"], rep["status"], rep["error"]) == \
        (str(src), str(out), "ok", None)
    for ch in rep["channels"]:
        assert CLEAN_CHANNEL_FIELDS <= set(ch)
        assert ch["keys_in"] == ch["keys_out"] == 120
        assert ch["sign_flips_fixed"] > 0 and ch["euler_jumps_fixed"] == 0
        assert ch["warnings"] == []
    assert negative_dots(src) > 0 and negative_dots(out) == 0
    assert digest(src) == before  # input untouched
    assert run("check", out).exit_code == 0


def test_clean_real_usdz_fixes_its_flip(tmp_path):
    out = tmp_path / "AnimatedTriangle.usdz"
    res = run("clean", USD_FLIP, "-o", out, "--json")
    assert res.exit_code == 0, res.stderr
    (rep,) = json_lines(res.stdout)
    assert rep["channels"][0]["sign_flips_fixed"] == 1
    assert negative_dots(USD_FLIP) == 1 and negative_dots(out) == 0


def test_clean_resample_reports_keys_out(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb", keys=121)  # 1 s at 120 fps
    res = run("clean", src, "-o", tmp_path / "r.glb", "--resample", "bezier", "--fps", "30",
              "--json")
    assert res.exit_code == 0, res.stderr
    (rep,) = json_lines(res.stdout)
    assert {c["keys_out"] for c in rep["channels"]} == {31}
    assert {c["resampled"] for c in rep["channels"]} == {"bezier"}


def test_clean_refuses_to_overwrite(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb")
    out = tmp_path / "out.glb"
    out.write_bytes(b"precious")
    res = run("clean", src, "-o", out)
    assert res.exit_code == 1
    _no_traceback(res)
    assert f"rotclean: error: {out}: output exists (--overwrite replaces it)" in res.stderr
    assert out.read_bytes() == b"precious"
    res = run("clean", src, "-o", out, "--overwrite")
    assert res.exit_code == 0 and negative_dots(out) == 0


def test_clean_dry_run_writes_nothing(tmp_path):
    src_dir = tmp_path / "in"
    flipped_glb(src_dir / "a.glb")
    copy(USD_FLIP, src_dir / "sub")
    before = {p: digest(p) for p in src_dir.rglob("*") if p.is_file()}
    out = tmp_path / "out"
    res = run("clean", src_dir, "-o", out, "--dry-run", "--json")
    assert res.exit_code == 0, res.stderr
    reps = json_lines(res.stdout)
    assert [r["output"] for r in reps] == [None, None]
    assert all(r["dry_run"] for r in reps)
    assert sum(c["sign_flips_fixed"] for r in reps for c in r["channels"]) > 1
    assert not out.exists()
    assert {p: digest(p) for p in src_dir.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_dry_run_without_destination_is_allowed_and_fails_like_the_real_run(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb")
    assert run("clean", src, "--dry-run").exit_code == 0
    out = tmp_path / "exists.glb"
    out.write_bytes(b"x")
    res = run("clean", src, "-o", out, "--dry-run")
    assert res.exit_code == 1 and "output exists" in res.stderr and out.read_bytes() == b"x"


@pytest.mark.parametrize("args", [
    [],                                                       # no destination
    ["-o", "x.glb", "--in-place"],                            # two destinations
    ["--fps", "30", "-o", "x.glb"],                           # --fps needs --resample
    ["--resample", "slerp", "--fps", "-5", "-o", "x.glb"],    # bad fps
    ["--override", "o.usda"],                                 # --override is for one USD file...
])
def test_clean_usage_errors_exit_2(tmp_path, args):
    src = flipped_glb(tmp_path / "chain.glb")
    other = flipped_glb(tmp_path / "other.glb", seed=2)
    extra = [other] if "--override" in args else []
    res = run("clean", src, *extra, *args)
    assert res.exit_code == 2, res.stdout + res.stderr
    assert not (tmp_path / "x.glb").exists()


def test_clean_output_equal_to_input_is_refused(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb")
    before = digest(src)
    res = run("clean", tmp_path, "-o", tmp_path)
    assert res.exit_code == 2 and "is an input" in res.stderr
    assert digest(src) == before


def test_clean_in_place(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb")
    res = run("clean", src, "--in-place")
    assert res.exit_code == 0, res.stderr
    assert negative_dots(src) == 0


def test_plot_writes_png(tmp_path):
    out = tmp_path / "tri.png"
    res = run("plot", USD_FLIP, "-o", out)
    assert res.exit_code == 0, res.stderr
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert "1 channel read, 1 changed" in res.stdout


def test_plot_refuses_overwrite_and_unknown_target(tmp_path):
    out = tmp_path / "p.png"
    out.write_bytes(b"keep")
    res = run("plot", USD_FLIP, "-o", out)
    assert res.exit_code == 1 and "output exists" in res.stderr and out.read_bytes() == b"keep"
    res = run("plot", USD_FLIP, "-o", tmp_path / "q.png", "--target", "no_such_joint")
    assert res.exit_code == 2 and "no rotation channel matches 'no_such_joint'" in res.stderr
    assert "xformOp:orient" in res.stderr  # lists what there is
    assert not (tmp_path / "q.png").exists()
    assert run("plot", USD_FLIP).exit_code == 2  # -o is required


def test_plot_without_matplotlib_says_how_to_install(tmp_path, monkeypatch):
    import sys
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    res = run("plot", USD_FLIP, "-o", tmp_path / "p.png")
    assert res.exit_code == 1
    _no_traceback(res)
    assert "pip install 'rotclean[plot]'" in res.stderr
    assert res.stderr.startswith("rotclean: error: ")
    assert not (tmp_path / "p.png").exists()


def test_progress_only_on_a_terminal_and_not_with_json(monkeypatch):
    import sys
    from pipeline import cli
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert cli._progress_wanted(False) is True
    assert cli._progress_wanted(True) is False
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert cli._progress_wanted(False) is False


def test_batch_output_has_no_progress_bar_when_not_a_terminal(tmp_path):
    d = tmp_path / "in"
    for i in range(3):
        flipped_glb(d / f"f{i}.glb", seed=i)
    res = run("clean", d, "-o", tmp_path / "out", "-j", "1")
    assert res.exit_code == 0
    assert "cleaning" not in res.stderr and "#" not in res.stderr
    m = SUMMARY.search(res.stderr)
    assert m and m.group(1) == "3" and m.group(2) == "9" and m.group(5) == "0"


def test_outputs_get_normal_permissions_not_mkstemp_private(tmp_path):
    import os
    src = flipped_glb(tmp_path / "chain.glb")
    out = tmp_path / "o.glb"
    assert run("clean", src, "-o", out).exit_code == 0
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(out).st_mode & 0o777 == 0o666 & ~mask
    os.chmod(out, 0o640)
    assert run("clean", src, "-o", out, "--overwrite").exit_code == 0
    assert os.stat(out).st_mode & 0o777 == 0o640   # a replaced file keeps its mode
