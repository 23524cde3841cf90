"""USD end to end through pipeline.api / the CLI: read, clean, write, re-read."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline import api
from pipeline.core import find_sign_flips
from pipeline.core.matrix import diagnose_matrices
from pipeline.io import usd
from helpers.usd import (PRECISION_TOL, REAL_ASSETS, chordal, copy_sample, diff_snapshots,
                         max_euler_step, quats_of, snapshot, usdz_package_errors,
                         validation_failures)


@pytest.mark.parametrize("src", REAL_ASSETS, ids=lambda p: p.parent.name)
@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usdz"])
def test_real_assets_clean_write_reread(tmp_path, src, suffix):
    dst = tmp_path / f"out{suffix}"
    report = api.clean_file(src, dst)
    assert report.ok and report.output == str(dst)
    before, after = usd.read(src), usd.read(dst)
    assert [c.target for c in after.channels] == [c.target for c in before.channels]
    assert diff_snapshots(snapshot(before.native), snapshot(after.native)) == []
    for b, a in zip(before.channels, after.channels):
        np.testing.assert_array_equal(a.times, b.times)
        assert chordal(quats_of(a), quats_of(b)).max() <= PRECISION_TOL[b.meta["precision"]]
        if a.is_quat:
            amb = {p.code for p in api.inspect(dst).all_problems() if p.target == a.target}
            if "ambiguous_180" not in amb:
                assert len(find_sign_flips(a.values)) == 0, a.target
    if suffix == ".usdz":
        assert usdz_package_errors(dst) == []
        # the old ComplianceChecker's rules: no failure the input did not have already
        assert validation_failures(dst) <= validation_failures(src)


def test_dancing_cubes_continuous_past_360_nothing_changes(tmp_path):
    src = next(p for p in REAL_ASSETS if p.parent.name == "dancingCubes")
    report = api.clean_file(src, tmp_path / "out.usda")
    assert report.summary["channels_changed"] == 0, [
        c.target for c in report.channels if c.changed]
    a, b = usd.read(src), usd.read(tmp_path / "out.usda")
    for x, y in zip(a.channels, b.channels):
        np.testing.assert_array_equal(y.values, x.values)


def _check_synth(src, dst, *, resampled=False):
    before, after = usd.read(src), usd.read(dst)
    assert diff_snapshots(snapshot(before.native), snapshot(after.native)) == [] or resampled
    assert [c.target for c in after.channels] == [c.target for c in before.channels]
    for b, a in zip(before.channels, after.channels):
        tol = PRECISION_TOL[b.meta["precision"]]
        assert a.meta["usd_type"] == b.meta["usd_type"]
        if b.representation == "matrix":
            # keys inserted where USD's matrix interpolation shrank the object; the
            # authored keys are kept bit-identical
            if not resampled:
                at = np.searchsorted(a.times, b.times)
                np.testing.assert_array_equal(a.times[at], b.times)
                np.testing.assert_array_equal(a.values[at], b.values)
            assert not diagnose_matrices(a.times, a.values, a.target)
            continue
        if not resampled:
            np.testing.assert_array_equal(a.times, b.times)
            assert chordal(quats_of(a), quats_of(b)).max() <= tol, a.target
        if a.is_quat:
            assert len(find_sign_flips(a.values)) == 0, a.target
        else:
            if b.meta.get("spline"):
                continue        # a held 0 -> 270 spline: either reading plays the same
            # continuous motion: < 12 deg of rotation per sample (a component moves more
            # near gimbal lock); wraps/alternate solutions jump >= 180 deg
            assert np.rad2deg(max_euler_step(a)) < 90.0, a.target
    return before, after


@pytest.mark.parametrize("name", ["euler_ops", "orient_flips", "skel_many_joints", "ops_misc"])
@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_synthetic_assets_are_fixed_and_nothing_else_changes(tmp_path, synth, name, suffix):
    dst = tmp_path / f"{name}{suffix}"
    report = api.clean_file(synth[name], dst)
    before = usd.read(synth[name])
    # the ops_misc clip is undamaged; its spline is a 0 -> 270 turn (a jump or a turn,
    # by the Euler rule)
    clips = sum(1 for c in before.channels if c.meta.get("value_clips") or c.meta.get("spline"))
    assert len(report.channels) - clips <= report.summary["channels_changed"] > 0
    bad = clips + sum(1 for c in before.channels
              if not (c.meta.get("value_clips") or c.meta.get("spline")) and (
              (c.is_quat and len(find_sign_flips(c.values))) or
              (c.representation == "euler" and np.rad2deg(max_euler_step(c)) >= 90.0) or
              (c.representation == "matrix" and diagnose_matrices(c.times, c.values, ""))))
    assert bad == len(before.channels)               # every generated curve was damaged
    _check_synth(synth[name], dst)


def test_sublayer_offset_clean_in_place_touches_only_the_sublayer(tmp_path, synth):
    root = copy_sample(synth["sublayer_root"], tmp_path)
    root_bytes = root.read_bytes()
    before = usd.read(root)
    report = api.clean_file(root, in_place=True)
    assert report.summary["euler_jumps_fixed"] > 0
    assert root.read_bytes() == root_bytes
    after = usd.read(root)
    (b,), (a,) = before.channels, after.channels
    np.testing.assert_array_equal(a.times, b.times)
    assert chordal(quats_of(a), quats_of(b)).max() <= 1e-9
    assert np.rad2deg(max_euler_step(a)) < 90.0


def test_sublayer_offset_override_and_copy(tmp_path, synth):
    root = copy_sample(synth["sublayer_root"], tmp_path)
    ov = root.parent / "fix.usda"
    api.clean_file(root, override=ov)
    api.clean_file(root, root.parent / "copy.usdz")
    b = usd.read(root).channels[0]
    for out in (ov, root.parent / "copy.usdz"):
        (a,) = usd.read(out).channels
        np.testing.assert_array_equal(a.times, b.times)
        assert chordal(quats_of(a), quats_of(b)).max() <= 1e-9
        assert np.rad2deg(max_euler_step(a)) < 90.0


@pytest.mark.parametrize("method", ["slerp", "bezier"])
def test_resample_keeps_representation_and_lands_on_time_codes(tmp_path, synth, method):
    for name in ("euler_ops", "orient_flips", "skel_many_joints"):
        dst = tmp_path / f"{name}.{method}.usda"
        api.clean_file(synth[name], dst, resample=method)
        before, after = _check_synth(synth[name], dst, resampled=True)
        st = after.native
        for b, a in zip(before.channels, after.channels):
            assert (a.representation, a.order, a.meta["precision"]) == \
                (b.representation, b.order, b.meta["precision"])
            codes = np.array(st.GetAttributeAtPath(a.key.attr_path).GetTimeSamples())
            # one sample per time code from the first key; the grid ends on the last key
            first, last = b.key.source.stage_times[[0, -1]]
            np.testing.assert_array_equal(codes[:-1], first + np.arange(len(codes) - 1))
            assert codes[-1] == last and 0 < codes[-1] - codes[-2] <= 1.0
            # the keys are still passed through (the grid contains them here)
            idx = np.searchsorted(a.times, b.times)
            ok = np.isclose(a.times[np.minimum(idx, a.num_keys - 1)], b.times)
            assert chordal(quats_of(a)[idx[ok]], quats_of(b)[ok]).max() <= \
                PRECISION_TOL[b.meta["precision"]] * 4


def test_no_euler_filter_leaves_euler_ops(tmp_path, synth):
    dst = tmp_path / "e.usda"
    report = api.clean_file(synth["euler_ops"], dst, euler_filter=False)
    assert report.summary["channels_changed"] == 0
    a, b = usd.read(synth["euler_ops"]), usd.read(dst)
    for x, y in zip(a.channels, b.channels):
        np.testing.assert_array_equal(y.values, x.values)


def test_clean_stage_hook_authors_into_edit_target(synth):
    from pxr import Usd
    stage = Usd.Stage.Open(str(synth["orient_flips"]))
    report = api.clean_stage(stage)
    assert report.summary["sign_flips_fixed"] > 0
    assert stage.GetRootLayer().dirty
    for c in usd.from_stage(stage).channels:
        assert len(find_sign_flips(c.values)) == 0
    stage.GetRootLayer().Reload(True)       # leave the cached layer as on disk


def test_cli_clean_usd_json(tmp_path, synth):
    from cli import main
    dst = tmp_path / "cli.usdz"
    res = CliRunner().invoke(main, ["clean", str(synth["orient_flips"]), "-o", str(dst),
                                    "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["summary"]["sign_flips_fixed"] > 0 and data["format"] == "usd"
    assert usdz_package_errors(dst) == []
    for c in usd.read(dst).channels:
        assert len(find_sign_flips(c.values)) == 0
