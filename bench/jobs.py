"""The default ``-j`` (issue 9): is a worker pool worth its start-up for this batch?

    .venv/bin/python bench/jobs.py [--repeat 3]

Three batches through the real CLI (``rotclean clean DIR -o OUT``), each with ``-j 1``,
``-j 2`` and the default: 40 small files (samples/synth_gltf.py + the USD samples), 300 small
files, and one large glb (20 joints x 100,000 keys, about 32 MB) plus 3 small files. Prints
the best wall time of ``--repeat`` runs and which ``-j`` the default chose
(``pipeline.batch.default_jobs``). The default should be within noise of the faster of -j 1
and -j 2 on every row.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))


def _small(root: Path, copies: int) -> None:
    import synth_gltf
    base = root / "base"
    base.mkdir(parents=True)
    for name, (fn, fname) in synth_gltf.SAMPLES.items():
        fn(base / fname)
    shutil.copytree(ROOT / "samples" / "usd", base / "usd",
                    ignore=shutil.ignore_patterns("*.txt", "*.md"))
    for i in range(1, copies):
        shutil.copytree(base, root / f"copy{i}")


def _wall(args: list[str], repeat: int) -> float:
    exe = shutil.which("rotclean", path=str(ROOT / ".venv" / "bin")) or "rotclean"
    best = float("inf")
    for _ in range(repeat):
        out = Path(tempfile.mkdtemp(prefix="jobs-out-"))
        t = time.perf_counter()
        subprocess.run([exe, "clean", *args, "-o", str(out / "o")], check=False,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - t)
        shutil.rmtree(out)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    from gltf import make_input
    from pipeline import batch
    work = Path(tempfile.mkdtemp(prefix="jobs-"))
    batches = {}
    _small(work / "small", 1)
    batches["40 small files"] = work / "small"
    _small(work / "many", 8)
    batches["300 small files"] = work / "many"
    big = work / "big"
    big.mkdir()
    shutil.copy(make_input(20, 100_000, 0.01), big / "big.glb")
    for f in list((work / "small" / "base").glob("*.glb"))[:3]:
        shutil.copy(f, big / f.name)
    batches["1 large glb + 3 small"] = big
    print(f"{'batch':24} {'files':>6} {'MB':>7} {'-j 1':>8} {'-j 2':>8} {'default':>8}  chose")
    for label, folder in batches.items():
        srcs = [s for s, _, _ in batch.discover([folder])]
        mb = sum(s.stat().st_size for s in srcs) / 1e6
        j1 = _wall([str(folder), "-j", "1"], a.repeat)
        j2 = _wall([str(folder), "-j", "2"], a.repeat)
        jd = _wall([str(folder)], a.repeat)
        print(f"{label:24} {len(srcs):6d} {mb:7.1f} {j1:7.2f}s {j2:7.2f}s {jd:7.2f}s  "
              f"-j {batch.default_jobs(srcs)} (estimate {batch.serial_estimate(srcs):.1f} s)")
    shutil.rmtree(work)


if __name__ == "__main__":
    main()
