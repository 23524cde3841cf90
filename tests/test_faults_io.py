"""Faults while writing (issue 6): output folder not writable, disk full, the process killed
mid-write, ``--in-place`` safety and temporary files.

The protocol under test (pipeline/io/atomic.py): every output is written to a temporary file
``.<stem>.rotclean-tmp-XXXX<suffix>`` in the destination folder, fsynced, then renamed onto
the final name. So a failure never leaves a partial file at the destination and an in-place
input is replaced only by a complete file.

After ``kill -9`` nothing can remove the temporary file: it may remain (by design), it is
ignored by batch discovery, and a later run is not disturbed by it (fresh random names).
"""
from __future__ import annotations

import builtins
import errno
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from helpers.cli import USD_FLIP, flipped_glb, negative_dots
from helpers import ROOT, SAMPLES
from helpers.faults import (error_lines, folder_digests, run, temp_files, tiny_gltf)
import pipeline
from pipeline import batch
from pipeline.errors import RotcleanIOError
from pipeline.io import atomic, gltf, usd
from pipeline.io.gltf import writer as gltf_write
from pipeline.io.atomic import TMP_MARKER

CLI = [sys.executable, str(ROOT / "cli.py")]


def _env(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.update(extra)
    return env


def _flipped_gltf_with_bin(d: Path, name="a.gltf") -> Path:
    """A .gltf + .bin that cleaning changes (sign flips)."""
    glb = flipped_glb(d / "tmp.glb", joints=4, keys=200, seed=3)
    a = gltf.read(glb)
    dst = d / name
    gltf.write(a, dst)
    glb.unlink()
    assert negative_dots(dst) > 0 and dst.with_suffix(".bin").is_file()
    return dst


# --------------------------------------------------------------------------- disk full (patched)
class _FullDisk:
    """``open`` replacement for a module: files opened for writing accept ``budget`` bytes,
    then raise ENOSPC like a full disk. Counts the writes it intercepted."""

    def __init__(self, budget=100):
        self.budget = budget
        self.hits = 0

    def __call__(self, file, mode="r", *a, **kw):
        f = builtins.open(file, mode, *a, **kw)
        if "w" not in mode and "a" not in mode:
            return f
        outer = self

        class W:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, data):
                outer.hits += 1
                n = len(memoryview(data).cast("B"))
                if n > outer.budget:
                    f.write(bytes(memoryview(data).cast("B")[:outer.budget]))
                    outer.budget = 0
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                outer.budget -= n
                return f.write(data)

            def close(self):
                f.close()
        return W()


@pytest.mark.parametrize("name", ["a.glb", "a.gltf", "a.embedded.gltf"])
def test_disk_full_gltf_leaves_no_output_and_no_temp(tmp_path, monkeypatch, name):
    d = tmp_path / "in"
    if name == "a.glb":
        src = flipped_glb(d / name)
    elif name == "a.gltf":
        src = _flipped_gltf_with_bin(d)
    else:
        src = tiny_gltf(d / name)
    full = _FullDisk(budget=100)
    monkeypatch.setattr(gltf_write, "open", full, raising=False)
    before = folder_digests(d)
    out = tmp_path / "out"
    out.mkdir()
    r = run("clean", src, "-o", out / name)
    assert full.hits > 0, "the glTF writer no longer writes through open(); update this test"
    assert r.exit_code == 1
    (line,) = error_lines(r.stderr)
    assert "no space left on device" in line and str(out / name) in line   # the output
    assert list(out.iterdir()) == []
    assert folder_digests(d) == before and temp_files(d) == []


def test_disk_full_in_place_keeps_the_original(tmp_path, monkeypatch):
    d = tmp_path / "in"
    src = _flipped_gltf_with_bin(d)
    before = folder_digests(d)
    full = _FullDisk(budget=1000)
    monkeypatch.setattr(gltf_write, "open", full, raising=False)
    r = run("clean", "--in-place", src)
    assert full.hits > 0 and r.exit_code == 1
    assert "no space left on device" in error_lines(r.stderr)[0]
    assert folder_digests(d) == before and temp_files(d) == []


@pytest.mark.parametrize("fail", ["fsync", "mkstemp", "chmod"])
def test_os_failures_during_commit_clean_up(tmp_path, monkeypatch, fail):
    src = flipped_glb(tmp_path / "in" / "a.glb")
    before = folder_digests(src.parent)
    calls = []

    def boom(*a, **k):
        calls.append(a)
        raise OSError(errno.EIO, os.strerror(errno.EIO))
    target = {"fsync": (os, "fsync"), "mkstemp": (atomic, "_mkstemp"),
              "chmod": (os, "chmod")}[fail]
    monkeypatch.setattr(*target, boom)
    dst = tmp_path / "out" / "a.glb"
    dst.parent.mkdir()
    with pytest.raises(RotcleanIOError, match="Input/output error"):
        pipeline.clean_file(src, dst)
    assert calls
    assert list(dst.parent.iterdir()) == []
    assert folder_digests(src.parent) == before


def test_rename_failing_halfway_restores_every_file(tmp_path, monkeypatch):
    """In place, a .gltf and its .bin are replaced together. When the second rename fails,
    the first replaced file is put back: the pair stays the consistent original."""
    d = tmp_path / "in"
    src = _flipped_gltf_with_bin(d)
    before = folder_digests(d)
    real = os.replace
    n = []

    def replace(a, b):
        n.append((a, b))
        if len(n) == 2:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(a, b)
    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(RotcleanIOError):
        pipeline.clean_file(src, in_place=True)
    monkeypatch.undo()
    assert len(n) >= 2
    assert folder_digests(d) == before
    assert temp_files(d) == []
    assert negative_dots(src) > 0     # still the original, readable pair


# --------------------------------------------------------------------------- real OS errors
def _unprivileged(cmd: list) -> list:
    """``cmd`` run so that permission bits apply: root (as in CI containers) ignores them, so
    drop CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH with util-linux ``setpriv``."""
    if os.geteuid() != 0:
        return cmd
    caps = "-dac_override,-dac_read_search"
    return ["setpriv", "--bounding-set", caps, "--inh-caps", caps, *cmd]


def test_output_folder_not_writable(tmp_path):
    src = flipped_glb(tmp_path / "in" / "a.glb")
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o555)
    before = folder_digests(src.parent)
    proc = subprocess.run(_unprivileged([*CLI, "clean", str(src), "-o", str(out / "a.glb")]),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 1, proc.stderr
    (line,) = error_lines(proc.stderr)
    assert "Traceback" not in proc.stderr
    assert str(out / "a.glb") in line and "permission denied" in line.lower(), line
    assert list(out.iterdir()) == [] and folder_digests(src.parent) == before


@pytest.mark.parametrize("name", ["a.usda", "a.usdz"])
def test_usd_output_folder_not_writable(tmp_path, name):
    d = tmp_path / "in"
    d.mkdir()
    src = d / name
    sample = {"a.usda": SAMPLES / "usd" / "synth" / "orient_flips.usda",
              "a.usdz": USD_FLIP}[name]
    src.write_bytes(sample.read_bytes())
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o555)
    proc = subprocess.run(_unprivileged([*CLI, "clean", str(src), "-o", str(out / name)]),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 1, proc.stderr
    (line,) = error_lines(proc.stderr)
    assert "permission denied" in line.lower() and str(out / name) in line, line
    assert list(out.iterdir()) == []


def test_in_place_in_unwritable_folder_keeps_the_input(tmp_path):
    d = tmp_path / "in"
    src = _flipped_gltf_with_bin(d)
    before = folder_digests(d)
    d.chmod(0o555)
    proc = subprocess.run(_unprivileged([*CLI, "clean", "--in-place", str(src)]),
                          capture_output=True, text=True, env=_env(), timeout=300)
    d.chmod(0o755)
    assert proc.returncode == 1 and "permission denied" in proc.stderr.lower()
    assert len(error_lines(proc.stderr)) == 1
    assert folder_digests(d) == before


def test_batch_into_unwritable_folder_reports_each_file(tmp_path):
    srcs = [flipped_glb(tmp_path / "in" / f"f{i}.glb", seed=i) for i in range(3)]
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o555)
    proc = subprocess.run(_unprivileged([*CLI, "clean", str(tmp_path / "in"), "-o", str(out),
                                         "--json", "-j", "2"]),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 1
    reps = [json.loads(x) for x in proc.stdout.splitlines()]
    assert [r["input"] for r in reps] == [str(s) for s in srcs]
    assert all(r["status"] == "error" and "permission denied" in r["error"].lower()
               for r in reps), reps
    assert len(error_lines(proc.stderr)) == 3 and list(out.iterdir()) == []


def test_output_under_a_file_is_an_error(tmp_path):
    src = flipped_glb(tmp_path / "a.glb")
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    r = run("clean", src, "-o", blocker / "sub" / "a.glb")
    assert r.exit_code == 1 and len(error_lines(r.stderr)) == 1
    assert blocker.read_text() == "not a folder"


def _fsize_limited(limit):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


@pytest.mark.parametrize("kind", ["glb", "gltf", "usda", "usdc", "usdz"])
def test_file_size_limit_is_a_clean_write_error(tmp_path, kind):
    """A real failing write(2): RLIMIT_FSIZE makes writes past 64 KiB fail with EFBIG
    (SIGXFSZ ignored), like a full disk. The output never appears, nor any temp file."""
    d = tmp_path / "in"
    if kind == "glb":
        src = flipped_glb(d / "a.glb", joints=12, keys=2000)
    elif kind == "gltf":
        src = _flipped_gltf_with_bin(d)
        src.with_suffix(".bin").write_bytes(src.with_suffix(".bin").read_bytes())
    elif kind == "usdz":
        d.mkdir(parents=True)
        src = d / "a.usdz"
        src.write_bytes((SAMPLES / "usd" / "AnimatedCube" / "AnimatedCube.usdz").read_bytes())
    else:
        d.mkdir(parents=True)
        src = d / f"a.{kind}"
        from pxr import Sdf
        assert Sdf.Layer.FindOrOpen(str(SAMPLES / "usd" / "synth" / "skel_many_joints.usda")
                                    ).Export(str(src))
    assert src.stat().st_size > 64 * 1024 or kind == "gltf"
    before = folder_digests(d)
    out = tmp_path / "out"
    out.mkdir()
    limit = 4096 if kind == "gltf" else 64 * 1024
    proc = subprocess.run([*CLI, "clean", str(src), "-o", str(out / src.name)],
                          capture_output=True, text=True, env=_env(), timeout=300,
                          preexec_fn=_fsize_limited(limit))
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    (line,) = error_lines(proc.stderr)
    assert str(out / src.name) in line and "cannot write" in line, line
    assert "too large" in line.lower() and len(line) < 400, line
    assert list(out.iterdir()) == [], list(out.iterdir())
    assert folder_digests(d) == before


# --------------------------------------------------------------------------- killed mid-write
SLOW_GLTF = textwrap.dedent("""
    import builtins, os, sys, time
    import pipeline.io.gltf.writer as g
    marker = os.environ["ROTCLEAN_TEST_MARKER"]
    class Slow:
        def __init__(self, f):
            self.f = f
        def __enter__(self):
            return self
        def __exit__(self, *a):
            self.f.close()
        def write(self, b):
            n = self.f.write(b)
            self.f.flush()
            if not os.path.exists(marker):
                builtins.open(marker, "w").close()
            time.sleep(0.2)
            return n
    def slow_open(p, mode="r", *a, **k):
        f = builtins.open(p, mode, *a, **k)
        return Slow(f) if "w" in mode else f
    g.open = slow_open
    sys.argv = ["rotclean", *sys.argv[1:]]
    from pipeline import cli
    cli.main()
""")

SLOW_USD = textwrap.dedent("""
    import builtins, os, sys, time
    import pipeline.io.usd.writer as u
    marker = os.environ["ROTCLEAN_TEST_MARKER"]
    real = u._export
    def slow_export(layer, tmp, dst, src):
        real(layer, tmp, dst, src)
        builtins.open(marker, "w").close()
        time.sleep(600)
    u._export = slow_export
    sys.argv = ["rotclean", *sys.argv[1:]]
    from pipeline import cli
    cli.main()
""")


def _kill_when_writing(script: str, args: list, marker: Path) -> None:
    """Run the CLI with a slowed writer, SIGKILL it once it is writing."""
    proc = subprocess.Popen([sys.executable, "-c", script, *map(str, args)],
                            env=_env(ROTCLEAN_TEST_MARKER=str(marker)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not marker.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the writer never started"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL


def test_killed_mid_write_leaves_no_partial_output(tmp_path):
    src = flipped_glb(tmp_path / "in" / "a.glb")
    out = tmp_path / "out"
    out.mkdir()
    dst = out / "a.glb"
    _kill_when_writing(SLOW_GLTF, ["clean", src, "-o", dst], tmp_path / "started")
    assert not dst.exists()
    left = temp_files(out)
    assert len(left) == 1 and left[0].name.startswith(".a" + TMP_MARKER), left  # kill -9: stays
    assert 0 < left[0].stat().st_size < src.stat().st_size      # it was half written
    # the leftover is not an asset for batch discovery ...
    assert batch.discover([out]) == []
    # ... and a later run writes the output normally next to it
    r = run("clean", src, "-o", dst)
    assert r.exit_code == 0, r.stderr
    assert negative_dots(dst) == 0 and gltf.read(dst).channels
    r = run("inspect", "--json", out)
    assert [json.loads(x)["input"] for x in r.stdout.splitlines()] == [str(dst)]


def test_killed_mid_write_in_place_keeps_the_original(tmp_path):
    d = tmp_path / "in"
    src = _flipped_gltf_with_bin(d)
    before = folder_digests(d)
    _kill_when_writing(SLOW_GLTF, ["clean", "--in-place", src], tmp_path / "started")
    left = temp_files(d)
    assert left, "the writer was killed before it created its temporary file"
    assert {k: v for k, v in folder_digests(d).items() if TMP_MARKER not in k} == before
    assert negative_dots(src) > 0                  # the original, still readable
    r = run("clean", "--in-place", src)            # a later run is not disturbed
    assert r.exit_code == 0 and negative_dots(src) == 0
    assert batch.discover([d]) == [(src, d, Path(src.name))]


@pytest.mark.parametrize("in_place", [False, True])
def test_usd_killed_before_rename(tmp_path, in_place):
    d = tmp_path / "in"
    d.mkdir()
    src = d / "orient.usda"
    src.write_bytes((SAMPLES / "usd" / "synth" / "orient_flips.usda").read_bytes())
    before = folder_digests(d)
    dst = tmp_path / "out" / "orient.usda"
    dst.parent.mkdir()
    args = ["clean", "--in-place", src] if in_place else ["clean", src, "-o", dst]
    _kill_when_writing(SLOW_USD, args, tmp_path / "started")
    assert not dst.exists()
    assert {k: v for k, v in folder_digests(d).items() if TMP_MARKER not in k} == before
    where = d if in_place else dst.parent
    assert len(temp_files(where)) == 1                 # the complete-but-unrenamed temp
    assert [s for s, _, _ in batch.discover([where])] == ([src] if in_place else [])
    assert usd.read(src).channels


def test_temp_leftovers_are_not_discovered_in_inputs(tmp_path):
    """Leftovers of killed runs in an input tree (temp files with any asset suffix and the
    hidden USDZ staging folders) are never picked up as inputs."""
    d = tmp_path / "in"
    good = tiny_gltf(d / "good.glb")
    for name in (f".good{TMP_MARKER}abc123.glb", f".x{TMP_MARKER}q.usda",
                 f"x{TMP_MARKER}q.gltf"):
        (d / name).write_bytes(b"partial")
    staging = d / ".rotclean-usdz-k2j3"
    staging.mkdir()
    (staging / "root.usda").write_text("#usda 1.0\n")
    assert [s for s, _, _ in batch.discover([d])] == [good]
    out = tmp_path / "out"
    r = run("clean", d, "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    assert [json.loads(x)["input"] for x in r.stdout.splitlines()] == [str(good)]


# --------------------------------------------------------------------------- Ctrl-C a batch
def test_ctrl_c_stops_a_parallel_batch_cleanly(tmp_path):
    """SIGINT to the process group (what Ctrl-C sends) during a -j 2 batch: exit 130 with
    one "interrupted" line, no worker left running, no temporary file left, and every output
    that exists is complete (readable, no sign flips left)."""
    sys.path.insert(0, str(ROOT / "bench"))
    import load
    files = load.make_batch(tmp_path / "in", 300, n_big=1)
    out = tmp_path / "out"
    res = load.interrupt_batch(tmp_path / "in", out, 2, after_outputs=15)
    assert not res["finished_early"], "the batch finished before it could be interrupted"
    assert res["exit"] == 130, res["stderr"]
    assert error_lines(res["stderr"]) == ["rotclean: error: interrupted"]
    assert "Traceback" not in res["stderr"]
    assert res["left"] == [] and res["temps"] == []
    written = [p for p in out.rglob("*") if p.suffix in (".glb", ".gltf", ".usda")]
    assert 0 < len(written) < len(files)
    for p in written:
        assert pipeline.read(p).channels and (p.suffix == ".usda" or negative_dots(p) == 0)
