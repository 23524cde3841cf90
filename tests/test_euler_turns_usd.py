"""Deliberate turns survive (issue 11, part 1) on the real files that author them: the OpenUSD
animatedTop tutorial (rotateZ:spin 0 -> 1440, precess 0 -> 360 in two keys; Step6 references
Step5 three times with layer offsets), maya-usd sphere2 (rotateZ 0 -> 360) and tinyusdz's spin
test (0 -> 1440; the value-block variant is read as unsupported and left alone).

Playback is what a viewer shows: ``ComputeLocalToWorldTransform`` of every Xformable prim at
200 times, input vs output, under every way of writing and both resamplers."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from helpers import SHARED_ASSETS
from helpers.cli import run
from helpers.playback import max_playback_diff, sample_times
from pipeline import api
from pipeline.io import usd

TOP = SHARED_ASSETS / "usd_openusd_animatedTop"
SPHERE2 = SHARED_ASSETS / "usd_mayausd_sphere2" / "sphere2.usda"
TINY = SHARED_ASSETS / "usd_tinyusdz_timesamples"
TURN_FILES = [TOP / "Step5.usda", TOP / "Step6.usda", SPHERE2,
              TINY / "timesamples-array-002.usdc", TINY / "timesamples-none-000.usda",
              TINY / "timesamples-none-000.usdc"]
MODES = {
    "o": {},
    "override": {},
    "in_place": {},
    "slerp": {"resample": "slerp"},
    "bezier": {"resample": "bezier"},
    "slerp_off": {"resample": "slerp", "euler_filter": "off"},   # was: 193 zeros for the spin
    "bezier_fps7": {"resample": "bezier", "fps": 7.0},
    "slerp_coarse": {"resample": "slerp", "fps": 0.5},           # a grid step of a full turn
}
#: playback tolerance (degrees)
TOL = 0.01


def _copy_in(src, tmp_path):
    dst = tmp_path / "in"
    shutil.copytree(src.parent, dst)
    for f in dst.rglob("*"):
        f.chmod(0o644)
    return dst / src.name


def _clean(src, tmp_path, mode):
    """Clean a copy of ``src``'s folder in ``mode``; returns (stage to play, report)."""
    inp = _copy_in(src, tmp_path)
    kw = MODES[mode]
    if mode == "override":
        out = inp.parent / "override.usda"
        return out, api.clean_file(inp, override=out, **kw)
    if mode == "in_place":
        return inp, api.clean_file(inp, in_place=True, **kw)
    out = tmp_path / "out" / ("cleaned" + inp.suffix)
    out.parent.mkdir()
    return out, api.clean_file(inp, out, **kw)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("src", TURN_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_playback_of_authored_turns_is_kept(src, mode, tmp_path):
    times = sample_times(src)
    out, report = _clean(src, tmp_path, mode)
    assert report.status == "ok"
    assert max_playback_diff(src, out, times) < TOL
    if mode in ("o", "override", "in_place"):          # nothing to fix: nothing written
        assert report.summary["euler_jumps_fixed"] == 0
        assert report.summary["channels_changed"] == 0


@pytest.mark.parametrize("src", TURN_FILES[:4], ids=lambda p: p.name)
def test_always_is_the_old_filter_and_changes_playback(src, tmp_path):
    """``--euler-filter always`` (the former default) still rewrites the turns the short way:
    the playback changes (this is the damage ``auto`` avoids)."""
    times = sample_times(src)
    out = tmp_path / ("o" + src.suffix)
    shutil.copytree(src.parent, tmp_path / "in")
    report = api.clean_file(tmp_path / "in" / src.name, out, euler_filter="always")
    assert report.summary["euler_jumps_fixed"] > 0
    assert max_playback_diff(src, out, times) > 90.0


def _euler_attrs(stage):
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if name.startswith("xformOp:rotate") and attr.GetNumTimeSamples():
                yield attr


@pytest.mark.parametrize("fps", [None, 7.0, 0.5])
@pytest.mark.parametrize("src", TURN_FILES[:4], ids=lambda p: p.name)
def test_slerp_resample_of_a_single_axis_op_is_usd_linear_playback(src, fps, tmp_path):
    """Every output sample equals what USD plays for the input at that time (linear angle
    interpolation), and no grid step turns by more than the input plays in that time."""
    out = tmp_path / ("r" + src.suffix)
    shutil.copytree(src.parent, tmp_path / "in")
    api.clean_file(tmp_path / "in" / src.name, out, resample="slerp", fps=fps)
    before, after = Usd.Stage.Open(str(src)), Usd.Stage.Open(str(out))
    n = 0
    for attr in _euler_attrs(after):
        ref = before.GetAttributeAtPath(attr.GetPath())
        times = attr.GetTimeSamples()
        got = np.array([attr.Get(t) for t in times], dtype=np.float64)
        want = np.array([ref.Get(t) for t in times], dtype=np.float64)
        np.testing.assert_allclose(got, want, rtol=0, atol=2e-3, err_msg=str(attr.GetPath()))
        n += 1
    assert n >= 1


def test_sphere2_resampled_turn_is_spread_over_the_grid(tmp_path):
    """Today's bug: sphere2's 0 -> 360 became a full turn inside one frame of the grid."""
    out = tmp_path / "r.usda"
    shutil.copytree(SPHERE2.parent, tmp_path / "in")
    for method in ("slerp", "bezier"):
        api.clean_file(tmp_path / "in" / SPHERE2.name, out, resample=method, overwrite=True)
        (ch,) = usd.read(out).channels
        steps = np.degrees(np.diff(ch.values[:, 0]))
        assert steps.sum() == pytest.approx(360.0, abs=1e-6)
        assert steps.max() <= 360.0 / (ch.num_keys - 1) + 1e-6, (method, steps)


def test_check_passes_authored_turns_and_inspect_shows_them(tmp_path):
    src = TOP / "Step5.usda"
    res = run("check", src)
    assert res.exit_code == 0, res.stdout + res.stderr
    res = run("check", "--strict", src)                  # the kept turns are warnings
    assert res.exit_code == 1 and "ambiguous_euler_step" in res.stdout
    res = run("inspect", "--json", src)
    (rep,) = [json.loads(line) for line in res.stdout.splitlines()]
    counts = {c["target"]: (c["euler_jumps"], c["ambiguous_euler_step"]) for c in rep["channels"]}
    assert counts == {"</Top.xformOp:rotateZ:precess>": (0, 1),
                      "</Top.xformOp:rotateZ:spin>": (0, 1)}
    assert "ambiguous_euler_step 1" in run("inspect", src).stdout
    # the gate and the filter agree: clean changes nothing, and check passes its output
    out = tmp_path / "o.usda"
    shutil.copytree(src.parent, tmp_path / "in")
    res = run("clean", tmp_path / "in" / src.name, "-o", out, "--json")
    assert res.exit_code == 0 and json.loads(res.stdout)["summary"]["channels_changed"] == 0
    assert run("check", out).exit_code == 0
    # inspect in mode always reports the turns as jumps (what the old default saw)
    always = api.inspect(src, euler_filter="always")
    assert sum(c.counts()["euler_jumps"] for c in always.channels) == 2


def test_cli_modes_and_the_no_euler_filter_alias(tmp_path):
    shutil.copytree(SPHERE2.parent, tmp_path / "in")
    src = tmp_path / "in" / SPHERE2.name

    def spin(*args):
        out = tmp_path / f"o{len(list(tmp_path.iterdir()))}.usda"
        res = run("clean", src, "-o", out, *args)
        assert res.exit_code == 0, res.stderr
        stage = Usd.Stage.Open(str(out))
        attr = stage.GetAttributeAtPath("/pSphere1/pSphereShape1.xformOp:rotateZ")
        return [attr.Get(t) for t in (0.0, 2.0, 4.0)]

    assert spin() == [0.0, 180.0, 360.0]
    assert spin("--euler-filter", "auto") == [0.0, 180.0, 360.0]
    assert spin("--euler-filter", "off") == spin("--no-euler-filter") == [0.0, 180.0, 360.0]
    assert spin("--euler-filter", "always") == [0.0, 0.0, 0.0]
    assert spin("--no-euler-filter", "--resample", "slerp") == [0.0, 180.0, 360.0]
    res = run("clean", src, "-o", tmp_path / "x.usda", "--euler-filter", "always",
              "--no-euler-filter")
    assert res.exit_code == 2 and "contradicts" in res.stderr
    res = run("clean", src, "-o", tmp_path / "y.usda", "--euler-filter", "sometimes")
    assert res.exit_code == 2


def test_dense_wrapped_rotate_op_is_still_fixed_by_default(tmp_path):
    """A baked curve written in [-180, 180) (what converters write) is unwrapped as before."""
    path = tmp_path / "baked.usda"
    stage = Usd.Stage.CreateNew(str(path))
    op = UsdGeom.Xform.Define(stage, "/A").AddRotateYOp(UsdGeom.XformOp.PrecisionDouble)
    deg = np.linspace(0.0, 720.0, 49)
    for t, v in enumerate((deg + 180.0) % 360.0 - 180.0):
        op.Set(float(v), float(t))
    stage.GetRootLayer().Save()
    out = tmp_path / "o.usda"
    report = api.clean_file(path, out)
    assert report.summary["euler_jumps_fixed"] == 2
    cleaned = Usd.Stage.Open(str(out))
    attr = cleaned.GetAttributeAtPath("/A.xformOp:rotateY")
    np.testing.assert_allclose([attr.Get(t) for t in attr.GetTimeSamples()], deg, atol=1e-9)
    # same rotation at every key; between the two wrap keys the playback changes on purpose
    # (the input spun -345 deg there, the output +15 deg)
    assert max_playback_diff(path, out, np.arange(49.0)) < TOL
    assert max_playback_diff(path, out, [11.5, 35.5]) > 100.0
