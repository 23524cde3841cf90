"""Splines (issue 11 part 5): rotateX/Y/Z authored as Ts splines are Euler channels of their
knots, cleaned as splines, and become time samples only with --spline-to-samples."""
from __future__ import annotations

import numpy as np
from pxr import Sdf, Ts, Usd

from helpers.cli import run
from helpers.usd import SHARED
from pipeline import api
from pipeline.io import usd

SPLINES = SHARED / "usd_openusd_splines" / "220_splines.usda"


def _spline_file(path):
    """rotateZ as a Bezier spline 0: 170, 1: -170 (an exporter's wrap), 2: -150, with
    tangents, and a dual-valued knot."""
    path.write_text('#usda 1.0\n(\n    timeCodesPerSecond = 24\n)\ndef Xform "A"\n{\n'
                    '    double xformOp:rotateZ.spline = {\n        bezier,\n'
                    '        0: 170; pre (0, 0); post curve (8, 0.2),\n'
                    '        24: -170; pre (8, 0.2); post curve (8, 0.4),\n'
                    '        48: -160 & -150; pre (8, 0.4); post linear,\n    }\n'
                    '    uniform token[] xformOpOrder = ["xformOp:rotateZ"]\n}\n')
    return path


def _eval(path, prim, attr, times):
    stage = Usd.Stage.Open(str(path))
    a = stage.GetPrimAtPath(prim).GetAttribute(attr)
    return np.array([a.Get(t) if a.Get(t) is not None else np.nan for t in times], float)


def _same_angles(a, b, tol=1e-4):
    d = np.abs((np.asarray(a) - np.asarray(b) + 180) % 360 - 180)
    return np.nanmax(d) < tol


def test_real_spline_file_has_spline_channels_and_clean_keeps_them(tmp_path):
    a = usd.read(SPLINES)
    assert not [w for w in a.warnings if w.code == "unsupported"]
    assert [(c.target, c.order, c.num_keys) for c in a.channels] == [
        ("</Prim1.xformOp:rotateX>", "x", 2), ("</Prim1.xformOp:rotateY>", "y", 2),
        ("</Prim1.xformOp:rotateZ>", "z", 2)]
    np.testing.assert_allclose(np.degrees(a.channels[1].values[:, 0]), [55, 185])
    out = tmp_path / "o.usda"
    assert run("clean", SPLINES, "-o", out).exit_code == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    for c in a.channels:
        spec = layer.GetAttributeAtPath(c.target[1:-1])
        assert spec.HasInfo("spline") and not spec.HasInfo("timeSamples")
    ts = np.linspace(-20, 100, 200)
    for c in a.channels:
        prim, attr = c.target[1:-1].split(".")
        np.testing.assert_array_equal(_eval(out, prim, attr, ts), _eval(SPLINES, prim, attr, ts))


def test_a_wrapped_knot_is_unrolled_with_its_tangents_and_stays_a_spline(tmp_path):
    src = _spline_file(tmp_path / "s.usda")
    rep = api.check(src)
    assert rep.channels[0].counts()["euler_jumps"] == 1 and rep.needs_fixing()
    out = tmp_path / "o.usda"
    rep = api.clean_file(src, out)
    assert rep.channels[0].euler_jumps_fixed == 1
    layer = Sdf.Layer.FindOrOpen(str(out))
    spline = layer.GetAttributeAtPath("/A.xformOp:rotateZ").GetInfo("spline")
    knots = list(spline.GetKnots().values())
    assert [k.GetValue() for k in knots] == [170.0, 190.0, 210.0]
    assert knots[2].IsDualValued() and knots[2].GetPreValue() == 200.0   # "-160 & -150"
    src_layer = Sdf.Layer.FindOrOpen(str(src))
    before = list(src_layer.GetAttributeAtPath("/A.xformOp:rotateZ").GetInfo(
        "spline").GetKnots().values())
    for k, b in zip(knots, before):
        assert (k.GetPreTanSlope(), k.GetPostTanSlope(), k.GetPostTanWidth(),
                k.GetNextInterpolation()) == (b.GetPreTanSlope(), b.GetPostTanSlope(),
                                              b.GetPostTanWidth(), b.GetNextInterpolation())
    assert spline.GetCurveType() == Ts.CurveTypeBezier
    # the rotation at each knot is the same; the curve no longer sweeps the long way
    after = _eval(out, "/A", "xformOp:rotateZ", [0, 24, 48])
    assert _same_angles(after, _eval(src, "/A", "xformOp:rotateZ", [0, 24, 48]))
    mid = _eval(out, "/A", "xformOp:rotateZ", np.linspace(0, 24, 50))
    assert mid.min() >= 160 and mid.max() <= 200
    ov = tmp_path / "fix.usda"
    assert run("clean", src, "--override", ov).exit_code == 0
    np.testing.assert_array_equal(_eval(ov, "/A", "xformOp:rotateZ", np.linspace(0, 48, 200)),
                                  _eval(out, "/A", "xformOp:rotateZ", np.linspace(0, 48, 200)))


def test_resample_keeps_the_spline_unless_asked_to_make_samples(tmp_path):
    src = _spline_file(tmp_path / "s.usda")
    kept = tmp_path / "k.usda"
    rep = api.clean_file(src, kept, resample="bezier", fps=24)
    assert rep.channels[0].keys_out == 3 and rep.channels[0].problems[-1].code == "not_resampled"
    kept_layer = Sdf.Layer.FindOrOpen(str(kept))
    assert kept_layer.GetAttributeAtPath("/A.xformOp:rotateZ").HasInfo("spline")
    made = tmp_path / "m.usda"
    r = run("clean", src, "-o", made, "--resample", "bezier", "--fps", "48",
            "--spline-to-samples")
    assert r.exit_code == 0, r.stderr
    made_layer = Sdf.Layer.FindOrOpen(str(made))
    spec = made_layer.GetAttributeAtPath("/A.xformOp:rotateZ")
    assert not spec.HasInfo("spline") and len(spec.GetInfo("timeSamples")) == 97
    tc = np.arange(0, 48.0001, 0.5)
    # each sample is the cleaned spline's value there (the short way from 170 to 190)
    np.testing.assert_allclose(_eval(made, "/A", "xformOp:rotateZ", tc),
                               _eval(kept, "/A", "xformOp:rotateZ", tc), atol=1e-9)
    assert _same_angles(_eval(made, "/A", "xformOp:rotateZ", [0, 24, 48]),
                        _eval(src, "/A", "xformOp:rotateZ", [0, 24, 48]))
    r = run("clean", src, "-o", tmp_path / "x.usda", "--spline-to-samples")
    assert r.exit_code == 2 and "resample" in r.stderr
