"""Helpers for the bad-input / fault / fuzz tests (issue 6).

* :func:`tiny_gltf` builds a minimal glTF 2.0 file (one rotation channel) in any layout, with
  exactly the times/values a case needs (NaN keys, negative times...).
* :func:`glb_split` / :func:`glb_join` take a GLB apart and put it back (for JSON edits and
  truncations of the container).
* :func:`assert_rejected` is the contract every bad input must meet through the CLI: exit 1,
  exactly one ``rotclean: error:`` line on stderr naming the file and the cause, no traceback,
  no output file (nor temporary file) created, every file in the input's folder
  byte-identical afterwards.
"""
from __future__ import annotations

import base64
import hashlib
import json
import struct
from pathlib import Path

import numpy as np

from .cli import run  # noqa: F401  (re-exported for the fault tests)

from pipeline.io.atomic import TMP_MARKER

FLOAT = 5126
CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942


# ----------------------------------------------------------------------------- glTF builders
def smooth_track(n: int = 8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` increasing times and a smooth unit quaternion track (xyzw) about a random axis."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.linspace(0.0, 2.0, n)
    q = np.concatenate([np.sin(ang / 2)[:, None] * axis, np.cos(ang / 2)[:, None]], axis=1)
    return np.arange(n) / 30.0, q


def tiny_doc(n_times: int, n_values: int, *, interpolation: str = "LINEAR") -> dict:
    """The JSON of :func:`tiny_gltf` (buffer 0 holds the times, then the values)."""
    tlen, vlen = 4 * n_times, 16 * n_values
    return {
        "asset": {"version": "2.0", "generator": "rotclean fault tests"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "arm"}],
        "buffers": [{"byteLength": tlen + vlen}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": tlen},
                        {"buffer": 0, "byteOffset": tlen, "byteLength": vlen}],
        "accessors": [{"bufferView": 0, "componentType": FLOAT, "count": n_times,
                       "type": "SCALAR"},
                      {"bufferView": 1, "componentType": FLOAT, "count": n_values,
                       "type": "VEC4"}],
        "animations": [{"name": "spin",
                        "samplers": [{"input": 0, "output": 1,
                                      "interpolation": interpolation}],
                        "channels": [{"sampler": 0,
                                      "target": {"node": 0, "path": "rotation"}}]}],
    }


def tiny_gltf(path, times=None, values=None, *, interpolation: str = "LINEAR",
              edit=None) -> Path:
    """Write a one-channel glTF: ``.glb``, ``.gltf`` + ``<stem>.bin``, or a data-URI
    ``.gltf`` when the name ends in ``.embedded.gltf``. ``edit(doc)`` may change the JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if times is None:
        times, values = smooth_track()
    t = np.asarray(times, "<f4")
    v = np.asarray(values, "<f4").reshape(-1, 4)
    doc = tiny_doc(len(t), len(v), interpolation=interpolation)
    if len(t):
        doc["accessors"][0]["min"] = [float(t.min())]
        doc["accessors"][0]["max"] = [float(t.max())]
    blob = t.tobytes() + v.tobytes()
    if path.suffix == ".glb":
        if edit:
            edit(doc)
        path.write_bytes(glb_join(doc, blob))
    elif path.name.endswith(".embedded.gltf"):
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(blob).decode())
        if edit:
            edit(doc)
        path.write_text(json.dumps(doc, indent=2))
    else:
        doc["buffers"][0]["uri"] = path.stem + ".bin"
        if edit:
            edit(doc)
        path.with_name(path.stem + ".bin").write_bytes(blob)
        path.write_text(json.dumps(doc, indent=2))
    return path


def glb_join(doc: dict, blob: bytes | None) -> bytes:
    """A well-formed GLB of ``doc`` and the BIN chunk ``blob`` (padded as the spec says)."""
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    out = struct.pack("<II", len(js), CHUNK_JSON) + js
    if blob is not None:
        b = bytes(blob) + b"\0" * (-len(blob) % 4)
        out += struct.pack("<II", len(b), CHUNK_BIN) + b
    return struct.pack("<4sII", b"glTF", 2, 12 + len(out)) + out


def glb_split(data: bytes) -> tuple[dict, bytes | None]:
    """(JSON document, BIN chunk bytes or None) of a well-formed GLB."""
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + jlen])
    rest = data[20 + jlen:]
    blob = None
    if len(rest) >= 8:
        blen = struct.unpack_from("<I", rest, 0)[0]
        blob = rest[8:8 + blen]
    return doc, blob


def bytes_case(name: str, data):
    """A case maker: ``make(folder)`` writes ``name`` with ``data`` (bytes, or a function of
    a seeded rng) and returns its path."""
    def make(d: Path) -> Path:
        p = d / name
        p.write_bytes(data(np.random.default_rng(6)) if callable(data) else data)
        return p
    return make


def edit_json(path: Path, edit) -> Path:
    """Apply ``edit(doc)`` to the JSON of a ``.gltf`` or ``.glb`` file in place."""
    path = Path(path)
    data = path.read_bytes()
    if data[:4] == b"glTF":
        doc, blob = glb_split(data)
        edit(doc)
        path.write_bytes(glb_join(doc, blob))
    else:
        doc = json.loads(data)
        edit(doc)
        path.write_text(json.dumps(doc, indent=2))
    return path


# ----------------------------------------------------------------------------- checks
def folder_digests(folder: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under ``folder``."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def temp_files(folder: Path) -> list[Path]:
    """rotclean temporaries (``.rotclean-tmp-`` files, ``.rotclean-usdz-`` folders) left
    anywhere under ``folder``."""
    return [p for p in Path(folder).rglob("*") if TMP_MARKER in p.name
            or p.name.startswith(".rotclean-usdz")]


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("rotclean: error:")]


def assert_rejected(src: Path, *words: str, out_dir: Path | None = None,
                    extra_args=()) -> str:
    """``rotclean clean SRC -o OUT`` fails the way every bad input must; returns the error
    line. ``words`` must all appear in it (case-insensitive)."""
    src = Path(src)
    out_dir = Path(out_dir) if out_dir is not None else src.parent.parent / (
        src.parent.name + "-out")
    out_dir.mkdir(parents=True, exist_ok=True)
    dst = out_dir / src.name
    before = folder_digests(src.parent)
    r = run("clean", src, "-o", dst, *extra_args)
    assert r.exit_code == 1, (r.exit_code, r.stdout, r.stderr, r.exception)
    assert "Traceback" not in r.stderr
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    errs = error_lines(r.stderr)
    assert len(errs) == 1, r.stderr
    line = errs[0]
    assert str(src) in line, line
    for w in words:
        assert w.lower() in line.lower(), (w, line)
    assert not dst.exists(), f"{dst} was created"
    assert list(out_dir.iterdir()) == [], list(out_dir.iterdir())
    assert folder_digests(src.parent) == before, "the input folder changed"
    assert temp_files(src.parent) == []
    return line


def assert_inspect_rejects(src: Path, *words: str) -> str:
    """``rotclean inspect --json SRC``: exit 1, one error line, the JSON report says error."""
    r = run("inspect", "--json", src)
    assert r.exit_code == 1, (r.stdout, r.stderr)
    (rep,) = [json.loads(x) for x in r.stdout.splitlines() if x.strip()]
    assert rep["status"] == "error" and str(src) in rep["error"]
    for w in words:
        assert w.lower() in rep["error"].lower(), (w, rep["error"])
    assert len(error_lines(r.stderr)) == 1
    return rep["error"]
