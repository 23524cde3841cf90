"""pipeline.htmlreport and pipeline.plotdata: the page's embedded data, the JSON-lines loader
and the compact curve samples (the browser behaviour is in test_htmlreport_browser.py)."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pipeline import htmlreport, plotdata
from pipeline.core import find_ambiguous_180, find_euler_jumps, find_sign_flips
from pipeline.errors import InputError, RotcleanIOError
from pipeline.model import RotationChannel

from helpers.htmlreport import embedded_meta, embedded_records, embedded_samples
from helpers.tracks import spin_pair

HOSTILE = "a</script><script>alert(1)</script><!--&\u2028é.gltf"


def _record(path="x.gltf", status="ok", error=None, channels=()):
    return {"input": path, "output": None, "status": status, "error": error, "format": "gltf",
            "dry_run": False, "elapsed": 0.01,
            "summary": {"channels": len(channels), "sign_flips_fixed": 0,
                        "euler_jumps_fixed": 0, "non_unit_fixed": 0, "channels_changed": 0},
            "warnings": [], "channels": list(channels)}


def test_page_embeds_the_records_and_a_path_cannot_end_the_script():
    recs = [_record(HOSTILE, "error", f"{HOSTILE}: not glTF"), _record("b.gltf")]
    page = htmlreport.render_html(recs, options={"resample": None}, title="T <b>&",
                                  command="check")
    assert embedded_records(page) == recs
    # only the page's own 4 script elements open and close; no comment is opened
    assert page.count("<script") == 4 and page.count("</script>") == 4
    assert "<!--" not in page and "\u2028" not in page
    assert "<title>T &lt;b&gt;&amp;</title>" in page
    meta = embedded_meta(page)
    assert meta["options"] == {"resample": None} and meta["command"] == "check"


def test_curve_samples_sit_beside_the_records_as_json_prints_them():
    ch = {"target": "</A.xformOp:orient>", "sign_flips": 1, "samples": {"v": 1, "x": "</"}}
    recs = [_record("a", channels=[{"target": "</B>"}, ch]), _record("b")]
    page = htmlreport.render_html(recs)
    assert "samples" in recs[0]["channels"][1]          # the caller's dicts are unchanged
    plain = json.loads(json.dumps(recs))
    del plain[0]["channels"][1]["samples"]
    assert embedded_records(page) == plain
    assert embedded_samples(page) == [{"1": {"v": 1, "x": "</"}}, {}]


def test_page_is_self_contained():
    page = htmlreport.render_html([_record()])
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page)
    assert "@import" not in page and "url(" not in page
    assert "default-src 'none'" in page        # the CSP forbids any fetch


def test_write_html_is_atomic_and_wants_html(tmp_path):
    dst = tmp_path / "r.html"
    htmlreport.write_html([_record()], dst)
    assert embedded_records(dst.read_text()) == [_record()]
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]
    with pytest.raises(RotcleanIOError, match="html"):
        htmlreport.write_html([_record()], tmp_path / "r.txt")
    with pytest.raises(RotcleanIOError, match="does not exist"):
        htmlreport.write_html([_record()], tmp_path / "missing" / "r.html")


def test_load_jsonl_skips_blank_lines_and_names_a_bad_line(tmp_path):
    p = tmp_path / "run.jsonl"
    p.write_text(json.dumps(_record("a")) + "\n\n  \n" + json.dumps(_record("b")) + "\n")
    assert [r["input"] for r in htmlreport.load_jsonl(p)] == ["a", "b"]
    p.write_text(json.dumps(_record("a")) + "\n\n{not json\n")
    with pytest.raises(InputError) as e:
        htmlreport.load_jsonl(p)
    assert str(e.value).startswith(f"{p}: line 3: not JSON") and "\n" not in str(e.value)
    p.write_text("[1, 2]\n")
    with pytest.raises(InputError, match="line 1: expected a JSON object"):
        htmlreport.load_jsonl(p)
    p.write_text('{"a": 1}\n')
    with pytest.raises(InputError, match="line 1: not a rotclean file report"):
        htmlreport.load_jsonl(p)
    with pytest.raises(RotcleanIOError, match="file not found"):
        htmlreport.load_jsonl(tmp_path / "nope.jsonl")


# ------------------------------------------------------------------ plot data
def _spin(n, rate_deg=90.0, dt=1 / 30, flips=()):
    """A rotation about Y at ``rate_deg`` deg/s; keys in ``flips`` negated."""
    return spin_pair(n, rate_deg, dt, flips)


def test_delta_encoding_round_trips_within_the_scale(rng):
    a = rng.normal(size=300) * 50
    a[[3, 70]] = np.nan
    d = plotdata._delta(a, 1000.0)
    assert d[3] is None and d[70] is None and all(isinstance(v, int) for v in d if v is not None)
    back = plotdata.decode(d, 1000.0)
    ok = np.isfinite(a)
    assert np.all(np.isnan(back[~ok]))
    assert np.max(np.abs(back[ok] - a[ok])) <= 0.5e-3 + 1e-12


def test_samples_of_a_short_channel_keep_every_key():
    before, after = _spin(40, flips=[20, 21])
    s = plotdata.channel_samples(before, after)
    assert s["kind"] == "quat" and s["labels"] == ["x", "y", "z", "w"]
    assert s["keys"] == [40, 40] and s["points"] == [40, 40]
    t = plotdata.decode(s["before"]["t"], s["tscale"])
    assert np.allclose(t, before.times, atol=1e-3)
    for k in range(4):
        assert np.allclose(plotdata.decode(s["before"]["v"][k], s["vscale"]),
                           before.values[:, k], atol=6e-4)
        assert np.allclose(plotdata.decode(s["after"]["v"][k], s["vscale"]),
                           after.values[:, k], atol=6e-4)
    # markers are the diagnostics' own flips: the keys entering and leaving the negated run
    assert s["flips"] == pytest.approx(before.times[find_sign_flips(before.values)].tolist())
    assert s["flips"] == pytest.approx([before.times[20], before.times[22]])
    assert s["jumps"] == [] and s["ambiguous"] == []
    speed = plotdata.decode(s["after"]["s"], s["sscale"])
    assert np.allclose(speed, 90.0, atol=0.06)


def test_samples_of_a_long_channel_are_decimated_but_keep_flips_and_spikes(rng):
    n = 20_000
    flip_at = int(rng.integers(5_000, 15_000))
    before, after = _spin(n, flips=range(flip_at, n))
    s = plotdata.channel_samples(before, after)
    assert s["points"][0] <= plotdata.MAX_POINTS and s["keys"] == [n, n]
    t = plotdata.decode(s["before"]["t"], s["tscale"])
    assert np.all(np.diff(t) > 0)
    # the keys either side of the flip are kept, so the curve shows the jump
    assert np.any(np.isclose(t, before.times[flip_at], atol=1e-3))
    assert np.any(np.isclose(t, before.times[flip_at - 1], atol=1e-3))
    assert s["flips"] == pytest.approx([before.times[flip_at]])
    # the one interval with a spike (long way round) survives the speed buckets
    sp = plotdata.decode(s["before"]["s"], s["sscale"])
    # (360 - 3 deg per key) / (1/30 s): the per-component player's long way round
    assert len(sp) <= plotdata.MAX_POINTS and sp.max() == pytest.approx(357 * 30, abs=0.1)
    assert np.sum(sp > 1000) == 1
    size = len(json.dumps(s, separators=(",", ":")))
    assert size < 6000, size


def test_ambiguous_steps_are_marked_apart_from_flips():
    t = np.arange(3.0)
    q = np.array([[0, 0, 0, 1.0], [0, 1.0, 0, 0], [0, 0, 0, -1.0]])
    ch = RotationChannel("</A.xformOp:orient>", t, q)
    s = plotdata.channel_samples(ch, ch)
    assert s["ambiguous"] == pytest.approx(t[find_ambiguous_180(q)].tolist()) == [1.0, 2.0]
    assert s["flips"] == []


def test_euler_samples_are_degrees_and_mark_jumps():
    t = np.arange(6) / 24
    deg = np.array([130.0, 150.0, 170.0, -170.0, -150.0, -130.0])
    before = RotationChannel("</Rig/Wheel.xformOp:rotateZ>", t, np.radians(deg)[:, None],
                             representation="euler", order="z")
    after = before.replace(values=np.radians(np.array([130, 150, 170, 190, 210, 230.0]))[:, None])
    s = plotdata.channel_samples(before, after)
    assert s["kind"] == "euler" and s["labels"] == ["z"] and s["unit"] == "deg"
    assert np.allclose(plotdata.decode(s["before"]["v"][0], s["vscale"]), deg, atol=0.05)
    assert s["jumps"] == pytest.approx([t[3]])
    assert s["jumps"] == pytest.approx(t[find_euler_jumps(before.values, "z")].tolist())


def test_add_samples_only_on_channels_with_problems(tmp_path):
    from helpers.cli import USD_FLIP, GLTF_CLEAN, GLTF_INVALID
    from pipeline import batch
    reps = batch.run_inspect([USD_FLIP, GLTF_CLEAN, GLTF_INVALID], jobs=1)
    recs = [r.to_dict() for r in reps]
    plain = json.loads(json.dumps(recs))
    plotdata.add_samples(recs, jobs=1)
    flip_ch = recs[0]["channels"][0]
    assert flip_ch["sign_flips"] == 1 and flip_ch["samples"]["flips"] == [1.0]
    assert all("samples" not in c for r in recs[1:] for c in r["channels"])
    for r, p in zip(recs, plain):   # nothing else changed
        for c, pc in zip(r["channels"], p["channels"]):
            c.pop("samples", None)
            assert c == pc
    # an in-place run: samples read before, attached after
    table = plotdata.samples_for_files([str(USD_FLIP), str(GLTF_CLEAN)])
    assert list(table[str(USD_FLIP)]) == [flip_ch["target"]] and table[str(GLTF_CLEAN)] == {}
