"""Helpers for the CLI / API / hook / plot tests: sample files, a bad file, and readers of
what the tools wrote."""
from __future__ import annotations

import hashlib
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from . import SAMPLES

import synth_gltf  # noqa: E402

from pipeline import cli  # noqa: E402

#: real USDZ (usd-wg conversion of Khronos AnimatedTriangle): orient, 5 keys, 1 sign flip at 1 s
USD_FLIP = SAMPLES / "usd" / "AnimatedTriangle" / "AnimatedTriangle.usdz"
#: real USDA with two rotateY ops (Euler, single axis)
USD_EULER = SAMPLES / "usd" / "HWFaceCulling" / "testHWFaceCulling.usda"
#: real glTF (opensim double pendulum, data-URI buffers), nothing to fix
GLTF_CLEAN = SAMPLES / "gltf" / "opensim_double_pendulum" / "double_pendulum.gltf"
#: real glTF with one ~180 degree step (ambiguous: a warning, nothing clean can fix)
GLTF_AMBIGUOUS = SAMPLES / "gltf" / "BoxAnimated" / "BoxAnimated.gltf"
#: real glTF that is invalid glTF 2.0 (channel target uses the legacy key "id")
GLTF_INVALID = SAMPLES / "gltf" / "AnimatedTriangle" / "AnimatedTriangle.gltf"


def run(*args, **kw):
    """Invoke the click app; returns click's Result (stdout and stderr kept apart)."""
    return CliRunner().invoke(cli.main, [str(a) for a in args], **kw)


def json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def flipped_glb(path, *, joints=3, keys=120, rate=0.05, seed=1) -> Path:
    """A small mocap-like chain (samples/synth_gltf.py) with runs of sign-flipped keys."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return synth_gltf.mocap_chain(path, joints=joints, keys=keys, rate=rate, seed=seed)


def bad_file(path) -> Path:
    """A .glb that is not a glTF file at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"this is not a glb file\n" * 4)
    return path


def copy(src: Path, dst_dir: Path) -> Path:
    dst_dir.mkdir(parents=True, exist_ok=True)
    return Path(shutil.copy2(src, dst_dir / src.name))


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def tree_digests(root: Path) -> dict[str, str]:
    """relative path -> content digest for every file under ``root``. USDZ packages are
    compared member by member (their zip headers carry the write time)."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        if not p.is_file():
            continue
        rel = p.relative_to(root).as_posix()
        if p.suffix == ".usdz":
            with zipfile.ZipFile(p) as z:
                for name in z.namelist():
                    out[f"{rel}!{name}"] = hashlib.sha256(z.read(name)).hexdigest()
        else:
            out[rel] = digest(p)
    return out


def negative_dots(path) -> int:
    """Consecutive quaternion keys with a negative dot, over every channel of ``path``."""
    import pipeline
    n = 0
    for ch in pipeline.read(path).channels:
        if ch.is_quat and ch.num_keys > 1:
            q = ch.values
            n += int((np.einsum("ij,ij->i", q[:-1], q[1:]) < 0).sum())
    return n


def without_timing(d: dict) -> dict:
    d = dict(d)
    d.pop("elapsed", None)
    return d
