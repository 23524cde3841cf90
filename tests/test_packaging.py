"""The wheel: the console script is pipeline.cli:main and nothing but ``pipeline`` lands at the
top of site-packages (a DCC's Python has its own ``cli`` modules)."""
from __future__ import annotations

import subprocess
import sys
import zipfile

from helpers import ROOT


def test_wheel_installs_only_the_pipeline_package(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "-q", "-w", str(tmp_path), str(ROOT)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("rotclean-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        info = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
        assert z.read(info).decode().split() == ["pipeline"]
        eps = z.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt")))
    tops = {n.split("/", 1)[0] for n in names if not n.split("/", 1)[0].endswith(".dist-info")}
    assert tops == {"pipeline"}, tops
    assert "rotclean = pipeline.cli:main" in eps.decode()
    assert "pipeline/cli.py" in names and "pipeline/io/gltf/reader.py" in names
    # the HTML report's script and style are package data (pipeline/htmlreport.py reads them)
    assert {"pipeline/htmlreport_assets/report.js",
            "pipeline/htmlreport_assets/report.css"} <= set(names)
