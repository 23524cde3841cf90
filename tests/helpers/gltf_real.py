"""Helpers for the real-file glTF tests: the shared assets, gltfpack-made meshopt files,
three.js playback (tests/three_tracks.mjs) and validator message counts."""
from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np

from . import ROOT, SHARED_ASSETS
from .gltf import validate

THREE_SCRIPT = ROOT / "tests" / "three_tracks.mjs"
THREE_MODULE = ROOT / "node_modules" / "three"
GLTFPACK = ROOT / "node_modules" / "gltfpack" / "cli.js"

#: every glTF file of the shared real assets (folder/file)
SHARED_GLTF = sorted(p for p in SHARED_ASSETS.glob("gltf_*/*")
                     if p.suffix.lower() in (".gltf", ".glb"))
#: shared files rotclean refuses on purpose (documented in README), with a word of the
#: one-line error
REFUSED = {"AnimatedTriangle.gltf": "legacy glTF 1.0 key"}


def _need_node(module: Path, what: str) -> None:
    assert shutil.which("node"), f"node is not installed: {what} needs it"
    assert module.exists(), f"npm package {module.name} is missing: run `npm ci` in the repository root"


def copy_asset(src: Path, dst_dir: Path) -> Path:
    """Copy an asset's folder (the file and what it references) into ``dst_dir``."""
    d = Path(dst_dir) / src.parent.name
    shutil.copytree(src.parent, d)
    for p in d.rglob("*"):
        if p.is_file():
            p.chmod(0o644)
    return d / src.name


def gltfpack(src: Path, dst: Path, *flags: str) -> Path:
    """``gltfpack -i src -o dst FLAGS`` (npm gltfpack, pinned in package.json)."""
    _need_node(GLTFPACK, "gltfpack")
    dst.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["node", str(GLTFPACK), "-i", str(src), "-o", str(dst), *flags],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and dst.exists(), f"gltfpack failed: {proc.stderr.strip()}"
    return dst


def three_tracks(path, step: float = 0.05) -> list[dict]:
    """three.js playback: per clip, its quaternion tracks sampled every ``step`` seconds."""
    _need_node(THREE_MODULE, "the three.js playback test")
    proc = subprocess.run(["node", str(THREE_SCRIPT), str(path), repr(step)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"three.js failed: {proc.stderr.strip()[-2000:]}"
    return json.loads(proc.stdout)


def angle_deg(p, q) -> np.ndarray:
    """Rotation angle (degrees) between quaternion arrays, q ~ -q, accurate near 0."""
    from pipeline.core import angle_between
    return np.degrees(angle_between(np.asarray(p, np.float64), np.asarray(q, np.float64)))


_UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def _track(t: dict) -> str:
    """A track's name; three names tracks of unnamed nodes by a random UUID."""
    return _UUID.sub("<unnamed>", t["name"])


def playback_change(a: list[dict], b: list[dict]) -> float:
    """Largest angle (degrees) between two three.js playbacks of the same clips/tracks."""
    assert [c["name"] for c in a] == [c["name"] for c in b]
    worst = 0.0
    for ca, cb in zip(a, b):
        assert [_track(t) for t in ca["tracks"]] == [_track(t) for t in cb["tracks"]]
        for ta, tb in zip(ca["tracks"], cb["tracks"]):
            assert ta["times"] == tb["times"]
            if ta["values"]:
                worst = max(worst, float(angle_deg(ta["values"], tb["values"]).max()))
    return worst


def validator_codes(path) -> Counter:
    """Validator messages of a file as a multiset of (severity, code)."""
    (rep,) = validate(path)
    return Counter((m["severity"], m["code"]) for m in rep["messages"])


def glb_json(path) -> dict:
    data = Path(path).read_bytes()
    if data[:4] == b"glTF":
        n = struct.unpack_from("<I", data, 12)[0]
        return json.loads(data[20:20 + n])
    return json.loads(data.decode("utf-8-sig"))


def compressed_blobs(path) -> list[bytes]:
    """The encoded bytes of every EXT_meshopt_compression view of a file."""
    from pipeline.io.gltf.reader import open_gltf
    doc, buffers, _, _ = open_gltf(Path(path))
    out = []
    for v in doc.get("bufferViews") or []:
        ext = (v.get("extensions") or {}).get("EXT_meshopt_compression")
        if ext:
            off = ext.get("byteOffset", 0)
            out.append(bytes(memoryview(buffers[ext["buffer"]])[off:off + ext["byteLength"]]))
    return out
