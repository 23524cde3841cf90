"""The Python API: read / clean / write / clean_file / inspect / check / clean_stage /
clean_gltf, with the CLI's option names and defaults."""
from __future__ import annotations

import dataclasses
import inspect as pyinspect

import numpy as np
import pytest

from pipeline import cli
import pipeline
from pipeline import CleanOptions, DEFAULTS
from pipeline.errors import OptionError, OutputExistsError, RotcleanError

from helpers import assert_same_rotation
from helpers.cli import (USD_FLIP, GLTF_CLEAN, flipped_glb, bad_file, digest, negative_dots, run)


def _cli_params(command):
    return {p.name: p for p in command.params}


def test_every_clean_option_is_a_cli_option_with_the_same_default():
    fields = {f.name for f in dataclasses.fields(CleanOptions)}
    for command in (cli.clean, cli.plot):
        params = _cli_params(command)
        assert fields <= set(params), fields - set(params)
        for name in fields:
            assert params[name].default == getattr(DEFAULTS, name), name
    assert set(cli.CLEAN_OPTION_NAMES) == fields


def test_clean_file_keywords_match_clean_command_flags():
    import click
    sig = pyinspect.signature(pipeline.clean_file).parameters
    params = _cli_params(cli.clean)
    ctx = click.Context(cli.clean)
    for name in ("in_place", "override", "overwrite", "dry_run"):
        assert name in sig and name in params
        assert params[name].get_default(ctx) == sig[name].default


def test_unknown_option_is_an_option_error():
    with pytest.raises(OptionError, match="unknown clean option"):
        pipeline.clean_file(USD_FLIP, dry_run=True, resampel="slerp")
    with pytest.raises(OptionError, match="resample"):
        pipeline.clean_file(USD_FLIP, dry_run=True, resample="cubic")


def test_api_names_are_the_functions_not_submodules():
    import pipeline.clean  # noqa: F401  (the channel-cleaning submodule)
    import pipeline as p
    for name in ("read", "clean", "write", "clean_file", "inspect", "check", "clean_stage",
                 "clean_gltf"):
        assert callable(getattr(p, name)), name


def test_read_clean_write_round_trip(tmp_path):
    asset = pipeline.read(USD_FLIP)
    before = [c.values.copy() for c in asset.channels]
    report = pipeline.clean(asset)
    assert report.summary["sign_flips_fixed"] == 1
    assert report.channels[0].target == asset.channels[0].target
    out = tmp_path / "t.usdz"
    pipeline.write(asset, out)
    again = pipeline.read(out)
    assert negative_dots(out) == 0
    for b, c in zip(before, again.channels):
        assert_same_rotation(b, c.values, atol=1e-6)  # quatf storage


def test_clean_file_with_options_and_report(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb", keys=121)
    rep = pipeline.clean_file(src, tmp_path / "o.glb", resample="slerp", fps=10)
    assert rep.ok and rep.output == str(tmp_path / "o.glb")
    assert {c.keys_out for c in rep.channels} == {11}
    opts = CleanOptions(resample="slerp", fps=10)
    rep2 = pipeline.clean_file(src, tmp_path / "o2.glb", options=opts)
    assert rep2.to_dict()["channels"] == rep.to_dict()["channels"]
    assert digest(tmp_path / "o.glb") == digest(tmp_path / "o2.glb")


def test_clean_file_refuses_overwrite_and_dry_run_writes_nothing(tmp_path):
    src = flipped_glb(tmp_path / "chain.glb")
    dst = tmp_path / "o.glb"
    rep = pipeline.clean_file(src, dst, dry_run=True)
    assert rep.dry_run and rep.output is None and not dst.exists()
    assert rep.summary["sign_flips_fixed"] > 0
    dst.write_bytes(b"x")
    with pytest.raises(OutputExistsError) as info:
        pipeline.clean_file(src, dst)
    assert str(info.value) == f"{dst}: output exists (overwrite=True replaces it)"
    with pytest.raises(OptionError, match="output is the input"):
        pipeline.clean_file(src, src)
    with pytest.raises(OptionError, match="keeps the format"):
        pipeline.clean_file(src, tmp_path / "o.usda")
    assert dst.read_bytes() == b"x"


def test_inspect_and_check(tmp_path):
    rep = pipeline.inspect(USD_FLIP)
    assert rep.channels[0].counts()["sign_flips"] == 1
    assert pipeline.check(USD_FLIP).needs_fixing()
    assert not pipeline.check(GLTF_CLEAN).needs_fixing()
    with pytest.raises(RotcleanError) as info:
        pipeline.inspect(bad_file(tmp_path / "b.glb"))
    assert str(info.value).startswith(str(tmp_path / "b.glb") + ": ")
    assert "\n" not in str(info.value)


def _orient_stage(tmp_path, flips):
    from pxr import Usd, UsdGeom, Gf
    path = tmp_path / "export.usda"
    stage = Usd.Stage.CreateNew(str(path))
    xf = UsdGeom.Xform.Define(stage, "/Rig/Arm")
    op = xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    ang = np.linspace(0, 3 * np.pi, 24)
    for i, a in enumerate(ang):
        s = -1.0 if i in flips else 1.0
        op.Set(Gf.Quatd(s * np.cos(a / 2), 0.0, s * np.sin(a / 2), 0.0), Usd.TimeCode(i))
    return stage, op.GetAttr(), ang


def _quats(attr, n):
    return np.array([[*attr.Get(i).GetImaginary(), attr.Get(i).GetReal()] for i in range(n)])


def test_clean_stage_edits_the_edit_target_and_saves_nothing(tmp_path):
    stage, attr, ang = _orient_stage(tmp_path, flips={5, 6, 13})
    stage.GetRootLayer().Save()
    on_disk = digest(tmp_path / "export.usda")
    q0 = _quats(attr, 24)
    rep = pipeline.clean_stage(stage)
    assert rep.summary["sign_flips_fixed"] == 4  # runs 5-6 and 13: a flip into and out of each
    q1 = _quats(attr, 24)
    assert (np.einsum("ij,ij->i", q1[:-1], q1[1:]) >= 0).all()
    assert_same_rotation(q0, q1)
    assert digest(tmp_path / "export.usda") == on_disk      # nothing saved
    assert stage.GetRootLayer().dirty


def test_clean_gltf_in_memory(tmp_path):
    import pygltflib
    src = flipped_glb(tmp_path / "chain.glb")
    g = pygltflib.GLTF2.load(str(src))
    rep = pipeline.clean_gltf(g)
    assert rep.summary["sign_flips_fixed"] > 0
    out = tmp_path / "saved.glb"
    g.save(str(out))
    assert negative_dots(src) > 0 and negative_dots(out) == 0
    for a, b in zip(pipeline.read(src).channels, pipeline.read(out).channels):
        assert_same_rotation(a.values, b.values, atol=1e-6)
        assert np.array_equal(a.times, b.times)


# --------------------------------------------------------------------------- one rule, one place
@pytest.mark.parametrize("kwargs, flag, api", [
    (dict(fps=30), "--fps", "`fps` is the grid rate of a resample: it needs `resample`"),
    (dict(step="interpolate"), "--step", "`step` 'interpolate' says how STEP channels are "
                                         "resampled: it needs `resample`"),
])
def test_option_rules_are_the_same_in_the_api_and_the_cli(tmp_path, kwargs, flag, api):
    """CleanOptions.__post_init__ holds the rule: the API and the CLI refuse alike, each in
    its own words (the API names parameters, the CLI names flags)."""
    with pytest.raises(OptionError) as e:
        pipeline.clean_file(GLTF_CLEAN, tmp_path / "o.gltf", **kwargs)
    assert api in str(e.value) and "--" not in str(e.value)
    args = [flag, str(next(iter(kwargs.values())))]
    r = run("clean", GLTF_CLEAN, "-o", tmp_path / "o.gltf", *args)
    assert r.exit_code == 2
    assert api.replace("`fps`", "--fps").replace("`step`", "--step").replace(
        "`resample`", "--resample") in r.stderr
    assert not (tmp_path / "o.gltf").exists()


def test_output_float_is_refused_for_usd_in_both_words(tmp_path):
    with pytest.raises(OptionError, match=r"`output_float` is for glTF files"):
        pipeline.clean_file(USD_FLIP, tmp_path / "o.usdz", output_float=True)
    r = run("clean", USD_FLIP, "-o", tmp_path / "o.usdz", "--output-float")
    assert r.exit_code == 1
    assert f"rotclean: error: {USD_FLIP}: --output-float is for glTF files" in r.stderr
    assert not (tmp_path / "o.usdz").exists()


def test_library_messages_name_parameters_not_flags(tmp_path):
    dst = tmp_path / "o.gltf"
    dst.write_bytes(b"x")
    messages = []
    for call in (lambda: pipeline.clean_file(GLTF_CLEAN, dst),
                 lambda: pipeline.clean_file(GLTF_CLEAN, GLTF_CLEAN),
                 lambda: pipeline.clean_file(GLTF_CLEAN, override=tmp_path / "o.usda"),
                 lambda: pipeline.clean_file(GLTF_CLEAN, tmp_path / "o.usda"),
                 lambda: pipeline.clean_file(GLTF_CLEAN)):
        with pytest.raises(RotcleanError) as e:
            call()
        messages.append(str(e.value))
    assert all("--" not in m for m in messages), messages
    assert messages[0].endswith("output exists (overwrite=True replaces it)")
    assert "use in_place=True" in messages[1]
    assert "override layers are for USD files" in messages[2]
    assert messages[3].endswith("cannot write gltf to a .usda file; rotclean keeps the format "
                                "(use .gltf or .glb)")
    r = run("clean", GLTF_CLEAN, "-o", dst)
    assert f"{dst}: output exists (--overwrite replaces it)" in r.stderr


def test_one_input_check_one_wording(tmp_path):
    for path in (tmp_path / "missing.glb", tmp_path / "missing.usda"):
        with pytest.raises(RotcleanError) as e:
            pipeline.read(path)
        assert str(e.value) == f"{path}: file not found"
