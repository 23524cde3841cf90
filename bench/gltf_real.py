"""The real-file glTF table (issue 10): every glTF of ../shared/assets (and gltfpack -c/-cc
versions of the CC0 ones) cleaned with defaults: channels, sign flips before/after, validator
messages before/after, the largest three.js playback change; and the resample error at 30 and
60 fps of the sparse-key files. Prints a Markdown table. Needs `npm ci` (validator, three,
gltfpack) and `pip install -e '.[test,meshopt]'`.

    .venv/bin/python bench/gltf_real.py
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from helpers.cli import json_lines, run  # noqa: E402
from helpers.gltf_real import (SHARED_GLTF, gltfpack, playback_change, three_tracks,  # noqa: E402
                               validator_codes)

import pipeline  # noqa: E402

RESAMPLED = ("RobotExpressive.glb", "Fox.glb", "robot.glb")


def flips(path) -> int:
    return sum(c.counts()["sign_flips"] for c in pipeline.inspect(path).channels)


def messages(path) -> str:
    c = validator_codes(path)
    err = sum(n for (sev, _), n in c.items() if sev == 0)
    return f"{err} E / {sum(c.values()) - err} other"


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="rotclean-real-"))
    files = list(SHARED_GLTF)
    for src in SHARED_GLTF:
        if src.name in ("RobotExpressive.glb", "greenman.glb"):
            for flag in ("-c", "-cc"):
                files.append(gltfpack(src, tmp / "pack" / f"{src.stem}{flag}.glb", flag))
    print("| file | channels | flips in → out | validator in → out | three.js playback change |")
    print("|---|---|---|---|---|")
    for src in files:
        out = tmp / "out" / src.parent.name / src.name
        r = run("clean", src, "-o", out, "--json")
        if src.is_relative_to(SHARED_GLTF[0].parents[1]):
            name = f"{src.parent.name}/{src.name}"
        else:
            stem, flag = src.stem.rsplit("-", 1)
            name = f"`gltfpack -{flag}` of {stem}"
        if r.exit_code != 0:
            print(f"| {name} | - | - | - | refused: {r.stderr.strip().splitlines()[0][17:]} |")
            continue
        rep = json_lines(r.stdout)[0]
        change = playback_change(three_tracks(src), three_tracks(out))
        print(f"| {name} | {rep['summary']['channels']} | {flips(src)} → {flips(out)} | "
              f"{messages(src)} → {messages(out)} | {change:.2g}° |")
    print()
    print("| file | resample error at 30 fps (worst channel) | at 60 fps |")
    print("|---|---|---|")
    for src in (p for p in SHARED_GLTF if p.name in RESAMPLED):
        cells = []
        for fps in (30, 60):
            r = run("clean", src, "--dry-run", "--resample", "slerp", "--fps", fps, "--json")
            chans = json_lines(r.stdout)[0]["channels"]
            worst = max(chans, key=lambda c: c["resample_error_deg"])
            over = sum(1 for c in chans if c["resample_error_deg"] > 1.0)
            cells.append(f"{worst['resample_error_deg']:.2f}° ({over} of {len(chans)} "
                         f"channels over 1°)")
        print(f"| {src.parent.name} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
