"""Stages as they are in a production checkout (issue 11 part 4): missing references open
with warnings, outputs compose where written, --in-place names the layer it rewrote,
--override keeps the root layer's metadata."""
from __future__ import annotations

import json
import os
from pathlib import Path

from pxr import Sdf, Tf, Usd

from helpers.cli import run
from helpers.usd import SHARED

TEAPOT = SHARED / "usd_usdwg_intentvfx_teapot" / "scenes"


def resolved_layers(path: Path, root: Path) -> set[str]:
    """The layers a stage opened on ``path`` uses, relative to ``root`` (package entries as
    ``pkg.usdz[entry]``), anonymous layers left out."""
    with Tf.DiagnosticTrap() as trap:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
        trap.Clear()
    out = set()
    for layer in stage.GetUsedLayers():
        if layer.anonymous:
            continue
        outer, bracket, inner = layer.realPath.partition("[")
        out.add(os.path.relpath(outer, root).replace(os.sep, "/") + bracket + inner)
    return out


def _json_lines(text: str) -> list[dict]:
    return [json.loads(x) for x in text.splitlines() if x.startswith("{")]


def test_missing_reference_opens_with_a_warning_per_missing_path_and_cleans_the_rest(tmp_path):
    src = TEAPOT / "teapotScene.usd"
    r = run("check", "--json", src)
    (rep,) = _json_lines(r.stdout)
    assert rep["status"] == "ok", rep["error"]
    (w,) = [w for w in rep["warnings"] if w["code"] == "unresolved_asset"]
    assert w["target"].endswith("assets/teapot/teapot_animCycle.usd@")
    assert w["count"] == 548 and "teapotScene_animCycle.usd" in w["message"]
    assert len(rep["channels"]) == 2        # the camera's rotations compose and are read
    out = tmp_path / "elsewhere" / "teapotScene.usd"
    r = run("clean", src, "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    # -o to another folder: every layer the input resolves, the output resolves too
    got = resolved_layers(out, Path("/")) - {str(out)[1:]}
    assert got == resolved_layers(src, Path("/")) - {str(src)[1:]} and len(got) > 5


def test_every_output_of_a_batch_over_the_shared_assets_resolves_the_layers_of_its_input(
        tmp_path):
    out = tmp_path / "out"
    r = run("clean", SHARED, "-o", out, "--glob", "*.usd*", "--json")
    reps = _json_lines(r.stdout)
    assert reps and all(x["status"] == "ok" for x in reps), [x["error"] for x in reps]
    assert r.exit_code == 0, r.stderr
    checked = 0
    for rep in reps:
        src, dst = Path(rep["input"]), Path(rep["output"])
        if src.suffix == ".usdz":
            continue                        # a package resolves inside itself
        assert dst.is_file()
        assert resolved_layers(dst, out) == resolved_layers(src, SHARED), src
        checked += 1
    assert checked >= 40


def test_batch_outputs_reference_their_cleaned_siblings(tmp_path):
    """animatedTop: Step6 references Step5; in the batch output Step6 opens the output's
    Step5, not the input's."""
    out = tmp_path / "out"
    src = SHARED / "usd_openusd_animatedTop"
    r = run("clean", src, "-o", out)
    assert r.exit_code == 0, r.stderr
    assert resolved_layers(out / "Step6.usda", out) == {"Step5.usda", "Step6.usda",
                                                        "top.geom.usd"}
    layer = Sdf.Layer.FindOrOpen(str(out / "Step6.usda"))
    assert set(layer.GetCompositionAssetDependencies()) == {"./Step5.usda"}


def test_batch_on_a_pool_references_cleaned_siblings(tmp_path):
    """The same with -j 2: the pool's workers get the batch's input -> output map once
    (batch.pool_map's ``shared``), not with every file, and still use it."""
    out = tmp_path / "out"
    r = run("clean", SHARED / "usd_openusd_animatedTop", "-o", out, "-j", "2")
    assert r.exit_code == 0, r.stderr
    layer = Sdf.Layer.FindOrOpen(str(out / "Step6.usda"))
    assert set(layer.GetCompositionAssetDependencies()) == {"./Step5.usda"}


def test_sibling_map_is_normalized_once_per_batch_map():
    from pipeline.io.usd import writer
    a = {"/x/./a.usda": "/o/b/../a.usda"}
    m = writer._abs_map(a)
    assert m == {"/x/a.usda": "/o/a.usda"}
    assert writer._abs_map(a) is m               # the same batch map: not normalized again
    a["/x/c.usda"] = "/o/./c.usda"               # a grown map is normalized again
    assert writer._abs_map(a) == {"/x/a.usda": "/o/a.usda", "/x/c.usda": "/o/c.usda"}
    b = {"/y/a.usda": "/p/a.usda"}
    assert writer._abs_map(b) == b and writer._abs_map(None) == {}


def _referencing_pair(d: Path) -> Path:
    (d / "anim.usda").write_text(
        '#usda 1.0\ndef Xform "A"\n{\n    quatf xformOp:orient.timeSamples = {\n'
        '        0: (1, 0, 0, 0),\n        1: (-0.9, -0.4359, 0, 0),\n    }\n'
        '    uniform token[] xformOpOrder = ["xformOp:orient"]\n}\n')
    (d / "shot.usda").write_text('#usda 1.0\ndef Xform "Shot" (\n'
                                 '    references = @./anim.usda@</A>\n)\n{\n}\n')
    return d / "shot.usda"


def test_in_place_names_the_layer_it_rewrote(tmp_path):
    shot = _referencing_pair(tmp_path)
    before = shot.read_bytes()
    r = run("clean", "--in-place", shot, "--json")
    assert r.exit_code == 0, r.stderr
    (rep,) = _json_lines(r.stdout)
    assert rep["output"] == str(tmp_path / "anim.usda")
    assert shot.read_bytes() == before
    r = run("clean", "--in-place", shot)
    assert f"{shot} -> {shot}:" in r.stdout     # nothing left to change: nothing rewritten


def test_override_keeps_root_metadata_and_invents_no_timing(tmp_path):
    src = tmp_path / "shot.usda"
    src.write_text('#usda 1.0\n(\n    "shot 10"\n    doc = "layout pass"\n'
                   '    customLayerData = {\n        string pipeline = "v3"\n    }\n'
                   '    startTimeCode = 0\n    endTimeCode = 1\n)\n'
                   'def Xform "A"\n{\n    quatf xformOp:orient.timeSamples = {\n'
                   '        0: (1, 0, 0, 0),\n        1: (-0.9, -0.4359, 0, 0),\n    }\n'
                   '    uniform token[] xformOpOrder = ["xformOp:orient"]\n}\n')
    ov = tmp_path / "shot.fix.usda"
    r = run("clean", src, "--override", ov)
    assert r.exit_code == 0, r.stderr
    layer = Sdf.Layer.FindOrOpen(str(ov))
    assert layer.comment == "shot 10" and layer.documentation == "layout pass"
    assert dict(layer.customLayerData) == {"pipeline": "v3"}
    assert (layer.startTimeCode, layer.endTimeCode) == (0, 1)
    assert not layer.HasTimeCodesPerSecond() and not layer.HasFramesPerSecond()
    # with authored timing it is carried, so the input sublayer keeps ratio 1
    src.write_text(src.read_text().replace('    startTimeCode = 0\n',
                                           '    framesPerSecond = 30\n    startTimeCode = 0\n'))
    r = run("clean", src, "--override", ov, "--overwrite")
    assert r.exit_code == 0, r.stderr
    layer.Reload()
    assert layer.framesPerSecond == 30 and not layer.HasTimeCodesPerSecond()
    stage = Usd.Stage.Open(str(ov))
    assert stage.GetTimeCodesPerSecond() == 30
    (q,) = [stage.GetPrimAtPath("/A").GetAttribute("xformOp:orient").GetTimeSamples()]
    assert list(q) == [0.0, 1.0]


def test_value_block_message_counts_the_blocked_samples():
    src = SHARED / "usd_tinyusdz_timesamples" / "timesamples-none-000.usda"
    r = run("check", "--json", src)
    (rep,) = _json_lines(r.stdout)
    (row,) = [c for c in rep["channels"] if c["unsupported"]]
    assert row["unsupported"] == 1
    assert row["problems"][0]["message"] == "of 3 time samples are value blocks; not handled"
