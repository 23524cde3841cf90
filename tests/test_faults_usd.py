"""Bad and hostile USD input (issue 6): one-line error naming the file and cause, exit 1, no
output, the input unchanged; in a batch the others still processed. Unsupported features
(splines, value clips, animated matrices, blocked samples) are warned about, not fatal."""
from __future__ import annotations

import json
import shutil
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf

from helpers.faults import (assert_inspect_rejects, assert_rejected, bytes_case, error_lines,
                            folder_digests, run, temp_files)
from pipeline.errors import RotcleanError
from helpers.usd import USD_SAMPLES

ORIENT = '''#usda 1.0
(
    timeCodesPerSecond = 24
)
def Xform "A"
{
    quatf xformOp:orient.timeSamples = {
        0: (1, 0, 0, 0),
        1: (0.7071, 0.7071, 0, 0),
        2: (0, 1, 0, 0),
        3: (-0.7071, 0.7071, 0, 0),
    }
    uniform token[] xformOpOrder = ["xformOp:orient"]
}
'''

SKEL = '''#usda 1.0
def SkelAnimation "Anim"
{
    uniform token[] joints = ["Hips", "Hips/Spine", "Hips/Spine/Neck"]
    quatf[] rotations.timeSamples = {
        0: [(1, 0, 0, 0), (1, 0, 0, 0)],
        1: [(1, 0, 0, 0), (1, 0, 0, 0)],
    }
}
'''


def _text(name, text):
    def make(d: Path) -> Path:
        p = d / name
        p.write_text(text)
        return p
    return make


def _usdc(edit):
    """A real crate file (the orient layer exported as .usdc), then ``edit(bytearray)``."""
    def make(d: Path) -> Path:
        src = d / "src.usda"
        src.write_text(ORIENT)
        p = d / "x.usdc"
        assert Sdf.Layer.FindOrOpen(str(src)).Export(str(p))
        src.unlink()
        data = bytearray(p.read_bytes())
        assert data[:8] == b"PXR-USDC"
        edit(data)
        p.write_bytes(bytes(data))
        return p
    return make


def _zip(name, entries):
    def make(d: Path) -> Path:
        p = d / name
        with zipfile.ZipFile(p, "w", zipfile.ZIP_STORED) as z:
            for n, text in entries:
                z.writestr(n, text)
        return p
    return make


def _truncate_half(data: bytearray):
    del data[len(data) // 2:]


def _bad_toc(data: bytearray):
    struct.pack_into("<Q", data, 16, len(data) * 4)   # table of contents beyond the end


def _scramble_tail(data: bytearray):
    rng = np.random.default_rng(7)
    n = len(data) // 3
    data[-n:] = rng.bytes(n)


SUBLAYER_MISSING = '#usda 1.0\n(\n    subLayers = [@./nope.usda@]\n)\n' + ORIENT.split(")\n", 1)[1]
REFERENCE_MISSING = ('#usda 1.0\ndef Xform "R" (\n    references = @./gone.usda@</A>\n)\n{\n}\n')

CASES = [
    ("empty .usda", bytes_case("x.usda", b""), ["empty"]),
    ("empty .usdc", bytes_case("x.usdc", b""), ["empty"]),
    ("empty .usd", bytes_case("x.usd", b""), ["empty"]),
    ("empty .usdz", bytes_case("x.usdz", b""), ["empty"]),
    ("random bytes .usda", bytes_case("x.usda", lambda r: r.bytes(2048)), ["not a readable USD"]),
    ("random bytes .usd", bytes_case("x.usd", lambda r: r.bytes(2048)), ["not a readable USD"]),
    ("usda syntax error", _text("x.usda", ORIENT.replace("(0, 1, 0, 0),", "(0, 1, 0, 0")),
     ["not a readable USD", "x.usda:11:", "parse error"]),
    ("usda header only, then garbage", _text("x.usda", "#usda 1.0\n}}}{{{\n"),
     ["not a readable USD"]),
    ("usda wrong type for a value", _text("x.usda", ORIENT.replace("(0, 1, 0, 0)", '"text"')),
     ["not a readable USD"]),
    ("usdc truncated crate", _usdc(_truncate_half), ["not a readable USD"]),
    ("usdc table of contents beyond the end", _usdc(_bad_toc), ["not a readable USD"]),
    ("usdc scrambled sections", _usdc(_scramble_tail), ["not a readable USD"]),
    ("usdc magic only", bytes_case("x.usdc", b"PXR-USDC"), ["not a readable USD"]),
    ("usdz not a zip", bytes_case("x.usdz", lambda r: r.bytes(1024)), ["not a readable USD"]),
    ("usdz zip signature, then garbage", bytes_case("x.usdz", b"PK\x03\x04" + b"\0" * 60),
     ["not a readable USD"]),
    ("usdz with no layer", _zip("x.usdz", [("readme.txt", "no layer")]), ["x.usdz"]),
    ("timeCodesPerSecond zero", _text("x.usda", ORIENT.replace("= 24", "= 0")),
     ["timeCodesPerSecond"]),
    ("rotations shorter than joints", _text("x.usda", SKEL),
     ["</Anim.rotations>", "2 rotations per sample but 3 joints"]),
    ("rotations longer than joints", _text("x.usda", SKEL.replace(
        '["Hips", "Hips/Spine", "Hips/Spine/Neck"]', '["Hips"]')),
     ["</Anim.rotations>", "but 1 joints"]),
    ("NaN orient sample", _text("x.usda", ORIENT.replace("(0, 1, 0, 0)", "(nan, 1, 0, 0)")),
     ["</A.xformOp:orient>", "key 2"]),
    ("zero orient sample", _text("x.usda", ORIENT.replace("(0, 1, 0, 0)", "(0, 0, 0, 0)")),
     ["</A.xformOp:orient>", "key 2"]),
    ("inf Euler sample", _text("x.usda", '#usda 1.0\ndef Xform "A"\n{\n'
                               '    float xformOp:rotateX.timeSamples = {0: 0, 1: inf, 2: 3}\n'
                               '    uniform token[] xformOpOrder = ["xformOp:rotateX"]\n}\n'),
     ["</A.xformOp:rotateX>", "key 1"]),
]
IDS = [c[0] for c in CASES]
#: a partial checkout: the file opens, each missing path is an ``unresolved_asset`` warning
#: and what composes is cleaned (issue 11 part 4)
MISSING_CASES = [
    ("usdz whose sublayer is missing", _zip("x.usdz", [("root.usda", SUBLAYER_MISSING)]),
     "nope.usda"),
    ("sublayer does not exist", _text("x.usda", SUBLAYER_MISSING), "nope.usda"),
    ("reference to a missing file", _text("x.usda", REFERENCE_MISSING), "gone.usda"),
]


@pytest.mark.parametrize("label,make,words", CASES, ids=IDS)
def test_bad_usd_is_rejected_cleanly(tmp_path, label, make, words, capfd):
    d = tmp_path / "in"
    d.mkdir()
    src = make(d)
    line = assert_rejected(src, *words)
    assert "pxrInternal" not in line and "Traceback" not in line   # USD's C++ noise trimmed
    out, err = capfd.readouterr()
    assert "Coding Error" not in err and "Runtime Error" not in err   # USD kept off stderr


def test_usdz_entry_escaping_the_package_is_refused_and_nothing_written_outside(tmp_path):
    """A hostile .usdz with a ``../`` member: cleaning refuses to unpack it (no file is
    created next to the package's folder), exit 1, nothing written."""
    d = tmp_path / "in"
    d.mkdir()
    p = d / "x.usdz"
    with zipfile.ZipFile(p, "w", zipfile.ZIP_STORED) as z:
        z.writestr("root.usda", ORIENT)
        z.writestr("../../evil.txt", "pwned")
    before = sorted(tmp_path.rglob("*"))
    assert_rejected(p, "escapes the package")
    assert not (tmp_path / "evil.txt").exists() and not (tmp_path.parent / "evil.txt").exists()
    assert sorted(tmp_path.rglob("*")) == sorted(before + [tmp_path / "in-out"])


def test_in_place_on_a_bad_file_leaves_it_byte_identical(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    p = d / "x.usda"
    p.write_text(ORIENT.replace("(0, 1, 0, 0)", "(nan, 1, 0, 0)"))
    before = folder_digests(d)
    r = run("clean", "--in-place", p)
    assert r.exit_code == 1 and len(error_lines(r.stderr)) == 1
    assert folder_digests(d) == before and temp_files(d) == []


@pytest.mark.parametrize("label,make,missing", MISSING_CASES,
                         ids=[c[0] for c in MISSING_CASES])
def test_missing_layers_are_warned_and_the_rest_is_cleaned(tmp_path, label, make, missing):
    d = tmp_path / "in"
    d.mkdir()
    src = make(d)
    before = folder_digests(d)
    r = run("check", "--json", src)
    (rep,) = [json.loads(x) for x in r.stdout.splitlines()]
    assert rep["status"] == "ok", rep["error"]
    (w,) = [w for w in rep["warnings"] if w["code"] == "unresolved_asset"]
    assert missing in w["target"] and w["count"] == 1
    out = tmp_path / "out" / src.name
    out.parent.mkdir()
    r = run("clean", src, "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    assert out.is_file() and folder_digests(d) == before
    targets = [c["target"] for c in json.loads(r.stdout)["channels"]]
    assert targets == (["</A.xformOp:orient>"] if "sublayer" in label else [])


@pytest.mark.parametrize("label,make,words", CASES[:17], ids=IDS[:17])
def test_inspect_reports_unreadable_files(tmp_path, label, make, words):
    d = tmp_path / "in"
    d.mkdir()
    assert_inspect_rejects(make(d), *words)


def test_unsupported_features_are_warned_and_the_rest_is_cleaned(tmp_path):
    """The synthetic ops_misc sample has a spline, value clips and an animated matrix: the
    file is cleaned (exit 0), and since issue 11 each of them is a channel of its own."""
    src_dir = tmp_path / "in"
    shutil.copytree(USD_SAMPLES / "synth", src_dir)
    src = src_dir / "ops_misc.usda"
    before = folder_digests(src_dir)
    out = tmp_path / "out" / "ops_misc.usda"
    out.parent.mkdir()
    r = run("clean", src, "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    (rep,) = [json.loads(x) for x in r.stdout.splitlines()]
    assert rep["warnings"] == []           # nothing of it is unsupported any more
    targets = {c["target"] for c in rep["channels"]}
    assert {"</World/Splined.xformOp:rotateX>", "</World/Clipped.xformOp:rotateY>",
            "</World/Matrix.xformOp:transform>"} <= targets
    assert out.is_file() and folder_digests(src_dir) == before


def test_blocked_samples_are_warned_not_fatal(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    p = d / "x.usda"
    p.write_text('#usda 1.0\ndef Xform "A"\n{\n    float3 xformOp:rotateXYZ.timeSamples = {\n'
                 '        0: (0, 0, 0),\n        1: None,\n    }\n'
                 '    uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]\n}\n')
    r = run("check", "--json", "--strict", p)
    (rep,) = [json.loads(x) for x in r.stdout.splitlines()]
    assert rep["status"] == "ok" and r.exit_code == 1   # --strict fails on the warning
    (row,) = [c for c in rep["channels"] if c["unsupported"]]   # its own inspect row
    assert row["target"] == "</A.xformOp:rotateXYZ>" and row["keys"] == 0
    assert "block" in row["problems"][0]["message"]


def test_batch_of_bad_usd_keeps_going(tmp_path):
    """Every case plus a good file, -j 2: the good one is written, each bad one has an error
    report, one stderr line each, the inputs unchanged."""
    root = tmp_path / "in"
    srcs = []
    for i, (_, make, _) in enumerate(CASES):
        d = root / f"c{i:02d}"
        d.mkdir(parents=True)
        srcs.append(make(d))
    good = root / "good" / "ok.usda"
    good.parent.mkdir()
    good.write_text(ORIENT)
    before = folder_digests(root)
    out = tmp_path / "out"
    r = run("clean", root, "-o", out, "--json", "-j", "2")
    assert r.exit_code == 1
    reps = {rep["input"]: rep for rep in map(json.loads, r.stdout.splitlines())}
    assert len(reps) == len(CASES) + 1
    assert reps[str(good)]["status"] == "ok" and (out / "good" / "ok.usda").is_file()
    for (label, _, words), src in zip(CASES, srcs):
        rep = reps[str(src)]
        assert rep["status"] == "error" and str(src) in rep["error"], label
        assert all(w.lower() in rep["error"].lower() for w in words), (label, rep["error"])
    assert len(error_lines(r.stderr)) == len(CASES)
    assert folder_digests(root) == before
    assert temp_files(out) == [] and temp_files(root) == []
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == \
        ["good/ok.usda"]


def test_api_raises_rotclean_errors_only(tmp_path):
    import pipeline
    for i, (label, make, _) in enumerate(CASES):
        d = tmp_path / f"c{i}"
        d.mkdir()
        src = make(d)
        with pytest.raises(RotcleanError) as e:
            pipeline.clean_file(src, d / ("out" + src.suffix))
        assert "\n" not in str(e.value) and str(src) in str(e.value), label
        assert not (d / ("out" + src.suffix)).exists(), label
