"""glTF end to end: clean (fix only and resampled) every valid real asset and every synthetic
one through the public API; check the written files against the originals, with the
Khronos validator, a second geometry reader and a reference player."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import pipeline
from helpers import ROOT, assert_same_rotation
from helpers.gltf import (REAL, assert_valid, copy_sample, load_doc, make_synth, mesh_arrays,
                          non_animation_accessors, play_slerp, synth_gltf, untouched,
                          accessor_values)
from pipeline.errors import ChannelDataError
from pipeline.io import gltf
from pipeline.model import CUBICSPLINE, LINEAR, STEP

INPUTS = [("real", n) for n in sorted(REAL)] + [("synth", n) for n in synth_gltf.SAMPLES]
AMBIGUOUS = 1e-6   # |dot| below this is a ~180 degree step: reported, kept as authored


def _input(kind, name, tmp_path):
    return copy_sample(name, tmp_path) if kind == "real" else make_synth(name, tmp_path)


def _dots(v):
    return np.sum(v[1:] * v[:-1], axis=1)


def _tol(ch):
    return 4 * ch.meta["precision"] + 1e-7


def _other_samplers(path):
    """Decoded input/output of every sampler not driving a rotation (translations...)."""
    doc = load_doc(path)
    out = {}
    for a, anim in enumerate(doc.get("animations", [])):
        rot = {c["sampler"] for c in anim["channels"] if c["target"].get("path") == "rotation"}
        for c in anim["channels"]:
            if c["target"].get("path") != "rotation" and c["sampler"] not in rot:
                s = anim["samplers"][c["sampler"]]
                out[(a, c["target"].get("node"), c["target"]["path"])] = (
                    accessor_values(path, s["input"]), accessor_values(path, s["output"]))
    return out


def _assert_rest_unchanged(src, out):
    assert untouched(load_doc(src)) == untouched(load_doc(out))
    na, nb = non_animation_accessors(src), non_animation_accessors(out)
    assert na.keys() == nb.keys()
    for k in na:
        np.testing.assert_array_equal(na[k], nb[k])
    for (n1, v1, f1), (n2, v2, f2) in zip(mesh_arrays(src), mesh_arrays(out), strict=True):
        assert n1 == n2
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
    sa, sb = _other_samplers(src), _other_samplers(out)
    assert sa.keys() == sb.keys()
    for k in sa:
        for x, y in zip(sa[k], sb[k]):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("kind,name", INPUTS, ids=[n for _, n in INPUTS])
def test_clean_fix_only(kind, name, tmp_path):
    src = _input(kind, name, tmp_path)
    before = gltf.read(src)
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    report = pipeline.clean_file(src, out)
    after = gltf.read(out)
    assert len(report.channels) == len(before.channels) == len(after.channels)
    for b, a, rep in zip(before.channels, after.channels, report.channels):
        assert a.target == b.target and a.interpolation == b.interpolation
        np.testing.assert_array_equal(a.times, b.times)                 # key times unchanged
        assert_same_rotation(a.values, b.values, atol=_tol(b), err_msg=b.target)
        d = _dots(a.values)
        amb = np.abs(d) < AMBIGUOUS
        assert np.all((d >= 0) | amb), f"{a.target}: negative dots {d[(d < 0) & ~amb][:5]}"
        if np.any(amb):
            assert rep.counts()["ambiguous_180"] >= 1
        assert rep.keys_in == rep.keys_out == b.num_keys
        if b.interpolation == CUBICSPLINE:   # the tangents went with their value
            s = np.sign(np.sum(a.values * b.values, axis=1))[:, None]
            np.testing.assert_allclose(a.in_tangents, s * b.in_tangents, atol=_tol(b))
            np.testing.assert_allclose(a.out_tangents, s * b.out_tangents, atol=_tol(b))
        if b.interpolation == LINEAR:   # a spec-conforming player shows the same motion
            t = np.linspace(b.times[0], b.times[-1], 20 * b.num_keys)
            assert_same_rotation(play_slerp(a.times, a.values, t),
                                 play_slerp(b.times, b.values, t),
                                 atol=4 * _tol(b), err_msg=b.target)
    flips = sum(int(np.sum(_dots(c.values) < -AMBIGUOUS)) for c in before.channels)
    assert (report.summary["sign_flips_fixed"] > 0) == (flips > 0)
    _assert_rest_unchanged(src, out)
    assert_valid(out)


def _hermite(times, ch, t):
    """glTF CUBICSPLINE (Appendix C) at ``t``, normalized."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    td = times[k + 1] - times[k]
    s = ((t - times[k]) / td)[:, None]
    p = ((2 * s**3 - 3 * s**2 + 1) * ch.values[k] + td[:, None] * (s**3 - 2 * s**2 + s)
         * ch.out_tangents[k] + (-2 * s**3 + 3 * s**2) * ch.values[k + 1]
         + td[:, None] * (s**3 - s**2) * ch.in_tangents[k + 1])
    return p / np.linalg.norm(p, axis=1, keepdims=True)


@pytest.mark.parametrize("method", ["slerp", "bezier"])
@pytest.mark.parametrize("kind,name", INPUTS, ids=[n for _, n in INPUTS])
def test_clean_resampled(kind, name, method, tmp_path):
    src = _input(kind, name, tmp_path)
    fps = 60.0
    fixed_path = tmp_path / "fixed" / src.name
    fixed_path.parent.mkdir()
    pipeline.clean_file(src, fixed_path)
    fixed = gltf.read(fixed_path)
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    report = pipeline.clean_file(src, out, resample=method, fps=fps)
    after = gltf.read(out)
    for f, a, rep in zip(fixed.channels, after.channels, report.channels, strict=True):
        assert a.times[0] == f.times[0] and a.times[-1] == f.times[-1]
        steps = np.diff(a.times)
        np.testing.assert_allclose(steps[:-1], 1 / fps, rtol=0, atol=1e-4 + 4e-7 * a.times[-1])
        assert 0 < steps[-1] <= 1 / fps + 1e-4
        assert rep.keys_in == f.num_keys and rep.keys_out == a.num_keys
        assert a.interpolation == (STEP if f.interpolation == STEP else LINEAR)
        assert np.allclose(np.linalg.norm(a.values, axis=1), 1, atol=_tol(f) * 4)
        d = _dots(a.values)
        assert np.all((d >= 0) | (np.abs(d) < AMBIGUOUS)), a.target
        if f.interpolation == STEP:
            # held: each sample is the last key at or before it; a grid point that lands on a
            # key once stored as float32 may hold either neighbour here (see the strict test
            # test_step_hold_at_float32_key_times)
            k = np.searchsorted(f.times, a.times, side="right") - 1
            near = np.abs(a.times - f.times[k]) <= 4e-7 * max(1.0, abs(f.times[-1]))
            prev = f.values[np.maximum(k - near, 0)]
            ok = np.minimum(np.linalg.norm(a.values - f.values[k], axis=1),
                            np.linalg.norm(a.values + f.values[k], axis=1)) <= _tol(f)
            assert_same_rotation(a.values[~ok], prev[~ok], atol=_tol(f), err_msg=a.target)
        elif f.interpolation == CUBICSPLINE:
            assert_same_rotation(a.values, _hermite(f.times, f, a.times), atol=1e-5, err_msg=a.target)
        elif method == "slerp" and not np.any(np.abs(_dots(f.values)) < AMBIGUOUS):
            assert_same_rotation(a.values, play_slerp(f.times, f.values, a.times),
                                 atol=4 * _tol(f), err_msg=a.target)
        else:   # Bezier passes through the keys
            on_key = np.isin(a.times, f.times)
            assert_same_rotation(a.values[on_key], f.values[np.isin(f.times, a.times)],
                                 atol=4 * _tol(f), err_msg=a.target)
    _assert_rest_unchanged(src, out)
    assert_valid(out)


def test_step_hold_at_float32_key_times(tmp_path):
    """STEP keys every 1/30 s resampled at 60 fps: every other grid point is a key time, and a
    player reading the float32 times must see that key's value there (no one-frame delay)."""
    b = synth_gltf.Builder("step")
    node = b.node("n")
    rng = np.random.default_rng(7)
    q = synth_gltf.smooth_quats(rng, 61, speed=3.0)
    t = (np.arange(61) / 30.0).astype("<f4")
    b.animation("a", [{"input": b.accessor(t, minmax=True), "output": b.accessor(q),
                       "interpolation": "STEP"}],
                [{"sampler": 0, "target": {"node": node, "path": "rotation"}}])
    src = synth_gltf.save(*b.finish(), tmp_path / "step.glb")
    out = tmp_path / "out.glb"
    pipeline.clean_file(src, out, resample="slerp", fps=60)
    ch = gltf.read(out).channels[0]
    k = np.searchsorted(t.astype(np.float64), ch.times, side="right") - 1
    assert_same_rotation(ch.values, q[k], atol=1e-6)


def test_ambiguous_180_reported_not_guessed(tmp_path):
    src = copy_sample("BoxAnimated", tmp_path)
    out = tmp_path / "out.gltf"
    report = pipeline.clean_file(src, out)
    (rep,) = report.channels
    assert rep.counts()["ambiguous_180"] == 1 and rep.sign_flips_fixed == 0
    np.testing.assert_array_equal(gltf.read(out).channels[0].values,
                                  gltf.read(src).channels[0].values)


@pytest.mark.parametrize("name", ["blender_03_skinned_cylinder", "opensim_double_pendulum",
                                  "RiggedSimple"])
def test_nothing_to_fix_writes_an_equivalent_file(name, tmp_path):
    src = copy_sample(name, tmp_path)
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    report = pipeline.clean_file(src, out)
    assert report.summary["channels_changed"] == 0
    da, db = load_doc(src), load_doc(out)
    for d in (da, db):
        for buf in d.get("buffers", []):
            if not buf.get("uri", "data:").startswith("data:"):
                buf.pop("uri")   # the external .bin is named after the output
    assert da == db


def _with_bad_key(tmp_path, value):
    b = synth_gltf.Builder("bad")
    node = b.node("hip")
    q = np.tile([0.0, 0.0, 0.0, 1.0], (6, 1))
    q[4] = value
    b.animation("a", [{"input": b.accessor(np.arange(6, dtype="<f4"), minmax=True),
                       "output": b.accessor(q)}],
                [{"sampler": 0, "target": {"node": node, "path": "rotation"}}])
    return synth_gltf.save(*b.finish(), tmp_path / "bad.glb")


@pytest.mark.parametrize("value", [[np.nan, 0, 0, 1], [0, 0, 0, 0]], ids=["nan", "zero"])
def test_nan_or_zero_key_is_an_error_naming_channel_and_key(tmp_path, value):
    src = _with_bad_key(tmp_path, value)
    with pytest.raises(ChannelDataError) as e:
        pipeline.clean_file(src, tmp_path / "out.glb")
    msg = str(e.value)
    assert str(src) in msg and 'animations[0].channels[0] (node "hip")' in msg and "4" in msg
    assert not (tmp_path / "out.glb").exists()


def test_clean_gltf_exporter_hook(tmp_path):
    import pygltflib
    src = make_synth("mocap_chain", tmp_path)
    g = pygltflib.GLTF2().load(str(src))
    report = pipeline.clean_gltf(g)
    assert report.summary["sign_flips_fixed"] > 0
    out = tmp_path / "hook.glb"
    g.save(str(out))
    for ch in gltf.read(out).channels:
        assert np.all(_dots(ch.values) >= 0)
    assert_valid(out)


def test_cli_clean_json(tmp_path):
    src = make_synth("quantized", tmp_path)
    out = tmp_path / "cli.gltf"
    exe = shutil.which("rotclean", path=str(ROOT / ".venv" / "bin"))
    cmd = [exe] if exe else [sys.executable, str(ROOT / "cli.py")]
    proc = subprocess.run([*cmd, "clean", str(src), "-o", str(out), "--json"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["summary"]["sign_flips_fixed"] > 0 and len(rep["channels"]) == 4
    assert_valid(out)
