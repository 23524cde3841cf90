"""A glTF run imports only what it needs: no pxr, matplotlib, scipy or trimesh.

The CLI is started in a fresh interpreter (as a user runs it) and prints the modules it
ended with; a small file's wall time is then about the floor of any Python tool with numpy
and click (bench/gltf.py prints that ratio)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from helpers import ROOT
from helpers.cli import flipped_glb
from helpers.gltf import copy_sample

HEAVY = ("pxr", "matplotlib", "scipy", "trimesh")

_PROBE = r"""
import json, sys
sys.argv = ["rotclean", *sys.argv[1:]]
from pipeline.cli import main
try:
    main()
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print("MODULES" + json.dumps(sorted(sys.modules)), file=sys.stderr)
sys.exit(code)
"""


def _modules_after(*args, ok=(0,)) -> set[str]:
    r = subprocess.run([sys.executable, "-c", _PROBE, *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode in ok, r.stderr
    line = next(x for x in r.stderr.splitlines() if x.startswith("MODULES"))
    return set(json.loads(line[len("MODULES"):]))


@pytest.mark.parametrize("command", ["check", "clean", "inspect", "clean-resample"])
def test_a_gltf_run_imports_no_pxr_matplotlib_scipy_trimesh(tmp_path, command):
    src = flipped_glb(tmp_path / "in" / "chain.glb")
    gltf = copy_sample("BoxAnimated", tmp_path / "real")
    if command == "check":
        args = ["check", src, gltf]
    elif command == "inspect":
        args = ["inspect", gltf]
    elif command == "clean":
        args = ["clean", src, "-o", tmp_path / "out.glb"]
    else:
        args = ["clean", gltf, "-o", tmp_path / "out.gltf", "--resample", "bezier",
                "--fps", "60"]
    full = _modules_after(*args, ok=(1,) if command == "check" else (0,))  # check: problems
    mods = {m.split(".")[0] for m in full}
    assert "numpy" in mods and "click" in mods       # the probe sees the run's modules
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))
    # nor what only some runs need: a process pool (-j > 1 with several files), numpy.ma
    # (np.unique imports it: 45 ms of a small file's run)
    assert not full & {"numpy.ma", "concurrent.futures.process"}, full & {"numpy.ma"}
    # a local run needs no cluster client (logging, secrets), an angle-only run no length
    # units, and the atomic writer makes its temporary names without tempfile (shutil, random)
    lazy = {"pipeline.cluster", "logging", "secrets", "pipeline.lengths", "tempfile", "shutil",
            "random"}
    assert not full & lazy, sorted(full & lazy)
    # nor what only pool workers (signal) or data URIs (base64; the .gltf sample has one)
    # need, nor hashlib (3 ms to import; shared re-timed accessors are found by a sample)
    rare = {"signal", "hashlib"}
    if command == "clean":
        rare |= {"base64", "binascii"}
    assert not full & rare, sorted(full & rare)
    if command == "clean":
        assert (tmp_path / "out.glb").stat().st_size > 0
