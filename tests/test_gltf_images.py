"""External textures travel with a .gltf written to another folder."""
from __future__ import annotations

import json
import shutil
import struct
import zlib
from pathlib import Path

import pytest

import pipeline
from pipeline.errors import RotcleanIOError, UnsafePathError

from helpers import SAMPLES
from helpers.gltf import assert_valid

CUBE = SAMPLES / "gltf" / "blender_03_animated_cube"
def _png_1x1() -> bytes:
    """A valid 1x1 RGB PNG (the validator decodes images it can reach)."""
    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(b"\x00\xff\x00\x00")) + chunk(b"IEND", b""))


PNG = _png_1x1()


def _cube_with_image(tmp_path: Path, uri: str = "tex/a b.png") -> Path:
    src = tmp_path / "in"
    shutil.copytree(CUBE, src, ignore=shutil.ignore_patterns("*.md", "LICENSE*"))
    gltf = src / "03_animated_cube.gltf"
    doc = json.loads(gltf.read_text())
    doc["images"] = [{"uri": uri.replace(" ", "%20")}]
    gltf.write_text(json.dumps(doc))
    img = src / Path(uri)
    img.parent.mkdir(parents=True, exist_ok=True)
    img.write_bytes(PNG)
    return gltf


def test_image_copied_next_to_output_in_another_folder(tmp_path):
    src = _cube_with_image(tmp_path)
    out = tmp_path / "out" / "cube.gltf"
    out.parent.mkdir()
    rep = pipeline.clean_file(src, out)
    assert rep.status == "ok" and rep.output == str(out)
    doc = json.loads(out.read_text())
    assert doc["images"] == [{"uri": "tex/a%20b.png"}]          # reference unchanged
    assert (out.parent / "tex" / "a b.png").read_bytes() == PNG  # and it resolves
    assert_valid(out)
    # a second file sharing the texture in the same output folder is fine (identical copy)
    pipeline.clean_file(src, tmp_path / "out" / "cube2.gltf")
    assert (out.parent / "tex" / "a b.png").read_bytes() == PNG


def test_image_missing_is_a_clear_error_and_writes_nothing(tmp_path):
    src = _cube_with_image(tmp_path)
    (src.parent / "tex" / "a b.png").unlink()
    out = tmp_path / "out" / "cube.gltf"
    out.parent.mkdir()
    with pytest.raises(RotcleanIOError, match=r"images\[0\].*not found"):
        pipeline.clean_file(src, out)
    assert not out.exists()


def test_image_uri_escaping_the_folder_is_refused(tmp_path):
    src = _cube_with_image(tmp_path)
    doc = json.loads(src.read_text())
    doc["images"] = [{"uri": "../secret.png"}]
    src.write_text(json.dumps(doc))
    (tmp_path / "secret.png").write_bytes(PNG)
    out = tmp_path / "out" / "cube.gltf"
    out.parent.mkdir()
    with pytest.raises(UnsafePathError, match="escapes"):
        pipeline.clean_file(src, out)
    assert not out.exists() and not (tmp_path / "out" / "secret.png").exists()
