"""Load (issue 6): a batch of many small files plus a few large ones through the real CLI.

    .venv/bin/python bench/load.py [--small 2000] [--jobs 2] [--big-glb bench/_data/big_100x100000_0.01.glb]

Prints: files, wall time, peak RSS (largest process and the whole process group, sampled
from /proc every 20 ms), reports (one per file), then the Ctrl-C run: SIGINT to the process
group while the batch is running, time to stop, exit code, processes left, temporary files
left. Exits 1 when a check fails (a report missing, a temp file left, a worker left).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
sys.path.insert(0, str(ROOT))

TMP_MARKER = ".rotclean-tmp-"

USD_TEMPLATE = """#usda 1.0
(
    timeCodesPerSecond = 24
)
def Xform "J{i}"
{{
    quatf xformOp:orient.timeSamples = {{
{samples}
    }}
    float3 xformOp:rotateXYZ.timeSamples = {{
{euler}
    }}
    uniform token[] xformOpOrder = ["xformOp:orient", "xformOp:rotateXYZ"]
}}
"""


def _usd_text(i: int, n: int = 48) -> str:
    import math
    rows, eul = [], []
    for k in range(n):
        a = 0.05 * k + 0.01 * i
        w, x = math.cos(a), math.sin(a)
        s = -1 if (k + i) % 11 == 5 else 1           # a sign flip now and then
        rows.append(f"        {k}: ({s * w:.6f}, {s * x:.6f}, 0, 0),")
        e = (k * 25.0 + i) % 360.0 - 180.0            # wraps at +-180
        eul.append(f"        {k}: ({e:.3f}, 0, 0),")
    return USD_TEMPLATE.format(i=i, samples="\n".join(rows), euler="\n".join(eul))


def make_batch(root: Path, n_small: int, *, big_glb: Path | None = None,
               n_big: int = 3) -> list[Path]:
    """``n_small`` small files (80% glTF in three layouts, 20% USDA) in 50-file folders, and
    ``n_big`` large ones (a big GLB copied or generated, a large USD layer)."""
    import synth_gltf
    files = []
    for i in range(n_small):
        d = root / f"batch{i // 50:03d}"
        d.mkdir(parents=True, exist_ok=True)
        if i % 5 == 4:
            p = d / f"f{i:05d}.usda"
            p.write_text(_usd_text(i))
        else:
            suffix = (".glb", ".gltf", ".glb")[i % 3]
            p = synth_gltf.mocap_chain(d / f"f{i:05d}{suffix}", joints=3, keys=60, seed=i,
                                       fast=True)
        files.append(p)
    big = root / "big"
    big.mkdir(parents=True, exist_ok=True)
    for k in range(n_big):
        if k == 0 and big_glb is not None and Path(big_glb).is_file():
            p = big / Path(big_glb).name
            shutil.copy(big_glb, p)
        elif k % 2 == 0:
            p = synth_gltf.mocap_chain(big / f"big{k}.glb", joints=40, keys=20000, seed=k,
                                       fast=True)
        else:
            p = big / f"big{k}.usda"
            shutil.copy(ROOT / "samples" / "usd" / "synth" / "skel_many_joints.usda", p)
        files.append(p)
    return files


def _group_rss(pgid: int) -> tuple[int, int]:
    """(largest process RSS, sum over the process group) in bytes, from /proc."""
    biggest = total = 0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            if os.getpgid(int(pid)) != pgid:
                continue
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        rss = int(line.split()[1]) * 1024
                        biggest = max(biggest, rss)
                        total += rss
                        break
        except (OSError, ValueError):
            continue
    return biggest, total


def _group_alive(pgid: int) -> list[int]:
    out = []
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                if os.getpgid(int(pid)) == pgid:
                    with open(f"/proc/{pid}/stat") as f:
                        if f.read().split(") ", 1)[1][0] != "Z":
                            out.append(int(pid))
            except (OSError, IndexError):
                pass
    return out


class _Sampler(threading.Thread):
    def __init__(self, pgid):
        super().__init__(daemon=True)
        self.pgid, self.peak, self.peak_total, self.stop = pgid, 0, 0, threading.Event()

    def run(self):
        while not self.stop.is_set():
            b, t = _group_rss(self.pgid)
            self.peak, self.peak_total = max(self.peak, b), max(self.peak_total, t)
            time.sleep(0.02)


def _cli(args) -> list[str]:
    return [sys.executable, str(ROOT / "cli.py"), *map(str, args)]


def run_batch(src: Path, out: Path, jobs: int) -> dict:
    """The whole batch with --json; returns figures and the reports."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(_cli(["clean", src, "-o", out, "--json", "-j", jobs]),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    sampler = _Sampler(proc.pid)
    sampler.start()
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    sampler.stop.set()
    sampler.join()
    reports = [json.loads(x) for x in stdout.splitlines() if x.strip()]
    return {"exit": proc.returncode, "wall": wall, "peak_rss": sampler.peak,
            "peak_rss_group": sampler.peak_total, "reports": reports,
            "stderr_tail": stderr.strip().splitlines()[-1:] if stderr else []}


def interrupt_batch(src: Path, out: Path, jobs: int, *, after_outputs: int = 20,
                    timeout: float = 300.0) -> dict:
    """Start the batch, send SIGINT to its process group (what Ctrl-C does) once
    ``after_outputs`` outputs exist, and see how it stops."""
    proc = subprocess.Popen(_cli(["clean", src, "-o", out, "--json", "-j", jobs]),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    pgid = proc.pid
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        n = sum(1 for p in out.rglob("*") if p.is_file() and TMP_MARKER not in p.name) \
            if out.exists() else 0
        if n >= after_outputs:
            break
        time.sleep(0.01)
    finished_early = proc.poll() is not None
    t0 = time.perf_counter()
    if not finished_early:
        os.killpg(pgid, signal.SIGINT)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(pgid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        return {"exit": None, "stop_time": None, "left": [], "temps": [], "stderr": stderr,
                "finished_early": finished_early}
    stop = time.perf_counter() - t0
    time.sleep(0.2)
    left = _group_alive(pgid)
    temps = [p for p in out.rglob("*") if TMP_MARKER in p.name
             or p.name.startswith(".rotclean-usdz")] if out.exists() else []
    return {"exit": proc.returncode, "stop_time": stop, "left": left, "temps": temps,
            "stderr": stderr, "finished_early": finished_early,
            "outputs": sum(1 for p in out.rglob("*") if p.is_file())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--small", type=int, default=2000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--big-glb", type=Path, default=ROOT / "bench" / "_data" /
                    "big_100x100000_0.01.glb")
    args = ap.parse_args(argv)
    ok = True
    with tempfile.TemporaryDirectory(prefix="rotclean-load-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        files = make_batch(tmp / "in", args.small, big_glb=args.big_glb)
        size = sum(f.stat().st_size + (f.with_suffix(".bin").stat().st_size
                                       if f.with_suffix(".bin").exists() else 0) for f in files)
        print(f"generated {len(files)} files ({size / 1e6:.1f} MB) in "
              f"{time.perf_counter() - t0:.1f}s")
        r = run_batch(tmp / "in", tmp / "out", args.jobs)
        statuses = {}
        for rep in r["reports"]:
            statuses[rep["status"]] = statuses.get(rep["status"], 0) + 1
        one_each = sorted(rep["input"] for rep in r["reports"]) == sorted(map(str, files))
        print(f"batch -j {args.jobs}: {len(files)} files, wall {r['wall']:.1f}s, "
              f"{len(files) / r['wall']:.0f} files/s, exit {r['exit']}")
        print(f"  peak RSS: largest process {r['peak_rss'] / 2**20:.0f} MiB, "
              f"whole process group {r['peak_rss_group'] / 2**20:.0f} MiB")
        print(f"  reports: {len(r['reports'])} ({statuses}); one per file: {one_each}")
        ok &= one_each and r["exit"] == 0
        temps = [p for p in (tmp / "out").rglob("*") if TMP_MARKER in p.name]
        print(f"  temporary files left: {len(temps)}")
        ok &= not temps

        i = interrupt_batch(tmp / "in", tmp / "out-int", args.jobs, after_outputs=200)
        print(f"Ctrl-C (SIGINT to the group) after {i.get('outputs', 0)} outputs: exit "
              f"{i['exit']}, stopped in {i['stop_time'] or float('nan'):.2f}s, processes left "
              f"{len(i['left'])}, temporary files left {len(i['temps'])}")
        print(f"  stderr: {i['stderr'].strip().splitlines()[-1:] if i['stderr'] else []}")
        ok &= i["exit"] == 130 and not i["left"] and not i["temps"]
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
