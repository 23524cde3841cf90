"""Fuzzing (issue 6): mutated bytes and JSON fields of the real samples, and the core math
with extreme values. The only exceptions allowed out of the library are RotcleanError
subclasses, each one line naming the file.

Examples per test: ``ROTCLEAN_FUZZ_EXAMPLES`` (default 200, a CI-sized run).
USD inputs run in a child process (a crash in USD's C++ readers must fail this test with the
offending input, not take pytest down with it).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, SAMPLES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pipeline
from pipeline.clean import clean_channel, inspect_channel
from pipeline.errors import RotcleanError
from pipeline.model import EULER, RotationChannel
from pipeline.options import CleanOptions

EXAMPLES = int(os.environ.get("ROTCLEAN_FUZZ_EXAMPLES", "200"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

GLTF_FILES = sorted(p for p in (SAMPLES / "gltf").rglob("*") if p.suffix in (".gltf", ".glb"))
USD_FILES = sorted(p for p in (SAMPLES / "usd").rglob("*")
                   if p.suffix in (".usda", ".usdc", ".usdz") and p.stat().st_size < 200_000)
BIN_OF = {p: p.with_suffix(".bin") for p in GLTF_FILES if p.with_suffix(".bin").exists()}


def _glb_sample(tmp: Path) -> Path:
    sys.path.insert(0, str(SAMPLES))
    import synth_gltf
    return synth_gltf.cubic(tmp / "cubic.glb", keys=12)


def _exercise(src: Path, out_dir: Path) -> None:
    """read + clean + write (+ resample): anything but a RotcleanError is a failure, and so
    is a RotcleanError from the API's safety net instead of the reader's own checks."""
    for i, opts in enumerate((CleanOptions(), CleanOptions(resample="bezier", fps=24.0))):
        dst = out_dir / f"out{i}{src.suffix}"
        try:
            pipeline.clean_file(src, dst, options=opts, overwrite=True)
        except RotcleanError as exc:
            msg = str(exc)
            assert "\n" not in msg and (str(src) in msg or str(dst) in msg), msg
            # the reader/writer check every field they use: the API's last-resort net for
            # stray built-in errors (pipeline.api._malformed_is_format_error) is never hit
            assert "malformed file (" not in msg, msg
            assert not dst.exists() or i > 0
            return


# --------------------------------------------------------------------------- bytes
mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 30), st.integers(1, 255)),
    st.tuples(st.just("cut"), st.integers(0, 1 << 30), st.just(0)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 30), st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("overwrite"), st.integers(0, 1 << 30), st.binary(min_size=1, max_size=64)),
)


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, pos, arg in ops:
        if not b:
            break
        i = pos % len(b)
        if kind == "flip":
            b[i] ^= arg
        elif kind == "cut":
            del b[i:]
        elif kind == "insert":
            b[i:i] = arg
        else:
            b[i:i + len(arg)] = arg
    return bytes(b)


def _gltf_sample(which, tmp: Path) -> Path:
    """A fresh copy of a glTF sample (its whole folder, for external buffers) in ``tmp``."""
    if which == "synth.glb":
        return _glb_sample(tmp)
    shutil.copytree(which.parent, tmp / "in")
    return tmp / "in" / which.name


@FUZZ
@given(which=st.sampled_from(GLTF_FILES + ["synth.glb"]), bin_too=st.booleans(),
       ops=st.lists(mutation, min_size=1, max_size=6))
def test_mutated_gltf_bytes_raise_only_rotclean_errors(which, bin_too, ops):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = _gltf_sample(which, tmp)
        target = src.with_suffix(".bin") if bin_too and src.with_suffix(".bin").exists() else src
        target.write_bytes(_mutate(target.read_bytes(), ops))
        _exercise(src, tmp)


# --------------------------------------------------------------------------- JSON fields
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(),
              st.integers(-2 ** 63, 2 ** 64), st.sampled_from([0, -1, 1, 2 ** 31, 10 ** 12]),
              st.floats(allow_nan=True, allow_infinity=True),
              st.text(max_size=8), st.sampled_from(["../x.bin", "/etc/passwd", "data:,",
                                                    "CUBICSPLINE", "STEP", "rotation", "VEC4"])),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6),
                                                                       children, max_size=3),
    max_leaves=6)


def _paths(obj, prefix=()):
    """Every (path) to a value inside a JSON document."""
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


def _json_of(src: Path) -> tuple[dict, bytes | None]:
    from helpers.faults import glb_split
    data = src.read_bytes()
    return glb_split(data) if data[:4] == b"glTF" else (json.loads(data), None)


@FUZZ
@given(which=st.sampled_from(GLTF_FILES + ["synth.glb"]), data=st.data())
def test_mutated_gltf_json_fields_raise_only_rotclean_errors(which, data):
    from helpers.faults import glb_join
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = _gltf_sample(which, tmp)
        doc, blob = _json_of(src)
        # focus on what the reader interprets: animation, accessor, view and buffer fields
        paths = [p for p in _paths(doc) if p[0] in ("animations", "accessors", "bufferViews",
                                                    "buffers", "nodes", "asset")]
        for _ in range(data.draw(st.integers(1, 4))):
            path = data.draw(st.sampled_from(paths))
            parent = doc
            try:
                for k in path[:-1]:
                    parent = parent[k]
                if data.draw(st.booleans()) and isinstance(parent, dict):
                    parent.pop(path[-1], None)
                else:
                    parent[path[-1]] = data.draw(json_values)
            except (KeyError, IndexError, TypeError):
                continue     # an earlier edit removed this path
        text = json.dumps(doc, allow_nan=True)
        if blob is not None:
            src.write_bytes(glb_join(json.loads(text), blob))
        else:
            src.write_text(text)
        _exercise(src, tmp)


# --------------------------------------------------------------------------- USD (child)
USD_CHILD = textwrap.dedent("""
    import sys, json
    from pathlib import Path
    import pipeline
    from pipeline.errors import RotcleanError
    from pipeline.options import CleanOptions
    for line in sys.stdin:
        src = Path(line.strip())
        res = "ok"
        for i, opts in enumerate((CleanOptions(), CleanOptions(resample="slerp", fps=12.0))):
            dst = src.with_name("out%d%s" % (i, src.suffix))
            try:
                pipeline.clean_file(src, dst, options=opts, overwrite=True)
            except RotcleanError as exc:
                msg = str(exc)
                res = "bad-message: " + msg if ("\\n" in msg or str(src) not in msg
                                               and str(dst) not in msg) else "error"
                break
            except BaseException as exc:
                res = "leak: %s: %s" % (type(exc).__name__, exc)
                break
        print(json.dumps(res), flush=True)
""")


class _UsdWorker:
    """A child process cleaning the files it is sent; a crash is reported with the file."""

    def __init__(self):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen([sys.executable, "-c", USD_CHILD], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True, env=env)

    def run(self, path: Path) -> str:
        self.proc.stdin.write(f"{path}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            keep = Path(tempfile.mkdtemp(prefix="rotclean-fuzz-crash-")) / path.name
            shutil.copy(path, keep)
            self.__init__()
            return f"crash (exit {code}); input kept at {keep}"
        return json.loads(line)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


@pytest.fixture(scope="module")
def usd_worker():
    w = _UsdWorker()
    yield w
    w.close()


NUMBER = r"-?\d+(?:\.\d+)?(?:e-?\d+)?"
extreme = st.sampled_from(["nan", "inf", "-inf", "1e308", "-1e308", "5e-324", "0",
                           "123456789012345678901234567890", "-0", "1e-40"])


@FUZZ
@given(which=st.sampled_from(USD_FILES), ops=st.lists(mutation, min_size=1, max_size=4),
       numbers=st.lists(st.tuples(st.integers(0, 1 << 20), extreme), max_size=4),
       text_mode=st.booleans())
def test_mutated_usd_raises_only_rotclean_errors(usd_worker, which, ops, numbers, text_mode):
    import re
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "in"
        shutil.copytree(which.parent, d)
        src = d / which.name
        data = src.read_bytes()
        if text_mode and src.suffix == ".usda":
            # field fuzz: replace numbers in the text with extreme values
            text = data.decode()
            spots = [m.span() for m in re.finditer(NUMBER, text)]
            for k, val in numbers:
                if spots:
                    a, b = spots[k % len(spots)]
                    text = text[:a] + val + text[b:]
                    spots = [m.span() for m in re.finditer(NUMBER, text)]
            data = text.encode()
        else:
            data = _mutate(data, ops)
        src.write_bytes(data)
        res = usd_worker.run(src)
        assert res in ("ok", "error"), res


# --------------------------------------------------------------------------- core math
finite = st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False)
denormal = st.floats(-1e-307, 1e-307, allow_subnormal=True)
component = st.one_of(finite, denormal, st.sampled_from([0.0, -0.0, 5e-324, 1.0, -1.0]))


def _unit(q):
    s = q / np.max(np.abs(q), axis=1, keepdims=True)
    return s / np.linalg.norm(s, axis=1, keepdims=True)


@FUZZ
@given(q=st.lists(st.tuples(component, component, component, component), min_size=1,
                  max_size=40),
       dt=st.one_of(st.floats(1e-300, 1e6), st.sampled_from([5e-324, 1e-12, 1 / 30])),
       resample=st.sampled_from([None, "slerp", "bezier"]),
       interp=st.sampled_from(["LINEAR", "STEP"]))
def test_quaternion_channels_with_extreme_values(q, dt, resample, interp):
    q = np.array(q, dtype=np.float64)
    times = np.arange(len(q)) * dt
    ch = RotationChannel("</T.xformOp:orient>", times, q, interpolation=interp,
                         meta={"default_fps": 30.0})
    try:
        new, rep = clean_channel(ch, CleanOptions(resample=resample, fps=30.0 if resample
                                                  else None))
    except RotcleanError as exc:
        assert "</T.xformOp:orient>" in str(exc) and "\n" not in str(exc)
        return
    assert np.all(np.isfinite(new.values)) and np.all(np.isfinite(new.times))
    assert np.all(np.diff(new.times) > 0)
    if resample is None:
        # the same rotations: each key a positive multiple of the input (sign may flip)
        n_in, n_out = _unit(q), _unit(new.values)
        assert np.allclose(np.abs(np.einsum("ij,ij->i", n_in, n_out)), 1.0, atol=1e-9)


angle = st.one_of(st.floats(-1e15, 1e15), st.floats(-1e9, 1e9), st.floats(-100.0, 100.0))


@FUZZ
@given(angles=st.lists(st.tuples(angle, angle, angle), min_size=2, max_size=30),
       order=st.sampled_from(["xyz", "ZXY", "zyx", "XYX"]),
       resample=st.sampled_from([None, "slerp"]))
def test_euler_channels_with_huge_angles(angles, order, resample):
    from pipeline.core import quat_from_euler
    a = np.array(angles)
    ch = RotationChannel("</T.xformOp:rotateXYZ>", np.arange(len(a)) / 24.0, a,
                         representation=EULER, order=order)
    try:
        new, _ = clean_channel(ch, CleanOptions(resample=resample, fps=24.0 if resample else None))
    except RotcleanError as exc:
        assert "</T.xformOp:rotateXYZ>" in str(exc)
        assert np.abs(a).max() > 1e9 or not np.isfinite(a).all(), exc   # only absurd input
        return
    assert np.all(np.isfinite(new.values))
    if resample is None:
        # same rotations, to the precision the input angles carry (ulp of 1e15 ~ 0.1 rad)
        # (unrolling may carry a small angle next to a huge one up to the huge one's scale)
        big = max(np.abs(a).max(), np.abs(new.values).max())
        tol = 1e-9 + 16 * np.spacing(big)
        qa, qb = quat_from_euler(a, order), quat_from_euler(new.values, order)
        d = np.minimum(np.linalg.norm(qa - qb, axis=1), np.linalg.norm(qa + qb, axis=1))
        assert np.all(d <= np.maximum(tol, 1e-9)), (d, tol)


def test_a_million_keys_with_identical_times_is_refused_quickly():
    n = 1_000_000
    rng = np.random.default_rng(6)
    q = rng.normal(size=(n, 4))
    for times in (np.zeros(n), np.full(n, 3.5)):
        ch = RotationChannel("</T.xformOp:orient>", times, q)
        with pytest.raises(RotcleanError, match="key 1") as e:
            clean_channel(ch, CleanOptions(resample="bezier"))
        assert "not strictly increasing" in str(e.value)
    # inspect reports it as an error problem instead of raising
    rep = inspect_channel(RotationChannel("</T>", np.zeros(n), q))
    assert any(p.code == "non_increasing_times" and p.count == n - 1 for p in rep.problems)


def test_resampling_an_absurd_time_span_is_refused_before_allocating():
    q = np.array([[0, 0, 0, 1.0], [0, 0, 1.0, 0]])
    for t1 in (1e12, 1e300):
        ch = RotationChannel("</T.xformOp:orient>", np.array([0.0, t1]), q)
        with pytest.raises(RotcleanError, match="samples") as e:
            clean_channel(ch, CleanOptions(resample="slerp", fps=120.0))
        assert "</T.xformOp:orient>" in str(e.value)


def test_tiny_time_steps_and_denormal_times():
    q = np.tile([0, 0, 0, 1.0], (5, 1))
    for times in (np.arange(5) * 5e-324, np.arange(5) * 1e-300, 1e15 + np.arange(5) * 0.25):
        ch = RotationChannel("</T.xformOp:orient>", times, q)
        try:
            new, _ = clean_channel(ch, CleanOptions(resample="slerp", fps=30.0))
        except RotcleanError:
            continue
        assert np.all(np.diff(new.times) > 0) and np.all(np.isfinite(new.values))
        assert math.isclose(new.times[0], times[0]) and new.times[-1] == times[-1]
