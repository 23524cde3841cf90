"""Rotations rotclean sees but does not handle are inspect rows of their own, with the
`unsupported` count, so a pipeline gate sees them per channel (issue 5)."""
from __future__ import annotations

import json

from click.testing import CliRunner

import pipeline
from cli import main
from conftest import SAMPLES

OPS = SAMPLES / "usd" / "synth" / "ops_misc.usda"


def test_inspect_api_has_one_row_per_unsupported_rotation():
    rep = pipeline.inspect(OPS)
    rows = {c.target: c for c in rep.channels if c.counts()["unsupported"]}
    assert {t: (c.representation, c.order, c.interpolation, c.keys_in, c.counts()["unsupported"])
            for t, c in rows.items()} == {
        "</World/Splined.xformOp:rotateX>": ("euler", "x", "SPLINE", 0, 1),
        "</World/Clipped.xformOp:rotateY>": ("euler", "y", "-", 0, 10),
        "</World/Matrix.xformOp:transform>": ("matrix", None, "-", 0, 3),
    }
    assert not rep.warnings                     # not reported twice
    assert rep.has_warnings() and rep.needs_fixing()   # the Euler jumps of the other ops


def test_inspect_json_and_table_show_the_rows_and_the_reasons():
    r = CliRunner().invoke(main, ["inspect", "--json", str(OPS)])
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    clipped = next(c for c in d["channels"] if c["target"] == "</World/Clipped.xformOp:rotateY>")
    assert (clipped["unsupported"], clipped["keys"], clipped["sign_flips"]) == (10, 0, 0)
    assert "value clips" in clipped["problems"][0]["message"]
    r = CliRunner().invoke(main, ["inspect", str(OPS)])
    lines = r.stdout.splitlines()
    assert any(ln.split()[:5] == ["</World/Splined.xformOp:rotateX>", "euler", "x", "SPLINE", "0"]
               for ln in lines)
    assert ("  warning: </World/Splined.xformOp:rotateX>: unsupported: 1 attribute carries a "
            "spline; not handled") in lines


def test_check_prints_each_unsupported_rotation_once():
    r = CliRunner().invoke(main, ["check", "--strict", str(OPS)])
    assert r.exit_code == 1
    hits = [ln for ln in r.stdout.splitlines() if "unsupported" in ln]
    assert len(hits) == 3 and len(set(hits)) == 3
