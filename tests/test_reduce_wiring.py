"""``reduce`` / ``cubic`` through the options, the API, the CLI and both formats: the written
files meet the bound when read back (measured with core.reduce.playback_error), are valid
(Khronos validator), fewer keys and bytes, USD times stay on the authored time codes and
SkelAnimation joints share the union of the times they need."""
from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

import pipeline
from pipeline import api
from pipeline.clean import fix_channel
from pipeline.core import angle_between
from pipeline.core.reduce import playback_error, reduce_keys
from pipeline.errors import OptionError
from pipeline.model import RotationChannel
from pipeline.options import CleanOptions
from pipeline.reduce import reduce_channels
from pipeline.report import ChannelReport
from pipeline.units import parse_angle

from helpers import ROOT, SAMPLES, SHARED_ASSETS
from helpers.cli import json_lines, run
from helpers.gltf import assert_valid, load_doc
from helpers.usd import validation_errors, validation_failures
from test_core_reduce import _assert_c1

sys.path.insert(0, str(SAMPLES))
import synth_usd  # noqa: E402

DEG = math.pi / 180
FOX = SHARED_ASSETS / "gltf_fox" / "Fox.glb"
ROBOT = SHARED_ASSETS / "gltf_raylib_robot" / "robot.glb"
B06 = SHARED_ASSETS / "gltf_blender_06_parent-inverse-anim" / "06_parent-inverse-anim.gltf"
CUBES = next((SHARED_ASSETS / "usd_openusd_dancingCubes").glob("*.usda"))


# ----------------------------------------------------------------------------- units, options

@pytest.mark.parametrize("text, rad", [("0.05deg", 0.05 * DEG), ("1e-3rad", 1e-3), (0.5, 0.5 * DEG),
                                       ("2", 2 * DEG), (" 3 deg", 3 * DEG), ("0.5mrad", 5e-4),
                                       ("0", 0.0), (0, 0.0)])
def test_parse_angle(text, rad):
    assert parse_angle(text) == pytest.approx(rad, rel=1e-15)


@pytest.mark.parametrize("text, words", [("0.5mm", "length"), ("2cm", "length"),
                                         ("1furlong", "unknown unit"), ("deg", "angle such as"),
                                         ("-1deg", ">= 0"), ("nan", "angle such as"),
                                         ("200deg", "180deg"), (True, "angle such as"),
                                         ([1], "angle such as")])
def test_parse_angle_refuses_with_one_line(text, words):
    with pytest.raises(OptionError, match=words) as ei:
        parse_angle(text)
    assert "\n" not in str(ei.value)


def test_option_rules():
    assert CleanOptions(reduce="0.05deg").reduce_tol == pytest.approx(0.05 * DEG)
    assert CleanOptions().reduce_tol is None
    with pytest.raises(OptionError, match="needs `reduce`"):
        CleanOptions(cubic=True)
    with pytest.raises(OptionError, match="give one of them"):
        CleanOptions(reduce=0.1, resample="slerp")
    # a length goes to pipeline.world (issue 13), not to the angle
    assert CleanOptions(reduce="0.5mm").reduce_length == "0.5mm"
    assert CleanOptions(reduce="0.5mm").reduce_tol is None
    assert CleanOptions(reduce="0.05deg").reduce_length is None
    with pytest.raises(OptionError, match="length tolerance"):
        CleanOptions(reduce="0.5mm", cubic=True)
    with pytest.raises(OptionError, match="length"):
        CleanOptions(reduce="-1mm")
    with pytest.raises(OptionError, match="CUBICSPLINE"):
        CleanOptions(reduce=0.1, cubic=True).check_format("usd")
    CleanOptions(reduce=0.1, cubic=True).check_format("gltf")


# ----------------------------------------------------------------------------- glTF

def _measure(src, out, tol):
    """Per channel of ``src`` (fixed, not reduced): the error of the channel read from
    ``out``; asserts the bound and returns (keys in, keys out, worst error)."""
    a = pipeline.read(src)
    b = pipeline.read(out)
    assert [c.target for c in a.channels] == [c.target for c in b.channels]
    kin = kout = 0
    worst = 0.0
    for ca, cb in zip(a.channels, b.channels):
        fa, _ = fix_channel(ca)
        ref = dict(times=fa.times, values=fa.values, interpolation=fa.interpolation,
                   representation=fa.representation, order=fa.order,
                   in_tangents=fa.in_tangents, out_tangents=fa.out_tangents)
        got = dict(times=cb.times, values=cb.values, interpolation=cb.interpolation,
                   representation=cb.representation, order=cb.order,
                   in_tangents=cb.in_tangents, out_tangents=cb.out_tangents)
        e = playback_error(ref, got)
        # float32 storage of times and values adds ~1e-7 rad
        assert e <= tol + 2e-6, (ca.target, e, tol)
        worst = max(worst, e)
        kin, kout = kin + ca.num_keys, kout + cb.num_keys
    return kin, kout, worst


@pytest.mark.parametrize("src, tol", [(FOX, 0.05), (ROBOT, 0.05), (B06, 1.0)],
                         ids=["fox", "robot", "blender06-cubicspline"])
def test_cli_reduce_gltf_meets_the_bound_and_validates(tmp_path, src, tol):
    out = tmp_path / ("out" + src.suffix)
    res = run("clean", src, "-o", out, "--reduce", f"{tol}deg", "--json")
    assert res.exit_code == 0, res.output
    rep = json_lines(res.stdout)[0]
    assert_valid(out)
    kin, kout, worst = _measure(src, out, tol * DEG)
    assert kout < kin and rep["summary"]["keys_out"] == kout
    assert rep["bytes_out"] < rep["bytes_in"]
    for ch in rep["channels"]:
        assert ch["reduce_error_deg"] is not None and ch["reduce_error_deg"] <= tol + 1e-9
        assert ch["keys_out"] <= ch["keys_in"]
    assert max(c["reduce_error_deg"] for c in rep["channels"]) == pytest.approx(
        math.degrees(worst), abs=2e-4)


def test_cli_cubic_gltf_is_c1_valid_and_within_the_bound(tmp_path):
    out = tmp_path / "fox.glb"
    res = run("clean", FOX, "-o", out, "--reduce", "0.05deg", "--cubic", "--json")
    assert res.exit_code == 0, res.output
    assert_valid(out)
    rep = json_lines(res.stdout)[0]
    n_cubic = sum(c["reduced"] == "CUBICSPLINE" for c in rep["channels"])
    assert n_cubic > 0
    doc = load_doc(out)
    assert sum(s.get("interpolation") == "CUBICSPLINE" for a in doc["animations"]
               for s in a["samplers"]) >= n_cubic
    _measure(FOX, out, 0.05 * DEG)
    checked = 0
    for ch in pipeline.read(out).channels:
        if ch.interpolation == "CUBICSPLINE" and ch.num_keys > 2:
            # float32 storage: the 1% C1 check still holds on the stored tangents
            _assert_c1(ch.times, ch.values, ch.in_tangents, ch.out_tangents)
            checked += 1
    assert checked > 0
    lin = json_lines(run("clean", FOX, "-o", tmp_path / "lin.glb", "--reduce", "0.05deg",
                         "--json").stdout)[0]
    # CUBICSPLINE only where it needs fewer keys than LINEAR
    for c, cl in zip(rep["channels"], lin["channels"]):
        assert c["keys_out"] <= cl["keys_out"]
        if c["reduced"] == "CUBICSPLINE":
            assert c["keys_out"] < cl["keys_out"]


def test_streamed_and_in_memory_reduce_write_the_same_file(tmp_path):
    a = api.clean_file(FOX, tmp_path / "a.glb", reduce="0.1deg")
    asset = api.read(FOX)
    b = api.clean(asset, reduce="0.1deg")
    api.write(asset, tmp_path / "b.glb")
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "b.glb").read_bytes()
    assert [c.keys_out for c in a.channels] == [c.keys_out for c in b.channels]


def test_reduce_off_is_lossless_and_reports_nothing(tmp_path):
    rep = api.clean_file(FOX, tmp_path / "a.glb")
    assert all(c.reduced is None and c.reduce_error_deg is None for c in rep.channels)
    assert rep.summary["keys_out"] == rep.summary["keys_in"]


@pytest.mark.parametrize("args, words", [(["--reduce", "0.5mm", "--cubic"], "length tolerance"),
                                         (["--cubic"], "--reduce"),
                                         (["--reduce", "0.1", "--resample", "slerp"], "one of")])
def test_cli_usage_errors(tmp_path, args, words):
    res = run("clean", FOX, "-o", tmp_path / "x.glb", *args)
    assert res.exit_code == 2 and words in res.output
    assert not (tmp_path / "x.glb").exists()


def test_cli_cubic_on_usd_is_refused(tmp_path):
    res = run("clean", CUBES, "-o", tmp_path / "x.usda", "--reduce", "0.1", "--cubic")
    assert res.exit_code == 1 and "CUBICSPLINE" in res.output + res.stderr


def test_clean_line_shows_keys_error_and_bytes(tmp_path):
    res = run("clean", FOX, "-o", tmp_path / "x.glb", "--reduce", "0.05deg")
    assert res.exit_code == 0
    assert "keys 2520 -> " in res.stdout and "max error" in res.stdout and "bytes" in res.stdout


def _three_playback(path, times: dict) -> dict:
    """Quaternions three.js shows (GLTFLoader + AnimationMixer), see tests/three_playback.mjs."""
    import json
    import subprocess
    assert (ROOT / "node_modules" / "three").is_dir(), "npm package three missing: run `npm ci`"
    tf = Path(path).with_suffix(".times.json")
    tf.write_text(json.dumps(times))
    proc = subprocess.run(["node", str(ROOT / "tests" / "three_playback.mjs"), str(path),
                           str(tf)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


@pytest.mark.parametrize("cubic", [False, True], ids=["linear", "cubic"])
def test_three_js_playback_within_the_bound(tmp_path, cubic):
    """An independent player: three.js plays the written file within the tolerance of
    rotclean's playback of the input (at every input key and 4 points per interval)."""
    from pipeline.core.reduce import playback, probe_times
    tol_deg = 0.05
    out = tmp_path / "fox.glb"
    api.clean_file(FOX, out, reduce=f"{tol_deg}deg", cubic=cubic)
    src = pipeline.read(FOX)
    doc = load_doc(FOX)
    want, times = {}, {}
    for ch in src.channels:
        a = doc["animations"][ch.key[0]]["name"]
        node = ch.target.split('(node "')[1].rstrip('")')
        t = probe_times(ch.times)
        times.setdefault(a, []).extend(t.tolist())
    times = {a: sorted(set(t)) for a, t in times.items()}
    for ch in src.channels:
        a = doc["animations"][ch.key[0]]["name"]
        node = ch.target.split('(node "')[1].rstrip('")')
        fixed, _ = fix_channel(ch)
        t = np.array(times[a])
        inside = (t >= ch.times[0]) & (t <= ch.times[-1])
        want[(a, node)] = (inside, playback(fixed.times, fixed.values, t))
    got = _three_playback(out, times)
    if cubic:
        assert any(s.get("interpolation") == "CUBICSPLINE"
                   for an in load_doc(out)["animations"] for s in an["samplers"])
    worst = 0.0
    for (a, node), (inside, q) in want.items():
        g = np.array(got[a][node])
        e = np.degrees(angle_between(q[inside], g[inside]))
        worst = max(worst, float(e.max()))
    # float32 keys/times in the file and three's float32 tracks: ~1e-5 deg on top
    assert worst <= tol_deg + 2e-4, worst
    assert worst > 0.01            # it is the reduced file that plays, not the input


# ----------------------------------------------------------------------------- USD

def _time_codes(path, attr_path):
    stage = Usd.Stage.Open(str(path))
    return stage.GetAttributeAtPath(attr_path).GetTimeSamples()


def test_usd_rotate_ops_reduce_per_attribute_on_authored_time_codes(tmp_path):
    src = tmp_path / "cubes.usda"
    shutil.copy(CUBES, src)
    out = tmp_path / "out.usda"
    rep = api.clean_file(src, out, reduce="0.05deg")
    kin, kout, _ = _measure(src, out, 0.05 * DEG)
    assert kout < kin
    assert validation_failures(out) <= validation_failures(src), validation_errors(out)
    a, b = pipeline.read(src), pipeline.read(out)
    for ca, cb, r in zip(a.channels, b.channels, rep.channels):
        assert ca.representation == "euler" and r.keys_needed is None
        path = ca.target.strip("<>")
        before, after = _time_codes(src, path), _time_codes(out, path)
        assert set(after) <= set(before) and len(after) == r.keys_out
    assert len({r.keys_out for r in rep.channels}) >= 1


def test_usd_skel_joints_share_the_union_of_needed_times(tmp_path):
    src = tmp_path / "skel.usda"
    synth_usd.make_skel(src, np.random.default_rng(3), joints=6, n=120)
    out = tmp_path / "out.usda"
    tol = 1.0 * DEG
    rep = api.clean_file(src, out, reduce="1deg")
    _measure(src, out, tol)
    assert validation_failures(out) <= validation_failures(src), validation_errors(out)
    outs = {r.keys_out for r in rep.channels}
    assert len(outs) == 1                                   # one time axis
    union = outs.pop()
    needed = [r.keys_needed for r in rep.channels]
    assert all(n is not None and n <= union for n in needed)
    assert union < 120 and max(needed) < union               # the sharing costs samples
    assert rep.summary["keys_shared_cost"] == sum(union - n for n in needed) > 0
    res = run("clean", src, "-o", tmp_path / "cli.usda", "--reduce", "1deg")
    assert f"{rep.summary['keys_shared_cost']} kept for shared joint times" in res.stdout
    before = _time_codes(src, "/Rig/Skel/Anim.rotations")
    after = _time_codes(out, "/Rig/Skel/Anim.rotations")
    assert set(after) <= set(before) and len(after) == union


def test_reduce_channels_groups_repair_the_union(rng):
    """Channels sharing times: each meets the bound at the common key set."""
    t = np.cumsum(rng.uniform(0.02, 0.05, 150))
    chans, reps = [], []
    for j in range(4):
        e = np.stack([np.sin(t * (j + 1)), np.cos(t * 0.5) * j * 0.3, t * 0.2], 1)
        from pipeline.core import quat_from_euler
        q = quat_from_euler(e, "xyz")
        chans.append(RotationChannel(f"j{j}", t, q, meta={"shared_times": "anim"}))
        reps.append(ChannelReport(f"j{j}", "quat", None, "LINEAR", 150, 150))
    chans.append(RotationChannel("other", t, q))
    reps.append(ChannelReport("other", "quat", None, "LINEAR", 150, 150))
    out = reduce_channels(chans, reps, CleanOptions(reduce="0.2deg"))
    common = out[0].times
    for c, new in zip(chans[:4], out[:4]):
        assert np.array_equal(new.times, common)
        e = playback_error(dict(times=c.times, values=c.values),
                           dict(times=new.times, values=new.values))
        assert e <= 0.2 * DEG * (1 + 1e-9)
    assert out[4].num_keys == reduce_keys(t, q, 0.2 * DEG).num_keys   # not in the group
    assert max(r.keys_needed for r in reps[:4]) <= out[0].num_keys < 150


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_clean_channel_reduce_from_the_fix_patch_is_reduce_of_the_fixed_channel(rng, dtype):
    """clean_channel with ``reduce`` hands a sign fix to the reduction as negated rows
    (reduce.reduce_negated): the same channel and report as reducing the fixed channel; a fix that
    normalizes keys, or none, goes the usual way."""
    from pipeline.clean import clean_channel
    from pipeline.model import KeyPatch
    from pipeline.reduce import reduce_channel
    n = 2000
    t = np.cumsum(rng.uniform(0.01, 0.04, n))
    e = np.stack([np.sin(t), np.cos(0.7 * t) * 0.5, np.sin(1.3 * t + 1)], 1)
    q = pipeline.core.quat_from_euler(e + rng.normal(0, 1e-4, e.shape), "xyz")
    q[rng.random(n) < 0.05] *= -1.0                        # sign flips
    for nonunit in (False, True):
        v = q.copy()
        if nonunit:
            v[7] *= 1.5
        v = v.astype(dtype)
        v.setflags(write=False)
        ch = RotationChannel("x", t, v)
        for tol in ("0.01deg", "0.5deg", "1e-9deg"):
            opts = CleanOptions(reduce=tol)
            got, rep = clean_channel(ch, opts)
            fixed, ref_rep = fix_channel(ch, opts)
            want = reduce_channel(fixed, ref_rep, opts)
            assert isinstance(fix_channel(ch, opts, patch=True)[0], KeyPatch)
            assert rep.to_dict() == ref_rep.to_dict() and rep.sign_flips_fixed > 0
            assert got.values.dtype == want.values.dtype
            assert got.times.tobytes() == want.times.tobytes()
            assert got.values.tobytes() == want.values.tobytes()          # bit for bit
            assert rep.keys_out == got.num_keys
            assert got.interpolation == want.interpolation and dict(got.meta) == dict(want.meta)
