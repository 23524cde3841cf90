"""Helpers for the glTF tests: sample discovery, the Khronos validator, document comparison,
a second geometry reader (trimesh) and a reference glTF player (shortest-path slerp)."""
from __future__ import annotations

import base64
import copy
import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np

from . import ROOT, SAMPLES

GLTF_SAMPLES = SAMPLES / "gltf"
VALIDATOR_SCRIPT = ROOT / "tests" / "validate_gltf.mjs"
VALIDATOR_MODULE = ROOT / "node_modules" / "gltf-validator"

import synth_gltf  # noqa: E402

#: real assets (folder name -> main file); AnimatedTriangle is invalid glTF 2.0 on purpose
REAL = {
    "BoxAnimated": "BoxAnimated.gltf",
    "RiggedSimple": "RiggedSimple.gltf",
    "SimpleSkin": "SimpleSkin.gltf",
    "blender_03_animated_cube": "03_animated_cube.gltf",
    "blender_03_skinned_cylinder": "03_skinned_cylinder.gltf",
    "blender_06_parent-inverse-anim": "06_parent-inverse-anim.gltf",
    "opensim_double_pendulum": "double_pendulum.gltf",
}
INVALID = {"AnimatedTriangle": "AnimatedTriangle.gltf"}


def copy_sample(name: str, dst_dir: Path) -> Path:
    """Copy a real sample folder into ``dst_dir`` and return its main file."""
    files = {**REAL, **INVALID}
    d = Path(dst_dir) / name
    shutil.copytree(GLTF_SAMPLES / name, d)
    for p in d.iterdir():
        p.chmod(0o644)
    return d / files[name]


def make_synth(name: str, dst_dir: Path) -> Path:
    fn, fname = synth_gltf.SAMPLES[name]
    d = Path(dst_dir) / name
    d.mkdir(parents=True, exist_ok=True)
    return fn(d / fname)


def all_inputs(tmp_path) -> list[Path]:
    """Every valid real sample and every synthetic one, copied into ``tmp_path``."""
    return ([copy_sample(n, tmp_path / "real") for n in REAL]
            + [make_synth(n, tmp_path / "synth") for n in synth_gltf.SAMPLES])


# ----------------------------------------------------------------------------- validator
def validate(*paths) -> list[dict]:
    """Run the Khronos glTF-Validator on files; fails (never skips) when it is missing."""
    assert shutil.which("node"), "node is not installed: the Khronos glTF-Validator needs it"
    assert VALIDATOR_MODULE.is_dir(), ("npm package gltf-validator is missing: run `npm ci` "
                                       "in the repository root")
    proc = subprocess.run(["node", str(VALIDATOR_SCRIPT), *map(str, paths)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"validator failed: {proc.stderr.strip()}"
    return json.loads(proc.stdout)


def assert_valid(*paths) -> None:
    """Zero validator errors for every file."""
    bad = []
    for r in validate(*paths):
        if r["errors"]:
            errs = [f"{m['code']} {m['pointer']}: {m['message']}" for m in r["messages"]
                    if m["severity"] == 0][:5]
            bad.append(f"{r['file']}: {r['errors']} errors: {errs}")
    assert not bad, "\n".join(bad)


# ----------------------------------------------------------------------------- documents
def load_doc(path) -> dict:
    """The JSON document of a .gltf or .glb file."""
    data = Path(path).read_bytes()
    if data[:4] == b"glTF":
        jlen = struct.unpack_from("<I", data, 12)[0]
        return json.loads(data[20:20 + jlen].decode())
    return json.loads(data.decode())


ANIMATION_DATA = ("accessors", "bufferViews", "buffers")


def untouched(doc: dict) -> dict:
    """The parts of a document cleaning must not change: everything but the animation
    storage (accessors, bufferViews, buffers) and the samplers' input/output/interpolation."""
    d = copy.deepcopy(doc)
    for k in ANIMATION_DATA:
        d.pop(k, None)
    for anim in d.get("animations", []):
        anim.pop("samplers", None)
        for ch in anim.get("channels", []):
            ch.pop("sampler", None)
    return d


def accessor_values(path, index):
    """Decoded float64 values of an accessor read independently with pygltflib."""
    import pygltflib
    from pipeline.io.gltf import binary as gb
    g = pygltflib.GLTF2().load(str(path))
    doc = load_doc(path)
    bufs = []
    for i, b in enumerate(g.buffers):
        if b.uri is None:
            bufs.append(g.binary_blob())
        elif b.uri.startswith("data:"):  # pygltflib only knows application/octet-stream
            bufs.append(base64.b64decode(b.uri.split(",", 1)[1]))
        else:
            bufs.append((Path(path).parent / b.uri).read_bytes())
    raw, acc = gb.read_accessor(doc, bufs, index, path, "test")
    return gb.decode(raw, acc["componentType"], acc.get("normalized", False))


def non_animation_accessors(path) -> dict[int, np.ndarray]:
    """Decoded data of every accessor that no animation sampler uses (meshes, skins...)."""
    doc = load_doc(path)
    used = {s[r] for a in doc.get("animations", []) for s in a["samplers"] for r in ("input", "output")}
    return {i: accessor_values(path, i) for i in range(len(doc.get("accessors", [])))
            if i not in used}


def mesh_arrays(path) -> list[tuple]:
    """Geometry as trimesh (a second, independent reader) sees it: sorted (name, vertices,
    faces) per geometry."""
    import trimesh
    scene = trimesh.load(str(path), force="scene", process=False)
    out = []
    for name, geom in sorted(scene.geometry.items()):
        out.append((name, np.asarray(geom.vertices), np.asarray(getattr(geom, "faces", []))))
    return out


# ----------------------------------------------------------------------------- playback
def play_slerp(times, values, t) -> np.ndarray:
    """A spec-conforming glTF LINEAR rotation player (shortest-path slerp, glTF 2.0 Appendix
    on interpolation), evaluated at ``t``; clamps outside the key range."""
    times = np.asarray(times, np.float64)
    q = np.asarray(values, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    t = np.clip(np.asarray(t, np.float64), times[0], times[-1])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    dt = times[i + 1] - times[i]
    u = np.where(dt > 0, (t - times[i]) / np.where(dt > 0, dt, 1), 0.0)
    a, b = q[i], q[i + 1]
    d = np.sum(a * b, axis=1)
    b = np.where(d[:, None] < 0, -b, b)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1, 1))
    s = np.sin(th)
    near = s < 1e-9
    wa = np.where(near, 1 - u, np.sin((1 - u) * th) / np.where(near, 1, s))
    wb = np.where(near, u, np.sin(u * th) / np.where(near, 1, s))
    r = wa[:, None] * a + wb[:, None] * b
    return r / np.linalg.norm(r, axis=1, keepdims=True)
