"""Batch runs: discovery and output mapping, a bad file in the middle, -j N equal to -j 1."""
from __future__ import annotations

from pathlib import Path

import pytest

from pipeline import batch
from pipeline.errors import OptionError

from helpers.cli import (USD_FLIP, USD_EULER, GLTF_CLEAN, run, json_lines, flipped_glb,
                         bad_file, copy, digest, tree_digests, negative_dots, without_timing)


def _tree(root: Path):
    """A small input tree: glTF + USD, a sub-folder, a non-asset file and a hidden folder."""
    flipped_glb(root / "a_chain.glb", seed=1)
    copy(USD_FLIP, root / "usd")
    copy(USD_EULER, root / "usd" / "euler")
    copy(GLTF_CLEAN, root / "gltf")
    flipped_glb(root / "z_chain.glb", seed=3)
    (root / "notes.txt").write_text("not an asset")
    flipped_glb(root / ".hidden" / "skip.glb", seed=4)
    return root


def test_discover_walks_sorted_filters_suffixes_and_hidden(tmp_path):
    root = _tree(tmp_path / "in")
    found = [rel.as_posix() for _, _, rel in batch.discover([root])]
    assert found == ["a_chain.glb", "z_chain.glb", "gltf/double_pendulum.gltf",
                     "usd/AnimatedTriangle.usdz", "usd/euler/testHWFaceCulling.usda"]
    only = [rel.as_posix() for _, _, rel in batch.discover([root], glob="*.glb")]
    assert only == ["a_chain.glb", "z_chain.glb"]
    # a file given directly is kept whatever its suffix (the reader explains the problem)
    assert [s.name for s, _, _ in batch.discover([root / "notes.txt"])] == ["notes.txt"]
    # the same file twice is listed once
    assert len(batch.discover([root / "a_chain.glb", root / "a_chain.glb"])) == 1


def test_plan_mirrors_folders_and_maps_single_files(tmp_path):
    root = _tree(tmp_path / "in")
    out = tmp_path / "out"
    jobs = batch.plan([root], out)
    assert [j.dst.relative_to(out).as_posix() for j in jobs] == \
        [j.src.relative_to(root).as_posix() for j in jobs]
    (j,) = batch.plan([root / "a_chain.glb"], tmp_path / "x.glb")
    assert j.dst == tmp_path / "x.glb"
    (j,) = batch.plan([root / "a_chain.glb"], out)          # no suffix: a folder
    assert j.dst == out / "a_chain.glb"
    jobs = batch.plan([root / "a_chain.glb", root / "usd" / "AnimatedTriangle.usdz"], out)
    assert [j.dst for j in jobs] == [out / "a_chain.glb", out / "AnimatedTriangle.usdz"]


def test_plan_refuses_collisions_and_writing_over_inputs(tmp_path):
    a = flipped_glb(tmp_path / "one" / "chain.glb")
    b = flipped_glb(tmp_path / "two" / "chain.glb", seed=2)
    with pytest.raises(OptionError, match="would both be written"):
        batch.plan([a, b], tmp_path / "out")
    with pytest.raises(OptionError, match="is an input"):
        batch.plan([tmp_path / "one"], tmp_path / "one")


def test_output_folder_inside_input_folder_is_not_rediscovered(tmp_path):
    root = tmp_path / "in"
    flipped_glb(root / "a.glb")
    out = root / "cleaned"
    assert run("clean", root, "-o", out).exit_code == 0
    assert (out / "a.glb").exists()
    res = run("clean", root, "-o", out, "--overwrite", "--json")
    assert res.exit_code == 0
    assert [r["input"] for r in json_lines(res.stdout)] == [str(root / "a.glb")]


def test_bad_file_in_the_middle_good_ones_still_written(tmp_path):
    root = tmp_path / "in"
    flipped_glb(root / "a.glb", seed=1)
    bad_file(root / "b_broken.glb")
    flipped_glb(root / "c.glb", seed=3)
    out = tmp_path / "out"
    res = run("clean", root, "-o", out, "--json", "-j", "1")
    assert res.exit_code == 1
    assert "Traceback" not in res.stderr
    reps = json_lines(res.stdout)
    assert [Path(r["input"]).name for r in reps] == ["a.glb", "b_broken.glb", "c.glb"]
    assert [r["status"] for r in reps] == ["ok", "error", "ok"]
    assert reps[1]["output"] is None and str(root / "b_broken.glb") in reps[1]["error"]
    assert reps[0]["error"] is None and reps[2]["error"] is None
    assert sorted(p.name for p in out.iterdir()) == ["a.glb", "c.glb"]
    assert negative_dots(out / "a.glb") == 0 and negative_dots(out / "c.glb") == 0
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("rotclean: error:")]
    assert errors == [f"rotclean: error: {reps[1]['error']}"]
    assert "3 files" in res.stderr and "1 failure" in res.stderr


def test_failed_file_leaves_no_empty_output_folder(tmp_path):
    root = tmp_path / "in"
    flipped_glb(root / "good" / "a.glb")
    bad_file(root / "bad" / "deep" / "x.glb")
    out = tmp_path / "out"
    assert run("clean", root, "-o", out).exit_code == 1
    assert (out / "good" / "a.glb").exists()
    assert not (out / "bad").exists()


def test_jobs_2_gives_the_same_reports_and_files_as_jobs_1(tmp_path):
    root = _tree(tmp_path / "in")
    bad_file(root / "m_broken.glb")
    r1 = run("clean", root, "-o", tmp_path / "o1", "--json", "-j", "1")
    r2 = run("clean", root, "-o", tmp_path / "o2", "--json", "-j", "2")
    assert r1.exit_code == r2.exit_code == 1
    rep1 = [without_timing(d) for d in json_lines(r1.stdout.replace(str(tmp_path / "o1"), "OUT"))]
    rep2 = [without_timing(d) for d in json_lines(r2.stdout.replace(str(tmp_path / "o2"), "OUT"))]
    assert rep1 == rep2
    assert len(rep1) == 6
    assert tree_digests(tmp_path / "o1") == tree_digests(tmp_path / "o2")
    assert len(tree_digests(tmp_path / "o1")) >= 5


def test_jobs_2_with_resample_matches_jobs_1(tmp_path):
    root = tmp_path / "in"
    for i in range(4):
        flipped_glb(root / f"c{i}.glb", seed=10 + i)
    args = ["--resample", "bezier", "--fps", "24", "--json"]
    r1 = run("clean", root, "-o", tmp_path / "o1", *args, "-j", "1")
    r2 = run("clean", root, "-o", tmp_path / "o2", *args, "-j", "2")
    assert r1.exit_code == r2.exit_code == 0
    strip = lambda ds: [{k: v for k, v in without_timing(d).items() if k != "output"} for d in ds]
    assert strip(json_lines(r1.stdout)) == strip(json_lines(r2.stdout))
    assert tree_digests(tmp_path / "o1") == tree_digests(tmp_path / "o2")


def test_run_clean_api_order_and_callback(tmp_path):
    root = tmp_path / "in"
    names = ["b.glb", "a.glb", "c.glb"]
    files = [flipped_glb(root / n, seed=i) for i, n in enumerate(names)]
    seen = []
    reps = batch.run_clean(files, tmp_path / "out", jobs=2, on_result=seen.append)
    assert [Path(r.input).name for r in reps] == names     # input order, not completion order
    assert sorted(Path(r.input).name for r in seen) == sorted(names)
    assert all(r.ok for r in reps)
    assert digest(files[0]) == digest(root / "b.glb")


def test_inspect_and_check_accept_folders_and_jobs(tmp_path):
    root = _tree(tmp_path / "in")
    r1 = run("inspect", root, "--json", "-j", "1")
    r2 = run("inspect", root, "--json", "-j", "2")
    assert r1.exit_code == r2.exit_code == 0
    assert [without_timing(d) for d in json_lines(r1.stdout)] == \
        [without_timing(d) for d in json_lines(r2.stdout)]
    assert run("check", root, "-j", "2").exit_code == 1
    assert run("check", root, "--glob", "double_pendulum.gltf").exit_code == 0


def test_a_file_name_output_for_several_inputs_is_a_usage_error(tmp_path):
    root = _tree(tmp_path / "in")
    for args in ([root / "a_chain.glb", root / "z_chain.glb"], [root]):
        r = run("clean", *args, "-o", tmp_path / "x.glb")
        assert r.exit_code == 2, r.output
        assert "names a .glb file, but there are several inputs (or a folder)" in r.stderr
        assert "-o/--output" in r.stderr
        assert not (tmp_path / "x.glb").exists()


def test_override_into_a_missing_folder_creates_it(tmp_path):
    layer = tmp_path / "new" / "deeper" / "fix.usda"
    r = run("clean", USD_FLIP, "--override", layer)
    assert r.exit_code == 0, r.output
    assert layer.is_file() and "sign flip" in r.stdout


def test_default_jobs_rule(tmp_path):
    """No pool for a batch one process finishes in a few seconds (the pool's start-up would
    dominate); a pool for many files or much data. Deterministic: sizes, not timings."""
    small = []
    for i in range(20):
        p = tmp_path / f"s{i}.glb"
        p.write_bytes(b"x" * 10_000)
        small.append(p)
    assert batch.default_jobs(small) == 1
    assert batch.default_jobs(small[:1]) == 1
    many = small * 15                                     # 300 files
    assert batch.serial_estimate(many) > batch.POOL_WORTH_IT
    assert batch.default_jobs(many) == min(batch.cpus(), len(many))
    big = tmp_path / "big.glb"
    with open(big, "wb") as f:
        f.truncate(200_000_000)                           # sparse: 200 MB, no disk used
    assert batch.default_jobs([big, small[0]]) == min(batch.cpus(), 2)
